// A confirmation dialog (native <dialog>, modal, keyboard: Esc cancels,
// focus starts on Cancel) for commands that move a vehicle or decide.

import { el } from "./dom";

export function confirmDialog(title: string, message: string, confirmLabel: string, danger = false): Promise<boolean> {
  return new Promise((resolve) => {
    const cancel = el("button", { type: "button", class: "secondary" }, "Cancel");
    const ok = el("button", { type: "button", class: danger ? "danger" : "primary", "data-confirm": "yes" }, confirmLabel);
    const d = el("dialog", { class: "confirm", "aria-labelledby": "confirm-title" },
      el("h2", { id: "confirm-title" }, title),
      el("p", {}, message),
      el("div", { class: "buttons" }, cancel, ok));
    document.body.appendChild(d);
    const done = (v: boolean) => {
      d.close();
      d.remove();
      resolve(v);
    };
    cancel.addEventListener("click", () => done(false));
    ok.addEventListener("click", () => done(true));
    d.addEventListener("cancel", (e) => {
      e.preventDefault();
      done(false);
    });
    d.showModal();
    cancel.focus();
  });
}

// The settings dialog: the map's base layer URL (none: plain background
// with a metric grid) and the plots' time window; saved in this browser.

import { el, field } from "./dom";
import { loadSettings, saveSettings } from "./settings";

export function openSettings(): void {
  const s = loadSettings();
  const url = el("input", { type: "url", value: s.baseLayerUrl, placeholder: "https://…/{z}/{x}/{y}.jpg (empty: metric grid)", size: 40 });
  const attr = el("input", { type: "text", value: s.baseLayerAttribution });
  const maxz = el("input", { type: "number", min: 1, max: 23, step: 1, value: s.baseLayerMaxZoom });
  const win = el("input", { type: "number", min: 30, max: 900, step: 30, value: s.plotWindowS });
  const cancel = el("button", { type: "button", class: "secondary" }, "Cancel");
  const save = el("button", { type: "submit", class: "primary" }, "Save");
  const form = el("form", { method: "dialog" },
    el("h2", {}, "Settings"),
    field("Base layer URL (XYZ tiles)", url, "Leave empty where there is no internet: the map then shows a metric grid."),
    field("Base layer attribution", attr),
    field("Base layer highest zoom", maxz),
    field("Plot window, seconds", win),
    el("p", { class: "hint" }, "The map settings apply to maps opened after saving."),
    el("div", { class: "buttons" }, cancel, save));
  const d = el("dialog", { class: "settings" }, form);
  document.body.appendChild(d);
  cancel.addEventListener("click", () => {
    d.close();
    d.remove();
  });
  form.addEventListener("submit", (e) => {
    e.preventDefault();
    saveSettings({
      baseLayerUrl: url.value.trim(),
      baseLayerAttribution: attr.value.trim(),
      baseLayerMaxZoom: Number(maxz.value) || 19,
      plotWindowS: Number(win.value) || 180,
    });
    d.close();
    d.remove();
    window.dispatchEvent(new HashChangeEvent("hashchange"));
  });
  d.addEventListener("close", () => d.remove());
  d.showModal();
  url.focus();
}

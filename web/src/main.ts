// Entry point of the RowPilot browser UI: the login form, then the shell
// (header bar + one page) and a hash router: #/plan, #/fly[/vehicle],
// #/corrections, #/flights[/id]. The UI is a client of the ground
// station's HTTP API and WebSocket only.

import "./style.css";
import { setUnauthorizedHandler } from "./api";
import { el, field, showStatus, statusLine } from "./dom";
import { Header } from "./header";
import { live } from "./live";
import * as corrections from "./pages/corrections";
import * as flights from "./pages/flights";
import * as fly from "./pages/fly";
import * as plan from "./pages/plan";
import { forget, login, logout, me, restore } from "./session";

/** A page: mounts into `root`, returns its cleanup. */
export type Page = (root: HTMLElement, arg: string | undefined) => () => void;

const ROUTES: Record<string, Page> = {
  plan: plan.mount,
  fly: fly.mount,
  corrections: corrections.mount,
  flights: flights.mount,
};

const app = document.getElementById("app") as HTMLElement;
let header: Header | null = null;
let unmount: (() => void) | null = null;

function showLogin(message = ""): void {
  unmount?.();
  unmount = null;
  header?.destroy();
  header = null;
  live.stop();
  const user = el("input", { type: "text", name: "user", autocomplete: "username", required: true });
  const pw = el("input", { type: "password", name: "password", autocomplete: "current-password", required: true });
  const status = statusLine();
  if (message) showStatus(status, message, "error");
  const button = el("button", { type: "submit", class: "primary" }, "Log in");
  const form = el("form", { class: "login panel", "aria-labelledby": "login-title" },
    el("h1", { id: "login-title" }, "RowPilot ground station"),
    field("User", user),
    field("Password", pw),
    button,
    status);
  form.addEventListener("submit", async (e) => {
    e.preventDefault();
    button.disabled = true;
    try {
      await login(user.value.trim(), pw.value);
      showShell();
    } catch (err) {
      showStatus(status, (err as Error).message, "error");
      button.disabled = false;
    }
  });
  app.replaceChildren(el("main", { class: "login-page" }, form));
  user.focus();
}

function showShell(): void {
  header = new Header(async () => {
    await logout().catch(() => {});
    location.hash = "";
    showLogin();
  });
  const page = el("main", { id: "page", tabindex: "-1" });
  app.replaceChildren(header.root, page);
  live.start();
  route();
}

function route(): void {
  if (!me() || !header) return;
  const page = document.getElementById("page") as HTMLElement | null;
  if (!page) return;
  const [, name = "plan", arg] = location.hash.replace(/^#/, "").split("/").map(decodeURIComponent);
  const mount = ROUTES[name] ?? ROUTES.plan;
  unmount?.();
  page.replaceChildren();
  page.dataset.page = ROUTES[name] ? name : "plan";
  header.setPage(page.dataset.page);
  unmount = mount(page, arg || undefined);
}

window.addEventListener("hashchange", route);
setUnauthorizedHandler(() => {
  if (!me()) return;
  forget();
  showLogin("Your session ended: log in again.");
});

void (async () => {
  const m = await restore();
  if (m) showShell();
  else showLogin();
})();

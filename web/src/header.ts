// The header bar, always visible: navigation, the state of the links (the
// server's WebSocket; each vehicle online/offline with the age of its last
// message and of the autopilot heartbeat), the pending Proposal count, the
// user with their role, settings and log out.

import { api } from "./api";
import { el, fill } from "./dom";
import { live, type VehicleLive } from "./live";
import { me } from "./session";
import { openSettings } from "./settingsDialog";

const PAGES: [string, string][] = [
  ["plan", "Plan"],
  ["fly", "Fly"],
  ["corrections", "Corrections"],
  ["flights", "Flights"],
];

export class Header {
  readonly root: HTMLElement;
  private nav: HTMLElement;
  private server: HTMLElement;
  private vehicles: HTMLElement;
  private pending = 0;
  private pendingBadge: HTMLElement;
  private timer: number;
  private offs: (() => void)[] = [];

  constructor(onLogout: () => void) {
    this.pendingBadge = el("span", { class: "badge", "aria-label": "pending proposals", hidden: true });
    this.nav = el("nav", { "aria-label": "pages" },
      ...PAGES.map(([id, label]) => el("a", { href: `#/${id}`, "data-page": id }, label, id === "corrections" ? this.pendingBadge : null)));
    this.server = el("span", { class: "link-state", "data-link": "server" });
    this.vehicles = el("span", { class: "vehicle-links", "aria-label": "vehicles" });
    const u = me();
    this.root = el("header", { class: "topbar" },
      el("span", { class: "brand" }, "RowPilot"),
      this.nav,
      el("div", { class: "links", role: "status", "aria-label": "link state" }, this.server, this.vehicles),
      el("div", { class: "user" },
        el("span", { class: "who" }, u ? `${u.user} (${u.role})` : ""),
        el("button", { type: "button", class: "secondary small", onclick: () => openSettings() }, "Settings"),
        el("button", { type: "button", class: "secondary small", onclick: onLogout }, "Log out")));
    this.offs.push(live.on("state", () => this.render()));
    this.offs.push(live.on("vehicle", () => this.render()));
    this.offs.push(live.on("proposal", () => this.refreshPending()));
    this.offs.push(live.on("event", (e) => {
      if (e.data.kind === "decision_received") this.refreshPending();
    }));
    this.timer = window.setInterval(() => this.render(), 1000);
    void this.loadVehicles();
    void this.refreshPending();
    this.render();
  }

  destroy(): void {
    clearInterval(this.timer);
    this.offs.forEach((f) => f());
  }

  setPage(page: string): void {
    this.nav.querySelectorAll("a").forEach((a) => {
      if (a.dataset.page === page) a.setAttribute("aria-current", "page");
      else a.removeAttribute("aria-current");
    });
  }

  async loadVehicles(): Promise<void> {
    try {
      for (const v of await api.vehicles()) {
        const lv = live.vehicle(v.id);
        if (lv.lastHeardMs === null) lv.alive = v.alive;
      }
      this.render();
    } catch {
      /* shown by the page that needs it */
    }
  }

  async refreshPending(): Promise<void> {
    try {
      this.pending = (await api.proposals("pending")).length;
    } catch {
      return;
    }
    this.pendingBadge.textContent = String(this.pending);
    this.pendingBadge.hidden = this.pending === 0;
  }

  private render(): void {
    const s = live.state;
    this.server.className = `link-state ${s === "open" ? "ok" : s === "connecting" ? "warn" : "bad"}`;
    this.server.textContent = `Server: ${s === "open" ? "live" : s === "connecting" ? "connecting…" : "disconnected"}`;
    this.server.dataset.state = s;
    const vs = [...live.vehicles.values()];
    if (vs.length === 0) {
      fill(this.vehicles, el("span", { class: "link-state muted" }, "no vehicle"));
      return;
    }
    fill(this.vehicles, ...vs.map((v) => vehicleChip(v)));
  }
}

export function heardAge(v: VehicleLive): number | null {
  return v.lastHeardMs === null ? null : (performance.now() - v.lastHeardMs) / 1000;
}

function vehicleChip(v: VehicleLive): HTMLElement {
  const age = heardAge(v);
  const hb = v.telemetry?.link.heartbeat_age_s;
  const stale = age !== null && age > 3;
  const state = !v.alive ? "bad" : stale || (v.telemetry && !v.telemetry.link.autopilot) ? "warn" : "ok";
  const parts = [`${v.id}: ${v.alive ? "online" : "offline"}`];
  if (age !== null) parts.push(`heard ${age < 10 ? age.toFixed(1) : Math.round(age)} s ago`);
  if (hb !== undefined) parts.push(`heartbeat ${hb.toFixed(1)} s`);
  return el("a", { href: `#/fly/${encodeURIComponent(v.id)}`, class: `link-state ${state}`, "data-vehicle": v.id, "data-alive": String(v.alive) }, parts.join(" · "));
}

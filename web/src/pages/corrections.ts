// The Corrections page: pending Proposals (map corrections estimated by an
// agent) with their numbers, a map preview of the Rows as the map has them
// and as the Proposal would correct them (the server's own correction, the
// one it applies on approval),
// approve or reject with a comment (operators only), and the history of
// decisions (stored, published, acknowledged by the agent).

import type L from "leaflet";
import { api } from "../api";
import { confirmDialog } from "../dialog";
import { el, field, fill, num, showStatus, statusLine, when } from "../dom";
import { live } from "../live";
import { COLORS, createMap, fit, rowsLayer } from "../map";
import { canOperate } from "../session";
import type { ProposalRow, ProposalRows } from "../types";

export function mount(root: HTMLElement): () => void {
  const op = canOperate();
  let alive = true;
  let pending: ProposalRow[] = [];
  let previewId: number | null = null;
  let preview: L.FeatureGroup | null = null;
  const rowsCache = new Map<number, ProposalRows | null>();

  const pendingEl = el("div", { class: "proposals", id: "pending" });
  const historyBody = el("tbody");
  const status = statusLine();
  const legend = el("p", { class: "hint legend" },
    el("span", { class: "swatch", style: `background:${COLORS.row}` }), " rows as mapped  ",
    el("span", { class: "swatch", style: `background:${COLORS.corrected}` }), " rows as corrected");
  const mapEl = el("div", { class: "map", "aria-label": "preview of the corrected rows" });
  root.append(el("div", { class: "layout corrections" },
    el("aside", { class: "sidebar wide" },
      el("section", { class: "panel" }, el("h2", {}, "Pending proposals"), status, pendingEl),
      el("section", { class: "panel" }, el("h2", {}, "History"),
        el("div", { class: "table-wrap" },
          el("table", { class: "history", id: "history" },
            el("thead", {}, el("tr", {}, ...["#", "Vehicle", "Correction", "Decision", "Stored · sent · acknowledged"].map((h) => el("th", { scope: "col" }, h)))),
            historyBody)))),
    el("div", { class: "mapcol" }, legend, mapEl)));
  const m = createMap(mapEl);

  async function rowsFor(id: number): Promise<ProposalRows | null> {
    if (rowsCache.has(id)) return rowsCache.get(id) ?? null;
    let r: ProposalRows | null = null;
    try {
      r = await api.proposalRows(id);
    } catch {
      r = null;
    }
    rowsCache.set(id, r);
    return r;
  }

  async function showPreview(p: ProposalRow): Promise<void> {
    previewId = p.id;
    pendingEl.querySelectorAll<HTMLElement>(".proposal").forEach((c) => c.classList.toggle("selected", c.dataset.proposal === String(p.id)));
    const r = await rowsFor(p.id);
    if (!alive || previewId !== p.id) return;
    preview?.remove();
    preview = null;
    if (!r) {
      legend.lastChild?.after(el("span", {}, ` (mission ${p.mission_id} is not planned here: no rows to preview)`));
      return;
    }
    m.setReference(r.origin);
    const g = rowsLayer(r.rows, { dashed: true, labels: false });
    rowsLayer(r.corrected, { color: COLORS.corrected }).addTo(g);
    preview = g.addTo(m.map);
    fit(m.map, g);
  }

  function numbers(p: ProposalRow): HTMLElement {
    const q = p.proposal;
    return el("dl", { class: "stats numbers" },
      el("dt", {}, "North"), el("dd", { "data-n": "north" }, `${num(q.north_m, 2, "m")} ± ${num(q.sigma_north_m, 2)}`),
      el("dt", {}, "East"), el("dd", { "data-n": "east" }, `${num(q.east_m, 2, "m")} ± ${num(q.sigma_east_m, 2)}`),
      el("dt", {}, "Rotation"), el("dd", { "data-n": "rotation" }, `${num(q.rotation_deg, 2, "°")} ± ${num(q.sigma_rotation_deg, 2)}`),
      el("dt", {}, "Largest move"), el("dd", {}, num(q.magnitude_m, 2, "m")),
      el("dt", {}, "Rows used"), el("dd", {}, String(q.rows_used)),
      el("dt", {}, "Needs approval"), el("dd", {}, q.needs_approval ? "yes: the agent waits" : "no: applied already"));
  }

  function card(p: ProposalRow): HTMLElement {
    const comment = el("textarea", { rows: 2, maxlength: 2000, placeholder: "why (kept in the audit log)" });
    const st = statusLine();
    const decide = async (approved: boolean) => {
      const ok = await confirmDialog(approved ? "Approve correction" : "Reject correction",
        approved
          ? `Approve proposal ${p.proposal_id} from ${p.vehicle_id}? The map is corrected (a new plant version) and the agent applies it.`
          : `Reject proposal ${p.proposal_id} from ${p.vehicle_id}? The agent keeps the map as it is.`,
        approved ? "Approve" : "Reject", !approved);
      if (!ok) return;
      try {
        const d = await api.decide(p.id, approved, comment.value);
        showStatus(status, `Proposal #${p.id} ${approved ? "approved" : "rejected"}: stored${d.published ? ", sent to the agent" : `; not sent: ${d.warning ?? "?"}`}.`, d.published ? "ok" : "error");
        await load();
      } catch (e) {
        showStatus(st, (e as Error).message, "error");
      }
    };
    return el("article", { class: "proposal", "data-proposal": p.id, "aria-label": `proposal ${p.id}` },
      el("h3", {}, `#${p.id} from ${p.vehicle_id}`, el("small", {}, ` mission ${p.mission_id}, ${when(p.received_at)}`)),
      numbers(p),
      el("button", { type: "button", class: "secondary small", onclick: () => void showPreview(p) }, "Preview on map"),
      op
        ? el("div", { class: "decide" },
            field("Comment", comment),
            el("div", { class: "buttons" },
              el("button", { type: "button", class: "primary", "data-decide": "approve", onclick: () => void decide(true) }, "Approve"),
              el("button", { type: "button", class: "danger", "data-decide": "reject", onclick: () => void decide(false) }, "Reject")),
            st)
        : el("p", { class: "hint" }, "Only an operator can approve or reject."));
  }

  /** A time of the audit trail: the time of day, the date in its tooltip. */
  function stamp(t: number | null | undefined): HTMLElement {
    return t ? el("time", { datetime: new Date(t * 1000).toISOString(), title: when(t) }, new Date(t * 1000).toLocaleTimeString()) : el("span", {}, "–");
  }

  async function load(): Promise<void> {
    let all: ProposalRow[];
    try {
      all = await api.proposals();
    } catch (e) {
      showStatus(status, (e as Error).message, "error");
      return;
    }
    if (!alive) return;
    pending = all.filter((p) => p.status === "pending");
    if (pending.length === 0) fill(pendingEl, el("p", { class: "hint" }, "No pending proposal."));
    else fill(pendingEl, ...pending.map(card));
    const decided = all.filter((p) => p.status !== "pending");
    fill(historyBody, ...decided.map((p) => {
      const d = p.decision;
      const q = p.proposal;
      return el("tr", { "data-proposal": p.id, "data-status": p.status },
        el("th", { scope: "row" }, String(p.id)),
        el("td", {}, p.vehicle_id),
        el("td", {}, `N ${num(q.north_m, 2)} E ${num(q.east_m, 2)} m, ${num(q.rotation_deg, 2)}°`),
        el("td", { class: p.status },
          el("strong", {}, p.status), d ? ` by ${d.operator}` : "",
          d?.corrected_plant_version ? el("div", {}, `plant version #${d.corrected_plant_version}`) : null,
          d?.comment ? el("div", { class: "comment" }, `“${d.comment}”`) : null),
        el("td", { class: "audit" },
          el("div", {}, "stored ", stamp(d?.decided_at)),
          el("div", { "data-published": String(!!d?.published_at) }, "sent ", stamp(d?.published_at)),
          el("div", { "data-acknowledged": String(!!d?.acknowledged_at) }, "acknowledged ", stamp(d?.acknowledged_at))));
    }));
    if (decided.length === 0) fill(historyBody, el("tr", {}, el("td", { colspan: 5, class: "hint" }, "No decision yet.")));
    const show = pending.find((p) => p.id === previewId) ?? pending[0] ?? decided[0];
    if (show) await showPreview(show);
  }

  const offs = [
    live.on("proposal", () => void load()),
    live.on("event", (e) => {
      if (e.data.kind === "decision_received" || e.data.kind === "correction_applied") void load();
    }),
  ];
  void load();
  const t = window.setTimeout(() => m.map.invalidateSize(), 50);
  return () => {
    alive = false;
    offs.forEach((f) => f());
    clearTimeout(t);
    m.destroy();
  };
}

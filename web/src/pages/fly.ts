// The Fly page: the vehicle list (online/offline, mission state); every
// vehicle on the map with its live track and state, each in its colour, the
// selected one larger with its stored track; for the selected vehicle the
// planned path and the Rows, the camera
// panel (latest overlay frame with the detected edges and MidLine), live
// plots of the CrossTrack estimate, heading error and correction, the
// status (mode, armed, battery, GNSS, link, the station's link to it:
// telemetry rate and messages lost, current row, line lost), recent
// events, sending a stored mission and the start/pause/resume/abort
// commands (each confirmed). A command or mission goes to the vehicle that
// was selected when its button was pressed, named in the confirmation,
// whatever is selected by the time it is confirmed.

import L from "leaflet";
import { api, itemPath, rowsOfMission } from "../api";
import { CameraPanel } from "../camera";
import { confirmDialog } from "../dialog";
import { el, field, fill, num, showStatus, statusLine } from "../dom";
import { heardAge } from "../header";
import { live, type VehicleLive } from "../live";
import { COLORS, createMap, fit, markPlaced, pathLayer, rowsLayer, vehicleColor } from "../map";
import { TimePlot } from "../plot";
import { applyRole, canOperate } from "../session";
import { loadSettings } from "../settings";
import type { LinkStats, StoredMission } from "../types";
import { vehicleState } from "../vehicleState";

/** Length of the selected vehicle's heading tick, screen pixels. */
const HEADING_TICK_PX = 18;
const FIX = ["no GPS", "no fix", "2D", "3D", "DGPS", "RTK float", "RTK fixed", "static", "PPP"];
const COMMANDS = [
  ["start", "Start", "Arm, take off and fly the mission sent to"],
  ["pause", "Pause", "Hold position now:"],
  ["resume", "Resume", "Resume the mission (commanding again) on"],
  ["abort", "Abort", "Abort the mission and return to launch:"],
] as const;

export function mount(root: HTMLElement, arg?: string): () => void {
  const op = canOperate();
  let selected: string | null = arg ?? null;
  let alive = true;
  let mission: StoredMission | null = null;
  let planned: L.FeatureGroup | null = null;
  let trackLine: L.Polyline | null = null;
  let headingLine: L.Polyline | null = null;
  // Every vehicle's marker and live track, by id.
  const drawn = new Map<string, { marker: L.CircleMarker; track: L.Polyline }>();
  let fitted = false;
  let storedTrack: [number, number][] = [];
  let frameDrawn = -1;
  let renderPending = false;
  // The station's counts of each vehicle's link, read every 2 s.
  let links = new Map<string, LinkStats>();

  const list = el("ul", { class: "vehicle-list", "aria-label": "vehicles" });
  const status = el("dl", { class: "stats status", id: "vehicle-status" });
  const events = el("ol", { class: "events", "aria-label": "recent events" });
  const cmdStatus = statusLine();
  const missionSelect = el("select", {});
  const sortieSelect = el("select", {}, el("option", { value: 1 }, "sortie 1"));
  const sendBtn = el("button", { type: "button", class: "secondary", "data-send": "mission" }, "Send mission");
  const missionInfo = el("p", { class: "hint" });
  const buttons = COMMANDS.map(([cmd, label, what]) => {
    const b = el("button", { type: "button", class: cmd === "abort" ? "danger" : cmd === "start" ? "primary" : "secondary", "data-command": cmd }, label);
    b.addEventListener("click", () => void command(cmd, label, what));
    return b;
  });
  const camera = new CameraPanel();
  const settings = loadSettings();
  const plotCanvas = () => el("canvas", { class: "plot" });
  const xtCanvas = plotCanvas();
  const heCanvas = plotCanvas();
  const coCanvas = plotCanvas();
  const plots = [
    new TimePlot(xtCanvas, [{ name: "cross-track", unit: "m", color: "#1565c0" }], settings.plotWindowS),
    new TimePlot(heCanvas, [{ name: "heading error", unit: "°", color: "#ef6c00" }], settings.plotWindowS),
    new TimePlot(coCanvas, [{ name: "correction", unit: "m", color: "#2e7d32" }], settings.plotWindowS),
  ];
  xtCanvas.id = "plot-cross-track";
  heCanvas.id = "plot-heading-error";
  coCanvas.id = "plot-correction";
  const mapEl = el("div", { class: "map", "aria-label": "map of the vehicle" });
  const title = el("h2", {}, "Vehicle");

  root.append(el("div", { class: "layout fly" },
    el("aside", { class: "sidebar" },
      el("section", { class: "panel" }, el("h2", {}, "Vehicles"), list),
      el("section", { class: "panel" }, title, status),
      el("section", { class: "panel op-only" },
        el("h2", {}, "Mission"),
        missionInfo,
        field("Stored mission", missionSelect),
        field("Sortie", sortieSelect),
        sendBtn,
        el("h2", {}, "Commands"),
        el("div", { class: "buttons commands" }, ...buttons),
        cmdStatus),
      el("section", { class: "panel" }, el("h2", {}, "Events"), events)),
    mapEl,
    el("div", { class: "rightcol" },
      camera.root,
      el("section", { class: "panel plots", "aria-label": "live plots" },
        el("h2", {}, "Last minutes"),
        el("figure", {}, xtCanvas, el("figcaption", {}, "Cross-track estimate, m (+ right of the flight direction)")),
        el("figure", {}, heCanvas, el("figcaption", {}, "Heading error, °")),
        el("figure", {}, coCanvas, el("figcaption", {}, "Correction applied to the map row, m"))))));
  applyRole(root);
  const m = createMap(mapEl);

  sendBtn.addEventListener("click", async () => {
    const target = selected;
    if (!target || !missionSelect.value) return;
    const mid = Number(missionSelect.value);
    const sortie = Number(sortieSelect.value);
    const ok = await confirmDialog("Send mission", `Send mission #${mid} (sortie ${sortie}) to ${target}? It replaces the mission it has.`, "Send mission");
    if (!ok) return;
    try {
      const r = await api.sendMission(target, mid, sortie);
      showStatus(cmdStatus, `Sent ${r.mission}: flight #${r.flight_id}.`, "ok");
      await loadPlanned();
    } catch (e) {
      showStatus(cmdStatus, `Not sent: ${(e as Error).message}`, "error");
    }
  });
  missionSelect.addEventListener("change", () => void loadSorties());

  async function command(cmd: (typeof COMMANDS)[number][0], label: string, what: string): Promise<void> {
    // The vehicle selected now, not whichever is by the time it is confirmed.
    const target = selected;
    if (!target) return;
    const ok = await confirmDialog(`${label} — ${target}`, `${what} ${target}?`, label, cmd === "abort");
    if (!ok) return;
    try {
      const r = await api.command(target, cmd);
      showStatus(cmdStatus, `${label} sent to ${target} (${r.command_id}); waiting for its answer in the events.`, "ok");
    } catch (e) {
      showStatus(cmdStatus, `${label} not sent: ${(e as Error).message}`, "error");
    }
  }

  async function loadMissions(): Promise<void> {
    try {
      const ms = (await api.missions()).filter((x) => x.source === "planner");
      fill(missionSelect, ...ms.map((x) => el("option", { value: x.id }, `#${x.id} ${x.name}`)));
      if (mission) missionSelect.value = String(mission.id);
      await loadSorties();
    } catch {
      /* the list stays empty */
    }
  }

  async function loadSorties(): Promise<void> {
    if (!missionSelect.value) return;
    const sm = await api.mission(Number(missionSelect.value));
    const n = sm.plan.kind === "planned" ? sm.plan.plan.sorties.length : 1;
    fill(sortieSelect, ...Array.from({ length: n }, (_, i) => el("option", { value: i + 1 }, `sortie ${i + 1}`)));
  }

  /** The planned path and rows: the mission of the vehicle's latest flight. */
  async function loadPlanned(): Promise<void> {
    planned?.remove();
    planned = null;
    mission = null;
    storedTrack = [];
    if (!selected) return;
    try {
      const flight = (await api.flights()).find((f) => f.vehicle_id === selected);
      if (!flight || flight.mission_id === null) {
        missionInfo.textContent = "No mission sent to this vehicle from here yet.";
        return;
      }
      mission = await api.mission(flight.mission_id);
      if (!alive) return;
      missionInfo.textContent = `Flight #${flight.id} (${flight.state}): mission #${mission.id} “${mission.name}”.`;
      const g = L.featureGroup();
      const rows = await rowsOfMission(mission);
      if (!alive) return;
      if (rows) {
        rowsLayer(rows.rows).addTo(g);
        m.setReference(rows.origin);
      }
      if (mission.plan.kind === "planned") pathLayer(mission.plan.plan.sorties.flatMap((s) => itemPath(s.items))).addTo(g);
      planned = g.addTo(m.map);
      if (!fitted) {
        fit(m.map, g);
        fitted = true;
      }
      // The stored (1 Hz) track of that flight, then what comes live.
      const t = await api.track(flight.id);
      if (!alive) return;
      storedTrack = t.filter((p) => p.lat_deg !== null && p.lon_deg !== null).map((p) => [p.lat_deg as number, p.lon_deg as number]);
      missionSelect.value = String(mission.id);
    } catch (e) {
      missionInfo.textContent = (e as Error).message;
    }
  }

  function select(id: string): void {
    if (selected === id) return;
    selected = id;
    history.replaceState(null, "", `#/fly/${encodeURIComponent(id)}`);
    fitted = false;
    frameDrawn = -1;
    camera.clear();
    trackLine?.remove();
    trackLine = null;
    void loadPlanned();
    render();
  }

  function renderList(): void {
    const vs = [...live.vehicles.values()];
    if (vs.length === 0) {
      fill(list, el("li", { class: "hint" }, "No vehicle seen yet. Vehicles appear when their agent connects."));
      return;
    }
    fill(list, ...vs.map((v) => {
      const age = heardAge(v);
      const state = stateOf(v);
      return el("li", {},
        el("button", { type: "button", class: `vehicle ${v.id === selected ? "selected" : ""}`, "aria-pressed": String(v.id === selected), "data-vehicle": v.id, "data-state": state, onclick: () => select(v.id) },
          el("span", { class: "swatch", style: `background:${colorOf(v.id)}`, "aria-hidden": "true" }),
          el("span", { class: `dot ${v.alive ? "ok" : "bad"}`, "aria-hidden": "true" }),
          `${v.id} — ${v.alive ? state : "offline"}`,
          age !== null ? el("small", {}, ` heard ${age.toFixed(1)} s ago`) : null));
    }));
  }

  function renderStatus(v: VehicleLive | undefined): void {
    const t = v?.telemetry;
    const pr = v?.progress;
    title.textContent = v ? `Vehicle ${v.id}` : "Vehicle";
    const vs = vehicleState(t ?? null, pr ?? null);
    const row = vs.row;
    const items: [string, string, string][] = t
      ? [
          ["state", "Mission state", (vs.state ?? t.state).replace("_", " ")],
          ["mode", "Mode", t.mode],
          ["armed", "Armed", t.armed ? "yes" : "no"],
          ["battery", "Battery", `${num(t.battery_pct, 0, "%")} ${t.battery_v !== null ? `(${num(t.battery_v, 1, "V")})` : ""}`],
          ["gnss", "GNSS", `${t.gnss_fix !== null ? FIX[t.gnss_fix] ?? `fix ${t.gnss_fix}` : "–"}, ${t.satellites ?? "–"} satellites`],
          ["link", "Link", `autopilot ${t.link.autopilot ? "ok" : "LOST"} (heartbeat ${t.link.heartbeat_age_s.toFixed(1)} s), camera ${t.link.camera ? "ok" : "LOST"}`],
          ["station_link", "To the station", stationLink(v ? links.get(v.id) : undefined)],
          ["row", "Current row", row ? `${row}${pr ? ` (${pr.rows_done}/${pr.rows_total} done)` : ""}` : "–"],
          ["line_lost", "Line", vs.lineLabel],
          ["cross_track", "Cross-track", num(t.cross_track_m, 2, "m")],
          ["correction", "Correction", num(t.correction_m, 2, "m")],
          ["altitude", "Altitude (down)", num(-t.position_ned[2], 1, "m")],
        ]
      : [["state", "State", v ? (v.alive ? "online, no telemetry yet" : "offline") : "select a vehicle"]];
    fill(status, ...items.flatMap(([k, label, val]) => [el("dt", {}, label), el("dd", { "data-status": k, ...(k === "line_lost" ? { "data-line": vs.line } : {}), class: (k === "line_lost" && vs.line === "lost") || (k === "link" && t && !t.link.autopilot) ? "alarm" : "" }, val)]));
    fill(events, ...(v?.events ?? []).slice(-12).reverse().map((e) =>
      el("li", { "data-kind": e.kind }, el("span", { class: "t" }, `${e.time_s.toFixed(1)} s`), ` ${e.kind.replace(/_/g, " ")}: ${e.message}`)));
    const can = !!v?.alive;
    buttons.forEach((b) => (b.disabled = !can || !op));
    sendBtn.disabled = !can || !op || !missionSelect.value;
  }

  /** The vehicle's colour: by its place among the ids, stable as others come. */
  function colorOf(id: string): string {
    const ids = [...live.vehicles.keys()].sort();
    return vehicleColor(ids.indexOf(id) + 1);
  }

  function stateOf(v: VehicleLive): string {
    const vs = vehicleState(v.telemetry ?? null, v.progress ?? null);
    return (vs.state ?? v.telemetry?.state ?? "no telemetry").replace("_", " ");
  }

  /** Every vehicle's marker, state label and live track; a click selects it. */
  function renderFleet(): void {
    for (const v of live.vehicles.values()) {
      const t = v.telemetry;
      if (!t || t.lat_deg === null || t.lon_deg === null) continue;
      const p: [number, number] = [t.lat_deg, t.lon_deg];
      const mine = v.id === selected;
      const color = colorOf(v.id);
      let d = drawn.get(v.id);
      if (!d) {
        const marker = L.circleMarker(p, { radius: 6, color: "#fff", weight: 2, fillColor: color, fillOpacity: 1 })
          .bindTooltip("", { permanent: true, direction: "right", className: "vehicle-label" })
          .on("click", () => select(v.id))
          .addTo(m.map);
        const track = L.polyline([], { color, weight: 1.5, opacity: 0.8 }).addTo(m.map);
        d = { marker, track };
        drawn.set(v.id, d);
      }
      d.marker.setLatLng(p);
      d.marker.setStyle({ radius: mine ? 8 : 5, fillColor: color, fillOpacity: v.alive ? 1 : 0.4 });
      d.marker.setTooltipContent(`${v.id}: ${v.alive ? stateOf(v) : "offline"}`);
      d.marker.getElement()?.setAttribute("data-vehicle", v.id);
      d.marker.getElement()?.setAttribute("data-selected", String(mine));
      // The selected vehicle's track is drawn whole below, stored part included.
      d.track.setLatLngs(mine ? [] : v.track);
      if (!fitted && !planned && !selected) {
        markPlaced(m.map, "vehicle");
        m.map.setView(p, 18);
        fitted = true;
      }
    }
  }

  function renderMap(v: VehicleLive | undefined): void {
    renderFleet();
    const path = storedTrack.concat(v?.track ?? []);
    if (path.length > 1) {
      if (!trackLine) trackLine = L.polyline(path, { color: COLORS.track, weight: 2 }).addTo(m.map);
      else trackLine.setLatLngs(path);
    }
    const t = v?.telemetry;
    if (v && t && t.lat_deg !== null && t.lon_deg !== null) {
      const p: [number, number] = [t.lat_deg, t.lon_deg];
      drawn.get(v.id)?.marker.bringToFront();
      // Heading tick, a fixed length on screen (screen up is north).
      const yaw = (t.attitude_deg[2] * Math.PI) / 180;
      const c = m.map.latLngToLayerPoint(p);
      const tip = m.map.layerPointToLatLng(L.point(c.x + HEADING_TICK_PX * Math.sin(yaw), c.y - HEADING_TICK_PX * Math.cos(yaw)));
      if (!headingLine) headingLine = L.polyline([p, tip], { color: COLORS.vehicle, weight: 3 }).addTo(m.map);
      else headingLine.setLatLngs([p, tip]);
      if (!fitted && !planned) {
        markPlaced(m.map, "vehicle");
        m.map.setView(p, 19);
        fitted = true;
      }
    }
  }

  function render(): void {
    if (!alive) return;
    renderList();
    if (!selected && live.vehicles.size > 0) {
      const first = [...live.vehicles.values()].find((v) => v.alive) ?? [...live.vehicles.values()][0];
      select(first.id);
      return;
    }
    const v = selected ? live.vehicles.get(selected) : undefined;
    renderStatus(v);
    camera.setState(vehicleState(v?.telemetry ?? null, v?.progress ?? null));
    renderMap(v);
    const pts = v?.plot ?? [];
    plots[0].set(pts.map((p) => ({ t: p.t, v: [p.crossTrack] })));
    plots[1].set(pts.map((p) => ({ t: p.t, v: [p.headingError] })));
    plots[2].set(pts.map((p) => ({ t: p.t, v: [p.correction] })));
    if (v?.frame && v.frames !== frameDrawn) {
      frameDrawn = v.frames;
      camera.show(v.frame);
    }
  }

  function scheduleRender(): void {
    if (renderPending) return;
    renderPending = true;
    setTimeout(() => {
      renderPending = false;
      render();
    }, 150);
  }

  async function loadLinks(): Promise<void> {
    try {
      links = new Map((await api.links()).map((l) => [l.vehicle, l]));
    } catch {
      /* shown in the header */
    }
  }
  const linkTimer = window.setInterval(() => void loadLinks(), 2000);
  void loadLinks();

  const offs = [live.on("vehicle", scheduleRender), live.on("frame", scheduleRender)];
  const timer = window.setInterval(scheduleRender, 1000);
  void (async () => {
    try {
      for (const v of await api.vehicles()) {
        const lv = live.vehicle(v.id);
        if (lv.lastHeardMs === null) lv.alive = v.alive;
      }
    } catch {
      /* shown in the header */
    }
    if (selected) void loadPlanned();
    if (op) await loadMissions();
    render();
  })();
  const t = window.setTimeout(() => m.map.invalidateSize(), 50);
  return () => {
    alive = false;
    offs.forEach((f) => f());
    clearInterval(timer);
    clearInterval(linkTimer);
    clearTimeout(t);
    camera.clear();
    m.destroy();
  };
}

/** The station's link to a vehicle: telemetry rate, and what was lost of its telemetry and events. */
function stationLink(l: LinkStats | undefined): string {
  if (!l) return "–";
  const sent = l.telemetry.received + l.telemetry.lost;
  const pct = sent > 0 ? (100 * l.telemetry.lost) / sent : 0;
  const dropped = l.over_budget > 0 ? `, ${l.over_budget} over its rate budget` : "";
  return `telemetry ${l.telemetry_hz.toFixed(1)} Hz, ${l.telemetry.lost} lost (${pct.toFixed(1)} %), ${l.events.lost} events lost${dropped}`;
}


// The Flights page: the list of flights and, for one, its report: the
// flown path over the Rows, the CrossTrack estimate per row (RMS, line-lost
// time, a plot), the corrections applied and the events; downloadable as
// JSON (report + track) and GeoJSON (the path).

import L from "leaflet";
import { api, rowsOfMission } from "../api";
import { download, el, fill, num, when } from "../dom";
import { COLORS, createMap, fit, rowsLayer } from "../map";
import { TimePlot } from "../plot";
import type { FlightReport, FlightRow, TrackPoint } from "../types";

export function mount(root: HTMLElement, arg?: string): () => void {
  let alive = true;
  let layer: L.FeatureGroup | null = null;
  const listBody = el("tbody");
  const report = el("div", { class: "report", id: "report" }, el("p", { class: "hint" }, "Choose a flight."));
  const mapEl = el("div", { class: "map", "aria-label": "map of the flight" });
  root.append(el("div", { class: "layout flights" },
    el("aside", { class: "sidebar wide" },
      el("section", { class: "panel" }, el("h2", {}, "Flights"),
        el("div", { class: "table-wrap" },
          el("table", { class: "flights-list" },
            el("thead", {}, el("tr", {}, ...["#", "Vehicle", "Mission", "Started", "Ended", "State", ""].map((h) => el("th", { scope: "col" }, h)))),
            listBody))),
      el("section", { class: "panel" }, report)),
    mapEl));
  const m = createMap(mapEl);

  async function loadList(): Promise<FlightRow[]> {
    let fs: FlightRow[] = [];
    try {
      fs = await api.flights();
    } catch (e) {
      fill(listBody, el("tr", {}, el("td", { colspan: 7 }, (e as Error).message)));
      return [];
    }
    if (fs.length === 0) fill(listBody, el("tr", {}, el("td", { colspan: 7, class: "hint" }, "No flight yet: a flight opens when a mission is sent to a vehicle.")));
    else fill(listBody, ...fs.map((f) =>
      el("tr", { "data-flight": f.id, class: String(f.id) === arg ? "selected" : "" },
        el("th", { scope: "row" }, String(f.id)),
        el("td", {}, f.vehicle_id),
        el("td", {}, f.mission_id !== null ? `#${f.mission_id}` : "–"),
        el("td", {}, when(f.started_at)),
        el("td", {}, when(f.ended_at)),
        el("td", {}, f.state),
        el("td", {}, el("a", { href: `#/flights/${f.id}`, class: "button small secondary" }, "Report")))));
    return fs;
  }

  async function loadReport(f: FlightRow): Promise<void> {
    let rep: FlightReport, track: TrackPoint[];
    try {
      [rep, track] = await Promise.all([api.report(f.id), api.track(f.id)]);
    } catch (e) {
      fill(report, el("p", { class: "status-line error" }, (e as Error).message));
      return;
    }
    if (!alive) return;
    // Map: rows of the mission, then the path.
    layer?.remove();
    const g = L.featureGroup();
    if (f.mission_id !== null) {
      try {
        const rows = await rowsOfMission(await api.mission(f.mission_id));
        if (rows) {
          rowsLayer(rows.rows).addTo(g);
          m.setReference(rows.origin);
        }
      } catch {
        /* the path alone */
      }
      if (!alive) return;
    }
    const path = track.filter((p) => p.lat_deg !== null && p.lon_deg !== null).map((p) => [p.lat_deg, p.lon_deg] as [number, number]);
    if (path.length > 1) L.polyline(path, { color: COLORS.track, weight: 2.5 }).addTo(g);
    track.filter((p) => p.line_lost && p.lat_deg !== null).forEach((p) =>
      L.circleMarker([p.lat_deg as number, p.lon_deg as number], { radius: 3, color: COLORS.vehicle }).bindTooltip(`line lost at ${p.time_s.toFixed(0)} s`).addTo(g));
    layer = g.addTo(m.map);
    fit(m.map, g);

    const plotCanvas = el("canvas", { class: "plot tall", id: "report-plot" });
    const span = track.length > 1 ? track[track.length - 1].time_s - track[0].time_s : 60;
    const plot = new TimePlot(plotCanvas, [{ name: "cross-track", unit: "m", color: "#1565c0" }], Math.max(span, 10));
    const geojson = {
      type: "FeatureCollection",
      features: [
        { type: "Feature", properties: { flight_id: f.id, vehicle: f.vehicle_id, mission_id: f.mission_id }, geometry: { type: "LineString", coordinates: track.filter((p) => p.lon_deg !== null).map((p) => [p.lon_deg, p.lat_deg, p.alt_m]) } },
        ...track.filter((p) => p.lon_deg !== null).map((p) => ({ type: "Feature", properties: { time_s: p.time_s, row_id: p.row_id, cross_track_m: p.cross_track_m, line_lost: p.line_lost }, geometry: { type: "Point", coordinates: [p.lon_deg, p.lat_deg, p.alt_m] } })),
      ],
    };
    const events = rep.events ?? rep.corrections.map((c) => ({ ...c, kind: "correction_applied" }));
    fill(report,
      el("h2", {}, `Flight #${f.id} — ${f.vehicle_id}`),
      el("p", { class: "hint" }, `Mission ${f.mission_id !== null ? "#" + f.mission_id : "–"}, ${when(f.started_at)} to ${when(f.ended_at)}, ${f.state}. ${track.length} track points; line lost ${num(rep.line_lost_s, 0, "s")} in all.`),
      el("div", { class: "buttons" },
        el("button", { type: "button", class: "secondary", "data-download": "json", onclick: () => download(`flight-${f.id}-report.json`, JSON.stringify({ flight: f, report: rep, track }, null, 2)) }, "Download report (JSON)"),
        el("button", { type: "button", class: "secondary", "data-download": "geojson", onclick: () => download(`flight-${f.id}-track.geojson`, JSON.stringify(geojson), "application/geo+json") }, "Download track (GeoJSON)")),
      el("h3", {}, "Cross-track per row"),
      el("div", { class: "table-wrap" },
        el("table", { class: "report-rows" },
          el("thead", {}, el("tr", {}, ...["Row", "RMS", "Max |x|", "Samples", "Line lost"].map((h) => el("th", { scope: "col" }, h)))),
          el("tbody", {}, ...(rep.rows.length ? rep.rows.map((r) =>
            el("tr", { "data-row": r.row_id },
              el("th", { scope: "row" }, r.row_id),
              el("td", {}, num(r.cross_track_rms_m, 2, "m")),
              el("td", {}, num(r.cross_track.reduce((a, p) => Math.max(a, Math.abs(p[1])), 0), 2, "m")),
              el("td", {}, String(r.cross_track.length)),
              el("td", {}, num(r.line_lost_s, 0, "s")))) : [el("tr", {}, el("td", { colspan: 5, class: "hint" }, "No row flown."))])))),
      el("figure", {}, plotCanvas, el("figcaption", {}, "Cross-track estimate over the flight, m")),
      el("h3", {}, "Corrections applied"),
      rep.corrections.length
        ? el("ul", { class: "corrections-list" }, ...rep.corrections.map((c) => el("li", {}, `${c.time_s.toFixed(1)} s: ${c.message}${c.ref_id ? ` (${c.ref_id})` : ""}`)))
        : el("p", { class: "hint" }, "None."),
      el("h3", {}, "Events"),
      events.length
        ? el("ol", { class: "events" }, ...events.map((e) => el("li", { "data-kind": e.kind }, el("span", { class: "t" }, `${e.time_s.toFixed(1)} s`), ` ${e.kind.replace(/_/g, " ")}: ${e.message}`)))
        : el("p", { class: "hint" }, "None recorded."));
    // Rows flown in turn: a gap (null) between two rows.
    const pts: { t: number; v: (number | null)[] }[] = [];
    let lastRow: string | null = null;
    for (const p of track) {
      if (p.row_id !== lastRow && pts.length) pts.push({ t: p.time_s, v: [null] });
      lastRow = p.row_id;
      pts.push({ t: p.time_s, v: [p.row_id ? p.cross_track_m : null] });
    }
    plot.set(pts);
  }

  void (async () => {
    const fs = await loadList();
    const f = fs.find((x) => String(x.id) === arg);
    if (f) await loadReport(f);
  })();
  const t = window.setTimeout(() => m.map.invalidateSize(), 50);
  return () => {
    alive = false;
    clearTimeout(t);
    m.destroy();
  };
}

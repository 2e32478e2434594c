// The Leaflet map used by every page: the ground station's imagery when it
// has any (its tile source, fetched and cached by the server, under the
// imported orthophotos, with a layer switch), else a base layer from this
// browser's settings, else a plain background with a metric grid drawn by
// MetricGrid; a default view (the plant when a page shows one, else a
// vehicle's position, else the station's home); helpers to draw a plant's
// Rows, a mission path and a vehicle.

import L from "leaflet";
import "leaflet/dist/leaflet.css";
import { escapeHtml, imagery, onImageryChange, type ImageryInfo } from "./imagery";
import { live } from "./live";
import { loadSettings } from "./settings";
import type { GeoPoint, RowOnMap } from "./types";

/** Grid spacings, metres: the smallest that leaves >= 60 px between lines is used. */
const SPACINGS = [1, 5, 10, 50, 100, 500, 1000, 5000, 10000, 50000];

/** Widest view with a grid, metres across: beyond, a flat metric frame
 * about one point means nothing (and the map says to zoom in). */
const GRID_MAX_SPAN_M = 200_000;

/** A metric grid (lines of constant north and east about an origin) drawn on
 * a canvas that covers the map, redrawn as the map moves. */
export class MetricGrid extends L.Layer {
  private canvas: HTMLCanvasElement | null = null;
  private origin: L.LatLng | null = null;
  spacing = 0;

  setOrigin(lat: number, lon: number): void {
    this.origin = L.latLng(lat, lon);
    this.redraw();
  }

  onAdd(map: L.Map): this {
    this.canvas = L.DomUtil.create("canvas", "metric-grid") as HTMLCanvasElement;
    this.canvas.setAttribute("aria-hidden", "true");
    map.getContainer().appendChild(this.canvas);
    map.on("move zoom resize viewreset", this.redraw, this);
    this.redraw();
    return this;
  }

  onRemove(map: L.Map): this {
    map.off("move zoom resize viewreset", this.redraw, this);
    this.canvas?.remove();
    this.canvas = null;
    return this;
  }

  redraw(): void {
    const map = this._map as L.Map | undefined;
    const c = this.canvas;
    if (!map || !c) return;
    const size = map.getSize();
    const dpr = window.devicePixelRatio || 1;
    if (c.width !== size.x * dpr || c.height !== size.y * dpr) {
      c.width = size.x * dpr;
      c.height = size.y * dpr;
      c.style.width = `${size.x}px`;
      c.style.height = `${size.y}px`;
    }
    const g = c.getContext("2d");
    if (!g) return;
    g.setTransform(dpr, 0, 0, dpr, 0, 0);
    g.clearRect(0, 0, size.x, size.y);
    const o = this.origin ?? map.getCenter();
    // Metres per degree about the origin (flat over a plant), as the
    // map's own CRS measures them.
    const mLat = map.distance([o.lat - 0.005, o.lng], [o.lat + 0.005, o.lng]) / 0.01;
    const mLon = map.distance([o.lat, o.lng - 0.005], [o.lat, o.lng + 0.005]) / 0.01;
    const b = map.getBounds();
    const mpp = ((b.getEast() - b.getWest()) * mLon) / Math.max(size.x, 1);
    g.font = "11px system-ui, sans-serif";
    if (mpp * size.x > GRID_MAX_SPAN_M) {
      this.spacing = 0;
      c.dataset.spacing = "0";
      g.fillStyle = "rgba(30,40,60,0.9)";
      g.fillText("zoom in for the metric grid", 70, size.y - 6);
      return;
    }
    const step = SPACINGS.find((s) => s / mpp >= 60) ?? SPACINGS[SPACINGS.length - 1];
    this.spacing = step;
    c.dataset.spacing = String(step);
    const nMin = Math.floor(((b.getSouth() - o.lat) * mLat) / step) * step;
    const nMax = Math.ceil(((b.getNorth() - o.lat) * mLat) / step) * step;
    const eMin = Math.floor(((b.getWest() - o.lng) * mLon) / step) * step;
    const eMax = Math.ceil(((b.getEast() - o.lng) * mLon) / step) * step;
    if ((nMax - nMin) / step > 400 || (eMax - eMin) / step > 400) return;
    g.lineWidth = 1;
    // Labels are placed only where they do not touch the last one drawn
    // (lines of constant north are not evenly spaced on the screen far
    // from the origin): a label is never drawn over another.
    // Each label's extent along its axis (screen pixels: up the left edge
    // for northings, along the top for eastings); `c.dataset.labels` lists
    // them for the tests.
    const lastEnd: Record<"n" | "e", number> = { n: -Infinity, e: -Infinity };
    c.dataset.labels = "";
    const label = (axis: "n" | "e", text: string, x: number, y: number, from: number, to: number) => {
      if (from < lastEnd[axis] + 4) return;
      lastEnd[axis] = to;
      g.fillText(text, x, y);
      c.dataset.labels += `${axis}:${Math.round(from)},${Math.round(to)};`;
    };
    // Northing labels go down the left edge, bottom to top.
    for (let n = nMin; n <= nMax; n += step) {
      const y = map.latLngToContainerPoint([o.lat + n / mLat, o.lng]).y;
      const major = Math.round(n / step) % 5 === 0;
      g.strokeStyle = n === 0 ? "rgba(40,60,90,0.8)" : major ? "rgba(40,60,90,0.35)" : "rgba(40,60,90,0.15)";
      g.beginPath();
      g.moveTo(0, Math.round(y) + 0.5);
      g.lineTo(size.x, Math.round(y) + 0.5);
      g.stroke();
      g.fillStyle = "rgba(30,40,60,0.75)";
      // The text sits above its line: 11 px up from 3 px above it.
      if (y > 18 && y < size.y - 18) label("n", `${n >= 0 ? "N" : "S"} ${Math.abs(n)} m`, 4, y - 3, -y + 2, -y + 15);
    }
    for (let e = eMin; e <= eMax; e += step) {
      const x = map.latLngToContainerPoint([o.lat, o.lng + e / mLon]).x;
      const major = Math.round(e / step) % 5 === 0;
      g.strokeStyle = e === 0 ? "rgba(40,60,90,0.8)" : major ? "rgba(40,60,90,0.35)" : "rgba(40,60,90,0.15)";
      g.beginPath();
      g.moveTo(Math.round(x) + 0.5, 0);
      g.lineTo(Math.round(x) + 0.5, size.y);
      g.stroke();
      g.fillStyle = "rgba(30,40,60,0.75)";
      const text = `${e >= 0 ? "E" : "W"} ${Math.abs(e)} m`;
      if (x > 60 && x < size.x - 60) label("e", text, x + 3, 12, x + 3, x + 3 + g.measureText(text).width);
    }
    g.fillStyle = "rgba(30,40,60,0.9)";
    g.fillText(`grid ${step} m`, 70, size.y - 6);
  }
}

export interface RowPilotMap {
  map: L.Map;
  grid: MetricGrid | null;
  /** Centres the grid on a plant's reference point. */
  setReference(origin: GeoPoint): void;
  destroy(): void;
}

/** Maps whose view a page has set (a plant or a vehicle shown): the
 * default view no longer applies. */
const placed = new WeakSet<L.Map>();

export function markPlaced(map: L.Map, what = "placed"): void {
  placed.add(map);
  const el = map.getContainer();
  el.dataset.view = what;
  // The map now shows something: the "nothing to show" hint goes.
  const hint = el.querySelector<HTMLElement>(".map-hint");
  if (hint) hint.hidden = true;
}

/** The view of a map no page has placed: a vehicle's position, else the
 * station's home; else the world, saying how to get a better one. */
function defaultView(map: L.Map, info: ImageryInfo | null, hint: HTMLElement): void {
  if (placed.has(map)) {
    hint.hidden = true;
    return;
  }
  const v = [...live.vehicles.values()].find((x) => x.telemetry?.lat_deg != null && x.telemetry?.lon_deg != null);
  const el = map.getContainer();
  if (v?.telemetry) {
    map.setView([v.telemetry.lat_deg as number, v.telemetry.lon_deg as number], 18);
    el.dataset.view = "vehicle";
    hint.hidden = true;
  } else if (info?.home) {
    map.setView([info.home.lat_deg, info.home.lon_deg], info.home.zoom);
    el.dataset.view = "home";
    hint.hidden = true;
  } else {
    el.dataset.view = "world";
    hint.hidden = false;
  }
}

/** The station's imagery on a map: its tile source (with its attribution)
 * under the orthophotos, and a switch between them (none when it has
 * neither); what to remove to take it off again. */
function addImagery(map: L.Map, info: ImageryInfo): { layers: L.Layer[]; control: L.Control | null } {
  const layers: L.Layer[] = [];
  const control = L.control.layers(undefined, undefined, { position: "topright", collapsed: false });
  if (info.source) {
    const src = info.source;
    const t = L.tileLayer(`${src.tiles}?fallback=blank`, {
      minZoom: 0,
      maxZoom: 23,
      minNativeZoom: src.min_zoom,
      maxNativeZoom: src.max_zoom,
      attribution: escapeHtml(src.attribution),
      className: "imagery-source",
    }).addTo(map);
    control.addOverlay(t, "Imagery");
    layers.push(t);
  }
  for (const o of info.orthophotos) {
    const b = L.latLngBounds([o.bounds.south, o.bounds.west], [o.bounds.north, o.bounds.east]);
    const t = L.tileLayer(`${o.tiles}?fallback=blank`, {
      maxZoom: 23,
      minNativeZoom: o.min_zoom,
      maxNativeZoom: o.max_zoom,
      bounds: b,
      attribution: escapeHtml(`Orthophoto “${o.name}”`),
      className: `imagery-ortho ortho-${o.id}`,
    }).addTo(map);
    control.addOverlay(t, escapeHtml(`Orthophoto: ${o.name}`));
    layers.push(t);
  }
  if (layers.length === 0) return { layers, control: null };
  control.addTo(map);
  return { layers, control };
}

export function createMap(el: HTMLElement): RowPilotMap {
  const s = loadSettings();
  const map = L.map(el, { zoomControl: false, maxZoom: 23, minZoom: 2, zoomSnap: 0.25, keyboard: true, attributionControl: true });
  map.attributionControl.setPrefix(false);
  map.setView([30, 0], 2);
  const hint = L.DomUtil.create("div", "map-hint", el);
  hint.setAttribute("role", "note");
  hint.textContent = "No plant, vehicle or home position to show: import or create a plant, or set [map] home in the station file.";
  hint.hidden = true;
  let grid: MetricGrid | null = null;
  let own: { layers: L.Layer[]; control: L.Control | null } = { layers: [], control: null };
  let alive = true;
  const showGrid = (on: boolean) => {
    el.classList.toggle("no-base-layer", on);
    if (on && !grid) {
      grid = new MetricGrid();
      grid.addTo(map);
    } else if (!on && grid) {
      grid.remove();
      grid = null;
    }
    api.grid = grid;
  };
  let local: L.TileLayer | null = null;
  if (s.baseLayerUrl) {
    local = L.tileLayer(s.baseLayerUrl, { maxZoom: 23, maxNativeZoom: s.baseLayerMaxZoom, attribution: escapeHtml(s.baseLayerAttribution) }).addTo(map);
  }
  const load = async () => {
    let info: ImageryInfo | null = null;
    try {
      info = await imagery();
    } catch {
      // The map still works without the station's imagery.
    }
    if (!alive) return;
    own.layers.forEach((l) => map.removeLayer(l));
    own.control?.remove();
    own = info ? addImagery(map, info) : { layers: [], control: null };
    el.dataset.imagery = info?.source ? "source" : "none";
    el.dataset.orthophotos = String(info?.orthophotos.length ?? 0);
    showGrid(!local && !info?.source);
    if (api.origin) grid?.setOrigin(api.origin.lat_deg, api.origin.lon_deg);
    defaultView(map, info, hint);
    el.dataset.ready = "true";
  };
  // Leaflet finishes an animated zoom 250 ms after it starts, on a timer
  // that its `remove` does not cancel: a map removed meanwhile would then
  // move panes it no longer has. So a map is removed once its zoom is done.
  let zooming = false;
  map.on("zoomanim", () => (zooming = true));
  map.on("zoomend", () => (zooming = false));
  L.control.zoom({ position: "topright" }).addTo(map);
  L.control.scale({ metric: true, imperial: false, position: "bottomright" }).addTo(map);
  const off = onImageryChange(() => void load());
  const api: RowPilotMap & { origin: GeoPoint | null } = {
    map,
    grid,
    origin: null,
    setReference(origin) {
      api.origin = origin;
      markPlaced(map, "plant");
      hint.hidden = true;
      grid?.setOrigin(origin.lat_deg, origin.lon_deg);
    },
    destroy() {
      alive = false;
      off();
      if (zooming) map.once("zoomend", () => map.remove());
      else map.remove();
    },
  };
  showGrid(!local);
  void load();
  return api;
}

export const COLORS = {
  row: "#2f6fb0",
  rowSelected: "#e07b00",
  corrected: "#1f9d55",
  path: "#c2185b",
  track: "#6a1b9a",
  vehicle: "#d32f2f",
};

/** The colour of vehicle `v` (1-based) of a fleet: distinct for the first ten. */
export function vehicleColor(v: number): string {
  const palette = ["#c2185b", "#1565c0", "#2e7d32", "#ef6c00", "#6a1b9a", "#00838f", "#5d4037", "#283593", "#9e9d24", "#ad1457"];
  return palette[(((v - 1) % palette.length) + palette.length) % palette.length];
}

/** Draws Rows as footprints (the outlines the server gives) with their ids;
 * returns the layer group. Each footprint's path carries its row's id
 * (`data-row`). */
export function rowsLayer(
  rows: RowOnMap[],
  opts: { color?: string; dashed?: boolean; selected?: string | null; onSelect?: (id: string) => void; labels?: boolean } = {},
): L.FeatureGroup {
  const group = L.featureGroup();
  for (const r of rows) {
    const sel = opts.selected === r.id;
    const color = sel ? COLORS.rowSelected : opts.color ?? COLORS.row;
    const poly = L.polygon(r.outline.map((p) => [p.lat_deg, p.lon_deg] as [number, number]), {
      color,
      weight: sel ? 3 : 1.5,
      fillOpacity: opts.dashed ? 0.05 : 0.25,
      dashArray: opts.dashed ? "6 4" : undefined,
    });
    if (opts.labels !== false) poly.bindTooltip(r.id, { permanent: rows.length <= 40, direction: "center", className: "row-label" });
    if (opts.onSelect) poly.on("click", () => opts.onSelect?.(r.id));
    poly.on("add", () => poly.getElement()?.setAttribute("data-row", r.id));
    poly.addTo(group);
  }
  return group;
}

export function pathLayer(path: [number, number][], color = COLORS.path): L.FeatureGroup {
  const g = L.featureGroup();
  if (path.length === 0) return g;
  L.polyline(path, { color, weight: 2.5, opacity: 0.9 }).addTo(g);
  path.forEach((p, i) => L.circleMarker(p, { radius: 3, color, weight: 1, fillOpacity: 1 }).bindTooltip(`waypoint ${i + 1}`).addTo(g));
  return g;
}

/** Fits the map to a layer (when it has bounds). */
export function fit(map: L.Map, layer: L.FeatureGroup): void {
  const b = layer.getBounds();
  if (b.isValid()) {
    if (!placed.has(map)) markPlaced(map, "fit");
    map.fitBounds(b, { padding: [24, 24], maxZoom: 21 });
  }
}

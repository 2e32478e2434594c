// The Leaflet map used by every page: a base layer from the settings when
// one is set (satellite tiles where there is internet), else a plain
// background with a metric grid drawn by MetricGrid; helpers to draw a
// plant's Rows, a mission path and a vehicle.

import L from "leaflet";
import "leaflet/dist/leaflet.css";
import { LocalFrame, rowPolygon } from "./geodesy";
import { loadSettings } from "./settings";
import type { GeoPoint, Row } from "./types";

/** Grid spacings, metres: the smallest that leaves >= 60 px between lines is used. */
const SPACINGS = [1, 5, 10, 50, 100, 500, 1000, 5000, 10000, 50000];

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
    // Metres per degree about the origin (flat plant scale).
    const mLat = 111_132.92 - 559.82 * Math.cos((2 * o.lat * Math.PI) / 180);
    const mLon = 111_412.84 * Math.cos((o.lat * Math.PI) / 180);
    const b = map.getBounds();
    const mpp = ((b.getEast() - b.getWest()) * mLon) / Math.max(size.x, 1);
    const step = SPACINGS.find((s) => s / mpp >= 60) ?? SPACINGS[SPACINGS.length - 1];
    this.spacing = step;
    c.dataset.spacing = String(step);
    const nMin = Math.floor(((b.getSouth() - o.lat) * mLat) / step) * step;
    const nMax = Math.ceil(((b.getNorth() - o.lat) * mLat) / step) * step;
    const eMin = Math.floor(((b.getWest() - o.lng) * mLon) / step) * step;
    const eMax = Math.ceil(((b.getEast() - o.lng) * mLon) / step) * step;
    if ((nMax - nMin) / step > 400 || (eMax - eMin) / step > 400) return;
    g.font = "11px system-ui, sans-serif";
    g.lineWidth = 1;
    for (let n = nMin; n <= nMax; n += step) {
      const y = map.latLngToContainerPoint([o.lat + n / mLat, o.lng]).y;
      const major = Math.round(n / step) % 5 === 0;
      g.strokeStyle = n === 0 ? "rgba(40,60,90,0.8)" : major ? "rgba(40,60,90,0.35)" : "rgba(40,60,90,0.15)";
      g.beginPath();
      g.moveTo(0, Math.round(y) + 0.5);
      g.lineTo(size.x, Math.round(y) + 0.5);
      g.stroke();
      g.fillStyle = "rgba(30,40,60,0.75)";
      g.fillText(`${n >= 0 ? "N" : "S"} ${Math.abs(n)} m`, 4, y - 3);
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
      g.fillText(`${e >= 0 ? "E" : "W"} ${Math.abs(e)} m`, x + 3, 12);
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

export function createMap(el: HTMLElement): RowPilotMap {
  const s = loadSettings();
  const map = L.map(el, { zoomControl: false, maxZoom: 23, minZoom: 2, zoomSnap: 0.25, keyboard: true, attributionControl: !!s.baseLayerUrl });
  map.setView([45.0, 9.0], 3);
  let grid: MetricGrid | null = null;
  if (s.baseLayerUrl) {
    L.tileLayer(s.baseLayerUrl, { maxZoom: 23, maxNativeZoom: s.baseLayerMaxZoom, attribution: s.baseLayerAttribution }).addTo(map);
  } else {
    el.classList.add("no-base-layer");
    grid = new MetricGrid();
    grid.addTo(map);
  }
  L.control.zoom({ position: "topright" }).addTo(map);
  L.control.scale({ metric: true, imperial: false, position: "bottomright" }).addTo(map);
  return {
    map,
    grid,
    setReference(origin) {
      grid?.setOrigin(origin.lat_deg, origin.lon_deg);
    },
    destroy() {
      map.remove();
    },
  };
}

export const COLORS = {
  row: "#2f6fb0",
  rowSelected: "#e07b00",
  corrected: "#1f9d55",
  path: "#c2185b",
  track: "#6a1b9a",
  vehicle: "#d32f2f",
};

/** Draws Rows as footprints with their ids; returns the layer group. */
export function rowsLayer(
  origin: GeoPoint,
  rows: Row[],
  opts: { color?: string; dashed?: boolean; selected?: string | null; onSelect?: (id: string) => void; labels?: boolean } = {},
): L.FeatureGroup {
  const frame = new LocalFrame(origin);
  const group = L.featureGroup();
  for (const r of rows) {
    const sel = opts.selected === r.id;
    const color = sel ? COLORS.rowSelected : opts.color ?? COLORS.row;
    const poly = L.polygon(rowPolygon(frame, r), {
      color,
      weight: sel ? 3 : 1.5,
      fillOpacity: opts.dashed ? 0.05 : 0.25,
      dashArray: opts.dashed ? "6 4" : undefined,
    });
    if (opts.labels !== false) poly.bindTooltip(r.id, { permanent: rows.length <= 40, direction: "center", className: "row-label" });
    if (opts.onSelect) poly.on("click", () => opts.onSelect?.(r.id));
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
  if (b.isValid()) map.fitBounds(b, { padding: [24, 24], maxZoom: 21 });
}

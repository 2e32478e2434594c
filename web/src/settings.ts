// The operator's local settings, kept in this browser (localStorage): the
// map's base layer URL (empty: no tiles, a plain background with a metric
// grid, for plants without internet) and the live plots' time window.

export interface Settings {
  /** An XYZ tile URL template, e.g. https://tiles.example/{z}/{x}/{y}.jpg; "" for none. */
  baseLayerUrl: string;
  baseLayerAttribution: string;
  /** Highest zoom the tile source has (Leaflet scales tiles above it). */
  baseLayerMaxZoom: number;
  /** Seconds of history in the Fly page's plots. */
  plotWindowS: number;
}

const KEY = "rowpilot.settings";
const DEFAULTS: Settings = { baseLayerUrl: "", baseLayerAttribution: "", baseLayerMaxZoom: 19, plotWindowS: 180 };

export function loadSettings(): Settings {
  try {
    const raw = localStorage.getItem(KEY);
    return { ...DEFAULTS, ...(raw ? (JSON.parse(raw) as Partial<Settings>) : {}) };
  } catch {
    return { ...DEFAULTS };
  }
}

export function saveSettings(s: Settings): void {
  localStorage.setItem(KEY, JSON.stringify(s));
}

// The ground station's map imagery (GET /api/imagery): the tile source it
// fetches and caches (none when not configured), the home view, the
// imported orthophotos; and the calls that change it (cache a plant,
// import or delete an orthophoto). Pages share one copy, refreshed after a
// change.

import { ApiError } from "./api";
import type { CacheJob, ImagerySummary as ImageryInfo, Orthophoto, OrthophotoDeleted } from "./types";

export type { CacheJob, ImageryInfo, Orthophoto };

async function call<T>(method: string, path: string, body?: BodyInit, contentType?: string): Promise<T> {
  let resp: Response;
  try {
    resp = await fetch(path, {
      method,
      credentials: "same-origin",
      headers: { Accept: "application/json", ...(contentType ? { "Content-Type": contentType } : {}) },
      body,
    });
  } catch (e) {
    throw new ApiError(0, `the ground station did not answer (${(e as Error).message})`);
  }
  const json = (await resp.json().catch(() => null)) as (T & { error?: string; field?: string }) | null;
  if (!resp.ok) throw new ApiError(resp.status, json?.error ?? `${resp.status} ${resp.statusText}`, json?.field);
  return json as T;
}

let info: Promise<ImageryInfo> | null = null;
const listeners = new Set<() => void>();

/** The imagery, fetched once per change. */
export function imagery(): Promise<ImageryInfo> {
  if (!info) {
    info = call<ImageryInfo>("GET", "/api/imagery");
    // A failed fetch is asked again next time.
    info.catch(() => {
      info = null;
    });
  }
  return info;
}

/** Fetches the imagery again and tells the maps. */
export function refreshImagery(): void {
  info = null;
  for (const f of listeners) f();
}

export function onImageryChange(f: () => void): () => void {
  listeners.add(f);
  return () => listeners.delete(f);
}

export const imageryApi = {
  cachePlant: (plant_id: number) => call<CacheJob>("POST", "/api/imagery/cache", JSON.stringify({ plant_id }), "application/json"),
  cacheJob: (id: number) => call<CacheJob>("GET", `/api/imagery/cache/${id}`),
  importOrthophoto: (file: Blob, name: string) =>
    call<Orthophoto>("POST", `/api/imagery/orthophotos?name=${encodeURIComponent(name)}`, file, "image/tiff"),
  deleteOrthophoto: (id: number) => call<OrthophotoDeleted>("DELETE", `/api/imagery/orthophotos/${id}`),
};

/** Text as HTML text (Leaflet shows attributions as HTML). */
export function escapeHtml(s: string): string {
  return s.replace(/[&<>"']/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;" })[c] as string);
}

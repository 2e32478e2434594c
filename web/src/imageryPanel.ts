// The Plan page's Imagery panel: what the map shows under the rows (the
// station's tile source and how much of it is cached, the orthophotos),
// "Cache this plant" with its progress, and the orthophoto import (a
// GeoTIFF in EPSG:4326 or a WGS 84 UTM zone) and delete.

import { el, field, fill, showStatus, statusLine } from "./dom";
import { imagery, imageryApi, refreshImagery, type CacheJob, type ImageryInfo } from "./imagery";
import { canOperate } from "./session";

export interface ImageryPanel {
  root: HTMLElement;
  /** The plant the map shows (what "Cache this plant" fetches). */
  setPlant(id: number | null): void;
  destroy(): void;
}

export function imageryPanel(): ImageryPanel {
  const op = canOperate();
  let plantId: number | null = null;
  let info: ImageryInfo | null = null;
  let poll: number | undefined;
  let alive = true;

  const sourceInfo = el("p", { class: "hint", "data-imagery": "source" });
  const cacheButton = el("button", { type: "button", class: "secondary op-only", disabled: true }, "Cache this plant");
  const progress = el("progress", { class: "progress", max: 1, value: 0, hidden: true, "aria-label": "tiles cached" });
  const cacheStatus = statusLine();
  const orthoList = el("ul", { class: "orthophotos", "aria-label": "orthophotos" });
  const file = el("input", { type: "file", accept: ".tif,.tiff,image/tiff" });
  const name = el("input", { type: "text", placeholder: "from the file" });
  const orthoStatus = statusLine();
  const orthoForm = el("form", { class: "ortho op-only" },
    el("h3", {}, "Import an orthophoto"),
    field("GeoTIFF", file, "EPSG:4326 or a WGS 84 UTM zone, e.g. OpenDroneMap's odm_orthophoto.tif."),
    field("Orthophoto name", name),
    el("button", { type: "submit", class: "primary" }, "Import orthophoto"),
    orthoStatus);
  const root = el("section", { class: "panel imagery-panel" },
    el("h2", {}, "Imagery"),
    sourceInfo,
    el("div", { class: "buttons" }, cacheButton),
    progress,
    cacheStatus,
    el("h3", {}, "Orthophotos"),
    orthoList,
    orthoForm);
  if (!op) root.querySelectorAll(".op-only").forEach((e) => e.remove());

  function render(): void {
    const src = info?.source;
    sourceInfo.textContent = src
      ? `Tiles from the ground station: ${src.attribution} (zoom ${src.min_zoom}–${src.max_zoom}); ${info?.cached_tiles ?? 0} tiles cached for use offline.`
      : "No tile source is configured on the ground station (its station file's [imagery] table): the map shows a metric grid and the orthophotos.";
    cacheButton.disabled = !src || plantId === null || poll !== undefined;
    const orthos = info?.orthophotos ?? [];
    if (orthos.length === 0) {
      fill(orthoList, el("li", { class: "hint" }, "None imported."));
    } else {
      fill(orthoList, ...orthos.map((o) =>
        el("li", { "data-ortho": o.id },
          `${o.name} (${o.crs}, ${o.width_px}×${o.height_px} px, zoom ${o.min_zoom}–${o.max_zoom}) `,
          op ? el("button", { type: "button", class: "small danger", "aria-label": `delete orthophoto ${o.name}`, onclick: () => void remove(o.id) }, "Delete") : null)));
    }
  }

  async function load(): Promise<void> {
    try {
      info = await imagery();
    } catch (e) {
      showStatus(cacheStatus, (e as Error).message, "error");
    }
    if (alive) render();
  }

  function showJob(j: CacheJob): void {
    progress.hidden = false;
    progress.max = Math.max(j.total, 1);
    progress.value = j.done;
    const counts = `${j.done} / ${j.total} tiles (zoom ${j.min_zoom}–${j.max_zoom}): ${j.fetched} fetched, ${j.already_cached} already cached${j.failed ? `, ${j.failed} failed` : ""}`;
    if (j.state === "running") showStatus(cacheStatus, `Caching… ${counts}.`);
    else if (j.state === "done") showStatus(cacheStatus, `Plant cached: ${counts}.`, "ok");
    else showStatus(cacheStatus, `Caching ${j.state === "failed" ? "failed" : "incomplete"}: ${counts}. ${j.last_error ?? ""}`, "error");
  }

  async function cachePlant(): Promise<void> {
    if (plantId === null) return;
    cacheButton.disabled = true;
    let job: CacheJob;
    try {
      job = await imageryApi.cachePlant(plantId);
    } catch (e) {
      showStatus(cacheStatus, `Not cached: ${(e as Error).message}`, "error");
      render();
      return;
    }
    showJob(job);
    const tick = async () => {
      if (!alive) return;
      try {
        job = await imageryApi.cacheJob(job.id);
      } catch (e) {
        showStatus(cacheStatus, (e as Error).message, "error");
      }
      showJob(job);
      if (job.state === "running") {
        poll = window.setTimeout(() => void tick(), 500);
      } else {
        poll = undefined;
        refreshImagery();
        await load();
      }
    };
    poll = window.setTimeout(() => void tick(), 300);
  }

  async function importOrtho(): Promise<void> {
    const f = file.files?.[0];
    if (!f) {
      showStatus(orthoStatus, "Choose a GeoTIFF file first.", "error");
      return;
    }
    showStatus(orthoStatus, "Importing…");
    try {
      const o = await imageryApi.importOrthophoto(f, name.value.trim() || f.name.replace(/\.[^.]+$/, ""));
      showStatus(orthoStatus, `Imported orthophoto #${o.id} “${o.name}” (${o.crs}, zoom ${o.min_zoom}–${o.max_zoom}).`, "ok");
      orthoForm.reset();
      refreshImagery();
      await load();
    } catch (e) {
      showStatus(orthoStatus, `Import refused: ${(e as Error).message}`, "error");
    }
  }

  async function remove(id: number): Promise<void> {
    try {
      await imageryApi.deleteOrthophoto(id);
      showStatus(orthoStatus, `Deleted orthophoto #${id}.`, "ok");
      refreshImagery();
      await load();
    } catch (e) {
      showStatus(orthoStatus, `Not deleted: ${(e as Error).message}`, "error");
    }
  }

  cacheButton.addEventListener("click", () => void cachePlant());
  orthoForm.addEventListener("submit", (e) => {
    e.preventDefault();
    void importOrtho();
  });
  void load();
  return {
    root,
    setPlant(id) {
      plantId = id;
      render();
    },
    destroy() {
      alive = false;
      clearTimeout(poll);
    },
  };
}

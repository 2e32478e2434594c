// The Plan page: choose, import (GeoJSON/KML) or create (regular form) a
// Plant; see its Rows on the map and edit one (a new plant version); set
// the plan parameters and see the mission path and its statistics update
// (POST /api/plan, nothing stored); store the mission (POST /api/missions),
// export it (.plan, KML, GeoJSON, WPL) and send it to a vehicle; the
// Imagery panel (cache the plant's tiles, import an orthophoto).

import L from "leaflet";
import { api, ApiError, itemPath } from "../api";
import { append, duration, el, field, fill, num, showStatus, statusLine, when } from "../dom";
import { live } from "../live";
import { imageryPanel } from "../imageryPanel";
import { COLORS, createMap, fit, pathLayer, rowsLayer, vehicleColor } from "../map";
import { applyRole, canOperate } from "../session";
import type { MissionSummary, Plan, PlanParams, PlanRequest, PlantSummary, PlantVersion, StoredMission } from "../types";

function numInput(value: number | string, attrs: Record<string, string | number> = {}): HTMLInputElement {
  return el("input", { type: "number", step: "any", value, ...attrs });
}

export function mount(root: HTMLElement): () => void {
  const op = canOperate();
  let plants: PlantSummary[] = [];
  let plant: PlantVersion | null = null;
  let selectedRow: string | null = null;
  let missions: MissionSummary[] = [];
  let selectedMission: StoredMission | null = null;
  let rowLayer: L.FeatureGroup | null = null;
  let planLayer: L.FeatureGroup | null = null;
  let previewTimer: number | undefined;
  let previewSeq = 0;
  let alive = true;

  // ---- layout ----
  const plantSelect = el("select", { "aria-label": "plant" });
  const plantInfo = el("p", { class: "hint" });
  const plantStatus = statusLine();
  const mapEl = el("div", { class: "map", "aria-label": "map of the plant" });
  const rowsBody = el("tbody");
  const rowEdit = el("div", { class: "row-edit op-only" });
  const statsEl = el("dl", { class: "stats", id: "plan-stats" });
  const statsTitle = el("h2", {}, "Mission statistics");
  const notesEl = el("ul", { class: "notes" });
  const planStatus = statusLine();
  const missionsEl = el("div", { class: "missions" });
  const missionStatus = statusLine();

  // New plant: import.
  const file = el("input", { type: "file", accept: ".geojson,.json,.kml,application/geo+json,application/vnd.google-earth.kml+xml" });
  const importName = el("input", { type: "text", placeholder: "from the file" });
  const importWidth = numInput("", { min: 0, placeholder: "rows without width_m" });
  const importForm = el("form", { class: "import" },
    el("h3", {}, "Import GeoJSON or KML"),
    field("File", file),
    field("Plant name", importName),
    field("Default row width, m", importWidth),
    el("button", { type: "submit", class: "primary" }, "Import plant"));
  importForm.addEventListener("submit", (e) => {
    e.preventDefault();
    void importPlant();
  });

  // New plant: regular form.
  const reg = {
    name: el("input", { type: "text", value: "", required: true }),
    lat: numInput(45.0, { min: -90, max: 90 }),
    lon: numInput(9.0, { min: -180, max: 180 }),
    alt: numInput(100),
    heading: numInput(0),
    rows: numInput(6, { min: 1, step: 1 }),
    length: numInput(60, { min: 1 }),
    pitch: numInput(6, { min: 0.1 }),
    width: numInput(2.2, { min: 0.1 }),
    panel: numInput(1.2, { min: 0 }),
  };
  const regularForm = el("form", { class: "regular" },
    el("h3", {}, "Regular plant"),
    field("Name", reg.name),
    el("div", { class: "grid2" },
      field("First row start, latitude °", reg.lat),
      field("longitude °", reg.lon),
      field("Reference altitude, m", reg.alt),
      field("Row heading, ° from North", reg.heading),
      field("Rows", reg.rows),
      field("Row length, m", reg.length),
      field("Pitch (row spacing), m", reg.pitch),
      field("Row width, m", reg.width),
      field("Panel height, m", reg.panel)),
    el("button", { type: "submit", class: "primary" }, "Create plant"));
  regularForm.addEventListener("submit", (e) => {
    e.preventDefault();
    void createRegular();
  });
  const newPlant = el("details", { class: "new-plant op-only" }, el("summary", {}, "New plant"), importForm, regularForm);

  // Plan parameters.
  const p = {
    sensor: numInput(13.2, { min: 0.1, "data-param": "camera.sensor_width_mm" }),
    focal: numInput(8.8, { min: 0.1, "data-param": "camera.focal_mm" }),
    wpx: numInput(5472, { min: 1, step: 1, "data-param": "camera.width_px" }),
    hpx: numInput(3648, { min: 1, step: 1, "data-param": "camera.height_px" }),
    by: el("select", {}, el("option", { value: "gsd" }, "GSD"), el("option", { value: "height" }, "Height above panels")),
    gsd: numInput(1.0, { min: 0.01, "data-param": "gsd_cm" }),
    height: numInput(20, { min: 0.5, "data-param": "height_m" }),
    speed: numInput(3, { min: 0.1, "data-param": "speed_m_s" }),
    runIn: numInput(10, { min: 0, "data-param": "run_in_m" }),
    runOut: numInput(5, { min: 0, "data-param": "run_out_m" }),
    margin: numInput(1, { min: 0, "data-param": "margin_m" }),
    transit: numInput("", { min: 0, placeholder: "row height", "data-param": "transit_height_m" }),
    corner: el("select", { "data-param": "order" },
      ...[["nearest_home", "nearest home"], ["north_west", "north-west"], ["north_east", "north-east"], ["south_west", "south-west"], ["south_east", "south-east"]]
        .map(([v, l]) => el("option", { value: v }, l))),
    end: el("select", { "data-param": "end_action" }, el("option", { value: "rtl" }, "return to launch"), el("option", { value: "land" }, "land after the last row")),
    battery: numInput("", { min: 0, placeholder: "none", "data-param": "battery" }),
    vehicles: numInput(1, { min: 1, max: 64, step: 1, "data-param": "vehicles" }),
  };
  const gsdField = field("GSD, cm/px", p.gsd);
  const heightField = field("Height above panels, m", p.height);
  heightField.hidden = true;
  const paramsForm = el("form", { class: "params op-only", "aria-label": "plan parameters" },
    el("h2", {}, "Plan parameters"),
    el("fieldset", {}, el("legend", {}, "Camera"),
      el("div", { class: "grid2" },
        field("Sensor width, mm", p.sensor), field("Focal length, mm", p.focal),
        field("Image width, px", p.wpx), field("Image height, px", p.hpx))),
    el("div", { class: "grid2" },
      field("Set the", p.by), el("div", {}, gsdField, heightField),
      field("Speed along rows, m/s", p.speed), field("Side margin, m", p.margin),
      field("Run-in, m", p.runIn), field("Run-out, m", p.runOut),
      field("Transit height, m", p.transit), field("Battery flight time, s", p.battery),
      field("Start corner", p.corner), field("End action", p.end),
      field("Vehicles (rows split between them)", p.vehicles)),
    planStatus);
  paramsForm.addEventListener("input", () => schedulePreview());
  paramsForm.addEventListener("change", () => schedulePreview());
  paramsForm.addEventListener("submit", (e) => e.preventDefault());
  p.by.addEventListener("change", () => {
    gsdField.hidden = p.by.value !== "gsd";
    heightField.hidden = p.by.value !== "height";
  });

  const missionName = el("input", { type: "text", value: "mission", required: true });
  const saveForm = el("form", { class: "save op-only" },
    field("Mission name", missionName),
    el("button", { type: "submit", class: "primary" }, "Save mission"));
  saveForm.addEventListener("submit", (e) => {
    e.preventDefault();
    void saveMission();
  });

  const imagery = imageryPanel();
  const sidebar = el("aside", { class: "sidebar" },
    el("section", { class: "panel" },
      el("h2", {}, "Plant"),
      field("Plant", plantSelect),
      plantInfo,
      plantStatus,
      newPlant),
    imagery.root,
    el("section", { class: "panel" },
      el("h2", {}, "Rows"),
      el("div", { class: "table-wrap" },
        el("table", { class: "rows" },
          el("thead", {}, el("tr", {}, el("th", { scope: "col" }, "Row"), el("th", { scope: "col" }, "Length"), el("th", { scope: "col" }, "Heading"), el("th", { scope: "col" }, "Width"), el("th", { scope: "col" }, ""))),
          rowsBody)),
      rowEdit),
    el("section", { class: "panel op-only" }, paramsForm),
    el("section", { class: "panel" }, statsTitle, statsEl, notesEl, saveForm),
    el("section", { class: "panel" }, el("h2", {}, "Missions"), missionsEl, missionStatus));
  root.append(el("div", { class: "layout plan" }, sidebar, mapEl));
  applyRole(root);

  const m = createMap(mapEl);
  plantSelect.addEventListener("change", () => void loadPlant(Number(plantSelect.value)));

  // ---- plants ----
  async function loadPlants(select?: number): Promise<void> {
    try {
      plants = await api.plants();
    } catch (e) {
      showStatus(plantStatus, (e as Error).message, "error");
      return;
    }
    if (!alive) return;
    fill(plantSelect, ...plants.map((x) => el("option", { value: x.id }, `${x.name} (#${x.id}, v${x.latest_version}, ${x.rows} rows)`)));
    if (plants.length === 0) {
      fill(plantSelect, el("option", { value: "" }, "no plant yet"));
      plantInfo.textContent = op ? "No plant yet: import a GeoJSON/KML file or create a regular plant below." : "No plant yet.";
      newPlant.open = true;
      await loadMissions();
      return;
    }
    const id = select ?? plant?.plant_id ?? plants[0].id;
    plantSelect.value = String(id);
    await loadPlant(id);
  }

  async function loadPlant(id: number): Promise<void> {
    try {
      plant = await api.plant(id);
    } catch (e) {
      showStatus(plantStatus, (e as Error).message, "error");
      return;
    }
    if (!alive) return;
    const pl = plant;
    plantInfo.textContent = `Version ${pl.version} by ${pl.created_by || "?"}, ${when(pl.created_at)}${pl.note ? ` — ${pl.note}` : ""}. Reference ${pl.origin.lat_deg.toFixed(6)}, ${pl.origin.lon_deg.toFixed(6)}.`;
    if (selectedRow && !pl.rows.some((r) => r.id === selectedRow)) selectedRow = null;
    m.setReference(pl.origin);
    imagery.setPlant(pl.plant_id);
    drawRows(true);
    renderRows();
    await loadMissions();
    if (op) schedulePreview(0);
  }

  function drawRows(refit = false): void {
    if (!plant) return;
    rowLayer?.remove();
    rowLayer = rowsLayer(plant.rows, { selected: selectedRow, onSelect: (id) => selectRow(id) }).addTo(m.map);
    if (refit) fit(m.map, rowLayer);
  }

  function renderRows(): void {
    if (!plant) return;
    fill(rowsBody, ...plant.rows.map((r) =>
      el("tr", { "data-row": r.id, class: r.id === selectedRow ? "selected" : "" },
        el("th", { scope: "row" }, r.id),
        el("td", {}, num(r.length_m, 1, "m")),
        el("td", {}, num(r.heading_deg, 1, "°")),
        el("td", {}, num(r.width_m, 2, "m")),
        el("td", {}, el("button", { type: "button", class: "small secondary", onclick: () => selectRow(r.id), "aria-label": `select row ${r.id}` }, op ? "Edit" : "Show")))));
    renderRowEdit();
  }

  function selectRow(id: string): void {
    selectedRow = selectedRow === id ? null : id;
    drawRows();
    renderRows();
  }

  function renderRowEdit(): void {
    const r = plant?.rows.find((x) => x.id === selectedRow);
    if (!r || !op || !plant) {
      rowEdit.replaceChildren();
      return;
    }
    const f = {
      sn: numInput(r.start[0].toFixed(3)), se: numInput(r.start[1].toFixed(3)),
      en: numInput(r.end[0].toFixed(3)), ee: numInput(r.end[1].toFixed(3)),
      w: numInput(r.width_m, { min: 0.01 }), h: numInput(r.panel_height_m, { min: 0 }),
      note: el("input", { type: "text", placeholder: `edit of row ${r.id}` }),
    };
    const status = statusLine();
    const form = el("form", { class: "edit", "aria-label": `edit row ${r.id}` },
      el("h3", {}, `Row ${r.id}`),
      el("p", { class: "hint" }, "North/east metres about the plant's reference point. Saving makes a new plant version."),
      el("div", { class: "grid2" },
        field("Start north, m", f.sn), field("Start east, m", f.se),
        field("End north, m", f.en), field("End east, m", f.ee),
        field("Width, m", f.w), field("Panel height, m", f.h)),
      field("Note", f.note),
      el("div", { class: "buttons" },
        el("button", { type: "submit", class: "primary" }, "Save row"),
        el("button", { type: "button", class: "danger", onclick: () => void save(true) }, "Delete row")),
      status);
    const save = async (del: boolean) => {
      if (!plant) return;
      try {
        const edit = del
          ? { delete: true, note: f.note.value || undefined }
          : {
              start: [Number(f.sn.value), Number(f.se.value)] as [number, number],
              end: [Number(f.en.value), Number(f.ee.value)] as [number, number],
              width_m: Number(f.w.value),
              panel_height_m: Number(f.h.value),
              note: f.note.value || undefined,
            };
        const v = await api.editRow(plant.plant_id, r.id, edit);
        if (del) selectedRow = null;
        showStatus(plantStatus, `Saved as version ${v.version}.`, "ok");
        await loadPlants(plant.plant_id);
      } catch (e) {
        showStatus(status, (e as Error).message, "error");
      }
    };
    form.addEventListener("submit", (e) => {
      e.preventDefault();
      void save(false);
    });
    rowEdit.replaceChildren(form);
  }

  async function importPlant(): Promise<void> {
    const f = file.files?.[0];
    if (!f) {
      showStatus(plantStatus, "Choose a GeoJSON or KML file first.", "error");
      return;
    }
    const text = await f.text();
    const kml = /\.kml$/i.test(f.name) || text.trimStart().startsWith("<");
    try {
      const r = await api.importPlant(text, kml ? "application/vnd.google-earth.kml+xml" : "application/geo+json", {
        name: importName.value.trim() || f.name.replace(/\.[^.]+$/, ""),
        width_m: importWidth.value,
      });
      showStatus(plantStatus, `Imported plant #${r.version.plant_id}: ${r.version.rows.length} rows.${r.warnings.length ? " Warnings: " + r.warnings.join("; ") : ""}`, "ok");
      newPlant.open = false;
      importForm.reset();
      await loadPlants(r.version.plant_id);
    } catch (e) {
      showStatus(plantStatus, `Import refused: ${(e as Error).message}`, "error");
    }
  }

  async function createRegular(): Promise<void> {
    try {
      const v = await api.createPlant({
        name: reg.name.value.trim(),
        origin: { lat_deg: Number(reg.lat.value), lon_deg: Number(reg.lon.value), alt_m: Number(reg.alt.value) },
        heading_deg: Number(reg.heading.value),
        rows: Number(reg.rows.value),
        length_m: Number(reg.length.value),
        pitch_m: Number(reg.pitch.value),
        width_m: Number(reg.width.value),
        panel_height_m: Number(reg.panel.value),
      });
      showStatus(plantStatus, `Created plant #${v.plant_id} with ${v.rows.length} rows.`, "ok");
      newPlant.open = false;
      await loadPlants(v.plant_id);
    } catch (e) {
      showStatus(plantStatus, `Refused: ${(e as Error).message}`, "error");
    }
  }

  // ---- planning ----
  function params(): PlanParams {
    const opt = (i: HTMLInputElement) => (i.value.trim() === "" ? undefined : Number(i.value));
    const out: PlanParams = {
      camera: { sensor_width_mm: Number(p.sensor.value), focal_mm: Number(p.focal.value), width_px: Number(p.wpx.value), height_px: Number(p.hpx.value) },
      speed_m_s: opt(p.speed),
      run_in_m: opt(p.runIn),
      run_out_m: opt(p.runOut),
      margin_m: opt(p.margin),
      transit_height_m: opt(p.transit),
      end_action: p.end.value as PlanParams["end_action"],
      order: { kind: "serpentine", start_corner: p.corner.value as "nearest_home" },
    };
    if (p.by.value === "gsd") out.gsd_cm = Number(p.gsd.value);
    else out.height_m = Number(p.height.value);
    const b = opt(p.battery);
    if (b !== undefined) out.battery = { flight_time_s: b };
    const v = opt(p.vehicles);
    if (v !== undefined && v !== 1) out.vehicles = v;
    return out;
  }

  function request(): PlanRequest | null {
    return plant ? { plant_version_id: plant.id, params: params() } : null;
  }

  function schedulePreview(delay = 300): void {
    clearTimeout(previewTimer);
    previewTimer = window.setTimeout(() => void preview(), delay);
  }

  async function preview(): Promise<void> {
    const r = request();
    if (!r) return;
    const seq = ++previewSeq;
    paramsForm.querySelectorAll("[aria-invalid]").forEach((e) => e.removeAttribute("aria-invalid"));
    showStatus(planStatus, "Planning…");
    try {
      const res = await api.plan(r);
      if (seq !== previewSeq || !alive) return;
      showStatus(planStatus, "Preview up to date (not stored).", "ok");
      showPlan(res.plan, "Preview (not stored)");
    } catch (e) {
      if (seq !== previewSeq || !alive) return;
      const err = e as ApiError;
      if (err.field) paramsForm.querySelector(`[data-param="${CSS.escape(err.field)}"]`)?.setAttribute("aria-invalid", "true");
      showStatus(planStatus, `Cannot plan: ${err.message}`, "error");
      showPlan(null, "Mission statistics");
    }
  }

  function showPlan(plan: Plan | null, title: string): void {
    statsTitle.textContent = title;
    planLayer?.remove();
    planLayer = null;
    if (!plan) {
      fill(statsEl);
      fill(notesEl);
      statsEl.dataset.ready = "false";
      return;
    }
    const s = plan.stats;
    const waypoints = plan.sorties.reduce((n, x) => n + x.items.items.length, 0);
    const items: [string, string, string][] = [
      ["waypoints", "Waypoints", String(waypoints)],
      ["rows", "Rows", String(s.rows)],
      ["length", "Path length", num(s.length_m, 0, "m")],
      ["flight_time", "Flight time", duration(s.flight_time_s)],
      ["sorties", "Sorties", `${s.sorties}${s.sorties > 1 ? ` (${s.rows_per_sortie.join(" + ")} rows)` : ""}`],
      ["vehicles", "Vehicles", s.vehicles > 1 ? `${s.vehicles} (${vehicleRows(plan).join(" + ")} rows)` : "1"],
      ["height", "Height above panels", num(s.height_m, 1, "m")],
      ["gsd", "GSD", num(s.gsd_cm, 2, "cm/px")],
      ["footprint", "Footprint across × along", `${num(s.footprint_across_m, 1)} × ${num(s.footprint_along_m, 1)} m`],
      ["speed", "Speed", `${num(s.speed_m_s, 1, "m/s")}${s.speed_cap_m_s !== null ? ` (cap ${num(s.speed_cap_m_s, 1)})` : ""}`],
      ["transit_height", "Transit height", num(s.transit_height_m, 1, "m")],
    ];
    fill(statsEl, ...items.flatMap(([k, label, v]) => [el("dt", {}, label), el("dd", { "data-stat": k }, v)]));
    statsEl.dataset.ready = "true";
    fill(notesEl, ...plan.notes.map((n) => el("li", {}, n)));
    // One path per vehicle, each in its own colour when several share the plant.
    const g = L.featureGroup();
    for (let v = 1; v <= s.vehicles; v++) {
      const path = plan.sorties.filter((x) => x.vehicle === v).flatMap((x) => itemPath(x.items));
      pathLayer(path, s.vehicles > 1 ? vehicleColor(v) : COLORS.path).addTo(g);
    }
    planLayer = g.addTo(m.map);
  }

  async function saveMission(): Promise<void> {
    const r = request();
    if (!r) return;
    try {
      const sm = await api.createMission({ ...r, name: missionName.value.trim() || "mission" });
      showStatus(missionStatus, `Stored mission #${sm.id} (m${sm.id}).`, "ok");
      await loadMissions(sm.id);
    } catch (e) {
      showStatus(missionStatus, `Not stored: ${(e as Error).message}`, "error");
    }
  }

  // ---- missions ----
  async function loadMissions(select?: number): Promise<void> {
    try {
      const [all, versions] = await Promise.all([api.missions(), plant ? api.plantVersions(plant.plant_id) : Promise.resolve([])]);
      const ids = new Set(versions.map((v) => v.id));
      missions = all.filter((x) => x.plant_version_id !== null && ids.has(x.plant_version_id));
    } catch (e) {
      showStatus(missionStatus, (e as Error).message, "error");
      return;
    }
    if (!alive) return;
    if (select !== undefined) {
      await selectMission(select);
    } else if (selectedMission && !missions.some((x) => x.id === selectedMission?.id)) {
      selectedMission = null;
    }
    renderMissions();
    if (!op && !selectedMission && missions.length > 0) await selectMission(missions[0].id);
  }

  async function selectMission(id: number): Promise<void> {
    try {
      selectedMission = await api.mission(id);
    } catch (e) {
      showStatus(missionStatus, (e as Error).message, "error");
      return;
    }
    if (!alive) return;
    if (selectedMission.plan.kind === "planned") showPlan(selectedMission.plan.plan, `Mission #${id} “${selectedMission.name}”`);
    renderMissions();
  }

  function renderMissions(): void {
    if (missions.length === 0) {
      fill(missionsEl, el("p", { class: "hint" }, op ? "No stored mission for this plant: set the parameters and save one." : "No stored mission for this plant."));
      return;
    }
    const list = el("ul", { class: "mission-list" }, ...missions.map((x) =>
      el("li", { class: selectedMission?.id === x.id ? "selected" : "" },
        el("button", { type: "button", class: "link", "aria-pressed": String(selectedMission?.id === x.id), onclick: () => void selectMission(x.id) },
          `#${x.id} ${x.name}`),
        el("small", {}, ` ${x.created_by}, ${when(x.created_at)}`))));
    fill(missionsEl, list);
    const sm = selectedMission;
    if (!sm || sm.plan.kind !== "planned") return;
    const sorties = sm.plan.plan.sorties.length;
    const many = sm.plan.plan.stats.vehicles > 1;
    const sortie = el("select", {}, ...sm.plan.plan.sorties.map((x, i) => el("option", { value: i + 1 }, many ? `sortie ${i + 1} (vehicle ${x.vehicle})` : `sortie ${i + 1}`)));
    const exports = el("p", { class: "exports" });
    const renderExports = () => {
      const k = Number(sortie.value);
      fill(exports, "Export: ",
        ...(["plan", "kml", "geojson", "waypoints"] as const).flatMap((f, i) => [
          i ? " · " : "",
          el("a", { href: api.exportUrl(sm.id, f, k), download: `mission-${sm.id}-${k}.${f}`, "data-export": f }, f === "plan" ? ".plan (QGC)" : f === "waypoints" ? "WPL" : f.toUpperCase()),
        ]));
    };
    sortie.addEventListener("change", renderExports);
    renderExports();
    const vehicle = el("select", { "aria-label": "vehicle" });
    const vids = [...live.vehicles.values()];
    fill(vehicle, ...(vids.length ? vids.map((v) => el("option", { value: v.id }, `${v.id} (${v.alive ? "online" : "offline"})`)) : [el("option", { value: "" }, "no vehicle seen")]));
    const send = el("button", { type: "button", class: "primary", disabled: vids.length === 0 }, "Send to vehicle");
    send.addEventListener("click", async () => {
      try {
        const r = await api.sendMission(vehicle.value, sm.id, Number(sortie.value));
        showStatus(missionStatus, `Sent ${r.mission} to ${r.vehicle}: flight #${r.flight_id}. Start it on the Fly page.`, "ok");
      } catch (e) {
        showStatus(missionStatus, `Not sent: ${(e as Error).message}`, "error");
      }
    });
    append(missionsEl, el("div", { class: "mission-detail" },
      el("h3", {}, `Mission #${sm.id} “${sm.name}”`),
      sorties > 1 ? field("Sortie", sortie) : null,
      exports,
      el("div", { class: "send op-only" }, field("Vehicle", vehicle), send)));
    applyRole(missionsEl);
  }

  void loadPlants();
  const t = window.setTimeout(() => m.map.invalidateSize(), 50);
  return () => {
    alive = false;
    clearTimeout(previewTimer);
    clearTimeout(t);
    imagery.destroy();
    m.destroy();
  };
}

/** Rows of each of the plan's vehicles, in vehicle order. */
function vehicleRows(plan: Plan): number[] {
  const rows = Array.from({ length: plan.stats.vehicles }, () => 0);
  for (const s of plan.sorties) rows[s.vehicle - 1] += s.stats.rows;
  return rows;
}

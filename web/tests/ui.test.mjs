// Browser tests of the UI against a real rowpilot-gcs (SQLite file in a temp
// dir, no Zenoh): log in, import a GeoJSON plant, plan and see the waypoint
// count and statistics, edit a row, store the mission, export .plan; the Fly,
// Corrections and Flights pages over seeded data (a flight with a track and
// events, two proposals): approve one; a viewer cannot approve (no buttons,
// and the API refuses); screenshots at 1280x800 and 1024x768; no console
// error at all.

import assert from "node:assert/strict";
import fs from "node:fs";
import path from "node:path";
import { after, before, describe, test } from "node:test";
import { addUser, apiCall, browser, login, screenshot, sql, startGcs, tempDir, token } from "./harness.mjs";

/** Web Mercator of a WGS84 point at zoom 0 (a 256-pixel world), as
 * Leaflet projects it: pixels east and down. */
function mercator({ lat_deg, lon_deg }) {
  const phi = (lat_deg * Math.PI) / 180;
  return [((lon_deg + 180) / 360) * 256, 128 * (1 - Math.log(Math.tan(Math.PI / 4 + phi / 2)) / Math.PI)];
}

/** The vertices (layer pixels) of an SVG path Leaflet drew. */
function vertices(d) {
  return [...d.matchAll(/[ML]\s*(-?[\d.]+)[ ,]+(-?[\d.]+)/g)].map((m) => [Number(m[1]), Number(m[2])]);
}

/** How far drawn vertices are from WGS84 points under the map's
 * projection: the zoom (a quarter: Leaflet's zoom snap) that fits them
 * best, how far the best fit is from it, and with that zoom and the best
 * shift, the worst residual in pixels. */
function fitProjection(pairs) {
  const xs = pairs.map(([g]) => mercator(g));
  const ps = pairs.map(([, p]) => p);
  const mean = (a, k) => a.reduce((s, v) => s + v[k], 0) / a.length;
  const [mx, my, mpx, mpy] = [mean(xs, 0), mean(xs, 1), mean(ps, 0), mean(ps, 1)];
  let num = 0;
  let den = 0;
  xs.forEach(([x, y], i) => {
    num += (x - mx) * (ps[i][0] - mpx) + (y - my) * (ps[i][1] - mpy);
    den += (x - mx) ** 2 + (y - my) ** 2;
  });
  const best = Math.log2(num / den);
  const zoom = Math.round(best * 4) / 4;
  const k = 2 ** zoom;
  const worst = Math.max(...xs.map(([x, y], i) => Math.hypot(k * (x - mx) - (ps[i][0] - mpx), k * (y - my) - (ps[i][1] - mpy))));
  return { zoom, off: best - zoom, worst };
}

const LAT0 = 45.5;
const LON0 = 9.2;
const DLAT_50M = 50 / 111_132;
const DLON_5M = 5 / 78_030;

function plantGeoJson() {
  return {
    type: "FeatureCollection",
    features: [0, 1, 2, 3].map((i) => ({
      type: "Feature",
      properties: { id: `R${i + 1}`, width_m: 2.0, panel_height_m: 1.0 },
      geometry: { type: "LineString", coordinates: [[LON0 + i * DLON_5M, LAT0], [LON0 + i * DLON_5M, LAT0 + DLAT_50M]] },
    })),
  };
}

const PASSWORD = "secret-password";
let dir, db, gcs, op, opToken;

before(async () => {
  dir = tempDir();
  db = path.join(dir, "gcs.db");
  addUser(db, "olga", "operator", PASSWORD);
  addUser(db, "vic", "viewer", PASSWORD);
  gcs = await startGcs(db);
  opToken = await token(gcs.url, "olga", PASSWORD);
  op = await browser();
});

after(async () => {
  await op?.close();
  await gcs?.stop();
  if (dir) fs.rmSync(dir, { recursive: true, force: true });
});

describe("operator", () => {
  test("logs in and sees the Plan page with the link state in the header", async () => {
    await login(op.page, gcs.url, "olga", PASSWORD);
    await op.page.locator('header [data-link="server"][data-state="open"]').waitFor();
    assert.match(await op.page.locator("header .who").innerText(), /olga \(operator\)/);
    assert.equal(await op.page.locator("#page").getAttribute("data-page"), "plan");
  });

  test("imports a GeoJSON plant and sees its rows", async () => {
    const page = op.page;
    await page.getByLabel("File").setInputFiles({ name: "four-rows.geojson", mimeType: "application/geo+json", buffer: Buffer.from(JSON.stringify(plantGeoJson())) });
    await page.getByLabel("Plant name").fill("Test plant");
    await page.getByRole("button", { name: "Import plant" }).click();
    await page.getByText("Imported plant #1: 4 rows").waitFor();
    await page.waitForFunction(() => document.querySelectorAll("table.rows tbody tr").length === 4);
    // Four row footprints on the map.
    assert.ok((await page.locator(".leaflet-overlay-pane path").count()) >= 4);
  });

  test("plans: the waypoint count and statistics match the API's plan", async () => {
    const page = op.page;
    await page.locator('#plan-stats[data-ready="true"]').waitFor();
    const shown = Number(await page.locator('[data-stat="waypoints"]').innerText());
    const params = { camera: { sensor_width_mm: 13.2, focal_mm: 8.8, width_px: 5472, height_px: 3648 }, gsd_cm: 1, speed_m_s: 3, run_in_m: 10, run_out_m: 5, margin_m: 1, end_action: "rtl", order: { kind: "serpentine", start_corner: "nearest_home" } };
    const r = await apiCall(gcs.url, opToken, "POST", "/api/plan", { plant_id: 1, params });
    assert.equal(r.status, 200, JSON.stringify(r.json));
    const want = r.json.plan.sorties.reduce((n, s) => n + s.items.items.length, 0);
    assert.equal(shown, want);
    assert.equal(await page.locator('[data-stat="rows"]').innerText(), "4");
    assert.match(await page.locator('[data-stat="gsd"]').innerText(), /^1\.00 cm\/px$/);
    assert.match(await page.locator('[data-stat="height"]').innerText(), new RegExp(`^${r.json.plan.stats.height_m.toFixed(1)} m$`));
    // A slower speed: the flight time grows.
    const before = await page.locator('[data-stat="flight_time"]').innerText();
    await page.getByLabel("Speed along rows, m/s").fill("1.5");
    await page.waitForFunction((b) => document.querySelector('[data-stat="flight_time"]')?.textContent !== b, before);
    // The mission path is drawn: 4 rows, the polyline and a marker per
    // positioned waypoint (all but the return to launch).
    await page.waitForFunction((n) => document.querySelectorAll(".leaflet-overlay-pane path").length >= n, 4 + want);
    await page.getByLabel("Speed along rows, m/s").fill("3");
    await page.waitForFunction((b) => document.querySelector('[data-stat="flight_time"]')?.textContent === b, before);
  });

  test("edits a row: a new plant version", async () => {
    const page = op.page;
    await page.getByRole("button", { name: "select row R2" }).click();
    await page.getByLabel("Width, m", { exact: true }).fill("2.5");
    await page.getByRole("button", { name: "Save row" }).click();
    await page.getByText("Saved as version 2.").waitFor();
    const v = await apiCall(gcs.url, opToken, "GET", "/api/plants/1");
    assert.equal(v.json.version, 2);
    assert.equal(v.json.rows.find((r) => r.id === "R2").width_m, 2.5);
  });

  test("stores the mission and exports .plan", async () => {
    const page = op.page;
    await page.locator('#plan-stats[data-ready="true"]').waitFor();
    const waypoints = Number(await page.locator('[data-stat="waypoints"]').innerText());
    await page.getByLabel("Mission name").fill("east block");
    await page.getByRole("button", { name: "Save mission" }).click();
    await page.getByText("Stored mission #1 (m1).").waitFor();
    const [dl] = await Promise.all([page.waitForEvent("download"), page.locator('[data-export="plan"]').click()]);
    const file = await dl.path();
    const plan = JSON.parse(fs.readFileSync(file, "utf8"));
    assert.equal(plan.fileType, "Plan");
    assert.equal(plan.mission.items.length, waypoints);
    assert.equal(dl.suggestedFilename(), "mission-1-1.plan");
    const [kml] = await Promise.all([page.waitForEvent("download"), page.locator('[data-export="kml"]').click()]);
    assert.match(fs.readFileSync(await kml.path(), "utf8"), /<kml/);
    await screenshot(page, "plan-1280x800");
  });

  test("seeded flight, vehicle and proposals appear", async () => {
    seed(db);
    const page = op.page;
    await page.goto(gcs.url + "/#/fly");
    await page.locator('button.vehicle[data-vehicle="sitl-test"]').waitFor();
    // An offline vehicle cannot be commanded.
    assert.equal(await page.locator('[data-command="start"]').isDisabled(), true);
    await page.getByText("Flight #1 (done): mission #1").waitFor();
    await screenshot(page, "fly-1280x800");
  });

  test("approves a proposal: stored, in the history, the plant corrected", async () => {
    const page = op.page;
    await page.getByRole("link", { name: /Corrections/ }).click();
    const card = page.locator('.proposal[data-proposal="1"]');
    await card.waitFor();
    assert.match(await card.locator('[data-n="north"]').innerText(), /0\.80 m ± 0\.20/);
    // Preview: the four rows as mapped and as corrected.
    await page.waitForFunction(() => document.querySelectorAll(".leaflet-overlay-pane path").length >= 8);
    await screenshot(page, "corrections-1280x800");
    await card.getByLabel("Comment").fill("matches the orthophoto");
    await card.locator('[data-decide="approve"]').click();
    await page.locator('dialog [data-confirm="yes"]').click();
    await page.locator('#history tr[data-proposal="1"][data-status="approved"]').waitFor();
    const p = await apiCall(gcs.url, opToken, "GET", "/api/proposals/1");
    assert.equal(p.json.status, "approved");
    assert.equal(p.json.decision.comment, "matches the orthophoto");
    assert.equal(p.json.decision.operator, "olga");
    assert.ok(p.json.decision.corrected_plant_version, "a corrected plant version");
    // Without Zenoh the decision is stored, not sent: said so.
    await page.getByText(/Proposal #1 approved: stored; not sent/).waitFor();
    assert.equal(await page.locator('.proposal[data-proposal="2"]').count(), 1);
  });

  test("the map preview's geodesy and correction are the server's", async () => {
    const page = op.page;
    const v2 = (await apiCall(gcs.url, opToken, "GET", "/api/plants/1/versions/2")).json;
    const v3 = (await apiCall(gcs.url, opToken, "GET", "/api/plants/1/versions/3")).json;
    const p = (await apiCall(gcs.url, opToken, "GET", "/api/proposals/1")).json;
    assert.equal(p.decision.corrected_plant_version, v3.id);
    // The preview of the approved proposal is what the server answers: the
    // rows as mapped and as corrected, the latter what approving stored.
    const approved = (await apiCall(gcs.url, opToken, "GET", "/api/proposals/1/rows")).json;
    assert.equal(approved.plant_version_id, v2.id);
    assert.deepEqual(approved.rows, v2.rows);
    v3.rows.forEach((r, i) => {
      for (const k of ["start", "end"]) for (const j of [0, 1]) assert.ok(Math.abs(r[k][j] - approved.corrected[i][k][j]) < 1e-9, `${r.id}.${k}[${j}]: stored ${r[k][j]}, preview ${approved.corrected[i][k][j]}`);
    });
    // The map now previews the pending proposal: its footprints are drawn
    // where the server's outlines are, the mapped rows dashed, the
    // corrected ones solid, under one Web Mercator view of the map.
    const preview = (await apiCall(gcs.url, opToken, "GET", "/api/proposals/2/rows")).json;
    const want = { dashed: preview.rows, solid: preview.corrected };
    const n = preview.rows.length + preview.corrected.length;
    let fit = null;
    let why = "";
    // The map settles on the preview after it is drawn (fit, then zoom).
    for (let tries = 0; tries < 20; tries++) {
      if (tries > 0) await page.waitForTimeout(250);
      const drawn = await page.locator(".leaflet-overlay-pane path[data-row]").evaluateAll((ps) =>
        ps.map((el) => ({ row: el.getAttribute("data-row"), dashed: el.hasAttribute("stroke-dasharray"), d: el.getAttribute("d") ?? "" })));
      if (drawn.length !== n) {
        why = `${drawn.length} footprints drawn, ${n} rows served`;
        continue;
      }
      const pairs = [];
      for (const d of drawn) {
        const r = want[d.dashed ? "dashed" : "solid"].find((x) => x.id === d.row);
        assert.ok(r, `footprint of ${d.row} drawn, not served`);
        const vs = vertices(d.d);
        if (vs.length !== r.outline.length) {
          why = `${d.row}: ${vs.length} vertices drawn (${d.d}), ${r.outline.length} served`;
          pairs.length = 0;
          break;
        }
        r.outline.forEach((g, i) => pairs.push([g, vs[i]]));
      }
      if (pairs.length === 0) continue;
      fit = fitProjection(pairs);
      why = `at zoom ${fit.zoom} (best fit ${fit.off.toFixed(4)} from it), a vertex ${fit.worst.toFixed(2)} px off`;
      // Leaflet rounds each vertex to the pixel.
      if (fit.worst < 1.5 && Math.abs(fit.off) < 0.01) break;
      fit = null;
    }
    assert.ok(fit, `the drawn footprints are not the server's outlines: ${why}`);
    // The rows table shows the server's length and heading of each row.
    await page.goto(gcs.url + "/#/plan");
    await page.locator(`table.rows tbody tr[data-row="${v3.rows[0].id}"]`).waitFor();
    const latest = (await apiCall(gcs.url, opToken, "GET", "/api/plants/1")).json;
    for (const r of latest.rows) {
      const cells = await page.locator(`table.rows tbody tr[data-row="${r.id}"] td`).allInnerTexts();
      assert.deepEqual(cells.slice(0, 2), [`${r.length_m.toFixed(1)} m`, `${r.heading_deg.toFixed(1)} °`], r.id);
    }
  });

  test("flight report: rows, corrections, events, downloads", async () => {
    const page = op.page;
    await page.goto(gcs.url + "/#/flights/1");
    await page.locator('#report table.report-rows tr[data-row="R1"]').waitFor();
    assert.equal(await page.locator("#report table.report-rows tbody tr").count(), 2);
    await page.getByText("30.0 s: row offset 0.8 m applied").waitFor();
    const [json] = await Promise.all([page.waitForEvent("download"), page.locator('[data-download="json"]').click()]);
    const rep = JSON.parse(fs.readFileSync(await json.path(), "utf8"));
    assert.equal(rep.report.flight_id, 1);
    assert.ok(rep.track.length > 10);
    const [geo] = await Promise.all([page.waitForEvent("download"), page.locator('[data-download="geojson"]').click()]);
    const g = JSON.parse(fs.readFileSync(await geo.path(), "utf8"));
    assert.equal(g.features[0].geometry.type, "LineString");
    await page.waitForFunction(() => Number(document.getElementById("report-plot")?.dataset.points) > 10);
    await screenshot(page, "flights-1280x800");
  });

  test("works on a tablet (1024x768) and by keyboard", async () => {
    const page = op.page;
    await page.setViewportSize({ width: 1024, height: 768 });
    await page.goto(gcs.url + "/#/fly");
    await page.locator('button.vehicle[data-vehicle="sitl-test"]').waitFor();
    await screenshot(page, "fly-1024x768");
    await page.goto(gcs.url + "/#/plan");
    await page.locator('#plan-stats[data-ready="true"]').waitFor();
    await screenshot(page, "plan-1024x768");
    // Nothing wider than the window.
    const overflow = await page.evaluate(() => document.documentElement.scrollWidth - window.innerWidth);
    assert.ok(overflow <= 0, `page is ${overflow}px wider than the window`);
    // Tab reaches the navigation; Enter follows the link.
    await page.reload();
    await page.locator('#plan-stats[data-ready="true"]').waitFor();
    let reached = false;
    for (let i = 0; i < 8 && !reached; i++) {
      await page.keyboard.press("Tab");
      reached = await page.evaluate(() => document.activeElement?.getAttribute("data-page") === "corrections");
    }
    assert.ok(reached, "Tab reaches the Corrections link");
    await page.keyboard.press("Enter");
    await page.locator('#page[data-page="corrections"]').waitFor();
    await page.setViewportSize({ width: 1280, height: 800 });
  });

  test("leaving a page while its map zooms: no error", async () => {
    // The map animates a zoom for 250 ms; a page left within that time must
    // not have its removed map finish the animation.
    const page = op.page;
    const before = op.errors.length;
    for (const [from, to] of [["plan", "fly"], ["fly", "flights"], ["flights", "corrections"], ["corrections", "plan"]]) {
      await page.goto(gcs.url + `/#/${from}`);
      await page.locator('#page .map[data-ready="true"]').waitFor();
      await page.locator("#page .leaflet-control-zoom-in").click();
      await page.evaluate((p) => (location.hash = `#/${p}`), to);
      await page.locator(`#page[data-page="${to}"]`).waitFor();
      await page.waitForTimeout(400);
    }
    assert.deepEqual(op.errors.slice(before), []);
  });

  test("no console error on the operator's pages", () => {
    assert.deepEqual(op.errors, []);
  });
});

describe("viewer", () => {
  let vw;
  after(async () => vw?.close());

  test("sees proposals but cannot approve; the API refuses too", async () => {
    vw = await browser();
    const page = vw.page;
    await login(page, gcs.url, "vic", PASSWORD);
    assert.match(await page.locator("header .who").innerText(), /vic \(viewer\)/);
    // Plan: stored missions and their statistics; no editing controls.
    await page.locator('#plan-stats[data-ready="true"]').waitFor();
    assert.equal(await page.locator("form.params").isVisible(), false);
    assert.equal(await page.locator("details.new-plant").isVisible(), false);
    assert.equal(await page.getByRole("button", { name: "Save mission" }).count() === 0 || !(await page.getByRole("button", { name: "Save mission" }).isVisible()), true);
    await screenshot(page, "plan-viewer-1280x800");
    await page.goto(gcs.url + "/#/corrections");
    const card = page.locator('.proposal[data-proposal="2"]');
    await card.waitFor();
    assert.equal(await page.locator("[data-decide]").count(), 0);
    await card.getByText("Only an operator can approve or reject.").waitFor();
    const vt = await token(gcs.url, "vic", PASSWORD);
    const r = await apiCall(gcs.url, vt, "POST", "/api/proposals/2/decision", { approved: true, comment: "" });
    assert.equal(r.status, 403);
    assert.match(r.json.error, /operator/);
    assert.equal((await apiCall(gcs.url, vt, "GET", "/api/proposals/2")).json.status, "pending");
    await screenshot(page, "corrections-viewer-1280x800");
    await page.goto(gcs.url + "/#/fly");
    await page.locator('button.vehicle[data-vehicle="sitl-test"]').waitFor();
    assert.equal(await page.locator('[data-command="start"]').isVisible(), false);
    await screenshot(page, "fly-viewer-1280x800");
  });

  test("no console error on the viewer's pages", () => {
    assert.deepEqual(vw.errors, []);
  });
});

/** A finished flight of mission 1 with a 1 Hz track over R1 and R2, its
 * events, and two pending proposals (as the bridge would have stored them). */
function seed(file) {
  const now = Math.floor(Date.now() / 1000);
  const pts = [];
  const mLat = 111_132;
  const mLon = 78_030;
  for (let t = 10; t <= 55; t++) {
    const onR1 = t <= 30;
    const row = onR1 ? "R1" : t >= 35 ? "R2" : null;
    const along = onR1 ? (t - 10) * 2.5 : t >= 35 ? 50 - (t - 35) * 2.5 : 50;
    const xt = row ? 0.3 * Math.sin(t / 3) : null;
    const east = (onR1 ? 0 : t >= 35 ? 5 : 2.5) + (xt ?? 0);
    const lost = t === 20 || t === 21;
    pts.push(`(1, ${t}, ${LAT0 + along / mLat}, ${LON0 + east / mLon}, 120, ${along}, ${east}, -12, ${row ? `'${row}'` : "NULL"}, ${xt ?? "NULL"}, ${lost ? 1 : 0})`);
  }
  const proposal = (id, n, e, r) => JSON.stringify({ v: 1, id, time_s: 31, mission_id: "m1", north_m: n, east_m: e, rotation_deg: r, sigma_north_m: 0.2, sigma_east_m: 0.25, sigma_rotation_deg: 0.1, rows_used: 2, magnitude_m: 1.6, needs_approval: true }).replaceAll("'", "''");
  sql(file, `
    INSERT INTO vehicles (id, first_seen, last_seen, alive) VALUES ('sitl-test', ${now - 400}, ${now - 60}, 0);
    INSERT INTO flights (id, vehicle_id, mission_id, started_at, ended_at, state) VALUES (1, 'sitl-test', 1, ${now - 300}, ${now - 60}, 'done');
    INSERT INTO telemetry (flight_id, time_s, lat, lon, alt, north, east, down, row_id, cross_track_m, line_lost) VALUES ${pts.join(",\n")};
    INSERT INTO events (vehicle_id, flight_id, time_s, kind, message, ref_id, received_at) VALUES
      ('sitl-test', 1, 10, 'row_started', 'row R1', 'R1', ${now}),
      ('sitl-test', 1, 20, 'line_lost', 'no row in 5 frames', NULL, ${now}),
      ('sitl-test', 1, 22, 'line_found', 'row R1 again', NULL, ${now}),
      ('sitl-test', 1, 30, 'correction_applied', 'row offset 0.8 m applied', 'p-1', ${now}),
      ('sitl-test', 1, 31, 'row_done', 'row R1', 'R1', ${now});
    INSERT INTO proposals (vehicle_id, proposal_id, mission_id, flight_id, payload_json, status, received_at) VALUES
      ('sitl-test', 'p-1', 'm1', 1, '${proposal("p-1", 0.8, -1.2, 0.5)}', 'pending', ${now}),
      ('sitl-test', 'p-2', 'm1', 1, '${proposal("p-2", -0.4, 0.6, -0.2)}', 'pending', ${now});
  `);
}

// Browser test of one truth per state on the Fly page, against a real
// rowpilot-gcs: the page's live WebSocket goes to the station as always,
// and the test adds, on that socket, the messages a vehicle's agent sends
// through the station (telemetry, progress, an overlay frame), in the
// station's own format (docs/gcs.md, "Live"). For each state a flight goes
// through, and for the disagreeing pairs that messages at different rates
// produce (a frame without a row while the line is tracked, a progress
// report newer than the telemetry), the vehicle panel and the camera panel
// say the same of the mission state and the line, and the plot shows a
// cross-track only on a row. No console error.

import assert from "node:assert/strict";
import { after, before, test } from "node:test";
import { addUser, browser, login, screenshot, startGcs, tempDir } from "./harness.mjs";
import path from "node:path";
import fs from "node:fs";

const PASSWORD = "secret-password";
const VEHICLE = "uav-7";

let dir, gcs, b;

before(async () => {
  dir = tempDir("rowpilot-state-");
  const db = path.join(dir, "gcs.db");
  addUser(db, "olga", "operator", PASSWORD);
  gcs = await startGcs(db);
  b = await browser();
});

after(async () => {
  await b?.close();
  await gcs?.stop();
  if (dir) fs.rmSync(dir, { recursive: true, force: true });
});

function telemetry(time_s, state, { line_lost = false, row_id = null, cross_track_m = null } = {}) {
  return {
    type: "telemetry",
    vehicle: VEHICLE,
    data: {
      v: 1, time_s, position_ned: [0, 0, -12], velocity_ned: [0, 0, 0], lat_deg: 45.4642, lon_deg: 9.19, alt_m: 132,
      attitude_deg: [0, 0, 90], mode: "OFFBOARD", armed: state !== "idle", battery_pct: 80, battery_v: 15.8, gnss_fix: 3, satellites: 14,
      link: { autopilot: true, heartbeat_age_s: 0.2, camera: true }, state, row_index: row_id ? 1 : null, row_id,
      cross_track_m, heading_error_deg: row_id ? 0.5 : null, correction_m: 0.3,
      compensator: { p_m: 0, i_m: 0.3, saturated: false, frozen: line_lost }, line_lost,
    },
  };
}

function progress(time_s, state, row_id = null) {
  return { type: "progress", vehicle: VEHICLE, data: { v: 1, time_s, mission_id: "m1-s1", state, row_index: row_id ? 1 : null, row_id, rows_total: 4, rows_done: 1, along_m: row_id ? 12 : null } };
}

/** An overlay frame message: u32 big-endian n, n bytes of JSON, the JPEG. */
function frame(jpeg, time_s, seq, found) {
  const detection = {
    v: 1, time_s, seq, width: 640, height: 480, found, x_px: found ? 330 : null, angle_deg: found ? 1.5 : null, confidence: found ? 0.8 : 0,
    edges: [], rows_seen: found ? 1 : 0, latency_ms: 40, offset_m: found ? 0.1 : null,
  };
  const head = Buffer.from(JSON.stringify({ vehicle: VEHICLE, meta: { v: 1, time_s, seq, width: 320, height: 240, scale: 2, detection } }));
  const len = Buffer.alloc(4);
  len.writeUInt32BE(head.length);
  return Buffer.concat([len, head, jpeg]);
}

test("the vehicle panel, the camera panel and the plot say the same of every state", { timeout: 120_000 }, async () => {
  const page = b.page;
  let socket = null;
  await page.routeWebSocket(/\/api\/ws$/, (ws) => {
    ws.connectToServer();
    socket = ws;
  });
  await login(page, gcs.url, "olga", PASSWORD);
  await page.goto(gcs.url + `/#/fly/${VEHICLE}`);
  for (let i = 0; i < 100 && !socket; i++) await new Promise((r) => setTimeout(r, 50));
  assert.ok(socket, "the page opened no live WebSocket");
  // A JPEG the browser itself encodes (grass-green, 320x240).
  const jpeg = Buffer.from(await page.evaluate(() => {
    const c = document.createElement("canvas");
    c.width = 320;
    c.height = 240;
    const g = c.getContext("2d");
    g.fillStyle = "#4a6b2f";
    g.fillRect(0, 0, 320, 240);
    return c.toDataURL("image/jpeg").split(",")[1];
  }), "base64");
  const send = (m) => socket.send(JSON.stringify(m));
  socket.send(JSON.stringify({ type: "vehicle", vehicle: VEHICLE, alive: true }));

  const panels = async () => page.evaluate(() => {
    const dd = document.querySelector('[data-status="line_lost"]');
    const state = document.querySelector('[data-status="state"]');
    const cam = document.querySelector(".camera-status");
    const plot = document.getElementById("plot-cross-track");
    return {
      vehicleLine: dd?.getAttribute("data-line") ?? null,
      vehicleLineText: dd?.textContent ?? null,
      vehicleState: state?.textContent ?? null,
      cameraLine: cam?.getAttribute("data-line") ?? null,
      cameraText: cam?.textContent ?? "",
      cameraState: cam?.getAttribute("data-state") ?? null,
      plotLast: plot?.dataset.lastValue ?? null,
    };
  });
  const expectAgree = async (what, line, state) => {
    await page.waitForFunction(([l, s]) => {
      const dd = document.querySelector('[data-status="line_lost"]');
      const cam = document.querySelector(".camera-status");
      return dd?.getAttribute("data-line") === l && cam?.getAttribute("data-line") === l && cam?.getAttribute("data-state") === s;
    }, [line, state], { timeout: 10_000 }).catch(async () => assert.fail(`${what}: ${JSON.stringify(await panels())}`));
    const p = await panels();
    assert.ok(p.cameraText.includes(`Line: ${p.vehicleLineText}`), `${what}: camera "${p.cameraText}", vehicle "${p.vehicleLineText}"`);
    assert.equal(p.vehicleState, state.replace("_", " "), what);
    return p;
  };

  // Idle, a frame without a row: not following a row, in both panels.
  send(telemetry(10, "idle", { cross_track_m: 2.5 }));
  socket.send(frame(jpeg, 10, 1, false));
  const idle = await expectAgree("idle", "not_on_row", "idle");
  // The map shows the vehicle: it no longer says there is nothing to show.
  await page.locator('.leaflet-container[data-view="vehicle"]').waitFor();
  assert.equal(await page.locator(".map-hint").isVisible(), false, "the empty-map hint beside a vehicle");
  assert.equal(idle.plotLast, "", "a cross-track plotted off a row");
  // Transit with a frame that sees a row: still not following one.
  send(telemetry(20, "transit"));
  socket.send(frame(jpeg, 20, 2, true));
  await expectAgree("transit", "not_on_row", "transit");
  // On a row, tracked; one frame without a row does not make it lost.
  send(progress(30, "on_row", "R2"));
  send(telemetry(30.1, "on_row", { row_id: "R2", cross_track_m: 0.12 }));
  socket.send(frame(jpeg, 30.1, 3, false));
  const tracked = await expectAgree("on a row, tracked, a frame without a row", "tracked", "on_row");
  assert.match(tracked.cameraText, /row R2/);
  await page.waitForFunction(() => document.getElementById("plot-cross-track")?.dataset.lastValue === "0.12", null, { timeout: 10_000 });
  await page.locator(".camera[data-found=false]").waitFor();
  // The agent declares the line lost: both say LOST.
  send(telemetry(31, "on_row", { row_id: "R2", line_lost: true, cross_track_m: 0.2 }));
  const lost = await expectAgree("line lost", "lost", "on_row");
  assert.equal(lost.vehicleLineText, "LOST");
  await screenshot(page, "fly-line-lost-1280x800");
  // A progress report newer than the telemetry (returning): both panels
  // take the newer state, and the line is no longer followed.
  send(progress(32, "returning"));
  await expectAgree("progress newer than telemetry", "not_on_row", "returning");
  // Older progress does not win over newer telemetry.
  send(telemetry(33, "on_row", { row_id: "R3", cross_track_m: 0.05 }));
  send(progress(32.5, "transit"));
  await expectAgree("telemetry newer than progress", "tracked", "on_row");

  assert.deepEqual(b.errors, [], "console errors");
});

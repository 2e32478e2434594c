// The Fly page with a fleet, against the demo binary with two vehicles
// beside its first (target/debug/rowpilot-demo --extra-vehicles 2: three
// SITL + agent pairs through the station's own Zenoh router). Every vehicle
// appears on the map with its state; clicking one on the map or in the list
// selects it; a command goes to the vehicle selected when its button was
// pressed, the one the confirmation names, even when the selection changes
// before it is confirmed; and that vehicle, only it, answers. Skipped (with
// a message) without the binary.

import assert from "node:assert/strict";
import fs from "node:fs";
import { after, before, test } from "node:test";
import { DEMO, startDemo, browser, login, screenshot, stop, tempDir } from "./harness.mjs";

const present = fs.existsSync(DEMO);
if (!present) console.log(`fleet test skipped: ${DEMO} does not exist (build it with \`cargo build -p rowpilot-e2e --bin rowpilot-demo\`).`);
const IDS = ["uav", "uav-2", "uav-3"];

let dir, demo, creds, b;

before(async () => {
  if (!present) return;
  dir = tempDir("rowpilot-fleet-");
  ({ demo, creds } = await startDemo(dir, ["--speed", "2", "--vehicle", "uav", "--extra-vehicles", "2"]));
  b = await browser();
});

after(async () => {
  await b?.close();
  if (demo) await stop(demo);
  if (dir) fs.rmSync(dir, { recursive: true, force: true });
});

test("fleet: every vehicle on the map, commands only to the one selected", { skip: present ? false : `${DEMO} does not exist`, timeout: 300_000 }, async () => {
  const page = b.page;
  const commands = [];
  page.on("request", (r) => {
    const m = new URL(r.url()).pathname.match(/^\/api\/vehicles\/([^/]+)\/command$/);
    if (m && r.method() === "POST") commands.push({ vehicle: decodeURIComponent(m[1]), body: r.postDataJSON() });
  });
  await login(page, creds.url, creds.user, creds.password);
  await page.goto(creds.url + "/#/fly");
  // All three listed and drawn on the map, each labelled with its state.
  for (const id of IDS) {
    await page.locator(`button.vehicle[data-vehicle="${id}"]`).waitFor({ timeout: 90_000 });
    await page.locator(`path[data-vehicle="${id}"]`).waitFor({ timeout: 90_000 });
  }
  const labels = await page.locator(".leaflet-tooltip.vehicle-label").allTextContents();
  for (const id of IDS) assert.ok(labels.some((l) => l.startsWith(`${id}: `)), `${id} labelled on the map: ${labels}`);

  // A click on a vehicle's marker selects it.
  await page.locator('path[data-vehicle="uav-2"]').dispatchEvent("click");
  await page.locator('button.vehicle[data-vehicle="uav-2"][aria-pressed="true"]').waitFor();
  await page.locator('path[data-vehicle="uav-2"][data-selected="true"]').waitFor();
  // The station's own counts of the selected vehicle's link.
  await page.waitForFunction(() => /telemetry \d+\.\d Hz, 0 lost \(0\.0 %\), 0 events lost/.test(document.querySelector('[data-status="station_link"]')?.textContent ?? ""), null, { timeout: 30_000 });
  await screenshot(page, "fleet-fly-1280x800");

  // Pause pressed for uav-2; the selection moves to uav-3 while the
  // confirmation is open; the command still goes to uav-2, named in it.
  await page.locator('[data-command="pause"]:not([disabled])').click();
  await page.locator("dialog").getByText("uav-2").first().waitFor();
  await page.evaluate(() => document.querySelector('button.vehicle[data-vehicle="uav-3"]').click());
  await page.locator('button.vehicle[data-vehicle="uav-3"][aria-pressed="true"]').waitFor();
  await page.locator('dialog [data-confirm="yes"]').click();
  await page.getByText(/^Pause sent to uav-2/).waitFor();
  // Abort for the one now selected, uav-3.
  await page.locator('[data-command="abort"]:not([disabled])').click();
  await page.locator("dialog").getByText("uav-3").first().waitFor();
  await page.locator('dialog [data-confirm="yes"]').click();
  await page.getByText(/^Abort sent to uav-3/).waitFor();
  assert.deepEqual(commands, [
    { vehicle: "uav-2", body: { command: "pause" } },
    { vehicle: "uav-3", body: { command: "abort" } },
  ]);
  // Each answered in its own events (accepted or refused: it has no
  // mission), and the first vehicle heard no command at all.
  await page.locator("ol.events li[data-kind^=command_]").first().waitFor({ timeout: 60_000 });
  await page.locator('button.vehicle[data-vehicle="uav-2"]').click();
  await page.locator("ol.events li[data-kind^=command_]").first().waitFor({ timeout: 60_000 });
  await page.locator('button.vehicle[data-vehicle="uav"]').click();
  await page.locator('button.vehicle[data-vehicle="uav"][aria-pressed="true"]').waitFor();
  await page.waitForTimeout(1000);
  assert.equal(await page.locator("ol.events li[data-kind^=command_]").count(), 0);
  assert.deepEqual(b.errors, []);
});

// The live browser test against the demo binary (target/debug/rowpilot-demo:
// SITL + the real agent + rowpilot-gcs in one process, a fresh seeded DB).
// Contract: `rowpilot-demo --db FILE --listen 127.0.0.1:0 --web web/dist
// --speed N` prints on stdout a machine line
// {"url":"http://ADDR","user":"operator","password":"..."}; the DB holds the
// example plant and a planned mission; a vehicle `sitl` comes online.
// From the UI: send the mission, start it, see the overlay frame change and
// the plot advance, wait for a proposal, approve it, see it stored, sent and
// acknowledged by the agent. Skipped (with a message) without the binary.

import assert from "node:assert/strict";
import fs from "node:fs";
import { after, before, test } from "node:test";
import { DEMO, startDemo, apiCall, browser, login, screenshot, stop, tempDir, token } from "./harness.mjs";

const SPEED = process.env.ROWPILOT_DEMO_SPEED ?? "2";
const VEHICLE = process.env.ROWPILOT_DEMO_VEHICLE ?? "sitl";
const present = fs.existsSync(DEMO);
if (!present) console.log(`live test skipped: ${DEMO} does not exist (build it with \`cargo build -p rowpilot-e2e --bin rowpilot-demo\`).`);

let dir, demo, creds, b;

before(async () => {
  if (!present) return;
  dir = tempDir("rowpilot-live-");
  ({ demo, creds } = await startDemo(dir, ["--speed", SPEED]));
  b = await browser();
});

after(async () => {
  await b?.close();
  if (demo) await stop(demo);
  if (dir) fs.rmSync(dir, { recursive: true, force: true });
});

test("live: start from the UI, frames and plots advance, a proposal is approved and acknowledged", { skip: present ? false : `${DEMO} does not exist`, timeout: 600_000 }, async () => {
  const page = b.page;
  await login(page, creds.url, creds.user, creds.password);
  await page.goto(creds.url + `/#/fly/${VEHICLE}`);
  await page.locator(`header [data-vehicle="${VEHICLE}"][data-alive="true"]`).waitFor({ timeout: 60_000 });
  await page.locator(`button.vehicle[data-vehicle="${VEHICLE}"]`).click();
  // Send the demo's stored mission, then start it; each confirmed.
  await page.locator("button[data-send]:not([disabled])").click({ timeout: 30_000 });
  await page.locator('dialog [data-confirm="yes"]').click();
  await page.getByText(/^Sent m\d+/).waitFor({ timeout: 30_000 });
  await page.locator('[data-command="start"]:not([disabled])').click();
  await page.locator('dialog [data-confirm="yes"]').click();
  await page.getByText(/^Start sent/).waitFor();
  // The overlay frame changes; the plot advances.
  const cam = page.locator("section.camera");
  await page.waitForFunction(() => document.querySelector("section.camera")?.hasAttribute("data-seq"), null, { timeout: 180_000 });
  const seq1 = await cam.getAttribute("data-seq");
  await page.waitForFunction((s) => { const v = document.querySelector("section.camera")?.getAttribute("data-seq"); return v && v !== s; }, seq1, { timeout: 60_000 });
  const t1 = Number(await page.locator("#plot-cross-track").getAttribute("data-last-t"));
  await page.waitForFunction((t) => Number(document.getElementById("plot-cross-track")?.dataset.lastT) > t + 1, t1, { timeout: 60_000 });
  assert.ok(Number(await page.locator("#plot-cross-track").getAttribute("data-points")) > 5);
  await screenshot(page, "live-fly-1280x800");
  // A proposal arrives (the header's badge), is approved, stored, sent, acknowledged.
  await page.locator('header .badge:not([hidden])').waitFor({ timeout: 400_000 });
  await page.getByRole("link", { name: /Corrections/ }).click();
  const card = page.locator(".proposal").first();
  await card.waitFor();
  const id = await card.getAttribute("data-proposal");
  await card.getByLabel("Comment").fill("live test approval");
  await card.locator('[data-decide="approve"]').click();
  await page.locator('dialog [data-confirm="yes"]').click();
  await page.getByText(new RegExp(`Proposal #${id} approved: stored, sent to the agent`)).waitFor();
  await page.locator(`#history tr[data-proposal="${id}"] [data-acknowledged="true"]`).waitFor({ timeout: 60_000 });
  await screenshot(page, "live-corrections-1280x800");
  const tok = await token(creds.url, creds.user, creds.password);
  const p = await apiCall(creds.url, tok, "GET", `/api/proposals/${id}`);
  assert.equal(p.json.status, "approved");
  assert.equal(p.json.decision.comment, "live test approval");
  assert.ok(p.json.decision.published_at, "published");
  assert.ok(p.json.decision.acknowledged_at, "acknowledged by the agent");
  // Back on the Fly page: a frame where the row is found, its edges and
  // mid-line drawn over it.
  await page.getByRole("link", { name: "Fly" }).click();
  await page.locator('section.camera[data-found="true"]').waitFor({ timeout: 240_000 });
  await screenshot(page, "live-fly-tracking-1280x800");
  assert.deepEqual(b.errors, []);
});

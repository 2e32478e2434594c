// Test harness for the browser tests: paths of the Rust binaries, a temp
// dir with a real SQLite file, users, a real `rowpilot-gcs serve` on a free
// port (its address parsed from "rowpilot-gcs: listening on http://ADDR"),
// Debian's headless Chromium through playwright-core with a fresh profile,
// and a collector that fails the test on any console error or page error.

import { spawn, execFileSync } from "node:child_process";
import fs from "node:fs";
import os from "node:os";
import path from "node:path";
import { fileURLToPath } from "node:url";
import { chromium } from "playwright-core";

export const WEB = path.resolve(path.dirname(fileURLToPath(import.meta.url)), "..");
export const ROOT = path.resolve(WEB, "..");
export const GCS = path.join(ROOT, "target", "debug", "rowpilot-gcs");
export const DEMO = process.env.ROWPILOT_DEMO ?? path.join(ROOT, "target", "debug", "rowpilot-demo");
export const DIST = path.join(WEB, "dist");
export const RESULTS = path.join(WEB, "test-results");
export const CHROMIUM = process.env.CHROMIUM ?? "/usr/bin/chromium";

fs.mkdirSync(RESULTS, { recursive: true });

export function tempDir(prefix = "rowpilot-web-") {
  return fs.mkdtempSync(path.join(os.tmpdir(), prefix));
}

export function addUser(db, name, role, password) {
  execFileSync(GCS, ["user", "add", name, "--role", role, "--password", password, "--db", db], { stdio: ["ignore", "ignore", "pipe"] });
}

/** Waits for a line matching `re` on a child's stream; resolves with the
 * match. Only whole lines are matched: a line that arrives in two chunks
 * would otherwise match its first half (an address cut after "127"). */
export function waitForLine(child, stream, re, timeoutMs, what) {
  return new Promise((resolve, reject) => {
    let buf = "";
    const timer = setTimeout(() => reject(new Error(`${what}: no line matching ${re} within ${timeoutMs} ms; output so far:\n${buf}`)), timeoutMs);
    const onData = (d) => {
      buf += d.toString();
      const whole = buf.slice(0, buf.lastIndexOf("\n") + 1);
      const m = whole.split("\n").map((l) => re.exec(l)).find((x) => x);
      if (m) {
        clearTimeout(timer);
        child[stream].off("data", onData);
        resolve(m);
      }
    };
    child[stream].on("data", onData);
    child.once("exit", (code) => {
      clearTimeout(timer);
      reject(new Error(`${what} exited (${code}) before printing ${re}; output:\n${buf}`));
    });
  });
}

/** A real ground station on 127.0.0.1:0 over `db`, serving web/dist, without Zenoh; `extra`: more arguments (`--config FILE`). */
export async function startGcs(db, extra = []) {
  const child = spawn(GCS, ["serve", "--db", db, "--listen", "127.0.0.1:0", "--web", DIST, "--no-zenoh", ...extra], { stdio: ["ignore", "pipe", "pipe"] });
  let log = "";
  child.stderr.on("data", (d) => (log += d.toString()));
  const m = await waitForLine(child, "stderr", /rowpilot-gcs: listening on (http:\/\/[0-9.:]+)/, 20_000, "rowpilot-gcs serve");
  return { url: m[1], child, log: () => log, stop: () => stop(child) };
}

export function stop(child) {
  return new Promise((resolve) => {
    if (child.exitCode !== null || child.signalCode !== null) return resolve();
    const t = setTimeout(() => child.kill("SIGKILL"), 5000);
    child.once("exit", () => {
      clearTimeout(t);
      resolve();
    });
    child.kill("SIGTERM");
  });
}

const ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking", "--disable-component-update", "--disable-sync"];

/** A fresh Chromium profile (its own --user-data-dir): its own cookies. */
export async function browser(viewport = { width: 1280, height: 800 }) {
  const profile = tempDir("rowpilot-chromium-");
  const context = await chromium.launchPersistentContext(profile, {
    executablePath: CHROMIUM,
    headless: true,
    args: ARGS,
    viewport,
    acceptDownloads: true,
  });
  const errors = [];
  const watch = (page) => {
    page.on("console", (msg) => {
      if (msg.type() === "error") errors.push(`console error on ${page.url()}: ${msg.text()}`);
    });
    page.on("pageerror", (e) => errors.push(`page error on ${page.url()}: ${e.message}`));
  };
  context.pages().forEach(watch);
  context.on("page", watch);
  const page = context.pages()[0] ?? (await context.newPage());
  return {
    context,
    page,
    errors,
    async close() {
      await context.close();
      fs.rmSync(profile, { recursive: true, force: true });
    },
  };
}

export async function login(page, url, user, password) {
  await page.goto(url + "/");
  await page.getByLabel("User").fill(user);
  await page.getByLabel("Password").fill(password);
  await page.getByRole("button", { name: "Log in" }).click();
  await page.locator("header.topbar .who").filter({ hasText: user }).waitFor();
}

/** A bearer token for API calls from the test itself. */
export async function token(url, user, password) {
  const r = await fetch(url + "/api/login", { method: "POST", headers: { "Content-Type": "application/json" }, body: JSON.stringify({ user, password }) });
  if (!r.ok) throw new Error(`login ${user}: ${r.status} ${await r.text()}`);
  return (await r.json()).token;
}

export async function apiCall(url, tok, method, p, body) {
  const r = await fetch(url + p, {
    method,
    headers: { Authorization: `Bearer ${tok}`, ...(body !== undefined ? { "Content-Type": "application/json" } : {}) },
    body: body !== undefined ? JSON.stringify(body) : undefined,
  });
  const text = await r.text();
  let json = null;
  try {
    json = JSON.parse(text);
  } catch {
    json = text;
  }
  return { status: r.status, json };
}

/** Runs SQL on the test's SQLite file (sqlite3 CLI, else Python's sqlite3). */
export function sql(db, statements) {
  try {
    execFileSync("sqlite3", ["-cmd", ".timeout 5000", db, statements], { stdio: ["ignore", "pipe", "pipe"] });
    return;
  } catch (e) {
    if (e.code !== "ENOENT") throw new Error(`sqlite3: ${e.stderr?.toString() ?? e.message}`);
  }
  execFileSync("python3", ["-c", "import sqlite3,sys; c=sqlite3.connect(sys.argv[1], timeout=5); c.executescript(sys.argv[2]); c.commit()", db, statements]);
}

export function screenshot(page, name) {
  return page.screenshot({ path: path.join(RESULTS, `${name}.png`) });
}

/**
 * Starts the demo binary with `args` (its database in `dir`) and waits for
 * its machine line {"url","user","password",...}: { demo, creds, log() }.
 */
export async function startDemo(dir, args) {
  const demo = spawn(DEMO, ["--db", path.join(dir, "demo.db"), "--listen", "127.0.0.1:0", "--web", DIST, ...args], { stdio: ["ignore", "pipe", "pipe"] });
  let log = "";
  demo.stderr.on("data", (d) => (log += d.toString()));
  const creds = await new Promise((resolve, reject) => {
    let out = "";
    const timer = setTimeout(() => reject(new Error(`rowpilot-demo printed no {"url",...} line within 120 s; stdout:\n${out}\nstderr:\n${log}`)), 120_000);
    demo.stdout.on("data", (d) => {
      out += d.toString();
      for (const line of out.split("\n")) {
        const t = line.trim();
        if (!t.startsWith("{")) continue;
        try {
          const j = JSON.parse(t);
          if (j.url && j.user && j.password) {
            clearTimeout(timer);
            resolve(j);
          }
        } catch {
          /* not the machine line yet */
        }
      }
    });
    demo.once("exit", (c) => reject(new Error(`rowpilot-demo exited (${c}) before printing its address; stderr:\n${log}`)));
  });
  return { demo, creds, log: () => log };
}


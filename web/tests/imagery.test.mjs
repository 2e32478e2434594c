// Browser tests of the map imagery against a real rowpilot-gcs: a tile
// server on loopback (node's http, PNGs drawn here) named in a station
// file (--config); the empty map (readable: a hint, grid labels that never
// overlap, the configured home); a GeoJSON plant over the station's tiles
// with their attribution and the layer switch; "Cache this plant" with its
// progress; then the tile server stopped and a fresh browser shown the
// plant over the cached tiles; an orthophoto GeoTIFF written here imported
// from the Plan page, drawn under the rows, and deleted; screenshots for
// docs/user-guide.md; no console error.

import assert from "node:assert/strict";
import fs from "node:fs";
import http from "node:http";
import path from "node:path";
import zlib from "node:zlib";
import { after, before, describe, test } from "node:test";
import { addUser, apiCall, browser, login, screenshot, startGcs, tempDir, token } from "./harness.mjs";

const LAT0 = 45.5;
const LON0 = 9.2;
const M_LAT = 111_132;
const M_LON = 78_030;
const PASSWORD = "secret-password";

/** A PNG of w x h px from a function (x, y) -> [r, g, b]. */
function png(w, h, rgb) {
  const raw = Buffer.alloc((w * 3 + 1) * h);
  for (let y = 0; y < h; y++) {
    raw[y * (w * 3 + 1)] = 0;
    for (let x = 0; x < w; x++) {
      const [r, g, b] = rgb(x, y);
      const o = y * (w * 3 + 1) + 1 + x * 3;
      raw[o] = r;
      raw[o + 1] = g;
      raw[o + 2] = b;
    }
  }
  const chunk = (type, data) => {
    const len = Buffer.alloc(4);
    len.writeUInt32BE(data.length);
    const td = Buffer.concat([Buffer.from(type, "ascii"), data]);
    const crc = Buffer.alloc(4);
    crc.writeUInt32BE(zlib.crc32(td));
    return Buffer.concat([len, td, crc]);
  };
  const ihdr = Buffer.alloc(13);
  ihdr.writeUInt32BE(w, 0);
  ihdr.writeUInt32BE(h, 4);
  ihdr.set([8, 2, 0, 0, 0], 8);
  return Buffer.concat([Buffer.from([0x89, 0x50, 0x4e, 0x47, 0x0d, 0x0a, 0x1a, 0x0a]), chunk("IHDR", ihdr), chunk("IDAT", zlib.deflateSync(raw)), chunk("IEND", Buffer.alloc(0))]);
}

/** A field-like tile: earthy tones varying with the tile, lighter lanes. */
function tilePng(z, x, y) {
  const base = [[112, 128, 84], [128, 136, 92], [104, 118, 80], [136, 128, 98]][(x + 2 * y) % 4];
  return png(256, 256, (px, py) => ((px + py * 3) % 64 < 6 ? base.map((c) => c + 18) : base));
}

/** A tile server on 127.0.0.1:0: /{z}/{x}/{y}.png; counts what it serves. */
async function tileServer() {
  const served = [];
  const server = http.createServer((req, res) => {
    const m = /^\/(\d+)\/(\d+)\/(\d+)\.png$/.exec(req.url ?? "");
    if (!m) {
      res.writeHead(404).end();
      return;
    }
    served.push(req.url);
    res.writeHead(200, { "Content-Type": "image/png" }).end(tilePng(+m[1], +m[2], +m[3]));
  });
  await new Promise((r) => server.listen(0, "127.0.0.1", r));
  return {
    url: `http://127.0.0.1:${server.address().port}`,
    served,
    stop: () => new Promise((r) => {
      server.closeAllConnections();
      server.close(r);
    }),
  };
}

/** A baseline GeoTIFF (uncompressed RGB, EPSG:4326) over the plant: the
 * four rows as dark panels on grass, 5 cm per pixel, 10 m around them. */
function geotiff() {
  const sx = 0.05 / M_LON;
  const sy = 0.05 / M_LAT;
  const west = LON0 - 10 / M_LON;
  const north = LAT0 + 60 / M_LAT;
  const w = 600; // 30 m
  const h = 1400; // 70 m
  const pixels = Buffer.alloc(w * h * 3);
  for (let r = 0; r < h; r++) {
    const n = 60 - r * 0.05; // metres north of LAT0
    for (let c = 0; c < w; c++) {
      const e = -10 + c * 0.05; // metres east of LON0
      const onRow = n >= 0 && n <= 50 && [0, 5, 10, 15].some((re) => Math.abs(e - re) <= 1.0);
      const frame = onRow && (Math.abs(((n * 10) % 17) - 8) < 0.4 || [0, 5, 10, 15].some((re) => Math.abs(Math.abs(e - re) - 1.0) < 0.06));
      const px = frame ? [170, 175, 185] : onRow ? [32, 48, 92] : [(96 + ((r * 7 + c * 3) % 23)), 118 + ((r + c) % 19), 70];
      pixels.set(px, (r * w + c) * 3);
    }
  }
  // IFD entries: tag, type (3 SHORT, 4 LONG, 12 DOUBLE), count, value.
  const entries = [
    [256, 4, 1, w],
    [257, 4, 1, h],
    [258, 3, 3, [8, 8, 8]],
    [259, 3, 1, 1],
    [262, 3, 1, 2],
    [273, 4, 1, "pixels"],
    [277, 3, 1, 3],
    [278, 4, 1, h],
    [279, 4, 1, pixels.length],
    [284, 3, 1, 1],
    [33550, 12, 3, [sx, sy, 0]],
    [33922, 12, 6, [0, 0, 0, west, north, 0]],
    [34735, 3, 16, [1, 1, 0, 3, 1024, 0, 1, 2, 1025, 0, 1, 1, 2048, 0, 1, 4326]],
  ];
  const size = { 3: 2, 4: 4, 12: 8 };
  const ifdOffset = 8;
  const ifdSize = 2 + entries.length * 12 + 4;
  let extra = ifdOffset + ifdSize;
  const blobs = [];
  const ifd = Buffer.alloc(ifdSize);
  ifd.writeUInt16LE(entries.length, 0);
  let pixelsAt = 0;
  const placeholders = [];
  entries.forEach(([tag, type, count, value], i) => {
    const o = 2 + i * 12;
    ifd.writeUInt16LE(tag, o);
    ifd.writeUInt16LE(type, o + 2);
    ifd.writeUInt32LE(count, o + 4);
    const values = Array.isArray(value) ? value : [value];
    const bytes = size[type] * count;
    const write = (buf, at) => values.forEach((v, k) => {
      if (type === 3) buf.writeUInt16LE(v, at + k * 2);
      else if (type === 4) buf.writeUInt32LE(v, at + k * 4);
      else buf.writeDoubleLE(v, at + k * 8);
    });
    if (value === "pixels") {
      placeholders.push(o + 8);
    } else if (bytes <= 4) {
      write(ifd, o + 8);
    } else {
      const b = Buffer.alloc(bytes);
      write(b, 0);
      ifd.writeUInt32LE(extra, o + 8);
      blobs.push(b);
      extra += bytes;
    }
  });
  pixelsAt = extra;
  for (const p of placeholders) ifd.writeUInt32LE(pixelsAt, p);
  const header = Buffer.from([0x49, 0x49, 42, 0, ifdOffset, 0, 0, 0]);
  return Buffer.concat([header, ifd, ...blobs, pixels]);
}

function plantGeoJson() {
  return {
    type: "FeatureCollection",
    features: [0, 1, 2, 3].map((i) => ({
      type: "Feature",
      properties: { id: `R${i + 1}`, width_m: 2.0, panel_height_m: 1.0 },
      geometry: { type: "LineString", coordinates: [[LON0 + (i * 5) / M_LON, LAT0], [LON0 + (i * 5) / M_LON, LAT0 + 50 / M_LAT]] },
    })),
  };
}

/** The grid's drawn labels (the canvas lists their extents along their
 * axis): none touches another. */
async function assertLabelsApart(page) {
  const labels = await page.locator("canvas.metric-grid").getAttribute("data-labels");
  const parsed = (labels ?? "").split(";").filter(Boolean).map((s) => {
    const [axis, rest] = s.split(":");
    const [from, to] = rest.split(",").map(Number);
    return { axis, from, to };
  });
  for (const axis of ["n", "e"]) {
    const l = parsed.filter((x) => x.axis === axis).sort((a, b) => a.from - b.from);
    for (let i = 1; i < l.length; i++) assert.ok(l[i].from >= l[i - 1].to, `${axis} labels ${JSON.stringify(l[i - 1])} and ${JSON.stringify(l[i])} overlap`);
  }
  return parsed.length;
}

/** Waits until the map's tiles of a layer class are all loaded; their count. */
async function tilesLoaded(page, cls) {
  await page.waitForFunction((c) => {
    const imgs = [...document.querySelectorAll(`.${c} img.leaflet-tile`)];
    return imgs.length > 0 && imgs.every((i) => i.complete && i.naturalWidth > 0 && i.classList.contains("leaflet-tile-loaded"));
  }, cls, { timeout: 30_000 });
  return page.locator(`.${cls} img.leaflet-tile`).count();
}

let dir;
const cleanups = [];

before(() => {
  dir = tempDir("rowpilot-imagery-");
});

after(async () => {
  for (const f of cleanups.reverse()) await f();
  if (dir) fs.rmSync(dir, { recursive: true, force: true });
});

describe("an empty map", () => {
  test("without a plant, vehicle or home: a hint and a grid whose labels never overlap", async () => {
    const db = path.join(dir, "empty.db");
    addUser(db, "olga", "operator", PASSWORD);
    const gcs = await startGcs(db);
    const b = await browser();
    cleanups.push(() => gcs.stop(), () => b.close());
    await login(b.page, gcs.url, "olga", PASSWORD);
    const map = b.page.locator(".map[data-ready=true]");
    await map.waitFor();
    assert.equal(await map.getAttribute("data-view"), "world");
    await b.page.getByRole("note").filter({ hasText: "No plant, vehicle or home position" }).waitFor();
    // The whole world: no metric grid (it would be meaningless), said so.
    assert.equal(await b.page.locator("canvas.metric-grid").getAttribute("data-spacing"), "0");
    // Zoomed in step by step: at every zoom the labels stay apart.
    let drawn = 0;
    for (let i = 0; i < 14; i++) {
      await b.page.locator(".leaflet-control-zoom-in").click();
      await b.page.waitForTimeout(300);
      drawn = Math.max(drawn, await assertLabelsApart(b.page));
    }
    assert.ok(drawn > 4, "the grid drew labels once zoomed in");
    await screenshot(b.page, "imagery-empty-map-1280x800");
    assert.deepEqual(b.errors, []);
  });

  test("with a home in the station file: the map opens there", async () => {
    const db = path.join(dir, "home.db");
    addUser(db, "olga", "operator", PASSWORD);
    const conf = path.join(dir, "home.toml");
    fs.writeFileSync(conf, `[map]\nhome = { lat_deg = ${LAT0}, lon_deg = ${LON0}, zoom = 17 }\n`);
    const gcs = await startGcs(db, ["--config", conf]);
    const b = await browser();
    cleanups.push(() => gcs.stop(), () => b.close());
    await login(b.page, gcs.url, "olga", PASSWORD);
    const map = b.page.locator(".map[data-ready=true]");
    await map.waitFor();
    assert.equal(await map.getAttribute("data-view"), "home");
    assert.equal(await b.page.getByRole("note").isHidden(), true);
    // At zoom 17 the grid is drawn, its labels apart.
    assert.ok(Number(await b.page.locator("canvas.metric-grid").getAttribute("data-spacing")) > 0);
    assert.ok((await assertLabelsApart(b.page)) > 2);
    assert.deepEqual(b.errors, []);
  });
});

describe("imagery from the station's tile source", () => {
  let tiles, gcs, db, conf, op;

  before(async () => {
    tiles = await tileServer();
    db = path.join(dir, "tiles.db");
    addUser(db, "olga", "operator", PASSWORD);
    addUser(db, "vic", "viewer", PASSWORD);
    conf = path.join(dir, "tiles.toml");
    fs.writeFileSync(conf, `[imagery]\nurl = "${tiles.url}/{z}/{x}/{y}.png"\nattribution = "Test tiles <b>loopback</b>"\nmax_zoom = 19\n`);
    gcs = await startGcs(db, ["--config", conf]);
    cleanups.push(() => gcs.stop(), () => tiles.stop());
    const tok = await token(gcs.url, "olga", PASSWORD);
    const r = await fetch(gcs.url + "/api/plants/import?name=Imagery%20plant", { method: "POST", headers: { Authorization: `Bearer ${tok}`, "Content-Type": "application/geo+json" }, body: JSON.stringify(plantGeoJson()) });
    assert.equal(r.status, 201, await r.text());
    op = await browser();
    cleanups.push(() => op.close());
  });

  test("the plant's rows over the tiles, the attribution shown as text, the layer switch", async () => {
    const page = op.page;
    await login(page, gcs.url, "olga", PASSWORD);
    await page.locator(".map[data-imagery=source][data-view=plant]").waitFor();
    const n = await tilesLoaded(page, "imagery-source");
    assert.ok(n >= 4, `${n} tiles`);
    assert.ok(tiles.served.length >= 4);
    // The attribution as the station file wrote it: text, not markup.
    const attribution = page.locator(".leaflet-control-attribution");
    assert.match(await attribution.innerText(), /Test tiles <b>loopback<\/b>/);
    assert.equal(await attribution.locator("b").count(), 0);
    // The rows are drawn over the tiles.
    assert.ok((await page.locator(".leaflet-overlay-pane path").count()) >= 4);
    // The switch: imagery off, then on.
    const box = page.getByRole("checkbox", { name: "Imagery" });
    await box.uncheck();
    await page.waitForFunction(() => document.querySelectorAll(".imagery-source").length === 0);
    await box.check();
    await tilesLoaded(page, "imagery-source");
    await page.getByText(/Tiles from the ground station: Test tiles/).waitFor();
  });

  test("caches the plant, with progress", async () => {
    const page = op.page;
    const button = page.getByRole("button", { name: "Cache this plant" });
    assert.equal(await button.isEnabled(), true);
    await button.click();
    await page.getByText(/^Plant cached: (\d+) \/ \1 tiles/).waitFor({ timeout: 60_000 });
    const progress = page.getByRole("progressbar", { name: "tiles cached" });
    assert.equal(await progress.getAttribute("value"), await progress.getAttribute("max"));
    const info = await apiCall(gcs.url, await token(gcs.url, "olga", PASSWORD), "GET", "/api/imagery");
    assert.ok(info.json.cached_tiles >= Number(await progress.getAttribute("max")));
    await page.getByText(new RegExp(`${info.json.cached_tiles} tiles cached for use offline`)).waitFor();
    assert.deepEqual(op.errors, []);
  });

  test("with the tile server stopped, a new browser sees the plant over the cached tiles", async () => {
    await tiles.stop();
    const before = tiles.served.length;
    const b = await browser();
    cleanups.push(() => b.close());
    const answers = new Map();
    b.page.on("response", (r) => {
      if (r.url().includes("/api/imagery/tiles/")) answers.set(r.url(), `${r.status()} ${r.headers()["x-tile-missing"] ?? "cached"}`);
    });
    await login(b.page, gcs.url, "vic", PASSWORD);
    await b.page.locator(".map[data-imagery=source][data-view=plant]").waitFor();
    await b.page.waitForTimeout(800);
    const n = await tilesLoaded(b.page, "imagery-source");
    assert.ok(n >= 4);
    // Every tile the plant's view shows came from the server's cache (the
    // world view before the plant loaded may have asked for others).
    const shown = await b.page.locator(".imagery-source img.leaflet-tile").evaluateAll((imgs) => imgs.map((i) => i.src));
    const bad = shown.map((u) => `${u} ${answers.get(u)}`).filter((a) => !a.endsWith("200 cached"));
    assert.deepEqual(bad, [], "every tile of the plant's view came from the cache");
    assert.equal(tiles.served.length, before);
    await b.page.waitForTimeout(500);
    await screenshot(b.page, "imagery-plan-offline-1280x800");
    assert.deepEqual(b.errors, []);
  });

  test("imports an orthophoto from the Plan page, draws it under the rows, deletes it", async () => {
    const page = op.page;
    await page.getByLabel("GeoTIFF").setInputFiles({ name: "odm_orthophoto.tif", mimeType: "image/tiff", buffer: geotiff() });
    await page.getByLabel("Orthophoto name").fill("Mapping flight");
    await page.getByRole("button", { name: "Import orthophoto" }).click();
    await page.getByText(/Imported orthophoto #1 “Mapping flight” \(EPSG:4326, zoom \d+–\d+\)/).waitFor({ timeout: 60_000 });
    await page.locator(".map[data-orthophotos='1']").waitFor();
    await page.getByRole("checkbox", { name: "Orthophoto: Mapping flight" }).waitFor();
    // The map, still on the plant, shows the orthophoto's tiles.
    const n = await tilesLoaded(page, "imagery-ortho");
    assert.ok(n >= 1);
    await page.waitForTimeout(500);
    await screenshot(page, "imagery-orthophoto-1280x800");
    // A file that is no GeoTIFF: the server's reason shown.
    await page.getByLabel("GeoTIFF").setInputFiles({ name: "notes.tif", mimeType: "image/tiff", buffer: Buffer.from("not a tiff at all") });
    await page.getByRole("button", { name: "Import orthophoto" }).click();
    await page.getByText(/Import refused: not a readable TIFF/).waitFor();
    // The browser logs the refused upload (422) as a console error: the
    // one expected.
    await page.waitForTimeout(200);
    const unexpected = op.errors.filter((e) => !/status of 422/.test(e));
    assert.deepEqual(unexpected, []);
    op.errors.length = 0;
    // Deleted: gone from the list and the map.
    await page.getByRole("button", { name: "delete orthophoto Mapping flight" }).click();
    await page.getByText("Deleted orthophoto #1.").waitFor();
    await page.locator(".map[data-orthophotos='0']").waitFor();
    assert.equal(await page.locator(".imagery-ortho").count(), 0);
    assert.deepEqual(op.errors, []);
  });

  test("a viewer sees the imagery but neither the cache nor the import controls", async () => {
    const b = await browser();
    cleanups.push(() => b.close());
    await login(b.page, gcs.url, "vic", PASSWORD);
    await b.page.locator(".map[data-imagery=source]").waitFor();
    await b.page.getByRole("heading", { name: "Imagery" }).waitFor();
    assert.equal(await b.page.getByRole("button", { name: "Cache this plant" }).count(), 0);
    assert.equal(await b.page.getByRole("button", { name: "Import orthophoto" }).count(), 0);
    assert.deepEqual(b.errors, []);
  });
});

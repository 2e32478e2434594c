// The Fly page's camera panel: the latest overlay frame (the JPEG of a
// binary WebSocket message) in an <img>, and over it a <canvas> with the
// detection attached to that frame: the target Row's edges, its MidLine
// (x_px where it crosses the image's middle row, angle_deg from image-up,
// clockwise) and the image centre; confidence, latency and offset below,
// and the vehicle's mission state and line as the vehicle panel has them
// (vehicleState.ts): a frame without a row says so of itself only.

import { el, num } from "./dom";
import type { OverlayFrame } from "./types";
import type { VehicleState } from "./vehicleState";

export class CameraPanel {
  readonly root: HTMLElement;
  private img: HTMLImageElement;
  private canvas: HTMLCanvasElement;
  private info: HTMLElement;
  private status: HTMLElement;
  private url: string | null = null;

  constructor() {
    this.img = el("img", { alt: "latest camera frame from the vehicle", class: "camera-img" });
    this.canvas = el("canvas", { class: "camera-overlay", "aria-hidden": "true" });
    this.info = el("div", { class: "camera-info" }, "No camera frame yet.");
    this.status = el("div", { class: "camera-status", "data-line": "no_telemetry" }, "Line: no telemetry yet");
    this.root = el("section", { class: "camera panel", "aria-label": "camera" },
      el("h2", {}, "Camera"),
      this.status,
      el("div", { class: "camera-view" }, this.img, this.canvas),
      this.info);
  }

  clear(): void {
    if (this.url) URL.revokeObjectURL(this.url);
    this.url = null;
    this.img.removeAttribute("src");
    this.canvas.getContext("2d")?.clearRect(0, 0, this.canvas.width, this.canvas.height);
    this.info.textContent = "No camera frame yet.";
    delete this.root.dataset.seq;
    delete this.root.dataset.found;
  }

  /** The vehicle's state, as every panel of the page shows it. */
  setState(s: VehicleState): void {
    const text = `Line: ${s.lineLabel}${s.row ? ` (row ${s.row})` : ""} · ${s.state ? s.state.replace("_", " ") : "no mission state"}`;
    if (this.status.textContent !== text) this.status.textContent = text;
    this.status.dataset.line = s.line;
    this.status.dataset.state = s.state ?? "";
    this.status.classList.toggle("alarm", s.line === "lost");
  }

  show(f: OverlayFrame): void {
    const old = this.url;
    // Copy the JPEG bytes out of the shared message buffer.
    this.url = URL.createObjectURL(new Blob([f.jpeg.slice()], { type: "image/jpeg" }));
    this.img.src = this.url;
    if (old) setTimeout(() => URL.revokeObjectURL(old), 1000);
    this.drawDetection(f);
    this.root.dataset.seq = String(f.meta.seq);
    this.root.dataset.found = String(f.meta.detection.found);
  }

  private drawDetection(f: OverlayFrame): void {
    const d = f.meta.detection;
    const W = d.width || Math.round(f.meta.width * f.meta.scale);
    const H = d.height || Math.round(f.meta.height * f.meta.scale);
    const c = this.canvas;
    c.width = W;
    c.height = H;
    const g = c.getContext("2d");
    if (!g) return;
    g.clearRect(0, 0, W, H);
    const lw = Math.max(2, W / 200);
    // Image centre (where the vehicle is).
    g.strokeStyle = "rgba(255,255,255,0.9)";
    g.lineWidth = lw / 2;
    g.beginPath();
    g.moveTo(W / 2 - W / 30, H / 2);
    g.lineTo(W / 2 + W / 30, H / 2);
    g.moveTo(W / 2, H / 2 - W / 30);
    g.lineTo(W / 2, H / 2 + W / 30);
    g.stroke();
    // Row edges.
    g.strokeStyle = "#ffd600";
    g.lineWidth = lw;
    for (const e of d.edges) {
      g.beginPath();
      g.moveTo(e.x0, e.y0);
      g.lineTo(e.x1, e.y1);
      g.stroke();
    }
    // MidLine.
    if (d.found && d.x_px !== null && d.angle_deg !== null) {
      const a = (d.angle_deg * Math.PI) / 180;
      const [dx, dy] = [Math.sin(a), -Math.cos(a)];
      const k = H; // long enough to cross the image
      g.strokeStyle = "#00e5ff";
      g.setLineDash([lw * 4, lw * 2]);
      g.lineWidth = lw;
      g.beginPath();
      g.moveTo(d.x_px - dx * k, H / 2 - dy * k);
      g.lineTo(d.x_px + dx * k, H / 2 + dy * k);
      g.stroke();
      g.setLineDash([]);
      g.fillStyle = "#00e5ff";
      g.beginPath();
      g.arc(d.x_px, H / 2, lw * 2, 0, 2 * Math.PI);
      g.fill();
    } else {
      g.fillStyle = "rgba(211,47,47,0.85)";
      g.font = `${Math.round(H / 12)}px system-ui, sans-serif`;
      g.fillText("no row in this frame", W / 20, H / 8);
    }
    this.info.replaceChildren(
      el("span", {}, `frame ${f.meta.seq}`),
      el("span", { class: "camera-confidence" }, `confidence ${num(d.confidence * 100, 0)} %`),
      el("span", {}, `latency ${num(d.latency_ms, 0)} ms`),
      el("span", {}, `offset ${num(d.offset_m, 2, "m")}`),
      el("span", {}, `mid-line ${d.found ? `x ${num(d.x_px, 0)} px, ${num(d.angle_deg, 1)}°` : "not found"}`),
      el("span", {}, `rows seen ${d.rows_seen}`),
    );
  }
}

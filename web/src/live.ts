// The live link: one WebSocket to GET /api/ws (reconnecting), decoding its
// JSON text messages and binary overlay frames (u32 big-endian length n,
// n bytes of JSON {vehicle, meta: OverlayMeta}, then the JPEG), and the
// Fleet: what is known of each vehicle (online, latest Telemetry,
// DetectionMsg, Progress, frame, its track and plot history), shared by the
// header bar and the Fly page.

import type { AgentEvent, DetectionMsg, FrameHead, LiveMessage, OverlayFrame, Progress, Proposal, Telemetry } from "./types";
import { plottedCrossTrack } from "./vehicleState";

export type LinkState = "connecting" | "open" | "closed";

/** Splits a binary overlay-frame message. */
export function parseFrame(buf: ArrayBuffer): OverlayFrame {
  const view = new DataView(buf);
  if (buf.byteLength < 4) throw new Error("overlay frame shorter than its length field");
  const n = view.getUint32(0, false);
  if (4 + n > buf.byteLength) throw new Error(`overlay frame: metadata of ${n} bytes in ${buf.byteLength}`);
  const head = JSON.parse(new TextDecoder().decode(new Uint8Array(buf, 4, n))) as FrameHead;
  return { vehicle: head.vehicle, meta: head.meta, jpeg: new Uint8Array(buf, 4 + n) };
}

/** One point of the Fly page's plots. */
export interface PlotPoint {
  t: number;
  crossTrack: number | null;
  headingError: number | null;
  correction: number;
}

export interface VehicleLive {
  id: string;
  alive: boolean;
  telemetry: Telemetry | null;
  /** performance.now() of the latest message from the vehicle. */
  lastHeardMs: number | null;
  detection: DetectionMsg | null;
  progress: Progress | null;
  frame: OverlayFrame | null;
  frames: number;
  /** Recent positions [lat, lon]. */
  track: [number, number][];
  plot: PlotPoint[];
  events: AgentEvent[];
}

const TRACK_MAX = 20_000;
const PLOT_MAX_S = 900;
const EVENTS_MAX = 200;

interface LiveEvents {
  state: LinkState;
  vehicle: VehicleLive;
  frame: VehicleLive;
  proposal: { vehicle: string; id: number; data: Proposal };
  event: { vehicle: string; data: AgentEvent };
}

type Sets = { [K in keyof LiveEvents]: Set<(v: LiveEvents[K]) => void> };

export class Live {
  state: LinkState = "closed";
  readonly vehicles = new Map<string, VehicleLive>();
  private ws: WebSocket | null = null;
  private retryMs = 1000;
  private stopped = true;
  private timer: number | undefined;
  private sets: Sets = { state: new Set(), vehicle: new Set(), frame: new Set(), proposal: new Set(), event: new Set() };

  /** Listens; returns the function that stops listening. */
  on<K extends keyof LiveEvents>(kind: K, f: (v: LiveEvents[K]) => void): () => void {
    const set = this.sets[kind] as Set<(v: LiveEvents[K]) => void>;
    set.add(f);
    return () => {
      set.delete(f);
    };
  }

  private emit<K extends keyof LiveEvents>(kind: K, v: LiveEvents[K]): void {
    for (const f of this.sets[kind] as Set<(v: LiveEvents[K]) => void>) {
      try {
        f(v);
      } catch (e) {
        console.warn("live listener failed", e);
      }
    }
  }

  start(): void {
    this.stopped = false;
    this.connect();
  }

  stop(): void {
    this.stopped = true;
    clearTimeout(this.timer);
    this.ws?.close();
    this.ws = null;
    this.setState("closed");
  }

  private setState(s: LinkState): void {
    this.state = s;
    this.emit("state", s);
  }

  private connect(): void {
    if (this.stopped) return;
    const url = `${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/api/ws`;
    this.setState("connecting");
    const ws = new WebSocket(url);
    ws.binaryType = "arraybuffer";
    this.ws = ws;
    ws.onopen = () => {
      this.retryMs = 1000;
      this.setState("open");
    };
    ws.onmessage = (ev) => this.onMessage(ev.data);
    ws.onclose = () => {
      if (this.ws !== ws) return;
      this.ws = null;
      this.setState("closed");
      if (!this.stopped) {
        this.timer = window.setTimeout(() => this.connect(), this.retryMs);
        this.retryMs = Math.min(this.retryMs * 2, 10_000);
      }
    };
  }

  vehicle(id: string): VehicleLive {
    let v = this.vehicles.get(id);
    if (!v) {
      v = { id, alive: false, telemetry: null, lastHeardMs: null, detection: null, progress: null, frame: null, frames: 0, track: [], plot: [], events: [] };
      this.vehicles.set(id, v);
    }
    return v;
  }

  private onMessage(data: unknown): void {
    if (data instanceof ArrayBuffer) {
      let f: OverlayFrame;
      try {
        f = parseFrame(data);
      } catch (e) {
        console.warn("bad overlay frame", e);
        return;
      }
      const v = this.vehicle(f.vehicle);
      v.frame = f;
      v.frames++;
      v.lastHeardMs = performance.now();
      this.emit("frame", v);
      return;
    }
    let m: LiveMessage;
    try {
      m = JSON.parse(String(data)) as LiveMessage;
    } catch {
      console.warn("live: a text message that is not JSON");
      return;
    }
    const v = this.vehicle(m.vehicle);
    switch (m.type) {
      case "vehicle":
        v.alive = m.alive;
        break;
      case "telemetry": {
        const t = m.data;
        v.alive = true;
        v.telemetry = t;
        v.lastHeardMs = performance.now();
        if (t.lat_deg !== null && t.lon_deg !== null) {
          const last = v.track[v.track.length - 1];
          if (!last || last[0] !== t.lat_deg || last[1] !== t.lon_deg) v.track.push([t.lat_deg, t.lon_deg]);
          if (v.track.length > TRACK_MAX) v.track.splice(0, v.track.length - TRACK_MAX);
        }
        const lastP = v.plot[v.plot.length - 1];
        if (lastP && t.time_s < lastP.t - 1) v.plot = []; // the vehicle rebooted
        v.plot.push({ t: t.time_s, crossTrack: plottedCrossTrack(t), headingError: t.heading_error_deg, correction: t.correction_m });
        while (v.plot.length > 0 && v.plot[0].t < t.time_s - PLOT_MAX_S) v.plot.shift();
        break;
      }
      case "detection":
        v.detection = m.data;
        v.lastHeardMs = performance.now();
        break;
      case "progress":
        v.progress = m.data;
        v.lastHeardMs = performance.now();
        break;
      case "event":
        v.events.push(m.data);
        if (v.events.length > EVENTS_MAX) v.events.shift();
        v.lastHeardMs = performance.now();
        this.emit("event", { vehicle: m.vehicle, data: m.data });
        break;
      case "proposal":
        this.emit("proposal", { vehicle: m.vehicle, id: m.id, data: m.data });
        break;
    }
    this.emit("vehicle", v);
  }
}

export const live = new Live();

// A live time-series plot on a <canvas> (no chart library): the last
// window of a few series against vehicle time, autoscaled, with a zero line,
// a legend with the latest values, and the count of points drawn exposed as
// data-points / data-last-t / data-last-value (the first series' latest,
// empty when it has none): what the tests watch.

export interface Series {
  name: string;
  unit: string;
  color: string;
}

export class TimePlot {
  private pending = false;
  private data: { t: number; v: (number | null)[] }[] = [];

  constructor(
    readonly canvas: HTMLCanvasElement,
    readonly series: Series[],
    public windowS = 180,
  ) {}

  set(points: { t: number; v: (number | null)[] }[]): void {
    this.data = points;
    this.schedule();
  }

  private schedule(): void {
    if (this.pending) return;
    this.pending = true;
    requestAnimationFrame(() => {
      this.pending = false;
      this.draw();
    });
  }

  draw(): void {
    const c = this.canvas;
    const dpr = window.devicePixelRatio || 1;
    const w = c.clientWidth || 300;
    const h = c.clientHeight || 120;
    if (c.width !== Math.round(w * dpr) || c.height !== Math.round(h * dpr)) {
      c.width = Math.round(w * dpr);
      c.height = Math.round(h * dpr);
    }
    const g = c.getContext("2d");
    if (!g) return;
    g.setTransform(dpr, 0, 0, dpr, 0, 0);
    g.clearRect(0, 0, w, h);
    const left = 42, right = 8, top = 18, bottom = 18;
    const pw = w - left - right, ph = h - top - bottom;
    g.fillStyle = "#fff";
    g.fillRect(left, top, pw, ph);
    const last = this.data.length ? this.data[this.data.length - 1].t : 0;
    const t0 = last - this.windowS;
    const shown = this.data.filter((p) => p.t >= t0);
    let lim = 0.1;
    for (const p of shown) for (const v of p.v) if (v !== null && Number.isFinite(v)) lim = Math.max(lim, Math.abs(v));
    lim = niceCeil(lim * 1.1);
    const x = (t: number) => left + ((t - t0) / this.windowS) * pw;
    const y = (v: number) => top + ph / 2 - (v / lim) * (ph / 2);
    // Axes and grid.
    g.strokeStyle = "#ccd";
    g.lineWidth = 1;
    g.strokeRect(left + 0.5, top + 0.5, pw, ph);
    g.beginPath();
    g.moveTo(left, Math.round(y(0)) + 0.5);
    g.lineTo(left + pw, Math.round(y(0)) + 0.5);
    g.stroke();
    g.fillStyle = "#445";
    g.font = "10px system-ui, sans-serif";
    g.textAlign = "right";
    g.fillText(`+${fmt(lim)}`, left - 4, top + 8);
    g.fillText("0", left - 4, y(0) + 3);
    g.fillText(`-${fmt(lim)}`, left - 4, top + ph);
    g.textAlign = "left";
    g.fillText(`-${Math.round(this.windowS)} s`, left, h - 4);
    g.textAlign = "right";
    g.fillText(shown.length ? `t = ${last.toFixed(1)} s` : "no data yet", left + pw, h - 4);
    // Series.
    this.series.forEach((s, k) => {
      g.strokeStyle = s.color;
      g.lineWidth = 1.5;
      g.beginPath();
      let pen = false;
      for (const p of shown) {
        const v = p.v[k];
        if (v === null || !Number.isFinite(v)) {
          pen = false;
          continue;
        }
        if (pen) g.lineTo(x(p.t), y(v));
        else g.moveTo(x(p.t), y(v));
        pen = true;
      }
      g.stroke();
    });
    // Legend with the latest values.
    g.textAlign = "left";
    let lx = left;
    const lastV = shown.length ? shown[shown.length - 1].v : [];
    this.series.forEach((s, k) => {
      const v = lastV[k];
      const text = `${s.name} ${v === null || v === undefined ? "–" : v.toFixed(2)} ${s.unit}`;
      g.fillStyle = s.color;
      g.fillRect(lx, 5, 10, 3);
      g.fillStyle = "#223";
      g.fillText(text, lx + 13, 11);
      lx += g.measureText(text).width + 26;
    });
    c.dataset.points = String(shown.length);
    c.dataset.lastT = shown.length ? last.toFixed(2) : "";
    const v0 = lastV[0];
    c.dataset.lastValue = v0 === null || v0 === undefined ? "" : v0.toFixed(2);
  }
}

function niceCeil(v: number): number {
  const e = Math.pow(10, Math.floor(Math.log10(v)));
  for (const m of [1, 2, 5, 10]) if (v <= m * e) return m * e;
  return 10 * e;
}

function fmt(v: number): string {
  return v >= 10 ? v.toFixed(0) : v >= 1 ? v.toFixed(1) : v.toFixed(2);
}

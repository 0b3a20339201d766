// Live plots: scrolling time series (uPlot) and the latent context's bars and heat map.

import uPlot from 'uplot';
import 'uplot/dist/uPlot.min.css';

/** Seconds of history the time plots keep. */
const WINDOW_S = 10;

/** The smallest y span a plot shows, per unit: 2 N, 0.2 m/s, 0.05 m. */
const MIN_SPAN = { N: 2, 'm/s': 0.2, m: 0.05 };

/** [lo, hi] covering [min, max], at least `span` wide, centred on the data when it is narrower. */
function spanAtLeast(min, max, span) {
  if (min == null || max == null || !Number.isFinite(min) || !Number.isFinite(max)) return [-span / 2, span / 2];
  if (max - min >= span) return [min, max];
  const mid = (min + max) / 2;
  return [mid - span / 2, mid + span / 2];
}

/** A scrolling plot of several series against simulated time, as wide as its panel, with a
 * legend that reads every series' value under the cursor (the latest values otherwise). */
export class TimePlot {
  constructor(el, title, series, unit, minSpan = MIN_SPAN[unit] ?? 1) {
    this.el = el;
    this.data = [[], ...series.map(() => [])];
    const width = () => Math.max(240, el.clientWidth || 360);
    this.plot = new uPlot(
      {
        title,
        width: width(),
        height: 150,
        legend: { show: true, live: true },
        cursor: { show: true, drag: { x: false, y: false }, points: { size: 5 } },
        // A flat series (no force applied) would autoscale to ±1e-3 and label its axis "0 / −0": the
        // y axis spans at least `minSpan` units about the data.
        scales: { x: { time: false }, y: { range: (u, min, max) => spanAtLeast(min, max, minSpan) } },
        axes: [{ size: 28, label: 't (s)', labelSize: 12 }, { size: 52, label: unit, labelSize: 14 }],
        series: [
          { label: 't (s)', value: (u, v) => (v == null ? '–' : v.toFixed(2)) },
          ...series.map((s) => ({
            label: s.label, stroke: s.color, width: 1.5, dash: s.dash,
            value: (u, v) => (v == null ? '–' : v.toFixed(2)),
          })),
        ],
      },
      this.data,
      el,
    );
    new ResizeObserver(() => this.plot.setSize({ width: width(), height: 150 })).observe(el);
    this.dirty = false;
  }

  push(t, values) {
    const [time, ...columns] = this.data;
    if (time.length && t < time[time.length - 1]) this.clear(); // the robot was reset
    time.push(t);
    values.forEach((v, i) => columns[i].push(v ?? null));
    while (time.length && time[0] < t - WINDOW_S) {
      time.shift();
      columns.forEach((c) => c.shift());
    }
    this.dirty = true;
  }

  clear() {
    this.data.forEach((c) => (c.length = 0));
  }

  draw() {
    if (this.dirty) this.plot.setData(this.data);
    this.dirty = false;
  }

  destroy() {
    this.plot.destroy();
  }
}

const AXES = [['x', '#dc2626'], ['y', '#16a34a'], ['z', '#2563eb']];

/** One hand's forces: true, estimated and the encoder's input, shown per axis (9 lines), as
 * norms (3), or as the estimate's error (its norm and per axis); switching keeps the history. */
export class ForcePlot {
  constructor(el, hand) {
    this.el = el;
    this.hand = hand;
    this.history = [];
    this.setMode('axes');
  }

  setMode(mode) {
    this.mode = mode;
    this.plot?.destroy();
    const title = `${this.hand} hand (N)`;
    const lines = {
      axes: [
        ...AXES.map(([a, c]) => ({ label: `F${a}`, color: c })),
        ...AXES.map(([a, c]) => ({ label: `F̂${a}`, color: c, dash: [5, 3] })),
        ...AXES.map(([a, c]) => ({ label: `enc ${a}`, color: c, dash: [1, 3] })),
      ],
      norm: [
        { label: '|F|', color: '#111827' }, { label: '|F̂|', color: '#06b6d4', dash: [5, 3] },
        { label: '|enc|', color: '#9333ea', dash: [1, 3] },
      ],
      error: [
        { label: '|F̂−F|', color: '#111827' },
        ...AXES.map(([a, c]) => ({ label: `F̂${a}−F${a}`, color: c, dash: [5, 3] })),
      ],
    }[mode];
    this.plot = new TimePlot(this.el, title, lines, 'N');
    for (const [t, raw] of this.history) this.plot.push(t, this.columns(raw));
    this.plot.draw();
  }

  columns([truth, est, enc]) {
    const norm = (v) => (v && v.every((x) => x != null) ? Math.hypot(...v) : null);
    if (this.mode === 'norm') return [norm(truth), norm(est), norm(enc)];
    if (this.mode === 'error') {
      if (!truth || est.some((e) => e == null)) return [null, null, null, null];
      const d = est.map((e, i) => e - truth[i]);
      return [norm(d), ...d];
    }
    return [...(truth ?? [null, null, null]), ...est, ...enc];
  }

  push(t, truth, est, enc) {
    if (this.history.length && t < this.history[this.history.length - 1][0]) this.history.length = 0;
    this.history.push([t, [truth, est, enc]]);
    while (this.history.length && this.history[0][0] < t - WINDOW_S) this.history.shift();
    this.plot.push(t, this.columns([truth, est, enc]));
  }

  clear() {
    this.history.length = 0;
    this.plot.clear();
  }

  draw() {
    this.plot.draw();
  }
}

/** z_t: eight bars now, and a heat map of the last few seconds (one column per frame). */
export class LatentView {
  constructor(bars, heat) {
    this.bars = bars.getContext('2d');
    this.heat = heat.getContext('2d');
    this.barsCanvas = bars;
    this.heatCanvas = heat;
    this.latest = null;
  }

  /** The newest latent (null: none, or the robot is down: grey), `columns` wide in the heat map
   * (a decimated backlog frame stands for several live ones). */
  push(latent, columns = 1) {
    this.latest = latent;
    const ctx = this.heat;
    const { width, height } = this.heatCanvas;
    ctx.drawImage(this.heatCanvas, -columns, 0); // scroll left
    const rows = latent ? latent.length : 8;
    for (let i = 0; i < rows; i++) {
      ctx.fillStyle = latent ? diverging(latent[i]) : '#e5e7eb';
      ctx.fillRect(width - columns, (i * height) / rows, columns, height / rows + 1);
    }
  }

  clear() {
    this.latest = null;
    this.heat.clearRect(0, 0, this.heatCanvas.width, this.heatCanvas.height);
  }

  draw() {
    const ctx = this.bars;
    const { width, height } = this.barsCanvas;
    ctx.clearRect(0, 0, width, height);
    ctx.fillStyle = '#f3f4f6';
    ctx.fillRect(0, 0, width, height);
    ctx.strokeStyle = '#9ca3af';
    ctx.beginPath();
    ctx.moveTo(0, height / 2);
    ctx.lineTo(width, height / 2);
    ctx.stroke();
    if (!this.latest) return;
    const n = this.latest.length;
    const w = width / n;
    const scale = height / 2 / Math.max(1, ...this.latest.map(Math.abs));
    this.latest.forEach((v, i) => {
      ctx.fillStyle = v >= 0 ? '#2563eb' : '#dc2626';
      const h = v * scale;
      ctx.fillRect(i * w + 4, height / 2 - Math.max(h, 0), w - 8, Math.abs(h));
      ctx.fillStyle = '#111827';
      ctx.font = '10px sans-serif';
      ctx.fillText(v.toFixed(2), i * w + 6, 10);
    });
  }
}

/** Blue (negative) to white to red (positive), saturating at |v| = 1.5. */
function diverging(v) {
  const t = Math.max(-1, Math.min(1, v / 1.5));
  const a = Math.round(255 * (1 - Math.abs(t)));
  return t >= 0 ? `rgb(255,${a},${a})` : `rgb(${a},${a},255)`;
}

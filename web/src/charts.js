// Live plots: scrolling time series (uPlot) and the latent context's bars and heat map.

import uPlot from 'uplot';
import 'uplot/dist/uPlot.min.css';

/** Seconds of history the time plots keep. */
const WINDOW_S = 10;

/** A scrolling plot of several series against simulated time. */
export class TimePlot {
  constructor(el, title, series, unit) {
    this.data = [[], ...series.map(() => [])];
    this.plot = new uPlot(
      {
        title,
        width: 360,
        height: 140,
        legend: { show: false },
        cursor: { show: false },
        scales: { x: { time: false } },
        axes: [{ size: 24 }, { size: 52, label: unit, labelSize: 14 }],
        series: [{ label: 't (s)' }, ...series.map((s) => ({ label: s.label, stroke: s.color, width: 1.5, dash: s.dash }))],
      },
      this.data,
      el,
    );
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

  push(latent) {
    this.latest = latent;
    const ctx = this.heat;
    const { width, height } = this.heatCanvas;
    ctx.drawImage(this.heatCanvas, -1, 0); // scroll one column left
    const rows = latent ? latent.length : 8;
    for (let i = 0; i < rows; i++) {
      ctx.fillStyle = latent ? diverging(latent[i]) : '#e5e7eb';
      ctx.fillRect(width - 1, (i * height) / rows, 1, height / rows + 1);
    }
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

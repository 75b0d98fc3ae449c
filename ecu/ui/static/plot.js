// Small time-series plots on a canvas (no library: the implement has no internet).
// A Plot draws some columns of the history rows against their time column over a window.
"use strict";

class Plot {
  // canvas: a <canvas>; series: [{label, color, col}] (col = index into a history row);
  // tcol: the time column (s).
  constructor(canvas, series, tcol) {
    this.canvas = canvas;
    this.series = series;
    this.tcol = tcol;
    this.title = canvas.dataset.title || "";
    this.frames = 0;               // how many times it was drawn with data (tests read it)
  }

  // rows: history rows (time ascending); tEnd: right edge (s); windowS: width (s).
  draw(rows, tEnd, windowS) {
    const c = this.canvas, dpr = window.devicePixelRatio || 1;
    const w = Math.max(50, Math.round(c.clientWidth * dpr));
    const h = Math.max(40, Math.round(c.clientHeight * dpr));
    if (c.width !== w || c.height !== h) { c.width = w; c.height = h; }
    const g = c.getContext("2d");
    g.clearRect(0, 0, w, h);
    const t0 = tEnd - windowS;
    const vis = rows.filter(r => r[this.tcol] >= t0 && r[this.tcol] <= tEnd);
    let lo = Infinity, hi = -Infinity;
    for (const r of vis) for (const s of this.series) {
      const v = r[s.col];
      if (v !== null && isFinite(v)) { lo = Math.min(lo, v); hi = Math.max(hi, v); }
    }
    if (!isFinite(lo)) { lo = -1; hi = 1; }
    if (hi - lo < 1e-6) { hi += 0.5; lo -= 0.5; }
    const pad = (hi - lo) * 0.08; lo -= pad; hi += pad;
    const L = 44 * dpr, R = w - 6 * dpr, T = 16 * dpr, B = h - 14 * dpr;
    const x = t => L + (t - t0) / windowS * (R - L);
    const y = v => B - (v - lo) / (hi - lo) * (B - T);
    g.font = `${11 * dpr}px sans-serif`;
    g.strokeStyle = "#333"; g.fillStyle = "#888"; g.lineWidth = 1;
    for (let k = 0; k <= 4; k++) {               // value grid
      const v = lo + (hi - lo) * k / 4, yy = y(v);
      g.beginPath(); g.moveTo(L, yy); g.lineTo(R, yy); g.stroke();
      g.fillText(v.toFixed(Math.abs(hi - lo) < 5 ? 2 : 1), 2 * dpr, yy + 4 * dpr);
    }
    for (let s = 0; s <= windowS; s += 10) {      // time grid, every 10 s
      const xx = x(t0 + s);
      g.beginPath(); g.moveTo(xx, T); g.lineTo(xx, B); g.stroke();
      g.fillText(`${(s - windowS).toFixed(0)}s`, xx - 10 * dpr, h - 2 * dpr);
    }
    let lx = L;
    g.fillStyle = "#ccc"; g.fillText(this.title, lx, 11 * dpr);
    lx += g.measureText(this.title).width + 12 * dpr;
    for (const s of this.series) {
      g.fillStyle = s.color; g.fillText(s.label, lx, 11 * dpr);
      lx += g.measureText(s.label).width + 10 * dpr;
      g.strokeStyle = s.color; g.lineWidth = 1.5 * dpr; g.beginPath();
      let pen = false;
      for (const r of vis) {
        const v = r[s.col];
        if (v === null || !isFinite(v)) { pen = false; continue; }
        if (pen) g.lineTo(x(r[this.tcol]), y(v)); else g.moveTo(x(r[this.tcol]), y(v));
        pen = true;
      }
      g.stroke();
    }
    if (vis.length) this.frames++;
  }
}
window.Plot = Plot;

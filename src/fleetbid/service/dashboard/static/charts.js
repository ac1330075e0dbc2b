// Small hand-written SVG line charts (no library: a few dozen lines cover what the dashboard
// needs, and nothing has to be fetched from the network).
const NS = "http://www.w3.org/2000/svg";

export function el(name, attrs = {}, parent = null) {
  const node = document.createElementNS(NS, name);
  for (const [k, v] of Object.entries(attrs)) node.setAttribute(k, String(v));
  if (parent) parent.appendChild(node);
  return node;
}

function ticks(lo, hi, n = 4) {
  if (!(hi > lo)) return [lo];
  const raw = (hi - lo) / n;
  const mag = 10 ** Math.floor(Math.log10(raw));
  const step = [1, 2, 5, 10].map((m) => m * mag).find((s) => s >= raw) || raw;
  const out = [];
  for (let v = Math.ceil(lo / step) * step; v <= hi + 1e-9; v += step) out.push(+v.toFixed(10));
  return out;
}

export function fmt(v, digits = 2) {
  if (v === null || v === undefined || Number.isNaN(v)) return "—";
  const a = Math.abs(v);
  if (digits === 0 || a >= 1000) return v.toFixed(0);
  if (a >= 100) return v.toFixed(1);
  return v.toFixed(digits);
}

/** Exponential moving average; `alpha` in (0, 1], 1 = no smoothing. Nulls are skipped. */
export function ema(values, alpha) {
  let acc = null;
  return values.map((v) => {
    if (v === null || v === undefined) return acc;
    acc = acc === null ? v : alpha * v + (1 - alpha) * acc;
    return acc;
  });
}

/**
 * Draw series into `svg` (its contents are replaced).
 * series: [{points: [[x, y], …], cls: "raw" | "smooth" | …, label}]
 * opts: {xFormat(x) -> text, yFormat, title}
 */
export function lineChart(svg, series, opts = {}) {
  const W = 320, H = 150, L = 44, R = 8, T = 10, B = 22;
  svg.setAttribute("viewBox", `0 0 ${W} ${H}`);
  svg.replaceChildren();
  const pts = series.flatMap((s) => s.points.filter((p) => p[1] !== null && p[1] !== undefined));
  if (opts.title) el("title", {}, svg).textContent = opts.title;
  if (pts.length === 0) {
    const t = el("text", { x: W / 2, y: H / 2, "text-anchor": "middle", class: "empty" }, svg);
    t.textContent = "no data yet";
    return;
  }
  let [x0, x1] = opts.xRange || [Math.min(...pts.map((p) => p[0])), Math.max(...pts.map((p) => p[0]))];
  let y0 = Math.min(...pts.map((p) => p[1]));
  let y1 = Math.max(...pts.map((p) => p[1]));
  if (opts.yZero) y0 = Math.min(0, y0);
  if (x1 === x0) x1 = x0 + 1;
  if (y1 === y0) { y1 += Math.abs(y1) * 0.1 || 1; y0 -= Math.abs(y0) * 0.1 || 0; }
  const sx = (x) => L + ((x - x0) / (x1 - x0)) * (W - L - R);
  const sy = (y) => T + (1 - (y - y0) / (y1 - y0)) * (H - T - B);
  const axes = el("g", { class: "axes" }, svg);
  const yf = opts.yFormat || ((v) => fmt(v));
  for (const v of ticks(y0, y1)) {
    el("line", { x1: L, x2: W - R, y1: sy(v), y2: sy(v), class: "grid" }, axes);
    const t = el("text", { x: L - 4, y: sy(v) + 3, "text-anchor": "end" }, axes);
    t.textContent = yf(v);
  }
  const xf = opts.xFormat || ((v) => fmt(v, 0));
  for (const v of ticks(x0, x1, 3)) {
    const anchor = sx(v) > W - R - 20 ? "end" : sx(v) < L + 20 ? "start" : "middle";
    const t = el("text", { x: sx(v), y: H - 6, "text-anchor": anchor }, axes);
    t.textContent = xf(v);
  }
  for (const s of series) {
    let d = "";
    let pen = false;
    for (const [x, y] of s.points) {
      if (y === null || y === undefined) { pen = false; continue; }
      d += `${pen ? "L" : "M"}${sx(x).toFixed(1)},${sy(y).toFixed(1)}`;
      pen = true;
    }
    el("path", { d, class: `series ${s.cls || ""}`, "vector-effect": "non-scaling-stroke" }, svg);
  }
}

// Small helpers: number formatting, DOM building, the noise model, interpolation, input steps,
// one-at-a-time async runs.

/** A number with `p` significant digits ("—" for null / non-finite). */
export function fmt(x, p = 3) {
  if (x === null || x === undefined || typeof x !== 'number' || !Number.isFinite(x)) return '—';
  if (x === 0) return '0';
  const a = Math.abs(x);
  if (a >= 1e5 || a < 1e-3) return Number(x.toPrecision(p)).toExponential();
  return String(Number(x.toPrecision(p)));
}

/** A number with `d` decimals, so that close values stay apart ("−5280.43" vs "−5279.87"; "—" for null /
 * non-finite); `signed`: a "+" before positive numbers. */
export function fmtFixed(x, d = 2, signed = false) {
  if (x === null || x === undefined || typeof x !== 'number' || !Number.isFinite(x)) return '—';
  const s = Number(x.toFixed(d)) === 0 ? (0).toFixed(d) : x.toFixed(d); // no "-0.00"
  return signed && Number(s) > 0 ? `+${s}` : s;
}

export function fmtRange(r, p = 3) {
  return Array.isArray(r) && r.length === 2 ? `[${fmt(r[0], p)}, ${fmt(r[1], p)}]` : '—';
}

/** Escape text that goes into Plotly labels (Plotly reads a few HTML tags). */
export function esc(s) {
  return String(s).replace(/&/g, '&amp;').replace(/</g, '&lt;').replace(/>/g, '&gt;');
}

/** el('td', {class: 'x', dataset: {...}}, 'text', child…): a DOM node; strings become text nodes. */
export function el(tag, attrs = {}, ...children) {
  const node = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs || {})) {
    if (v === null || v === undefined || v === false) continue;
    if (k === 'class') node.className = v;
    else if (k === 'dataset') Object.assign(node.dataset, v);
    else if (k === 'text') node.textContent = v;
    else if (k.startsWith('on') && typeof v === 'function') node.addEventListener(k.slice(2), v);
    else if (v === true) node.setAttribute(k, '');
    else node.setAttribute(k, String(v));
  }
  for (const c of children.flat()) {
    if (c === null || c === undefined || c === false) continue;
    node.append(c instanceof Node ? c : document.createTextNode(String(c)));
  }
  return node;
}

/** σ of a measurement: its own, else the noise model a·|y| + b of the study (null if unknown). */
export function sigmaOf(m, noise) {
  if (typeof m.sigma === 'number' && m.sigma > 0) return { sigma: m.sigma, source: 'own σ' };
  const a = noise && noise.a ? noise.a[m.output] : undefined;
  const b = noise && noise.b ? noise.b[m.output] : undefined;
  if (typeof a !== 'number' && typeof b !== 'number') return { sigma: null, source: 'no noise model' };
  const s = (a || 0) * Math.abs(m.value) + (b || 0);
  return { sigma: s > 0 ? s : null, source: 'noise model' };
}

/** Linear interpolation of (ts, ys) at t (null outside the grid or next to nulls). */
export function interp(ts, ys, t) {
  const n = ts.length;
  if (!n || t < ts[0] - 1e-9 || t > ts[n - 1] + 1e-9) return null;
  let lo = 0;
  let hi = n - 1;
  while (hi - lo > 1) {
    const mid = (lo + hi) >> 1;
    if (ts[mid] <= t) lo = mid; else hi = mid;
  }
  const y0 = ys[lo];
  const y1 = ys[hi];
  if (y0 === null || y1 === null || y0 === undefined || y1 === undefined) return null;
  if (hi === lo || ts[hi] === ts[lo]) return y0;
  const w = Math.min(Math.max((t - ts[lo]) / (ts[hi] - ts[lo]), 0), 1);
  return y0 + w * (y1 - y0);
}

/** Piecewise-constant input [[t_start, t_end, value], …] (0 outside, overlaps add) as step points. */
export function steps(pieces, t0, tEnd) {
  const cuts = new Set([t0, tEnd]);
  for (const [a, b] of pieces || []) { cuts.add(a); cuts.add(b); }
  const ts = [...cuts].filter((t) => Number.isFinite(t) && t >= t0 && t <= tEnd).sort((x, y) => x - y);
  const at = (t) => (pieces || []).reduce((s, [a, b, v]) => (t >= a && t < b ? s + v : s), 0);
  const xs = [];
  const ys = [];
  for (const t of ts) { xs.push(t); ys.push(at(t)); }
  if (xs.length) { ys[ys.length - 1] = ys.length > 1 ? ys[ys.length - 2] : ys[0]; }
  return { x: xs, y: ys };
}

export const COLORS = ['#1f77b4', '#2ca02c', '#9467bd', '#d62728', '#ff7f0e', '#8c564b', '#e377c2', '#17becf'];

export function colorOf(names, name) {
  const i = Math.max(names.indexOf(name), 0);
  return COLORS[i % COLORS.length];
}

export function rgba(hex, alpha) {
  const n = parseInt(hex.slice(1), 16);
  return `rgba(${(n >> 16) & 255}, ${(n >> 8) & 255}, ${n & 255}, ${alpha})`;
}

/** Wrap an async fn so that it runs once at a time; calls meanwhile coalesce into one more run. */
export function single(fn) {
  let busy = false;
  let again = false;
  return async function run() {
    if (busy) { again = true; return; }
    busy = true;
    try {
      do { again = false; await fn(); } while (again);
    } finally { busy = false; }
  };
}

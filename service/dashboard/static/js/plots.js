// Figure builders (plain objects for Plotly.react) and the one drawing call.
import { COLORS, esc, fmt, rgba } from './util.js';

// not Plotly's `responsive` (it sizes the plot to 100 % of its container's height): the width follows
// the container on window resizes (below), the height is the figure's
const CONFIG = { displaylogo: false, modeBarButtonsToRemove: ['lasso2d', 'select2d'] };
const drawn = new Set();
let resizeTimer = null;
window.addEventListener('resize', () => {
  clearTimeout(resizeTimer);
  resizeTimer = setTimeout(() => {
    for (const div of drawn) {
      if (div.isConnected && window.Plotly) window.Plotly.Plots.resize(div);
      else drawn.delete(div);
    }
  }, 150);
});
const FONT = { family: 'system-ui, -apple-system, "Segoe UI", Roboto, "DejaVu Sans", sans-serif', size: 12, color: '#1b1f24' };
export const AXIS = { gridcolor: '#eceff2', zerolinecolor: '#d0d7de', linecolor: '#d0d7de', automargin: true };
const FUTURE = 'rgba(110, 119, 129, 0.13)';

export function base(title, height = 280) {
  return {
    title: { text: title, x: 0.02, xanchor: 'left', font: { size: 13 } }, height, font: FONT,
    margin: { l: 56, r: 14, t: 36, b: 42 }, paper_bgcolor: '#fff', plot_bgcolor: '#fff', showlegend: false,
    hovermode: 'closest', xaxis: { ...AXIS, title: { text: 't (h)' } }, yaxis: { ...AXIS },
  };
}

/** Draw (or update in place) a figure; false when Plotly is missing. */
export function draw(div, fig) {
  if (!window.Plotly) {
    div.textContent = 'plot unavailable: the plotting library did not load';
    return false;
  }
  window.Plotly.react(div, fig.data, { autosize: true, ...fig.layout }, CONFIG);
  drawn.add(div);
  return true;
}

function futureShapes(tLatest, t0, tMax) {
  const from = tLatest === null || tLatest === undefined ? t0 : tLatest;
  if (!(tMax > from)) return { shapes: [], annotations: [] };
  return {
    shapes: [
      { type: 'rect', name: 'future', xref: 'x', yref: 'paper', x0: from, x1: tMax, y0: 0, y1: 1, fillcolor: FUTURE,
        line: { width: 0 }, layer: 'below' },
      { type: 'line', name: 'latest', xref: 'x', yref: 'paper', x0: from, x1: from, y0: 0, y1: 1,
        line: { color: '#6e7781', width: 1, dash: 'dot' } },
    ],
    annotations: [{ text: 'future', xref: 'x', yref: 'paper', x: from, y: 1, xanchor: 'left', yanchor: 'top',
                    showarrow: false, font: { size: 10, color: '#57606a' }, xshift: 3 }],
  };
}

function clipRange(core, extra) {
  const vals = core.filter((v) => typeof v === 'number' && Number.isFinite(v));
  if (!vals.length) return null;
  let lo = Math.min(...vals);
  let hi = Math.max(...vals);
  const span = hi - lo || Math.abs(hi) || 1;
  for (const v of extra) {
    if (typeof v !== 'number' || !Number.isFinite(v)) continue;
    lo = Math.min(lo, Math.max(v, lo - 0.5 * span));
    hi = Math.max(hi, Math.min(v, hi + 0.5 * span));
  }
  const pad = 0.06 * (hi - lo || 1);
  return [lo - pad, hi + pad];
}

/** Measurements (± σ) against the prediction and its band, future shaded. */
export function fitFigure({ exp, output, traj, points, color, tLatest, t0, tEnd, title }) {
  const data = [];
  let tMax = tEnd;
  const yCore = [];
  const yExtra = [];
  if (traj && Array.isArray(traj.t) && Array.isArray(traj[output])) {
    const t = traj.t;
    const y = traj[output];
    const lo = traj[`${output}_lo`] || [];
    const hi = traj[`${output}_hi`] || [];
    tMax = Math.max(tEnd, t[t.length - 1]);
    const bx = [];
    const by = [];
    const back = [];
    t.forEach((ti, i) => {
      if (typeof lo[i] === 'number' && typeof hi[i] === 'number') { bx.push(ti); by.push(hi[i]); back.push([ti, lo[i]]); }
    });
    back.reverse().forEach(([ti, v]) => { bx.push(ti); by.push(v); });
    if (bx.length) {
      data.push({ type: 'scatter', mode: 'lines', x: bx, y: by, fill: 'toself', fillcolor: rgba(color, 0.16),
                  line: { width: 0 }, hoverinfo: 'skip', name: '95 % band', meta: { kind: 'band', exp, output } });
      yExtra.push(...by);
    }
    data.push({ type: 'scatter', mode: 'lines', x: t, y, line: { color, width: 2 }, name: 'prediction',
                meta: { kind: 'prediction', exp, output },
                hovertemplate: `${esc(output)} predicted<br>t = %{x:.3g} h<br>%{y:.4g}<extra></extra>` });
    yCore.push(...y);
  }
  const mx = points.map((p) => p.t);
  const my = points.map((p) => p.value);
  const ms = points.map((p) => (p.sigma === null ? 0 : p.sigma));
  data.push({
    type: 'scatter', mode: 'markers', x: mx, y: my, name: 'measured', meta: { kind: 'measurement', exp, output },
    marker: { color: '#fff', size: 7, line: { color: '#1b1f24', width: 1.5 } },
    error_y: { type: 'data', array: ms, visible: true, color: '#57606a', thickness: 1.2, width: 3 },
    customdata: points.map((p) => [p.sigma === null ? NaN : p.sigma, p.source]),
    hovertemplate: `${esc(output)} measured<br>t = %{x:.3g} h<br>%{y:.4g} ± %{customdata[0]:.3g} (%{customdata[1]})<extra></extra>`,
  });
  points.forEach((p) => { yCore.push(p.value + (p.sigma || 0), p.value - (p.sigma || 0)); });
  const layout = base(title);
  const fut = futureShapes(tLatest, t0, tMax);
  layout.shapes = fut.shapes;
  layout.annotations = fut.annotations;
  layout.xaxis.range = [t0, tMax];
  const yr = clipRange(yCore, yExtra);
  if (yr) layout.yaxis.range = yr;
  layout.yaxis.title = { text: esc(output) };
  layout.uirevision = `fit-${exp}-${output}`;
  if (!traj) {
    layout.annotations.push({ text: 'no prediction yet', xref: 'paper', yref: 'paper', x: 0.5, y: 0.5,
                              showarrow: false, font: { color: '#57606a' } });
  }
  return { data, layout };
}

/** The inputs (piecewise constant), future shaded. */
export function inputFigure({ exp, series, tLatest, t0, tEnd, title }) {
  const data = series.map((s, i) => ({
    type: 'scatter', mode: 'lines', x: s.x, y: s.y, line: { shape: 'hv', color: COLORS[(i + 4) % COLORS.length], width: 2 },
    name: esc(s.name), meta: { kind: 'input', exp, input: s.name },
    hovertemplate: `${esc(s.name)}<br>t = %{x:.3g} h<br>%{y:.4g}<extra></extra>`,
  }));
  const layout = base(title);
  const fut = futureShapes(tLatest, t0, tEnd);
  layout.shapes = fut.shapes;
  layout.annotations = fut.annotations;
  layout.xaxis.range = [t0, tEnd];
  layout.yaxis.rangemode = 'tozero';
  layout.yaxis.title = { text: series.length === 1 ? esc(series[0].name) : 'inputs' };
  layout.showlegend = series.length > 1;
  if (!series.some((s) => s.y.some((v) => v !== 0))) {
    layout.annotations.push({ text: series.length ? 'all inputs 0 (batch)' : 'the model has no inputs', xref: 'paper',
                              yref: 'paper', x: 0.5, y: 0.5, showarrow: false, font: { color: '#57606a' } });
  }
  layout.uirevision = `input-${exp}`;
  return { data, layout };
}

const LANE = 0.085; // label lanes of overlapping failure windows, in paper units from the top

/** A lane per failure window: a window's label goes in the first lane whose last label ends before the
 * window starts (a label is ~12 % of the plot wide), so that labels of overlapping windows never overlap. */
export function failureLanes(failures, width) {
  const ends = [];
  return failures.map((f) => {
    const start = f.t_start;
    const end = Math.max(f.t_end, start + 0.12 * width);
    let lane = ends.findIndex((e) => e <= start);
    if (lane < 0) { lane = ends.length; ends.push(end); } else ends[lane] = end;
    return lane;
  });
}

/** Standardized residuals per output, ±2 lines, failure windows highlighted and numbered. */
export function residFigure({ exp, series, failures, tLatest, t0, tEnd, title }) {
  const data = series.map((s) => ({
    type: 'scatter', mode: 'lines+markers', x: s.t, y: s.r, name: esc(s.output),
    line: { color: s.color, width: 1 }, marker: { color: s.color, size: 6 },
    meta: { kind: 'residual', exp, output: s.output, source: s.source },
    hovertemplate: `${esc(s.output)}<br>t = %{x:.3g} h<br>(y − ŷ)/σ = %{y:.2f}<extra></extra>`,
  }));
  const all = series.flatMap((s) => s.r).filter((v) => typeof v === 'number' && Number.isFinite(v));
  const m = Math.max(3, ...all.map((v) => Math.abs(v) * 1.1));
  const layout = base(title, 320);
  layout.showlegend = true;
  layout.margin = { l: 56, r: 14, t: 36, b: 70 };
  layout.legend = { orientation: 'h', x: 0.5, xanchor: 'center', y: -0.3, yanchor: 'top', font: { size: 11 } };
  layout.yaxis.range = [-m, m];
  layout.yaxis.title = { text: '(y − ŷ)/σ' };
  layout.xaxis.range = [t0, tEnd];
  layout.shapes = [
    { type: 'line', xref: 'paper', x0: 0, x1: 1, y0: 0, y1: 0, line: { color: '#8c959f', width: 1 } },
    { type: 'line', xref: 'paper', x0: 0, x1: 1, y0: 2, y1: 2, line: { color: '#8c959f', width: 1, dash: 'dash' } },
    { type: 'line', xref: 'paper', x0: 0, x1: 1, y0: -2, y1: -2, line: { color: '#8c959f', width: 1, dash: 'dash' } },
  ];
  layout.annotations = [];
  const width = (tEnd - t0) || 1;
  const lanes = failureLanes(failures, width);
  failures.forEach((f, i) => {
    let [a, b] = [f.t_start, f.t_end];
    if (b - a < 0.01 * width) { a -= 0.01 * width; b += 0.01 * width; }
    layout.shapes.push({ type: 'rect', name: 'failure', xref: 'x', yref: 'paper', x0: a, x1: b, y0: 0, y1: 1,
                         fillcolor: 'rgba(214, 39, 40, 0.10)', line: { color: 'rgba(214, 39, 40, 0.6)', width: 1 },
                         layer: 'below' });
    // the window's number (as in the failure list) in a lane of its own where windows overlap
    layout.annotations.push({ text: `<b>${f.n ?? i + 1}</b> ${esc(f.output || '')}`, name: 'failure-label',
                              xref: 'x', yref: 'paper', x: Math.max(a, t0), xanchor: 'left', xshift: 2,
                              y: 0.99 - LANE * lanes[i], yanchor: 'top', showarrow: false,
                              font: { size: 10, color: '#b42318' }, bgcolor: 'rgba(255,255,255,0.85)',
                              hovertext: esc(`${f.n ?? i + 1}: ${f.description || f.label}`) });
  });
  if (tLatest !== null && tLatest !== undefined && tEnd > tLatest) {
    layout.shapes.push({ type: 'rect', name: 'future', xref: 'x', yref: 'paper', x0: tLatest, x1: tEnd, y0: 0, y1: 1,
                         fillcolor: FUTURE, line: { width: 0 }, layer: 'below' });
  }
  if (!series.some((s) => s.t.length)) {
    layout.annotations.push({ text: 'no residuals yet', xref: 'paper', yref: 'paper', x: 0.5, y: 0.5,
                              showarrow: false, font: { color: '#57606a' } });
  }
  layout.uirevision = `resid-${exp}`;
  return { data, layout };
}

/** Fig. 1 of the paper: prior box, tightened box, estimate with 95 % CI, per parameter (log axis). */
export function paramsFigure(parameters) {
  const names = Object.keys(parameters);
  const n = names.length;
  const yOf = (i) => n - 1 - i;
  const seg = (key) => {
    const x = [];
    const y = [];
    names.forEach((name, i) => {
      const r = parameters[name][key];
      if (Array.isArray(r) && r[0] > 0 && r[1] > 0) { x.push(r[0], r[1], null); y.push(yOf(i), yOf(i), null); }
    });
    return { x, y };
  };
  const prior = seg('prior_bounds');
  const tight = seg('tightened_bounds');
  const est = { x: [], y: [], plus: [], minus: [], text: [], symbol: [] };
  names.forEach((name, i) => {
    const p = parameters[name];
    if (!(typeof p.value === 'number' && p.value > 0)) return;
    const ci = Array.isArray(p.ci95) ? p.ci95 : [null, null];
    est.x.push(p.value);
    est.y.push(yOf(i));
    est.plus.push(typeof ci[1] === 'number' ? Math.max(ci[1] - p.value, 0) : 0);
    est.minus.push(typeof ci[0] === 'number' ? Math.max(p.value - ci[0], 0) : 0);
    est.text.push(`${esc(name)} = ${fmt(p.value)}<br>95 % CI [${fmt(ci[0])}, ${fmt(ci[1])}]`);
    est.symbol.push(p.practically_identifiable === false ? 'diamond-open' : 'diamond');
  });
  const data = [
    { type: 'scatter', mode: 'lines', ...prior, name: 'prior box', line: { color: 'rgba(140, 149, 159, 0.45)', width: 16 },
      hoverinfo: 'skip', meta: { kind: 'prior' } },
    { type: 'scatter', mode: 'lines', ...tight, name: 'tightened box', line: { color: 'rgba(29, 78, 137, 0.55)', width: 7 },
      hoverinfo: 'skip', meta: { kind: 'tightened' } },
    { type: 'scatter', mode: 'markers', x: est.x, y: est.y, name: 'estimate ± 95 % CI', text: est.text,
      hovertemplate: '%{text}<extra></extra>', meta: { kind: 'estimate' },
      marker: { color: '#d62728', size: 10, symbol: est.symbol, line: { color: '#d62728', width: 1.5 } },
      error_x: { type: 'data', symmetric: false, array: est.plus, arrayminus: est.minus, color: '#d62728',
                 thickness: 1.6, width: 5 } },
  ];
  const xs = [...prior.x, ...tight.x, ...est.x].filter((v) => typeof v === 'number' && v > 0);
  const lo = xs.length ? Math.log10(Math.min(...xs)) : -3;
  const hi = xs.length ? Math.log10(Math.max(...xs)) : 3;
  const layout = base('', Math.max(220, 60 + 36 * n));
  layout.title = undefined;
  layout.margin = { l: 80, r: 16, t: 64, b: 44 };
  layout.showlegend = true;
  layout.legend = { orientation: 'h', x: 0, y: 1.0, yanchor: 'bottom', font: { size: 11 } };
  layout.xaxis = { ...AXIS, type: 'log', range: [lo - 0.15, hi + 0.15], tickformat: '~g', title: { text: 'value (log scale)' } };
  layout.yaxis = { ...AXIS, tickvals: names.map((_, i) => yOf(i)), ticktext: names.map(esc), range: [-0.7, n - 0.3],
                   zeroline: false, showgrid: false };
  layout.uirevision = 'params';
  return { data, layout };
}

/** The error of every model version over the data revision: the mean NRMSE per experiment × output
 * (solid, left axis: comparable when an experiment is added) and the paper's sum NRMSE_total (dotted, right
 * axis: it jumps with every experiment added); beside it the latest Φ per version. */
export function errorsFigure(versions) {
  const data = [];
  const bars = { x: [], y: [], color: [], text: [] };
  versions.forEach((v, i) => {
    const ok = (v.errors || []).filter((e) => e.status === 'ok' && typeof e.nrmse_mean === 'number');
    const color = COLORS[i % COLORS.length];
    const label = `v${v.version}${v.note ? ` ${v.note}` : ''}`;
    const name = esc(label.length > 40 ? `${label.slice(0, 39)}…` : label);
    data.push({ type: 'scatter', mode: 'lines+markers', x: ok.map((e) => e.revision), y: ok.map((e) => e.nrmse_mean),
                customdata: ok.map((e) => [e.nrmse_total]), name, line: { color, width: 2 }, marker: { color, size: 7 },
                meta: { kind: 'nrmse', version: v.version }, legendgroup: `v${v.version}`,
                hovertemplate: `v${v.version}<br>revision %{x}<br>mean NRMSE %{y:.3g}<br>Σ NRMSE %{customdata[0]:.3g}<extra></extra>` });
    const sums = (v.errors || []).filter((e) => e.status === 'ok' && typeof e.nrmse_total === 'number');
    data.push({ type: 'scatter', mode: 'lines+markers', x: sums.map((e) => e.revision), y: sums.map((e) => e.nrmse_total),
                yaxis: 'y3', name: `${name} Σ`, line: { color, width: 1, dash: 'dot' }, showlegend: false,
                marker: { color, size: 5, symbol: 'circle-open' },
                legendgroup: `v${v.version}`, meta: { kind: 'nrmse-sum', version: v.version },
                hovertemplate: `v${v.version}<br>revision %{x}<br>Σ NRMSE %{y:.3g} (paper)<extra></extra>` });
    const withPhi = (v.errors || []).filter((e) => e.status === 'ok' && typeof e.objective === 'number');
    if (withPhi.length) {
      const last = withPhi[withPhi.length - 1];
      bars.x.push(`v${v.version}`);
      bars.y.push(last.objective);
      bars.color.push(color);
      bars.text.push(fmt(last.objective));
    }
  });
  data.push({ type: 'bar', x: bars.x, y: bars.y, marker: { color: bars.color }, text: bars.text, textposition: 'auto',
              xaxis: 'x2', yaxis: 'y2', name: 'latest Φ', showlegend: false, meta: { kind: 'objective' },
              hovertemplate: '%{x}: Φ = %{y:.4g}<extra></extra>' });
  const layout = base('', 320);
  layout.title = undefined;
  layout.margin = { l: 56, r: 14, t: 20, b: 44 };
  layout.showlegend = true;
  layout.legend = { orientation: 'h', x: 0, y: -0.22, yanchor: 'top', font: { size: 11 } };
  const revs = versions.flatMap((v) => (v.errors || []).filter((e) => e.status === 'ok').map((e) => e.revision))
    .filter((r) => typeof r === 'number');
  const lo = revs.length ? Math.min(...revs) : 0;
  const hi = revs.length ? Math.max(...revs) : 1;
  layout.xaxis = { ...AXIS, domain: [0, 0.58], title: { text: 'data revision' }, range: [lo - 0.5, hi + 0.5],
                   dtick: Math.max(1, Math.ceil((hi - lo + 1) / 10)), tick0: 0 };
  layout.yaxis = { ...AXIS, title: { text: 'mean NRMSE per experiment × output' }, rangemode: 'tozero' };
  layout.yaxis3 = { ...AXIS, overlaying: 'y', side: 'right', anchor: 'x', showgrid: false, rangemode: 'tozero',
                    tickmode: 'auto', nticks: 6, // round ticks of its own (not synchronised with the left axis)
                    title: { text: 'Σ NRMSE (paper), dotted', font: { size: 11, color: '#57606a' } },
                    tickfont: { color: '#57606a' } };
  layout.xaxis2 = { ...AXIS, domain: [0.74, 1], anchor: 'y2', type: 'category', title: { text: 'model version' } };
  layout.yaxis2 = { ...AXIS, anchor: 'x2', title: { text: 'objective Φ' }, rangemode: 'tozero' };
  layout.uirevision = 'errors';
  layout.height = 360;
  return { data, layout };
}

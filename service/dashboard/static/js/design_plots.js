// Figures of the "Next experiment" panel: the proposed inputs with the sampling times, the rivals'
// predictions parting (discrimination), the expected CIs before → after (precision).
import { AXIS, base } from './plots.js';
import { COLORS, esc, fmt, interp, rgba, steps } from './util.js';

const SAMPLE_COLOR = '#1b1f24';
const padded = (t0, tEnd) => [t0 - 0.015 * (tEnd - t0), tEnd + 0.015 * (tEnd - t0)];

/** The designed inputs as step functions (top) and each output's sampling times (bottom rows). */
export function designInputsFigure(design) {
  const t0 = typeof design.t0 === 'number' ? design.t0 : 0;
  const tEnd = design.t_end;
  const inputs = Object.keys(design.inputs || {});
  const outputs = Object.keys(design.t_samples || {});
  const data = inputs.map((u, i) => ({
    type: 'scatter', mode: 'lines', ...steps(design.inputs[u], t0, tEnd), name: esc(u),
    line: { shape: 'hv', color: COLORS[(i + 4) % COLORS.length], width: 2 }, meta: { kind: 'design-input', input: u },
    hovertemplate: `${esc(u)}<br>t = %{x:.3g} h<br>%{y:.4g}<extra></extra>`,
  }));
  outputs.forEach((o) => {
    const ts = design.t_samples[o] || [];
    data.push({ type: 'scatter', mode: 'markers', x: ts, y: ts.map(() => o), name: `${esc(o)} samples`, yaxis: 'y2',
                marker: { symbol: 'line-ns-open', size: 14, line: { width: 2, color: SAMPLE_COLOR } },
                meta: { kind: 'samples', output: o }, showlegend: false,
                hovertemplate: `sample ${esc(o)}<br>t = %{x:.3g} h<extra></extra>` });
  });
  const rows = Math.max(outputs.length, 1);
  const layout = base('Inputs and sampling times', 300 + 22 * rows);
  const split = Math.min(0.12 + 0.08 * rows, 0.45);
  layout.xaxis.range = padded(t0, tEnd);
  layout.xaxis.anchor = 'y2'; // the time axis under the sampling rows; the inputs share it
  layout.yaxis = { ...AXIS, domain: [split + 0.06, 1], rangemode: 'tozero',
                   title: { text: inputs.length === 1 ? esc(inputs[0]) : 'inputs' } };
  layout.yaxis2 = { ...AXIS, domain: [0, split], type: 'category', categoryorder: 'array', categoryarray: [...outputs].reverse(),
                    showgrid: false, title: { text: 'samples' }, fixedrange: true };
  layout.showlegend = inputs.length > 1;
  layout.annotations = [];
  if (!inputs.length) {
    layout.annotations.push({ text: 'no designed inputs (batch)', xref: 'paper', yref: 'paper', x: 0.5, y: 0.75,
                              showarrow: false, font: { color: '#57606a' } });
  }
  layout.uirevision = 'design-inputs';
  return { data, layout };
}

function band(rival, output, t, lower, upper, color) {
  const x = [];
  const y = [];
  const back = [];
  t.forEach((ti, i) => {
    if (typeof lower[i] === 'number' && typeof upper[i] === 'number') { x.push(ti); y.push(upper[i]); back.push([ti, lower[i]]); }
  });
  back.reverse().forEach(([ti, v]) => { x.push(ti); y.push(v); });
  return { type: 'scatter', mode: 'lines', x, y, fill: 'toself', fillcolor: rgba(color, 0.18), line: { width: 0 },
           hoverinfo: 'skip', name: `${esc(rival)} 95 % band`, showlegend: false,
           meta: { kind: 'rival-band', rival, output } };
}

/** Each rival's predicted `output` with its 95 % band; where they part most; the sampling times. */
export function predictionFigure({ output, predictions, partMost, samples, t0, tEnd }) {
  const data = [];
  predictions.forEach((p, i) => {
    const o = (p.outputs || {})[output];
    if (!o) return;
    const color = COLORS[i % COLORS.length];
    data.push(band(p.label, output, p.t, o.lower || [], o.upper || [], color));
    data.push({ type: 'scatter', mode: 'lines', x: p.t, y: o.mean, name: esc(p.label), line: { color, width: 2 },
                meta: { kind: 'rival-mean', rival: p.label, output }, legendgroup: p.label,
                hovertemplate: `${esc(p.label)}<br>${esc(output)} at t = %{x:.3g} h: %{y:.4g}<extra></extra>` });
  });
  const layout = base(`${esc(output)}: the rivals' predictions`, 320);
  layout.showlegend = true;
  layout.margin = { l: 56, r: 14, t: 36, b: 76 };
  layout.legend = { orientation: 'h', x: 0.5, xanchor: 'center', y: -0.28, yanchor: 'top', font: { size: 11 } };
  layout.xaxis.range = padded(t0, tEnd);
  layout.yaxis.title = { text: esc(output) };
  layout.shapes = (samples || []).map((t) => ({ type: 'line', name: 'sample', xref: 'x', yref: 'paper', x0: t, x1: t,
                                                 y0: 0, y1: 0.05, line: { color: SAMPLE_COLOR, width: 2 } }));
  layout.annotations = [];
  (partMost || []).filter((p) => p.output === output && typeof p.t === 'number').forEach((p) => {
    layout.shapes.push({ type: 'line', name: 'part-most', xref: 'x', yref: 'paper', x0: p.t, x1: p.t, y0: 0, y1: 1,
                         line: { color: '#b42318', width: 1.5, dash: 'dash' } });
    layout.annotations.push({ text: `part most: ${fmt(p.sigma)} σ (${fmt(p.noise_sigma)} σ of noise)`, xref: 'x',
                              yref: 'paper', x: p.t, y: 1, xanchor: p.t > (t0 + tEnd) / 2 ? 'right' : 'left',
                              yanchor: 'top', showarrow: false, font: { size: 10, color: '#b42318' },
                              bgcolor: 'rgba(255,255,255,0.75)', xshift: p.t > (t0 + tEnd) / 2 ? -3 : 3 });
    const pair = predictions.filter((r) => (p.rivals || []).includes(r.label) && r.outputs && r.outputs[output]);
    const ys = pair.map((r) => interp(r.t, r.outputs[output].mean, p.t));
    data.push({ type: 'scatter', mode: 'lines+markers', x: ys.map(() => p.t), y: ys, name: 'part most', showlegend: false,
                line: { color: '#b42318', width: 3 }, marker: { color: '#b42318', size: 9, symbol: 'circle-open' },
                meta: { kind: 'part-most', output, t: p.t, sigma: p.sigma, rivals: p.rivals },
                hovertemplate: `part most at t = ${fmt(p.t)} h: ${fmt(p.sigma)} σ<extra></extra>` });
  });
  layout.uirevision = `design-pred-${output}`;
  return { data, layout };
}

function rseTraces(names, before, after, yOf) {
  const line = { x: [], y: [] };
  const dots = (src, kind, name, color) => {
    const x = [];
    const y = [];
    names.forEach((p, i) => {
      const c = src[p];
      if (c && typeof c.rse === 'number' && c.rse > 0) { x.push(100 * c.rse); y.push(yOf(i)); }
    });
    return { type: 'scatter', mode: 'markers', x, y, name, xaxis: 'x2', meta: { kind }, marker: { color, size: 9 },
             hovertemplate: `${name}: %{x:.3g} %<extra></extra>` };
  };
  names.forEach((p, i) => {
    const a = before[p];
    const b = after[p];
    if (a && b && a.rse > 0 && b.rse > 0) { line.x.push(100 * a.rse, 100 * b.rse, null); line.y.push(yOf(i), yOf(i), null); }
  });
  return [
    { type: 'scatter', mode: 'lines', ...line, xaxis: 'x2', hoverinfo: 'skip', showlegend: false, meta: { kind: 'rse-change' },
      line: { color: 'rgba(29, 78, 137, 0.45)', width: 3 } },
    dots(before, 'rse-before', 'RSE now', '#8c959f'),
    dots(after, 'rse-after', 'RSE after', '#1d4e89'),
  ];
}

function logRange(values) {
  const xs = values.filter((v) => typeof v === 'number' && v > 0);
  const lo = xs.length ? Math.log10(Math.min(...xs)) : -3;
  const hi = xs.length ? Math.log10(Math.max(...xs)) : 3;
  return [lo - 0.15, hi + 0.15];
}

/** Left: the expected 95 % CI of every parameter now (wide bar) and after the design (narrow bar);
 * right: its RSE now → after. Both log axes. */
export function ciFigure(before, after) {
  const names = Object.keys(before);
  const n = names.length;
  const yOf = (i) => n - 1 - i;
  const seg = (src, kind, name, style) => {
    const x = [];
    const y = [];
    const text = [];
    names.forEach((p, i) => {
      const c = src[p];
      const r = c && Array.isArray(c.ci95) ? c.ci95 : null;
      if (r && r[0] > 0 && r[1] > 0) {
        x.push(r[0], r[1], null);
        y.push(yOf(i), yOf(i), null);
        const t = `${esc(p)} ${name}<br>[${fmt(r[0])}, ${fmt(r[1])}], RSE ${fmt(100 * c.rse)} %`;
        text.push(t, t, null);
      }
    });
    return { type: 'scatter', mode: 'lines', x, y, text, name, line: style, meta: { kind },
             hovertemplate: '%{text}<extra></extra>' };
  };
  const est = { x: [], y: [] };
  names.forEach((p, i) => {
    const v = before[p] ? before[p].value : null;
    if (typeof v === 'number' && v > 0) { est.x.push(v); est.y.push(yOf(i)); }
  });
  const data = [
    seg(before, 'ci-before', 'CI now', { color: 'rgba(140, 149, 159, 0.6)', width: 14 }),
    seg(after, 'ci-after', 'CI after the design', { color: 'rgba(29, 78, 137, 0.85)', width: 6 }),
    { type: 'scatter', mode: 'markers', x: est.x, y: est.y, name: 'estimate', meta: { kind: 'ci-estimate' },
      marker: { color: '#d62728', size: 9, symbol: 'diamond' }, hovertemplate: 'estimate %{x:.4g}<extra></extra>' },
  ];
  const rse = rseTraces(names, before, after, yOf);
  const layout = base('', Math.max(240, 80 + 34 * n));
  layout.title = undefined;
  layout.margin = { l: 80, r: 16, t: 56, b: 48 };
  layout.showlegend = true;
  layout.legend = { orientation: 'h', x: 0, y: 1.0, yanchor: 'bottom', font: { size: 11 } };
  layout.xaxis = { ...AXIS, type: 'log', domain: [0, 0.6], range: logRange(data.flatMap((d) => d.x)), dtick: 1, tickformat: '~g',
                   title: { text: 'expected 95 % CI (log scale)' } };
  layout.xaxis2 = { ...AXIS, type: 'log', domain: [0.68, 1], anchor: 'y', range: logRange([...rse[1].x, ...rse[2].x]),
                    dtick: 1, tickformat: '~g', ticksuffix: ' %', title: { text: 'RSE now → after (log scale)' } };
  layout.yaxis = { ...AXIS, tickvals: names.map((_, i) => yOf(i)), ticktext: names.map(esc), range: [-0.7, n - 0.3],
                   zeroline: false, showgrid: false };
  layout.uirevision = 'design-ci';
  return { data: [...data, ...rse], layout };
}

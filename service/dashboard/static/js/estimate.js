// The "Estimate" section (parameters, the Fig. 1-like bounds chart, M_id) and the table of model
// versions with their latest errors.
import { draw, paramsFigure } from './plots.js';
import { el, fmt, fmtRange } from './util.js';

const $ = (id) => document.getElementById(id);

/** "mean NRMSE 0.41 (Σ 3.70 over 9 experiment × output)": the mean is comparable across revisions,
 * the sum is the paper's NRMSE_total (eq 24). */
export function nrmseText(e) {
  const n = e && e.nrmse ? Object.values(e.nrmse).reduce((k, row) => k + Object.values(row || {})
    .filter((v) => typeof v === 'number' && Number.isFinite(v)).length, 0) : 0;
  return `mean NRMSE = ${fmt(e ? e.nrmse_mean : null)} (Σ ${fmt(e ? e.nrmse_total : null)}`
    + `${n ? ` over ${n} experiment × output` : ''})`;
}

function parametersTable(e, model) {
  const params = e.parameters || {};
  const units = {};
  ((model && model.spec && model.spec.parameters) || []).forEach((p) => { units[p.name] = p.unit || ''; });
  const head = el('thead', {}, el('tr', {}, ['parameter', 'estimate', '95 % CI', 'prior box', 'tightened box',
                                             'from outputs', 'practical'].map((h) => el('th', { scope: 'col' }, h))));
  const rows = Object.entries(params).map(([name, p]) => el('tr', {},
    el('th', { scope: 'row' }, name, units[name] ? el('span', { class: 'unit' }, ` ${units[name]}`) : null),
    el('td', {}, fmt(p.value, 4)),
    el('td', {}, fmtRange(p.ci95), p.ci95_clipped_to_prior ? el('span', { class: 'unit', title: 'clipped to the prior box' }, ' *') : null),
    el('td', {}, fmtRange(p.prior_bounds)),
    el('td', {}, fmtRange(p.tightened_bounds)),
    el('td', {}, (p.identifiable_from || []).join(', ') || '—'),
    el('td', {}, p.practically_identifiable == null ? '—' : (p.practically_identifiable ? 'yes' : 'no'))));
  $('params-table').replaceChildren(el('caption', {}, `Parameters (estimate r${e.revision}, model v${e.model_version}; `
                                                       + '* = CI clipped to the prior box)'), head, el('tbody', {}, rows));
  draw($('params-chart'), paramsFigure(params));
}

function midTable(m) {
  const tab = $('mid-table');
  if (m && Array.isArray(m.matrix)) {
    const cap = el('caption', {}, 'Structural identifiability M', el('sub', {}, 'id'),
                   ': 1 = the parameter is identifiable from that output');
    const thead = el('thead', {}, el('tr', {}, el('th', { scope: 'col' }, 'output'),
                                     (m.parameters || []).map((p) => el('th', { scope: 'col' }, p))));
    const body = el('tbody', {}, (m.outputs || []).map((o, i) => el('tr', {}, el('th', { scope: 'row' }, o),
      (m.matrix[i] || []).map((v) => el('td', { class: v ? 'on' : 'off' }, v ? '1' : '0')))));
    tab.replaceChildren(cap, thead, body);
    $('mid-assumption').textContent = m.assumption ? `Assumption: ${m.assumption}` : '';
  } else {
    tab.replaceChildren(el('caption', {}, 'Structural identifiability: not in this estimate'));
    $('mid-assumption').textContent = '';
  }
}

/** The estimate shown (`e`, maybe of an older model version), the latest answer and the model. */
export function renderEstimate(e, latest, model) {
  const meta = $('estimate-meta');
  if (!e) {
    meta.textContent = latest ? `No estimate to show yet (${latest.status}).` : 'loading…';
    $('params-table').replaceChildren(el('caption', {}, 'Parameters'));
    $('mid-table').replaceChildren();
    return;
  }
  const took = e.timings && typeof e.timings.total_s === 'number' ? `computed in ${fmt(e.timings.total_s, 2)} s` : null;
  meta.textContent = [`estimate r${e.revision} (${e.status})`, `model v${e.model_version}`, `Φ = ${fmt(e.objective, 4)}`,
                      nrmseText(e), typeof e.n_measurements === 'number' ? `${e.n_measurements} measurements` : null, took,
                      e.created_at ? `at ${new Date(e.created_at).toLocaleString()}` : null].filter(Boolean).join(' · ');
  parametersTable(e, model);
  midTable(e.m_id);
}

/** The latest ok entry of a version's error history. */
export function latestOk(v) {
  const ok = (v.errors || []).filter((e) => e.status === 'ok');
  return ok.length ? ok[ok.length - 1] : null;
}

/** The versions table: Φ, AIC, BIC and both NRMSE figures of each version's latest ok estimate. */
export function renderVersions(versions, { canWrite, busy, onActivate }) {
  const head = el('thead', {}, el('tr', {}, ['version', 'note', 'created', 'latest estimate', 'objective Φ', 'AIC',
                                             'BIC', 'mean NRMSE', 'Σ NRMSE', '']
    .map((h, i) => el('th', { scope: 'col', class: i === 1 ? 'text' : null }, h))));
  const rows = versions.map((v) => {
    const e = latestOk(v);
    let action = '';
    if (!v.current) {
      action = el('button', { type: 'button', 'data-action': 'activate-version', 'data-version': String(v.version),
                              title: canWrite ? `make v${v.version} the current model again (it is refitted)`
                                : 'needs a key with the write role' }, 'make current');
      action.disabled = !canWrite || busy;
      action.addEventListener('click', () => onActivate(v.version));
    }
    return el('tr', { class: v.current ? 'current' : null, dataset: { version: String(v.version) } },
      el('th', { scope: 'row' }, `v${v.version}${v.current ? ' (current)' : ''}`),
      el('td', { class: 'text' }, v.note || ''),
      el('td', {}, v.created_at ? new Date(v.created_at).toLocaleString() : ''),
      el('td', {}, e ? `r${e.revision}` : 'none yet'),
      el('td', {}, fmt(e ? e.objective : null, 4)),
      el('td', {}, fmt(e ? e.aic : null, 4)),
      el('td', {}, fmt(e ? e.bic : null, 4)),
      el('td', { class: 'nrmse-mean' }, fmt(e ? e.nrmse_mean : null)),
      el('td', { class: 'nrmse-total' }, fmt(e ? e.nrmse_total : null)),
      el('td', {}, action));
  });
  $('versions-table').replaceChildren(el('caption', {}, 'Model versions (latest ok estimate of each; mean NRMSE: per '
    + 'experiment × output, Σ: the paper\'s NRMSE_total)'), head, el('tbody', {}, rows));
}

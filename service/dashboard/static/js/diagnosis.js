// The diagnosis of GET /diagnostics on the page: the summary with the located failures, the verdict
// with the recommendation and the runner-up (its near-equivalence margin and the discrimination
// design the service queued), and the ranked candidates. Every verdict shown — `verdict`,
// `adequate`, `significant`, `near_equivalent` — is the API's; the page never recomputes one.
import { describe } from './api.js';
import { el, fmt, fmtFixed, fmtRange } from './util.js';

const VERDICTS = {
  effect_found: 'an effect of the library explains the misfit',
  adequate: 'the model is adequate',
  unexplained_misfit: 'the model misfits and no effect of the library explains it',
};

const nameOf = (c) => (c && c.effect ? `${c.effect}(${c.target})` : '—');

/** The failures of a diagnosis with their number on the page (1, 2, … as in the failure list). */
export function numberedFailures(body) {
  const fails = body && Array.isArray(body.failures) ? body.failures : [];
  return fails.map((f, i) => {
    const w = Array.isArray(f.window) ? f.window : [f.t_start, f.t_end];
    const mean = f.mean_sigma ?? f.mean_residual;
    const exps = Array.isArray(f.experiments) ? f.experiments : (f.experiment ? [f.experiment] : []);
    const how = f.direction || (typeof mean === 'number' ? `${mean > 0 ? '+' : ''}${fmt(mean, 2)} σ` : '');
    return { n: i + 1, experiments: exps, t_start: w[0], t_end: w[1], output: f.output, mean, kind: f.kind,
             label: [f.output, how, f.kind === 'region' ? '(region)' : ''].filter(Boolean).join(' '),
             description: f.description || f.message || f.text || '' };
  });
}

/** The failure windows drawn on one experiment's residual plot. */
export function failuresOf(body, expId) {
  return numberedFailures(body)
    .filter((f) => f.experiments.includes(expId) && typeof f.t_start === 'number' && typeof f.t_end === 'number');
}

/** The summary above the residual plots: adequacy, the plain-language summary, the failures. */
export function renderDiagSummary(box, d, waiting) {
  const note = el('p', { class: 'muted' }, 'Residuals are (y − ŷ)/σ at the measurements; dashed lines at ±2. '
    + 'Red windows: where the diagnostics locate a systematic failure, numbered as in the list.');
  if (d.state === 'loading') {
    box.replaceChildren(el('p', {}, waiting ? 'Diagnostics: waiting for the estimate to catch up with the data…'
      : 'Diagnostics: loading…'), note);
    return;
  }
  if (d.state === 'missing' || d.state === 'error') {
    const head = d.state === 'missing' ? 'Diagnostics not available yet' : 'Diagnostics failed';
    box.replaceChildren(
      el('p', {}, el('strong', {}, head), ` (GET /diagnostics → ${describe(d.error)}).`),
      el('p', { class: 'muted' }, 'The residuals below are computed in the browser from the estimate\'s dense trajectories '
        + '(interpolated at the measurement times) and the measurements\' σ.'),
      note);
    return;
  }
  const b = d.body || {};
  const parts = [];
  if (d.state === 'pending') {
    parts.push(el('p', { id: 'diag-pending' }, 'Diagnostics are being computed… ', el('span', { class: 'muted' }, b.message || '')));
  } else if (b.status === 'failed') {
    parts.push(el('p', { class: 'bad' }, `The diagnosis failed: ${b.error || 'unknown error'}`));
  }
  if (typeof b.adequate === 'boolean') {
    parts.push(el('p', { id: 'adequacy' }, el('span', { class: b.adequate ? 'good' : 'bad' },
                                               b.adequate ? '✓ the model is adequate' : '✗ the model is not adequate'),
                  typeof b.revision === 'number' ? ` (diagnosis of estimate r${b.revision}, model v${b.model_version})` : '',
                  b.stale ? ' — newer data have arrived since' : ''));
  }
  if (b.summary) parts.push(el('p', { class: 'summary', id: 'diag-text' }, b.summary));
  const fails = numberedFailures(b);
  if (fails.length) {
    parts.push(el('ol', { class: 'failures', id: 'failure-list' }, fails.map((f) => {
      const head = [f.experiments.join(', '), f.output, typeof f.t_start === 'number' ? `t = ${fmt(f.t_start)}–${fmt(f.t_end)} h` : null,
                    typeof f.mean === 'number' ? `mean ${fmt(f.mean, 2)} σ` : null].filter(Boolean).join(' · ');
      return el('li', { dataset: { n: String(f.n) } }, el('strong', {}, head), head ? ': ' : '', f.description);
    })));
  }
  parts.push(note);
  box.replaceChildren(...parts);
}

function runnerUpRows(b, onShowDesign) {
  const cands = Array.isArray(b.candidates) ? b.candidates : [];
  const best = cands[0];
  const r = b.runner_up;
  const rows = [];
  if (best) rows.push(['best', `${nameOf(best)}: ΔBIC ${fmtFixed(best.delta_bic)}`, 'best']);
  if (!r) return rows;
  rows.push(['runner-up', `${nameOf(r)}: ΔBIC ${fmtFixed(r.delta_bic)}`, 'runner-up']);
  const equiv = r.near_equivalent === true ? 'near-equivalent: the data do not tell the two apart'
    : r.near_equivalent === false ? 'not near-equivalent' : '';
  rows.push(['margin', `${fmtFixed(r.margin_bic)} BIC behind the best${equiv ? ` — ${equiv}` : ''}`, 'margin']);
  const disc = r.discrimination || null;
  const cur = disc && disc.current;
  if (cur && typeof cur.max_difference_sigma === 'number') {
    const where = cur.experiment ? ` (${cur.output} of ${cur.experiment} at t = ${fmt(cur.t)} h)` : '';
    rows.push(['on the current experiments', `they differ by at most ${fmt(cur.max_difference_sigma)} σ${where}`, 'difference']);
  }
  const design = r.design;
  if (design && typeof design.id === 'number') {
    const rivals = Array.isArray(design.rivals) ? design.rivals.join(' vs ') : '';
    const button = el('button', { type: 'button', class: 'secondary', id: 'runner-up-design',
                                  dataset: { designId: String(design.id) }, title: design.href || `/design/${design.id}`,
                                  onclick: () => onShowDesign(design.id) },
                      `Show design #${design.id} in "Next experiment"`);
    rows.push(['proposed experiment', el('span', {}, `Design #${design.id}, discrimination ${rivals} `
      + `(${design.status || '?'} when the diagnosis was stored). `, button), 'design']);
  } else if (r.design && r.design.command) {
    rows.push(['proposed experiment', el('code', {}, r.design.command), 'design']);
  }
  return rows;
}

/** The verdict card: what the diagnosis concludes and what it recommends. */
export function renderVerdict(box, d, onShowDesign) {
  if (d.state !== 'ok' || !d.body || d.body.status !== 'ok') {
    const why = d.state === 'pending' ? 'being computed…' : d.state === 'loading' ? 'loading…'
      : d.body && d.body.status === 'failed' ? `the diagnosis failed: ${d.body.error || 'unknown error'}`
        : 'not available yet (it needs an ok estimate of the current model).';
    box.replaceChildren(el('h3', {}, 'Diagnosis'), el('p', { class: 'muted', id: 'verdict-missing' }, `Diagnosis ${why}`));
    box.dataset.verdict = '';
    return;
  }
  const b = d.body;
  box.dataset.verdict = b.verdict || '';
  const parts = [el('h3', {}, 'Diagnosis')];
  if (b.verdict) {
    parts.push(el('p', { id: 'verdict' }, 'Verdict: ', el('strong', { class: b.verdict === 'adequate' ? 'good' : 'bad' },
      VERDICTS[b.verdict] || b.verdict), ' ', el('code', { class: 'unit' }, b.verdict),
    typeof b.revision === 'number' ? el('span', { class: 'muted' }, ` — estimate r${b.revision}, model v${b.model_version}`
      + `${b.stale ? ', newer data have arrived since' : ''}`) : null));
  }
  if (b.recommendation) parts.push(el('p', { id: 'recommendation', class: 'summary' }, b.recommendation));
  const rows = runnerUpRows(b, onShowDesign);
  if (rows.length) {
    parts.push(el('dl', { class: 'kv', id: 'runner-up' }, rows.flatMap(([k, v, key]) => [
      el('dt', {}, k), el('dd', { dataset: { key } }, v)])));
  }
  box.replaceChildren(...parts);
}

const TOP = 5;

/** The ranked candidates (best first) with their evidence, ΔBIC to two decimals and the margin to the next. */
export function renderCandidates(box, d, { canWrite, busy, all, onAdd, onToggle }) {
  if (d.state === 'loading') { box.replaceChildren(el('p', { class: 'muted' }, 'loading…')); return; }
  if (d.state !== 'ok' && d.state !== 'pending') {
    box.replaceChildren(el('p', { class: 'muted' }, 'No ranked candidates: diagnostics are not available yet. '
      + 'An effect from the library can still be added below.'));
    return;
  }
  const list = Array.isArray(d.body.candidates) ? d.body.candidates : [];
  if (!list.length) {
    box.replaceChildren(el('p', { class: 'muted' }, d.state === 'pending' ? 'Candidates are being ranked…'
      : 'No candidate effects (the model may be adequate).'));
    return;
  }
  const cols = ['#', 'effect', 'target', 'Δ objective', 'LR p-value', 'Δ AIC', 'Δ BIC', 'Δ BIC to the next',
                'validation NRMSE change', 'new parameters', ''];
  const head = el('thead', {}, el('tr', {}, cols.map((c, i) => el('th', { scope: 'col',
                                                                         class: i === 1 || i === 9 ? 'text' : null }, c))));
  const rows = list.map((c, i) => {
    const np = Object.entries(c.new_parameters || {}).map(([n, p]) => {
      const v = p && typeof p === 'object' ? p.value : p;
      const ci = p && typeof p === 'object' && Array.isArray(p.ci95) ? ` ${fmtRange(p.ci95)}` : '';
      return `${n} = ${fmt(v)}${ci}`;
    }).join('; ');
    const btn = el('button', { type: 'button', dataset: { action: 'add-effect', effect: c.effect, target: c.target },
                               'aria-label': `Add ${c.effect} on ${c.target}`,
                               title: canWrite ? `add ${c.effect} on ${c.target}: a new model version` : 'needs a key with the write role' },
                   'Add');
    btn.disabled = !canWrite || busy;
    btn.addEventListener('click', () => onAdd(c.effect, c.target));
    const next = list[i + 1];
    const gap = next && typeof next.delta_bic === 'number' && typeof c.delta_bic === 'number' ? next.delta_bic - c.delta_bic : null;
    return el('tr', { dataset: { effect: c.effect, target: c.target, significant: String(c.significant === true) },
                      hidden: i >= TOP && !all },
      el('td', {}, String(c.rank ?? i + 1)),
      el('th', { scope: 'row', class: 'text' }, c.title ? `${c.effect} — ${c.title}` : c.effect,
         c.significant === true ? el('span', { class: 'tag sig', title: 'significant improvement of the fit (the API\'s verdict)' },
                                     'significant') : null),
      el('td', {}, c.target),
      el('td', {}, fmtFixed(c.delta_objective)),
      el('td', {}, fmt(c.lr_p_value, 2)),
      el('td', {}, fmtFixed(c.delta_aic)),
      el('td', { class: 'dbic' }, fmtFixed(c.delta_bic)),
      el('td', { class: 'margin', title: next ? `ΔBIC of #${i + 2} minus this one's` : '' }, gap === null ? '—' : fmtFixed(gap, 2, true)),
      el('td', {}, fmt(c.validation_nrmse_change)),
      el('td', { class: 'text' }, np || '—'),
      el('td', {}, btn));
  });
  const more = list.length > TOP
    ? el('button', { type: 'button', class: 'secondary', id: 'candidates-more', 'aria-expanded': String(all),
                     onclick: onToggle }, all ? `Show the best ${TOP}` : `Show all ${list.length}`)
    : null;
  box.replaceChildren(...[el('table', { class: 'data', id: 'candidates-table' }, head, el('tbody', {}, rows)), more]
    .filter(Boolean));
}

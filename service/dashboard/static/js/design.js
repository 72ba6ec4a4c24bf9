// The "Next experiment" panel: the study's experiment designs (GET /design), the proposed experiment
// and what it is expected to achieve, and — for write keys — proposing one (POST /design) and
// applying it (POST /design/{id}/apply).
import { ApiError, api, describe } from './api.js';
import { ciFigure, designInputsFigure, predictionFigure } from './design_plots.js';
import { draw } from './plots.js';
import { el, fmt, fmtRange, single } from './util.js';

const $ = (id) => document.getElementById(id);
const sleep = (ms) => new Promise((resolve) => setTimeout(resolve, ms));
const FINISHED = new Set(['done', 'failed']);
const MAX_RIVALS = 5; // POST /design takes at most five rivals
const pct = (r) => (typeof r === 'number' && Number.isFinite(r) ? `${fmt(100 * r)} %` : '—');
const when = (iso) => (iso ? new Date(iso).toLocaleString() : '');

export class DesignPanel {
  /** ctx: canWrite(), onError(err, where), showBanner(text), candidates(), parameters(), units(),
   * experiments() (GET /experiments → data). */
  constructor(ctx) {
    this.ctx = ctx;
    this.rows = [];             // GET /design → data, oldest first
    this.state = 'loading';     // loading | ok | missing | error
    this.error = null;
    this.pinned = null;         // the id the user chose to see; null: the newest done one
    this.following = new Set(); // ids being long-polled
    this.drawn = null;          // what the result card shows (id:status:applied_to)
    this.busy = false;          // a POST is under way
    this.proposed = null;       // the id this page proposed last (its status goes to the action line)
    this.refresh = single(() => this.load());
  }

  bind() {
    $('design-form').addEventListener('submit', (ev) => { ev.preventDefault(); this.propose(); });
    $('design-objective').addEventListener('change', () => this.renderForm());
    this.renderForm();
  }

  /** A state event of the page's follower: re-read the designs when their summary changed (or, where
   * the events carry none, when the data changed). */
  onState(st, prev) {
    const changed = st.design === undefined ? !prev || st.revision !== prev.revision : !prev || st.design !== prev.design;
    if (changed || this.state === 'loading') this.refresh();
  }

  async load() {
    try {
      const r = await api('/design');
      this.rows = (r.data || []).slice().sort((a, b) => a.id - b.id);
      this.state = 'ok';
    } catch (e) {
      if (e instanceof ApiError && e.status === 401) { this.ctx.onError(e, 'GET /design'); return; }
      this.state = e instanceof ApiError && e.status === 404 ? 'missing' : 'error';
      this.error = e;
    }
    this.render();
    this.rows.filter((d) => !FINISHED.has(d.status)).forEach((d) => this.follow(d.id));
  }

  /** Long-poll one queued/running design until it is done or failed. */
  async follow(id) {
    if (this.following.has(id)) return;
    this.following.add(id);
    try {
      for (let backoff = 1000; ;) {
        let d;
        try {
          d = await api(`/design/${id}?wait=25`);
        } catch (e) {
          if (e instanceof ApiError && (e.status === 401 || e.status === 404)) {
            if (e.status === 401) this.ctx.onError(e, `GET /design/${id}`);
            return;
          }
          await sleep(backoff);
          backoff = Math.min(2 * backoff, 15000);
          continue;
        }
        this.put(d);
        if (FINISHED.has(d.status)) return;
      }
    } finally { this.following.delete(id); }
  }

  put(d) {
    if (d.id === this.proposed && FINISHED.has(d.status)) {
      this.proposed = null;
      const err = d.error || {};
      this.action(d.status === 'done' ? `Design #${d.id} is done (${fmt(d.seconds, 2)} s): shown below.`
        : `Design #${d.id} failed: ${err.message || 'unknown error'}${err.field ? ` (field: ${err.field})` : ''}`,
      d.status !== 'done');
    }
    const i = this.rows.findIndex((r) => r.id === d.id);
    if (i >= 0) this.rows[i] = d; else this.rows.push(d);
    this.rows.sort((a, b) => a.id - b.id);
    this.render();
  }

  /** Show design `id` (e.g. the discrimination design a diagnosis queued for its runner-up), whatever its
   * status: a queued or running one is followed until it is done. */
  select(id) {
    this.pinned = id;
    const row = this.rows.find((d) => d.id === id);
    if (!row) this.refresh(); else if (!FINISHED.has(row.status)) this.follow(id);
    this.render();
    $('design-section').scrollIntoView({ block: 'start' });
    $('design-result').focus({ preventScroll: true });
  }

  shown() {
    if (this.pinned !== null) {
      const p = this.rows.find((d) => d.id === this.pinned);
      if (p) return p;
    }
    const done = this.rows.filter((d) => d.status === 'done');
    return done.length ? done[done.length - 1] : null;
  }

  render() {
    this.renderStatus();
    this.renderList();
    this.renderResult();
    this.renderForm();
  }

  // --------------------------------------------------------------------------------- status, list
  renderStatus() {
    const node = $('design-status');
    const active = this.rows.filter((d) => !FINISHED.has(d.status));
    const newest = this.rows.length ? this.rows[this.rows.length - 1] : null;
    node.dataset.state = active.length ? active[active.length - 1].status : (newest ? newest.status : 'none');
    if (this.state === 'loading') { node.textContent = 'loading…'; return; }
    if (this.state === 'missing') { node.textContent = 'Experiment design is not available on this server (GET /design: 404).'; return; }
    if (this.state === 'error') { node.textContent = `The designs could not be read: ${describe(this.error)}`; return; }
    const parts = [];
    if (!this.rows.length) {
      parts.push(`No design yet.${this.ctx.canWrite() ? ' Propose one below.' : ' A key with the write role can propose one.'}`);
    }
    for (const d of active) {
      parts.push(`Design #${d.id} (${d.objective}) is ${d.status} — queued at ${when(d.created_at)}; `
        + 'its result appears here when the worker is done.');
    }
    if (newest && newest.status === 'failed') {
      const err = newest.error || {};
      parts.push(`Design #${newest.id} failed: ${err.message || 'unknown error'}${err.field ? ` (field: ${err.field})` : ''}.`);
    }
    const shown = this.shown();
    if (shown) parts.push(`Showing design #${shown.id}${this.pinned === shown.id ? ' (chosen from the list)' : ', the newest done one'}.`);
    node.textContent = parts.join(' ');
  }

  renderList() {
    const box = $('design-list');
    if (!this.rows.length) { box.replaceChildren(el('p', { class: 'muted' }, 'No designs yet.')); return; }
    const shown = this.shown();
    const head = el('thead', {}, el('tr', {}, ['#', 'objective', 'criterion', 'status', 'model', 'data', 'created',
                                               'applied to', ''].map((h) => el('th', { scope: 'col' }, h))));
    const rows = this.rows.slice().reverse().map((d) => {
      const isShown = shown && shown.id === d.id;
      const show = el('button', { type: 'button', class: 'secondary', dataset: { action: 'show-design', designId: String(d.id) },
                                  'aria-label': `Show design ${d.id}`, disabled: d.status !== 'done' && d.status !== 'failed' },
                      isShown ? 'shown' : 'show');
      show.addEventListener('click', () => { this.pinned = d.id; this.render(); $('design-result').focus(); });
      const res = d.result || {};
      return el('tr', { class: isShown ? 'current' : null, 'aria-current': isShown ? 'true' : null,
                        dataset: { designId: String(d.id), status: d.status } },
        el('th', { scope: 'row' }, `#${d.id}`),
        el('td', {}, d.objective),
        el('td', {}, res.criterion || (d.request && d.request.criterion) || '—'),
        el('td', { class: d.status === 'failed' ? 'bad' : null }, d.status),
        el('td', {}, `v${d.model_version}`),
        el('td', {}, `r${d.revision}`),
        el('td', {}, when(d.created_at)),
        el('td', { class: 'applied' }, d.applied_to || '—'),
        el('td', {}, show));
    });
    box.replaceChildren(el('table', { class: 'data', id: 'design-list-table' },
                           el('caption', {}, 'Designs of this study, newest first'), head, el('tbody', {}, rows)));
  }

  // ------------------------------------------------------------------------------------- result
  renderResult() {
    const card = $('design-result');
    const d = this.shown();
    if (!d) { card.hidden = true; this.drawn = null; return; }
    card.hidden = false;
    card.dataset.designId = String(d.id);
    card.dataset.status = d.status;
    const key = `${d.id}:${d.status}:${d.applied_to}:${this.ctx.canWrite()}`;
    if (key === this.drawn) return;
    this.drawn = key;
    $('design-head').textContent = `Design #${d.id}: ${d.objective}`;
    if (!FINISHED.has(d.status)) {
      const rivals = d.request && Array.isArray(d.request.rivals) ? ` between ${d.request.rivals.join(' and ')}` : '';
      $('design-meta').textContent = `${d.status} · model v${d.model_version} · data r${d.revision} · seed ${d.seed}`;
      $('design-text').textContent = `Design #${d.id} (${d.objective}${rivals}) is ${d.status}: the worker computes it; `
        + 'its result appears here when it is done.';
      ['design-numbers', 'design-setup', 'design-precision', 'design-discrimination'].forEach((id) => { $(id).hidden = true; });
      $('design-apply-box').replaceChildren();
      return;
    }
    if (d.status === 'failed' || !d.result) {
      const err = d.error || {};
      $('design-meta').textContent = `${d.status} · model v${d.model_version} · data r${d.revision} · seed ${d.seed}`;
      $('design-text').textContent = `No design: ${err.message || 'unknown error'}${err.field ? ` (field: ${err.field})` : ''}`;
      ['design-numbers', 'design-setup', 'design-precision', 'design-discrimination'].forEach((id) => { $(id).hidden = true; });
      this.renderApply(d);
      return;
    }
    const r = d.result;
    $('design-meta').textContent = [
      `${r.criterion} criterion`, `model v${d.model_version}`, `designed on data r${d.revision}`, `seed ${r.seed ?? d.seed}`,
      `${r.evaluations ?? '?'} candidates in ${fmt(r.seconds, 2)} s`,
      typeof d.seconds === 'number' ? `job ${fmt(d.seconds, 2)} s` : null, d.finished_at ? `done ${when(d.finished_at)}` : null,
    ].filter(Boolean).join(' · ');
    $('design-text').textContent = r.text || '';
    this.renderNumbers(r);
    this.renderSetup(d, r.design);
    this.renderPrecision(r);
    this.renderDiscrimination(r);
    this.renderApply(d);
  }

  renderNumbers(r) {
    const rows = [
      ['criterion', `${r.criterion}: ${fmt(r.criterion_value, 4)}`],
      ['baseline', `${r.baseline || '—'}: ${fmt(r.baseline_value, 4)}`],
      ['gain vs baseline', r.gain === null || r.gain === undefined ? '—' : `${fmt(r.gain)}×`],
    ];
    if (r.objective === 'discrimination') {
      rows.push(['separation (linearised)', `${fmt(r.separation_sigma)} σ (baseline ${fmt(r.baseline_separation_sigma)} σ)`],
                ['separation (refitted, robust)',
                 `${fmt(r.robust_separation_sigma)} σ (baseline ${fmt(r.baseline_robust_separation_sigma)} σ)`]);
    }
    const counts = Object.entries(r.status_counts || {}).map(([k, v]) => `${k} ${v}`).join(', ');
    if (counts) rows.push(['candidates', counts]);
    const box = $('design-numbers');
    box.hidden = false;
    box.replaceChildren(...rows.flatMap(([k, v]) => [el('dt', {}, k), el('dd', { dataset: { key: k } }, v)]));
  }

  renderSetup(d, design) {
    $('design-setup').hidden = false;
    const t0 = typeof design.t0 === 'number' ? design.t0 : 0;
    const redesign = d.request && d.request.experiment_id;
    const kv = [['experiment', `${design.id} (${design.role || 'fit'})${redesign ? ` — redesigns the future inputs of ${redesign}` : ''}`],
                ['horizon', `${fmt(t0)} – ${fmt(design.t_end)} h`],
                ...Object.entries(design.initial_state || {}).map(([k, v]) => [`${k}(0)`, fmt(v, 4)]),
                ...Object.entries(design.constants || {}).map(([k, v]) => [k, `${fmt(v, 4)} (constant)`])];
    $('design-initial').replaceChildren(el('caption', {}, 'Initial state and constants'),
                                        el('tbody', {}, kv.map(([k, v]) => el('tr', {}, el('th', { scope: 'row' }, k),
                                                                              el('td', { class: 'text' }, v)))));
    const pieces = Object.entries(design.inputs || {}).map(([u, ps]) => el('tr', {}, el('th', { scope: 'row' }, u),
      el('td', { class: 'text' }, ps.map(([a, b, v]) => `[${fmt(a)}, ${fmt(b)}] h: ${fmt(v, 4)}`).join(' · '))));
    $('design-pieces-table').replaceChildren(el('caption', {}, 'Inputs, piecewise constant'),
                                       el('tbody', {}, pieces.length ? pieces : el('tr', {}, el('td', {}, 'none (batch)'))));
    const samples = Object.entries(design.t_samples || {}).map(([o, ts]) => el('tr', { dataset: { output: o } },
      el('th', { scope: 'row' }, o), el('td', {}, String(ts.length)), el('td', { class: 'text times' }, ts.map((t) => fmt(t, 4)).join(', '))));
    $('design-samples-table').replaceChildren(el('caption', {}, 'Sampling times per output (h)'),
      el('thead', {}, el('tr', {}, ['output', 'n', 'times'].map((h) => el('th', { scope: 'col' }, h)))), el('tbody', {}, samples));
    const div = $('design-inputs');
    draw(div, designInputsFigure(design));
    const n = Object.values(design.t_samples || {}).reduce((s, ts) => s + ts.length, 0);
    div.setAttribute('aria-label', `Designed inputs ${Object.keys(design.inputs || {}).join(', ') || 'none'} over `
      + `${fmt(t0)}–${fmt(design.t_end)} h and ${n} sampling times`);
  }

  renderPrecision(r) {
    const box = $('design-precision');
    const before = r.ci_before;
    const after = r.ci_after || {};
    box.hidden = !before;
    if (!before) return;
    const prior = this.ctx.parameters();
    const units = this.ctx.units();
    const atPrior = (name, ci) => {
      const b = prior[name] && prior[name].prior_bounds;
      const same = (x, y) => typeof x === 'number' && typeof y === 'number' && Math.abs(x - y) <= 1e-9 * Math.max(Math.abs(y), 1e-300);
      return Array.isArray(b) && Array.isArray(ci) && same(ci[0], b[0]) && same(ci[1], b[1]);
    };
    const ciCell = (name, c) => el('td', {}, c ? fmtRange(c.ci95) : '—',
      c && atPrior(name, c.ci95) ? el('span', { class: 'unit', title: 'the whole prior box' }, ' *') : null);
    const head = el('thead', {}, el('tr', {}, ['parameter', 'estimate', '95 % CI now', 'RSE now', '95 % CI after',
                                               'RSE after', 'CI width after / now', 'practically identifiable']
      .map((h) => el('th', { scope: 'col' }, h))));
    const rows = Object.entries(before).map(([name, b]) => {
      const a = after[name];
      const w = (c) => (c && Array.isArray(c.ci95) && c.ci95[0] > 0 ? Math.log10(c.ci95[1] / c.ci95[0]) : null);
      const ratio = w(b) && w(a) !== null ? w(a) / w(b) : null;
      const yes = (c) => (c ? (c.identifiable ? 'yes' : 'no') : '—');
      return el('tr', { dataset: { parameter: name } },
        el('th', { scope: 'row' }, name, units[name] ? el('span', { class: 'unit' }, ` ${units[name]}`) : null),
        el('td', {}, fmt(b.value, 4)), ciCell(name, b), el('td', { class: 'rse-before' }, pct(b.rse)),
        ciCell(name, a), el('td', { class: 'rse-after' }, pct(a ? a.rse : null)),
        el('td', { title: 'ratio of the CI widths in log10 units' }, ratio === null ? '—' : `${fmt(ratio, 2)}×`),
        el('td', { class: a && a.identifiable && !b.identifiable ? 'good' : null }, `${yes(b)} → ${yes(a)}`));
    });
    $('design-ci-table').replaceChildren(el('caption', {}, 'Expected 95 % confidence intervals (first order) before '
      + 'and after the design; * = the whole prior box'), head, el('tbody', {}, rows));
    const div = $('design-ci-chart');
    draw(div, ciFigure(before, after));
    div.setAttribute('aria-label', `Expected 95 % CIs of ${rows.length} parameters now and after the design (log axis)`);
  }

  renderDiscrimination(r) {
    const box = $('design-discrimination');
    const preds = Array.isArray(r.predictions) ? r.predictions : [];
    box.hidden = r.objective !== 'discrimination';
    if (box.hidden) return;
    $('design-rivals-line').textContent = `Rivals: ${(r.rivals || []).join(' vs ')}. Pairwise separation (linearised): `
      + `${(r.pairs || []).map((p) => `${p.rivals.join(' – ')} ${fmt(p.separation_sigma)} σ`).join('; ') || '—'}.`;
    $('design-part-most').replaceChildren(...(r.part_most || []).map((p) => el('li', {},
      `${p.rivals.join(' and ')} part most in ${p.output} at t = ${fmt(p.t)} h: ${fmt(p.sigma)} σ with their prediction `
      + `uncertainty (${fmt(p.noise_sigma)} σ of noise alone).`)));
    const head = el('thead', {}, el('tr', {}, ['if true', 'against', 'ΔBIC now', 'expected after (at least, refitted)',
                                               'expected (linearised)', 'agreement gap Δ'].map((h) => el('th', { scope: 'col' }, h))));
    const rows = (r.expected_delta_bic || []).map((b) => el('tr', {}, el('th', { scope: 'row' }, b.if_true),
      el('td', {}, b.against), el('td', {}, fmt(b.current, 4)),
      el('td', {}, fmt(b.expected, 4)),
      el('td', {}, fmt(b.expected_linearised, 4)), el('td', {}, fmt(b.agreement_gap, 4))));
    $('design-bic-table').replaceChildren(el('caption', {}, 'Expected ΔBIC (rival − true model); the text above says '
      + 'whether one such experiment settles it'),
                                          head, el('tbody', {}, rows));
    const design = r.design;
    const t0 = typeof design.t0 === 'number' ? design.t0 : 0;
    const outputs = preds.length ? Object.keys(preds[0].outputs || {}) : [];
    const grid = $('design-pred');
    grid.replaceChildren(...outputs.map((o) => el('div', { class: 'card' },
      el('div', { class: 'plot', id: `design-pred-${o}`, role: 'img' }))));
    for (const o of outputs) {
      const div = $(`design-pred-${o}`);
      draw(div, predictionFigure({ output: o, predictions: preds, partMost: r.part_most, samples: (design.t_samples || {})[o],
                                   t0, tEnd: design.t_end }));
      div.setAttribute('aria-label', `${o}: predictions of ${preds.map((p) => p.label).join(' and ')} with 95 % bands`);
    }
    if (!outputs.length) grid.replaceChildren(el('p', { class: 'muted' }, 'No predictions in this design.'));
  }

  renderApply(d) {
    const box = $('design-apply-box');
    const redesign = d.request && d.request.experiment_id;
    if (d.applied_to) {
      box.replaceChildren(el('p', { id: 'design-applied', class: 'good' },
        redesign ? `Applied: the future inputs of experiment ${d.applied_to} were replaced.`
          : `Applied: experiment ${d.applied_to} was created from this design.`));
      return;
    }
    if (!this.ctx.canWrite() || d.status !== 'done') {
      box.replaceChildren(el('p', { class: 'muted' }, d.status === 'done' ? 'Not applied yet.' : ''));
      return;
    }
    const target = redesign ? `replace the future inputs of ${redesign}` : `create experiment ${d.result.design.id}`;
    const btn = el('button', { type: 'button', id: 'design-apply', dataset: { designId: String(d.id) },
                               title: `POST /design/${d.id}/apply` }, `Apply: ${target}`);
    btn.disabled = this.busy;
    btn.addEventListener('click', () => this.apply(d.id));
    box.replaceChildren(btn, el('span', { class: 'muted' }, ' The plant then runs it; its measurements are posted as for any experiment.'));
  }

  async apply(id) {
    if (!this.ctx.canWrite() || this.busy) return;
    this.setBusy(true);
    this.action(`Applying design #${id}…`);
    try {
      const d = await api(`/design/${id}/apply`, { method: 'POST' });
      this.action(`Design #${id} applied: experiment ${d.applied_to}.`);
      this.put(d);
    } catch (e) {
      if (e instanceof ApiError && e.status === 401) { this.ctx.onError(e, `POST /design/${id}/apply`); return; }
      this.action(`Could not apply design #${id}: ${describe(e)}`, true);
      this.ctx.showBanner(`POST /design/${id}/apply: ${describe(e)}`);
      this.refresh();
    } finally { this.setBusy(false); }
  }

  // --------------------------------------------------------------------------------------- form
  renderForm() {
    const form = $('design-form');
    form.hidden = !this.ctx.canWrite();
    if (form.hidden) return;
    const discrimination = $('design-objective').value === 'discrimination';
    $('design-criterion-box').hidden = discrimination;
    $('design-rivals').hidden = !discrimination;
    $('design-propose').disabled = this.busy;
    const apply = $('design-apply');
    if (apply) apply.disabled = this.busy;
    this.renderTargets();
    this.renderRivals();
  }

  /** A new experiment, or a running one (measured, not yet at its end) whose future inputs to redesign. */
  renderTargets() {
    const sel = $('design-form-experiment');
    const running = this.ctx.experiments().filter((x) => typeof x.t_latest === 'number' && x.t_latest < x.t_end);
    const sig = running.map((x) => `${x.id}@${x.t_latest}`).join('|');
    if (sel.dataset.sig === sig) return;
    sel.dataset.sig = sig;
    const current = sel.value;
    sel.replaceChildren(el('option', { value: '' }, 'a new experiment'), ...running.map((x) => el('option', { value: x.id },
      `the rest of ${x.id} (its inputs after ${fmt(x.t_latest)} h, to ${fmt(x.t_end)} h)`)));
    if (running.some((x) => x.id === current)) sel.value = current;
  }

  renderRivals() {
    const list = this.ctx.candidates().slice(0, MAX_RIVALS - 1);
    const box = $('design-rival-list');
    const sig = list.map((c) => `${c.effect}:${c.target}`).join('|');
    if (box.dataset.sig === sig && box.childElementCount) return;
    const checked = new Set([...box.querySelectorAll('input:checked')].map((i) => i.value));
    const first = !box.childElementCount;
    const fresh = !box.dataset.sig; // the first candidates: tick the best one
    box.dataset.sig = sig;
    const item = (value, label, on) => {
      const id = `design-rival-${value.replace(/[^A-Za-z0-9_]/g, '-')}`;
      return el('label', { for: id, class: 'check' },
                el('input', { type: 'checkbox', id, name: 'rival', value, checked: on }), ` ${label}`);
    };
    const items = [item('current', 'the current model', first || checked.has('current'))];
    list.forEach((c, i) => {
      const v = `${c.effect}:${c.target}`;
      items.push(item(v, `${v} (ΔBIC ${fmt(c.delta_bic)})`, fresh ? i === 0 : checked.has(v)));
    });
    $('design-rivals-help').textContent = list.length
      ? 'Rivals are the candidates of the diagnosis (at most five, with the current model). None ticked: the current '
        + 'model against the best candidate.'
      : 'No diagnosis with candidates yet (see "Improve the model"): the service needs one to discriminate.';
    box.replaceChildren(...items);
  }

  body() {
    const body = { objective: $('design-objective').value };
    if (body.objective === 'precision') body.criterion = $('design-criterion').value;
    if ($('design-form-experiment').value) body.experiment_id = $('design-form-experiment').value;
    for (const [id, key] of [['design-form-samples', 'samples'], ['design-form-pieces', 'pieces'], ['design-form-budget', 'budget'],
                             ['design-form-seed', 'seed']]) {
      const v = $(id).value.trim();
      if (v !== '') body[key] = Number(v);
    }
    if (body.objective === 'discrimination') {
      const rivals = [...document.querySelectorAll('#design-rival-list input:checked')].map((i) => i.value);
      if (rivals.length) body.rivals = rivals;
    }
    return body;
  }

  async propose() {
    if (!this.ctx.canWrite() || this.busy) return;
    const body = this.body();
    this.setBusy(true);
    this.action(`Proposing a ${body.objective} design…`);
    try {
      const d = await api('/design', { method: 'POST', body });
      this.pinned = null;
      this.proposed = d.id;
      this.action(`Design #${d.id} queued (${d.objective}, seed ${d.seed}); the worker computes it.`);
      this.put(d);
      this.follow(d.id);
    } catch (e) {
      if (e instanceof ApiError && e.status === 401) { this.ctx.onError(e, 'POST /design'); return; }
      this.action(`Could not propose: ${describe(e)}`, true);
      this.ctx.showBanner(`POST /design: ${describe(e)}`);
    } finally { this.setBusy(false); }
  }

  setBusy(on) {
    this.busy = on;
    this.renderForm();
  }

  action(text, bad = false) {
    const node = $('design-action');
    node.textContent = text;
    node.hidden = !text;
    node.classList.toggle('bad', bad);
  }
}

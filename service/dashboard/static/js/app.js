// The igbt dashboard: the fit, the residuals and failures, the estimate, the model's improvement and
// the next experiment, live from the key-scoped API.
import { ApiError, api, auth, describe } from './api.js';
import { DesignPanel } from './design.js';
import { failuresOf, renderCandidates as drawCandidates, renderDiagSummary as drawDiagSummary, renderVerdict } from './diagnosis.js';
import { renderEstimate as drawEstimate, latestOk, renderVersions as drawVersions } from './estimate.js';
import { Follower } from './live.js';
import { draw, errorsFigure, fitFigure, inputFigure, residFigure } from './plots.js';
import { colorOf, el, fmt, interp, sigmaOf, single, steps } from './util.js';

const $ = (id) => document.getElementById(id);
const sleep = (ms) => new Promise((resolve) => setTimeout(resolve, ms));

const S = {
  opened: false,
  noAuth: false,
  study: null,              // GET /study
  model: null,              // GET /model
  experiments: [],          // GET /experiments → data
  meas: new Map(),          // experiment id → {rows, maxRev}
  dataRevision: null,       // data revision of what is shown
  estimate: null,           // the newest estimate that has trajectories (maybe of an older model version)
  latest: null,             // the newest estimate body as answered (may be pending / failed)
  versions: [],             // GET /model/versions → data
  diagnostics: { state: 'loading', body: null, error: null },
  library: null,            // GET /dashboard/effects
  lastState: null,
  seenEstimateKey: null,
  pushedEstimate: null,     // an estimate body that came with a long-poll answer
  busyEffect: false,
  followed: null,           // {version, from, effect, target}: the version an "add" created
  allCandidates: false,
};

// ----------------------------------------------------------------------------------- status, errors
function showBanner(text) {
  $('banner-text').textContent = text;
  $('banner').hidden = false;
}

function hideBanner() { $('banner').hidden = true; }

function setLive(kind, text) {
  const node = $('live');
  node.dataset.state = kind;
  node.textContent = text;
}

function canWrite() {
  return S.noAuth || (S.study && (S.study.role === 'write' || S.study.role === 'admin'));
}

function outputsOf() {
  if (S.model && S.model.spec && S.model.spec.outputs) return Object.keys(S.model.spec.outputs);
  const t = S.estimate && S.estimate.trajectories ? Object.values(S.estimate.trajectories)[0] : null;
  return t ? Object.keys(t).filter((k) => k !== 't' && !k.endsWith('_lo') && !k.endsWith('_hi')) : [];
}

function inputsOf(exp) {
  const names = new Set(S.model && S.model.spec && Array.isArray(S.model.spec.inputs) ? S.model.spec.inputs : []);
  Object.keys(exp.inputs || {}).forEach((k) => names.add(k));
  return [...names];
}

function noise() {
  return S.study && S.study.config ? S.study.config.noise : null;
}

function handleError(e, where) {
  if (e instanceof ApiError && e.status === 401) { needKey(describe(e)); return; }
  showBanner(`${where}: ${describe(e)}`);
}

const designs = new DesignPanel({
  canWrite,
  onError: handleError,
  showBanner,
  candidates: () => (S.diagnostics.state === 'ok' && S.diagnostics.body && Array.isArray(S.diagnostics.body.candidates)
    ? S.diagnostics.body.candidates : []),
  parameters: () => (S.estimate && S.estimate.parameters) || {},
  experiments: () => S.experiments,
  units: () => Object.fromEntries(((S.model && S.model.spec && S.model.spec.parameters) || [])
    .map((p) => [p.name, p.unit || ''])),
});

// ------------------------------------------------------------------------------------------- key
function showKeyPanel(message) {
  $('main').hidden = true;
  $('key-panel').hidden = false;
  $('key-error').textContent = message || '';
  $('key-button').hidden = true;
  setLive('error', 'no key');
  $('study-line').textContent = 'an API key is needed';
  $('key-input').focus();
}

function needKey(message) {
  follower.stop();
  auth.clear();
  showKeyPanel(message);
}

async function onKeySubmit(ev) {
  ev.preventDefault();
  const key = $('key-input').value.trim();
  if (!key) return;
  auth.set(key);
  $('key-input').value = '';
  if (S.opened) { window.location.reload(); return; }
  await openStudy();
}

// ---------------------------------------------------------------------------------------- loading
async function openStudy() {
  $('key-error').textContent = '';
  try {
    S.study = await api('/study');
  } catch (e) {
    if (e instanceof ApiError && e.status === 401) {
      const had = Boolean(auth.key);
      auth.clear();
      showKeyPanel(had ? describe(e) : '');
      return;
    }
    setLive('error', 'error');
    showBanner(`Could not open the study: ${describe(e)}`);
    return;
  }
  S.opened = true;
  S.noAuth = !auth.key;
  $('key-panel').hidden = true;
  $('main').hidden = false;
  $('key-button').hidden = S.noAuth;
  $('mode').hidden = !S.noAuth;
  $('mode').textContent = 'no-auth dev mode';
  renderStudyLine();
  try {
    S.model = await api('/model');
  } catch (e) {
    handleError(e, 'GET /model');
  }
  renderRole();
  follower.start(); // the first state event loads everything
}

async function loadModel() {
  const [study, model] = await Promise.all([api('/study'), api('/model')]);
  S.study = study;
  S.model = model;
  renderStudyLine();
  renderRole();
}

async function loadData() {
  const target = S.lastState ? S.lastState.revision : null;
  const list = await api('/experiments');
  S.experiments = list.data || [];
  await Promise.all(S.experiments.map(async (x) => {
    const m = S.meas.get(x.id) || { rows: [], maxRev: 0 };
    S.meas.set(x.id, m);
    if (x.n_measurements === m.rows.length) return;
    const r = await api(`/experiments/${encodeURIComponent(x.id)}/measurements?since_revision=${m.maxRev}`);
    for (const row of r.data || []) {
      m.rows.push(row);
      m.maxRev = Math.max(m.maxRev, row.revision);
    }
    m.rows.sort((a, b) => a.t - b.t);
  }));
  S.dataRevision = target;
}

async function loadEstimate() {
  const body = S.pushedEstimate || await api('/estimate');
  S.pushedEstimate = null;
  S.latest = body;
  if (body && body.trajectories && Object.keys(body.trajectories).length) S.estimate = body;
}

const loadVersions = single(async () => {
  try {
    const r = await api('/model/versions');
    S.versions = r.data || [];
  } catch (e) { handleError(e, 'GET /model/versions'); return; }
  renderVersions();
});

const loadDiagnostics = single(async () => {
  // GET /diagnostics answers "pending" while a worker ranks the candidates: then long-poll it
  for (let wait = 0; ; wait = 25) {
    try {
      const body = await api(`/diagnostics${wait ? `?wait=${wait}` : ''}`);
      S.diagnostics = { state: body && body.status === 'pending' ? 'pending' : 'ok', body, error: null };
    } catch (e) {
      if (e instanceof ApiError && e.status === 401) { needKey(describe(e)); return; }
      const missing = e instanceof ApiError && (e.status === 404 || e.status === 409);
      S.diagnostics = { state: missing ? 'missing' : 'error', body: null, error: e };
    }
    renderResiduals();
    renderCandidates();
    designs.renderForm(); // the diagnosis's candidates are the rivals a design can tell apart
    if (S.diagnostics.state !== 'pending' || !S.opened) return;
  }
});

const loadLibrary = single(async () => {
  try {
    S.library = await api('/dashboard/effects');
  } catch (e) {
    if (e instanceof ApiError && e.status === 401) { needKey(describe(e)); return; }
    S.library = { error: e };
  }
  renderLibrary();
});

// a coalescing queue: what changed is marked dirty; one runner loads and renders it in order
const dirty = { model: false, data: false, estimate: false };
let running = false;

function schedule(parts) {
  parts.forEach((p) => { dirty[p] = true; });
  if (!running) runQueue();
}

async function runQueue() {
  running = true;
  try {
    while (dirty.model || dirty.data || dirty.estimate) {
      const d = { ...dirty };
      dirty.model = dirty.data = dirty.estimate = false;
      try {
        if (d.model) await loadModel();
        if (d.data) await loadData();
        if (d.estimate) await loadEstimate();
      } catch (e) {
        if (e instanceof ApiError && e.status === 401) { needKey(describe(e)); return; }
        showBanner(`Loading failed: ${describe(e)}`);
        Object.entries(d).forEach(([k, v]) => { if (v) dirty[k] = true; });
        await sleep(3000);
        continue;
      }
      if (d.model || d.estimate) { loadVersions(); diagWanted = true; maybeDiagnose(); }
      if (d.model) loadLibrary();
      renderHeader();
      renderFit();
      renderResiduals();
      if (d.data) designs.renderForm();
      if (d.estimate || d.model) drawEstimate(S.estimate, S.latest, S.model);
    }
  } finally { running = false; }
}

// GET /diagnostics queues a diagnosis (minutes of worker time at most, coalesced): ask for it once the
// estimate has caught up with the data, not for every estimate of a burst of measurements
let diagWanted = false;
function maybeDiagnose() {
  const st = S.lastState;
  const polling = !st || st.model_versions === null || st.model_versions === undefined;
  const idle = st && st.estimate_revision === st.revision && st.job_status !== 'queued' && st.job_status !== 'running';
  if (diagWanted && (polling || idle)) {
    diagWanted = false;
    loadDiagnostics();
  }
}

function onState(st) {
  const prev = S.lastState;
  S.lastState = st;
  const parts = [];
  if (st.revision !== S.dataRevision) parts.push('data');
  const versionsChanged = st.model_versions !== null && prev && st.model_versions !== prev.model_versions;
  if (!prev || st.model_version !== prev.model_version || versionsChanged
      || (S.model && S.model.version !== st.model_version)) parts.push('model');
  const key = [st.model_version, st.estimate_revision, st.estimate_status, st.estimate_created_at].join('|');
  if (key !== S.seenEstimateKey) {
    S.seenEstimateKey = key;
    S.pushedEstimate = st.estimate || null;
    parts.push('estimate');
  }
  renderHeader();
  designs.onState(st, prev);
  if (parts.length) schedule(parts);
  else if (prev && st.diagnose_job !== prev.diagnose_job) loadDiagnostics(); // a diagnosis finished (or started)
  maybeDiagnose();
}

const follower = new Follower({
  onState,
  onStatus: (kind, text) => setLive(kind, text),
  onAuthError: (e) => needKey(describe(e)),
  minRevision: () => (S.latest && typeof S.latest.revision === 'number' ? S.latest.revision + 1 : 0),
});

// ----------------------------------------------------------------------------------------- header
function renderStudyLine() {
  const s = S.study;
  if (!s) return;
  const who = S.noAuth ? 'no key needed (loopback no-auth mode)' : `key role: ${s.role}`;
  $('study-line').textContent = `study ${s.name} (${s.id}) · ${who}`;
}

function renderHeader() {
  const st = S.lastState;
  const node = $('revision');
  if (!st) return;
  const est = S.latest;
  const estRev = est && typeof est.revision === 'number' ? est.revision : null;
  const estText = est ? `estimate ${estRev === null ? '—' : `r${estRev}`} ${est.status}` : 'estimate …';
  node.textContent = `data r${st.revision} · ${estText} · model v${st.model_version}`;
  node.hidden = false;
  node.dataset.dataRevision = String(S.dataRevision ?? st.revision);
  node.dataset.estimateRevision = estRev === null ? '' : String(estRev);
  node.dataset.modelVersion = String(st.model_version);
  const busy = (st.estimate_revision ?? -1) < st.revision || st.job_status === 'queued' || st.job_status === 'running'
    || st.estimate_status === null;
  node.classList.toggle('busy', Boolean(busy));
  node.title = busy ? 'a re-identification is queued or running' : 'the estimate reflects the newest data';
  const note = $('estimate-note');
  const shown = S.estimate;
  let text = '';
  if (est && est.status === 'failed') text = `The latest estimate (r${estRev}) failed: ${est.error || 'unknown error'}.`;
  else if (est && est.status === 'insufficient_data') text = `Not enough data for an estimate yet (r${estRev}).`;
  else if (est && est.status === 'pending' && !shown) text = 'No estimate yet: it appears here when the first re-identification is done.';
  if (shown && est && shown !== est) {
    text += ` Showing estimate r${shown.revision} of model v${shown.model_version}`
      + (est.status === 'pending' ? ` while model v${est.model_version} is being fitted.` : '.');
  }
  note.textContent = text.trim();
  note.hidden = !text;
}

// ---------------------------------------------------------------------------------------- the fit
const expNodes = new Map();

function expNode(x, outputs, inputs) {
  const sig = `${outputs.join(',')}|${inputs.join(',')}`;
  let node = expNodes.get(x.id);
  if (node && node.sig === sig) return node;
  const grid = el('div', { class: 'grid' });
  const plots = {};
  for (const o of outputs) {
    plots[o] = el('div', { class: 'plot', id: `fit-${x.id}-${o}`, role: 'img' });
    grid.append(el('div', { class: 'card' }, plots[o]));
  }
  plots['*inputs'] = el('div', { class: 'plot', id: `input-${x.id}`, role: 'img' });
  grid.append(el('div', { class: 'card' }, plots['*inputs']));
  const title = el('h3', {}, x.id, ' ', el('span', { class: `tag ${x.role}` }, x.role === 'fit' ? 'fit' : 'validation'),
                   el('span', { class: 'meta' }));
  const article = el('article', { class: 'exp', dataset: { exp: x.id }, 'aria-label': `experiment ${x.id}` }, title, grid);
  if (node) node.article.replaceWith(article);
  else $('fit').append(article);
  node = { article, plots, meta: title.querySelector('.meta'), sig };
  expNodes.set(x.id, node);
  return node;
}

function pointsOf(expId, output) {
  const m = S.meas.get(expId);
  return (m ? m.rows : []).filter((r) => r.output === output).map((r) => {
    const s = sigmaOf(r, noise());
    return { t: r.t, value: r.value, sigma: s.sigma, source: s.source };
  });
}

function renderFit() {
  const outputs = outputsOf();
  if (!S.experiments.length) {
    $('fit').replaceChildren(el('p', { class: 'muted' }, 'No experiments yet: POST /experiments, then measurements.'));
    expNodes.clear();
    return;
  }
  if (!expNodes.size) $('fit').replaceChildren();
  const nrmse = S.estimate && S.estimate.nrmse ? S.estimate.nrmse : {};
  for (const x of S.experiments) {
    const inputs = inputsOf(x);
    const node = expNode(x, outputs, inputs);
    const traj = S.estimate && S.estimate.trajectories ? S.estimate.trajectories[x.id] : null;
    const rows = (S.meas.get(x.id) || { rows: [] }).rows;
    const n = rows.length;
    const nt = new Set(rows.map((r) => r.t)).size;
    const errs = nrmse[x.id] ? Object.entries(nrmse[x.id]).map(([o, v]) => `${o} ${fmt(v)}`).join(', ') : '';
    node.meta.textContent = [
      n ? `${n} measured values at ${nt} time${nt === 1 ? '' : 's'}` : 'no measurements',
      x.t_latest === null ? 'none yet' : `latest t = ${fmt(x.t_latest)} h`,
      `t_end = ${fmt(x.t_end)} h`,
      x.role === 'validate' ? 'predicted, not fitted' : null,
      errs ? `NRMSE ${errs}` : null,
    ].filter(Boolean).join(' · ');
    const common = { exp: x.id, tLatest: x.t_latest, t0: x.t0, tEnd: x.t_end };
    for (const o of outputs) {
      const points = pointsOf(x.id, o);
      const div = node.plots[o];
      draw(div, fitFigure({ ...common, output: o, traj, points, color: colorOf(outputs, o), title: `${x.id} · ${o}` }));
      const tp = traj && traj.t ? traj.t.length : 0;
      div.setAttribute('aria-label', `${x.id} ${o}: ${points.length} measurements; prediction ${tp ? `on ${tp} times` : 'not yet'}`);
    }
    const series = inputs.map((u) => ({ name: u, ...steps((x.inputs || {})[u] || [], x.t0, x.t_end) }));
    const div = node.plots['*inputs'];
    draw(div, inputFigure({ ...common, series, title: `${x.id} · inputs${inputs.length ? '' : ' (none)'}` }));
    div.setAttribute('aria-label', `${x.id} inputs: ${inputs.join(', ') || 'none'}`);
  }
}

// ------------------------------------------------------------------------------------- residuals
function residualSeries(x, outputs) {
  const diag = S.diagnostics.body && S.diagnostics.body.residuals ? S.diagnostics.body.residuals[x.id] : null;
  const traj = S.estimate && S.estimate.trajectories ? S.estimate.trajectories[x.id] : null;
  return outputs.map((o) => {
    const points = pointsOf(x.id, o);
    const color = colorOf(outputs, o);
    if (diag && Array.isArray(diag[o]) && Array.isArray(diag[`t_${o}`]) && diag[o].length === points.length) {
      return { output: o, t: diag[`t_${o}`], r: diag[o], color, source: 'diagnostics' };
    }
    const t = [];
    const r = [];
    if (traj && Array.isArray(traj.t) && Array.isArray(traj[o])) {
      for (const p of points) {
        const yhat = interp(traj.t, traj[o], p.t);
        if (yhat === null || !p.sigma) continue;
        t.push(p.t);
        r.push((p.value - yhat) / p.sigma);
      }
    }
    return { output: o, t, r, color, source: 'browser' };
  });
}

const residNodes = new Map();

function renderResiduals() {
  renderDiagSummary();
  const outputs = outputsOf();
  const box = $('resid');
  if (!S.experiments.length) { box.replaceChildren(); residNodes.clear(); return; }
  for (const x of S.experiments) {
    let div = residNodes.get(x.id);
    if (!div) {
      div = el('div', { class: 'plot', id: `resid-${x.id}`, role: 'img' });
      box.append(el('div', { class: 'card' }, div));
      residNodes.set(x.id, div);
    }
    const series = residualSeries(x, outputs);
    const failures = failuresOf(S.diagnostics.body, x.id);
    const traj = S.estimate && S.estimate.trajectories ? S.estimate.trajectories[x.id] : null;
    const tEnd = traj && traj.t && traj.t.length ? Math.max(x.t_end, traj.t[traj.t.length - 1]) : x.t_end;
    draw(div, residFigure({ exp: x.id, series, failures, tLatest: x.t_latest, t0: x.t0, tEnd,
                            title: `${x.id} · standardized residuals` }));
    const n = series.reduce((s, v) => s + v.t.length, 0);
    div.setAttribute('aria-label', `${x.id}: ${n} standardized residuals; ${failures.length} failure window(s)`);
  }
}

function renderDiagSummary() {
  drawDiagSummary($('diag-summary'), S.diagnostics, diagWanted);
  renderVerdict($('verdict-card'), S.diagnostics, (id) => designs.select(id));
}

// ---------------------------------------------------------------------------------- improvement
function renderRole() {
  const note = $('role-note');
  if (canWrite()) { note.hidden = true; } else {
    note.hidden = false;
    note.textContent = `This key has the ${S.study ? S.study.role : 'read'} role: it can look but not change the model. `
      + 'Adding an effect needs a key with the write role.';
  }
  document.querySelectorAll('button[data-action="add-effect"], button[data-action="activate-version"]')
    .forEach((b) => { b.disabled = !canWrite() || S.busyEffect; });
  $('effect-add').disabled = !canWrite() || S.busyEffect || !$('target-select').value;
  $('effect-add').title = canWrite() ? '' : 'needs a key with the write role';
  designs.render();
}

function renderCandidates() {
  drawCandidates($('candidates'), S.diagnostics, {
    canWrite: canWrite(), busy: S.busyEffect, all: S.allCandidates, onAdd: addEffect,
    onToggle: () => { S.allCandidates = !S.allCandidates; renderCandidates(); },
  });
}

function renderLibrary() {
  const sel = $('effect-select');
  const help = $('effect-help');
  const lib = S.library;
  if (!lib || lib.error) {
    sel.replaceChildren();
    $('target-select').replaceChildren();
    help.textContent = lib && lib.error ? `The effect library is not available (${describe(lib.error)}).` : '';
    renderRole();
    return;
  }
  const current = sel.value;
  const usable = (lib.data || []).filter((e) => e.targets && e.targets.length);
  sel.replaceChildren(...usable.map((e) => el('option', { value: e.name }, `${e.name} — ${e.title}`)));
  if (usable.some((e) => e.name === current)) sel.value = current;
  fillTargets();
}

function fillTargets() {
  const lib = S.library;
  const e = lib && lib.data ? lib.data.find((x) => x.name === $('effect-select').value) : null;
  const tsel = $('target-select');
  const current = tsel.value;
  tsel.replaceChildren(...(e ? e.targets : []).map((t) => el('option', { value: t }, t)));
  if (e && e.targets.includes(current)) tsel.value = current;
  $('effect-help').textContent = e ? `${e.description} (${e.equation})` : '';
  renderRole();
}

async function onEffectSubmit(ev) {
  ev.preventDefault();
  const effect = $('effect-select').value;
  const target = $('target-select').value;
  if (effect && target) await addEffect(effect, target);
}

function effectStatus(text, bad = false) {
  const node = $('effect-status');
  node.textContent = text;
  node.hidden = !text;
  node.classList.toggle('bad', bad);
}

async function addEffect(effect, target) {
  if (!canWrite() || S.busyEffect) return;
  S.busyEffect = true;
  renderRole();
  effectStatus(`Adding ${effect} on ${target}…`);
  const from = S.study ? S.study.model_version : null;
  try {
    const res = await api('/model/effects', { method: 'POST', body: { effect, target } });
    const v = res && (res.version ?? res.model_version ?? (res.model ? res.model.version : undefined));
    S.followed = { version: typeof v === 'number' ? v : null, from, effect, target };
    effectStatus(`Model v${v ?? '?'} created: ${effect} on ${target}. It is re-screened and refitted; its error `
      + 'appears in the chart below when the estimate is ready.');
    schedule(['model', 'estimate']);
  } catch (e) {
    if (e instanceof ApiError && e.status === 401) { needKey(describe(e)); return; }
    const what = e instanceof ApiError && e.status === 404 && e.path === '/model/effects'
      ? 'Adding effects is not available on this server yet' : `Could not add ${effect} on ${target}`;
    effectStatus(`${what}: ${describe(e)}`, true);
  } finally {
    S.busyEffect = false;
    renderRole();
  }
}

function renderVersions() {
  draw($('errors-chart'), errorsFigure(S.versions));
  drawVersions(S.versions, { canWrite: canWrite(), busy: S.busyEffect, onActivate: activateVersion });
  const f = S.followed;
  if (f) {
    const mine = S.versions.find((v) => (f.version !== null ? v.version === f.version : v.current));
    const old = S.versions.find((v) => v.version === f.from);
    const a = old ? latestOk(old) : null;
    const b = mine ? latestOk(mine) : null;
    if (mine && b) {
      effectStatus(`Model v${mine.version} (${f.effect} on ${f.target}) is fitted: mean NRMSE ${fmt(a ? a.nrmse_mean : null)} → `
        + `${fmt(b.nrmse_mean)} (Σ ${fmt(a ? a.nrmse_total : null)} → ${fmt(b.nrmse_total)}), `
        + `Φ ${fmt(a ? a.objective : null, 4)} → ${fmt(b.objective, 4)}.`);
      S.followed = null;
    }
  }
}

async function activateVersion(version) {
  if (!canWrite() || S.busyEffect) return;
  S.busyEffect = true;
  renderRole();
  effectStatus(`Making model v${version} current…`);
  try {
    const res = await api(`/model/versions/${version}/activate`, { method: 'POST' });
    effectStatus(`Model v${version} is current again (data revision ${res ? res.data_revision : '?'}); `
      + 'it is refitted on all data.');
    schedule(['model', 'estimate']);
  } catch (e) {
    if (e instanceof ApiError && e.status === 401) { needKey(describe(e)); return; }
    effectStatus(`Could not make v${version} current: ${describe(e)}`, true);
  } finally {
    S.busyEffect = false;
    renderRole();
  }
}

// ------------------------------------------------------------------------------------------- boot
function boot() {
  $('banner-close').addEventListener('click', hideBanner);
  $('key-form').addEventListener('submit', onKeySubmit);
  $('key-button').addEventListener('click', () => needKey(''));
  $('effect-form').addEventListener('submit', onEffectSubmit);
  $('effect-select').addEventListener('change', fillTargets);
  $('target-select').addEventListener('change', renderRole);
  designs.bind();
  if (!window.Plotly) showBanner('The plotting library did not load (GET /dashboard/vendor/plotly.min.js): tables only.');
  openStudy();
}

boot();

"""Online re-identification: re-rank cached screening samples, re-tighten, warm-started refit.

One call of :func:`reidentify` turns the current experiments and measurements (plus the
:class:`OnlineState` kept from the previous call) into an estimate: parameters with 95 %
confidence intervals from the Fisher information, prior and tightened bounds, the outputs that
identify each parameter, Φ, NRMSE per experiment and output, evaluation counts, timings and
predicted trajectories with bands on a dense grid.

What is reused between calls: the screening samples and their trajectories on each experiment's
dense grid (new measurements are ranked by reading them off — no new simulation; only an
experiment whose inputs, initial state or horizon changed is re-simulated), the identifiability
matrix and the previous estimate (the first start of the warm multi-start).
"""

from __future__ import annotations

import math
import pickle
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from igbt_core.estimation.config import StudyConfig
from igbt_core.estimation.metrics import nrmse
from igbt_core.estimation.problem import Measurement, Problem
from igbt_core.estimation.refinement import Tracker, lhs_starts, local_refine
from igbt_core.estimation.screening import ScreeningCache, tighten
from igbt_core.estimation.tightening import TightenedBox
from igbt_core.identifiability import structural_identifiability
from igbt_core.models.builtin import TABLE3_M_ID
from igbt_core.simulate.batch import compile_model, prepare, simulate
from igbt_core.simulate.experiment import Experiment
from igbt_core.simulate.initial_states import extend_experiments

__all__ = [
    "StudyConfig",
    "Measurement",
    "OnlineState",
    "reidentify",
    "predict",
    "uncertainty",
    "dense_grid",
]

GRID_POINTS = 121  # dense grid per experiment (screening cache and predicted trajectories)
_Z95 = 1.959963984540054


@dataclass
class OnlineState:
    """What is kept between re-identifications (persisted by the service)."""

    model_key: str
    cache: ScreeningCache | None = None
    m_id: np.ndarray | None = None
    m_id_assumption: str = ""
    previous_x: np.ndarray | None = None  # log10 θ̂ of the last estimate
    updates: int = 0
    meta: dict[str, Any] = field(default_factory=dict)

    def to_bytes(self) -> bytes:
        payload = {
            "version": 1,
            "model_key": self.model_key,
            "cache": self.cache.to_bytes() if self.cache is not None else None,
            "m_id": self.m_id,
            "m_id_assumption": self.m_id_assumption,
            "previous_x": self.previous_x,
            "updates": self.updates,
            "meta": self.meta,
        }
        return pickle.dumps(payload, protocol=pickle.HIGHEST_PROTOCOL)

    @classmethod
    def from_bytes(cls, data: bytes) -> OnlineState:
        # written only by our own store (never client input)
        payload = pickle.loads(data)  # noqa: S301
        if payload.get("version") != 1:
            raise ValueError("unsupported online state version")
        return cls(
            model_key=payload["model_key"],
            cache=ScreeningCache.from_bytes(payload["cache"]) if payload["cache"] is not None else None,
            m_id=payload["m_id"],
            m_id_assumption=payload["m_id_assumption"],
            previous_x=payload["previous_x"],
            updates=payload["updates"],
            meta=payload["meta"],
        )


WARMUP_UPDATES = 5  # the first updates always explore: few data, the basin may still change


def _explore(
    config: StudyConfig, state: OnlineState, warm_run: Any, n_measurements: int, new_sims: int
) -> tuple[bool, str]:
    """Should a warm update also run the exploration starts? Yes for the first updates, after new
    simulations (inputs or model changed), when the warm start did not converge, every
    ``explore_every``-th update, and when Φ rose more than the new residuals explain: under the
    noise model each of the m new standardised residuals adds ≈ 1 to Φ (χ²_m: mean m, sd √(2m)),
    so a rise above m + 3√(2m) says the new data disagree with the current basin."""
    last = state.meta.get("last_fit")
    if config.explore_every <= 1:
        return True, "explore_every = 1: every update"
    if state.updates < WARMUP_UPDATES:
        return True, f"one of the first {WARMUP_UPDATES} updates"
    if new_sims:
        return True, "new simulations (an experiment's inputs or the model changed)"
    if not isinstance(last, dict) or not math.isfinite(float(last.get("objective", math.inf))):
        return True, "no previous fit to compare with"
    if not math.isfinite(warm_run.phi) or "budget" in warm_run.status or "maximum" in warm_run.status:
        return True, "the warm start did not converge"
    m = max(n_measurements - int(last["n_measurements"]), 0)
    rise = warm_run.phi - float(last["objective"])
    limit = m + 3.0 * math.sqrt(2.0 * max(m, 1))
    if rise > limit:
        return True, f"Φ rose by {rise:.3g} for {m} new residuals (> {limit:.3g}): the new data disagree"
    if state.updates % config.explore_every == 0:
        return True, f"every {config.explore_every}th update"
    return False, f"Φ rose by {rise:.3g} for {m} new residuals (≤ {limit:.3g}): consistent with the estimate"


def dense_grid(experiment: Experiment, points: int = GRID_POINTS) -> np.ndarray:
    """Prediction/screening grid on [t0, t_end] (plus planned output times)."""
    grid = np.linspace(experiment.t0, experiment.t_end, points)
    return np.union1d(grid, np.asarray(experiment.t_out, dtype=float))


def _m_id(config: StudyConfig) -> tuple[np.ndarray, str]:
    if isinstance(config.m_id, str):
        if config.m_id == "table3":
            return np.array(TABLE3_M_ID, dtype=np.int8), "paper's Table III (supplied)"
        result = structural_identifiability(config.model.to_symbolic(), rng=np.random.default_rng(0))
        return result.m_id.astype(np.int8), result.assumption
    return np.asarray(config.m_id, dtype=np.int8), "supplied by the user"


def uncertainty(problem: Problem, x: np.ndarray) -> tuple[np.ndarray | None, np.ndarray | None]:
    """Covariance of log10 θ̂ from the Fisher information JᵀJ (σ known) and the Jacobian."""
    out = problem.residuals_and_jacobian(x)
    if out is None:
        return None, None
    _, J = out
    fim = J.T @ J
    cov = np.linalg.pinv(fim, rcond=1e-12, hermitian=True)
    return cov, J


def _bands(
    compiled: Any,
    x: np.ndarray,
    cov: np.ndarray | None,
    experiments: Sequence[Experiment],
    constants: Mapping[str, float],
) -> dict[str, dict[str, list[float | None]]]:
    """Predicted outputs on dense grids with 95 % confidence bands (delta method in log10 θ)."""
    grids = [dense_grid(e) for e in experiments]
    exps = [e.with_t_out(g.tolist()) for e, g in zip(experiments, grids, strict=True)]
    res = simulate(compiled, 10.0**x, prepare(compiled, exps, constants), sensitivities=cov is not None)
    out: dict[str, dict[str, list[float | None]]] = {}
    G = res.dy_log10()[0] if cov is not None else None
    for e, exp in enumerate(exps):
        n = int(res.nout[e])
        traj: dict[str, list[float | None]] = {"t": [float(t) for t in grids[e]]}
        for j, name in enumerate(res.output_names):
            y = res.y[0, e, :n, j]
            if G is not None and cov is not None:
                g = G[e, :n, j, :]
                sd = np.sqrt(np.maximum(np.einsum("ti,ij,tj->t", g, cov, g), 0.0))
            else:
                sd = np.full(n, np.nan)
            traj[name] = _finite_list(y)
            traj[name + "_lo"] = _finite_list(y - _Z95 * sd)
            traj[name + "_hi"] = _finite_list(y + _Z95 * sd)
        out[exp.id] = traj
    return out


def _finite_list(a: np.ndarray) -> list[float | None]:
    return [float(v) if math.isfinite(v) else None for v in np.asarray(a, dtype=float)]


def _nrmse(
    compiled: Any,
    x: np.ndarray,
    experiments: Sequence[Experiment],
    measurements: Sequence[Measurement],
    constants: Mapping[str, float],
) -> dict[str, dict[str, float | None]]:
    """NRMSE (eq 23) per experiment and output on the measured points."""
    by: dict[str, list[Measurement]] = {}
    for m in measurements:
        by.setdefault(m.experiment_id, []).append(m)
    exps = [e.with_t_out(sorted({m.t for m in by[e.id]})) for e in experiments if e.id in by]
    if not exps:
        return {}
    res = simulate(compiled, 10.0**x, prepare(compiled, exps, constants))
    table: dict[str, dict[str, float | None]] = {}
    for e, exp in enumerate(exps):
        times = list(exp.t_out)
        table[exp.id] = {}
        for j, name in enumerate(res.output_names):
            ms = [m for m in by[exp.id] if m.output == name]
            if not ms:
                continue
            idx = [times.index(m.t) for m in ms]
            v = nrmse(res.y[0, e, idx, j], np.array([m.value for m in ms]))
            table[exp.id][name] = float(v) if math.isfinite(v) else None
    return table


def reidentify(
    config: StudyConfig,
    experiments: Sequence[Experiment],
    measurements: Sequence[Measurement],
    state: OnlineState | None,
) -> tuple[dict[str, Any], OnlineState]:
    """One online update: returns the estimate body (JSON-able) and the new state."""
    t_start = time.perf_counter()
    timings: dict[str, float] = {}
    spec = config.model
    experiments = extend_experiments(spec, experiments)  # initial values of states added by effects
    compiled = compile_model(spec)
    compiled.prefetch_sensitivities()
    if state is None or state.model_key != compiled.key:
        state = OnlineState(model_key=compiled.key)
    if state.m_id is None:
        t0 = time.perf_counter()
        state.m_id, state.m_id_assumption = _m_id(config)
        timings["identifiability_s"] = time.perf_counter() - t0
    fit_ids = {e.id for e in experiments if e.role == "fit"}
    fit_meas = [m for m in measurements if m.experiment_id in fit_ids]
    rng = np.random.default_rng([config.seed, state.updates])
    prior_lo, prior_hi = np.array(spec.lower_bounds), np.array(spec.upper_bounds)
    if not fit_meas:
        body: dict[str, Any] = {
            "status": "insufficient_data",
            "message": "no measurements on any fit experiment yet",
            "parameters": {
                n: {
                    "value": None,
                    "ci95": None,
                    "prior_bounds": [float(lo), float(hi)],
                    "tightened_bounds": None,
                    "identifiable_from": [],
                }
                for n, lo, hi in zip(spec.parameter_names, prior_lo, prior_hi, strict=True)
            },
            "objective": None,
            "nrmse_total": None,
            "nrmse": {},
            "trajectories": {},
            "n_eval": {"screening": 0, "refinement": 0},
            "timings": timings,
            "seed": config.seed,
        }
        return body, state

    problem = Problem(spec, [e for e in experiments if e.id in fit_ids], fit_meas, config.noise)

    # ---- Stage 1: screening cache (simulate only what is new or changed), re-rank, IG tightening
    t0 = time.perf_counter()
    new_sims = 0
    if state.cache is None:
        from igbt_core.estimation.sampling import latin_hypercube_log10

        samples = latin_hypercube_log10(config.n_sim, prior_lo, prior_hi, np.random.default_rng(config.seed))
        state.cache = ScreeningCache(model_key=compiled.key, samples=samples, seed=config.seed)
    before = state.cache.simulations
    for exp in problem.fit_experiments:
        original = next(e for e in experiments if e.id == exp.id)
        state.cache.update_experiment(
            compiled, original.with_t_out(dense_grid(original).tolist()), constants=dict(spec.constants), spec=spec
        )
    new_sims = (state.cache.simulations - before) // max(state.cache.n, 1)
    ranking = state.cache.rank(problem)
    timings["screening_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    n_best = min(config.n_best, max(int(ranking.feasible.sum()), 1))
    box: TightenedBox = tighten(
        state.cache.samples,
        ranking,
        mode="ig",
        n_best=n_best,
        m_id=state.m_id,
        prior_lower=prior_lo,
        prior_upper=prior_hi,
        output_names=spec.output_names,
        min_log10_width=0.05,
    )
    timings["tightening_s"] = time.perf_counter() - t0

    # ---- Stage 2: warm-started multi-start in the tightened box (widened to hold the last estimate)
    t0 = time.perf_counter()
    lo, hi = np.log10(box.lower), np.log10(box.upper)
    starts = []
    if state.previous_x is not None and state.previous_x.shape == lo.shape:
        prev = np.clip(state.previous_x, np.log10(prior_lo), np.log10(prior_hi))
        lo, hi = np.minimum(lo, prev), np.maximum(hi, prev)
        starts.append(prev)
    if ranking.feasible.any():
        starts.append(np.log10(state.cache.samples[int(np.argmin(ranking.phi))]))
    if state.previous_x is None:
        n_lhs = max(config.n_ref - len(starts), 1 if not starts else 0)  # cold: the full multi-start
    else:
        n_lhs = 1 if config.n_ref > len(starts) else 0  # warm: one fresh exploration start per update
    if n_lhs:
        starts.extend(lhs_starts(n_lhs, lo, hi, rng))
    tracker = Tracker()
    warm = state.previous_x is not None
    starts = starts[: max(config.n_ref, 1)]
    if warm:
        # the warm start converges in a few iterations; the exploration starts (best cached sample,
        # LHS in the new box) get a fifth of the budget each — one that finds a lower Φ becomes the
        # next warm start — and run only when they are likely to matter (see _explore)
        runs = [local_refine(problem, starts[0], lo, hi, tracker, max_nfev=config.max_nfev)]
        explored, reason = _explore(config, state, runs[0], problem.n_measurements, new_sims)
        if explored:
            explore_nfev = max(10, config.max_nfev // 5)
            runs += [local_refine(problem, s, lo, hi, tracker, max_nfev=explore_nfev) for s in starts[1:]]
    else:
        runs = [local_refine(problem, s, lo, hi, tracker, max_nfev=config.max_nfev) for s in starts]
        explored, reason = True, "cold start: the full multi-start"
    best = min(runs, key=lambda r: r.phi)
    state.meta["last_fit"] = {"objective": float(best.phi), "n_measurements": int(problem.n_measurements)}
    x = best.x
    timings["refinement_s"] = time.perf_counter() - t0

    # ---- uncertainty, trajectories, metrics
    t0 = time.perf_counter()
    cov, _ = uncertainty(problem, x) if math.isfinite(best.phi) else (None, None)
    trajectories = _bands(compiled, x, cov, experiments, spec.constants)
    table = _nrmse(compiled, x, experiments, measurements, spec.constants)
    timings["uncertainty_s"] = time.perf_counter() - t0
    total = sum(v for row in table.values() for v in row.values() if v is not None)

    params: dict[str, Any] = {}
    for j, name in enumerate(spec.parameter_names):
        ci, clipped, sd = None, False, None
        if cov is not None and cov[j, j] >= 0:
            sd = math.sqrt(cov[j, j])
            lo_ci, hi_ci = x[j] - _Z95 * sd, x[j] + _Z95 * sd
            # beyond the prior box the linearisation says nothing useful: report the prior edge
            clipped = bool(lo_ci < math.log10(prior_lo[j]) or hi_ci > math.log10(prior_hi[j]))
            lo_ci = max(lo_ci, math.log10(prior_lo[j]))
            hi_ci = min(hi_ci, math.log10(prior_hi[j]))
            ci = [float(10**lo_ci), float(10**hi_ci)]
        params[name] = {
            "value": float(10 ** x[j]),
            "ci95": ci,
            "ci95_clipped_to_prior": clipped,
            "practically_identifiable": bool(sd is not None and sd < 0.2),  # 95 % CI within a factor ≈ 2.5
            "log10_sd": sd,
            "prior_bounds": [float(prior_lo[j]), float(prior_hi[j])],
            "tightened_bounds": [float(box.lower[j]), float(box.upper[j])],
            "identifiable_from": [str(c) for c in box.contributors[j]],
        }
    state.previous_x = np.asarray(x)
    state.updates += 1
    timings["total_s"] = time.perf_counter() - t_start
    n_data = len(fit_meas)
    body = {
        "status": "ok" if n_data >= len(spec.parameter_names) else "insufficient_data",
        "parameters": params,
        "objective": float(best.phi),
        "n_measurements": n_data,
        "degrees_of_freedom": n_data - len(spec.parameter_names),
        "nrmse_total": float(total),
        "nrmse": table,
        "trajectories": trajectories,
        "covariance_log10": cov.tolist() if cov is not None else None,
        "m_id": {
            "matrix": state.m_id.tolist(),
            "outputs": list(spec.output_names),
            "parameters": list(spec.parameter_names),
            "assumption": state.m_id_assumption,
        },
        "n_eval": {
            "screening_new_simulations": int(new_sims),
            "screening_cached_samples": int(state.cache.n),
            "refinement": int(tracker.n_eval),
            "state_simulations": int(problem.counter.state_sims),
            "sensitivity_simulations": int(problem.counter.sensitivity_sims),
        },
        "starts": len(runs),
        "exploration": {"ran": bool(explored), "reason": reason},
        "timings": timings,
        "seed": config.seed,
        "screening_interpolated": bool(ranking.interpolated),
    }
    return body, state


def predict(
    config: StudyConfig, estimate: Mapping[str, Any], experiment: Experiment, t_grid: Sequence[float] | None = None
) -> dict[str, list[float | None]]:
    """Predicted trajectories with 95 % bands for one (hypothetical) experiment at the estimate."""
    spec = config.model
    compiled = compile_model(spec)
    params = estimate.get("parameters") or {}
    values = [params.get(n, {}).get("value") for n in spec.parameter_names]
    if any(v is None for v in values):
        raise ValueError("estimate: no parameter values yet")
    x = np.log10(np.array(values, dtype=float))
    cov_raw = estimate.get("covariance_log10")
    cov = np.asarray(cov_raw, dtype=float) if cov_raw is not None else None
    experiment = extend_experiments(spec, [experiment])[0]
    exp = experiment.with_t_out(list(t_grid)) if t_grid is not None else experiment
    if t_grid is not None:
        res = simulate(compiled, 10.0**x, prepare(compiled, [exp], spec.constants), sensitivities=cov is not None)
        n = int(res.nout[0])
        out: dict[str, list[float | None]] = {"t": [float(t) for t in exp.t_out]}
        G = res.dy_log10()[0] if cov is not None else None
        for j, name in enumerate(res.output_names):
            y = res.y[0, 0, :n, j]
            sd = (
                np.sqrt(np.maximum(np.einsum("ti,ij,tj->t", G[0, :n, j, :], cov, G[0, :n, j, :]), 0.0))
                if G is not None and cov is not None
                else np.full(n, np.nan)
            )
            out[name] = _finite_list(y)
            out[name + "_lo"] = _finite_list(y - _Z95 * sd)
            out[name + "_hi"] = _finite_list(y + _Z95 * sd)
        return out
    return _bands(compiled, x, cov, [exp], spec.constants)[exp.id]

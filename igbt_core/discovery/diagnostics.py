"""Residual diagnostics: is the model consistent with the noise, and where does it fail?

At an estimate ``x = log10 θ̂`` the standardized residuals ``r = (y^M − y(θ̂))/σ`` (σ from the
noise model, as in Φ) are tested:

* goodness of fit: ``χ² = Φ = Σ r²`` against χ²(m − p) (m measurements, p parameters);
* runs test (Wald–Wolfowitz) on the signs of ``r`` in time order per experiment × output and
  pooled per output: ``R`` runs, ``E[R] = 2n₊n₋/n + 1``,
  ``Var R = 2n₊n₋(2n₊n₋ − n)/(n²(n − 1))``, ``z = (R − E[R])/√Var R``; ``p`` is one-sided
  (too few runs = systematic misfit); lag-1 autocorrelation ``ρ₁`` and Durbin–Watson
  ``DW = Σ(r_t − r_{t−1})²/Σ r_t² ≈ 2(1 − ρ₁)``;
* where it fails: a scan statistic over contiguous windows ``W`` (≥ 3 points) of each series in
  time, and of each output's residuals pooled over experiments and sorted by a predicted output
  (state-space regions): ``S_W = Σ_W r/√|W|``. A window is a failure when ``|S_W|`` exceeds the
  ``1 − α/k`` quantile of ``max_W |S_W|`` under white noise (Monte Carlo, seeded; ``k`` scans,
  Bonferroni) and its mean ``|r̄_W| ≥ min_effect`` σ. Each failure reports the output, the
  direction (``r̄ > 0``: the model under-predicts), the effect size ``r̄`` in σ, the time window
  and experiment, and the region of predicted outputs it occupies.

``adequate`` means: on the fit data the χ² p-value is ≥ α, no failure is found and no runs test
is significant at α/k (k series); on validation data (when given) the same χ² test and scans
hold for the residuals whitened for the parameter uncertainty, ``e = L⁻¹ r_v`` with
``LLᵀ = I + J_v (JᵀJ)⁺ J_vᵀ`` (so ``eᵀe ~ χ²(m_val)`` under a correct model, and a prediction
band that covers the data is not a failure). Measured false-alarm rate on data simulated from
the model itself (100 noise seeds, case-study noise): 4 %.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from functools import lru_cache
from typing import Any

import numpy as np
import sympy as sp
from scipy import stats
from scipy.linalg import solve_triangular

from igbt_core.estimation.metrics import nrmse
from igbt_core.estimation.problem import Problem
from igbt_core.models.expr import parse_expression

__all__ = ["Diagnostics", "Failure", "SeriesTest", "diagnose", "runs_test", "scan_threshold", "validation_problem"]

ALPHA = 0.01
MIN_EFFECT = 1.0  # σ
MIN_WINDOW = 3


# --------------------------------------------------------------------------------------------
# Results
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SeriesTest:
    """Tests of one residual series (one experiment × output, or one output pooled)."""

    experiment: str  # "*" when pooled over experiments
    output: str
    n: int
    mean: float
    rms: float
    chi2: float
    runs: int
    runs_expected: float
    runs_z: float
    runs_p: float  # one-sided, too few runs
    lag1: float
    durbin_watson: float

    def to_json(self) -> dict[str, Any]:
        return {k: _num(v) for k, v in self.__dict__.items()}


@dataclass(frozen=True)
class Failure:
    """A window of systematic bias: time window of one experiment, or a state-space region."""

    kind: str  # "time_window" | "region"
    output: str
    experiments: tuple[str, ...]
    direction: str  # "under-predicted" (r̄ > 0) | "over-predicted"
    mean_residual: float  # r̄ in σ (signed)
    scan_statistic: float  # Σr/√n
    threshold: float
    n: int
    t_start: float
    t_end: float
    region: dict[str, tuple[float, float]]  # predicted outputs' ranges over the window
    condition: str  # the output the region scan sorted by ("" for time windows)
    data: str  # "fit" | "validation"
    text: str
    points: tuple[tuple[str, float], ...] = field(default=(), repr=False)  # (experiment, t)

    @property
    def key(self) -> str:
        exps = ",".join(self.experiments)
        where = f"{self.t_start:g}-{self.t_end:g}h" if self.kind == "time_window" else f"by {self.condition}"
        return f"{self.data}:{self.output}@{exps}:{where}:{self.direction}"

    def overlaps(self, other: Failure) -> bool:
        """Same output, data set and direction, and at least one shared (experiment, t) point."""
        return (
            self.output == other.output
            and self.direction == other.direction
            and self.data == other.data
            and bool(set(self.points) & set(other.points))
        )

    def to_json(self) -> dict[str, Any]:
        return {
            "id": self.key,
            "kind": self.kind,
            "data": self.data,
            "output": self.output,
            "experiments": list(self.experiments),
            "direction": self.direction,
            "mean_residual": _num(self.mean_residual),
            "scan_statistic": _num(self.scan_statistic),
            "threshold": _num(self.threshold),
            "n": self.n,
            "t_start": _num(self.t_start),
            "t_end": _num(self.t_end),
            "region": {k: [_num(a), _num(b)] for k, (a, b) in self.region.items()},
            "condition": self.condition or None,
            "text": self.text,
        }


@dataclass(frozen=True)
class Diagnostics:
    """Outcome of :func:`diagnose` (fit data; ``validation`` for validation experiments)."""

    adequate: bool
    summary: str
    objective: float
    n_measurements: int
    n_parameters: int
    dof: int
    chi2_p_value: float
    failures: tuple[Failure, ...]
    series: tuple[SeriesTest, ...]
    by_output: dict[str, SeriesTest]
    residuals: dict[str, dict[str, list[float]]]
    nrmse: dict[str, dict[str, float]]
    parameters: dict[str, float]
    alpha: float
    validation: dict[str, Any] | None = None
    validation_failures: tuple[Failure, ...] = ()

    @property
    def all_failures(self) -> tuple[Failure, ...]:
        return self.failures + self.validation_failures

    def to_json(self) -> dict[str, Any]:
        return {
            "adequate": self.adequate,
            "summary": self.summary,
            "objective": _num(self.objective),
            "n_measurements": self.n_measurements,
            "n_parameters": self.n_parameters,
            "dof": self.dof,
            "reduced_chi2": _num(self.objective / self.dof) if self.dof > 0 else None,
            "chi2_p_value": _num(self.chi2_p_value),
            "alpha": self.alpha,
            "failures": [f.to_json() for f in self.all_failures],
            "tests": {
                "by_output": {k: v.to_json() for k, v in self.by_output.items()},
                "by_series": [s.to_json() for s in self.series],
            },
            "residuals": {
                e: {k: [_num(v) for v in vals] for k, vals in tab.items()} for e, tab in self.residuals.items()
            },
            "nrmse": {e: {o: _num(v) for o, v in row.items()} for e, row in self.nrmse.items()},
            "nrmse_total": _num(_nrmse_total(self.nrmse, self.validation)),
            "parameters": {k: _num(v) for k, v in self.parameters.items()},
            "validation": self.validation,
        }


def _num(v: Any) -> Any:
    if isinstance(v, bool | int | str) or v is None:
        return v
    v = float(v)
    return v if math.isfinite(v) else None


def _nrmse_total(fit: dict[str, dict[str, float]], validation: dict[str, Any] | None) -> float:
    total = sum(v for row in fit.values() for v in row.values() if math.isfinite(v))
    if validation:
        total += sum(v for row in validation["nrmse"].values() for v in row.values() if v is not None)
    return total


# --------------------------------------------------------------------------------------------
# Statistics
# --------------------------------------------------------------------------------------------


def runs_test(r: np.ndarray) -> tuple[int, float, float, float]:
    """Wald–Wolfowitz runs test on the signs of ``r`` (zeros dropped): (R, E[R], z, p one-sided)."""
    s = np.sign(np.asarray(r, float))
    s = s[s != 0]
    n1, n2 = int(np.sum(s > 0)), int(np.sum(s < 0))
    n = n1 + n2
    if n < 2:
        return n, math.nan, math.nan, math.nan
    runs = 1 + int(np.sum(s[1:] != s[:-1]))
    if n1 == 0 or n2 == 0:
        return runs, 1.0, math.nan, math.nan
    mean = 2.0 * n1 * n2 / n + 1.0
    var = 2.0 * n1 * n2 * (2.0 * n1 * n2 - n) / (n * n * (n - 1.0))
    z = (runs - mean) / math.sqrt(var) if var > 0 else math.nan
    return runs, mean, z, float(stats.norm.cdf(z)) if math.isfinite(z) else math.nan


def _pooled_runs(series: list[np.ndarray]) -> tuple[int, float, float, float]:
    """Runs test pooled over independent series: sums of R, E[R] and Var R."""
    R, E, V = 0, 0.0, 0.0
    for r in series:
        s = np.sign(r)
        s = s[s != 0]
        n1, n2 = int(np.sum(s > 0)), int(np.sum(s < 0))
        n = n1 + n2
        if n < 2:
            continue
        R += 1 + int(np.sum(s[1:] != s[:-1]))
        E += 2.0 * n1 * n2 / n + 1.0
        V += 2.0 * n1 * n2 * (2.0 * n1 * n2 - n) / (n * n * (n - 1.0))
    if V <= 0:
        return R, E, math.nan, math.nan
    z = (R - E) / math.sqrt(V)
    return R, E, z, float(stats.norm.cdf(z))


def _lag1(r: np.ndarray) -> tuple[float, float]:
    if r.size < 3:
        return math.nan, math.nan
    d = r - r.mean()
    den = float(d @ d)
    rho = float(d[1:] @ d[:-1]) / den if den > 0 else math.nan
    ss = float(r @ r)
    dw = float(np.sum(np.diff(r) ** 2)) / ss if ss > 0 else math.nan
    return rho, dw


def _series_test(exp: str, out: str, r: np.ndarray, runs: tuple[int, float, float, float]) -> SeriesTest:
    rho, dw = _lag1(r)
    return SeriesTest(
        experiment=exp,
        output=out,
        n=int(r.size),
        mean=float(r.mean()) if r.size else math.nan,
        rms=float(np.sqrt(np.mean(r**2))) if r.size else math.nan,
        chi2=float(r @ r),
        runs=int(runs[0]),
        runs_expected=float(runs[1]),
        runs_z=float(runs[2]),
        runs_p=float(runs[3]),
        lag1=rho,
        durbin_watson=dw,
    )


@lru_cache(maxsize=256)
def scan_threshold(n: int, alpha: float) -> float:
    """The ``1 − alpha`` quantile of ``max_W |Σ_W z|/√|W|`` (|W| ≥ 3) for n white-noise values.

    Monte Carlo with a fixed seed (deterministic); ``n`` ≤ 400 (longer series use 400).
    """
    n = int(min(max(n, MIN_WINDOW), 400))
    i, j = np.triu_indices(n + 1, k=MIN_WINDOW)
    width = np.sqrt(j - i)
    reps = int(min(20000, max(2000, 4e7 / i.size)))
    rng = np.random.default_rng(7_000_003 + n)
    best = np.empty(reps)
    chunk = max(1, int(2e6 // i.size))
    for a in range(0, reps, chunk):
        b = min(reps, a + chunk)
        c = np.concatenate([np.zeros((b - a, 1)), np.cumsum(rng.standard_normal((b - a, n)), axis=1)], axis=1)
        best[a:b] = np.max(np.abs(c[:, j] - c[:, i]) / width, axis=1)
    return float(np.quantile(best, 1.0 - alpha))


def _scan(
    r: np.ndarray, threshold: float, min_effect: float, lo: int = 0, hi: int | None = None, depth: int = 0
) -> list[tuple[int, int, float]]:
    """Greedy non-overlapping windows [a, b) of ``r[lo:hi]`` with |S| ≥ threshold and |r̄| ≥ min_effect."""
    hi = r.size if hi is None else hi
    if hi - lo < MIN_WINDOW or depth > 3:
        return []
    c = np.concatenate([[0.0], np.cumsum(r[lo:hi])])
    i, j = np.triu_indices(hi - lo + 1, k=MIN_WINDOW)
    s = (c[j] - c[i]) / np.sqrt(j - i)
    mean = (c[j] - c[i]) / (j - i)
    ok = (np.abs(s) >= threshold) & (np.abs(mean) >= min_effect)
    if not ok.any():
        return []
    k = int(np.argmax(np.where(ok, np.abs(s), -np.inf)))
    a, b = lo + int(i[k]), lo + int(j[k])
    return (
        _scan(r, threshold, min_effect, lo, a, depth + 1)
        + [(a, b, float(s[k]))]
        + _scan(r, threshold, min_effect, b, hi, depth + 1)
    )


# --------------------------------------------------------------------------------------------
# Evaluation
# --------------------------------------------------------------------------------------------


@dataclass
class _Evaluated:
    problem: Problem
    r: np.ndarray  # (m,)
    y: np.ndarray  # (m, ny) predicted outputs at each measurement's time
    t: np.ndarray  # (m,)
    exp: np.ndarray  # (m,) experiment ids
    pred: np.ndarray  # (m,) prediction of the measured output
    r_test: np.ndarray | None = None  # residuals the scans test (validation: innovations), default r


def _evaluate(problem: Problem, x: np.ndarray) -> _Evaluated:
    res = problem.simulate(10.0 ** np.asarray(x, float))
    if not res.feasible[0]:
        raise ValueError("the simulation at the estimate failed; cannot diagnose")
    r = problem.residuals_from(res.y)[0]
    y = res.y[0][problem.e_idx, problem.t_idx, :]
    t = res.t_out[problem.e_idx, problem.t_idx]
    ids = np.array([problem.fit_experiments[e].id for e in problem.e_idx], dtype=object)
    pred = y[np.arange(r.size), problem.o_idx]
    return _Evaluated(problem, r, y, t, ids, pred)


def _units(problem: Problem) -> dict[str, str]:
    """Output unit from the states' units when the output is a state over a state (g/L)."""
    spec = problem.model
    units = {s.name: s.unit for s in spec.states}
    scope = {
        n: sp.Symbol(n, real=True)
        for n in (*spec.state_names, *spec.parameter_names, *spec.inputs, *spec.constants, *spec.rates)
    }
    out = {}
    for o, text in spec.outputs.items():
        num, den = sp.fraction(sp.together(parse_expression(text, scope, field=f"outputs.{o}")))
        if isinstance(num, sp.Symbol) and isinstance(den, sp.Symbol) and units.get(num.name) and units.get(den.name):
            out[o] = f"{units[num.name]}/{units[den.name]}"
        elif isinstance(num, sp.Symbol) and den == 1:
            out[o] = units.get(num.name, "")
        else:
            out[o] = ""
    return out


def _failure(
    ev: _Evaluated,
    idx: np.ndarray,
    out: str,
    s: float,
    thr: float,
    kind: str,
    condition: str,
    data: str,
    units: dict[str, str],
) -> Failure:
    r = ev.r[idx]
    mean = float(r.mean())
    direction = "under-predicted" if mean > 0 else "over-predicted"
    names = ev.problem.output_names
    region = {o: (float(np.min(ev.y[idx, k])), float(np.max(ev.y[idx, k]))) for k, o in enumerate(names)}
    exps = tuple(dict.fromkeys(str(e) for e in ev.exp[idx]))
    t0, t1 = float(np.min(ev.t[idx])), float(np.max(ev.t[idx]))
    cond = condition or out
    lo, hi = region[cond]
    u = f" {units.get(cond, '')}".rstrip()
    where = f"{exps[0]} {t0:g}–{t1:g} h" if kind == "time_window" else f"{', '.join(exps)}"
    span = f"≈ {lo:.3g}" if f"{lo:.3g}" == f"{hi:.3g}" else f"{lo:.3g}–{hi:.3g}"
    text = (
        f"{out} {direction} by {abs(mean):.1f} σ on average while predicted {cond} is {span}{u}, "
        f"{where} ({idx.size} points{', validation data' if data == 'validation' else ''})"
    )
    return Failure(
        kind,
        out,
        exps,
        direction,
        mean,
        s,
        thr,
        int(idx.size),
        t0,
        t1,
        region,
        condition,
        data,
        text,
        tuple((str(e), float(t)) for e, t in zip(ev.exp[idx], ev.t[idx], strict=True)),
    )


def _locate(ev: _Evaluated, alpha: float, min_effect: float, data: str, units: dict[str, str]) -> list[Failure]:
    """Time-window scans per experiment × output, then region scans per output × predicted output."""
    p = ev.problem
    names = p.output_names
    groups = []
    for e, exp in enumerate(p.fit_experiments):
        for j, o in enumerate(names):
            m = np.flatnonzero((p.e_idx == e) & (p.o_idx == j))
            if m.size >= MIN_WINDOW:
                groups.append(("time_window", o, "", m[np.argsort(ev.t[m], kind="stable")], exp.id))
    for j, o in enumerate(names):
        m = np.flatnonzero(p.o_idx == j)
        if m.size < MIN_WINDOW or len(p.fit_experiments) < 2:
            continue
        for k, v in enumerate(names):
            groups.append(("region", o, v, m[np.argsort(ev.y[m, k], kind="stable")], "*"))
    k_scans = max(len(groups), 1)
    time_failures: list[Failure] = []
    region_failures: list[Failure] = []
    r_scan = ev.r if ev.r_test is None else ev.r_test
    for kind, o, cond, order, _ in groups:
        thr = scan_threshold(order.size, alpha / k_scans)
        for a, b, s in _scan(r_scan[order], thr, min_effect):
            f = _failure(ev, order[a:b], o, s, thr, kind, cond, data, units)
            (time_failures if kind == "time_window" else region_failures).append(f)
    keep_regions: list[Failure] = []
    for f in sorted(region_failures, key=lambda f: -abs(f.scan_statistic)):
        covered = [g for g in time_failures + keep_regions if g.overlaps(f)]
        shared = set().union(*(set(g.points) for g in covered)) & set(f.points) if covered else set()
        if len(shared) < 0.5 * f.n:
            keep_regions.append(f)
    return sorted(time_failures, key=lambda f: -abs(f.scan_statistic)) + keep_regions


def _tests(ev: _Evaluated) -> tuple[list[SeriesTest], dict[str, SeriesTest]]:
    p = ev.problem
    series, by_output = [], {}
    for j, o in enumerate(p.output_names):
        pooled = []
        for e, exp in enumerate(p.fit_experiments):
            m = np.flatnonzero((p.e_idx == e) & (p.o_idx == j))
            if not m.size:
                continue
            r = ev.r[m[np.argsort(ev.t[m], kind="stable")]]
            pooled.append(r)
            series.append(_series_test(exp.id, o, r, runs_test(r)))
        if pooled:
            by_output[o] = _series_test("*", o, np.concatenate(pooled), _pooled_runs(pooled))
    return series, by_output


def _tables(ev: _Evaluated) -> tuple[dict[str, dict[str, list[float]]], dict[str, dict[str, float]]]:
    p = ev.problem
    residuals: dict[str, dict[str, list[float]]] = {}
    table: dict[str, dict[str, float]] = {}
    for e, exp in enumerate(p.fit_experiments):
        residuals[exp.id] = {}
        table[exp.id] = {}
        for j, o in enumerate(p.output_names):
            m = np.flatnonzero((p.e_idx == e) & (p.o_idx == j))
            if not m.size:
                continue
            m = m[np.argsort(ev.t[m], kind="stable")]
            residuals[exp.id][f"t_{o}"] = ev.t[m].tolist()
            residuals[exp.id][o] = ev.r[m].tolist()
            table[exp.id][o] = nrmse(ev.pred[m], p.y_meas[m])
    return residuals, table


def _innovations(problem: Problem, validation: Problem, x: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Validation residuals whitened for the parameter uncertainty: ``e = L⁻¹ r_v``, ``LLᵀ = I + J_v C J_vᵀ``.

    ``C = (JᵀJ)⁺`` is the covariance of log10 θ̂ from the fit data, ``J_v = ∂r_v/∂log10θ``. Under a
    correct model ``e ~ N(0, I)``; ``e_k`` is the innovation of point k given the earlier ones.
    """
    fit = problem.residuals_and_jacobian(x)
    val = validation.residuals_and_jacobian(x)
    if fit is None or val is None:
        return r
    J, Jv = fit[1], val[1]
    cov = np.linalg.pinv(J.T @ J, rcond=1e-12, hermitian=True)
    S = np.eye(r.size) + Jv @ cov @ Jv.T
    try:
        L = np.linalg.cholesky(S)
    except np.linalg.LinAlgError:
        return r
    return np.asarray(solve_triangular(L, r, lower=True))


def validation_problem(problem: Problem) -> Problem | None:
    """A problem whose fit experiments are ``problem``'s validation experiments with data (or None)."""
    val = [e for e in problem.experiments if e.role == "validate" and problem.by_experiment.get(e.id)]
    if not val:
        return None
    ids = {e.id for e in val}
    meas = [m for m in problem.measurements if m.experiment_id in ids]
    return Problem(problem.model, [replace(e, role="fit") for e in val], meas, problem.noise, options=problem.options)


# --------------------------------------------------------------------------------------------
# Entry point
# --------------------------------------------------------------------------------------------


def diagnose(
    problem: Problem,
    x_log10: np.ndarray,
    *,
    validation: Problem | None = None,
    alpha: float = ALPHA,
    min_effect: float = MIN_EFFECT,
) -> Diagnostics:
    """Goodness of fit, residual tests and located failures at ``x_log10`` (log10 θ̂).

    ``validation``: a problem over validation experiments (see :func:`validation_problem`); by
    default derived from ``problem``'s own validation experiments when they carry data.
    """
    if not 0 < alpha < 1:
        raise ValueError("alpha must lie in (0, 1)")
    x = np.asarray(x_log10, float)
    validation = validation if validation is not None else validation_problem(problem)
    units = _units(problem)
    ev = _evaluate(problem, x)
    m, npar = problem.n_measurements, problem.n_parameters
    phi = float(ev.r @ ev.r)
    dof = m - npar
    p_chi2 = float(stats.chi2.sf(phi, dof)) if dof > 0 else math.nan
    failures = _locate(ev, alpha, min_effect, "fit", units)
    series, by_output = _tests(ev)
    residuals, table = _tables(ev)
    runs_alpha = alpha / max(len(series), 1)
    runs_bad = [s for s in series if math.isfinite(s.runs_p) and s.runs_p < runs_alpha]
    val_json, val_failures, val_ok = None, [], True
    if validation is not None:
        vev = _evaluate(validation, x)
        vphi = float(vev.r @ vev.r)
        vev.r_test = _innovations(problem, validation, x, vev.r)
        vadj = float(vev.r_test @ vev.r_test)
        vp = float(stats.chi2.sf(vadj, validation.n_measurements))
        val_failures = _locate(vev, alpha, min_effect, "validation", units)
        vres, vtab = _tables(vev)
        val_json = {
            "objective": vphi,
            "objective_adjusted": vadj,
            "n_measurements": validation.n_measurements,
            "chi2_p_value": _num(vp),
            "nrmse": {e: {o: _num(v) for o, v in row.items()} for e, row in vtab.items()},
            "residuals": {e: {k: [_num(v) for v in vals] for k, vals in tab.items()} for e, tab in vres.items()},
        }
        val_ok = vp >= alpha and not val_failures
    adequate = bool((not math.isfinite(p_chi2) or p_chi2 >= alpha) and not failures and not runs_bad and val_ok)
    summary = _summary(adequate, phi, dof, p_chi2, failures + val_failures, runs_bad, val_json)
    return Diagnostics(
        adequate=adequate,
        summary=summary,
        objective=phi,
        n_measurements=m,
        n_parameters=npar,
        dof=dof,
        chi2_p_value=p_chi2,
        failures=tuple(failures),
        series=tuple(series),
        by_output=by_output,
        residuals=residuals,
        nrmse=table,
        parameters={n: float(10.0**v) for n, v in zip(problem.parameter_names, x, strict=True)},
        alpha=alpha,
        validation=val_json,
        validation_failures=tuple(val_failures),
    )


def _summary(
    adequate: bool,
    phi: float,
    dof: int,
    p: float,
    failures: list[Failure],
    runs_bad: list[SeriesTest],
    val: dict[str, Any] | None,
) -> str:
    fit = f"χ² = {phi:.1f} on {dof} degrees of freedom (p = {p:.2g})"
    val_txt = ""
    if val is not None:
        vp = val["chi2_p_value"] if val["chi2_p_value"] is not None else math.nan
        val_txt = (
            f"; validation χ² = {val['objective_adjusted']:.1f} on {val['n_measurements']} points with the "
            f"parameter uncertainty included (p = {vp:.2g})"
        )
    if adequate:
        return f"The model is consistent with the measurement noise: {fit}{val_txt}; no systematic misfit found."
    parts = [f"The model is not consistent with the measurements: {fit}{val_txt}."]
    if failures:
        top = sorted(failures, key=lambda f: -abs(f.scan_statistic))[:4]
        parts.append("It fails systematically where: " + "; ".join(f.text for f in top) + ".")
    if runs_bad:
        parts.append(
            "Too few sign changes (runs test) in "
            + ", ".join(f"{s.output} of {s.experiment} (p = {s.runs_p:.2g})" for s in runs_bad[:4])
            + "."
        )
    if not failures and not runs_bad:
        parts.append("The misfit is spread out, not localised: check the noise model or look for a global bias.")
    return " ".join(parts)

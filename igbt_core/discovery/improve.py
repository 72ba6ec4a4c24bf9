"""Which physical effect is missing? Rank candidate effects by refitting extended models.

For every applicable candidate (effect × target, :mod:`igbt_core.discovery.effects`) the extended model is
built (M_id recomputed), refitted with a warm start (the refitted baseline estimate plus the
effect's neutral new parameters) and ``n_starts`` LHS starts in a box around the estimate (new
parameters over their prior range). The baseline is refitted first with the same number of
starts in the same box, so that an under-converged baseline does not inflate every improvement.

Evidence (candidate − baseline; negative is better), with ``Δp`` new parameters, ``m`` fit data:

* ``ΔΦ = Φ_c − Φ_b``; since σ is known, ``−2 ln L = Φ + const`` and the likelihood-ratio
  statistic is ``LR = −ΔΦ``. Nested effects only: ``p = P(χ̄² > LR)``; when the neutral values
  lie on a bound of the parameter space (K_I → ∞, k_d → 0) the null distribution is the
  chi-bar-square mixture ``Σ_i C(Δp, i) 2^−Δp χ²_i`` (Self & Liang 1987), else ``χ²_Δp``.
  Replacement effects (Contois) are not nested: information criteria only.
* ``ΔAIC = ΔΦ + 2Δp``, ``ΔBIC = ΔΦ + Δp ln m``.
* validation data (when given): ``ΔΦ_val`` and the change of Σ NRMSE over validation
  experiments; a candidate is *contradicted* when ``ΔΦ_val > 3 √(2 m_val)``.

A candidate is *significant* when ``ΔBIC ≤ −bic_threshold`` (default 6: strong evidence), its LR
p-value (nested) is below ``α/K`` (K candidates, Bonferroni) and validation does not contradict
it. Candidates are ranked significant-first, then by ΔBIC. When the runner-up is within
``close_margin`` (default 10: less than "very strong" evidence) of the best, the two are
near-equivalent on these data: the report says so and names the experiment (from variations of
the current ones) that separates them most, in σ.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from scipy import stats

from igbt_core.discovery.diagnostics import Diagnostics, Failure, diagnose, validation_problem
from igbt_core.discovery.effects import EFFECTS, Effect
from igbt_core.estimation.online import uncertainty
from igbt_core.estimation.problem import Problem
from igbt_core.estimation.refinement import Tracker, lhs_starts, local_refine
from igbt_core.identifiability import structural_identifiability
from igbt_core.models.spec import ModelSpec
from igbt_core.simulate.batch import compile_model, simulate
from igbt_core.simulate.experiment import Experiment
from igbt_core.simulate.initial_states import extend_experiments

__all__ = [
    "Candidate",
    "Fit",
    "ImprovementResult",
    "RefitBudget",
    "analyse_improvements",
    "error_summary",
    "fit_and_report",
    "improvement_report",
    "problem_for",
    "rank_effects",
]

_Z95 = 1.959963984540054

#: Pairs that are nearly interchangeable on some designs, and what separates them.
NEAR_EQUIVALENT: dict[frozenset[str], str] = {
    frozenset({"maintenance", "death"}): (
        "Maintenance drains substrate without losing biomass; death loses biomass without draining substrate. "
        "Under substrate-limited growth they are interchangeable (k_d ≈ m_s/Y_SX). A starvation phase (feed "
        "stopped after the substrate is used up: death makes c_X fall, guarded maintenance stops) or a batch in "
        "substrate excess separates them."
    ),
    frozenset({"haldane", "lag"}): (
        "Both slow growth at the start of a batch that starts at an inhibiting c_S. A batch started at low c_S "
        "(no inhibition, lag still present) or a substrate pulse late in the run (inhibition responds at any "
        "time, a lag only after inoculation) separates them."
    ),
    frozenset({"product_inhibition", "product_inhibition_exp"}): (
        "Hyperbolic and exponential product inhibition agree at low product concentrations; they differ only "
        "where the product accumulates well beyond the inhibition constant."
    ),
    frozenset({"crowding", "contois"}): (
        "Both make growth slower at high biomass; Contois only while substrate is limiting. Vary the inoculum "
        "at high substrate to separate them."
    ),
}


# --------------------------------------------------------------------------------------------
# Results
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class RefitBudget:
    """How carefully every model (baseline and candidates alike) is refitted.

    ``n_starts``: LHS starts besides a candidate's two warm starts (the estimate with the new
    parameters neutral, and mid-prior); the baseline gets ``n_starts + 1`` LHS starts instead.
    ``max_nfev``: evaluations per local run. ``box_log10``: half-width in decades of the start
    box around the estimate (new parameters: their prior range). ``max_seconds``: evaluate no
    further candidates after this wall time. ``tol``: the local solver's x/f/g tolerance (1e-6
    resolves Φ to about 1e-4, plenty for ΔΦ).
    """

    n_starts: int = 3
    max_nfev: int = 100
    box_log10: float = 1.0
    max_seconds: float | None = None
    tol: float = 1e-6

    def __post_init__(self) -> None:
        if not 0 <= self.n_starts <= 100:
            raise ValueError("n_starts: must be between 0 and 100")
        if not 5 <= self.max_nfev <= 5000:
            raise ValueError("max_nfev: must be between 5 and 5000")
        if not (math.isfinite(self.box_log10) and self.box_log10 > 0):
            raise ValueError("box_log10: must be a positive number")


@dataclass(frozen=True)
class Fit:
    """A multi-start refit: best log10 θ, Φ, evaluations and the Φ of every start."""

    x: np.ndarray
    phi: float
    n_eval: int
    seconds: float
    start_phi: tuple[float, ...]


@dataclass
class Candidate:
    """One effect on one target, refitted, with its evidence against the baseline."""

    effect: str
    target: str
    title: str
    nested: bool
    spec: ModelSpec
    fit: Fit
    delta_p: int
    delta_objective: float
    lr_statistic: float | None
    lr_p_value: float | None
    delta_aic: float
    delta_bic: float
    validation_delta_objective: float | None
    validation_nrmse_change: float | None
    nrmse_total: float
    nrmse_total_change: float
    new_parameters: dict[str, dict[str, Any]]
    removes: list[str]
    remaining: list[str]
    introduces: list[str]
    diagnostics: Diagnostics
    validation: str = "none"  # "confirmed" | "neutral" | "contradicted" | "none"
    significant: bool = False
    rank: int = 0
    notes: list[str] = field(default_factory=list)

    @property
    def label(self) -> str:
        return f"{self.effect}({self.target})"

    def to_json(self) -> dict[str, Any]:
        return {
            "effect": self.effect,
            "target": self.target,
            "title": self.title,
            "rank": self.rank,
            "significant": self.significant,
            "nested": self.nested,
            "delta_parameters": self.delta_p,
            "objective": _num(self.fit.phi),
            "delta_objective": _num(self.delta_objective),
            "lr_statistic": _num(self.lr_statistic),
            "lr_p_value": _num(self.lr_p_value),
            "delta_aic": _num(self.delta_aic),
            "delta_bic": _num(self.delta_bic),
            "validation": self.validation,
            "validation_delta_objective": _num(self.validation_delta_objective),
            "validation_nrmse_change": _num(self.validation_nrmse_change),
            "nrmse_total": _num(self.nrmse_total),
            "nrmse_total_change": _num(self.nrmse_total_change),
            "new_parameters": self.new_parameters,
            "parameters": {n: float(10.0**v) for n, v in zip(self.spec.parameter_names, self.fit.x, strict=True)},
            "removes": self.removes,
            "remaining": self.remaining,
            "introduces": self.introduces,
            "adequate_after": self.diagnostics.adequate,
            "n_eval": self.fit.n_eval,
            "seconds": _num(self.fit.seconds),
            "effects": list(self.spec.effects),
            "notes": self.notes,
        }


@dataclass
class ImprovementResult:
    """Baseline refit and its diagnostics, the ranked candidates and the verdict."""

    baseline: Fit
    baseline_nrmse_total: float
    diagnostics: Diagnostics
    candidates: list[Candidate]
    verdict: str
    recommendation: str
    runner_up: dict[str, Any] | None
    skipped: list[dict[str, str]]
    seconds: float
    budget: RefitBudget

    @property
    def best(self) -> Candidate | None:
        return self.candidates[0] if self.candidates and self.candidates[0].significant else None

    def to_json(self) -> dict[str, Any]:
        out = self.diagnostics.to_json()
        out.update(
            {
                "verdict": self.verdict,
                "recommendation": self.recommendation,
                "baseline": {
                    "objective": _num(self.baseline.phi),
                    "parameters": dict(self.diagnostics.parameters),
                    "nrmse_total": _num(self.baseline_nrmse_total),
                    "n_eval": self.baseline.n_eval,
                },
                "candidates": [c.to_json() for c in self.candidates],
                "runner_up": self.runner_up,
                "skipped": self.skipped,
                "seconds": _num(self.seconds),
                "settings": {
                    "n_starts": self.budget.n_starts,
                    "max_nfev": self.budget.max_nfev,
                    "box_log10": self.budget.box_log10,
                },
            }
        )
        return out


def _num(v: Any) -> Any:
    if v is None or isinstance(v, bool | int | str):
        return v
    v = float(v)
    return v if math.isfinite(v) else None


# --------------------------------------------------------------------------------------------
# Refitting
# --------------------------------------------------------------------------------------------


@contextmanager
def _serial_numba() -> Iterator[None]:
    """Single-sample simulations run faster on one thread (no parallel wake-up); restored after."""
    try:
        import numba

        old = numba.get_num_threads()
        numba.set_num_threads(1)
    except Exception:  # pragma: no cover - numba without threading layer
        yield
        return
    try:
        yield
    finally:
        numba.set_num_threads(old)


def _precompile(specs: Sequence[ModelSpec]) -> threading.Thread:
    """Compile the candidates' kernels (states, then sensitivities) in a background thread, so that
    a never-seen variant compiles while earlier candidates are refitted (a cached one loads at once)."""

    def work() -> None:
        for spec in specs:
            try:
                compile_model(spec).sensitivity_kernels()
            except Exception:  # noqa: BLE001 - the candidate's own evaluation reports the error
                continue

    thread = threading.Thread(target=work, name="igbt-precompile", daemon=True)
    thread.start()
    return thread


def problem_for(spec: ModelSpec, problem: Problem) -> Problem:
    """``problem`` with another model: same data and noise, experiments given added states' x0."""
    return Problem(
        spec,
        extend_experiments(spec, problem.experiments),
        problem.measurements,
        problem.noise,
        options=problem.options,
    )


def _refit(
    problem: Problem,
    warm: Sequence[np.ndarray],
    box_lo: np.ndarray,
    box_hi: np.ndarray,
    budget: RefitBudget,
    rng: np.random.Generator,
) -> Fit:
    """Local runs from the warm starts and ``n_starts`` LHS starts in the box; bounds = prior."""
    t0 = time.perf_counter()
    lo, hi = problem.log10_bounds()
    starts = [np.clip(np.asarray(w, float), lo, hi) for w in warm]
    if budget.n_starts:
        starts += list(lhs_starts(budget.n_starts, box_lo, box_hi, rng))
    tracker = Tracker()
    best_x, best_phi, phis = starts[0], math.inf, []
    for s in starts:
        run = local_refine(problem, s, lo, hi, tracker, max_nfev=budget.max_nfev, tol=budget.tol)
        phis.append(float(run.phi))
        if run.phi < best_phi:
            best_x, best_phi = np.asarray(run.x), float(run.phi)
    return Fit(np.asarray(best_x), best_phi, tracker.n_eval, time.perf_counter() - t0, tuple(phis))


def _box(problem: Problem, center: np.ndarray, width: float, fixed_box: tuple[np.ndarray, np.ndarray] | None):
    lo, hi = problem.log10_bounds()
    if fixed_box is not None:
        return np.maximum(lo, fixed_box[0]), np.minimum(hi, fixed_box[1])
    return np.maximum(lo, center - width), np.minimum(hi, center + width)


def _typical(problem: Problem, x: np.ndarray) -> dict[str, float]:
    """Mean predicted states over the fit data (for warm starts such as Contois')."""
    res = problem.simulate(10.0**x)
    out: dict[str, float] = {}
    if not res.feasible[0]:
        return out
    for k, s in enumerate(res.state_names):
        out[s] = float(np.nanmean(res.x[0, :, :, k]))
    return out


# --------------------------------------------------------------------------------------------
# Evidence
# --------------------------------------------------------------------------------------------


def _lr_p_value(lr: float, new_params: Sequence[Any]) -> float:
    """p of LR under H0; chi-bar-square mixture when the neutral values sit on a bound."""
    k = len(new_params)
    if k == 0:
        return math.nan
    lr = max(lr, 0.0)
    on_bound = [p.nominal is not None and (p.nominal in (p.lower, p.upper)) for p in new_params]
    if all(on_bound):
        if lr <= 0:
            return 1.0
        return float(sum(math.comb(k, i) / 2**k * stats.chi2.sf(lr, i) for i in range(1, k + 1)))
    return float(stats.chi2.sf(lr, k))


def _new_parameter_info(
    base: ModelSpec, cand: Problem, x: np.ndarray, m_id: np.ndarray | None, m_id_outputs: Sequence[str]
) -> dict[str, dict[str, Any]]:
    spec = cand.model
    cov, _ = uncertainty(cand, x)
    lo, hi = cand.log10_bounds()
    info = {}
    for j, p in enumerate(spec.parameters):
        if p.name in base.parameter_names:
            continue
        ci = None
        if cov is not None and cov[j, j] >= 0 and math.isfinite(cov[j, j]):
            sd = math.sqrt(cov[j, j])
            ci = [float(10 ** max(x[j] - _Z95 * sd, lo[j])), float(10 ** min(x[j] + _Z95 * sd, hi[j]))]
        ident = [o for o, row in zip(m_id_outputs, m_id, strict=True) if row[j]] if m_id is not None else None
        info[p.name] = {
            "value": float(10 ** x[j]),
            "ci95": ci,
            "unit": p.unit,
            "prior_bounds": [p.lower, p.upper],
            "neutral": p.nominal,
            "at_bound": bool(x[j] - lo[j] < 1e-3 or hi[j] - x[j] < 1e-3),
            "identifiable_from": ident,
            "description": p.description,
        }
    return info


def _compare_failures(before: Sequence[Failure], after: Sequence[Failure]) -> tuple[list[str], list[str], list[str]]:
    removes = [f.text for f in before if not any(g.overlaps(f) for g in after)]
    remaining = [f.text for f in before if any(g.overlaps(f) for g in after)]
    introduces = [g.text for g in after if not any(g.overlaps(f) for f in before)]
    return removes, remaining, introduces


def _nrmse_sum(d: Diagnostics) -> tuple[float, float | None]:
    fit = sum(v for row in d.nrmse.values() for v in row.values() if math.isfinite(v))
    if d.validation is None:
        return fit, None
    val = sum(v for row in d.validation["nrmse"].values() for v in row.values() if v is not None)
    return fit + val, val


# --------------------------------------------------------------------------------------------
# Discrimination of near-equivalent candidates
# --------------------------------------------------------------------------------------------


def _variants(spec: ModelSpec, experiments: Sequence[Experiment]) -> list[tuple[str, Experiment]]:
    """Variations of the given experiments: initial substrate/biomass × 4 and × ¼, feeds × 3, feeding
    stopped halfway (starvation), horizon × 1.5 (inputs unchanged, so feeds end as planned)."""
    from igbt_core.discovery.effects import roles
    from igbt_core.simulate.initial_states import covered_states

    r = roles(spec)
    scalable = set(r["biomass"]) | set(r["substrates"])
    out = []
    for e in experiments:
        for key, v in e.initial_state.items():
            if not v or not covered_states(spec, {key: v}) & scalable:
                continue
            for f in (4.0, 0.25):
                x0 = {**e.initial_state, key: v * f}
                out.append(
                    (
                        f"{e.id} with initial {key} × {f:g} ({v * f:.3g})",
                        replace(e, id=f"{e.id}_{key}_{f:g}", initial_state=x0),
                    )
                )
        if e.inputs:
            fed = {k: [[a, b, 3 * u] for a, b, u in p] for k, p in e.inputs.items()}
            out.append((f"{e.id} with all feeds × 3", replace(e, id=f"{e.id}_feed3", inputs=fed)))
            half = 0.5 * (e.t0 + e.t_end)
            cut = {k: [[a, min(b, half), u] for a, b, u in p if a < half] for k, p in e.inputs.items()}
            out.append(
                (f"{e.id} with feeding stopped at {half:g} h (starvation)", replace(e, id=f"{e.id}_stop", inputs=cut))
            )
        last = max((float(b) for p in e.inputs.values() for _, b, _ in p), default=e.t0)
        feed = f"; no feed after {last:g} h" if e.inputs and last < 1.5 * e.t_end else ""
        out.append(
            (f"{e.id} run 1.5 × longer ({1.5 * e.t_end:g} h{feed})", replace(e, id=f"{e.id}_long", t_end=1.5 * e.t_end))
        )
    return out


def _max_difference(a: Candidate, b: Candidate, exps: Sequence[tuple[str, Experiment]], noise: Any) -> dict[str, Any]:
    """Largest |y_a − y_b|/σ(y) over variants (σ of the noise model at the mean prediction)."""
    best: dict[str, Any] = {"max_difference_sigma": 0.0}
    for desc, e in exps:
        grid = np.linspace(e.t0, e.t_end, 61)[1:]
        e = e.with_t_out(grid.tolist())
        try:
            ya = simulate(a.spec, 10.0**a.fit.x, extend_experiments(a.spec, [e]))
            yb = simulate(b.spec, 10.0**b.fit.x, extend_experiments(b.spec, [e]))
        except Exception:
            continue
        if not (ya.feasible[0] and yb.feasible[0]):
            continue
        for k, o in enumerate(ya.output_names):
            if o not in noise.outputs:
                continue
            y1, y2 = ya.y[0, 0, : grid.size, k], yb.y[0, 0, : grid.size, k]
            d = np.abs(y1 - y2) / noise.sigma(o, 0.5 * (y1 + y2))
            i = int(np.argmax(d))
            if d[i] > best["max_difference_sigma"]:
                best = {"experiment": desc, "output": o, "t": float(grid[i]), "max_difference_sigma": float(d[i])}
    return best


def _discriminate(a: Candidate, b: Candidate, problem: Problem) -> dict[str, Any]:
    fit_exps = [(f"{e.id} (as run)", e) for e in problem.fit_experiments]
    current = _max_difference(a, b, fit_exps, problem.noise)
    base = [e for e in problem.experiments]
    proposed = _max_difference(a, b, _variants(problem.model, base), problem.noise)
    hint = NEAR_EQUIVALENT.get(frozenset({a.effect, b.effect}), "")
    text = (
        f"On the current experiments {a.label} and {b.label} differ by at most {current['max_difference_sigma']:.1f} σ."
    )
    if proposed.get("experiment"):
        text += (
            f" The experiment that separates them most: {proposed['experiment']} — they differ by "
            f"{proposed['max_difference_sigma']:.1f} σ in {proposed['output']} at {proposed['t']:.3g} h."
        )
    return {"current": current, "proposed": proposed, "hint": hint, "text": (text + " " + hint).strip()}


# --------------------------------------------------------------------------------------------
# Ranking
# --------------------------------------------------------------------------------------------


def _effect_list(effects: Sequence[str | Effect] | None) -> list[Effect]:
    if effects is None:
        return list(EFFECTS.values())
    out = []
    for e in effects:
        if isinstance(e, Effect):
            out.append(e)
        elif e in EFFECTS:
            out.append(EFFECTS[e])
        else:
            raise ValueError(f"effects: unknown effect {e!r}; known: {', '.join(EFFECTS)}")
    return out


def _evaluate_candidate(
    effect: Effect,
    target: str,
    problem: Problem,
    vproblem: Problem | None,
    base_fit: Fit,
    base_diag: Diagnostics,
    typical: dict[str, float],
    budget: RefitBudget,
    fixed_box: tuple[np.ndarray, np.ndarray] | None,
    rng: np.random.Generator,
) -> Candidate:
    base = problem.model
    spec = effect.apply(base, target)
    cand = problem_for(spec, problem)
    vcand = problem_for(spec, vproblem) if vproblem is not None else None
    est = {n: float(10.0**v) for n, v in zip(base.parameter_names, base_fit.x, strict=True)}
    start = effect.start_values(base, spec, target, est, typical)
    names = spec.parameter_names
    x0 = np.array([math.log10(est[n]) if n in est else math.log10(start[n]) for n in names])
    plo, phi_ = cand.log10_bounds()
    blo, bhi = _box(problem, base_fit.x, budget.box_log10, fixed_box)
    box_lo = np.array([blo[base.parameter_names.index(n)] if n in est else plo[j] for j, n in enumerate(names)])
    box_hi = np.array([bhi[base.parameter_names.index(n)] if n in est else phi_[j] for j, n in enumerate(names)])
    # warm starts: the estimate with the new parameters neutral, and with them mid-prior (a neutral value on
    # a bound has a vanishing gradient there); the baseline gets one more LHS start instead
    x_mid = x0.copy()
    for j, n in enumerate(names):
        if n not in est:
            x_mid[j] = 0.5 * (plo[j] + phi_[j])
    fit = _refit(cand, [x0, x_mid], box_lo, box_hi, budget, rng)
    new_params = [p for p in spec.parameters if p.name not in base.parameter_names]
    nested = effect.is_nested(base, spec)
    dp = len(spec.parameters) - len(base.parameters)
    m = problem.n_measurements
    d_obj = fit.phi - base_fit.phi
    lr = max(-d_obj, 0.0) if nested else None
    lr_p = _lr_p_value(lr, new_params) if nested and lr is not None else None
    diag = diagnose(cand, fit.x, validation=vcand)
    total, val = _nrmse_sum(diag)
    btotal, bval = _nrmse_sum(base_diag)
    vd = None
    status = "none"
    if vcand is not None and base_diag.validation is not None and diag.validation is not None:
        vd = float(diag.validation["objective"] - base_diag.validation["objective"])
        limit = 3.0 * math.sqrt(2.0 * vcand.n_measurements)
        status = "confirmed" if vd < 0 else "contradicted" if vd > limit else "neutral"
    try:
        ident = structural_identifiability(spec.to_symbolic(), rng=np.random.default_rng(0))
        m_id, outs = ident.m_id, ident.outputs
    except Exception:  # a term the rank test cannot handle (e.g. abs/min/max)
        m_id, outs = None, ()
    removes, remaining, introduces = _compare_failures(base_diag.all_failures, diag.all_failures)
    notes = []
    if nested and d_obj > 1e-6 * max(1.0, base_fit.phi):
        notes.append("refit ended above the baseline although the effect is nested: the surface is multimodal")
    if not nested:
        notes.append("replacement effect: not nested, compared by information criteria and validation only")
    info = _new_parameter_info(base, cand, fit.x, m_id, outs)
    for n, p in info.items():
        if p["identifiable_from"] == []:
            notes.append(f"{n} is not structurally identifiable from any single output")
        if p["at_bound"]:
            notes.append(f"{n} ended at a prior bound ({p['value']:.3g} {p['unit']})")
    return Candidate(
        effect=effect.name,
        target=target,
        title=effect.title,
        nested=nested,
        spec=spec,
        fit=fit,
        delta_p=dp,
        delta_objective=d_obj,
        lr_statistic=lr,
        lr_p_value=lr_p,
        delta_aic=d_obj + 2.0 * dp,
        delta_bic=d_obj + dp * math.log(m),
        validation_delta_objective=vd,
        validation_nrmse_change=(val - bval) if val is not None and bval is not None else None,
        nrmse_total=total,
        nrmse_total_change=total - btotal,
        new_parameters=info,
        removes=removes,
        remaining=remaining,
        introduces=introduces,
        diagnostics=diag,
        validation=status,
        notes=notes,
    )


def analyse_improvements(
    problem: Problem,
    x_log10: np.ndarray,
    *,
    rng: np.random.Generator,
    validation_problem: Problem | None = None,
    effects: Sequence[str | Effect] | None = None,
    budget: RefitBudget | None = None,
    box: tuple[np.ndarray, np.ndarray] | None = None,
    alpha: float = 0.01,
    bic_threshold: float = 6.0,
    close_margin: float = 10.0,
) -> ImprovementResult:
    """Refit the baseline, diagnose it, and refit and rank every applicable candidate effect.

    ``box`` (log10 lower, upper): a tightened box for the base parameters' LHS starts instead
    of ``x ± budget.box_log10``. ``close_margin``: a runner-up within this ΔBIC of the best is
    reported as near-equivalent, with the experiment that separates them. ``effects``: names in
    :data:`~igbt_core.discovery.effects.EFFECTS` or :class:`~igbt_core.discovery.effects.Effect` objects (e.g.
    :func:`~igbt_core.discovery.effects.custom_effect`).
    """
    if not isinstance(rng, np.random.Generator):
        raise TypeError("rng must be a numpy.random.Generator")
    t_start = time.perf_counter()
    budget = budget or RefitBudget()
    vproblem = validation_problem if validation_problem is not None else _default_validation(problem)
    x = np.asarray(x_log10, float)
    pairs = [(e, t) for e in _effect_list(effects) for t in e.targets(problem.model)]
    _precompile([e.apply(problem.model, t) for e, t in pairs])
    with _serial_numba():
        blo, bhi = _box(problem, x, budget.box_log10, box)
        base_fit = _refit(problem, [x], blo, bhi, replace(budget, n_starts=budget.n_starts + 1), rng)
        base_diag = diagnose(problem, base_fit.x, validation=vproblem)
        typical = _typical(problem, base_fit.x)
        candidates: list[Candidate] = []
        skipped: list[dict[str, str]] = []
        for effect, target in pairs:
            if budget.max_seconds is not None and time.perf_counter() - t_start > budget.max_seconds:
                skipped.append({"effect": effect.name, "target": target, "reason": "time budget exhausted"})
                continue
            try:
                candidates.append(
                    _evaluate_candidate(
                        effect, target, problem, vproblem, base_fit, base_diag, typical, budget, box, rng
                    )
                )
            except (ValueError, ArithmeticError) as exc:
                skipped.append({"effect": effect.name, "target": target, "reason": str(exc)})
        _rank(candidates, alpha, bic_threshold)
        runner_up = None
        if len(candidates) >= 2 and candidates[0].significant:
            a, b = candidates[0], candidates[1]
            margin = b.delta_bic - a.delta_bic
            runner_up = {
                "effect": b.effect,
                "target": b.target,
                "delta_bic": _num(b.delta_bic),
                "margin_bic": _num(margin),
                "near_equivalent": bool(margin < close_margin),
            }
            if margin < close_margin:
                runner_up["discrimination"] = _discriminate(a, b, problem)
                a.notes.append(f"near-equivalent to {b.label} on these data (ΔBIC margin {margin:.1f})")
    btotal, _ = _nrmse_sum(base_diag)
    verdict, recommendation = _verdict(base_diag, candidates, runner_up)
    return ImprovementResult(
        baseline=base_fit,
        baseline_nrmse_total=btotal,
        diagnostics=base_diag,
        candidates=candidates,
        verdict=verdict,
        recommendation=recommendation,
        runner_up=runner_up,
        skipped=skipped,
        seconds=time.perf_counter() - t_start,
        budget=budget,
    )


def _default_validation(problem: Problem) -> Problem | None:
    """The problem's own validation experiments (the keyword ``validation_problem`` shadows the function)."""
    return validation_problem(problem)


def _rank(candidates: list[Candidate], alpha: float, bic_threshold: float) -> None:
    k = max(len(candidates), 1)
    for c in candidates:
        lr_ok = (not c.nested) or (c.lr_p_value is not None and c.lr_p_value < alpha / k)
        c.significant = bool(c.delta_bic <= -bic_threshold and lr_ok and c.validation != "contradicted")
        if c.validation == "contradicted":
            c.notes.append("validation data contradict it (validation Φ worse by more than 3 sd)")
    candidates.sort(key=lambda c: (not c.significant, c.delta_bic))
    for i, c in enumerate(candidates, start=1):
        c.rank = i


def _verdict(diag: Diagnostics, candidates: list[Candidate], runner_up: dict[str, Any] | None) -> tuple[str, str]:
    sig = [c for c in candidates if c.significant]
    if not sig:
        if diag.adequate:
            return "adequate", (
                "The model is adequate: the fit is consistent with the measurement noise and no candidate effect "
                "improves it significantly. Do not add an effect."
            )
        return "unexplained_misfit", (
            "The model does not fit, but no effect of the library explains the misfit significantly. Look at the "
            "failures and try a custom term, or check the noise model and the data."
        )
    best = sig[0]
    text = (
        f"Add {best.title} on {best.target} ({best.effect}): Φ falls by {-best.delta_objective:.1f} "
        f"(ΔBIC {best.delta_bic:.1f}"
        + (f", LR p = {best.lr_p_value:.2g}" if best.lr_p_value is not None else ", not nested")
        + ")"
    )
    if best.validation_delta_objective is not None:
        text += f"; validation Φ changes by {best.validation_delta_objective:+.1f}"
    text += "."
    if runner_up and runner_up.get("near_equivalent"):
        text += (
            f" Runner-up {runner_up['effect']}({runner_up['target']}) is within {runner_up['margin_bic']:.1f} BIC: "
            + runner_up["discrimination"]["text"]
        )
    return "effect_found", text


def rank_effects(
    problem: Problem,
    x_log10: np.ndarray,
    *,
    rng: np.random.Generator,
    validation_problem: Problem | None = None,
    effects: Sequence[str | Effect] | None = None,
    budget: RefitBudget | None = None,
    box: tuple[np.ndarray, np.ndarray] | None = None,
    alpha: float = 0.01,
    bic_threshold: float = 6.0,
    close_margin: float = 10.0,
) -> list[Candidate]:
    """The candidates of :func:`analyse_improvements`, best first."""
    return analyse_improvements(
        problem,
        x_log10,
        rng=rng,
        validation_problem=validation_problem,
        effects=effects,
        budget=budget,
        box=box,
        alpha=alpha,
        bic_threshold=bic_threshold,
        close_margin=close_margin,
    ).candidates


def improvement_report(
    problem: Problem,
    x_log10: np.ndarray,
    *,
    rng: np.random.Generator,
    validation_problem: Problem | None = None,
    effects: Sequence[str | Effect] | None = None,
    budget: RefitBudget | None = None,
    box: tuple[np.ndarray, np.ndarray] | None = None,
    options: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """Diagnostics JSON + ``"candidates"`` ranked best first (``GET /diagnostics``, ``igbt diagnose``).

    ``options``: ``alpha``, ``bic_threshold`` and ``close_margin`` overrides.
    """
    opts = dict(options or {})
    unknown = set(opts) - {"alpha", "bic_threshold", "close_margin"}
    if unknown:
        raise ValueError(f"options.{sorted(unknown)[0]}: unknown option")
    return analyse_improvements(
        problem,
        x_log10,
        rng=rng,
        validation_problem=validation_problem,
        effects=effects,
        budget=budget,
        box=box,
        **opts,
    ).to_json()


def error_summary(
    problem: Problem, x_log10: np.ndarray, *, validation_problem: Problem | None = None
) -> dict[str, Any]:
    """One entry of a model's error history (``GET /model/versions``): Φ, AIC = Φ + 2p,
    BIC = Φ + p ln m, NRMSE_total (fit + validation experiments) and the adequacy verdict."""
    vproblem = validation_problem if validation_problem is not None else _default_validation(problem)
    with _serial_numba():
        d = diagnose(problem, np.asarray(x_log10, float), validation=vproblem)
    total, val = _nrmse_sum(d)
    p, m = problem.n_parameters, problem.n_measurements
    return {
        "model": problem.model.name,
        "effects": list(problem.model.effects),
        "n_parameters": p,
        "n_measurements": m,
        "objective": _num(d.objective),
        "aic": _num(d.objective + 2 * p),
        "bic": _num(d.objective + p * math.log(m)),
        "chi2_p_value": _num(d.chi2_p_value),
        "nrmse_total": _num(total),
        "validation_nrmse_total": _num(val),
        "validation_objective": _num(d.validation["objective"]) if d.validation else None,
        "adequate": d.adequate,
    }


def fit_and_report(
    spec: ModelSpec,
    experiments: Sequence[Experiment],
    measurements: Sequence[Any],
    noise: Any,
    *,
    rng: np.random.Generator,
    x_log10: np.ndarray | None = None,
    n_sim: int = 500,
    n_ref: int = 5,
    effects: Sequence[str | Effect] | None = None,
    budget: RefitBudget | None = None,
    options: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """``igbt diagnose``: build the problem (added states get their default x0), fit it with M5
    (IG bound tightening, computed M_id) unless ``x_log10`` is given, then :func:`improvement_report`.

    The report gains ``"estimate"``: how the estimate was obtained (method, Φ, N_eval, seconds).
    """
    from igbt_core.estimation.methods import identify, preset

    problem = Problem(spec, extend_experiments(spec, experiments), measurements, noise)
    estimate: dict[str, Any] = {"method": "given"}
    if x_log10 is None:
        m_id = structural_identifiability(spec.to_symbolic(), rng=np.random.default_rng(0)).m_id
        with _serial_numba():
            fit = identify(problem, preset("M5", n_sim=n_sim, n_ref=n_ref), rng, m_id=m_id)
        x_log10 = fit.x
        estimate = {"method": "M5", "objective": _num(fit.objective), "n_eval": fit.n_eval, "seconds": fit.seconds}
    report = improvement_report(problem, x_log10, rng=rng, effects=effects, budget=budget, options=options)
    report["estimate"] = estimate
    return report

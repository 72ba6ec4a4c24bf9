"""One candidate effect on one target: build the extended model, refit it, weigh the evidence.

The extended model is refitted from two warm starts (the refitted baseline estimate with the new
parameters neutral, and with them mid-prior: a neutral value on a bound has a vanishing gradient
there) and ``n_starts`` LHS starts (base parameters in the box around the estimate, new ones over
their prior range). Evidence against the baseline (candidate − baseline; negative is better),
with ``Δp`` new parameters and ``m`` fit data:

* ``ΔΦ = Φ_c − Φ_b``; since σ is known, ``−2 ln L = Φ + const`` and the likelihood-ratio
  statistic is ``LR = −ΔΦ``. Nested effects only: ``p = P(χ̄² > LR)``; when the neutral values
  lie on a bound of the parameter space (K_I → ∞, k_d → 0) the null distribution is the
  chi-bar-square mixture ``Σ_i C(Δp, i) 2^−Δp χ²_i`` (Self & Liang 1987), else ``χ²_Δp``.
  Replacement effects (Contois) are not nested: information criteria only.
* ``ΔAIC = ΔΦ + 2Δp``, ``ΔBIC = ΔΦ + Δp ln m``.
* validation data (when given): ``ΔΦ_val`` and the change of Σ NRMSE over validation
  experiments; a candidate is *contradicted* when ``ΔΦ_val > 3 √(2 m_val)``.

The new parameters' 95 % intervals are Wald intervals in log10 from the Fisher information
(:mod:`igbt_core.identifiability.practical`), clipped to the prior; their structural
identifiability per output comes from the extended model's M_id.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import stats

from igbt_core.discovery.diagnostics import Diagnosis, diagnose
from igbt_core.discovery.effect import Effect
from igbt_core.discovery.failures import Failure
from igbt_core.discovery.refit import Fit, RefitBudget, problem_for, refit, start_box
from igbt_core.estimation.problem import Problem
from igbt_core.identifiability import structural_identifiability
from igbt_core.identifiability.practical import ci95_log10, covariance, fisher_information
from igbt_core.models.spec import ModelSpec, Parameter

__all__ = ["Baseline", "CandidateEffect", "Evidence", "NewParameter", "evaluate_candidate", "lr_p_value"]


@dataclass(frozen=True)
class NewParameter:
    """A parameter the effect adds, at the candidate's fit (linear units)."""

    value: float
    ci95: tuple[float, float] | None  # Wald interval in log10, clipped to the prior; None without a Jacobian
    unit: str
    prior_bounds: tuple[float, float]
    neutral: float | None  # the value that switches the effect off
    at_bound: bool  # within 1e-3 decades of a prior bound
    identifiable_from: tuple[str, ...] | None  # outputs it is structurally identifiable from (None: unknown)
    description: str


@dataclass(frozen=True)
class Evidence:
    """The candidate against the refitted baseline (candidate − baseline; negative is better)."""

    delta_parameters: int  # Δp
    delta_objective: float  # ΔΦ
    lr_statistic: float | None  # LR = −ΔΦ (nested effects only)
    lr_p_value: float | None  # P(χ̄² > LR) (nested effects only)
    delta_aic: float  # ΔΦ + 2Δp
    delta_bic: float  # ΔΦ + Δp ln m
    validation: str  # "confirmed" | "neutral" | "contradicted" | "none"
    validation_delta_objective: float | None  # ΔΦ_val
    validation_nrmse_change: float | None  # Δ Σ NRMSE over the validation experiments
    nrmse_total: float  # the candidate's Σ NRMSE over fit and validation experiments
    nrmse_total_change: float


@dataclass(frozen=True)
class CandidateEffect:
    """One effect on one target, refitted, with its evidence against the baseline; ``rank`` and
    ``significant`` are set by the ranking (:func:`~igbt_core.discovery.ranking.rank`)."""

    effect: str
    target: str
    title: str
    nested: bool
    spec: ModelSpec
    fit: Fit
    evidence: Evidence
    new_parameters: dict[str, NewParameter]
    removes: tuple[str, ...]  # texts of the baseline's failures this candidate removes
    remaining: tuple[str, ...]
    introduces: tuple[str, ...]
    diagnosis: Diagnosis
    significant: bool = False
    rank: int = 0
    notes: tuple[str, ...] = ()

    @property
    def label(self) -> str:
        return f"{self.effect}({self.target})"


@dataclass(frozen=True)
class Baseline:
    """What every candidate is compared with: the refitted baseline, its diagnosis and typical states."""

    problem: Problem
    validation: Problem | None
    fit: Fit
    diagnosis: Diagnosis
    typical: dict[str, float]


def lr_p_value(lr: float, new_params: Sequence[Parameter]) -> float:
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
) -> dict[str, NewParameter]:
    spec = cand.model
    lo, hi = cand.log10_bounds()
    rj = cand.residuals_and_jacobian(x)
    ci_lo = ci_hi = None
    if rj is not None:
        sd = np.sqrt(np.maximum(np.diag(covariance(fisher_information(rj[1]))), 0.0))
        ci_lo, ci_hi, _ = ci95_log10(x, sd, lo, hi)
    info = {}
    for j, p in enumerate(spec.parameters):
        if p.name in base.parameter_names:
            continue
        ci = None
        if ci_lo is not None and ci_hi is not None and math.isfinite(ci_lo[j]) and math.isfinite(ci_hi[j]):
            ci = (float(10 ** ci_lo[j]), float(10 ** ci_hi[j]))
        ident = tuple(o for o, row in zip(m_id_outputs, m_id, strict=True) if row[j]) if m_id is not None else None
        info[p.name] = NewParameter(
            value=float(10 ** x[j]),
            ci95=ci,
            unit=p.unit,
            prior_bounds=(p.lower, p.upper),
            neutral=p.nominal,
            at_bound=bool(x[j] - lo[j] < 1e-3 or hi[j] - x[j] < 1e-3),
            identifiable_from=ident,
            description=p.description,
        )
    return info


def _compare_failures(
    before: Sequence[Failure], after: Sequence[Failure]
) -> tuple[tuple[str, ...], tuple[str, ...], tuple[str, ...]]:
    """Texts of the failures removed, remaining and introduced (overlap: a shared point, same direction)."""
    removes = tuple(f.text for f in before if not any(g.overlaps(f) for g in after))
    remaining = tuple(f.text for f in before if any(g.overlaps(f) for g in after))
    introduces = tuple(g.text for g in after if not any(g.overlaps(f) for f in before))
    return removes, remaining, introduces


def _starts(
    effect: Effect, target: str, spec: ModelSpec, cand: Problem, base: Baseline, budget: RefitBudget, box: Any
) -> tuple[list[np.ndarray], np.ndarray, np.ndarray]:
    """Warm starts (new parameters neutral; mid-prior) and the LHS box of the extended model."""
    model = base.problem.model
    est = {n: float(10.0**v) for n, v in zip(model.parameter_names, base.fit.x, strict=True)}
    start = effect.start_values(model, spec, target, est, base.typical)
    names = spec.parameter_names
    x0 = np.array([math.log10(est[n]) if n in est else math.log10(start[n]) for n in names])
    plo, phi_ = cand.log10_bounds()
    blo, bhi = start_box(base.problem, base.fit.x, budget.box_log10, box)
    box_lo = np.array([blo[model.parameter_names.index(n)] if n in est else plo[j] for j, n in enumerate(names)])
    box_hi = np.array([bhi[model.parameter_names.index(n)] if n in est else phi_[j] for j, n in enumerate(names)])
    x_mid = x0.copy()
    for j, n in enumerate(names):
        if n not in est:
            x_mid[j] = 0.5 * (plo[j] + phi_[j])
    return [x0, x_mid], box_lo, box_hi


def _evidence(
    base: Baseline, spec: ModelSpec, fit: Fit, diag: Diagnosis, nested: bool, vcand: Problem | None
) -> Evidence:
    model = base.problem.model
    new_params = [p for p in spec.parameters if p.name not in model.parameter_names]
    dp = len(spec.parameters) - len(model.parameters)
    d_obj = fit.phi - base.fit.phi
    lr = max(-d_obj, 0.0) if nested else None
    vd, status = None, "none"
    bval = base.diagnosis.validation
    if vcand is not None and bval is not None and diag.validation is not None:
        vd = float(diag.validation.objective - bval.objective)
        limit = 3.0 * math.sqrt(2.0 * vcand.n_measurements)
        status = "confirmed" if vd < 0 else "contradicted" if vd > limit else "neutral"
    val_change = None
    if diag.validation is not None and bval is not None:
        val_change = diag.validation.nrmse_total - bval.nrmse_total
    return Evidence(
        delta_parameters=dp,
        delta_objective=d_obj,
        lr_statistic=lr,
        lr_p_value=lr_p_value(lr, new_params) if lr is not None else None,
        delta_aic=d_obj + 2.0 * dp,
        delta_bic=d_obj + dp * math.log(base.problem.n_measurements),
        validation=status,
        validation_delta_objective=vd,
        validation_nrmse_change=val_change,
        nrmse_total=diag.nrmse_total,
        nrmse_total_change=diag.nrmse_total - base.diagnosis.nrmse_total,
    )


def _structural_m_id(spec: ModelSpec) -> tuple[np.ndarray | None, tuple[str, ...]]:
    """M_id of the extended model and its outputs; (None, ()) for terms the rank test cannot handle."""
    try:
        ident = structural_identifiability(spec.to_symbolic(), rng=np.random.default_rng(0))
    except Exception:  # a term the rank test cannot handle (e.g. abs/min/max)
        return None, ()
    return ident.m_id, tuple(ident.outputs)


def _notes(nested: bool, d_obj: float, base_phi: float, info: dict[str, NewParameter]) -> tuple[str, ...]:
    notes = []
    if nested and d_obj > 1e-6 * max(1.0, base_phi):
        notes.append("refit ended above the baseline although the effect is nested: the surface is multimodal")
    if not nested:
        notes.append("replacement effect: not nested, compared by information criteria and validation only")
    for n, p in info.items():
        if p.identifiable_from == ():
            notes.append(f"{n} is not structurally identifiable from any single output")
        if p.at_bound:
            notes.append(f"{n} ended at a prior bound ({p.value:.3g} {p.unit})")
    return tuple(notes)


def evaluate_candidate(
    effect: Effect,
    target: str,
    base: Baseline,
    budget: RefitBudget,
    box: tuple[np.ndarray, np.ndarray] | None,
    rng: np.random.Generator,
) -> CandidateEffect:
    """Build ``effect`` on ``target``, refit it (the baseline's box, or ``box``) and weigh it against ``base``."""
    spec = effect.apply(base.problem.model, target)
    cand = problem_for(spec, base.problem)
    vcand = problem_for(spec, base.validation) if base.validation is not None else None
    warm, box_lo, box_hi = _starts(effect, target, spec, cand, base, budget, box)
    fit = refit(cand, warm, box_lo, box_hi, budget, rng)
    nested = effect.is_nested(base.problem.model, spec)
    diag = diagnose(cand, fit.x, validation=vcand)
    evidence = _evidence(base, spec, fit, diag, nested, vcand)
    m_id, outs = _structural_m_id(spec)
    removes, remaining, introduces = _compare_failures(base.diagnosis.all_failures, diag.all_failures)
    info = _new_parameter_info(base.problem.model, cand, fit.x, m_id, outs)
    return CandidateEffect(
        effect=effect.name,
        target=target,
        title=effect.title,
        nested=nested,
        spec=spec,
        fit=fit,
        evidence=evidence,
        new_parameters=info,
        removes=removes,
        remaining=remaining,
        introduces=introduces,
        diagnosis=diag,
        notes=_notes(nested, evidence.delta_objective, base.fit.phi, info),
    )

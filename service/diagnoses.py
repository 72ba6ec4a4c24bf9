"""The JSON of a diagnosis (``GET /diagnostics``, ``igbt diagnose --json``), made once, here.

:func:`improvement_json` turns the core's frozen results (:class:`~igbt_core.discovery.Diagnosis`,
:class:`~igbt_core.discovery.ImprovementResult`) into the body the API stores and serves, with the
keys of ``docs/api.md`` and ``docs/model-improvement.md`` §8 (validated by
``service.diagnosis_schemas.DiagnosticsPublic``). Non-finite numbers become ``null``.
"""

from __future__ import annotations

import math
from dataclasses import fields
from typing import Any

from igbt_core.discovery import (
    CandidateEffect,
    Diagnosis,
    Failure,
    FittedImprovement,
    ImprovementResult,
    InitialEstimate,
    MaxDifference,
    NewParameter,
    RunnerUp,
    SeriesTest,
    ValidationDiagnosis,
)

__all__ = ["diagnosis_json", "improvement_json"]


def _num(v: Any) -> Any:
    """A JSON number: bool/int/str/None unchanged, floats finite or ``None``."""
    if v is None or isinstance(v, bool | int | str):
        return v
    v = float(v)
    return v if math.isfinite(v) else None


def _table(t: dict[str, dict[str, float]]) -> dict[str, dict[str, Any]]:
    return {e: {o: _num(v) for o, v in row.items()} for e, row in t.items()}


def _residuals(res: dict[str, dict[str, list[float]]]) -> dict[str, dict[str, list[Any]]]:
    return {e: {k: [_num(v) for v in vals] for k, vals in tab.items()} for e, tab in res.items()}


def _failure(f: Failure) -> dict[str, Any]:
    return {
        "id": f.key,
        "kind": f.kind,
        "data": f.data,
        "output": f.output,
        "experiments": list(f.experiments),
        "direction": f.direction,
        "mean_residual": _num(f.mean_residual),
        "scan_statistic": _num(f.scan_statistic),
        "threshold": _num(f.threshold),
        "n": f.n,
        "t_start": _num(f.t_start),
        "t_end": _num(f.t_end),
        "region": {k: [_num(a), _num(b)] for k, (a, b) in f.region.items()},
        "condition": f.condition or None,
        "text": f.text,
    }


def _series(s: SeriesTest) -> dict[str, Any]:
    return {f.name: _num(getattr(s, f.name)) for f in fields(s)}


def _validation(v: ValidationDiagnosis | None) -> dict[str, Any] | None:
    if v is None:
        return None
    return {
        "objective": _num(v.objective),
        "objective_adjusted": _num(v.objective_adjusted),
        "n_measurements": v.n_measurements,
        "chi2_p_value": _num(v.chi2_p_value),
        "nrmse": _table(v.nrmse),
        "residuals": _residuals(v.residuals),
        "uncertainty": _uncertainty(v.uncertainty),
    }


def _uncertainty(u: Any) -> dict[str, Any] | None:
    """How the parameter uncertainty entered the validation test (docs/calibration.md)."""
    if u is None:
        return None
    ens, prof = u.ensemble, u.profile
    return {
        "method": u.method, "reason": u.reason, "max_rse": _num(u.max_rse),
        "linear_objective_adjusted": _num(u.linear_objective_adjusted),
        "linear_chi2_p_value": _num(u.linear_chi2_p_value), "linear_failures": u.linear_failures,
        "ensemble": None if ens is None else {"members": ens.members, "failed": ens.failed, "n_eval": ens.n_eval,
                                              "seconds": _num(ens.seconds)},
        "profile": None if prof is None else {
            "parameters": {k: _num(x) for k, x in prof.parameters.items()}, "fit_increase": _num(prof.fit_increase),
            "validation_objective": _num(prof.validation_objective), "n_eval": prof.n_eval,
            "seconds": _num(prof.seconds)},
        "seed": u.seed,
    }


def diagnosis_json(d: Diagnosis) -> dict[str, Any]:
    """The residual diagnostics: goodness of fit, tests, failures (fit, then validation), residuals."""
    return {
        "adequate": d.adequate,
        "summary": d.summary,
        "objective": _num(d.objective),
        "n_measurements": d.n_measurements,
        "n_parameters": d.n_parameters,
        "dof": d.dof,
        "reduced_chi2": _num(d.reduced_chi2),
        "chi2_p_value": _num(d.chi2_p_value),
        "alpha": _num(d.alpha),
        "failures": [_failure(f) for f in d.all_failures],
        "tests": {
            "by_output": {k: _series(v) for k, v in d.by_output.items()},
            "by_series": [_series(s) for s in d.series],
        },
        "residuals": _residuals(d.residuals),
        "nrmse": _table(d.nrmse),
        "nrmse_total": _num(d.nrmse_total),
        "parameters": {k: _num(v) for k, v in d.parameters.items()},
        "validation": _validation(d.validation),
    }


def _new_parameter(p: NewParameter) -> dict[str, Any]:
    return {
        "value": _num(p.value),
        "ci95": [_num(v) for v in p.ci95] if p.ci95 is not None else None,
        "unit": p.unit,
        "prior_bounds": [_num(v) for v in p.prior_bounds],
        "neutral": _num(p.neutral),
        "at_bound": p.at_bound,
        "identifiable_from": list(p.identifiable_from) if p.identifiable_from is not None else None,
        "description": p.description,
    }


def _candidate(c: CandidateEffect) -> dict[str, Any]:
    ev = c.evidence
    return {
        "effect": c.effect,
        "target": c.target,
        "title": c.title,
        "rank": c.rank,
        "significant": c.significant,
        "nested": c.nested,
        "delta_parameters": ev.delta_parameters,
        "objective": _num(c.fit.phi),
        "delta_objective": _num(ev.delta_objective),
        "lr_statistic": _num(ev.lr_statistic),
        "lr_p_value": _num(ev.lr_p_value),
        "delta_aic": _num(ev.delta_aic),
        "delta_bic": _num(ev.delta_bic),
        "validation": ev.validation,
        "validation_delta_objective": _num(ev.validation_delta_objective),
        "validation_nrmse_change": _num(ev.validation_nrmse_change),
        "nrmse_total": _num(ev.nrmse_total),
        "nrmse_total_change": _num(ev.nrmse_total_change),
        "new_parameters": {n: _new_parameter(p) for n, p in c.new_parameters.items()},
        "parameters": {n: _num(10.0**v) for n, v in zip(c.spec.parameter_names, c.fit.x, strict=True)},
        "removes": list(c.removes),
        "remaining": list(c.remaining),
        "introduces": list(c.introduces),
        "adequate_after": c.diagnosis.adequate,
        "n_eval": c.fit.n_eval,
        "seconds": _num(c.fit.seconds),
        "effects": list(c.spec.effects),
        "notes": list(c.notes),
    }


def _difference(m: MaxDifference) -> dict[str, Any]:
    if m.experiment is None:
        return {"max_difference_sigma": _num(m.max_difference_sigma)}
    return {"experiment": m.experiment, "output": m.output, "t": _num(m.t),
            "max_difference_sigma": _num(m.max_difference_sigma)}


def _runner_up(r: RunnerUp | None) -> dict[str, Any] | None:
    if r is None:
        return None
    out: dict[str, Any] = {"effect": r.effect, "target": r.target, "delta_bic": _num(r.delta_bic),
                           "margin_bic": _num(r.margin_bic), "near_equivalent": r.near_equivalent}
    if r.discrimination is not None:
        d = r.discrimination
        out["discrimination"] = {"current": _difference(d.current), "hint": d.hint, "text": d.text}
    return out


def _estimate(e: InitialEstimate) -> dict[str, Any]:
    if e.method == "given":
        return {"method": e.method}
    return {"method": e.method, "objective": _num(e.objective), "n_eval": e.n_eval, "seconds": _num(e.seconds)}


def improvement_json(result: ImprovementResult | FittedImprovement) -> dict[str, Any]:
    """The body of ``GET /diagnostics`` (without the bookkeeping the route adds): the baseline's
    diagnostics plus ``verdict``, ``recommendation``, ``baseline``, ``candidates`` (best first),
    ``runner_up``, ``skipped``, ``seconds`` and ``settings``; ``igbt diagnose`` adds ``estimate``."""
    if isinstance(result, FittedImprovement):
        return improvement_json(result.improvement) | {"estimate": _estimate(result.estimate)}
    d, ranking, budget = result.diagnosis, result.ranking, result.budget
    return diagnosis_json(d) | {
        "verdict": ranking.verdict,
        "recommendation": ranking.recommendation,
        "baseline": {
            "objective": _num(result.baseline.phi),
            "parameters": {k: _num(v) for k, v in d.parameters.items()},
            "nrmse_total": _num(d.nrmse_total),
            "n_eval": result.baseline.n_eval,
        },
        "candidates": [_candidate(c) for c in ranking.candidates],
        "runner_up": _runner_up(ranking.runner_up),
        "skipped": [{"effect": s.effect, "target": s.target, "reason": s.reason} for s in ranking.skipped],
        "seconds": _num(result.seconds),
        "settings": {"n_starts": budget.n_starts, "max_nfev": budget.max_nfev, "box_log10": _num(budget.box_log10)},
    }

"""Estimates at the service edge: the one place a core ``Estimate`` becomes JSON, and back.

:func:`estimate_body` is the body the worker stores and ``GET /estimate`` serves (validated there
against ``schemas.EstimatePublic``); non-finite numbers become ``null``. :func:`prediction_inputs`
reads what ``predict`` needs from a stored body — any body shape ever stored.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict
from typing import Any

import numpy as np

from igbt_core.estimation.estimate import Estimate, ParameterEstimate, Trajectory

__all__ = ["estimate_body", "prediction_inputs", "trajectory_json"]


def _num(v: float | None) -> float | None:
    return float(v) if v is not None and math.isfinite(v) else None


def _nums(values: Iterable[float]) -> list[float | None]:
    return [_num(float(v)) for v in values]


def _pair(p: tuple[float, float] | None) -> list[float | None] | None:
    return None if p is None else _nums(p)


def trajectory_json(traj: Trajectory) -> dict[str, list[float | None]]:
    """``{"t": […], output: […], output_lo: […], output_hi: […], …}``."""
    out: dict[str, list[float | None]] = {"t": _nums(traj.t)}
    for name, band in traj.outputs.items():
        out[name] = _nums(band.y)
        out[name + "_lo"] = _nums(band.lo)
        out[name + "_hi"] = _nums(band.hi)
    return out


def _parameter_json(p: ParameterEstimate) -> dict[str, Any]:
    return {
        "value": _num(p.value),
        "ci95": _pair(p.ci95),
        "ci95_clipped_to_prior": p.ci95_clipped_to_prior,
        "practically_identifiable": p.practically_identifiable,
        "log10_sd": _num(p.log10_sd),
        "prior_bounds": _pair(p.prior_bounds),
        "tightened_bounds": _pair(p.tightened_bounds),
        "identifiable_from": list(p.identifiable_from),
    }


def estimate_body(est: Estimate) -> dict[str, Any]:
    """The JSON body of an estimate (``schemas.EstimatePublic`` without the bookkeeping fields)."""
    cov = est.covariance_log10
    return {
        "status": est.status.value,
        "message": est.message,
        "parameters": {name: _parameter_json(p) for name, p in est.parameters.items()},
        "objective": _num(est.objective),
        "n_measurements": est.n_measurements,
        "degrees_of_freedom": est.degrees_of_freedom,
        "nrmse_total": _num(est.nrmse_total),
        "nrmse_mean": _num(est.nrmse_mean),
        "nrmse": {e: {o: _num(v) for o, v in row.items()} for e, row in est.nrmse.items()},
        "trajectories": {e: trajectory_json(t) for e, t in est.trajectories.items()},
        "covariance_log10": None if cov is None else [_nums(row) for row in cov],
        "m_id": None
        if est.m_id is None
        else {
            "matrix": np.asarray(est.m_id.matrix).astype(int).tolist(),
            "outputs": list(est.m_id.outputs),
            "parameters": list(est.m_id.parameters),
            "assumption": est.m_id.assumption,
        },
        "n_eval": {k: int(v) for k, v in asdict(est.n_eval).items()},
        "starts": est.starts,
        "exploration": None if est.exploration is None else asdict(est.exploration),
        "timings": {k: _num(v) for k, v in est.timings.items()},
        "seed": est.seed,
        "screening_interpolated": est.screening_interpolated,
        "state_rebuilt": None if est.state_rebuilt is None else asdict(est.state_rebuilt),
    }


def prediction_inputs(
    body: Mapping[str, Any], parameter_names: Sequence[str]
) -> tuple[dict[str, float | None], np.ndarray | None]:
    """``({name: value}, covariance (p, p) or None)`` of a stored estimate body (``null`` → NaN)."""
    params = body.get("parameters") or {}
    values = {n: (params.get(n) or {}).get("value") for n in parameter_names}
    raw = body.get("covariance_log10")
    return values, None if raw is None else np.array(raw, dtype=float)

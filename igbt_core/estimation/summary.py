"""Summarising a fit: uncertainty of log10 θ̂, per-parameter estimates, prediction bands, NRMSE.

The covariance, the 95 % intervals, the practical-identifiability rule and the prediction sd all
come from :mod:`igbt_core.identifiability.practical` (the one home of that rule: RSE =
ln(10)·sd(log10 θ̂) < 50 %).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from igbt_core.estimation.estimate import OutputBand, ParameterEstimate, Trajectory
from igbt_core.estimation.metrics import nrmse
from igbt_core.estimation.problem import Measurement, Problem
from igbt_core.estimation.tightening import TightenedBox
from igbt_core.identifiability.practical import (
    Z95,
    ci95_log10,
    covariance,
    fisher_information,
    practically_identifiable,
    prediction_sd,
)
from igbt_core.simulate.batch import prepare, simulate
from igbt_core.simulate.experiment import Experiment

__all__ = [
    "GRID_POINTS",
    "bands",
    "dense_grid",
    "nrmse_sum",
    "nrmse_table",
    "parameter_estimates",
    "prior_only_estimates",
    "trajectory",
    "uncertainty",
]

GRID_POINTS = 121  # dense grid per experiment (screening cache and predicted trajectories)


def dense_grid(experiment: Experiment, points: int = GRID_POINTS) -> np.ndarray:
    """Prediction/screening grid on [t0, t_end] (plus planned output times)."""
    grid = np.linspace(experiment.t0, experiment.t_end, points)
    return np.union1d(grid, np.asarray(experiment.t_out, dtype=float))


def uncertainty(problem: Problem, x: np.ndarray) -> tuple[np.ndarray | None, np.ndarray | None]:
    """Covariance (p, p) of log10 θ̂ — the floored inverse of the Fisher information JᵀJ (σ
    known, ``practical.covariance``) — and the Jacobian J (m, p); ``(None, None)`` if the
    simulation at ``x`` failed or J is not finite."""
    out = problem.residuals_and_jacobian(x)
    if out is None:
        return None, None
    _, J = out
    if not np.all(np.isfinite(J)):
        return None, None
    return covariance(fisher_information(J)), J


def parameter_estimates(
    names: Sequence[str],
    x: np.ndarray,
    cov: np.ndarray | None,
    prior_lower: np.ndarray,
    prior_upper: np.ndarray,
    box: TightenedBox,
) -> dict[str, ParameterEstimate]:
    """One :class:`ParameterEstimate` per parameter at log10 θ̂ = ``x`` (p,).

    The 95 % interval is Wald's in log10 θ, clipped to the prior box (beyond it the linearisation
    says nothing useful). *Practically identifiable* is RSE = ln(10)·sd(log10 θ̂) < 50 %
    (``practical.practically_identifiable``); it replaces the estimate's earlier own rule
    ``sd(log10 θ̂) < 0.2``."""
    log_lo, log_hi = np.log10(prior_lower), np.log10(prior_upper)
    if cov is not None:
        sd = np.sqrt(np.maximum(np.diag(cov), 0.0))
        lo, hi, clipped = ci95_log10(x, sd, log_lo, log_hi)
        ident = practically_identifiable(sd)
    out: dict[str, ParameterEstimate] = {}
    for j, name in enumerate(names):
        has_sd = cov is not None and bool(np.isfinite(sd[j]))
        out[name] = ParameterEstimate(
            name=name,
            value=float(10 ** x[j]),
            ci95=(float(10 ** lo[j]), float(10 ** hi[j])) if has_sd else None,
            ci95_clipped_to_prior=bool(clipped[j]) if has_sd else False,
            practically_identifiable=bool(ident[j]) if has_sd else False,
            log10_sd=float(sd[j]) if has_sd else None,
            prior_bounds=(float(prior_lower[j]), float(prior_upper[j])),
            tightened_bounds=(float(box.lower[j]), float(box.upper[j])),
            identifiable_from=tuple(str(c) for c in box.contributors[j]),
        )
    return out


def prior_only_estimates(
    names: Sequence[str], prior_lower: np.ndarray, prior_upper: np.ndarray
) -> dict[str, ParameterEstimate]:
    """Parameters before any fit: the prior box only."""
    return {
        n: ParameterEstimate(
            name=n,
            value=None,
            ci95=None,
            ci95_clipped_to_prior=False,
            practically_identifiable=None,
            log10_sd=None,
            prior_bounds=(float(lo), float(hi)),
            tightened_bounds=None,
            identifiable_from=(),
        )
        for n, lo, hi in zip(names, prior_lower, prior_upper, strict=True)
    }


def trajectory(
    t: np.ndarray, y: np.ndarray, G: np.ndarray | None, cov: np.ndarray | None, output_names: Sequence[str]
) -> Trajectory:
    """Outputs ``y`` (n, ny) on ``t`` (n,) with 95 % bands from ``G`` = ∂y/∂log10θ (n, ny, p) and
    ``cov`` (delta method, ``practical.prediction_sd``); NaN bands without a covariance."""
    outputs: dict[str, OutputBand] = {}
    for j, name in enumerate(output_names):
        sd = prediction_sd(G[:, j, :], cov) if G is not None and cov is not None else np.full(len(t), np.nan)
        yj = np.asarray(y[:, j], dtype=float)
        outputs[name] = OutputBand(y=yj, lo=yj - Z95 * sd, hi=yj + Z95 * sd)
    return Trajectory(t=np.asarray(t, dtype=float), outputs=outputs)


def bands(
    compiled: Any,
    x: np.ndarray,
    cov: np.ndarray | None,
    experiments: Sequence[Experiment],
    constants: Mapping[str, float],
    grids: Sequence[np.ndarray] | None = None,
) -> dict[str, Trajectory]:
    """Predicted outputs at log10 θ = ``x`` with 95 % bands, per experiment on ``grids`` (default:
    each experiment's :func:`dense_grid`)."""
    grids = [dense_grid(e) for e in experiments] if grids is None else [np.asarray(g, float) for g in grids]
    exps = [e.with_t_out(g.tolist()) for e, g in zip(experiments, grids, strict=True)]
    res = simulate(compiled, 10.0**x, prepare(compiled, exps, constants), sensitivities=cov is not None)
    G = res.dy_log10()[0] if cov is not None else None
    out: dict[str, Trajectory] = {}
    for e, exp in enumerate(exps):
        n = int(res.nout[e])
        out[exp.id] = trajectory(
            grids[e], res.y[0, e, :n, :], G[e, :n] if G is not None else None, cov, res.output_names
        )
    return out


def nrmse_table(
    compiled: Any,
    x: np.ndarray,
    experiments: Sequence[Experiment],
    measurements: Sequence[Measurement],
    constants: Mapping[str, float],
) -> dict[str, dict[str, float]]:
    """NRMSE (eq 23) per experiment and output on the measured points (NaN where undefined)."""
    by: dict[str, list[Measurement]] = {}
    for m in measurements:
        by.setdefault(m.experiment_id, []).append(m)
    exps = [e.with_t_out(sorted({m.t for m in by[e.id]})) for e in experiments if e.id in by]
    if not exps:
        return {}
    res = simulate(compiled, 10.0**x, prepare(compiled, exps, constants))
    table: dict[str, dict[str, float]] = {}
    for e, exp in enumerate(exps):
        times = list(exp.t_out)
        table[exp.id] = {}
        for j, name in enumerate(res.output_names):
            ms = [m for m in by[exp.id] if m.output == name]
            if not ms:
                continue
            idx = [times.index(m.t) for m in ms]
            table[exp.id][name] = float(nrmse(res.y[0, e, idx, j], np.array([m.value for m in ms])))
    return table


def nrmse_sum(table: Mapping[str, Mapping[str, float]]) -> float | None:
    """NRMSE_total: the sum over the table's finite entries; ``None`` when no entry is finite (e.g.
    only the t0 samples, which the given initial state fits exactly: NRMSE needs two points per
    output), never a 0.0 that would read as a perfect fit."""
    values = [v for row in table.values() for v in row.values() if math.isfinite(v)]
    return float(math.fsum(values)) if values else None

"""Nonlinear predictive uncertainty: a parametric-bootstrap ensemble of refits.

Where the parameters are practically non-identifiable (some RSE ≥ 50 %, the rule of
:mod:`igbt_core.identifiability.practical`) the delta method ``J_v C J_vᵀ`` is not to be
trusted: the confidence region is a curved ridge, and predictions can move along it much
further than the tangent at θ̂ says. The ensemble measures that directly:

1. simulate the fit experiments at θ̂ and draw new data ``y*_b = y(θ̂) + σ(y(θ̂))·z_b`` from the
   noise model (a measurement's own σ is kept);
2. refit each data set from θ̂ (:func:`~igbt_core.estimation.refinement.local_refine`, bounds =
   the prior box, at most ``max_nfev`` evaluations) → θ*_b;
3. predict the quantity of interest at every θ*_b (one batched simulation).

Why the parametric bootstrap (and not the screening's elite set or profiles): under a correct
model a validation residual is ``ε_v + (y_v(θ) − y_v(θ̂))/σ``, the noise plus the *sampling
error of the estimator*; the bootstrap estimates exactly that sampling distribution — with the
nonlinearity, the prior bounds and the local solver included — by replaying the estimation on
data from θ̂. An elite set of an LHS screening is neither a sample of that distribution nor of
a posterior (its spread depends on the box and the sample count); profiles give marginal
intervals, not a joint predictive distribution, and need a constrained fit per prediction.
For a model linear in θ the bootstrap's covariance is ``(JᵀJ)⁻¹``, the linear one (tested).

Its limit (measured, ``docs/calibration.md``): the bootstrap replays the estimation around θ̂.
When θ̂ sits far along a curved ridge from the truth, the spread of refits there is not the
distance to the truth, so it halves the false alarms of the linearised validation test on the
case study but does not remove them; the verdict therefore uses the profile test
(:func:`~igbt_core.discovery.innovations.profile_validation`), and the ensemble serves as an
option and for bands (never narrower than the delta method's).

The ensemble's second moment about the prediction at θ̂, ``E[d dᵀ]`` with
``d_b = (y(θ*_b) − y(θ̂))/σ``, is the mean-squared-error matrix (covariance plus squared bias).
It is combined with the linear one by the Loewner maximum (:func:`loewner_max`): the result is
at least as large as either in every direction, so a direction the data do not inform at all
(the floored linear variance, huge) stays unknown even where warm-started refits do not move,
and a direction the tangent underrates gets the ensemble's spread.

Cost: ``members × max_nfev`` sensitivity simulations at most (one per evaluation), plus one
batched state simulation per prediction; randomness from an explicit Generator, the seed is
recorded in :class:`Ensemble`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.linalg import solve_triangular

from igbt_core.estimation.estimate import OutputBand, Trajectory
from igbt_core.estimation.problem import Measurement, Problem
from igbt_core.estimation.refinement import Tracker, local_refine
from igbt_core.estimation.summary import dense_grid
from igbt_core.identifiability.practical import Z95, prediction_sd
from igbt_core.simulate.batch import prepare, simulate
from igbt_core.simulate.experiment import Experiment

__all__ = [
    "MIN_MEMBERS",
    "Ensemble",
    "EnsembleSettings",
    "ensemble_bands",
    "loewner_max",
    "parametric_bootstrap",
    "residual_deviations",
    "second_moment",
]

MIN_MEMBERS = 10  # fewer successful refits than this: the ensemble is not used


@dataclass(frozen=True)
class EnsembleSettings:
    """Budget and seed of a bootstrap ensemble.

    ``members``: bootstrap data sets refitted; ``max_nfev``: evaluations per refit (each one
    sensitivity simulation of the fit experiments); ``tol``: the local solver's tolerance;
    ``max_seconds``: stop starting refits after this wall time (None: no limit).
    """

    members: int = 40
    max_nfev: int = 40
    tol: float = 1e-6
    max_seconds: float | None = 30.0

    def __post_init__(self) -> None:
        if not MIN_MEMBERS <= self.members <= 2000:
            raise ValueError(f"members: must be between {MIN_MEMBERS} and 2000")
        if not 5 <= self.max_nfev <= 1000:
            raise ValueError("max_nfev: must be between 5 and 1000")
        if not (math.isfinite(self.tol) and self.tol > 0):
            raise ValueError("tol: must be a positive number")
        if self.max_seconds is not None and not (math.isfinite(self.max_seconds) and self.max_seconds > 0):
            raise ValueError("max_seconds: must be a positive number or None")

    @property
    def max_evaluations(self) -> int:
        """The cost bound: sensitivity simulations of the fit experiments."""
        return self.members * self.max_nfev


@dataclass(frozen=True, eq=False)
class Ensemble:
    """Refitted parameter sets ``members`` (B, p) in log10 θ around ``x_hat`` (p,), with each
    refit's Φ on its own bootstrap data; ``failed`` refits (simulation failure) are dropped."""

    x_hat: np.ndarray
    members: np.ndarray
    phi: np.ndarray
    failed: int
    n_eval: int
    seconds: float
    seed: int | None

    @property
    def size(self) -> int:
        return int(self.members.shape[0])


def _flat_measurements(problem: Problem) -> list[Measurement]:
    """The fit measurements in the order of ``problem``'s flat residual vector."""
    return [
        m
        for exp in problem.fit_experiments
        for m in sorted(problem.by_experiment[exp.id], key=lambda m: (m.t, m.output))
    ]


def _true_sigma(problem: Problem, flat: Sequence[Measurement], y: np.ndarray) -> np.ndarray:
    """σ of synthetic data at the predicted values (a measurement's own σ is kept)."""
    sigma = np.empty(y.size)
    for j, o in enumerate(problem.output_names):
        idx = np.flatnonzero(problem.o_idx == j)
        if idx.size:
            sigma[idx] = problem.noise.sigma(o, np.abs(y[idx]))
    own = np.array([m.sigma if m.sigma is not None else np.nan for m in flat])
    return np.where(np.isfinite(own), own, sigma)


def _bootstrap_problem(problem: Problem, flat: Sequence[Measurement], values: np.ndarray) -> Problem:
    meas = [Measurement(m.experiment_id, m.t, m.output, float(v), m.sigma) for m, v in zip(flat, values, strict=True)]
    return Problem(problem.model, list(problem.fit_experiments), meas, problem.noise, options=problem.options)


def parametric_bootstrap(
    problem: Problem,
    x_hat: np.ndarray,
    rng: np.random.Generator,
    settings: EnsembleSettings = EnsembleSettings(),
    *,
    seed: int | None = None,
) -> Ensemble:
    """The bootstrap ensemble of refits around ``x_hat`` (log10 θ̂); ``seed`` is only recorded.

    ``ValueError`` if the simulation at ``x_hat`` fails."""
    if not isinstance(rng, np.random.Generator):
        raise TypeError("rng must be a numpy.random.Generator")
    t0 = time.perf_counter()
    x_hat = np.asarray(x_hat, float)
    res = problem.simulate(10.0**x_hat)
    if not res.feasible[0]:
        raise ValueError("the simulation at the estimate failed; no ensemble")
    y_hat = res.y[0][problem.e_idx, problem.t_idx, problem.o_idx]
    flat = _flat_measurements(problem)
    sigma = _true_sigma(problem, flat, y_hat)
    lo, hi = problem.log10_bounds()
    xs, phis, n_eval, failed = [], [], 0, 0
    for _ in range(settings.members):
        if settings.max_seconds is not None and time.perf_counter() - t0 > settings.max_seconds:
            break
        values = y_hat + sigma * rng.standard_normal(y_hat.size)
        tracker = Tracker()
        run = local_refine(
            _bootstrap_problem(problem, flat, values),
            x_hat,
            lo,
            hi,
            tracker,
            max_nfev=settings.max_nfev,
            tol=settings.tol,
        )
        n_eval += tracker.n_eval
        if not math.isfinite(run.phi):
            failed += 1
            continue
        xs.append(np.asarray(run.x, float))
        phis.append(float(run.phi))
    members = np.array(xs, dtype=float).reshape(len(xs), x_hat.size)
    return Ensemble(x_hat, members, np.array(phis), failed, n_eval, time.perf_counter() - t0, seed)


def residual_deviations(validation: Problem, ens: Ensemble) -> np.ndarray:
    """``d_b = (y_v(θ*_b) − y_v(θ̂))/σ_v`` (B', m_val) on ``validation``'s measurements; members
    whose validation simulation fails are left out (B' ≤ B)."""
    theta = 10.0 ** np.vstack([ens.x_hat[None, :], ens.members])
    res = validation.simulate(theta)
    r = validation.residuals_from(res.y)
    if not res.feasible[0]:
        raise ValueError("the validation simulation at the estimate failed")
    ok = res.feasible[1:] & np.all(np.isfinite(r[1:]), axis=1)
    return np.asarray(r[0][None, :] - r[1:][ok])


def second_moment(d: np.ndarray) -> np.ndarray:
    """``E[d dᵀ]`` (m, m) over the rows of ``d`` (B, m): covariance plus the squared mean."""
    d = np.asarray(d, float)
    return np.asarray(d.T @ d / max(d.shape[0], 1))


def loewner_max(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """An upper bound of two covariance matrices: ``M ⪰ a``, ``M ⪰ b``, equal to ``a`` where ``b``
    is smaller and to ``b`` where larger, direction by direction in ``a``'s metric.

    With ``a = LLᵀ`` (positive definite) and ``L⁻¹ b L⁻ᵀ = U diag(k) Uᵀ``:
    ``M = L U diag(max(k, 1)) Uᵀ Lᵀ``. Commuting matrices give the elementwise maximum of
    their eigenvalues."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    L = np.linalg.cholesky(a)
    w = solve_triangular(L, b, lower=True)
    k_mat = solve_triangular(L, w.T, lower=True)
    k, U = np.linalg.eigh(0.5 * (k_mat + k_mat.T))
    LU = L @ U
    out = (LU * np.maximum(k, 1.0)) @ LU.T
    return np.asarray(0.5 * (out + out.T))


def ensemble_bands(
    compiled: Any,
    ens: Ensemble,
    experiments: Sequence[Experiment],
    constants: Mapping[str, float],
    grids: Sequence[np.ndarray] | None = None,
    *,
    linear_cov: np.ndarray | None = None,
) -> dict[str, Trajectory]:
    """Predicted outputs at θ̂ with 95 % bands ``y(θ̂) ± z·sd`` per experiment on ``grids`` (default
    :func:`~igbt_core.estimation.summary.dense_grid`), sd the ensemble's root-mean-square
    deviation from y(θ̂); with ``linear_cov`` the larger of it and the delta method's sd
    (pointwise). The same shape as :func:`igbt_core.estimation.summary.bands`."""
    grids = [dense_grid(e) for e in experiments] if grids is None else [np.asarray(g, float) for g in grids]
    exps = [e.with_t_out(g.tolist()) for e, g in zip(experiments, grids, strict=True)]
    theta = 10.0 ** np.vstack([ens.x_hat[None, :], ens.members])
    res = simulate(compiled, theta, prepare(compiled, exps, constants))
    G = None
    if linear_cov is not None:
        lin = simulate(compiled, theta[:1], prepare(compiled, exps, constants), sensitivities=True)
        G = lin.dy_log10()[0]
    ok = np.all(res.ok[1:], axis=1)
    out: dict[str, Trajectory] = {}
    for e, exp in enumerate(exps):
        n = int(res.nout[e])
        y_hat = res.y[0, e, :n, :]
        dev = res.y[1:, e, :n, :][ok] - y_hat[None]
        sd = np.sqrt(np.mean(dev**2, axis=0)) if dev.shape[0] else np.full(y_hat.shape, np.nan)
        outputs = {}
        for j, name in enumerate(res.output_names):
            sdj = sd[:, j]
            if G is not None and linear_cov is not None:
                sdj = np.fmax(sdj, prediction_sd(G[e, :n, j, :], linear_cov))
            outputs[name] = OutputBand(y=y_hat[:, j], lo=y_hat[:, j] - Z95 * sdj, hi=y_hat[:, j] + Z95 * sdj)
        out[exp.id] = Trajectory(t=grids[e], outputs=outputs)
    return out

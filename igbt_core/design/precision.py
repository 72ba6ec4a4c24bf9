"""Precision objective: D-, A-, E- or Ds-optimal designs on ``F_total = F_existing + F_new``.

``F_new`` of a design comes from the forward sensitivities at the current estimate, weighted by
σ of the noise model at the predicted values (eq 20): rows ``∂y/∂log10θ / σ``, ``F = JᵀJ``
(:func:`~igbt_core.identifiability.practical.fisher_information`). The robust option averages
the criterion over parameter samples (drawn from the estimate's covariance, or given, e.g. the
elite set), each with its own ``F_existing``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from igbt_core.design.constraints import Constraints
from igbt_core.design.criteria import check_criterion, information_value, score
from igbt_core.design.errors import NO_SAMPLES, NOT_FINITE, OK, DesignError
from igbt_core.design.evaluate import (
    Evaluation,
    added_initial_states,
    feasibility,
    noise_sd,
    point_rows,
    run_designs,
    simulation_times,
)
from igbt_core.design.result import ParameterCI, PrecisionReport
from igbt_core.design.sampling import candidate_grid, exchange, greedy, information_scorer
from igbt_core.design.space import DesignPoint, DesignSpace
from igbt_core.estimation.noise import NoiseModel
from igbt_core.estimation.problem import Problem
from igbt_core.identifiability.practical import (
    ci95_log10,
    covariance,
    fisher_information,
    practically_identifiable,
    relative_standard_error,
)
from igbt_core.models.spec import ModelSpec
from igbt_core.simulate.batch import SimOptions
from igbt_core.simulate.experiment import Experiment

__all__ = ["PrecisionObjective", "existing_information", "precision_objective"]


@dataclass(frozen=True)
class PrecisionObjective:
    """Precision of ``model``'s parameters at the estimate ``x_log10`` (p,).

    ``fim_existing`` (K, p, p): information of the data so far at each parameter sample
    ``samples`` (K, p) log10 (K = 1, the estimate itself, unless robust). ``parameters``: Ds's
    parameters of interest. ``lower``/``upper``: prior bounds (log10) for the CIs.
    """

    model: ModelSpec
    x_log10: np.ndarray
    samples: np.ndarray
    fim_existing: np.ndarray
    noise: NoiseModel
    lower: np.ndarray
    upper: np.ndarray
    criterion: str = "D"
    parameters: tuple[str, ...] = ()

    name = "precision"

    def __post_init__(self) -> None:
        object.__setattr__(
            self, "_subset", check_criterion(self.criterion, self.model.parameter_names, self.parameters)
        )

    @property
    def subset(self) -> tuple[int, ...]:
        return self._subset  # type: ignore[attr-defined,no-any-return]

    @property
    def models(self) -> tuple[ModelSpec, ...]:
        return (self.model,)

    @property
    def estimates(self) -> tuple[np.ndarray, ...]:
        return (self.x_log10,)

    # ------------------------------------------------------------------ candidates of a generation
    def evaluate(
        self,
        space: DesignSpace,
        constraints: Constraints,
        experiments: Sequence[Experiment],
        totals: Mapping[str, np.ndarray],
        *,
        polish: int = 0,
        options: SimOptions | None = None,
    ) -> Evaluation:
        """Simulate, check and choose the sampling times of S designs (exchange passes if ``polish``)."""
        times = simulation_times(space)
        added = added_initial_states(self.model, space.template)
        run = run_designs(
            self.model, self.samples, experiments, times, sensitivities=True, added=added, options=options
        )
        status, viol = feasibility([run], constraints, totals)
        active = status == OK
        S, K = len(experiments), self.samples.shape[0]
        sampled = [run.output_names.index(o) for o in space.sampling.outputs]
        grid = candidate_grid(
            times,
            space.candidate_times,
            sampled,
            space.sampling.shared,
            space.sampling.count,
            space.sampling.min_spacing,
        )
        Gw = np.nan_to_num(run.G / noise_sd(self.noise, run.y, run.output_names)[..., None])  # (K, S, T, ny, p)
        B = np.swapaxes(grid.rows(Gw), 0, 1)  # (S, K, J, r, p)
        F0 = np.broadcast_to(self.fim_existing, (S, K, *self.fim_existing.shape[1:])).copy()
        state, scores, update = information_scorer(F0, B, self.criterion, self.subset)
        chosen, state, _, complete = greedy(grid, state, scores, update, active)
        if polish and S == 1 and active[0]:
            chosen, state, _ = exchange(grid, state, scores, update, chosen, max_passes=polish)
        F = np.asarray(state)
        status[active & ~complete] = NO_SAMPLES
        value = np.full(S, np.nan)
        for s in np.flatnonzero(status == OK):
            value[s] = float(np.mean([information_value(F[s, k], self.criterion, self.subset) for k in range(K)]))
        status[(status == OK) & ~np.isfinite(value)] = NOT_FINITE
        samples = tuple(grid.samples(chosen[s], run.output_names) for s in range(S))
        return Evaluation(value, np.where(status == OK, score(value, self.criterion), np.nan), status, viol, samples)

    # ------------------------------------------------------------------ a given design
    def design_information(self, point: DesignPoint, theta_log10: np.ndarray) -> np.ndarray | None:
        """``F_new`` (K, p, p) of a design with fixed sampling times at ``theta_log10`` (K, p) (None if it fails)."""
        times = np.union1d(point.sample_times(), [point.experiment.t_end])
        added = added_initial_states(self.model, point.experiment)
        run = run_designs(self.model, theta_log10, [point.experiment], times, sensitivities=True, added=added)
        if not run.ok.all():
            return None
        ti, oi = point_rows(point, times, run.output_names)
        G = run.G[:, 0, ti, oi, :]  # (K, m, p)
        y = run.y[:, 0, ti, oi]  # (K, m)
        sd = np.stack([self.noise.sigma(run.output_names[o], y[:, i]) for i, o in enumerate(oi)], axis=1)
        J = G / sd[..., None]
        return np.stack([fisher_information(J[k]) for k in range(J.shape[0])])

    def evaluate_point(self, point: DesignPoint) -> float:
        """The criterion's value for a design with fixed sampling times (NaN if it cannot be simulated)."""
        F_new = self.design_information(point, self.samples)
        if F_new is None:
            return float("nan")
        F = self.fim_existing + F_new
        return float(np.mean([information_value(F[k], self.criterion, self.subset) for k in range(F.shape[0])]))

    def report(self, point: DesignPoint) -> PrecisionReport:
        """Expected CIs at the estimate, before and after the design (first-order, practical.py)."""
        F_before = existing_at_estimate(self)
        F_new = self.design_information(point, self.x_log10[None, :])
        after = F_before + (F_new[0] if F_new is not None else np.nan)
        return PrecisionReport(self._cis(F_before), self._cis(after))

    def _cis(self, F: np.ndarray) -> tuple[ParameterCI, ...]:
        if not np.all(np.isfinite(F)):
            return ()
        sd = np.sqrt(np.maximum(np.diag(covariance(F)), 0.0))
        lo, hi, _ = ci95_log10(self.x_log10, sd, self.lower, self.upper)
        rse = relative_standard_error(sd)
        ident = practically_identifiable(sd)
        return tuple(
            ParameterCI(
                n, float(10 ** self.x_log10[j]), float(10 ** lo[j]), float(10 ** hi[j]), float(rse[j]), bool(ident[j])
            )
            for j, n in enumerate(self.model.parameter_names)
        )


def existing_at_estimate(obj: PrecisionObjective) -> np.ndarray:
    """``F_existing`` at the estimate itself (the first sample is the estimate, see :func:`precision_objective`)."""
    return np.asarray(obj.fim_existing[0])


def existing_information(problem: Problem, x_log10: np.ndarray) -> np.ndarray | None:
    """``F = JᵀJ`` of the data so far at ``x_log10`` (None if the simulation fails)."""
    out = problem.residuals_and_jacobian(np.asarray(x_log10, float))
    if out is None or not np.all(np.isfinite(out[1])):
        return None
    return fisher_information(out[1])


def precision_objective(
    problem: Problem,
    x_log10: np.ndarray,
    *,
    criterion: str = "D",
    parameters: Sequence[str] = (),
    robust: int = 0,
    samples: np.ndarray | None = None,
    rng: np.random.Generator | None = None,
) -> PrecisionObjective:
    """The precision objective of ``problem``'s model at the estimate ``x_log10``.

    ``robust > 0`` draws that many parameter samples from N(x̂, C) (C the covariance of the
    estimate, clipped to the prior box; ``rng`` required); ``samples`` (K, p) log10 gives them
    instead (e.g. the elite set). The estimate itself is always the first sample. Samples whose
    simulation of the existing experiments fails are dropped.
    """
    x = np.asarray(x_log10, float)
    lo, hi = problem.log10_bounds()
    F0 = existing_information(problem, x)
    if F0 is None:
        raise DesignError("the model cannot be simulated at the estimate", field="estimate")
    draws = _draw_samples(x, F0, lo, hi, robust, samples, rng)
    thetas, fims = [x], [F0]
    for s in draws:
        F = existing_information(problem, s)
        if F is not None:
            thetas.append(s)
            fims.append(F)
    return PrecisionObjective(
        model=problem.model,
        x_log10=x,
        samples=np.array(thetas),
        fim_existing=np.array(fims),
        noise=problem.noise,
        lower=lo,
        upper=hi,
        criterion=criterion,
        parameters=tuple(parameters),
    )


def _draw_samples(
    x: np.ndarray,
    F0: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    robust: int,
    samples: np.ndarray | None,
    rng: np.random.Generator | None,
) -> np.ndarray:
    if samples is not None:
        S = np.atleast_2d(np.asarray(samples, float))
        if S.shape[1] != x.size:
            raise DesignError(f"samples need {x.size} columns (log10 parameters)", field="samples")
        return np.clip(S, lo, hi)
    if robust <= 0:
        return np.empty((0, x.size))
    if not isinstance(rng, np.random.Generator):
        raise TypeError("rng must be a numpy.random.Generator for robust designs")
    C = covariance(F0)
    lam, V = np.linalg.eigh(C)
    L = V * np.sqrt(np.maximum(lam, 0.0))
    return np.clip(x + rng.standard_normal((robust, x.size)) @ L.T, lo, hi)

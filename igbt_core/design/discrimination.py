"""Discrimination objective: the Buzzi-Ferraris criterion between rival models (see criteria.py).

Each rival is a model with its fitted log10 θ̂ and the covariance of that estimate. The covariance
is the floored inverse of ``F_existing + F_prior`` (practical.py), where ``F_prior = diag(1/w²)``
is a weak stand-in for the flat prior box (width w decades, one sd = the whole box): a direction
the data do not inform is as uncertain as the box allows, not infinitely so.

The linearised criterion screens candidates cheaply, but it can be overconfident where the rivals
are extrapolated with practically non-identifiable parameters (measured in the closed loop: a
predicted ΔBIC of thousands, an achieved one of 2–8). So the final choice among the best
candidates and the reported expected ΔBIC come from the rivals' *agreement gap*
(:mod:`~igbt_core.design.agreement`): both refitted jointly to agree on the design while still
fitting the data so far.
With several rivals the criterion is the smallest pairwise ``T`` (``aggregate="min"``: the design
must separate every pair) or their sum (``"sum"``, the original multi-model form).

``criterion="ensemble"`` (:meth:`DiscriminationObjective.with_ensemble`) searches instead on the
agreement gap restricted to a few plausible parameter sets per rival (:mod:`~igbt_core.design.ensemble`);
the report's ``separation_sigma`` stays the Buzzi-Ferraris one.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from igbt_core.design.agreement import agreement_gap
from igbt_core.design.constraints import Constraints
from igbt_core.design.criteria import expected_delta_phi, prior_information, separation
from igbt_core.design.ensemble import (
    EnsembleSettings,
    MemberRows,
    RivalEnsemble,
    ensemble_scorer,
    ensemble_value,
    member_rows,
    rival_ensemble,
)
from igbt_core.design.errors import NO_SAMPLES, NOT_FINITE, OK, DesignError
from igbt_core.design.evaluate import (
    Evaluation,
    ModelRun,
    added_initial_states,
    feasibility,
    noise_sd,
    point_rows,
    run_designs,
    simulation_times,
)
from igbt_core.design.result import BicOutlook, DiscriminationReport, PartMost, RivalPrediction
from igbt_core.design.sampling import CandidateGrid, PairRows, candidate_grid, discrimination_scorer, exchange, greedy
from igbt_core.design.space import DesignPoint, DesignSpace
from igbt_core.estimation.noise import NoiseModel
from igbt_core.estimation.problem import Problem
from igbt_core.identifiability.practical import covariance, fisher_information, prediction_sd
from igbt_core.models.spec import ModelSpec
from igbt_core.simulate.batch import SimOptions
from igbt_core.simulate.experiment import Experiment

__all__ = ["DiscriminationObjective", "Rival", "discrimination_objective", "rival"]

DENSE_POINTS = 121


@dataclass(frozen=True)
class Rival:
    """A rival model: its spec, fitted log10 θ̂ (p,), the estimate's covariance (p, p) (prior box
    information included), Φ on the data so far and the number of those measurements."""

    label: str
    model: ModelSpec
    x_log10: np.ndarray
    covariance: np.ndarray
    objective: float
    n_measurements: int
    problem: Problem | None = field(default=None, repr=False, compare=False)  # the data so far, for refits

    @property
    def factor(self) -> np.ndarray:
        """``L`` (p, p) with ``L Lᵀ = covariance``."""
        lam, V = np.linalg.eigh(self.covariance)
        return np.asarray(V * np.sqrt(np.maximum(lam, 0.0)))

    @property
    def bic(self) -> float:
        return float(self.objective + len(self.x_log10) * math.log(max(self.n_measurements, 1)))


def rival(label: str, problem: Problem, x_log10: np.ndarray) -> Rival:
    """A :class:`Rival` from its own problem (its model on the shared data) and estimate."""
    x = np.asarray(x_log10, float)
    out = problem.residuals_and_jacobian(x)
    if out is None or not np.all(np.isfinite(out[1])):
        raise DesignError(f"rival {label!r} cannot be simulated at its estimate", field="rivals")
    r, J = out
    lo, hi = problem.log10_bounds()
    C = covariance(fisher_information(J) + prior_information(lo, hi))
    return Rival(label, problem.model, x, C, float(r @ r), problem.n_measurements, problem)


@dataclass(frozen=True)
class DiscriminationObjective:
    """Tell ``rivals`` (≥ 2) apart under measurement noise ``noise``; with ``ensemble`` (one per
    rival, :meth:`with_ensemble`) the search criterion is the ensemble one (``criterion`` "ensemble")."""

    rivals: tuple[Rival, ...]
    noise: NoiseModel
    aggregate: str = "min"
    ensemble: tuple[RivalEnsemble, ...] = ()
    ensemble_settings: EnsembleSettings = EnsembleSettings()

    name = "discrimination"

    @property
    def criterion(self) -> str:
        return "ensemble" if self.ensemble else "BF"

    @property
    def ensemble_linear(self) -> bool:
        return self.ensemble_settings.linear

    def with_ensemble(
        self, rng: np.random.Generator, settings: EnsembleSettings | None = None
    ) -> DiscriminationObjective:
        """The same rivals judged by the ensemble criterion: members built once per rival from its
        problem (:func:`~igbt_core.design.ensemble.rival_ensemble`, ``rng`` for the random directions)."""
        settings = settings or EnsembleSettings()
        if not self.can_refit:
            raise DesignError("the ensemble criterion needs every rival's problem", field="rivals")
        members = tuple(rival_ensemble(r.problem, r.x_log10, rng, settings) for r in self.rivals)  # type: ignore[arg-type]
        return replace(self, ensemble=members, ensemble_settings=settings)

    def __post_init__(self) -> None:
        if len(self.rivals) < 2:
            raise DesignError("discrimination needs at least two rivals", field="rivals")
        labels = [r.label for r in self.rivals]
        if len(set(labels)) != len(labels):
            raise DesignError("rival labels must be unique", field="rivals")
        if self.aggregate not in ("min", "sum"):
            raise DesignError("must be 'min' or 'sum'", field="aggregate")
        if self.ensemble and [e.x.shape[1] for e in self.ensemble] != [len(r.x_log10) for r in self.rivals]:
            raise DesignError("one ensemble per rival, with its parameters", field="ensemble")

    @property
    def models(self) -> tuple[ModelSpec, ...]:
        return tuple(r.model for r in self.rivals)

    @property
    def estimates(self) -> tuple[np.ndarray, ...]:
        return tuple(r.x_log10 for r in self.rivals)

    @property
    def pairs(self) -> list[tuple[int, int]]:
        return list(itertools.combinations(range(len(self.rivals)), 2))

    def _runs(
        self,
        experiments: Sequence[Experiment],
        times: np.ndarray,
        template: Experiment,
        options: SimOptions | None = None,
        sensitivities: bool = True,
    ) -> list[ModelRun]:
        return [
            run_designs(
                r.model,
                r.x_log10[None, :],
                experiments,
                times,
                sensitivities=sensitivities,
                added=added_initial_states(r.model, template),
                options=options,
            )
            for r in self.rivals
        ]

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
        """Simulate every rival on S designs, check them and choose the sampling times."""
        times = simulation_times(space)
        linear = not self.ensemble or self.ensemble_linear
        runs = self._runs(experiments, times, space.template, options, sensitivities=linear)
        status, viol = feasibility(runs, constraints, totals)
        active = status == OK
        S = len(experiments)
        names = runs[0].output_names
        sampled = [names.index(o) for o in space.sampling.outputs]
        grid = candidate_grid(
            times,
            space.candidate_times,
            sampled,
            space.sampling.shared,
            space.sampling.count,
            space.sampling.min_spacing,
        )
        if self.ensemble:
            members = self._member_runs(experiments, times, space.template, options)
            state, scores, update = ensemble_scorer(self._member_blocks(runs, members, grid.rows), self.aggregate)
        else:
            state, scores, update = self._bf_scorer(runs, grid, names)
        chosen, state, _, complete = greedy(grid, state, scores, update, active)
        if polish and S == 1 and active[0]:
            chosen, state, _ = exchange(grid, state, scores, update, chosen, max_passes=polish)
        status[active & ~complete] = NO_SAMPLES
        if self.ensemble:
            value = np.where(status == OK, ensemble_value(state, self.aggregate), np.nan)
        else:
            value = self._bf_values(runs, grid, chosen, status == OK, names)
        status[(status == OK) & ~np.isfinite(value)] = NOT_FINITE
        samples = tuple(grid.samples(chosen[s], names) for s in range(S))
        return Evaluation(value, np.where(status == OK, value, np.nan), status, viol, samples)

    def _bf_values(
        self, runs: list[ModelRun], grid: CandidateGrid, chosen: np.ndarray, ok: np.ndarray, names: Sequence[str]
    ) -> np.ndarray:
        """The exact T (S,) on the chosen rows of the designs with ``ok`` (NaN elsewhere)."""
        value = np.full(ok.size, np.nan)
        for s in np.flatnonzero(ok):
            js = chosen[s][chosen[s] >= 0]
            ti = np.repeat(grid.t_index[js], grid.out_index.shape[1])
            oi = grid.out_index[js].ravel()
            value[s] = self._value(
                [run.y[0, s, ti, oi] for run in runs], [run.G[0, s, ti, oi] for run in runs], oi, names
            )
        return value

    def _bf_scorer(self, runs: list[ModelRun], grid: CandidateGrid, names: Sequence[str]):  # type: ignore[no-untyped-def]
        pair_rows = [
            self._pair_rows(
                grid.rows(runs[i].y)[0],
                grid.rows(runs[j].y)[0],
                grid.rows(runs[i].G)[0],
                grid.rows(runs[j].G)[0],
                i,
                j,
                names,
                grid.out_index,
            )
            for i, j in self.pairs
        ]
        return discrimination_scorer(pair_rows, self.aggregate)

    # ------------------------------------------------------------------ the ensemble criterion
    def _member_runs(
        self, experiments: Sequence[Experiment], times: np.ndarray, template: Experiment, options: SimOptions | None
    ) -> list[tuple[np.ndarray, np.ndarray] | None]:
        """Outputs (K − 1, S, T, ny) and ok (K − 1, S) of every rival's members beyond the estimate."""
        out: list[tuple[np.ndarray, np.ndarray] | None] = []
        for r, ens in zip(self.rivals, self.ensemble, strict=True):
            if ens.size < 2:
                out.append(None)
                continue
            run = run_designs(
                r.model, ens.x[1:], experiments, times, sensitivities=False,
                added=added_initial_states(r.model, template), options=options,
            )
            out.append((run.y, run.ok))
        return out

    def _member_blocks(
        self,
        runs: list[ModelRun],
        members: list[tuple[np.ndarray, np.ndarray] | None],
        select: Callable[[np.ndarray], np.ndarray],
    ) -> list[MemberRows]:
        """MemberRows of every rival pair; ``select`` maps (K, S, T, ny, …) to the rows (K, S, J, r, …)."""
        ys, oks = [], []
        for run, extra in zip(runs, members, strict=True):
            y, ok = run.y[:1], run.ok[:1]
            if extra is not None:
                y, ok = np.concatenate([y, extra[0]]), np.concatenate([ok, extra[1]])
            ys.append(select(y))
            oks.append(ok)
        names = runs[0].output_names
        blocks = []
        for i, j in self.pairs:
            sd = select(noise_sd(self.noise, 0.5 * (runs[i].y[:1] + runs[j].y[:1]), names))[0]
            U = None
            if self.ensemble_linear:
                U = np.concatenate(
                    [select(runs[i].G)[0] @ self.rivals[i].factor, select(runs[j].G)[0] @ self.rivals[j].factor],
                    axis=-1,
                )
            blocks.append(member_rows(ys[i], ys[j], oks[i], oks[j], self.ensemble[i], self.ensemble[j], sd, U))
        return blocks

    def _ensemble_point_value(self, point: DesignPoint) -> float:
        e = point.experiment
        times = np.union1d(point.sample_times(), [e.t_end])
        runs = self._runs([e], times, e, sensitivities=self.ensemble_linear)
        if not all(run.ok.all() for run in runs):
            return math.nan
        ti, oi = point_rows(point, times, runs[0].output_names)
        members = self._member_runs([e], times, e, None)
        blocks = self._member_blocks(runs, members, lambda a: a[:, :, ti, oi][:, :, None])
        state, _, update = ensemble_scorer(blocks, self.aggregate)
        state = update(state, np.array([0]), np.array([0]), 1.0)
        return float(ensemble_value(state, self.aggregate)[0])

    def _pair_rows(
        self,
        yi: np.ndarray,
        yj: np.ndarray,
        Gi: np.ndarray,
        Gj: np.ndarray,
        i: int,
        j: int,
        names: Sequence[str],
        out_index: np.ndarray,
    ) -> PairRows:
        """Rows (S, J, r) of the pair (i, j): differences, 2σ² at the mean prediction, U = [G_i L_i, G_j L_j]."""
        sd = np.empty_like(yi)
        mean = 0.5 * (yi + yj)
        for col in range(out_index.shape[1]):
            for o in np.unique(out_index[:, col]):
                m = out_index[:, col] == o
                sd[:, m, col] = self.noise.sigma(names[int(o)], mean[:, m, col])
        U = np.concatenate([Gi @ self.rivals[i].factor, Gj @ self.rivals[j].factor], axis=-1)
        bad = ~np.isfinite(yi - yj) | ~np.isfinite(sd) | (sd <= 0)
        return PairRows(
            d=np.where(bad, 0.0, yi - yj),
            D=np.where(bad, 1.0, 2.0 * sd**2),
            U=np.where(bad[..., None], 0.0, np.nan_to_num(U)),
        )

    def _value(self, ys: list[np.ndarray], Gs: list[np.ndarray], oi: np.ndarray, names: Sequence[str]) -> float:
        """The aggregated Buzzi-Ferraris T over pairs on the rows (m,) given (exact, dense)."""
        Ts = [self._pair_T(ys, Gs, oi, names, i, j) for i, j in self.pairs]
        return float(min(Ts) if self.aggregate == "min" else sum(Ts))

    def _pair_T(self, ys, Gs, oi, names, i: int, j: int) -> float:  # type: ignore[no-untyped-def]
        var = self._noise_var(0.5 * (ys[i] + ys[j]), oi, names)
        S_i = Gs[i] @ self.rivals[i].covariance @ Gs[i].T
        S_j = Gs[j] @ self.rivals[j].covariance @ Gs[j].T
        return separation(ys[i] - ys[j], var, S_i, S_j)

    def _noise_var(self, y: np.ndarray, oi: np.ndarray, names: Sequence[str]) -> np.ndarray:
        return np.array(
            [float(self.noise.sigma(names[int(o)], np.array([v]))[0]) ** 2 for v, o in zip(y, oi, strict=True)]
        )

    # ------------------------------------------------------------------ a given design
    def _point_rows(self, point: DesignPoint) -> tuple[list[np.ndarray], list[np.ndarray], np.ndarray, tuple] | None:
        times = np.union1d(point.sample_times(), [point.experiment.t_end])
        runs = self._runs([point.experiment], times, point.experiment)
        if not all(run.ok.all() for run in runs):
            return None
        ti, oi = point_rows(point, times, runs[0].output_names)
        return [run.y[0, 0, ti, oi] for run in runs], [run.G[0, 0, ti, oi] for run in runs], oi, runs[0].output_names

    def evaluate_point(self, point: DesignPoint) -> float:
        """The criterion (T, or the ensemble one) for a design with fixed sampling times (NaN if a
        rival cannot be simulated)."""
        if self.ensemble:
            return self._ensemble_point_value(point)
        rows = self._point_rows(point)
        if rows is None:
            return math.nan
        return self._value(*rows)

    def report(
        self,
        point: DesignPoint,
        baseline_value: float,
        outlook: tuple[BicOutlook, ...] | None = None,
        baseline_outlook: tuple[BicOutlook, ...] = (),
    ) -> DiscriminationReport:
        """Separation per pair, where the rivals part most, the ΔBIC outlook and dense predictions with bands."""
        rows = self._point_rows(point)
        if rows is None:
            raise DesignError("a rival cannot be simulated on the design", field="design")
        ys, Gs, oi, names = rows
        pairs = tuple(
            (self.rivals[i].label, self.rivals[j].label, math.sqrt(max(self._pair_T(ys, Gs, oi, names, i, j), 0.0)))
            for i, j in self.pairs
        )
        predictions, dense = self._predictions(point)
        part = tuple(self._part_most(dense, i, j) for i, j in self.pairs)
        linear = tuple(b for i, j in self.pairs for b in self._outlook(ys, Gs, oi, names, i, j))
        if outlook is None:
            outlook = self.refit_outlook(point, linear)
        value = self._value(ys, Gs, oi, names)
        return DiscriminationReport(
            rivals=tuple(r.label for r in self.rivals),
            separation_sigma=math.sqrt(max(value, 0.0)),
            robust_separation_sigma=_robust_sigma(outlook),
            baseline_robust_separation_sigma=_robust_sigma(baseline_outlook),
            baseline_separation_sigma=(
                math.sqrt(max(baseline_value, 0.0)) if math.isfinite(baseline_value) else math.nan
            ),
            pairs=pairs,
            part_most=part,
            expected_delta_bic=outlook,
            predictions=predictions,
        )

    def _predictions(self, point: DesignPoint) -> tuple[tuple[RivalPrediction, ...], list[ModelRun]]:
        e = point.experiment
        times = np.union1d(np.linspace(e.t0, e.t_end, DENSE_POINTS)[1:], point.sample_times())
        runs = self._runs([e], times, e)
        out = []
        for r, run in zip(self.rivals, runs, strict=True):
            sd = prediction_sd(run.G[0, 0], r.covariance)  # (T, ny)
            mean = {o: run.y[0, 0, :, k] for k, o in enumerate(run.output_names) if o in self.noise.outputs}
            out.append(RivalPrediction(r.label, times, mean, {o: sd[:, run.output_names.index(o)] for o in mean}))
        return tuple(out), runs

    def _part_most(self, runs: list[ModelRun], i: int, j: int) -> PartMost:
        best = PartMost((self.rivals[i].label, self.rivals[j].label), "", math.nan, 0.0)
        for k, o in enumerate(runs[i].output_names):
            if o not in self.noise.outputs:
                continue
            yi, yj = runs[i].y[0, 0, :, k], runs[j].y[0, 0, :, k]
            si = prediction_sd(runs[i].G[0, 0, :, k], self.rivals[i].covariance)
            sj = prediction_sd(runs[j].G[0, 0, :, k], self.rivals[j].covariance)
            sig = self.noise.sigma(o, 0.5 * (yi + yj))
            z = np.abs(yi - yj) / np.sqrt(2 * sig**2 + si**2 + sj**2)
            if np.all(~np.isfinite(z)):
                continue
            t = int(np.nanargmax(z))
            if z[t] > best.sigma:
                noise_only = abs(yi[t] - yj[t]) / sig[t]
                best = PartMost(best.rivals, o, float(runs[i].times[t]), float(z[t]), float(noise_only))
        return best

    def _outlook(self, ys, Gs, oi, names, i: int, j: int) -> list[BicOutlook]:  # type: ignore[no-untyped-def]
        """ΔBIC(rival − true) now and expected after the design, for each rival taken as the true one."""
        var = self._noise_var(0.5 * (ys[i] + ys[j]), oi, names)
        S_i = Gs[i] @ self.rivals[i].covariance @ Gs[i].T
        S_j = Gs[j] @ self.rivals[j].covariance @ Gs[j].T
        gain = expected_delta_phi(ys[i] - ys[j], var, S_i, S_j)
        out = []
        m_new = len(oi)
        for t, r in ((i, j), (j, i)):
            true, riv = self.rivals[t], self.rivals[r]
            m = true.n_measurements
            dp = len(riv.x_log10) - len(true.x_log10)
            now = riv.bic - true.bic
            penalty = dp * (math.log(m + m_new) - math.log(max(m, 1)))
            out.append(BicOutlook(true.label, riv.label, now, now + gain + penalty, now + gain + penalty))
        return out

    @property
    def can_refit(self) -> bool:
        return all(r.problem is not None for r in self.rivals)

    def refit_outlook(
        self, point: DesignPoint, linear: tuple[BicOutlook, ...] | None = None, max_nfev: int = 30
    ) -> tuple[BicOutlook, ...]:
        """Expected ΔBIC(rival − true) after the design from the rivals' agreement gap (agreement.py:
        both refitted jointly, any parameters the data so far allow); the linearised values when the
        rivals carry no problem to refit."""
        if linear is None:
            rows = self._point_rows(point)
            if rows is None:
                return ()
            linear = tuple(b for i, j in self.pairs for b in self._outlook(*rows, i, j))
        if not self.can_refit:
            return linear
        by = {(b.true, b.rival): b for b in linear}
        m_new = sum(len(t) for t in point.t_samples.values())
        out = []
        for i, j in self.pairs:
            a, b = self.rivals[i], self.rivals[j]
            assert a.problem is not None and b.problem is not None
            gap = agreement_gap(a.problem, a.x_log10, b.problem, b.x_log10, point, self.noise, max_nfev=max_nfev)
            for true, riv in ((a, b), (b, a)):
                m = true.n_measurements
                penalty = (len(riv.x_log10) - len(true.x_log10)) * (math.log(m + m_new) - math.log(max(m, 1)))
                lin = by[(true.label, riv.label)]
                out.append(replace(lin, expected=lin.current + gap + penalty, agreement=gap))
        return tuple(out)


def _robust_sigma(outlook: Sequence[BicOutlook]) -> float:
    """√Δ of the worst pair's agreement gap (NaN when there are no refitted values)."""
    gaps = [b.agreement for b in outlook if math.isfinite(b.agreement)]
    return math.sqrt(max(min(gaps), 0.0)) if gaps else math.nan


def discrimination_objective(
    rivals: Sequence[Rival], noise: NoiseModel, rng: np.random.Generator, *, criterion: str = "ensemble"
) -> DiscriminationObjective:
    """The discrimination objective of every caller (the service's design job, ``igbt design``, the
    benchmark): by default the ensemble criterion (``rng`` draws its members' random directions),
    measured in the closed loop to separate rivals more robustly than Buzzi-Ferraris alone
    (docs/design.md); ``criterion="BF"`` for the linearised Buzzi-Ferraris criterion."""
    if criterion not in ("ensemble", "BF"):
        raise DesignError(f"expected 'ensemble' or 'BF', got {criterion!r}", field="criterion")
    objective = DiscriminationObjective(tuple(rivals), noise)
    return objective.with_ensemble(rng) if criterion == "ensemble" else objective

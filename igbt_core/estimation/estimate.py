"""The result of one online re-identification: :class:`Estimate` and its parts (frozen, typed).

Arrays stay numpy (NaN where a number is undetermined); turning an estimate into JSON is the
service's job, done once at its edge. Parameter values and bounds are linear units; the
covariance and ``log10_sd`` are in log10 θ, the scale the method samples and optimises in.
"""

from __future__ import annotations

import enum
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

__all__ = [
    "Estimate",
    "EstimateStatus",
    "EvaluationCounts",
    "ExplorationDecision",
    "MIdBlock",
    "OutputBand",
    "ParameterEstimate",
    "StateRebuilt",
    "Trajectory",
]


class EstimateStatus(enum.StrEnum):
    """``ok``: at least as many fit measurements as parameters; ``insufficient_data``: fewer (or
    none — then nothing was fitted). The service adds ``pending`` and ``failed`` for estimates it
    has not computed or could not compute."""

    OK = "ok"
    INSUFFICIENT_DATA = "insufficient_data"


@dataclass(frozen=True)
class ParameterEstimate:
    """One parameter θ_j: the estimate with its 95 % Wald interval and the boxes it came from.

    ``ci95`` is ``10**(log10 θ̂ ± z·sd)`` clipped to the prior box (``ci95_clipped_to_prior`` then
    says so); ``practically_identifiable`` is the rule of
    :func:`igbt_core.identifiability.practical.practically_identifiable` (RSE < 50 %) — ``None``
    when nothing was fitted. ``identifiable_from``: the outputs whose elites tightened θ_j (M_id,
    eq 10)."""

    name: str
    value: float | None
    ci95: tuple[float, float] | None
    ci95_clipped_to_prior: bool
    practically_identifiable: bool | None
    log10_sd: float | None
    prior_bounds: tuple[float, float]
    tightened_bounds: tuple[float, float] | None
    identifiable_from: tuple[str, ...]


@dataclass(frozen=True, eq=False)
class OutputBand:
    """One output on a trajectory's grid: prediction ``y`` and the 95 % band ``[lo, hi]``, each
    (n,); NaN where undetermined (no covariance: the band is NaN)."""

    y: np.ndarray
    lo: np.ndarray
    hi: np.ndarray


@dataclass(frozen=True, eq=False)
class Trajectory:
    """Predicted outputs of one experiment at the estimate on the grid ``t`` (n,) in h."""

    t: np.ndarray
    outputs: Mapping[str, OutputBand]


@dataclass(frozen=True)
class EvaluationCounts:
    """Work of one update: screening tasks newly simulated (per sample: experiments re-simulated),
    cached samples, objective evaluations of the refinement, and the problem's state and
    sensitivity simulations."""

    screening_new_simulations: int = 0
    screening_cached_samples: int = 0
    refinement: int = 0
    state_simulations: int = 0
    sensitivity_simulations: int = 0


@dataclass(frozen=True)
class ExplorationDecision:
    """Whether a warm update also ran the exploration starts, and why (see ``online._explore``)."""

    ran: bool
    reason: str


@dataclass(frozen=True, eq=False)
class MIdBlock:
    """The structural identifiability matrix M_id (outputs × parameters, 0/1) and its source."""

    matrix: np.ndarray
    outputs: tuple[str, ...]
    parameters: tuple[str, ...]
    assumption: str


@dataclass(frozen=True)
class StateRebuilt:
    """The state kept from the previous update could not be used; screening started afresh."""

    reason: str


@dataclass(frozen=True, eq=False)
class Estimate:
    """One online re-identification (``igbt_core.estimation.online.reidentify``).

    ``objective`` is Φ_PI (eq 3) at the estimate; ``nrmse`` NRMSE (eq 23) per experiment and
    output on the measured points (NaN where undefined), ``nrmse_total`` their sum over finite
    entries (eq 24) and ``nrmse_mean`` their mean (comparable when experiments are added);
    ``trajectories`` every experiment (validation ones included) on its dense grid;
    ``covariance_log10`` (p, p) of log10 θ̂ from the Fisher information; ``timings`` seconds per
    stage; ``seed`` the study's seed. Without fit data nothing is fitted: ``objective``,
    ``exploration`` and ``covariance_log10`` are ``None`` and ``message`` says why."""

    status: EstimateStatus
    parameters: Mapping[str, ParameterEstimate]
    objective: float | None
    n_measurements: int
    degrees_of_freedom: int | None
    nrmse_total: float | None
    nrmse: Mapping[str, Mapping[str, float]]
    trajectories: Mapping[str, Trajectory]
    covariance_log10: np.ndarray | None
    m_id: MIdBlock | None
    n_eval: EvaluationCounts
    starts: int
    exploration: ExplorationDecision | None
    timings: Mapping[str, float]
    seed: int
    screening_interpolated: bool | None
    message: str | None = None
    state_rebuilt: StateRebuilt | None = None
    nrmse_mean: float | None = None

    def log10_values(self) -> np.ndarray | None:
        """log10 θ̂ in the model's parameter order (p,), or ``None`` when nothing was fitted."""
        values = [p.value for p in self.parameters.values()]
        if not values or any(v is None for v in values):
            return None
        return np.log10(np.array(values, dtype=float))

"""Simulating candidate designs and judging their feasibility (shared by both objectives).

All designs of a batch share the simulation times (the candidate sampling grid, the input switch
times and an even check grid), so one call of the batched integrator simulates K parameter
samples × S designs, sensitivities included, on both cores.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace

import numpy as np

from igbt_core.design.constraints import Constraints, input_violation, trajectory_violation
from igbt_core.design.errors import INPUT_EXCEEDED, OK, SIMULATION_FAILED
from igbt_core.design.space import DesignPoint, DesignSpace
from igbt_core.estimation.noise import NoiseModel
from igbt_core.models.spec import ModelSpec
from igbt_core.simulate.batch import SimOptions, prepare, simulate
from igbt_core.simulate.experiment import Experiment
from igbt_core.simulate.initial_states import extend_experiments

__all__ = [
    "CHECK_POINTS",
    "Evaluation",
    "ModelRun",
    "added_initial_states",
    "feasibility",
    "noise_sd",
    "point_rows",
    "run_designs",
    "simulation_times",
]

CHECK_POINTS = 13  # even grid on [t0, t_end] on which the bounds are checked (besides the candidates)


@dataclass(frozen=True)
class Evaluation:
    """Candidate designs judged: criterion ``value`` and larger-is-better ``score`` (NaN when
    infeasible), ``status`` (codes of ``DESIGN_STATUS``), relative ``violation`` (0: feasible) and
    the sampling times chosen for each design."""

    value: np.ndarray  # (S,)
    score: np.ndarray  # (S,)
    status: np.ndarray  # (S,) int
    violation: np.ndarray  # (S,)
    t_samples: tuple[Mapping[str, tuple[float, ...]], ...]


@dataclass(frozen=True)
class ModelRun:
    """One model on S designs for K parameter samples: ``y`` (K, S, T, ny), ``x`` (K, S, T, nx),
    ``G = ∂y/∂log10θ`` (K, S, T, ny, p) (empty without sensitivities), ``ok`` (K, S)."""

    times: np.ndarray
    y: np.ndarray
    x: np.ndarray
    G: np.ndarray
    ok: np.ndarray
    state_names: tuple[str, ...]
    output_names: tuple[str, ...]


def added_initial_states(model: ModelSpec, template: Experiment) -> dict[str, float]:
    """Initial values of the states an effect added to ``model`` (e.g. a lag state), once per model."""
    extended = extend_experiments(model, [template])[0]
    return {k: float(v) for k, v in extended.initial_state.items() if k not in template.initial_state}


def simulation_times(space: DesignSpace, extra: Sequence[float] = ()) -> np.ndarray:
    """Candidate sampling times ∪ input switch times ∪ an even check grid ∪ ``extra`` (sorted, > t0)."""
    check = np.linspace(space.t0, space.t_end, CHECK_POINTS)
    times = np.unique(np.concatenate([space.candidate_times, space.piece_edges, check, np.asarray(extra, float)]))
    return times[times > space.t0 + 1e-12]


def run_designs(
    model: ModelSpec,
    theta_log10: np.ndarray,
    experiments: Sequence[Experiment],
    times: np.ndarray,
    *,
    sensitivities: bool,
    added: Mapping[str, float] | None = None,
    options: SimOptions | None = None,
) -> ModelRun:
    """Simulate ``theta_log10`` (K, p) on every experiment at ``times`` (sensitivities in log10 θ)."""
    extra = dict(added or {})
    t = tuple(float(v) for v in times)
    exps = [replace(e, initial_state={**e.initial_state, **extra}, t_out=t) for e in experiments]
    prepared = prepare(model, exps, model.constants)
    res = simulate(
        prepared.compiled, 10.0 ** np.atleast_2d(theta_log10), prepared, sensitivities=sensitivities, options=options
    )
    return ModelRun(
        times=np.asarray(times, float),
        y=res.y,
        x=res.x,
        G=res.dy_log10() if sensitivities else np.empty((0,)),
        ok=res.ok,
        state_names=res.state_names,
        output_names=res.output_names,
    )


def feasibility(
    runs: Sequence[ModelRun], constraints: Constraints, totals: Mapping[str, np.ndarray]
) -> tuple[np.ndarray, np.ndarray]:
    """Status (S,) and violation (S,) of S designs: a failed simulation of any sample or model,
    then the bounds and volume under each model's first sample, then the input totals."""
    S = runs[0].ok.shape[1]
    status = np.full(S, OK, dtype=np.int64)
    viol = np.zeros(S)
    for run in runs:
        st, v = trajectory_violation(constraints, run.x[0], run.y[0], run.state_names, run.output_names)
        worse = v > viol
        status[worse] = st[worse]
        viol = np.maximum(viol, v)
    v_in = input_violation(constraints, totals, S)
    status[(v_in > 0) & (status == OK)] = INPUT_EXCEEDED
    viol = np.maximum(viol, v_in)
    failed = np.zeros(S, dtype=bool)
    for run in runs:
        failed |= ~run.ok.all(axis=0)
    status[failed] = SIMULATION_FAILED
    viol[failed] = np.maximum(viol[failed], 1e3)
    return status, viol


def noise_sd(noise: NoiseModel, y: np.ndarray, output_names: Sequence[str]) -> np.ndarray:
    """σ (…, ny) of the noise model at the values ``y`` (…, ny); NaN where ``y`` is NaN."""
    out = np.empty_like(y)
    for j, o in enumerate(output_names):
        out[..., j] = noise.sigma(o, y[..., j]) if o in noise.outputs else np.nan
    return out


def point_rows(point: DesignPoint, times: np.ndarray, output_names: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
    """Time and output indices (m,), (m,) of a design's samples within the simulated ``times``."""
    ti, oi = [], []
    for o, ts in point.t_samples.items():
        j = list(output_names).index(o)
        for t in ts:
            k = int(np.argmin(np.abs(times - float(t))))
            ti.append(k)
            oi.append(j)
    return np.array(ti, dtype=np.int64), np.array(oi, dtype=np.int64)

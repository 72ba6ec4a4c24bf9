"""``simulate``: batched stiff simulation of parameter samples × experiments.

Failure is data: every (sample, experiment) pair gets a status code (see ``STATUS``); the
outputs of a failed pair are NaN. Nothing here raises for a bad sample.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from igbt_core.models.spec import ModelSpec
from igbt_core.simulate.codegen import CompiledModel, compile_system
from igbt_core.simulate.experiment import Experiment, initial_state_vector, segment_withdrawals, segments
from igbt_core.simulate.rodas import STATUS, integrate_batch, integrate_batch_serial

__all__ = ["SimOptions", "SimulationResult", "PreparedExperiments", "prepare", "simulate", "compile_model", "STATUS"]

_NUMBA_LOCK = threading.Lock()  # numba's default threading layer is not re-entrant across threads


@dataclass(frozen=True)
class SimOptions:
    """Integrator settings. Accuracy is checked in units of the measurement σ by the benchmark."""

    rtol: float = 1e-6
    atol: float = 1e-8
    max_steps: int = 20_000
    neg_tol: float = 1e-6  # absolute tolerance below zero for non-negative states
    sens_error_control: bool = False  # also control the sensitivities' local error (slower; states control it well)
    fixed_step: float = 0.0  # > 0: constant steps, no error control (convergence-order tests only)
    parallel_threshold: int = 8  # tasks (samples × experiments) from which both cores are used

    def __post_init__(self) -> None:
        for name in ("rtol", "atol", "neg_tol"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a positive finite number")
        if not (math.isfinite(self.fixed_step) and self.fixed_step >= 0):
            raise ValueError("fixed_step must be ≥ 0")
        if self.max_steps < 1:
            raise ValueError("max_steps must be ≥ 1")


@dataclass(frozen=True)
class SimulationResult:
    """Outputs of ``n`` samples on ``ne`` experiments at each experiment's output times.

    ``y`` (n, ne, maxout, ny) and ``x`` (n, ne, maxout, nx) are NaN-padded beyond ``nout[e]`` and
    for failed tasks; ``dy`` (n, ne, maxout, ny, np) holds ∂y/∂θ (linear θ) when requested.
    """

    experiment_ids: tuple[str, ...]
    output_names: tuple[str, ...]
    state_names: tuple[str, ...]
    parameter_names: tuple[str, ...]
    theta: np.ndarray
    t_out: np.ndarray  # (ne, maxout), NaN-padded
    nout: np.ndarray  # (ne,)
    y: np.ndarray
    x: np.ndarray
    dy: np.ndarray | None
    status: np.ndarray  # (n, ne) int
    steps: np.ndarray  # (n, ne, 2) accepted, rejected

    @property
    def ok(self) -> np.ndarray:
        """(n, ne) bool: the task integrated successfully."""
        return self.status == 0

    @property
    def feasible(self) -> np.ndarray:
        """(n,) bool: the sample integrated on every experiment."""
        return np.all(self.status == 0, axis=1)

    def status_reasons(self) -> dict[str, int]:
        """Counts of failure reasons over all tasks (``ok`` included)."""
        codes, counts = np.unique(self.status, return_counts=True)
        return {STATUS[int(c)]: int(n) for c, n in zip(codes, counts, strict=True)}

    def dy_log10(self) -> np.ndarray:
        """∂y/∂log10θ = ∂y/∂θ · θ · ln 10, shape (n, ne, maxout, ny, np)."""
        if self.dy is None:
            raise ValueError("simulate(..., sensitivities=True) was not requested")
        return self.dy * (self.theta[:, None, None, None, :] * math.log(10.0))

    def trajectory(self, sample: int, experiment: int | str) -> dict[str, np.ndarray]:
        """``{"t": …, output: …}`` for one sample and experiment (unpadded)."""
        e = self.experiment_ids.index(experiment) if isinstance(experiment, str) else experiment
        n = int(self.nout[e])
        traj = {"t": self.t_out[e, :n].copy()}
        for j, name in enumerate(self.output_names):
            traj[name] = self.y[sample, e, :n, j].copy()
        return traj


_BY_SPEC: dict[str, CompiledModel] = {}


_NULL: tuple[Any, Any, Any] | None = None


def _null_kernels() -> tuple[Any, Any, Any]:
    """Placeholders for the sensitivity kernels in state-only runs (never called there)."""
    global _NULL
    if _NULL is None:
        from igbt_core.simulate import _null
        from igbt_core.simulate._kernel import Kernel
        from igbt_core.simulate._signatures import SIG_DJAC, SIG_DOUT, SIG_JACP

        _NULL = (Kernel(_null.jacp, SIG_JACP), Kernel(_null.djac, SIG_DJAC), Kernel(_null.dout, SIG_DOUT))
    return _NULL


def compile_model(model: ModelSpec | CompiledModel) -> CompiledModel:
    """Kernels for ``model`` (cached by its kernel hash in memory, by content on disk)."""
    if isinstance(model, CompiledModel):
        return model
    key = model.kernel_hash()
    compiled = _BY_SPEC.get(key)
    if compiled is None:
        compiled = compile_system(model.to_symbolic())
        _BY_SPEC[key] = compiled
    return compiled


@dataclass(frozen=True)
class PreparedExperiments:
    """Experiments packed into the integrator's arrays once, for repeated simulation."""

    compiled: CompiledModel
    experiments: tuple[Experiment, ...]
    arrays: tuple[np.ndarray, ...]  # X0, seg_t, nseg, seg_w, seg_v, t_out, nout


def prepare(
    model: ModelSpec | CompiledModel,
    experiments: Sequence[Experiment],
    constants: Mapping[str, float] | None = None,
) -> PreparedExperiments:
    """Validate and pack ``experiments`` for ``model`` (raises ``ExperimentError`` naming the field)."""
    compiled = compile_model(model)
    defaults: dict[str, float] = {}
    if isinstance(model, ModelSpec):
        defaults.update(model.constants)
    if constants:
        defaults.update(constants)
    if not experiments:
        raise ValueError("at least one experiment is required")
    arrays = _pack_experiments(compiled, experiments, defaults)
    return PreparedExperiments(compiled, tuple(experiments), arrays)


def _pack_experiments(
    compiled: CompiledModel, experiments: Sequence[Experiment], constant_defaults: Mapping[str, float]
) -> tuple[np.ndarray, ...]:
    system = compiled.system
    ne = len(experiments)
    segs = [segments(system, e, constant_defaults) for e in experiments]
    maxseg = max(len(t) - 1 for t, _ in segs)
    maxout = max(1, max(len(e.t_out) for e in experiments))
    X0 = np.zeros((ne, compiled.nx))
    seg_t = np.zeros((ne, maxseg + 1))
    nseg = np.zeros(ne, dtype=np.int64)
    seg_w = np.zeros((ne, maxseg, compiled.nw))
    seg_v = np.zeros((ne, maxseg))
    t_out = np.full((ne, maxout), np.nan)
    nout = np.zeros(ne, dtype=np.int64)
    for i, (exp, (times, w)) in enumerate(zip(experiments, segs, strict=True)):
        X0[i] = initial_state_vector(system, exp)
        seg_t[i, : len(times)] = times
        seg_t[i, len(times) :] = times[-1]
        nseg[i] = len(times) - 1
        seg_w[i, : len(w)] = w
        seg_v[i, : len(w)] = segment_withdrawals(exp, times)
        t = np.sort(np.asarray(exp.t_out, dtype=float))
        t_out[i, : len(t)] = t
        nout[i] = len(t)
    return X0, seg_t, nseg, seg_w, seg_v, t_out, nout


def withdrawal_layout(compiled: CompiledModel) -> tuple[int, np.ndarray]:
    """(index of the volume state or -1, (nx,) bool: the states a withdrawal scales)."""
    system = compiled.system
    if system.volume is None:
        return -1, np.zeros(compiled.nx, dtype=np.bool_)
    ivol = system.state_names.index(system.volume)
    intensive = system.intensive or (False,) * compiled.nx
    extensive = np.array([not c for c in intensive], dtype=np.bool_)
    extensive[ivol] = False
    return ivol, extensive


def simulate(
    model: ModelSpec | CompiledModel,
    theta: np.ndarray,
    experiments: Sequence[Experiment] | PreparedExperiments,
    *,
    sensitivities: bool = False,
    options: SimOptions | None = None,
    constants: Mapping[str, float] | None = None,
) -> SimulationResult:
    """Simulate parameter samples ``theta`` (n, np) or (np,) (linear units) on ``experiments``.

    With ``sensitivities=True`` the forward sensitivities ∂y/∂θ (eqs 7–8) are integrated with the
    states. ``constants`` are the defaults for model constants (a ``ModelSpec``'s own defaults
    are used when ``model`` is a spec). Pass a :class:`PreparedExperiments` (from
    :func:`prepare`) to skip validation and packing in tight loops.
    """
    opts = options or SimOptions()
    prepared = experiments if isinstance(experiments, PreparedExperiments) else prepare(model, experiments, constants)
    compiled = prepared.compiled
    experiments = prepared.experiments
    P = np.ascontiguousarray(np.atleast_2d(np.asarray(theta, dtype=float)))
    if P.ndim != 2 or P.shape[1] != compiled.np:
        raise ValueError(f"theta has {P.shape[-1]} columns, the model has {compiled.np} parameters")
    X0, seg_t, nseg, seg_w, seg_v, t_out, nout = prepared.arrays
    ivol, extensive = withdrawal_layout(compiled)
    n, ne, maxout = P.shape[0], len(experiments), t_out.shape[1]
    Y = np.full((n, ne, maxout, compiled.ny), np.nan)
    X = np.full((n, ne, maxout, compiled.nx), np.nan)
    dY = (
        np.full((n, ne, maxout, compiled.ny, compiled.np), np.nan)
        if sensitivities
        else np.zeros((1, 1, maxout, compiled.ny, compiled.np))
    )
    status = np.zeros((n, ne), dtype=np.int64)
    steps = np.zeros((n, ne, 2), dtype=np.int64)
    neg_tol = np.full(compiled.nx, opts.neg_tol)
    nonneg = np.array(compiled.nonnegative, dtype=np.bool_)
    bad_theta = ~np.all(np.isfinite(P), axis=1)
    P_run = P.copy()
    P_run[bad_theta] = 1.0
    jacp, djac, dout = compiled.sensitivity_kernels() if sensitivities else _null_kernels()
    # threads pay off only for batches (screening); single samples run serially
    kernel = integrate_batch if n * ne >= opts.parallel_threshold else integrate_batch_serial
    with _NUMBA_LOCK:
        kernel(
            compiled.rhs,
            compiled.jac,
            jacp,
            djac,
            compiled.out,
            dout,
            P_run,
            X0,
            seg_t,
            nseg,
            seg_w,
            seg_v,
            ivol,
            extensive,
            t_out,
            nout,
            opts.rtol,
            opts.atol,
            opts.max_steps,
            neg_tol,
            nonneg,
            sensitivities,
            opts.sens_error_control,
            opts.fixed_step,
            Y,
            X,
            dY,
            status,
            steps,
        )
    status[bad_theta] = 3
    failed = status != 0
    Y[failed] = np.nan
    X[failed] = np.nan
    if sensitivities:
        dY[failed] = np.nan
    return SimulationResult(
        experiment_ids=tuple(e.id for e in experiments),
        output_names=compiled.system.output_names,
        state_names=compiled.system.state_names,
        parameter_names=compiled.system.parameter_names,
        theta=P,
        t_out=t_out,
        nout=nout,
        y=Y,
        x=X,
        dy=dY if sensitivities else None,
        status=status,
        steps=steps,
    )

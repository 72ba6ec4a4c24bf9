"""Stage 1 screening: LHS in log10 space, per-sample trajectories cached and re-ranked.

The :class:`ScreeningCache` holds the samples, each sample's outputs on each experiment's time
grid and the per-task status. Ranking against a :class:`~igbt_core.estimation.problem.Problem` reads the
cached outputs at the measurement times — no new simulation — so measurements can be added
online and re-ranked at once. A changed experiment (new inputs) re-simulates only that
experiment; a changed model invalidates the cache.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from igbt_core.engine import ExecutionReport, execute
from igbt_core.estimation.problem import Problem
from igbt_core.estimation.sampling import latin_hypercube_log10
from igbt_core.estimation.state_format import (
    CACHE_FORMAT,
    StateFormatError,
    is_legacy_pickle,
    load_legacy_pickle,
    pack,
    unpack,
)
from igbt_core.estimation.tightening import TightenedBox, ig_tightening, joint_elites, joint_tightening, output_elites
from igbt_core.models.spec import ModelSpec
from igbt_core.simulate.batch import SimOptions, compile_model, simulate
from igbt_core.simulate.codegen import CompiledModel
from igbt_core.simulate.experiment import Experiment

__all__ = ["ScreeningCache", "Ranking", "experiment_signature", "interpolate_on_grid", "screen", "screen_distributed",
           "tighten"]


def experiment_signature(experiment: Experiment) -> str:
    """Hash of everything in an experiment that changes its simulation (not its grid)."""
    data = experiment.to_json()
    data.pop("t_out", None)
    data.pop("role", None)
    return hashlib.sha256(json.dumps(data, sort_keys=True).encode()).hexdigest()[:16]


@dataclass(frozen=True)
class Ranking:
    """Objectives of every cached sample on a problem's data."""

    phi: np.ndarray  # (n,) Φ_PI, eq 3 (inf where infeasible)
    phi_out: np.ndarray  # (n, ny) Φ_PI,ℓ, eq 5
    feasible: np.ndarray  # (n,) bool: integrated on every fit experiment with data
    interpolated: bool  # some measurement times were not on a cached grid
    # (n, n_fit_experiments, ny) Φ_PI,ℓ per fit experiment (inf where infeasible): per-group tightening
    phi_exp_out: np.ndarray | None = None


def interpolate_on_grid(grid: np.ndarray, y: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Every sample's outputs ``y`` (n, len(grid), ny) linearly interpolated at the times ``t`` (k,)
    → (n, k, ny), held constant outside the grid: ``np.interp`` per sample and output, in one
    vectorised step (a loop of n·k·ny ``np.interp`` calls took minutes at 32 experiments)."""
    if grid.size == 1:
        return np.repeat(y[:, :1, :], t.size, axis=1)
    hi = np.clip(np.searchsorted(grid, t, side="right"), 1, grid.size - 1)
    lo = hi - 1
    w = np.clip((t - grid[lo]) / (grid[hi] - grid[lo]), 0.0, 1.0)[None, :, None]
    return y[:, lo, :] + w * (y[:, hi, :] - y[:, lo, :])


@dataclass
class ScreeningCache:
    """Screening samples and their simulated outputs per experiment.

    ``y[exp_id]`` has shape (n, len(grid[exp_id]), ny); ``status[exp_id]`` (n,) is the task
    status (0 = ok, see ``igbt_core.simulate.STATUS``).
    """

    model_key: str
    samples: np.ndarray  # (n, np) linear units
    seed: int | None
    grids: dict[str, np.ndarray] = field(default_factory=dict)
    y: dict[str, np.ndarray] = field(default_factory=dict)
    status: dict[str, np.ndarray] = field(default_factory=dict)
    signatures: dict[str, str] = field(default_factory=dict)
    simulations: int = 0  # sample × experiment tasks simulated so far

    @property
    def n(self) -> int:
        return int(self.samples.shape[0])

    # ------------------------------------------------------------------ building
    @classmethod
    def build(
        cls,
        model: CompiledModel,
        experiments: Sequence[Experiment],
        samples: np.ndarray,
        *,
        seed: int | None = None,
        constants: dict[str, float] | None = None,
        options: SimOptions | None = None,
    ) -> ScreeningCache:
        """Simulate ``samples`` on ``experiments`` at each experiment's ``t_out`` (its grid)."""
        cache = cls(model_key=model.key, samples=np.asarray(samples, dtype=float), seed=seed)
        for exp in experiments:
            cache.update_experiment(model, exp, constants=constants, options=options)
        return cache

    def update_experiment(
        self,
        model: CompiledModel,
        experiment: Experiment,
        *,
        constants: dict[str, float] | None = None,
        options: SimOptions | None = None,
        force: bool = False,
        spec: ModelSpec | None = None,
        distributed: Any = None,
    ) -> bool:
        """(Re)simulate one experiment if it is new, its inputs changed or its grid grew.

        ``distributed``: a ``distributed.Client``; with it (and ``spec``, the model ``model`` was
        compiled from, and default ``options``) the samples are simulated in chunks on its cluster
        (:func:`screen_distributed`, the same numbers as one local batch). Returns True when a
        simulation ran. Other experiments are untouched.
        """
        if model.key != self.model_key:
            raise ValueError("the cache belongs to another model; build a new one")
        sig = experiment_signature(experiment)
        grid = np.asarray(sorted(set(experiment.t_out)), dtype=float)
        known = self.grids.get(experiment.id)
        if not force and known is not None and self.signatures.get(experiment.id) == sig:
            if np.all(np.isin(grid, known)):
                return False
            grid = np.union1d(grid, known)
        exp = experiment.with_t_out(grid.tolist())
        if distributed is not None and spec is not None and options is None:
            n_workers = max(len(distributed.scheduler_info().get("workers", {})), 1)
            y, status = screen_distributed(spec, [exp], self.samples, chunks=2 * n_workers, client=distributed)
        else:
            res = simulate(model, self.samples, [exp], options=options, constants=constants)
            y, status = res.y, res.status
        self.grids[experiment.id] = grid
        self.y[experiment.id] = y[:, 0, : grid.size, :].copy()
        self.status[experiment.id] = status[:, 0].copy()
        self.signatures[experiment.id] = sig
        self.simulations += self.n
        return True

    # ------------------------------------------------------------------ ranking
    def rank(self, problem: Problem, *, by_experiment: bool = False) -> Ranking:
        """Φ_PI and Φ_PI,ℓ of every sample on ``problem``'s measurements, from cached outputs
        (``by_experiment``: also per fit experiment, ``Ranking.phi_exp_out``)."""
        if problem.compiled.key != self.model_key:
            raise ValueError("the cache belongs to another model")
        n = self.n
        maxout = max((len(e.t_out) for e in problem.fit_experiments), default=1)
        y = np.full((n, len(problem.fit_experiments), maxout, len(problem.output_names)), np.nan)
        feasible = np.ones(n, dtype=bool)
        interpolated = False
        for e, exp in enumerate(problem.fit_experiments):
            if exp.id not in self.grids or self.signatures.get(exp.id) != experiment_signature(exp):
                raise KeyError(f"experiment {exp.id!r} is not (or no longer) in the screening cache")
            grid, ye = self.grids[exp.id], self.y[exp.id]
            t = np.asarray(exp.t_out)
            idx = np.searchsorted(grid, t)
            exact = (idx < grid.size) & (grid[np.minimum(idx, grid.size - 1)] == t)
            y[:, e, exact.nonzero()[0], :] = ye[:, idx[exact], :]
            if not exact.all():
                interpolated = True
                miss = (~exact).nonzero()[0]
                y[:, e, miss, :] = interpolate_on_grid(grid, ye, t[miss])
            feasible &= self.status[exp.id] == 0
        phi, phi_out = problem.objectives_from(y)
        phi = np.where(feasible & np.isfinite(phi), phi, np.inf)
        phi_out = np.where(feasible[:, None] & np.isfinite(phi_out), phi_out, np.inf)
        by_exp = problem.objectives_by_experiment(y) if by_experiment else None
        if by_exp is not None:
            by_exp = np.where(feasible[:, None, None] & np.isfinite(by_exp), by_exp, np.inf)
        return Ranking(phi=phi, phi_out=phi_out, feasible=feasible & np.isfinite(phi), interpolated=interpolated,
                       phi_exp_out=by_exp)

    # ------------------------------------------------------------------ persistence
    def to_bytes(self) -> bytes:
        """The cache in the stored format (``igbt_core.estimation.state_format``, version 2)."""
        header, arrays = self.to_parts()
        return pack(CACHE_FORMAT, header, arrays)

    @classmethod
    def from_bytes(cls, data: bytes) -> ScreeningCache:
        """Read :meth:`to_bytes` output, or migrate a format-version-1 pickle; raises
        ``StateFormatError`` when the bytes cannot be read."""
        if is_legacy_pickle(data):
            return cls._from_v1(load_legacy_pickle(data, CACHE_FORMAT))
        header, arrays = unpack(data, CACHE_FORMAT)
        return cls.from_parts(header, arrays)

    def to_parts(self, prefix: str = "") -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        """``(header, arrays)``: JSON-able scalars and numeric arrays named ``prefix + field``; an
        experiment's arrays are indexed by its position in ``header["experiments"]``."""
        ids = list(self.grids)
        header = {
            "model_key": self.model_key,
            "seed": self.seed,
            "simulations": int(self.simulations),
            "experiments": [{"id": i, "signature": self.signatures[i]} for i in ids],
        }
        arrays = {prefix + "samples": np.asarray(self.samples)}
        for k, i in enumerate(ids):
            arrays[f"{prefix}grid.{k}"] = np.asarray(self.grids[i])
            arrays[f"{prefix}y.{k}"] = np.asarray(self.y[i])
            arrays[f"{prefix}status.{k}"] = np.asarray(self.status[i])
        return header, arrays

    @classmethod
    def from_parts(cls, header: dict[str, Any], arrays: dict[str, np.ndarray], prefix: str = "") -> ScreeningCache:
        """Inverse of :meth:`to_parts`; raises ``StateFormatError`` for a missing field."""
        try:
            ids = [(str(e["id"]), str(e["signature"])) for e in header["experiments"]]
            return cls(
                model_key=str(header["model_key"]),
                samples=arrays[prefix + "samples"],
                seed=None if header["seed"] is None else int(header["seed"]),
                grids={i: arrays[f"{prefix}grid.{k}"] for k, (i, _) in enumerate(ids)},
                y={i: arrays[f"{prefix}y.{k}"] for k, (i, _) in enumerate(ids)},
                status={i: arrays[f"{prefix}status.{k}"] for k, (i, _) in enumerate(ids)},
                signatures=dict(ids),
                simulations=int(header["simulations"]),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise StateFormatError(f"incomplete {CACHE_FORMAT}: {type(exc).__name__}: {exc}") from None

    @classmethod
    def _from_v1(cls, payload: dict[str, Any]) -> ScreeningCache:
        try:
            return cls(
                model_key=payload["model_key"],
                samples=np.asarray(payload["samples"]),
                seed=payload["seed"],
                grids=dict(payload["grids"]),
                y=dict(payload["y"]),
                status=dict(payload["status"]),
                signatures=dict(payload["signatures"]),
                simulations=int(payload["simulations"]),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise StateFormatError(f"incomplete {CACHE_FORMAT} (format version 1): {exc!r}") from None


def screen(
    problem: Problem,
    n_sim: int,
    rng: np.random.Generator,
    *,
    lower: np.ndarray | None = None,
    upper: np.ndarray | None = None,
    extra_experiments: Sequence[Experiment] = (),
) -> tuple[ScreeningCache, Ranking]:
    """LHS of ``n_sim`` samples in log10 space over the box, simulated and ranked (Stage 1)."""
    lo = problem.prior_lower if lower is None else lower
    hi = problem.prior_upper if upper is None else upper
    samples = latin_hypercube_log10(n_sim, lo, hi, rng)
    model = compile_model(problem.compiled)
    model.prefetch_sensitivities()  # compile the refinement's kernels while screening runs
    cache = ScreeningCache.build(
        model,
        list(problem.fit_experiments) + list(extra_experiments),
        samples,
        constants=dict(problem.model.constants),
        options=problem.options,
    )
    problem.counter.state_sims += n_sim
    return cache, cache.rank(problem)


def _simulate_chunk(
    task: tuple[ModelSpec, list[Experiment], np.ndarray],
) -> tuple[np.ndarray, np.ndarray]:
    """Worker side: simulate one chunk of samples on the experiments (outputs, statuses)."""
    spec, experiments, samples = task
    res = simulate(spec, samples, experiments)
    return res.y, res.status


def screen_distributed(
    spec: ModelSpec,
    experiments: Sequence[Experiment],
    samples: np.ndarray,
    *,
    chunks: int,
    scheduler: str | None = None,
    workers: int = 2,
    client: Any = None,
    report: ExecutionReport | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Simulate ``samples`` (n, np) in ``chunks`` pieces across workers (``igbt_core.engine.execute``:
    ``client`` a ``distributed.Client``, or ``scheduler``); ``(y, status)`` identical to one batch.
    The spec and experiments travel to the workers as the objects they are (pickled)."""
    parts = np.array_split(np.asarray(samples, dtype=float), chunks)
    tasks = [(spec, list(experiments), p) for p in parts if len(p)]
    results: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    for i, r in execute(_simulate_chunk, tasks, scheduler=scheduler, workers=workers, client=client, report=report):
        results[i] = r
    maxout = max(r[0].shape[2] for r in results.values())
    ys = []
    for i in range(len(tasks)):
        y = results[i][0]
        if y.shape[2] < maxout:
            pad = np.full((*y.shape[:2], maxout - y.shape[2], y.shape[3]), np.nan)
            y = np.concatenate([y, pad], axis=2)
        ys.append(y)
    return np.concatenate(ys), np.concatenate([results[i][1] for i in range(len(tasks))])


def tighten(
    samples: np.ndarray,
    ranking: Ranking,
    *,
    mode: str,
    n_best: int,
    m_id: np.ndarray | None,
    prior_lower: np.ndarray,
    prior_upper: np.ndarray,
    output_names: Sequence[str],
    margin: float = 0.0,
    min_log10_width: float = 0.0,
) -> TightenedBox:
    """Joint (eq 9, ``mode="joint"``) or identifiability-guided (eq 10, ``mode="ig"``) tightening."""
    if mode == "joint":
        elites = joint_elites(ranking.phi, n_best, ranking.feasible)
        return joint_tightening(
            samples, elites, prior_lower, prior_upper, margin=margin, min_log10_width=min_log10_width
        )
    if mode == "ig":
        if m_id is None:
            raise ValueError("IG tightening needs M_id")
        per_output = output_elites(ranking.phi_out, n_best, ranking.feasible)
        return ig_tightening(
            samples,
            per_output,
            m_id,
            prior_lower,
            prior_upper,
            output_names=list(output_names),
            margin=margin,
            min_log10_width=min_log10_width,
        )
    raise ValueError(f"mode must be 'joint' or 'ig', not {mode!r}")

"""The boundary to the numerics: ``igbt_core.estimation.online`` (guarded import), study configs, and the
functions workers run in an isolated executor.

Everything passed to :func:`run_reidentify`, :func:`run_diagnose` and :func:`run_predict` is plain
JSON/bytes so the call can cross a process boundary; nothing here runs in a request thread.
"""

from __future__ import annotations

import importlib
import importlib.util
import json
import math
import multiprocessing
import os
import re
import threading
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import Executor, Future, ProcessPoolExecutor, ThreadPoolExecutor
from dataclasses import dataclass, fields, replace
from types import ModuleType
from typing import Any

import numpy as np

from igbt_core.estimation.noise import NoiseModel
from igbt_core.models import ModelSpec, SpecError, get_builtin
from igbt_core.simulate import Experiment

__all__ = [
    "ComputeExecutor", "ComputeUnavailableError", "FallbackConfig", "build_config", "config_from_json",
    "config_to_json", "default_config", "jsonable", "online_available", "online_module", "run_diagnose",
    "run_predict", "run_reidentify",
]

ONLINE_MODULE = "igbt_core.estimation.online"


class ComputeUnavailableError(RuntimeError):
    """``igbt_core.estimation.online`` is not installed (or failed to import)."""


def online_available() -> bool:
    """True when ``igbt_core.estimation.online`` exists and imports."""
    try:
        online_module()
    except ComputeUnavailableError:
        return False
    return True


def online_module() -> ModuleType:
    if importlib.util.find_spec(ONLINE_MODULE) is None:
        raise ComputeUnavailableError(f"{ONLINE_MODULE} is not installed")
    try:
        return importlib.import_module(ONLINE_MODULE)
    except Exception as exc:  # a broken module must not take the service down
        raise ComputeUnavailableError(f"{ONLINE_MODULE} failed to import: {exc!r}") from exc


# ------------------------------------------------------------------------------- study configs
@dataclass(frozen=True)
class FallbackConfig:
    """Stands in for ``igbt_core.estimation.online.StudyConfig`` (same fields) while that module is missing."""

    model: ModelSpec
    noise: NoiseModel
    n_sim: int = 500
    n_best: int = 10
    n_ref: int = 5
    m_id: str | list[list[int]] = "computed"
    seed: int = 0

    def to_json(self) -> dict[str, Any]:
        return {"model": self.model.to_json(), "noise": self.noise.to_dict(), "n_sim": self.n_sim,
                "n_best": self.n_best, "n_ref": self.n_ref, "m_id": self.m_id, "seed": self.seed}

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> FallbackConfig:
        return cls(model=ModelSpec.from_json(data["model"]), noise=NoiseModel.from_dict(data["noise"]),
                   n_sim=int(data["n_sim"]), n_best=int(data["n_best"]), n_ref=int(data["n_ref"]),
                   m_id=data["m_id"], seed=int(data["seed"]))

    @classmethod
    def default(cls) -> FallbackConfig:
        return cls(model=get_builtin("fedbatch"), noise=NoiseModel.case_study())


def _config_class() -> Any:
    try:
        return online_module().StudyConfig
    except ComputeUnavailableError:
        return FallbackConfig


def default_config() -> Any:
    """``StudyConfig.default()`` (built-in fedbatch model, case-study bounds and noise)."""
    return _config_class().default()


def config_to_json(config: Any) -> dict[str, Any]:
    return dict(config.to_json())


def config_from_json(data: Mapping[str, Any]) -> Any:
    return _config_class().from_json(dict(data))


class ConfigError(ValueError):
    """A study config is invalid; ``field`` names the fault."""

    def __init__(self, message: str, *, field: str) -> None:
        self.field = field
        super().__init__(f"{field}: {message}")


def build_config(data: Mapping[str, Any], *, max_spec_bytes: int, max_screening_budget: int) -> Any:
    """A ``StudyConfig`` from the service's study-config format (see ``schemas.StudyConfigIn``).

    Raises :class:`ConfigError` / ``SpecError`` naming the field (``model.rates.r_X``, ``n_sim``, …).
    """
    from .schemas import StudyConfigIn

    req = StudyConfigIn.model_validate(dict(data))
    if isinstance(req.model, str):
        spec = get_builtin(req.model)
    else:
        if len(json.dumps(req.model).encode()) > max_spec_bytes:
            raise ConfigError(f"spec larger than {max_spec_bytes} bytes", field="model")
        try:
            spec = ModelSpec.from_json(req.model)
        except SpecError as exc:
            raise ConfigError(str(exc).split(": ", 1)[-1], field=f"model.{exc.field}") from None
    if req.bounds:
        for name, (lo, hi) in req.bounds.items():
            if hi <= lo:
                raise ConfigError("upper must exceed lower", field=f"bounds.{name}")
        try:
            spec = spec.with_bounds({k: (v[0], v[1]) for k, v in req.bounds.items()})
        except SpecError as exc:
            raise ConfigError(str(exc).split(": ", 1)[-1], field=exc.field) from None
    if req.noise is None:
        noise = NoiseModel.case_study()
        missing = [o for o in spec.output_names if o not in noise.a]
        if missing:
            raise ConfigError(f"required: no default noise coefficients for output {missing[0]!r}", field="noise")
        noise = NoiseModel(a={o: noise.a[o] for o in spec.output_names}, b={o: noise.b[o] for o in spec.output_names})
    else:
        try:
            noise = NoiseModel(a=dict(req.noise.a), b=dict(req.noise.b))
        except ValueError as exc:
            raise ConfigError(str(exc), field="noise") from None
        missing = [o for o in spec.output_names if o not in noise.a]
        if missing:
            raise ConfigError("no noise coefficient for this output", field=f"noise.a.{missing[0]}")
    if req.n_sim > max_screening_budget:
        raise ConfigError(f"screening budget above the limit {max_screening_budget}", field="n_sim")
    if req.n_best > req.n_sim:
        raise ConfigError("must not exceed n_sim", field="n_best")
    if isinstance(req.m_id, list):
        n_out, n_par = len(spec.output_names), len(spec.parameter_names)
        if len(req.m_id) != n_out or any(len(row) != n_par for row in req.m_id):
            raise ConfigError(f"must be a {n_out}×{n_par} matrix (outputs × parameters)", field="m_id")
    cls = _config_class()
    extra: dict[str, Any] = {}
    if req.max_nfev is not None and "max_nfev" in {f.name for f in fields(cls)}:
        extra["max_nfev"] = req.max_nfev
    try:
        return cls(model=spec, noise=noise, n_sim=req.n_sim, n_best=req.n_best, n_ref=req.n_ref, m_id=req.m_id,
                   seed=req.seed, **extra)
    except SpecError as exc:
        raise ConfigError(str(exc).split(": ", 1)[-1], field=exc.field) from None
    except ValueError as exc:  # StudyConfig messages start with the field: "n_sim: must be …"
        match = re.match(r"^([A-Za-z_][\w.\[\]]*): (.*)$", str(exc), re.S)
        field, message = (match.group(1), match.group(2)) if match else ("config", str(exc))
        raise ConfigError(message, field=field) from None


# ---------------------------------------------------------------------------------- JSON safety
def jsonable(obj: Any) -> Any:
    """Plain JSON types; numpy scalars/arrays converted, non-finite floats → ``None``."""
    if isinstance(obj, Mapping):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        return jsonable(obj.item())
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    return obj


# ------------------------------------------------------------------------- worker-side functions
def _experiment(data: Mapping[str, Any]) -> Experiment:
    return Experiment(
        id=data["id"], role=data["role"], initial_state=dict(data["initial_state"]), t_end=float(data["t_end"]),
        t_out=tuple(data.get("t_out", ())), inputs={k: [list(p) for p in v] for k, v in data["inputs"].items()},
        constants=dict(data["constants"]), t0=float(data.get("t0", 0.0)),
    )


def _config(config_json: Mapping[str, Any], spec_json: Mapping[str, Any]) -> tuple[ModuleType, Any]:
    online = online_module()
    config = online.StudyConfig.from_json(dict(config_json))
    spec = ModelSpec.from_json(dict(spec_json))
    if spec.content_hash() != config.model.content_hash():  # a newer model version (effects)
        config = config.with_model(spec) if hasattr(config, "with_model") else replace(config, model=spec)
    return online, config


def run_reidentify(config_json: Mapping[str, Any], spec_json: Mapping[str, Any],
                   experiments: Sequence[Mapping[str, Any]], measurements: Sequence[Sequence[Any]],
                   state: bytes | None) -> tuple[dict[str, Any], bytes]:
    """One re-identification: ``reidentify(config, experiments, measurements, state)``.

    ``measurements`` are ``(experiment_id, t, output, value, sigma)`` tuples. Returns the estimate's
    JSON body (``service.estimates.estimate_body``, stored as it is) and the new ``OnlineState``
    bytes. A stored state that cannot be read is rebuilt: screening starts afresh and the
    estimate's ``state_rebuilt`` says why.
    """
    from .estimates import estimate_body

    online, config = _config(config_json, spec_json)
    exps = [_experiment(e) for e in experiments]
    meas = [online.Measurement(experiment_id=m[0], t=float(m[1]), output=m[2], value=float(m[3]),
                               sigma=None if m[4] is None else float(m[4])) for m in measurements]
    estimate, new_state = online.reidentify(config, exps, meas, online.OnlineState.load(state))
    return estimate_body(estimate), new_state.to_bytes()


def run_diagnose(config_json: Mapping[str, Any], spec_json: Mapping[str, Any],
                 experiments: Sequence[Mapping[str, Any]], measurements: Sequence[Sequence[Any]],
                 parameters: Mapping[str, float | None], seed: Sequence[int]) -> dict[str, Any]:
    """Diagnose an estimate and rank candidate effects: ``igbt_core.discovery.improve.improvement_report``
    over the study's experiments (fit and validation; states added by effects filled in) at the
    estimate's parameter values ``{name: value}``, seeded with ``seed``. Returns the JSON-safe report."""
    from igbt_core.discovery.diagnostics import validation_problem
    from igbt_core.discovery.improve import improvement_report
    from igbt_core.estimation.problem import Measurement, Problem
    from igbt_core.simulate.initial_states import extend_experiments

    _, config = _config(config_json, spec_json)
    spec = config.model
    exps = extend_experiments(spec, [_experiment(e) for e in experiments])
    meas = [Measurement(experiment_id=m[0], t=float(m[1]), output=m[2], value=float(m[3]),
                        sigma=None if m[4] is None else float(m[4])) for m in measurements]
    values = [parameters.get(n) for n in spec.parameter_names]
    missing = [n for n, v in zip(spec.parameter_names, values, strict=True)
               if not isinstance(v, int | float) or not math.isfinite(v) or v <= 0]
    if missing:
        raise ValueError(f"estimate: no usable value for parameter {missing[0]!r}")
    problem = Problem(spec, exps, meas, config.noise)
    x = np.log10(np.array(values, dtype=float))
    report = improvement_report(problem, x, rng=np.random.default_rng(list(seed)),
                                validation_problem=validation_problem(problem))
    return dict(jsonable(report))


def run_predict(config_json: Mapping[str, Any], spec_json: Mapping[str, Any], estimate: Mapping[str, Any],
                experiment: Mapping[str, Any], t_grid: Sequence[float] | None) -> dict[str, Any]:
    """Predicted trajectories with bands for one (hypothetical) experiment at a stored estimate's
    parameter values and covariance (``service.estimates.trajectory_json``)."""
    from .estimates import prediction_inputs, trajectory_json

    online, config = _config(config_json, spec_json)
    values, cov = prediction_inputs(estimate, config.model.parameter_names)
    return trajectory_json(online.predict(config, values, cov, _experiment(experiment), t_grid))


# ------------------------------------------------------------------------------------- executor
def _lower_priority(nice: int) -> None:
    """Child-process initializer: background compute yields the CPU to the request path."""
    if nice > 0 and hasattr(os, "nice"):
        os.nice(nice)


class ComputeExecutor:
    """Runs compute off the request and worker threads: in one child process (default, so numba
    never holds the API's GIL and a crash cannot take the service down) or in one thread."""

    def __init__(self, isolation: str = "process", nice: int = 0) -> None:
        self.isolation = isolation
        self.nice = nice
        self._lock = threading.Lock()
        self._pool: Executor | None = None

    def _get(self) -> Executor:
        with self._lock:
            if self._pool is None:
                if self.isolation == "process":
                    self._pool = ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn"),
                                                     initializer=_lower_priority, initargs=(self.nice,))
                else:
                    self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="igbt-compute")
            return self._pool

    def submit(self, fn: Callable[..., Any], *args: Any) -> Future[Any]:
        return self._get().submit(fn, *args)

    def reset(self) -> None:
        """Drop the pool (after a crash or timeout): kill its child process if there is one."""
        with self._lock:
            pool, self._pool = self._pool, None
        if pool is None:
            return
        if isinstance(pool, ProcessPoolExecutor):
            for proc in list(getattr(pool, "_processes", {}).values()):  # no public API before 3.14
                proc.terminate()
        pool.shutdown(wait=False, cancel_futures=True)

    def shutdown(self) -> None:
        self.reset()

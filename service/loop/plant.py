"""The PLANT.json of ``igbt loop``: a virtual plant (a model with hidden effects, its true
parameters and its measurement noise), the experiments it starts with, and how each round's
experiment is designed. :func:`parse_plant` checks it all before anything runs; a fault raises
:class:`PlantFileError` naming the field (``effects[0].target``, ``parameters.m_s``,
``experiments[1].t_samples.c_X``, ``design.budget``, …).

The plant produces measurements of an experiment body (``POST /experiments`` shape) at given
sampling times with :func:`plant_data` — :func:`igbt_core.design.loop.plant_measurements`, the
offline loop's plant, so both loops measure the same way (σ at the true values, eq 20).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from igbt_core.errors import IgbtError
from igbt_core.estimation.noise import NoiseModel
from igbt_core.estimation.problem import Measurement
from igbt_core.models import ModelSpec, get_builtin
from igbt_core.simulate import Experiment

__all__ = [
    "DESIGN_OBJECTIVES",
    "PlantFileError",
    "PlantScenario",
    "StartExperiment",
    "load_model_arg",
    "load_plant",
    "parse_plant",
    "plant_data",
]

DESIGN_OBJECTIVES = ("auto", "precision", "discrimination")
_TOP = {"name", "description", "model", "effects", "parameters", "noise", "experiments", "design", "batches"}
# what the loop decides itself in every round's POST /design: not for the plant file
_DESIGN_OWN = {"rivals", "experiment_id", "id", "seed"}


class PlantFileError(IgbtError):
    """A PLANT.json (or ``--model``) that cannot be used; ``field`` names the fault."""


@dataclass(frozen=True)
class StartExperiment:
    """A starting experiment: its ``POST /experiments`` body and its sampling times per output."""

    body: dict[str, Any]
    experiment: Experiment
    t_samples: dict[str, tuple[float, ...]]


@dataclass(frozen=True)
class PlantScenario:
    """A parsed PLANT.json. ``model``: the plant's full model (base + hidden ``effects``);
    ``theta``: its true parameter values (linear, in ``model.parameter_names`` order);
    ``design``: the ``POST /design`` options of every round (``objective`` auto | precision |
    discrimination); ``batches``: measurements of an experiment are posted in this many batches."""

    name: str
    base_name: str
    model: ModelSpec
    effects: tuple[tuple[str, str], ...]
    theta: np.ndarray
    noise: NoiseModel
    experiments: tuple[StartExperiment, ...]
    design: dict[str, Any]
    objective: str
    batches: int

    @property
    def hidden(self) -> tuple[str, ...]:
        """The hidden effects as ``effect:target`` labels."""
        return tuple(f"{e}:{t}" for e, t in self.effects)

    def true_parameters(self) -> dict[str, float]:
        return {n: float(v) for n, v in zip(self.model.parameter_names, self.theta, strict=True)}

    def summary(self) -> dict[str, Any]:
        """What the loop's JSON says about the plant."""
        return {"name": self.name, "model": self.base_name, "hidden": list(self.hidden),
                "parameters": self.true_parameters(), "noise": self.noise.to_dict(),
                "experiments": [s.experiment.id for s in self.experiments], "objective": self.objective}


# ------------------------------------------------------------------------------------- loading
def load_plant(path: str | Path) -> PlantScenario:
    """Read and check a PLANT.json file."""
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise PlantFileError(f"cannot read {p}: {exc.strerror or exc}", field="plant") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise PlantFileError(f"invalid JSON ({exc.msg}, line {exc.lineno})", field="plant") from None
    return parse_plant(data)


def load_model_arg(text: str, field: str = "model") -> ModelSpec:
    """A built-in model name, a ModelSpec JSON file, or an inline ModelSpec object (a mapping)."""
    try:
        if isinstance(text, Mapping):
            return ModelSpec.from_json(dict(text))
        path = Path(text)
        if path.suffix == ".json" or path.exists():
            return ModelSpec.from_json(json.loads(path.read_text()))
        return get_builtin(text)
    except IgbtError as exc:
        inner = exc.field if exc.field and exc.field != "model" else ""  # get_builtin names "model" itself
        raise PlantFileError(exc.message, field=f"{field}.{inner}" if inner else field) from None
    except (KeyError, ValueError) as exc:  # an unknown built-in name, or a file that is not JSON
        raise PlantFileError(str(exc).strip("'\""), field=field) from None
    except OSError as exc:
        raise PlantFileError(f"cannot read {text}: {exc.strerror or exc}", field=field) from None


def parse_plant(data: Any) -> PlantScenario:
    """Check a PLANT.json document; raises :class:`PlantFileError` naming the field."""
    if not isinstance(data, Mapping):
        raise PlantFileError("must be a JSON object", field="plant")
    unknown = sorted(set(data) - _TOP)
    if unknown:
        raise PlantFileError(f"unknown field (known: {', '.join(sorted(_TOP))})", field=unknown[0])
    for req in ("model", "parameters", "noise", "experiments"):
        if req not in data:
            raise PlantFileError("required", field=req)
    base = load_model_arg(data["model"], "model")
    effects = _effects(data.get("effects", []))
    spec = _plant_model(base, effects)
    theta = _parameters(spec, data["parameters"])
    noise = _noise(spec, data["noise"])
    experiments = tuple(_experiment(spec, noise, b, f"experiments[{i}]")
                        for i, b in enumerate(_list(data["experiments"], "experiments")))
    ids = [s.experiment.id for s in experiments]
    dup = next((i for i in ids if ids.count(i) > 1), None)
    if dup is not None:
        raise PlantFileError(f"experiment id {dup!r} is used twice", field="experiments")
    design, objective = _design(data.get("design", {}))
    batches = data.get("batches", 3)
    if not isinstance(batches, int) or isinstance(batches, bool) or not 1 <= batches <= 100:
        raise PlantFileError("must be an integer from 1 to 100", field="batches")
    name = data.get("name", base.name)
    if not isinstance(name, str):
        raise PlantFileError("must be a string", field="name")
    return PlantScenario(name, base.name, spec, effects, theta, noise, experiments, design, objective, batches)


def _list(value: Any, field: str) -> list[Any]:
    if not isinstance(value, list) or not value:
        raise PlantFileError("must be a non-empty list", field=field)
    return value


def _effects(value: Any) -> tuple[tuple[str, str], ...]:
    if not isinstance(value, list):
        raise PlantFileError('must be a list of {"effect", "target"}', field="effects")
    out = []
    for i, e in enumerate(value):
        where = f"effects[{i}]"
        if not isinstance(e, Mapping):
            raise PlantFileError('must be an object {"effect", "target"}', field=where)
        extra = sorted(set(e) - {"effect", "target"})
        if extra:
            raise PlantFileError("unknown field", field=f"{where}.{extra[0]}")
        for key in ("effect", "target"):
            if not isinstance(e.get(key), str) or not e.get(key):
                raise PlantFileError("required (a string)", field=f"{where}.{key}")
        out.append((str(e["effect"]), str(e["target"])))
    return tuple(out)


def _plant_model(base: ModelSpec, effects: Sequence[tuple[str, str]]) -> ModelSpec:
    from igbt_core.discovery import apply_effect

    spec = base
    for i, (effect, target) in enumerate(effects):
        try:
            spec = apply_effect(spec, effect, target)
        except IgbtError as exc:
            key = "effect" if exc.field == "effect" else "target"
            raise PlantFileError(exc.message, field=f"effects[{i}].{key}") from None
    return spec


def _parameters(spec: ModelSpec, value: Any) -> np.ndarray:
    if not isinstance(value, Mapping):
        raise PlantFileError("must be an object {name: true value}", field="parameters")
    unknown = sorted(set(value) - set(spec.parameter_names))
    if unknown:
        raise PlantFileError(f"the plant model has no parameter {unknown[0]!r} "
                             f"(it has {', '.join(spec.parameter_names)})", field=f"parameters.{unknown[0]}")
    out = []
    for p in spec.parameters:
        where = f"parameters.{p.name}"
        if p.name not in value:
            raise PlantFileError("required: the true value of every parameter of the plant", field=where)
        v = value[p.name]
        if not isinstance(v, int | float) or isinstance(v, bool) or not math.isfinite(v) or v <= 0:
            raise PlantFileError("must be a finite number > 0", field=where)
        if not p.lower <= v <= p.upper:
            raise PlantFileError(f"{v:g} is outside the prior bounds [{p.lower:g}, {p.upper:g}]: no estimate could "
                                 "reach it", field=where)
        out.append(float(v))
    return np.array(out)


def _noise(spec: ModelSpec, value: Any) -> NoiseModel:
    if not isinstance(value, Mapping) or set(value) != {"a", "b"}:
        raise PlantFileError("must be an object with exactly the keys 'a' and 'b' (as --noise of igbt diagnose)",
                             field="noise")
    for key in ("a", "b"):
        if not isinstance(value[key], Mapping):
            raise PlantFileError("must be an object {output: coefficient}", field=f"noise.{key}")
        for out, v in value[key].items():
            if out not in spec.output_names:
                raise PlantFileError(f"the model has no output {out!r}", field=f"noise.{key}.{out}")
            if not isinstance(v, int | float) or isinstance(v, bool) or not math.isfinite(v) or v < 0:
                raise PlantFileError("must be a finite number ≥ 0", field=f"noise.{key}.{out}")
    try:
        return NoiseModel.from_dict(value)
    except (ValueError, TypeError) as exc:
        raise PlantFileError(str(exc), field="noise") from None


def _experiment(spec: ModelSpec, noise: NoiseModel, body: Any, where: str) -> StartExperiment:
    from igbt_core.study.dataset import experiment_from_body

    if not isinstance(body, Mapping):
        raise PlantFileError("must be an object (a POST /experiments body with t_samples)", field=where)
    body = dict(body)
    if "t_samples" not in body:
        raise PlantFileError("required: the sampling times (a list, or {output: [times]})", field=f"{where}.t_samples")
    samples = body.pop("t_samples")
    try:
        exp = experiment_from_body(body, where)
    except IgbtError as exc:
        raise PlantFileError(exc.message, field=exc.field) from None
    t_samples = _samples(samples, exp, noise, f"{where}.t_samples")
    _check_simulable(spec, exp, where)
    return StartExperiment(body, exp.with_t_out(()), t_samples)


def _samples(value: Any, exp: Experiment, noise: NoiseModel, where: str) -> dict[str, tuple[float, ...]]:
    if isinstance(value, list):
        value = {o: value for o in noise.outputs}
    if not isinstance(value, Mapping) or not value:
        raise PlantFileError("must be a list of times or an object {output: [times]}", field=where)
    out = {}
    for output, times in value.items():
        if output not in noise.outputs:
            raise PlantFileError(f"the noise model has no output {output!r} (measured outputs need one)",
                                 field=f"{where}.{output}")
        if not isinstance(times, list) or not times:
            raise PlantFileError("must be a non-empty list of times", field=f"{where}.{output}")
        for k, t in enumerate(times):
            if not isinstance(t, int | float) or isinstance(t, bool) or not exp.t0 < t <= exp.t_end:
                raise PlantFileError(f"must be a time in ({exp.t0:g}, {exp.t_end:g}]", field=f"{where}.{output}[{k}]")
        out[str(output)] = tuple(sorted({float(t) for t in times}))
    return out


def _check_simulable(spec: ModelSpec, exp: Experiment, where: str) -> None:
    """States, inputs and constants of the experiment against the plant model (no simulation)."""
    from igbt_core.simulate.experiment import initial_state_vector, segments
    from igbt_core.simulate.initial_states import extend_experiments

    try:
        full = extend_experiments(spec, [exp])[0]
        system = spec.to_symbolic()
        initial_state_vector(system, full)
        segments(system, full, spec.constants)
    except IgbtError as exc:
        raise PlantFileError(exc.message, field=f"{where}.{exc.field}" if exc.field else where) from None


def _design(value: Any) -> tuple[dict[str, Any], str]:
    """The per-round ``POST /design`` options, checked with the service's own request model."""
    from pydantic import ValidationError

    from service.design_schemas import DesignCreate

    if not isinstance(value, Mapping):
        raise PlantFileError("must be an object (POST /design options)", field="design")
    opts = dict(value)
    objective = opts.pop("objective", "auto")
    if objective not in DESIGN_OBJECTIVES:
        raise PlantFileError(f"must be one of {', '.join(DESIGN_OBJECTIVES)}", field="design.objective")
    own = sorted(set(opts) & _DESIGN_OWN)
    if own:
        raise PlantFileError("chosen by the loop in every round, not in the plant file", field=f"design.{own[0]}")
    try:
        DesignCreate.model_validate({**opts, "objective": "precision"})
    except ValidationError as exc:
        first = exc.errors()[0]
        loc = ".".join(str(p) for p in first["loc"])
        raise PlantFileError(str(first["msg"]), field=f"design.{loc}" if loc else "design") from None
    return opts, str(objective)


# ----------------------------------------------------------------------------------- the plant
def plant_data(plant: PlantScenario, experiment: Experiment, t_samples: Mapping[str, Sequence[float]],
               rng: np.random.Generator) -> list[Measurement]:
    """The plant's noisy measurements of ``experiment`` at ``t_samples`` (draws from ``rng``),
    sorted by time then output."""
    from igbt_core.design.loop import Plant, plant_measurements
    from igbt_core.design.space import DesignPoint

    point = DesignPoint(experiment.with_t_out(()), {o: tuple(float(t) for t in ts) for o, ts in t_samples.items()})
    out = plant_measurements(Plant(plant.model, plant.theta, plant.noise), point, rng)
    return sorted(out, key=lambda m: (m.t, m.output))

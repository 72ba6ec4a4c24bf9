"""Checks of experiments and inputs against the study's model (before anything is stored).

Parsing a spec and building its symbolic system is the slow part; a :class:`ModelCache` (one per
app: ``app.state.models``) keeps the last few by content hash.

Physical limits (see ``docs/api.md``, "Physical and numerical limits"): an experiment's states
declared ``nonnegative`` (the spec's default) start ≥ 0, a volume (a state that divides an output,
``c_X = m_X/V``, or a state named ``V``) starts > 0; every input is a feed: finite, ≥ 0 and at most
:data:`INPUT_MAX`; initial values and constants have magnitude ≤ :data:`MAGNITUDE_MAX`; every time
(``t0``, ``t_end``, ``t_out``, piece bounds) has magnitude ≤ :data:`T_MAX` h. A measurement's
value has magnitude ≤ min(:data:`MAGNITUDE_MAX`, :data:`VALUE_SCALE_FACTOR` × the experiment's
scale); its σ is ≥ :data:`SIGMA_REL_FLOOR` × the noise model's σ at that value and ≥
:data:`SIGMA_ABS_FLOOR`; a non-negative output (a non-negative state, or one per volume) is not below
−:data:`NEGATIVE_SIGMAS` σ.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Mapping, Sequence
from typing import Any

import sympy as sp

from igbt_core.estimation.noise import NoiseModel
from igbt_core.models import ModelSpec, SpecError, SymbolicSystem
from igbt_core.simulate import Experiment, ExperimentError
from igbt_core.simulate.experiment import initial_state_vector, segments
from igbt_core.simulate.feeds import normalise_inputs
from igbt_core.simulate.initial_states import extend_experiments

from .errors import ImmutablePastError, InputValidationError, from_core_error

__all__ = [
    "INPUT_MAX", "MAGNITUDE_MAX", "NEGATIVE_SIGMAS", "SIGMA_ABS_FLOOR", "SIGMA_REL_FLOOR", "T_MAX",
    "VALUE_SCALE_FACTOR", "MeasurementLimits", "ModelCache", "check_measurement", "check_past_unchanged",
    "check_past_withdrawals", "measurement_limits", "normalised_inputs", "validate_experiment",
]

Pieces = Sequence[Sequence[float]]

T_MAX = 1e5  # h (≈ 11 years): any time of an experiment
INPUT_MAX = 1e6  # an input (feed) value, in the input's unit (L/h for fedbatch's u_S)
MAGNITUDE_MAX = 1e12  # initial values, constants, measured values and σ, in their units
VALUE_SCALE_FACTOR = 1e6  # a measured |value| ≤ this × the experiment's scale (see measurement_limits)
SIGMA_REL_FLOOR = 1e-6  # σ ≥ this × the noise model's σ at the value
SIGMA_ABS_FLOOR = 1e-30  # σ ≥ this in any case (1/σ² stays far from overflow)
NEGATIVE_SIGMAS = 5.0  # a non-negative output may read down to −5σ (noise), not below


class ModelCache:
    """Parsed specs and their symbolic systems by content hash (at most ``size``; thread-safe)."""

    def __init__(self, size: int = 64) -> None:
        self.size = size
        self._entries: dict[str, tuple[ModelSpec, SymbolicSystem]] = {}
        self._lock = threading.Lock()

    def get(self, spec_json: Mapping[str, Any]) -> tuple[ModelSpec, SymbolicSystem]:
        """The parsed spec and its symbolic system (``SpecError`` for an invalid spec)."""
        spec = ModelSpec.from_json(dict(spec_json))
        key = spec.content_hash()
        with self._lock:
            hit = self._entries.get(key)
        if hit is not None:
            return hit
        hit = (spec, spec.to_symbolic())
        with self._lock:
            if len(self._entries) >= self.size:
                self._entries.clear()
            self._entries[key] = hit
        return hit


def validate_experiment(spec_json: Mapping[str, Any], data: Mapping[str, Any], *,
                        models: ModelCache | None = None) -> Experiment:
    """An ``igbt_core`` Experiment from ``data``, checked against the model (states, inputs,
    constants); raises ``InputValidationError`` naming the field. States added by effects (``lag``'s
    ``a_X``) may be omitted: their default initial value comes from the spec. ``models``: the
    app's cache of parsed specs (``None``: parse here)."""
    spec, system = (models if models is not None else ModelCache(size=1)).get(spec_json)
    try:
        _check_physical(spec, system, data)
        exp = Experiment(
            id=data["id"], role=data["role"], initial_state=dict(data["initial_state"]), t_end=float(data["t_end"]),
            group=data.get("group"),
            t_out=tuple(sorted(data.get("t_out", ()))), inputs={k: [list(p) for p in v] for k, v in
                                                                data["inputs"].items()},
            constants=dict(data["constants"]), t0=float(data.get("t0", 0.0)),
            withdrawals=[list(w) for w in data.get("withdrawals") or ()],
        )
        try:
            initial_state_vector(system, exp)
        except ExperimentError as exc:  # a state added by an effect (lag's a_X) has a default initial value
            state = (exc.field or "").removeprefix("initial_state.")
            if f"{state}_0" not in spec.constants and f"{state}_0" not in exp.constants:
                raise
            initial_state_vector(system, extend_experiments(spec, [exp])[0])
        segments(system, exp, spec.constants)
    except (ExperimentError, SpecError) as exc:
        raise from_core_error(exc) from None
    return exp


def validate_group(stored_config: Mapping[str, Any], data: Mapping[str, Any]) -> None:
    """Refuse an experiment the study's per-group parameters cannot place (``igbt_core.estimation.
    groups``): no ``group`` or one not listed in ``per_group`` (422 naming ``group``), or a group
    indicator given as a constant (naming ``constants.<name>``)."""
    from igbt_core.estimation.groups import INDICATOR_PREFIX, PerGroup

    per_group = PerGroup.from_json(stored_config.get("per_group"))
    fault = per_group.group_fault(data.get("group"))
    if fault is not None:
        raise InputValidationError(fault, field="group")
    if per_group:
        for name in data.get("constants", {}):
            if name.startswith(INDICATOR_PREFIX):
                raise InputValidationError("group indicators are set from the experiment's group, not given",
                                           field=f"constants.{name}")


def _state_of(system: SymbolicSystem, key: str) -> tuple[str | None, str | None]:
    """``(state, volume)`` behind an initial-state key or output: a state is itself (no volume);
    an output ``m/V`` is ``(m, V)``, an output ``m`` is ``(m, None)``; anything else ``(None, None)``."""
    if key in system.state_names:
        return key, None
    if key not in system.output_names:
        return None, None
    num, den = sp.fraction(sp.together(system.outputs[system.output_names.index(key)]))
    if not (isinstance(num, sp.Symbol) and num.name in system.state_names):
        return None, None
    if den == 1:
        return num.name, None
    if isinstance(den, sp.Symbol) and den.name in system.state_names:
        return num.name, den.name
    return None, None


def volume_states(system: SymbolicSystem) -> set[str]:
    """States that are volumes: a state dividing an output (``c_X = m_X/V``), or a state named ``V``."""
    out = {"V"} & set(system.state_names)
    for name in system.output_names:
        _, volume = _state_of(system, name)
        if volume is not None:
            out.add(volume)
    return out


def _check_time(value: Any, field: str) -> None:
    if abs(float(value)) > T_MAX:
        raise ExperimentError(f"times must lie within ±{T_MAX:g} h; got {float(value):g}", field=field)


def _check_physical(spec: ModelSpec, system: SymbolicSystem, data: Mapping[str, Any]) -> None:
    """Physical limits of an experiment (module docstring); ``ExperimentError`` naming the field."""
    nonneg = {s.name for s in spec.states if s.nonnegative}
    volumes = volume_states(system)
    for key, raw in dict(data["initial_state"]).items():
        value, field = float(raw), f"initial_state.{key}"
        if not math.isfinite(value) or abs(value) > MAGNITUDE_MAX:
            raise ExperimentError(f"magnitude above {MAGNITUDE_MAX:g}: no cultivation starts there", field=field)
        state, _ = _state_of(system, key)
        if state in volumes and value <= 0:
            raise ExperimentError(f"{state} is a volume and must be > 0; got {value:g}", field=field)
        if state in nonneg and value < 0:
            raise ExperimentError(f"must be ≥ 0 ({state} is a non-negative state); got {value:g}", field=field)
    for key, raw in dict(data.get("constants") or {}).items():
        if abs(float(raw)) > MAGNITUDE_MAX:
            raise ExperimentError(f"magnitude above {MAGNITUDE_MAX:g}", field=f"constants.{key}")
    for key in ("t0", "t_end"):
        if key in data:
            _check_time(data[key], key)
    for i, t in enumerate(data.get("t_out") or ()):
        _check_time(t, f"t_out[{i}]")
    for name, pieces in dict(data.get("inputs") or {}).items():
        for i, piece in enumerate(pieces):
            if len(piece) != 3:
                continue  # the core check names the malformed piece
            _check_time(piece[0], f"inputs.{name}[{i}][0]")
            _check_time(piece[1], f"inputs.{name}[{i}][1]")
            v = float(piece[2])
            if not math.isfinite(v) or v < 0 or v > INPUT_MAX:
                raise ExperimentError(f"an input is a feed: must be within [0, {INPUT_MAX:g}]; got {v:g}",
                                      field=f"inputs.{name}[{i}][2]")
    for i, item in enumerate(data.get("withdrawals") or ()):
        if len(item) != 2:
            continue  # the core check names the malformed withdrawal
        _check_time(item[0], f"withdrawals[{i}][0]")
        if abs(float(item[1])) > MAGNITUDE_MAX:
            raise ExperimentError(f"magnitude above {MAGNITUDE_MAX:g}", field=f"withdrawals[{i}][1]")


def normalised_inputs(inputs: Mapping[str, Any]) -> dict[str, list[list[float]]]:
    """A body's inputs as pieces: feed profiles (``{"accumulated": …}``, ``{"exponential": …}``) are
    converted by :mod:`igbt_core.simulate.feeds` (what is stored and served); 422 naming the field."""
    try:
        return normalise_inputs(inputs)
    except ExperimentError as exc:
        raise from_core_error(exc) from None


def check_past_withdrawals(old: Sequence[Sequence[float]], new: Sequence[Sequence[float]],
                           t_lock: float | None) -> None:
    """Raise :class:`ImmutablePastError` (``field`` ``withdrawals``) if the withdrawals at or before
    ``t_lock`` (the latest measurement time) differ between ``old`` and ``new``."""
    if t_lock is None:
        return

    def past(ws: Sequence[Sequence[float]]) -> list[tuple[float, float]]:
        return sorted((float(t), float(v)) for t, v in ws if float(t) <= t_lock)

    if past(old) != past(new):
        raise ImmutablePastError(f"withdrawals at or before the latest measurement (t={t_lock:g}) cannot change",
                                 field="withdrawals")


class MeasurementLimits:
    """What one experiment's measurements may be (module docstring): built once per request by
    :func:`measurement_limits`, applied per measurement by :func:`check_measurement`."""

    def __init__(self, noise: NoiseModel | None, value_max: float, nonnegative_outputs: set[str]) -> None:
        self.noise = noise
        self.value_max = value_max
        self.nonnegative_outputs = nonnegative_outputs


_MODEL_FACTS: dict[str, tuple[frozenset[str], float]] = {}  # content hash → (non-negative outputs, constants' scale)
_MODEL_FACTS_LOCK = threading.Lock()


def _model_facts(spec_json: Mapping[str, Any], content_hash: str | None,
                 models: ModelCache | None) -> tuple[frozenset[str], float]:
    """The non-negative outputs of a model and the largest magnitude of its constants, by content
    hash (ingest then neither parses the spec nor runs sympy once the model is known)."""
    if content_hash is not None:
        with _MODEL_FACTS_LOCK:
            hit = _MODEL_FACTS.get(content_hash)
        if hit is not None:
            return hit
    spec, system = (models if models is not None else ModelCache(size=1)).get(spec_json)
    nonneg = {s.name for s in spec.states if s.nonnegative}
    volumes = volume_states(system)
    outputs = set()
    for name in system.output_names:
        state, volume = _state_of(system, name)
        if state in nonneg and (volume is None or volume in volumes):
            outputs.add(name)
    facts = (frozenset(outputs), max([0.0, *(abs(float(v)) for v in spec.constants.values())]))
    if content_hash is not None:
        with _MODEL_FACTS_LOCK:
            if len(_MODEL_FACTS) >= 256:
                _MODEL_FACTS.clear()
            _MODEL_FACTS[content_hash] = facts
    return facts


def measurement_limits(spec_json: Mapping[str, Any], noise_json: Mapping[str, Any] | None,
                       initial_state: Mapping[str, float], constants: Mapping[str, float], *,
                       models: ModelCache | None = None, content_hash: str | None = None) -> MeasurementLimits:
    """The limits for the measurements of one experiment. The experiment's scale is the largest of
    1, its initial values, its constants and the model's constants (magnitudes): no state of a
    cultivation grows a million-fold beyond what it starts with or is fed (``c_S_in``).
    ``content_hash``: the model version's hash, to reuse what is known of the model."""
    outputs, model_scale = _model_facts(spec_json, content_hash, models)
    scale = max([1.0, model_scale, *(abs(float(v)) for v in initial_state.values()),
                 *(abs(float(v)) for v in constants.values())])
    noise = NoiseModel.from_dict(noise_json) if noise_json else NoiseModel.case_study()
    return MeasurementLimits(noise, min(MAGNITUDE_MAX, VALUE_SCALE_FACTOR * scale), set(outputs))


def check_measurement(limits: MeasurementLimits, field: str, output: str, value: float,
                      sigma: float | None) -> None:
    """Raise :class:`InputValidationError` naming ``{field}value`` or ``{field}sigma`` for an
    implausible measurement (``field``: a prefix, ``measurements[3].`` or empty)."""
    if abs(value) > limits.value_max:
        raise InputValidationError(
            f"|value| above {limits.value_max:g}: no state of this experiment can reach it", field=f"{field}value")
    noise_sigma = None
    if limits.noise is not None and output in limits.noise.outputs:
        noise_sigma = float(limits.noise.sigma(output, value))
    if sigma is not None:
        if not (math.isfinite(sigma) and sigma > 0):
            raise InputValidationError("must be a positive finite number", field=f"{field}sigma")
        if sigma > MAGNITUDE_MAX:
            raise InputValidationError(f"above {MAGNITUDE_MAX:g}", field=f"{field}sigma")
        floor = max(SIGMA_ABS_FLOOR, SIGMA_REL_FLOOR * noise_sigma if noise_sigma else 0.0)
        if sigma < floor:
            raise InputValidationError(
                f"σ {sigma:g} is below the floor {floor:g} ({SIGMA_REL_FLOOR:g} × the noise model's σ at this "
                f"value, at least {SIGMA_ABS_FLOOR:g})", field=f"{field}sigma")
    if output in limits.nonnegative_outputs:
        spread = max(sigma or 0.0, noise_sigma or 0.0)
        if value < -NEGATIVE_SIGMAS * spread:
            raise InputValidationError(
                f"{output} cannot be negative beyond the noise: {value:g} < −{NEGATIVE_SIGMAS:g}σ "
                f"(σ = {spread:g})", field=f"{field}value")


def _value_at(pieces: Pieces, t: float) -> float:
    return sum(float(v) for a, b, v in pieces if float(a) < t < float(b))


def check_past_unchanged(old: Mapping[str, Pieces], new: Mapping[str, Pieces], t_lock: float | None,
                         t0: float) -> None:
    """Raise :class:`ImmutablePastError` if any input differs from ``old`` on ``[t0, t_lock]``.

    The inputs are compared as functions of time, so a piece may be split at ``t_lock`` or
    later; ``field`` names the first new piece (or the input) that rewrites the past.
    """
    if t_lock is None or t_lock <= t0:
        return
    for name in sorted(set(old) | set(new)):
        a, b = old.get(name, []), new.get(name, [])
        cuts = {t0, t_lock} | {float(z) for p in (*a, *b) for z in p[:2] if t0 < float(z) < t_lock}
        times = sorted(cuts)
        for lo, hi in zip(times[:-1], times[1:]):
            mid = 0.5 * (lo + hi)
            va, vb = _value_at(a, mid), _value_at(b, mid)
            if not math.isclose(va, vb, rel_tol=1e-12, abs_tol=1e-15):
                idx = next((i for i, p in enumerate(b) if float(p[0]) < mid < float(p[1])), None)
                field = f"inputs.{name}[{idx}]" if idx is not None else f"inputs.{name}"
                raise ImmutablePastError(
                    f"inputs before t={t_lock:g} (the latest measurement) cannot change: {name} on "
                    f"[{lo:g}, {hi:g}] would change from {va:g} to {vb:g}", field=field)

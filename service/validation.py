"""Checks of experiments and inputs against the study's model (before anything is stored)."""

from __future__ import annotations

import math
import threading
from collections.abc import Mapping, Sequence
from typing import Any

from igbt_core.models import ModelSpec, SpecError, SymbolicSystem
from igbt_core.simulate import Experiment, ExperimentError
from igbt_core.simulate.experiment import initial_state_vector, segments
from igbt_core.simulate.initial_states import extend_experiments

from .errors import ImmutablePastError, from_core_error

__all__ = ["check_past_unchanged", "model_for", "validate_experiment"]

Pieces = Sequence[Sequence[float]]

_cache: dict[str, tuple[ModelSpec, SymbolicSystem]] = {}
_cache_lock = threading.Lock()


def model_for(spec_json: Mapping[str, Any]) -> tuple[ModelSpec, SymbolicSystem]:
    """The parsed spec and its symbolic system, cached by content hash."""
    spec = ModelSpec.from_json(dict(spec_json))
    key = spec.content_hash()
    with _cache_lock:
        hit = _cache.get(key)
    if hit is not None:
        return hit
    hit = (spec, spec.to_symbolic())
    with _cache_lock:
        if len(_cache) > 64:
            _cache.clear()
        _cache[key] = hit
    return hit


def validate_experiment(spec_json: Mapping[str, Any], data: Mapping[str, Any]) -> Experiment:
    """An ``igbt_core`` Experiment from ``data``, checked against the model (states, inputs,
    constants); raises ``InputValidationError`` naming the field. States added by effects (``lag``'s
    ``a_X``) may be omitted: their default initial value comes from the spec."""
    spec, system = model_for(spec_json)
    try:
        exp = Experiment(
            id=data["id"], role=data["role"], initial_state=dict(data["initial_state"]), t_end=float(data["t_end"]),
            t_out=tuple(sorted(data.get("t_out", ()))), inputs={k: [list(p) for p in v] for k, v in
                                                                data["inputs"].items()},
            constants=dict(data["constants"]), t0=float(data.get("t0", 0.0)),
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

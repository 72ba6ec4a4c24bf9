"""Checks of experiments and inputs against the study's model (before anything is stored).

Parsing a spec and building its symbolic system is the slow part; a :class:`ModelCache` (one per
app: ``app.state.models``) keeps the last few by content hash.
"""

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

__all__ = ["ModelCache", "check_past_unchanged", "validate_experiment"]

Pieces = Sequence[Sequence[float]]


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

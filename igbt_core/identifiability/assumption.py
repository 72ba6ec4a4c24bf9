"""The assumptions under which a study's M_id is computed: one value, stored with the study.

``IdentifiabilityAssumption`` is the study setting ``identifiability`` (see docs/models.md):

* ``initial_conditions``: ``"unknown"`` (the default: STRIKE-GOLDD's, and the paper's Table III),
  ``"known"`` (every experiment gives the initial state, as igbt's experiments do), or the names of
  the states whose initial values are known;
* ``inputs``: ``"constant"`` (one segment with ``u' = 0``, the default) or ``"time_varying"``
  (generic input time courses: ``u, u', u'', …`` generic);
* ``known_values``: values that are known exactly, e.g. a zero initial product ``{"m_P": 0}`` or a
  feed that is never switched on ``{"u_S": 0}``; they fix the analysis point instead of a random
  one, and the result's ``assumption`` text names them.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from igbt_core.errors import ConfigError
from igbt_core.identifiability._modes import INITIAL_CONDITION_MODES, INPUT_MODES

if TYPE_CHECKING:  # sympy and the rank test load only when an analysis runs (CLI start-up)
    import numpy as np

    from igbt_core.identifiability.structural import IdentifiabilityResult
    from igbt_core.models.symbolic import SymbolicSystem

__all__ = ["IdentifiabilityAssumption"]

_FIELD = "identifiability"
_KEYS = ("initial_conditions", "inputs", "known_values")
_MAX_KNOWN_VALUES = 200


@dataclass(frozen=True)
class IdentifiabilityAssumption:
    """How the structural rank test treats initial states and inputs (a study setting)."""

    initial_conditions: str | tuple[str, ...] = "unknown"
    inputs: str = "constant"
    known_values: tuple[tuple[str, float], ...] = ()

    def __post_init__(self) -> None:
        if isinstance(self.initial_conditions, str) and self.initial_conditions not in INITIAL_CONDITION_MODES:
            raise ConfigError('must be "unknown", "known" or a list of state names',
                              field=f"{_FIELD}.initial_conditions")
        if self.inputs not in INPUT_MODES:
            raise ConfigError(f"must be one of {', '.join(map(repr, INPUT_MODES))}", field=f"{_FIELD}.inputs")
        for name, value in self.known_values:
            if not math.isfinite(value):
                raise ConfigError("must be a finite number", field=f"{_FIELD}.known_values.{name}")

    @property
    def is_default(self) -> bool:
        return self == IdentifiabilityAssumption()

    def restricted_to(self, system: SymbolicSystem) -> IdentifiabilityAssumption:
        """The same assumption for another model: names it lacks are dropped (e.g. after an edit)."""
        symbols = _symbols(system)
        ics = self.initial_conditions
        if not isinstance(ics, str):
            ics = tuple(s for s in ics if s in system.state_names)
        known = tuple((k, v) for k, v in self.known_values if k in symbols)
        return IdentifiabilityAssumption(ics, self.inputs, known)

    def check(self, system: SymbolicSystem) -> None:
        """Refuse names that are not the model's (a :class:`ConfigError` naming the field)."""
        if not isinstance(self.initial_conditions, str):
            for name in self.initial_conditions:
                if name not in system.state_names:
                    raise ConfigError(f"{name!r} is not a state of the model (states: {', '.join(system.state_names)})",
                                      field=f"{_FIELD}.initial_conditions")
        symbols = _symbols(system)
        nonnegative = {s.name for s, flag in zip(system.states, system.nonnegative, strict=True) if flag}
        for name, value in self.known_values:
            if name not in symbols:
                raise ConfigError("not a state, parameter, input or constant of the model",
                                  field=f"{_FIELD}.known_values.{name}")
            if name in nonnegative and value < 0:
                raise ConfigError("the state is declared non-negative", field=f"{_FIELD}.known_values.{name}")

    def analyse(self, system: SymbolicSystem, rng: np.random.Generator | None = None) -> IdentifiabilityResult:
        """The structural rank test under this assumption (seed 0 unless ``rng`` is given)."""
        import numpy as np

        from igbt_core.identifiability.structural import structural_identifiability

        self.check(system)
        known: str | Sequence[str] = (self.initial_conditions if isinstance(self.initial_conditions, str)
                                      else list(self.initial_conditions))
        return structural_identifiability(
            system,
            initial_conditions=known,
            inputs=self.inputs,
            known_values=dict(self.known_values) or None,
            rng=np.random.default_rng(0) if rng is None else rng,
        )

    def m_id(self, system: SymbolicSystem) -> tuple[np.ndarray, str]:
        """M_id (outputs × parameters, int8) and its assumption text. A model the rank test cannot
        analyse (a term such as ``sqrt``, ``abs``, ``min``, ``max``) gets the conservative matrix
        of zeros — no output tightens any parameter, so IG tightening keeps the prior bounds — and
        a text that says why, instead of failing every job."""
        import numpy as np

        try:
            result = self.analyse(system)
        except ValueError as exc:
            zeros = np.zeros((len(system.output_names), len(system.parameter_names)), dtype=np.int8)
            return zeros, f"not analysed ({exc}); M_id = 0: no output tightens any parameter (prior bounds kept)"
        return result.m_id.astype(np.int8), result.assumption

    def to_json(self) -> dict[str, Any]:
        ics = self.initial_conditions
        return {
            "initial_conditions": ics if isinstance(ics, str) else list(ics),
            "inputs": self.inputs,
            "known_values": dict(self.known_values),
        }

    @classmethod
    def from_json(cls, data: Any) -> IdentifiabilityAssumption:
        """From the JSON form (missing keys take their defaults); errors name the field."""
        if data is None:
            return cls()
        if not isinstance(data, Mapping):
            raise ConfigError("must be an object", field=_FIELD)
        unknown = sorted(set(data) - set(_KEYS))
        if unknown:
            raise ConfigError(f"unknown field (allowed: {', '.join(_KEYS)})", field=f"{_FIELD}.{unknown[0]}")
        return cls(
            initial_conditions=_initial_conditions(data.get("initial_conditions", "unknown")),
            inputs=_text(data.get("inputs", "constant"), "inputs"),
            known_values=_known_values(data.get("known_values", {})),
        )


def _symbols(system: SymbolicSystem) -> set[str]:
    """Every name a known value may fix: states, parameters, inputs and constants."""
    return {*system.state_names, *system.parameter_names, *(s.name for s in system.exogenous)}


def _text(value: Any, key: str) -> str:
    if not isinstance(value, str):
        raise ConfigError("must be a string", field=f"{_FIELD}.{key}")
    return value


def _initial_conditions(value: Any) -> str | tuple[str, ...]:
    if isinstance(value, str):
        return value
    if isinstance(value, list) and all(isinstance(v, str) for v in value) and len(value) <= _MAX_KNOWN_VALUES:
        return tuple(value)
    raise ConfigError('must be "unknown", "known" or a list of state names', field=f"{_FIELD}.initial_conditions")


def _known_values(value: Any) -> tuple[tuple[str, float], ...]:
    if not isinstance(value, Mapping) or len(value) > _MAX_KNOWN_VALUES:
        raise ConfigError(f"must be an object {{symbol: number}} of at most {_MAX_KNOWN_VALUES} entries",
                          field=f"{_FIELD}.known_values")
    out = []
    for name, number in value.items():
        if isinstance(number, bool) or not isinstance(number, int | float):
            raise ConfigError("must be a number", field=f"{_FIELD}.known_values.{name}")
        out.append((str(name), float(number)))
    return tuple(sorted(out))

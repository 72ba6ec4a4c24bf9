"""The :class:`Effect` object: a named, parameterised transformation ``ModelSpec → ModelSpec``."""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from igbt_core.discovery.spec_edit import target_suffix
from igbt_core.errors import SpecError
from igbt_core.models.spec import ModelSpec

__all__ = ["ApplyFn", "Effect", "LabelFn", "NestedFn", "StartFn"]

ApplyFn = Callable[[ModelSpec, str, dict[str, Any]], ModelSpec]


StartFn = Callable[[ModelSpec, ModelSpec, str, Mapping[str, float], Mapping[str, float]], dict[str, float]]


LabelFn = Callable[[str, Mapping[str, Any]], str]


NestedFn = Callable[[ModelSpec, ModelSpec], bool]


@dataclass(frozen=True)
class Effect:
    """A named, parameterised model transformation.

    ``kind`` is ``"rate"`` (the target names a rate), ``"derivative"`` (a state) or ``"any"``
    (custom terms). ``nested``: the new parameters at ``nominal`` give back the base model
    (likelihood-ratio tests apply); replacement effects (Contois) are not nested. ``options`` are
    the accepted option names with their defaults; ``start`` gives warm-start values of the new
    parameters from the base estimate and typical values of the model's quantities (default:
    their nominals).
    """

    name: str
    title: str
    description: str
    equation: str
    kind: str
    nested: bool
    options: Mapping[str, Any]
    _candidates: Callable[[ModelSpec], list[str]] = field(repr=False)
    _apply: ApplyFn = field(repr=False)
    start: StartFn | None = field(default=None, repr=False)
    label: LabelFn | None = field(default=None, repr=False)
    nested_check: NestedFn | None = field(default=None, repr=False)

    def targets(self, spec: ModelSpec) -> list[str]:
        """The rates/states of ``spec`` this effect applies to with default options."""
        out = []
        for t in self._candidates(spec):
            try:
                self._apply(spec, t, self._options(None))
            except SpecError:
                continue
            out.append(t)
        return out

    def apply(self, spec: ModelSpec, target: str, options: Mapping[str, Any] | None = None) -> ModelSpec:
        """The extended spec (validated); ``SpecError`` names the field when ``target`` does not fit."""
        spec.validate()
        opts = self._options(options)
        pool = {"rate": spec.rates, "derivative": spec.derivatives}.get(self.kind, {**spec.rates, **spec.derivatives})
        if not isinstance(target, str) or target not in pool:
            what = {"rate": "a rate", "derivative": "a state derivative"}.get(self.kind, "a rate or a state")
            raise SpecError(
                f"{self.name} applies to {what}; {target!r} is not one "
                f"(applicable: {', '.join(self.targets(spec)) or 'none'})",
                field="target",
                token=str(target),
            )
        new = self._apply(spec, target, opts)
        where = "rates" if target in spec.rates and self.kind != "derivative" else "derivatives"
        if self.label is not None:
            label = self.label(target, opts)
        else:
            label = f"{self.name}({target})" if not options else f"{self.name}({target}; {_fmt_options(options)})"
        new = replace(
            new,
            name=f"{spec.name}+{self.name}_{target_suffix(target)}",
            description=(spec.description + f" + {self.title} on {where}.{target}").strip(),
            effects=(*spec.effects, label),
        )
        try:
            return new.validate()
        except SpecError as exc:
            raise SpecError(f"{self.name} on {target}: {exc.message}", field=exc.field, token=exc.token) from None

    def is_nested(self, base: ModelSpec, extended: ModelSpec) -> bool:
        """Whether ``extended`` contains ``base`` at the new parameters' nominal values."""
        return self.nested_check(base, extended) if self.nested_check is not None else self.nested

    def start_values(
        self,
        base: ModelSpec,
        extended: ModelSpec,
        target: str,
        estimate: Mapping[str, float],
        typical: Mapping[str, float],
    ) -> dict[str, float]:
        """Warm-start values (linear, within bounds) of the parameters ``extended`` adds to ``base``."""
        new = {p.name: p for p in extended.parameters if p.name not in base.parameter_names}
        values = {
            n: float(p.nominal if p.nominal is not None else math.sqrt(p.lower * p.upper)) for n, p in new.items()
        }
        if self.start is not None:
            values.update({k: v for k, v in self.start(base, extended, target, estimate, typical).items() if k in new})
        return {n: float(np.clip(v, new[n].lower, new[n].upper)) for n, v in values.items()}

    def to_json(self, spec: ModelSpec | None = None) -> dict[str, Any]:
        out: dict[str, Any] = {
            "name": self.name,
            "title": self.title,
            "description": self.description,
            "equation": self.equation,
            "kind": self.kind,
            "nested": self.nested,
            "options": dict(self.options),
        }
        if spec is not None:
            out["targets"] = self.targets(spec)
        return out

    def _options(self, options: Mapping[str, Any] | None) -> dict[str, Any]:
        if options is None:
            options = {}
        if not isinstance(options, Mapping):
            raise SpecError("must be an object", field="options")
        unknown = set(options) - set(self.options)
        if unknown:
            key = sorted(unknown)[0]
            known = ", ".join(self.options) or "none"
            raise SpecError(f"unknown option of {self.name} (known: {known})", field=f"options.{key}")
        out = dict(self.options)
        out.update({k: v for k, v in options.items() if v is not None})
        for key in ("lower", "upper", "nominal", "epsilon", "initial"):
            v = out.get(key)
            if v is None:
                continue
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise SpecError("must be a finite number", field=f"options.{key}")
            if key != "initial" and v <= 0:
                raise SpecError("must be positive", field=f"options.{key}")
        for key in ("name", "substrate", "biomass", "product", "growth_rate", "state", "rate"):
            v = out.get(key)
            if v is not None and not isinstance(v, str):
                raise SpecError("must be a name (string)", field=f"options.{key}")
        return out


def _fmt_options(options: Mapping[str, Any]) -> str:
    return ", ".join(f"{k}={v}" for k, v in sorted(options.items()))

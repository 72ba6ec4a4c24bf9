"""Replicates and strains: parameters shared by all experiments or estimated once per group.

The study setting ``per_group`` (:class:`PerGroup`) names the parameters estimated once per group of
experiments, e.g. ``{"mu_max": ["s1", "s2", "s3", "s4"]}`` (μ_max per strain); every other parameter
is shared by all experiments. An experiment says which group it belongs to with ``group``.

One mechanism, here and nowhere else: the model is *expanded*. A per-group parameter ``p`` becomes
the parameters ``p__g`` (one per listed group ``g``, same bounds, unit and scale) and the model
uses ``p = Σ_g in_group__g · p__g``, where the constants ``in_group__g`` are the experiment's group
indicators (1 for its own group, 0 for the others), set by :meth:`PerGroup.assign` from the
experiment's ``group``. One compiled kernel then serves every experiment; screening (LHS over all
``p__g`` in log10), IG tightening, the FIM, the CIs and the estimate follow from the expanded model,
whose parameter names (``mu_max__s1`` …) are the names the estimate shows.

Structural identifiability treats the indicators as known constants: the rank test runs on the
model of one group (``in_group__g = 1``, the others 0: the base model with ``p`` renamed ``p__g``)
and each ``p__g`` gets the column of that analysis (:meth:`PerGroup.m_id`); ``p__g`` is tightened
by the elites of group g's data only, and a group without fit data keeps its prior bounds.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

from igbt_core.errors import ConfigError, SpecError
from igbt_core.models.spec import GROUP_PATTERN, SPEC_LIMITS, ModelSpec, Parameter, name_fault

if TYPE_CHECKING:  # the integrator (numba) loads only where experiments are simulated
    import numpy as np

    from igbt_core.estimation.screening import Ranking
    from igbt_core.estimation.tightening import TightenedBox
    from igbt_core.identifiability.assumption import IdentifiabilityAssumption
    from igbt_core.models.symbolic import SymbolicSystem
    from igbt_core.simulate.experiment import Experiment

__all__ = ["GROUP_PATTERN", "INDICATOR_PREFIX", "SEPARATOR", "PerGroup", "group_parameter", "indicator"]

_FIELD = "per_group"
#: between a per-group parameter's name and its group's label: ``mu_max__s1``
SEPARATOR = "__"
#: the group indicator constants: ``in_group__s1`` is 1 in the experiments of group s1, else 0
INDICATOR_PREFIX = "in_group" + SEPARATOR
MAX_GROUPS = 50
_GROUP = re.compile(GROUP_PATTERN)
_IDENTIFIER = re.compile(r"(?<![A-Za-z0-9_.])[A-Za-z_][A-Za-z0-9_]*")


def group_parameter(parameter: str, group: str) -> str:
    """The name of ``parameter``'s copy for ``group`` in the expanded model (``mu_max__s1``)."""
    return f"{parameter}{SEPARATOR}{group}"


def indicator(group: str) -> str:
    """The name of ``group``'s indicator constant (``in_group__s1``)."""
    return f"{INDICATOR_PREFIX}{group}"


@dataclass(frozen=True)
class PerGroup:
    """The ``per_group`` setting: ``(parameter, (group, …))`` pairs in the given order (empty: none)."""

    parameters: tuple[tuple[str, tuple[str, ...]], ...] = ()

    # ------------------------------------------------------------------ the setting
    def __bool__(self) -> bool:
        return bool(self.parameters)

    @property
    def groups(self) -> tuple[str, ...]:
        """Every listed group, in order of first appearance."""
        return tuple(dict.fromkeys(g for _, groups in self.parameters for g in groups))

    @property
    def names(self) -> tuple[str, ...]:
        """The per-group (base) parameters."""
        return tuple(p for p, _ in self.parameters)

    def expanded_names(self) -> dict[str, str]:
        """``{expanded name: base parameter}`` for every ``p__g``."""
        return {group_parameter(p, g): p for p, groups in self.parameters for g in groups}

    def to_json(self) -> dict[str, list[str]]:
        return {p: list(groups) for p, groups in self.parameters}

    @classmethod
    def from_json(cls, data: Any) -> PerGroup:
        """From ``{parameter: [group, …]}`` (``None``: no per-group parameter); errors name the field."""
        if data is None:
            return cls()
        if not isinstance(data, Mapping):
            raise ConfigError("must be an object {parameter: [group, …]}", field=_FIELD)
        if len(data) > SPEC_LIMITS["max_parameters"]:
            raise ConfigError(f"more than {SPEC_LIMITS['max_parameters']} parameters", field=_FIELD)
        out = []
        for name, groups in data.items():
            where = f"{_FIELD}.{name}"
            if not isinstance(name, str) or name_fault(name) is not None:
                raise ConfigError("not a parameter name", field=where)
            if not isinstance(groups, list | tuple) or not groups:
                raise ConfigError("must be a non-empty list of group labels", field=where)
            if len(groups) > MAX_GROUPS:
                raise ConfigError(f"more than {MAX_GROUPS} groups", field=where)
            for i, g in enumerate(groups):
                if not isinstance(g, str) or not _GROUP.fullmatch(g):
                    raise ConfigError(f"a group label must match {GROUP_PATTERN}", field=f"{where}[{i}]")
            if len(set(groups)) != len(groups):
                raise ConfigError("a group is listed twice", field=where)
            out.append((name, tuple(groups)))
        return cls(tuple(out))

    # ------------------------------------------------------------------ the expanded model
    def is_expanded(self, spec: ModelSpec) -> bool:
        """Whether ``spec`` already is this setting's expansion (e.g. a model edited after expansion)."""
        names = set(spec.parameter_names)
        return (not names & set(self.names) and set(self.expanded_names()) <= names
                and all(indicator(g) in spec.constants for g in self.groups))

    def expand(self, spec: ModelSpec) -> ModelSpec:
        """The expanded model (unchanged when there is no per-group parameter or it is expanded
        already). A parameter that is not the model's, or a name the expansion would clash with,
        is a :class:`ConfigError` naming ``per_group.<parameter>``."""
        if not self or self.is_expanded(spec):
            return spec
        for name, _ in self.parameters:
            if name not in spec.parameter_names:
                raise ConfigError(f"not a parameter of the model (parameters: {', '.join(spec.parameter_names)})",
                                  field=f"{_FIELD}.{name}")
        n_expanded = len(spec.parameters) + sum(len(g) - 1 for _, g in self.parameters)
        if n_expanded > SPEC_LIMITS["max_parameters"]:
            raise ConfigError(f"the expanded model would have {n_expanded} parameters (at most "
                              f"{SPEC_LIMITS['max_parameters']})", field=_FIELD)
        listed = dict(self.parameters)
        params: list[Parameter] = []
        for p in spec.parameters:
            if p.name not in listed:
                params.append(p)
                continue
            for g in listed[p.name]:
                text = f"{p.description} (group {g})" if p.description else f"{p.name} of group {g}"
                params.append(replace(p, name=group_parameter(p.name, g), description=text))
        sums = {p: "(" + " + ".join(f"{indicator(g)}*{group_parameter(p, g)}" for g in groups) + ")"
                for p, groups in self.parameters}
        constants = dict(spec.constants) | {indicator(g): 0.0 for g in self.groups}
        try:
            return replace(
                spec,
                parameters=tuple(params),
                constants=constants,
                rates={k: _substitute(v, sums) for k, v in spec.rates.items()},
                derivatives={k: _substitute(v, sums) for k, v in spec.derivatives.items()},
                outputs={k: _substitute(v, sums) for k, v in spec.outputs.items()},
            ).validate()
        except SpecError as exc:
            name = next(iter(self.names))
            raise ConfigError(f"the expanded model is invalid ({exc.field}: {exc.message})",
                              field=f"{_FIELD}.{name}") from None

    # ------------------------------------------------------------------ the experiments
    def assign(self, experiments: Sequence[Experiment]) -> tuple[Experiment, ...]:
        """The experiments with their group indicators set (constants ``in_group__g``). Without
        per-group parameters they are returned as they are. An experiment without a group, or
        whose group is not listed for every per-group parameter, is a :class:`ConfigError` naming
        ``experiments.<id>.group``; one that sets an indicator itself names that constant."""
        if not self:
            return tuple(experiments)
        return tuple(self._assign_one(e) for e in experiments)

    def group_fault(self, group: str | None) -> str | None:
        """Why an experiment of ``group`` cannot be placed (``None``: it can): no group given, or
        a group not listed for every per-group parameter."""
        if not self:
            return None
        if group is None:
            return (f"no group given, but per_group estimates {', '.join(self.names)} per group "
                    f"(groups: {', '.join(self.groups)})")
        for name, groups in self.parameters:
            if group not in groups:
                return f"group {group!r} is not listed for {name} in per_group (listed: {', '.join(groups)})"
        return None

    def _assign_one(self, e: Experiment) -> Experiment:
        where = f"experiments.{e.id}"
        fault = self.group_fault(e.group)
        if fault is not None:
            raise ConfigError(fault, field=f"{where}.group")
        for c in e.constants:
            if c.startswith(INDICATOR_PREFIX):
                raise ConfigError("group indicators are set from the experiment's group, not given",
                                  field=f"{where}.constants.{c}")
        flags = {indicator(g): 1.0 if g == e.group else 0.0 for g in self.groups}
        return replace(e, constants=dict(e.constants) | flags)

    # ------------------------------------------------------------------ identifiability
    def group_system(self, system: SymbolicSystem, group: str) -> SymbolicSystem:
        """The expanded system of one group: its indicator 1, the others 0, the other groups'
        copies and the indicators dropped (the base model with ``p`` renamed ``p__group``)."""
        import sympy as sp

        from igbt_core.models.symbolic import SymbolicSystem

        flags = {c: sp.Integer(1 if c.name == indicator(group) else 0)
                 for c in system.constants if c.name.startswith(INDICATOR_PREFIX)}
        own = {group_parameter(p, group) for p in self.names}
        others = set(self.expanded_names()) - own
        return SymbolicSystem(
            name=system.name,
            states=system.states,
            parameters=tuple(p for p in system.parameters if p.name not in others),
            inputs=system.inputs,
            constants=tuple(c for c in system.constants if c not in flags),
            rhs=tuple(e.subs(flags) for e in system.rhs),
            output_names=system.output_names,
            outputs=tuple(e.subs(flags) for e in system.outputs),
            nonnegative=system.nonnegative,
        )

    def m_id(self, system: SymbolicSystem, assumption: IdentifiabilityAssumption) -> tuple[np.ndarray, str]:
        """M_id (outputs × expanded parameters) with the indicators as known constants: the rank
        test on one group's model (every group's model is the same up to the names), each
        ``p__g`` taking the column of ``p__<that group>``, the shared parameters theirs."""
        import numpy as np

        first = self.groups[0]
        sub = self.group_system(system, first)
        if not assumption.is_default:
            assumption = assumption.restricted_to(sub)
        m_sub, text = assumption.m_id(sub)
        col = {name: j for j, name in enumerate(sub.parameter_names)}
        base_of = self.expanded_names()
        out = np.zeros((len(system.output_names), len(system.parameters)), dtype=np.int8)
        for j, name in enumerate(system.parameter_names):
            source = group_parameter(base_of[name], first) if name in base_of else name
            out[:, j] = m_sub[:, col[source]]
        note = (f"{text}; per-group parameters ({', '.join(self.names)}) analysed on one group's model "
                f"(group indicators known constants), each p__g identifiable only through the "
                f"experiments of group g")
        return out, note

    def tighten(self, samples: np.ndarray, ranking: Ranking, m_id: np.ndarray, spec: ModelSpec,
                fit_experiments: Sequence[Experiment], n_best: int) -> TightenedBox:
        """IG tightening (eq 10) per output *and group*: each (output ℓ, group g) has its elites,
        ranked by Φ_ℓ over the experiments of group g only (``ranking.phi_exp_out``, in the order
        of ``fit_experiments``). The pool of ``p__g`` is the union of group g's elites of the
        outputs that identify it; the pool of a shared parameter the union over every group. A
        group's parameter is thus tightened by its own data only (the other groups' misfit does
        not choose its elites), a group without data keeps its prior bounds, and a shared
        parameter's box holds the elites of every group. ``contributors`` name outputs."""
        import numpy as np

        from igbt_core.estimation.tightening import ig_tightening, output_elites

        assert ranking.phi_exp_out is not None
        base_of = self.expanded_names()
        names, outputs = spec.parameter_names, spec.output_names
        elites, rows, labels = [], [], []
        for g in self.groups:
            mine = [k for k, e in enumerate(fit_experiments) if e.group == g]
            if not mine:
                continue
            phi_g = ranking.phi_exp_out[:, mine, :].sum(axis=1)
            other = [j for j, n in enumerate(names) if n in base_of and n.rsplit(SEPARATOR, 1)[1] != g]
            for ell, e_ell in enumerate(output_elites(phi_g, n_best, ranking.feasible)):
                row = np.array(m_id[ell], dtype=np.int8, copy=True)
                row[other] = 0
                elites.append(e_ell)
                rows.append(row)
                labels.append(f"{outputs[ell]}@{g}")
        box = ig_tightening(samples, elites, np.array(rows).reshape(len(rows), len(names)),
                            np.array(spec.lower_bounds), np.array(spec.upper_bounds), output_names=labels,
                            min_log10_width=0.05)
        named = tuple(tuple(o for o in outputs if any(str(c).split("@")[0] == o for c in cs))
                      for cs in box.contributors)
        return replace(box, contributors=named)


def _substitute(text: str, sums: Mapping[str, str]) -> str:
    """``text`` with every identifier token ``p`` of ``sums`` replaced by its sum of group copies."""
    return _IDENTIFIER.sub(lambda m: sums.get(m.group(0), m.group(0)), text)


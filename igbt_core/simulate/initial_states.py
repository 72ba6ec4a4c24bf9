"""Initial states an experiment does not give: states that effects added to the model.

An experiment names its initial state in the model's states or in outputs whose numerator is a
single state (``c_X`` for ``m_X / V``). A state added by an effect (``a_X`` of a lag phase) takes
``experiment.constants["a_X_0"]`` if given, else the spec's constant ``a_X_0``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import replace

import sympy as sp

from igbt_core.models.expr import parse_expression
from igbt_core.models.spec import ModelSpec, SpecError
from igbt_core.simulate.experiment import Experiment

__all__ = ["covered_states", "extend_experiments"]


def _output_expression(spec: ModelSpec, name: str) -> sp.Expr:
    names = set(spec.state_names) | set(spec.parameter_names) | set(spec.inputs) | set(spec.constants) | set(
        spec.rates
    )
    scope = {n: sp.Symbol(n, real=True) for n in names}
    return parse_expression(spec.outputs[name], scope, field=f"outputs.{name}")  # type: ignore[arg-type]


def covered_states(spec: ModelSpec, initial_state: Mapping[str, float]) -> set[str]:
    """The model states that ``initial_state`` (keys: states or single-state outputs) sets."""
    covered = set()
    for key in initial_state:
        if key in spec.state_names:
            covered.add(key)
        elif key in spec.outputs:
            num, _ = sp.fraction(sp.together(_output_expression(spec, key)))
            if isinstance(num, sp.Symbol):
                covered.add(num.name)
    return covered


def extend_experiments(spec: ModelSpec, experiments: Sequence[Experiment]) -> list[Experiment]:
    """Experiments with initial values for states they do not give (states added by effects).

    The value of a missing state ``s`` is ``experiment.constants["s_0"]`` if given, else the
    spec's constant ``s_0`` (``lag`` sets ``a_X_0 = 0``); a state with neither raises
    ``SpecError`` naming ``initial_state.<s>``.
    """
    out = []
    for e in experiments:
        covered = covered_states(spec, e.initial_state)
        x0 = dict(e.initial_state)
        for s in spec.state_names:
            if s in covered:
                continue
            key = f"{s}_0"
            if key in e.constants:
                x0[s] = float(e.constants[key])
            elif key in spec.constants:
                x0[s] = float(spec.constants[key])
            else:
                raise SpecError(
                    f"no initial value for state {s!r} in experiment {e.id!r} and no constant {key}",
                    field=f"initial_state.{s}",
                )
        out.append(replace(e, initial_state=x0) if x0 != dict(e.initial_state) else e)
    return out

"""Fixed variations of the current experiments, where two near-equivalent candidates are compared.

A stand-in for experiment design: each experiment is varied in a few fixed ways (initial
substrate/biomass × 4 and × ¼, feeds × 3, feeding stopped halfway, horizon × 1.5), and
:mod:`~igbt_core.discovery.discrimination` simulates both fitted candidates on every variant.
Replace :func:`experiment_variants` to propose designed experiments instead.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

from igbt_core.discovery.structure import roles
from igbt_core.models.spec import ModelSpec
from igbt_core.simulate.experiment import Experiment
from igbt_core.simulate.initial_states import covered_states

__all__ = ["experiment_variants"]


def _initial_state_variants(spec: ModelSpec, e: Experiment, scalable: set[str]) -> list[tuple[str, Experiment]]:
    out = []
    for key, v in e.initial_state.items():
        if not v or not covered_states(spec, {key: v}) & scalable:
            continue
        for f in (4.0, 0.25):
            x0 = {**e.initial_state, key: v * f}
            out.append(
                (
                    f"{e.id} with initial {key} × {f:g} ({v * f:.3g})",
                    replace(e, id=f"{e.id}_{key}_{f:g}", initial_state=x0),
                )
            )
    return out


def _feed_variants(e: Experiment) -> list[tuple[str, Experiment]]:
    if not e.inputs:
        return []
    fed = {k: [[a, b, 3 * u] for a, b, u in p] for k, p in e.inputs.items()}
    half = 0.5 * (e.t0 + e.t_end)
    cut = {k: [[a, min(b, half), u] for a, b, u in p if a < half] for k, p in e.inputs.items()}
    return [
        (f"{e.id} with all feeds × 3", replace(e, id=f"{e.id}_feed3", inputs=fed)),
        (f"{e.id} with feeding stopped at {half:g} h (starvation)", replace(e, id=f"{e.id}_stop", inputs=cut)),
    ]


def _longer(e: Experiment) -> tuple[str, Experiment]:
    last = max((float(b) for p in e.inputs.values() for _, b, _ in p), default=e.t0)
    feed = f"; no feed after {last:g} h" if e.inputs and last < 1.5 * e.t_end else ""
    return f"{e.id} run 1.5 × longer ({1.5 * e.t_end:g} h{feed})", replace(e, id=f"{e.id}_long", t_end=1.5 * e.t_end)


def experiment_variants(spec: ModelSpec, experiments: Sequence[Experiment]) -> list[tuple[str, Experiment]]:
    """(description, experiment) for every variation of the given experiments: initial substrate/biomass
    × 4 and × ¼, feeds × 3, feeding stopped halfway (starvation), horizon × 1.5 (inputs unchanged, so
    feeds end as planned)."""
    r = roles(spec)
    scalable = set(r["biomass"]) | set(r["substrates"])
    out = []
    for e in experiments:
        out += _initial_state_variants(spec, e, scalable)
        out += _feed_variants(e)
        out.append(_longer(e))
    return out

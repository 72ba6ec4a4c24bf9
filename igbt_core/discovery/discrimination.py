"""Rivals: when two candidates explain the data nearly equally well, how far apart are they now?

Both fitted candidate models are simulated on the current experiments (60 points per horizon);
the difference is measured in units of the noise σ at the mean prediction, ``|y_a − y_b|/σ(ȳ)``,
and the largest one names the output, time and experiment. Documented near-equivalent pairs carry
a hint that says why they are interchangeable and what separates them. The experiment that
separates them is designed by :mod:`igbt_core.design` (a discrimination design between the two,
queued by the service with the diagnosis, ``igbt design --rival A --rival B`` offline);
:func:`max_difference` also values any given experiments (the benchmark's fixed variants).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from igbt_core.discovery.candidates import CandidateEffect
from igbt_core.estimation.problem import Problem
from igbt_core.simulate.batch import simulate
from igbt_core.simulate.experiment import Experiment
from igbt_core.simulate.initial_states import extend_experiments

__all__ = ["NEAR_EQUIVALENT", "Discrimination", "MaxDifference", "discriminate", "max_difference"]

#: Pairs that are nearly interchangeable on some designs, and what separates them.
NEAR_EQUIVALENT: dict[frozenset[str], str] = {
    frozenset({"maintenance", "death"}): (
        "Maintenance drains substrate without losing biomass; death loses biomass without draining substrate. "
        "Under substrate-limited growth they are interchangeable (k_d ≈ m_s/Y_SX). A starvation phase (feed "
        "stopped after the substrate is used up: death makes c_X fall, guarded maintenance stops) or a batch in "
        "substrate excess separates them."
    ),
    frozenset({"haldane", "lag"}): (
        "Both slow growth at the start of a batch that starts at an inhibiting c_S. A batch started at low c_S "
        "(no inhibition, lag still present) or a substrate pulse late in the run (inhibition responds at any "
        "time, a lag only after inoculation) separates them."
    ),
    frozenset({"product_inhibition", "product_inhibition_exp"}): (
        "Hyperbolic and exponential product inhibition agree at low product concentrations; they differ only "
        "where the product accumulates well beyond the inhibition constant."
    ),
    frozenset({"crowding", "contois"}): (
        "Both make growth slower at high biomass; Contois only while substrate is limiting. Vary the inoculum "
        "at high substrate to separate them."
    ),
}


@dataclass(frozen=True)
class MaxDifference:
    """The largest ``|y_a − y_b|/σ`` over a set of experiments, and where (``None``: no experiment
    could be simulated by both, or they never differ)."""

    max_difference_sigma: float = 0.0
    experiment: str | None = None
    output: str | None = None
    t: float | None = None


@dataclass(frozen=True)
class Discrimination:
    """How far apart two candidates are on the current experiments, and what separates such a pair."""

    current: MaxDifference
    hint: str
    text: str


def _simulate_pair(a: CandidateEffect, b: CandidateEffect, e: Experiment) -> tuple[Any, Any] | None:
    try:
        ya = simulate(a.spec, 10.0**a.fit.x, extend_experiments(a.spec, [e]))
        yb = simulate(b.spec, 10.0**b.fit.x, extend_experiments(b.spec, [e]))
    except Exception:
        return None
    if not (ya.feasible[0] and yb.feasible[0]):
        return None
    return ya, yb


def max_difference(
    a: CandidateEffect, b: CandidateEffect, exps: Sequence[tuple[str, Experiment]], noise: Any
) -> MaxDifference:
    """Largest |y_a − y_b|/σ(y) over ``exps`` (σ of the noise model at the mean prediction)."""
    best = MaxDifference()
    for desc, e in exps:
        grid = np.linspace(e.t0, e.t_end, 61)[1:]
        pair = _simulate_pair(a, b, e.with_t_out(grid.tolist()))
        if pair is None:
            continue
        ya, yb = pair
        for k, o in enumerate(ya.output_names):
            if o not in noise.outputs:
                continue
            y1, y2 = ya.y[0, 0, : grid.size, k], yb.y[0, 0, : grid.size, k]
            d = np.abs(y1 - y2) / noise.sigma(o, 0.5 * (y1 + y2))
            i = int(np.argmax(d))
            if d[i] > best.max_difference_sigma:
                best = MaxDifference(float(d[i]), desc, o, float(grid[i]))
    return best


def discriminate(a: CandidateEffect, b: CandidateEffect, problem: Problem) -> Discrimination:
    """``a`` against its runner-up ``b``: their largest difference on the experiments run so far."""
    fit_exps = [(f"{e.id} (as run)", e) for e in problem.fit_experiments]
    current = max_difference(a, b, fit_exps, problem.noise)
    hint = NEAR_EQUIVALENT.get(frozenset({a.effect, b.effect}), "")
    text = (
        f"On the current experiments {a.label} and {b.label} differ by at most {current.max_difference_sigma:.1f} σ;"
        f" a discrimination design between them ({a.effect}:{a.target} vs {b.effect}:{b.target}) gives the"
        " experiment that tells them apart."
    )
    return Discrimination(current=current, hint=hint, text=(text + " " + hint).strip())

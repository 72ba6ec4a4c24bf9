"""Standardized residuals at an estimate, with what the diagnostics need beside them.

At ``x = log10 θ̂`` the residuals are ``r = (y^M − y(θ̂))/σ`` (σ from the noise model, as in Φ),
one per measurement, with the predicted outputs at that measurement's time (for state-space
regions), its time, experiment and the prediction of the measured output (for NRMSE, eq 23).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import sympy as sp

from igbt_core.estimation.metrics import nrmse
from igbt_core.estimation.problem import Problem
from igbt_core.models.expr import parse_expression

__all__ = ["Evaluated", "evaluate", "output_units", "tables"]


@dataclass(frozen=True)
class Evaluated:
    """Residuals of ``problem``'s fit data at one estimate (m measurements, ny outputs)."""

    problem: Problem
    r: np.ndarray  # (m,)
    y: np.ndarray  # (m, ny) predicted outputs at each measurement's time
    t: np.ndarray  # (m,)
    exp: np.ndarray  # (m,) experiment ids
    pred: np.ndarray  # (m,) prediction of the measured output
    r_test: np.ndarray | None = None  # residuals the scans test (validation: innovations), default r

    @property
    def scanned(self) -> np.ndarray:
        """The residuals the failure scans test: ``r_test`` when set, else ``r`` (m,)."""
        return self.r if self.r_test is None else self.r_test

    def series_index(self, e: int, j: int) -> np.ndarray:
        """Indices of experiment ``e``'s measurements of output ``j``, in time order."""
        p = self.problem
        m = np.flatnonzero((p.e_idx == e) & (p.o_idx == j))
        return m[np.argsort(self.t[m], kind="stable")]


def evaluate(problem: Problem, x: np.ndarray) -> Evaluated:
    """Simulate ``problem`` at ``x`` (log10 θ) and collect the residuals; ``ValueError`` if it fails."""
    res = problem.simulate(10.0 ** np.asarray(x, float))
    if not res.feasible[0]:
        raise ValueError("the simulation at the estimate failed; cannot diagnose")
    r = problem.residuals_from(res.y)[0]
    y = res.y[0][problem.e_idx, problem.t_idx, :]
    t = res.t_out[problem.e_idx, problem.t_idx]
    ids = np.array([problem.fit_experiments[e].id for e in problem.e_idx], dtype=object)
    pred = y[np.arange(r.size), problem.o_idx]
    return Evaluated(problem, r, y, t, ids, pred)


def output_units(problem: Problem) -> dict[str, str]:
    """Output unit from the states' units when the output is a state over a state (g/L)."""
    spec = problem.model
    units = {s.name: s.unit for s in spec.states}
    scope = {
        n: sp.Symbol(n, real=True)
        for n in (*spec.state_names, *spec.parameter_names, *spec.inputs, *spec.constants, *spec.rates)
    }
    out = {}
    for o, text in spec.outputs.items():
        num, den = sp.fraction(sp.together(parse_expression(text, scope, field=f"outputs.{o}")))
        if isinstance(num, sp.Symbol) and isinstance(den, sp.Symbol) and units.get(num.name) and units.get(den.name):
            out[o] = f"{units[num.name]}/{units[den.name]}"
        elif isinstance(num, sp.Symbol) and den == 1:
            out[o] = units.get(num.name, "")
        else:
            out[o] = ""
    return out


def tables(ev: Evaluated) -> tuple[dict[str, dict[str, list[float]]], dict[str, dict[str, float]]]:
    """Residuals ``{exp: {"t_<o>": times, o: r}}`` in time order and NRMSE ``{exp: {o: value}}`` (eq 23)."""
    p = ev.problem
    residuals: dict[str, dict[str, list[float]]] = {}
    table: dict[str, dict[str, float]] = {}
    for e, exp in enumerate(p.fit_experiments):
        residuals[exp.id] = {}
        table[exp.id] = {}
        for j, o in enumerate(p.output_names):
            m = ev.series_index(e, j)
            if not m.size:
                continue
            residuals[exp.id][f"t_{o}"] = ev.t[m].tolist()
            residuals[exp.id][o] = ev.r[m].tolist()
            table[exp.id][o] = nrmse(ev.pred[m], p.y_meas[m])
    return residuals, table

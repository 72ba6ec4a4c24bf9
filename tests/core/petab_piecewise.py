"""A small hand-written PEtab problem with a piecewise-constant input (the export engineer's
encoding: ``u = Σ_k piecewise(u__v{k}, (time >= u__s{k}) && (time < u__e{k}), 0)``, the pieces set
per condition), and its reference solution by scipy (Radau, rtol 1e-10, integrated piece by piece).

The model (rate rules on SBML parameters X and S; Y and K_I fixed):

    dX/dt = mu_max · S/(K_S + S) · X
    dS/dt = −mu_max/Y · S/(K_S + S) · X + u(t)

Observables: ``obs_X = X`` with σ = 0.02 + 0.05·obs_X (igbt's noise model), and ``obs_S = s_S · S``
(observableParameter1 = 1, a number) with a numeric σ per measurement (noiseParameters).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.integrate import solve_ivp

__all__ = ["CONDITIONS", "NOMINAL", "PetabFixture", "reference_observables", "write_problem"]

NOMINAL = {"mu_max": 0.6, "K_S": 1.5}
FIXED = {"Y": 0.5}
#: per condition: initial X, and the input pieces [(start, end, value)] (c1 overlaps; c2 has an unused piece)
CONDITIONS = {
    "c1": {"X": 0.2, "pieces": [(1.0, 3.0, 0.5), (2.0, 4.0, 0.3)]},
    "c2": {"X": 0.3, "pieces": [(0.5, 2.0, 1.0), (0.0, 0.0, 0.0)]},
}
S0 = 2.0
TIMES = tuple(0.5 * k for k in range(1, 13))  # 0.5 … 6 h
SIGMA_S = {"c1": 0.05, "c2": 0.08}  # a numeric σ per measurement (noiseParameters), per condition here


@dataclass(frozen=True)
class PetabFixture:
    yaml: Path
    measurements: pd.DataFrame


def _rhs(theta: dict[str, float], pieces: list[tuple[float, float, float]]):  # type: ignore[no-untyped-def]
    def f(t: float, z: np.ndarray) -> list[float]:
        x, s = z
        u = sum(v for a, b, v in pieces if a <= t < b)
        growth = theta["mu_max"] * s / (theta["K_S"] + s) * x
        return [growth, -growth / FIXED["Y"] + u]

    return f


def reference_states(theta: dict[str, float], cid: str, times: tuple[float, ...] = TIMES) -> np.ndarray:
    """(X, S) at ``times`` by scipy Radau (rtol 1e-10), restarted at every piece boundary."""
    cond = CONDITIONS[cid]
    pieces = [p for p in cond["pieces"] if p[0] < p[1]]  # type: ignore[union-attr]
    cuts = sorted({0.0, max(times), *(t for p in pieces for t in p[:2] if 0.0 < t < max(times))})
    z = np.array([cond["X"], S0], dtype=float)
    out = {}
    for a, b in zip(cuts[:-1], cuts[1:], strict=True):
        inside = [t for t in times if a < t <= b]
        t_eval = sorted({*inside, b})
        sol = solve_ivp(_rhs(theta, pieces), (a, b), z, method="Radau", rtol=1e-10, atol=1e-12, t_eval=t_eval)
        assert sol.success, sol.message
        for t, col in zip(t_eval, sol.y.T, strict=True):
            if t in inside:
                out[t] = col
        z = sol.y[:, -1]  # at b, the next piece's start
    return np.array([out[t] for t in times])


def reference_observables(theta: dict[str, float], measurements: pd.DataFrame) -> np.ndarray:
    """The simulated observable of every measurement row (scipy)."""
    states = {cid: dict(zip(TIMES, reference_states(theta, cid), strict=True)) for cid in CONDITIONS}
    out = []
    for _, row in measurements.iterrows():
        x, s = states[row["simulationConditionId"]][float(row["time"])]
        out.append(x if row["observableId"] == "obs_X" else 1.0 * s)
    return np.array(out)


def reference_llh(theta: dict[str, float], measurements: pd.DataFrame) -> float:
    """PEtab's llh (normal noise, lin): −½ Σ [log(2πσ²) + ((m − y)/σ)²], σ from the tables."""
    y = reference_observables(theta, measurements)
    m = measurements["measurement"].to_numpy(dtype=float)
    sigma_s = measurements["simulationConditionId"].map(SIGMA_S).to_numpy(dtype=float)
    sigma = np.where(measurements["observableId"] == "obs_X", 0.02 + 0.05 * y, sigma_s)
    return float(-0.5 * np.sum(np.log(2 * np.pi * sigma**2) + ((m - y) / sigma) ** 2))


def _sbml(path: Path, n_pieces: int) -> None:
    import libsbml

    doc = libsbml.SBMLDocument(3, 2)
    model = doc.createModel()
    model.setId("piecewise_feed")
    c = model.createCompartment()
    c.setId("cell")
    c.setSize(1.0)
    c.setConstant(True)

    def parameter(pid: str, value: float, constant: bool = True) -> None:
        p = model.createParameter()
        p.setId(pid)
        p.setValue(value)
        p.setConstant(constant)

    for pid, v in {**NOMINAL, **FIXED}.items():
        parameter(pid, v)
    parameter("X", 0.1, constant=False)
    parameter("S", S0, constant=False)
    parameter("u", 0.0, constant=False)
    for k in range(1, n_pieces + 1):
        for part in ("s", "e", "v"):
            parameter(f"u__{part}{k}", 0.0)
    rule = model.createAssignmentRule()
    rule.setVariable("u")
    terms = [f"piecewise(u__v{k}, (time >= u__s{k}) && (time < u__e{k}), 0)" for k in range(1, n_pieces + 1)]
    rule.setMath(libsbml.parseL3Formula(" + ".join(terms)))
    for var, formula in (("X", "mu_max * S / (K_S + S) * X"), ("S", "-mu_max / Y * S / (K_S + S) * X + u")):
        rr = model.createRateRule()
        rr.setVariable(var)
        rr.setMath(libsbml.parseL3Formula(formula))
    libsbml.writeSBMLToFile(doc, str(path))


def write_problem(root: Path, rng: np.random.Generator, *, noise_formula: str = "0.02 + 0.05 * obs_X",
                  observable_formula: str = "observableParameter1_obs_S * S") -> PetabFixture:
    """Write the problem into ``root`` (SBML, four tables, YAML); measurements are the scipy
    solution at NOMINAL plus Gaussian noise drawn with ``rng``."""
    root.mkdir(parents=True, exist_ok=True)
    n_pieces = max(len(c["pieces"]) for c in CONDITIONS.values())  # type: ignore[arg-type]
    _sbml(root / "model.xml", n_pieces)
    rows = []
    for cid, cond in CONDITIONS.items():
        row: dict[str, object] = {"conditionId": cid, "X": cond["X"]}
        for k, (a, b, v) in enumerate(cond["pieces"], start=1):  # type: ignore[arg-type]
            row |= {f"u__s{k}": a, f"u__e{k}": b, f"u__v{k}": v}
        rows.append(row)
    pd.DataFrame(rows).to_csv(root / "conditions.tsv", sep="\t", index=False)
    pd.DataFrame([
        {"observableId": "obs_X", "observableFormula": "X", "noiseFormula": noise_formula},
        {"observableId": "obs_S", "observableFormula": observable_formula,
         "noiseFormula": "noiseParameter1_obs_S"},
    ]).to_csv(root / "observables.tsv", sep="\t", index=False)
    pd.DataFrame([
        {"parameterId": "mu_max", "parameterScale": "log10", "lowerBound": 0.05, "upperBound": 3.0,
         "nominalValue": NOMINAL["mu_max"], "estimate": 1},
        {"parameterId": "K_S", "parameterScale": "log10", "lowerBound": 0.1, "upperBound": 10.0,
         "nominalValue": NOMINAL["K_S"], "estimate": 1},
        {"parameterId": "Y", "parameterScale": "lin", "lowerBound": 0.1, "upperBound": 1.0,
         "nominalValue": FIXED["Y"], "estimate": 0},
    ]).to_csv(root / "parameters.tsv", sep="\t", index=False)
    meas = []
    for cid in CONDITIONS:
        states = reference_states(NOMINAL, cid)
        for t, (x, s) in zip(TIMES, states, strict=True):
            meas.append({"observableId": "obs_X", "simulationConditionId": cid, "time": t,
                         "measurement": x + rng.normal(0.0, 0.02 + 0.05 * x)})
            meas.append({"observableId": "obs_S", "simulationConditionId": cid, "time": t,
                         "measurement": max(s + rng.normal(0.0, SIGMA_S[cid]), 0.0), "observableParameters": 1.0,
                         "noiseParameters": SIGMA_S[cid]})
    df = pd.DataFrame(meas)
    df.to_csv(root / "measurements.tsv", sep="\t", index=False)
    (root / "problem.yaml").write_text(
        "format_version: 1\nparameter_file: parameters.tsv\nproblems:\n- condition_files: [conditions.tsv]\n"
        "  measurement_files: [measurements.tsv]\n  observable_files: [observables.tsv]\n  sbml_files: [model.xml]\n"
    )
    return PetabFixture(root / "problem.yaml", df)

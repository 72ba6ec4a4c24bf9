"""The pinned reference case study (fed-batch, Haldane plant–model mismatch).

A copy of ``shared/casestudy`` ships in ``igbt_core/casestudy_data`` so the package is
self-contained. This module turns it into experiments, data tables and reference values, and
holds an independent hand-written numpy right-hand side (no code generation) used as the
baseline and reference in benchmarks and tests.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np

from igbt_core.simulate.experiment import Experiment

__all__ = [
    "DATA_DIR",
    "protocol",
    "experiments",
    "load_data",
    "CaseStudy",
    "case_study",
    "reference_rhs",
    "reference_jac",
]

DATA_DIR = Path(__file__).with_name("casestudy_data")
OUTPUTS = ("c_S", "c_X", "c_P")


@cache
def protocol() -> dict[str, Any]:
    return json.loads((DATA_DIR / "protocol.json").read_text())


def experiments() -> list[Experiment]:
    """AV1, AV2 (role ``fit``) and CV (role ``validate``) with the protocol's sampling times."""
    out = []
    for e in protocol()["experiments"]:
        out.append(
            Experiment(
                id=e["name"],
                role="fit" if e["role"] == "identification" else "validate",
                initial_state={**e["c0_g_per_L"], "V": e["V0_L"]},
                inputs={"u_S": [list(map(float, f)) for f in e["feed"]]} if e["feed"] else {},
                constants={"c_S_in": protocol()["c_S_in_g_per_L"]},
                t_end=float(e["t_end_h"]),
                t_out=tuple(float(t) for t in e["t_samples_h"]),
            )
        )
    return out


def load_data(kind: str = "noisy") -> dict[str, dict[str, np.ndarray]]:
    """``{experiment: {"t": …, "c_S": …, "c_X": …, "c_P": …}}`` from ``data/<exp>_<kind>.csv``."""
    if kind not in ("noisy", "clean"):
        raise ValueError("kind must be 'noisy' or 'clean'")
    data = {}
    for e in protocol()["experiments"]:
        arr = np.loadtxt(DATA_DIR / "data" / f"{e['name']}_{kind}.csv", delimiter=",", skiprows=1, ndmin=2)
        data[e["name"]] = {"t": arr[:, 0], **{o: arr[:, 1 + i] for i, o in enumerate(OUTPUTS)}}
    return data


@dataclass(frozen=True)
class CaseStudy:
    parameter_names: tuple[str, ...]
    lower: np.ndarray
    upper: np.ndarray
    plant_params: np.ndarray
    K_IS: float
    pseudo_true_paper: np.ndarray  # Table I (the paper's protocol, not this one)
    m_id_table3: np.ndarray  # (3, 8) rows c_S, c_X, c_P
    noise_a: dict[str, float]
    noise_b: dict[str, float]


@cache
def case_study() -> CaseStudy:
    p = protocol()
    return CaseStudy(
        parameter_names=tuple(p["param_names"]),
        lower=np.array(p["lower_bounds"], dtype=float),
        upper=np.array(p["upper_bounds"], dtype=float),
        plant_params=np.array(p["plant_params"], dtype=float),
        K_IS=float(p["plant_K_IS_g_per_L"]),
        pseudo_true_paper=np.array(p["pseudo_true_paper_table1"], dtype=float),
        m_id_table3=np.array(p["M_id_rows_outputs_cols_params"], dtype=np.int8),
        noise_a=dict(zip(OUTPUTS, p["noise"]["a"], strict=True)),
        noise_b=dict(zip(OUTPUTS, p["noise"]["b"], strict=True)),
    )


# ---------------------------------------------------------------------------------------------
# Independent reference: the case-study model written by hand in numpy (eqs 11–18).


def reference_rhs(x: np.ndarray, theta: np.ndarray, u_S: float, c_S_in: float, K_IS: float | None) -> np.ndarray:
    """f(x) of eqs 12–15 with r_X from eq 16 (``K_IS=None``) or eq 18 (plant)."""
    m_S, m_X, m_P, V = x
    Y_SX, mu_X, K_SX, K_PX, Y_SP, mu_P, k_m, k_i = theta
    c_S, c_P = m_S / V, m_P / V
    denom = K_SX + c_S + (c_S * c_S / K_IS if K_IS else 0.0)
    r_X = mu_X * c_S / denom * K_PX / (c_P + K_PX)
    r_P = mu_P * c_S / (k_m + c_S + c_S * c_S / k_i)
    return np.array([(-Y_SP * r_P - Y_SX * r_X) * m_X + u_S * c_S_in, r_X * m_X, r_P * m_X, u_S])


def reference_jac(x: np.ndarray, theta: np.ndarray, u_S: float, c_S_in: float, K_IS: float | None) -> np.ndarray:
    """∂f/∂x of :func:`reference_rhs` by central differences of the hand-written RHS."""
    J = np.empty((4, 4))
    for j in range(4):
        h = 1e-7 * max(1.0, abs(x[j]))
        xp, xm = x.copy(), x.copy()
        xp[j] += h
        xm[j] -= h
        J[:, j] = (reference_rhs(xp, theta, u_S, c_S_in, K_IS) - reference_rhs(xm, theta, u_S, c_S_in, K_IS)) / (2 * h)
    return J

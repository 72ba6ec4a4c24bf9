"""Design criteria: precision (D, A, E, Ds on the Fisher information) and model discrimination.

Precision, on ``F_total = F_existing + F_new`` in log10 θ (``F = JᵀJ`` of σ-weighted
sensitivities, :func:`igbt_core.identifiability.practical.fisher_information`):

* D: ``log10 det F`` (maximise) — the volume of the joint confidence ellipsoid shrinks as
  ``det F^{-1/2}``; invariant to rescaling the parameters;
* A: ``tr C`` with ``C = F⁻¹`` (minimise) — the sum of the parameters' variances;
* E: ``λ_min(F)`` (maximise) — the worst-determined direction;
* Ds: ``−log10 det C_ss`` (maximise) — D for the chosen parameters ``s`` only, the others
  being nuisance (``C_ss⁻¹`` is the Schur complement ``F_ss − F_sn F_nn⁻¹ F_ns``).

Eigenvalues are floored at ``EIGEN_FLOOR·λ_max`` exactly as the covariance of
:mod:`~igbt_core.identifiability.practical` is, so an uninformed direction counts as badly known,
never as −∞.

Discrimination (Buzzi-Ferraris & Forzatti 1984; Buzzi-Ferraris, Forzatti & Canu 1990): for rivals
i, j with predictions ``y_i, y_j`` at the design's sampling points and prediction covariances
``S_i = G_i C_i G_iᵀ`` (``G = ∂y/∂log10θ``, ``C`` the covariance of the rival's estimate),

    T_ij = (y_i − y_j)ᵀ (2Σ + S_i + S_j)⁻¹ (y_i − y_j)                                  (BF)

with ``Σ = diag(σ²)`` the measurement noise. A difference a rival can explain by moving its
parameters within their uncertainty does not count; ``T`` is the squared separation in units of
the noise plus prediction uncertainty (``separation_sigma = √T``). The expected rise of the
log-likelihood-ratio statistic (ΔΦ of the wrong model over the right one) when the design is run
and both are refitted is, to first order,

    E[ΔΦ] ≈ dᵀ(Σ + S_i + S_j)⁻¹d                                                        (ΔΦ)

(``d = y_i − y_j``): with known parameters it is exactly the noncentrality ``dᵀΣ⁻¹d = 2T`` of
the likelihood ratio; each model's freedom to move within its uncertainty lowers it. The
expected ΔBIC adds this to the current ΔBIC (and ``Δp·ln((m + m_new)/m)``). It deliberately
leaves out the term ``tr((Σ + S_j)⁻¹(Σ + S_i)) − m`` of the exact linear-Gaussian expectation,
which rewards a rival for being *less* certain and is dominated, for practically
non-identifiable parameters, by the linearisation's worst case.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from igbt_core.design.errors import DesignError
from igbt_core.identifiability.practical import EIGEN_FLOOR, covariance

__all__ = [
    "CRITERIA",
    "check_criterion",
    "expected_delta_phi",
    "gain",
    "information_value",
    "prior_information",
    "score",
    "separation",
]

CRITERIA = ("D", "A", "E", "Ds")


def check_criterion(criterion: str, parameter_names: Sequence[str], subset: Sequence[str]) -> tuple[int, ...]:
    """Validate ``criterion`` (and Ds's ``subset``); the subset's indices into ``parameter_names``."""
    if criterion not in CRITERIA:
        raise DesignError(f"unknown criterion {criterion!r} (choose one of {', '.join(CRITERIA)})", field="criterion")
    if criterion != "Ds":
        return ()
    if not subset:
        raise DesignError("Ds needs the parameters of interest", field="parameters")
    unknown = [p for p in subset if p not in parameter_names]
    if unknown:
        raise DesignError(f"the model has no parameter {unknown[0]!r}", field="parameters")
    return tuple(parameter_names.index(p) for p in subset)


def floored_eigenvalues(F: np.ndarray) -> np.ndarray:
    """Eigenvalues of the symmetric ``F`` (..., p, p) floored at ``EIGEN_FLOOR·λ_max`` (ascending)."""
    lam = np.linalg.eigvalsh(np.asarray(F, dtype=float))
    top = np.maximum(lam[..., -1:], 1e-300)
    return np.maximum(lam, EIGEN_FLOOR * top)


def information_value(F: np.ndarray, criterion: str, subset: Sequence[int] = ()) -> float:
    """The criterion's value for one information matrix ``F`` (p, p) (see the module docstring)."""
    if not np.all(np.isfinite(F)):
        return math.nan
    if criterion == "D":
        return float(np.sum(np.log10(floored_eigenvalues(F))))
    if criterion == "E":
        return float(np.linalg.eigvalsh(F)[0])
    C = covariance(F)
    if criterion == "A":
        return float(np.trace(C))
    if criterion == "Ds":
        s = list(subset)
        sign, logdet = np.linalg.slogdet(C[np.ix_(s, s)])
        return float(-logdet / math.log(10.0)) if sign > 0 else math.nan
    raise DesignError(f"unknown criterion {criterion!r}", field="criterion")


def score(value: float | np.ndarray, criterion: str) -> float | np.ndarray:
    """Larger-is-better form of a criterion value (A is minimised, the others maximised)."""
    return -value if criterion == "A" else value


def gain(value: float, baseline: float, criterion: str) -> float:
    """How much better ``value`` is than ``baseline``: the det ratio for D and Ds (values are log10),
    the variance-sum ratio for A, the λ_min ratio for E (> 1: better)."""
    if not (math.isfinite(value) and math.isfinite(baseline)):
        return math.nan
    if criterion in ("D", "Ds"):
        return float(10.0 ** (value - baseline))
    if criterion == "A":
        return float(baseline / value) if value > 0 else math.inf
    return float(value / baseline) if baseline > 0 else math.inf


def prior_information(lower_log10: np.ndarray, upper_log10: np.ndarray) -> np.ndarray:
    """A weak prior for the flat prior box: ``diag(1/w²)`` (p, p) — one standard deviation is the
    whole box width ``w`` (decades), so moves inside the box cost (almost) nothing, as under a flat
    prior, and only moves beyond it are implausible. (The box's own variance w²/12 would penalise
    moves a refit makes freely.)"""
    w = np.asarray(upper_log10, float) - np.asarray(lower_log10, float)
    return np.diag(1.0 / np.maximum(w, 1e-6) ** 2)


def _solve_spd(V: np.ndarray, d: np.ndarray) -> np.ndarray:
    try:
        L = np.linalg.cholesky(V)
        return np.linalg.solve(L.T, np.linalg.solve(L, d))
    except np.linalg.LinAlgError:
        return np.linalg.lstsq(V, d, rcond=1e-12)[0]


def separation(d: np.ndarray, noise_var: np.ndarray, S_i: np.ndarray, S_j: np.ndarray) -> float:
    """Buzzi-Ferraris ``T = dᵀ(2Σ + S_i + S_j)⁻¹d`` for the differences ``d`` (m,) (BF above)."""
    d = np.asarray(d, float)
    if d.size == 0:
        return 0.0
    V = 2.0 * np.diag(noise_var) + S_i + S_j
    return float(d @ _solve_spd(V, d))


def expected_delta_phi(d: np.ndarray, noise_var: np.ndarray, S_i: np.ndarray, S_j: np.ndarray) -> float:
    """``E[ΔΦ] ≈ dᵀ(Σ + S_i + S_j)⁻¹d`` of the wrong model over the right one after the new data (ΔΦ above)."""
    d = np.asarray(d, float)
    if d.size == 0:
        return 0.0
    return float(d @ _solve_spd(np.diag(noise_var) + S_i + S_j, d))

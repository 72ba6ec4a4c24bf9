"""Practical identifiability: Fisher information, covariance, confidence intervals — one home.

Everything is in log10 θ, the scale the method samples and optimises in. ``J = ∂r/∂log10θ`` is the
Jacobian of the σ-weighted residuals ``r = (y^M − y)/σ`` (forward sensitivities, eq 8), so with σ
known the Fisher information is ``F = JᵀJ`` and the first-order covariance of log10 θ̂ is ``F⁻¹``.

The inverse is taken by eigen-decomposition with the eigenvalues floored at ``EIGEN_FLOOR·λ_max``:
a direction the data do not inform gets a huge variance (an honest "unknown"), never the zero
variance a pseudo-inverse would give it.

**The practical-identifiability rule** (the only one in igbt): parameter j is practically
identifiable when its first-order relative standard error ``RSE_j = ln(10)·sd(log10 θ̂_j)`` is
below ``RSE_THRESHOLD`` = 50 % (for a log-normal estimate, RSE ≈ sd(θ̂_j)/θ̂_j).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = [
    "EIGEN_FLOOR",
    "RSE_THRESHOLD",
    "Z95",
    "FimAnalysis",
    "ci95_log10",
    "covariance",
    "fim_analysis",
    "fisher_information",
    "practically_identifiable",
    "prediction_sd",
    "relative_standard_error",
]

Z95 = 1.959963984540054  # two-sided 95 % normal quantile
RSE_THRESHOLD = 0.5
EIGEN_FLOOR = 1e-14
RULE = (
    f"practically identifiable iff ln(10)*sqrt([(J^T J)^-1]_jj) < {RSE_THRESHOLD:g} "
    "(first-order relative standard error; J = d r/d log10 theta, r = (y^M - y)/sigma)"
)


def fisher_information(J: np.ndarray) -> np.ndarray:
    """``F = JᵀJ`` (p, p) from the (m, p) σ-weighted residual Jacobian in log10 θ."""
    J = np.asarray(J, dtype=float)
    return J.T @ J


def covariance(fim: np.ndarray, *, floor: float = EIGEN_FLOOR) -> np.ndarray:
    """Covariance of log10 θ̂: ``F⁻¹`` with eigenvalues floored at ``floor·λ_max`` (p, p)."""
    lam, V = np.linalg.eigh(np.asarray(fim, dtype=float))
    lam_f = np.maximum(lam, floor * max(float(lam.max(initial=0.0)), 1e-300))
    return np.asarray((V / lam_f) @ V.T)


def relative_standard_error(sd_log10: np.ndarray) -> np.ndarray:
    """``RSE = ln(10)·sd(log10 θ̂)`` (n,)."""
    return math.log(10.0) * np.asarray(sd_log10, dtype=float)


def practically_identifiable(sd_log10: np.ndarray, *, threshold: float = RSE_THRESHOLD) -> np.ndarray:
    """The rule of this module: ``RSE < threshold`` (bool, n); a non-finite sd is not identifiable."""
    rse = relative_standard_error(sd_log10)
    return np.isfinite(rse) & (rse < threshold)


def ci95_log10(
    x: np.ndarray, sd_log10: np.ndarray, lower: np.ndarray | None = None, upper: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """95 % Wald interval ``x ± z·sd`` in log10, clipped to ``[lower, upper]`` when given.

    Returns ``(lo, hi, clipped)``; ``clipped[j]`` says the linearised interval left the box (beyond
    it the linearisation says nothing useful, so the box edge is reported)."""
    x, sd = np.asarray(x, dtype=float), np.asarray(sd_log10, dtype=float)
    lo, hi = x - Z95 * sd, x + Z95 * sd
    clipped = np.zeros(x.shape, dtype=bool)
    if lower is not None:
        clipped |= lo < lower
        lo = np.maximum(lo, lower)
    if upper is not None:
        clipped |= hi > upper
        hi = np.minimum(hi, upper)
    return lo, hi, clipped


def prediction_sd(G: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """Delta-method sd of predictions ``y(θ̂)``: ``sqrt(diag(G C Gᵀ))`` for G = ∂y/∂log10θ (..., p)."""
    G = np.asarray(G, dtype=float)
    var = np.einsum("...i,ij,...j->...", G, cov, G)
    return np.sqrt(np.maximum(var, 0.0))


@dataclass(frozen=True)
class FimAnalysis:
    """Local practical identifiability at one point (arrays over parameters unless noted)."""

    fim: np.ndarray  # (p, p) JᵀJ
    covariance: np.ndarray  # (p, p) of log10 θ̂
    eigenvalues: np.ndarray  # (p,) of the FIM, ascending
    sd_log10: np.ndarray
    rse: np.ndarray
    correlation: np.ndarray  # (p, p)
    identifiable: np.ndarray  # bool, the module's rule

    @property
    def condition_number(self) -> float:
        return float(self.eigenvalues.max() / max(float(self.eigenvalues.min()), 1e-300))


def fim_analysis(J: np.ndarray, *, threshold: float = RSE_THRESHOLD) -> FimAnalysis:
    """FIM, covariance, RSE, correlation and the practically identifiable mask from J (m, p)."""
    F = fisher_information(J)
    cov = covariance(F)
    sd = np.sqrt(np.maximum(np.diag(cov), 0.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        corr = cov / np.outer(sd, sd)
    return FimAnalysis(
        fim=F,
        covariance=cov,
        eigenvalues=np.linalg.eigvalsh(F),
        sd_log10=sd,
        rse=relative_standard_error(sd),
        correlation=corr,
        identifiable=practically_identifiable(sd, threshold=threshold),
    )

"""Identifiability analysis of model parameters (structural, via STRIKE-GOLDD's rank test)."""

from igbt_core.identifiability.structural import (
    PRIME,
    IdentifiabilityResult,
    identifiability_matrix,
    rank_mod_p,
    structural_identifiability,
)

__all__ = [
    "PRIME",
    "IdentifiabilityResult",
    "identifiability_matrix",
    "rank_mod_p",
    "structural_identifiability",
]

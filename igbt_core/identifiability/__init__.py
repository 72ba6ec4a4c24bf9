"""Identifiability analysis of model parameters (structural, via STRIKE-GOLDD's rank test)."""

from igbt_core.identifiability._modes import INPUT_MODES
from igbt_core.identifiability.assumption import IdentifiabilityAssumption
from igbt_core.identifiability.structural import (
    PRIME,
    IdentifiabilityResult,
    identifiability_matrix,
    rank_mod_p,
    structural_identifiability,
)

__all__ = [
    "INPUT_MODES",
    "PRIME",
    "IdentifiabilityAssumption",
    "IdentifiabilityResult",
    "identifiability_matrix",
    "rank_mod_p",
    "structural_identifiability",
]

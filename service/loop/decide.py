"""What one round of ``igbt loop`` concludes from a diagnosis (pure functions, no service).

The diagnosis (``GET /diagnostics``) ranks candidate effects against the current model by ΔBIC
(negative: better), significant ones first. The loop reads it as a contest between the
alternatives "the current model" (ΔBIC 0) and every candidate:

* the **leader** is the diagnosis's first candidate; its **margin** is how far its BIC is below
  the best other alternative (the next candidate or the current model, whichever is lower):
  ``min(0, ΔBIC of the others) − ΔBIC of the leader``;
* the leader is **decisive** when it is significant and its margin reaches the threshold
  (default 10: "very strong" evidence); then the loop adds it to the model (``POST
  /model/effects``), and the loop is **decided** once the model with it is adequate;
* otherwise the next experiment is designed: with ``objective: "auto"``, to tell apart the best
  two alternatives when the leader is better than the current model at all (ΔBIC < 0) but not
  decisive (a near-equivalent runner-up, or an undecided leader against the current model),
  else for parameter precision.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

__all__ = ["CURRENT", "Ranked", "RoundDecision", "decide", "ranked_candidates"]

CURRENT = "current"  # the current model itself, as the rivals of POST /design name it


@dataclass(frozen=True)
class Ranked:
    """One candidate of a diagnosis: ``effect:target`` and its ΔBIC against the current model."""

    effect: str
    target: str
    delta_bic: float
    significant: bool
    adequate_after: bool | None = None

    @property
    def label(self) -> str:
        return f"{self.effect}:{self.target}"

    def to_json(self) -> dict[str, Any]:
        return {"label": self.label, "delta_bic": _round(self.delta_bic), "significant": self.significant}


@dataclass(frozen=True)
class RoundDecision:
    """``action``: ``add`` (the leader is decisive: add it) or ``design`` (design ``objective``
    between ``rivals``, labels as ``POST /design`` takes them)."""

    action: str
    leader: Ranked | None
    margin: float | None
    objective: str | None = None
    rivals: tuple[str, ...] = ()


def _round(x: float) -> float | None:
    return round(float(x), 3) if math.isfinite(x) else None


def ranked_candidates(candidates: Sequence[Any]) -> list[Ranked]:
    """The diagnosis's candidates (client models or mappings) in its order; ones without a
    finite ΔBIC are left out."""
    out = []
    for c in candidates:
        get = c.get if isinstance(c, Mapping) else lambda k, c=c: getattr(c, k, None)
        d = get("delta_bic")
        if get("effect") is None or get("target") is None or not isinstance(d, int | float) or not math.isfinite(d):
            continue
        out.append(Ranked(str(get("effect")), str(get("target")), float(d), bool(get("significant")),
                          get("adequate_after")))
    return out


def margin_of(ranking: Sequence[Ranked]) -> float | None:
    """The leader's BIC margin over the best other alternative (the current model counts, at 0)."""
    if not ranking:
        return None
    others = [r.delta_bic for r in ranking[1:]]
    return min([0.0, *others]) - ranking[0].delta_bic


def _rivals(ranking: Sequence[Ranked]) -> tuple[str, ...]:
    """The best two alternatives, by ΔBIC, among the candidates and the current model."""
    alternatives = sorted([(0.0, CURRENT), *((r.delta_bic, r.label) for r in ranking)], key=lambda a: a[0])
    return tuple(label for _, label in alternatives[:2])


def decide(ranking: Sequence[Ranked], *, threshold: float = 10.0, objective: str = "auto") -> RoundDecision:
    """What the loop does after a diagnosis with this ``ranking`` (see the module docstring).
    ``objective``: the plant file's ``auto`` | ``precision`` | ``discrimination``; a
    discrimination needs a candidate (without one it falls back to precision)."""
    leader = ranking[0] if ranking else None
    margin = margin_of(ranking)
    if leader is not None and margin is not None and leader.significant and margin >= threshold:
        return RoundDecision("add", leader, margin)
    contest = leader is not None and leader.delta_bic < 0
    if objective == "discrimination" and leader is not None or objective == "auto" and contest:
        return RoundDecision("design", leader, margin, "discrimination", _rivals(ranking))
    return RoundDecision("design", leader, margin, "precision")

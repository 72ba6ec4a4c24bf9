"""Ranking the evaluated candidates: significance, order, the runner-up and the verdict.

A candidate is *significant* when ``ΔBIC ≤ −bic_threshold`` (default 6: strong evidence), its LR
p-value (nested) is below ``α/K`` (K candidates, Bonferroni) and validation does not contradict
it. Candidates are ranked significant-first, then by ΔBIC. When the runner-up is within
``close_margin`` (default 10: less than "very strong" evidence) of the best, the two are
near-equivalent on these data: the report says so and names the experiment that separates them
most, in σ (:mod:`~igbt_core.discovery.discrimination`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

from igbt_core.discovery.candidates import CandidateEffect
from igbt_core.discovery.diagnostics import Diagnosis
from igbt_core.discovery.discrimination import Discrimination, discriminate
from igbt_core.estimation.problem import Problem

__all__ = ["Ranking", "RunnerUp", "Skipped", "rank"]


@dataclass(frozen=True)
class Skipped:
    """A candidate that was not evaluated, and why."""

    effect: str
    target: str
    reason: str


@dataclass(frozen=True)
class RunnerUp:
    """The second candidate when the first is significant; ``discrimination`` when near-equivalent."""

    effect: str
    target: str
    delta_bic: float
    margin_bic: float  # ΔBIC of the runner-up − ΔBIC of the best (≥ 0)
    near_equivalent: bool  # margin below close_margin
    discrimination: Discrimination | None = None


@dataclass(frozen=True)
class Ranking:
    """The candidates best first, the runner-up, what was skipped, and the verdict in words."""

    candidates: tuple[CandidateEffect, ...]
    runner_up: RunnerUp | None
    skipped: tuple[Skipped, ...]
    verdict: str  # "effect_found" | "adequate" | "unexplained_misfit"
    recommendation: str

    @property
    def best(self) -> CandidateEffect | None:
        """The first candidate if it is significant."""
        return self.candidates[0] if self.candidates and self.candidates[0].significant else None


def _judged(c: CandidateEffect, lr_alpha: float, bic_threshold: float) -> CandidateEffect:
    ev = c.evidence
    lr_ok = (not c.nested) or (ev.lr_p_value is not None and ev.lr_p_value < lr_alpha)
    significant = bool(ev.delta_bic <= -bic_threshold and lr_ok and ev.validation != "contradicted")
    notes = c.notes
    if ev.validation == "contradicted":
        notes += ("validation data contradict it (validation Φ worse by more than 3 sd)",)
    return replace(c, significant=significant, notes=notes)


def _ordered(candidates: Sequence[CandidateEffect], alpha: float, bic_threshold: float) -> list[CandidateEffect]:
    k = max(len(candidates), 1)
    judged = [_judged(c, alpha / k, bic_threshold) for c in candidates]
    judged.sort(key=lambda c: (not c.significant, c.evidence.delta_bic))
    return [replace(c, rank=i) for i, c in enumerate(judged, start=1)]


def _runner_up(
    candidates: list[CandidateEffect], problem: Problem, close_margin: float
) -> tuple[list[CandidateEffect], RunnerUp | None]:
    """The runner-up of a significant best; a near-equivalent pair is discriminated and noted on the best."""
    if len(candidates) < 2 or not candidates[0].significant:
        return candidates, None
    a, b = candidates[0], candidates[1]
    margin = b.evidence.delta_bic - a.evidence.delta_bic
    near = bool(margin < close_margin)
    disc = discriminate(a, b, problem) if near else None
    if near:
        note = f"near-equivalent to {b.label} on these data (ΔBIC margin {margin:.1f})"
        candidates = [replace(a, notes=a.notes + (note,)), *candidates[1:]]
    return candidates, RunnerUp(b.effect, b.target, b.evidence.delta_bic, margin, near, disc)


def _verdict(diag: Diagnosis, candidates: Sequence[CandidateEffect], runner_up: RunnerUp | None) -> tuple[str, str]:
    sig = [c for c in candidates if c.significant]
    if not sig:
        if diag.adequate:
            return "adequate", (
                "The model is adequate: the fit is consistent with the measurement noise and no candidate effect "
                "improves it significantly. Do not add an effect."
            )
        return "unexplained_misfit", (
            "The model does not fit, but no effect of the library explains the misfit significantly. Look at the "
            "failures and try a custom term, or check the noise model and the data."
        )
    best = sig[0]
    ev = best.evidence
    text = (
        f"Add {best.title} on {best.target} ({best.effect}): Φ falls by {-ev.delta_objective:.1f} "
        f"(ΔBIC {ev.delta_bic:.1f}"
        + (f", LR p = {ev.lr_p_value:.2g}" if ev.lr_p_value is not None else ", not nested")
        + ")"
    )
    if ev.validation_delta_objective is not None:
        text += f"; validation Φ changes by {ev.validation_delta_objective:+.1f}"
    text += "."
    if runner_up is not None and runner_up.discrimination is not None:
        text += (
            f" Runner-up {runner_up.effect}({runner_up.target}) is within {runner_up.margin_bic:.1f} BIC: "
            + runner_up.discrimination.text
        )
    return "effect_found", text


def rank(
    candidates: Sequence[CandidateEffect],
    skipped: Sequence[Skipped],
    diagnosis: Diagnosis,
    problem: Problem,
    *,
    alpha: float,
    bic_threshold: float,
    close_margin: float,
) -> Ranking:
    """Judge, order and number the candidates of ``problem`` (baseline ``diagnosis``); the verdict."""
    ordered, runner_up = _runner_up(_ordered(candidates, alpha, bic_threshold), problem, close_margin)
    verdict, recommendation = _verdict(diagnosis, ordered, runner_up)
    return Ranking(tuple(ordered), runner_up, tuple(skipped), verdict, recommendation)

"""Plain-language explanations of a design."""

from __future__ import annotations

import math

from igbt_core.design.result import DiscriminationReport, PrecisionReport
from igbt_core.design.space import DesignPoint

__all__ = ["describe_design", "explain_discrimination", "explain_precision"]

_WHAT = {
    "D": "the joint confidence region of all parameters (det F)",
    "A": "the sum of the parameters' variances",
    "E": "the worst-determined parameter direction",
    "Ds": "the joint confidence region of the chosen parameters",
}


def describe_design(point: DesignPoint) -> str:
    """'a 96 h experiment from c_S = 12, c_X = 2; u_S 0–0.01 over 10 pieces; 16 samples'."""
    e = point.experiment
    x0 = ", ".join(f"{k} = {v:.3g}" for k, v in e.initial_state.items())
    parts = [f"a {e.t_end - e.t0:g} h experiment starting from {x0}"]
    for name, pieces in e.inputs.items():
        levels = [float(v) for _, _, v in pieces]
        if not levels:
            continue
        total = sum((float(b) - float(a)) * float(v) for a, b, v in pieces)
        parts.append(
            f"{name} between {min(levels):.3g} and {max(levels):.3g} over {len(levels)} pieces (total {total:.3g})"
        )
    times = sorted({t for ts in point.t_samples.values() for t in ts})
    outs = ", ".join(point.t_samples)
    if times:
        parts.append(f"{len(times)} sampling times of {outs} from {times[0]:.3g} to {times[-1]:.3g} h")
    return "; ".join(parts)


def explain_precision(criterion: str, point: DesignPoint, gain: float, baseline: str, report: PrecisionReport) -> str:
    before = {c.name: c for c in report.ci_before}
    after = {c.name: c for c in report.ci_after}
    text = (
        f"{criterion}-optimal design: {describe_design(point)}. It improves {_WHAT[criterion]} "
        f"{gain:.3g}× over {baseline}."
    )
    newly = [n for n, c in after.items() if c.identifiable and not before[n].identifiable]
    still = [n for n, c in after.items() if not c.identifiable]
    moves = sorted(
        ((before[n].rse / c.rse, n) for n, c in after.items() if c.rse > 0 and math.isfinite(before[n].rse)),
        reverse=True,
    )[:3]
    if moves:
        text += (
            " Largest expected CI shrinkage: "
            + ", ".join(f"{n} (RSE {100 * before[n].rse:.0f} % → {100 * after[n].rse:.0f} %)" for _, n in moves)
            + "."
        )
    if newly:
        text += f" Practically identifiable after it: {', '.join(newly)}."
    if still:
        text += f" Still not practically identifiable: {', '.join(still)}."
    return text


def explain_discrimination(point: DesignPoint, baseline: str, report: DiscriminationReport) -> str:
    names = " vs ".join(report.rivals)
    text = (
        f"Discriminating design for {names}: {describe_design(point)}. The rivals' predictions differ by "
        f"{report.separation_sigma:.2f} σ of noise plus prediction uncertainty (Buzzi-Ferraris), against "
        f"{report.baseline_separation_sigma:.2f} σ for {baseline}."
    )
    if math.isfinite(report.robust_separation_sigma):
        text += (
            f" Refitted jointly to agree on it while still fitting the data so far, they stay "
            f"{report.robust_separation_sigma:.2f} σ apart ({report.baseline_robust_separation_sigma:.2f} σ for the "
            "baseline)."
        )
    for p in report.part_most:
        if p.output:
            text += (
                f" {p.rivals[0]} and {p.rivals[1]} part most in {p.output} at {p.t:.3g} h "
                f"({p.noise_sigma:.1f} σ of noise, {p.sigma:.1f} σ with their prediction uncertainty)."
            )
    for b in report.expected_delta_bic:
        if math.isfinite(b.agreement):
            text += (
                f" If {b.true} is right, ΔBIC against {b.rival} goes from {b.current:.1f} to at least "
                f"{b.expected:.1f} (linearised expectation {b.linear:.1f})."
            )
        else:
            text += f" If {b.true} is right, ΔBIC against {b.rival} should go from {b.current:.1f} to {b.expected:.1f}."
    decisive = all(b.expected >= 10 for b in report.expected_delta_bic)
    text += (
        " One such experiment should settle the question (ΔBIC ≥ 10 either way, in the worst case)."
        if decisive
        else " In the worst case over the parameters the data allow, one such experiment may not settle it "
        "(ΔBIC < 10 for some outcome): plan a second."
    )
    return text

"""Results of a design: frozen, typed, turned into JSON once (:meth:`DesignResult.to_json`)."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from igbt_core.design.space import DesignPoint

__all__ = [
    "BicOutlook",
    "DesignResult",
    "DiscriminationReport",
    "ParameterCI",
    "PartMost",
    "PrecisionReport",
    "RivalPrediction",
]


def _num(v: Any) -> Any:
    if v is None:
        return None
    v = float(v)
    return v if math.isfinite(v) else None


@dataclass(frozen=True)
class ParameterCI:
    """A parameter's estimate and expected 95 % CI (linear units), RSE and the practical rule."""

    name: str
    value: float
    lower: float
    upper: float
    rse: float
    identifiable: bool

    def to_json(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "value": _num(self.value),
            "ci95": [_num(self.lower), _num(self.upper)],
            "rse": _num(self.rse),
            "identifiable": bool(self.identifiable),
        }


@dataclass(frozen=True)
class PrecisionReport:
    """Expected CIs of every parameter before (data so far) and after the designed experiment."""

    ci_before: tuple[ParameterCI, ...]
    ci_after: tuple[ParameterCI, ...]


@dataclass(frozen=True)
class RivalPrediction:
    """One rival's predicted outputs under the design on a dense grid, with 95 % bands."""

    label: str
    t: np.ndarray  # (T,)
    mean: Mapping[str, np.ndarray]  # output -> (T,)
    sd: Mapping[str, np.ndarray]  # output -> (T,) delta-method prediction sd

    def to_json(self) -> dict[str, Any]:
        z = 1.959963984540054
        return {
            "label": self.label,
            "t": [float(t) for t in self.t],
            "outputs": {
                o: {
                    "mean": [_num(v) for v in self.mean[o]],
                    "lower": [_num(v - z * s) for v, s in zip(self.mean[o], self.sd[o], strict=True)],
                    "upper": [_num(v + z * s) for v, s in zip(self.mean[o], self.sd[o], strict=True)],
                }
                for o in self.mean
            },
        }


@dataclass(frozen=True)
class PartMost:
    """Where two rivals part most: output, time, ``sigma`` = |Δy| / √(2σ² + s_i² + s_j²) (noise plus
    the rivals' marginal prediction sd) and ``noise_sigma`` = |Δy| / σ there (noise only)."""

    rivals: tuple[str, str]
    output: str
    t: float
    sigma: float
    noise_sigma: float = math.nan

    def to_json(self) -> dict[str, Any]:
        return {
            "rivals": list(self.rivals),
            "output": self.output,
            "t": _num(self.t),
            "sigma": _num(self.sigma),
            "noise_sigma": _num(self.noise_sigma),
        }


@dataclass(frozen=True)
class BicOutlook:
    """If ``true`` is the right model: ΔBIC(``rival`` − ``true``) now and after the design —
    ``expected`` from the agreement gap when the rivals can be refitted (a worst case over the
    parameters the data so far allow: at least this much), ``linear`` the first-order expectation
    of criteria.py (optimistic where the rivals are extrapolated)."""

    true: str
    rival: str
    current: float
    expected: float
    linear: float = math.nan
    agreement: float = math.nan  # the pair's agreement gap Δ (agreement.py), NaN when not refitted

    def to_json(self) -> dict[str, Any]:
        return {
            "if_true": self.true,
            "against": self.rival,
            "current": _num(self.current),
            "expected": _num(self.expected),
            "expected_linearised": _num(self.linear),
            "agreement_gap": _num(self.agreement),
        }


@dataclass(frozen=True)
class DiscriminationReport:
    """Separation of the rivals under the design (and the baseline), where they part, the outlook."""

    rivals: tuple[str, ...]
    separation_sigma: float
    baseline_separation_sigma: float
    robust_separation_sigma: float  # √Δ of the agreement gap (worst pair); NaN without refits
    baseline_robust_separation_sigma: float
    pairs: tuple[tuple[str, str, float], ...]  # (i, j, separation σ)
    part_most: tuple[PartMost, ...]
    expected_delta_bic: tuple[BicOutlook, ...]
    predictions: tuple[RivalPrediction, ...]

    @property
    def worst_expected_delta_bic(self) -> float:
        return min((b.expected for b in self.expected_delta_bic), default=math.nan)


@dataclass(frozen=True)
class DesignResult:
    """The proposed experiment and what it is expected to achieve against the baseline.

    ``criterion_value``/``baseline_value``: D and Ds in log10 det, A the sum of variances of
    log10 θ, E λ_min, BF the squared separation T; ``gain`` > 1 means better than the baseline.
    ``status_counts``: how many evaluated candidates ended in each status (``DESIGN_STATUS``).
    """

    objective: str
    criterion: str
    design: DesignPoint
    criterion_value: float
    baseline: str
    baseline_value: float
    gain: float
    precision: PrecisionReport | None
    discrimination: DiscriminationReport | None
    text: str
    seed: int | None
    seconds: float
    evaluations: int
    status_counts: Mapping[str, int]
    variables: Mapping[str, float]

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "objective": self.objective,
            "criterion": self.criterion,
            "design": self.design.body(),
            "criterion_value": _num(self.criterion_value),
            "baseline": self.baseline,
            "baseline_value": _num(self.baseline_value),
            "gain": _num(self.gain),
        }
        if self.precision is not None:
            out["ci_before"] = {c.name: c.to_json() for c in self.precision.ci_before}
            out["ci_after"] = {c.name: c.to_json() for c in self.precision.ci_after}
        if self.discrimination is not None:
            d = self.discrimination
            out.update(
                {
                    "rivals": list(d.rivals),
                    "separation_sigma": _num(d.separation_sigma),
                    "baseline_separation_sigma": _num(d.baseline_separation_sigma),
                    "robust_separation_sigma": _num(d.robust_separation_sigma),
                    "baseline_robust_separation_sigma": _num(d.baseline_robust_separation_sigma),
                    "pairs": [{"rivals": [a, b], "separation_sigma": _num(s)} for a, b, s in d.pairs],
                    "part_most": [p.to_json() for p in d.part_most],
                    "expected_delta_bic": [b.to_json() for b in d.expected_delta_bic],
                    "predictions": [p.to_json() for p in d.predictions],
                }
            )
        out.update(
            {
                "text": self.text,
                "seed": self.seed,
                "seconds": _num(self.seconds),
                "evaluations": self.evaluations,
                "status_counts": dict(self.status_counts),
                "variables": {k: _num(v) for k, v in self.variables.items()},
            }
        )
        return out

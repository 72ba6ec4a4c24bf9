"""Tests of standardized residual series: χ², the runs test and lag-1 autocorrelation / Durbin–Watson.

``r = (y^M − y(θ̂))/σ`` in time order, per experiment × output and pooled per output:

* runs test (Wald–Wolfowitz) on the signs of ``r``: ``R`` runs, ``E[R] = 2n₊n₋/n + 1``,
  ``Var R = 2n₊n₋(2n₊n₋ − n)/(n²(n − 1))``, ``z = (R − E[R])/√Var R``; ``p`` is one-sided (too few
  runs = systematic misfit); pooled over independent series by summing R, E[R] and Var R;
* lag-1 autocorrelation ``ρ₁`` and ``DW = Σ(r_t − r_{t−1})²/Σ r_t² ≈ 2(1 − ρ₁)``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from scipy import stats

from igbt_core.discovery.residuals import Evaluated

__all__ = ["RunsTest", "SeriesTest", "runs_test", "series_tests"]


class RunsTest(NamedTuple):
    """Outcome of a runs test: R, E[R], z and the one-sided p (too few runs)."""

    runs: int
    expected: float
    z: float
    p: float


@dataclass(frozen=True)
class SeriesTest:
    """Tests of one residual series (one experiment × output, or one output pooled)."""

    experiment: str  # "*" when pooled over experiments
    output: str
    n: int
    mean: float
    rms: float
    chi2: float
    runs: int
    runs_expected: float
    runs_z: float
    runs_p: float  # one-sided, too few runs
    lag1: float
    durbin_watson: float


def _signs(r: np.ndarray) -> tuple[np.ndarray, int, int]:
    s = np.sign(np.asarray(r, float))
    s = s[s != 0]
    return s, int(np.sum(s > 0)), int(np.sum(s < 0))


def _moments(n1: int, n2: int) -> tuple[float, float]:
    """``E[R]`` and ``Var R`` of the number of runs for n₊ = n1, n₋ = n2."""
    n = n1 + n2
    mean = 2.0 * n1 * n2 / n + 1.0
    var = 2.0 * n1 * n2 * (2.0 * n1 * n2 - n) / (n * n * (n - 1.0))
    return mean, var


def runs_test(r: np.ndarray) -> RunsTest:
    """Wald–Wolfowitz runs test on the signs of ``r`` (zeros dropped): R, E[R], z, p one-sided."""
    s, n1, n2 = _signs(r)
    n = n1 + n2
    if n < 2:
        return RunsTest(n, math.nan, math.nan, math.nan)
    runs = 1 + int(np.sum(s[1:] != s[:-1]))
    if n1 == 0 or n2 == 0:
        return RunsTest(runs, 1.0, math.nan, math.nan)
    mean, var = _moments(n1, n2)
    z = (runs - mean) / math.sqrt(var) if var > 0 else math.nan
    return RunsTest(runs, mean, z, float(stats.norm.cdf(z)) if math.isfinite(z) else math.nan)


def _pooled_runs(series: Sequence[np.ndarray]) -> RunsTest:
    """Runs test pooled over independent series: sums of R, E[R] and Var R."""
    R, E, V = 0, 0.0, 0.0
    for r in series:
        s, n1, n2 = _signs(r)
        if n1 + n2 < 2:
            continue
        R += 1 + int(np.sum(s[1:] != s[:-1]))
        mean, var = _moments(n1, n2)
        E += mean
        V += var
    if V <= 0:
        return RunsTest(R, E, math.nan, math.nan)
    z = (R - E) / math.sqrt(V)
    return RunsTest(R, E, z, float(stats.norm.cdf(z)))


def _lag1(r: np.ndarray) -> tuple[float, float]:
    """Lag-1 autocorrelation ρ₁ and Durbin–Watson DW of one series (NaN below 3 points)."""
    if r.size < 3:
        return math.nan, math.nan
    d = r - r.mean()
    den = float(d @ d)
    rho = float(d[1:] @ d[:-1]) / den if den > 0 else math.nan
    ss = float(r @ r)
    dw = float(np.sum(np.diff(r) ** 2)) / ss if ss > 0 else math.nan
    return rho, dw


def _series_test(exp: str, out: str, r: np.ndarray, runs: RunsTest) -> SeriesTest:
    rho, dw = _lag1(r)
    return SeriesTest(
        experiment=exp,
        output=out,
        n=int(r.size),
        mean=float(r.mean()) if r.size else math.nan,
        rms=float(np.sqrt(np.mean(r**2))) if r.size else math.nan,
        chi2=float(r @ r),
        runs=int(runs.runs),
        runs_expected=float(runs.expected),
        runs_z=float(runs.z),
        runs_p=float(runs.p),
        lag1=rho,
        durbin_watson=dw,
    )


def series_tests(ev: Evaluated) -> tuple[tuple[SeriesTest, ...], dict[str, SeriesTest]]:
    """Tests per experiment × output (time order), and per output pooled over experiments."""
    p = ev.problem
    series: list[SeriesTest] = []
    by_output: dict[str, SeriesTest] = {}
    for j, o in enumerate(p.output_names):
        pooled = []
        for e, exp in enumerate(p.fit_experiments):
            m = ev.series_index(e, j)
            if not m.size:
                continue
            r = ev.r[m]
            pooled.append(r)
            series.append(_series_test(exp.id, o, r, runs_test(r)))
        if pooled:
            by_output[o] = _series_test("*", o, np.concatenate(pooled), _pooled_runs(pooled))
    return tuple(series), by_output

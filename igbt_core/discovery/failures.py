"""Where does the model fail? Scan statistics over windows of standardized residuals.

A scan runs over contiguous windows ``W`` (≥ 3 points) of each series in time (one experiment ×
output), and of each output's residuals pooled over experiments and sorted by a predicted output
(state-space regions): ``S_W = Σ_W r/√|W|``. A window is a failure when ``|S_W|`` exceeds the
``1 − α/k`` quantile of ``max_W |S_W|`` under white noise (Monte Carlo, seeded; ``k`` scans,
Bonferroni) and its mean ``|r̄_W| ≥ min_effect`` σ. Each failure reports the output, the direction
(``r̄ > 0``: the model under-predicts), the effect size ``r̄`` in σ, the time window and
experiment, and the region of predicted outputs it occupies. A region failure mostly covered by
time-window failures (or stronger region failures) is dropped.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from igbt_core.discovery.residuals import Evaluated

__all__ = ["MIN_WINDOW", "Failure", "locate", "scan_threshold"]

MIN_WINDOW = 3


@dataclass(frozen=True)
class Failure:
    """A window of systematic bias: time window of one experiment, or a state-space region."""

    kind: str  # "time_window" | "region"
    output: str
    experiments: tuple[str, ...]
    direction: str  # "under-predicted" (r̄ > 0) | "over-predicted"
    mean_residual: float  # r̄ in σ (signed)
    scan_statistic: float  # Σr/√n
    threshold: float
    n: int
    t_start: float
    t_end: float
    region: dict[str, tuple[float, float]]  # predicted outputs' ranges over the window
    condition: str  # the output the region scan sorted by ("" for time windows)
    data: str  # "fit" | "validation"
    text: str
    points: tuple[tuple[str, float], ...] = field(default=(), repr=False)  # (experiment, t)

    @property
    def key(self) -> str:
        """A stable id: ``data:output@experiments:window:direction``."""
        exps = ",".join(self.experiments)
        where = f"{self.t_start:g}-{self.t_end:g}h" if self.kind == "time_window" else f"by {self.condition}"
        return f"{self.data}:{self.output}@{exps}:{where}:{self.direction}"

    def overlaps(self, other: Failure) -> bool:
        """Same output, data set and direction, and at least one shared (experiment, t) point."""
        return (
            self.output == other.output
            and self.direction == other.direction
            and self.data == other.data
            and bool(set(self.points) & set(other.points))
        )


@lru_cache(maxsize=256)
def scan_threshold(n: int, alpha: float) -> float:
    """The ``1 − alpha`` quantile of ``max_W |Σ_W z|/√|W|`` (|W| ≥ 3) for n white-noise values.

    Monte Carlo with a fixed seed (deterministic); ``n`` ≤ 400 (longer series use 400).
    """
    n = int(min(max(n, MIN_WINDOW), 400))
    i, j = np.triu_indices(n + 1, k=MIN_WINDOW)
    width = np.sqrt(j - i)
    reps = int(min(20000, max(2000, 4e7 / i.size)))
    rng = np.random.default_rng(7_000_003 + n)
    best = np.empty(reps)
    chunk = max(1, int(2e6 // i.size))
    for a in range(0, reps, chunk):
        b = min(reps, a + chunk)
        c = np.concatenate([np.zeros((b - a, 1)), np.cumsum(rng.standard_normal((b - a, n)), axis=1)], axis=1)
        best[a:b] = np.max(np.abs(c[:, j] - c[:, i]) / width, axis=1)
    return float(np.quantile(best, 1.0 - alpha))


def _scan(
    r: np.ndarray, threshold: float, min_effect: float, lo: int = 0, hi: int | None = None, depth: int = 0
) -> list[tuple[int, int, float]]:
    """Greedy non-overlapping windows [a, b) of ``r[lo:hi]`` with |S| ≥ threshold and |r̄| ≥ min_effect."""
    hi = r.size if hi is None else hi
    if hi - lo < MIN_WINDOW or depth > 3:
        return []
    c = np.concatenate([[0.0], np.cumsum(r[lo:hi])])
    i, j = np.triu_indices(hi - lo + 1, k=MIN_WINDOW)
    s = (c[j] - c[i]) / np.sqrt(j - i)
    mean = (c[j] - c[i]) / (j - i)
    ok = (np.abs(s) >= threshold) & (np.abs(mean) >= min_effect)
    if not ok.any():
        return []
    k = int(np.argmax(np.where(ok, np.abs(s), -np.inf)))
    a, b = lo + int(i[k]), lo + int(j[k])
    return (
        _scan(r, threshold, min_effect, lo, a, depth + 1)
        + [(a, b, float(s[k]))]
        + _scan(r, threshold, min_effect, b, hi, depth + 1)
    )


@dataclass(frozen=True)
class _Group:
    """One scan: an output's residuals in the order of time (one experiment) or of a predicted output."""

    kind: str
    output: str
    condition: str
    order: np.ndarray


def _failure(
    ev: Evaluated, idx: np.ndarray, g: _Group, s: float, thr: float, data: str, units: dict[str, str]
) -> Failure:
    r = ev.r[idx]
    mean = float(r.mean())
    direction = "under-predicted" if mean > 0 else "over-predicted"
    names = ev.problem.output_names
    region = {o: (float(np.min(ev.y[idx, k])), float(np.max(ev.y[idx, k]))) for k, o in enumerate(names)}
    exps = tuple(dict.fromkeys(str(e) for e in ev.exp[idx]))
    t0, t1 = float(np.min(ev.t[idx])), float(np.max(ev.t[idx]))
    cond = g.condition or g.output
    lo, hi = region[cond]
    u = f" {units.get(cond, '')}".rstrip()
    where = f"{exps[0]} {t0:g}–{t1:g} h" if g.kind == "time_window" else f"{', '.join(exps)}"
    span = f"≈ {lo:.3g}" if f"{lo:.3g}" == f"{hi:.3g}" else f"{lo:.3g}–{hi:.3g}"
    text = (
        f"{g.output} {direction} by {abs(mean):.1f} σ on average while predicted {cond} is {span}{u}, "
        f"{where} ({idx.size} points{', validation data' if data == 'validation' else ''})"
    )
    return Failure(
        kind=g.kind,
        output=g.output,
        experiments=exps,
        direction=direction,
        mean_residual=mean,
        scan_statistic=s,
        threshold=thr,
        n=int(idx.size),
        t_start=t0,
        t_end=t1,
        region=region,
        condition=g.condition,
        data=data,
        text=text,
        points=tuple((str(e), float(t)) for e, t in zip(ev.exp[idx], ev.t[idx], strict=True)),
    )


def _groups(ev: Evaluated) -> list[_Group]:
    """Time-window scans per experiment × output, then region scans per output × predicted output."""
    p = ev.problem
    names = p.output_names
    groups = []
    for e in range(len(p.fit_experiments)):
        for j, o in enumerate(names):
            m = ev.series_index(e, j)
            if m.size >= MIN_WINDOW:
                groups.append(_Group("time_window", o, "", m))
    for j, o in enumerate(names):
        m = np.flatnonzero(p.o_idx == j)
        if m.size < MIN_WINDOW or len(p.fit_experiments) < 2:
            continue
        for k, v in enumerate(names):
            groups.append(_Group("region", o, v, m[np.argsort(ev.y[m, k], kind="stable")]))
    return groups


def _new_regions(time_failures: list[Failure], region_failures: list[Failure]) -> list[Failure]:
    """Region failures (strongest first) less than half covered by time windows or stronger regions."""
    keep: list[Failure] = []
    for f in sorted(region_failures, key=lambda f: -abs(f.scan_statistic)):
        covered = [g for g in time_failures + keep if g.overlaps(f)]
        shared = set().union(*(set(g.points) for g in covered)) & set(f.points) if covered else set()
        if len(shared) < 0.5 * f.n:
            keep.append(f)
    return keep


def locate(ev: Evaluated, alpha: float, min_effect: float, data: str, units: dict[str, str]) -> list[Failure]:
    """Failures of ``ev`` (``data``: "fit" or "validation"): time windows strongest first, then new regions."""
    groups = _groups(ev)
    k_scans = max(len(groups), 1)
    time_failures: list[Failure] = []
    region_failures: list[Failure] = []
    r_scan = ev.scanned
    for g in groups:
        thr = scan_threshold(g.order.size, alpha / k_scans)
        for a, b, s in _scan(r_scan[g.order], thr, min_effect):
            f = _failure(ev, g.order[a:b], g, s, thr, data, units)
            (time_failures if g.kind == "time_window" else region_failures).append(f)
    return sorted(time_failures, key=lambda f: -abs(f.scan_statistic)) + _new_regions(time_failures, region_failures)

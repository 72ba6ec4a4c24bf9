"""Start-point sampling over a positive parameter box, in log10 space.

The paper (Sec. II.A, after eq 4; Sec. II.C) samples and optimises in ``log10``-space
because the prior bounds span several orders of magnitude. Every function here takes
the box in LINEAR parameter units and returns samples in LINEAR units; the log10
transform is internal. All randomness comes from an explicit ``numpy.random.Generator``.

Shapes: ``n`` samples, ``d`` parameters; bounds are ``(d,)``, samples ``(n, d)``.
"""

from __future__ import annotations

import inspect
import numbers

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.stats import qmc

__all__ = [
    "check_log10_box",
    "latin_hypercube_log10",
    "latin_hypercube_unit",
    "uniform_log10",
    "unit_to_log10_box",
]

FloatArray = NDArray[np.float64]

# scipy >= 1.15 takes ``rng=``; older releases only ``seed=``.
_LHS_RNG_KEYWORD = "rng" if "rng" in inspect.signature(qmc.LatinHypercube.__init__).parameters else "seed"


def _check_n(n: object, name: str = "n") -> int:
    if isinstance(n, bool) or not isinstance(n, numbers.Integral):
        raise TypeError(f"{name} must be an int, got {type(n).__name__}")
    if int(n) < 1:
        raise ValueError(f"{name} must be >= 1, got {n}")
    return int(n)


def _check_rng(rng: object) -> np.random.Generator:
    if not isinstance(rng, np.random.Generator):
        raise TypeError(
            f"rng must be a numpy.random.Generator (e.g. numpy.random.default_rng(seed)), got {type(rng).__name__}"
        )
    return rng


def check_log10_box(
    lower: ArrayLike,
    upper: ArrayLike,
    *,
    allow_degenerate: bool = False,
    names: tuple[str, str] = ("lower", "upper"),
) -> tuple[FloatArray, FloatArray]:
    """Validate a positive box and return ``(lower, upper)`` as float arrays of shape (d,).

    Requires 1-D (scalars are promoted to (1,)), equal shapes, d >= 1, finite values,
    ``lower > 0`` and ``upper > lower`` (``upper >= lower`` if ``allow_degenerate``).
    Raises ``ValueError`` naming the offending argument and index.
    """
    lo_name, hi_name = names
    lo = np.atleast_1d(np.asarray(lower, dtype=np.float64))
    hi = np.atleast_1d(np.asarray(upper, dtype=np.float64))
    for arr, nm in ((lo, lo_name), (hi, hi_name)):
        if arr.ndim != 1:
            raise ValueError(f"{nm} must be 1-D (one bound per parameter), got shape {arr.shape}")
        if arr.size == 0:
            raise ValueError(f"{nm} must have at least one entry")
        bad = np.flatnonzero(~np.isfinite(arr))
        if bad.size:
            raise ValueError(f"{nm} must be finite; {nm}[{bad[0]}] = {arr[bad[0]]}")
    if lo.shape != hi.shape:
        raise ValueError(f"{lo_name} and {hi_name} must have the same shape, got {lo.shape} and {hi.shape}")
    bad = np.flatnonzero(lo <= 0)
    if bad.size:
        raise ValueError(f"{lo_name} must be > 0 for log10 sampling; {lo_name}[{bad[0]}] = {lo[bad[0]]}")
    bad = np.flatnonzero(hi < lo) if allow_degenerate else np.flatnonzero(hi <= lo)
    if bad.size:
        rel = ">=" if allow_degenerate else ">"
        j = bad[0]
        raise ValueError(f"{hi_name} must be {rel} {lo_name}; {hi_name}[{j}] = {hi[j]} vs {lo_name}[{j}] = {lo[j]}")
    return lo, hi


def unit_to_log10_box(u: ArrayLike, lower: ArrayLike, upper: ArrayLike) -> FloatArray:
    """Map points ``u`` in [0, 1]^d (shape (n, d)) onto the box, uniformly in log10 space.

    ``theta = 10 ** (log10(lower) + u * (log10(upper) - log10(lower)))``, clipped to
    ``[lower, upper]`` so float round-off never leaves the box. Degenerate dimensions
    (``lower == upper``) are allowed and map to the fixed value. Returns (n, d), linear units.
    """
    lo, hi = check_log10_box(lower, upper, allow_degenerate=True)
    uu = np.asarray(u, dtype=np.float64)
    if uu.ndim != 2 or uu.shape[1] != lo.size:
        raise ValueError(f"u must have shape (n, {lo.size}), got {uu.shape}")
    llo, lhi = np.log10(lo), np.log10(hi)
    theta = np.power(10.0, llo + uu * (lhi - llo))
    return np.asarray(np.clip(theta, lo, hi), dtype=np.float64)


def latin_hypercube_unit(n: int, d: int, rng: np.random.Generator, *, scramble: bool = True) -> FloatArray:
    """Latin hypercube sample of shape (n, d) in [0, 1)^d.

    Each of the ``n`` equal-width strata of every dimension holds exactly one point.
    ``scramble=False`` puts every point at its stratum centre (only the permutation is random).
    Uses ``scipy.stats.qmc.LatinHypercube`` driven by ``rng``.
    """
    n = _check_n(n, "n")
    d = _check_n(d, "d")
    rng = _check_rng(rng)
    sampler = qmc.LatinHypercube(d, scramble=scramble, **{_LHS_RNG_KEYWORD: rng})
    return np.asarray(sampler.random(n), dtype=np.float64)


def latin_hypercube_log10(
    n: int,
    lower: ArrayLike,
    upper: ArrayLike,
    rng: np.random.Generator,
    *,
    scramble: bool = True,
    allow_degenerate: bool = False,
) -> FloatArray:
    """LHS in log10 space over ``[lower, upper]`` (Stage 1 screening, Sec. II.C / Alg. 1 line 2).

    ``lower``/``upper``: (d,), linear units, ``0 < lower < upper``. Returns (n, d) in linear
    units; ``log10`` of each column is Latin-hypercube stratified over
    ``[log10 lower_j, log10 upper_j)``. ``allow_degenerate=True`` accepts ``lower_j == upper_j``
    (e.g. a zero-width tightened box from a one-sample pool) and returns the fixed value there.
    """
    n = _check_n(n, "n")
    lo, hi = check_log10_box(lower, upper, allow_degenerate=allow_degenerate)
    u = latin_hypercube_unit(n, lo.size, rng, scramble=scramble)
    return unit_to_log10_box(u, lo, hi)


def uniform_log10(
    n: int,
    lower: ArrayLike,
    upper: ArrayLike,
    rng: np.random.Generator,
    *,
    allow_degenerate: bool = False,
) -> FloatArray:
    """Plain i.i.d. log-uniform samples over ``[lower, upper]`` (random starts, for comparison).

    Same conventions as :func:`latin_hypercube_log10` but without stratification. Returns (n, d).
    """
    n = _check_n(n, "n")
    lo, hi = check_log10_box(lower, upper, allow_degenerate=allow_degenerate)
    rng = _check_rng(rng)
    u = rng.random((n, lo.size))
    return unit_to_log10_box(u, lo, hi)

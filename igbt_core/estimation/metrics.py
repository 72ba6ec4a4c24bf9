"""Performance metrics of the evaluation protocol (paper Sec. III.A, eqs 23-26).

* prediction error: :func:`nrmse` (eq 23), :func:`nrmse_table`, :func:`nrmse_total` (eq 24) and
  :func:`nrmse_mean` (its mean per experiment × output, comparable when experiments are added);
* parameter error: :func:`relative_parameter_error` (eq 25), :func:`mean_relative_error` (eq 26);
* Monte-Carlo summaries: :func:`median_iqr`, :func:`objective_gap`, :func:`success_fraction`.

Missing measurements are NaN and are dropped pairwise; see :func:`nrmse` for how a
non-finite *model* value is handled.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Iterable, Mapping, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "mean_relative_error",
    "median_iqr",
    "nrmse",
    "nrmse_mean",
    "nrmse_table",
    "nrmse_total",
    "objective_gap",
    "relative_parameter_error",
    "success_fraction",
]

FloatArray = NDArray[np.float64]
NrmseTable = dict[str, dict[str, float]]


def nrmse(y_model: ArrayLike, y_meas: ArrayLike) -> float:
    """NRMSE of one output in one experiment (eq 23), dimensionless.

    ``‖y_model − y_meas‖₂ / ‖y_meas − mean(y_meas)‖₂`` over the sampling times, arrays of
    the same shape (n,) in the output's unit. Time points where ``y_meas`` is NaN (not
    measured) are dropped from both norms and from the mean.

    Conventions: a NaN/inf in ``y_model`` at a *measured* point is not dropped, so the result
    is NaN/inf (a failed prediction never looks good). If fewer than two measured points remain
    or the measurements are constant, the denominator is zero and the result is NaN.
    ±inf in ``y_meas`` raises ``ValueError``.
    """
    ym = np.asarray(y_model, dtype=np.float64)
    yd = np.asarray(y_meas, dtype=np.float64)
    if ym.shape != yd.shape:
        raise ValueError(f"y_model and y_meas must have the same shape, got {ym.shape} and {yd.shape}")
    if np.any(np.isinf(yd)):
        raise ValueError("y_meas contains ±inf; use NaN for missing measurements")
    keep = ~np.isnan(yd)
    ym, yd = ym[keep].ravel(), yd[keep].ravel()
    if yd.size < 2:
        return math.nan
    denom = float(np.linalg.norm(yd - yd.mean()))
    if denom == 0.0:
        return math.nan
    with np.errstate(invalid="ignore", over="ignore"):
        num = float(np.linalg.norm(ym - yd))
    return num / denom


def nrmse_table(
    pred: Mapping[str, Mapping[str, ArrayLike]],
    meas: Mapping[str, Mapping[str, ArrayLike]],
) -> NrmseTable:
    """NRMSE_{e,ℓ} (eq 23) for every experiment ``e`` and output ``ℓ`` present in ``meas``.

    ``pred[e][ℓ]`` and ``meas[e][ℓ]`` are (n_e,) arrays on the same time grid. Outputs only in
    ``pred`` (e.g. the known volume) are ignored; a measured output missing from ``pred``
    raises ``KeyError``. Returns ``{e: {ℓ: float}}`` in the order of ``meas``.
    """
    table: NrmseTable = {}
    for exp, outputs in meas.items():
        if exp not in pred:
            raise KeyError(f"no prediction for experiment {exp!r}")
        row: dict[str, float] = {}
        for out, y_meas in outputs.items():
            if out not in pred[exp]:
                raise KeyError(f"no prediction for output {out!r} of experiment {exp!r}")
            try:
                row[out] = nrmse(pred[exp][out], y_meas)
            except ValueError as err:
                raise ValueError(f"experiment {exp!r}, output {out!r}: {err}") from err
        table[exp] = row
    return table


def nrmse_total(
    table: Mapping[str, Mapping[str, float]],
    experiments: Iterable[str] | None = None,
    *,
    omit_nan: bool = False,
) -> float:
    """NRMSE_total (eq 24): sum of NRMSE_{e,ℓ} over experiments and all their outputs.

    ``experiments`` selects which experiments to sum (default: all in ``table``; the paper uses
    AV1, AV2 and CV); an unknown name raises ``KeyError``. NaN entries propagate (result NaN)
    unless ``omit_nan=True``, which skips them.
    """
    names = list(table) if experiments is None else list(experiments)
    total = 0.0
    for exp in names:
        if exp not in table:
            raise KeyError(f"experiment {exp!r} not in the NRMSE table")
        for value in table[exp].values():
            v = float(value)
            if omit_nan and math.isnan(v):
                continue
            total += v
    return total


def nrmse_mean(table: Mapping[str, Mapping[str, float | None]]) -> float | None:
    """The mean NRMSE per experiment × output: the sum of eq 24 over the table's finite entries
    divided by their number. NRMSE_total grows with every experiment and output added, even when the
    model fits as well; this mean stays comparable across data revisions. Entries that are NaN,
    ±inf or ``None`` (a stored table's ``null``: fewer than two measured points) do not count.
    ``None`` when no entry is finite."""
    values = [float(v) for row in table.values() for v in row.values()
              if isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)]
    return math.fsum(values) / len(values) if values else None


def _check_theta_pair(theta_hat: ArrayLike, theta_ref: ArrayLike) -> tuple[FloatArray, FloatArray]:
    th = np.asarray(theta_hat, dtype=np.float64)
    tr = np.asarray(theta_ref, dtype=np.float64)
    if th.ndim != 1 or th.shape != tr.shape:
        raise ValueError(f"theta_hat and theta_ref must be 1-D with the same shape, got {th.shape} and {tr.shape}")
    if not np.all(np.isfinite(tr)) or np.any(tr == 0):
        raise ValueError("theta_ref must be finite and non-zero")
    return th, tr


def relative_parameter_error(theta_hat: ArrayLike, theta_ref: ArrayLike) -> FloatArray:
    """ε_j = |θ̂_j − θ_ref,j| / |θ_ref,j| (eq 25; θ_ref = θ^pseudo), shape (d,), dimensionless."""
    th, tr = _check_theta_pair(theta_hat, theta_ref)
    return np.asarray(np.abs(th - tr) / np.abs(tr), dtype=np.float64)


def mean_relative_error(theta_hat: ArrayLike, theta_ref: ArrayLike, subset: Sequence[int] | None = None) -> float:
    """ε̄ = mean_j ε_j (eq 26), over all d parameters or over ``subset`` (parameter indices,
    e.g. the practically identifiable ones). ``subset`` must be non-empty, unique, in range."""
    eps = relative_parameter_error(theta_hat, theta_ref)
    if subset is None:
        return float(eps.mean())
    idx = list(subset)
    if not idx:
        raise ValueError("subset must not be empty")
    for i in idx:
        if isinstance(i, bool) or not isinstance(i, numbers.Integral):
            raise TypeError(f"subset must contain int parameter indices, got {i!r}")
        if not 0 <= int(i) < eps.size:
            raise ValueError(f"subset index {i} out of range for {eps.size} parameters")
    if len(set(int(i) for i in idx)) != len(idx):
        raise ValueError(f"subset contains duplicate indices: {idx}")
    return float(eps[np.asarray(idx, dtype=np.intp)].mean())


def median_iqr(values: ArrayLike, *, omit_nan: bool = False) -> tuple[float, float]:
    """``(median, q75 − q25)`` over Monte-Carlo runs (Sec. III.A), linear-interpolated
    percentiles (numpy default). NaN propagates unless ``omit_nan=True``. Empty → ValueError."""
    v = np.asarray(values, dtype=np.float64).ravel()
    if omit_nan:
        v = v[~np.isnan(v)]
    if v.size == 0:
        raise ValueError("median_iqr needs at least one value")
    if np.any(np.isnan(v)):
        return math.nan, math.nan
    q25, q50, q75 = np.percentile(v, [25.0, 50.0, 75.0])
    return float(q50), float(q75 - q25)


def objective_gap(objectives: ArrayLike, global_optimum: float, *, relative: bool = True) -> FloatArray:
    """Gap of each run's final objective to the global optimum Φ*, shape (n_runs,).

    ``relative=True``: ``(Φ − Φ*) / |Φ*|`` (requires Φ* ≠ 0); else ``Φ − Φ*``. Negative means
    the run beat the reference optimum. NaN objectives give NaN.
    """
    phi = np.atleast_1d(np.asarray(objectives, dtype=np.float64)).ravel()
    opt = float(global_optimum)
    if not math.isfinite(opt):
        raise ValueError(f"global_optimum must be finite, got {global_optimum}")
    gap = phi - opt
    if relative:
        if opt == 0.0:
            raise ValueError("relative objective gap is undefined for global_optimum == 0")
        gap = gap / abs(opt)
    return np.asarray(gap, dtype=np.float64)


def success_fraction(objectives: ArrayLike, global_optimum: float, rtol: float, *, atol: float = 0.0) -> float:
    """Fraction of runs with ``Φ − Φ* ≤ rtol·|Φ*| + atol`` (runs below Φ* count as successes).

    NaN/inf objectives (failed runs) count as failures but stay in the denominator.
    """
    if rtol < 0 or atol < 0:
        raise ValueError(f"rtol and atol must be >= 0, got rtol={rtol}, atol={atol}")
    gap = objective_gap(objectives, global_optimum, relative=False)
    if gap.size == 0:
        raise ValueError("success_fraction needs at least one objective")
    tol = rtol * abs(float(global_optimum)) + atol
    ok = np.isfinite(gap) & (gap <= tol)
    return float(np.count_nonzero(ok)) / gap.size

"""Stage 1 bound tightening: joint (paper eq 9) and identifiability-guided (eq 10).

Inputs are the Stage 1 screening samples ``samples`` of shape (n, d) in LINEAR units
(from :func:`igbt_core.estimation.sampling.latin_hypercube_log10`), their objective values, and a
feasibility mask. Elites are chosen by :func:`joint_elites` (joint objective, eq 3) or
:func:`output_elites` (single-output objectives, eq 5); pools are turned into a
:class:`TightenedBox` by :func:`joint_tightening` or :func:`ig_tightening`.

Defaults reproduce the paper exactly: the tightened interval of parameter ``j`` is
``[min P_j, max P_j]`` and an empty pool keeps the prior bounds. Two optional
deviations (both off by default) are provided:

* ``margin``: widen each tightened interval by ``margin * width`` on each side, where the
  width is measured in log10 space.
* ``min_log10_width``: a pool whose log10 spread is below this value (e.g. a one-sample pool,
  ``min == max``, which gives a zero-width box) is widened symmetrically in log10 space to
  this width, shifted if necessary to stay inside the prior box. Stage 2 refinement needs
  a box of non-zero width; with the default 0.0 a one-sample pool gives ``lower == upper``.

Every tightened bound is clipped to the prior box.
"""

from __future__ import annotations

import json
import numbers
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from igbt_core.estimation.sampling import check_log10_box

__all__ = [
    "TightenedBox",
    "ig_tightening",
    "joint_elites",
    "joint_tightening",
    "output_elites",
]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]
BoolArray = NDArray[np.bool_]


# --------------------------------------------------------------------------- elites


def _check_n_best(n_best: object) -> int:
    if isinstance(n_best, bool) or not isinstance(n_best, numbers.Integral):
        raise TypeError(f"n_best must be an int, got {type(n_best).__name__}")
    if int(n_best) < 1:
        raise ValueError(f"n_best must be >= 1, got {n_best}")
    return int(n_best)


def _check_feasible(feasible: ArrayLike | None, n: int) -> BoolArray:
    if feasible is None:
        return np.ones(n, dtype=np.bool_)
    f = np.asarray(feasible)
    if f.dtype != np.bool_:
        raise TypeError(f"feasible must be a boolean mask (dtype bool), got dtype {f.dtype}; pass a mask, not indices")
    if f.shape != (n,):
        raise ValueError(f"feasible must have shape ({n},), got {f.shape}")
    return f


def _elites_1d(values: FloatArray, n_best: int, mask: BoolArray) -> IntArray:
    ok = mask & np.isfinite(values)
    idx = np.flatnonzero(ok)
    order = np.argsort(values[idx], kind="stable")
    return np.asarray(idx[order[:n_best]], dtype=np.intp)


def joint_elites(phi: ArrayLike, n_best: int, feasible: ArrayLike | None = None) -> IntArray:
    """Indices of the joint elite set E_joint (Sec. II.C, before eq 9).

    ``phi``: (n,) joint objective Φ_PI (eq 3) per sample. ``feasible``: (n,) bool mask
    (``None`` = all feasible). NaN/±inf objectives are treated as infeasible. Returns up to
    ``n_best`` indices (intp) of feasible samples, ordered by increasing ``phi``; ties keep
    index order (stable). Fewer feasible samples than ``n_best`` → all of them.
    """
    p = np.asarray(phi, dtype=np.float64)
    if p.ndim != 1:
        raise ValueError(f"phi must be 1-D with shape (n,), got shape {p.shape}")
    n_best = _check_n_best(n_best)
    mask = _check_feasible(feasible, p.shape[0])
    return _elites_1d(p, n_best, mask)


def output_elites(phi_out: ArrayLike, n_best: int, feasible: ArrayLike | None = None) -> list[IntArray]:
    """Per-output elite sets E_ℓ (Sec. II.C, before eq 10; Alg. 1 line 7).

    ``phi_out``: (n, n_outputs) single-output objectives Φ_PI,ℓ (eq 5). Returns one index array
    per output (column), each as in :func:`joint_elites`. A NaN/inf entry excludes that sample
    for that output only; ``feasible`` (n,) excludes it for all outputs.
    """
    p = np.asarray(phi_out, dtype=np.float64)
    if p.ndim != 2:
        raise ValueError(f"phi_out must be 2-D with shape (n, n_outputs), got shape {p.shape}")
    n_best = _check_n_best(n_best)
    mask = _check_feasible(feasible, p.shape[0])
    return [_elites_1d(p[:, ell], n_best, mask) for ell in range(p.shape[1])]


# --------------------------------------------------------------------------- result


def _frozen_array(x: ArrayLike, dtype: Any) -> NDArray[Any]:
    a = np.array(x, dtype=dtype, copy=True)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class TightenedBox:
    """The tightened box Θ^init = [lower, upper] (Sec. II.C, eqs 9-10).

    All arrays have shape (d,); bounds are in LINEAR parameter units and read-only.

    * ``lower``, ``upper``: tightened bounds (``prior_*`` where the pool was empty).
    * ``prior_lower``, ``prior_upper``: the prior box Θ (eq 4).
    * ``pool_sizes``: number of distinct samples in the pool P_j.
    * ``contributors``: per parameter, the outputs whose elites entered P_j (output names if
      given, else output indices); for joint tightening ``("joint",)`` (or ``()`` if empty).
    * ``tightened``: whether P_j was non-empty (so the bounds came from the pool).
    * ``method``: ``"joint"`` (eq 9) or ``"ig"`` (eq 10); ``margin``, ``min_log10_width``: the
      options used.
    """

    lower: FloatArray
    upper: FloatArray
    prior_lower: FloatArray
    prior_upper: FloatArray
    pool_sizes: IntArray
    contributors: tuple[tuple[str | int, ...], ...]
    tightened: BoolArray
    method: str = "ig"
    margin: float = 0.0
    min_log10_width: float = 0.0

    def __post_init__(self) -> None:
        for name in ("lower", "upper", "prior_lower", "prior_upper"):
            object.__setattr__(self, name, _frozen_array(getattr(self, name), np.float64))
        object.__setattr__(self, "pool_sizes", _frozen_array(self.pool_sizes, np.intp))
        object.__setattr__(self, "tightened", _frozen_array(self.tightened, np.bool_))
        object.__setattr__(self, "contributors", tuple(tuple(c) for c in self.contributors))
        d = self.prior_lower.shape
        for name in ("lower", "upper", "prior_upper", "pool_sizes", "tightened"):
            if getattr(self, name).shape != d or len(d) != 1:
                raise ValueError(f"TightenedBox.{name} must have shape {d}")
        if len(self.contributors) != d[0]:
            raise ValueError(f"TightenedBox.contributors must have {d[0]} entries")

    @property
    def n_parameters(self) -> int:
        return int(self.lower.shape[0])

    @property
    def log10_width(self) -> FloatArray:
        """(d,) width ``log10(upper) - log10(lower)`` in decades."""
        return np.asarray(np.log10(self.upper) - np.log10(self.lower), dtype=np.float64)

    @property
    def log10_width_ratio(self) -> FloatArray:
        """(d,) tightened log10 width divided by the prior log10 width (1 = not tightened)."""
        prior = np.log10(self.prior_upper) - np.log10(self.prior_lower)
        return np.asarray(self.log10_width / prior, dtype=np.float64)

    def contains(self, theta: ArrayLike) -> BoolArray:
        """Whether each point of ``theta`` ((d,) or (n, d), linear units) lies in the box."""
        t = np.asarray(theta, dtype=np.float64)
        return np.asarray(np.all((t >= self.lower) & (t <= self.upper), axis=-1))

    def to_dict(self) -> dict[str, Any]:
        """Plain-Python representation (lists, floats, ints, bools, strings)."""
        return {
            "method": self.method,
            "margin": float(self.margin),
            "min_log10_width": float(self.min_log10_width),
            "lower": self.lower.tolist(),
            "upper": self.upper.tolist(),
            "prior_lower": self.prior_lower.tolist(),
            "prior_upper": self.prior_upper.tolist(),
            "pool_sizes": [int(v) for v in self.pool_sizes],
            "contributors": [list(c) for c in self.contributors],
            "tightened": [bool(v) for v in self.tightened],
        }

    def to_json(self) -> str:
        """JSON string of :meth:`to_dict` (floats round-trip exactly)."""
        return json.dumps(self.to_dict())

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TightenedBox:
        return cls(
            lower=np.asarray(data["lower"], dtype=np.float64),
            upper=np.asarray(data["upper"], dtype=np.float64),
            prior_lower=np.asarray(data["prior_lower"], dtype=np.float64),
            prior_upper=np.asarray(data["prior_upper"], dtype=np.float64),
            pool_sizes=np.asarray(data["pool_sizes"], dtype=np.intp),
            contributors=tuple(tuple(c) for c in data["contributors"]),
            tightened=np.asarray(data["tightened"], dtype=np.bool_),
            method=str(data.get("method", "ig")),
            margin=float(data.get("margin", 0.0)),
            min_log10_width=float(data.get("min_log10_width", 0.0)),
        )

    @classmethod
    def from_json(cls, text: str) -> TightenedBox:
        return cls.from_dict(json.loads(text))


# --------------------------------------------------------------------------- tightening


def _check_samples(samples: ArrayLike, d: int) -> FloatArray:
    s = np.asarray(samples, dtype=np.float64)
    if s.ndim != 2 or s.shape[1] != d:
        raise ValueError(f"samples must have shape (n, {d}) to match the prior box, got {s.shape}")
    return s


def _check_indices(idx: ArrayLike, n: int, name: str) -> IntArray:
    a = np.asarray(idx)
    if a.size == 0:
        return np.zeros(0, dtype=np.intp)
    if a.ndim != 1 or not np.issubdtype(a.dtype, np.integer):
        raise ValueError(f"{name} must be a 1-D array of integer sample indices, got {a.dtype} {a.shape}")
    if a.min() < 0 or a.max() >= n:
        raise ValueError(f"{name} contains indices outside [0, {n})")
    return a.astype(np.intp)


def _check_options(margin: float, min_log10_width: float) -> tuple[float, float]:
    m, w = float(margin), float(min_log10_width)
    if not np.isfinite(m) or m < 0:
        raise ValueError(f"margin must be finite and >= 0, got {margin}")
    if not np.isfinite(w) or w < 0:
        raise ValueError(f"min_log10_width must be finite and >= 0, got {min_log10_width}")
    return m, w


def _interval(
    values: FloatArray, plo: float, phi: float, margin: float, min_w: float, where: str
) -> tuple[float, float]:
    """Tightened interval for one parameter from its pooled values (eq 9 + options)."""
    if not np.all(np.isfinite(values)) or np.any(values <= 0):
        raise ValueError(f"pooled sample values of {where} must be finite and > 0 (linear units)")
    lo, hi = float(values.min()), float(values.max())
    if margin > 0.0 or min_w > 0.0:
        llo, lhi = float(np.log10(lo)), float(np.log10(hi))
        pllo, plhi = float(np.log10(plo)), float(np.log10(phi))
        width = lhi - llo
        llo, lhi = llo - margin * width, lhi + margin * width
        if lhi - llo < min_w:
            centre = 0.5 * (llo + lhi)
            llo, lhi = centre - 0.5 * min_w, centre + 0.5 * min_w
            if llo < pllo:  # shift, rather than clip, to keep the requested width
                llo, lhi = pllo, pllo + min_w
            elif lhi > plhi:
                llo, lhi = plhi - min_w, plhi
        # keep the pooled samples exactly inside despite log/exp round-off
        lo = min(lo, float(10.0**llo))
        hi = max(hi, float(10.0**lhi))
    lo = float(np.clip(lo, plo, phi))
    hi = float(np.clip(hi, plo, phi))
    return lo, hi


def _build_box(
    samples: FloatArray,
    pools: Sequence[IntArray],
    contributors: Sequence[tuple[str | int, ...]],
    plo: FloatArray,
    phi: FloatArray,
    margin: float,
    min_w: float,
    method: str,
) -> TightenedBox:
    d = plo.size
    lower, upper = plo.copy(), phi.copy()
    sizes = np.zeros(d, dtype=np.intp)
    tightened = np.zeros(d, dtype=np.bool_)
    for j in range(d):
        pool = pools[j]
        sizes[j] = pool.size
        if pool.size == 0:
            continue
        tightened[j] = True
        lower[j], upper[j] = _interval(samples[pool, j], float(plo[j]), float(phi[j]), margin, min_w, f"parameter {j}")
    return TightenedBox(
        lower=lower,
        upper=upper,
        prior_lower=plo,
        prior_upper=phi,
        pool_sizes=sizes,
        contributors=tuple(contributors),
        tightened=tightened,
        method=method,
        margin=margin,
        min_log10_width=min_w,
    )


def joint_tightening(
    samples: ArrayLike,
    elite_idx: ArrayLike,
    prior_lower: ArrayLike,
    prior_upper: ArrayLike,
    *,
    margin: float = 0.0,
    min_log10_width: float = 0.0,
) -> TightenedBox:
    """Joint bound tightening (eq 9, methods M3-M4).

    ``samples``: (n, d) linear units; ``elite_idx``: indices into ``samples`` (E_joint, e.g.
    from :func:`joint_elites`); ``prior_lower``/``prior_upper``: (d,) prior box Θ (eq 4).
    Every parameter's pool is the elites' values: bounds ``[min P_j, max P_j]``. An empty
    elite set keeps the prior box. See the module docstring for ``margin``/``min_log10_width``.
    """
    plo, phi = check_log10_box(prior_lower, prior_upper, names=("prior_lower", "prior_upper"))
    s = _check_samples(samples, plo.size)
    m, w = _check_options(margin, min_log10_width)
    elites = np.unique(_check_indices(elite_idx, s.shape[0], "elite_idx"))
    contrib: tuple[str | int, ...] = ("joint",) if elites.size else ()
    return _build_box(s, [elites] * plo.size, [contrib] * plo.size, plo, phi, m, w, "joint")


def ig_tightening(
    samples: ArrayLike,
    elites_per_output: Sequence[ArrayLike],
    m_id: ArrayLike,
    prior_lower: ArrayLike,
    prior_upper: ArrayLike,
    output_names: Sequence[str] | None = None,
    *,
    margin: float = 0.0,
    min_log10_width: float = 0.0,
) -> TightenedBox:
    """Identifiability-guided bound tightening (eq 10, methods M5-M6; Alg. 1 lines 7-11).

    ``samples``: (n, d) linear units. ``elites_per_output``: n_outputs index arrays E_ℓ
    (e.g. from :func:`output_elites`). ``m_id``: (n_outputs, d) 0/1 (or bool) matrix,
    ``m_id[ℓ, j] = 1`` iff θ_j is structurally identifiable from output ℓ (Table III).
    The pool of parameter j is the union of the E_ℓ with ``m_id[ℓ, j] = 1`` (duplicates counted
    once); bounds ``[min P_j, max P_j]``; empty pool → prior bounds. ``output_names``
    (n_outputs,) label ``contributors``; otherwise output indices are used.
    """
    plo, phi = check_log10_box(prior_lower, prior_upper, names=("prior_lower", "prior_upper"))
    d = plo.size
    s = _check_samples(samples, d)
    m, w = _check_options(margin, min_log10_width)

    mid = np.asarray(m_id)
    if mid.ndim != 2 or mid.shape[1] != d:
        raise ValueError(f"m_id must have shape (n_outputs, {d}), got {mid.shape}")
    if not np.all((mid == 0) | (mid == 1)):
        raise ValueError("m_id must contain only 0/1 (or False/True)")
    mid = mid.astype(np.bool_)
    n_out = mid.shape[0]
    if len(elites_per_output) != n_out:
        raise ValueError(f"elites_per_output has {len(elites_per_output)} entries but m_id has {n_out} rows")
    labels: tuple[str | int, ...]
    if output_names is None:
        labels = tuple(range(n_out))
    else:
        if isinstance(output_names, str):
            raise TypeError("output_names must be a sequence of names, not a single string")
        labels = tuple(str(x) for x in output_names)
        if len(labels) != n_out:
            raise ValueError(f"output_names has {len(labels)} entries but m_id has {n_out} rows")
        if len(set(labels)) != n_out:
            raise ValueError(f"output_names must be unique, got {labels}")

    elites = [
        np.unique(_check_indices(e, s.shape[0], f"elites_per_output[{ell}]")) for ell, e in enumerate(elites_per_output)
    ]
    pools: list[IntArray] = []
    contributors: list[tuple[str | int, ...]] = []
    for j in range(d):
        outs = [ell for ell in range(n_out) if mid[ell, j] and elites[ell].size > 0]
        contributors.append(tuple(labels[ell] for ell in outs))
        if outs:
            pools.append(np.unique(np.concatenate([elites[ell] for ell in outs])))
        else:
            pools.append(np.zeros(0, dtype=np.intp))
    return _build_box(s, pools, contributors, plo, phi, m, w, "ig")

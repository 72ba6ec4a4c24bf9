"""Measured feed profiles → piecewise-constant input pieces (the one home of that conversion).

An experiment's input is given either as pieces ``[[t_start, t_end, value], …]`` or as a profile:

* ``{"accumulated": [[t, A], …]}`` — a cumulative-feed series (e.g. µL fed since the start, as a
  BioLector logs it). Between consecutive points the rate is ``ΔA/Δt``, so the pieces reproduce the
  accumulated amount exactly at every point (and interpolate it linearly in between). ``A`` must
  not decrease; intervals without feed give no piece.
* ``{"exponential": {"t_start", "t_end", "rate", "mu", "pieces"?}}`` — ``F = rate·exp(mu·(t − t_start))``
  on ``[t_start, t_end]``. It becomes ``pieces`` piecewise-constant pieces of equal width whose
  value is the piece's mean rate, so the fed amount is exact at every piece end. The approximation:
  inside a piece the rate is constant instead of exponential (the fed amount deviates from the
  exact one by at most ``|rate change across a piece| · width / 8``, then catches up at the piece
  end). The default ``pieces`` is the smallest number for which the rate changes by less than 1 %
  across each piece.

:func:`normalise_inputs` is called when an :class:`~igbt_core.simulate.experiment.Experiment` is
built, so everything downstream (segments, the integrator, the service's stored inputs) sees pieces.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

from igbt_core.errors import ExperimentError

__all__ = [
    "MAX_FEED_POINTS",
    "MAX_PIECES",
    "PROFILE_KINDS",
    "accumulated_pieces",
    "exponential_pieces",
    "normalise_input",
    "normalise_inputs",
]

#: the most pieces one input may have (also the cap of an exponential feed's pieces and of an
#: experiment's segments, ``experiment.MAX_SEGMENTS``); an accumulated series of a 36 h BioLector
#: run read every 6 min (356 points, 355 pieces) fits
MAX_PIECES = 500
#: the most points of an accumulated-feed series (one piece per interval)
MAX_FEED_POINTS = MAX_PIECES + 1
#: the largest |mu·(t_end − t_start)| of an exponential feed (e^50 ≈ 5e21: beyond it is not a feed)
_MAX_GROWTH = 50.0
#: the default piece width keeps the rate's change across one piece below this fraction
_MAX_CHANGE = 0.01
PROFILE_KINDS = ("accumulated", "exponential")
_EXPONENTIAL_FIELDS = ("t_start", "t_end", "rate", "mu", "pieces")


def _number(value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ExperimentError("must be a number", field=where)
    v = float(value)
    if not math.isfinite(v):
        raise ExperimentError("must be finite", field=where)
    return v


def accumulated_pieces(points: Any, where: str = "accumulated") -> list[list[float]]:
    """Pieces ``[[t_i, t_{i+1}, (A_{i+1} − A_i)/(t_{i+1} − t_i)], …]`` of a cumulative series.

    ``points`` is ``[[t, A], …]``: at least two, ``t`` strictly increasing, ``A`` non-decreasing,
    all finite. Intervals with ``ΔA = 0`` give no piece (the input is 0 outside its pieces).
    """
    if not isinstance(points, Sequence) or isinstance(points, str):
        raise ExperimentError("must be a list of [t, A] points", field=where)
    if len(points) < 2:
        raise ExperimentError("needs at least two [t, A] points", field=where)
    if len(points) > MAX_FEED_POINTS:
        raise ExperimentError(f"more than {MAX_FEED_POINTS} points", field=where)
    ts: list[float] = []
    acc: list[float] = []
    for i, point in enumerate(points):
        if not isinstance(point, Sequence) or isinstance(point, str) or len(point) != 2:
            raise ExperimentError("each point is [t, A]", field=f"{where}[{i}]")
        t, a = _number(point[0], f"{where}[{i}]"), _number(point[1], f"{where}[{i}]")
        if ts and t <= ts[-1]:
            raise ExperimentError("times must increase strictly", field=f"{where}[{i}]")
        if acc and a < acc[-1]:
            raise ExperimentError("the accumulated amount must not decrease", field=f"{where}[{i}]")
        ts.append(t)
        acc.append(a)
    pieces = []
    for i in range(len(ts) - 1):
        rate = (acc[i + 1] - acc[i]) / (ts[i + 1] - ts[i])
        if not math.isfinite(rate):
            raise ExperimentError("the rate ΔA/Δt overflows", field=f"{where}[{i + 1}]")
        if rate > 0.0:
            pieces.append([ts[i], ts[i + 1], rate])
    return pieces


def default_exponential_pieces(mu: float, duration: float) -> int:
    """The fewest equal pieces over ``duration`` across each of which ``exp(mu·t)`` changes by < 1 %."""
    width = math.log1p(_MAX_CHANGE) / abs(mu) if mu != 0.0 else math.inf
    return max(1, math.ceil(duration / width * (1.0 + 1e-12))) if math.isfinite(width) else 1


def exponential_pieces(spec: Any, where: str = "exponential") -> list[list[float]]:
    """Pieces of ``F = rate·exp(mu·(t − t_start))`` on ``[t_start, t_end]``, each piece's value its
    exact mean, so the fed amount ``∫F dt`` is exact at every piece end."""
    if not isinstance(spec, Mapping):
        raise ExperimentError("must be an object with t_start, t_end, rate, mu (and optionally pieces)", field=where)
    extra = sorted(str(k) for k in set(spec) - set(_EXPONENTIAL_FIELDS))
    if extra:
        raise ExperimentError(f"unknown field (known: {', '.join(_EXPONENTIAL_FIELDS)})", field=f"{where}.{extra[0]}")
    for req in ("t_start", "t_end", "rate", "mu"):
        if req not in spec:
            raise ExperimentError("required", field=f"{where}.{req}")
    t_start, t_end = _number(spec["t_start"], f"{where}.t_start"), _number(spec["t_end"], f"{where}.t_end")
    rate, mu = _number(spec["rate"], f"{where}.rate"), _number(spec["mu"], f"{where}.mu")
    if t_end <= t_start:
        raise ExperimentError("must be after t_start", field=f"{where}.t_end")
    duration = t_end - t_start
    if abs(mu) * duration > _MAX_GROWTH:
        raise ExperimentError(f"|mu·(t_end − t_start)| must not exceed {_MAX_GROWTH:g}", field=f"{where}.mu")
    if spec.get("pieces") is not None:  # null: the default
        n = spec["pieces"]
        if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= MAX_PIECES:
            raise ExperimentError(f"must be an integer from 1 to {MAX_PIECES}", field=f"{where}.pieces")
    else:
        n = default_exponential_pieces(mu, duration)
        if n > MAX_PIECES:
            raise ExperimentError(
                f"a rate change below 1 % per piece needs {n} pieces (> {MAX_PIECES}); give 'pieces'",
                field=f"{where}.pieces",
            )
    edges = [t_start + duration * i / n for i in range(n)] + [t_end]
    pieces = []
    for a, b in zip(edges[:-1], edges[1:], strict=True):
        pieces.append([a, b, rate * _mean_exp(mu, a - t_start, b - t_start)])
    return pieces


def _mean_exp(mu: float, a: float, b: float) -> float:
    """(1/(b − a))·∫_a^b exp(mu·s) ds, accurate also for small mu·(b − a)."""
    d = mu * (b - a)
    if d == 0.0:
        return math.exp(mu * a)
    return math.exp(mu * a) * math.expm1(d) / d


def normalise_input(value: Any, where: str) -> list[list[float]]:
    """One input's pieces: a list of pieces is returned as floats; a profile object is converted."""
    if isinstance(value, Mapping):
        keys = [k for k in value if not (isinstance(k, str) and k.startswith("_"))]
        if len(keys) != 1 or keys[0] not in PROFILE_KINDS:
            raise ExperimentError(
                "a feed profile is an object with exactly one of 'accumulated' or 'exponential'", field=where
            )
        kind = keys[0]
        if kind == "accumulated":
            return accumulated_pieces(value[kind], f"{where}.accumulated")
        return exponential_pieces(value[kind], f"{where}.exponential")
    if not isinstance(value, Sequence) or isinstance(value, str):
        raise ExperimentError("must be a list of [t_start, t_end, value] pieces or a feed profile", field=where)
    out = []
    for i, piece in enumerate(value):
        if not isinstance(piece, Sequence) or isinstance(piece, str):
            raise ExperimentError("each piece is [t_start, t_end, value]", field=f"{where}[{i}]")
        try:
            out.append([float(z) for z in piece])
        except (TypeError, ValueError):
            raise ExperimentError("each piece is [t_start, t_end, value] (numbers)", field=f"{where}[{i}]") from None
    return out


def normalise_inputs(inputs: Mapping[str, Any], where: str = "inputs") -> dict[str, list[list[float]]]:
    """Every input as pieces (profiles converted by :func:`accumulated_pieces` / :func:`exponential_pieces`)."""
    if not isinstance(inputs, Mapping):
        raise ExperimentError("must be an object: input name → pieces or feed profile", field=where)
    return {str(name): normalise_input(value, f"{where}.{name}") for name, value in inputs.items()}

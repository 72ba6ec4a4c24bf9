"""Signal-dependent measurement noise (paper eq 20, Table II) and residual weights.

``σ_ℓ(t) = a_ℓ · |y_ℓ(t)| + b_ℓ`` with ``a`` dimensionless and ``b`` in the output's unit
(g/L for the case study). The paper writes ``a·y + b``; we evaluate at ``|y|`` so that a
(noisy, slightly negative) concentration never gives a smaller σ. Values are not clipped.

Synthetic data: ``y^M = y + ε``, ``ε ~ N(0, σ(y)²)`` with σ evaluated at the TRUE ``y``.
The objective (eq 3) uses ``C̃⁻¹ = diag(1/σ²)``, i.e. residual weights ``w = 1/σ``
(:func:`weights`), so that ``Φ = Σ (w·r)²``.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["NoiseModel", "check_sigma", "weights"]

FloatArray = NDArray[np.float64]


def check_sigma(sigma: ArrayLike, name: str = "sigma") -> FloatArray:
    """Return ``sigma`` as a float array after checking every entry is finite and > 0.

    Raises ``ValueError`` naming ``name``, the number of bad entries and the first one.
    """
    s = np.asarray(sigma, dtype=np.float64)
    bad = ~(np.isfinite(s) & (s > 0))
    if np.any(bad):
        first = np.argwhere(bad)[0]
        where = tuple(int(i) for i in first) if s.ndim else ()
        raise ValueError(
            f"{name} must be finite and > 0; {int(bad.sum())} bad entr"
            f"{'y' if int(bad.sum()) == 1 else 'ies'}, first at index {where}: {s[where]}"
        )
    return s


def weights(sigma: ArrayLike, name: str = "sigma") -> FloatArray:
    """Residual weights ``1/σ`` (same shape as ``sigma``, unit 1/[y]); see :func:`check_sigma`."""
    return np.asarray(1.0 / check_sigma(sigma, name), dtype=np.float64)


@dataclass(frozen=True)
class NoiseModel:
    """Per-output coefficients of ``σ = a·|y| + b`` (eq 20).

    ``a[output]`` ≥ 0 (dimensionless), ``b[output]`` ≥ 0 (unit of the output), ``a + b > 0``;
    ``a`` and ``b`` must name the same outputs. Note that with ``b = 0`` the σ of a zero
    signal is 0: :meth:`sample` then adds no noise there, and :func:`weights` raises.
    """

    a: dict[str, float]
    b: dict[str, float]

    def __post_init__(self) -> None:
        if not isinstance(self.a, Mapping) or not isinstance(self.b, Mapping):
            raise TypeError("NoiseModel.a and NoiseModel.b must be mappings output -> float")
        missing_b = [k for k in self.a if k not in self.b]
        missing_a = [k for k in self.b if k not in self.a]
        if missing_b:
            raise ValueError(f"output {missing_b[0]!r}: has 'a' but no 'b' coefficient")
        if missing_a:
            raise ValueError(f"output {missing_a[0]!r}: has 'b' but no 'a' coefficient")
        if not self.a:
            raise ValueError("NoiseModel needs at least one output")
        a: dict[str, float] = {}
        b: dict[str, float] = {}
        for out in self.a:
            if not isinstance(out, str):
                raise TypeError(f"output names must be str, got {out!r}")
            for field, src, dst in (("a", self.a, a), ("b", self.b, b)):
                try:
                    v = float(src[out])
                except (TypeError, ValueError) as err:
                    raise ValueError(f"output {out!r}: {field} must be a number, got {src[out]!r}") from err
                if not math.isfinite(v) or v < 0:
                    raise ValueError(f"output {out!r}: {field} must be finite and >= 0, got {v}")
                dst[out] = v
            if a[out] + b[out] <= 0:
                raise ValueError(f"output {out!r}: a and b are both 0, so sigma would be 0 (need a + b > 0)")
        object.__setattr__(self, "a", a)
        object.__setattr__(self, "b", b)

    def __hash__(self) -> int:
        return hash((frozenset(self.a.items()), frozenset(self.b.items())))

    @classmethod
    def case_study(cls) -> NoiseModel:
        """Table II coefficients for the fed-batch case study (outputs c_S, c_X, c_P in g/L)."""
        return cls(
            a={"c_S": 0.06, "c_X": 0.04, "c_P": 0.05},
            b={"c_S": 0.25, "c_X": 0.03, "c_P": 0.25},
        )

    @property
    def outputs(self) -> tuple[str, ...]:
        return tuple(self.a)

    def _coeffs(self, output: str) -> tuple[float, float]:
        if output not in self.a:
            raise KeyError(f"no noise coefficients for output {output!r}; known: {list(self.a)}")
        return self.a[output], self.b[output]

    def sigma(self, output: str, y: ArrayLike) -> FloatArray:
        """σ = a·|y| + b (eq 20) for ``output``; same shape as ``y``, unit of ``y``.

        NaN in ``y`` gives NaN (use :func:`check_sigma` before weighting).
        """
        a, b = self._coeffs(output)
        return np.asarray(a * np.abs(np.asarray(y, dtype=np.float64)) + b, dtype=np.float64)

    def sigmas(self, y: Mapping[str, ArrayLike]) -> dict[str, FloatArray]:
        """:meth:`sigma` for every output in ``y``."""
        return {out: self.sigma(out, vals) for out, vals in y.items()}

    def sample(self, y_true: Mapping[str, ArrayLike], rng: np.random.Generator) -> dict[str, FloatArray]:
        """Noisy measurements ``y_true + ε``, ``ε ~ N(0, σ(y_true)²)`` independently per entry.

        ``y_true``: output → array (any shape), must be finite and every output known to the
        model. Draws are made in the model's output order (:attr:`outputs`), so the result for a
        given ``rng`` state does not depend on the key order of ``y_true``. Returns a new dict
        in the key order of ``y_true``.
        """
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
        for out in y_true:
            self._coeffs(out)
        drawn: dict[str, FloatArray] = {}
        for out in self.outputs:
            if out not in y_true:
                continue
            y = np.asarray(y_true[out], dtype=np.float64)
            if not np.all(np.isfinite(y)):
                raise ValueError(f"y_true[{out!r}] must be finite")
            drawn[out] = y + rng.normal(0.0, 1.0, size=y.shape) * self.sigma(out, y)
        return {out: drawn[out] for out in y_true}

    def to_dict(self) -> dict[str, Any]:
        return {"a": dict(self.a), "b": dict(self.b)}

    def to_json(self) -> str:
        """JSON ``{"a": {output: a}, "b": {output: b}}``."""
        return json.dumps(self.to_dict())

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> NoiseModel:
        if not isinstance(data, Mapping) or set(data) != {"a", "b"}:
            raise ValueError("noise model data must be an object with exactly the keys 'a' and 'b'")
        return cls(a=dict(data["a"]), b=dict(data["b"]))

    @classmethod
    def from_json(cls, text: str) -> NoiseModel:
        return cls.from_dict(json.loads(text))

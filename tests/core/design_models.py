"""Small models of the design tests, with analytic answers: ``linear`` (y = a·∫u + b, linear in
θ) and its rival ``drift`` (an extra drift c·t, still linear), both with a volume V' = u."""

from __future__ import annotations

from igbt_core.estimation.noise import NoiseModel
from igbt_core.models import ModelSpec, Parameter, State

SIGMA = 0.1
NOISE = NoiseModel(a={"y": 0.0}, b={"y": SIGMA})


def linear_model() -> ModelSpec:
    """s' = a·u, y = s + b: y(t) = a·∫₀ᵗ u + b, linear in (a, b); V' = u for a volume constraint."""
    return ModelSpec(
        name="linear",
        states=(State("s"), State("V")),
        parameters=(Parameter("a", 0.01, 100.0), Parameter("b", 0.01, 100.0)),
        inputs=("u",),
        derivatives={"s": "a*u", "V": "u"},
        outputs={"y": "s + b"},
    ).validate()


def drift_model() -> ModelSpec:
    """A rival of ``linear``: s' = a·u + c (an extra drift), y = s + b — still linear in (a, b, c)."""
    return ModelSpec(
        name="drift",
        states=(State("s"), State("V")),
        parameters=(Parameter("a", 0.01, 100.0), Parameter("b", 0.01, 100.0), Parameter("c", 1e-4, 10.0)),
        inputs=("u",),
        derivatives={"s": "a*u + c", "V": "u"},
        outputs={"y": "s + b"},
    ).validate()

"""The plant check of a precision design (``benchmarks.design_plant``): when the model is right and
the noise small, the CIs realised after running the design match the ones the design predicted."""

from __future__ import annotations

import numpy as np
import pytest

from igbt_core.benchmarks.design_plant import precision_on_the_plant
from igbt_core.design import (
    Baseline,
    Constraints,
    DesignPoint,
    DesignSpace,
    InputRange,
    OptimiserSettings,
    SamplingPlan,
    design_experiment,
    precision_objective,
)
from igbt_core.design.loop import Plant, plant_measurements
from igbt_core.estimation.noise import NoiseModel
from igbt_core.estimation.problem import Problem
from igbt_core.models import ModelSpec, Parameter, State
from igbt_core.simulate import Experiment

NOISE = NoiseModel(a={"y": 0.0}, b={"y": 0.01})
THETA = np.array([2.0, 0.5])


def _model() -> ModelSpec:
    """s' = a·u, y = s + b (linear in a and b)."""
    return ModelSpec(
        name="linear", states=(State("s"), State("V")),
        parameters=(Parameter("a", 0.01, 100.0), Parameter("b", 0.01, 100.0)), inputs=("u",),
        derivatives={"s": "a*u", "V": "u"}, outputs={"y": "s + b"},
    ).validate()


def _study() -> tuple[Problem, Plant]:
    plant = Plant(_model(), THETA, NOISE)
    first = Experiment("E1", {"s": 0.0, "V": 1.0}, 10.0, inputs={"u": [[0.0, 10.0, 0.1]]})
    meas = plant_measurements(plant, DesignPoint(first, {"y": (2.0, 4.0, 6.0, 8.0, 10.0)}),
                              np.random.default_rng(0))
    return Problem(plant.model, [first], meas, NOISE), plant


def test_a_design_on_a_right_model_shrinks_the_cis_as_predicted() -> None:
    problem, plant = _study()
    x_hat = np.log10(THETA)
    template = Experiment("next", {"s": 0.0, "V": 1.0}, 10.0)
    space = DesignSpace(template, 10.0, SamplingPlan(("y",), 4, 0.5), pieces=3, inputs=(InputRange("u", 0.0, 1.0),))
    base = Baseline("a constant feed", DesignPoint(
        Experiment("next", {"s": 0.0, "V": 1.0}, 10.0, inputs={"u": [[0.0, 10.0, 0.5]]}), {"y": (2.5, 5.0, 7.5, 10.0)}))
    result = design_experiment(precision_objective(problem, x_hat), space, Constraints(max_volume=8.0),
                               rng=np.random.default_rng(1), baseline=base, settings=OptimiserSettings(budget=60),
                               seed=1)
    out = precision_on_the_plant(problem, x_hat, plant, result, n_seeds=8, rerun_existing=True)
    for name in ("a", "b"):
        p = out["parameters"][name]
        assert p["rse_after_predicted"] < p["rse_before"]  # the design informs both parameters
        assert p["ratio"] == pytest.approx(1.0, abs=0.05)  # realised (median over seeds) as predicted
        assert p["within_tolerance"]
    assert out["all_within_tolerance"] == 2 and out["seeds"] == 8
    assert out["existing_data"] == "run again with fresh noise"

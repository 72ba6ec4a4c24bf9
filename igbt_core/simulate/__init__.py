"""Batched stiff simulation (Rodas4 in numba) with forward sensitivities and per-sample status."""

from igbt_core.simulate.batch import STATUS as STATUS
from igbt_core.simulate.batch import PreparedExperiments as PreparedExperiments
from igbt_core.simulate.batch import SimOptions as SimOptions
from igbt_core.simulate.batch import SimulationResult as SimulationResult
from igbt_core.simulate.batch import compile_model as compile_model
from igbt_core.simulate.batch import prepare as prepare
from igbt_core.simulate.batch import simulate as simulate
from igbt_core.simulate.experiment import Experiment as Experiment
from igbt_core.simulate.experiment import ExperimentError as ExperimentError

__all__ = [
    "STATUS",
    "Experiment",
    "ExperimentError",
    "PreparedExperiments",
    "SimOptions",
    "SimulationResult",
    "compile_model",
    "prepare",
    "simulate",
]

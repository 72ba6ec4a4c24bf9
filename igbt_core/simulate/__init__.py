"""Batched stiff simulation (Rodas4 in numba) with forward sensitivities and per-sample status."""

from .batch import STATUS as STATUS
from .batch import PreparedExperiments as PreparedExperiments
from .batch import SimOptions as SimOptions
from .batch import SimulationResult as SimulationResult
from .batch import compile_model as compile_model
from .batch import prepare as prepare
from .batch import simulate as simulate
from .experiment import Experiment as Experiment
from .experiment import ExperimentError as ExperimentError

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

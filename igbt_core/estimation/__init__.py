"""The method: problem (eqs 3, 5), noise model, LHS screening, tightening (eqs 9–10), refinement,
presets M1–M6, metrics (eqs 23–26), and the online estimator that re-runs them as data arrive.

The names below load on first use (``from igbt_core.estimation import Problem`` works as
always): importing a light submodule such as ``igbt_core.estimation.config`` then no longer
pulls in the integrator and numba, which keeps ``igbt admin`` and the CLI's start-up fast.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from igbt_core.estimation.config import StudyConfig as StudyConfig
    from igbt_core.estimation.estimate import Estimate as Estimate
    from igbt_core.estimation.estimate import EstimateStatus as EstimateStatus
    from igbt_core.estimation.estimate import ParameterEstimate as ParameterEstimate
    from igbt_core.estimation.methods import MethodConfig as MethodConfig
    from igbt_core.estimation.methods import identify as identify
    from igbt_core.estimation.methods import preset as preset
    from igbt_core.estimation.noise import NoiseModel as NoiseModel
    from igbt_core.estimation.online import predict as predict
    from igbt_core.estimation.online import reidentify as reidentify
    from igbt_core.estimation.problem import Measurement as Measurement
    from igbt_core.estimation.problem import Problem as Problem
    from igbt_core.estimation.screening import ScreeningCache as ScreeningCache
    from igbt_core.estimation.state import OnlineState as OnlineState
    from igbt_core.estimation.tightening import TightenedBox as TightenedBox

_EXPORTS = {
    "Estimate": "igbt_core.estimation.estimate",
    "EstimateStatus": "igbt_core.estimation.estimate",
    "Measurement": "igbt_core.estimation.problem",
    "MethodConfig": "igbt_core.estimation.methods",
    "NoiseModel": "igbt_core.estimation.noise",
    "OnlineState": "igbt_core.estimation.state",
    "ParameterEstimate": "igbt_core.estimation.estimate",
    "Problem": "igbt_core.estimation.problem",
    "ScreeningCache": "igbt_core.estimation.screening",
    "StudyConfig": "igbt_core.estimation.config",
    "TightenedBox": "igbt_core.estimation.tightening",
    "identify": "igbt_core.estimation.methods",
    "predict": "igbt_core.estimation.online",
    "preset": "igbt_core.estimation.methods",
    "reidentify": "igbt_core.estimation.online",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'igbt_core.estimation' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))

"""The method: problem (eqs 3, 5), noise model, LHS screening, tightening (eqs 9–10), refinement,
presets M1–M6, metrics (eqs 23–26), and the online estimator that re-runs them as data arrive."""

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

__all__ = [
    "Estimate",
    "EstimateStatus",
    "Measurement",
    "MethodConfig",
    "NoiseModel",
    "OnlineState",
    "ParameterEstimate",
    "Problem",
    "ScreeningCache",
    "StudyConfig",
    "TightenedBox",
    "identify",
    "predict",
    "preset",
    "reidentify",
]

"""Experiment design for precision (D, A, E, Ds) and model discrimination (an ensemble search by
default, Buzzi-Ferraris on request; the agreement gap of jointly refitted rivals for the final choice).

Entry point :func:`design_experiment`; objectives :func:`precision_objective` and
:func:`discrimination_objective` (rivals from :func:`rival`); the decision variables
:class:`DesignSpace`; :class:`Constraints`; the answer :class:`DesignResult`.
"""

from igbt_core.design.api import Baseline as Baseline
from igbt_core.design.api import design_experiment as design_experiment
from igbt_core.design.api import evaluate_designs as evaluate_designs
from igbt_core.design.constraints import Constraints as Constraints
from igbt_core.design.criteria import CRITERIA as CRITERIA
from igbt_core.design.criteria import expected_delta_phi as expected_delta_phi
from igbt_core.design.criteria import gain as gain
from igbt_core.design.criteria import information_value as information_value
from igbt_core.design.criteria import separation as separation
from igbt_core.design.discrimination import DiscriminationObjective as DiscriminationObjective
from igbt_core.design.discrimination import Rival as Rival
from igbt_core.design.discrimination import discrimination_objective as discrimination_objective
from igbt_core.design.discrimination import rival as rival
from igbt_core.design.errors import DESIGN_STATUS as DESIGN_STATUS
from igbt_core.design.errors import STATUS_NAMES as STATUS_NAMES
from igbt_core.design.errors import DesignError as DesignError
from igbt_core.design.optimise import OptimiserSettings as OptimiserSettings
from igbt_core.design.precision import PrecisionObjective as PrecisionObjective
from igbt_core.design.precision import existing_information as existing_information
from igbt_core.design.precision import precision_objective as precision_objective
from igbt_core.design.result import DesignResult as DesignResult
from igbt_core.design.space import DesignPoint as DesignPoint
from igbt_core.design.space import DesignSpace as DesignSpace
from igbt_core.design.space import InputRange as InputRange
from igbt_core.design.space import SamplingPlan as SamplingPlan
from igbt_core.design.space import uniform_times as uniform_times

__all__ = [
    "CRITERIA",
    "DESIGN_STATUS",
    "STATUS_NAMES",
    "Baseline",
    "Constraints",
    "DesignError",
    "DesignPoint",
    "DesignResult",
    "DesignSpace",
    "DiscriminationObjective",
    "InputRange",
    "OptimiserSettings",
    "PrecisionObjective",
    "Rival",
    "SamplingPlan",
    "design_experiment",
    "discrimination_objective",
    "evaluate_designs",
    "existing_information",
    "expected_delta_phi",
    "gain",
    "information_value",
    "precision_objective",
    "rival",
    "separation",
    "uniform_times",
]

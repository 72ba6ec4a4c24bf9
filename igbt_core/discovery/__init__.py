"""Model discovery: where does the model fail, and which physical effect is missing?

=================================  ============================================================
module                             stage
=================================  ============================================================
``residuals``                      standardized residuals at an estimate
``residual_tests``                 χ², runs test, lag-1 autocorrelation, Durbin–Watson
``failures``                       scan statistics: failing time windows and state-space regions
``innovations``                    validation data whitened for the parameter uncertainty
``diagnostics``                    :func:`diagnose` → :class:`Diagnosis`
``spec_edit``, ``structure``       editing a spec; roles of its states and rates
``effect``, ``effects``            :class:`Effect` and the library :data:`EFFECTS`
``custom``                         a user's own term (:func:`custom_term`, :func:`custom_effect`)
``refit``                          refitting baseline and candidates with the same budget
``candidates``                     one candidate refitted, with its :class:`Evidence`
``ranking``                        significance, order, runner-up, verdict → :class:`Ranking`
``discrimination``                 how far apart two near-equivalent candidates are now
``variants``                       fixed perturbations of experiments (the design benchmark's baseline)
``improve``                        :func:`analyse_improvements` → :class:`ImprovementResult`
=================================  ============================================================
"""

from igbt_core.discovery.candidates import CandidateEffect as CandidateEffect
from igbt_core.discovery.candidates import Evidence as Evidence
from igbt_core.discovery.candidates import NewParameter as NewParameter
from igbt_core.discovery.custom import custom_effect as custom_effect
from igbt_core.discovery.custom import custom_term as custom_term
from igbt_core.discovery.diagnostics import Diagnosis as Diagnosis
from igbt_core.discovery.diagnostics import ValidationDiagnosis as ValidationDiagnosis
from igbt_core.discovery.diagnostics import diagnose as diagnose
from igbt_core.discovery.discrimination import Discrimination as Discrimination
from igbt_core.discovery.discrimination import MaxDifference as MaxDifference
from igbt_core.discovery.effect import Effect as Effect
from igbt_core.discovery.effects import EFFECTS as EFFECTS
from igbt_core.discovery.effects import apply_effect as apply_effect
from igbt_core.discovery.effects import apply_request as apply_request
from igbt_core.discovery.failures import Failure as Failure
from igbt_core.discovery.failures import scan_threshold as scan_threshold
from igbt_core.discovery.improve import ErrorSummary as ErrorSummary
from igbt_core.discovery.improve import FittedImprovement as FittedImprovement
from igbt_core.discovery.improve import ImprovementResult as ImprovementResult
from igbt_core.discovery.improve import InitialEstimate as InitialEstimate
from igbt_core.discovery.improve import analyse_improvements as analyse_improvements
from igbt_core.discovery.improve import error_summary as error_summary
from igbt_core.discovery.improve import fit_and_report as fit_and_report
from igbt_core.discovery.improve import improvement_report as improvement_report
from igbt_core.discovery.improve import rank_effects as rank_effects
from igbt_core.discovery.innovations import validation_problem as validation_problem
from igbt_core.discovery.ranking import Ranking as Ranking
from igbt_core.discovery.ranking import RunnerUp as RunnerUp
from igbt_core.discovery.ranking import Skipped as Skipped
from igbt_core.discovery.refit import Fit as Fit
from igbt_core.discovery.refit import RefitBudget as RefitBudget
from igbt_core.discovery.refit import problem_for as problem_for
from igbt_core.discovery.residual_tests import RunsTest as RunsTest
from igbt_core.discovery.residual_tests import SeriesTest as SeriesTest
from igbt_core.discovery.residual_tests import runs_test as runs_test
from igbt_core.discovery.spec_edit import expression_string as expression_string
from igbt_core.discovery.structure import roles as roles

__all__ = [
    "EFFECTS",
    "CandidateEffect",
    "Diagnosis",
    "Discrimination",
    "Effect",
    "ErrorSummary",
    "Evidence",
    "Failure",
    "Fit",
    "FittedImprovement",
    "ImprovementResult",
    "InitialEstimate",
    "MaxDifference",
    "NewParameter",
    "Ranking",
    "RefitBudget",
    "RunnerUp",
    "RunsTest",
    "SeriesTest",
    "Skipped",
    "ValidationDiagnosis",
    "analyse_improvements",
    "apply_effect",
    "apply_request",
    "custom_effect",
    "custom_term",
    "diagnose",
    "error_summary",
    "expression_string",
    "fit_and_report",
    "improvement_report",
    "problem_for",
    "rank_effects",
    "roles",
    "runs_test",
    "scan_threshold",
    "validation_problem",
]

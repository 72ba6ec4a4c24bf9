"""igbt's numerical core: identifiability-guided bound tightening for bioprocess ODE models.

The packages follow the data flow (see docs/architecture.md; the layering is checked by
``lint-imports``)::

    models → simulate → identifiability → estimation → discovery → design → study

This module is the curated public surface. Names are imported lazily on first use, so that
``import igbt_core.errors`` (say) does not pay for numba and sympy.
"""

from __future__ import annotations

import importlib
from typing import Any

# name -> the module that defines it
_EXPORTS: dict[str, str] = {
    # errors: bad input, each with .field and .message
    "IgbtError": "igbt_core.errors",
    "SpecError": "igbt_core.errors",
    "ExpressionError": "igbt_core.errors",
    "ExperimentError": "igbt_core.errors",
    "ConfigError": "igbt_core.errors",
    "DatasetError": "igbt_core.errors",
    # models as data
    "ModelSpec": "igbt_core.models",
    "get_builtin": "igbt_core.models",
    "fedbatch": "igbt_core.models",
    "fedbatch_haldane": "igbt_core.models",
    # simulation
    "Experiment": "igbt_core.simulate",
    "SimulationResult": "igbt_core.simulate",
    "compile_model": "igbt_core.simulate",
    "simulate": "igbt_core.simulate",
    # identifiability (structural M_id; practical: FIM, covariance, CIs)
    "structural_identifiability": "igbt_core.identifiability",
    "fim_analysis": "igbt_core.identifiability.practical",
    # estimation: the method and the online estimator
    "Measurement": "igbt_core.estimation",
    "NoiseModel": "igbt_core.estimation",
    "Problem": "igbt_core.estimation",
    "StudyConfig": "igbt_core.estimation",
    "Estimate": "igbt_core.estimation",
    "OnlineState": "igbt_core.estimation",
    "reidentify": "igbt_core.estimation",
    "identify": "igbt_core.estimation",
    "preset": "igbt_core.estimation",
    # model improvement
    "EFFECTS": "igbt_core.discovery",
    "apply_effect": "igbt_core.discovery",
    "diagnose": "igbt_core.discovery",
    "analyse_improvements": "igbt_core.discovery",
    # experiment design
    "design_experiment": "igbt_core.design",
    "DesignResult": "igbt_core.design",
    # the paper's study and datasets
    "case_study": "igbt_core.study",
    "load_dataset": "igbt_core.study",
    # execution backends
    "execute": "igbt_core.engine",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'igbt_core' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))

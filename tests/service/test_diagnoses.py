"""The diagnosis JSON is made once, at the service edge (``service.diagnoses``), with the keys the API
documents; ``GET /diagnostics`` validates it against ``DiagnosticsPublic``, which declares every one
of them, and serves an older stored diagnosis with exactly the keys it has. Real numerics: a light
ranking of two effects on the case study."""

from __future__ import annotations

import json
from typing import Any

import numba
import numpy as np
import pytest
from pydantic import BaseModel

from igbt_core.discovery import RefitBudget, improvement_report
from igbt_core.estimation.noise import NoiseModel
from igbt_core.estimation.problem import Problem, measurements_from_tables
from igbt_core.estimation.refinement import Tracker, local_refine
from igbt_core.models import fedbatch
from igbt_core.study.casestudy import case_study, experiments, load_data
from service.diagnoses import improvement_json
from service.diagnosis_schemas import DiagnosticsPublic
from service.routes.diagnostics import public_response

TOP = {"adequate", "summary", "objective", "n_measurements", "n_parameters", "dof", "reduced_chi2", "chi2_p_value",
       "alpha", "failures", "tests", "residuals", "nrmse", "nrmse_total", "parameters", "validation", "verdict",
       "recommendation", "baseline", "candidates", "runner_up", "skipped", "seconds", "settings"}
FAILURE = {"id", "kind", "data", "output", "experiments", "direction", "mean_residual", "scan_statistic", "threshold",
           "n", "t_start", "t_end", "region", "condition", "text"}
SERIES = {"experiment", "output", "n", "mean", "rms", "chi2", "runs", "runs_expected", "runs_z", "runs_p", "lag1",
          "durbin_watson"}
VALIDATION = {"objective", "objective_adjusted", "n_measurements", "chi2_p_value", "nrmse", "residuals", "uncertainty"}
UNCERTAINTY = {"method", "reason", "max_rse", "linear_objective_adjusted", "linear_chi2_p_value", "linear_failures",
               "ensemble", "profile", "seed"}
CANDIDATE = {"effect", "target", "title", "rank", "significant", "nested", "delta_parameters", "objective",
             "delta_objective", "lr_statistic", "lr_p_value", "delta_aic", "delta_bic", "validation",
             "validation_delta_objective", "validation_nrmse_change", "nrmse_total", "nrmse_total_change",
             "new_parameters", "parameters", "removes", "remaining", "introduces", "adequate_after", "n_eval",
             "seconds", "effects", "notes"}
NEW_PARAMETER = {"value", "ci95", "unit", "prior_bounds", "neutral", "at_bound", "identifiable_from", "description"}
HEAD = {"status": "ok", "revision": 7, "model_version": 1, "data_revision": 7, "stale": False, "job": None,
        "error": None}


@pytest.fixture(scope="module")
def report() -> dict[str, Any]:
    old = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        problem = Problem(fedbatch(), experiments(), measurements_from_tables(load_data("noisy")),
                          NoiseModel.case_study())
        lo, hi = problem.log10_bounds()
        x = local_refine(problem, np.log10(case_study().pseudo_true_paper), lo, hi, Tracker(), max_nfev=200).x
        result = improvement_report(problem, x, rng=np.random.default_rng(5), effects=["haldane", "death"],
                                    budget=RefitBudget(n_starts=0, max_nfev=20), options={"close_margin": 1e9})
    finally:
        numba.set_num_threads(old)
    return improvement_json(result)


def _extras(model: BaseModel, path: str = "") -> list[str]:
    """Keys anywhere in a validated body that the schema does not declare."""
    out = [f"{path}.{k}" for k in model.model_extra or {}]
    for name in type(model).model_fields:
        value = getattr(model, name)
        items = value if isinstance(value, list) else list(value.values()) if isinstance(value, dict) else [value]
        out += [e for v in items if isinstance(v, BaseModel) for e in _extras(v, f"{path}.{name}")]
    return out


def test_the_report_json_has_the_documented_keys_and_strict_json(report: dict[str, Any]) -> None:
    json.dumps(report, allow_nan=False)
    assert set(report) == TOP
    assert report["failures"] and all(set(f) == FAILURE for f in report["failures"])
    assert set(report["tests"]) == {"by_output", "by_series"}
    assert all(set(s) == SERIES for s in report["tests"]["by_series"])
    assert set(report["validation"]) == VALIDATION
    assert set(report["validation"]["uncertainty"]) == UNCERTAINTY
    assert report["validation"]["uncertainty"]["method"] in ("linear", "ensemble", "profile", "none")
    assert set(report["baseline"]) == {"objective", "parameters", "nrmse_total", "n_eval"}
    assert set(report["settings"]) == {"n_starts", "max_nfev", "box_log10"}
    assert [c["effect"] for c in report["candidates"]] == ["haldane", "death"]
    assert all(set(c) == CANDIDATE for c in report["candidates"])
    assert set(report["candidates"][0]["new_parameters"]["K_ISX"]) == NEW_PARAMETER
    runner = report["runner_up"]
    assert set(runner) == {"effect", "target", "delta_bic", "margin_bic", "near_equivalent", "discrimination"}
    assert runner["near_equivalent"] is True  # close_margin 1e9: every runner-up is discriminated
    assert set(runner["discrimination"]) == {"current", "hint", "text"}
    assert set(runner["discrimination"]["current"]) == {"experiment", "output", "t", "max_difference_sigma"}
    assert report["skipped"] == [] and report["verdict"] == "effect_found"


def test_diagnostics_public_declares_every_field_of_the_report(report: dict[str, Any]) -> None:
    public = DiagnosticsPublic.model_validate(report | HEAD)
    assert _extras(public) == []


def test_the_served_body_is_the_stored_one(report: dict[str, Any]) -> None:
    stored = json.loads(json.dumps(report | HEAD))
    assert json.loads(public_response(stored).body) == stored


@pytest.mark.parametrize("stored", [
    {"adequate": False, "summary": "not consistent", "verdict": "effect_found", "objective": 122.3,
     "failures": [{"output": "c_S", "experiments": ["AV1"], "t_start": 9.0, "t_end": 21.0, "mean_residual": 2.0}],
     "candidates": [{"effect": "haldane", "target": "r_X", "delta_bic": -33.2, "colour": "red",
                     "new_parameters": {"K_ISX": {"value": 3.26, "ci95": [0.104, 101.9]}}}]},
    {"error": "ranking exploded"},
])
def test_an_older_or_failed_stored_diagnosis_is_served_with_exactly_its_keys(stored: dict[str, Any]) -> None:
    body = stored | HEAD | {"status": "failed" if "error" in stored else "ok", "error": stored.get("error")}
    assert json.loads(public_response(body).body) == body

"""The client's typed diagnosis: nested parts are models (attribute access), dict-style reading of a
part still works, and a field an older server did not send is ``None``."""

from __future__ import annotations

import igbt_client as ig
import pytest

BODY = {
    "status": "ok", "revision": 60, "model_version": 1, "data_revision": 60, "stale": False, "adequate": False,
    "summary": "not consistent", "verdict": "effect_found", "objective": 122.3, "dof": 88,
    "failures": [{"id": "fit:c_S@AV1:9-21h:under-predicted", "kind": "time_window", "output": "c_S",
                  "experiments": ["AV1"], "mean_residual": 2.0, "region": {"c_S": [0.003, 15.7]}}],
    "tests": {"by_output": {"c_S": {"experiment": "*", "output": "c_S", "runs": 14, "runs_p": 0.081}}},
    "candidates": [{"effect": "haldane", "target": "r_X", "delta_bic": -33.2, "lr_p_value": 4.1e-10,
                    "new_parameters": {"K_ISX": {"value": 3.26, "ci95": [0.104, 101.9]}}, "colour": "red"}],
    "runner_up": {"effect": "crowding", "target": "r_X", "margin_bic": 20.6, "near_equivalent": False},
}


def test_a_diagnosis_parses_into_typed_parts() -> None:
    d = ig.Diagnostics.model_validate(BODY)
    best = d.candidates[0]
    assert (best.effect, best.target, best.delta_bic) == ("haldane", "r_X", -33.2)
    assert best.new_parameters is not None and best.new_parameters["K_ISX"].ci95 == [0.104, 101.9]
    assert d.failures[0].region == {"c_S": [0.003, 15.7]} and d.failures[0].t_start is None
    assert d.tests is not None and d.tests.by_output is not None and d.tests.by_output["c_S"].runs == 14
    assert d.runner_up is not None and d.runner_up.discrimination is None and d.runner_up.margin_bic == 20.6
    assert d.validation is None and d.baseline is None  # not sent


def test_parts_still_read_like_dicts() -> None:
    best = ig.Diagnostics.model_validate(BODY).candidates[0]
    assert best["effect"] == "haldane" and best["lr_p_value"] == 4.1e-10
    assert best["new_parameters"]["K_ISX"]["value"] == 3.26
    assert best["colour"] == "red"  # a field this client does not know
    with pytest.raises(KeyError):
        best["no_such_field"]

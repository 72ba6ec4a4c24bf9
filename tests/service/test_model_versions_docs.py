"""The fields docs/model-improvement.md §8 and docs/api.md document for ``GET /model/versions`` are
the fields of a real response: a study's estimate computed by the worker (the real estimator on a
few AV1 points), then the route's answer, compared name by name with the docs. The fields the docs
say are *not* returned (the verdicts of the offline ``error_summary``) are absent."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path
from typing import Any

import pytest
from service_helpers import EXPERIMENT, Env

from igbt_core.estimation.metrics import nrmse_mean
from igbt_core.study.dataset import case_study_dataset
from service import Worker

DOCS = Path(__file__).resolve().parents[2] / "docs"


def _names(text: str) -> list[str]:
    return re.findall(r"`([a-z_0-9]+)`", text)


def _section_8() -> str:
    text = (DOCS / "model-improvement.md").read_text(encoding="utf-8")
    section = text.split("## 8. Service and CLI contracts", 1)[1].split("\n## ", 1)[0]
    (bullet,) = [b for b in re.split(r"\n(?=\* )", section) if b.startswith("* `GET /model/versions`")]
    return bullet


def documented() -> tuple[list[str], list[str], list[str]]:
    """(version fields, error-entry fields, fields said not to be returned) of §8."""
    bullet = " ".join(_section_8().split())
    versions = bullet.split("per version:", 1)[1].split("Each `errors` entry", 1)[0]
    errors = bullet.split("not a refit):", 1)[1].split(" — ", 1)[0]
    absent = bullet.split("error_summary(problem, x_log10)` (", 1)[1].split(")", 1)[0]
    return _names(versions), _names(errors), _names(absent)


def _api_example() -> dict[str, Any]:
    """The ModelVersion example of docs/api.md's "Error history" (``…`` elisions made JSON)."""
    text = (DOCS / "api.md").read_text(encoding="utf-8").split("### Error history", 1)[1]
    block = text.split("```json", 1)[1].split("```", 1)[0]
    block = re.sub(r', "AV2": \{…\}, "CV": \{"c_S": 0.14, …\}', "", block)
    block = block.replace('"…"', '"x"').replace(", …}", "}")
    return dict(json.loads(block))


@pytest.mark.parametrize("database_url", ["sqlite"], indirect=True)
def test_documented_version_fields_are_those_of_a_real_response(env: Env) -> None:
    assert env.post("/experiments", EXPERIMENT).status_code == 201
    rows = [{"t": m.t, "output": m.output, "value": m.value} for m in case_study_dataset().measurements
            if m.experiment_id == "AV1" and m.t <= 24.0]
    assert env.post("/experiments/AV1/measurements", {"measurements": rows}).status_code in (200, 201, 202)
    worker = Worker(env.settings, engine=env.app.state.engine, worker_id="w", kinds=("reidentify",))
    try:
        assert worker.run_once()
    finally:
        worker.executor.shutdown()
    body = env.client.get("/model/versions", headers=env.h("read")).json()
    (version,) = body["data"]
    ok = [e for e in version["errors"] if e["status"] == "ok"]
    assert ok, version["errors"]
    entry = ok[-1]

    version_fields, error_fields, absent = documented()
    assert sorted(version_fields) == sorted(version), (version_fields, sorted(version))
    assert sorted(error_fields) == sorted(entry), (error_fields, sorted(entry))
    assert absent == ["chi2_p_value", "validation_nrmse_total", "validation_objective", "adequate"]
    assert not set(absent) & (set(version) | set(entry))

    example = _api_example()  # docs/api.md's example has the same names
    assert sorted(example) == sorted(version)
    assert sorted(example["errors"][0]) == sorted(entry)

    # what the names mean: AIC/BIC from Φ, p and m; the mean of the served table
    p, m, phi = entry["n_parameters"], entry["n_measurements"], entry["objective"]
    assert (p, m) == (8, len(rows))
    assert entry["aic"] == pytest.approx(phi + 2 * p) and entry["bic"] == pytest.approx(phi + p * math.log(m))
    values = [v for row in entry["nrmse"].values() for v in row.values() if v is not None]
    assert entry["nrmse_total"] == pytest.approx(sum(values))
    assert entry["nrmse_mean"] == pytest.approx(sum(values) / len(values)) == pytest.approx(nrmse_mean(entry["nrmse"]))

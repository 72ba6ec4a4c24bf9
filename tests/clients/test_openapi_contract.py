"""The client's response models and the service's served OpenAPI agree, field by field.

For every response schema the service documents and the client parses (and the request body the
client builds, ``Measurement``), the field names must be the same both ways: a field the API
documents that the client lacks fails, and so does a client field the API does not document. A
new response schema, or a new client model, must be placed in one of the tables below."""

from __future__ import annotations

from typing import Any

import httpx
import igbt_client as ig
import pytest
from client_helpers import InProcess
from igbt_client import _models
from pydantic import BaseModel

# service schema → the client model that reads it
CLIENT_MODEL: dict[str, type[BaseModel]] = {
    "ApiKeyPublic": ig.ApiKey,
    "ApiKeyRevoked": _models.RevokedKey,
    "BaselinePublic": _models.DiagnosisBaseline,  # a part of DiagnosticsPublic
    "CandidatePublic": _models.CandidateEffect,  # a part of DiagnosticsPublic
    "DesignPublic": ig.Design,
    "DesignsPublic": ig.DesignList,
    "DiagnosisTestsPublic": _models.DiagnosisTests,  # a part of DiagnosticsPublic
    "DiagnosticsPublic": ig.Diagnostics,
    "DiscriminationPublic": _models.Discrimination,  # a part of DiagnosticsPublic
    "EstimatePublic": ig.Estimate,
    "ExperimentPublic": ig.Experiment,
    "ExperimentsPublic": ig.ExperimentList,
    "FailurePublic": _models.DiagnosisFailure,  # a part of DiagnosticsPublic
    "InputsHistoryPublic": ig.InputHistory,
    "InputsVersionPublic": ig.InputsVersion,
    "JobPublic": ig.Job,
    "MaxDifferencePublic": _models.MaxDifference,  # a part of DiagnosticsPublic
    "MeasurementIn": ig.Measurement,  # the request body the client builds
    "MeasurementPublic": ig.MeasurementRecord,
    "MeasurementChangePublic": ig.MeasurementChange,
    "MeasurementsAccepted": ig.MeasurementAck,
    "MeasurementsPublic": ig.MeasurementList,
    "ModelChangePublic": _models.ModelChange,  # what add_effect returns (a Model)
    "ModelPublic": ig.Model,
    "ModelVersionPublic": ig.ModelVersion,
    "ModelVersionsPublic": ig.ModelVersionList,
    "NewParameterPublic": _models.NewParameter,  # a part of DiagnosticsPublic
    "ParameterEstimate": ig.ParameterEstimate,
    "PredictPublic": ig.Prediction,
    "RankingSettingsPublic": _models.RankingSettings,  # a part of DiagnosticsPublic
    "RunnerUpPublic": _models.RunnerUp,  # a part of DiagnosticsPublic
    "RunnerUpDesignPublic": _models.RunnerUpDesign,  # a part of DiagnosticsPublic
    "SeriesTestPublic": _models.SeriesTest,  # a part of DiagnosticsPublic
    "SkippedCandidatePublic": _models.SkippedCandidate,  # a part of DiagnosticsPublic
    "StudyPublic": ig.Study,
    "ValidationDiagnosisPublic": _models.ValidationDiagnosis,  # a part of DiagnosticsPublic
    "ValidationUncertaintyPublic": _models.ValidationUncertainty,  # a part of DiagnosticsPublic
    "VersionError": ig.VersionError,
    "VersionParameter": _models.VersionParameter,
}
# response schemas the client reads without a model of its own (health probes; errors become
# exceptions; the estimate's nested blocks stay plain dicts on the client)
NO_CLIENT_MODEL = {"HealthPublic", "ReadyPublic", "ErrorResponse", "ErrorDetail", "MIdPublic", "ExplorationPublic",
                   "StateRebuiltPublic"}
# fields the client adds itself, not read from the body
CLIENT_ONLY = {"MeasurementAck": {"replayed"}}  # from the Idempotent-Replayed response header


@pytest.fixture
async def openapi(inprocess: InProcess) -> dict[str, Any]:
    async with httpx.AsyncClient(transport=inprocess.transport(), base_url="http://igbt.test") as http:
        response = await http.get("/openapi.json")
    response.raise_for_status()
    return dict(response.json())


def _refs(node: Any) -> set[str]:
    if isinstance(node, dict):
        out = {node["$ref"].rsplit("/", 1)[-1]} if "$ref" in node else set()
        return out.union(*(_refs(v) for v in node.values()))
    if isinstance(node, list):
        return set().union(*(_refs(v) for v in node))
    return set()


def _response_schemas(spec: dict[str, Any]) -> set[str]:
    """Every schema a response uses, directly or nested."""
    schemas = spec["components"]["schemas"]
    todo = {name for ops in spec["paths"].values() for op in ops.values() for name in _refs(op.get("responses", {}))}
    seen: set[str] = set()
    while todo:
        name = todo.pop()
        if name not in seen:
            seen.add(name)
            todo |= _refs(schemas[name]) - seen
    return seen


def _client_fields(model: type[BaseModel]) -> set[str]:
    return {f.alias or name for name, f in model.model_fields.items()} - CLIENT_ONLY.get(model.__name__, set())


@pytest.mark.anyio
async def test_client_models_have_exactly_the_documented_fields(openapi: dict[str, Any]) -> None:
    schemas = openapi["components"]["schemas"]
    problems = []
    for schema, model in sorted(CLIENT_MODEL.items()):
        assert schema in schemas, f"{schema} is no longer in the OpenAPI document"
        documented, client = set(schemas[schema].get("properties", {})), _client_fields(model)
        if documented - client:
            problems.append(f"{model.__name__} lacks {sorted(documented - client)} of {schema}")
        if client - documented:
            problems.append(f"{model.__name__} has {sorted(client - documented)} that {schema} does not document")
    assert not problems, "\n".join(problems)


@pytest.mark.anyio
async def test_every_response_schema_is_placed(openapi: dict[str, Any]) -> None:
    responses = _response_schemas(openapi)
    unplaced = responses - set(CLIENT_MODEL) - NO_CLIENT_MODEL
    assert not unplaced, f"response schemas without a client model or an entry in NO_CLIENT_MODEL: {sorted(unplaced)}"
    assert not NO_CLIENT_MODEL - responses, "NO_CLIENT_MODEL names schemas the API no longer serves"


def test_every_client_model_is_checked() -> None:
    models = {obj for obj in vars(_models).values() if isinstance(obj, type) and issubclass(obj, BaseModel)
              and obj.__module__ in ("igbt_client", _models.__name__)}  # exported ones show the public path
    unchecked = models - set(CLIENT_MODEL.values()) - {_models.BaseResponse}
    assert not unchecked, f"client models not compared with the API: {sorted(m.__name__ for m in unchecked)}"

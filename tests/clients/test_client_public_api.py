"""The public contract: exported names, no heavy imports, the error tree."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import igbt_client
import pytest
from igbt_client import replay

PUBLIC = [
    "APIConnectionError", "APIResponseValidationError", "APIStatusError", "APITimeoutError", "ApiKey", "AsyncClient",
    "AuthenticationError", "BadRequestError", "Client", "ConflictError", "Design", "DesignList",
    "Diagnostics", "Estimate", "Experiment",
    "ExperimentList", "IgbtError", "InputHistory", "InputsVersion", "InternalServerError", "Job", "Measurement",
    "MeasurementAck", "MeasurementChange", "MeasurementList", "MeasurementRecord", "Model", "ModelVersion",
    "ModelVersionList",
    "NotFoundError", "ParameterEstimate", "PayloadTooLargeError", "PermissionDeniedError", "Prediction",
    "RateLimitError", "RetryPolicy", "Study", "UnprocessableEntityError", "ValidationError", "VersionError",
    "WaitTimeoutError", "__version__",
]

CLIENTS = Path(__file__).resolve().parents[2] / "clients"


def test_public_names_are_pinned() -> None:
    assert igbt_client.__all__ == sorted(PUBLIC) == PUBLIC
    for name in PUBLIC:
        assert hasattr(igbt_client, name), name
    assert {n for n in dir(igbt_client) if not n.startswith("_")} == set(PUBLIC) - {"__version__"} | {"replay"}
    assert replay.__all__ == ["Dataset", "Group", "ReplayResult", "add_arguments", "groups", "load_dataset", "main",
                              "replay", "run"]


def test_imports_only_httpx_pydantic_and_stdlib() -> None:
    code = ("import sys, igbt_client, igbt_client.replay; "
            "bad = sorted(m for m in sys.modules if m.split('.')[0] in "
            "('service', 'igbt_core', 'numpy', 'pandas', 'fastapi', 'sqlalchemy', 'starlette')); print(bad)")
    out = subprocess.run([sys.executable, "-c", code], cwd=CLIENTS, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_error_tree() -> None:
    c = igbt_client
    assert issubclass(c.APITimeoutError, c.APIConnectionError) and issubclass(c.APIConnectionError, c.IgbtError)
    for cls in (c.BadRequestError, c.AuthenticationError, c.PermissionDeniedError, c.NotFoundError, c.ConflictError,
                c.PayloadTooLargeError, c.UnprocessableEntityError, c.RateLimitError, c.InternalServerError):
        assert issubclass(cls, c.APIStatusError) and issubclass(cls, c.IgbtError)
    assert c.ValidationError is c.UnprocessableEntityError
    assert issubclass(c.WaitTimeoutError, TimeoutError) and issubclass(c.APIResponseValidationError, c.IgbtError)
    assert c.NotFoundError.__module__ == "igbt_client"
    tree = Path(c._exceptions.__file__).read_text().split('"""')[1]
    for name in c.__all__:
        obj = getattr(c, name)
        if isinstance(obj, type) and issubclass(obj, c.IgbtError) and name != "ValidationError":
            assert name in tree, f"{name} missing from the tree in _exceptions.py"


def test_configuration_from_arguments_and_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    for var in ("IGBT_URL", "IGBT_API_KEY", "IGBT_TIMEOUT", "IGBT_MAX_RETRIES"):
        monkeypatch.delenv(var, raising=False)
    with igbt_client.Client() as c:
        assert (c.base_url, c.api_key, c.max_retries, c.timeout.read) == ("http://127.0.0.1:8000", None, 3, 30.0)
    monkeypatch.setenv("IGBT_URL", "http://127.0.0.1:9/prefix/")
    monkeypatch.setenv("IGBT_API_KEY", "igbt_k_x_y")
    monkeypatch.setenv("IGBT_TIMEOUT", "2.5")
    monkeypatch.setenv("IGBT_MAX_RETRIES", "0")
    with igbt_client.Client() as c:
        assert (c.base_url, c.api_key, c.max_retries, c.timeout.read) == ("http://127.0.0.1:9/prefix", "igbt_k_x_y",
                                                                          0, 2.5)
    with igbt_client.Client("http://localhost:1", "k", timeout=1.0, max_retries=5) as c:
        assert (c.base_url, c.api_key, c.max_retries, c.timeout.connect) == ("http://localhost:1", "k", 5, 1.0)
        assert c.with_options(max_retries=1).max_retries == 1 and c.max_retries == 5
    monkeypatch.setenv("IGBT_MAX_RETRIES", "many")
    with pytest.raises(ValueError, match="IGBT_MAX_RETRIES"):
        igbt_client.Client()
    with pytest.raises(ValueError, match="http"):
        igbt_client.Client("127.0.0.1:8000", max_retries=0)
    with pytest.raises(ValueError, match="not both"):
        igbt_client.Client(max_retries=1, retry=igbt_client.RetryPolicy())

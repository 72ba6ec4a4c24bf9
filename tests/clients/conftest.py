"""Fixtures for the client tests (defined in client_helpers.py).

Until pyproject maps the distribution's ``igbt_client`` package, ``clients/`` goes on sys.path so
that ``import igbt_client`` works from a source checkout."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

_CLIENTS = str(Path(__file__).resolve().parents[2] / "clients")
if _CLIENTS not in sys.path:
    sys.path.insert(0, _CLIENTS)

from client_helpers import inprocess, live_server  # noqa: E402

__all__ = ["anyio_backend", "inprocess", "live_server"]


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("filterwarnings", "ignore:Using `httpx` with `starlette.testclient`")


@pytest.fixture
def anyio_backend() -> str:
    return "asyncio"

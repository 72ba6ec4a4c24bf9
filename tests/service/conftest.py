"""Fixtures for the service tests (defined in service_helpers.py)."""

from __future__ import annotations

import pytest
from service_helpers import database_url, env, pg_schema

__all__ = ["database_url", "env", "pg_schema"]


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("filterwarnings", "ignore:Using `httpx` with `starlette.testclient`")

"""Fixtures for the e2e tests (defined in e2e_helpers.py)."""

from __future__ import annotations

from e2e_helpers import database_url

__all__ = ["database_url"]

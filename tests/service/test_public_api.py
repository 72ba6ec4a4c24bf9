"""The public names of the service package and the settings contract."""

from __future__ import annotations

import pytest
from pydantic import ValidationError

import service
from service import Settings
from service.settings import is_loopback


def test_exported_names_are_pinned() -> None:
    assert sorted(service.__all__) == [
        "ServiceError", "Settings", "Worker", "create_app", "create_key", "create_study", "create_study_from_petab",
        "run_server", "run_worker",
    ]
    for name in service.__all__:
        assert getattr(service, name) is not None


@pytest.mark.parametrize("host", ["127.0.0.1", "127.0.0.2", "::1", "[::1]", "localhost"])
def test_loopback_hosts(host: str) -> None:
    assert is_loopback(host)


@pytest.mark.parametrize("host", ["0.0.0.0", "10.1.2.3", "example.org", "::"])
def test_no_auth_refused_off_loopback(host: str) -> None:
    assert not is_loopback(host)
    with pytest.raises(ValidationError, match="loopback"):
        Settings(no_auth=True, host=host)


def test_settings_from_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("IGBT_DATABASE_URL", "sqlite:////tmp/x.db")
    monkeypatch.setenv("IGBT_MAX_BODY_BYTES", "1234")
    monkeypatch.setenv("IGBT_INPROCESS_WORKER", "false")
    s = Settings()
    assert (s.database_url, s.max_body_bytes, s.inprocess_worker) == ("sqlite:////tmp/x.db", 1234, False)
    assert Settings(no_auth=True).host == "127.0.0.1"

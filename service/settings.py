"""One pydantic-settings ``Settings`` object (environment prefix ``IGBT_``)."""

from __future__ import annotations

import ipaddress
from typing import Literal

from pydantic import Field, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

__all__ = ["Settings", "is_loopback"]


def is_loopback(host: str) -> bool:
    """True for ``localhost`` and loopback IP literals (127.0.0.0/8, ::1)."""
    if host.lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


class Settings(BaseSettings):
    """Service configuration; every field can be set as ``IGBT_<FIELD>`` in the environment."""

    model_config = SettingsConfigDict(env_prefix="IGBT_", extra="ignore")

    database_url: str = "sqlite:///./igbt.db"
    host: str = "127.0.0.1"
    port: int = Field(8000, ge=0, le=65535)
    no_auth: bool = False
    default_study_name: str = "default"

    # limits
    max_body_bytes: int = Field(1_000_000, gt=0)
    max_measurements_per_request: int = Field(5_000, gt=0)
    max_screening_budget: int = Field(20_000, gt=0)
    max_spec_bytes: int = Field(200_000, gt=0)
    max_experiments_per_study: int = Field(1_000, gt=0)

    # jobs and workers
    inprocess_worker: bool = True
    compute_isolation: Literal["process", "thread"] = "process"
    worker_poll_seconds: float = Field(0.5, gt=0)
    job_heartbeat_seconds: float = Field(5.0, gt=0)
    job_stale_seconds: float = Field(60.0, gt=0)
    job_max_attempts: int = Field(3, ge=1)
    job_retry_backoff_seconds: float = Field(2.0, ge=0)
    job_timeout_seconds: float = Field(3600.0, gt=0)
    predict_timeout_seconds: float = Field(60.0, gt=0)

    long_poll_max_seconds: float = Field(30.0, ge=0)
    long_poll_interval_seconds: float = Field(0.2, gt=0)
    log_level: str = "INFO"
    run_migrations: bool = True

    @model_validator(mode="after")
    def _no_auth_only_on_loopback(self) -> Settings:
        if self.no_auth and not is_loopback(self.host):
            raise ValueError(f"no_auth=True is refused unless host is a loopback address (got host={self.host!r})")
        if self.job_stale_seconds <= self.job_heartbeat_seconds:
            raise ValueError("job_stale_seconds must exceed job_heartbeat_seconds")
        return self

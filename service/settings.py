"""One pydantic-settings ``Settings`` object (environment prefix ``IGBT_``)."""

from __future__ import annotations

import ipaddress
from typing import Annotated, Literal

from pydantic import Field, field_validator, model_validator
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
    port: Annotated[int, Field(ge=0, le=65535)] = 8000
    no_auth: bool = False
    default_study_name: str = "default"

    # limits
    max_body_bytes: Annotated[int, Field(gt=0)] = 1_000_000
    max_measurements_per_request: Annotated[int, Field(gt=0)] = 5_000
    max_screening_budget: Annotated[int, Field(gt=0)] = 20_000
    max_spec_bytes: Annotated[int, Field(gt=0)] = 200_000
    max_experiments_per_study: Annotated[int, Field(gt=0)] = 1_000

    # jobs and workers
    inprocess_worker: bool = True
    compute_isolation: Literal["process", "thread"] = "process"
    # the in-process worker runs diagnoses in a lane (thread + compute process) of their own
    inprocess_diagnosis_lane: bool = True
    # niceness of the workers' compute child: re-identification yields the CPU to ingest and reads
    compute_nice: Annotated[int, Field(ge=0, le=19)] = 10
    worker_poll_seconds: Annotated[float, Field(gt=0)] = 0.5
    job_heartbeat_seconds: Annotated[float, Field(gt=0)] = 5.0
    job_stale_seconds: Annotated[float, Field(gt=0)] = 60.0
    job_max_attempts: Annotated[int, Field(ge=1)] = 3
    job_retry_backoff_seconds: Annotated[float, Field(ge=0)] = 2.0
    job_timeout_seconds: Annotated[float, Field(gt=0)] = 3600.0  # a job's time budget (it fails at once past it)
    # a job's memory budget: the compute process's resident memory (MB) while it runs; 0: none.
    # Past it the process is killed and the job fails at once, with the reason.
    job_memory_limit_mb: Annotated[int, Field(ge=0)] = 4096
    predict_timeout_seconds: Annotated[float, Field(gt=0)] = 60.0
    # workers screen on this Dask cluster ("tcp://host:8786", or "local": a loopback LocalCluster);
    # unset: in their compute process. The client is made and kept by each worker's compute process.
    dask_scheduler: str | None = None

    idempotency_ttl_hours: Annotated[float, Field(gt=0)] = 168.0  # Idempotency-Key records kept this long
    maintenance_interval_seconds: Annotated[float, Field(gt=0)] = 300.0  # workers purge expired records
    long_poll_max_seconds: Annotated[float, Field(ge=0)] = 30.0
    # slow clients: headers not complete this long after connecting (or the previous answer), or a
    # body not complete this long after its headers, get 408 and the connection is closed
    request_header_timeout_seconds: Annotated[float, Field(gt=0)] = 10.0
    request_body_timeout_seconds: Annotated[float, Field(gt=0)] = 30.0
    max_connections: Annotated[int, Field(gt=0)] = 4096  # uvicorn limit_concurrency (503 beyond; ≤ ulimit -n)
    long_poll_interval_seconds: Annotated[float, Field(gt=0)] = 0.2
    log_level: str = "INFO"
    run_migrations: bool = True

    @field_validator("dask_scheduler")
    @classmethod
    def _scheduler_address(cls, value: str | None) -> str | None:
        if not value:  # unset, or an empty environment variable (docker-compose's default)
            return None
        if value != "local" and not value.startswith("tcp://"):
            raise ValueError(f"dask_scheduler must be 'local' or 'tcp://host:port', not {value!r}")
        return value

    @model_validator(mode="after")
    def _no_auth_only_on_loopback(self) -> Settings:
        if self.no_auth and not is_loopback(self.host):
            raise ValueError(f"no_auth=True is refused unless host is a loopback address (got host={self.host!r})")
        if self.job_stale_seconds <= self.job_heartbeat_seconds:
            raise ValueError("job_stale_seconds must exceed job_heartbeat_seconds")
        return self

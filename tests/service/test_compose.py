"""docker-compose.yml, checked as far as is possible without a Docker engine here."""

from pathlib import Path

import yaml

COMPOSE = yaml.safe_load((Path(__file__).parents[2] / "docker-compose.yml").read_text())


def test_services_health_and_order():
    s = COMPOSE["services"]
    assert {"postgres", "api", "worker"} <= set(s)
    assert "healthcheck" in s["postgres"] and "healthcheck" in s["api"]
    assert s["api"]["depends_on"]["postgres"]["condition"] == "service_healthy"
    assert s["worker"]["depends_on"]["api"]["condition"] == "service_healthy"
    assert "pgdata" in COMPOSE["volumes"]
    assert any(v.startswith("pgdata:") for v in s["postgres"]["volumes"])
    for name in ("api", "worker"):
        env = s[name]["environment"]
        assert env["IGBT_DATABASE_URL"].startswith("postgresql+psycopg://")
    assert s["api"]["ports"] == ["127.0.0.1:8000:8000"]


def test_dask_profile():
    s = COMPOSE["services"]
    assert s["dask-scheduler"]["profiles"] == ["dask"] and s["dask-worker"]["profiles"] == ["dask"]
    assert s["dask-worker"]["depends_on"]["dask-scheduler"]["condition"] == "service_healthy"
    assert "tcp://dask-scheduler:8786" in s["dask-worker"]["command"]
    assert "IGBT_DASK_SCHEDULER" in s["worker"]["environment"]

"""``GET /dashboard/effects`` on a model whose rates are not in alphabetical order (rates are
evaluated in order and may use earlier ones: sorting the keys once made ``a_prod`` refer to
``c_S`` before it was defined, and the route answered 500)."""

from __future__ import annotations

import warnings
from pathlib import Path

warnings.filterwarnings("ignore", message="Using `httpx` with `starlette.testclient`")
from fastapi.testclient import TestClient  # noqa: E402

from igbt_core.discovery.effects import EFFECTS  # noqa: E402
from igbt_core.models.spec import ModelSpec  # noqa: E402
from service import Settings, create_app, create_key, create_study  # noqa: E402
from service.compute import default_config  # noqa: E402


def _unsorted_spec() -> dict:
    spec = default_config().model.to_json()
    r = spec["rates"]
    # growth and a_prod use c_S (and c_P), defined before them here, after them alphabetically
    spec["rates"] = {"c_S": r["c_S"], "c_P": r["c_P"], "growth": r["r_X"], "a_prod": r["r_P"]}
    spec["derivatives"] = {k: v.replace("r_X", "growth").replace("r_P", "a_prod")
                           for k, v in spec["derivatives"].items()}
    assert list(spec["rates"]) != sorted(spec["rates"])
    return spec


def test_effects_of_a_model_with_rates_out_of_alphabetical_order(tmp_path: Path) -> None:
    spec = _unsorted_spec()
    settings = Settings(database_url=f"sqlite:///{tmp_path}/igbt.db", inprocess_worker=False, log_level="WARNING")
    study = create_study(settings, "unsorted", {"model": spec, "n_sim": 50})
    key = create_key(settings, study, "read")
    with TestClient(create_app(settings), raise_server_exceptions=False) as client:
        r = client.get("/dashboard/effects", headers={"Authorization": f"Bearer {key}"})
    assert r.status_code == 200, r.text
    body = r.json()
    got = {e["name"]: e["targets"] for e in body["data"]}
    # the independent reference: the effect library applied to the model as written
    model = ModelSpec.from_json(spec)
    assert got == {name: e.targets(model) for name, e in EFFECTS.items()}
    assert "growth" in got["haldane"] and body["model_version"] == 1

"""Rates may use earlier rates, and JSON objects are unordered: PostgreSQL's JSONB stores keys
shortest first, so a model whose short-named rate uses a longer-named one (``mu`` uses ``conc_S``)
came back from the store out of order and every route that parsed it failed. The loader orders
rates by their dependencies; the stored model behaves the same on SQLite and PostgreSQL."""

from __future__ import annotations

from typing import Any

import pytest
import sympy as sp
from service_helpers import make_settings

from igbt_core.discovery.effects import EFFECTS
from igbt_core.errors import SpecError
from igbt_core.models.spec import ModelSpec
from service import create_app, create_key, create_study
from service.compute import default_config


def _spec(rates_order: list[str]) -> dict[str, Any]:
    spec = default_config().model.to_json()
    r = spec["rates"]
    rates = {"conc_S": r["c_S"], "conc_P": r["c_P"],
             "mu": r["r_X"].replace("c_S", "conc_S").replace("c_P", "conc_P"),
             "qp": r["r_P"].replace("c_S", "conc_S")}
    spec["rates"] = {k: rates[k] for k in rates_order}
    spec["derivatives"] = {k: v.replace("r_X", "mu").replace("r_P", "qp") for k, v in spec["derivatives"].items()}
    spec["outputs"] = {k: v.replace("c_S", "conc_S").replace("c_P", "conc_P") for k, v in spec["outputs"].items()}
    return spec


def test_rates_in_any_order_give_the_same_model() -> None:
    written = ModelSpec.from_json(_spec(["conc_S", "conc_P", "mu", "qp"]))
    shuffled = ModelSpec.from_json(_spec(["qp", "mu", "conc_P", "conc_S"]))
    order = list(shuffled.rates)
    assert order.index("mu") > max(order.index("conc_S"), order.index("conc_P")) and order.index("qp") > order.index(
        "conc_S")
    a, b = written.to_symbolic(), shuffled.to_symbolic()
    assert all(sp.simplify(x - y) == 0 for x, y in zip(a.rhs, b.rhs, strict=True))
    assert list(written.rates) == ["conc_S", "conc_P", "mu", "qp"]  # a valid order is kept as written


def test_a_cycle_is_still_refused_naming_the_rate() -> None:
    spec = _spec(["conc_S", "conc_P", "mu", "qp"])
    spec["rates"]["conc_S"] = "m_S/V + 0*qp"
    with pytest.raises(SpecError) as info:
        ModelSpec.from_json(spec)
    assert info.value.field.startswith("rates.")


def test_the_stored_model_round_trips_on_both_backends(database_url: str) -> None:
    from fastapi.testclient import TestClient

    spec = _spec(["conc_S", "conc_P", "mu", "qp"])
    settings = make_settings(database_url)
    study = create_study(settings, "order", {"model": spec, "n_sim": 50})
    key = create_key(settings, study, "read")
    app = create_app(settings)
    with TestClient(app, raise_server_exceptions=False) as client:
        h = {"Authorization": f"Bearer {key}"}
        model = client.get("/model", headers=h)
        effects = client.get("/dashboard/effects", headers=h)
    app.state.engine.dispose()
    assert model.status_code == 200 and effects.status_code == 200, (model.text, effects.text)
    stored = ModelSpec.from_json(model.json()["spec"])
    a, b = stored.to_symbolic(), ModelSpec.from_json(spec).to_symbolic()
    assert all(sp.simplify(x - y) == 0 for x, y in zip(a.rhs, b.rhs, strict=True))
    got = {e["name"]: e["targets"] for e in effects.json()["data"]}
    assert got == {name: e.targets(stored) for name, e in EFFECTS.items()} and "mu" in got["haldane"]

"""Issue 14, items 2, 5 and 9 (numbers as strings): valid-looking but physically or numerically
impossible data, sent to ``igbt serve`` over loopback HTTP with auth on, on SQLite and PostgreSQL.
Every probe gets a 4xx naming the field and leaves everything stored as it was; a wrong but
plausible point can be excluded (audit row listed) and the next estimate ignores it."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from e2e_helpers import Server, service_env

from service import Settings, create_key, create_study

EXPERIMENT: dict[str, Any] = {
    "id": "AV1", "initial_state": {"c_S": 27.0, "c_X": 3.0, "c_P": 0.0, "V": 1.0},
    "inputs": {"u_S": [[18.0, 48.0, 0.001]]}, "constants": {"c_S_in": 200.0}, "t_end": 48.0}


class Api:
    def __init__(self, url: str, write: str, read: str) -> None:
        self.c = httpx.Client(base_url=url, timeout=180.0)
        self.write = {"Authorization": f"Bearer {write}"}
        self.read = {"Authorization": f"Bearer {read}"}

    def post(self, path: str, body: Any) -> httpx.Response:
        return self.c.post(path, json=body, headers=self.write)

    def put(self, path: str, body: Any) -> httpx.Response:
        return self.c.put(path, json=body, headers=self.write)

    def get(self, path: str) -> Any:
        r = self.c.get(path, headers=self.read)
        assert r.status_code == 200, r.text
        return r.json()

    def snapshot(self) -> Any:
        """What a client can see stored: the study revision, experiments, measurements, inputs history."""
        exps = self.get("/experiments")["data"]
        return {"revision": self.get("/study")["revision"], "experiments": exps,
                **{e["id"]: (self.get(f"/experiments/{e['id']}/measurements"),
                             self.get(f"/experiments/{e['id']}/inputs")) for e in exps}}


@contextlib.contextmanager
def _served_api(database_url: str, log: Path, name: str, config: Any, **env: str) -> Iterator[Api]:
    """``igbt``'s server on loopback serving a new study; an :class:`Api` with its write and read keys."""
    settings = Settings(database_url=database_url, inprocess_worker=False)
    study = create_study(settings, name, config)
    write, read = create_key(settings, study, "write", "lab"), create_key(settings, study, "read")
    server = Server(service_env(database_url, **env), log).start()
    a = Api(server.url, write, read)
    try:
        yield a
    finally:
        a.c.close()
        server.stop()


@pytest.fixture
def api(database_url: str, tmp_path: Path) -> Iterator[Api]:
    with _served_api(database_url, tmp_path / "server.log", "hostile", None, IGBT_INPROCESS_WORKER="false") as a:
        yield a


def _assert_422(resp: httpx.Response, field: str) -> None:
    assert resp.status_code == 422, resp.text
    err = resp.json()["error"]
    assert err["field"] == field, err
    assert err["message"] and "Traceback" not in resp.text


BAD_EXPERIMENTS = [
    ({"initial_state": {"c_S": 27.0, "c_X": 3.0, "c_P": 0.0, "V": 0.0}}, "initial_state.V"),
    ({"initial_state": {"c_S": 27.0, "c_X": 3.0, "c_P": 0.0, "V": -1.0}}, "initial_state.V"),
    ({"initial_state": {"c_S": 27.0, "c_X": -3.0, "c_P": 0.0, "V": 1.0}}, "initial_state.c_X"),
    ({"initial_state": {"m_S": 27.0, "m_X": 3.0, "m_P": -0.5, "V": 1.0}}, "initial_state.m_P"),
    ({"initial_state": {"c_S": 1e300, "c_X": 3.0, "c_P": 0.0, "V": 1.0}}, "initial_state.c_S"),
    ({"inputs": {"u_S": [[0.0, 10.0, 0.001], [10.0, 20.0, 0.001], [20.0, 30.0, -0.001]]}}, "inputs.u_S[2][2]"),
    ({"inputs": {"u_S": [[18.0, 48.0, 1e300]]}}, "inputs.u_S[0][2]"),
    ({"t_end": 1e308}, "t_end"),
    ({"t_end": 1e5 + 1}, "t_end"),
    ({"constants": {"c_S_in": 1e300}}, "constants.c_S_in"),
    # item 9: numbers sent as strings or booleans are refused, not coerced
    ({"t_end": "48"}, "t_end"),
    ({"initial_state": {"c_S": 27.0, "c_X": True, "c_P": 0.0, "V": 1.0}}, "initial_state.c_X"),
    ({"inputs": {"u_S": [[18.0, 48.0, "0.001"]]}}, "inputs.u_S[0][2]"),
]


def test_physically_invalid_experiments_are_refused_naming_the_field(api: Api) -> None:
    assert api.post("/experiments", EXPERIMENT).status_code == 201
    assert api.post("/experiments/AV1/measurements",
                    {"measurements": [{"t": 20.0, "output": "c_X", "value": 3.5}]}).status_code == 202
    before = api.snapshot()
    for change, field in BAD_EXPERIMENTS:
        _assert_422(api.post("/experiments", EXPERIMENT | {"id": "X"} | change), field)
    _assert_422(api.put("/experiments/AV1/inputs", {"inputs": {"u_S": [[18.0, 48.0, 0.001], [48.0, 60.0, -1.0]]},
                                                    "t_end": 60.0}), "inputs.u_S[1][2]")
    _assert_422(api.put("/experiments/AV1/inputs", {"inputs": {"u_S": [[18.0, 48.0, 0.001]]}, "t_end": 1e308}),
                "t_end")
    _assert_422(api.put("/experiments/AV1", {k: v for k, v in EXPERIMENT.items() if k != "id"}
                        | {"inputs": {"u_S": [[18.0, 48.0, 0.001], [48.0, 50.0, 1e300]]}}), "inputs.u_S[1][2]")
    for body, field in (({"samples": "5"}, "samples"), ({"pieces": True}, "pieces"), ({"t_end": "96"}, "t_end")):
        _assert_422(api.post("/design", body), field)  # strict numbers in every request body
    assert api.snapshot() == before
    # the limits are not stricter than physics: a fed-batch with an int t_end and a zero feed passes
    assert api.post("/experiments", EXPERIMENT | {"id": "OK", "t_end": 96, "inputs": {"u_S": [[0, 96, 0]]}}
                    ).status_code == 201


BAD_MEASUREMENTS = [
    ({"t": 20.5, "output": "c_X", "value": 2.0, "sigma": 5e-324}, "sigma"),  # the study-breaking probe
    ({"t": 20.5, "output": "c_X", "value": 2.0, "sigma": 1e-9}, "sigma"),  # < 1e-6 × σ_noise(2) = 1.1e-7
    ({"t": 20.5, "output": "c_X", "value": 2.0, "sigma": 0.0}, "sigma"),
    ({"t": 20.5, "output": "c_X", "value": 2.0, "sigma": -1.0}, "sigma"),
    ({"t": 20.5, "output": "c_X", "value": 1e308}, "value"),
    ({"t": 20.5, "output": "c_X", "value": -1e308}, "value"),
    ({"t": 20.5, "output": "c_S", "value": 3e8}, "value"),  # above 1e6 × the scale (c_S_in = 200)
    ({"t": 20.5, "output": "c_X", "value": -1.0}, "value"),  # < −5σ, σ = 0.04·1 + 0.03
    ({"t": 20.5, "output": "c_X", "value": "5"}, "value"),  # item 9: strict numbers
    ({"t": 20.5, "output": "c_X", "value": True}, "value"),
    ({"t": "20.5", "output": "c_X", "value": 2.0}, "t"),
    ({"t": 2e5, "output": "c_X", "value": 2.0}, "t"),
]


def test_implausible_measurements_are_refused_and_the_batch_is_atomic(api: Api) -> None:
    assert api.post("/experiments", EXPERIMENT).status_code == 201
    good = {"t": 1.0, "output": "c_X", "value": 3.1}
    assert api.post("/experiments/AV1/measurements", {"measurements": [good]}).status_code == 202
    before = api.snapshot()
    for bad, name in BAD_MEASUREMENTS:  # a new good point first: nothing of the batch is stored
        batch = [{"t": 2.0, "output": "c_S", "value": 26.0}, {"t": 2.0, "output": "c_X", "value": 3.2},
                 {"t": 3.0, "output": "c_P", "value": 0.01}, bad]
        _assert_422(api.post("/experiments/AV1/measurements", {"measurements": batch}), f"measurements[3].{name}")
    assert api.snapshot() == before
    # plausible data pass: a slightly negative c_P within the noise, an int value, an explicit σ ≥ the floor
    ok = [{"t": 2.0, "output": "c_P", "value": -0.1}, {"t": 2.0, "output": "c_S", "value": 26},
          {"t": 2.0, "output": "c_X", "value": 3.2, "sigma": 1e-6}]
    r = api.post("/experiments/AV1/measurements", {"measurements": ok})
    assert r.status_code == 202, r.text
    assert r.json()["accepted"] == 3


CONFIG = {"model": "fedbatch", "n_sim": 40, "n_best": 5, "n_ref": 1, "max_nfev": 30, "seed": 3}


@pytest.fixture
def fitting_api(database_url: str, tmp_path: Path) -> Iterator[Api]:
    """The server with its in-process worker (estimates are computed)."""
    with _served_api(database_url, tmp_path / "server.log", "exclusion", CONFIG, IGBT_COMPUTE_ISOLATION="thread",
                     IGBT_WORKER_POLL_SECONDS="0.1", IGBT_LONG_POLL_MAX_SECONDS="120") as a:
        yield a


def _estimate(api: Api, revision: int) -> Any:
    est = api.get(f"/estimate?min_revision={revision}&wait=120")
    assert est["revision"] == revision, (est.get("status"), est.get("error"), est.get("job"))
    assert est["status"] == "ok", est.get("error")
    return est


def test_a_wrong_point_is_excluded_with_its_audit_row_and_the_next_estimate_ignores_it(fitting_api: Api) -> None:
    from igbt_core.study.casestudy import experiments, load_data

    api = fitting_api
    body = next(e for e in experiments() if e.id == "AV1").to_json()
    body.pop("t_out")
    assert api.post("/experiments", body).status_code == 201
    data = load_data("noisy")["AV1"]
    good = [{"t": float(t), "output": o, "value": float(data[o][i])}
            for i, t in enumerate(data["t"]) for o in ("c_S", "c_X", "c_P")]
    r = api.post("/experiments/AV1/measurements", {"measurements": good})
    assert r.status_code == 202, r.text
    clean = _estimate(api, r.json()["revision"])
    # wrong but plausible (within every limit): c_X read ten times too high, with a tight σ
    t_bad = float(data["t"][len(data["t"]) // 2])
    wrong = {"t": t_bad + 0.25, "output": "c_X", "value": 10 * float(data["c_X"][len(data["t"]) // 2]),
             "sigma": 0.05}
    r = api.post("/experiments/AV1/measurements", {"measurements": [wrong]})
    assert r.status_code == 202, r.text
    poisoned = _estimate(api, r.json()["revision"])
    assert poisoned["n_measurements"] == clean["n_measurements"] + 1
    assert poisoned["objective"] > clean["objective"] + 100  # the point dominates Φ

    listed = api.get("/experiments/AV1/measurements")["data"]
    bad = next(m for m in listed if m["t"] == wrong["t"])
    r = api.c.post(f"/experiments/AV1/measurements/{bad['id']}/exclude", json={"reason": "c_X off by ×10"},
                   headers=api.read)
    assert r.status_code == 403  # write key only
    r = api.post(f"/experiments/AV1/measurements/{bad['id']}/exclude", {"reason": "c_X off by ×10"})
    assert r.status_code == 200, r.text
    change = r.json()
    assert change["revision"] == poisoned["revision"] + 1 and change["correction"] is None
    fixed = _estimate(api, change["revision"])
    assert fixed["n_measurements"] == clean["n_measurements"]
    assert fixed["objective"] < poisoned["objective"] / 2
    assert fixed["objective"] == pytest.approx(clean["objective"], rel=0.05)  # the same data: the clean fit

    rows = api.get("/experiments/AV1/measurements")["data"]
    assert len(rows) == len(listed)  # nothing deleted
    audit = next(m for m in rows if m["id"] == bad["id"])
    assert audit["excluded"] is True and audit["exclusion_reason"] == "c_X off by ×10"
    assert audit["excluded_by"].startswith("k_") and audit["excluded_by_label"] == "lab"
    assert audit["excluded_revision"] == change["revision"] and audit["excluded_at"]
    assert (audit["value"], audit["sigma"]) == (wrong["value"], wrong["sigma"])
    # excluding it again is a conflict; a retried post of the wrong point does not bring it back
    r = api.post(f"/experiments/AV1/measurements/{bad['id']}/exclude", {"reason": "again"})
    assert r.status_code == 409 and r.json()["error"]["field"] == "measurement_id"
    r = api.post("/experiments/AV1/measurements", {"measurements": [wrong]})
    assert r.json() == {"revision": change["revision"], "accepted": 0, "duplicates": 1}

    # a correction: a new row supersedes the old one, which is excluded and listed
    first = next(m for m in rows if m["output"] == "c_X" and not m["excluded"])
    before = api.snapshot()
    r = api.post(f"/experiments/AV1/measurements/{first['id']}/correct",
                 {"value": first["value"], "sigma": 1e-40, "reason": "σ"})
    _assert_422(r, "sigma")  # a correction passes the ingest limits
    assert api.snapshot() == before
    r = api.post(f"/experiments/AV1/measurements/{first['id']}/correct",
                 {"value": first["value"] * 1.01, "sigma": 0.2, "reason": "re-read the sheet"})
    assert r.status_code == 201, r.text
    corr = r.json()
    assert corr["excluded"]["superseded_by"] == corr["correction"]["id"]
    assert corr["correction"]["supersedes"] == first["id"] and corr["correction"]["revision"] == corr["revision"]
    assert _estimate(api, corr["revision"])["n_measurements"] == clean["n_measurements"]
    since = api.get(f"/experiments/AV1/measurements?since_revision={change['revision']}")["data"]
    assert {m["id"] for m in since} == {first["id"], corr["correction"]["id"]}  # the change is visible to pollers

"""The client against the real app in-process (``httpx.ASGITransport``; the sync client through an
injected ``httpx.Client``): every resource, the error mapping, and waiting for real estimates."""

from __future__ import annotations

import importlib.util
from collections.abc import AsyncIterator
from typing import Any

import igbt_client as ig
import pytest
from client_helpers import InProcess, av1_measurements, by_time, case_study_bodies
from fastapi.testclient import TestClient

AV1 = case_study_bodies()[0]
POINTS = by_time(av1_measurements())


def aclient(env: InProcess, role: str = "write", **kw: Any) -> ig.AsyncClient:
    return ig.AsyncClient("http://igbt.test", env.study.keys[role], transport=env.transport(), **kw)


@pytest.mark.anyio
async def test_every_resource_round_trips(inprocess: InProcess) -> None:
    async with aclient(inprocess) as c:
        study = await c.study.get()
        assert isinstance(study, ig.Study) and study.id == inprocess.study.id and study.role == "write"
        exp = await c.experiments.create(AV1)
        assert isinstance(exp, ig.Experiment) and (exp.id, exp.n_measurements, exp.t_latest) == ("AV1", 0, None)
        assert (await c.experiments.list()).count == 1
        exp = await c.experiments.replace("AV1", AV1, t_end=60.0)
        assert exp.t_end == 60.0 and (await c.experiments.get("AV1")).t_end == 60.0

        batch = POINTS[0][1] + POINTS[1][1]
        ack = await c.measurements.add("AV1", batch, idempotency_key="first")
        assert (ack.accepted, ack.duplicates, ack.replayed) == (6, 0, False)
        again = await c.measurements.add("AV1", batch, idempotency_key="first")
        assert (again.revision, again.accepted, again.replayed) == (ack.revision, 6, True)
        dup = await c.measurements.add("AV1", [ig.Measurement(**m) for m in batch])  # a fresh key: server dedup
        assert (dup.revision, dup.accepted, dup.duplicates) == (ack.revision, 0, 6)
        listed = await c.measurements.list("AV1")
        assert listed.count == 6 and isinstance(listed.data[0], ig.MeasurementRecord)
        assert [(m.t, m.output, m.value) for m in listed.data] == [(m["t"], m["output"], m["value"]) for m in batch]
        assert (await c.measurements.list("AV1", since_revision=ack.revision - 1)).count == 6  # newer than R
        assert (await c.measurements.list("AV1", since_revision=ack.revision)).count == 0

        exp = await c.experiments.update_inputs("AV1", {"u_S": [[30.0, 60.0, 0.001]]})
        assert exp.inputs == {"u_S": [[30.0, 60.0, 0.001]]} and exp.t_latest == POINTS[1][0]
        history = await c.experiments.input_history("AV1")
        assert isinstance(history, ig.InputHistory) and history.current == exp.inputs
        assert history.history[-1].t_locked == POINTS[1][0]

        est = await c.estimate.get()  # no worker runs here
        assert isinstance(est, ig.Estimate) and (est.status, est.revision) == ("pending", None)
        assert est.data_revision == (await c.study.get()).revision
        model = await c.model.get()
        assert isinstance(model, ig.Model) and model.version == 1 and model.spec["name"] == "fedbatch"
        versions = await c.model.versions()
        assert versions.count == 1 and versions.data[0].current

    async with aclient(inprocess, "admin") as admin:
        key = await admin.keys.create("read", "dashboard")
        assert isinstance(key, ig.ApiKey) and key.role == "read" and key.secret.startswith("igbt_k_")
    async with ig.AsyncClient("http://igbt.test", key.secret, transport=inprocess.transport()) as reader:
        assert (await reader.study.get()).role == "read"
        assert [e.id for e in (await reader.experiments.list()).data] == ["AV1"]


@pytest.mark.anyio
async def test_issue6_routes_map_errors(inprocess: InProcess) -> None:
    async with aclient(inprocess) as c:
        # no estimate yet: the service says so (409 no_estimate), the client raises ConflictError
        with pytest.raises(ig.ConflictError) as info:
            await c.diagnostics.get()
        assert info.value.type == "no_estimate"
        with pytest.raises(ig.UnprocessableEntityError) as bad:
            await c.model.add_effect("no_such_effect", "r_X")
        assert bad.value.field == "effect"
    with pytest.raises(ValueError, match="not both"):
        ig._resources.model._effect_body("haldane", "r_X", None, {"target": "r_X", "expression": "1"})
    assert ig._resources.model._effect_body(None, None, None, {"target": "r_X", "expression": "1"}) == {
        "custom": {"target": "r_X", "expression": "1"}}
    assert ig._resources.model._effect_body("haldane", "r_X", {"substrate": "c_S"}, None) == {
        "effect": "haldane", "target": "r_X", "options": {"substrate": "c_S"}}


@pytest.mark.anyio
async def test_diagnostics_wait_times_out_with_the_pending_answer(inprocess: InProcess) -> None:
    """An ok estimate exists but no worker runs: the first GET queues the diagnosis, ``wait``
    long-polls with ``?wait=`` and raises WaitTimeoutError carrying the last (pending) answer."""
    from service import store
    from service.db import make_sessionmaker, write_session

    async with aclient(inprocess) as c:
        await c.experiments.create(AV1)
        ack = await c.measurements.add("AV1", POINTS[0][1])
        _, write = make_sessionmaker(inprocess.app.state.engine)
        with write_session(write) as s:
            store.put_estimate(s, inprocess.study.id, 1, ack.revision, "ok", {"parameters": {}}, None, None)
        d = await c.diagnostics.get(wait=0.2)
        assert isinstance(d, ig.Diagnostics) and d.status == "pending" and d.revision == ack.revision
        assert d.job is not None and d.job.status == "queued" and d.model_version == 1
        with pytest.raises(ig.WaitTimeoutError) as info:
            await c.diagnostics.wait(timeout=0.6, poll=0.3)
        assert info.value.diagnostics is not None and info.value.diagnostics.status == "pending"
        assert info.value.estimate is None and "pending" in str(info.value)
        with pytest.raises(ValueError, match="wait"):
            await c.diagnostics.get(wait=-1)


@pytest.mark.anyio
async def test_errors_map_to_classes_with_type_and_field(inprocess: InProcess) -> None:
    async with ig.AsyncClient("http://igbt.test", "igbt_k_nobody_secret", transport=inprocess.transport()) as bad:
        with pytest.raises(ig.AuthenticationError) as e401:
            await bad.experiments.list()
    assert (e401.value.status_code, e401.value.type, e401.value.attempts) == (401, "unauthorized", 1)
    assert e401.value.request_id and e401.value.message

    async with aclient(inprocess, "read") as reader:
        with pytest.raises(ig.PermissionDeniedError) as e403:
            await reader.experiments.create(AV1)
    assert (e403.value.status_code, e403.value.type) == (403, "forbidden")

    async with aclient(inprocess) as c:
        await c.experiments.create(AV1)
        with pytest.raises(ig.NotFoundError) as e404:
            await c.measurements.add("AV9", POINTS[0][1])
        assert (e404.value.status_code, e404.value.type, e404.value.field) == (404, "not_found", "experiment_id")

        with pytest.raises(ig.ConflictError) as e409:
            await c.experiments.create(AV1)
        assert (e409.value.status_code, e409.value.type, e409.value.field) == (409, "already_exists", "id")
        assert "use PUT" in str(e409.value) and "(field: id)" in str(e409.value)

        await c.measurements.add("AV1", POINTS[0][1], idempotency_key="k")
        with pytest.raises(ig.ConflictError) as conflict:
            await c.measurements.add("AV1", POINTS[1][1], idempotency_key="k")
        assert (conflict.value.type, conflict.value.field) == ("idempotency_conflict", "Idempotency-Key")
        await c.experiments.update_inputs("AV1", {"u_S": [[10.0, 48.0, 0.001]]})  # the future: allowed
        await c.measurements.add("AV1", POINTS[3][1])  # t = 12: the feed's start is now in the past
        with pytest.raises(ig.ConflictError) as past:
            await c.experiments.update_inputs("AV1", {"u_S": [[10.0, 48.0, 0.002]]})
        assert (past.value.type, past.value.field) == ("immutable_past", "inputs.u_S[0]")
        with pytest.raises(ig.ConflictError) as no_est:
            await c.predict("AV1", t_end=60.0)
        assert no_est.value.type == "no_estimate"

        many = [{"t": 50.0 + i, "output": "c_X", "value": 1.0} for i in range(51)]  # limit: 50 per request
        with pytest.raises(ig.PayloadTooLargeError) as e413:
            await c.measurements.add("AV1", many)
        assert (e413.value.status_code, e413.value.type, e413.value.field) == (413, "payload_too_large",
                                                                                 "measurements")

        with pytest.raises(ig.ValidationError) as e422:
            await c.measurements.add("AV1", [{"t": 50.0, "output": "c_X", "value": 1.0, "sigma": -1.0}])
        assert isinstance(e422.value, ig.UnprocessableEntityError)
        assert (e422.value.status_code, e422.value.type, e422.value.field) == (422, "validation_error",
                                                                                 "measurements[0].sigma")
        assert e422.value.details and e422.value.details[0]["field"] == "measurements[0].sigma"
        with pytest.raises(ig.UnprocessableEntityError) as unknown:
            await c.measurements.add("AV1", [{"t": 50.0, "output": "c_Q", "value": 1.0}])
        assert unknown.value.field == "measurements[0].output"
        with pytest.raises(ig.UnprocessableEntityError) as bad_body:
            await c.experiments.create(AV1 | {"id": "AV3", "initial_state": {"c_S": 1.0}})
        assert bad_body.value.field and bad_body.value.field.startswith("initial_state")
        assert (await c.experiments.list()).count == 1  # rejected requests changed nothing
        assert (await c.measurements.list("AV1")).count == 6

    async with ig.AsyncClient("http://igbt.test", inprocess.study.other_key, transport=inprocess.transport()) as other:
        with pytest.raises(ig.NotFoundError):  # another study's experiment does not exist for this key
            await other.experiments.get("AV1")
    with pytest.raises(TypeError, match="list of measurements"):
        async with aclient(inprocess) as c:
            await c.measurements.add("AV1", {"t": 1.0, "output": "c_X", "value": 1.0})  # type: ignore[arg-type]


def test_sync_client_with_an_injected_http_client(inprocess: InProcess) -> None:
    http = TestClient(inprocess.app)  # an httpx.Client that runs the app in-process
    with ig.Client(api_key=inprocess.study.keys["write"], http_client=http) as c:
        assert c.base_url == "http://testserver"
        assert c.experiments.create(AV1).id == "AV1"
        ack = c.measurements.add("AV1", POINTS[0][1])
        assert (ack.accepted, ack.revision) == (3, 2)  # revision 1: the experiment
        with pytest.raises(ig.ConflictError) as e409:
            c.experiments.create(AV1)
        assert e409.value.field == "id"
        with pytest.raises(ig.NotFoundError):
            c.experiments.input_history("nope")
        with pytest.raises(ig.UnprocessableEntityError) as e422:  # the low-level escape hatch
            c.request("GET", "/estimate", params={"wait": -1})
        assert e422.value.field == "wait"
        with pytest.raises(ValueError):
            c.estimate.get(wait=-1)
        assert c.estimate.get().status == "pending"
    assert not http.is_closed  # an injected client is the caller's to close
    http.close()


async def _async_source() -> AsyncIterator[tuple[str, list[dict[str, Any]]]]:
    for _, batch in POINTS[3:5]:
        yield "AV1", batch


@pytest.mark.anyio
async def test_wait_for_real_estimates_predict_and_convert(inprocess: InProcess) -> None:
    app = inprocess.app
    async with app.router.lifespan_context(app), aclient(inprocess) as c:  # starts the real worker
        await c.experiments.create(AV1)
        for _, batch in POINTS[:3]:
            ack = await c.measurements.add("AV1", batch)
            est = await c.estimate.wait(min_revision=ack.revision, timeout=60)
            assert est.revision is not None and est.revision >= ack.revision
            assert est.status in ("ok", "insufficient_data"), est.error
        seen = [e async for e in c.stream(_async_source(), timeout=60)]
        assert [e.revision for e in seen] == sorted({e.revision for e in seen}) and len(seen) == 2
        est = seen[-1]
        assert est.ok and est.revision == (await c.study.get()).revision and not est.stale
        p = est.parameters["mu_maxX"]
        assert isinstance(p, ig.ParameterEstimate) and p.value is not None and p.ci95 and p.prior_bounds
        assert p.tightened_bounds and p.identifiable_from is not None
        assert est.parameter_values()["mu_maxX"] == p.value
        assert est.nrmse_total is not None and "AV1" in est.nrmse and est.n_eval and est.timings
        assert isinstance(est.job, ig.Job) and est.job.status == "done"

        arrays = est.trajectory_arrays("AV1")
        n = len(est.trajectories["AV1"]["t"])
        assert set(arrays) >= {"t", "c_X", "c_X_lo", "c_X_hi"} and all(a.shape == (n,) for a in arrays.values())
        assert arrays["t"].dtype.kind == "f"
        with pytest.raises(KeyError, match="have: AV1"):
            est.trajectory_arrays("AV2")
        if importlib.util.find_spec("pandas") is None:
            with pytest.raises(ImportError, match="pip install pandas"):
                est.to_dataframe("AV1")
        else:
            frame = est.to_dataframe("AV1")
            assert frame.index.name == "t" and "c_X_hi" in frame.columns and len(frame) == n

        pred = await c.predict("AV1", {"u_S": [[40.0, 60.0, 0.002]]}, t_end=60.0)
        assert isinstance(pred, ig.Prediction) and pred.estimate_revision == est.revision and pred.t_end == 60.0
        assert pred.trajectory_arrays()["t"][-1] == pytest.approx(60.0)
        grid = await c.experiments.predict("AV1", t_grid=[30.0, 40.0, 48.0])
        assert list(grid.trajectories["AV1"]["t"]) == [30.0, 40.0, 48.0]

        with pytest.raises(ig.WaitTimeoutError) as timeout:
            await c.estimate.wait(est.data_revision + 1000, timeout=0.3)
        assert timeout.value.estimate is not None and timeout.value.estimate.revision == est.revision
        assert timeout.value.min_revision == est.data_revision + 1000

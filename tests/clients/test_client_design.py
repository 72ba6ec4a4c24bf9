"""``client.design`` against a real uvicorn on loopback (its in-process worker runs the real
re-identification and the design): propose → wait → apply creates the experiment; a second apply
is a ``ConflictError``; bad input raises naming the field, storing nothing; the async client
reads the same design."""

from __future__ import annotations

import igbt_client as ig
import pytest
from client_helpers import LiveServer, av1_measurements, case_study_bodies

AV1 = case_study_bodies()[0]
SMALL = {"pieces": 2, "samples": 4, "budget": 30, "seed": 1}


@pytest.mark.slow
def test_propose_wait_apply_over_http(live_server: LiveServer) -> None:
    study = live_server.study()
    with ig.Client(live_server.url, study.keys["write"], timeout=60.0) as c:
        c.experiments.create(AV1)
        ack = c.measurements.add("AV1", av1_measurements())
        est = c.estimate.wait(ack.revision, timeout=240)
        assert est.status == "ok", est
        with pytest.raises(ig.UnprocessableEntityError) as exc:
            c.design.propose("precision", inputs={"u_X": [0, 1]}, **SMALL)
        assert exc.value.field == "inputs.u_X"
        assert c.design.list().count == 0
        proposed = c.design.propose("precision", "D", inputs={"u_S": [0.0, 0.003]}, **SMALL)
        assert proposed.status == "queued"
        done = c.design.wait(proposed.id, timeout=120)
        assert done.status == "done", done.error
        assert done.result is not None and done.result["gain"] is not None and "ci_after" in done.result
        applied = c.design.apply(done.id)
        assert applied.applied_to == done.result["design"]["id"]
        exp = c.experiments.get(applied.applied_to)
        assert exp.t_end == done.result["design"]["t_end"]
        with pytest.raises(ig.ConflictError):
            c.design.apply(done.id)
        assert [d.id for d in c.design.list().data] == [done.id]


@pytest.mark.anyio
async def test_the_async_client_reads_designs(live_server: LiveServer) -> None:
    study = live_server.study()
    async with ig.AsyncClient(live_server.url, study.keys["read"]) as c:
        assert (await c.design.list()).count == 0
        with pytest.raises(ig.NotFoundError):
            await c.design.get(12345)

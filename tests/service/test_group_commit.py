"""Group commit: concurrent posts share commits; a bad request in a group fails alone."""

from __future__ import annotations

import threading

from service_helpers import EXPERIMENT, Env

THREADS = 24


def test_bad_item_in_a_group_fails_alone(env: Env) -> None:
    env.post("/experiments", EXPERIMENT)
    barrier = threading.Barrier(THREADS)
    codes: dict[int, tuple[int, dict]] = {}

    def run(i: int) -> None:
        barrier.wait()
        output = "c_Q" if i % 6 == 0 else "c_X"  # every sixth request names an unknown output
        r = env.client.post("/experiments/AV1/measurements",
                            json={"measurements": [{"t": float(i + 1), "output": output, "value": 1.0}]},
                            headers=env.h())
        codes[i] = (r.status_code, r.json())

    threads = [threading.Thread(target=run, args=(i,)) for i in range(THREADS)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    bad = [i for i in range(THREADS) if i % 6 == 0]
    for i in range(THREADS):
        code, body = codes[i]
        if i in bad:
            assert code == 422 and body["error"]["field"] == "measurements[0].output"
        else:
            assert code == 202 and body["accepted"] == 1
    stored = env.client.get("/experiments/AV1/measurements", headers=env.h("read")).json()
    assert sorted(m["t"] for m in stored["data"]) == [float(i + 1) for i in range(THREADS) if i not in bad]
    revisions = sorted(codes[i][1]["revision"] for i in range(THREADS) if i not in bad)
    assert len(set(revisions)) == len(revisions)  # each accepted request got its own revision


def test_committer_groups_queued_work(tmp_path) -> None:
    """Work queued while a group is committing is committed together in the next group."""
    from sqlalchemy import text

    from service.db import make_engine, make_sessionmaker
    from service.ingest import GroupCommitter

    engine = make_engine(f"sqlite:///{tmp_path}/g.db")
    with engine.begin() as conn:
        conn.execute(text("CREATE TABLE t (v INTEGER)"))
    _, writer = make_sessionmaker(engine)
    c = GroupCommitter(writer)
    gate, entered = threading.Event(), threading.Event()

    def blocking(session):  # holds the committer until released
        entered.set()
        gate.wait(10)
        session.execute(text("INSERT INTO t VALUES (-1)"))
        return -1

    def insert(v):
        def work(session):
            if v == 5:
                raise ValueError("bad item")
            session.execute(text("INSERT INTO t VALUES (:v)"), {"v": v})
            return v
        return work

    results: dict[int, object] = {}
    first = threading.Thread(target=lambda: results.__setitem__(-1, c.submit(blocking)))
    first.start()
    entered.wait(10)

    def run(v):
        try:
            results[v] = c.submit(insert(v))
        except ValueError as exc:
            results[v] = exc

    threads = [threading.Thread(target=run, args=(v,)) for v in range(10)]
    for t in threads:
        t.start()
    while c._queue.qsize() < 10:  # all ten are waiting behind the first group
        threading.Event().wait(0.01)
    gate.set()
    for t in [first, *threads]:
        t.join(10)
    assert isinstance(results[5], ValueError)
    assert [results[v] for v in range(10) if v != 5] == [v for v in range(10) if v != 5]
    assert c.groups == 2 and c.items == 11
    with engine.connect() as conn:
        stored = sorted(r[0] for r in conn.execute(text("SELECT v FROM t")))
    assert stored == [-1] + [v for v in range(10) if v != 5]

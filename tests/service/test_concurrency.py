"""20 threads post to one experiment at once: nothing lost, revisions strictly increase, no 5xx."""

from __future__ import annotations

import threading

from service_helpers import EXPERIMENT, Env

THREADS, BATCHES, PER_BATCH = 20, 4, 3


def test_parallel_posts_to_one_experiment(env: Env) -> None:
    env.post("/experiments", EXPERIMENT)
    start_rev = env.client.get("/study", headers=env.h("read")).json()["revision"]
    barrier = threading.Barrier(THREADS)
    results: dict[int, list[tuple[int, dict]]] = {i: [] for i in range(THREADS)}

    def run(i: int) -> None:
        barrier.wait()
        for b in range(BATCHES):
            ms = [{"t": float(i * 100 + b * 10 + k), "output": "c_S", "value": float(i)} for k in range(PER_BATCH)]
            headers = env.h(**({"Idempotency-Key": f"t{i}-b{b}"} if b % 2 else {}))
            r = env.client.post("/experiments/AV1/measurements", json={"measurements": ms}, headers=headers)
            results[i].append((r.status_code, r.json()))

    threads = [threading.Thread(target=run, args=(i,)) for i in range(THREADS)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(120)
    answers = [a for rs in results.values() for a in rs]
    assert len(answers) == THREADS * BATCHES
    assert all(code == 202 for code, _ in answers), [a for a in answers if a[0] != 202][:3]
    assert all(body["accepted"] == PER_BATCH and body["duplicates"] == 0 for _, body in answers)
    revisions = sorted(body["revision"] for _, body in answers)
    assert revisions == list(range(start_rev + 1, start_rev + 1 + THREADS * BATCHES))  # unique, no gaps
    for rs in results.values():  # per client, in the order it posted
        mine = [body["revision"] for _, body in rs]
        assert mine == sorted(mine) and len(set(mine)) == len(mine)
    stored = env.client.get("/experiments/AV1/measurements", headers=env.h("read")).json()
    assert stored["count"] == THREADS * BATCHES * PER_BATCH
    assert env.client.get("/study", headers=env.h("read")).json()["revision"] == revisions[-1]

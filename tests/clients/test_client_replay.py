"""replay: the dataset reader (the same answers as the core's), time order and pacing, and a re-run
after a crash that stores nothing twice; the ``igbt replay`` command line."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import igbt_client as ig
import pytest
from client_helpers import LiveServer
from hypothesis import given
from hypothesis import strategies as st
from igbt_client.replay import Dataset, groups, load_dataset, main, replay

from igbt_core.study import dataset as core


def write_case_study(root: Path, ids: tuple[str, ...] = ("AV1", "AV2", "CV"), n_times: int | None = None,
                     sigma: bool = False) -> Path:
    ds = core.case_study_dataset()
    exps = [e for e in ds.experiments if e.id in ids]
    ms = [m for m in ds.measurements if m.experiment_id in ids]
    if n_times is not None:
        keep = {e: sorted({m.t for m in ms if m.experiment_id == e})[:n_times] for e in ids}
        ms = [m for m in ms if m.t in keep[m.experiment_id]]
    if sigma:
        ms = [type(m)(m.experiment_id, m.t, m.output, m.value, 0.3 if i % 2 else None) for i, m in enumerate(ms)]
    return core.save_dataset(root, exps, ms)


def rows(data: Dataset) -> list[tuple[str, float, str, float, float | None]]:
    return [(g.experiment_id, g.t, m["output"], m["value"], m.get("sigma"))
            for g in data.groups for m in g.measurements]


@pytest.mark.parametrize("sigma", [False, True])
def test_reader_reads_what_the_core_reader_reads(tmp_path: Path, sigma: bool) -> None:
    root = write_case_study(tmp_path, sigma=sigma)
    mine, theirs = load_dataset(root), core.load_dataset(root)
    assert list(mine.experiments) == theirs.experiment_bodies()
    assert sorted(rows(mine)) == sorted((m.experiment_id, m.t, m.output, m.value, m.sigma) for m in theirs.measurements)
    times = [g.t for g in mine.groups]
    assert times == sorted(times) and len(mine.groups) == 16 + 16 + 20
    assert all(len(g.measurements) == 3 for g in mine.groups)


@given(st.lists(st.tuples(st.sampled_from(["A", "B", "C"]), st.sampled_from([0.0, 1.5, 3.0, 10.0]),
                          st.integers(0, 10**6)), max_size=40))
def test_groups_are_time_ordered_and_keep_every_row(raw: list[tuple[str, float, int]]) -> None:
    rs: list[tuple[str, float, dict[str, Any]]] = [(e, t, {"t": t, "output": "c_X", "value": float(v)})
                                                   for e, t, v in raw]
    out = groups(rs, ["C", "A", "B"])
    assert [(g.t, "CAB".index(g.experiment_id)) for g in out] == sorted((g.t, "CAB".index(g.experiment_id))
                                                                        for g in out)
    assert len({(g.experiment_id, g.t) for g in out}) == len(out)
    for g in out:  # the file's order within a group
        assert list(g.measurements) == [b for e, t, b in rs if (e, t) == (g.experiment_id, g.t)]
    assert sum(len(g.measurements) for g in out) == len(rs)


def test_reader_errors_name_the_file_and_line(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="experiments.json"):
        load_dataset(tmp_path)
    (tmp_path / "experiments.json").write_text("[{")
    with pytest.raises(ValueError, match="experiments.json: invalid JSON"):
        load_dataset(tmp_path)
    (tmp_path / "experiments.json").write_text(json.dumps({"id": "A"}))
    with pytest.raises(ValueError, match="JSON list"):
        load_dataset(tmp_path)
    (tmp_path / "experiments.json").write_text(json.dumps([{"id": "A", "initial_state": {}, "t_end": 1.0}]))
    with pytest.raises(FileNotFoundError, match="measurements.csv"):
        load_dataset(tmp_path)
    cases = {
        "experiment_id,t,output,value\n": "header must contain",
        "experiment_id,time,output,value\nA,1,c_X,2\nB,1,c_X,2\n": "line 3: unknown experiment 'B'",
        "experiment_id,time,output,value\nA,x,c_X,2\n": "line 2: time must be a number",
        "experiment_id,time,output,value\nA,1,c_X,nan\n": "line 2: value must be finite",
        "experiment_id,time,output,value,sigma\nA,1,c_X,2,0\n": "line 2: sigma must be > 0",
    }
    for text, message in cases.items():
        (tmp_path / "measurements.csv").write_text(text)
        with pytest.raises(ValueError, match=message):
            load_dataset(tmp_path)
    (tmp_path / "measurements.csv").write_text("experiment_id,time,output,value,sigma\nA,1,c_X,2,\nA,1,c_S,3,0.5\n")
    assert rows(load_dataset(tmp_path)) == [("A", 1.0, "c_X", 2.0, None), ("A", 1.0, "c_S", 3.0, 0.5)]


class CrashError(Exception):
    pass


def test_replay_paces_in_accelerated_time_and_a_rerun_after_a_crash_stores_nothing_twice(
        live_server: LiveServer, tmp_path: Path) -> None:
    root = write_case_study(tmp_path, ("AV1",))
    study = live_server.study()
    span_h = 48.0 - 3.0
    with ig.Client(live_server.url, study.keys["write"]) as c:
        posted: list[tuple[str, float]] = []

        def crash_after_five(group: Any, ack: ig.MeasurementAck) -> None:
            posted.append((group.experiment_id, group.t))
            if len(posted) == 5:
                raise CrashError

        with pytest.raises(CrashError):
            replay(c, root, speed=1e9, wait_for_estimates=False, on_post=crash_after_five)
        assert c.measurements.list("AV1").count == 15

        speed = span_h * 3600.0 / 1.0  # the whole experiment in about 1 s
        result = replay(c, root, speed=speed, wait_for_estimates=False)
        assert result.existing == ["AV1"] and result.created == []
        assert (result.posts, result.accepted, result.duplicates, result.replayed) == (16, 48, 0, 5)
        assert 0.95 <= result.seconds < 10.0
        stored = c.measurements.list("AV1")
        assert stored.count == 48 and len({(m.t, m.output) for m in stored.data}) == 48
        assert result.revision == c.study.get().revision

        again = replay(c, root, speed=1e9, wait_for_estimates=False)  # a complete re-run: all replayed
        assert (again.posts, again.replayed, again.revision) == (16, 16, result.revision)
        assert c.measurements.list("AV1").count == 48


def test_replay_waits_for_an_estimate_after_each_post(live_server: LiveServer, tmp_path: Path) -> None:
    root = write_case_study(tmp_path, ("AV1", "AV2"), n_times=2)
    study = live_server.study()
    seen: list[ig.Estimate] = []
    with ig.Client(live_server.url, study.keys["write"]) as c:
        result = replay(c, root, speed=1e9, on_estimate=seen.append, timeout=60)
    assert result.created == ["AV1", "AV2"] and result.posts == 4 and result.estimates == len(seen) == 4
    revisions = [e.revision for e in seen]
    assert revisions == sorted(revisions) and revisions[-1] == result.revision
    assert all(e.status in ("ok", "insufficient_data") for e in seen)
    with ig.Client(live_server.url) as c:
        for bad in (0.0, -1.0, math.inf, math.nan):
            with pytest.raises(ValueError, match="speed"):
                replay(c, root, speed=bad)


def test_command_line(live_server: LiveServer, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    root = write_case_study(tmp_path / "ds", ("CV",), n_times=3)
    study = live_server.study()
    args = [str(root), "--url", live_server.url, "--key", study.keys["write"], "--speed", "1e9"]
    assert main([*args, "--no-wait", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert (summary["created"], summary["posts"], summary["accepted"], summary["estimate"]) == (["CV"], 3, 9, None)
    assert main(args) == 0  # human output, waiting for estimates
    out = capsys.readouterr().out
    assert "CV t=" in out and "3 posts" in out and "estimate revision" in out
    assert main([str(tmp_path / "missing"), "--url", live_server.url]) == 2
    assert "experiments.json not found" in capsys.readouterr().err
    assert main([str(root), "--url", live_server.url, "--key", "igbt_k_nobody_x", "--max-retries", "0"]) == 1
    assert "401 unauthorized" in capsys.readouterr().err

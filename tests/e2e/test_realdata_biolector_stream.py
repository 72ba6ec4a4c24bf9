"""The BioLector worked example through the service (issue 17): a real uvicorn on loopback in a
thread (in-process worker, the estimator in its compute child), one well streamed reading by
reading with the Python client to an ok estimate; and the update time with all 32 wells' data
(POST of one reading → the estimate of that revision), printed to compare with the online target
of docs/benchmarks.md (median ≤ 1 s, set on the case study)."""

from __future__ import annotations

import json
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "service"))
from service_helpers import served_study_client  # noqa: E402

from igbt_core.realdata import biolector  # noqa: E402
from igbt_core.study.dataset import load_dataset  # noqa: E402

pytest.importorskip("pseudobatch", reason="the 'realdata' extra (pip install 'igbt[realdata]')")


def _study(tmp_path: Path, wells: list[str] | None) -> tuple[Path, dict[str, Any]]:
    out = tmp_path / "biolector"
    biolector.write_example(out, wells=wells)
    config = {**json.loads((out / "study.json").read_text()), "model": json.loads((out / "model.json").read_text())}
    return out, config


def test_stream_one_well_reading_by_reading(tmp_path: Path) -> None:
    started = time.monotonic()
    out, config = _study(tmp_path, ["C01"])
    ds = load_dataset(out)
    with served_study_client(tmp_path, "biolector-C01", config) as client:
        (body,) = json.loads((out / "experiments.json").read_text())
        client.experiments.create(body)
        revision = 0
        for m in sorted(ds.measurements, key=lambda m: m.t):
            revision = client.measurements.add(
                "C01", [{"t": m.t, "output": m.output, "value": m.value}], idempotency_key=f"C01-{m.t!r}",
            ).revision
        assert revision >= 356  # (creating the experiment is a revision too)
        streamed = time.monotonic() - started
        est = client.estimate.wait(revision, timeout=600)
        assert est.status == "ok" and est.revision == revision, est.error
        assert est.n_measurements == 356
        assert set(est.parameters) == {"mu_max__s1", "K_S", "Y_XS", "gain", "offset"}
        # the well's fit: the light scatter within a few % of its range, the calibration
        # and the strain's growth rate in the range of the 32-well fit (docs/real-data.md)
        assert est.nrmse_total is not None and est.nrmse_total < 0.1
        mu = est.parameters["mu_max__s1"].value
        assert mu is not None and 0.098 < mu < 0.3
        print(f"streamed 356 readings in {streamed:.1f} s; estimate after {time.monotonic() - started:.1f} s: "
              + ", ".join(f"{k} {p.value:.4g}" for k, p in est.parameters.items() if p.value is not None))


def test_32_wells_then_single_readings_update_the_estimate(tmp_path: Path) -> None:
    """All 32 wells but their last reading in bulk (one post per well), the cold estimate, then
    the last readings of five wells one by one, each reaching an ok estimate of its revision. The
    times it prints (POST → estimate of that revision) are what docs/real-data.md reports; the
    figure with a baseline is ``update_times`` in igbt_core/benchmarks/biolector.py."""
    out, config = _study(tmp_path, None)
    ds = load_dataset(out)
    last = {e.id: max(m.t for m in ds.measurements if m.experiment_id == e.id) for e in ds.experiments}
    with served_study_client(tmp_path, "biolector-32", config, timeout=120.0) as client:
        for body in json.loads((out / "experiments.json").read_text()):
            client.experiments.create(body)
        revision = 0
        for e in ds.experiments:
            ms = [{"t": m.t, "output": m.output, "value": m.value} for m in ds.measurements
                  if m.experiment_id == e.id and m.t < last[e.id]]
            revision = client.measurements.add(e.id, ms, idempotency_key=f"{e.id}-bulk").revision
        t0 = time.monotonic()
        est = client.estimate.wait(revision, timeout=1200)
        cold = time.monotonic() - t0
        assert est.status == "ok", est.error
        assert est.n_measurements == 11_400 - 32
        updates: list[float] = []
        compute: list[float] = []
        for e in ds.experiments[:5]:
            m = next(m for m in ds.measurements if m.experiment_id == e.id and m.t == last[e.id])
            t0 = time.monotonic()
            revision = client.measurements.add(e.id, [{"t": m.t, "output": m.output, "value": m.value}],
                                               idempotency_key=f"{e.id}-last").revision
            est = client.estimate.wait(revision, timeout=600)
            updates.append(time.monotonic() - t0)
            assert est.status == "ok" and est.revision == revision, est.error
            compute.append(float(est.timings.get("total_s", float("nan"))))
        median, median_compute = statistics.median(updates), statistics.median(compute)
        print(f"32 wells: cold estimate {cold:.1f} s (after the bulk posts); POST → estimate of that revision "
              f"{[round(u, 2) for u in updates]} s, median {median:.2f} s (compute {median_compute:.2f} s);"
              " target (docs/benchmarks.md): median ≤ 1 s")
        assert est.n_measurements == 11_400 - 27

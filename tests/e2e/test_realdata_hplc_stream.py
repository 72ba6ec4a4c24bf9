"""The HPLC worked example through the service (issue 17): a real uvicorn on loopback in a thread
(in-process worker, the estimator in its compute child), the dtuprosys fermentation streamed sample
by sample with the Python client, an ok estimate, and GET /diagnostics ranking the two-substrate
effect first; after adding it the error falls."""

from __future__ import annotations

import json
import sys
import time
from itertools import groupby
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "service"))
from service_helpers import served_study_client  # noqa: E402

from igbt_core.realdata import hplc  # noqa: E402
from igbt_core.study.dataset import load_dataset  # noqa: E402


def test_stream_the_hplc_run_and_diagnose_sequential_uptake(tmp_path: Path) -> None:
    started = time.monotonic()
    stages: dict[str, float] = {}
    out = tmp_path / "hplc"
    hplc.write_example(out)
    ds = load_dataset(out)
    config = {**json.loads((out / "study.json").read_text()), "model": json.loads((out / "model.json").read_text())}
    try:
        with served_study_client(tmp_path, "hplc", config) as client:
            (body,) = json.loads((out / "experiments.json").read_text())
            client.experiments.create(body)
            revision, posts = 0, 0
            for t, group in groupby(sorted(ds.measurements, key=lambda m: (m.t, m.output)), key=lambda m: m.t):
                ms = [{"t": m.t, "output": m.output, "value": m.value, "sigma": m.sigma} for m in group]
                revision = client.measurements.add("hplc", ms, idempotency_key=f"hplc-{t}").revision
                posts += 1
            assert posts == 33 and revision >= 33
            stages["streamed"] = round(time.monotonic() - started, 1)

            est = client.estimate.wait(revision, timeout=300)
            assert est.status == "ok" and est.model_version == 1, est.error
            assert set(est.parameters) == {"mu_max", "K_S", "Y_XS", "Y_EX"}
            stages["estimate v1"] = round(time.monotonic() - started, 1)

            d = client.diagnostics.wait(600, model_version=1)
            assert d.status == "ok", d.model_dump()
            stages["diagnostics v1"] = round(time.monotonic() - started, 1)
            assert d.adequate is False
            assert "xylose" in d.failures[0].text, [f.text for f in d.failures]
            best = d.candidates[0]
            assert (best.effect, best.target) == ("sequential_uptake", "Xyl"), [
                (c.effect, c.target, c.delta_bic) for c in d.candidates]
            assert best.significant and best.delta_bic < -1000
            assert {"q_Xyl", "K_Xyl", "K_RXyl"} <= set(best.new_parameters)

            v2 = client.model.add_effect("sequential_uptake", "Xyl")
            assert v2.version == 2 and v2.spec["effects"] == ["sequential_uptake(Xyl)"]
            est2 = client.estimate.wait(v2.data_revision, timeout=300)  # type: ignore[attr-defined]
            assert est2.status == "ok" and est2.model_version == 2, est2.error
            stages["estimate v2"] = round(time.monotonic() - started, 1)
            versions = client.model.versions().data
            e1 = [e for e in versions[0].errors if e.status == "ok"][-1]
            e2 = [e for e in versions[1].errors if e.status == "ok"][-1]
            print(f"v1: Φ {e1.objective:.1f} NRMSE_total {e1.nrmse_total:.3f}; "
                  f"v2: Φ {e2.objective:.1f} NRMSE_total {e2.nrmse_total:.3f}")
            assert e1.objective is not None and e2.objective is not None
            assert e2.objective < 0.5 * e1.objective
            assert e2.nrmse_total is not None and e1.nrmse_total is not None and e2.nrmse_total < e1.nrmse_total
    finally:
        print("stages (s since start):", stages)
    if time.monotonic() - started > 600:
        pytest.fail(f"the HPLC stream took {time.monotonic() - started:.0f} s (stages {stages})")

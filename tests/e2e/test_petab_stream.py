"""A study created from a PEtab problem (``service.create_study_from_petab``), served over real
HTTP on loopback: its measurements streamed by ``igbt replay`` reach an estimate with status ok,
and ``igbt admin create-study --petab`` stores the experiments and measurements through the
routes' checks (a problem that does not map stores nothing)."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import httpx
import numpy as np
import pytest
from e2e_helpers import ROOT, Server, service_env

from service import Settings, create_key, create_study_from_petab
from service.errors import InputValidationError

pytest.importorskip("libsbml")
sys.path.insert(0, str(ROOT / "tests" / "core"))
from petab_piecewise import NOMINAL, write_problem  # noqa: E402


def _cli(*args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "service.cli", *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=600, env=env)


def _final_estimate(c: httpx.Client, revision: int) -> dict[str, object]:
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline:
        est = c.get("/estimate", params={"min_revision": revision, "wait": 60}).json()
        if est.get("revision") == revision and est.get("status") not in ("pending", "running", None):
            return dict(est)
    raise AssertionError(f"no estimate for revision {revision}: {est}")


def test_petab_study_streamed_over_http_reaches_an_estimate(tmp_path: Path) -> None:
    fx = write_problem(tmp_path / "petab", np.random.default_rng(11))
    database_url = f"sqlite:///{tmp_path}/igbt.db"
    settings = Settings(database_url=database_url)
    made = create_study_from_petab(settings, "piecewise", fx.yaml, data=False)  # model, noise, bounds only
    assert made.experiments == 0
    key = create_key(settings, made.study_id, "write")
    dataset = tmp_path / "dataset"
    run = _cli("petab", "import", str(fx.yaml), "--out", str(dataset), "--json")
    assert run.returncode == 0, run.stderr
    env = service_env(database_url)
    server = Server(env, tmp_path / "server.log").start()
    try:
        replay = _cli("replay", str(dataset), "--url", server.url, "--key", key, "--speed", "1e9", "--no-wait",
                      "--json", env=env)
        assert replay.returncode == 0, replay.stdout + replay.stderr
        summary = json.loads(replay.stdout)
        assert summary["accepted"] == 48
        c = httpx.Client(base_url=server.url, headers={"Authorization": f"Bearer {key}"}, timeout=90.0)
        model = c.get("/model").json()
        assert model["spec"]["inputs"] == ["u"]
        est = _final_estimate(c, summary["revision"])
        assert est["status"] == "ok", est.get("error")
        parameters = est["parameters"]
        assert isinstance(parameters, dict)
        assert parameters["mu_max"]["value"] == pytest.approx(NOMINAL["mu_max"], rel=0.15)
    finally:
        server.stop()


def test_create_study_from_petab_stores_its_data_and_refuses_what_does_not_map(tmp_path: Path) -> None:
    fx = write_problem(tmp_path / "petab", np.random.default_rng(12))
    database_url = f"sqlite:///{tmp_path}/igbt.db"
    env = service_env(database_url)
    made = _cli("admin", "create-study", "--petab", str(fx.yaml), "--name", "from-petab", "--database", database_url,
                "--json", env=env)
    assert made.returncode == 0, made.stderr
    out = json.loads(made.stdout)
    assert (out["experiments"], out["measurements"]) == (2, 48)
    # an unmappable problem (an estimated noise parameter): a 4xx-style error naming the row, nothing stored
    bad = write_problem(tmp_path / "bad", np.random.default_rng(0), noise_formula="sd_X")
    par = (tmp_path / "bad" / "parameters.tsv").read_text() + "sd_X\tlog10\t0.01\t1.0\t0.1\t1\n"
    (tmp_path / "bad" / "parameters.tsv").write_text(par)
    with pytest.raises(InputValidationError) as err:
        create_study_from_petab(Settings(database_url=database_url), "bad", bad.yaml)
    assert err.value.field == "petab.observable_table[obs_X].noiseFormula"
    refused = _cli("admin", "create-study", "--petab", str(bad.yaml), "--name", "bad", "--database", database_url,
                   env=env)
    assert refused.returncode == 2 and "observable_table[obs_X].noiseFormula" in refused.stderr
    assert "Traceback" not in refused.stderr
    key = create_key(Settings(database_url=database_url), out["study_id"], "read")
    server = Server(env, tmp_path / "server.log").start()
    try:
        c = httpx.Client(base_url=server.url, headers={"Authorization": f"Bearer {key}"}, timeout=90.0)
        exps = c.get("/experiments").json()
        assert exps["count"] == 2
        stored = c.get("/experiments/c1/measurements").json()
        assert stored["count"] == 24
        assert {m["sigma"] for m in stored["data"] if m["output"] == "obs_S"} == {0.05}
        est = _final_estimate(c, out["revision"])
        assert est["status"] == "ok", est.get("error")
    finally:
        server.stop()


def _zip(files: dict[str, bytes]) -> bytes:
    import io
    import zipfile

    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        for name, data in files.items():
            z.writestr(name, data)
    return buf.getvalue()


def test_upload_a_petab_zip_into_a_study(tmp_path: Path) -> None:
    fx = write_problem(tmp_path / "petab", np.random.default_rng(13))
    files = {p.name: p.read_bytes() for p in (tmp_path / "petab").iterdir()}
    database_url = f"sqlite:///{tmp_path}/igbt.db"
    settings = Settings(database_url=database_url)
    made = create_study_from_petab(settings, "upload", fx.yaml, data=False)
    write = {"Authorization": f"Bearer {create_key(settings, made.study_id, 'write')}",
             "Content-Type": "application/octet-stream"}
    read = {**write, "Authorization": f"Bearer {create_key(settings, made.study_id, 'read')}"}
    server = Server(service_env(database_url), tmp_path / "server.log").start()
    try:
        c = httpx.Client(base_url=server.url, timeout=120.0)
        url = "/experiments/import/petab"
        assert c.post(url, content=_zip(files), headers=read).status_code == 403
        evil_yaml = files["problem.yaml"].replace(b"[model.xml]", b"[../model.xml]")
        for body, field in (
            (b"not a zip", "body"),
            (_zip({**files, "../escape.tsv": b"x"}), "body.../escape.tsv"),
            (_zip({**files, "sub/model.xml": b"x"}), "body.sub/model.xml"),
            (_zip({**files, "problem.yaml": evil_yaml}), "petab.problems[0].sbml_files"),
        ):
            r = c.post(url, content=body, headers=write)
            assert r.status_code == 422, r.text
            assert r.json()["error"]["field"] == field, r.text
            assert "igbt-petab-" not in r.text and "/tmp" not in r.text
        assert c.get("/experiments", headers=write).json()["count"] == 0  # nothing stored
        r = c.post(url, content=_zip(files), headers=write)
        assert r.status_code == 201, r.text
        assert sorted(e["id"] for e in r.json()["data"]) == ["c1", "c2"]
        assert c.get("/experiments/c2/measurements", headers=write).json()["count"] == 24
        again = c.post(url, content=_zip(files), headers=write)  # the experiments exist now
        assert again.status_code == 409 and again.json()["error"]["field"] == "petab.experiments[0].id"
    finally:
        server.stop()

"""The BioLector worked example (issue 17): the dataset conversion against the CSV's own columns,
the model, the independent check, and the same code paths on pseudobatch's simulated fed-batch
with known parameters (ground truth)."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from igbt_core.realdata import biolector as bl

pytest.importorskip("pseudobatch", reason="the 'realdata' extra (pip install 'igbt[realdata]')")


@pytest.fixture(scope="module")
def wells() -> tuple[bl.Well, ...]:
    return bl.load_wells()


def test_the_csv_becomes_32_wells_of_4_strains(wells):
    assert len(wells) == 32
    assert sorted({w.group for w in wells}) == ["s1", "s2", "s3", "s4"]
    assert all(sum(w.group == g for w in wells) == 8 for g in ("s1", "s2", "s3", "s4"))
    assert sum(w.t.size for w in wells) == 11_400
    assert all(np.all(np.diff(w.t) > 0) for w in wells)
    # the feed starts at t = 0 from 800 µL in every well; rows C and D: two 300 µL samples, row E:
    # 100, 100 and 300 µL, row F: one 300 µL sample
    assert all(w.initial_volume_ml == pytest.approx(0.8, abs=1e-6) for w in wells)
    assert sum(len(w.withdrawals) for w in wells) == 64
    by_row = {w.id[0]: sorted(round(v, 6) for _, v in w.withdrawals) for w in wells}
    assert by_row == {"C": [0.3, 0.3], "D": [0.3, 0.3], "E": [0.1, 0.1, 0.3], "F": [0.3]}


def test_volume_column_is_feed_minus_earlier_withdrawals(wells):
    """The interpretation the experiments encode: V(t_i) (before the reading's own sample) =
    V0 + A(t_i) − the samples withdrawn at earlier readings."""
    for w in wells:
        withdrawn_before = np.array([sum(v for t, v in w.withdrawals if t < ti) for ti in w.t])
        np.testing.assert_allclose(w.volume_ml, w.initial_volume_ml + w.accumulated_ml - withdrawn_before,
                                   atol=2e-6)


def test_feed_series_keeps_the_accumulated_feed_at_its_points_and_withdrawals(wells):
    w = wells[0]
    series = np.array(bl.experiment_body(w)["inputs"]["F"]["accumulated"])
    assert series[0].tolist() == [0.0, 0.0]
    assert np.all(np.diff(series[:, 0]) > 0) and np.all(np.diff(series[:, 1]) >= 0)
    np.testing.assert_allclose(np.interp(series[1:, 0], w.t, w.accumulated_ml), series[1:, 1], rtol=0, atol=1e-12)
    assert {t for t, _ in w.withdrawals} <= set(series[:, 0].tolist())
    assert series[-1, 0] == w.t[-1]


def test_write_example_files(tmp_path, wells):
    written = bl.write_example(tmp_path / "ex")
    assert [p.name for p in written.files] == ["experiments.json", "measurements.csv", "model.json", "study.json",
                                               "noise.json"]
    assert written.counts == {"experiments": 32, "measurements": 11_400, "groups": 4}
    bodies = json.loads((tmp_path / "ex" / "experiments.json").read_text())
    assert [b["group"] for b in bodies].count("s3") == 8
    assert {b["id"] for b in bodies} == {w.id for w in wells}
    with (tmp_path / "ex" / "measurements.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 11_400 and {r["output"] for r in rows} == {"scatter"}
    study = json.loads((tmp_path / "ex" / "study.json").read_text())
    assert study["per_group"] == {"mu_max": ["s1", "s2", "s3", "s4"]}
    assert set(study["noise"]["a"]) == {"scatter"}
    assert json.loads((tmp_path / "ex" / "noise.json").read_text()) == study["noise"]


def test_replicate_noise_is_larger_than_the_within_well_noise(wells):
    noise = bl.replicate_noise(wells)
    assert noise.a > 0 and noise.b > 0
    # between replicate wells the scatter differs far more than from one reading to the next
    assert noise.b > 3 * noise.within_well_sd
    assert noise.n_points > 1000


def test_feed_is_exponential_at_its_set_rate(wells):
    from igbt_core.benchmarks.biolector import feed_rate

    rates = [feed_rate(w)[1] for w in wells]
    assert np.ptp(rates) < 1e-3  # one feed programme for every well
    assert np.mean(rates) == pytest.approx(0.0975, abs=5e-4)


def test_apparent_growth_rate_recovers_a_known_exponential():
    """The independent check on an analytic case: biomass c·V grows as exp(0.12 t) in a well that is
    fed and sampled; pseudobatch's transformation and the log-linear fit give back 0.12, and a
    scatter offset that is not subtracted biases it low."""
    from igbt_core.benchmarks.biolector import apparent_growth_rate

    t = np.linspace(0.2, 36.0, 300)
    accumulated = 1.3e-3 / 0.0975 * np.expm1(0.0975 * t)
    sample_t = t[200]
    withdrawn_before = np.where(t > sample_t, 0.3, 0.0)
    volume = 0.8 + accumulated - withdrawn_before
    mass = 0.8 * np.exp(0.12 * t) * np.where(t > sample_t, 1 - 0.3 / (0.8 + accumulated[200]), 1.0)
    well = bl.Well(id="A", strain="x", group="s1", t=t, scatter=1.5 + mass / volume, do=np.zeros_like(t),
                   volume_ml=volume, accumulated_ml=accumulated, withdrawals=((float(sample_t), 0.3),))
    assert apparent_growth_rate(well, offset=1.5) == pytest.approx(0.12, rel=1e-6)
    assert apparent_growth_rate(well, offset=0.0) < 0.11


def _spec_with_volume_output():
    from igbt_core.models.spec import ModelSpec

    model = bl.model_json()
    model["outputs"] = model["outputs"] | {"volume": "V"}
    return ModelSpec.from_json(model)


def test_simulated_volume_reproduces_the_volume_column(wells):
    """Feed series and withdrawals through the simulator: V(t) equals the CSV's volume column at
    every point of the feed series (at a withdrawal both show the volume just before it), and
    between the 30-min points it is the linear interpolation of the feed, off by less than 0.3 %
    (the pump's 0.16 µL pulses)."""
    from igbt_core.simulate import simulate
    from igbt_core.study.dataset import experiment_from_body

    spec = _spec_with_volume_output()
    chosen = [w for w in wells if w.id in ("C01", "E03", "F08")]
    bodies = [bl.experiment_body(w) for w in chosen]
    exps = [experiment_from_body(b).with_t_out(w.t.tolist()) for b, w in zip(bodies, chosen, strict=True)]
    res = simulate(spec, np.array([0.3, 0.05, 0.3, 2.0, 1.0]), exps)
    j = res.output_names.index("volume")
    for i, (w, body) in enumerate(zip(chosen, bodies, strict=True)):
        v = res.y[0, i, : w.t.size, j]
        expected = w.volume_ml
        on_series = np.isin(w.t, [p[0] for p in body["inputs"]["F"]["accumulated"]])
        assert on_series.sum() > 70
        np.testing.assert_allclose(v[on_series], expected[on_series], rtol=0, atol=2e-6)  # the CSV: 0.001 µL
        np.testing.assert_allclose(v, expected, rtol=3e-3, atol=0)


# ------------------------------------------------------------------ ground truth: pseudobatch's simulation
GAIN, OFFSET = 4.0, 1.0


@pytest.fixture(scope="module")
def simulated_well() -> bl.Well:
    """pseudobatch's 'standard fed-batch' (Monod, μ_max 0.3 /h, K_S 0.15 g/L, 1.85 g glucose per g
    biomass, exponential feed μ0 0.1 /h of 100 g/L glucose, eight 170 mL samples; c_X(0) 0.5 g/L),
    every 5th point, as a well whose scatter is OFFSET + GAIN·c_X/c_X(0) with 1 % + 0.02 noise."""
    from pseudobatch.datasets import load_standard_fedbatch

    df = load_standard_fedbatch()
    df = df[(df.index % 5 == 0) | (df.sample_volume > 0)]
    df = df[df.timestamp < df.timestamp.max()]  # no sample at the very end
    t = df.timestamp.to_numpy()
    clean = OFFSET + GAIN * df.c_Biomass.to_numpy() / 0.5
    rng = np.random.default_rng(17)
    scatter = clean + rng.normal(0.0, 0.01 * clean + 0.02)
    volume = df.v_Volume.to_numpy()  # mL, before the reading's sample
    return bl.Well(id="sim", strain="simulated", group="s1", t=t, scatter=scatter, do=np.zeros_like(t),
                   volume_ml=volume, accumulated_ml=df.v_Feed_accum.to_numpy(),
                   withdrawals=tuple((float(a), float(v)) for a, v in zip(t, df.sample_volume, strict=True) if v > 0))


def test_ground_truth_fit_recovers_the_identifiable_parameters(simulated_well):
    """The example's code path (Well → experiment body → reidentify) on data with known parameters:
    the calibration and the yield come back within their CIs and near the truth; μ_max and K_S
    are not determined by a substrate-limited feed (the estimate flags them)."""
    from igbt_core.benchmarks.biolector import fit, measurements_of, study_config
    from igbt_core.estimation.noise import NoiseModel

    w = simulated_well
    assert len(w.withdrawals) == 7
    config = study_config(None, n_sim=100, n_ref=2)
    config = type(config)(**{**config.__dict__, "noise": NoiseModel(a={"scatter": 0.01}, b={"scatter": 0.02})})
    body = bl.experiment_body(w, feed_every=2, substrate0=0.075)
    from igbt_core.study.dataset import experiment_from_body

    result = fit(config, [experiment_from_body(body)], measurements_of([w]))
    p = result.estimate.parameters
    # the offset is 1 against a scatter rising from 5 to 340: known to ±0.2 only
    truth = {"Y_XS": (1.0 / 1.85 / 0.5, 0.05, 0.0), "gain": (GAIN, 0.05, 0.0), "offset": (OFFSET, 0.0, 0.2)}
    for name, (value, rel, tol) in truth.items():
        lo, hi = p[name].ci95
        assert lo <= value <= hi, (name, p[name])
        assert p[name].value == pytest.approx(value, rel=rel, abs=tol), name
    # substrate-limited from the start (c_S 0.075 g/L < K_S): the biomass follows the feed, so
    # μ_max and K_S are not practically identifiable, and the estimate says so
    assert p["Y_XS"].practically_identifiable and p["gain"].practically_identifiable
    assert not p["mu_max"].practically_identifiable and not p["K_S"].practically_identifiable
    assert p["mu_max"].ci95[0] <= 0.3 <= p["mu_max"].ci95[1]


def test_ground_truth_independent_check(simulated_well):
    """pseudobatch's transformation and the log-linear fit give the simulation's true growth rate
    (0.1 /h) from the calibrated signal, but not from the raw one with its offset."""
    from igbt_core.benchmarks.biolector import apparent_growth_rate

    w = simulated_well
    pseudo_mu = apparent_growth_rate(dataclasses_replace(w, scatter=(w.scatter - OFFSET) / GAIN), t_min=0.0)
    assert pseudo_mu == pytest.approx(0.1, rel=0.02)
    assert apparent_growth_rate(w) < pseudo_mu - 1e-3  # the offset left in biases it low


def dataclasses_replace(w, **changes):
    import dataclasses

    return dataclasses.replace(w, **changes)


# ------------------------------------------------------------------ the CLI on the example's directory
@pytest.fixture(scope="module")
def two_wells(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("biolector") / "two"
    bl.write_example(out, wells=["C01", "C03"])
    return out


def test_sigma_column_is_the_study_noise_model(two_wells):
    study = json.loads((two_wells / "study.json").read_text())
    a, b = study["noise"]["a"]["scatter"], study["noise"]["b"]["scatter"]
    with (two_wells / "measurements.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 712
    for r in rows[::50]:
        assert float(r["sigma"]) == pytest.approx(a * abs(float(r["value"])) + b, abs=1e-6)


def test_igbt_fit_on_the_example_directory_estimates_mu_max_per_strain(two_wells, capsys):
    from service.cli import main

    rc = main(["fit", "--dataset", str(two_wells), "--model", str(two_wells / "model.json"),
               "--config", str(two_wells / "study.json"), "--method", "M5", "--nsim", "40", "--nref", "1", "--json"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out["parameters"]) == {"mu_max__s1", "mu_max__s2", "K_S", "Y_XS", "gain", "offset"}
    assert all(v > 0 for v in out["parameters"].values())
    assert out["objective"] < 2 * 712  # the replicate noise model is wider than one well's misfit


@pytest.mark.slow
def test_igbt_diagnose_on_the_example_directory(tmp_path, capsys):
    """Two wells of one strain (the plain model has one μ_max): the diagnosis runs on the
    directory as on any dataset and finds the residuals correlated in time."""
    from service.cli import main

    out = tmp_path / "s1"
    bl.write_example(out, wells=["C01", "C02"])
    rc = main(["diagnose", str(out), "--model", str(out / "model.json"), "--nsim", "50", "--nref", "2", "--json"])
    assert rc == 0
    report = json.loads(capsys.readouterr().out)
    assert report["candidates"], report
    assert "runs test" in report["summary"]


@pytest.mark.slow
def test_igbt_design_on_the_example_directory(tmp_path, capsys):
    """igbt design runs on one well's directory with the example's noise.json: a D-optimal feed and
    sampling design better than repeating the well."""
    from service.cli import main

    out = tmp_path / "one"
    bl.write_example(out, wells=["C01"])
    rc = main(["design", str(out), "--model", str(out / "model.json"), "--noise", str(out / "noise.json"),
               "--nsim", "40", "--nref", "1", "--budget", "30", "--samples", "12", "--pieces", "4",
               "--input", "F=0:0.05", "--json"])
    assert rc == 0
    result = json.loads(capsys.readouterr().out)
    assert result["objective"] == "precision" and result["model"] == "biolector_monod"
    assert result["criterion_value"] > result["baseline_value"] and result["gain"] > 1
    assert "scatter" in result["text"]

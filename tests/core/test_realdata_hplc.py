"""The HPLC worked example (issue 17): dtuprosys's lignocellulosic fermentation in igbt's dataset
format, what a latent biomass costs, and the diagnosis of the plain one-substrate model."""

from __future__ import annotations

import csv
import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from igbt_core.discovery import EFFECTS, apply_effect, error_summary, fit_and_report
from igbt_core.errors import DatasetError
from igbt_core.estimation.config import StudyConfig
from igbt_core.estimation.noise import NoiseModel
from igbt_core.estimation.problem import Problem
from igbt_core.identifiability import structural_identifiability
from igbt_core.models import ModelSpec
from igbt_core.realdata import hplc
from igbt_core.simulate import SimOptions, simulate
from igbt_core.study.dataset import load_dataset


@pytest.fixture(scope="module")
def example(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("hplc")
    hplc.write_example(out)
    return out


def _spec(example: Path) -> ModelSpec:
    return ModelSpec.from_json(json.loads((example / "model.json").read_text())).validate()


def test_the_example_writes_the_dataset_the_model_and_the_study(example: Path) -> None:
    assert sorted(p.name for p in example.iterdir()) == ["experiments.json", "measurements.csv", "model.json",
                                                         "study.json"]
    ds = load_dataset(example)
    with hplc.dataset_path().open() as fh:
        raw = list(csv.DictReader(fh))
    assert len(raw) == 34
    (exp,) = ds.experiments
    assert exp.id == "hplc" and exp.t_end == pytest.approx(float(raw[-1]["time"])) and not exp.inputs
    first = raw[0]
    assert exp.initial_state == {"X": 1.0, "Glc": float(first["glucose"]), "Xyl": float(first["xylose"]),
                                 "EtOH": float(first["ethanol"]), "HAc": float(first["acetic_acid"]),
                                 "Fur": float(first["furfural"])}
    assert len(ds.measurements) == 33 * 5  # every sample after the first, five outputs
    m = next(m for m in ds.measurements if m.output == "acetate" and m.t == pytest.approx(float(raw[13]["time"])))
    assert m.value == pytest.approx(float(raw[13]["acetic_acid"]))
    assert m.sigma == pytest.approx(0.03 * m.value + 0.05)
    spec = _spec(example)
    config = StudyConfig.from_json(json.loads((example / "study.json").read_text()), model=spec)
    for m in ds.measurements:  # the σ column is the study's noise model
        assert m.sigma == pytest.approx(float(config.noise.sigma(m.output, np.array([m.value]))[0]))
    assert spec.output_names == ("glucose", "xylose", "ethanol", "acetate", "furfural")
    assert spec.derivatives["Xyl"] == "0"  # the plain model does not consume xylose
    assert EFFECTS["sequential_uptake"].targets(spec) == ["Xyl", "HAc", "Fur"]
    assert EFFECTS["inhibition_by"].targets(spec) == ["Xyl", "HAc", "Fur"]


def test_a_malformed_or_missing_file_is_a_dataset_error(tmp_path: Path) -> None:
    bad = tmp_path / "bad.csv"
    bad.write_text("time,glucose,xylose,acetic_acid,ethanol,furfural\n0,1,2,3,4,5\n1,1,x,3,4,5\n")
    with pytest.raises(DatasetError) as err:
        hplc.load_samples(bad)
    assert err.value.field == "bad.csv line 3"
    bad.write_text("time,glucose\n0,1\n")
    with pytest.raises(DatasetError) as err:
        hplc.load_samples(bad)
    assert err.value.field == "bad.csv" and "xylose" in err.value.message
    bad.write_text("time,glucose,xylose,acetic_acid,ethanol,furfural\n0,1,2,3,-4,5\n")
    with pytest.raises(DatasetError):
        hplc.load_samples(bad)


def test_without_the_package_the_example_names_it(monkeypatch: pytest.MonkeyPatch) -> None:
    def missing(name: str) -> None:
        raise ModuleNotFoundError(name)

    monkeypatch.setattr(hplc.resources, "files", missing)
    with pytest.raises(DatasetError) as err:
        hplc.write_example(Path("/nonexistent/never-written"))
    assert err.value.field == "dtuprosys" and "igbt[realdata]" in err.value.message


def test_without_biomass_only_combinations_with_the_initial_biomass_are_identifiable(example: Path) -> None:
    """Structurally: Y_XS and Y_EX are identifiable only when X(0) is known; numerically, scaling
    X(0) by c, Y_XS by c and Y_EX (and the xylose uptake rate q) by 1/c leaves every output unchanged."""
    spec = apply_effect(_spec(example), "sequential_uptake", "Xyl")
    unknown = structural_identifiability(spec.to_symbolic(), initial_conditions=["Glc", "Xyl", "EtOH", "HAc", "Fur"],
                                         rng=np.random.default_rng(0))
    known = structural_identifiability(spec.to_symbolic(), initial_conditions="known", rng=np.random.default_rng(0))
    assert {"Y_XS", "Y_EX", "q_Xyl"}.isdisjoint(unknown.identifiable_joint)
    assert {"mu_max", "K_S", "K_Xyl", "K_RXyl"} <= set(unknown.identifiable_joint)
    assert set(known.identifiable_joint) == set(spec.parameter_names)
    exp = load_dataset(example).experiments[0]
    theta = np.array([0.35, 1.2, 7.3, 0.07, 0.07, 20.0, 2.4])
    t = tuple(np.linspace(1.0, 33.0, 17))
    opts = SimOptions(rtol=1e-10, atol=1e-12)
    y1 = simulate(spec, theta, [exp.with_t_out(t)], options=opts).y
    c = 4.0
    scaled = replace(exp.with_t_out(t), initial_state={**exp.initial_state, "X": c})
    theta_c = theta * np.array([1, 1, c, 1 / c, 1 / c, 1, 1])
    y2 = simulate(spec, theta_c, [scaled], options=opts).y
    np.testing.assert_allclose(y2, y1, rtol=1e-7, atol=1e-9)


@pytest.mark.slow
def test_the_diagnosis_finds_the_xylose_phase_and_ranks_sequential_uptake_first(example: Path) -> None:
    spec = _spec(example)
    ds = load_dataset(example)
    noise = NoiseModel.from_dict(json.loads((example / "study.json").read_text())["noise"])
    report = fit_and_report(spec, ds.experiments, ds.measurements, noise, rng=np.random.default_rng(0), n_sim=300)
    imp = report.improvement
    assert not imp.diagnosis.adequate
    worst = imp.diagnosis.all_failures[0]
    assert "xylose" in worst.text and "over-predicted" in worst.text
    xylose = [f for f in imp.diagnosis.all_failures
              if f.output == "xylose" and f.direction == "over-predicted" and f.kind == "time_window"]
    assert xylose and min(f.t_start for f in xylose) > 17.0  # after glucose is gone (≈ 18 h)
    best = imp.ranking.candidates[0]
    assert (best.effect, best.target) == ("sequential_uptake", "Xyl") and best.significant
    assert best.evidence.delta_bic < -1000
    # after adding it the error falls: Φ, and the xylose NRMSE most
    problem = Problem(spec, ds.experiments, ds.measurements, noise)
    before = error_summary(problem, imp.baseline.x)
    after_problem = Problem(best.spec, ds.experiments, ds.measurements, noise)
    after = error_summary(after_problem, best.fit.x)
    assert after.objective < 0.5 * before.objective and after.bic < before.bic
    nb = imp.diagnosis.nrmse["hplc"]["xylose"]
    na = best.diagnosis.nrmse["hplc"]["xylose"]
    assert na < 0.2 * nb

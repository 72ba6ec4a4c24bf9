"""PEtab import into an igbt study, and piecewise-constant time inputs (docs/petab.md).

The problem is hand-written here (SBML by libsbml, tables by pandas: ``petab_piecewise``) in the
export engineer's input encoding; the reference is scipy's Radau (rtol 1e-10) of the same ODE.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from petab_piecewise import CONDITIONS, NOMINAL, SIGMA_S, reference_llh, reference_observables, write_problem

from igbt_core.estimation.config import StudyConfig
from igbt_core.models.spec import ModelSpec
from igbt_core.petab import PetabImportError, import_problem
from igbt_core.petab.to_study import import_study
from igbt_core.simulate import SimOptions, simulate
from igbt_core.study.dataset import load_dataset

pytest.importorskip("libsbml")

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def problem_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_problem(tmp_path_factory.mktemp("piecewise"), np.random.default_rng(7)).yaml


def _theta(ids: tuple[str, ...]) -> np.ndarray:
    return np.array([NOMINAL[i] for i in ids])


def test_likelihood_with_piecewise_inputs_matches_scipy(problem_dir: Path) -> None:
    problem = import_problem(problem_dir)
    meas = problem.petab_problem.measurement_df.reset_index(drop=True)
    result = problem.likelihood(_theta(problem.parameter_ids), gradient=True)
    ref = reference_observables(NOMINAL, meas)
    np.testing.assert_allclose(result.simulation, ref, rtol=1e-6, atol=1e-9)
    assert result.llh == pytest.approx(reference_llh(NOMINAL, meas), rel=1e-6)
    # the overlapping pieces of c1 add up and the unused piece of c2 (s = e = 0) is left out
    inputs = {e.id: next(iter(e.inputs.values())) for e in problem.experiments}
    assert inputs == {"c1": [[1.0, 3.0, 0.5], [2.0, 4.0, 0.3]], "c2": [[0.5, 2.0, 1.0]]}
    # the gradient from the forward sensitivities agrees with central differences
    assert result.gradient is not None
    for k in range(len(problem.parameter_ids)):
        h = 1e-5 * _theta(problem.parameter_ids)[k]
        up, down = _theta(problem.parameter_ids), _theta(problem.parameter_ids)
        up[k] += h
        down[k] -= h
        fd = (problem.likelihood(up).llh - problem.likelihood(down).llh) / (2 * h)
        assert result.gradient[k] == pytest.approx(fd, rel=1e-4)


def test_study_mapping_reproduces_the_problem(problem_dir: Path) -> None:
    study = import_study(problem_dir)
    spec = ModelSpec.from_json(json.loads(json.dumps(study.model.to_json())))  # what model.json holds
    assert spec.parameter_names == ("mu_max", "K_S") and spec.inputs == ("u",)
    assert [(p.lower, p.upper, p.nominal) for p in spec.parameters] == [(0.05, 3.0, 0.6), (0.1, 10.0, 1.5)]
    assert spec.constants == {"Y": 0.5}
    # σ = 0.02 + 0.05·obs_X is igbt's σ = a·|y| + b with a = 0.05, b = 0.02
    assert study.config.noise.a["obs_X"] == 0.05 and study.config.noise.b["obs_X"] == 0.02
    # the numeric σ of obs_S differs between conditions: it is each measurement's sigma
    sig = {(m.experiment_id, m.output): m.sigma for m in study.measurements}
    assert sig[("c1", "obs_S")] == SIGMA_S["c1"] and sig[("c2", "obs_S")] == SIGMA_S["c2"]
    assert sig[("c1", "obs_X")] is None
    exps = {e.id: e for e in study.experiments}
    assert exps["c1"].initial_state == {"X": CONDITIONS["c1"]["X"], "S": 2.0}
    assert exps["c2"].inputs == {"u": [[0.5, 2.0, 1.0]]}
    # igbt's own simulator on the ModelSpec agrees with scipy at the nominal parameters
    meas = [m for m in study.measurements]
    res = simulate(spec, _theta(spec.parameter_names), [e.with_t_out(sorted({m.t for m in meas
                                                                              if m.experiment_id == e.id}))
                                                       for e in study.experiments],
                   options=SimOptions(rtol=1e-10, atol=1e-12))
    ref_rows = pd.DataFrame([{"simulationConditionId": m.experiment_id, "time": m.t, "observableId": m.output}
                             for m in meas])
    ref = reference_observables(NOMINAL, ref_rows)
    got = []
    for m in meas:
        i = [e.id for e in study.experiments].index(m.experiment_id)
        k = list(res.t_out[i, : res.nout[i]]).index(m.t)
        got.append(res.y[0, i, k, list(res.output_names).index(m.output)])
    np.testing.assert_allclose(got, ref, rtol=1e-6, atol=1e-9)
    StudyConfig.from_json(study.study_json(), model=spec)  # study.json is a valid config for the model


def test_cli_import_writes_a_dataset_igbt_reads(problem_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "study"
    run = subprocess.run([sys.executable, "-m", "service.cli", "petab", "import", str(problem_dir), "--out", str(out),
                          "--json"], cwd=REPO, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    assert json.loads(run.stdout)["measurements"] == 48
    ds = load_dataset(out)
    assert len(ds.experiments) == 2 and len(ds.measurements) == 48
    check = subprocess.run([sys.executable, "-m", "service.cli", "model", "check", str(out / "model.json"), "--json"],
                           cwd=REPO, capture_output=True, text=True, timeout=300)
    assert check.returncode == 0, check.stdout + check.stderr
    fit = subprocess.run([sys.executable, "-m", "service.cli", "fit", "--dataset", str(out), "--model",
                          str(out / "model.json"), "--config", str(out / "study.json"), "--method", "M3", "--nsim",
                          "60", "--nref", "2", "--json"], cwd=REPO, capture_output=True, text=True, timeout=600)
    assert fit.returncode == 0, fit.stderr
    theta = json.loads(fit.stdout)["parameters"]
    assert theta["mu_max"] == pytest.approx(NOMINAL["mu_max"], rel=0.1)
    assert theta["K_S"] == pytest.approx(NOMINAL["K_S"], rel=0.3)


@pytest.mark.parametrize(("kwargs", "field", "words"), [
    ({"noise_formula": "sd_X"}, "observable_table[obs_X].noiseFormula", "estimated"),
    ({"observable_formula": "observableParameter1_obs_S * S * time"}, "observable_table[obs_S].observableFormula",
     "time"),
])
def test_what_a_study_cannot_express_is_refused_naming_the_row(tmp_path: Path, kwargs: dict[str, str], field: str,
                                                               words: str) -> None:
    fx = write_problem(tmp_path, np.random.default_rng(0), **kwargs)
    if "noise_formula" in kwargs:  # sd_X: an estimated noise parameter in the parameter table
        par = pd.read_csv(tmp_path / "parameters.tsv", sep="\t")
        par.loc[len(par)] = {"parameterId": "sd_X", "parameterScale": "log10", "lowerBound": 0.01,
                             "upperBound": 1.0, "nominalValue": 0.1, "estimate": 1}
        par.to_csv(tmp_path / "parameters.tsv", sep="\t", index=False)
    with pytest.raises(PetabImportError) as err:
        import_study(fx.yaml)
    assert err.value.field == field and words in err.value.message and "llh" in err.value.message


def test_other_piecewise_is_refused_naming_the_rule(tmp_path: Path) -> None:
    import libsbml

    fx = write_problem(tmp_path, np.random.default_rng(0))
    doc = libsbml.readSBMLFromFile(str(tmp_path / "model.xml"))
    rule = doc.getModel().getAssignmentRule("u")
    rule.setMath(libsbml.parseL3Formula("piecewise(u__v1, time >= u__s1, 0)"))  # no end: not a piece
    libsbml.writeSBMLToFile(doc, str(tmp_path / "model.xml"))
    for load in (import_study, import_problem):
        with pytest.raises(PetabImportError) as err:
            load(fx.yaml)
        assert err.value.field == "rule[u]" and "piecewise" in err.value.message


def test_lin_parameter_with_lower_bound_zero_is_refused(tmp_path: Path) -> None:
    fx = write_problem(tmp_path, np.random.default_rng(0))
    par = pd.read_csv(tmp_path / "parameters.tsv", sep="\t")
    par.loc[par["parameterId"] == "K_S", ["parameterScale", "lowerBound"]] = ["lin", 0.0]
    par.to_csv(tmp_path / "parameters.tsv", sep="\t", index=False)
    with pytest.raises(PetabImportError) as err:
        import_study(fx.yaml)
    assert err.value.field == "parameter_table[K_S]" and "log10" in err.value.message


def test_cli_import_bad_input_is_one_line_naming_it(problem_dir: Path, tmp_path: Path) -> None:
    not_petab = tmp_path / "solution.yaml"
    not_petab.write_text("llh: 1.0\nchi2: 2.0\n")
    for args, field in (([str(tmp_path / "missing.yaml")], "problem"), ([str(not_petab)], "format_version")):
        run = subprocess.run([sys.executable, "-m", "service.cli", "petab", "import", *args, "--out",
                              str(tmp_path / "out")], cwd=REPO, capture_output=True, text=True, timeout=300)
        assert run.returncode == 2, run.stderr
        assert field in run.stderr and "Traceback" not in run.stderr and len(run.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("noise_mode", ["simulated", "data"])
def test_round_trip_of_the_exported_case_study(tmp_path: Path, noise_mode: str) -> None:
    """``igbt petab export`` (the other side of the input encoding) then import: the same model
    (igbt's simulator gives the same outputs), experiments, measurements and σ."""
    from igbt_core.estimation.noise import NoiseModel
    from igbt_core.models import fedbatch
    from igbt_core.petab.export import export_study
    from igbt_core.study.dataset import case_study_dataset

    ds = case_study_dataset()
    fit = [e for e in ds.experiments if e.role == "fit"]
    meas = [m for m in ds.measurements if m.experiment_id in {e.id for e in fit}]
    noise = NoiseModel.case_study()
    from service.cli.petab_export import case_study_nominal

    nominal = case_study_nominal()
    exported = export_study(tmp_path, fedbatch(), fit, meas, noise, nominal, noise_mode=noise_mode)
    study = import_study(exported.yaml)
    assert study.model.parameter_names == fedbatch().parameter_names
    assert study.model.inputs == fedbatch().inputs
    assert {p.name: p.nominal for p in study.model.parameters} == nominal
    theta = np.array([nominal[p] for p in study.model.parameter_names])
    exps = {e.id: e for e in study.experiments}
    opts = SimOptions(rtol=1e-10, atol=1e-12)
    times = list(np.linspace(0.5, 48.0, 12))
    ours = simulate(study.model, theta, [exps[e.id].with_t_out(times) for e in fit], options=opts)
    theirs = simulate(fedbatch(), theta, [e.with_t_out(times) for e in fit], options=opts)
    np.testing.assert_allclose(ours.y, theirs.y, rtol=1e-9, atol=1e-12)
    assert sorted((m.experiment_id, m.t, m.output, m.value) for m in study.measurements) == sorted(
        (m.experiment_id, m.t, m.output, m.value) for m in meas)
    if noise_mode == "simulated":  # noiseFormula b + a*abs(formula): igbt's σ = a·|y| + b
        assert study.config.noise == noise
        assert all(m.sigma is None for m in study.measurements)
    else:  # σ at the measured values, a number per row: each measurement's sigma
        for m in study.measurements:
            assert m.sigma == pytest.approx(float(noise.sigma(m.output, m.value)), rel=1e-12)


def test_crauste_benchmark_maps_and_igbt_objective_is_petab_llh() -> None:
    """Crauste_CellSystems2017 (numeric σ per measurement) is the one benchmark problem that maps:
    igbt's Φ of the study at the nominal θ gives PEtab's llh = −½ Σ log(2πσ²) − ½ Φ."""
    from igbt_core.estimation.problem import Problem

    yaml = REPO / "tests/core/petab_cases/benchmark/Crauste_CellSystems2017/Crauste_CellSystems2017.yaml"
    study = import_study(yaml)
    assert len(study.model.parameters) == 12 and all(m.sigma is not None for m in study.measurements)
    problem = Problem(study.model, study.experiments, study.measurements, study.config.noise,
                      options=SimOptions(rtol=1e-10, atol=1e-12, max_steps=200_000))
    theta = np.array([p.nominal for p in study.model.parameters], dtype=float)
    phi = problem.objective(np.log10(theta))
    sigma = np.array([m.sigma for m in study.measurements], dtype=float)
    llh = -0.5 * float(np.sum(np.log(2 * np.pi * sigma**2))) - 0.5 * phi
    assert llh == pytest.approx(-190.96522, abs=2e-3)  # AMICI's reference (tests/core/test_petab_benchmark.py)
    assert llh == pytest.approx(import_problem(yaml).likelihood().llh, rel=1e-6)

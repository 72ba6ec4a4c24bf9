"""PEtab export (igbt_core.petab.export, ``igbt petab export``): the written problem loads in the
``petab`` library and passes its linter, its likelihood at the exported nominal values agrees with
igbt's own objective and with an independent simulator (libRoadRunner, CVODE at tight tolerances),
and piecewise inputs (several pieces, overlapping ones) survive the round trip."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

pytest.importorskip("petab")  # the 'petab' extra; `make install` installs it (pyproject dev extra)

import petab.v1 as petab  # noqa: E402
import roadrunner  # noqa: E402
import sympy as sp  # noqa: E402
from petab.v1 import split_parameter_replacement_list  # noqa: E402
from petab.v1.lint import lint_problem  # noqa: E402
from petab.v1.math import sympify_petab  # noqa: E402

from igbt_core.estimation.noise import NoiseModel  # noqa: E402
from igbt_core.estimation.problem import Measurement, Problem  # noqa: E402
from igbt_core.models.builtin import fedbatch  # noqa: E402
from igbt_core.models.spec import ModelSpec, Parameter, State  # noqa: E402
from igbt_core.petab.export import (  # noqa: E402
    PetabExportError,
    export_study,
    formula,
    piece_ids,
)
from igbt_core.simulate import SimOptions  # noqa: E402
from igbt_core.simulate.experiment import Experiment  # noqa: E402
from igbt_core.study.dataset import case_study_dataset, save_dataset  # noqa: E402
from service.cli import main  # noqa: E402
from service.cli.petab_export import case_study_nominal  # noqa: E402

TIGHT = SimOptions(rtol=1e-10, atol=1e-12)


# ------------------------------------------------------------------------------------------ references
def _roadrunner(yaml_path: Path) -> tuple[Any, Any]:
    import yaml

    problem = petab.Problem.from_yaml(str(yaml_path))
    sbml = yaml.safe_load(yaml_path.read_text())["problems"][0]["sbml_files"][0]
    rr = roadrunner.RoadRunner(str(yaml_path.parent / sbml))
    rr.integrator.relative_tolerance = 1e-10
    rr.integrator.absolute_tolerance = 1e-12
    return problem, rr


def _simulate_condition(problem: Any, rr: Any, cid: str, times: list[float], names: list[str]) -> dict[float, dict]:
    """RoadRunner's values of ``names`` at ``times`` under condition ``cid``: parameters from the
    parameter table, the condition's columns, and a restart of the integrator at every switch time
    of the pieces (``u__s{k}``/``u__e{k}`` columns), so that no jump is stepped over."""
    cond = problem.condition_df.loc[cid]
    species = set(rr.model.getFloatingSpeciesIds())
    rr.resetAll()
    for pid, value in problem.parameter_df["nominalValue"].items():
        rr[pid] = float(value)
    for col, value in cond.items():
        if col != "conditionName":
            rr[f"init({col})" if col in species else col] = float(value)
    rr.reset()
    switches = {float(v) for c, v in cond.items() if "__s" in str(c) or "__e" in str(c)}
    cuts = sorted({0.0, *times, *(s for s in switches if 0 < s < max(times))})
    out: dict[float, dict] = {}
    now = 0.0
    for t in cuts:
        if t > now:
            rr.simulate(now, t, 2)
            now = t
        out[t] = {n: float(rr[n]) for n in names}
    return out


def _model_ids(rr: Any) -> list[str]:
    return [*rr.model.getFloatingSpeciesIds(), *rr.model.getGlobalParameterIds()]


def _petab_llh_roadrunner(yaml_path: Path) -> tuple[float, np.ndarray]:
    """PEtab's llh = −½ Σ [log(2πσ²) + r²] from RoadRunner's simulation, evaluated here from the
    tables (observable and noise formulas with the rows' noise parameters); and the simulated
    observables in the measurement table's order."""
    problem, rr = _roadrunner(yaml_path)
    obs = problem.observable_df
    h = {o: sympify_petab(obs.at[o, "observableFormula"]) for o in obs.index}
    s = {o: sympify_petab(obs.at[o, "noiseFormula"]) for o in obs.index}
    names = sorted({str(x) for e in (*h.values(), *s.values()) for x in e.free_symbols} & set(_model_ids(rr)))
    meas = problem.measurement_df.reset_index(drop=True)
    llh, sim = 0.0, np.full(len(meas), np.nan)
    for cid in problem.condition_df.index:
        rows = meas[meas.simulationConditionId == cid]
        values = _simulate_condition(problem, rr, cid, sorted({float(t) for t in rows.time}), names)
        for i, m in rows.iterrows():
            env = {sp.Symbol(k, real=True): v for k, v in values[float(m.time)].items()}
            y = float(h[m.observableId].xreplace(env))
            subs: dict[sp.Basic, float] = {**env, sp.Symbol(m.observableId, real=True): y}
            for k, v in enumerate(split_parameter_replacement_list(m.get("noiseParameters", np.nan))):
                subs[sp.Symbol(f"noiseParameter{k + 1}_{m.observableId}", real=True)] = float(v)
            sigma = float(s[m.observableId].xreplace(subs))
            r = (float(m.measurement) - y) / sigma
            llh += -0.5 * (math.log(2 * math.pi * sigma**2) + r**2)
            sim[i] = y
    return llh, sim


def _igbt_llh(problem: Problem, theta: np.ndarray) -> float:
    """igbt's objective as PEtab's llh: σ fixed at the data (Problem.sigma), Φ = Σ r² (eq 3), so
    llh = −½ Σ log(2πσ²) − ½ Φ exactly."""
    phi = problem.objective(np.log10(theta))
    return float(-0.5 * np.sum(np.log(2 * np.pi * problem.sigma**2)) - 0.5 * phi)


# ------------------------------------------------------------------------------------------ case study
@pytest.fixture(scope="module")
def case(tmp_path_factory: pytest.TempPathFactory) -> Any:
    ds = case_study_dataset("noisy")
    out = tmp_path_factory.mktemp("petab_case")
    exported = export_study(out, fedbatch(), ds.experiments, ds.measurements, NoiseModel.case_study(),
                            case_study_nominal())
    return ds, exported


def test_case_study_loads_in_petab_and_its_linter_finds_no_error(case: Any) -> None:
    ds, exported = case
    problem = petab.Problem.from_yaml(str(exported.yaml))
    assert lint_problem(problem) is False  # petab's lint_problem returns True when it found errors
    assert list(problem.condition_df.index) == ["AV1", "AV2"]  # the fit experiments (CV validates)
    assert len(problem.measurement_df) == exported.n_measurements == 96
    par = problem.parameter_df
    spec = fedbatch()
    assert list(par.index) == list(spec.parameter_names)
    assert set(par["parameterScale"]) == {"log10"} and set(par["estimate"]) == {1}
    np.testing.assert_array_equal(par["lowerBound"], spec.lower_bounds)
    np.testing.assert_array_equal(par["upperBound"], spec.upper_bounds)
    assert dict(par["nominalValue"]) == case_study_nominal()
    # AV2's feed is one piece; AV1 has none (start = end = value = 0)
    feed = {e.id: e.inputs.get("u_S", []) for e in ds.experiments}
    s, e, v = piece_ids("u_S", 1)
    assert [problem.condition_df.at["AV1", c] for c in (s, e, v)] == [0.0, 0.0, 0.0]
    assert [[problem.condition_df.at["AV2", c] for c in (s, e, v)]] == feed["AV2"]


def test_llh_roadrunner_and_igbt_objective_agree_on_the_case_study(case: Any) -> None:
    ds, exported = case
    rr_llh, _ = _petab_llh_roadrunner(exported.yaml)
    problem = Problem(fedbatch(), ds.experiments, ds.measurements, NoiseModel.case_study(), options=TIGHT)
    theta = np.array([case_study_nominal()[n] for n in problem.parameter_names])
    igbt_llh = _igbt_llh(problem, theta)
    assert problem.n_measurements == 96
    assert rr_llh == pytest.approx(igbt_llh, rel=1e-6)  # measured: 1.1e-8 relative


def test_noise_formula_with_the_simulated_observable(tmp_path: Path) -> None:
    """noise='simulated' writes σ = b + a·|y| of the simulated y; RoadRunner's llh matches igbt's
    simulation with the noise model evaluated at igbt's simulated outputs."""
    ds = case_study_dataset("noisy")
    noise = NoiseModel.case_study()
    exported = export_study(tmp_path, fedbatch(), ds.experiments, ds.measurements, noise, case_study_nominal(),
                            noise_mode="simulated")
    pe = petab.Problem.from_yaml(str(exported.yaml))
    assert lint_problem(pe) is False
    assert pe.observable_df.at["c_S", "noiseFormula"] == "0.25 + 0.06*abs(m_S/V)"
    rr_llh, _ = _petab_llh_roadrunner(exported.yaml)
    problem = Problem(fedbatch(), ds.experiments, ds.measurements, noise, options=TIGHT)
    theta = np.array([case_study_nominal()[n] for n in problem.parameter_names])
    y = problem.simulate(theta).y[0][problem.e_idx, problem.t_idx, problem.o_idx]
    names = problem.output_names
    sigma = np.array([noise.sigma(names[o], np.array([v]))[0] for o, v in zip(problem.o_idx, y, strict=True)])
    igbt_llh = float(np.sum(-0.5 * (np.log(2 * np.pi * sigma**2) + ((problem.y_meas - y) / sigma) ** 2)))
    assert rr_llh == pytest.approx(igbt_llh, rel=1e-6)


# ------------------------------------------------------------------------------------------ inputs
def _pulses() -> ModelSpec:
    return ModelSpec(
        name="pulses",
        states=(State("x"), State("z")),
        parameters=(Parameter("k", 0.01, 10.0), Parameter("d", 0.01, 10.0)),
        inputs=("u", "w"),
        constants={"c": 1.0},
        rates={"f": "k*u"},
        derivatives={"x": "f + c*w", "z": "-d*z"},
        outputs={"y": "x", "q": "z"},
    ).validate()


PIECES = {
    "E1": {"u": [[1.0, 3.0, 2.0], [2.0, 5.0, 1.0], [6.0, 7.0, 4.0]], "w": [[0.0, 10.0, 0.5]]},  # [2, 3] overlaps
    "E2": {"u": [[0.5, 1.5, 3.0]]},
}


def _exact_x(pieces: dict[str, list[list[float]]], k: float, c: float, t: float) -> float:
    """x(t) = ∫₀ᵗ k·u + c·w with u, w the sums of their pieces (0 elsewhere)."""
    def area(ps: list[list[float]]) -> float:
        return sum(v * max(0.0, min(b, t) - a) for a, b, v in ps)

    return k * area(pieces.get("u", [])) + c * area(pieces.get("w", []))


def _pulse_study() -> tuple[ModelSpec, list[Experiment], list[Measurement], dict[str, float]]:
    theta = {"k": 1.5, "d": 0.3}
    exps = [
        Experiment(id="E1", initial_state={"x": 0.0, "z": 2.0}, t_end=10.0, inputs=PIECES["E1"]),
        Experiment(id="E2", initial_state={"x": 0.0, "z": 1.0}, t_end=10.0, inputs=PIECES["E2"], constants={"c": 2.0}),
    ]
    rng = np.random.default_rng(7)
    meas = []
    for e in exps:
        c = e.constants.get("c", 1.0)
        for t in (0.75, 1.25, 2.5, 4.0, 5.5, 6.5, 8.0, 10.0):
            meas.append(Measurement(e.id, t, "y", _exact_x(PIECES[e.id], theta["k"], c, t) + rng.normal(0, 0.1)))
            z = e.initial_state["z"] * math.exp(-theta["d"] * t)
            meas.append(Measurement(e.id, t, "q", z + rng.normal(0, 0.05), sigma=0.05 if t > 5 else None))
    return _pulses(), exps, meas, theta


def test_pieces_round_trip_and_simulate_as_in_igbt(tmp_path: Path) -> None:
    spec, exps, meas, theta = _pulse_study()
    noise = NoiseModel(a={"y": 0.05, "q": 0.0}, b={"y": 0.1, "q": 0.05})
    exported = export_study(tmp_path, spec, exps, meas, noise, theta)
    assert exported.pieces == {"u": 3, "w": 1}
    problem = petab.Problem.from_yaml(str(exported.yaml))
    assert lint_problem(problem) is False
    cond = problem.condition_df
    for e in exps:  # the condition table holds each experiment's pieces, padded with 0, 0, 0
        for u, k_max in exported.pieces.items():
            got = [[float(cond.at[e.id, i]) for i in piece_ids(u, k)] for k in range(1, k_max + 1)]
            assert [p for p in got if p != [0.0, 0.0, 0.0]] == PIECES[e.id].get(u, [])
        assert cond.at[e.id, "c"] == e.constants.get("c", 1.0)
    # RoadRunner: the inputs are the sums of the pieces (0 outside), x is their exact integral
    _, rr = _roadrunner(exported.yaml)
    probe = [0.25, 1.1, 1.9, 2.5, 3.5, 5.5, 6.5, 9.0]
    for e in exps:
        values = _simulate_condition(problem, rr, e.id, probe, ["u", "w", "x", "z"])
        c = e.constants.get("c", 1.0)
        for t in probe:
            for u in ("u", "w"):
                expected = sum(v for a, b, v in PIECES[e.id].get(u, []) if a <= t < b)
                assert values[t][u] == pytest.approx(expected, abs=1e-12), (e.id, u, t)
            assert values[t]["x"] == pytest.approx(_exact_x(PIECES[e.id], theta["k"], c, t), rel=1e-8, abs=1e-10)
            assert values[t]["z"] == pytest.approx(e.initial_state["z"] * math.exp(-theta["d"] * t), rel=1e-8)
    # and the likelihood: RoadRunner from the tables against igbt's objective (own σ where given)
    rr_llh, _ = _petab_llh_roadrunner(exported.yaml)
    igbt = Problem(spec, exps, meas, noise, options=TIGHT)
    assert rr_llh == pytest.approx(_igbt_llh(igbt, np.array([theta["k"], theta["d"]])), rel=1e-6)


def test_formula_writes_what_petab_reads_back() -> None:
    spec = fedbatch()
    x, y = sp.symbols("x y", real=True)
    exprs = [*spec.to_symbolic().rhs, *spec.to_symbolic().outputs, sp.exp(-x) / (1 + y**2),
             sp.log(x) * sp.sqrt(y), sp.Min(x, 2 * y), sp.Abs(x - y) ** sp.Rational(3, 2), sp.tanh(x) - 1e-12 * y]
    for e in exprs:
        back = sympify_petab(formula(e))
        env = {s: 0.7 + 0.1 * i for i, s in enumerate(sorted(e.free_symbols, key=str))}
        assert float(back.xreplace({sp.Symbol(str(s), real=True): v for s, v in env.items()})) == pytest.approx(
            float(e.xreplace(env)), rel=1e-12)


# ------------------------------------------------------------------------------------------ bad input
def test_export_refuses_what_it_cannot_write(tmp_path: Path) -> None:
    spec, exps, meas, theta = _pulse_study()
    noise = NoiseModel(a={"y": 0.05, "q": 0.0}, b={"y": 0.1, "q": 0.05})
    cases = [
        ({"parameters": {**theta, "kk": 1.0}}, "parameters.kk"),
        ({"parameters": {"k": 1.5}}, "parameters.d"),  # no value and no nominal
        ({"parameters": {**theta, "k": 100.0}}, "parameters.k"),  # outside the prior bounds
        ({"measurements": [*meas, Measurement("E9", 1.0, "y", 1.0)]}, f"measurements[{len(meas)}].experiment_id"),
        ({"measurements": [*meas, Measurement("E1", 1.0, "v", 1.0)]}, f"measurements[{len(meas)}].output"),
        ({"noise": NoiseModel(a={"q": 0.0}, b={"q": 0.05})}, "measurements[0].output"),  # y has no σ model
    ]
    for change, field in cases:
        kwargs: dict[str, Any] = {"parameters": theta, "measurements": meas, "noise": noise} | change
        with pytest.raises(PetabExportError) as err:
            export_study(tmp_path / "x", spec, exps, kwargs["measurements"], kwargs["noise"], kwargs["parameters"])
        assert err.value.field == field, change


def test_cli_exports_the_case_study(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["petab", "export", "--out", str(tmp_path), "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["n_measurements"] == 96 and data["nominal"] == case_study_nominal()
    assert lint_problem(petab.Problem.from_yaml(data["yaml"])) is False


def test_cli_exports_a_dataset_with_parameters(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    spec, exps, meas, theta = _pulse_study()
    save_dataset(tmp_path / "ds", exps, meas)
    (tmp_path / "model.json").write_text(json.dumps(spec.to_json()))
    (tmp_path / "theta.json").write_text(json.dumps(theta))
    config = {"noise": {"a": {"y": 0.05, "q": 0.0}, "b": {"y": 0.1, "q": 0.05}}}
    (tmp_path / "study.json").write_text(json.dumps(config))
    argv = ["petab", "export", "--out", str(tmp_path / "out"), "--dataset", str(tmp_path / "ds"), "--model",
            str(tmp_path / "model.json"), "--config", str(tmp_path / "study.json"), "--parameters",
            str(tmp_path / "theta.json"), "--json"]
    assert main(argv) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["input_pieces"] == {"u": 3, "w": 1} and data["nominal"] == theta


@pytest.mark.parametrize(
    ("extra", "field"),
    [
        (["--dataset", "{tmp}/missing"], "dataset"),
        (["--parameters", "{tmp}/theta.json"], "parameters.not_a_parameter"),
        (["--parameters", "{tmp}/nothing.json"], "parameters"),
        (["--model", "no_such_model"], "model"),
    ],
)
def test_cli_bad_input_is_one_line_naming_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], extra: list[str], field: str
) -> None:
    (tmp_path / "theta.json").write_text(json.dumps({"not_a_parameter": 1.0}))
    argv = ["petab", "export", "--out", str(tmp_path / "out"), *(a.format(tmp=tmp_path) for a in extra)]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith(f"igbt petab export: error: {field}:"), err
    assert not (tmp_path / "out").exists()  # nothing written


# ------------------------------------------------------------------------------------------ igbt's import
def test_igbt_import_of_the_export_reproduces_igbt_objective(case: Any, tmp_path: Path) -> None:
    """The export read back by igbt's own PEtab import (piecewise-in-time inputs included): the
    same llh as igbt's objective on the case study and on the overlapping pulses."""
    from igbt_core.petab import import_problem

    ds, exported = case
    imported = import_problem(exported.yaml)
    theta = np.array([exported.nominal[p] for p in imported.parameter_ids])
    problem = Problem(fedbatch(), ds.experiments, ds.measurements, NoiseModel.case_study(), options=TIGHT)
    expected = _igbt_llh(problem, np.array([exported.nominal[p] for p in problem.parameter_names]))
    assert imported.likelihood(theta).llh == pytest.approx(expected, rel=1e-6)  # measured: 4e-10 relative

    spec, exps, meas, pulses_theta = _pulse_study()
    noise = NoiseModel(a={"y": 0.05, "q": 0.0}, b={"y": 0.1, "q": 0.05})
    imported = import_problem(export_study(tmp_path, spec, exps, meas, noise, pulses_theta).yaml)
    igbt = Problem(spec, exps, meas, noise, options=TIGHT)
    theta = np.array([pulses_theta[p] for p in imported.parameter_ids])
    assert imported.likelihood(theta).llh == pytest.approx(
        _igbt_llh(igbt, np.array([pulses_theta[p] for p in igbt.parameter_names])), rel=1e-6)


def test_round_trip_through_igbt_petab_import_into_a_study(tmp_path: Path) -> None:
    """export → ``igbt_core.petab.to_study.import_study``: the same outputs, pieces (three of them,
    two overlapping), constants, initial states, measurements and σ, and so the same objective."""
    from igbt_core.petab.to_study import import_study

    spec, exps, meas, theta = _pulse_study()
    noise = NoiseModel(a={"y": 0.05, "q": 0.0}, b={"y": 0.1, "q": 0.05})
    study = import_study(export_study(tmp_path, spec, exps, meas, noise, theta).yaml)
    assert study.model.output_names == spec.output_names and study.model.parameter_names == spec.parameter_names
    back = {e.id: e for e in study.experiments}
    for e in exps:
        assert {u: [list(p) for p in ps] for u, ps in back[e.id].inputs.items()} == PIECES[e.id]
        assert dict(back[e.id].initial_state) == dict(e.initial_state)
        assert back[e.id].constants.get("c", study.model.constants.get("c")) == e.constants.get("c", 1.0)
    original = Problem(spec, exps, meas, noise, options=TIGHT)
    imported = Problem(study.model, study.experiments, study.measurements, study.config.noise, options=TIGHT)
    key = lambda p: sorted(zip(p.e_idx, p.t_idx, p.o_idx, p.y_meas, p.sigma, strict=True))  # noqa: E731
    assert key(imported) == key(original)
    log_theta = np.log10([theta[n] for n in spec.parameter_names])
    assert imported.objective(log_theta) == pytest.approx(original.objective(log_theta), rel=1e-9)


def test_experiment_ids_that_are_not_petab_ids_and_reserved_names(tmp_path: Path) -> None:
    spec, exps, meas, theta = _pulse_study()
    noise = NoiseModel(a={"y": 0.05, "q": 0.0}, b={"y": 0.1, "q": 0.05})
    renamed = {"E1": "run-1", "E2": "2nd run"}
    exps2 = [replace(e, id=renamed[e.id]) for e in exps]
    meas2 = [replace(m, experiment_id=renamed[m.experiment_id]) for m in meas]
    exported = export_study(tmp_path / "ids", spec, exps2, meas2, noise, theta)
    assert exported.condition_ids == {"run-1": "c_run_1", "2nd run": "c_2nd_run"}
    problem = petab.Problem.from_yaml(str(exported.yaml))
    assert lint_problem(problem) is False
    assert dict(problem.condition_df["conditionName"]) == {"c_run_1": "run-1", "c_2nd_run": "2nd run"}
    # a constant named like SBML's csymbol time would be read as time in every formula
    timed = ModelSpec.from_json(spec.to_json() | {"constants": {"c": 1.0, "time": 2.0}})
    with pytest.raises(PetabExportError) as err:
        export_study(tmp_path / "time", timed, exps, meas, noise, theta)
    assert err.value.field == "model.constants.time"
    assert not (tmp_path / "time").exists()

"""Five problems of the PEtab benchmark collection: igbt's llh at the published nominal parameters
against AMICI's reference values (AMICI's own test tolerance), and the gradient from igbt's forward
sensitivities against central finite differences."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from igbt_core.petab import import_problem

BENCHMARK = Path(__file__).parent / "petab_cases" / "benchmark"

#: AMICI's tests/benchmark_models/benchmark_models.yaml (README of the benchmark folder)
REFERENCE_LLH = {
    "Boehm_JProteomeRes2014": -138.22200,
    "Bruno_JExpBot2016": 46.68818,
    "Crauste_CellSystems2017": -190.96522,
    "Fiedler_BMCSystBiol2016": 58.58390,
    "Sneyd_PNAS2002": 319.79178,
}


def _yaml(name: str) -> Path:
    return BENCHMARK / name / f"{name}.yaml"


@pytest.mark.parametrize("name", sorted(REFERENCE_LLH))
def test_llh_at_nominal_matches_amici_reference(name: str) -> None:
    problem = import_problem(_yaml(name))
    result = problem.likelihood()
    assert math.isclose(result.llh, REFERENCE_LLH[name], rel_tol=1e-3, abs_tol=1e-3), (result.llh, REFERENCE_LLH[name])
    assert result.n_measurements == len(problem.petab_problem.measurement_df)
    assert np.all(np.isfinite(result.simulation))


def _central_differences(problem, theta: np.ndarray, rel: float = 1e-5) -> np.ndarray:
    fd = np.zeros_like(theta)
    for i in range(len(theta)):
        h = rel * abs(theta[i])
        up, down = theta.copy(), theta.copy()
        up[i] += h
        down[i] -= h
        fd[i] = (problem.likelihood(up).llh - problem.likelihood(down).llh) / (2 * h)
    return fd


@pytest.mark.parametrize("name", ["Boehm_JProteomeRes2014", "Bruno_JExpBot2016"])
def test_gradient_from_sensitivities_matches_finite_differences(name: str) -> None:
    # Bruno: estimated initial states (the shifted states' sensitivities start at dx0/dθ)
    problem = import_problem(_yaml(name))
    theta = problem.nominal
    grad = problem.likelihood(theta, gradient=True).gradient
    fd = _central_differences(problem, theta)
    assert grad is not None
    scale = np.max(np.abs(fd))
    np.testing.assert_allclose(grad, fd, rtol=1e-3, atol=1e-4 * scale)


def test_cli_llh_json_contract(capsys: pytest.CaptureFixture[str]) -> None:
    from service.cli import main

    code = main(["petab", "llh", str(_yaml("Boehm_JProteomeRes2014")), "--repeat", "1", "--json"])
    assert code == 0
    data = json.loads(capsys.readouterr().out)
    assert set(data) == {
        "llh", "chi2", "n_measurements", "simulation_seconds", "sensitivity_seconds", "compile_seconds",
    }
    assert math.isclose(data["llh"], REFERENCE_LLH["Boehm_JProteomeRes2014"], rel_tol=1e-3, abs_tol=1e-3)
    assert data["n_measurements"] == 48
    assert all(data[k] > 0 for k in ("simulation_seconds", "sensitivity_seconds", "compile_seconds"))


def test_cli_parameters_file_moves_the_llh(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from service.cli import main

    problem = import_problem(_yaml("Boehm_JProteomeRes2014"))
    theta = problem.nominal.copy()
    theta[problem.parameter_ids.index("k_phos")] *= 1.5
    expected = problem.likelihood(theta).llh
    f = tmp_path / "p.json"
    f.write_text(json.dumps({"k_phos": float(theta[problem.parameter_ids.index("k_phos")])}))
    assert main(["petab", "llh", str(_yaml("Boehm_JProteomeRes2014")), "--parameters", str(f), "--repeat", "1",
                 "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert math.isclose(data["llh"], expected, rel_tol=1e-9)
    assert data["llh"] < REFERENCE_LLH["Boehm_JProteomeRes2014"] - 1.0

    f.write_text(json.dumps({"not_a_parameter": 1.0}))
    assert main(["petab", "llh", str(_yaml("Boehm_JProteomeRes2014")), "--parameters", str(f), "--json"]) == 2
    err = json.loads(capsys.readouterr().out)["error"]
    assert err["field"] == "parameters.not_a_parameter"


@pytest.mark.slow
def test_multistart_fit_of_boehm_reaches_the_published_optimum() -> None:
    from igbt_core.petab.fit import multistart

    problem = import_problem(_yaml("Boehm_JProteomeRes2014"))
    result = multistart(problem, 10, np.random.default_rng(0))
    # −llh within 1e-3 of the published optimum (the nominal values), from starts in the prior box
    assert abs(result.best.nllh - (-REFERENCE_LLH["Boehm_JProteomeRes2014"])) < 1e-3, result.best.nllh
    assert np.all(result.best.theta >= problem.lower) and np.all(result.best.theta <= problem.upper)
    starts = np.array([r.start for r in result.runs])
    assert np.all(starts >= problem.lower) and np.all(starts <= problem.upper)
    assert len({tuple(s) for s in starts}) == 10
    assert result.seconds > 0

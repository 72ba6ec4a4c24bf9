"""The PEtab semantic test suite (petabtests 0.0.1, cases v1.0.0/sbml, copied into petab_cases/):
every case igbt supports reproduces its solution within the case's own tolerances (llh, chi2 and
the simulated value of every measurement); the cases it does not support are refused with an
error naming the table row at fault. Plus refusals of SBML elements and table entries that igbt
does not import."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml

from igbt_core.petab import PetabImportError, import_problem

CASES = Path(__file__).parent / "petab_cases" / "v1.0.0" / "sbml"
#: cases that need pre-equilibration (a steady state before the experiment), which igbt refuses
REFUSED = {c: "uses pre-equilibration" for c in ("0009", "0010", "0017", "0018")}
CASE_IDS = sorted(d.name for d in CASES.iterdir() if d.is_dir())


def test_the_suite_is_complete() -> None:
    found = list(CASE_IDS)
    assert found == [f"{i:04d}" for i in range(1, 19)]


@pytest.mark.parametrize("case", [c for c in CASE_IDS if c not in REFUSED])
def test_supported_case_reproduces_its_solution(case: str) -> None:
    d = CASES / case
    solution = yaml.safe_load((d / f"_{case}_solution.yaml").read_text())
    result = import_problem(d / f"_{case}.yaml").likelihood()
    assert abs(result.llh - solution["llh"]) < solution["tol_llh"], (result.llh, solution["llh"])
    assert abs(result.chi2 - solution["chi2"]) < solution["tol_chi2"], (result.chi2, solution["chi2"])
    expected = pd.concat([pd.read_csv(d / f, sep="\t") for f in solution["simulation_files"]])
    measured = pd.read_csv(d / "_measurements.tsv", sep="\t")
    # the simulation table lists the measurement rows in the same order
    assert np.allclose(expected["measurement"] if "measurement" in expected else measured["measurement"],
                       measured["measurement"])
    tol = solution["tol_simulations"]
    np.testing.assert_allclose(result.simulation, expected["simulation"].to_numpy(), rtol=tol, atol=tol)


@pytest.mark.parametrize("case", sorted(REFUSED))
def test_unsupported_case_is_refused_naming_the_row(case: str) -> None:
    with pytest.raises(PetabImportError, match=REFUSED[case]) as info:
        import_problem(CASES / case / f"_{case}.yaml")
    assert info.value.field == "measurement_table[0]"


def _copy(case: str, tmp_path: Path) -> Path:
    shutil.copytree(CASES / case, tmp_path / case)
    return tmp_path / case


def _add_to_model(path: Path, xml: str, before: str = "</model>") -> None:
    text = path.read_text()
    assert before in text
    path.write_text(text.replace(before, xml + before, 1))


def test_an_event_is_refused(tmp_path: Path) -> None:
    d = _copy("0001", tmp_path)
    _add_to_model(d / "_model.xml", """
      <listOfEvents><event id="e1" useValuesFromTriggerTime="true"><trigger>
        <math xmlns="http://www.w3.org/1998/Math/MathML"><apply><gt/><csymbol encoding="text"
          definitionURL="http://www.sbml.org/sbml/symbols/time">t</csymbol><cn>5</cn></apply></math></trigger>
        <listOfEventAssignments><eventAssignment variable="A"><math xmlns="http://www.w3.org/1998/Math/MathML">
          <cn>1</cn></math></eventAssignment></listOfEventAssignments></event></listOfEvents>
    """)
    with pytest.raises(PetabImportError, match="event") as info:
        import_problem(d / "_0001.yaml")
    assert info.value.field == "event"


def test_a_piecewise_kinetic_law_is_refused_naming_the_reaction(tmp_path: Path) -> None:
    d = _copy("0001", tmp_path)
    model = d / "_model.xml"
    text = model.read_text()
    start = text.index("<kineticLaw>")
    end = text.index("</kineticLaw>") + len("</kineticLaw>")
    law = """<kineticLaw><math xmlns="http://www.w3.org/1998/Math/MathML"><piecewise><piece><cn>1</cn>
      <apply><gt/><ci>A</ci><cn>0.5</cn></apply></piece><otherwise><cn>0</cn></otherwise></piecewise></math>
      </kineticLaw>"""
    model.write_text(text[:start] + law + text[end:])
    with pytest.raises(PetabImportError, match="Piecewise") as info:
        import_problem(d / "_0001.yaml")
    assert info.value.field.startswith("reaction[") and info.value.field.endswith("].kineticLaw")


def test_laplace_noise_is_refused_naming_the_observable(tmp_path: Path) -> None:
    d = _copy("0001", tmp_path)
    obs = pd.read_csv(d / "_observables.tsv", sep="\t")
    obs["noiseDistribution"] = "laplace"
    obs.to_csv(d / "_observables.tsv", sep="\t", index=False)
    with pytest.raises(PetabImportError, match="laplace") as info:
        import_problem(d / "_0001.yaml")
    assert info.value.field == f"observable_table[{obs['observableId'][0]}]"


def test_steady_state_measurements_are_refused(tmp_path: Path) -> None:
    d = _copy("0001", tmp_path)
    meas = pd.read_csv(d / "_measurements.tsv", sep="\t")
    meas["time"] = meas["time"].astype(float)
    meas.loc[0, "time"] = np.inf
    meas.to_csv(d / "_measurements.tsv", sep="\t", index=False)
    with pytest.raises(PetabImportError, match="steady-state"):
        import_problem(d / "_0001.yaml")


def test_time_in_an_observable_formula_is_the_measurement_time(tmp_path: Path) -> None:
    d = _copy("0001", tmp_path)
    obs = pd.read_csv(d / "_observables.tsv", sep="\t")
    obs["observableFormula"] = "time * 2"
    obs.to_csv(d / "_observables.tsv", sep="\t", index=False)
    meas = pd.read_csv(d / "_measurements.tsv", sep="\t")
    result = import_problem(d / "_0001.yaml").likelihood()
    np.testing.assert_allclose(result.simulation, 2 * meas["time"].to_numpy(dtype=float), rtol=1e-9, atol=1e-9)

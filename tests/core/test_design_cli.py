"""``igbt design DIR``: the offline command, called through its own argparse parser."""

import argparse
import json

import pytest

from igbt_core.study.dataset import case_study_dataset, save_dataset
from service.design_cli import add_parser, run


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    ds = case_study_dataset()
    return str(save_dataset(tmp_path_factory.mktemp("cs"), ds.experiments, ds.measurements))


def _run(capsys, *argv):
    parser = argparse.ArgumentParser()
    add_parser(parser.add_subparsers())
    args = parser.parse_args(["design", *argv])
    code = run(args)
    out = capsys.readouterr()
    return code, json.loads(out.out) if out.out.strip() else None, out.err


@pytest.mark.parametrize(
    ("extra", "field"),
    [
        (["--rival", "nonsense:r_X"], "rival"),
        (["--rival", "haldane"], "rival"),
        (["--initial", "c_S=50:60", "--bound", "c_S=0:40"], "constraints.bounds.c_S"),
        (["--t-end", "-1"], "t_end"),
        (["--samples", "40", "--min-spacing", "5", "--t-end", "96"], "sampling.count"),
        (["--input", "u_X=0:1"], "inputs.u_X"),
        (["--initial", "c_S=5"], "initial_state.c_S"),
        (["--baseline", "nope"], "baseline"),
    ],
)
def test_an_impossible_request_names_the_field_before_any_fit(capsys, dataset, extra, field):
    code, data, err = _run(capsys, dataset, "--model", "fedbatch", "--objective", "discrimination", *extra, "--json")
    assert code == 2 and data["error"]["field"] == field and data["error"]["message"]
    assert field in err


@pytest.mark.slow
def test_precision_design_of_the_case_study_is_the_json_contract(capsys, dataset):
    code, data, _ = _run(
        capsys,
        dataset,
        "--model",
        "fedbatch",
        "--objective",
        "precision",
        "--samples",
        "12",
        "--pieces",
        "10",
        "--initial",
        "c_S=5:40",
        "--initial",
        "c_X=0.5:5",
        "--input",
        "u_S=0:0.01",
        "--max-volume",
        "2",
        "--bound",
        "c_S=0:40",
        "--budget",
        "150",
        "--nsim",
        "100",
        "--nref",
        "2",
        "--json",
    )
    assert code == 0
    assert {
        "objective",
        "criterion",
        "design",
        "criterion_value",
        "baseline_value",
        "gain",
        "ci_before",
        "ci_after",
        "text",
        "seconds",
    } <= set(data)
    body = data["design"]
    assert {"id", "role", "initial_state", "inputs", "constants", "t_end", "t_samples"} <= set(body)
    assert body["id"] == "design_1" and body["t_end"] == 96.0  # AV2, the last fit experiment, by default
    assert len(body["inputs"]["u_S"]) == 10 and all(len(t) == 12 for t in body["t_samples"].values())
    assert data["gain"] > 1 and data["objective"] == "precision" and data["criterion"] == "D"
    assert set(data["ci_after"]) == set(data["ci_before"]) == set(data["estimate"]["parameters"])

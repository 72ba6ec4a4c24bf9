"""``igbt bench reproduce``: the packing model of the extrapolation and a tiny real sample."""

from __future__ import annotations

import json

import pytest

from igbt_core.benchmarks.reproduce import bench_reproduce, lpt_makespan


def test_lpt_makespan_on_cases_worked_by_hand() -> None:
    assert lpt_makespan([3.0, 3.0, 2.0, 2.0, 2.0], 2) == 7.0  # LPT: {3,2,2} and {3,2}
    assert lpt_makespan([1.0] * 10, 2) == 5.0
    assert lpt_makespan([5.0, 1.0, 1.0], 3) == 5.0
    assert lpt_makespan([], 2) == 0.0
    with pytest.raises(ValueError):
        lpt_makespan([1.0], 0)


@pytest.mark.slow
def test_a_one_run_sample_of_m1_reports_the_contract_and_its_baseline() -> None:
    d = bench_reproduce(runs=1, workers=1, methods=("M1",))
    json.dumps(d)
    assert {"tasks", "wall_seconds", "cpu_seconds", "extrapolated_grid_wall_seconds"} <= set(d)
    assert d["tasks"] == 3 and d["baseline"]["tasks"] == 3  # M1 at N_ref = 5, 10, 20
    assert d["cpu_seconds"] > 0 and d["wall_seconds"] > 0
    per = {s["setting"]: s for s in d["current"]["per_setting"]}
    assert set(per) == {"n_ref=5", "n_ref=10", "n_ref=20"}
    # 100 runs of each setting on the cores, at least the CPU time over the cores
    assert d["extrapolated_grid_wall_seconds"] >= d["current"]["extrapolated_grid_cpu_seconds"] / d["cores"]
    same = d["same_results"]["M1"]
    assert same["tasks"] == 3 and abs(same["objective_relative_difference_max"]) < 1e-6
    assert same["success_current"] == same["success_baseline"] == 1.0


@pytest.mark.parametrize(("argv", "field"), [(["--runs", "0"], "runs"), (["--runs", "101"], "runs"),
                                             (["--workers", "0"], "workers")])
def test_the_cli_refuses_absurd_sizes_naming_the_option(argv: list[str], field: str,
                                                        capsys: pytest.CaptureFixture[str]) -> None:
    from service.cli import main

    assert main(["bench", "reproduce", *argv, "--json"]) == 2
    err = json.loads(capsys.readouterr().out)["error"]
    assert err["field"] == field and "between" in err["message"]

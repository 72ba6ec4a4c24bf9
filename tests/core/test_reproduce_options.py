"""The study's options and stages without running identifications."""

from __future__ import annotations

import pytest

from igbt_core.estimation.methods import preset
from igbt_core.study.reproduce import ReproduceOptions, build_tasks, plan_tasks
from igbt_core.study.reproduce_tasks import ContextSpec, TaskItem, setting_order, setting_value


def test_options_normalise_method_names_and_budgets() -> None:
    opts = ReproduceOptions(methods=("m2", "M6"), budgets=[150.0, 300])  # type: ignore[list-item]
    assert opts.methods == ("M2", "M6") and opts.budgets == (150, 300)
    assert opts.heads == {"M2": "n_pop=50,n_gen=20", "M6": "n_sim=500"}


def test_options_reject_an_unknown_method() -> None:
    with pytest.raises(ValueError):
        ReproduceOptions(methods=("M9",))


def test_plan_tasks_is_build_tasks_of_the_options() -> None:
    opts = ReproduceOptions(methods=("M1", "M5"), runs=2, seed0=3, budgets=(300,), headline={"M5": {"n_sim": 100}})
    expected = build_tasks(("M1", "M5"), runs=2, seed0=3, budgets=(300,), headline={"M5": {"n_sim": 100}})
    assert plan_tasks(opts) == expected
    assert ReproduceOptions(methods=("M1",)).heads == {"M1": "n_ref=10"}


def test_setting_labels_sort_numerically_and_read_back() -> None:
    labels = ["n_ref=10", "n_ref=5", "n_ref=20"]
    assert sorted(labels, key=setting_order) == ["n_ref=5", "n_ref=10", "n_ref=20"]
    assert setting_value("n_pop=50,n_gen=20", "n_gen") == 20 and setting_value("budget=150", "n_sim") is None


def test_a_task_item_carries_its_worker_context_and_pickles() -> None:
    import pickle

    task = build_tasks(("M1",), runs=1, grid=False, matched_budget=False)[0]
    item = TaskItem(ContextSpec("table3", (1.0, 2.0), (0,), 3.5), task)
    assert pickle.loads(pickle.dumps(item)) == item and item.threads == 1


def test_solver_overrides_keep_the_task_keys_and_are_validated() -> None:
    plain = build_tasks(("M1", "M4"), runs=2)
    jac = build_tasks(("M1", "M4"), runs=2, solver={"x_scale": "jac"})
    assert [t.key for t in jac] == [t.key for t in plain]
    assert {t.config.x_scale for t in plain} == {1.0} and {t.config.x_scale for t in jac} == {"jac"}
    assert plan_tasks(ReproduceOptions(methods=("M1",), runs=1, solver={"x_scale": "jac"}))[0].config.x_scale == "jac"
    with pytest.raises(ValueError, match="x_scale"):
        ReproduceOptions(solver={"x_scale": -1.0})
    with pytest.raises(ValueError, match="order"):
        ReproduceOptions(order="random")


def test_longest_first_puts_the_costliest_settings_first_and_keeps_every_task() -> None:
    from igbt_core.study.reproduce_tasks import expected_cost, longest_first

    tasks = build_tasks(runs=2, matched_budget=False)
    ordered = longest_first(tasks)
    assert sorted(t.key for t in ordered) == sorted(t.key for t in tasks)
    costs = [expected_cost(t.config) for t in ordered]
    assert costs == sorted(costs, reverse=True)
    # M1 at N_ref = 20 (20 gradient runs) before M2's smallest GA (200 state-only evaluations)
    assert ordered[0].setting == "n_ref=20" and costs[0] == expected_cost(preset("M1", n_ref=20))
    assert ordered[-1].method == "M2" and ordered[-1].setting == "n_pop=20,n_gen=10"

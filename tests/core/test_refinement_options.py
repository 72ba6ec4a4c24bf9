"""The local solver's options of issue 15: TRF variable scaling and Jacobian reuse reach the same Φ."""

from __future__ import annotations

import numpy as np
import pytest

from igbt_core.estimation.methods import preset
from igbt_core.estimation.refinement import Tracker, lhs_starts, local_refine
from igbt_core.study.pseudo_true import case_study_problem


@pytest.fixture(scope="module")
def problem():  # type: ignore[no-untyped-def]
    return case_study_problem("noisy")


def test_scaling_and_jacobian_reuse_converge_to_the_same_optimum(problem) -> None:  # type: ignore[no-untyped-def]
    lo, hi = problem.log10_bounds()
    for x0 in lhs_starts(2, lo, hi, np.random.default_rng(0)):
        runs = {}
        for name, kw in {"jac": {"x_scale": "jac"}, "unit": {"x_scale": 1.0},
                         "reuse": {"x_scale": 1.0, "jacobian_every": 3}}.items():
            before = problem.counter.copy()
            run = local_refine(problem, x0, lo, hi, Tracker(), max_nfev=400, **kw)
            sens = problem.counter.sensitivity_sims - before.sensitivity_sims
            state = problem.counter.state_sims - before.state_sims
            runs[name] = (run, sens, state)
        phi = {k: r.phi for k, (r, _, _) in runs.items()}
        assert abs(phi["unit"] - phi["jac"]) <= 1e-7 * phi["jac"], phi
        assert abs(phi["reuse"] - phi["jac"]) <= 1e-7 * phi["jac"], phi
        # without reuse one sensitivity simulation per evaluation; with it most evaluations are state-only
        assert runs["unit"][1] == runs["unit"][0].n_eval and runs["unit"][2] == 0
        reuse, sens, state = runs["reuse"]
        assert sens + state >= reuse.n_eval and sens < reuse.n_eval / 2


def test_method_config_refuses_bad_solver_options() -> None:
    assert preset("M1").x_scale == 1.0 and preset("M1").jacobian_every == 1
    with pytest.raises(ValueError, match="x_scale"):
        preset("M1", x_scale="auto")
    with pytest.raises(ValueError, match="jacobian_every"):
        preset("M1", jacobian_every=0)

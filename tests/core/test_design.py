"""Experiment design: criteria against analytic references, FIM against finite differences, the
optimiser against its baseline, bad requests and infeasible candidates, reproducibility.

Toy models keep these fast: ``linear`` has ``y(t) = a·∫u dt + b`` (linear in its parameters),
``blowup`` has ``x' = k·x²`` (finite-time blow-up for large k).
"""

import json
import math

import numpy as np
import pytest
from design_models import NOISE, SIGMA, drift_model, linear_model

from igbt_core.design import (
    DESIGN_STATUS,
    Baseline,
    Constraints,
    DesignError,
    DesignPoint,
    DesignSpace,
    DiscriminationObjective,
    InputRange,
    OptimiserSettings,
    PrecisionObjective,
    Rival,
    SamplingPlan,
    design_experiment,
    evaluate_designs,
    information_value,
    separation,
)
from igbt_core.design.errors import OK, SIMULATION_FAILED, VOLUME_EXCEEDED
from igbt_core.estimation.noise import NoiseModel
from igbt_core.models import ModelSpec, Parameter, State, fedbatch
from igbt_core.simulate import Experiment, SimOptions, simulate
from igbt_core.study.casestudy import case_study


def blowup_model() -> ModelSpec:
    return ModelSpec(
        name="blowup",
        states=(State("x"),),
        parameters=(Parameter("k", 1e-3, 10.0),),
        derivatives={"x": "k*x**2"},
        outputs={"y": "x"},
    ).validate()


def _template(t_end=10.0):
    return Experiment("next", {"s": 0.0, "V": 1.0}, t_end)


def _space(pieces=4, count=4, spacing=0.5, t_end=10.0, **kw):
    return DesignSpace(
        _template(t_end),
        t_end,
        SamplingPlan(("y",), count, spacing),
        pieces=pieces,
        inputs=(InputRange("u", 0.0, 1.0),) if pieces else (),
        **kw,
    )


def _precision(model, x, fim=None, criterion="D", parameters=()):
    p = len(x)
    lo, hi = np.log10(model.lower_bounds), np.log10(model.upper_bounds)
    F = np.zeros((1, p, p)) if fim is None else np.asarray(fim)[None]
    return PrecisionObjective(
        model, np.asarray(x, float), np.asarray(x, float)[None], F, NOISE, lo, hi, criterion, tuple(parameters)
    )


def _linear_point(times, level=0.5, t_end=10.0):
    exp = Experiment("next", {"s": 0.0, "V": 1.0}, t_end, inputs={"u": [[0.0, t_end, level]]})
    return DesignPoint(exp, {"y": tuple(times)})


# --------------------------------------------------------------------------------------------- criteria


def test_d_criterion_of_a_linear_model_equals_the_analytic_determinant():
    """F in log10θ = D XᵀX D/σ² with X = [∂y/∂a, ∂y/∂b] = [u·t, 1], D = diag(θ ln 10)."""
    theta = np.array([2.0, 0.5])
    obj = _precision(linear_model(), np.log10(theta))
    times = np.array([1.0, 3.0, 6.0, 10.0])
    level = 0.5
    X = np.column_stack([level * times, np.ones_like(times)])
    Dm = np.diag(theta * math.log(10.0))
    F = Dm @ (X.T @ X / SIGMA**2) @ Dm
    assert obj.evaluate_point(_linear_point(times, level)) == pytest.approx(math.log10(np.linalg.det(F)), rel=1e-6)
    assert information_value(F, "A") == pytest.approx(np.trace(np.linalg.inv(F)), rel=1e-9)
    assert information_value(F, "E") == pytest.approx(np.linalg.eigvalsh(F)[0], rel=1e-9)
    # Ds for a: −log10 of the (a, a) entry of F⁻¹, i.e. log10 of the Schur complement F_aa − F_ab²/F_bb
    schur = F[0, 0] - F[0, 1] ** 2 / F[1, 1]
    assert information_value(F, "Ds", (0,)) == pytest.approx(math.log10(schur), rel=1e-9)


def test_fim_from_sensitivities_matches_finite_differences():
    model = fedbatch()
    x = np.log10(case_study().plant_params)
    obj = _precision(model, x)
    obj = PrecisionObjective(model, x, x[None], np.zeros((1, 8, 8)), NoiseModel.case_study(), obj.lower, obj.upper)
    exp = Experiment(
        "F",
        {"c_S": 20.0, "c_X": 2.0, "c_P": 0.0, "V": 1.0},
        48.0,
        inputs={"u_S": [[10.0, 40.0, 0.004]]},
        constants={"c_S_in": 200.0},
    )
    times = (6.0, 12.0, 24.0, 36.0, 48.0)
    point = DesignPoint(exp, {"c_S": times, "c_X": times, "c_P": times})
    F = obj.design_information(point, x[None])[0]
    tight = SimOptions(rtol=1e-10, atol=1e-12)
    y0 = simulate(model, 10**x, [exp.with_t_out(times)], options=tight).y[0, 0]
    sd = np.column_stack([NoiseModel.case_study().sigma(o, y0[:, k]) for k, o in enumerate(("c_S", "c_X", "c_P"))])
    h, cols = 1e-5, []
    for j in range(8):
        e = np.zeros(8)
        e[j] = h
        yp = simulate(model, 10 ** (x + e), [exp.with_t_out(times)], options=tight).y[0, 0]
        ym = simulate(model, 10 ** (x - e), [exp.with_t_out(times)], options=tight).y[0, 0]
        cols.append(((yp - ym) / (2 * h) / sd).ravel())
    J = np.column_stack(cols)
    F_fd = J.T @ J
    scale = np.sqrt(np.outer(np.diag(F_fd), np.diag(F_fd)))
    assert np.max(np.abs(F - F_fd) / scale) < 1e-4


def test_discrimination_criterion_is_zero_for_identical_rivals_and_grows_with_separation():
    model = linear_model()
    C = np.diag([0.01, 0.01])
    x = np.log10([2.0, 0.5])

    def T(shift):
        r1 = Rival("one", model, x, C, 10.0, 20)
        r2 = Rival("two", model, x + np.array([0.0, shift]), C, 10.0, 20)
        return DiscriminationObjective((r1, r2), NOISE).evaluate_point(_linear_point([1.0, 4.0, 8.0]))

    assert T(0.0) == 0.0
    values = [T(s) for s in (0.01, 0.03, 0.1, 0.3)]
    assert all(a < b for a, b in zip(values, values[1:], strict=False))
    # without prediction uncertainty the criterion is Σ d²/(2σ²)
    d = np.array([1.0, -2.0, 0.5])
    assert separation(d, np.full(3, SIGMA**2), np.zeros((3, 3)), np.zeros((3, 3))) == pytest.approx(
        np.sum(d**2) / (2 * SIGMA**2)
    )
    # prediction uncertainty can only lower it
    S = 0.01 * np.ones((3, 3))
    assert separation(d, np.full(3, SIGMA**2), S, S) < np.sum(d**2) / (2 * SIGMA**2)


# --------------------------------------------------------------------------------------------- space


def test_vector_and_experiment_map_both_ways():
    space = _space(pieces=4, initial={"s": (0.0, 2.0)})
    z = np.array([0.1, 0.2, 0.3, 0.4, 1.5])
    exp = space.decode(z)
    assert exp.inputs["u"] == [[0.0, 2.5, 0.1], [2.5, 5.0, 0.2], [5.0, 7.5, 0.3], [7.5, 10.0, 0.4]]
    assert exp.initial_state == {"s": 1.5, "V": 1.0} and exp.t_end == 10.0
    np.testing.assert_allclose(space.encode(exp), z)
    assert space.names == ("inputs.u[0]", "inputs.u[1]", "inputs.u[2]", "inputs.u[3]", "initial_state.s")
    np.testing.assert_allclose(space.input_totals(z)["u"], [2.5])


def test_a_redesign_keeps_the_past_and_designs_only_after_the_latest_measurement():
    run = Experiment("F1", {"s": 0.0, "V": 1.0}, 10.0, inputs={"u": [[0.0, 3.0, 0.2], [3.0, 10.0, 0.6]]})
    space = DesignSpace(run, 10.0, SamplingPlan(("y",), 3), pieces=2, inputs=(InputRange("u", 0.0, 1.0),),
                        t_free=4.0)
    exp = space.decode(np.array([0.1, 0.9]))
    assert exp.inputs["u"] == [[0.0, 3.0, 0.2], [3.0, 4.0, 0.6], [4.0, 7.0, 0.1], [7.0, 10.0, 0.9]]
    np.testing.assert_allclose(space.input_totals(np.array([0.1, 0.9]))["u"], [0.6 + 0.6 + 0.3 + 2.7])
    assert space.window == (4.0, 10.0) and space.candidate_times.min() > 4.0
    assert min(space.uniform_samples()["y"]) > 4.0
    with pytest.raises(DesignError) as info:  # a horizon not after the latest measurement
        DesignSpace(run, 10.0, SamplingPlan(("y",), 3), pieces=2, inputs=(InputRange("u", 0.0, 1.0),), t_free=10.0)
    assert info.value.field == "t_end"
    with pytest.raises(DesignError) as info:  # no samples in the past
        DesignSpace(run, 10.0, SamplingPlan(("y",), 3, window=(2.0, 10.0)), pieces=2,
                    inputs=(InputRange("u", 0.0, 1.0),), t_free=4.0)
    assert info.value.field == "sampling.window"


@pytest.mark.parametrize(
    ("make", "field"),
    [
        (lambda: DesignSpace(_template(), 0.0, SamplingPlan(("y",), 3)), "t_end"),  # a horizon in the past
        (lambda: _space(count=30, spacing=1.0), "sampling.count"),
        (lambda: _space(initial={"s": (2.0, 1.0)}), "initial_state.s"),
        (lambda: DesignSpace(_template(), 10.0, SamplingPlan(("y",), 3), pieces=2), "inputs"),
    ],
)
def test_an_impossible_design_space_names_the_field(make, field):
    with pytest.raises(DesignError) as exc:
        make()
    assert exc.value.field == field and exc.value.message


@pytest.mark.parametrize(
    ("constraints", "space_kw", "field"),
    [
        (Constraints(max_volume=0.5), {}, "constraints.max_volume"),
        (Constraints(bounds={"s": (5.0, 9.0)}), {"initial": {"s": (0.0, 1.0)}}, "constraints.bounds.s"),
        (Constraints(bounds={"nope": (0.0, 1.0)}), {}, "constraints.bounds.nope"),
        (Constraints(total_input={"u": -1.0}), {}, "constraints.total_input.u"),
        (Constraints(horizon=5.0), {}, "t_end"),
    ],
)
def test_an_impossible_constraint_gives_a_clear_error_naming_the_field(constraints, space_kw, field):
    obj = _precision(linear_model(), np.log10([2.0, 0.5]))
    with pytest.raises(DesignError) as exc:
        design_experiment(
            obj, _space(**space_kw), constraints, rng=np.random.default_rng(0), settings=OptimiserSettings(budget=20)
        )
    assert exc.value.field == field


def test_an_unknown_input_of_the_model_names_the_field():
    space = DesignSpace(_template(), 10.0, SamplingPlan(("y",), 3), pieces=2, inputs=(InputRange("u_X", 0, 1),))
    with pytest.raises(DesignError) as exc:
        space.check(linear_model())
    assert exc.value.field == "inputs.u_X"


# --------------------------------------------------------------------------------------------- candidates


def test_an_infeasible_candidate_is_a_status_not_an_exception():
    obj = _precision(linear_model(), np.log10([2.0, 0.5]))
    space = _space(pieces=2)
    ev = evaluate_designs(obj, space, Constraints(max_volume=5.0), np.array([[0.1, 0.1], [1.0, 1.0]]))
    assert ev.status.tolist() == [OK, VOLUME_EXCEEDED]  # V(10) = 1 + 10·u
    assert np.isfinite(ev.value[0]) and np.isnan(ev.value[1]) and ev.violation[1] == pytest.approx((11 - 5) / 5)
    assert DESIGN_STATUS[VOLUME_EXCEEDED].startswith("the volume")

    blow = blowup_model()
    lo, hi = np.log10(blow.lower_bounds), np.log10(blow.upper_bounds)
    obj2 = PrecisionObjective(
        blow, np.array([0.0]), np.zeros((1, 1)), np.zeros((1, 1, 1)), NoiseModel(a={"y": 0.0}, b={"y": 0.1}), lo, hi
    )
    grid = DesignSpace(Experiment("b", {"x": 1.0}, 2.0), 2.0, SamplingPlan(("y",), 3), initial={"x": (0.01, 1.0)})
    ev2 = evaluate_designs(obj2, grid, Constraints(), np.array([[0.01], [1.0]]))  # k = 1: blow-up at t = 1/x0
    assert ev2.status.tolist() == [OK, SIMULATION_FAILED]


def test_sampling_times_respect_count_spacing_and_window():
    obj = _precision(linear_model(), np.log10([2.0, 0.5]))
    space = DesignSpace(
        _template(),
        10.0,
        SamplingPlan(("y",), 5, 1.5, window=(2.0, 9.0)),
        pieces=2,
        inputs=(InputRange("u", 0.0, 1.0),),
    )
    ev = evaluate_designs(obj, space, Constraints(), np.array([[0.3, 0.7]]), polish=3)
    t = np.array(ev.t_samples[0]["y"])
    assert t.size == 5 and t.min() >= 2.0 and t.max() <= 9.0 and np.all(np.diff(t) >= 1.5 - 1e-9)


# --------------------------------------------------------------------------------------------- optimisation


def _optimised(seed, budget=120):
    obj = _precision(linear_model(), np.log10([2.0, 0.5]), fim=np.diag([1.0, 1.0]))
    space = _space(pieces=3, count=4, spacing=0.5)
    base = Baseline("a constant half feed, evenly sampled", _linear_point([2.5, 5.0, 7.5, 10.0]))
    return design_experiment(
        obj,
        space,
        Constraints(max_volume=8.0),
        rng=np.random.default_rng(seed),
        baseline=base,
        settings=OptimiserSettings(budget=budget),
        seed=seed,
    )


def test_an_optimised_design_beats_its_baseline():
    res = _optimised(1)
    assert res.gain > 1.5 and res.criterion_value > res.baseline_value
    body = res.design.body()
    assert {"id", "role", "initial_state", "inputs", "constants", "t_end", "t_samples"} <= set(body)
    total = sum((b - a) * v for a, b, v in body["inputs"]["u"])
    assert 1.0 + total <= 8.0 + 1e-9  # the volume constraint holds
    # D-optimal for a line: samples at the extremes of ∫u (early, and at the end)
    assert max(body["t_samples"]["y"]) == pytest.approx(10.0)
    ci = {c.name: c for c in res.precision.ci_after}
    before = {c.name: c for c in res.precision.ci_before}
    assert all(ci[n].rse < before[n].rse for n in ci)
    json.dumps(res.to_json())
    assert res.to_json()["ci_after"]["a"]["rse"] == pytest.approx(ci["a"].rse)


def test_results_are_reproducible_with_the_same_seed():
    a, b = _optimised(7, budget=80).to_json(), _optimised(7, budget=80).to_json()
    a.pop("seconds")
    b.pop("seconds")
    assert a == b


# --------------------------------------------------------------------------------------------- agreement gap




def _fitted(model, problem_data, x0):
    from igbt_core.estimation.problem import Problem
    from igbt_core.estimation.refinement import Tracker, local_refine

    problem = Problem(model, *problem_data)
    lo, hi = problem.log10_bounds()
    run = local_refine(problem, np.log10(x0), lo, hi, Tracker(), max_nfev=200, tol=1e-14)
    return problem, np.asarray(run.x)


def test_the_agreement_gap_of_linear_rivals_equals_the_linearised_expected_delta_phi():
    """For models linear in θ the joint refit is a quadratic problem: Δ = dᵀ(Σ + S_i + S_j)⁻¹d exactly."""
    from igbt_core.design import expected_delta_phi
    from igbt_core.design.agreement import agreement_gap
    from igbt_core.estimation.problem import Measurement
    from igbt_core.identifiability.practical import covariance, fisher_information

    rng = np.random.default_rng(3)
    exp = Experiment("E1", {"s": 0.0, "V": 1.0}, 10.0, inputs={"u": [[0.0, 4.0, 1.0], [4.0, 10.0, 0.2]]})
    times = np.arange(1.0, 10.01, 1.0)
    truth = 2.0 * np.minimum(times, 4.0) + 0.4 * np.maximum(times - 4.0, 0.0) + 0.5 + 0.05 * times
    meas = [Measurement("E1", float(t), "y", float(v + SIGMA * rng.standard_normal())) for t, v in zip(times, truth)]
    data = ([exp], meas, NOISE)
    p_i, x_i = _fitted(linear_model(), data, [2.0, 0.5])
    p_j, x_j = _fitted(drift_model(), data, [2.0, 0.5, 0.05])
    point = _linear_point([2.0, 6.0, 10.0], level=0.8)
    gap = agreement_gap(p_i, x_i, p_j, x_j, point, NOISE, max_nfev=200)

    y, S = [], []
    for prob, x in ((p_i, x_i), (p_j, x_j)):
        sens = simulate(prob.model, 10**x, [point.experiment.with_t_out([2.0, 6.0, 10.0])], sensitivities=True)
        y.append(sens.y[0, 0, :, 0])
        G = sens.dy_log10()[0, 0, :, 0, :]
        S.append(G @ covariance(fisher_information(prob.residuals_and_jacobian(x)[1])) @ G.T)
    lin = expected_delta_phi(y[0] - y[1], np.full(3, SIGMA**2), S[0], S[1])
    assert lin > 1.0  # the design separates them
    assert gap == pytest.approx(lin, rel=1e-3)


def test_the_offline_loop_runs_the_plant_refits_both_rivals_and_ranks_by_bic():
    from igbt_core.design import rival
    from igbt_core.design.loop import Plant, run_loop
    from igbt_core.estimation.problem import Measurement, Problem

    rng = np.random.default_rng(4)
    exp = Experiment("E1", {"s": 0.0, "V": 1.0}, 4.0, inputs={"u": [[0.0, 4.0, 1.0]]})
    times = np.arange(0.5, 4.01, 0.5)
    truth = 2.0 * times + 0.5 + 0.05 * times
    meas = [Measurement("E1", float(t), "y", float(v + SIGMA * rng.standard_normal())) for t, v in zip(times, truth)]
    data = Problem(linear_model(), [exp], meas, NOISE)
    rivals = [
        rival("linear", *_fitted(linear_model(), ([exp], meas, NOISE), [2.0, 0.5])),
        rival("drift", *_fitted(drift_model(), ([exp], meas, NOISE), [2.0, 0.5, 0.05])),
    ]
    plant = Plant(drift_model(), np.array([2.0, 0.5, 0.05]), NOISE)
    # a long unfed experiment: only the drift moves y, so the loop settles it in one round
    long = DesignPoint(Experiment("long", {"s": 0.0, "V": 1.0}, 60.0), {"y": tuple(np.linspace(5.0, 60.0, 12))})
    out = run_loop(rivals, data, plant, "drift", lambda current, rnd: long, seed=11)
    assert out.correct and out.rounds == 1 and out.ranking == ("drift", "linear")
    assert out.margin >= 10 and out.delta_bic[0] == pytest.approx(out.margin)


def test_the_robust_precision_criterion_averages_over_parameter_samples():
    from igbt_core.design import precision_objective
    from igbt_core.estimation.problem import Measurement

    rng = np.random.default_rng(5)
    exp = Experiment("E1", {"s": 0.0, "V": 1.0}, 4.0, inputs={"u": [[0.0, 4.0, 1.0]]})
    meas = [Measurement("E1", float(t), "y", float(2.0 * t + 0.5 + SIGMA * rng.standard_normal())) for t in (1, 2, 3)]
    problem, x = _fitted(linear_model(), ([exp], meas, NOISE), [2.0, 0.5])
    with pytest.raises(TypeError):
        precision_objective(problem, x, robust=3)
    obj = precision_objective(problem, x, robust=3, rng=np.random.default_rng(0))
    assert obj.samples.shape == (4, 2) and np.array_equal(obj.samples[0], x)
    point = _linear_point([2.0, 6.0, 10.0])
    F_new = obj.design_information(point, obj.samples)
    manual = np.mean([information_value(obj.fim_existing[k] + F_new[k], "D") for k in range(4)])
    assert obj.evaluate_point(point) == pytest.approx(manual)
    nominal = precision_objective(problem, x).evaluate_point(point)
    assert nominal != pytest.approx(manual)  # the samples move the criterion

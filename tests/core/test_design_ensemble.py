"""The ensemble discrimination criterion (igbt_core.design.ensemble) against independent references.

* members fit the data so far acceptably (Φ recomputed) and reach along a flat ridge;
* for models linear in θ: the default criterion (no linear term) with the gap's analytic minimiser
  among the members *is* the agreement gap, with the estimates alone it is dᵀΣ⁻¹d; with the linear
  term and the estimate alone it is the gap, with members the min over member pairs of
  c_kl + d_klᵀ(Σ + S_i + S_j)⁻¹d_kl (recomputed here from plain simulations), between
  d₀ᵀ(Σ + 2S)⁻¹d₀ and the gap;
* identical rivals give 0; the greedy selection's value equals the value of its design; the same
  seed gives the same members and the same design.
"""

import numpy as np
import pytest
from design_models import NOISE, SIGMA, drift_model, linear_model

from igbt_core.design import (
    Baseline,
    Constraints,
    DesignError,
    DesignPoint,
    DesignSpace,
    DiscriminationObjective,
    InputRange,
    OptimiserSettings,
    SamplingPlan,
    design_experiment,
    evaluate_designs,
    expected_delta_phi,
    rival,
)
from igbt_core.design.agreement import agreement_gap
from igbt_core.design.ensemble import EnsembleSettings, RivalEnsemble, rival_ensemble
from igbt_core.estimation.noise import NoiseModel
from igbt_core.estimation.problem import Measurement, Problem
from igbt_core.estimation.refinement import Tracker, local_refine
from igbt_core.models import ModelSpec, Parameter, State
from igbt_core.simulate import Experiment, simulate


def monod_model() -> ModelSpec:
    """Batch growth x' = μ·s/(s + K)·x, s' = −x'/Y: with s ≫ K throughout, K is practically
    non-identifiable (a flat ridge towards small K)."""
    return ModelSpec(
        name="monod",
        states=(State("m_S"), State("m_X")),
        parameters=(Parameter("mu", 0.01, 5.0), Parameter("K", 1e-4, 10.0), Parameter("Y", 0.05, 5.0)),
        derivatives={"m_X": "mu*m_S/(m_S + K)*m_X", "m_S": "-mu*m_S/(m_S + K)*m_X/Y"},
        outputs={"x": "m_X", "s": "m_S"},
    ).validate()


def _fit(problem: Problem, x0) -> np.ndarray:
    lo, hi = problem.log10_bounds()
    return np.asarray(local_refine(problem, np.log10(x0), lo, hi, Tracker(), max_nfev=200, tol=1e-14).x)


def _linear_rivals() -> tuple[Problem, np.ndarray, Problem, np.ndarray]:
    """The setup of test_design's agreement-gap test: drift data, both rivals fitted."""
    rng = np.random.default_rng(3)
    exp = Experiment("E1", {"s": 0.0, "V": 1.0}, 10.0, inputs={"u": [[0.0, 4.0, 1.0], [4.0, 10.0, 0.2]]})
    times = np.arange(1.0, 10.01, 1.0)
    truth = 2.0 * np.minimum(times, 4.0) + 0.4 * np.maximum(times - 4.0, 0.0) + 0.5 + 0.05 * times
    meas = [Measurement("E1", float(t), "y", float(v + SIGMA * rng.standard_normal())) for t, v in zip(times, truth)]
    p_i = Problem(linear_model(), [exp], meas, NOISE)
    p_j = Problem(drift_model(), [exp], meas, NOISE)
    return p_i, _fit(p_i, [2.0, 0.5]), p_j, _fit(p_j, [2.0, 0.5, 0.05])


def _point(times=(2.0, 6.0, 10.0), level=0.8) -> DesignPoint:
    exp = Experiment("next", {"s": 0.0, "V": 1.0}, 10.0, inputs={"u": [[0.0, 10.0, level]]})
    return DesignPoint(exp, {"y": tuple(times)})


def _objective(settings=None, rng_seed=0, **kw) -> DiscriminationObjective:
    p_i, x_i, p_j, x_j = _linear_rivals()
    obj = DiscriminationObjective((rival("linear", p_i, x_i), rival("drift", p_j, x_j)), NOISE, **kw)
    return obj.with_ensemble(np.random.default_rng(rng_seed), settings) if settings is not None else obj


def _predictions(model, x_log10, point) -> np.ndarray:
    times = sorted(point.t_samples["y"])
    res = simulate(model, 10.0 ** np.atleast_2d(x_log10), [point.experiment.with_t_out(times)])
    return res.y[:, 0, :, 0]


# --------------------------------------------------------------------------------------------- members


def test_members_all_fit_the_data_acceptably_and_reach_along_the_flat_ridge():
    rng = np.random.default_rng(1)
    exp = Experiment("B1", {"m_S": 20.0, "m_X": 0.1}, 6.0)
    times = np.arange(1.0, 6.01, 1.0)
    truth = simulate(monod_model(), np.array([0.5, 0.01, 0.5]), [exp.with_t_out(times)]).trajectory(0, 0)
    noise = NoiseModel(a={"x": 0.05, "s": 0.05}, b={"x": 0.01, "s": 0.05})
    noisy = noise.sample({o: truth[o] for o in ("x", "s")}, rng)
    meas = [Measurement("B1", float(t), o, float(noisy[o][k])) for o in ("x", "s") for k, t in enumerate(times)]
    problem = Problem(monod_model(), [exp], meas, noise)
    x_hat = _fit(problem, [0.5, 0.01, 0.5])
    settings = EnsembleSettings(directions=2, random=2)
    ens = rival_ensemble(problem, x_hat, np.random.default_rng(0), settings)

    assert ens.size >= 4 and np.array_equal(ens.x[0], x_hat) and ens.delta_phi[0] == 0.0
    lo, hi = problem.log10_bounds()
    phi_hat = problem.objective(x_hat)
    for x, dphi in zip(ens.x, ens.delta_phi, strict=True):
        assert np.all(x >= lo - 1e-12) and np.all(x <= hi + 1e-12)
        recomputed = problem.objective(x) - phi_hat
        assert dphi == pytest.approx(max(recomputed, 0.0), abs=1e-6)
        assert recomputed <= settings.accept_for(3) + 1e-9  # inside the joint 95 % likelihood region
    # log10 K moves along its flat ridge much further than the well-determined μ and Y
    spread = np.max(np.abs(ens.x - x_hat), axis=0)
    assert spread[1] >= 1.0 and spread[1] > 5 * max(spread[0], spread[2])


def test_members_need_a_generator_and_the_criterion_needs_the_rivals_problems():
    p_i, x_i, _, _ = _linear_rivals()
    with pytest.raises(TypeError):
        rival_ensemble(p_i, x_i, 0)  # type: ignore[arg-type]
    bare = DiscriminationObjective(
        tuple(rival(label, p_i, x_i) for label in ("a", "b")), NOISE
    )
    stripped = DiscriminationObjective(tuple(type(r)(**{**r.__dict__, "problem": None}) for r in bare.rivals), NOISE)
    with pytest.raises(DesignError) as err:
        stripped.with_ensemble(np.random.default_rng(0))
    assert err.value.field == "rivals"
    with pytest.raises(DesignError):
        EnsembleSettings(tries=0)


# --------------------------------------------------------------------------------------------- linear rivals


def test_with_the_estimate_alone_and_the_linear_term_the_criterion_of_linear_rivals_is_the_gap():
    obj = _objective(EnsembleSettings(directions=0, random=0, linear=True))
    assert obj.criterion == "ensemble" and [e.size for e in obj.ensemble] == [1, 1]
    (a, b), point = obj.rivals, _point()
    gap = agreement_gap(a.problem, a.x_log10, b.problem, b.x_log10, point, NOISE, max_nfev=200)
    assert gap > 1.0  # the design separates them
    assert obj.evaluate_point(point) == pytest.approx(gap, rel=2e-3)


def test_the_criterion_is_the_min_over_member_pairs_and_lies_between_the_bounds_for_linear_rivals():
    obj = _objective(EnsembleSettings(directions=2, random=2, linear=True))
    (a, b), point = obj.rivals, _point()
    ens_a, ens_b = obj.ensemble
    assert ens_a.size >= 3 and ens_b.size >= 3
    # independent reference: plain simulations of every member, S at the estimates' sensitivities
    ya, yb = _predictions(a.model, ens_a.x, point), _predictions(b.model, ens_b.x, point)
    times = sorted(point.t_samples["y"])
    G = [
        simulate(r.model, 10.0 ** r.x_log10, [point.experiment.with_t_out(times)], sensitivities=True).dy_log10()[
            0, 0, :, 0, :
        ]
        for r in (a, b)
    ]
    S_a, S_b = G[0] @ a.covariance @ G[0].T, G[1] @ b.covariance @ G[1].T
    var = np.full(len(times), SIGMA**2)
    reference = min(
        ens_a.delta_phi[k] + ens_b.delta_phi[l] + expected_delta_phi(ya[k] - yb[l], var, S_a, S_b)
        for k in range(ens_a.size)
        for l in range(ens_b.size)
    )
    value = obj.evaluate_point(point)
    assert value == pytest.approx(reference, rel=1e-6)
    d0 = ya[0] - yb[0]
    gap = agreement_gap(a.problem, a.x_log10, b.problem, b.x_log10, point, NOISE, max_nfev=200)
    lower = expected_delta_phi(d0, var, 2 * S_a, 2 * S_b)
    assert lower - 1e-9 <= value <= gap * (1 + 2e-3)


def _joint_minimiser(a, b, point) -> tuple[np.ndarray, np.ndarray]:
    """The agreement gap's minimiser for models linear in θ: one linear least-squares problem."""
    times = sorted(point.t_samples["y"])
    blocks, rhs = [], []
    X = []
    for r in (a, b):
        res, J = r.problem.residuals_and_jacobian(r.x_log10)
        theta = 10.0**r.x_log10
        Xd = -J / (theta * np.log(10.0))  # (∂y/∂θ)/σ on the data
        X.append(Xd)
        rhs.append(res + Xd @ theta)  # y_meas/σ (y = Xθ exactly)
    Z = [
        simulate(r.model, 10.0**r.x_log10, [point.experiment.with_t_out(times)], sensitivities=True).dy[0, 0, :, 0, :]
        / SIGMA
        for r in (a, b)
    ]
    pa, pb = X[0].shape[1], X[1].shape[1]
    blocks = np.block(
        [
            [X[0], np.zeros((X[0].shape[0], pb))],
            [np.zeros((X[1].shape[0], pa)), X[1]],
            [Z[0], -Z[1]],
        ]
    )
    sol = np.linalg.lstsq(blocks, np.concatenate([rhs[0], rhs[1], np.zeros(len(times))]), rcond=None)[0]
    return np.log10(sol[:pa]), np.log10(sol[pa:])


def test_without_the_linear_term_and_with_the_gaps_minimiser_as_members_the_criterion_is_the_gap():
    base = _objective()
    (a, b), point = base.rivals, _point()
    xa, xb = _joint_minimiser(a, b, point)
    members = []
    for r, x in ((a, xa), (b, xb)):
        lo, hi = r.problem.log10_bounds()
        assert np.all((x > lo) & (x < hi))  # the box does not bind: the analytic minimiser is the gap's
        dphi = r.problem.objective(x) - r.problem.objective(r.x_log10)
        members.append(RivalEnsemble(np.vstack([r.x_log10, x]), np.array([0.0, dphi])))
    pure = DiscriminationObjective(base.rivals, NOISE, ensemble=tuple(members))  # the default: no linear term
    gap = agreement_gap(a.problem, a.x_log10, b.problem, b.x_log10, point, NOISE, max_nfev=200)
    assert pure.evaluate_point(point) == pytest.approx(gap, rel=2e-3)
    # with the estimates alone it is the known-parameter noncentrality dᵀΣ⁻¹d, an upper bound
    alone = DiscriminationObjective(
        base.rivals, NOISE, ensemble=tuple(RivalEnsemble(m.x[:1], m.delta_phi[:1]) for m in members)
    )
    d0 = _predictions(a.model, a.x_log10, point)[0] - _predictions(b.model, b.x_log10, point)[0]
    assert alone.evaluate_point(point) == pytest.approx(float(d0 @ d0) / SIGMA**2, rel=1e-6)
    assert alone.evaluate_point(point) > gap


# --------------------------------------------------------------------------------------------- search


def _space() -> DesignSpace:
    return DesignSpace(
        Experiment("next", {"s": 0.0, "V": 1.0}, 10.0),
        10.0,
        SamplingPlan(("y",), 4, 0.5),
        pieces=3,
        inputs=(InputRange("u", 0.0, 1.0),),
    )


def test_identical_rivals_give_zero():
    p_i, x_i, _, _ = _linear_rivals()
    obj = DiscriminationObjective((rival("one", p_i, x_i), rival("two", p_i, x_i)), NOISE).with_ensemble(
        np.random.default_rng(2)
    )
    assert obj.evaluate_point(_point()) == 0.0
    Z = np.random.default_rng(3).uniform(_space().lower, _space().upper, size=(5, _space().lower.size))
    ev = evaluate_designs(obj, _space(), Constraints(), Z)
    assert np.all(ev.value == 0.0)


@pytest.mark.parametrize("linear", [True, False])
def test_the_greedy_selections_value_is_the_value_of_its_design(linear):
    obj = _objective(EnsembleSettings(linear=linear))
    space = _space()
    Z = np.random.default_rng(4).uniform(space.lower, space.upper, size=(6, space.lower.size))
    ev = evaluate_designs(obj, space, Constraints(), Z)
    assert np.all(ev.value > 0)
    for z, value, samples in zip(Z, ev.value, ev.t_samples, strict=True):
        assert obj.evaluate_point(DesignPoint(space.decode(z), samples)) == pytest.approx(value, rel=1e-5)
    # the greedy choice is at least as good as evenly spaced samples
    even = [obj.evaluate_point(DesignPoint(space.decode(z), space.uniform_samples())) for z in Z]
    assert np.all(ev.value >= np.array(even) * (1 - 1e-9))


def test_the_same_seed_gives_the_same_members_and_the_same_design():
    settings = EnsembleSettings(directions=1, random=3)
    one, two = _objective(settings, rng_seed=5), _objective(settings, rng_seed=5)
    other = _objective(settings, rng_seed=6)
    for e1, e2 in zip(one.ensemble, two.ensemble, strict=True):
        assert np.array_equal(e1.x, e2.x) and np.array_equal(e1.delta_phi, e2.delta_phi)
    assert any(not np.array_equal(e1.x, e3.x) for e1, e3 in zip(one.ensemble, other.ensemble, strict=True))

    def run(obj):
        return design_experiment(
            obj, _space(), Constraints(max_volume=8.0), rng=np.random.default_rng(9),
            baseline=Baseline("half feed", _point((2.5, 5.0, 7.5, 10.0), 0.5)),
            settings=OptimiserSettings(budget=60, refit_candidates=1), seed=9,
        )

    r1, r2 = run(one), run(two)
    assert r1.criterion == "ensemble" and r1.design.body() == r2.design.body()
    assert r1.criterion_value == r2.criterion_value and r1.criterion_value >= r1.baseline_value


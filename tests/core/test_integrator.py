"""Rodas4 engine against independent references: expm, tight scipy, analytic switching, FD."""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.linalg import expm, expm_frechet

from igbt_core.models import ModelSpec, fedbatch, fedbatch_haldane
from igbt_core.simulate import STATUS, Experiment, SimOptions, prepare, simulate
from igbt_core.simulate.reference import augmented_rhs, integrate_segments, numpy_functions
from igbt_core.study import casestudy as cs


def _spec(name, states, params, derivs, outputs, inputs=(), constants=None, nonneg=True):
    return ModelSpec.from_json(
        {
            "name": name,
            "states": [{"name": s, "nonnegative": nonneg} for s in states],
            "parameters": [{"name": p, "lower": lo, "upper": hi} for p, (lo, hi) in params.items()],
            "inputs": list(inputs),
            "constants": constants or {},
            "derivatives": derivs,
            "outputs": outputs,
        }
    )


LINEAR = _spec(
    "linear3",
    ["x1", "x2", "x3"],
    {"a": (0.01, 10), "b": (0.01, 10), "c": (0.01, 10)},
    {"x1": "-a*x1 + b*x2", "x2": "a*x1 - (b + c)*x2", "x3": "c*x2 - 0.5*x3"},
    {"y1": "x1", "y2": "x2", "y3": "x3"},
    nonneg=False,
)
THETA_LIN = np.array([2.0, 0.7, 1.3])


def _A(theta):
    a, b, c = theta
    return np.array([[-a, b, 0.0], [a, -(b + c), 0.0], [0.0, c, -0.5]])


def _dA(j):
    d = np.zeros((3, 3))
    if j == 0:
        d[0, 0], d[1, 0] = -1.0, 1.0
    elif j == 1:
        d[0, 1], d[1, 1] = 1.0, -1.0
    else:
        d[1, 1], d[2, 1] = -1.0, 1.0
    return d


def test_linear_against_expm_and_frechet():
    T = 2.0
    x0 = np.array([1.0, 0.5, 0.0])
    exp = Experiment(id="e", initial_state=dict(zip(["x1", "x2", "x3"], x0)), t_end=T, t_out=(0.5, 1.0, T))
    res = simulate(LINEAR, THETA_LIN, [exp], sensitivities=True, options=SimOptions(rtol=1e-10, atol=1e-12))
    assert res.status[0, 0] == 0
    A = _A(THETA_LIN)
    for k, t in enumerate((0.5, 1.0, T)):
        np.testing.assert_allclose(res.y[0, 0, k], expm(A * t) @ x0, rtol=1e-8, atol=1e-11)
        for j in range(3):
            _, frechet = expm_frechet(A * t, _dA(j) * t)
            np.testing.assert_allclose(res.dy[0, 0, k, :, j], frechet @ x0, rtol=1e-7, atol=1e-10)


@pytest.mark.parametrize("with_sens", [False, True])
def test_convergence_order_four(with_sens):
    """Fixed-step Rodas4 error falls as h^4 on states and sensitivities (order measured)."""
    T = 2.0
    x0 = np.array([1.0, 0.5, 0.0])
    exp = Experiment(id="e", initial_state=dict(zip(["x1", "x2", "x3"], x0)), t_end=T, t_out=(T,))
    A = _A(THETA_LIN)
    exact = expm(A * T) @ x0
    exact_s = np.stack([expm_frechet(A * T, _dA(j) * T)[1] @ x0 for j in range(3)], axis=1)
    errs = []
    for n in (8, 16, 32, 64):
        res = simulate(LINEAR, THETA_LIN, [exp], sensitivities=with_sens, options=SimOptions(fixed_step=T / n))
        assert res.status[0, 0] == 0
        assert res.steps[0, 0, 0] == n
        e = np.max(np.abs(res.y[0, 0, 0] - exact))
        if with_sens:
            e = max(e, np.max(np.abs(res.dy[0, 0, 0] - exact_s)))
        errs.append(e)
    orders = [math.log2(errs[i] / errs[i + 1]) for i in range(len(errs) - 1)]
    assert min(orders[1:]) > 3.7, orders
    assert max(orders) < 5.0, orders


ROBERTSON = _spec(
    "robertson",
    ["y1", "y2", "y3"],
    {"k1": (1e-3, 1), "k2": (1e6, 1e8), "k3": (1e3, 1e5)},
    {"y1": "-k1*y1 + k3*y2*y3", "y2": "k1*y1 - k3*y2*y3 - k2*y2**2", "y3": "k2*y2**2"},
    {"o1": "y1", "o2": "y2", "o3": "y3"},
)


def test_robertson_against_tight_radau():
    k = (0.04, 3e7, 1e4)
    t_out = np.array([0.4, 4.0, 40.0, 400.0, 4e3, 4e4, 4e5])
    exp = Experiment(id="rob", initial_state={"y1": 1.0, "y2": 0.0, "y3": 0.0}, t_end=4e5, t_out=tuple(t_out))
    res = simulate(ROBERTSON, np.array(k), [exp], options=SimOptions(rtol=1e-8, atol=1e-14, max_steps=100_000))
    assert STATUS[int(res.status[0, 0])] == "ok"

    def f(t, y):
        return [
            -k[0] * y[0] + k[2] * y[1] * y[2],
            k[0] * y[0] - k[2] * y[1] * y[2] - k[1] * y[1] ** 2,
            k[1] * y[1] ** 2,
        ]

    def jac(t, y):
        return [
            [-k[0], k[2] * y[2], k[2] * y[1]],
            [k[0], -k[2] * y[2] - 2 * k[1] * y[1], -k[2] * y[1]],
            [0.0, 2 * k[1] * y[1], 0.0],
        ]

    ref = solve_ivp(f, (0, 4e5), [1.0, 0.0, 0.0], method="Radau", t_eval=t_out, rtol=1e-11, atol=1e-16, jac=jac)
    assert ref.success
    np.testing.assert_allclose(res.y[0, 0], ref.y.T, rtol=2e-6, atol=1e-13)
    # the stiff problem takes few steps with an L-stable method
    assert res.steps[0, 0, 0] < 2000


SWITCH = _spec(
    "switch",
    ["x"],
    {"k": (0.01, 10)},
    {"x": "-k*x + u"},
    {"y": "x"},
    inputs=("u",),
    nonneg=False,
)


def test_feed_switching_exact():
    """x' = -k x + u with piecewise-constant u: exact solution, restart at every switch."""
    k = 0.8
    pieces = [[1.0, 2.5, 3.0], [2.5, 4.0, -1.0], [6.0, 7.0, 5.0]]
    t_out = np.linspace(0.25, 8.0, 32)
    exp = Experiment(id="s", initial_state={"x": 2.0}, t_end=8.0, t_out=tuple(t_out), inputs={"u": pieces})

    def exact(t):
        x = 2.0
        cuts = sorted({0.0, 8.0, *[p[0] for p in pieces], *[p[1] for p in pieces]})
        for a, b in zip(cuts[:-1], cuts[1:]):
            u = sum(v for (s, e, v) in pieces if s <= a and b <= e)
            end = min(b, t)
            if end <= a:
                break
            x = u / k + (x - u / k) * math.exp(-k * (end - a))
        return x

    res = simulate(SWITCH, np.array([k]), [exp], options=SimOptions(rtol=1e-10, atol=1e-12))
    assert res.status[0, 0] == 0
    np.testing.assert_allclose(res.y[0, 0, :, 0], [exact(t) for t in t_out], rtol=1e-8, atol=1e-10)


def test_case_study_clean_data_reproduced():
    """The plant (eq 18) at the protocol's parameters reproduces data/*_clean.csv to 1e-6 relative."""
    res = simulate(
        fedbatch_haldane(cs.case_study().K_IS),
        cs.case_study().plant_params,
        cs.experiments(),
        options=SimOptions(rtol=1e-10, atol=1e-12),
    )
    clean = cs.load_data("clean")
    for e, exp in enumerate(cs.experiments()):
        for j, out in enumerate(cs.OUTPUTS):
            ref = clean[exp.id][out]
            got = res.y[0, e, : len(ref), j]
            np.testing.assert_allclose(got, ref, rtol=1e-6, atol=1e-9)


def test_case_study_against_handwritten_reference():
    """Generated kernels agree with the hand-written numpy model integrated by odeint."""
    rng = np.random.default_rng(5)
    study = cs.case_study()
    lo, hi = np.log10(study.lower), np.log10(study.upper)
    P = 10 ** (lo + rng.random((6, 8)) * (hi - lo))
    exps = cs.experiments()
    res = simulate(fedbatch(), P, exps, options=SimOptions(rtol=1e-9, atol=1e-11))
    spec = fedbatch()
    sysm = spec.to_symbolic()
    from igbt_core.simulate.experiment import initial_state_vector, segments

    for i in range(len(P)):
        for e, exp in enumerate(exps):
            seg_t, seg_w = segments(sysm, exp, spec.constants)
            X, ok = integrate_segments(
                lambda x, w, th=P[i]: cs.reference_rhs(x, th, w[0], w[1], None),
                initial_state_vector(sysm, exp),
                seg_t,
                seg_w,
                exp.t_out,
                method="odeint",
                rtol=1e-11,
                atol=1e-13,
                jac=lambda x, w, th=P[i]: cs.reference_jac(x, th, w[0], w[1], None),
            )
            assert ok and res.status[i, e] == 0
            np.testing.assert_allclose(res.y[i, e, : len(exp.t_out)], X[:, :3] / X[:, 3:4], rtol=1e-6, atol=1e-7)


def test_sensitivities_against_central_differences_and_tight_reference():
    theta = cs.case_study().pseudo_true_paper.copy()
    exps = cs.experiments()
    spec = fedbatch()
    prepared = prepare(spec, exps)
    tight = SimOptions(rtol=1e-11, atol=1e-13)
    res = simulate(spec, theta, prepared, sensitivities=True, options=SimOptions(rtol=1e-8, atol=1e-10))
    assert np.all(res.status == 0)
    # central differences in log10 θ on a tight simulation
    dlog = res.dy_log10()[0]
    for j in range(8):
        step = 1e-4
        up, dn = theta.copy(), theta.copy()
        up[j] *= 10**step
        dn[j] /= 10**step
        yu = simulate(spec, up, prepared, options=tight).y[0]
        yd = simulate(spec, dn, prepared, options=tight).y[0]
        fd = (yu - yd) / (2 * step)
        ok = np.isfinite(fd)
        np.testing.assert_allclose(dlog[..., j][ok], fd[ok], rtol=1e-4, atol=1e-6)
    # tight scipy reference on the augmented system (eq 8)
    sysm = spec.to_symbolic()
    funcs = numpy_functions(sysm, theta)
    aug = augmented_rhs(funcs, 4, 8)
    from igbt_core.simulate.experiment import initial_state_vector, segments

    for e, exp in enumerate(exps):
        seg_t, seg_w = segments(sysm, exp, spec.constants)
        z0 = np.concatenate([initial_state_vector(sysm, exp), np.zeros(32)])
        Z, ok = integrate_segments(aug, z0, seg_t, seg_w, exp.t_out, method="Radau", rtol=1e-11, atol=1e-13)
        assert ok
        for k in range(len(exp.t_out)):
            x, S = Z[k, :4], Z[k, 4:].reshape(4, 8)
            dy = funcs["hx"](x, seg_w[0]) @ S + funcs["hp"](x, seg_w[0])
            np.testing.assert_allclose(res.dy[0, e, k], dy, rtol=1e-5, atol=1e-7)


BLOWUP = _spec("blowup", ["x"], {"p": (0.1, 10)}, {"x": "p*x**2"}, {"y": "x"})
DRAIN = _spec("drain", ["x"], {"p": (0.1, 10)}, {"x": "-p"}, {"y": "x"})


def test_failures_are_statuses_not_exceptions():
    exp = Experiment(id="e", initial_state={"x": 1.0}, t_end=10.0, t_out=(1.0, 5.0, 10.0))
    res = simulate(BLOWUP, np.array([[0.01], [1.0], [np.nan]]), [exp])
    assert res.status[0, 0] == 0  # blow-up time 100 > 10
    assert res.status[1, 0] in (2, 3)  # blows up at t = 1
    assert res.status[2, 0] == 3  # non-finite parameter
    assert np.all(np.isnan(res.y[1:]))
    capped = simulate(BLOWUP, np.array([0.01]), [exp], options=SimOptions(max_steps=2))
    assert STATUS[int(capped.status[0, 0])].startswith("step cap")
    neg = simulate(DRAIN, np.array([1.0]), [exp])
    assert STATUS[int(neg.status[0, 0])].startswith("a non-negative state")
    assert res.status_reasons()["ok"] == 1


def test_initial_state_from_concentrations_and_errors():
    from igbt_core.simulate import ExperimentError

    spec = fedbatch()
    bad = Experiment(id="e", initial_state={"c_S": 1.0, "c_X": 1.0, "c_P": 0.0}, t_end=1.0, t_out=(1.0,))
    with pytest.raises(ExperimentError) as info:
        simulate(spec, cs.case_study().plant_params, [bad])
    assert "initial_state" in info.value.field
    unknown = Experiment(
        id="e",
        initial_state={"m_S": 1, "m_X": 1, "m_P": 0, "V": 1},
        t_end=1.0,
        t_out=(1.0,),
        inputs={"u_Q": [[0, 1, 1]]},
    )
    with pytest.raises(ExperimentError) as info:
        simulate(spec, cs.case_study().plant_params, [unknown])
    assert info.value.field == "inputs.u_Q"
    with pytest.raises(ExperimentError) as info:
        Experiment(id="e", initial_state={"V": 1}, t_end=1.0, inputs={"u_S": [[2, 1, 1]]})
    assert info.value.field == "inputs.u_S[0]"

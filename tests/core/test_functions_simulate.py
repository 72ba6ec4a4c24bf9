"""Issue 14, item 3: every documented function (``tanh sqrt abs min max``, besides ``exp log``)
applied to a state simulates, and its forward sensitivities match central differences — also for
``abs``/``min``/``max`` whose switching point is crossed during the experiment (their derivatives are
taken almost everywhere: ``sign``/``Heaviside`` as comparisons, no ``DiracDelta``)."""

from __future__ import annotations

import numpy as np
import pytest
import sympy as sp

from igbt_core.discovery import custom_term
from igbt_core.models import fedbatch
from igbt_core.simulate import SimOptions, prepare, simulate
from igbt_core.simulate.codegen import generate_source
from igbt_core.study import casestudy as cs

TERMS = {
    "tanh": "-k_q*tanh(m_X)",
    "sqrt": "-k_q*sqrt(m_X)",
    "abs": "-k_q*abs(c_S - 5)*m_X",  # c_S falls from 27 g/L through 5
    "min": "-k_q*min(c_S, 5)*m_X",
    "max": "-k_q*max(c_S, 5, 0.5*m_X/V)*m_X",
}


def _spec(term: str):  # type: ignore[no-untyped-def]
    return custom_term(fedbatch(), "m_X", term, {"k_q": {"lower": 1e-4, "upper": 1.0, "nominal": 1e-4}})


@pytest.mark.parametrize("name", list(TERMS))
def test_generated_sensitivity_kernels_have_no_dirac_delta(name: str) -> None:
    system = _spec(TERMS[name]).to_symbolic()
    source = generate_source(system, "test", "sens")
    assert "DiracDelta" not in source and "Heaviside(" not in source and "Not supported" not in source


@pytest.mark.parametrize("name", list(TERMS))
def test_function_terms_simulate_with_sensitivities_matching_central_differences(name: str) -> None:
    spec = _spec(TERMS[name])
    theta = np.append(cs.case_study().pseudo_true_paper, 0.01)
    exps = cs.experiments()[:2]
    prepared = prepare(spec, exps)
    res = simulate(spec, theta, prepared, sensitivities=True, options=SimOptions(rtol=1e-9, atol=1e-11))
    assert np.all(res.status == 0)
    base = simulate(fedbatch(), theta[:-1], exps).y[0]
    assert not np.allclose(res.y[0], base, equal_nan=True)  # the term changes the trajectory
    tight = SimOptions(rtol=1e-11, atol=1e-13)
    # at a switch of abs/min/max the Jacobian jumps: the solution is C¹ but not C² in θ there, so both
    # the integrator's step and the central difference lose an order near it (seen: 0.4 % at one point)
    rtol = 1e-3 if name in ("tanh", "sqrt") else 1e-2
    dlog = res.dy_log10()[0]
    for j in range(len(theta)):
        step = 1e-4
        up, dn = theta.copy(), theta.copy()
        up[j] *= 10**step
        dn[j] /= 10**step
        fd = (simulate(spec, up, prepared, options=tight).y[0] - simulate(spec, dn, prepared, options=tight).y[0]) / (
            2 * step)
        ok = np.isfinite(fd)
        np.testing.assert_allclose(dlog[..., j][ok], fd[ok], rtol=rtol, atol=1e-5, err_msg=f"{name}, θ[{j}]")


def test_abs_min_max_switch_during_the_experiment() -> None:
    """The crossing the sensitivity test relies on: c_S is above 5 g/L at the start, below at the end."""
    res = simulate(fedbatch(), cs.case_study().pseudo_true_paper, cs.experiments()[:2])
    c_s = res.y[0, :, :, list(res.output_names).index("c_S")]
    assert np.nanmax(c_s) > 5 and np.nanmin(c_s) < 5
    x = sp.Symbol("x", real=True)
    assert sp.diff(sp.Abs(x), x, 2).atoms(sp.DiracDelta) != set()  # sympy itself does produce them

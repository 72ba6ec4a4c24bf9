"""Issue 15 (compile time): the straight-line IR kernels compute what the plain numba kernels compute.

``backend="ir"`` lowers the same kernel source to LLVM IR with numba's own operation
implementations, so f, ∂f/∂x, h, ∂f/∂θ, ∂h/∂x, ∂h/∂θ must be bit-identical to ``backend="numba"``;
the directional second derivative is generated in forward mode (tangents of the CSE-d Jacobian
program) there, so it is checked against the symbolic kernel to rounding and against central
differences of ∂f/∂x, ∂f/∂θ along v (an independent reference).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import sympy as sp

from igbt_core.discovery import custom_term
from igbt_core.models import fedbatch
from igbt_core.models.symbolic import SymbolicSystem
from igbt_core.simulate import SimOptions, simulate
from igbt_core.simulate._straightline import UnsupportedKernelError, parse_kernel
from igbt_core.simulate.codegen import compile_system, generate_source
from igbt_core.study import casestudy as cs

TERMS = {
    "fedbatch": None,
    "tanh": "-k_q*tanh(m_X)",
    "sqrt": "-k_q*sqrt(m_X)",
    "abs": "-k_q*abs(c_S - 5)*m_X",
    "min": "-k_q*min(c_S, 5)*m_X",
    "max": "-k_q*max(c_S, 5, 0.5*m_X/V)*m_X",
    "exp_log_pow": "-k_q*exp(-c_S/10)*log(1 + m_X)*m_X**1.7/(1 + c_P**5)",
}
_PRIOR = {"k_q": {"lower": 1e-4, "upper": 1.0, "nominal": 1e-2}}


def _system(name: str) -> SymbolicSystem:
    term = TERMS[name]
    spec = fedbatch() if term is None else custom_term(fedbatch(), "m_X", term, _PRIOR)
    return spec.to_symbolic()


def _both(system: SymbolicSystem) -> tuple[tuple, tuple]:  # type: ignore[type-arg]
    out = []
    for backend in ("ir", "numba"):
        m = compile_system(system, backend)
        assert m.backend == backend
        out.append((m, m.sensitivity_kernels()))
    return out[0], out[1]


def _inputs(rng: np.random.Generator, nx: int, n_p: int, nw: int) -> tuple[np.ndarray, ...]:
    x = rng.uniform(0.05, 30.0, nx)
    x[-1] = rng.uniform(0.5, 2.0)  # the volume
    return x, 10.0 ** rng.uniform(-3, 1, n_p), rng.uniform(0.0, 300.0, nw), rng.normal(size=nx)


@pytest.mark.parametrize("name", list(TERMS))
def test_ir_kernels_equal_numba_kernels_bit_for_bit(name: str) -> None:
    system = _system(name)
    (ir, (ir_jacp, _, ir_dout)), (nb, (nb_jacp, _, nb_dout)) = _both(system)
    nx, n_p, nw, ny = ir.nx, ir.np, ir.nw, ir.ny
    rng = np.random.default_rng(1)
    for _ in range(200):
        x, p, w, _v = _inputs(rng, nx, n_p, nw)
        for kernels, shapes in (
            ((ir.rhs, nb.rhs), [(nx,)]),
            ((ir.jac, nb.jac), [(nx, nx)]),
            ((ir.out, nb.out), [(ny,)]),
            ((ir_jacp, nb_jacp), [(nx, n_p)]),
            ((ir_dout, nb_dout), [(ny, nx), (ny, n_p)]),
        ):
            results = []
            for k in kernels:
                outs = [np.full(s, 7.0) for s in shapes]
                k(x, p, w, *outs)
                results.append(outs)
            for a, b in zip(*results, strict=True):
                assert np.array_equal(a, b, equal_nan=True)


@pytest.mark.parametrize("name", list(TERMS))
def test_tangent_directional_derivative_matches_symbolic_and_central_differences(name: str) -> None:
    system = _system(name)
    (ir, (ir_jacp, ir_djac, _)), (_nb, (_, nb_djac, _)) = _both(system)
    nx, n_p, nw = ir.nx, ir.np, ir.nw
    rng = np.random.default_rng(2)
    for _ in range(100):
        x, p, w, v = _inputs(rng, nx, n_p, nw)
        got = [np.zeros((nx, nx)), np.zeros((nx, n_p))]
        ref = [np.zeros((nx, nx)), np.zeros((nx, n_p))]
        ir_djac(x, p, w, v, *got)
        nb_djac(x, p, w, v, *ref)
        h = 1e-6 * max(1.0, float(np.max(np.abs(x)))) / max(1e-300, float(np.max(np.abs(v))))
        fd = []
        for kernel, shape in ((ir.jac, (nx, nx)), (ir_jacp, (nx, n_p))):
            up, dn = np.zeros(shape), np.zeros(shape)
            kernel(x + h * v, p, w, up)
            kernel(x - h * v, p, w, dn)
            fd.append((up - dn) / (2 * h))
        for g, r, d in zip(got, ref, fd, strict=True):
            scale = max(1e-300, float(np.max(np.abs(r))))
            assert np.max(np.abs(g - r)) <= 1e-13 * scale
            assert np.max(np.abs(g - d)) <= 1e-6 * scale


def test_states_identical_and_sensitivities_agree_when_simulated() -> None:
    system = _system("fedbatch")
    exps = cs.experiments()
    theta = cs.case_study().pseudo_true_paper
    opts = SimOptions(rtol=1e-8, atol=1e-10)
    constants = fedbatch().constants
    results = [
        simulate(compile_system(system, b), theta, exps, sensitivities=True, options=opts, constants=constants)
        for b in ("ir", "numba")
    ]
    a, b = results
    assert np.all(a.status == 0) and np.all(b.status == 0)
    assert np.array_equal(a.y, b.y, equal_nan=True)  # f, ∂f/∂x are bit-identical, so is every step
    assert a.dy is not None and b.dy is not None
    ok = np.isfinite(b.dy)
    assert np.allclose(a.dy[ok], b.dy[ok], rtol=1e-9, atol=1e-12 * np.max(np.abs(b.dy[ok])))


def test_division_by_zero_gives_inf_nan_in_both_backends() -> None:
    (ir, _), (nb, _) = _both(_system("fedbatch"))
    x = np.array([1.0, 1.0, 1.0, 0.0])  # V = 0
    p, w = np.ones(ir.np), np.ones(ir.nw)
    a, b = np.zeros(ir.nx), np.zeros(nb.nx)
    ir.rhs(x, p, w, a)
    nb.rhs(x, p, w, b)
    assert not np.all(np.isfinite(a))
    assert np.array_equal(a, b, equal_nan=True)


@pytest.mark.parametrize(
    "source",
    [
        "def k(x, p, w, y):\n    y[0] = math.gamma(x[0])\n",
        "def k(x, p, w, y):\n    y[0] = eval('1')\n",
        "def k(x, p, w, y):\n    while x[0] > 0:\n        pass\n",
        "def k(x, p, w, y):\n    y[0] = z\n",
        "def k(x, p, w, y):\n    y[int(x[0])] = 1.0\n",
        "def k(x, p, w, y):\n    y[0] = x[0].real\n",
        "def k(x, p, w, y):\n    y[0] = 'a'\n",
        "import os\n",
    ],
)
def test_unsupported_source_is_refused_before_compiling(source: str) -> None:
    with pytest.raises(UnsupportedKernelError):
        parse_kernel(source)


def test_a_model_outside_the_ir_subset_falls_back_to_numba() -> None:
    base = _system("fedbatch")
    rhs = list(base.rhs)
    rhs[1] = base.rhs[1] - base.parameters[7] * sp.atanh(base.states[1] / 100)  # atanh: not in the subset
    system = replace(base, name="atanh_term", rhs=tuple(rhs))
    with pytest.raises(UnsupportedKernelError):
        generate_source(system, "test", "states", "ir")
    compiled = compile_system(system, "ir")
    dx = np.zeros(compiled.nx)
    x = np.array([10.0, 2.0, 1.0, 1.0])
    compiled.rhs(x, np.ones(compiled.np), np.ones(compiled.nw), dx)
    assert np.all(np.isfinite(dx))
    assert compiled.backend == "ir"  # asked for; the module on disk is the numba one
    files = sorted(p.name for p in (Path(os.environ["IGBT_CACHE_DIR"]) / "kernels").glob(f"*{compiled.key}*"))
    assert any(f.endswith("_states.py") for f in files) and not any(f.endswith("_states_ir.py") for f in files)


def test_a_fresh_process_loads_the_ir_kernels_from_numbas_cache(tmp_path: Path) -> None:
    env = {**os.environ, "IGBT_CACHE_DIR": str(tmp_path / "igbt"), "NUMBA_CACHE_DIR": str(tmp_path / "numba")}
    code = (
        "import json\n"
        "from igbt_core.discovery import custom_term\n"
        "from igbt_core.models import fedbatch\n"
        "from igbt_core.simulate.codegen import compile_system\n"
        "spec = custom_term(fedbatch(), 'm_X', '-k_q*tanh(m_X)', "
        "{'k_q': {'lower': 1e-4, 'upper': 1.0, 'nominal': 1e-2}})\n"
        "m = compile_system(spec.to_symbolic(), 'ir')\n"
        "m.sensitivity_kernels()\n"
        "import sys\n"
        "mods = [sys.modules[n] for n in sys.modules if n.startswith('igbt_kernels_') and n.endswith('_ir')]\n"
        "print(json.dumps({k: sum(getattr(mod, k).stats.cache_hits.values()) for mod in mods "
        "for k in ('rhs', 'jac', 'out', 'jacp', 'djac', 'dout') if hasattr(mod, k)}))\n"
    )
    runs = [
        json.loads(
            subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
            .stdout.strip()
            .splitlines()[-1]
        )
        for _ in range(2)
    ]
    assert set(runs[0]) == {"rhs", "jac", "out", "jacp", "djac", "dout"}
    assert all(v == 0 for v in runs[0].values())  # compiled
    assert all(v == 1 for v in runs[1].values())  # loaded from the cache, not compiled again

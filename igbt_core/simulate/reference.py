"""Reference and baseline integration with scipy, segment by segment (restart at every switch).

These are deliberately independent of the numba engine: plain Python/numpy right-hand sides
integrated by scipy. They serve as the benchmark baseline (``solve_ivp`` LSODA) and as the tight
reference (``odeint`` LSODA / ``solve_ivp`` Radau at tight tolerances) in tests and benchmarks.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
import sympy as sp
from scipy.integrate import odeint, solve_ivp

from igbt_core.models.symbolic import SymbolicSystem

__all__ = ["integrate_segments", "numpy_functions", "augmented_rhs"]

Rhs = Callable[[np.ndarray, np.ndarray], np.ndarray]  # f(x, w)


def integrate_segments(
    rhs: Rhs,
    x0: np.ndarray,
    seg_t: np.ndarray,
    seg_w: np.ndarray,
    t_out_seq: Sequence[float] | np.ndarray,
    *,
    method: str = "LSODA",
    rtol: float = 1e-6,
    atol: float = 1e-8,
    jac: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None,
    max_step: float = np.inf,
) -> tuple[np.ndarray, bool]:
    """States at ``t_out`` (n_out, nx), integrating each constant-input segment separately.

    ``method`` is a ``solve_ivp`` method name, or ``"odeint"`` for scipy's LSODA wrapper.
    Returns ``(X, ok)``; on failure the remaining rows are NaN and ``ok`` is False.
    """
    t_out = np.asarray(t_out_seq, dtype=float)
    X = np.full((t_out.size, x0.size), np.nan)
    x = np.asarray(x0, dtype=float).copy()
    j = 0
    while j < t_out.size and t_out[j] <= seg_t[0]:
        X[j] = x
        j += 1
    last = t_out[-1] if t_out.size else seg_t[-1]
    nseg = len(seg_t) - 1
    for i in range(nseg):
        a, b = seg_t[i], seg_t[i + 1]
        if i == nseg - 1:
            b = max(b, last)
        if j >= t_out.size:
            break
        w = seg_w[i]
        inside = t_out[(t_out > a) & (t_out <= b)]
        t_eval = np.unique(np.concatenate([inside, [b]]))
        try:
            if method == "odeint":
                grid = np.concatenate([[a], t_eval])
                sol, info = odeint(
                    lambda x_, t_, w=w: rhs(x_, w),
                    x,
                    grid,
                    Dfun=(lambda x_, t_, w=w: jac(x_, w)) if jac is not None else None,
                    rtol=rtol,
                    atol=atol,
                    mxstep=200_000,
                    full_output=True,
                )
                if info["message"] != "Integration successful.":
                    return X, False
                values = sol[1:]
            else:
                res = solve_ivp(
                    lambda t_, x_, w=w: rhs(x_, w),
                    (a, b),
                    x,
                    method=method,
                    t_eval=t_eval,
                    rtol=rtol,
                    atol=atol,
                    jac=(lambda t_, x_, w=w: jac(x_, w)) if jac is not None else None,
                    max_step=max_step,
                )
                if res.status != 0 or res.y.shape[1] != t_eval.size:
                    return X, False
                values = res.y.T
        except (ValueError, ArithmeticError, FloatingPointError):
            return X, False
        if not np.all(np.isfinite(values)):
            return X, False
        for k, t in enumerate(t_eval):
            if j < t_out.size and abs(t - t_out[j]) <= 1e-12 * max(1.0, abs(t)):
                X[j] = values[k]
                j += 1
                while j < t_out.size and abs(t_out[j] - t) <= 1e-12 * max(1.0, abs(t)):
                    X[j] = values[k]
                    j += 1
        x = values[-1].copy()
    return X, j == t_out.size


def numpy_functions(system: SymbolicSystem, theta: np.ndarray) -> dict[str, Callable[..., np.ndarray]]:
    """Plain numpy f, ∂f/∂x, ∂f/∂θ, h, ∂h/∂x, ∂h/∂θ of ``system`` at fixed ``theta`` (via lambdify).

    Used for the sensitivity baseline/reference; the expressions are our own sympy objects.
    """
    xs, ps, ws = list(system.states), list(system.parameters), list(system.exogenous)
    f = sp.Matrix(system.rhs)
    h = sp.Matrix(system.outputs)
    mats = {
        "f": f,
        "fx": f.jacobian(xs),
        "fp": f.jacobian(ps),
        "h": h,
        "hx": h.jacobian(xs),
        "hp": h.jacobian(ps),
    }
    out: dict[str, Callable[..., np.ndarray]] = {}
    for name, mat in mats.items():
        fn = sp.lambdify([xs, ps, ws], mat, modules="numpy")
        out[name] = (lambda fn_: lambda x, w: np.asarray(fn_(x, theta, w), dtype=float))(fn)
    return out


def augmented_rhs(funcs: dict[str, Callable[..., np.ndarray]], nx: int, n_p: int) -> Rhs:
    """Right-hand side of z = (x, vec S): x' = f, S' = J S + Jp (eq 8), for scipy."""

    def rhs(z: np.ndarray, w: np.ndarray) -> np.ndarray:
        x = z[:nx]
        S = z[nx:].reshape(nx, n_p)
        dS = funcs["fx"](x, w) @ S + funcs["fp"](x, w)
        return np.concatenate([funcs["f"](x, w).ravel(), dS.ravel()])

    return rhs

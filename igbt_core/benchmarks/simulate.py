"""``igbt bench simulate``: the engine against scipy on the pinned case study, in one run.

Screening: N LHS samples (log10 over the prior box) × the 3 experiments, states only.
Sensitivities: one forward-sensitivity simulation (4 states + 4×8 sensitivities) of the 3
experiments. Baseline: scipy ``solve_ivp(method="LSODA")`` with a plain numpy right-hand side on
the same samples and tolerances. Accuracy: both against a tight ``odeint`` (LSODA) reference,
in units of the measurement σ = a·|y| + b (Table II).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np
from scipy.stats import qmc

from igbt_core.models.builtin import fedbatch
from igbt_core.simulate.batch import SimOptions, prepare, simulate
from igbt_core.simulate.experiment import segments
from igbt_core.simulate.reference import augmented_rhs, integrate_segments, numpy_functions
from igbt_core.study import casestudy as cs

__all__ = ["bench_simulate"]


def _sigma(y: np.ndarray) -> np.ndarray:
    """σ (…, 3) of Table II at the reference values."""
    study = cs.case_study()
    a = np.array([study.noise_a[o] for o in cs.OUTPUTS])
    b = np.array([study.noise_b[o] for o in cs.OUTPUTS])
    return a * np.abs(y) + b


def _scipy_outputs(
    theta: np.ndarray,
    packed: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]],
    method: str,
    rtol: float,
    atol: float,
    neg_tol: float,
) -> tuple[list[np.ndarray], bool]:
    """Outputs (n_out, 3) per experiment of the hand-written model; feasible flag."""
    ys = []
    ok_all = True
    for x0, seg_t, seg_w, t_out in packed:

        def rhs(x: np.ndarray, w: np.ndarray) -> np.ndarray:
            return cs.reference_rhs(x, theta, w[0], w[1], None)

        def jac(x: np.ndarray, w: np.ndarray) -> np.ndarray:
            return cs.reference_jac(x, theta, w[0], w[1], None)

        X, ok = integrate_segments(
            rhs,
            x0,
            seg_t,
            seg_w,
            t_out,
            method=method,
            rtol=rtol,
            atol=atol,
            jac=jac if method == "odeint" else None,
        )
        if ok and np.any(X[:, :3] < -neg_tol):
            ok = False
        ok_all &= ok
        ys.append(X[:, :3] / X[:, 3:4])
    return ys, ok_all


def _timed(fn: Callable[[], Any], repeats: int) -> tuple[float, Any]:
    times = []
    result = None
    for _ in range(repeats):
        t0 = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times)), result


def bench_simulate(
    n: int = 1000,
    seed: int = 0,
    repeats: int = 3,
    baseline_repeats: int = 1,
    options: SimOptions | None = None,
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Run the simulation benchmark; returns the JSON contract of ``igbt bench simulate``."""
    say = progress or (lambda _msg: None)
    opts = options or SimOptions()
    spec = fedbatch()
    system = spec.to_symbolic()
    exps = cs.experiments()
    study = cs.case_study()
    prepared = prepare(spec, exps)
    rng = np.random.default_rng(seed)
    lo, hi = np.log10(study.lower), np.log10(study.upper)
    P = 10.0 ** (lo + qmc.LatinHypercube(d=lo.size, rng=rng).random(n) * (hi - lo))

    packed = []
    for e in exps:
        seg_t, seg_w = segments(system, e, spec.constants)
        x0 = np.array([e.initial_state["c_S"], e.initial_state["c_X"], e.initial_state["c_P"], 1.0]) * float(
            e.initial_state["V"]
        )
        x0[3] = float(e.initial_state["V"])
        packed.append((x0, seg_t, seg_w, np.asarray(e.t_out)))

    # ---- igbt screening
    say("compiling / warming up")
    simulate(spec, P[:4], prepared, options=opts)
    say(f"igbt: {n} samples × {len(exps)} experiments, {repeats} repeats")
    secs, res = _timed(lambda: simulate(spec, P, prepared, options=opts), repeats)

    # ---- baseline: solve_ivp LSODA, numpy RHS, same tolerances
    say(f"baseline: scipy solve_ivp LSODA on the same {n} samples")

    def baseline() -> tuple[list[list[np.ndarray]], np.ndarray]:
        outs, oks = [], []
        for i in range(n):
            ys, ok = _scipy_outputs(P[i], packed, "LSODA", opts.rtol, opts.atol, opts.neg_tol)
            outs.append(ys)
            oks.append(ok)
        return outs, np.array(oks)

    base_secs, (base_y, base_ok) = _timed(baseline, baseline_repeats)

    # ---- tight reference (odeint LSODA, rtol 1e-10, atol 1e-12, Jacobian)
    say("reference: scipy odeint at rtol 1e-10, atol 1e-12")
    ref_y, ref_ok = [], []
    for i in range(n):
        ys, ok = _scipy_outputs(P[i], packed, "odeint", 1e-10, 1e-12, opts.neg_tol)
        ref_y.append(ys)
        ref_ok.append(ok)
    ref_ok_arr = np.array(ref_ok)

    def errors(get: Callable[[int, int], np.ndarray], ok: np.ndarray) -> np.ndarray:
        err = np.full(n, np.nan)
        for i in range(n):
            if not (ok[i] and ref_ok_arr[i]):
                continue
            worst = 0.0
            for e in range(len(exps)):
                yr = ref_y[i][e]
                worst = max(worst, float(np.max(np.abs(get(i, e) - yr) / _sigma(yr))))
            err[i] = worst
        return err

    nout = res.nout
    ig_err = errors(lambda i, e: res.y[i, e, : nout[e]], res.feasible)
    base_err = errors(lambda i, e: base_y[i][e], base_ok)
    both = np.isfinite(ig_err)
    frac_ok = float(np.mean(ig_err[both] <= 0.01)) if both.any() else float("nan")
    false_infeasible = int(np.sum(~res.feasible & ref_ok_arr))

    # ---- sensitivities at the paper's pseudo-true values (an interior point of the box)
    theta = study.pseudo_true_paper.copy()
    say("sensitivities: igbt")
    simulate(spec, theta, prepared, sensitivities=True, options=opts)
    sens_secs, sres = _timed(lambda: simulate(spec, theta, prepared, sensitivities=True, options=opts), 50)
    funcs = numpy_functions(system, theta)
    nx, n_p = 4, 8
    aug = augmented_rhs(funcs, nx, n_p)

    def sens_scipy(method: str, rtol: float, atol: float) -> list[np.ndarray]:
        out = []
        for x0, seg_t, seg_w, t_out in packed:
            z0 = np.concatenate([x0, np.zeros(nx * n_p)])
            Z, ok = integrate_segments(aug, z0, seg_t, seg_w, t_out, method=method, rtol=rtol, atol=atol)
            dys = np.empty((len(t_out), 3, n_p))
            for k in range(len(t_out)):
                x = Z[k, :nx]
                S = Z[k, nx:].reshape(nx, n_p)
                dys[k] = funcs["hx"](x, seg_w[0]) @ S + funcs["hp"](x, seg_w[0])
            out.append(dys)
        return out

    say("sensitivities: baseline and reference")
    sens_base_secs, sens_base = _timed(lambda: sens_scipy("LSODA", opts.rtol, opts.atol), 5)
    sens_ref = sens_scipy("odeint", 1e-10, 1e-12)
    ln10 = math.log(10.0)

    def sens_err(get: Callable[[int], np.ndarray]) -> float:
        worst = 0.0
        for e in range(len(exps)):
            yr = ref_y_at_theta[e]
            d = np.abs(get(e) - sens_ref[e]) * theta * ln10  # per unit log10 θ
            worst = max(worst, float(np.max(d / _sigma(yr)[:, :, None])))
        return worst

    ref_y_at_theta, _ = _scipy_outputs(theta, packed, "odeint", 1e-10, 1e-12, opts.neg_tol)
    sens_err_ig = sens_err(lambda e: sres.dy[0, e, : nout[e]])
    sens_err_base = sens_err(lambda e: sens_base[e])

    return {
        "screening": {
            "samples": n,
            "experiments": len(exps),
            "seconds": secs,
            "baseline_seconds": base_secs,
            "speedup": base_secs / secs,
            "max_error_sigma": float(np.nanmax(ig_err)),
            "fraction_within_0.01_sigma": frac_ok,
            "baseline_max_error_sigma": float(np.nanmax(base_err)),
            "infeasible": int(np.sum(~res.feasible)),
            "baseline_infeasible": int(np.sum(~base_ok)),
            "reference_infeasible": int(np.sum(~ref_ok_arr)),
            "false_infeasible": false_infeasible,
            "status_reasons": res.status_reasons(),
            "mean_steps": float(res.steps[..., 0].mean()),
            "rtol": opts.rtol,
            "atol": opts.atol,
            "repeats": repeats,
            "seed": seed,
        },
        "sensitivities": {
            "seconds": sens_secs,
            "baseline_seconds": sens_base_secs,
            "speedup": sens_base_secs / sens_secs,
            "max_error_sigma": sens_err_ig,
            "baseline_max_error_sigma": sens_err_base,
            "dimension": nx + nx * n_p,
            "theta": theta.tolist(),
        },
    }

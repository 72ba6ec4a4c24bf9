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
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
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


@dataclass(frozen=True)
class _Setup:
    """The case study as both engines see it: igbt's prepared experiments and, for scipy, per
    experiment ``(x0, seg_t, seg_w, t_out)`` of the hand-written model (masses and volume)."""

    spec: Any
    system: Any
    experiments: list[Any]
    prepared: Any
    packed: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]


def _setup() -> _Setup:
    spec = fedbatch()
    system = spec.to_symbolic()
    exps = cs.experiments()
    packed = []
    for e in exps:
        seg_t, seg_w = segments(system, e, spec.constants)
        x0 = np.array([e.initial_state["c_S"], e.initial_state["c_X"], e.initial_state["c_P"], 1.0]) * float(
            e.initial_state["V"]
        )
        x0[3] = float(e.initial_state["V"])
        packed.append((x0, seg_t, seg_w, np.asarray(e.t_out)))
    return _Setup(spec, system, exps, prepare(spec, exps), packed)


def _lhs_samples(n: int, seed: int) -> np.ndarray:
    """``n`` LHS samples (log10 over the prior box), shape (n, 8)."""
    study = cs.case_study()
    lo, hi = np.log10(study.lower), np.log10(study.upper)
    u = qmc.LatinHypercube(d=lo.size, rng=np.random.default_rng(seed)).random(n)
    return np.asarray(10.0 ** (lo + u * (hi - lo)))


def _scipy_batch(
    P: np.ndarray, setup: _Setup, method: str, rtol: float, atol: float, neg_tol: float
) -> tuple[list[list[np.ndarray]], np.ndarray]:
    """Outputs per sample and experiment of the hand-written model, and the feasible flags (n,)."""
    outs, oks = [], []
    for theta in P:
        ys, ok = _scipy_outputs(theta, setup.packed, method, rtol, atol, neg_tol)
        outs.append(ys)
        oks.append(ok)
    return outs, np.array(oks)


def _max_errors(
    get: Callable[[int, int], np.ndarray],
    ok: np.ndarray,
    ref_y: Sequence[Sequence[np.ndarray]],
    ref_ok: np.ndarray,
    n_exp: int,
) -> np.ndarray:
    """Per sample the worst |y − y_ref|/σ over experiments and outputs (NaN unless both feasible)."""
    err = np.full(len(ok), np.nan)
    for i in range(len(ok)):
        if not (ok[i] and ref_ok[i]):
            continue
        worst = 0.0
        for e in range(n_exp):
            yr = ref_y[i][e]
            worst = max(worst, float(np.max(np.abs(get(i, e) - yr) / _sigma(yr))))
        err[i] = worst
    return err


def _screening(
    setup: _Setup, n: int, seed: int, repeats: int, baseline_repeats: int, opts: SimOptions, say: Callable[[str], None]
) -> dict[str, Any]:
    """Screening: igbt (median of ``repeats``) and the LSODA baseline on the same LHS samples, both
    against the tight reference."""
    P = _lhs_samples(n, seed)
    exps, prepared, spec = setup.experiments, setup.prepared, setup.spec
    say("compiling / warming up")
    simulate(spec, P[:4], prepared, options=opts)
    say(f"igbt: {n} samples × {len(exps)} experiments, {repeats} repeats")
    secs, res = _timed(lambda: simulate(spec, P, prepared, options=opts), repeats)

    say(f"baseline: scipy solve_ivp LSODA on the same {n} samples")
    base_secs, (base_y, base_ok) = _timed(
        lambda: _scipy_batch(P, setup, "LSODA", opts.rtol, opts.atol, opts.neg_tol), baseline_repeats
    )
    say("reference: scipy odeint at rtol 1e-10, atol 1e-12")
    ref_y, ref_ok = _scipy_batch(P, setup, "odeint", 1e-10, 1e-12, opts.neg_tol)

    nout = res.nout
    ig_err = _max_errors(lambda i, e: res.y[i, e, : nout[e]], res.feasible, ref_y, ref_ok, len(exps))
    base_err = _max_errors(lambda i, e: base_y[i][e], base_ok, ref_y, ref_ok, len(exps))
    both = np.isfinite(ig_err)
    return {
        "samples": n,
        "experiments": len(exps),
        "seconds": secs,
        "baseline_seconds": base_secs,
        "speedup": base_secs / secs,
        "max_error_sigma": float(np.nanmax(ig_err)),
        "fraction_within_0.01_sigma": float(np.mean(ig_err[both] <= 0.01)) if both.any() else float("nan"),
        "baseline_max_error_sigma": float(np.nanmax(base_err)),
        "infeasible": int(np.sum(~res.feasible)),
        "baseline_infeasible": int(np.sum(~base_ok)),
        "reference_infeasible": int(np.sum(~ref_ok)),
        "false_infeasible": int(np.sum(~res.feasible & ref_ok)),
        "status_reasons": res.status_reasons(),
        "mean_steps": float(res.steps[..., 0].mean()),
        "rtol": opts.rtol,
        "atol": opts.atol,
        "repeats": repeats,
        "seed": seed,
    }


def _scipy_sensitivities(
    setup: _Setup, funcs: Mapping[str, Any], aug: Callable[..., np.ndarray], method: str, rtol: float, atol: float
) -> list[np.ndarray]:
    """dy/dθ (n_out, 3, 8) per experiment from scipy on the augmented system ``aug`` (eq 8)."""
    nx, n_p = 4, 8
    out = []
    for x0, seg_t, seg_w, t_out in setup.packed:
        z0 = np.concatenate([x0, np.zeros(nx * n_p)])
        Z, ok = integrate_segments(aug, z0, seg_t, seg_w, t_out, method=method, rtol=rtol, atol=atol)
        dys = np.empty((len(t_out), 3, n_p))
        for k in range(len(t_out)):
            x = Z[k, :nx]
            S = Z[k, nx:].reshape(nx, n_p)
            dys[k] = funcs["hx"](x, seg_w[0]) @ S + funcs["hp"](x, seg_w[0])
        out.append(dys)
    return out


def _sensitivities(setup: _Setup, opts: SimOptions, say: Callable[[str], None]) -> dict[str, Any]:
    """One forward-sensitivity simulation at the paper's pseudo-true values (an interior point of
    the box): igbt (median of 50) and the LSODA baseline (median of 5) against the tight reference,
    errors per unit log10 θ in σ."""
    spec, prepared = setup.spec, setup.prepared
    theta = cs.case_study().pseudo_true_paper.copy()
    say("sensitivities: igbt")
    simulate(spec, theta, prepared, sensitivities=True, options=opts)
    sens_secs, sres = _timed(lambda: simulate(spec, theta, prepared, sensitivities=True, options=opts), 50)
    funcs = numpy_functions(setup.system, theta)
    aug = augmented_rhs(funcs, 4, 8)
    say("sensitivities: baseline and reference")
    sens_base_secs, sens_base = _timed(
        lambda: _scipy_sensitivities(setup, funcs, aug, "LSODA", opts.rtol, opts.atol), 5
    )
    sens_ref = _scipy_sensitivities(setup, funcs, aug, "odeint", 1e-10, 1e-12)
    ref_y_at_theta, _ = _scipy_outputs(theta, setup.packed, "odeint", 1e-10, 1e-12, opts.neg_tol)
    ln10 = math.log(10.0)

    def sens_err(get: Callable[[int], np.ndarray]) -> float:
        worst = 0.0
        for e in range(len(setup.experiments)):
            yr = ref_y_at_theta[e]
            d = np.abs(get(e) - sens_ref[e]) * theta * ln10  # per unit log10 θ
            worst = max(worst, float(np.max(d / _sigma(yr)[:, :, None])))
        return worst

    nout = sres.nout
    return {
        "seconds": sens_secs,
        "baseline_seconds": sens_base_secs,
        "speedup": sens_base_secs / sens_secs,
        "max_error_sigma": sens_err(lambda e: sres.dy[0, e, : nout[e]]),
        "baseline_max_error_sigma": sens_err(lambda e: sens_base[e]),
        "dimension": 4 + 4 * 8,
        "theta": theta.tolist(),
    }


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
    setup = _setup()
    return {
        "screening": _screening(setup, n, seed, repeats, baseline_repeats, opts, say),
        "sensitivities": _sensitivities(setup, opts, say),
    }

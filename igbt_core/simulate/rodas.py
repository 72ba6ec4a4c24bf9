"""A generic, batched Rodas4 integrator in numba with forward sensitivities.

Rodas4 (Hairer & Wanner, *Solving ODEs II*, §VI.4; coefficients of ``rodas.f``, METH = 1) is an
L-stable, stiffly accurate Rosenbrock method of order 4 with an embedded order-3 solution. The
integrator is compiled once (cached) and calls the model kernels through first-class function
types, so a new model costs only its kernels' compile.

Sensitivities (paper eq 8) are integrated with the states as one augmented system
``z = (x, S)``, ``S' = J S + Jp``, whose Jacobian is block lower triangular,
``[[J, 0], [B, J]]`` with ``B v = DJ[v] S + DJp[v]``. Each stage therefore needs only the LU of
the ``nx × nx`` matrix ``I/(hγ) − J`` and one directional-derivative kernel call — the exact
Jacobian, so the method keeps its order on the augmented system.

Piecewise-constant exogenous inputs are handled by integrating segment by segment and restarting
at every switch. Output times are hit exactly (the step is shortened), so no interpolation error
enters the outputs or sensitivities. Every task returns a status code, never an exception.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange, types

from igbt_core.simulate._signatures import FT_DJAC, FT_DOUT, FT_JAC, FT_JACP, FT_OUT, FT_RHS
from igbt_core.simulate.status import (
    STATUS,
    STATUS_NEGATIVE_STATE,
    STATUS_NON_FINITE,
    STATUS_OK,
    STATUS_SINGULAR,
    STATUS_STEP_CAP,
    STATUS_STEP_UNDERFLOW,
    Status,
)

__all__ = [
    "integrate_batch",
    "integrate_batch_serial",
    "STATUS",
    "Status",
    "STATUS_OK",
    "STATUS_STEP_CAP",
    "STATUS_STEP_UNDERFLOW",
    "STATUS_NON_FINITE",
    "STATUS_NEGATIVE_STATE",
    "STATUS_SINGULAR",
]

_UROUND = 2.2e-16  # unit roundoff: a step below uround·|t| makes no progress

# Rodas4 coefficients (rodas.f, METH = 1)
_GAMMA = 0.25
_A21 = 1.544
_A31, _A32 = 0.9466785280815826, 0.2557011698983284
_A41, _A42, _A43 = 3.314825187068521, 2.896124015972201, 0.9986419139977817
_A51, _A52, _A53, _A54 = 1.221224509226641, 6.019134481288629, 12.53708332932087, -0.6878860361058950
_C21 = -5.6688
_C31, _C32 = -2.430093356833875, -0.2063599157091915
_C41, _C42, _C43 = -0.1073529058151375, -9.594562251023355, -20.47028614809616
_C51, _C52, _C53, _C54 = 7.496443313967647, -10.24680431464352, -33.99990352819905, 11.70890893206160
_C61, _C62, _C63, _C64, _C65 = (
    8.083246795921522,
    -7.981132988064893,
    -31.52159432874371,
    16.31930543123136,
    -6.058818238834054,
)


@njit(cache=True, nogil=True)
def _lu_factor(a, piv):  # type: ignore[no-untyped-def]
    """In-place LU with partial pivoting of a small dense matrix; False if singular."""
    n = a.shape[0]
    for k in range(n):
        p = k
        best = abs(a[k, k])
        for i in range(k + 1, n):
            if abs(a[i, k]) > best:
                best = abs(a[i, k])
                p = i
        piv[k] = p
        if best == 0.0 or not math.isfinite(best):
            return False
        if p != k:
            for j in range(n):
                tmp = a[k, j]
                a[k, j] = a[p, j]
                a[p, j] = tmp
        inv = 1.0 / a[k, k]
        for i in range(k + 1, n):
            a[i, k] *= inv
            f = a[i, k]
            if f != 0.0:
                for j in range(k + 1, n):
                    a[i, j] -= f * a[k, j]
    return True


@njit(cache=True, nogil=True)
def _lu_solve(lu, piv, b):  # type: ignore[no-untyped-def]
    """Solve in place for one right-hand side ``b`` (length n)."""
    n = lu.shape[0]
    for k in range(n):
        p = piv[k]
        if p != k:
            tmp = b[k]
            b[k] = b[p]
            b[p] = tmp
    for i in range(n):
        s = b[i]
        for j in range(i):
            s -= lu[i, j] * b[j]
        b[i] = s
    for i in range(n - 1, -1, -1):
        s = b[i]
        for j in range(i + 1, n):
            s -= lu[i, j] * b[j]
        b[i] = s / lu[i, i]


@njit(cache=True, nogil=True)
def _solve_cols(lu, piv, m, col):  # type: ignore[no-untyped-def]
    """Solve in place for every column of ``m`` (n × k), using ``col`` as scratch."""
    n, k = m.shape
    for j in range(k):
        for i in range(n):
            col[i] = m[i, j]
        _lu_solve(lu, piv, col)
        for i in range(n):
            m[i, j] = col[i]


@njit(cache=True, nogil=True)
def _record(out, dout, p, w, x, S, with_sens, yv, Hx, Hp, yrow, xrow, dyrow):  # type: ignore[no-untyped-def]
    """Store y = h(x), x and (optionally) dy/dθ = Hx S + Hp at one output time."""
    nx = x.shape[0]
    ny = yv.shape[0]
    out(x, p, w, yv)
    for i in range(ny):
        yrow[i] = yv[i]
    for i in range(nx):
        xrow[i] = x[i]
    if with_sens:
        n_p = p.shape[0]
        dout(x, p, w, Hx, Hp)
        for i in range(ny):
            for q in range(n_p):
                s = Hp[i, q]
                for m in range(nx):
                    s += Hx[i, m] * S[m, q]
                dyrow[i, q] = s


# --------------------------------------------------------------------------- one Rosenbrock step


@njit(cache=True, nogil=True)
def _chained_argument(st, base, k0, k1, k2, k3):  # type: ignore[no-untyped-def]
    """``base + Σ_j a_{st,j} k_j`` of stage ``st`` ∈ 1…4, summed left to right (the sensitivities'
    order; the states add the grouped sum, see :func:`_state_stages`: each keeps the rounding, and
    therefore every result, this integrator has always produced)."""
    if st == 1:
        return base + _A21 * k0
    if st == 2:
        return base + _A31 * k0 + _A32 * k1
    if st == 3:
        return base + _A41 * k0 + _A42 * k1 + _A43 * k2
    return base + _A51 * k0 + _A52 * k1 + _A53 * k2 + _A54 * k3


@njit(cache=True, nogil=True)
def _coupling(st, k0, k1, k2, k3, k4, h):  # type: ignore[no-untyped-def]
    """``Σ_j c_{st,j} k_j / h`` of stage ``st`` ∈ 1…5 (the stage right-hand side's coupling term)."""
    if st == 1:
        return (_C21 * k0) / h
    if st == 2:
        return (_C31 * k0 + _C32 * k1) / h
    if st == 3:
        return (_C41 * k0 + _C42 * k1 + _C43 * k2) / h
    if st == 4:
        return (_C51 * k0 + _C52 * k1 + _C53 * k2 + _C54 * k3) / h
    return (_C61 * k0 + _C62 * k1 + _C63 * k2 + _C64 * k3 + _C65 * k4) / h


# The helpers below take whole stage arrays and run all six stages per call: numba counts a
# reference for every array argument, so one call per step attempt (not per stage) keeps the
# per-step cost of the original single-function integrator.


@njit(cache=True, nogil=True)
def _initial_step(rhs, x, p, w, fx, rtol, atol, span):  # type: ignore[no-untyped-def]
    """Hairer's starting step heuristic, bounded by a tenth of the segment length ``span``."""
    nx = x.shape[0]
    rhs(x, p, w, fx)
    d0 = 0.0
    d1 = 0.0
    for i in range(nx):
        sc = atol + rtol * abs(x[i])
        d0 += (x[i] / sc) ** 2
        d1 += (fx[i] / sc) ** 2
    d0 = math.sqrt(d0 / nx)
    d1 = math.sqrt(d1 / nx)
    if d0 < 1e-5 or d1 < 1e-5 or not math.isfinite(d1):
        h = 1e-6
    else:
        h = 0.01 * d0 / d1
    return min(h, 0.1 * span)


@njit(cache=True, nogil=True)
def _iteration_matrix(jac, x, p, w, J0, W, piv, h):  # type: ignore[no-untyped-def]
    """J0 = ∂f/∂x at the step start and the LU of W = I/(hγ) − J0; False if W is singular."""
    nx = x.shape[0]
    jac(x, p, w, J0)
    fac = 1.0 / (h * _GAMMA)
    for i in range(nx):
        for j in range(nx):
            W[i, j] = -J0[i, j]
        W[i, i] += fac
    return _lu_factor(W, piv)


@njit(cache=True, nogil=True)
def _state_stages(rhs, x, p, w, k, xa, xas, fx, W, piv, h, keep):  # type: ignore[no-untyped-def]
    """The six stages of the states: argument ``xa``, ``k[st] = W⁻¹ (f(xa) + Σ c k / h)`` (the LU
    solve written out on the row ``k[st]``); ``keep``: also store each argument in ``xas[st]``
    (the sensitivities need them). False (at the first such stage) if ``f`` is not finite.

    This is the hot loop of a screening (states only, a few states): its stage sums are spelled
    out here — through the scalar helpers the sensitivities use it measured 10–60 % slower."""
    nx = x.shape[0]
    for st in range(6):
        if st == 0:
            for i in range(nx):
                xa[i] = x[i]
        elif st < 5:
            for i in range(nx):
                s = x[i]
                if st == 1:
                    s += _A21 * k[0, i]
                elif st == 2:
                    s += _A31 * k[0, i] + _A32 * k[1, i]
                elif st == 3:
                    s += _A41 * k[0, i] + _A42 * k[1, i] + _A43 * k[2, i]
                else:
                    s += _A51 * k[0, i] + _A52 * k[1, i] + _A53 * k[2, i] + _A54 * k[3, i]
                xa[i] = s
        else:
            for i in range(nx):
                xa[i] += k[4, i]
        if keep:
            for i in range(nx):
                xas[st, i] = xa[i]
        rhs(xa, p, w, fx)
        for i in range(nx):
            if not math.isfinite(fx[i]):
                return False
        for i in range(nx):
            s = fx[i]
            if st == 1:
                s += (_C21 * k[0, i]) / h
            elif st == 2:
                s += (_C31 * k[0, i] + _C32 * k[1, i]) / h
            elif st == 3:
                s += (_C41 * k[0, i] + _C42 * k[1, i] + _C43 * k[2, i]) / h
            elif st == 4:
                s += (_C51 * k[0, i] + _C52 * k[1, i] + _C53 * k[2, i] + _C54 * k[3, i]) / h
            elif st == 5:
                s += (_C61 * k[0, i] + _C62 * k[1, i] + _C63 * k[2, i] + _C64 * k[3, i] + _C65 * k[4, i]) / h
            k[st, i] = s
        for r in range(nx):  # k[st] ← W⁻¹ k[st], as _lu_solve
            pr = piv[r]
            if pr != r:
                tmp = k[st, r]
                k[st, r] = k[st, pr]
                k[st, pr] = tmp
        for r in range(nx):
            s = k[st, r]
            for c in range(r):
                s -= W[r, c] * k[st, c]
            k[st, r] = s
        for r in range(nx - 1, -1, -1):
            s = k[st, r]
            for c in range(r + 1, nx):
                s -= W[r, c] * k[st, c]
            k[st, r] = s / W[r, r]
    return True


@njit(cache=True, nogil=True)
def _sens_stages(jac, jacp, djac, x, p, w, xas, k, S, Sa, kS, J0, Jp0, Ja, Jpa, DJ, DJp, fS, W, piv, col, h):  # type: ignore[no-untyped-def]
    """The six stages of the sensitivities (eq 8) after those of the states: argument ``Sa``,
    ``f_S = J(xa) Sa + Jp(xa) + DJ[k_st] S + DJp[k_st]`` (B at the step start) and
    ``kS[st] = W⁻¹ (f_S + Σ c kS / h)``."""
    nx, ns = S.shape
    for st in range(6):
        for i in range(nx):
            for q in range(ns):
                if st == 0:
                    Sa[i, q] = S[i, q]
                elif st < 5:
                    Sa[i, q] = _chained_argument(st, S[i, q], kS[0, i, q], kS[1, i, q], kS[2, i, q], kS[3, i, q])
                else:
                    Sa[i, q] += kS[4, i, q]
        if st == 0:
            for i in range(nx):
                for j in range(nx):
                    Ja[i, j] = J0[i, j]
                for q in range(ns):
                    Jpa[i, q] = Jp0[i, q]
        else:
            jac(xas[st], p, w, Ja)
            jacp(xas[st], p, w, Jpa)
        djac(x, p, w, k[st], DJ, DJp)
        for i in range(nx):
            for q in range(ns):
                s = Jpa[i, q] + DJp[i, q]
                for m in range(nx):
                    s += Ja[i, m] * Sa[m, q] + DJ[i, m] * S[m, q]
                if st > 0:
                    s += _coupling(st, kS[0, i, q], kS[1, i, q], kS[2, i, q], kS[3, i, q], kS[4, i, q], h)
                fS[i, q] = s
        _solve_cols(W, piv, fS, col)
        for i in range(nx):
            for q in range(ns):
                kS[st, i, q] = fS[i, q]


@njit(cache=True, nogil=True)
def _error_norm(x, xa, k, xnew, S, Sa, kS, Snew, with_sens, sens_err, rtol, atol):  # type: ignore[no-untyped-def]
    """New solution (``xnew``, ``Snew``) and the RMS of the embedded error estimate ``k6`` scaled by
    ``atol + rtol·|x|`` (over the sensitivities too if ``sens_err``)."""
    nx, ns = S.shape
    err = 0.0
    nerr = nx
    for i in range(nx):
        xnew[i] = xa[i] + k[5, i]
        sc = atol + rtol * max(abs(x[i]), abs(xnew[i]))
        err += (k[5, i] / sc) ** 2
    if with_sens:
        for i in range(nx):
            for q in range(ns):
                Snew[i, q] = Sa[i, q] + kS[5, i, q]
                if sens_err:
                    sc = atol + rtol * max(abs(S[i, q]), abs(Snew[i, q]))
                    err += (kS[5, i, q] / sc) ** 2
        if sens_err:
            nerr += nx * ns
    return math.sqrt(err / nerr)


# --------------------------------------------------------------------------- step-size control


@njit(cache=True, nogil=True)
def _step_factor(err):  # type: ignore[no-untyped-def]
    """Proposed ratio of the next to the current step, ``0.9·err^(−1/4)`` (order-3 estimate)."""
    return 0.9 * max(err, 1e-10) ** (-0.25)


@njit(cache=True, nogil=True)
def _after_accept(h_try, h, fac, reject_streak, hit):  # type: ignore[no-untyped-def]
    """Next step after an accepted one: growth ≤ 6 (≤ 1 right after a rejection), ≥ 0.2; after a
    step shortened to hit an output or switch time keep the longer earlier proposal."""
    fmax = 1.0 if reject_streak > 0 else 6.0
    h_new = h_try * min(fmax, max(0.2, fac))
    return max(h_new, h) if hit else h_new


@njit(cache=True, nogil=True)
def _accept(x, xnew, S, Snew, with_sens, nonneg, neg_tol):  # type: ignore[no-untyped-def]
    """Take the new solution; False if a non-negative state went below ``−neg_tol``."""
    nx, ns = S.shape
    for i in range(nx):
        x[i] = xnew[i]
    if with_sens:
        for i in range(nx):
            for q in range(ns):
                S[i, q] = Snew[i, q]
    for i in range(nx):  # noqa: SIM110 - a plain loop compiles to the tightest code in numba
        if nonneg[i] and x[i] < -neg_tol[i]:
            return False
    return True


# --------------------------------------------------------------------------- outputs and segments


@njit(cache=True, nogil=True)
def _record_due(  # type: ignore[no-untyped-def]
    out, dout, p, w, x, S, with_sens, yv, Hx, Hp, t_out, nout, jout, t_limit, yout, xout, dyout
):
    """Record every output time ``≤ t_limit`` from index ``jout`` on; returns the next index."""
    while jout < nout and t_out[jout] <= t_limit:
        _record(out, dout, p, w, x, S, with_sens, yv, Hx, Hp, yout[jout], xout[jout], dyout[jout])
        jout += 1
    return jout


@njit(cache=True, nogil=True)
def _workspace(nx, n_p, ns, ny):  # type: ignore[no-untyped-def]
    """Scratch arrays of one task (named as in :func:`_integrate_segment`)."""
    return (
        np.empty(nx),  # xa: stage argument
        np.empty(nx),  # fx: f at the stage argument
        np.empty(nx),  # xnew
        np.empty((6, nx)),  # k: state stages
        np.empty((nx, ns)),  # Sa: sensitivity stage argument
        np.empty((nx, ns)),  # Snew
        np.empty((nx, ns)),  # fS
        np.empty((6, nx, ns)),  # kS: sensitivity stages
        np.empty((nx, nx)),  # J0: ∂f/∂x at the step start
        np.empty((nx, nx)),  # Ja: ∂f/∂x at the stage argument
        np.empty((nx, n_p)),  # Jp0
        np.empty((nx, n_p)),  # Jpa
        np.empty((nx, nx)),  # DJ: directional derivative of J
        np.empty((nx, n_p)),  # DJp
        np.empty((nx, nx)),  # W: iteration matrix (LU)
        np.empty(nx, dtype=np.int64),  # piv
        np.empty(nx),  # col
        np.empty((6, nx)),  # xas: the stage arguments (kept for the sensitivities)
        np.empty(ny),  # yv
        np.empty((ny, nx)),  # Hx
        np.empty((ny, n_p)),  # Hp
    )


@njit(cache=True, nogil=True)
def _integrate_segment(  # type: ignore[no-untyped-def]
    rhs, jac, jacp, djac, out, dout, p, w, x, S, ws, t, h, t_seg_end, t_out, nout, jout,
    rtol, atol, max_steps, neg_tol, nonneg, with_sens, sens_err, h_fixed, accepted, rejected, yout, xout, dyout,
):
    """Steps from ``t`` to the input switch ``t_seg_end`` (inputs ``w`` constant), hitting every
    output time exactly. Returns ``(status, t, h, jout, accepted, rejected)``."""
    xa, fx, xnew, k, Sa, Snew, fS, kS, J0, Ja, Jp0, Jpa, DJ, DJp, W, piv, col, xas, yv, Hx, Hp = ws
    last_nonfinite = False
    reject_streak = 0
    while t < t_seg_end and jout < nout:
        if accepted + rejected >= max_steps:
            return STATUS_STEP_CAP, t, h, jout, accepted, rejected
        t_stop = t_seg_end
        if t_out[jout] < t_stop:
            t_stop = t_out[jout]
        if h < 1e-12 * max(1.0, abs(t)):
            return (STATUS_NON_FINITE if last_nonfinite else STATUS_STEP_UNDERFLOW), t, h, jout, accepted, rejected
        h_try = h
        hit = False
        if t + h_try >= t_stop - 1e-12 * max(1.0, abs(t_stop)):
            h_try = t_stop - t
            hit = True
        if not _iteration_matrix(jac, x, p, w, J0, W, piv, h_try):
            h *= 0.25
            rejected += 1
            last_nonfinite = True
            continue
        if with_sens:
            jacp(x, p, w, Jp0)
        err = math.nan  # a stage that is not finite rejects the step like a non-finite error
        if _state_stages(rhs, x, p, w, k, xa, xas, fx, W, piv, h_try, with_sens):
            if with_sens:
                _sens_stages(
                    jac, jacp, djac, x, p, w, xas, k, S, Sa, kS, J0, Jp0, Ja, Jpa, DJ, DJp, fS, W, piv, col, h_try
                )
            err = _error_norm(x, xa, k, xnew, S, Sa, kS, Snew, with_sens, sens_err, rtol, atol)
        if not math.isfinite(err):
            last_nonfinite = True
            h = 0.25 * h_try
            rejected += 1
            reject_streak += 1
            continue
        last_nonfinite = False
        fac = _step_factor(err)
        if h_fixed > 0.0:
            err = 0.0  # fixed-step mode (order tests): accept every step
        if err > 1.0:
            rejected += 1
            reject_streak += 1
            h = h_try * max(0.2, fac)
            continue
        accepted += 1
        t = t_stop if hit else t + h_try
        if not _accept(x, xnew, S, Snew, with_sens, nonneg, neg_tol):
            return STATUS_NEGATIVE_STATE, t, h, jout, accepted, rejected
        h = _after_accept(h_try, h, fac, reject_streak, hit)
        if h_fixed > 0.0:
            h = h_fixed
        reject_streak = 0
        t_due = t + 1e-12 * max(1.0, abs(t))
        jout = _record_due(out, dout, p, w, x, S, with_sens, yv, Hx, Hp, t_out, nout, jout, t_due, yout, xout, dyout)
        if h < _UROUND * abs(t):
            return STATUS_STEP_UNDERFLOW, t, h, jout, accepted, rejected
    return STATUS_OK, t, h, jout, accepted, rejected



@njit(cache=True, nogil=True)
def _integrate_one(  # type: ignore[no-untyped-def]
    rhs, jac, jacp, djac, out, dout, p, x0, seg_t, nseg, seg_w, t_out, nout,
    rtol, atol, max_steps, neg_tol, nonneg, with_sens, sens_err, h_fixed, yout, xout, dyout,
):
    """Integrate one (sample, experiment) task segment by segment, restarting the step sequence at
    every input switch. Returns (status, accepted steps, rejected steps)."""
    nx = x0.shape[0]
    n_p = p.shape[0]
    ns = n_p if with_sens else 0
    x = x0.copy()
    S = np.zeros((nx, ns))
    ws = _workspace(nx, n_p, ns, yout.shape[1])
    t = seg_t[0]
    yv, Hx, Hp = ws[18], ws[19], ws[20]
    jout = _record_due(out, dout, p, seg_w[0], x, S, with_sens, yv, Hx, Hp, t_out, nout, 0, t, yout, xout, dyout)
    t_final = seg_t[nseg]
    if jout < nout:
        t_final = max(t_final, t_out[nout - 1])
    h = 0.0
    accepted = 0
    rejected = 0
    for iseg in range(nseg):
        if jout >= nout:
            break
        w = seg_w[iseg]
        t_seg_end = seg_t[iseg + 1]
        if iseg == nseg - 1:
            t_seg_end = max(t_seg_end, t_final)
        if t_seg_end <= t:
            continue
        if h == 0.0:
            h = _initial_step(rhs, x, p, w, ws[1], rtol, atol, t_seg_end - t)
        if h_fixed > 0.0:
            h = h_fixed
        h = min(h, t_seg_end - t)
        status, t, h, jout, accepted, rejected = _integrate_segment(
            rhs, jac, jacp, djac, out, dout, p, w, x, S, ws, t, h, t_seg_end, t_out, nout, jout,
            rtol, atol, max_steps, neg_tol, nonneg, with_sens, sens_err, h_fixed, accepted, rejected,
            yout, xout, dyout,
        )
        if status != STATUS_OK:
            return status, accepted, rejected
    if jout < nout:
        return STATUS_STEP_UNDERFLOW, accepted, rejected
    return STATUS_OK, accepted, rejected


_SIG_BATCH = types.void(
    FT_RHS,
    FT_JAC,
    FT_JACP,
    FT_DJAC,
    FT_OUT,
    FT_DOUT,
    types.float64[:, ::1],  # P (n, np)
    types.float64[:, ::1],  # X0 (ne, nx)
    types.float64[:, ::1],  # seg_t (ne, maxseg+1)
    types.int64[::1],  # nseg (ne,)
    types.float64[:, :, ::1],  # seg_w (ne, maxseg, nw)
    types.float64[:, ::1],  # t_out (ne, maxout)
    types.int64[::1],  # nout (ne,)
    types.float64,  # rtol
    types.float64,  # atol
    types.int64,  # max_steps
    types.float64[::1],  # neg_tol (nx,)
    types.boolean[::1],  # nonneg (nx,)
    types.boolean,  # with_sens
    types.boolean,  # sens_err
    types.float64,  # h_fixed (> 0: fixed steps, for order tests)
    types.float64[:, :, :, ::1],  # Y (n, ne, maxout, ny)
    types.float64[:, :, :, ::1],  # X (n, ne, maxout, nx)
    types.float64[:, :, :, :, ::1],  # dY (n, ne, maxout, ny, np) or (1,1,1,1,1)
    types.int64[:, ::1],  # status (n, ne)
    types.int64[:, :, ::1],  # steps (n, ne, 2): accepted, rejected
)


@njit(_SIG_BATCH, cache=True, parallel=True, nogil=True)
def integrate_batch(  # type: ignore[no-untyped-def]
    rhs, jac, jacp, djac, out, dout, P, X0, seg_t, nseg, seg_w, t_out, nout,
    rtol, atol, max_steps, neg_tol, nonneg, with_sens, sens_err, h_fixed, Y, X, dY, status, steps,
):
    """Integrate every (sample, experiment) pair, in parallel over tasks; fills the outputs."""
    n = P.shape[0]
    ne = X0.shape[0]
    for task in prange(n * ne):
        i = task // ne
        e = task % ne
        dy = dY[i, e] if with_sens else dY[0, 0]
        st, acc, rej = _integrate_one(
            rhs, jac, jacp, djac, out, dout, P[i], X0[e], seg_t[e], nseg[e], seg_w[e], t_out[e], nout[e],
            rtol, atol, max_steps, neg_tol, nonneg, with_sens, sens_err, h_fixed, Y[i, e], X[i, e], dy,
        )
        status[i, e] = st
        steps[i, e, 0] = acc
        steps[i, e, 1] = rej


#: the same integrator without threads: small batches (a local optimiser's single samples) avoid the
#: thread-pool start-up and, on a busy machine, the cost of waiting for a second core
integrate_batch_serial = njit(_SIG_BATCH, cache=True, nogil=True)(integrate_batch.py_func)

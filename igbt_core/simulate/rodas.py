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
at every switch. A sample withdrawal is a jump at a segment start (``seg_v > 0``): the volume state
falls by the withdrawn volume and every extensive state m by the factor ``1 − v/V``, with the
sensitivities' jump ``S_m⁺ = (1 − v/V) S_m + m v/V² S_V`` (``S_V`` is unchanged). Output times are
hit exactly (the step is shortened), so no interpolation error enters the outputs or sensitivities.
Every task returns a status code, never an exception.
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
    STATUS_WITHDRAWAL,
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
    "STATUS_WITHDRAWAL",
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


@njit(cache=True, nogil=True)
def _integrate_one(  # type: ignore[no-untyped-def]
    rhs,
    jac,
    jacp,
    djac,
    out,
    dout,
    p,
    x0,
    seg_t,
    nseg,
    seg_w,
    seg_v,
    ivol,
    extensive,
    t_out,
    nout,
    rtol,
    atol,
    max_steps,
    neg_tol,
    nonneg,
    with_sens,
    sens_err,
    h_fixed,
    yout,
    xout,
    dyout,
):
    """Integrate one (sample, experiment) task. Returns (status, accepted steps, rejected steps).

    One function on purpose: the step loop split into @njit helpers (stages, error estimate,
    step-size control, segment restart; commit 24e4351) gave bitwise the same results but measured
    10–20 % more CPU time per screening and per sensitivity run, most likely the per-call handling
    of the dozen arrays each helper takes."""
    nx = x0.shape[0]
    n_p = p.shape[0]
    ny = yout.shape[1]
    ns = n_p if with_sens else 0

    x = x0.copy()
    xa = np.empty(nx)
    fx = np.empty(nx)
    xnew = np.empty(nx)
    k = np.empty((6, nx))
    S = np.zeros((nx, ns))
    Sa = np.empty((nx, ns))
    Snew = np.empty((nx, ns))
    fS = np.empty((nx, ns))
    kS = np.empty((6, nx, ns))
    J0 = np.empty((nx, nx))
    Ja = np.empty((nx, nx))
    Jp0 = np.empty((nx, n_p))
    Jpa = np.empty((nx, n_p))
    DJ = np.empty((nx, nx))
    DJp = np.empty((nx, n_p))
    W = np.empty((nx, nx))
    piv = np.empty(nx, dtype=np.int64)
    col = np.empty(nx)
    yv = np.empty(ny)
    Hx = np.empty((ny, nx))
    Hp = np.empty((ny, n_p))
    w = seg_w[0]

    t = seg_t[0]
    jout = 0
    while jout < nout and t_out[jout] <= t:
        _record(out, dout, p, w, x, S, with_sens, yv, Hx, Hp, yout[jout], xout[jout], dyout[jout])
        jout += 1

    t_final = seg_t[nseg]
    if jout < nout:
        t_final = max(t_final, t_out[nout - 1])
    h = 0.0
    accepted = 0
    rejected = 0
    status = STATUS_OK

    for iseg in range(nseg):
        if jout >= nout:
            break
        w = seg_w[iseg]
        t_seg_end = seg_t[iseg + 1]
        if iseg == nseg - 1:
            t_seg_end = max(t_seg_end, t_final)
        if t_seg_end <= t:
            continue
        # ---- sample withdrawal at this segment's start (a jump; seg_v[iseg] = 0: none) ----------------
        if seg_v[iseg] > 0.0:
            vol = x[ivol]
            if not seg_v[iseg] < vol:
                return STATUS_WITHDRAWAL, accepted, rejected
            keep = 1.0 - seg_v[iseg] / vol
            dkeep = seg_v[iseg] / (vol * vol)  # ∂keep/∂V
            for i in range(nx):
                if extensive[i]:
                    for q in range(ns):
                        S[i, q] = keep * S[i, q] + x[i] * dkeep * S[ivol, q]
                    x[i] *= keep
            x[ivol] = vol - seg_v[iseg]
        # ---- end of the withdrawal ------------------------------------------------------------------
        # initial step (Hairer's heuristic, bounded by the segment length)
        if h == 0.0:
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
            h = min(h, 0.1 * (t_seg_end - t))
        if h_fixed > 0.0:
            h = h_fixed
        h = min(h, t_seg_end - t)
        last_nonfinite = False
        reject_streak = 0
        while t < t_seg_end and jout < nout:
            if accepted + rejected >= max_steps:
                return STATUS_STEP_CAP, accepted, rejected
            t_stop = t_seg_end
            if t_out[jout] < t_stop:
                t_stop = t_out[jout]
            hmin = 1e-12 * max(1.0, abs(t))
            if h < hmin:
                return (STATUS_NON_FINITE if last_nonfinite else STATUS_STEP_UNDERFLOW), accepted, rejected
            h_try = h
            hit = False
            if t + h_try >= t_stop - 1e-12 * max(1.0, abs(t_stop)):
                h_try = t_stop - t
                hit = True
            # ---- Jacobians at the step start, iteration matrix W = I/(hγ) − J
            jac(x, p, w, J0)
            fac = 1.0 / (h_try * _GAMMA)
            for i in range(nx):
                for j in range(nx):
                    W[i, j] = -J0[i, j]
                W[i, i] += fac
            if not _lu_factor(W, piv):
                h *= 0.25
                rejected += 1
                last_nonfinite = True
                continue
            if with_sens:
                jacp(x, p, w, Jp0)
            ok = True
            # ---- six stages
            for st in range(6):
                # stage argument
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
                rhs(xa, p, w, fx)
                for i in range(nx):
                    if not math.isfinite(fx[i]):
                        ok = False
                if not ok:
                    break
                # stage right-hand side: f(arg) + Σ c_ij/h k_j
                for i in range(nx):
                    s = fx[i]
                    if st == 1:
                        s += (_C21 * k[0, i]) / h_try
                    elif st == 2:
                        s += (_C31 * k[0, i] + _C32 * k[1, i]) / h_try
                    elif st == 3:
                        s += (_C41 * k[0, i] + _C42 * k[1, i] + _C43 * k[2, i]) / h_try
                    elif st == 4:
                        s += (_C51 * k[0, i] + _C52 * k[1, i] + _C53 * k[2, i] + _C54 * k[3, i]) / h_try
                    elif st == 5:
                        s += (
                            _C61 * k[0, i] + _C62 * k[1, i] + _C63 * k[2, i] + _C64 * k[3, i] + _C65 * k[4, i]
                        ) / h_try
                    k[st, i] = s
                _lu_solve(W, piv, k[st])
                if with_sens:
                    # sensitivity stage argument and f_S = J(arg) S_arg + Jp(arg)
                    for i in range(nx):
                        for q in range(ns):
                            if st == 0:
                                Sa[i, q] = S[i, q]
                            elif st == 1:
                                Sa[i, q] = S[i, q] + _A21 * kS[0, i, q]
                            elif st == 2:
                                Sa[i, q] = S[i, q] + _A31 * kS[0, i, q] + _A32 * kS[1, i, q]
                            elif st == 3:
                                Sa[i, q] = S[i, q] + _A41 * kS[0, i, q] + _A42 * kS[1, i, q] + _A43 * kS[2, i, q]
                            elif st == 4:
                                Sa[i, q] = (
                                    S[i, q]
                                    + _A51 * kS[0, i, q]
                                    + _A52 * kS[1, i, q]
                                    + _A53 * kS[2, i, q]
                                    + _A54 * kS[3, i, q]
                                )
                            else:
                                Sa[i, q] += kS[4, i, q]
                    if st == 0:
                        for i in range(nx):
                            for j in range(nx):
                                Ja[i, j] = J0[i, j]
                            for q in range(ns):
                                Jpa[i, q] = Jp0[i, q]
                    else:
                        jac(xa, p, w, Ja)
                        jacp(xa, p, w, Jpa)
                    # directional derivative along this stage's k_x (B at the step start)
                    djac(x, p, w, k[st], DJ, DJp)
                    for i in range(nx):
                        for q in range(ns):
                            s = Jpa[i, q] + DJp[i, q]
                            for m in range(nx):
                                s += Ja[i, m] * Sa[m, q] + DJ[i, m] * S[m, q]
                            if st == 1:
                                s += (_C21 * kS[0, i, q]) / h_try
                            elif st == 2:
                                s += (_C31 * kS[0, i, q] + _C32 * kS[1, i, q]) / h_try
                            elif st == 3:
                                s += (_C41 * kS[0, i, q] + _C42 * kS[1, i, q] + _C43 * kS[2, i, q]) / h_try
                            elif st == 4:
                                s += (
                                    _C51 * kS[0, i, q] + _C52 * kS[1, i, q] + _C53 * kS[2, i, q] + _C54 * kS[3, i, q]
                                ) / h_try
                            elif st == 5:
                                s += (
                                    _C61 * kS[0, i, q]
                                    + _C62 * kS[1, i, q]
                                    + _C63 * kS[2, i, q]
                                    + _C64 * kS[3, i, q]
                                    + _C65 * kS[4, i, q]
                                ) / h_try
                            fS[i, q] = s
                    _solve_cols(W, piv, fS, col)
                    for i in range(nx):
                        for q in range(ns):
                            kS[st, i, q] = fS[i, q]
            # ---- error estimate (k6) and new solution
            err = 0.0
            nerr = nx
            if ok:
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
                err = math.sqrt(err / nerr)
                if not math.isfinite(err):
                    ok = False
            if not ok:
                last_nonfinite = True
                h = 0.25 * h_try
                rejected += 1
                reject_streak += 1
                continue
            last_nonfinite = False
            fac_new = 0.9 * max(err, 1e-10) ** (-0.25)
            if h_fixed > 0.0:
                err = 0.0  # fixed-step mode (order tests): accept every step
            if err <= 1.0:
                # accepted
                accepted += 1
                t = t_stop if hit else t + h_try
                for i in range(nx):
                    x[i] = xnew[i]
                if with_sens:
                    for i in range(nx):
                        for q in range(ns):
                            S[i, q] = Snew[i, q]
                for i in range(nx):
                    if nonneg[i] and x[i] < -neg_tol[i]:
                        return STATUS_NEGATIVE_STATE, accepted, rejected
                fmax = 1.0 if reject_streak > 0 else 6.0
                h_new = h_try * min(fmax, max(0.2, fac_new))
                # after a shortened step keep the longer proposal
                h = max(h_new, h) if hit else h_new
                if h_fixed > 0.0:
                    h = h_fixed
                reject_streak = 0
                while jout < nout and t_out[jout] <= t + 1e-12 * max(1.0, abs(t)):
                    _record(out, dout, p, w, x, S, with_sens, yv, Hx, Hp, yout[jout], xout[jout], dyout[jout])
                    jout += 1
                if h < _UROUND * abs(t):
                    return STATUS_STEP_UNDERFLOW, accepted, rejected
            else:
                rejected += 1
                reject_streak += 1
                h = h_try * max(0.2, fac_new)
    if jout < nout:
        return STATUS_STEP_UNDERFLOW, accepted, rejected
    return status, accepted, rejected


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
    types.float64[:, ::1],  # seg_v (ne, maxseg): volume withdrawn at each segment's start
    types.int64,  # ivol: index of the volume state (-1: none; then seg_v is all 0)
    types.boolean[::1],  # extensive (nx,): scaled by a withdrawal (False for V and intensive states)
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
    rhs, jac, jacp, djac, out, dout, P, X0, seg_t, nseg, seg_w, seg_v, ivol, extensive, t_out, nout,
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
            rhs, jac, jacp, djac, out, dout, P[i], X0[e], seg_t[e], nseg[e], seg_w[e], seg_v[e], ivol, extensive,
            t_out[e], nout[e],
            rtol, atol, max_steps, neg_tol, nonneg, with_sens, sens_err, h_fixed, Y[i, e], X[i, e], dy,
        )
        status[i, e] = st
        steps[i, e, 0] = acc
        steps[i, e, 1] = rej


#: the same integrator without threads: small batches (a local optimiser's single samples) avoid the
#: thread-pool start-up and, on a busy machine, the cost of waiting for a second core
integrate_batch_serial = njit(_SIG_BATCH, cache=True, nogil=True)(integrate_batch.py_func)

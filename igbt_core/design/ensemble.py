"""Ensemble discrimination criterion: the agreement gap restricted to a few plausible parameter sets.

The agreement gap (:mod:`~igbt_core.design.agreement`) is the robust measure of how far two
rivals stay apart on a design, but it needs a joint refit per design. The Buzzi-Ferraris
criterion is cheap but linearised at θ̂, and was measured to be overconfident where the rivals
have practically non-identifiable parameters. The ensemble criterion sits between them.

**Members.** For each rival, K parameter sets that fit the data so far acceptably: the estimate,
and for each of the ``directions`` weakest directions ``v`` of ``F = JᵀJ`` (and ``random``
directions ``C^{1/2}z`` of the estimate's covariance, which the weak directions dominate) the
point of a pinned refit ``min Φ(x)`` subject to ``vᵀ(x − x̂) = t`` (approximately the end of a
95 % profile-likelihood interval along ``v``): the step ``t`` first from the quadratic model
``ΔΦ = t² vᵀFv = χ²₁(0.95)``, clipped to the prior box, then halved while ``ΔΦ`` exceeds the
joint region ``χ²_p(0.95)`` and doubled (up to the box) while it stays below a quarter of the
target. A member is kept only with ``Φ_k ≤ Φ̂ + χ²_p(0.95)``. Cost: at most
``(2·directions + random)·tries·max_nfev`` sensitivity simulations of the data so far, once.

**Criterion.** For rivals i, j and member pairs (k, l), with ``d_kl = y_i(θ_ik) − y_j(θ_jl)`` on
the design's samples, ``Σ`` the noise variance at the estimates' mean prediction and
``c_kl = ΔΦ_ik + ΔΦ_jl`` the members' misfit of the data so far:

    E_ij = min over (k, l) of  c_kl + d_klᵀ Σ⁻¹ d_kl                          (default)
    E_ij = min over (k, l) of  c_kl + d_klᵀ (Σ + S_i + S_j)⁻¹ d_kl            (``linear=True``)

The default is the agreement gap's own objective evaluated at the member pairs: every pair is a
feasible point of the gap's minimisation, so ``E`` bounds the (global) gap from above, with
equality when the ensemble holds the gap's minimiser; the pair of estimates alone gives the
known-parameter noncentrality ``dᵀΣ⁻¹d``. Members are simulated without sensitivities, all of them
in one batch per optimiser generation, so a generation costs about what a Buzzi-Ferraris one does
(measured on the benchmark pairs, :mod:`igbt_core.benchmarks.design_ensemble`).
``linear=True`` adds to every pair the linearised freedom ``S = G C Gᵀ`` of the rivals at θ̂
(as in Buzzi-Ferraris; sensitivities needed): the pair of estimates then gives the linearised
gap ``dᵀ(Σ + S_i + S_j)⁻¹d`` and ``E`` is never above it; for models linear in θ it lies between
``d₀ᵀ(Σ + 2S)⁻¹d₀`` and the gap (equal to the gap with the estimate alone). It double-counts the
members' moves and was measured to give no better designs than the default, at a higher cost.

A min over pairs is not additive over samples, so the greedy selection recomputes the min for
every candidate sample from additive per-pair sums (with ``linear=True`` the Woodbury factor
``(I + M)⁻¹`` is shared by all member pairs, since every pair uses the estimates' sensitivities).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares
from scipy.stats import chi2

from igbt_core.design.criteria import prior_information
from igbt_core.design.errors import DesignError
from igbt_core.estimation.problem import Problem
from igbt_core.identifiability.practical import covariance

__all__ = [
    "EnsembleSettings",
    "MemberRows",
    "RivalEnsemble",
    "ensemble_scorer",
    "ensemble_value",
    "member_rows",
    "rival_ensemble",
]

_FAILED = 1e3  # residual standing in for a failed simulation in the pinned refit
_PIN = 1e3  # weight of the pin residual vᵀ(x − x̂) − t
_AT_BOUND = 0.01  # decades: a parameter this close to a bound is on it


@dataclass(frozen=True)
class EnsembleSettings:
    """``directions``: weakest eigen-directions of F, each stepped both ways; ``random``: random
    directions from the covariance (one way each); ``target``: ΔΦ the first step aims at
    (χ²₁(0.95)); ``accept``: largest ΔΦ kept (default χ²_p(0.95)); ``tries``: step adjustments per
    direction; ``max_nfev``: evaluations per pinned refit; ``linear``: add the linearised freedom
    ``S_i + S_j`` at θ̂ to every member pair (module docstring; off by default)."""

    directions: int = 2
    random: int = 2
    target: float = float(chi2.ppf(0.95, 1))
    accept: float | None = None
    tries: int = 3
    max_nfev: int = 15
    linear: bool = False

    def __post_init__(self) -> None:
        if self.directions < 0 or self.random < 0:
            raise DesignError("directions and random must be ≥ 0", field="ensemble")
        if not self.target > 0 or (self.accept is not None and not self.accept > 0):
            raise DesignError("target and accept must be > 0", field="ensemble")
        if self.tries < 1 or self.max_nfev < 1:
            raise DesignError("tries and max_nfev must be ≥ 1", field="ensemble")

    def accept_for(self, p: int) -> float:
        return float(self.accept if self.accept is not None else chi2.ppf(0.95, p))


@dataclass(frozen=True)
class RivalEnsemble:
    """One rival's members: log10 θ (K, p), row 0 the estimate, and ΔΦ = Φ_k − Φ̂ ≥ 0 (K,)."""

    x: np.ndarray
    delta_phi: np.ndarray

    @property
    def size(self) -> int:
        return int(self.x.shape[0])


# --------------------------------------------------------------------------------------------- members
def rival_ensemble(
    problem: Problem, x_hat: np.ndarray, rng: np.random.Generator, settings: EnsembleSettings | None = None
) -> RivalEnsemble:
    """The members of one rival (module docstring), from its problem on the data so far."""
    if not isinstance(rng, np.random.Generator):
        raise TypeError("rng must be a numpy.random.Generator")
    settings = settings or EnsembleSettings()
    x_hat = np.asarray(x_hat, float)
    out = problem.residuals_and_jacobian(x_hat)
    if out is None or not np.all(np.isfinite(out[1])):
        raise DesignError("a rival cannot be simulated at its estimate", field="rivals")
    r0, J0 = out
    phi0 = float(r0 @ r0)
    F = J0.T @ J0
    lo, hi = problem.log10_bounds()
    members, costs = [x_hat], [0.0]

    def add(v: np.ndarray) -> bool:
        found = _member(problem, x_hat, v, F, lo, hi, phi0, settings)
        if found is None or not all(np.max(np.abs(found[0] - m)) > 1e-3 for m in members):
            return False
        members.append(found[0])
        costs.append(found[1])
        return True

    _, V = np.linalg.eigh(F)
    added = 0
    for k in range(min(2 * settings.directions, x_hat.size)):  # blocked directions make way for the next
        for sign in (1.0, -1.0):
            v = _inward(sign * V[:, k], x_hat, lo, hi)
            if added < 2 * settings.directions and v is not None and add(v):
                added += 1
    lam, W = np.linalg.eigh(covariance(F + prior_information(lo, hi)))
    root = W * np.sqrt(np.maximum(lam, 0.0))
    for _ in range(settings.random):
        v = _inward(root @ rng.standard_normal(x_hat.size), x_hat, lo, hi)
        if v is not None:
            add(v)
    return RivalEnsemble(np.array(members), np.array(costs))


def _inward(v: np.ndarray, x: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray | None:
    """``v`` without its components through a bound ``x`` sits on (within 0.01 decades), as a unit
    vector; None when little of it is left."""
    n0 = float(np.linalg.norm(v))
    v = np.where(((x <= lo + _AT_BOUND) & (v < 0)) | ((x >= hi - _AT_BOUND) & (v > 0)), 0.0, v)
    n = float(np.linalg.norm(v))
    return v / n if n > max(0.1 * n0, 1e-9) else None


def _box_step(x: np.ndarray, v: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> float:
    """The largest t ≥ 0 with x + t·v inside [lo, hi]."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(v > 0, (hi - x) / v, np.where(v < 0, (lo - x) / v, np.inf))
    return float(max(np.min(t), 0.0))


def _member(
    problem: Problem,
    x_hat: np.ndarray,
    v: np.ndarray,
    F: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    phi0: float,
    settings: EnsembleSettings,
) -> tuple[np.ndarray, float] | None:
    """The pinned refit along ``v`` with the largest step whose ΔΦ is acceptable (None: none)."""
    t_box = _box_step(x_hat, v, lo, hi)
    curv = float(v @ F @ v)
    t = min(math.sqrt(settings.target / curv) if curv > 0 else math.inf, t_box)
    accept = settings.accept_for(x_hat.size)
    best: tuple[np.ndarray, float] | None = None
    for _ in range(settings.tries):
        if not t > 1e-3:
            break
        x, phi = _pinned_refit(problem, x_hat, v, t, lo, hi, settings.max_nfev)
        dphi = max(phi - phi0, 0.0)
        if dphi > accept:
            t *= 0.5
            continue
        best = (x, dphi)
        if dphi >= 0.25 * settings.target or t >= t_box - 1e-9:
            break
        t = min(2.0 * t, t_box)
    return best


def _pinned_refit(
    problem: Problem, x_hat: np.ndarray, v: np.ndarray, t: float, lo: np.ndarray, hi: np.ndarray, max_nfev: int
) -> tuple[np.ndarray, float]:
    """min Φ(x) over the box with the soft pin vᵀ(x − x̂) = t; returns x and Φ(x) (inf if it fails)."""
    m = problem.n_measurements
    cache: dict[bytes, tuple[np.ndarray, np.ndarray]] = {}

    def evaluate(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        key = x.tobytes()
        if key not in cache:
            cache.clear()
            out = problem.residuals_and_jacobian(x)
            pin = _PIN * (float(v @ (x - x_hat)) - t)
            if out is None or not np.all(np.isfinite(out[1])):
                cache[key] = (np.append(np.full(m, _FAILED), pin), np.vstack([np.zeros((m, x.size)), _PIN * v]))
            else:
                cache[key] = (np.append(out[0], pin), np.vstack([out[1], _PIN * v]))
        return cache[key]

    x0 = np.clip(x_hat + t * v, lo, hi)
    fit = least_squares(
        lambda x: evaluate(x)[0], x0, jac=lambda x: evaluate(x)[1], bounds=(lo, hi), method="trf",
        max_nfev=max_nfev, xtol=1e-6, ftol=1e-6,
    )
    r = evaluate(fit.x)[0][:m]
    return np.asarray(fit.x), (float(r @ r) if not np.all(r == _FAILED) else math.inf)


# --------------------------------------------------------------------------------------------- criterion
@dataclass(frozen=True)
class MemberRows:
    """One rival pair at the candidates of S designs: member-pair differences ``d`` (S, P, J, r)
    (P = K_i·K_j, pair (k, l) at k·K_j + l), noise variance ``D`` (S, J, r), the linear freedom
    ``U`` (S, J, r, q) with ``UUᵀ = S_i + S_j`` at θ̂ (None: none) and the members' misfit
    ``cost`` (S, P) (inf where a member could not be simulated on the design)."""

    d: np.ndarray
    D: np.ndarray
    U: np.ndarray | None
    cost: np.ndarray


def member_rows(
    y_i: np.ndarray,
    y_j: np.ndarray,
    ok_i: np.ndarray,
    ok_j: np.ndarray,
    ens_i: RivalEnsemble,
    ens_j: RivalEnsemble,
    sd: np.ndarray,
    U: np.ndarray | None,
) -> MemberRows:
    """Rows of the pair from the members' outputs ``y`` (K, S, J, r), ``ok`` (K, S), the noise sd
    (S, J, r) at the estimates' mean prediction and ``U`` (S, J, r, q) or None."""
    Ki, Kj = y_i.shape[0], y_j.shape[0]
    S = y_i.shape[1]
    d = np.swapaxes((y_i[:, None] - y_j[None, :]).reshape(Ki * Kj, *y_i.shape[1:]), 0, 1)  # (S, P, J, r)
    bad_row = ~np.isfinite(sd) | (sd <= 0)
    bad_d = ~np.isfinite(d) | bad_row[:, None]
    pair_ok = (ok_i[:, None] & ok_j[None, :]).reshape(Ki * Kj, S).T  # (S, P)
    pair_ok &= ~np.any(~np.isfinite(d) & ~bad_row[:, None], axis=(2, 3))
    cost = np.add.outer(ens_i.delta_phi, ens_j.delta_phi).reshape(-1)
    return MemberRows(
        d=np.where(bad_d, 0.0, d),
        D=np.where(bad_row, 1.0, sd**2),
        U=None if U is None else np.where(bad_row[..., None], 0.0, np.nan_to_num(U)),
        cost=np.where(pair_ok, cost[None, :], np.inf),
    )


State = list[tuple[np.ndarray, np.ndarray | None, np.ndarray | None]]


def ensemble_scorer(
    blocks: Sequence[MemberRows], aggregate: str
) -> tuple[object, Callable[[object], np.ndarray], Callable[[object, np.ndarray, np.ndarray, float], object]]:
    """State, scorer (S, J) and updater of the ensemble criterion for the greedy selection
    (:func:`~igbt_core.design.sampling.greedy`): min over member pairs, then min or sum over rival pairs.

    Per rival pair the state holds the additive sums over the chosen samples: ``A`` (S, P) =
    cost + Σ d²/σ², and with the linear term ``B`` (S, q, P) = Σ Uᵀd/σ² and ``M`` (S, q, q) =
    Σ UᵀU/σ² (shared by the member pairs); the value of pair P is ``A − Bᵀ(I + M)⁻¹B``."""
    parts: list[tuple[np.ndarray, np.ndarray | None, np.ndarray | None]] = []
    for mr in blocks:
        w = 1.0 / mr.D
        a_j = np.einsum("spjr,sjr->sjp", mr.d**2, w)  # (S, J, P)
        if mr.U is None:
            parts.append((a_j, None, None))
            continue
        b_j = np.einsum("sjrq,spjr->sjqp", mr.U, mr.d * w[:, None])  # (S, J, q, P)
        parts.append((a_j, b_j, mr.U * np.sqrt(w)[..., None]))

    def scores(state: State) -> np.ndarray:
        out = []
        for (A, B, M), (a_j, b_j, W) in zip(state, parts, strict=True):
            val = A[:, None, :] + a_j  # (S, J, P)
            if W is not None and b_j is not None and B is not None and M is not None:
                val = val - _quadratic(B[:, None] + b_j, M, W)
            out.append(np.min(val, axis=-1))
        return _aggregate(np.stack(out), aggregate)

    def update(state: State, rows: np.ndarray, js: np.ndarray, sign: float) -> State:
        new: State = []
        for (A, B, M), (a_j, b_j, W) in zip(state, parts, strict=True):
            A = A.copy()
            A[rows] += sign * a_j[rows, js]
            if W is not None and b_j is not None and B is not None and M is not None:
                B, M = B.copy(), M.copy()
                B[rows] += sign * b_j[rows, js]
                Wj = W[rows, js]
                M[rows] += sign * (np.swapaxes(Wj, -1, -2) @ Wj)
            new.append((A, B, M))
        return new

    S = blocks[0].d.shape[0]
    state: State = []
    for mr in blocks:
        q = 0 if mr.U is None else mr.U.shape[-1]
        linear = mr.U is not None
        state.append((mr.cost.copy(), np.zeros((S, q, mr.cost.shape[1])) if linear else None,
                      np.zeros((S, q, q)) if linear else None))
    return state, scores, update  # type: ignore[return-value]


def _quadratic(v: np.ndarray, M: np.ndarray, W: np.ndarray) -> np.ndarray:
    """``vᵀ(I + M + W_jᵀW_j)⁻¹v`` (S, J, P) for v (S, J, q, P), M (S, q, q), W (S, J, r, q) by
    Woodbury around the shared ``(I + M)⁻¹`` (batched matrix products, no per-pair inverse)."""
    q = M.shape[-1]
    P = np.linalg.inv(np.eye(q) + M)[:, None]  # (S, 1, q, q)
    Pv = P @ v  # (S, J, q, P)
    WP = W @ P  # (S, J, r, q)
    Ninv = np.linalg.inv(np.eye(W.shape[-2]) + WP @ np.swapaxes(W, -1, -2))  # (S, J, r, r)
    WPv = W @ Pv  # (S, J, r, P)
    return np.sum(v * Pv, axis=-2) - np.sum(WPv * (Ninv @ WPv), axis=-2)


def ensemble_value(state: object, aggregate: str) -> np.ndarray:
    """The criterion (S,) of the samples summed into ``state`` (≥ 0)."""
    out = []
    for A, B, M in state:  # type: ignore[attr-defined]
        val = A
        if B is not None and M is not None:
            P = np.linalg.inv(np.eye(M.shape[-1]) + M)
            val = A - np.sum(B * (P @ B), axis=1)
        out.append(np.min(val, axis=1))
    return np.maximum(_aggregate(np.stack(out), aggregate), 0.0)


def _aggregate(values: np.ndarray, aggregate: str) -> np.ndarray:
    return np.asarray(values.min(axis=0) if aggregate == "min" else values.sum(axis=0))

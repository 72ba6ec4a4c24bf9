"""Sampling times chosen on a candidate grid: greedy forward selection, then exchange.

For every candidate design the criterion is additive in the measurements' contributions, so the
sampling times are chosen exactly on a grid instead of being optimised as continuous variables:
greedy forward selection (each step adds the candidate time that improves the criterion most,
respecting the minimum spacing and the count per output group), vectorised over all designs of
an optimiser generation, and for the final design an exchange pass (Fedorov: drop one time, add
the best other one, while that helps).

Rank-r updates keep every step cheap:

* information: ``F + BᵀB`` with ``C = F⁻¹``: ``det`` ratio ``det(I + BCBᵀ)`` (determinant lemma),
  ``C' = C − CBᵀ(I + BCBᵀ)⁻¹BC`` (Woodbury) for A and Ds, eigenvalues of ``F + BᵀB`` for E;
* discrimination: ``T = dᵀ(D + UUᵀ)⁻¹d = a − bᵀ(I + M)⁻¹b`` (Woodbury) with the additive sums
  ``a = Σ d²/D``, ``b = Σ Uᵀd/D``, ``M = Σ UᵀU/D`` over the chosen rows (``D = 2σ²``,
  ``U = [G_i L_i, G_j L_j]``, ``L Lᵀ = C``).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from igbt_core.identifiability.practical import covariance

__all__ = ["CandidateGrid", "candidate_grid", "exchange", "greedy", "information_scorer", "discrimination_scorer"]


@dataclass(frozen=True)
class CandidateGrid:
    """Candidates ``j``: time ``times[j]`` (index ``t_index[j]`` into the simulated times) and the
    outputs ``out_index[j]`` (r,) measured there; ``group[j]`` shares a count and a spacing rule."""

    times: np.ndarray  # (J,)
    t_index: np.ndarray  # (J,)
    out_index: np.ndarray  # (J, r)
    group: np.ndarray  # (J,)
    count: int  # per group
    n_groups: int
    near: np.ndarray  # (J, J) bool: same group and closer than the minimum spacing (incl. itself)

    def rows(self, arr: np.ndarray) -> np.ndarray:
        """``arr`` (K, S, T, ny, …) at the candidates' rows → (K, S, J, r, …)."""
        return arr[:, :, self.t_index[:, None], self.out_index]

    def samples(self, chosen: Sequence[int], output_names: Sequence[str]) -> dict[str, tuple[float, ...]]:
        """Sampling times per output of the chosen candidates."""
        out: dict[str, list[float]] = {}
        for j in chosen:
            if j < 0:
                continue
            for o in self.out_index[j]:
                out.setdefault(output_names[int(o)], []).append(float(self.times[j]))
        return {k: tuple(sorted(v)) for k, v in out.items()}


def candidate_grid(
    sim_times: np.ndarray,
    cand_times: np.ndarray,
    sampled: Sequence[int],
    shared: bool,
    count: int,
    min_spacing: float,
) -> CandidateGrid:
    """The candidates of the times ``cand_times`` (all in ``sim_times``) for outputs ``sampled``."""
    idx = np.searchsorted(sim_times, cand_times)
    outs = np.asarray(sampled, dtype=np.int64)
    if shared:
        times, t_index = cand_times, idx
        out_index = np.tile(outs, (cand_times.size, 1))
        group = np.zeros(cand_times.size, dtype=np.int64)
        n_groups = 1
    else:
        times = np.repeat(cand_times, outs.size)
        t_index = np.repeat(idx, outs.size)
        out_index = np.tile(outs, cand_times.size)[:, None]
        group = np.tile(np.arange(outs.size), cand_times.size)
        n_groups = int(outs.size)
    near = (group[:, None] == group[None, :]) & (np.abs(times[:, None] - times[None, :]) < min_spacing - 1e-9)
    near |= np.eye(times.size, dtype=bool)
    return CandidateGrid(times, t_index, out_index, group, count, n_groups, near)


# --------------------------------------------------------------------------------------------- scorers
Scorer = Callable[[object], np.ndarray]
Updater = Callable[[object, np.ndarray, np.ndarray, float], object]


def information_scorer(
    F0: np.ndarray, B: np.ndarray, criterion: str, subset: Sequence[int]
) -> tuple[object, Callable[[object], np.ndarray], Callable[[object, np.ndarray, np.ndarray, float], object]]:
    """State, scorer and updater for information criteria.

    ``F0`` (S, K, p, p) information before the new samples; ``B`` (S, K, J, r, p) σ-weighted
    sensitivity rows of the candidates. The score (S, J) is the criterion after adding each
    candidate (larger is better), averaged over the K parameter samples.
    """
    S, K, J, r, p = B.shape
    BT = np.swapaxes(B, -1, -2)
    ridge = 1e-9 * max(float(np.einsum("skjrp,skjrp->", B, B)) / max(S * K * J, 1), 1e-300)
    s = list(subset)

    def scores(F: np.ndarray) -> np.ndarray:
        Fr = F + ridge * np.eye(p)
        if criterion == "E":
            lam = np.linalg.eigvalsh(Fr[:, :, None] + BT @ B)[..., 0]
            return lam.mean(axis=1)
        if criterion == "D":
            try:  # determinant lemma with the Cholesky factor of F: det(F + BᵀB)/det F = det(I + WᵀW), W = L⁻¹Bᵀ
                Linv = np.linalg.inv(np.linalg.cholesky(Fr))  # triangular factor, cond = √cond F
                W = Linv[:, :, None] @ BT
                return (np.linalg.slogdet(np.eye(r) + np.swapaxes(W, -1, -2) @ W)[1] / math.log(10.0)).mean(axis=1)
            except np.linalg.LinAlgError:
                pass
        C = np.empty_like(Fr)
        for a in range(S):
            for k in range(K):
                C[a, k] = covariance(Fr[a, k])
        CB = C[:, :, None] @ BT  # (S, K, J, p, r)
        M = np.eye(r) + B @ CB  # (S, K, J, r, r)
        if criterion == "D":
            return (np.linalg.slogdet(M)[1] / math.log(10.0)).mean(axis=1)
        if criterion == "A":
            X = np.linalg.solve(M, np.swapaxes(CB, -1, -2) @ CB)
            tr = np.trace(C, axis1=-2, axis2=-1)[:, :, None] - np.trace(X, axis1=-2, axis2=-1)
            return -tr.mean(axis=1)
        CBs = CB[:, :, :, s, :]  # (S, K, J, |s|, r)
        Cs = C[:, :, None][..., s, :][..., :, s] - CBs @ np.linalg.solve(M, np.swapaxes(CBs, -1, -2))
        return (-np.linalg.slogdet(Cs)[1] / math.log(10.0)).mean(axis=1)

    def update(F: np.ndarray, rows: np.ndarray, js: np.ndarray, sign: float) -> np.ndarray:
        Bj = B[rows, :, js]  # (n, K, r, p)
        F = F.copy()
        F[rows] += sign * (np.swapaxes(Bj, -1, -2) @ Bj)
        return F

    return F0.copy(), scores, update  # type: ignore[return-value]


@dataclass(frozen=True)
class PairRows:
    """One rival pair at the candidates: differences ``d`` (S, J, r), ``D = 2σ²`` (S, J, r) and the
    uncertainty factors ``U`` (S, J, r, q) with ``UUᵀ = S_i + S_j``."""

    d: np.ndarray
    D: np.ndarray
    U: np.ndarray


def discrimination_scorer(
    pairs: Sequence[PairRows], aggregate: str
) -> tuple[object, Callable[[object], np.ndarray], Callable[[object, np.ndarray, np.ndarray, float], object]]:
    """State, scorer and updater of the Buzzi-Ferraris criterion over rival pairs (min or sum over pairs)."""
    parts = []
    for pr in pairs:
        w = 1.0 / pr.D
        a_j = np.sum(pr.d**2 * w, axis=-1)  # (S, J)
        b_j = np.einsum("sjrq,sjr->sjq", pr.U, pr.d * w)
        W = pr.U * np.sqrt(w)[..., None]  # (S, J, r, q)
        parts.append((a_j, b_j, W))

    def scores(state: list[tuple[np.ndarray, np.ndarray, np.ndarray]]) -> np.ndarray:
        out = []
        for (a, b, Msum), (a_j, b_j, W) in zip(state, parts, strict=True):
            q = Msum.shape[-1]
            P = np.linalg.inv(np.eye(q) + Msum)  # (S, q, q)
            v = b[:, None, :] + b_j  # (S, J, q)
            Pv = np.einsum("sqk,sjk->sjq", P, v)
            WP = W @ P[:, None]  # (S, J, r, q)
            WPv = np.einsum("sjrq,sjq->sjr", WP, v)
            N = np.eye(W.shape[-2]) + WP @ np.swapaxes(W, -1, -2)
            quad = np.sum(v * Pv, axis=-1) - np.sum(WPv * np.linalg.solve(N, WPv[..., None])[..., 0], axis=-1)
            out.append(a[:, None] + a_j - quad)
        stacked = np.stack(out)
        return stacked.min(axis=0) if aggregate == "min" else stacked.sum(axis=0)

    def update(state: list, rows: np.ndarray, js: np.ndarray, sign: float) -> list:
        new = []
        for (a, b, Msum), (a_j, b_j, W) in zip(state, parts, strict=True):
            a, b, Msum = a.copy(), b.copy(), Msum.copy()
            a[rows] += sign * a_j[rows, js]
            b[rows] += sign * b_j[rows, js]
            Wj = W[rows, js]
            Msum[rows] += sign * (np.swapaxes(Wj, -1, -2) @ Wj)
            new.append((a, b, Msum))
        return new

    S = pairs[0].d.shape[0]
    q = [pr.U.shape[-1] for pr in pairs]
    state = [(np.zeros(S), np.zeros((S, qq)), np.zeros((S, qq, qq))) for qq in q]
    return state, scores, update  # type: ignore[return-value]


# --------------------------------------------------------------------------------------------- selection
def _allowed(grid: CandidateGrid, chosen: np.ndarray) -> np.ndarray:
    """(S, J) candidates that may still be added to the chosen sets (S, n) (−1: empty slot)."""
    S = chosen.shape[0]
    blocked = np.zeros((S, grid.times.size), dtype=bool)
    counts = np.zeros((S, grid.n_groups), dtype=np.int64)
    for s in range(S):
        js = chosen[s][chosen[s] >= 0]
        if js.size:
            blocked[s] = grid.near[js].any(axis=0)
            counts[s] = np.bincount(grid.group[js], minlength=grid.n_groups)
    return ~blocked & (counts[:, grid.group] < grid.count)


def greedy(
    grid: CandidateGrid,
    state: object,
    scores: Callable[[object], np.ndarray],
    update: Callable[[object, np.ndarray, np.ndarray, float], object],
    active: np.ndarray,
) -> tuple[np.ndarray, object, np.ndarray, np.ndarray]:
    """Greedy forward selection for every design ``s`` with ``active[s]``.

    Returns the chosen candidates (S, n) (−1 where none fitted), the final state, the final
    score (S,) and ``complete`` (S,): all ``count`` times of every group were placed.
    """
    S = active.size
    n = grid.count * grid.n_groups
    chosen = np.full((S, n), -1, dtype=np.int64)
    best = np.full(S, -np.inf)
    complete = active.copy()
    rows_all = np.flatnonzero(active)
    for step in range(n):
        if rows_all.size == 0:
            break
        sc = np.where(_allowed(grid, chosen), scores(state), -np.inf)
        js = np.argmax(sc, axis=1)
        ok = np.isfinite(sc[np.arange(S), js]) & active
        complete &= ok | ~active
        rows = np.flatnonzero(ok)
        if rows.size == 0:
            break
        chosen[rows, step] = js[rows]
        best[rows] = sc[rows, js[rows]]
        state = update(state, rows, js[rows], 1.0)
    return chosen, state, best, complete


def exchange(
    grid: CandidateGrid,
    state: object,
    scores: Callable[[object], np.ndarray],
    update: Callable[[object, np.ndarray, np.ndarray, float], object],
    chosen: np.ndarray,
    max_passes: int = 3,
) -> tuple[np.ndarray, object, float]:
    """Exchange pass for ONE design (state of S = 1): swap a chosen time for a better one while it helps."""
    chosen = chosen.copy()
    row = np.array([0])
    value = -math.inf
    for _ in range(max_passes):
        improved = False
        for i in range(chosen.shape[1]):
            j_old = int(chosen[0, i])
            if j_old < 0:
                continue
            reduced = update(state, row, np.array([j_old]), -1.0)
            trial = chosen.copy()
            trial[0, i] = -1
            sc = np.where(_allowed(grid, trial), scores(reduced), -np.inf)[0]
            j_new = int(np.argmax(sc))
            value = float(sc[j_old])
            if j_new != j_old and sc[j_new] > sc[j_old] + 1e-9 * max(1.0, abs(sc[j_old])):
                chosen[0, i] = j_new
                state = update(reduced, row, np.array([j_new]), 1.0)
                value = float(sc[j_new])
                improved = True
        if not improved:
            break
    return chosen, state, value

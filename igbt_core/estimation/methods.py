"""The paper's solver configurations M1–M6 (section II.E, settings of III.B) and ``identify``.

=====  ===========  ==========================================
M1     no BT        gradient multi-start, N_ref LHS starts over Θ
M2     no BT        GA (N_pop × N_gen) over Θ, then local refinement of the best
M3     joint BT     N_sim LHS screening, n_best joint elites (eq 9), multi-start in Θ^init
M4     joint BT     as M3 with GA-hybrid refinement in Θ^init
M5     IG BT        output-wise elites pooled by M_id (eq 10), multi-start in Θ^init
M6     IG BT        as M5 with GA-hybrid refinement
=====  ===========  ==========================================

N_eval follows eqs 21–22: N_sim + the refinement's objective evaluations. ``budget`` caps the
total N_eval for matched-budget comparisons.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, replace
from typing import Any

import numpy as np

from igbt_core.estimation.problem import Problem
from igbt_core.estimation.refinement import RefinementResult, ga_hybrid, lhs_starts, multistart
from igbt_core.estimation.screening import Ranking, ScreeningCache, screen, tighten
from igbt_core.estimation.tightening import TightenedBox

__all__ = ["MethodConfig", "PRESETS", "preset", "identify", "IdentificationResult"]


@dataclass(frozen=True)
class MethodConfig:
    name: str
    tightening: str | None  # None | "joint" | "ig"
    refinement: str  # "multistart" | "ga"
    n_sim: int = 0
    n_best: int = 10
    n_ref: int = 10
    n_pop: int = 20
    n_gen: int = 10
    solver: str = "least_squares"  # or "gradient" (fmincon-like, eq 6)
    max_nfev: int = 200  # per local run
    budget: int | None = None  # total N_eval cap (None: the paper's fixed settings)
    margin: float = 0.0
    min_log10_width: float = 0.0
    x_scale: float | str = 1.0  # the local solver's variable scaling in log10 ("jac": scipy's, before issue 15)
    # exact sensitivity Jacobian every k-th TRF step, Broyden updates between (1: always exact; k > 1 is
    # cheaper per run but spends more Φ evaluations, so it would distort N_eval and matched budgets)
    jacobian_every: int = 1

    def __post_init__(self) -> None:
        if self.tightening not in (None, "joint", "ig"):
            raise ValueError("tightening must be None, 'joint' or 'ig'")
        if self.refinement not in ("multistart", "ga"):
            raise ValueError("refinement must be 'multistart' or 'ga'")
        if self.tightening is not None and self.n_sim < 1:
            raise ValueError("bound tightening needs n_sim ≥ 1")
        if not (self.x_scale == "jac" or (isinstance(self.x_scale, int | float) and self.x_scale > 0)):
            raise ValueError("x_scale must be 'jac' or a positive number")
        for name in ("n_best", "n_ref", "n_pop", "n_gen", "max_nfev", "jacobian_every"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be ≥ 1")

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


PRESETS: dict[str, MethodConfig] = {
    "M1": MethodConfig("M1", None, "multistart", n_ref=10),
    "M2": MethodConfig("M2", None, "ga", n_pop=50, n_gen=20),
    "M3": MethodConfig("M3", "joint", "multistart", n_sim=500, n_ref=10),
    "M4": MethodConfig("M4", "joint", "ga", n_sim=500, n_pop=20, n_gen=10),
    "M5": MethodConfig("M5", "ig", "multistart", n_sim=500, n_ref=10),
    "M6": MethodConfig("M6", "ig", "ga", n_sim=500, n_pop=20, n_gen=10),
}

#: the paper's settings grids (section III.B)
GRIDS: dict[str, list[dict[str, int]]] = {
    "M1": [{"n_ref": n} for n in (5, 10, 20)],
    "M2": [{"n_pop": p, "n_gen": g} for p, g in ((20, 10), (50, 20), (100, 50))],
    **{m: [{"n_sim": n} for n in (100, 300, 500, 1000, 2000)] for m in ("M3", "M4", "M5", "M6")},
}


def preset(name: str, **overrides: Any) -> MethodConfig:
    try:
        base = PRESETS[name.upper()]
    except KeyError:
        raise ValueError(f"unknown method {name!r}; known: {', '.join(PRESETS)}") from None
    return replace(base, **overrides)


@dataclass(frozen=True)
class IdentificationResult:
    method: MethodConfig
    seed: int | None
    x: np.ndarray  # log10 θ̂
    objective: float
    n_eval: int  # eqs 21–22
    n_eval_screening: int
    n_eval_refinement: int
    state_sims: int
    sensitivity_sims: int
    seconds: float
    box: TightenedBox | None
    history: tuple[tuple[int, float], ...]  # (N_eval, best Φ so far), screening included
    refinement: RefinementResult
    screening: tuple[ScreeningCache, Ranking] | None = None

    @property
    def theta(self) -> np.ndarray:
        return 10.0**self.x

    def to_json(self, parameter_names: tuple[str, ...]) -> dict[str, Any]:
        return {
            "method": self.method.name,
            "seed": self.seed,
            "parameters": {n: float(v) for n, v in zip(parameter_names, self.theta, strict=True)},
            "objective": float(self.objective),
            "n_eval": int(self.n_eval),
            "n_eval_screening": int(self.n_eval_screening),
            "n_eval_refinement": int(self.n_eval_refinement),
            "state_simulations": int(self.state_sims),
            "sensitivity_simulations": int(self.sensitivity_sims),
            "seconds": float(self.seconds),
            "settings": self.method.to_json(),
            "tightened_bounds": self.box.to_dict() if self.box is not None else None,
        }


def identify(
    problem: Problem,
    method: MethodConfig | str,
    rng: np.random.Generator,
    *,
    m_id: np.ndarray | None = None,
    seed: int | None = None,
    keep_screening: bool = False,
) -> IdentificationResult:
    """Run one identification (Algorithm 1 for M5–M6) and account for its evaluations.

    IG tightening uses ``m_id`` (outputs × parameters); when it is not given, it is computed
    from the model (structural identifiability with unknown initial conditions).
    """
    cfg = preset(method) if isinstance(method, str) else method
    t0 = time.perf_counter()
    if cfg.tightening == "ig" and m_id is None:
        from igbt_core.identifiability import IdentifiabilityAssumption

        m_id, _ = IdentifiabilityAssumption().m_id(problem.model.to_symbolic())
    start_counter = problem.counter.copy()
    lo, hi = problem.log10_bounds()
    box: TightenedBox | None = None
    history: list[tuple[int, float]] = []
    screening = None
    n_screen = 0
    if cfg.tightening is not None:
        cache, ranking = screen(problem, cfg.n_sim, rng)
        n_screen = cfg.n_sim
        best = float(np.min(ranking.phi)) if ranking.feasible.any() else float("inf")
        history.append((n_screen, best))
        box = tighten(
            cache.samples,
            ranking,
            mode=cfg.tightening,
            n_best=cfg.n_best,
            m_id=m_id,
            prior_lower=problem.prior_lower,
            prior_upper=problem.prior_upper,
            output_names=problem.output_names,
            margin=cfg.margin,
            min_log10_width=cfg.min_log10_width,
        )
        lo, hi = np.log10(box.lower), np.log10(box.upper)
        if keep_screening:
            screening = (cache, ranking)
    budget = None if cfg.budget is None else max(cfg.budget - n_screen, 0)
    if cfg.refinement == "multistart":
        starts = lhs_starts(cfg.n_ref, lo, hi, rng)
        ref = multistart(
            problem, starts, lo, hi, solver=cfg.solver, max_nfev=cfg.max_nfev, budget=budget, x_scale=cfg.x_scale,
            jacobian_every=cfg.jacobian_every,
        )
    else:
        ref = ga_hybrid(
            problem,
            lo,
            hi,
            rng,
            n_pop=cfg.n_pop,
            n_gen=cfg.n_gen,
            solver=cfg.solver,
            max_nfev=cfg.max_nfev,
            budget=budget,
            x_scale=cfg.x_scale,
            jacobian_every=cfg.jacobian_every,
        )
    screen_best = history[0][1] if history else float("inf")
    history += [(n_screen + n, min(phi, screen_best)) for n, phi in ref.history]
    x, phi = ref.x, ref.phi
    counter = problem.counter
    return IdentificationResult(
        method=cfg,
        seed=seed,
        x=np.asarray(x),
        objective=float(phi),
        n_eval=n_screen + ref.n_eval,
        n_eval_screening=n_screen,
        n_eval_refinement=ref.n_eval,
        state_sims=counter.state_sims - start_counter.state_sims,
        sensitivity_sims=counter.sensitivity_sims - start_counter.sensitivity_sims,
        seconds=time.perf_counter() - t0,
        box=box,
        history=tuple(history),
        refinement=ref,
        screening=screening,
    )

"""``igbt bench design``: optimised experiments against the baselines of the issue, in one run.

* **precision** — the case study after AV1 + AV2 (the candidate model fitted with M5 as
  ``igbt diagnose`` fits it): one more fed-batch of AV2's length (96 h) and sample count (16 times
  × 3 outputs), 10 feed pieces ``u_S ∈ [0, 0.01] L/h``, initial ``c_S ∈ [5, 40]``, ``c_X ∈ [0.5, 5]``
  g/L, ``c_S ≤ 40`` g/L, ``V ≤ 2`` L. det(F_total) of the D-optimal design against repeating AV2
  and against the best of 50 random feasible designs (uniform in the design space, random
  sampling times on the same grid).
* **discrimination** — three near-equivalent pairs, each fitted on data of a plant with the hidden
  effect (:mod:`igbt_core.benchmarks.design_pairs`); the Buzzi-Ferraris separation (σ of noise plus
  prediction uncertainty) of the optimised design against the best of the diagnosis's fixed
  perturbations of the fit experiments, all with the same number of samples; then the closed loop
  offline: the plant runs the design with noise, both rivals are refitted, ΔBIC.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from igbt_core.benchmarks.design_plant import precision_on_the_plant
from igbt_core.design import (
    Baseline,
    Constraints,
    DesignPoint,
    DesignSpace,
    InputRange,
    OptimiserSettings,
    PrecisionObjective,
    SamplingPlan,
    design_experiment,
    precision_objective,
)
from igbt_core.design.api import point_status
from igbt_core.design.discrimination import DiscriminationObjective, Rival, discrimination_objective, rival
from igbt_core.design.errors import OK
from igbt_core.design.loop import Plant, plant_measurements, run_loop
from igbt_core.design.space import uniform_times
from igbt_core.discovery import RefitBudget, analyse_improvements, apply_effect, problem_for
from igbt_core.discovery.variants import experiment_variants
from igbt_core.estimation.noise import NoiseModel
from igbt_core.estimation.problem import Problem, measurements_from_tables
from igbt_core.models.builtin import fedbatch
from igbt_core.models.spec import ModelSpec, Parameter, State
from igbt_core.simulate.experiment import Experiment

__all__ = [
    "bench_design",
    "bench_discrimination",
    "bench_pair",
    "bench_precision",
    "case_study_precision",
    "fixed_variants",
    "pair_cases",
    "random_feasible_designs",
    "yeast",
]

OUTPUTS = ("c_S", "c_X", "c_P")


@dataclass(frozen=True)
class PrecisionCase:
    problem: Problem
    x_log10: np.ndarray
    space: DesignSpace
    constraints: Constraints
    repeat: Baseline


def fit_m5(problem: Problem, seed: int, n_sim: int = 500, n_ref: int = 5) -> np.ndarray:
    """The estimate ``igbt diagnose`` uses: M5 (IG bound tightening with the computed M_id)."""
    from igbt_core.estimation.methods import identify, preset
    from igbt_core.identifiability import structural_identifiability

    m_id = structural_identifiability(problem.model.to_symbolic(), rng=np.random.default_rng(0)).m_id
    return np.asarray(
        identify(problem, preset("M5", n_sim=n_sim, n_ref=n_ref), np.random.default_rng(seed), m_id=m_id).x
    )


def case_study_precision(seed: int = 0, samples: int = 16, pieces: int = 10) -> PrecisionCase:
    """The precision benchmark's problem (AV1 + AV2, noisy), estimate, design space and baseline."""
    from igbt_core.study.casestudy import experiments, load_data

    fit = [e for e in experiments() if e.role == "fit"]
    data = {k: v for k, v in load_data("noisy").items() if k in {e.id for e in fit}}
    problem = Problem(fedbatch(), fit, measurements_from_tables(data), NoiseModel.case_study())
    x = fit_m5(problem, seed)
    av2 = next(e for e in fit if e.id == "AV2")
    template = Experiment(
        "next", {"c_S": 20.0, "c_X": 2.0, "c_P": 0.0, "V": 1.0}, av2.t_end, constants=dict(av2.constants)
    )
    space = DesignSpace(
        template,
        av2.t_end,
        SamplingPlan(OUTPUTS, samples, min_spacing=1.0),
        pieces=pieces,
        inputs=(InputRange("u_S", 0.0, 0.01),),
        initial={"c_S": (5.0, 40.0), "c_X": (0.5, 5.0)},
    )
    constraints = Constraints(max_volume=2.0, bounds={"c_S": (0.0, 40.0)})
    repeat = Baseline("repeating AV2", DesignPoint(av2.with_t_out(()), {o: tuple(av2.t_out) for o in OUTPUTS}))
    return PrecisionCase(problem, x, space, constraints, repeat)


def random_feasible_designs(
    objective: PrecisionObjective,
    space: DesignSpace,
    constraints: Constraints,
    n: int,
    rng: np.random.Generator,
    max_tries: int = 2000,
) -> list[tuple[DesignPoint, float]]:
    """``n`` random feasible designs (uniform vector, random sampling times) with their criterion values."""
    out: list[tuple[DesignPoint, float]] = []
    tries = 0
    while len(out) < n and tries < max_tries:
        tries += 1
        z, t_samples = space.random_point(rng)
        point = DesignPoint(space.decode(z), t_samples)
        if point_status(objective, space, constraints, point) != OK:
            continue
        value = objective.evaluate_point(point)
        if np.isfinite(value):
            out.append((point, value))
    return out


def case_study_plant() -> Plant:
    """The case study's plant (the pinned data were simulated from it): Haldane substrate inhibition
    (eq 18, K_IS = 10 g/L) at the plant parameters, case-study noise."""
    from igbt_core.models.builtin import fedbatch_haldane
    from igbt_core.study.casestudy import case_study

    cs = case_study()
    return Plant(fedbatch_haldane(cs.K_IS), np.asarray(cs.plant_params, float), NoiseModel.case_study())


def _plant_checks(case: PrecisionCase, result: Any, seeds: int) -> dict[str, Any] | None:
    """The design run on the case study's plant, and on the model itself at the estimate (control)."""
    if not seeds:
        return None
    control = Plant(case.problem.model, 10.0**case.x_log10, case.problem.noise)
    return {
        "case_study_plant": precision_on_the_plant(case.problem, case.x_log10, case_study_plant(), result,
                                                   n_seeds=seeds),
        "model_at_estimate": precision_on_the_plant(case.problem, case.x_log10, control, result, n_seeds=seeds,
                                                    rerun_existing=True),
    }


def bench_precision(seed: int = 0, budget: int = 1000, n_random: int = 50, plant_seeds: int = 20) -> dict[str, Any]:
    """Gain in det(F_total) of the D-optimal fed-batch against repeating AV2 and the best random
    design; then the design run on the plant with ``plant_seeds`` noise seeds (predicted against
    realised RSE after it, :func:`~igbt_core.benchmarks.design_plant.precision_on_the_plant`)."""
    case = case_study_precision(seed)
    objective = precision_objective(case.problem, case.x_log10)
    t0 = time.perf_counter()
    result = design_experiment(
        objective,
        case.space,
        case.constraints,
        rng=np.random.default_rng(seed),
        baseline=case.repeat,
        settings=OptimiserSettings(budget=budget),
        seed=seed,
    )
    seconds = time.perf_counter() - t0
    randoms = random_feasible_designs(
        objective, case.space, case.constraints, n_random, np.random.default_rng(seed + 1)
    )
    best_random = max(v for _, v in randoms)
    return {
        "gain_vs_repeat": float(10 ** (result.criterion_value - result.baseline_value)),
        "gain_vs_random": float(10 ** (result.criterion_value - best_random)),
        "seconds": seconds,
        "log10_det": {
            "design": result.criterion_value,
            "repeat_AV2": result.baseline_value,
            "best_random": best_random,
            "existing_only": _existing_only(objective),
        },
        "random_designs": len(randoms),
        "evaluations": result.evaluations,
        "design": result.design.body(),
        "ci_before": {c.name: c.rse for c in result.precision.ci_before} if result.precision else None,
        "ci_after": {c.name: c.rse for c in result.precision.ci_after} if result.precision else None,
        "text": result.text,
        "plant": _plant_checks(case, result, plant_seeds),
    }


def _existing_only(objective: PrecisionObjective) -> float:
    from igbt_core.design.criteria import information_value

    return information_value(objective.fim_existing[0], "D")


# --------------------------------------------------------------------------------------------- discrimination

YEAST_NOISE = NoiseModel(a={"c_G": 0.05, "c_X": 0.04, "c_E": 0.05}, b={"c_G": 0.2, "c_X": 0.03, "c_E": 0.1})
FEDBATCH_PLANT = {
    "Y_SX": 5.0,
    "mu_maxX": 0.2,
    "K_SX": 6.0,
    "K_PX": 0.1,
    "Y_SP": 1.0,
    "mu_maxP": 0.01,
    "k_m": 1.0,
    "k_i": 0.5,
}


def yeast() -> ModelSpec:
    """A yeast/ethanol fed-batch (glucose G, biomass X, ethanol E, volume V): Monod growth on glucose,
    growth-associated ethanol (Crabtree), glucose feed ``u_G`` at ``c_G_in``."""
    return ModelSpec(
        name="yeast",
        description="Yeast on glucose with growth-associated ethanol formation (a design benchmark model).",
        states=(State("m_G", "g"), State("m_X", "g"), State("m_E", "g"), State("V", "L")),
        parameters=(
            Parameter("mu_max", 0.01, 2.0, "1/h", description="maximum specific growth rate"),
            Parameter("K_G", 1e-3, 100.0, "g/L", description="Monod constant on glucose"),
            Parameter("Y_GX", 0.5, 50.0, "g_G/g_X", description="glucose consumed per biomass formed"),
            Parameter("Y_EX", 0.1, 20.0, "g_E/g_X", description="ethanol formed per biomass formed"),
        ),
        inputs=("u_G",),
        constants={"c_G_in": 300.0},
        rates={"c_G": "m_G/V", "c_E": "m_E/V", "r_X": "mu_max*c_G/(c_G + K_G)"},
        derivatives={"m_G": "-Y_GX*r_X*m_X + u_G*c_G_in", "m_X": "r_X*m_X", "m_E": "Y_EX*r_X*m_X", "V": "u_G"},
        outputs={"c_G": "m_G/V", "c_X": "m_X/V", "c_E": "m_E/V"},
    ).validate()


YEAST_PLANT = {"mu_max": 0.35, "K_G": 0.5, "Y_GX": 8.0, "Y_EX": 3.5}


@dataclass(frozen=True)
class PairCase:
    """A near-equivalent pair: the base model, the plant (base + the true effect), the fit
    experiments it ran, the two rivals (effect, target) — the true one first — and the design space."""

    name: str
    base: ModelSpec
    plant: Plant
    experiments: tuple[Experiment, ...]
    rivals: tuple[tuple[str, str], tuple[str, str]]
    space: DesignSpace
    constraints: Constraints


def bench_experiment(
    id: str,
    x0: dict[str, float],
    t_end: float,
    dt: float,
    feed: Any = None,
    inp: str = "u_S",
    constants: dict[str, float] | None = None,
    role: str = "fit",
) -> Experiment:
    """A benchmark experiment: ``x0`` and V = 1 L, sampled every ``dt`` up to ``t_end``, one
    optional piecewise feed ``feed`` of input ``inp``."""
    return Experiment(
        id,
        {**x0, "V": 1.0},
        t_end,
        tuple(np.arange(dt, t_end + 1e-9, dt)),
        inputs={inp: feed} if feed else {},
        role=role,
        constants=constants or {},
    )


def pair_cases(samples: int = 12, pieces: int = 10) -> list[PairCase]:
    """The three benchmark pairs: maintenance vs death (fed-batch), product inhibition vs crowding
    (yeast/ethanol), exponential vs hyperbolic product inhibition (yeast/ethanol at low ethanol)."""
    fb, cs = fedbatch(), {"c_S_in": 200.0}
    plan = SamplingPlan(OUTPUTS, samples, min_spacing=1.0)
    maint = apply_effect(fb, "maintenance", "m_S")
    exps_a = (
        bench_experiment("F1", {"c_S": 2, "c_X": 2, "c_P": 0}, 100, 5, [[0, 100, 0.003]], constants=cs),
        bench_experiment("F2", {"c_S": 2, "c_X": 1, "c_P": 0}, 100, 5, [[0, 100, 0.002]], constants=cs),
    )
    a = PairCase(
        "maintenance vs death (fed-batch)",
        fb,
        Plant(maint, _theta(maint, {**FEDBATCH_PLANT, "m_s": 0.05}), NoiseModel.case_study()),
        exps_a,
        (("maintenance", "m_S"), ("death", "m_X")),
        DesignSpace(
            Experiment("next", {"c_S": 2.0, "c_X": 2.0, "c_P": 0.0, "V": 1.0}, 100.0, constants=cs),
            100.0,
            plan,
            pieces,
            (InputRange("u_S", 0.0, 0.009),),
            {"c_S": (0.5, 8.0), "c_X": (0.25, 8.0)},
        ),
        Constraints(max_volume=2.0, bounds={"c_S": (0.0, 40.0)}),
    )
    ye = yeast()
    inhib = apply_effect(ye, "product_inhibition", "r_X")
    exps_b = (
        bench_experiment("B1", {"c_G": 60, "c_X": 0.5, "c_E": 0}, 36, 3, inp="u_G"),
        bench_experiment("F1", {"c_G": 10, "c_X": 0.5, "c_E": 0}, 36, 3, [[4, 36, 0.004]], inp="u_G"),
    )
    b = PairCase(
        "product inhibition vs crowding (yeast/ethanol)",
        ye,
        Plant(inhib, _theta(inhib, {**YEAST_PLANT, "K_PIX": 15.0}), YEAST_NOISE),
        exps_b,
        (("product_inhibition", "r_X"), ("crowding", "r_X")),
        DesignSpace(
            Experiment("next", {"c_G": 10.0, "c_X": 0.5, "c_E": 0.0, "V": 1.0}, 36.0),
            36.0,
            SamplingPlan(("c_G", "c_X", "c_E"), samples, min_spacing=0.5),
            pieces,
            (InputRange("u_G", 0.0, 0.012),),
            {"c_G": (2.5, 100.0), "c_X": (0.125, 2.0)},
        ),
        Constraints(max_volume=2.0, bounds={"c_G": (0.0, 100.0)}),
    )
    expo = apply_effect(ye, "product_inhibition_exp", "r_X")
    exps_c = (
        bench_experiment("B1", {"c_G": 20, "c_X": 0.5, "c_E": 0}, 30, 2, inp="u_G"),
        bench_experiment("F1", {"c_G": 5, "c_X": 0.5, "c_E": 0}, 30, 2, [[4, 30, 0.002]], inp="u_G"),
    )
    c = PairCase(
        "exponential vs hyperbolic product inhibition (yeast/ethanol)",
        ye,
        Plant(expo, _theta(expo, {**YEAST_PLANT, "K_PEX": 15.0}), YEAST_NOISE),
        exps_c,
        (("product_inhibition_exp", "r_X"), ("product_inhibition", "r_X")),
        DesignSpace(
            Experiment("next", {"c_G": 20.0, "c_X": 0.5, "c_E": 0.0, "V": 1.0}, 30.0),
            30.0,
            SamplingPlan(("c_G", "c_X", "c_E"), samples, min_spacing=0.5),
            pieces,
            (InputRange("u_G", 0.0, 0.012),),
            {"c_G": (5.0, 100.0), "c_X": (0.125, 2.0)},
        ),
        Constraints(max_volume=2.0, bounds={"c_G": (0.0, 100.0)}),
    )
    return [a, b, c]


def _theta(spec: ModelSpec, values: dict[str, float]) -> np.ndarray:
    return np.array([values[n] for n in spec.parameter_names], dtype=float)


def pair_data(case: PairCase, seed: int) -> Problem:
    """The plant's noisy data on the case's fit experiments (noise seed ``seed``), posed for the base model."""
    rng = np.random.default_rng(seed)
    meas = []
    for e in case.experiments:
        meas += plant_measurements(
            case.plant, DesignPoint(e.with_t_out(()), {o: e.t_out for o in case.plant.noise.outputs}), rng
        )
    return Problem(case.base, [e.with_t_out(()) for e in case.experiments], meas, case.plant.noise)


def fitted_rivals(case: PairCase, data: Problem, seed: int) -> tuple[Rival, ...]:
    """Both rivals refitted as the diagnosis refits candidates (M5 base estimate, then
    :func:`~igbt_core.discovery.analyse_improvements` restricted to the two effects)."""
    x = fit_m5(data, seed, n_sim=300)
    result = analyse_improvements(
        data,
        x,
        rng=np.random.default_rng(seed + 100),
        effects=sorted({e for e, _ in case.rivals}),
        budget=RefitBudget(n_starts=2),
    )
    found = {(c.effect, c.target): c for c in result.ranking.candidates}
    out = []
    for effect, target in case.rivals:
        c = found[(effect, target)]
        out.append(rival(f"{effect}({target})", problem_for(c.spec, data), c.fit.x))
    return tuple(out)


def fixed_variants(case: PairCase, objective: DiscriminationObjective) -> list[tuple[str, DesignPoint, float, float]]:
    """The diagnosis's fixed perturbations of the fit experiments (``experiment_variants``), each
    sampled at the case's count of evenly spaced times, with their linearised (Buzzi-Ferraris) and
    robust (agreement gap) separations √T and √Δ in σ."""
    count = case.space.sampling.count
    out = []
    for desc, e in experiment_variants(case.base, case.experiments):
        times = uniform_times(e.t0, e.t_end, count)
        point = DesignPoint(e.with_t_out(()), {o: times for o in case.space.sampling.outputs})
        linear = float(np.sqrt(max(objective.evaluate_point(point), 0.0)))
        out.append((desc, point, linear, _robust(objective, point)))
    return out


def _robust(objective: DiscriminationObjective, point: DesignPoint) -> float:
    gaps = [b.agreement for b in objective.refit_outlook(point)]
    return float(np.sqrt(max(min(gaps), 0.0))) if gaps and all(np.isfinite(gaps)) else float("nan")


def _best(variants: list[tuple[str, DesignPoint, float, float]], k: int) -> tuple[str, DesignPoint, float, float]:
    """The variant with the largest separation ``v[k]`` (k = 2: linearised, 3: robust)."""

    def key(v: tuple[str, DesignPoint, float, float]) -> float:
        x = float(v[k])  # type: ignore[arg-type]
        return x if np.isfinite(x) else -np.inf

    return max(variants, key=key)


def bench_pair(
    case: PairCase, seed: int = 0, budget: int = 800, loop_seeds: int = 10, loop_budget: int = 400
) -> dict[str, Any]:
    """One pair: the optimised design against the fixed variants — ``separation_sigma``,
    ``fixed_variant_sigma`` and ``ratio`` in the linearised Buzzi-Ferraris σ (the best variant by it),
    ``robust_*`` by the agreement gap (the best variant by it, also the design's baseline and the
    fixed-variant loop's experiment) — then both closed loops (the plant runs the experiment with
    noise, both rivals refitted, ΔBIC after each round)."""
    data = pair_data(case, seed)
    rivals = fitted_rivals(case, data, seed)
    objective = discrimination_objective(rivals, case.plant.noise, np.random.default_rng(seed + 2))
    variants = fixed_variants(case, DiscriminationObjective(rivals, case.plant.noise))  # valued by BF and the gap
    desc, vpoint, _, vrobust = _best(variants, 3)  # the strongest variant: best worst-case separation
    vlinear = _best(variants, 2)
    t0 = time.perf_counter()
    result = design_experiment(
        objective,
        case.space,
        case.constraints,
        rng=np.random.default_rng(seed),
        baseline=Baseline(f"the best fixed variant ({desc})", vpoint),
        settings=OptimiserSettings(budget=budget),
        seed=seed,
    )
    seconds = time.perf_counter() - t0
    d = result.discrimination
    assert d is not None
    true = rivals[0].label

    def designed(current: Any, rnd: int) -> DesignPoint:
        if rnd == 1:
            return result.design
        obj = discrimination_objective(current, case.plant.noise, np.random.default_rng(seed + 2 + rnd))
        return design_experiment(
            obj,
            case.space,
            case.constraints,
            rng=np.random.default_rng(seed + rnd),
            settings=OptimiserSettings(budget=loop_budget),
        ).design

    def variant(current: Any, rnd: int) -> DesignPoint:
        if rnd == 1:
            return vpoint
        return _best(fixed_variants(case, DiscriminationObjective(tuple(current), case.plant.noise)), 3)[1]

    loops = {
        name: [run_loop(rivals, data, case.plant, true, propose, 1000 + s) for s in range(loop_seeds)]
        for name, propose in (("design", designed), ("fixed_variant", variant))
    }
    return {
        "name": case.name,
        "rivals": [r.label for r in rivals],
        "true": true,
        "current_delta_bic": rivals[1].bic - rivals[0].bic,
        "separation_sigma": d.separation_sigma,
        "fixed_variant_sigma": vlinear[2],
        "ratio": d.separation_sigma / vlinear[2] if vlinear[2] > 0 else None,
        "fixed_variant_linear_best": vlinear[0],
        "robust_separation_sigma": d.robust_separation_sigma,
        "fixed_variant_robust_sigma": vrobust,
        "robust_ratio": d.robust_separation_sigma / vrobust if vrobust > 0 else None,
        "fixed_variant": desc,
        "fixed_variants": [{"variant": v[0], "sigma": v[2], "robust_sigma": v[3]} for v in variants],
        "expected_delta_bic": [b.to_json() for b in d.expected_delta_bic],
        "part_most": [p.to_json() for p in d.part_most],
        "loop_correct": sum(o.correct for o in loops["design"]) if loop_seeds else None,
        "loop_median_delta_bic": float(np.median([o.delta_bic[0] for o in loops["design"]])) if loop_seeds else None,
        "fixed_variant_loop_median_delta_bic": (
            float(np.median([o.delta_bic[0] for o in loops["fixed_variant"]])) if loop_seeds else None
        ),
        "loop_seeds": loop_seeds or None,
        "loop_rounds": [o.rounds for o in loops["design"]],
        "loop_delta_bic": [[round(v, 2) for v in o.delta_bic] for o in loops["design"]],
        "fixed_variant_loop_correct": sum(o.correct for o in loops["fixed_variant"]) if loop_seeds else None,
        "fixed_variant_loop_rounds": [o.rounds for o in loops["fixed_variant"]],
        "fixed_variant_loop_delta_bic": [[round(v, 2) for v in o.delta_bic] for o in loops["fixed_variant"]],
        "seconds": seconds,
        "evaluations": result.evaluations,
        "design": result.design.body(),
        "text": result.text,
    }


def bench_discrimination(seed: int = 0, budget: int = 800, loop_seeds: int = 10) -> list[dict[str, Any]]:
    """:func:`bench_pair` for every case of :func:`pair_cases`."""
    return [bench_pair(case, seed, budget, loop_seeds) for case in pair_cases()]


def bench_design(seed: int = 0, budget: int = 1000, loop_seeds: int = 10) -> dict[str, Any]:
    """The ``igbt bench design --json`` contract: precision and discrimination figures, one run."""
    t0 = time.perf_counter()
    out: dict[str, Any] = {
        "precision": bench_precision(seed, budget),
        "discrimination": bench_discrimination(seed, 800, loop_seeds),
    }
    out["seconds"] = time.perf_counter() - t0
    out["load_average_1min"] = os.getloadavg()[0]
    out["cpu_count"] = os.cpu_count()
    return out


if __name__ == "__main__":  # pragma: no cover
    print(json.dumps(bench_design(), indent=1, default=float))

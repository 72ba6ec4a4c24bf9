"""The BioLector worked example's results (issue 17, docs/real-data.md): rerun with
``python -m igbt_core.benchmarks.biolector --out docs/results/biolector.json``.

* **joint**: one re-identification (the service's ``reidentify``) of all 32 wells, the scatter
  calibration shared, μ_max per strain, with 95 % Wald CIs;
* **held_out**: the same fit on 6 wells per strain (two per strain drawn with the seeded
  generator) and the prediction of the other 8: NRMSE (eq 23) and the coverage of the 95 %
  confidence band (parameters only) and of the 95 % prediction band (parameters and the noise
  model's σ);
* **per_well**: each well fitted alone (μ_max and the calibration free), the spread of the
  per-well estimates against the joint CIs;
* **independent**: per well, the ``pseudobatch`` transformation of the scatter (raw, and with the
  joint fit's offset subtracted) with a log-linear regression over the feeding phase, and the
  exponential feed's set rate from the accumulated-feed series.

``pseudobatch`` is used here only (the independent check); the example itself reads the CSV.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from igbt_core.estimation.config import StudyConfig
from igbt_core.estimation.estimate import Estimate
from igbt_core.estimation.metrics import nrmse as nrmse_eq23
from igbt_core.estimation.online import reidentify
from igbt_core.estimation.problem import Measurement
from igbt_core.models.spec import ModelSpec
from igbt_core.realdata import biolector as bl
from igbt_core.simulate.experiment import Experiment
from igbt_core.study.dataset import experiment_from_body

__all__ = [
    "apparent_growth_rate",
    "feed_rate",
    "fit",
    "held_out",
    "independent",
    "joint",
    "per_well",
    "run",
    "study_config",
]

Z95 = 1.959963984540054
#: the late feeding phase (h): the log-linear regression from here on as well
LATE = 12.0


# ------------------------------------------------------------------------ the independent check
def feed_rate(well: bl.Well) -> tuple[float, float]:
    """``(F0, μ_feed)`` of ``A(t) = F0/μ·(exp(μt) − 1)`` fitted to the accumulated feed (mL, h)."""
    from scipy.optimize import curve_fit

    def accumulated(t: np.ndarray, f0: float, mu: float) -> np.ndarray:
        return np.asarray(f0 / mu * np.expm1(mu * t))

    (f0, mu), _ = curve_fit(accumulated, well.t, well.accumulated_ml, p0=[well.accumulated_ml[-1] / 100.0, 0.1])
    return float(f0), float(mu)


def sample_column(well: bl.Well) -> np.ndarray:
    """The sample-volume column (mL at each reading, 0 where none was withdrawn)."""
    sample = np.zeros_like(well.t)
    for t, v in well.withdrawals:
        sample[int(np.searchsorted(well.t, t))] = v
    return sample


def apparent_growth_rate(well: bl.Well, offset: float = 0.0, t_min: float = 0.0) -> float:
    """The slope of ln(pseudo-batch biomass) on t over the feeding phase (t ≥ ``t_min``), the
    pseudo-batch biomass being ``pseudobatch.pseudobatch_transform`` of ``scatter − offset``."""
    from pseudobatch import pseudobatch_transform

    pseudo = pseudobatch_transform(well.scatter - offset, well.volume_ml, well.accumulated_ml, 0.0,
                                   sample_column(well))
    keep = (well.t >= t_min) & (pseudo > 0)
    return float(np.polyfit(well.t[keep], np.log(pseudo[keep]), 1)[0])


def independent(wells: Sequence[bl.Well], offset: float, joint_fit: Fit | None = None) -> dict[str, Any]:
    """Per well and per strain (mean, SD): the apparent growth rates and the feed's set rate; with
    ``joint_fit``, also the same transformation and regression applied to the fit's predicted
    scatter (``apparent_mu_model``: the growth rate the fitted Monod model realises over the
    feeding phase, comparable with the data's, unlike μ_max). ``*_late``: the regression from
    ``LATE`` h on."""
    predicted = _predict(joint_fit, wells) if joint_fit is not None else {}
    rows: list[dict[str, Any]] = []
    for w in wells:
        row = {"well": w.id, "group": w.group, "feed_mu": feed_rate(w)[1],
               "apparent_mu_raw": apparent_growth_rate(w), "apparent_mu_offset": apparent_growth_rate(w, offset),
               "apparent_mu_offset_late": apparent_growth_rate(w, offset, t_min=LATE)}
        if w.id in predicted:
            model = replace(w, scatter=predicted[w.id])
            row["apparent_mu_model"] = apparent_growth_rate(model, offset)
            row["apparent_mu_model_late"] = apparent_growth_rate(model, offset, t_min=LATE)
        rows.append(row)
    keys = [k for k in rows[0] if k.startswith(("feed_mu", "apparent_mu"))]
    by_group: dict[str, dict[str, Any]] = {}
    for g in sorted({r["group"] for r in rows}):
        mine = [r for r in rows if r["group"] == g]
        by_group[g] = {k: _mean_sd([r[k] for r in mine]) for k in keys}
    return {"offset_subtracted": offset, "late_from_h": LATE, "wells": rows, "groups": by_group}


def _mean_sd(values: Sequence[float]) -> dict[str, float]:
    v = np.asarray(values, dtype=float)
    return {"mean": float(v.mean()), "sd": float(v.std(ddof=1)) if v.size > 1 else 0.0, "n": int(v.size)}


# ----------------------------------------------------------------------------------- the fits
def study_config(groups: Sequence[str] | None, *, n_sim: int = 200, n_ref: int = 3, seed: int = 0,
                 model: ModelSpec | None = None) -> StudyConfig:
    """The example's study config (``study.json``) for the wells of ``groups`` (``None``: every
    parameter shared, e.g. one well alone)."""
    data = bl.study_json(bl.replicate_noise(bl.load_wells()), groups or ()) | {"n_sim": n_sim, "n_ref": n_ref,
                                                                               "seed": seed}
    if not groups:
        data.pop("per_group")
    return StudyConfig.from_json(data, model=model or ModelSpec.from_json(bl.model_json()))


def experiments_of(wells: Sequence[bl.Well], roles: Mapping[str, str] | None = None,
                   *, grouped: bool = True) -> list[Experiment]:
    out = []
    for i, w in enumerate(wells):
        body = bl.experiment_body(w, role=(roles or {}).get(w.id, "fit"))
        if not grouped:
            body.pop("group")
        out.append(experiment_from_body(body, f"experiments[{i}]"))
    return out


def measurements_of(wells: Sequence[bl.Well]) -> list[Measurement]:
    return [Measurement(w.id, float(t), bl.SCATTER, float(y), None) for w in wells
            for t, y in zip(w.t, w.scatter, strict=True)]


@dataclass(frozen=True)
class Fit:
    """One re-identification and its cost."""

    estimate: Estimate
    seconds: float
    config: StudyConfig


def fit(config: StudyConfig, experiments: Sequence[Experiment], measurements: Sequence[Measurement]) -> Fit:
    t0 = time.perf_counter()
    estimate, _ = reidentify(config, experiments, measurements, None)
    return Fit(estimate, time.perf_counter() - t0, config)


def _parameters(estimate: Estimate) -> dict[str, Any]:
    return {name: {"value": p.value, "ci95": list(p.ci95) if p.ci95 else None, "log10_sd": p.log10_sd,
                   "practically_identifiable": p.practically_identifiable,
                   "ci95_clipped_to_prior": p.ci95_clipped_to_prior, "prior": list(p.prior_bounds)}
            for name, p in estimate.parameters.items()}


def _fit_json(f: Fit) -> dict[str, Any]:
    e = f.estimate
    return {"status": str(e.status), "objective": e.objective, "n_measurements": e.n_measurements,
            "nrmse_mean": e.nrmse_mean, "seconds": f.seconds, "parameters": _parameters(e),
            "nrmse": {k: dict(v) for k, v in e.nrmse.items()}, "timings": dict(e.timings),
            "m_id": None if e.m_id is None else {"parameters": list(e.m_id.parameters),
                                                 "matrix": e.m_id.matrix.tolist(), "assumption": e.m_id.assumption}}


def joint(wells: Sequence[bl.Well], **settings: Any) -> tuple[Fit, dict[str, Any]]:
    groups = sorted({w.group for w in wells})
    f = fit(study_config(groups, **settings), experiments_of(wells), measurements_of(wells))
    return f, _fit_json(f) | {"wells": len(wells), "residuals": residual_summary(f, wells)}


def residual_summary(f: Fit, wells: Sequence[bl.Well]) -> dict[str, Any]:
    """Weighted residuals by phase (thirds of the feeding time) over all fitted wells: mean
    (bias) and RMS, in units of the noise model's σ — the residual plot in numbers."""
    pred = _predict(f, wells)
    noise = f.config.noise
    rows: dict[str, list[float]] = {"early": [], "middle": [], "late": []}
    for w in wells:
        y = pred[w.id]
        sigma = noise.a[bl.SCATTER] * np.abs(y) + noise.b[bl.SCATTER]
        r = (w.scatter - y) / sigma
        for name, part in zip(rows, np.array_split(np.arange(w.t.size), 3), strict=True):
            rows[name].extend(r[part].tolist())
    return {k: {"mean": float(np.mean(v)), "rms": float(np.sqrt(np.mean(np.square(v))))} for k, v in rows.items()}


def _predict(f: Fit, wells: Sequence[bl.Well], with_bands: bool = False) -> dict[str, Any]:
    """The estimate's scatter (and its 95 % band) at each well's reading times."""
    from igbt_core.estimation.online import predict

    e = f.estimate
    values = {k: p.value for k, p in e.parameters.items()}
    exps = {x.id: x for x in experiments_of(wells)}
    out: dict[str, Any] = {}
    for w in wells:
        traj = predict(f.config, values, e.covariance_log10 if with_bands else None, exps[w.id], t_grid=w.t.tolist())
        band = traj.outputs[bl.SCATTER]
        out[w.id] = (band.y, band.lo, band.hi) if with_bands else band.y
    return out


def held_out(wells: Sequence[bl.Well], rng: np.random.Generator, per_strain: int = 2,
             **settings: Any) -> dict[str, Any]:
    """Fit on all but ``per_strain`` wells of each strain (drawn with ``rng``), predict those."""
    groups = sorted({w.group for w in wells})
    held = []
    for g in groups:
        ids = sorted(w.id for w in wells if w.group == g)
        held += [str(i) for i in rng.choice(ids, size=per_strain, replace=False)]
    fit_wells = [w for w in wells if w.id not in held]
    test_wells = [w for w in wells if w.id in held]
    f = fit(study_config(groups, **settings), experiments_of(fit_wells), measurements_of(fit_wells))
    pred = _predict(f, test_wells, with_bands=True)
    noise = f.config.noise
    per_well: dict[str, dict[str, Any]] = {}
    inside_conf, inside_pred, n = 0, 0, 0
    for w in test_wells:
        y, lo, hi = pred[w.id]
        sigma = noise.a[bl.SCATTER] * np.abs(y) + noise.b[bl.SCATTER]
        half = np.nan_to_num((hi - lo) / 2.0)
        pred_half = np.sqrt(half**2 + (Z95 * sigma) ** 2)
        in_conf = (w.scatter >= lo) & (w.scatter <= hi)
        in_pred = np.abs(w.scatter - y) <= pred_half
        nrmse = nrmse_eq23(y, w.scatter)
        per_well[w.id] = {"group": w.group, "nrmse": nrmse, "coverage_confidence": float(in_conf.mean()),
                          "coverage_prediction": float(in_pred.mean()),
                          "mean_residual": float(np.mean(w.scatter - y))}
        inside_conf += int(in_conf.sum())
        inside_pred += int(in_pred.sum())
        n += w.t.size
    return {"held_out": held, "fit": _fit_json(f), "wells": per_well, "points": n,
            "nrmse_mean": float(np.mean([v["nrmse"] for v in per_well.values()])),
            "coverage_confidence": inside_conf / n, "coverage_prediction": inside_pred / n}


def per_well(wells: Sequence[bl.Well], joint_fit: Fit, **settings: Any) -> dict[str, Any]:
    """Each well fitted alone (``replicates.separate_fits``: μ_max and the calibration its own),
    and the spread of the per-well estimates against the joint CIs (``replicate_scatter``: per
    strain for μ_max, over all wells for the shared parameters)."""
    from igbt_core.estimation.replicates import replicate_scatter, separate_fits

    t0 = time.perf_counter()
    separate = separate_fits(study_config(None, **settings), experiments_of(wells, grouped=False),
                             measurements_of(wells))
    seconds = time.perf_counter() - t0
    rows = replicate_scatter(joint_fit.estimate.parameters, {k: e.parameters for k, e in separate.items()},
                             {w.id: w.group for w in wells}, joint_fit.config.per_group)
    return {
        "seconds": seconds,
        "wells": {k: {"group": next(w.group for w in wells if w.id == k), "status": str(e.status),
                      "nrmse_mean": e.nrmse_mean, "parameters": {n: p.value for n, p in e.parameters.items()},
                      "log10_sd": {n: p.log10_sd for n, p in e.parameters.items()}} for k, e in separate.items()},
        "against_joint": {r.joint_name: {"group": r.group, "joint": r.joint_value, "joint_ci95": r.joint_ci95,
                                         "joint_log10_sd": r.joint_log10_sd, "values": list(r.values),
                                         "sd_between_log10": r.sd_between, "inside_ci": r.inside_ci, "n": r.n,
                                         "excess": r.excess} for r in rows},
    }


# ----------------------------------------------------------------------------------- the run
def run(out: Path, *, seed: int = 0, parts: Sequence[str] = ("joint", "independent", "held_out", "per_well"),
        n_sim: int = 200, n_ref: int = 3) -> dict[str, Any]:
    """Compute ``parts`` and write them into ``out`` (JSON; the other parts already there are kept)."""
    wells = bl.load_wells()
    settings = {"n_sim": n_sim, "n_ref": n_ref, "seed": seed}
    result: dict[str, Any] = json.loads(out.read_text()) if out.exists() else {}
    result["settings"] = settings | {"feed_every": bl.FEED_EVERY}
    joint_fit = None
    if "joint" in parts or "per_well" in parts:
        joint_fit, result["joint"] = joint(wells, **settings)
        _write(out, result)
    offset = (result.get("joint", {}).get("parameters", {}).get("offset", {}) or {}).get("value")
    if "independent" in parts:
        result["independent"] = independent(wells, float(offset) if offset else 0.0, joint_fit)
        _write(out, result)
    if "held_out" in parts:
        result["held_out"] = held_out(wells, np.random.default_rng(seed), **settings)
        _write(out, result)
    if "per_well" in parts and joint_fit is not None:
        result["per_well"] = per_well(wells, joint_fit, **settings)
        _write(out, result)
    return result


def _write(out: Path, result: Mapping[str, Any]) -> None:
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=1, default=_json_default) + "\n")


def _json_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    raise TypeError(type(value).__name__)


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--out", default="docs/results/biolector.json")
    p.add_argument("--parts", default="joint,independent,held_out,per_well",
                   help="comma-separated: joint, independent, held_out, per_well")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--nsim", type=int, default=200)
    p.add_argument("--nref", type=int, default=3)
    args = p.parse_args(argv)
    run(Path(args.out), seed=args.seed, parts=tuple(args.parts.split(",")), n_sim=args.nsim, n_ref=args.nref)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""``igbt casestudy``, ``igbt fit`` and ``igbt reproduce``: the pinned case study and the paper's study."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

from service.cli._common import (
    Command,
    argument,
    check_counts,
    load_dataset_arg,
    load_model,
    print_result,
    read_json,
    require,
)

__all__ = ["CASESTUDY", "FIT", "REPRODUCE", "nrmse_case_study"]


def _case_problem(kind: str = "noisy") -> Any:
    from igbt_core.estimation.noise import NoiseModel
    from igbt_core.estimation.problem import Problem, measurements_from_tables
    from igbt_core.models import fedbatch
    from igbt_core.study import casestudy as cs

    data = cs.load_data(kind)
    fit = {e.id for e in cs.experiments() if e.role == "fit"}
    meas = measurements_from_tables({k: v for k, v in data.items() if k in fit})
    return Problem(fedbatch(), cs.experiments(), meas, NoiseModel.case_study()), data


def nrmse_case_study(theta: Any, data: dict[str, Any] | None = None) -> tuple[float, dict[str, dict[str, float]]]:
    """NRMSE (eqs 23–24) of the candidate at θ over AV1, AV2 and CV against the noisy data."""
    from igbt_core.estimation.metrics import nrmse_table, nrmse_total
    from igbt_core.models import fedbatch
    from igbt_core.simulate import simulate
    from igbt_core.study import casestudy as cs

    data = data or cs.load_data("noisy")
    exps = cs.experiments()
    res = simulate(fedbatch(), theta, exps)
    pred = {
        e.id: {o: res.y[0, i, : res.nout[i], j] for j, o in enumerate(res.output_names)} for i, e in enumerate(exps)
    }
    meas = {e.id: {o: data[e.id][o] for o in res.output_names} for e in exps}
    table = nrmse_table(pred, meas)
    return float(nrmse_total(table)), table


def _cmd_casestudy(args: argparse.Namespace) -> int:
    import numpy as np

    from igbt_core.models import fedbatch_haldane
    from igbt_core.simulate import SimOptions, simulate
    from igbt_core.study import casestudy as cs

    if args.what == "data":
        study = cs.case_study()
        res = simulate(
            fedbatch_haldane(study.K_IS),
            study.plant_params,
            cs.experiments(),
            options=SimOptions(rtol=1e-10, atol=1e-12),
        )
        clean = cs.load_data("clean")
        report: dict[str, Any] = {"experiments": {}, "tolerance_relative": 1e-6}
        ok = True
        out_dir = Path(args.out) if args.out else None
        if out_dir:
            out_dir.mkdir(parents=True, exist_ok=True)
        for i, e in enumerate(cs.experiments()):
            n = int(res.nout[i])
            y = res.y[0, i, :n]
            ref = np.stack([clean[e.id][o] for o in cs.OUTPUTS], axis=1)
            rel = np.abs(y - ref) / np.maximum(np.abs(ref), 1e-3)
            report["experiments"][e.id] = {"samples": n, "max_relative_difference": float(rel.max())}
            ok &= bool(rel.max() <= 1e-6)
            if out_dir:
                header = "t_h,c_S_g_per_L,c_X_g_per_L,c_P_g_per_L"
                np.savetxt(
                    out_dir / f"{e.id}_clean.csv",
                    np.c_[res.t_out[i, :n], y],
                    delimiter=",",
                    header=header,
                    comments="",
                    fmt="%.10g",
                )
        report["match"] = ok
        report["noisy_data"] = str(cs.DATA_DIR / "data")
        print_result(report, args.json, lambda d: json.dumps(d, indent=1))
        return 0 if ok else 1
    if args.what == "pseudo-true":
        from igbt_core.study.pseudo_true import pseudo_true

        data = pseudo_true(np.random.default_rng(args.seed))
        print_result(data, args.json, lambda d: json.dumps(d, indent=1))
        return 0
    return 2


def _dataset_problem(args: argparse.Namespace) -> Any:
    """The fit experiments of ``--dataset`` with ``--model`` and the noise model of ``--config``
    (a study.json as ``igbt petab import`` writes it; default: the case study's Table II)."""
    from igbt_core.estimation.config import StudyConfig
    from igbt_core.estimation.problem import Problem

    require(args.model is not None, "model", "required with --dataset (a ModelSpec JSON file or a built-in name)")
    raw = read_json(args.config, "config") if args.config else {}
    ds = load_dataset_arg(args.dataset)
    spec = load_model(args.model)
    with argument("config"):
        config = StudyConfig.from_json({k: v for k, v in raw.items() if k != "model"}, model=spec)
    fit = {e.id for e in ds.experiments if e.role == "fit"}
    meas = [m for m in ds.measurements if m.experiment_id in fit]
    with argument("dataset"):  # per_group: the expanded model and the experiments' group indicators
        exps = config.assign_groups([e for e in ds.experiments if e.role == "fit"])
        return Problem(config.model, exps, meas, config.noise), config


def _cmd_fit(args: argparse.Namespace) -> int:
    check_counts(args, (("nsim", 0), ("nref", 1), ("budget", 1)))
    require(args.dataset is not None or (args.model is None and args.config is None), "dataset",
            "required with --model/--config (the case study is fitted without all three)")
    require(args.dataset is None or args.m_id != "table3", "m_id", "table3 is the case study's; use computed")
    args.m_id = args.m_id or ("computed" if args.dataset is not None else "table3")
    import numpy as np

    from igbt_core.estimation.methods import identify, preset
    from igbt_core.study import casestudy as cs

    if args.dataset is not None:
        (problem, config), data = _dataset_problem(args), None
    else:
        (problem, data), config = _case_problem(), None
    overrides: dict[str, Any] = {}
    if args.nsim is not None:
        overrides["n_sim"] = args.nsim
    if args.nref is not None:
        overrides["n_ref"] = args.nref
    if args.budget is not None:
        overrides["budget"] = args.budget
    if args.solver:
        overrides["solver"] = args.solver
    with argument("nsim"):  # the remaining refusal of a method's settings: tightening needs n_sim ≥ 1
        cfg = preset(args.method, **overrides)
    if args.m_id == "table3":
        m_id = cs.case_study().m_id_table3
    elif config is not None and config.per_group:  # the group indicators are known constants (groups.PerGroup.m_id)
        m_id = config.computed_m_id()[0]
    else:
        from igbt_core.identifiability import structural_identifiability

        m_id = structural_identifiability(problem.model.to_symbolic()).m_id
    t0 = time.perf_counter()
    result = identify(problem, cfg, np.random.default_rng(args.seed), m_id=m_id, seed=args.seed)
    out = result.to_json(problem.parameter_names)
    out["seconds"] = time.perf_counter() - t0
    if data is not None:
        total, table = nrmse_case_study(result.theta, data)
        out["nrmse_total"] = total
        out["nrmse"] = table
    out["m_id_source"] = args.m_id

    def human(d: dict[str, Any]) -> str:
        nrmse = f", NRMSE_total = {d['nrmse_total']:.3f}" if "nrmse_total" in d else ""
        lines = [
            f"{d['method']} seed {d['seed']}: Φ = {d['objective']:.4f}{nrmse},"
            f" N_eval = {d['n_eval']} ({d['n_eval_screening']} screening), {d['seconds']:.2f} s"
        ]
        lines += [f"  {k:<8} {v:.6g}" for k, v in d["parameters"].items()]
        return "\n".join(lines)

    print_result(out, args.json, human)
    return 0


def _add_casestudy(sub: Any) -> argparse.ArgumentParser:
    p: argparse.ArgumentParser = sub.add_parser(
        "casestudy", help="the pinned case study: regenerate data, pseudo-true parameters"
    )
    p.add_argument("what", choices=["data", "pseudo-true"])
    p.add_argument("--out", help="(data) also write the regenerated clean CSVs here")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true")
    return p


def _add_fit(sub: Any) -> argparse.ArgumentParser:
    p: argparse.ArgumentParser = sub.add_parser(
        "fit", help="one identification on the case study's noisy AV1+AV2 data, or on a dataset directory")
    p.add_argument("--method", default="M5", choices=["M1", "M2", "M3", "M4", "M5", "M6"])
    p.add_argument("--dataset", default=None,
                   help="a dataset directory (its fit experiments) instead of the case study")
    p.add_argument("--model", default=None, help="(with --dataset) a ModelSpec JSON file or a built-in model name")
    p.add_argument("--config", default=None, help="(with --dataset) a study.json: its noise model (default Table II)")
    p.add_argument("--nsim", type=int, default=None, help="screening budget N_sim (M3–M6)")
    p.add_argument("--nref", type=int, default=None, help="multi-start count N_ref")
    p.add_argument("--budget", type=int, default=None, help="cap on the total N_eval (matched comparisons)")
    p.add_argument("--solver", choices=["least_squares", "gradient"], default=None)
    p.add_argument("--m-id", choices=["table3", "computed"], default=None,
                   help="M_id: Table III (the case study's default) or computed (a dataset's default and only choice)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true")
    return p


def _scheduler_arg(value: str) -> str:
    if value == "local" or (value.startswith("tcp://") and len(value) > len("tcp://")):
        return value
    raise argparse.ArgumentTypeError(f"expected 'local' or tcp://host:port, not {value!r}")


def _cmd_reproduce(args: argparse.Namespace) -> int:
    check_counts(args, (("runs", 1), ("workers", 1), ("seed0", 0)))
    from igbt_core.estimation.methods import preset
    from igbt_core.study.reproduce import reproduce

    for method in args.methods.split(","):
        with argument("methods"):
            require(bool(method.strip()), "", f"an empty method name in {args.methods!r}")
            preset(method)
    summary = reproduce(
        args.out,
        runs=args.runs,
        methods=tuple(args.methods.split(",")),
        grid=not args.no_grid,
        matched_budget=not args.no_matched,
        workers=args.workers,
        scheduler=args.scheduler,
        seed0=args.seed0,
    )
    print_result(summary, args.json, lambda d: json.dumps(d, indent=1, default=str))
    return 0


def _add_reproduce(sub: Any) -> argparse.ArgumentParser:
    p: argparse.ArgumentParser = sub.add_parser(
        "reproduce", help="the paper's Monte-Carlo study: Table IV and Figs 1–4"
    )
    p.add_argument("--runs", type=int, default=100)
    p.add_argument("--out", default="docs/results")
    p.add_argument("--methods", default="M1,M2,M3,M4,M5,M6")
    p.add_argument(
        "--workers",
        type=int,
        default=2,
        help="local worker processes (1: in this process); with --scheduler local, Dask workers",
    )
    p.add_argument(
        "--scheduler",
        default=None,
        type=_scheduler_arg,
        help="run the tasks on Dask: 'local' (a LocalCluster on 127.0.0.1) or tcp://host:port",
    )
    p.add_argument("--seed0", type=int, default=0)
    p.add_argument("--no-grid", action="store_true", help="only the headline settings, not the N_sim grid")
    p.add_argument("--no-matched", action="store_true", help="skip the equal-N_eval comparison")
    p.add_argument("--json", action="store_true")
    return p


CASESTUDY = Command("casestudy", _add_casestudy, _cmd_casestudy)
FIT = Command("fit", _add_fit, _cmd_fit)
REPRODUCE = Command("reproduce", _add_reproduce, _cmd_reproduce)

"""The ``igbt`` command line. ``--json`` output is a contract for scripts."""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

__all__ = ["main"]


def _print(data: dict[str, Any], as_json: bool, human: Callable[[dict[str, Any]], str]) -> None:
    if as_json:
        print(json.dumps(data, indent=1, default=_json_default))
    else:
        print(human(data))


def _json_default(obj: Any) -> Any:
    import numpy as np

    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def _load_model(name: str) -> Any:
    from igbt_core.models import ModelSpec, get_builtin

    path = Path(name)
    if path.suffix == ".json" or path.exists():
        return ModelSpec.from_json(path.read_text())
    return get_builtin(name)


# ----------------------------------------------------------------------------- identifiability
def _cmd_identifiability(args: argparse.Namespace) -> int:
    import numpy as np

    from igbt_core.identifiability import structural_identifiability

    spec = _load_model(args.model)
    raw: str = args.initial_conditions
    known: str | list[str] = raw
    if raw not in ("unknown", "known"):
        known = [s.strip() for s in raw.split(",") if s.strip()]
    t0 = time.perf_counter()
    result = structural_identifiability(
        spec.to_symbolic(), initial_conditions=known, rng=np.random.default_rng(args.seed)
    )
    data = result.to_json()
    data["model"] = spec.name
    data.setdefault("seconds", time.perf_counter() - t0)

    def human(d: dict[str, Any]) -> str:
        lines = [f"model {d['model']}: {d['assumption']}", ""]
        params = d["parameters"]
        width = max(len(p) for p in params)
        lines.append(" " * width + "  " + "  ".join(f"{o:>5}" for o in d["outputs"]))
        for j, p in enumerate(params):
            row = "  ".join(f"{'X' if d['m_id'][i][j] else '.':>5}" for i in range(len(d["outputs"])))
            lines.append(f"{p:<{width}}  {row}")
        lines.append("")
        lines.append("ranks: " + ", ".join(f"{o}={d['ranks'][o]}" for o in d["outputs"]))
        lines.append("Lie derivatives: " + ", ".join(f"{o}={d['n_derivatives'][o]}" for o in d["outputs"]))
        lines.append(f"time: {d['seconds']:.3f} s")
        return "\n".join(lines)

    _print(data, args.json, human)
    return 0


# ----------------------------------------------------------------------------- bench
def _cmd_bench(args: argparse.Namespace) -> int:
    if args.what == "simulate":
        from igbt_core.benchmarks.simulate import bench_simulate
        from igbt_core.simulate import SimOptions

        say = (lambda m: print(f"# {m}", file=sys.stderr)) if not args.json else None
        data = bench_simulate(
            n=args.samples,
            seed=args.seed,
            repeats=args.repeats,
            options=SimOptions(rtol=args.rtol, atol=args.atol),
            progress=say,
        )

        def human(d: dict[str, Any]) -> str:
            s, g = d["screening"], d["sensitivities"]
            return "\n".join(
                [
                    f"screening {s['samples']} samples × {s['experiments']} experiments (median of {s['repeats']}):",
                    f"  igbt     {s['seconds'] * 1e3:9.1f} ms   infeasible {s['infeasible']}",
                    f"  baseline {s['baseline_seconds'] * 1e3:9.1f} ms   infeasible {s['baseline_infeasible']}"
                    f"   (scipy solve_ivp LSODA, numpy RHS)",
                    f"  speedup  {s['speedup']:9.1f} ×",
                    f"  max error {s['max_error_sigma']:.2e} σ (baseline {s['baseline_max_error_sigma']:.2e} σ);"
                    f" within 0.01 σ: {100 * s['fraction_within_0.01_sigma']:.2f} % of samples",
                    f"  reference infeasible {s['reference_infeasible']}, falsely rejected {s['false_infeasible']}",
                    f"sensitivities ({g['dimension']}-dim, 3 experiments):",
                    f"  igbt     {g['seconds'] * 1e3:9.3f} ms",
                    f"  baseline {g['baseline_seconds'] * 1e3:9.3f} ms",
                    f"  speedup  {g['speedup']:9.1f} ×   max error {g['max_error_sigma']:.2e} σ per unit log10 θ",
                    f"new model variant: screening can start after {d['compile']['states_ready_seconds']:.2f} s,"
                    f" sensitivities ready after {d['compile']['ready_seconds']:.2f} s (compiled while 1000 samples"
                    f" screen); cached in a fresh process {d['compile']['cached_seconds']:.3f} s",
                    f"M_id of the case study: {d['identifiability']['seconds']:.3f} s",
                ]
            )

        from igbt_core.benchmarks.compile import bench_compile
        from igbt_core.benchmarks.identifiability import bench_identifiability

        data["compile"] = bench_compile()
        data["identifiability"] = bench_identifiability()
        _print(data, args.json, human)
        return 0
    if args.what == "scaling":
        from igbt_core.benchmarks.scaling import bench_scaling

        data = bench_scaling(runs=args.runs, repeats=args.repeats)

        def human_scaling(d: dict[str, Any]) -> str:
            med, sp = d["median_seconds"], d["speedup_vs_serial"]
            label = {"serial": "in process, serial", "pool_2": "local pool, 2 procs", "dask_1": "Dask, 1 worker",
                     "dask_2": "Dask, 2 workers"}
            return "\n".join(
                [
                    f"igbt reproduce: {d['runs']} × {d['method']} (N_sim {d['n_sim']}) identifications,"
                    f" median of {d['repeats']} (mean task {d['mean_task_seconds']:.3f} s):",
                    *(
                        f"  {label[k]:<20} {med[k]:7.2f} s   {sp[k]:.2f}× serial"
                        f"   records identical to serial: {d['identical_to_serial'][k]}"
                        for k in med
                    ),
                    f"  Dask 2 vs 1 worker   {d['speedup_dask_2_vs_1']:.2f}×;"
                    f" per-task overhead {d['per_task_overhead_ms']:.2f} ms",
                ]
            )

        _print(data, args.json, human_scaling)
        return 0
    if args.what == "improve":
        from igbt_core.benchmarks.improve import bench_improve

        data = bench_improve(repeats=args.repeats)
        _print(data, args.json, lambda d: json.dumps(d, indent=1, default=str))
        return 0
    if args.what == "service":
        from .bench import bench_service

        data = bench_service(
            clients=args.clients, requests=args.requests, cold_points=args.cold_points, interval=args.interval
        )

        def human_service(d: dict[str, Any]) -> str:
            i, w, c = d["ingest"], d["warm_update"], d["cold_reidentification"]
            sat = d["ingest_saturation"]
            gap = d["objective_relative_gap_warm_minus_cold"]
            return "\n".join(
                [
                    f"ingest, {i['clients']} concurrent clients × {i['requests_per_client']} posts over loopback,"
                    f" each every {i['interval_s']:g} s ({i['offered_per_s']:.0f}/s offered):",
                    f"  p50 {i['p50_ms']:.1f} ms   p90 {i['p90_ms']:.1f} ms   p99 {i['p99_ms']:.1f} ms"
                    f"   max {i['max_ms']:.1f} ms   unanswered {i['transport_errors']}",
                    f"saturation (each client re-posts at once): {sat['throughput_per_s']:.0f} posts/s,"
                    f" p50 {sat['p50_ms']:.0f} ms, p99 {sat['p99_ms']:.0f} ms, unanswered {sat['transport_errors']}",
                    f"POST → updated estimate while streaming the case study ({w['points']} points):",
                    f"  warm median {w['median_s']:.3f} s (compute {w['compute_median_s']:.3f} s),"
                    f" p90 {w['p90_s']:.3f} s",
                    f"  cold full re-identification per point: median {c['median_s']:.3f} s ({c['points']} points)",
                    f"  speedup {d['speedup_warm_vs_cold']:.1f} ×; Φ warm vs cold: median relative gap"
                    f" {gap['median']:+.2e}, worst {gap['max']:+.2e}",
                ]
            )

        _print(data, args.json, human_service)
        return 0
    print(f"unknown benchmark {args.what!r}", file=sys.stderr)
    return 2


# ----------------------------------------------------------------------------- case study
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
        _print(report, args.json, lambda d: json.dumps(d, indent=1))
        return 0 if ok else 1
    if args.what == "pseudo-true":
        from igbt_core.study.pseudo_true import pseudo_true

        data = pseudo_true(np.random.default_rng(args.seed))
        _print(data, args.json, lambda d: json.dumps(d, indent=1))
        return 0
    return 2


def _cmd_fit(args: argparse.Namespace) -> int:
    import numpy as np

    from igbt_core.estimation.methods import identify, preset
    from igbt_core.study import casestudy as cs

    problem, data = _case_problem()
    overrides: dict[str, Any] = {}
    if args.nsim is not None:
        overrides["n_sim"] = args.nsim
    if args.nref is not None:
        overrides["n_ref"] = args.nref
    if args.budget is not None:
        overrides["budget"] = args.budget
    if args.solver:
        overrides["solver"] = args.solver
    cfg = preset(args.method, **overrides)
    if args.m_id == "table3":
        m_id = cs.case_study().m_id_table3
    else:
        from igbt_core.identifiability import structural_identifiability

        m_id = structural_identifiability(problem.model.to_symbolic()).m_id
    t0 = time.perf_counter()
    result = identify(problem, cfg, np.random.default_rng(args.seed), m_id=m_id, seed=args.seed)
    out = result.to_json(problem.parameter_names)
    out["seconds"] = time.perf_counter() - t0
    total, table = nrmse_case_study(result.theta, data)
    out["nrmse_total"] = total
    out["nrmse"] = table
    out["m_id_source"] = args.m_id

    def human(d: dict[str, Any]) -> str:
        lines = [
            f"{d['method']} seed {d['seed']}: Φ = {d['objective']:.4f}, NRMSE_total = {d['nrmse_total']:.3f},"
            f" N_eval = {d['n_eval']} ({d['n_eval_screening']} screening), {d['seconds']:.2f} s"
        ]
        lines += [f"  {k:<8} {v:.6g}" for k, v in d["parameters"].items()]
        return "\n".join(lines)

    _print(out, args.json, human)
    return 0


def _scheduler_arg(value: str) -> str:
    if value == "local" or (value.startswith("tcp://") and len(value) > len("tcp://")):
        return value
    raise argparse.ArgumentTypeError(f"expected 'local' or tcp://host:port, not {value!r}")


def _cmd_reproduce(args: argparse.Namespace) -> int:
    from igbt_core.study.reproduce import reproduce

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
    _print(summary, args.json, lambda d: json.dumps(d, indent=1, default=str))
    return 0


# ----------------------------------------------------------------------------- model improvement
def _cmd_diagnose(args: argparse.Namespace) -> int:
    import numpy as np

    from igbt_core.discovery.improve import fit_and_report
    from igbt_core.estimation.noise import NoiseModel
    from igbt_core.study.dataset import load_dataset

    spec = _load_model(args.model)
    ds = load_dataset(args.dataset)
    noise = NoiseModel.from_dict(json.loads(Path(args.noise).read_text())) if args.noise else NoiseModel.case_study()
    report = fit_and_report(
        spec,
        ds.experiments,
        ds.measurements,
        noise,
        rng=np.random.default_rng(args.seed),
        n_sim=args.nsim,
        n_ref=args.nref,
    )

    def human(d: dict[str, Any]) -> str:
        lines = [d.get("summary", ""), ""]
        for f in d.get("failures", [])[:8]:
            lines.append(f"  ✗ {f.get('text') or f.get('description') or f}")
        lines.append("")
        lines.append("candidate effects (best first):")
        for c in d.get("candidates", [])[:8]:
            lines.append(
                f"  {c['effect']:<24} on {c['target']:<6} ΔΦ {c['delta_objective']:+9.2f}  ΔBIC {c['delta_bic']:+8.2f}"
                f"  LR p {c['lr_p_value'] if c['lr_p_value'] is not None else float('nan'):.2g}"
            )
        if d.get("recommendation"):
            lines += ["", str(d["recommendation"])]
        return "\n".join(lines)

    _print(report, args.json, human)
    return 0


# ----------------------------------------------------------------------------- service
def _settings(args: argparse.Namespace, **extra: Any) -> Any:
    from .settings import Settings

    values: dict[str, Any] = {}
    if getattr(args, "database", None):
        values["database_url"] = args.database
    for name in ("host", "port"):
        if getattr(args, name, None) is not None:
            values[name] = getattr(args, name)
    values.update(extra)
    return Settings(**values)


def _cmd_serve(args: argparse.Namespace) -> int:
    from .main import run_server
    from .settings import is_loopback

    if args.no_auth and not is_loopback(args.host or "127.0.0.1"):
        print(
            f"igbt: error: --no-auth is refused unless --host is a loopback address (got {args.host})", file=sys.stderr
        )
        return 2
    extra: dict[str, Any] = {"no_auth": args.no_auth}
    if args.no_worker:
        extra["inprocess_worker"] = False
    run_server(_settings(args, **extra))
    return 0


def _cmd_worker(args: argparse.Namespace) -> int:
    from .worker import run_worker

    run_worker(_settings(args))
    return 0


def _cmd_admin(args: argparse.Namespace) -> int:
    from .admin import create_key, create_study

    settings = _settings(args)
    if args.action == "create-study":
        config: Any = None
        if args.config:
            path = Path(args.config)
            config = json.loads(path.read_text() if path.exists() else args.config)
        study_id = create_study(settings, args.name, config)
        _print({"study_id": study_id, "name": args.name}, args.json, lambda d: d["study_id"])
        return 0
    secret = create_key(settings, args.study, args.role, args.label or "")
    _print({"study_id": args.study, "role": args.role, "secret": secret}, args.json, lambda d: d["secret"])
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    from .demo import run_demo

    return run_demo(
        port=args.port,
        database=args.database,
        speed=args.speed,
        until_done=args.until_done,
        dataset=Path(args.dataset) if args.dataset else None,
    )


# ----------------------------------------------------------------------------- main
def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="igbt", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("identifiability", help="structural identifiability matrix M_id of a model")
    p.add_argument("model", help="built-in model name (fedbatch, fedbatch_haldane) or a spec JSON file")
    p.add_argument(
        "--initial-conditions",
        default="unknown",
        help="'unknown' (STRIKE-GOLDD default), 'known', or a comma-separated list of known states",
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_cmd_identifiability)

    p = sub.add_parser("bench", help="benchmarks (figures with a baseline measured in the same run)")
    p.add_argument("what", choices=["simulate", "service", "improve", "scaling"])
    p.add_argument("--runs", type=int, default=20, help="(scaling) Monte-Carlo runs per configuration")
    p.add_argument("--clients", type=int, default=50, help="(service) concurrent ingest clients")
    p.add_argument("--requests", type=int, default=20, help="(service) posts per ingest client")
    p.add_argument("--cold-points", type=int, default=8, help="(service) points re-identified cold")
    p.add_argument("--interval", type=float, default=1.0, help="(service) seconds between one client's posts")
    p.add_argument("--samples", type=int, default=1000)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--rtol", type=float, default=1e-6)
    p.add_argument("--atol", type=float, default=1e-8)
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_cmd_bench)

    p = sub.add_parser("casestudy", help="the pinned case study: regenerate data, pseudo-true parameters")
    p.add_argument("what", choices=["data", "pseudo-true"])
    p.add_argument("--out", help="(data) also write the regenerated clean CSVs here")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_cmd_casestudy)

    p = sub.add_parser("fit", help="one identification on the case study's noisy AV1+AV2 data")
    p.add_argument("--method", default="M5", choices=["M1", "M2", "M3", "M4", "M5", "M6"])
    p.add_argument("--nsim", type=int, default=None, help="screening budget N_sim (M3–M6)")
    p.add_argument("--nref", type=int, default=None, help="multi-start count N_ref")
    p.add_argument("--budget", type=int, default=None, help="cap on the total N_eval (matched comparisons)")
    p.add_argument("--solver", choices=["least_squares", "gradient"], default=None)
    p.add_argument("--m-id", choices=["table3", "computed"], default="table3")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_cmd_fit)

    p = sub.add_parser("reproduce", help="the paper's Monte-Carlo study: Table IV and Figs 1–4")
    p.add_argument("--runs", type=int, default=100)
    p.add_argument("--out", default="docs/results")
    p.add_argument("--methods", default="M1,M2,M3,M4,M5,M6")
    p.add_argument("--workers", type=int, default=2,
                   help="local worker processes (1: in this process); with --scheduler local, Dask workers")
    p.add_argument("--scheduler", default=None, type=_scheduler_arg,
                   help="run the tasks on Dask: 'local' (a LocalCluster on 127.0.0.1) or tcp://host:port")
    p.add_argument("--seed0", type=int, default=0)
    p.add_argument("--no-grid", action="store_true", help="only the headline settings, not the N_sim grid")
    p.add_argument("--no-matched", action="store_true", help="skip the equal-N_eval comparison")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_cmd_reproduce)

    p = sub.add_parser("diagnose", help="where the model fails and which effect is missing, for a dataset")
    p.add_argument("dataset", help="a dataset directory (experiments.json + measurements.csv)")
    p.add_argument("--model", default="fedbatch", help="built-in name or spec JSON file")
    p.add_argument("--noise", default=None, help="noise model JSON {a: {...}, b: {...}} (default: Table II)")
    p.add_argument("--nsim", type=int, default=500)
    p.add_argument("--nref", type=int, default=5)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_cmd_diagnose)

    p = sub.add_parser("serve", help="run the API (with an in-process worker) on HOST:PORT")
    p.add_argument("--host", default=None, help="default 127.0.0.1 (IGBT_HOST)")
    p.add_argument("--port", type=int, default=None, help="default 8000 (IGBT_PORT)")
    p.add_argument("--database", default=None, help="SQLAlchemy URL (IGBT_DATABASE_URL), default sqlite:///./igbt.db")
    p.add_argument("--no-auth", action="store_true", help="dev mode: one default study, no keys (loopback only)")
    p.add_argument("--no-worker", action="store_true", help="do not start the in-process worker")
    p.set_defaults(func=_cmd_serve)

    p = sub.add_parser("worker", help="run a re-identification worker against the database")
    p.add_argument("--database", default=None)
    p.set_defaults(func=_cmd_worker)

    p = sub.add_parser("admin", help="create studies and API keys")
    p.add_argument("action", choices=["create-study", "create-key"])
    p.add_argument("--database", default=None)
    p.add_argument("--name", default="study", help="(create-study) study name")
    p.add_argument("--config", default=None, help="(create-study) StudyConfig JSON or a file holding it")
    p.add_argument("--study", default=None, help="(create-key) study id")
    p.add_argument("--role", default="write", choices=["read", "write", "admin"])
    p.add_argument("--label", default=None)
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_cmd_admin)

    import igbt_client.replay as _replay

    p = sub.add_parser("replay", help="stream a dataset directory into a running service in accelerated time")
    _replay.add_arguments(p)
    p.set_defaults(func=_replay.run)

    p = sub.add_parser("demo", help="the main job: service on SQLite + the case study streaming in, live estimates")
    p.add_argument("--port", type=int, default=8000)
    p.add_argument("--database", default=None, help="default: a fresh sqlite:///./igbt-demo.db")
    p.add_argument("--speed", type=float, default=3600.0, help="times faster than real time (3600: 1 h per s)")
    p.add_argument("--until-done", action="store_true", help="exit 0 once the final estimate has been shown")
    p.add_argument("--dataset", default=None, help="a dataset directory instead of the case study")
    p.set_defaults(func=_cmd_demo)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except (ValueError, FileNotFoundError) as exc:
        print(f"igbt: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())

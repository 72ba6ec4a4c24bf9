"""``igbt bench {simulate,service,improve,scaling,reproduce,design,calibration,cli,waiting,scale}``: figures
with a baseline measured in the same run."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from typing import Any

from service.cli._common import Command, print_result, require

__all__ = ["COMMAND"]


# ----------------------------------------------------------------------------- simulate
def _human_simulate(d: dict[str, Any]) -> str:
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


def _simulate(args: argparse.Namespace) -> tuple[dict[str, Any], Callable[[dict[str, Any]], str]]:
    from igbt_core.benchmarks.compile import bench_compile
    from igbt_core.benchmarks.identifiability import bench_identifiability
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
    data["compile"] = bench_compile()
    data["identifiability"] = bench_identifiability()
    return data, _human_simulate


# ----------------------------------------------------------------------------- scaling
_SCALING_LABELS = {
    "serial": "in process, serial",
    "pool_2": "local pool, 2 procs",
    "dask_1": "Dask, 1 worker",
    "dask_2": "Dask, 2 workers",
}


def _human_scaling(d: dict[str, Any]) -> str:
    med, sp = d["median_seconds"], d["speedup_vs_serial"]
    return "\n".join(
        [
            f"igbt reproduce: {d['runs']} × {d['method']} (N_sim {d['n_sim']}) identifications,"
            f" median of {d['repeats']} (mean task {d['mean_task_seconds']:.3f} s):",
            *(
                f"  {_SCALING_LABELS[k]:<20} {med[k]:7.2f} s   {sp[k]:.2f}× serial"
                f"   records identical to serial: {d['identical_to_serial'][k]}"
                for k in med
            ),
            f"  Dask 2 vs 1 worker   {d['speedup_dask_2_vs_1']:.2f}×;"
            f" per-task overhead {d['per_task_overhead_ms']:.2f} ms",
        ]
    )


def _scaling(args: argparse.Namespace) -> tuple[dict[str, Any], Callable[[dict[str, Any]], str]]:
    from igbt_core.benchmarks.scaling import bench_scaling

    return bench_scaling(runs=args.runs or 20, repeats=args.repeats), _human_scaling


# ----------------------------------------------------------------------------- reproduce
def _human_reproduce(d: dict[str, Any]) -> str:
    def row(name: str, v: dict[str, Any]) -> str:
        return (f"  {name:<9} {v['tasks']} tasks  wall {v['wall_seconds']:7.1f} s  CPU {v['cpu_seconds']:7.1f} s"
                f"  N_eval {v['n_eval_sum']}  → 100-run grid on idle cores"
                f" ≈ {v['extrapolated_grid_wall_seconds'] / 60:5.1f} min")

    lines = [f"igbt reproduce sample: {d['runs']} runs of every grid setting on {d['workers']} workers"
             f" ({d['cores']} cores):", row("current", d["current"])]
    if "baseline" in d:
        lines += [row("baseline", d["baseline"]),
                  f"  speedup wall {d['speedup_wall']:.2f}×, CPU {d['speedup_cpu']:.2f}×, extrapolated grid"
                  f" {d['speedup_extrapolated']:.2f}×; N_eval current/baseline {d['n_eval_ratio']:.2f}"]
        for m, c in d["same_results"].items():
            lines.append(f"  {m}: Φ current vs baseline median {c['objective_relative_difference_median']:+.1e},"
                         f" worst {c['objective_relative_difference_max']:+.1e}; reach Φ*"
                         f" {100 * c['success_current']:.0f} % vs {100 * c['success_baseline']:.0f} %")
    lines.append(f"load average before {d['load_average_before'][0]:.1f}, after {d['load_average_after'][0]:.1f}")
    return "\n".join(lines)


def _reproduce(args: argparse.Namespace) -> tuple[dict[str, Any], Callable[[dict[str, Any]], str]]:
    from igbt_core.benchmarks.reproduce import bench_reproduce
    runs = 10 if args.runs is None else args.runs
    require(1 <= runs <= 100, "runs", f"must be between 1 and 100 (got {runs})")
    require(1 <= args.workers <= 64, "workers", f"must be between 1 and 64 (got {args.workers})")
    say = (lambda m: print(f"# {m}", file=sys.stderr)) if not args.json else None
    data = bench_reproduce(runs=runs, workers=args.workers, baseline=not args.no_baseline, progress=say)
    return data, _human_reproduce


# ----------------------------------------------------------------------------- compile
def _human_compile(d: dict[str, Any]) -> str:
    def row(name: str, r: dict[str, Any]) -> str:
        return (f"  {name:<8} ({r['backend']:<5}) screening can start {r['states_ready_seconds']:6.2f} s,"
                f" sensitivities ready {r['ready_seconds']:6.2f} s,"
                f" cached in a fresh process {r['cached_seconds']:.3f} s")

    lines = [f"new model variant, median of {d['repeats']} (load {d['load_average_1min']:.1f}):", row("current", d)]
    if "baseline" in d:
        lines += [row("baseline", d["baseline"]),
                  f"  speedup  {d['speedup_ready']:.1f} × ready, {d['speedup_states_ready']:.1f} × screening can start;"
                  f" target ready ≤ {d['target_ready_seconds']:g} s"]
    return "\n".join(lines)


def _compile(args: argparse.Namespace) -> tuple[dict[str, Any], Callable[[dict[str, Any]], str]]:
    from igbt_core.benchmarks.compile import bench_compile

    return bench_compile(repeats=args.repeats), _human_compile


# ----------------------------------------------------------------------------- improve
def _improve(args: argparse.Namespace) -> tuple[dict[str, Any], Callable[[dict[str, Any]], str]]:
    from igbt_core.benchmarks.improve import bench_improve

    return bench_improve(repeats=args.repeats), lambda d: json.dumps(d, indent=1, default=str)


# ----------------------------------------------------------------------------- service
def _human_service(d: dict[str, Any]) -> str:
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


def _service(args: argparse.Namespace) -> tuple[dict[str, Any], Callable[[dict[str, Any]], str]]:
    from service.bench import bench_service

    data = bench_service(
        clients=args.clients, requests=args.requests, cold_points=args.cold_points, interval=args.interval
    )
    return data, _human_service


# ----------------------------------------------------------------------------- design
def _design(args: argparse.Namespace) -> tuple[dict[str, Any], Callable[[dict[str, Any]], str]]:
    from igbt_core.benchmarks.design import bench_design

    return bench_design(seed=args.seed), lambda d: json.dumps(d, indent=1, default=float)


# ----------------------------------------------------------------------------- calibration
def _human_calibration(d: dict[str, Any]) -> str:
    lines = [f"false alarms on data from the model itself ({d['settings']['seeds_per_design']} seeds per design):"]
    for x in d["designs"]:
        lines.append(f"  {x['design']}")
        for key, label in (("before", "linear"), ("ensemble", "ensemble"), ("after", "default")):
            r = x[key]
            lo, hi = r["ci95"]
            lines.append(
                f"    {label:<9} {r['false_alarms']:3d}/{r['n']:<3d} = {100 * r['rate']:5.1f} %"
                f"  (95 % CI {100 * lo:.1f}–{100 * hi:.1f} %)"
            )
        cov = x["coverage_95"]
        lines.append(
            "    95 % band of the mean, validation experiments: "
            + ", ".join(f"{b} {100 * cov[b].get('validation_mean', float('nan')):.1f} %" for b in cov)
        )
    lines.append(f"{d['seconds']:.0f} s on {d['workers']} workers")
    return "\n".join(lines)


def _calibration(args: argparse.Namespace) -> tuple[dict[str, Any], Callable[[dict[str, Any]], str]]:
    from igbt_core.benchmarks.calibration import bench_calibration

    return bench_calibration(seeds=args.seeds, first_seed=args.seed), _human_calibration


# ----------------------------------------------------------------------------- cli
def _cli(args: argparse.Namespace) -> tuple[dict[str, Any], Callable[[dict[str, Any]], str]]:
    from service.cli.startup import bench_cli, human_cli

    return bench_cli(repeats=args.repeats), human_cli


# ----------------------------------------------------------------------------- waiting
def _human_waiting(d: dict[str, Any]) -> str:
    def row(name: str, r: dict[str, Any]) -> list[str]:
        lines = [f"  {name} ({r['ref']}; estimate {r['estimate_bytes'] / 1e6:.2f} MB):"]
        for phase in ("idle", "loaded"):
            for route in ("healthz", "study"):
                p = r[phase][route]
                lines.append(f"    {phase:<6} /{route:<8}" + (" no answer" if p is None else
                             f" p50 {p['p50_ms']:8.1f} ms  p99 {p['p99_ms']:8.1f} ms  max {p['max_ms']:8.1f} ms"
                             f"  (n {p['n']})"))
        lines.append(f"    failed samples {r['loaded']['failed']}; load {r['load']}")
        return lines

    head = (f"{d['polls']} idle long-polls + {d['streams']} event streams, {d['experiments']} experiments,"
            f" {d['seconds']:g} s of samples:")
    rows = [*(row("before", d["baseline"]) if "baseline" in d else []), *row("after", d["current"])]
    return "\n".join([head, *rows])


def _waiting(args: argparse.Namespace) -> tuple[dict[str, Any], Callable[[dict[str, Any]], str]]:
    from service.bench_waiting import bench_waiting

    data = bench_waiting(polls=args.polls, streams=args.streams, experiments=args.experiments,
                         seconds=args.seconds, baseline_ref=args.baseline_ref)
    return data, _human_waiting


def _human_scale(d: dict[str, Any]) -> str:
    rows = [f"{r['experiments']:>4} experiments {r['measurements']:>6} measurements: update "
            f"{r['update_s_median']:.2f} s (median of {d['updates']}), first estimate {r['first_estimate_s']:.1f} s, "
            f"compute RSS peak {r['compute_rss_peak_mb']:.0f} MB" for r in d["rows"]]
    return "\n".join(rows)


def _scale(args: argparse.Namespace) -> tuple[dict[str, Any], Callable[[dict[str, Any]], str]]:
    from service.bench import bench_scale

    sizes = tuple(int(x) for x in args.sizes.split(","))
    return bench_scale(sizes=sizes, updates=args.repeats), _human_scale


def _human_groups(d: dict[str, Any]) -> str:
    g, s, i = d["grouped"], d["shared"], d["interpolation"]

    def stages(r: dict[str, Any]) -> str:
        return ", ".join(f"{k.removesuffix('_s')} {v:.1f} s" for k, v in r["stages"].items())

    mus = "  ".join(f"{n} {m['estimate']:.4g} (true {m['true']:.4g}, 95 % CI {m['ci95'][0]:.4g}–{m['ci95'][1]:.4g})"
                    for n, m in d["mu_max"].items())
    return "\n".join([
        f"one cold screening + fit: {d['experiments']} experiments × {d['points_per_experiment']} points "
        f"({d['measurements']} measurements), {d['groups']} groups, n_sim {d['n_sim']}, n_ref {d['n_ref']} "
        f"(median of {d['repeats']}):",
        f"  mu_max per group  {g['seconds']:7.1f} s  {g['parameters']} parameters  ({stages(g)})",
        f"  baseline shared   {s['seconds']:7.1f} s  {s['parameters']} parameters  ({stages(s)})",
        f"  ratio {d['ratio']:.2f} ×",
        f"  {mus}",
        f"off-grid measurement times, one experiment ({i['samples']} samples × {i['times']} times × "
        f"{i['outputs']} outputs): vectorised {i['vectorised_s'] * 1e3:.1f} ms, per-sample np.interp loop "
        f"{i['loop_s'] * 1e3:.0f} ms ({i['speedup']:.0f} ×, max difference {i['max_abs_difference']:.1e})",
    ])


def _groups(args: argparse.Namespace) -> tuple[dict[str, Any], Callable[[dict[str, Any]], str]]:
    from igbt_core.benchmarks.groups import bench_groups, bench_interpolation

    n_sim = 200 if args.samples == 1000 else args.samples  # 1000 is the simulate benchmark's default
    data = bench_groups(n_sim=n_sim, repeats=args.repeats if args.repeats != 3 else 1, seed=args.seed)
    data["interpolation"] = bench_interpolation(n=n_sim, seed=args.seed)
    return data, _human_groups


#: benchmark name → runner returning (JSON result, human formatter); the order is the CLI's
_BENCHMARKS: dict[str, Callable[[argparse.Namespace], tuple[dict[str, Any], Callable[[dict[str, Any]], str]]]] = {
    "simulate": _simulate,
    "service": _service,
    "improve": _improve,
    "compile": _compile,
    "scaling": _scaling,
    "reproduce": _reproduce,
    "design": _design,
    "calibration": _calibration,
    "cli": _cli,
    "waiting": _waiting,
    "scale": _scale,
    "groups": _groups,
}


def add_parser(sub: Any) -> argparse.ArgumentParser:
    p: argparse.ArgumentParser = sub.add_parser(
        "bench", help="benchmarks (figures with a baseline measured in the same run)"
    )
    p.add_argument("what", choices=list(_BENCHMARKS))
    p.add_argument("--runs", type=int, default=None,
                   help="(scaling) Monte-Carlo runs per configuration, default 20; (reproduce) runs per grid setting,"
                        " default 10")
    p.add_argument("--workers", type=int, default=2, help="(reproduce) worker processes")
    p.add_argument("--no-baseline", action="store_true", help="(reproduce) skip the baseline settings")
    p.add_argument("--clients", type=int, default=50, help="(service) concurrent ingest clients")
    p.add_argument("--requests", type=int, default=20, help="(service) posts per ingest client")
    p.add_argument("--cold-points", type=int, default=8, help="(service) points re-identified cold")
    p.add_argument("--interval", type=float, default=1.0, help="(service) seconds between one client's posts")
    p.add_argument("--samples", type=int, default=1000)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--seeds", type=int, default=30, help="(calibration) noise seeds per design")
    p.add_argument("--rtol", type=float, default=1e-6)
    p.add_argument("--atol", type=float, default=1e-8)
    p.add_argument("--polls", type=int, default=1000, help="(waiting) idle long-polls")
    p.add_argument("--streams", type=int, default=100, help="(waiting) dashboard event streams")
    p.add_argument("--experiments", type=int, default=3, help="(waiting) experiments in the stored estimate")
    p.add_argument("--seconds", type=float, default=20.0, help="(waiting) seconds of latency samples")
    p.add_argument("--baseline-ref", default=None, help="(waiting) commit measured first, from a git worktree")
    p.add_argument("--sizes", default="3,50,200", help="(scale) experiments per study, comma-separated")
    p.add_argument("--json", action="store_true")
    return p


def run(args: argparse.Namespace) -> int:
    runner = _BENCHMARKS.get(args.what)
    if runner is None:
        print(f"unknown benchmark {args.what!r}", file=sys.stderr)
        return 2
    data, human = runner(args)
    print_result(data, args.json, human)
    return 0


COMMAND = Command("bench", add_parser, run)

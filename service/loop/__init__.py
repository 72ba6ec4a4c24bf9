"""``igbt loop --plant PLANT.json --model MODEL --rounds N``: the closed loop with a virtual plant,
through the real running service.

A plant (a model with hidden effects, its true parameters and noise; :mod:`service.loop.plant`)
runs the starting experiments, then every round the service estimates, diagnoses and designs the
next experiment, the plant runs it and its measurements stream back over HTTP
(:mod:`service.loop.runner`, only through ``igbt_client``). The loop stops when one effect leads
decisively (ΔBIC margin ≥ ``--margin``) and the model with it is adequate, or after ``--rounds``
designed experiments. Without ``--url`` it serves the app in this process on 127.0.0.1 with a
temporary SQLite database (:mod:`service.loop.host`).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from typing import Any

__all__ = ["add_parser", "run"]


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``loop`` on an ``argparse`` subparsers object; returns the parser."""
    p: argparse.ArgumentParser = subparsers.add_parser(
        "loop", help="closed loop with a virtual plant through the running service (estimate, diagnose, design)")
    p.add_argument("--plant", required=True, help="PLANT.json: plant model, hidden effects, truth, noise, start")
    p.add_argument("--model", required=True, help="the model the study starts from: built-in name or spec JSON")
    p.add_argument("--rounds", type=int, default=2, help="designed experiments at most (default 2)")
    p.add_argument("--margin", type=float, default=10.0, help="ΔBIC margin of a decisive leader (default 10)")
    p.add_argument("--seed", type=int, default=0, help="the plant's noise and the designs' seeds")
    p.add_argument("--url", default=None, help="a running service (with --key); default: one in this process")
    p.add_argument("--key", default=None, help="a write key of the study to run in (with --url; IGBT_API_KEY)")
    p.add_argument("--database", default=None, help="in-process service: SQLAlchemy URL (default: temporary SQLite)")
    p.add_argument("--nsim", type=int, default=300, help="in-process study: screening samples (n_sim)")
    p.add_argument("--nref", type=int, default=3, help="in-process study: refinement starts (n_ref)")
    p.add_argument("--wait-timeout", type=float, default=900.0, help="seconds per wait (estimate, diagnosis, design)")
    p.add_argument("--max-seconds", type=float, default=7200.0, help="seconds for the whole run")
    p.add_argument("--save", default=None, metavar="DIR", help="write what the plant produced as a dataset directory")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=run)
    return p


def _fail(args: argparse.Namespace, field: str, message: str) -> int:
    print(f"igbt loop: error: {field}: {message}", file=sys.stderr)
    if args.json:
        print(json.dumps({"error": {"field": field, "message": message}}, indent=1))
    return 2


def _check_args(args: argparse.Namespace) -> tuple[str, str] | None:
    if not 0 <= args.rounds <= 20:
        return "rounds", "must be from 0 to 20"
    if not args.margin > 0:
        return "margin", "must be > 0"
    if args.seed < 0:
        return "seed", "must be ≥ 0"
    if not (args.wait_timeout > 0 and args.max_seconds > 0):
        return "wait_timeout" if not args.wait_timeout > 0 else "max_seconds", "must be > 0"
    if args.url and not (args.key or os.environ.get("IGBT_API_KEY")):
        return "key", "required with --url (or IGBT_API_KEY)"
    if args.url and args.database:
        return "database", "only for the in-process service (without --url)"
    return None


def run(args: argparse.Namespace) -> int:
    """Check the plant file and the model (exit 2 naming the field), run the loop, print it;
    1 when the loop stopped on a timeout or a failure, else 0."""
    from .plant import PlantFileError, load_model_arg, load_plant

    bad = _check_args(args)
    if bad:
        return _fail(args, *bad)
    try:
        plant = load_plant(args.plant)
        model = load_model_arg(args.model)
    except PlantFileError as exc:
        return _fail(args, exc.field, exc.message)
    try:
        result = _run(args, plant, model)
    except KeyboardInterrupt:
        return 130
    if args.json:
        print(json.dumps(result, indent=1))
    else:
        from .report import human

        print(human(result))
    return 0 if result["stopped"] in ("decided", "rounds") else 1


def _run(args: argparse.Namespace, plant: Any, model: Any) -> dict[str, Any]:
    import igbt_client

    from .runner import LoopRun, LoopSettings

    settings = LoopSettings(rounds=args.rounds, margin=args.margin, seed=args.seed,
                            wait_timeout=args.wait_timeout, max_seconds=args.max_seconds)
    started = time.monotonic()

    def loop(url: str, key: str | None, service: dict[str, Any]) -> dict[str, Any]:
        with igbt_client.Client(url, key, timeout=120.0) as client:
            runner = LoopRun(client, plant, model, settings)
            result = runner.run()
            if args.save:
                from igbt_core.study.dataset import save_dataset

                save_dataset(args.save, runner.experiments, runner.produced)
        result["service"] = service
        return result

    if args.url:
        result = loop(args.url, args.key or os.environ.get("IGBT_API_KEY"), {"url": args.url, "in_process": False})
    else:
        from .host import local_service

        config = {"model": model.to_json(), "noise": plant.noise.to_dict(), "n_sim": args.nsim, "n_ref": args.nref,
                  "seed": args.seed}
        with local_service(config, database=args.database, name=f"loop-{args.seed}-{int(time.time())}") as svc:
            result = loop(svc.url, svc.key, {"url": svc.url, "in_process": True, "study": svc.study_id,
                                             "database": svc.database_url, "n_sim": args.nsim, "n_ref": args.nref})
    result["seconds"] = round(time.monotonic() - started, 1)
    return result

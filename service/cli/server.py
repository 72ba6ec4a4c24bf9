"""``igbt serve``, ``worker``, ``admin``, ``replay`` and ``demo``: running the service."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from service.cli._common import Command, print_result

__all__ = ["ADMIN", "DEMO", "REPLAY", "SERVE", "WORKER"]


def _settings(args: argparse.Namespace, **extra: Any) -> Any:
    from service.settings import Settings

    values: dict[str, Any] = {}
    if getattr(args, "database", None):
        values["database_url"] = args.database
    for name in ("host", "port"):
        if getattr(args, name, None) is not None:
            values[name] = getattr(args, name)
    values.update(extra)
    return Settings(**values)


def _cmd_serve(args: argparse.Namespace) -> int:
    from service.main import run_server
    from service.settings import is_loopback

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
    from service.worker import run_worker

    run_worker(_settings(args))
    return 0


def _cmd_admin(args: argparse.Namespace) -> int:
    from service.admin import create_key, create_study

    settings = _settings(args)
    if args.action == "create-study":
        config: Any = None
        if args.config:
            path = Path(args.config)
            config = json.loads(path.read_text() if path.exists() else args.config)
        study_id = create_study(settings, args.name, config)
        print_result({"study_id": study_id, "name": args.name}, args.json, lambda d: d["study_id"])
        return 0
    secret = create_key(settings, args.study, args.role, args.label or "")
    print_result({"study_id": args.study, "role": args.role, "secret": secret}, args.json, lambda d: d["secret"])
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    from service.demo import run_demo

    return run_demo(
        port=args.port,
        database=args.database,
        speed=args.speed,
        until_done=args.until_done,
        dataset=Path(args.dataset) if args.dataset else None,
    )


def _add_serve(sub: Any) -> argparse.ArgumentParser:
    p: argparse.ArgumentParser = sub.add_parser("serve", help="run the API (with an in-process worker) on HOST:PORT")
    p.add_argument("--host", default=None, help="default 127.0.0.1 (IGBT_HOST)")
    p.add_argument("--port", type=int, default=None, help="default 8000 (IGBT_PORT)")
    p.add_argument("--database", default=None, help="SQLAlchemy URL (IGBT_DATABASE_URL), default sqlite:///./igbt.db")
    p.add_argument("--no-auth", action="store_true", help="dev mode: one default study, no keys (loopback only)")
    p.add_argument("--no-worker", action="store_true", help="do not start the in-process worker")
    return p


def _add_worker(sub: Any) -> argparse.ArgumentParser:
    p: argparse.ArgumentParser = sub.add_parser("worker", help="run a re-identification worker against the database")
    p.add_argument("--database", default=None)
    return p


def _add_admin(sub: Any) -> argparse.ArgumentParser:
    p: argparse.ArgumentParser = sub.add_parser("admin", help="create studies and API keys")
    p.add_argument("action", choices=["create-study", "create-key"])
    p.add_argument("--database", default=None)
    p.add_argument("--name", default="study", help="(create-study) study name")
    p.add_argument("--config", default=None, help="(create-study) StudyConfig JSON or a file holding it")
    p.add_argument("--study", default=None, help="(create-key) study id")
    p.add_argument("--role", default="write", choices=["read", "write", "admin"])
    p.add_argument("--label", default=None)
    p.add_argument("--json", action="store_true")
    return p


def _add_replay(sub: Any) -> argparse.ArgumentParser:
    import igbt_client.replay as replay

    p: argparse.ArgumentParser = sub.add_parser(
        "replay", help="stream a dataset directory into a running service in accelerated time"
    )
    replay.add_arguments(p)
    return p


def _cmd_replay(args: argparse.Namespace) -> int:
    import igbt_client.replay as replay

    return int(replay.run(args))


def _add_demo(sub: Any) -> argparse.ArgumentParser:
    p: argparse.ArgumentParser = sub.add_parser(
        "demo", help="the main job: service on SQLite + the case study streaming in, live estimates"
    )
    p.add_argument("--port", type=int, default=8000)
    p.add_argument("--database", default=None, help="default: a fresh sqlite:///./igbt-demo.db")
    p.add_argument("--speed", type=float, default=3600.0, help="times faster than real time (3600: 1 h per s)")
    p.add_argument("--until-done", action="store_true", help="exit 0 once the final estimate has been shown")
    p.add_argument("--dataset", default=None, help="a dataset directory instead of the case study")
    return p


SERVE = Command("serve", _add_serve, _cmd_serve)
WORKER = Command("worker", _add_worker, _cmd_worker)
ADMIN = Command("admin", _add_admin, _cmd_admin)
REPLAY = Command("replay", _add_replay, _cmd_replay)
DEMO = Command("demo", _add_demo, _cmd_demo)

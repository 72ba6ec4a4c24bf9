"""``igbt serve``, ``worker``, ``admin``, ``replay`` and ``demo``: running the service."""

from __future__ import annotations

import argparse
import json
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from service.cli._common import CliError, Command, add_deferred, argument, load_dataset_arg, print_result, require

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
    with argument(""):
        return Settings(**values)


@contextmanager
def _database() -> Iterator[None]:
    """A database URL SQLAlchemy cannot parse, load or open is the ``database`` argument at fault."""
    from sqlalchemy.exc import ArgumentError, NoSuchModuleError, OperationalError

    try:
        yield
    except (ArgumentError, NoSuchModuleError, OperationalError) as exc:
        text = str(getattr(exc, "orig", None) or exc).strip().splitlines()
        raise CliError("database", text[0] if text else type(exc).__name__) from None


def _cmd_serve(args: argparse.Namespace) -> int:
    from service.settings import is_loopback

    require(not args.no_auth or is_loopback(args.host or "127.0.0.1"), "no_auth",
            f"refused unless --host is a loopback address (got {args.host})")
    settings = _settings(args, **_serve_extra(args))
    from service.main import run_server

    run_server(settings)
    return 0


def _serve_extra(args: argparse.Namespace) -> dict[str, Any]:
    # --no-auth turns it on; without the flag IGBT_NO_AUTH (the environment) decides
    extra: dict[str, Any] = {"no_auth": True} if args.no_auth else {}
    if args.no_worker:
        extra["inprocess_worker"] = False
    return extra


def _cmd_worker(args: argparse.Namespace) -> int:
    from service.worker import run_worker

    settings = _settings(args)
    with _database():
        run_worker(settings)
    return 0


def _cmd_admin(args: argparse.Namespace) -> int:
    settings = _settings(args)
    if args.action == "create-study":
        return _create_study(args, settings)
    if args.action == "revoke-key":
        return _revoke_key(args, settings)
    require(bool(args.study), "study", "required with create-key (the study id)")
    from service.admin import create_key

    with _database():
        secret = create_key(settings, args.study, args.role, args.label or "")
    print_result({"study_id": args.study, "role": args.role, "secret": secret}, args.json, lambda d: d["secret"])
    return 0


def _revoke_key(args: argparse.Namespace, settings: Any) -> int:
    require(bool(args.key), "key", "required with revoke-key (the key id, k_…)")
    from service.admin import revoke_key

    with _database():
        key = revoke_key(settings, args.key, args.study)
    print_result(key, args.json, lambda d: f"revoked {d['id']} ({d['role']}) at {d['revoked_at']}")
    return 0


def _create_study(args: argparse.Namespace, settings: Any) -> int:
    if args.petab:
        return _create_study_from_petab(args, settings)
    raw: Any = None
    if args.config:  # parsed before the service (numba, sympy) is imported: a typo fails at once
        path = Path(args.config)
        with argument("config"):
            raw = json.loads(path.read_text() if path.exists() else args.config)
    from service.admin import create_study, resolve_config

    with argument("config"):
        config = None if raw is None else resolve_config(settings, raw)
    with _database():
        study_id = create_study(settings, args.name, config)
    print_result({"study_id": study_id, "name": args.name}, args.json, lambda d: d["study_id"])
    return 0


def _create_study_from_petab(args: argparse.Namespace, settings: Any) -> int:
    require(not args.config, "config", "give --petab or --config, not both")
    require(Path(args.petab).is_file(), "petab", f"no such file: {args.petab}")
    from service.cli.petab_import import require_petab

    require_petab()
    from service.petab_import import create_study_from_petab

    with _database():
        made = create_study_from_petab(settings, args.name, args.petab)
    data = {"study_id": made.study_id, "name": made.name, "experiments": made.experiments,
            "measurements": made.measurements, "revision": made.revision, "renamed": made.renamed}
    print_result(data, args.json, lambda d: d["study_id"])
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    from service.demo import run_demo

    if args.dataset:
        load_dataset_arg(args.dataset)  # bad input before the service starts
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
    p: argparse.ArgumentParser = sub.add_parser("admin", help="create studies, create and revoke API keys")
    p.add_argument("action", choices=["create-study", "create-key", "revoke-key"])
    p.add_argument("--database", default=None)
    p.add_argument("--name", default="study", help="(create-study) study name")
    p.add_argument("--config", default=None, help="(create-study) StudyConfig JSON or a file holding it")
    p.add_argument("--petab", default=None,
                   help="(create-study) a PEtab problem's YAML: the study's model, noise, bounds, experiments and "
                        "measurements (docs/petab.md)")
    p.add_argument("--study", default=None, help="(create-key) study id; (revoke-key) the key's study, if given")
    p.add_argument("--key", default=None, help="(revoke-key) the key id (k_…)")
    p.add_argument("--role", default="write", choices=["read", "write", "admin"])
    p.add_argument("--label", default=None)
    p.add_argument("--json", action="store_true")
    return p


def _add_replay(sub: Any) -> argparse.ArgumentParser:
    p: argparse.ArgumentParser = sub.add_parser(
        "replay", help="stream a dataset directory into a running service in accelerated time"
    )
    add_deferred(p, _replay_arguments)  # the client (httpx, pydantic) only when replay is used
    return p


def _replay_arguments(p: argparse.ArgumentParser) -> None:
    import igbt_client.replay as replay

    replay.add_arguments(p)


def _cmd_replay(args: argparse.Namespace) -> int:
    import igbt_client.replay as replay

    require(Path(args.directory).is_dir(), "directory", f"no such directory: {args.directory}")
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

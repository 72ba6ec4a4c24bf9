"""Replay a dataset directory into a running service in accelerated time (``igbt replay DIR``).

The dataset format: ``experiments.json`` (a JSON list of experiment bodies exactly as
``POST /experiments`` takes them) and ``measurements.csv`` in long format with the header
``experiment_id,time,output,value[,sigma]`` (time in h). Measurements are posted in time order,
one request per (experiment, time), each with the key ``replay-<experiment>-<time>``: a re-run
after a crash stores nothing twice.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ._client import Client
from ._exceptions import ConflictError, IgbtError
from ._models import Estimate, MeasurementAck

__all__ = ["Dataset", "Group", "ReplayResult", "add_arguments", "groups", "load_dataset", "main", "replay", "run"]

MAX_ROWS = 1_000_000
DESCRIPTION = "Stream a dataset directory into a running igbt service in accelerated time."


@dataclass(frozen=True)
class Group:
    """The measurements of one experiment at one time: one ``POST``."""

    experiment_id: str
    t: float
    measurements: tuple[dict[str, Any], ...]


@dataclass(frozen=True)
class Dataset:
    experiments: tuple[dict[str, Any], ...]
    groups: tuple[Group, ...]


def _number(raw: str | None, where: str, name: str) -> float:
    try:
        x = float(raw)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise ValueError(f"{where}: {name} must be a number (got {raw!r})") from None
    if not math.isfinite(x):
        raise ValueError(f"{where}: {name} must be finite")
    return x


def groups(rows: Sequence[tuple[str, float, dict[str, Any]]], order: Sequence[str]) -> tuple[Group, ...]:
    """Rows ``(experiment_id, t, body)`` grouped by (experiment, t), sorted by time, then by the
    experiments' order in ``experiments.json``; the file's row order is kept within a group."""
    rank = {e: i for i, e in enumerate(order)}
    by_key: dict[tuple[str, float], list[dict[str, Any]]] = {}
    for experiment_id, t, body in rows:
        by_key.setdefault((experiment_id, t), []).append(body)
    keys = sorted(by_key, key=lambda k: (k[1], rank[k[0]]))
    return tuple(Group(e, t, tuple(by_key[(e, t)])) for e, t in keys)


def load_dataset(directory: str | Path) -> Dataset:
    """Read ``experiments.json`` and ``measurements.csv``; errors name the file, line and column."""
    root = Path(directory)
    try:
        bodies = json.loads((root / "experiments.json").read_text())
    except FileNotFoundError:
        raise FileNotFoundError(f"{root / 'experiments.json'} not found") from None
    except json.JSONDecodeError as exc:
        raise ValueError(f"experiments.json: invalid JSON ({exc.msg}, line {exc.lineno})") from None
    if not isinstance(bodies, list) or not all(isinstance(b, dict) and isinstance(b.get("id"), str) for b in bodies):
        raise ValueError("experiments.json: must be a JSON list of experiment bodies, each with an 'id'")
    order = [b["id"] for b in bodies]
    rows: list[tuple[str, float, dict[str, Any]]] = []
    path = root / "measurements.csv"
    try:
        fh = path.open(newline="")
    except FileNotFoundError:
        raise FileNotFoundError(f"{path} not found") from None
    with fh:
        reader = csv.DictReader(fh)
        need = {"experiment_id", "time", "output", "value"}
        if reader.fieldnames is None or not need <= set(reader.fieldnames):
            raise ValueError(f"measurements.csv: header must contain {sorted(need)}")
        for line, row in enumerate(reader, start=2):
            if line > MAX_ROWS:
                raise ValueError(f"measurements.csv: more than {MAX_ROWS} rows")
            where = f"measurements.csv line {line}"
            if row["experiment_id"] not in order:
                raise ValueError(f"{where}: unknown experiment {row['experiment_id']!r}")
            t = _number(row["time"], where, "time")
            body: dict[str, Any] = {"t": t, "output": row["output"], "value": _number(row["value"], where, "value")}
            if row.get("sigma") not in (None, ""):
                body["sigma"] = _number(row["sigma"], where, "sigma")
                if body["sigma"] <= 0:
                    raise ValueError(f"{where}: sigma must be > 0")
            rows.append((row["experiment_id"], t, body))
    return Dataset(tuple(bodies), groups(rows, order))


@dataclass
class ReplayResult:
    """What a replay did; ``revision``: the data revision after the last post."""

    created: list[str] = field(default_factory=list)
    existing: list[str] = field(default_factory=list)
    posts: int = 0
    accepted: int = 0
    duplicates: int = 0
    replayed: int = 0
    revision: int | None = None
    estimates: int = 0
    estimate: Estimate | None = None
    seconds: float = 0.0

    def to_json(self) -> dict[str, Any]:
        est = self.estimate
        return {"created": self.created, "existing": self.existing, "posts": self.posts, "accepted": self.accepted,
                "duplicates": self.duplicates, "replayed": self.replayed, "revision": self.revision,
                "estimates": self.estimates, "seconds": round(self.seconds, 3),
                "estimate": None if est is None else {"revision": est.revision, "status": est.status,
                                                      "nrmse_total": est.nrmse_total, "values": est.parameter_values()}}


def replay(client: Client, directory: str | Path, speed: float = 600.0,
           on_estimate: Callable[[Estimate], None] | None = None, wait_for_estimates: bool = True, *,
           timeout: float = 300.0, key_prefix: str = "replay",
           on_post: Callable[[Group, MeasurementAck], None] | None = None) -> ReplayResult:
    """Create the dataset's experiments (existing ones are skipped), then post its measurements in
    time order, ``speed`` times faster than real time (a group at time t is posted
    ``(t − t_first)·3600/speed`` s after the first, on a monotonic clock). With
    ``wait_for_estimates`` each post waits for the estimate reflecting it (``on_estimate`` sees it)."""
    if not (speed > 0 and math.isfinite(speed)):
        raise ValueError("speed must be a positive number (times faster than real time)")
    data = load_dataset(directory)
    result = ReplayResult()
    started = time.monotonic()
    for body in data.experiments:
        try:
            client.experiments.create(body)
            result.created.append(body["id"])
        except ConflictError as exc:
            if exc.type != "already_exists":
                raise
            result.existing.append(body["id"])
    t_first = data.groups[0].t if data.groups else 0.0
    clock = time.monotonic()
    for group in data.groups:
        delay = clock + (group.t - t_first) * 3600.0 / speed - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        ack = client.measurements.add(group.experiment_id, list(group.measurements),
                                      idempotency_key=f"{key_prefix}-{group.experiment_id}-{group.t!r}")
        result.posts += 1
        result.accepted += ack.accepted
        result.duplicates += ack.duplicates
        result.replayed += ack.replayed
        result.revision = ack.revision
        if on_post is not None:
            on_post(group, ack)
        if wait_for_estimates:
            estimate = client.estimate.wait(ack.revision, timeout)
            if result.estimate is None or estimate.revision != result.estimate.revision:
                result.estimates += 1
                result.estimate = estimate
                if on_estimate is not None:
                    on_estimate(estimate)
    result.seconds = time.monotonic() - started
    return result


# ------------------------------------------------------------------------------------------ CLI
def add_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """The ``igbt replay`` arguments (for a subparser: ``add_arguments(p); p.set_defaults(func=run)``)."""
    parser.add_argument("directory", metavar="DIR", help="dataset directory: experiments.json + measurements.csv")
    parser.add_argument("--url", default=None, help="service URL (default: $IGBT_URL or http://127.0.0.1:8000)")
    parser.add_argument("--key", default=None, help="API key with role write (default: $IGBT_API_KEY)")
    parser.add_argument("--speed", type=float, default=600.0, help="times faster than real time (default 600)")
    parser.add_argument("--no-wait", action="store_true", help="do not wait for an estimate after each post")
    parser.add_argument("--timeout", type=float, default=300.0, help="seconds to wait for each estimate")
    parser.add_argument("--max-retries", type=int, default=None, help="retries per request (default 3)")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")
    return parser


def run(args: argparse.Namespace) -> int:
    """Run ``igbt replay`` from parsed arguments; 0 on success, 1 on a service error, 2 on bad input."""
    def on_post(group: Group, ack: MeasurementAck) -> None:
        if not args.json:
            print(f"{group.experiment_id} t={group.t:g} h: {ack.accepted} new, {ack.duplicates} duplicate(s), "
                  f"revision {ack.revision}", flush=True)

    def on_estimate(est: Estimate) -> None:
        if not args.json:
            nrmse = "–" if est.nrmse_total is None else f"{est.nrmse_total:.3g}"
            print(f"  estimate revision {est.revision}: {est.status}, NRMSE {nrmse}", flush=True)

    try:
        with Client(args.url, args.key, max_retries=args.max_retries) as client:
            result = replay(client, args.directory, args.speed, on_estimate, not args.no_wait, timeout=args.timeout,
                            on_post=on_post)
    except (ValueError, FileNotFoundError) as exc:
        print(f"igbt replay: error: {exc}", file=sys.stderr)
        return 2
    except IgbtError as exc:
        print(f"igbt replay: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("igbt replay: interrupted; run it again to resume (nothing is stored twice)", file=sys.stderr)
        return 130
    if args.json:
        print(json.dumps(result.to_json(), indent=1))
    else:
        print(f"created {len(result.created)}, existing {len(result.existing)} experiment(s); {result.posts} posts, "
              f"{result.accepted} new, {result.duplicates} duplicate measurements; revision {result.revision}; "
              f"{result.seconds:.1f} s")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m igbt_client.replay DIR --url … --key … --speed 600 [--json]``."""
    parser = add_arguments(argparse.ArgumentParser(prog="igbt replay", description=DESCRIPTION))
    return run(parser.parse_args(argv))


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())

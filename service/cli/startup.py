"""``igbt bench cli``: how long the command line takes to start, against bare Python start-up.

Each command runs ``repeats`` times in a fresh process (round robin, so that a load spike on the
machine falls on every command alike); the figure is the median wall time, and the difference
and ratio to ``python -c pass`` measured in the same run.
"""

from __future__ import annotations

import os
import statistics
import subprocess
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

__all__ = ["CLI_COMMANDS", "bench_cli", "igbt_command"]


def igbt_command() -> list[str]:
    """The installed ``igbt`` script beside this interpreter, else ``python -m service.cli``."""
    script = Path(sys.executable).parent / "igbt"
    return [str(script)] if script.exists() else [sys.executable, "-m", "service.cli"]


#: what is timed: name → argv (the baseline first)
CLI_COMMANDS: dict[str, list[str]] = {
    "python -c pass": [sys.executable, "-c", "pass"],
    "import service.cli": [sys.executable, "-c", "import service.cli"],
    "igbt --help": [*igbt_command(), "--help"],
    "igbt fit --nsim x (argument error)": [*igbt_command(), "fit", "--nsim", "x"],
}


def _time(argv: Sequence[str], env: Mapping[str, str] | None) -> tuple[float, int]:
    t0 = time.perf_counter()
    done = subprocess.run(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env, timeout=300,
                          check=False)
    return time.perf_counter() - t0, done.returncode


def bench_cli(repeats: int = 5, commands: Mapping[str, Sequence[str]] | None = None,
              env: Mapping[str, str] | None = None) -> dict[str, Any]:
    """Median seconds of each command over ``repeats`` fresh processes; the first command is the
    baseline every other is compared with (``minus_baseline_s``, ``ratio``)."""
    if repeats < 1:
        raise ValueError("repeats must be ≥ 1")
    commands = dict(commands or CLI_COMMANDS)
    env = dict(env if env is not None else os.environ)
    runs: dict[str, list[float]] = {name: [] for name in commands}
    codes: dict[str, set[int]] = {name: set() for name in commands}
    for _ in range(repeats):
        for name, argv in commands.items():
            seconds, code = _time(argv, env)
            runs[name].append(seconds)
            codes[name].add(code)
    baseline = next(iter(commands))
    base = statistics.median(runs[baseline])
    results = {
        name: {
            "argv": list(commands[name]),
            "median_s": statistics.median(times),
            "min_s": min(times),
            "max_s": max(times),
            "exit_codes": sorted(codes[name]),
            "minus_baseline_s": statistics.median(times) - base,
            "ratio": statistics.median(times) / base if base > 0 else float("nan"),
        }
        for name, times in runs.items()
    }
    return {"baseline": baseline, "repeats": repeats, "python": sys.version.split()[0], "commands": results,
            "target": "igbt --help and an argument error ≤ 0.5 s above bare Python start-up"}


def human_cli(d: dict[str, Any]) -> str:
    lines = [f"start-up, median of {d['repeats']} fresh processes (Python {d['python']}):"]
    width = max(len(name) for name in d["commands"])
    for name, r in d["commands"].items():
        rel = "baseline" if name == d["baseline"] else f"{r['minus_baseline_s']:+.3f} s, {r['ratio']:.1f}×"
        lines.append(f"  {name:<{width}} {r['median_s']:7.3f} s   ({rel}; exit {','.join(map(str, r['exit_codes']))})")
    lines.append(f"target: {d['target']}")
    return "\n".join(lines)

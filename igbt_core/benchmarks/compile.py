"""Kernel compile cost: a never-seen model variant (cold) and the same variant from the cache.

``states_ready_seconds``: from the new spec to its first state-only simulation (screening can
start). ``ready_seconds``: until the sensitivity kernels are compiled too — they compile in a
background thread while a 1000-sample screening runs, as in the service. ``cached_seconds``: the
same variant in a fresh process (kernels loaded from disk), states and sensitivities.
``ready_cpu_seconds``: CPU seconds of this process (all threads) until ready — the figure least
sensitive to other work on a shared machine.

Baseline, in the same run: the previous kernel representation (``backend="numba"``: numba types
every statement, directional second derivatives as whole expressions), a different never-seen
variant per repeat, alternating with the current one; medians of ``repeats``.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
import uuid
from dataclasses import replace
from typing import Any

import numpy as np

from igbt_core.models.builtin import fedbatch
from igbt_core.models.spec import ModelSpec
from igbt_core.simulate.codegen import compile_system

__all__ = ["TARGET_READY_SECONDS", "bench_compile", "variant", "time_ready"]

#: issue 15: a new model variant's kernels ready (states and sensitivities) within this
TARGET_READY_SECONDS = 1.5


def variant(nonce: int) -> ModelSpec:
    """The candidate model with a unique harmless factor, so its kernels are new to every cache."""
    base = fedbatch()
    rates = dict(base.rates)
    rates["r_X"] = f"({rates['r_X']})*(1 + {nonce}e-30*c_S)"
    return replace(base, name=f"fedbatch_variant_{nonce}", rates=rates).validate()


def time_ready(spec: ModelSpec, screening: int = 1000, backend: str | None = None) -> dict[str, float]:
    """Seconds from ``spec`` to its first state simulation, to a ``screening``-sample screening (the
    sensitivity kernels compiling meanwhile) and to its first sensitivity simulation."""
    from igbt_core.estimation.sampling import latin_hypercube_log10
    from igbt_core.simulate.batch import simulate
    from igbt_core.study.casestudy import case_study, experiments

    exps = experiments()
    t0, c0 = time.perf_counter(), time.process_time()
    compiled = compile_system(spec.to_symbolic(), backend)
    simulate(compiled, np.array(spec.lower_bounds), exps[:1], constants=spec.constants)
    states = time.perf_counter() - t0
    compiled.prefetch_sensitivities()
    P = latin_hypercube_log10(screening, case_study().lower, case_study().upper, np.random.default_rng(0))
    simulate(compiled, P, exps, constants=spec.constants)
    screened = time.perf_counter() - t0
    simulate(compiled, np.array(spec.lower_bounds), exps[:1], constants=spec.constants, sensitivities=True)
    ready = time.perf_counter() - t0
    return {"states_ready": states, "screened": screened, "ready": ready, "ready_cpu": time.process_time() - c0}


def _cached_in_fresh_process(nonce: int, backend: str) -> dict[str, float]:
    code = (
        "import json;"
        "from igbt_core.benchmarks.compile import variant, time_ready;"
        f"print(json.dumps(time_ready(variant({nonce}), screening=10, backend={backend!r})))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=os.environ.copy(), check=True
    )
    result: dict[str, float] = json.loads(out.stdout.strip().splitlines()[-1])
    return result


def bench_compile(repeats: int = 3, baseline: bool = True) -> dict[str, Any]:
    """Seconds until a new variant simulates (cold) and until the same variant simulates in a fresh
    process, for the current kernels and (``baseline``) the previous ones, medians of ``repeats``."""
    from igbt_core.simulate.codegen import kernel_backend

    time_ready(fedbatch(), screening=10)  # the generic integrator itself is compiled once (or loaded) first
    current = kernel_backend()
    backends = [current] + (["numba"] if baseline and current != "numba" else [])
    runs: dict[str, list[dict[str, float]]] = {b: [] for b in backends}
    nonces: dict[str, list[int]] = {b: [] for b in backends}
    for _ in range(repeats):
        for b in backends:  # alternating, so that both see the same machine load
            nonce = uuid.uuid4().int % 10**9
            runs[b].append(time_ready(variant(nonce), backend=b))
            nonces[b].append(nonce)
    cached = {b: _cached_in_fresh_process(nonces[b][0], b) for b in backends}

    def summary(b: str) -> dict[str, Any]:
        med = {k: float(np.median([r[k] for r in runs[b]])) for k in ("states_ready", "screened", "ready", "ready_cpu")}
        return {
            "backend": b,
            "states_ready_seconds": med["states_ready"],
            "screening_1000_done_seconds": med["screened"],
            "ready_seconds": med["ready"],
            "ready_seconds_runs": [r["ready"] for r in runs[b]],
            "ready_cpu_seconds": med["ready_cpu"],  # this process, all threads: less sensitive to load
            "states_ready_seconds_runs": [r["states_ready"] for r in runs[b]],
            "cached_seconds": cached[b]["ready"],
        }

    out = summary(current)
    out.update({"cold_seconds": out["ready_seconds"], "nonce": nonces[current][0], "repeats": repeats,
                "load_average_1min": os.getloadavg()[0], "target_ready_seconds": TARGET_READY_SECONDS})
    if len(backends) > 1:
        base = summary("numba")
        out["baseline"] = base
        out["speedup_ready"] = base["ready_seconds"] / out["ready_seconds"]
        out["speedup_states_ready"] = base["states_ready_seconds"] / out["states_ready_seconds"]
        out["speedup_ready_cpu"] = base["ready_cpu_seconds"] / out["ready_cpu_seconds"]
    return out

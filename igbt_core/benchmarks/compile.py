"""Kernel compile cost: a never-seen model variant (cold) and the same variant from the cache.

``states_ready_seconds``: from the new spec to its first state-only simulation (screening can
start). ``ready_seconds``: until the sensitivity kernels are compiled too — they compile in a
background thread while a 1000-sample screening runs, as in the service. ``cached_seconds``: the
same variant in a fresh process (kernels loaded from disk), states and sensitivities.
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

__all__ = ["bench_compile", "variant", "time_ready"]


def variant(nonce: int) -> ModelSpec:
    """The candidate model with a unique harmless factor, so its kernels are new to every cache."""
    base = fedbatch()
    rates = dict(base.rates)
    rates["r_X"] = f"({rates['r_X']})*(1 + {nonce}e-30*c_S)"
    return replace(base, name=f"fedbatch_variant_{nonce}", rates=rates).validate()


def time_ready(spec: ModelSpec, screening: int = 1000) -> dict[str, float]:
    """Seconds from ``spec`` to its first state simulation, to a ``screening``-sample screening (the
    sensitivity kernels compiling meanwhile) and to its first sensitivity simulation."""
    from igbt_core.estimation.sampling import latin_hypercube_log10
    from igbt_core.simulate.batch import simulate
    from igbt_core.study.casestudy import case_study, experiments

    exps = experiments()
    t0 = time.perf_counter()
    compiled = compile_system(spec.to_symbolic())
    simulate(compiled, np.array(spec.lower_bounds), exps[:1], constants=spec.constants)
    states = time.perf_counter() - t0
    compiled.prefetch_sensitivities()
    P = latin_hypercube_log10(screening, case_study().lower, case_study().upper, np.random.default_rng(0))
    simulate(compiled, P, exps, constants=spec.constants)
    screened = time.perf_counter() - t0
    simulate(compiled, np.array(spec.lower_bounds), exps[:1], constants=spec.constants, sensitivities=True)
    return {"states_ready": states, "screened": screened, "ready": time.perf_counter() - t0}


def bench_compile() -> dict[str, Any]:
    """Seconds until a new variant simulates (cold) and until the same variant simulates in a fresh process."""
    time_ready(fedbatch(), screening=10)  # the generic integrator itself is compiled once (or loaded) first
    nonce = uuid.uuid4().int % 10**9
    cold = time_ready(variant(nonce))
    code = (
        "import json;"
        "from igbt_core.benchmarks.compile import variant, time_ready;"
        f"print(json.dumps(time_ready(variant({nonce}), screening=10)))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=os.environ.copy(), check=True
    )
    cached = json.loads(out.stdout.strip().splitlines()[-1])
    return {
        "states_ready_seconds": cold["states_ready"],
        "screening_1000_done_seconds": cold["screened"],
        "ready_seconds": cold["ready"],
        "cached_seconds": cached["ready"],
        "cold_seconds": cold["ready"],
        "nonce": nonce,
    }

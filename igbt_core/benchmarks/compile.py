"""Kernel compile cost: a never-seen model variant (cold) and the same variant from the cache."""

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

from ..models.builtin import fedbatch
from ..models.codegen import compile_system
from ..models.spec import ModelSpec

__all__ = ["bench_compile", "variant"]


def variant(nonce: int) -> ModelSpec:
    """The candidate model with a unique harmless factor, so its kernels are new to every cache."""
    base = fedbatch()
    rates = dict(base.rates)
    rates["r_X"] = f"({rates['r_X']})*(1 + {nonce}e-30*c_S)"
    return replace(base, name=f"fedbatch_variant_{nonce}", rates=rates).validate()


def _time_compile(spec: ModelSpec) -> float:
    t0 = time.perf_counter()
    compiled = compile_system(spec.to_symbolic())
    # the first call of each kernel also counts (it must be ready to simulate)
    from ..casestudy import experiments
    from ..simulate.batch import simulate

    simulate(compiled, np.array(spec.lower_bounds), experiments()[:1], constants=spec.constants)
    return time.perf_counter() - t0


def bench_compile() -> dict[str, Any]:
    """Seconds until a new variant simulates (cold) and until the same variant simulates in a fresh process."""
    _time_compile(fedbatch())  # the generic integrator itself is compiled once (or loaded) first
    nonce = uuid.uuid4().int % 10**9
    cold = _time_compile(variant(nonce))
    code = (
        "import json, time; t0 = time.perf_counter();"
        "from igbt_core.benchmarks.compile import variant, _time_compile;"
        f"print(json.dumps({{'seconds': _time_compile(variant({nonce}))}}))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=os.environ.copy(), check=True
    )
    cached = json.loads(out.stdout.strip().splitlines()[-1])["seconds"]
    return {"cold_seconds": cold, "cached_seconds": cached, "nonce": nonce}

"""Time of the case study's structural identifiability matrix (3 outputs, unknown ICs)."""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from igbt_core.identifiability import structural_identifiability
from igbt_core.models.builtin import fedbatch

__all__ = ["bench_identifiability"]


def bench_identifiability(repeats: int = 3) -> dict[str, Any]:
    system = fedbatch().to_symbolic()
    times = []
    result = None
    for i in range(repeats):
        t0 = time.perf_counter()
        result = structural_identifiability(system, rng=np.random.default_rng(i))
        times.append(time.perf_counter() - t0)
    assert result is not None
    return {"seconds": float(np.median(times)), "m_id": result.m_id.tolist(), "repeats": repeats}

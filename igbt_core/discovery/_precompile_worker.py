"""The candidate compiler process (:func:`igbt_core.discovery.refit.precompile`): one JSON line per
candidate on stdin (``{"i": index, "spec": ModelSpec JSON}``), its kernels generated and compiled
into the shared caches (``IGBT_CACHE_DIR``, ``NUMBA_CACHE_DIR``) — or loaded from them when the
parent compiled that candidate first —, two JSON lines per candidate on stdout (``{"start": index}``,
then ``{"i": index, "ok": bool, "seconds": float}``). Ends at the end of its input."""

from __future__ import annotations

import json
import sys
import time


def main() -> int:
    from igbt_core.models.spec import ModelSpec
    from igbt_core.simulate.batch import compile_model

    print(json.dumps({"ready": True}), flush=True)
    for line in sys.stdin:
        if not line.strip():
            continue
        msg = json.loads(line)
        print(json.dumps({"start": msg["i"]}), flush=True)
        t0 = time.perf_counter()
        try:
            compile_model(ModelSpec.from_json(msg["spec"])).sensitivity_kernels()
            ok = True
        except Exception:  # noqa: BLE001 - the candidate's own evaluation in the parent reports the error
            ok = False
        print(json.dumps({"i": msg["i"], "ok": ok, "seconds": time.perf_counter() - t0}), flush=True)
    return 0


if __name__ == "__main__":  # pragma: no cover - run as a process
    sys.exit(main())

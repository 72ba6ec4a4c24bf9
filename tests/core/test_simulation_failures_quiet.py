"""Issue 14, item 5 (the part on printing): a simulation that fails numerically (an experiment with
``V = 0``, the root or log of a negative state) is a sample with a status, and prints nothing.

Before, the kernels were compiled with numba's Python error model: a division by zero raised
ZeroDivisionError inside a kernel called as a first-class function, which numba cannot propagate,
so it printed "Exception ignored in: '<numba.core.cpu.CPUContext>'" and a traceback on every call
(~440 000 lines for one job) and left the output unwritten — and the sample was reported ``ok``.
The test runs the simulations in a subprocess and reads everything it wrote."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

SCRIPT = textwrap.dedent(
    """
    import json
    import numpy as np
    from igbt_core.discovery import custom_term
    from igbt_core.models import fedbatch
    from igbt_core.simulate import Experiment, simulate

    def experiment(V):
        return Experiment(id="A", initial_state={"m_S": 27.0, "m_X": 3.0, "m_P": 0.0, "V": V}, t_end=48.0,
                          t_out=(1.0, 24.0, 48.0), inputs={"u_S": [[18.0, 48.0, 0.001]]},
                          constants={"c_S_in": 200.0})

    def nominal(spec):
        return np.array([p.nominal if p.nominal is not None else (p.lower * p.upper) ** 0.5
                         for p in spec.parameters])

    base = fedbatch()
    cases = {"V=0": (base, experiment(0.0))}
    for name, text in {"sqrt of a negative state": "k_q*sqrt(m_X - 10)",
                       "log of a negative state": "k_q*log(m_X - 10)",
                       "fractional power of a negative state": "k_q*(m_X - 10)**0.5"}.items():
        spec = custom_term(base, "m_X", text, {"k_q": {"lower": 0.01, "upper": 1.0}})
        cases[name] = (spec, experiment(1.0))
    out = {}
    for name, (spec, exp) in cases.items():
        for sens in (False, True):
            r = simulate(spec, nominal(spec), [exp], sensitivities=sens)
            out[f"{name}, sensitivities={sens}"] = [int(r.status[0, 0]), bool(np.isnan(r.y).all())]
    ok = simulate(base, nominal(base), [experiment(1.0)], sensitivities=True)
    out["V=1"] = [int(ok.status[0, 0]), bool(np.isfinite(ok.y).all())]
    print("RESULT " + json.dumps(out))
    """
)


def test_failing_simulations_are_a_status_and_print_nothing(tmp_path: Path) -> None:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    env.setdefault("NUMBA_CACHE_DIR", str(ROOT / ".cache" / "numba"))
    env.setdefault("IGBT_CACHE_DIR", str(ROOT / ".cache" / "igbt"))
    proc = subprocess.run([sys.executable, "-c", SCRIPT], cwd=tmp_path, env=env, capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    lines = (proc.stdout + proc.stderr).splitlines()
    noise = [line for line in lines if not line.startswith("RESULT ")]
    assert noise == [], "\n".join(noise[:20]) + f"\n… {len(noise)} lines"
    result = json.loads(lines[-1].removeprefix("RESULT "))
    assert result.pop("V=1") == [0, True]  # the same experiment with a volume simulates fine
    assert len(result) == 8
    for case, (status, all_nan) in result.items():
        assert status == 3, case  # STATUS_NON_FINITE: "non-finite value in the state or right-hand side"
        assert all_nan, case  # a failed sample has no outputs

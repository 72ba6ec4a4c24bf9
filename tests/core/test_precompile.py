"""Issue 15: candidates' kernels compiled ahead in a child process land in the shared caches, and
this process then loads them from numba's cache instead of compiling them a second time."""

from __future__ import annotations

import sys
import time
import uuid
from pathlib import Path

import numpy as np
import pytest

from igbt_core.discovery import custom_term
from igbt_core.discovery.refit import Precompiler, precompile
from igbt_core.models import fedbatch
from igbt_core.simulate.batch import compile_model


def _new_specs(n: int) -> list:  # type: ignore[type-arg]
    nonce = uuid.uuid4().int % 10**9  # never seen by any cache
    prior = {"k_q": {"lower": 1e-4, "upper": 1.0, "nominal": 1e-2}}
    return [custom_term(fedbatch(), "m_X", f"-k_q*m_X*(1 + {nonce + i}e-30*c_S)", prior) for i in range(n)]


def test_process_mode_compiles_into_the_caches_this_process_loads(tmp_path: Path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    monkeypatch.setenv("IGBT_CACHE_DIR", str(tmp_path))
    specs = _new_specs(2)
    ahead = precompile(specs, "process")
    try:
        assert ahead.mode == "process"
        for done in ahead._done:
            assert done.wait(300)
        assert sorted(ahead.seconds) == [0, 1] and all(s > 0 for s in ahead.seconds.values())
        for spec in specs:
            m = compile_model(spec)
            jacp, djac, dout = m.sensitivity_kernels()
            for k in (m.rhs, m.jac, m.out, jacp, djac, dout):
                assert sum(k._dispatcher.stats.cache_hits.values()) == 1  # loaded, not compiled here
            dx = np.zeros(m.nx)
            m.rhs(np.array([10.0, 1.0, 0.5, 1.0]), np.array(spec.lower_bounds), np.array([0.0, 500.0]), dx)
            assert np.all(np.isfinite(dx))
        assert len(list((tmp_path / "kernels").glob("*_ir.py"))) == 4  # states + sens of each
    finally:
        ahead.close()


def test_wait_returns_at_once_for_a_candidate_the_child_has_not_started(tmp_path: Path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    monkeypatch.setenv("IGBT_CACHE_DIR", str(tmp_path))
    specs = _new_specs(3)
    ahead = Precompiler(specs, "process")
    try:
        t0 = time.perf_counter()
        ahead.wait(2)  # the child is still importing: this process compiles candidate 2 itself
        assert time.perf_counter() - t0 < 0.5
        assert not ahead._done[2].is_set()
        compile_model(specs[2]).sensitivity_kernels()
        assert ahead._done[2].wait(300)  # the child reaches it later and loads it from the cache
    finally:
        ahead.close()


def test_close_stops_a_child_still_compiling(tmp_path: Path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    monkeypatch.setenv("IGBT_CACHE_DIR", str(tmp_path))
    ahead = Precompiler(_new_specs(6), "process")
    proc = ahead._proc
    assert proc is not None
    ahead.close()
    assert proc.poll() is not None


def test_a_child_that_cannot_start_falls_back_to_a_thread(tmp_path: Path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    monkeypatch.setenv("IGBT_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(sys, "executable", str(tmp_path / "no-such-python"))
    specs = _new_specs(1)
    ahead = Precompiler(specs, "process")
    assert ahead.mode == "thread"
    ahead._done[0].wait(120)
    assert compile_model(specs[0]).nx == 4


def test_off_and_unknown_modes() -> None:
    ahead = Precompiler(_new_specs(1), "off")
    ahead.wait(0)  # returns at once
    assert ahead.mode == "off"
    with pytest.raises(ValueError, match="precompile mode"):
        Precompiler([], "fork")

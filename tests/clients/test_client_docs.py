"""docs/client.md: every ```python block runs, in order, as one script against a live server."""

from __future__ import annotations

import contextlib
import io
import re
from pathlib import Path

import pytest
from client_helpers import LiveServer

DOC = Path(__file__).resolve().parents[2] / "docs" / "client.md"


def python_blocks(text: str) -> list[str]:
    return re.findall(r"^```python\n(.*?)^```", text, flags=re.DOTALL | re.MULTILINE)


def test_docs_examples_run(live_server: LiveServer, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    blocks = python_blocks(DOC.read_text())
    assert len(blocks) >= 10
    study = live_server.study()
    monkeypatch.setenv("IGBT_URL", live_server.url)
    monkeypatch.setenv("IGBT_API_KEY", study.keys["write"])
    for var in ("IGBT_TIMEOUT", "IGBT_MAX_RETRIES"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.chdir(tmp_path)
    namespace: dict[str, object] = {"__name__": "__docs__"}
    out = io.StringIO()
    try:
        for i, block in enumerate(blocks):
            with contextlib.redirect_stdout(out):
                try:
                    exec(compile(block, f"{DOC.name}[python block {i}]", "exec"), namespace)
                except Exception as exc:
                    raise AssertionError(f"block {i} failed:\n{block}\n--- output so far:\n{out.getvalue()}") from exc
    finally:
        client = namespace.get("client")
        if client is not None:
            client.close()  # type: ignore[attr-defined]
    printed = out.getvalue()
    assert "validation_error field: measurements[0].sigma" in printed
    assert "immutable_past inputs.u_S[0]" in printed
    assert "['R1'] 3 replayed 6 stored" in printed
    assert "async: ok" in printed and "in-process: demo" in printed

"""docs/models.md runs: its model files load and match the schema, its ``igbt`` commands print
what the page shows, its ```python blocks run in order as one script and print the ```text block
that follows each; every field of the schema is documented on the page."""

from __future__ import annotations

import contextlib
import io
import json
import re
import shlex
from dataclasses import dataclass
from pathlib import Path

import jsonschema_rs
import pytest

from igbt_core.models import ModelSpec
from igbt_core.models.schema import model_json_schema
from igbt_core.models.spec import FIELDS, PARAMETER_FIELDS, STATE_FIELDS

DOC = Path(__file__).resolve().parents[2] / "docs" / "models.md"


@dataclass(frozen=True)
class Block:
    info: str  # the fence's info string, e.g. "json yeast.json", "python", "console"
    body: str


@dataclass(frozen=True)
class Shown:
    """What the page shows for one example and what running it printed."""

    where: str
    expected: str
    actual: str


def blocks(text: str) -> list[Block]:
    return [Block(info.strip(), body) for info, body in re.findall(r"^```([^\n]*)\n(.*?)^```", text, re.M | re.S)]


def _igbt(command: str) -> str:
    from service.cli import main

    out = io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(out):
        main(shlex.split(command)[1:])
    return out.getvalue()


def _console(body: str) -> list[tuple[str, str]]:
    """(command, the output shown under it) for every ``$ igbt …`` line."""
    runs: list[tuple[str, list[str]]] = []
    for line in body.splitlines():
        if line.startswith("$ "):
            runs.append((line[2:], []))
        else:
            runs[-1][1].append(line)
    return [(cmd, "".join(f"{x}\n" for x in out)) for cmd, out in runs]


def run_page(text: str) -> list[Shown]:
    """Run every example of the page in the current directory, in order."""
    shown: list[Shown] = []
    namespace: dict[str, object] = {"__name__": "__docs__"}
    items = blocks(text)
    for i, block in enumerate(items):
        kind, _, name = block.info.partition(" ")
        if kind == "json":
            data = json.loads(block.body)
            if name:
                Path(name).write_text(block.body)
                ModelSpec.from_json(block.body)
                errors = [e.message for e in jsonschema_rs.validator_for(model_json_schema()).iter_errors(data)]
                assert errors == [], (name, errors)
        elif kind == "console":
            shown += [Shown(f"$ {cmd}", expected, _igbt(cmd)) for cmd, expected in _console(block.body)]
        elif kind == "python":
            out = io.StringIO()
            with contextlib.redirect_stdout(out):
                exec(compile(block.body, f"{DOC.name}[block {i}]", "exec"), namespace)
            following = items[i + 1] if i + 1 < len(items) else None
            expected = following.body if following is not None and following.info == "text" else ""
            shown.append(Shown(f"python block {i}", expected, out.getvalue()))
        else:
            assert kind == "text", f"block {i}: unknown kind {block.info!r}"
    return shown


def test_every_example_on_the_page_prints_what_the_page_shows(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    shown = run_page(DOC.read_text())
    assert len(shown) >= 8
    for s in shown:
        assert s.actual == s.expected, f"{s.where}: the page shows\n{s.expected}\nbut it printed\n{s.actual}"
    assert ModelSpec.from_json((tmp_path / "my_culture.json").read_text()).name == "my_culture"


def test_the_worked_example_is_not_the_case_study_and_uses_biologists_names() -> None:
    model = json.loads(next(b.body for b in blocks(DOC.read_text()) if b.info == "json yeast.json"))
    spec = ModelSpec.from_json(model)
    assert {"S", "N", "X", "E", "V"} <= set(spec.state_names)
    assert not set(spec.parameter_names) & {"Y_SX", "mu_maxX", "K_SX", "K_PX"}


def test_every_field_of_the_format_is_documented() -> None:
    text = DOC.read_text()
    for name in (*FIELDS, *STATE_FIELDS, *PARAMETER_FIELDS):  # a table row starts with it
        assert re.search(rf"^\| (`\w+`, )?`{name}`[ ,]", text, re.M), name
    assert '`"log10"`' in text

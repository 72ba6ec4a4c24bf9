"""``igbt diagnose`` offline: a near-equivalent runner-up points to the ``igbt design`` command of the
pair, and that command is one the real ``igbt`` parser accepts with the pair as rivals."""

from __future__ import annotations

import argparse
import shlex

from service.cli import build_parser
from service.cli.analysis import _link_design_command


def _report(near: bool) -> dict:
    return {"candidates": [{"effect": "maintenance", "target": "m_S"}, {"effect": "death", "target": "m_X"}],
            "runner_up": {"effect": "death", "target": "m_X", "margin_bic": 3.1, "near_equivalent": near},
            "recommendation": "Add maintenance on m_S."}


def test_a_near_equivalent_runner_up_gets_a_design_command_the_cli_accepts() -> None:
    args = argparse.Namespace(dataset="my data/", model="fedbatch", noise=None, seed=7)
    out = _link_design_command(_report(True), args)
    link = out["runner_up"]["design"]
    assert link["rivals"] == ["maintenance:m_S", "death:m_X"]
    assert link["command"] in out["recommendation"]
    argv = shlex.split(link["command"])
    assert argv[:2] == ["igbt", "design"]
    parsed = build_parser().parse_args(argv[1:])
    assert parsed.dataset == "my data/" and parsed.model == "fedbatch" and parsed.seed == 7
    assert parsed.objective == "discrimination" and parsed.rival == ["maintenance:m_S", "death:m_X"]


def test_no_link_without_a_near_equivalent_runner_up() -> None:
    args = argparse.Namespace(dataset="d", model="fedbatch", noise=None, seed=0)
    assert _link_design_command(_report(False), args) == _report(False)

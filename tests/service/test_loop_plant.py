"""``igbt loop``'s plant file, the round decision and the batches, without a service: the example
plant parses into the plant of the design benchmark's first pair; every kind of fault is an error
naming the field (and ``igbt loop --json`` exits 2 with ``{"error": {"field", "message"}}``
before anything starts); the decision rule on hand-made rankings."""

from __future__ import annotations

import copy
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from igbt_core.benchmarks.design import pair_cases
from igbt_core.estimation.problem import Measurement
from service.cli import main
from service.loop.decide import Ranked, decide, margin_of, ranked_candidates
from service.loop.plant import PlantFileError, load_model_arg, parse_plant, plant_data
from service.loop.runner import _batches

ROOT = Path(__file__).resolve().parents[2]
EXAMPLE = ROOT / "docs" / "examples" / "plants" / "fedbatch_maintenance.json"


def _example() -> dict[str, Any]:
    return json.loads(EXAMPLE.read_text())


def test_the_example_plant_is_the_benchmarks_first_pair() -> None:
    plant = parse_plant(_example())
    case = pair_cases()[0]  # maintenance vs death: built independently in igbt_core.benchmarks.design
    assert plant.hidden == ("maintenance:m_S",)
    assert plant.model.content_hash() == case.plant.model.content_hash()
    np.testing.assert_array_equal(plant.theta, case.plant.theta)
    assert plant.noise == case.plant.noise
    assert [s.experiment.id for s in plant.experiments] == [e.id for e in case.experiments]
    for s, e in zip(plant.experiments, case.experiments, strict=True):
        assert s.experiment.initial_state == e.initial_state and s.experiment.inputs == e.inputs
        assert all(ts == tuple(e.t_out) for ts in s.t_samples.values())
        assert set(s.t_samples) == {"c_S", "c_X", "c_P"}
    assert plant.objective == "auto" and plant.batches == 3
    assert plant.design["samples"] == case.space.sampling.count and "objective" not in plant.design


def test_the_plant_measures_like_the_offline_loop() -> None:
    """Same plant, same experiment, same Generator: the values of the benchmark's plant_measurements."""
    from igbt_core.design.loop import plant_measurements
    from igbt_core.design.space import DesignPoint

    plant = parse_plant(_example())
    case = pair_cases()[0]
    start = plant.experiments[0]
    ours = plant_data(plant, start.experiment, start.t_samples, np.random.default_rng(7))
    theirs = plant_measurements(case.plant, DesignPoint(case.experiments[0].with_t_out(()), start.t_samples),
                                np.random.default_rng(7))
    key = lambda m: (m.t, m.output)  # noqa: E731
    assert sorted(ours, key=key) == sorted(theirs, key=key) and ours == sorted(ours, key=key)
    assert len(ours) == 3 * 20


def _with(path: str, value: Any, *, delete: bool = False) -> dict[str, Any]:
    """The example with one value at a dotted/indexed ``path`` replaced (or deleted)."""
    data = copy.deepcopy(_example())
    parts = path.replace("]", "").replace("[", ".").split(".")
    node: Any = data
    for p in parts[:-1]:
        node = node[int(p)] if isinstance(node, list) else node[p]
    last: Any = int(parts[-1]) if isinstance(node, list) else parts[-1]
    if delete:
        del node[last]
    else:
        node[last] = value
    return data


@pytest.mark.parametrize(("path", "value", "field"), [
    ("color", "blue", "color"),
    ("model", "nope", "model"),
    ("effects[0].effect", "sorcery", "effects[0].effect"),
    ("effects[0].target", "m_Q", "effects[0].target"),
    ("parameters.m_s", 5.0, "parameters.m_s"),  # above maintenance's prior bound 1
    ("parameters.m_s", -1.0, "parameters.m_s"),
    ("parameters.k_q", 1.0, "parameters.k_q"),
    ("noise.a.c_Q", 0.1, "noise.a.c_Q"),
    ("noise", {"a": {"c_S": 0.1}}, "noise"),
    ("experiments", [], "experiments"),
    ("experiments[1].t_samples", [5, 200], "experiments[1].t_samples.c_S[1]"),
    ("experiments[1].t_samples", {"c_Q": [5]}, "experiments[1].t_samples.c_Q"),
    ("experiments[0].initial_state", {"c_S": 2.0}, "experiments[0].initial_state.m_X"),
    ("experiments[0].inputs", {"u_Q": [[0, 100, 0.003]]}, "experiments[0].inputs.u_Q"),
    ("experiments[1].id", "F1", "experiments"),
    ("design.budget", 5, "design.budget"),
    ("design.objective", "luck", "design.objective"),
    ("design.rivals", ["death:m_X"], "design.rivals"),
    ("design.constraints", {"max_volume": -1}, "design.constraints.max_volume"),
    ("batches", 0, "batches"),
])
def test_a_fault_names_its_field(path: str, value: Any, field: str) -> None:
    with pytest.raises(PlantFileError) as exc:
        parse_plant(_with(path, value))
    assert exc.value.field == field, exc.value


@pytest.mark.parametrize(("path", "field"), [("parameters.m_s", "parameters.m_s"),
                                              ("experiments[0].t_samples", "experiments[0].t_samples"),
                                              ("noise", "noise")])
def test_a_missing_part_names_its_field(path: str, field: str) -> None:
    with pytest.raises(PlantFileError) as exc:
        parse_plant(_with(path, None, delete=True))
    assert exc.value.field == field


def test_model_argument() -> None:
    assert load_model_arg("fedbatch").name == "fedbatch"
    with pytest.raises(PlantFileError) as exc:
        load_model_arg("nope")
    assert exc.value.field == "model"


def test_igbt_loop_json_exits_2_naming_the_field(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "plant.json"
    bad.write_text(json.dumps(_with("effects[0].target", "m_Q")))
    code = main(["loop", "--plant", str(bad), "--model", "fedbatch", "--json"])
    out = capsys.readouterr()
    assert code == 2
    err = json.loads(out.out)["error"]
    assert err["field"] == "effects[0].target" and err["message"]
    assert "effects[0].target" in out.err
    assert main(["loop", "--plant", str(EXAMPLE), "--model", "fedbatch", "--rounds", "-1", "--json"]) == 2
    assert json.loads(capsys.readouterr().out)["error"]["field"] == "rounds"
    bad.write_text("{not json")
    assert main(["loop", "--plant", str(bad), "--model", "fedbatch", "--json"]) == 2
    assert json.loads(capsys.readouterr().out)["error"]["field"] == "plant"


# ------------------------------------------------------------------------------------ decisions
def _r(label: str, d: float, significant: bool | None = None) -> Ranked:
    effect, target = label.split(":")
    return Ranked(effect, target, d, d <= -6 if significant is None else significant)


def test_a_decisive_leader_is_added() -> None:
    ranking = [_r("maintenance:m_S", -45.0), _r("death:m_X", -28.0), _r("haldane:r_X", 3.3)]
    assert margin_of(ranking) == pytest.approx(17.0)
    d = decide(ranking)
    assert d.action == "add" and d.leader == ranking[0] and d.margin == pytest.approx(17.0)
    assert decide(ranking, threshold=20).action == "design"


def test_near_equivalent_rivals_are_discriminated() -> None:
    ranking = [_r("maintenance:m_S", -25.1), _r("death:m_X", -23.5), _r("haldane:r_X", 4.8)]
    d = decide(ranking)
    assert (d.action, d.objective, d.rivals) == ("design", "discrimination", ("maintenance:m_S", "death:m_X"))
    assert d.margin == pytest.approx(1.6)
    assert decide(ranking, objective="precision").objective == "precision"


def test_an_undecided_leader_is_tested_against_the_current_model() -> None:
    ranking = [_r("maintenance:m_S", -4.0), _r("death:m_X", 2.0)]
    assert margin_of(ranking) == pytest.approx(4.0)  # the current model (0) is the best other alternative
    d = decide(ranking)
    assert d.objective == "discrimination" and d.rivals == ("maintenance:m_S", "current")
    # significant with a large margin over every other candidate but not over the current model
    d = decide([_r("haldane:r_X", -8.0), _r("death:m_X", 30.0)])
    assert d.action == "design" and d.margin == pytest.approx(8.0) and d.rivals == ("haldane:r_X", "current")


def test_without_a_contest_the_design_is_for_precision() -> None:
    assert decide([]).objective == "precision" and decide([]).leader is None
    ranking = [_r("haldane:r_X", 4.4), _r("death:m_X", 5.0)]
    assert decide(ranking).objective == "precision"
    d = decide(ranking, objective="discrimination")
    assert d.objective == "discrimination" and d.rivals == ("current", "haldane:r_X")


def test_ranked_candidates_reads_the_diagnosis() -> None:
    cands = [{"effect": "maintenance", "target": "m_S", "delta_bic": -25.1, "significant": True},
             {"effect": "death", "target": "m_X", "delta_bic": None, "significant": False},
             {"effect": "haldane", "target": "r_X", "delta_bic": 4.8, "significant": False, "adequate_after": False}]
    out = ranked_candidates(cands)
    assert [r.label for r in out] == ["maintenance:m_S", "haldane:r_X"]
    assert out[0].to_json() == {"label": "maintenance:m_S", "delta_bic": -25.1, "significant": True}


def test_batches_are_whole_sampling_times_in_order() -> None:
    ms = [Measurement("E", float(t), o, 1.0) for t in range(1, 8) for o in ("c_S", "c_X")]
    batches = _batches(ms, 3)
    assert len(batches) == 3 and sum(len(b) for b in batches) == len(ms)
    assert [m for b in batches for m in b] == ms
    assert all(max(m.t for m in a) < min(m.t for m in b) for a, b in zip(batches, batches[1:]))
    assert len(_batches(ms[:2], 5)) == 1

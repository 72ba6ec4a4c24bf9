"""The JSON Schema of the model format: a valid draft 2020-12 schema (checked by jsonschema_rs, an
independent validator) that accepts every model the code writes, rejects the bad examples the
loader rejects, agrees with the loader's name rules, and describes every field."""

from __future__ import annotations

import copy
import json
from collections.abc import Callable, Iterator
from typing import Any

import jsonschema_rs
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from igbt_core.discovery import EFFECTS, apply_effect
from igbt_core.errors import SpecError
from igbt_core.models import BUILTIN_MODELS, ModelSpec, fedbatch
from igbt_core.models.schema import model_json_schema, refused_names, starter_spec
from igbt_core.models.spec import FIELDS, PARAMETER_FIELDS, SCALES, STATE_FIELDS, name_fault

SCHEMA = model_json_schema()
VALIDATOR = jsonschema_rs.Draft202012Validator(SCHEMA)


def test_the_schema_is_a_valid_draft_2020_12_schema() -> None:
    jsonschema_rs.meta.validate(SCHEMA)
    assert SCHEMA["$schema"] == "https://json-schema.org/draft/2020-12/schema"
    assert json.loads(json.dumps(SCHEMA)) == SCHEMA  # plain JSON
    assert model_json_schema() is not model_json_schema()  # callers get their own copy


def test_it_names_exactly_the_fields_the_loader_knows() -> None:
    props = SCHEMA["properties"]
    assert tuple(props) == FIELDS
    assert set(SCHEMA["required"]) == {"name", "states", "parameters", "derivatives", "outputs"}
    state = props["states"]["items"]["oneOf"][1]
    assert tuple(state["properties"]) == STATE_FIELDS
    param = props["parameters"]["items"]
    assert tuple(param["properties"]) == PARAMETER_FIELDS
    assert param["properties"]["scale"]["enum"] == list(SCALES) == ["log10"]


def _described(node: Any, path: str = "") -> Iterator[str]:
    """Paths of (sub)schemas under 'properties' that have no description."""
    if isinstance(node, dict):
        for key, sub in node.get("properties", {}).items():
            if "description" not in sub:
                yield f"{path}.{key}"
        for key, sub in node.items():
            yield from _described(sub, f"{path}.{key}")
    elif isinstance(node, list):
        for i, sub in enumerate(node):
            yield from _described(sub, f"{path}[{i}]")


def test_every_field_has_a_description() -> None:
    assert list(_described(SCHEMA)) == []
    assert "description" in SCHEMA


def _with_every_effect() -> Iterator[ModelSpec]:
    base = fedbatch()
    for name, effect in EFFECTS.items():
        for target in effect.targets(base):
            yield apply_effect(base, name, target)


def test_accepts_every_model_the_code_writes() -> None:
    specs = [make() for make in BUILTIN_MODELS.values()] + list(_with_every_effect())
    assert len(specs) > 10
    for spec in specs:
        errors = [e.message for e in VALIDATOR.iter_errors(spec.to_json())]
        assert errors == [], (spec.name, errors)


def test_accepts_the_commented_starting_file_which_the_loader_reads() -> None:
    data = starter_spec("fermenter_7")
    assert VALIDATOR.is_valid(data)
    assert any(k.startswith("_") for k in data) and any(k.startswith("_") for k in data["rates"])
    spec = ModelSpec.from_json(json.dumps(data))
    assert spec.name == "fermenter_7"
    assert "_comment" not in spec.rates and "_comment" not in spec.to_json()
    assert VALIDATOR.is_valid(spec.to_json())


def _set(path: str, value: Any) -> Callable[[dict[str, Any]], None]:
    def mutate(d: dict[str, Any]) -> None:
        *head, last = path.split("/")
        node: Any = d
        for key in head:
            node = node[int(key)] if isinstance(node, list) else node[key]
        if isinstance(node, list):
            node[int(last)] = value
        else:
            node[last] = value
    return mutate


def _drop(key: str) -> Callable[[dict[str, Any]], None]:
    return lambda d: d.pop(key)


# (mutation of fedbatch().to_json(), the field the loader names)
BAD = [
    (_drop("outputs"), "outputs"),
    (_set("states/0/name", "exp"), "states.exp"),
    (_set("states/0/name", "t"), "states.t"),
    (_set("states/0/name", "2S"), "states.2S"),
    (_set("states/0/name", "lambda"), "states.lambda"),
    (_set("states/0/units", "g"), "states.m_S.units"),
    (_set("states/0/nonnegative", "yes"), "states.m_S.nonnegative"),
    (_set("parameters/0/lower", 0), "parameters.Y_SX.lower"),
    (_set("parameters/0/upper", -1.0), "parameters.Y_SX.upper"),
    (_set("parameters/0/scale", "linear"), "parameters.Y_SX.scale"),
    (_set("parameters/0/nominal", "low"), "parameters.Y_SX.nominal"),
    (_set("parameters/0/bounds", [0.1, 1]), "parameters.Y_SX.bounds"),
    (lambda d: d["parameters"][0].pop("upper"), "parameters.Y_SX.upper"),
    (_set("rates/r_X", 3), "rates.r_X"),
    (_set("rates/exp", "1"), "rates.exp"),
    (_set("constants/c_S_in", "200"), "constants.c_S_in"),
    (_set("derivatives/m_S", ""), "derivatives.m_S"),
    (_set("inputs", "u_S"), "inputs"),
    (_set("units", {}), "units"),
    (_set("name", ""), "name"),
]


@pytest.mark.parametrize(("mutate", "field"), BAD, ids=[f for _, f in BAD])
def test_rejects_what_the_loader_rejects(mutate: Callable[[dict[str, Any]], None], field: str) -> None:
    data = copy.deepcopy(fedbatch().to_json())
    mutate(data)
    assert not VALIDATOR.is_valid(data)
    with pytest.raises(SpecError) as info:
        ModelSpec.from_json(data)
    assert info.value.field == field


def test_comment_keys_are_accepted_everywhere_by_both() -> None:
    data = fedbatch().to_json()
    data["_comment"] = "top"
    data["states"][0]["_note"] = "a state"
    data["parameters"][0]["_source"] = "Table I"
    for key in ("rates", "derivatives", "outputs", "constants"):
        data[key]["_comment"] = f"the {key}"
    assert VALIDATOR.is_valid(data)
    assert ModelSpec.from_json(data).to_json() == fedbatch().to_json()


NAME_SCHEMA = jsonschema_rs.Draft202012Validator(SCHEMA["properties"]["inputs"]["items"])
NAMES = st.one_of(
    st.sampled_from(refused_names() + ["S", "N", "I", "E", "Q", "O", "pi", "x" * 40, "x" * 41, "S\n", " S"]),
    st.from_regex(r"[A-Za-z_0-9]{1,42}", fullmatch=True),
    st.text(max_size=6),
)


@settings(max_examples=300, deadline=None)
@given(NAMES)
def test_the_schema_and_the_loader_agree_on_names(name: str) -> None:
    assert NAME_SCHEMA.is_valid(name) == (name_fault(name) is None)

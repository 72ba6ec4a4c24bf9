"""ModelSpec: JSON round trip, stable hashes, errors naming the field and token."""

import json

import pytest

from igbt_core.models import ModelSpec, SpecError, fedbatch, fedbatch_haldane, get_builtin


def test_builtins_parse_and_roundtrip():
    for spec in (fedbatch(), fedbatch_haldane()):
        data = spec.to_json()
        again = ModelSpec.from_json(json.dumps(data))
        assert again.to_json() == data
        assert again.content_hash() == spec.content_hash()
        assert again.kernel_hash() == spec.kernel_hash()
        sym = again.to_symbolic()
        assert sym.state_names == ("m_S", "m_X", "m_P", "V")
        assert sym.output_names == ("c_S", "c_X", "c_P")
        assert len(sym.parameters) == 8


def test_hash_changes_with_equations_and_bounds():
    a = fedbatch()
    b = fedbatch_haldane()
    assert a.content_hash() != b.content_hash()
    c = a.with_bounds({"K_SX": (0.01, 10.0)})
    assert c.content_hash() != a.content_hash()
    assert c.kernel_hash() == a.kernel_hash()  # bounds do not change the kernels
    assert a.content_hash() == fedbatch().content_hash()  # stable across constructions


def _base():
    return fedbatch().to_json()


@pytest.mark.parametrize(
    ("mutate", "field", "token"),
    [
        (lambda d: d["rates"].__setitem__("r_X", "mu_maxX*c_S/(c_S + K_SZ)"), "rates.r_X", "K_SZ"),
        (lambda d: d["derivatives"].__setitem__("m_X", "r_X*m_X.real"), "derivatives.m_X", "m_X.real"),
        (lambda d: d["outputs"].__setitem__("c_S", "m_S/0"), "outputs.c_S", "0"),
        (lambda d: d["outputs"].__setitem__("c_S", "__import__('os')"), "outputs.c_S", "__import__"),
        (lambda d: d["derivatives"].pop("V"), "derivatives.V", ""),
        (lambda d: d["derivatives"].__setitem__("W", "1"), "derivatives.W", "W"),
        (lambda d: d["parameters"][0].__setitem__("lower", -1), "parameters.Y_SX.lower", ""),
        (lambda d: d["parameters"][0].__setitem__("upper", 0.001), "parameters.Y_SX.upper", ""),
        (lambda d: d["parameters"][1].__setitem__("name", "Y_SX"), "parameters.Y_SX", "Y_SX"),
        (lambda d: d["parameters"][1].__setitem__("name", "exp"), "parameters.exp", "exp"),
        (lambda d: d.__setitem__("evil", 1), "evil", ""),
        (lambda d: d["constants"].__setitem__("c_S_in", float("nan")), "constants.c_S_in", ""),
        (lambda d: d["rates"].__setitem__("r_P", "mu_maxP*c_S**99"), "rates.r_P", "99"),
    ],
)
def test_errors_name_field(mutate, field, token):
    data = _base()
    mutate(data)
    with pytest.raises(SpecError) as info:
        ModelSpec.from_json(data)
    assert info.value.field == field
    if token:
        assert token in info.value.token or token in str(info.value)


def test_rejects_non_object_and_bad_json():
    with pytest.raises(SpecError) as info:
        ModelSpec.from_json("[1, 2]")
    assert info.value.field == "spec"
    with pytest.raises(SpecError):
        ModelSpec.from_json("{not json")
    with pytest.raises(SpecError, match="larger than"):
        ModelSpec.from_json(" " * 300_000)


def test_unknown_builtin():
    with pytest.raises(SpecError, match="fedbatch"):
        get_builtin("nope")

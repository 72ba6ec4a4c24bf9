from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from igbt_core.estimation.noise import NoiseModel, check_sigma, weights


def test_case_study_coefficients_table_ii() -> None:
    nm = NoiseModel.case_study()
    assert nm.a == {"c_S": 0.06, "c_X": 0.04, "c_P": 0.05}
    assert nm.b == {"c_S": 0.25, "c_X": 0.03, "c_P": 0.25}
    assert nm.outputs == ("c_S", "c_X", "c_P")


def test_sigma_eq20_at_abs_y() -> None:
    nm = NoiseModel.case_study()
    np.testing.assert_allclose(nm.sigma("c_S", [0.0, 10.0, -10.0]), [0.25, 0.85, 0.85])
    np.testing.assert_allclose(nm.sigma("c_X", 5.0), 0.23)
    assert nm.sigma("c_P", np.zeros((2, 3))).shape == (2, 3)
    with pytest.raises(KeyError, match="V"):
        nm.sigma("V", [1.0])
    s = nm.sigmas({"c_S": [10.0], "c_X": [5.0]})
    np.testing.assert_allclose(s["c_S"], [0.85])
    np.testing.assert_allclose(s["c_X"], [0.23])


def test_sample_reproducible_and_independent_of_key_order() -> None:
    nm = NoiseModel.case_study()
    y = {"c_S": np.linspace(0, 20, 7), "c_X": np.linspace(1, 8, 7)}
    a = nm.sample(y, np.random.default_rng(5))
    b = nm.sample({"c_X": y["c_X"], "c_S": y["c_S"]}, np.random.default_rng(5))
    c = nm.sample(y, np.random.default_rng(6))
    assert list(a) == ["c_S", "c_X"] and list(b) == ["c_X", "c_S"]
    for k in y:
        np.testing.assert_array_equal(a[k], b[k])
        assert a[k].shape == y[k].shape
        assert not np.array_equal(a[k], c[k])
    # inputs untouched
    np.testing.assert_array_equal(y["c_S"], np.linspace(0, 20, 7))


def test_sample_statistics_use_true_values() -> None:
    nm = NoiseModel(a={"y": 0.1}, b={"y": 0.5})
    y_true = np.full(40_000, -20.0)  # negative values: σ at |y| = 2.5, not clipped
    eps = nm.sample({"y": y_true}, np.random.default_rng(0))["y"] - y_true
    assert abs(eps.mean()) < 0.05
    assert eps.std() == pytest.approx(2.5, rel=0.02)


def test_sample_validation() -> None:
    nm = NoiseModel.case_study()
    with pytest.raises(KeyError, match="m_S"):
        nm.sample({"m_S": [1.0]}, np.random.default_rng(0))
    with pytest.raises(ValueError, match="c_S"):
        nm.sample({"c_S": [np.nan]}, np.random.default_rng(0))
    with pytest.raises(TypeError, match="Generator"):
        nm.sample({"c_S": [1.0]}, 0)  # type: ignore[arg-type]


def test_zero_b_gives_zero_sigma_at_zero_signal() -> None:
    nm = NoiseModel(a={"y": 0.1}, b={"y": 0.0})
    out = nm.sample({"y": np.zeros(3)}, np.random.default_rng(0))["y"]
    np.testing.assert_array_equal(out, np.zeros(3))
    with pytest.raises(ValueError, match="sigma_y"):
        weights(nm.sigma("y", [0.0, 1.0]), name="sigma_y")


@pytest.mark.parametrize(
    ("a", "b", "match"),
    [
        ({"c_S": -0.1}, {"c_S": 0.2}, "'c_S': a must be finite and >= 0"),
        ({"c_S": 0.1}, {"c_S": -0.2}, "'c_S': b must be finite and >= 0"),
        ({"c_S": 0.0}, {"c_S": 0.0}, "'c_S': a and b are both 0"),
        ({"c_S": np.nan}, {"c_S": 0.2}, "'c_S': a must be finite"),
        ({"c_S": 0.1, "c_X": 0.1}, {"c_S": 0.2}, "'c_X': has 'a' but no 'b'"),
        ({"c_S": 0.1}, {"c_S": 0.2, "c_P": 0.1}, "'c_P': has 'b' but no 'a'"),
        ({"c_S": "x"}, {"c_S": 0.2}, "'c_S': a must be a number"),
        ({}, {}, "at least one output"),
    ],
)
def test_noise_model_validation(a: dict, b: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        NoiseModel(a=a, b=b)


def test_json_roundtrip_and_frozen() -> None:
    nm = NoiseModel.case_study()
    text = nm.to_json()
    assert json.loads(text) == {"a": nm.a, "b": nm.b}
    back = NoiseModel.from_json(text)
    assert back == nm and hash(back) == hash(nm)
    assert back.outputs == nm.outputs
    with pytest.raises(AttributeError):
        nm.a = {}  # type: ignore[misc]
    with pytest.raises(ValueError, match="keys 'a' and 'b'"):
        NoiseModel.from_json('{"a": {"y": 1.0}}')
    with pytest.raises(ValueError, match="'y': b"):
        NoiseModel.from_json('{"a": {"y": 1.0}, "b": {"y": -1.0}}')


def test_model_copies_its_inputs() -> None:
    a = {"y": 0.1}
    nm = NoiseModel(a=a, b={"y": 0.2})
    a["y"] = 5.0
    assert nm.a["y"] == 0.1


def test_check_sigma_and_weights() -> None:
    np.testing.assert_allclose(weights([0.5, 2.0]), [2.0, 0.5])
    np.testing.assert_allclose(check_sigma(3.0), 3.0)
    for bad in ([1.0, 0.0], [1.0, -1.0], [np.nan], [np.inf]):
        with pytest.raises(ValueError, match="sigma must be finite and > 0"):
            weights(bad)
    with pytest.raises(ValueError, match=r"2 bad entries, first at index \(0, 1\)"):
        check_sigma([[1.0, 0.0], [np.nan, 1.0]])


@settings(max_examples=50, deadline=None)
@given(
    a=st.floats(0, 1),
    b=st.floats(1e-6, 10),
    y=st.lists(st.floats(-1e6, 1e6), min_size=1, max_size=20),
)
def test_sigma_positive_and_weights_finite(a: float, b: float, y: list[float]) -> None:
    nm = NoiseModel(a={"y": a}, b={"y": b})
    s = nm.sigma("y", y)
    assert np.all(s >= b) and np.all(np.isfinite(weights(s)))
    np.testing.assert_allclose(s, a * np.abs(y) + b)

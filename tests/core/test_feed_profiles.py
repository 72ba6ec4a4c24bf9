"""Measured feed profiles (accumulated series, exponential feeds) become pieces that feed exactly."""

import math

import numpy as np
import pytest

from igbt_core.errors import ExperimentError
from igbt_core.models import ModelSpec
from igbt_core.simulate import Experiment, SimOptions, simulate
from igbt_core.simulate.feeds import (
    MAX_PIECES,
    accumulated_pieces,
    default_exponential_pieces,
    exponential_pieces,
    normalise_inputs,
)
from igbt_core.study.dataset import experiment_from_body

#: the fed volume as a state: V' = F, so V(t) − V(0) is the integral of the pieces
FED = ModelSpec.from_json({
    "name": "fed_volume",
    "volume": "V",
    "states": [{"name": "V", "unit": "uL"}],
    "inputs": ["F"],
    "parameters": [{"name": "k", "lower": 0.1, "upper": 10.0}],
    "derivatives": {"V": "F"},
    "outputs": {"vol": "V + 0*k"},
})


def _integral(pieces, t):
    """∫_{-∞}^t of the piecewise-constant input."""
    return sum(v * max(0.0, min(b, t) - a) for a, b, v in pieces)


def _biolector_series(n=356, seed=3):
    """An accumulated-feed series like a BioLector's: every 6 min, an exponential feed with noise, flat at first."""
    rng = np.random.default_rng(seed)
    t = 0.1 * np.arange(n)
    rate = np.where(t < 2.0, 0.0, 1.5 * np.exp(0.08 * (t - 2.0))) * rng.uniform(0.8, 1.2, n)
    acc = np.concatenate([[0.0], np.cumsum(rate[1:] * 0.1)])
    return t, acc


def test_accumulated_pieces_reproduce_the_series_at_every_point():
    t, acc = _biolector_series()
    pieces = accumulated_pieces([[a, b] for a, b in zip(t, acc, strict=True)])
    assert len(pieces) <= len(t) - 1 and all(v > 0 for *_, v in pieces)
    got = np.array([_integral(pieces, ti) for ti in t])
    np.testing.assert_allclose(got, acc - acc[0], rtol=1e-12, atol=1e-12)
    assert pieces[0][0] == pytest.approx(1.9)  # the flat start (A constant until t = 1.9) gives no piece


def test_a_356_point_series_fits_and_the_simulated_volume_hits_every_point():
    t, acc = _biolector_series()
    exp = Experiment(id="well", initial_state={"V": 800.0}, t_end=float(t[-1]), t_out=tuple(t),
                     inputs={"F": {"accumulated": [[a, b] for a, b in zip(t, acc, strict=True)]}},
                     withdrawals=((12.0, 150.0), (24.0, 150.0)))
    assert isinstance(exp.inputs["F"], list) and len(exp.inputs["F"][0]) == 3  # normalised to pieces
    res = simulate(FED, np.array([1.0]), [exp], options=SimOptions(rtol=1e-10, atol=1e-10))
    assert res.status[0, 0] == 0
    drawn = np.where(t > 24.0, 300.0, np.where(t > 12.0, 150.0, 0.0))
    np.testing.assert_allclose(res.y[0, 0, : t.size, 0], 800.0 + acc - drawn, rtol=1e-10)


def test_exponential_feed_volume_is_exact_at_every_piece_end():
    spec = {"t_start": 2.0, "t_end": 30.0, "rate": 1.5, "mu": 0.08}
    pieces = exponential_pieces(spec)
    exact = lambda t: 1.5 / 0.08 * math.expm1(0.08 * (t - 2.0))  # noqa: E731
    for _a, b, _ in pieces:
        assert _integral(pieces, b) == pytest.approx(exact(b), rel=1e-13)
    # the default width: the rate changes by < 1 % across each piece, and one piece fewer would not do
    n = len(pieces)
    width = (30.0 - 2.0) / n
    assert math.exp(0.08 * width) - 1 < 0.01 <= math.exp(0.08 * (30.0 - 2.0) / (n - 1)) - 1
    assert n == default_exponential_pieces(0.08, 28.0)
    # within a piece the fed amount is off by at most |ΔF|·width/8 (the stated approximation)
    for a, b, _ in pieces:
        mid = 0.5 * (a + b)
        d_rate = 1.5 * (math.exp(0.08 * (b - 2.0)) - math.exp(0.08 * (a - 2.0)))
        assert abs(_integral(pieces, mid) - exact(mid)) <= d_rate * (b - a) / 8 * (1 + 1e-6)


def test_exponential_feed_simulated_volume_matches_the_closed_form():
    exp = Experiment(id="x", initial_state={"V": 1.0}, t_end=20.0,
                     inputs={"F": {"exponential": {"t_start": 4.0, "t_end": 20.0, "rate": 0.01, "mu": 0.2,
                                                   "pieces": 40}}},
                     t_out=tuple(4.0 + 0.4 * np.arange(41)))
    assert len(exp.inputs["F"]) == 40
    res = simulate(FED, np.array([1.0]), [exp], options=SimOptions(rtol=1e-10, atol=1e-12))
    t = np.asarray(exp.t_out)
    np.testing.assert_allclose(res.y[0, 0, :, 0], 1.0 + 0.01 / 0.2 * np.expm1(0.2 * (t - 4.0)), rtol=1e-10)


def test_constant_and_decreasing_exponential_feeds():
    assert exponential_pieces({"t_start": 0, "t_end": 5, "rate": 2.0, "mu": 0.0}) == [[0.0, 5.0, 2.0]]
    down = exponential_pieces({"t_start": 0, "t_end": 10, "rate": 2.0, "mu": -0.1})
    assert down[0][2] > down[-1][2] > 0
    assert _integral(down, 10.0) == pytest.approx(2.0 / -0.1 * math.expm1(-1.0), rel=1e-13)


def test_experiment_bodies_take_profiles_and_store_pieces():
    body = {"id": "w1", "initial_state": {"V": 1.0}, "t_end": 10.0,
            "inputs": {"F": {"accumulated": [[0, 0], [1, 0.5], [3, 0.5], [4, 2.0]]}}, "withdrawals": [[5.0, 0.1]]}
    exp = experiment_from_body(body)
    assert exp.inputs["F"] == [[0.0, 1.0, 0.5], [3.0, 4.0, 1.5]]
    assert exp.to_json()["inputs"]["F"] == [[0.0, 1.0, 0.5], [3.0, 4.0, 1.5]]
    assert experiment_from_body(exp.to_json()).inputs == exp.inputs


@pytest.mark.parametrize(
    ("profile", "field"),
    [
        ({"accumulated": [[0, 0]]}, "inputs.F.accumulated"),
        ({"accumulated": [[0, 0], [1, 2], [2, 1]]}, "inputs.F.accumulated[2]"),
        ({"accumulated": [[0, 0], [1, 2], [1, 3]]}, "inputs.F.accumulated[2]"),
        ({"accumulated": [[0, 0], [1, math.nan]]}, "inputs.F.accumulated[1]"),
        ({"accumulated": [[0, 0], [1]]}, "inputs.F.accumulated[1]"),
        ({"accumulated": [[0, 0], [1, "2"]]}, "inputs.F.accumulated[1]"),
        ({"accumulated": [[i, i] for i in range(MAX_PIECES + 2)]}, "inputs.F.accumulated"),
        ({"accumulated": "1,2"}, "inputs.F.accumulated"),
        ({"exponential": {"t_start": 0, "t_end": 5, "rate": 1}}, "inputs.F.exponential.mu"),
        ({"exponential": {"t_start": 5, "t_end": 5, "rate": 1, "mu": 0.1}}, "inputs.F.exponential.t_end"),
        ({"exponential": {"t_start": 0, "t_end": 5, "rate": 1, "mu": 0.1, "f": 1}}, "inputs.F.exponential.f"),
        ({"exponential": {"t_start": 0, "t_end": 500, "rate": 1, "mu": 1.0}}, "inputs.F.exponential.mu"),
        ({"exponential": {"t_start": 0, "t_end": 30, "rate": 1, "mu": 1.0}}, "inputs.F.exponential.pieces"),
        ({"exponential": {"t_start": 0, "t_end": 5, "rate": 1, "mu": 0.1, "pieces": 0}},
         "inputs.F.exponential.pieces"),
        ({"exponential": {"t_start": 0, "t_end": 5, "rate": 1, "mu": 0.1, "pieces": 2.5}},
         "inputs.F.exponential.pieces"),
        ({"exponential": {"t_start": 0, "t_end": 5, "rate": math.inf, "mu": 0.1}}, "inputs.F.exponential.rate"),
        ({"exponential": [1, 2]}, "inputs.F.exponential"),
        ({"linear": [[0, 0]]}, "inputs.F"),
        ({"accumulated": [[0, 0], [1, 1]], "exponential": {}}, "inputs.F"),
    ],
)
def test_bad_profiles_name_the_field(profile, field):
    with pytest.raises(ExperimentError) as err:
        normalise_inputs({"F": profile})
    assert err.value.field == field
    with pytest.raises(ExperimentError) as err:
        experiment_from_body({"id": "e", "initial_state": {"V": 1.0}, "t_end": 10.0, "inputs": {"F": profile}},
                             "experiments[0]")
    assert err.value.field == f"experiments[0].{field}"


def test_a_dataset_with_profiles_and_withdrawals_round_trips(tmp_path):
    from igbt_core.estimation.problem import Measurement
    from igbt_core.study.dataset import load_dataset, save_dataset

    exp = Experiment(id="w1", initial_state={"V": 1.0}, t_end=10.0, withdrawals=((5.0, 0.1),),
                     inputs={"F": {"exponential": {"t_start": 1.0, "t_end": 9.0, "rate": 0.1, "mu": 0.05}}})
    save_dataset(tmp_path, [exp], [Measurement("w1", 2.0, "vol", 1.05)])
    again = load_dataset(tmp_path).experiments[0]
    assert again.inputs == exp.inputs and again.withdrawals == ((5.0, 0.1),)

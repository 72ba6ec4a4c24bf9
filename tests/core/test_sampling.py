from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from igbt_core.estimation.sampling import (
    check_log10_box,
    latin_hypercube_log10,
    latin_hypercube_unit,
    uniform_log10,
    unit_to_log10_box,
)

# Table I prior box of the case study
LB = np.array([1e-2, 1e-3, 1e-3, 1e-3, 1e-2, 1e-4, 1e-3, 1e-3])
UB = np.array([1e1, 1.0, 1e2, 1e2, 1e1, 0.5, 1e2, 1e2])

seeds = st.integers(min_value=0, max_value=2**32 - 1)


@st.composite
def boxes(draw: st.DrawFn) -> tuple[np.ndarray, np.ndarray]:
    d = draw(st.integers(1, 5))
    log_lo = np.array(draw(st.lists(st.floats(-6, 3), min_size=d, max_size=d)))
    span = np.array(draw(st.lists(st.floats(0.05, 6), min_size=d, max_size=d)))
    return 10.0**log_lo, 10.0 ** (log_lo + span)


def _strata(x: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Fractional stratum position of each sample in log10 space, shape (n, d)."""
    n = x.shape[0]
    llo, lhi = np.log10(lo), np.log10(hi)
    return (np.log10(x) - llo) / (lhi - llo) * n


@settings(max_examples=40, deadline=None)
@given(n=st.integers(1, 60), box=boxes(), seed=seeds, scramble=st.booleans())
def test_lhs_log10_stratified_and_in_bounds(
    n: int, box: tuple[np.ndarray, np.ndarray], seed: int, scramble: bool
) -> None:
    lo, hi = box
    x = latin_hypercube_log10(n, lo, hi, np.random.default_rng(seed), scramble=scramble)
    assert x.shape == (n, lo.size)
    assert np.all(x >= lo) and np.all(x <= hi)
    pos = np.sort(_strata(x, lo, hi), axis=0)  # (n, d): k-th smallest must be in stratum k
    k = np.arange(n)[:, None]
    eps = 1e-9 * n
    assert np.all(pos >= k - eps) and np.all(pos <= k + 1 + eps)


@settings(max_examples=40, deadline=None)
@given(n=st.integers(1, 60), d=st.integers(1, 6), seed=seeds)
def test_lhs_unit_exactly_one_per_stratum(n: int, d: int, seed: int) -> None:
    u = latin_hypercube_unit(n, d, np.random.default_rng(seed))
    assert u.shape == (n, d)
    assert np.all((u >= 0) & (u < 1))
    strata = np.floor(u * n).astype(int)
    for j in range(d):
        assert sorted(strata[:, j]) == list(range(n))


@settings(max_examples=25, deadline=None)
@given(seed=seeds, n=st.integers(2, 30))
def test_same_seed_identical_different_seed_different(seed: int, n: int) -> None:
    a = latin_hypercube_log10(n, LB, UB, np.random.default_rng(seed))
    b = latin_hypercube_log10(n, LB, UB, np.random.default_rng(seed))
    c = latin_hypercube_log10(n, LB, UB, np.random.default_rng(seed + 1))
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    ua = uniform_log10(n, LB, UB, np.random.default_rng(seed))
    ub = uniform_log10(n, LB, UB, np.random.default_rng(seed))
    uc = uniform_log10(n, LB, UB, np.random.default_rng(seed + 1))
    np.testing.assert_array_equal(ua, ub)
    assert not np.array_equal(ua, uc)


def test_unscrambled_lhs_at_stratum_centres() -> None:
    n = 10
    x = latin_hypercube_log10(n, LB, UB, np.random.default_rng(3), scramble=False)
    pos = np.sort(_strata(x, LB, UB), axis=0)
    np.testing.assert_allclose(pos, np.arange(n)[:, None] + 0.5 + 0 * pos, atol=1e-9)


@settings(max_examples=25, deadline=None)
@given(n=st.integers(1, 50), box=boxes(), seed=seeds)
def test_uniform_log10_in_bounds(n: int, box: tuple[np.ndarray, np.ndarray], seed: int) -> None:
    lo, hi = box
    x = uniform_log10(n, lo, hi, np.random.default_rng(seed))
    assert x.shape == (n, lo.size)
    assert np.all(x >= lo) and np.all(x <= hi)


def test_log10_spread_is_uniform_in_decades() -> None:
    # 1e-3..1e2 spans 5 decades: LHS puts exactly n/5 samples in each decade
    x = latin_hypercube_log10(500, [1e-3], [1e2], np.random.default_rng(0))
    counts = np.histogram(np.log10(x[:, 0]), bins=[-3, -2, -1, 0, 1, 2])[0]
    assert counts.tolist() == [100] * 5


def test_degenerate_box_only_when_allowed() -> None:
    with pytest.raises(ValueError, match="upper"):
        latin_hypercube_log10(4, [1.0, 1.0], [2.0, 1.0], np.random.default_rng(0))
    x = latin_hypercube_log10(4, [1.0, 1.0], [2.0, 1.0], np.random.default_rng(0), allow_degenerate=True)
    assert np.all(x[:, 1] == 1.0)
    assert np.all((x[:, 0] >= 1.0) & (x[:, 0] <= 2.0))


@pytest.mark.parametrize(
    ("lower", "upper", "match"),
    [
        ([0.0, 1.0], [1.0, 2.0], r"lower must be > 0.*lower\[0\]"),
        ([-1.0], [1.0], "lower must be > 0"),
        ([1.0, 2.0], [2.0, 2.0], r"upper must be > lower.*upper\[1\]"),
        ([1.0], [0.5], "upper must be > lower"),
        ([np.nan], [1.0], "lower must be finite"),
        ([1.0], [np.inf], "upper must be finite"),
        ([1.0, 2.0], [3.0], "same shape"),
        ([[1.0]], [[2.0]], "1-D"),
        ([], [], "at least one"),
    ],
)
def test_bad_bounds(lower: list[float], upper: list[float], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        latin_hypercube_log10(3, lower, upper, np.random.default_rng(0))
    with pytest.raises(ValueError, match=match):
        uniform_log10(3, lower, upper, np.random.default_rng(0))


def test_bad_n_d_and_rng() -> None:
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="n must be >= 1"):
        latin_hypercube_log10(0, LB, UB, rng)
    with pytest.raises(TypeError, match="n must be an int"):
        latin_hypercube_log10(2.5, LB, UB, rng)  # type: ignore[arg-type]
    with pytest.raises(TypeError, match="n must be an int"):
        uniform_log10(True, LB, UB, rng)
    with pytest.raises(ValueError, match="d must be >= 1"):
        latin_hypercube_unit(3, 0, rng)
    with pytest.raises(TypeError, match="Generator"):
        latin_hypercube_log10(3, LB, UB, 42)  # type: ignore[arg-type]
    with pytest.raises(TypeError, match="Generator"):
        uniform_log10(3, LB, UB, np.random.RandomState(0))  # type: ignore[arg-type]


def test_scalar_bounds_promoted_and_check_box_names() -> None:
    x = latin_hypercube_log10(5, 1e-2, 1e1, np.random.default_rng(0))
    assert x.shape == (5, 1)
    with pytest.raises(ValueError, match="prior_lower"):
        check_log10_box([0.0], [1.0], names=("prior_lower", "prior_upper"))


def test_unit_to_log10_box_endpoints() -> None:
    x = unit_to_log10_box([[0.0, 0.5], [1.0, 1.0]], [1e-3, 1e-2], [1e3, 1e2])
    np.testing.assert_allclose(x, [[1e-3, 1.0], [1e3, 1e2]], rtol=1e-12)
    with pytest.raises(ValueError, match="shape"):
        unit_to_log10_box([0.5, 0.5], [1e-3, 1e-2], [1e3, 1e2])

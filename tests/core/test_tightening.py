from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from igbt_core.estimation.sampling import latin_hypercube_log10
from igbt_core.estimation.tightening import (
    TightenedBox,
    ig_tightening,
    joint_elites,
    joint_tightening,
    output_elites,
)

PLO = np.array([1e-3, 1e-2, 1e-1])
PHI = np.array([1e1, 1e2, 1e3])

# 6 samples x 3 parameters, all inside the prior box
S = np.array(
    [
        [1e-2, 1e-1, 1.0],  # 0
        [2e-2, 2e-1, 2.0],  # 1
        [5e-1, 5.0, 50.0],  # 2
        [1.0, 10.0, 100.0],  # 3
        [3.0, 30.0, 300.0],  # 4
        [5.0, 50.0, 500.0],  # 5
    ]
)


# ----------------------------------------------------------------- elites


def test_joint_elites_order_ties_and_feasibility() -> None:
    phi = np.array([3.0, 1.0, np.nan, 1.0, np.inf, 0.5, 2.0])
    feas = np.array([True, True, True, True, True, False, True])
    np.testing.assert_array_equal(joint_elites(phi, 3, feas), [1, 3, 6])
    # stable tie-breaking by index
    np.testing.assert_array_equal(joint_elites([2.0, 1.0, 1.0, 1.0], 2, None), [1, 2])
    # fewer feasible than n_best -> all feasible (finite) ones
    np.testing.assert_array_equal(joint_elites(phi, 10, feas), [1, 3, 6, 0])
    assert joint_elites([np.nan, np.inf], 2, None).size == 0
    assert joint_elites(phi, 3, feas).dtype == np.intp


def test_output_elites_per_column() -> None:
    phi_out = np.array(
        [
            [1.0, 5.0],
            [2.0, np.nan],
            [0.5, 1.0],
            [4.0, 0.1],
        ]
    )
    feas = np.array([True, True, False, True])
    e = output_elites(phi_out, 2, feas)
    assert len(e) == 2
    np.testing.assert_array_equal(e[0], [0, 1])  # sample 2 infeasible
    np.testing.assert_array_equal(e[1], [3, 0])  # NaN for output 1 only excludes sample 1 there


def test_elites_validation() -> None:
    with pytest.raises(ValueError, match="n_best"):
        joint_elites([1.0, 2.0], 0, None)
    with pytest.raises(TypeError, match="boolean mask"):
        joint_elites([1.0, 2.0], 1, np.array([0, 1]))
    with pytest.raises(ValueError, match="shape"):
        joint_elites([1.0, 2.0], 1, np.array([True]))
    with pytest.raises(ValueError, match="1-D"):
        joint_elites([[1.0, 2.0]], 1, None)
    with pytest.raises(ValueError, match="2-D"):
        output_elites([1.0, 2.0], 1, None)


# ----------------------------------------------------------------- joint (eq 9)


def test_joint_tightening_min_max() -> None:
    box = joint_tightening(S, [1, 3, 2], PLO, PHI)
    np.testing.assert_array_equal(box.lower, [2e-2, 2e-1, 2.0])
    np.testing.assert_array_equal(box.upper, [1.0, 10.0, 100.0])
    np.testing.assert_array_equal(box.pool_sizes, [3, 3, 3])
    assert box.contributors == (("joint",),) * 3
    assert box.tightened.all()
    assert box.method == "joint"
    np.testing.assert_array_equal(box.prior_lower, PLO)
    np.testing.assert_array_equal(box.prior_upper, PHI)


def test_joint_tightening_empty_elites_keeps_prior() -> None:
    box = joint_tightening(S, np.array([], dtype=int), PLO, PHI)
    np.testing.assert_array_equal(box.lower, PLO)
    np.testing.assert_array_equal(box.upper, PHI)
    assert not box.tightened.any()
    assert box.contributors == ((),) * 3
    np.testing.assert_array_equal(box.pool_sizes, [0, 0, 0])


# ----------------------------------------------------------------- IG (eq 10)


def test_ig_pools_only_where_m_id_says_so() -> None:
    elites = [np.array([0, 1]), np.array([4, 5]), np.array([2])]
    m_id = np.array(
        [
            [1, 0, 1],  # output A identifies params 0, 2
            [0, 1, 1],  # output B identifies params 1, 2
            [0, 0, 1],  # output C identifies param 2
        ]
    )
    box = ig_tightening(S, elites, m_id, PLO, PHI, output_names=["A", "B", "C"])
    # param 0: pool {0, 1} only (not B's 4, 5)
    assert (box.lower[0], box.upper[0]) == (1e-2, 2e-2)
    # param 1: pool {4, 5} only
    assert (box.lower[1], box.upper[1]) == (30.0, 50.0)
    # param 2: union of all
    assert (box.lower[2], box.upper[2]) == (1.0, 500.0)
    assert box.contributors == (("A",), ("B",), ("A", "B", "C"))
    np.testing.assert_array_equal(box.pool_sizes, [2, 2, 5])
    assert box.tightened.all()


def test_ig_empty_pool_keeps_prior_and_index_labels() -> None:
    elites = [np.array([0, 1]), np.array([3, 4])]
    m_id = np.array([[1, 0, 0], [1, 0, 0]], dtype=bool)
    box = ig_tightening(S, elites, m_id, PLO, PHI)
    assert (box.lower[0], box.upper[0]) == (1e-2, 3.0)
    np.testing.assert_array_equal(box.lower[1:], PLO[1:])
    np.testing.assert_array_equal(box.upper[1:], PHI[1:])
    np.testing.assert_array_equal(box.tightened, [True, False, False])
    assert box.contributors == ((0, 1), (), ())


def test_ig_output_with_no_elites_does_not_contribute() -> None:
    elites = [np.array([], dtype=int), np.array([3])]
    m_id = np.array([[1, 1, 0], [0, 1, 0]])
    box = ig_tightening(S, elites, m_id, PLO, PHI, output_names=("c_S", "c_X"))
    assert not box.tightened[0]
    assert box.contributors == ((), ("c_X",), ())


def test_one_sample_pool_is_zero_width_by_default() -> None:
    box = ig_tightening(S, [np.array([3])], np.array([[1, 1, 1]]), PLO, PHI)
    np.testing.assert_array_equal(box.lower, S[3])
    np.testing.assert_array_equal(box.upper, S[3])
    np.testing.assert_array_equal(box.log10_width, [0.0, 0.0, 0.0])


def test_one_sample_pool_with_min_log10_width() -> None:
    box = ig_tightening(S, [np.array([3])], np.array([[1, 1, 1]]), PLO, PHI, min_log10_width=0.5)
    np.testing.assert_allclose(box.log10_width, [0.5, 0.5, 0.5])
    np.testing.assert_allclose(np.log10(box.lower), np.log10(S[3]) - 0.25)
    assert box.contains(S[3])
    assert box.min_log10_width == 0.5


def test_min_width_pool_at_prior_edge_is_shifted_inside() -> None:
    s = np.array([[1e-3, 1e2, 1e3]])  # on the prior edges
    box = joint_tightening(s, [0], PLO, PHI, min_log10_width=1.0)
    np.testing.assert_allclose(box.lower, [1e-3, 10.0, 100.0])
    np.testing.assert_allclose(box.upper, [1e-2, 100.0, 1e3])
    np.testing.assert_allclose(box.log10_width, [1.0, 1.0, 1.0])
    # a minimum width larger than the prior is clipped to the prior
    wide = joint_tightening(s, [0], PLO, PHI, min_log10_width=10.0)
    np.testing.assert_array_equal(wide.lower, PLO)
    np.testing.assert_array_equal(wide.upper, PHI)


def test_margin_widens_in_log10_and_is_clipped_to_prior() -> None:
    box = joint_tightening(S, [2, 3], PLO, PHI, margin=0.5)
    # param 0: 0.5..1.0 -> log10 width w=0.30103, widened by 0.5*w each side
    w = np.log10(2.0)
    np.testing.assert_allclose(np.log10(box.lower[0]), np.log10(0.5) - 0.5 * w)
    np.testing.assert_allclose(np.log10(box.upper[0]), np.log10(1.0) + 0.5 * w)
    # a huge margin is clipped to the prior box
    big = joint_tightening(S, [0, 5], PLO, PHI, margin=10.0)
    np.testing.assert_array_equal(big.lower, PLO)
    np.testing.assert_array_equal(big.upper, PHI)


def test_samples_outside_prior_are_clipped() -> None:
    s = S.copy()
    s[0, 0] = 1e-5  # below prior lower 1e-3
    s[1, 0] = 1e3  # above prior upper 1e1
    box = joint_tightening(s, [0, 1], PLO, PHI)
    assert box.lower[0] == PLO[0] and box.upper[0] == PHI[0]


def test_joint_vs_ig_on_constructed_example() -> None:
    # Parameter 0 is identifiable only from output 0, parameter 1 only from output 1.
    # Output-0 elites have param 0 near 1.0 (param 1 arbitrary); output-1 elites have
    # param 1 near 10 (param 0 arbitrary). The joint ranking picks a compromise set.
    s = np.array(
        [
            [1.0, 1e-2],  # 0: good for output 0
            [1.1, 5e1],  # 1: good for output 0
            [1e-2, 10.0],  # 2: good for output 1
            [5e1, 11.0],  # 3: good for output 1
            [1.05, 10.5],  # 4: good for both
        ]
    )
    plo, phi = np.array([1e-3, 1e-3]), np.array([1e2, 1e2])
    phi_out = np.array(
        [
            [0.0, 9.0],
            [0.1, 9.0],
            [9.0, 0.0],
            [9.0, 0.1],
            [0.05, 0.05],
        ]
    )
    m_id = np.array([[1, 0], [0, 1]])
    ig = ig_tightening(s, output_elites(phi_out, 3, None), m_id, plo, phi)
    np.testing.assert_allclose(ig.lower, [1.0, 10.0])
    np.testing.assert_allclose(ig.upper, [1.1, 11.0])
    joint = joint_tightening(s, joint_elites(phi_out.sum(axis=1), 3, None), plo, phi)
    # joint sums [9.0, 9.1, 9.0, 9.1, 0.1] -> elites {4, 0, 2} (0 before 2 by index):
    # each sample that is poor for one output drags that output's parameters wide open
    np.testing.assert_array_equal(joint_elites(phi_out.sum(axis=1), 3, None), [4, 0, 2])
    np.testing.assert_allclose(joint.lower, [1e-2, 1e-2])
    np.testing.assert_allclose(joint.upper, [1.05, 10.5])
    assert np.all(ig.log10_width < joint.log10_width)


def test_ig_validation() -> None:
    e = [np.array([0])]
    with pytest.raises(ValueError, match="m_id must have shape"):
        ig_tightening(S, e, np.ones((1, 2)), PLO, PHI)
    with pytest.raises(ValueError, match="0/1"):
        ig_tightening(S, e, np.full((1, 3), 2), PLO, PHI)
    with pytest.raises(ValueError, match="elites_per_output has 1"):
        ig_tightening(S, e, np.ones((2, 3)), PLO, PHI)
    with pytest.raises(ValueError, match="output_names has 2"):
        ig_tightening(S, e, np.ones((1, 3)), PLO, PHI, output_names=["a", "b"])
    with pytest.raises(ValueError, match="outside"):
        ig_tightening(S, [np.array([6])], np.ones((1, 3)), PLO, PHI)
    with pytest.raises(ValueError, match="samples must have shape"):
        ig_tightening(S[:, :2], e, np.ones((1, 3)), PLO, PHI)
    with pytest.raises(ValueError, match="prior_lower"):
        ig_tightening(S, e, np.ones((1, 3)), -PLO, PHI)
    with pytest.raises(ValueError, match="margin"):
        joint_tightening(S, [0], PLO, PHI, margin=-0.1)
    with pytest.raises(ValueError, match="min_log10_width"):
        joint_tightening(S, [0], PLO, PHI, min_log10_width=np.nan)
    with pytest.raises(ValueError, match="integer"):
        joint_tightening(S, [0.5], PLO, PHI)
    bad = S.copy()
    bad[0, 0] = np.nan
    with pytest.raises(ValueError, match="finite"):
        joint_tightening(bad, [0], PLO, PHI)


# ----------------------------------------------------------------- result object


def test_box_is_frozen_and_json_roundtrips() -> None:
    box = ig_tightening(
        S,
        [np.array([0, 1]), np.array([4])],
        np.array([[1, 0, 1], [0, 1, 1]]),
        PLO,
        PHI,
        output_names=["c_S", "c_X"],
        margin=0.1,
    )
    with pytest.raises(AttributeError):
        box.lower = PLO  # type: ignore[misc]
    with pytest.raises(ValueError):
        box.lower[0] = 1.0
    data = json.loads(box.to_json())
    assert data["contributors"] == [["c_S"], ["c_X"], ["c_S", "c_X"]]
    assert data["method"] == "ig" and data["margin"] == 0.1
    back = TightenedBox.from_json(box.to_json())
    np.testing.assert_array_equal(back.lower, box.lower)
    np.testing.assert_array_equal(back.upper, box.upper)
    np.testing.assert_array_equal(back.pool_sizes, box.pool_sizes)
    np.testing.assert_array_equal(back.tightened, box.tightened)
    assert back.contributors == box.contributors
    np.testing.assert_allclose(back.log10_width_ratio, box.log10_width_ratio)


# ----------------------------------------------------------------- properties


@st.composite
def problems(draw: st.DrawFn) -> dict[str, object]:
    d = draw(st.integers(1, 4))
    n_out = draw(st.integers(1, 3))
    n = draw(st.integers(1, 25))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    log_lo = rng.uniform(-4, 1, size=d)
    plo, phi = 10.0**log_lo, 10.0 ** (log_lo + rng.uniform(0.5, 5, size=d))
    samples = latin_hypercube_log10(n, plo, phi, rng)
    n_best = draw(st.integers(1, n))
    phi_out = rng.standard_normal((n, n_out))
    feasible = rng.random(n) < 0.8
    m_id = rng.random((n_out, d)) < 0.5
    margin = draw(st.sampled_from([0.0, 0.0, 0.2, 3.0]))
    min_w = draw(st.sampled_from([0.0, 0.0, 0.3, 10.0]))
    return {
        "samples": samples,
        "plo": plo,
        "phi": phi,
        "elites": output_elites(phi_out, n_best, feasible),
        "joint": joint_elites(phi_out.sum(axis=1), n_best, feasible),
        "m_id": m_id,
        "margin": margin,
        "min_w": min_w,
    }


def _check_box(box: TightenedBox, samples: np.ndarray, pools: list[np.ndarray], exact: bool) -> None:
    assert np.all(box.lower >= box.prior_lower) and np.all(box.upper <= box.prior_upper)
    assert np.all(box.lower <= box.upper)
    for j, pool in enumerate(pools):
        if pool.size == 0:
            assert not box.tightened[j]
            assert box.lower[j] == box.prior_lower[j] and box.upper[j] == box.prior_upper[j]
            continue
        assert box.tightened[j] and box.pool_sizes[j] == pool.size
        vals = samples[pool, j]
        assert np.all(vals >= box.lower[j]) and np.all(vals <= box.upper[j])
        if exact:
            assert box.lower[j] == vals.min() and box.upper[j] == vals.max()


@settings(max_examples=60, deadline=None)
@given(p=problems())
def test_ig_box_properties(p: dict) -> None:
    s, m_id = p["samples"], p["m_id"]
    box = ig_tightening(s, p["elites"], m_id, p["plo"], p["phi"], margin=p["margin"], min_log10_width=p["min_w"])
    pools = []
    for j in range(s.shape[1]):
        parts = [e for ell, e in enumerate(p["elites"]) if m_id[ell, j]]
        pools.append(np.unique(np.concatenate(parts)) if parts else np.zeros(0, dtype=int))
    exact = p["margin"] == 0.0 and p["min_w"] == 0.0
    _check_box(box, s, pools, exact)
    if p["min_w"] > 0:
        prior_w = np.log10(box.prior_upper) - np.log10(box.prior_lower)
        want = np.where(box.tightened, np.minimum(p["min_w"], prior_w), prior_w)
        assert np.all(box.log10_width >= want - 1e-9)


@settings(max_examples=40, deadline=None)
@given(p=problems())
def test_joint_box_properties(p: dict) -> None:
    s = p["samples"]
    box = joint_tightening(s, p["joint"], p["plo"], p["phi"], margin=p["margin"], min_log10_width=p["min_w"])
    exact = p["margin"] == 0.0 and p["min_w"] == 0.0
    _check_box(box, s, [p["joint"]] * s.shape[1], exact)

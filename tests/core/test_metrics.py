from __future__ import annotations

import math

import numpy as np
import pytest

from igbt_core.estimation.metrics import (
    mean_relative_error,
    median_iqr,
    nrmse,
    nrmse_mean,
    nrmse_table,
    nrmse_total,
    objective_gap,
    relative_parameter_error,
    success_fraction,
)

# ----------------------------------------------------------------- NRMSE (eqs 23-24)


def test_nrmse_hand_computed() -> None:
    y_meas = [1.0, 2.0, 3.0]  # mean 2 -> ||y - mean|| = sqrt(2)
    y_model = [1.0, 2.0, 4.0]  # ||model - meas|| = 1
    assert nrmse(y_model, y_meas) == pytest.approx(1.0 / math.sqrt(2.0))
    assert nrmse(y_meas, y_meas) == 0.0
    # predicting the mean gives exactly 1
    assert nrmse([2.0, 2.0, 2.0], y_meas) == pytest.approx(1.0)


def test_nrmse_drops_missing_measurements() -> None:
    y_meas = [1.0, np.nan, 2.0, 3.0, np.nan]
    y_model = [1.0, 100.0, 2.0, 4.0, np.nan]
    assert nrmse(y_model, y_meas) == pytest.approx(1.0 / math.sqrt(2.0))


def test_nrmse_nonfinite_model_at_measured_point() -> None:
    assert math.isnan(nrmse([1.0, np.nan, 3.0], [1.0, 2.0, 3.0]))
    assert nrmse([1.0, np.inf, 3.0], [1.0, 2.0, 3.0]) == math.inf


def test_nrmse_undefined_is_nan() -> None:
    assert math.isnan(nrmse([1.0, 2.0], [5.0, 5.0]))  # constant measurements
    assert math.isnan(nrmse([1.0, 2.0], [5.0, np.nan]))  # a single measured point
    assert math.isnan(nrmse([], []))


def test_nrmse_validation() -> None:
    with pytest.raises(ValueError, match="same shape"):
        nrmse([1.0, 2.0], [1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="inf"):
        nrmse([1.0, 2.0], [1.0, np.inf])


def test_nrmse_table_and_total() -> None:
    meas = {
        "AV1": {"c_S": [1.0, 2.0, 3.0], "c_X": [0.0, 2.0]},
        "CV": {"c_S": [1.0, 2.0, 3.0]},
    }
    pred = {
        "AV1": {"c_S": [1.0, 2.0, 4.0], "c_X": [1.0, 2.0], "V": [1.0, 1.0]},
        "CV": {"c_S": [2.0, 2.0, 2.0]},
    }
    table = nrmse_table(pred, meas)
    assert list(table) == ["AV1", "CV"]
    assert list(table["AV1"]) == ["c_S", "c_X"]  # V is not measured -> ignored
    assert table["AV1"]["c_S"] == pytest.approx(1 / math.sqrt(2))
    assert table["AV1"]["c_X"] == pytest.approx(1 / math.sqrt(2))  # |1| / ||[-1, 1]||
    assert table["CV"]["c_S"] == pytest.approx(1.0)
    assert nrmse_total(table) == pytest.approx(2 / math.sqrt(2) + 1.0)
    assert nrmse_total(table, ["CV"]) == pytest.approx(1.0)
    assert nrmse_total(table, experiments=("AV1",)) == pytest.approx(math.sqrt(2))
    with pytest.raises(KeyError, match="AV2"):
        nrmse_total(table, ["AV2"])


def test_nrmse_table_missing_prediction_and_nan_policy() -> None:
    meas = {"AV1": {"c_S": [1.0, 2.0], "c_P": [0.0, 0.0]}}
    with pytest.raises(KeyError, match="c_P"):
        nrmse_table({"AV1": {"c_S": [1.0, 2.0]}}, meas)
    with pytest.raises(KeyError, match="experiment 'AV1'"):
        nrmse_table({}, meas)
    table = nrmse_table({"AV1": {"c_S": [1.0, 2.0], "c_P": [0.0, 0.0]}}, meas)
    assert math.isnan(table["AV1"]["c_P"])
    assert math.isnan(nrmse_total(table))
    assert nrmse_total(table, omit_nan=True) == 0.0


def test_nrmse_mean_is_comparable_when_an_experiment_is_added() -> None:
    """The mean per experiment × output: the same fit quality on one more experiment leaves it
    unchanged, while the paper's sum jumps (what the error-history chart showed as 7.7 → 10.9)."""
    rng = np.random.default_rng(3)
    y = {e: np.sin(np.linspace(0, 3, 12)) + 2 for e in ("AV1", "AV2", "CV")}
    noisy = {e: v + 0.1 * rng.standard_normal(v.shape) for e, v in y.items()}
    table = nrmse_table({e: {"c_S": y[e]} for e in y}, {e: {"c_S": noisy[e]} for e in y})
    first = {e: table[e] for e in ("AV1", "AV2")}
    values = [table[e]["c_S"] for e in ("AV1", "AV2")]
    assert nrmse_mean(first) == pytest.approx(sum(values) / 2) == pytest.approx(nrmse_total(first) / 2)
    mean = nrmse_mean(first)
    assert mean is not None
    added = {**first, "CV": {"c_S": mean}}  # a new experiment fitted exactly as well
    assert nrmse_mean(added) == pytest.approx(nrmse_mean(first))
    assert nrmse_total(added) == pytest.approx(1.5 * nrmse_total(first))


def test_nrmse_mean_skips_undefined_entries() -> None:
    table: dict[str, dict[str, float | None]] = {"AV1": {"c_S": 0.2, "c_X": math.nan, "c_P": None},
                                                 "AV2": {"c_S": 0.4, "c_X": math.inf}}
    assert nrmse_mean(table) == pytest.approx(0.3)  # NaN, inf and a stored null do not count
    assert nrmse_mean({"AV1": {"c_S": math.nan}}) is None
    assert nrmse_mean({}) is None


def test_nrmse_table_error_names_experiment_and_output() -> None:
    with pytest.raises(ValueError, match="'AV2'.*'c_X'"):
        nrmse_table({"AV2": {"c_X": [1.0]}}, {"AV2": {"c_X": [np.inf]}})


# ----------------------------------------------------------------- parameter error (25-26)


def test_relative_parameter_error_hand_computed() -> None:
    eps = relative_parameter_error([1.1, 0.5, 3.0], [1.0, 1.0, 2.0])
    np.testing.assert_allclose(eps, [0.1, 0.5, 0.5])
    assert mean_relative_error([1.1, 0.5, 3.0], [1.0, 1.0, 2.0]) == pytest.approx(1.1 / 3)
    assert mean_relative_error([1.1, 0.5, 3.0], [1.0, 1.0, 2.0], subset=[0, 2]) == pytest.approx(0.3)


def test_parameter_error_validation() -> None:
    with pytest.raises(ValueError, match="same shape"):
        relative_parameter_error([1.0, 2.0], [1.0])
    with pytest.raises(ValueError, match="non-zero"):
        relative_parameter_error([1.0], [0.0])
    with pytest.raises(ValueError, match="empty"):
        mean_relative_error([1.0], [1.0], subset=[])
    with pytest.raises(ValueError, match="out of range"):
        mean_relative_error([1.0], [1.0], subset=[1])
    with pytest.raises(ValueError, match="duplicate"):
        mean_relative_error([1.0, 2.0], [1.0, 1.0], subset=[0, 0])
    with pytest.raises(TypeError, match="int"):
        mean_relative_error([1.0, 2.0], [1.0, 1.0], subset=[0.0])  # type: ignore[list-item]


# ----------------------------------------------------------------- run summaries


def test_median_iqr_hand_computed() -> None:
    # numpy linear percentiles of 1..5: q25 = 2, q50 = 3, q75 = 4
    assert median_iqr([5.0, 1.0, 3.0, 2.0, 4.0]) == (3.0, 2.0)
    # 1..4: q25 = 1.75, q50 = 2.5, q75 = 3.25
    assert median_iqr([1, 2, 3, 4]) == (2.5, 1.5)
    assert median_iqr([7.0]) == (7.0, 0.0)
    med, iqr = median_iqr([1.0, np.nan])
    assert math.isnan(med) and math.isnan(iqr)
    assert median_iqr([1.0, np.nan, 3.0], omit_nan=True) == (2.0, 1.0)
    with pytest.raises(ValueError, match="at least one"):
        median_iqr([])


def test_objective_gap_and_success_fraction() -> None:
    phi = [10.0, 10.05, 10.2, 9.9, np.nan, np.inf]
    np.testing.assert_allclose(objective_gap(phi, 10.0), [0.0, 0.005, 0.02, -0.01, np.nan, np.inf])
    np.testing.assert_allclose(objective_gap(phi[:4], 10.0, relative=False), [0.0, 0.05, 0.2, -0.1])
    # within 1%: 10.0, 10.05, 9.9 -> 3 of 6 (NaN/inf are failures in the denominator)
    assert success_fraction(phi, 10.0, rtol=0.01) == pytest.approx(0.5)
    assert success_fraction(phi, 10.0, rtol=0.0) == pytest.approx(2 / 6)
    assert success_fraction(phi, 10.0, rtol=0.0, atol=0.2) == pytest.approx(4 / 6)
    assert success_fraction([0.0, 1e-9, 1.0], 0.0, rtol=0.1, atol=1e-6) == pytest.approx(2 / 3)
    with pytest.raises(ValueError, match="global_optimum == 0"):
        objective_gap([1.0], 0.0)
    with pytest.raises(ValueError, match=">= 0"):
        success_fraction([1.0], 1.0, rtol=-1.0)
    with pytest.raises(ValueError, match="at least one"):
        success_fraction([], 1.0, rtol=0.1)
    with pytest.raises(ValueError, match="finite"):
        objective_gap([1.0], np.nan)


def test_nrmse_total_is_undefined_not_zero_with_only_the_initial_samples() -> None:
    """At t0 the model starts from the given initial state, so one sample per output says nothing
    about the fit: NRMSE (eq 23) needs two points. The estimate's Σ must be null, not 0.0."""
    from igbt_core.estimation.problem import Measurement
    from igbt_core.estimation.summary import nrmse_sum, nrmse_table
    from igbt_core.models.builtin import fedbatch
    from igbt_core.simulate.batch import compile_model
    from igbt_core.study.casestudy import experiments, load_data

    spec = fedbatch()
    x = np.log10(np.sqrt(np.array(spec.lower_bounds) * np.array(spec.upper_bounds)))  # mid-box in log10
    exp = experiments()[0]
    data = load_data()[exp.id]
    at_t0 = [Measurement(exp.id, float(data["t"][0]), out, float(data[out][0])) for out in ("c_S", "c_X", "c_P")]
    table = nrmse_table(compile_model(spec), x, [exp], at_t0, spec.constants)
    assert set(table[exp.id]) == {"c_S", "c_X", "c_P"} and all(math.isnan(v) for v in table[exp.id].values())
    assert nrmse_sum(table) is None and nrmse_mean(table) is None
    second = [*at_t0, Measurement(exp.id, float(data["t"][1]), "c_X", float(data["c_X"][1]))]
    table = nrmse_table(compile_model(spec), x, [exp], second, spec.constants)
    assert nrmse_sum(table) == pytest.approx(table[exp.id]["c_X"]) and table[exp.id]["c_X"] > 0

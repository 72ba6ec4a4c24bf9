"""Practical identifiability: FIM, covariance, CIs and the one RSE rule, on analytic cases."""

import math

import numpy as np

from igbt_core.identifiability.practical import (
    RSE_THRESHOLD,
    Z95,
    ci95_log10,
    covariance,
    fim_analysis,
    fisher_information,
    practically_identifiable,
    prediction_sd,
)


def test_covariance_of_a_full_rank_linear_model_is_the_inverse_fim():
    rng = np.random.default_rng(0)
    J = rng.normal(size=(40, 3))
    np.testing.assert_allclose(covariance(fisher_information(J)), np.linalg.inv(J.T @ J), rtol=1e-10)


def test_an_uninformed_direction_gets_a_huge_variance_not_zero():
    J = np.array([[1.0, 1.0], [2.0, 2.0], [3.0, 3.0]])  # only θ1 + θ2 is informed
    cov = covariance(fisher_information(J))
    d = np.array([1.0, -1.0]) / math.sqrt(2)
    assert d @ cov @ d > 1e10
    a = fim_analysis(J)
    assert not a.identifiable.any()
    assert a.condition_number > 1e12


def test_rule_is_relative_standard_error_below_half():
    sd = np.array([0.5 / math.log(10) * 0.99, 0.5 / math.log(10) * 1.01, np.nan, np.inf])
    assert practically_identifiable(sd).tolist() == [True, False, False, False]
    assert RSE_THRESHOLD == 0.5


def test_ci_is_wald_and_clipped_to_the_box():
    lo, hi, clipped = ci95_log10(np.array([0.0, 0.0]), np.array([0.1, 1.0]), np.array([-1.0, -1.0]), np.array([1, 1]))
    np.testing.assert_allclose([lo[0], hi[0]], [-Z95 * 0.1, Z95 * 0.1])
    assert clipped.tolist() == [False, True]
    assert (lo[1], hi[1]) == (-1.0, 1.0)


def test_prediction_sd_is_the_delta_method():
    G = np.array([[1.0, 0.0], [1.0, 1.0]])
    cov = np.array([[4.0, 1.0], [1.0, 9.0]])
    np.testing.assert_allclose(prediction_sd(G, cov), [2.0, math.sqrt(4 + 9 + 2)])

"""A measurement whose σ underflows the residual (5e-324) made every job fail with scipy's blind
"Residuals are not finite in the initial point": the error now names the measurement."""

from __future__ import annotations

import numpy as np
import pytest

from igbt_core.estimation.noise import NoiseModel
from igbt_core.estimation.problem import Measurement, Problem
from igbt_core.estimation.refinement import Tracker, local_refine
from igbt_core.models import fedbatch
from igbt_core.study import casestudy as cs


def test_non_finite_residuals_name_the_measurement() -> None:
    good = [Measurement("AV1", t, "c_X", 3.0 + 0.1 * t) for t in (1.0, 2.0, 3.0)]
    bad = Measurement("AV1", 20.5, "c_X", 2.0, sigma=5e-324)
    prob = Problem(fedbatch(), cs.experiments(), [*good, bad], NoiseModel.case_study())
    lo, hi = prob.log10_bounds()
    x0 = np.log10(cs.case_study().pseudo_true_paper)
    with pytest.raises(ValueError) as info:
        local_refine(prob, x0, lo, hi, Tracker(), max_nfev=20)
    msg = str(info.value)
    assert msg.startswith("residuals are not finite at 1 measurement(s): "), msg
    assert "AV1 t=20.5 c_X value=2 sigma=4.94066e-324" in msg
    for m in good:  # the good ones are not blamed
        assert f"t={m.t:g} " not in msg

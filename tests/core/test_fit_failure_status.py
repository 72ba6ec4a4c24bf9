"""Issue 14, item 3: a model whose simulations all fail (``kq*exp(1000*m_X)`` overflows at once)
is not an ``ok`` estimate with ``objective: null`` and an NRMSE of 0: the update fails, saying why."""

from __future__ import annotations

import pytest

from igbt_core.discovery import custom_term
from igbt_core.estimation.online import FitFailedError, StudyConfig, reidentify
from igbt_core.estimation.problem import Measurement
from igbt_core.study import casestudy as cs


def _stream(n_times: int) -> list[Measurement]:
    data = cs.load_data("noisy")
    return [Measurement(eid, float(data[eid]["t"][k]), o, float(data[eid][o][k]))
            for eid in ("AV1", "AV2") for k in range(n_times) for o in cs.OUTPUTS]


def test_a_fit_with_no_finite_objective_fails_instead_of_reporting_ok() -> None:
    base = StudyConfig.default()
    spec = custom_term(base.model, "m_X", "kq*exp(1000*m_X)", {"kq": {"lower": 1e-6, "upper": 1.0}})
    cfg = StudyConfig(model=spec, noise=base.noise, n_sim=40, n_ref=2)
    with pytest.raises(FitFailedError, match="finite objective"):
        reidentify(cfg, cs.experiments(), _stream(4), None)


def test_the_same_study_without_the_term_is_ok_with_a_finite_objective() -> None:
    base = StudyConfig.default()
    cfg = StudyConfig(model=base.model, noise=base.noise, n_sim=40, n_ref=2)
    est, _ = reidentify(cfg, cs.experiments(), _stream(4), None)
    assert est.status == "ok" and est.objective is not None and est.nrmse_total is not None
    assert est.objective == est.objective and est.nrmse_total > 0

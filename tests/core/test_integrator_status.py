"""The integrator's status codes: named constants, an IntEnum and the STATUS messages agree."""

import numpy as np

from igbt_core.models import fedbatch
from igbt_core.simulate import STATUS, SimOptions, simulate
from igbt_core.simulate.rodas import (
    STATUS_NEGATIVE_STATE,
    STATUS_NON_FINITE,
    STATUS_OK,
    STATUS_SINGULAR,
    STATUS_STEP_CAP,
    STATUS_STEP_UNDERFLOW,
    STATUS_WITHDRAWAL,
    Status,
)
from igbt_core.study import casestudy as cs


def test_every_status_code_has_one_name_and_one_message():
    codes = [STATUS_OK, STATUS_STEP_CAP, STATUS_STEP_UNDERFLOW, STATUS_NON_FINITE]
    codes += [STATUS_NEGATIVE_STATE, STATUS_SINGULAR, STATUS_WITHDRAWAL]
    assert codes == list(range(7)) and sorted(STATUS) == codes
    assert [int(s) for s in Status] == codes
    for code in codes:
        assert Status(code).message == STATUS[code]
    assert Status.OK.message == "ok"


def test_a_capped_run_reports_the_step_cap_status():
    res = simulate(fedbatch(), cs.case_study().pseudo_true_paper, cs.experiments()[:1], options=SimOptions(max_steps=5))
    assert Status(int(res.status[0, 0])) is Status.STEP_CAP
    assert np.all(res.status[0] == STATUS_STEP_CAP)

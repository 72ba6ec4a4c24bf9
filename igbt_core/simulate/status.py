"""Status codes of one (sample, experiment) integration task, and their actionable messages.

The codes are plain module-level ints, which numba compiles into the integrator as constants
(:mod:`igbt_core.simulate.rodas`); ``Status`` is the same set as an ``IntEnum``.
"""

from __future__ import annotations

from enum import IntEnum

__all__ = [
    "STATUS",
    "Status",
    "STATUS_OK",
    "STATUS_STEP_CAP",
    "STATUS_STEP_UNDERFLOW",
    "STATUS_NON_FINITE",
    "STATUS_NEGATIVE_STATE",
    "STATUS_SINGULAR",
    "STATUS_WITHDRAWAL",
]

# status codes of one (sample, experiment) task: plain ints, which numba compiles as constants
STATUS_OK = 0
STATUS_STEP_CAP = 1
STATUS_STEP_UNDERFLOW = 2
STATUS_NON_FINITE = 3
STATUS_NEGATIVE_STATE = 4
STATUS_SINGULAR = 5
STATUS_WITHDRAWAL = 6

#: status code → actionable message
STATUS = {
    STATUS_OK: "ok",
    STATUS_STEP_CAP: "step cap reached (try a larger max_steps, or the sample is extremely stiff)",
    STATUS_STEP_UNDERFLOW: "step size underflow (the solution changes too fast to resolve)",
    STATUS_NON_FINITE: "non-finite value in the state or right-hand side",
    STATUS_NEGATIVE_STATE: "a non-negative state went negative beyond tolerance",
    STATUS_SINGULAR: "singular iteration matrix",
    STATUS_WITHDRAWAL: "a sample withdrawal takes at least the whole volume present",
}


class Status(IntEnum):
    """The status codes as an enum (``Status(code).message`` is the entry of ``STATUS``)."""

    OK = STATUS_OK
    STEP_CAP = STATUS_STEP_CAP
    STEP_UNDERFLOW = STATUS_STEP_UNDERFLOW
    NON_FINITE = STATUS_NON_FINITE
    NEGATIVE_STATE = STATUS_NEGATIVE_STATE
    SINGULAR = STATUS_SINGULAR
    WITHDRAWAL = STATUS_WITHDRAWAL

    @property
    def message(self) -> str:
        return STATUS[int(self)]

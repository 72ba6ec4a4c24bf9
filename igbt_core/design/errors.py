"""Design errors (a request that cannot be designed) and the status of a candidate design.

An impossible request — a horizon in the past, a constraint no design can meet, an unknown rival —
raises :class:`DesignError` naming the field at fault. A candidate design that violates a
constraint or fails to simulate is not an error: it is data, a code of :data:`DESIGN_STATUS`.
"""

from __future__ import annotations

from igbt_core.errors import IgbtError

__all__ = [
    "BOUND_VIOLATED",
    "DESIGN_STATUS",
    "INPUT_EXCEEDED",
    "NOT_FINITE",
    "NO_SAMPLES",
    "OK",
    "SIMULATION_FAILED",
    "STATUS_NAMES",
    "VOLUME_EXCEEDED",
    "DesignError",
]

OK = 0
SIMULATION_FAILED = 1
BOUND_VIOLATED = 2
VOLUME_EXCEEDED = 3
INPUT_EXCEEDED = 4
NOT_FINITE = 5
NO_SAMPLES = 6

#: status of one candidate design (a failed candidate is data, never an exception)
DESIGN_STATUS = {
    OK: "ok",
    SIMULATION_FAILED: "the simulation failed (a parameter sample or the design drives the model out of range)",
    BOUND_VIOLATED: "a state or output leaves its bounds (constraints.bounds)",
    VOLUME_EXCEEDED: "the volume exceeds constraints.max_volume",
    INPUT_EXCEEDED: "the total input exceeds constraints.total_input",
    NOT_FINITE: "the criterion is not finite",
    NO_SAMPLES: "the sampling times do not fit the window with the minimum spacing",
}


#: short names of the statuses (keys of ``DesignResult.status_counts``)
STATUS_NAMES = {
    OK: "ok",
    SIMULATION_FAILED: "simulation_failed",
    BOUND_VIOLATED: "bound_violated",
    VOLUME_EXCEEDED: "volume_exceeded",
    INPUT_EXCEEDED: "input_exceeded",
    NOT_FINITE: "not_finite",
    NO_SAMPLES: "no_samples",
}


class DesignError(IgbtError):
    """The design request cannot be met; ``field`` names the fault (e.g. ``constraints.max_volume``)."""

    def __init__(self, message: str, *, field: str) -> None:
        super().__init__(message, field=field)

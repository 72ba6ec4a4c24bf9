"""A diagnosis whose runner-up is near-equivalent points to a real discrimination design.

When the worker stores such a diagnosis it queues the design between the best candidate and the
runner-up (the default design space of :func:`service.designs.design_space`, a seed derived from
the diagnosis's), or reuses an equal one still waiting or made on the same data, and the
diagnosis's ``runner_up.design`` links it.
"""

from __future__ import annotations

from typing import Any

from sqlalchemy.orm import Session

from . import designs, jobs
from .design_schemas import DesignCreate
from .models import DesignRow

__all__ = ["link_runner_up_design"]


def link_runner_up_design(session: Session, study_id: str, model_version: int, revision: int,
                          body: dict[str, Any], seed: int) -> dict[str, Any]:
    """A diagnosis with a near-equivalent runner-up points to a real discrimination design between
    the best candidate and the runner-up: one is queued (or an equal one still waiting or made on
    the same data is reused) and ``runner_up.design`` says ``{"id", "status", "href", "rivals"}``."""
    runner = body.get("runner_up")
    cands = body.get("candidates") or []
    if not isinstance(runner, dict) or not runner.get("near_equivalent") or not cands:
        return body
    rivals = [f"{cands[0]['effect']}:{cands[0]['target']}", f"{runner['effect']}:{runner['target']}"]
    row = _reusable_design(session, study_id, model_version, revision, rivals)
    if row is None:
        request = DesignCreate(objective="discrimination", rivals=rivals, seed=seed).model_dump()
        row = designs.add_design(session, study_id, model_version, revision, request, seed)
        jobs.enqueue(session, study_id, row.pk, kind=jobs.DESIGN)
    link = {"id": row.pk, "status": row.status, "href": f"/design/{row.pk}", "rivals": rivals}
    text = (f" Design {row.pk} (GET /design/{row.pk}) is the discrimination experiment between "
            f"{rivals[0]} and {rivals[1]}; POST /design/{row.pk}/apply runs it.")
    disc = dict(runner.get("discrimination") or {})
    if disc:
        disc["text"] = str(disc.get("text", "")) + text
    new_runner = {**runner, "design": link, **({"discrimination": disc} if disc else {})}
    return {**body, "runner_up": new_runner, "recommendation": str(body.get("recommendation", "")) + text}


def _reusable_design(session: Session, study_id: str, model_version: int, revision: int,
                     rivals: list[str]) -> DesignRow | None:
    for row in reversed(designs.list_designs(session, study_id)):
        same = (row.model_version == model_version and row.request.get("objective") == "discrimination"
                and list(row.request.get("rivals") or []) == rivals and row.applied_to is None)
        if same and (row.status in ("queued", "running") or (row.status == "done" and row.revision == revision)):
            return row
    return None

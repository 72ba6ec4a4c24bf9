"""Bodies of ``/design`` (pydantic) and the request → typed job input (``DesignInput``).

A ``DesignCreate`` is checked cheaply in the request (names against the model, ranges, the
horizon against the experiment being redesigned, rivals against the diagnosis); what only the
numerics can find becomes the design's ``failed`` status with the error's field and message.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from datetime import UTC, datetime
from typing import Annotated, Any, Literal

from pydantic import AfterValidator, BaseModel, ConfigDict, Field

from .designs import SpaceOptions

__all__ = ["DesignConstraintsIn", "DesignCreate", "DesignPublic", "DesignsPublic", "design_input_from_request",
           "space_options"]

FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]
Range = Annotated[list[FiniteFloat], Field(min_length=2, max_length=2, description="[lo, hi]")]
Name = Annotated[str, Field(pattern=r"^[A-Za-z][A-Za-z0-9_]{0,63}$")]


def _utc(dt: datetime) -> datetime:
    return dt if dt.tzinfo else dt.replace(tzinfo=UTC)


UtcDatetime = Annotated[datetime, AfterValidator(_utc)]


class _In(BaseModel):
    # strict like every request body (service.schemas): "5" and true are not numbers
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, strict=True)


class DesignConstraintsIn(_In):
    """``max_volume`` of the state ``volume``; ``bounds`` ``{state or output: [lo, hi]}``;
    ``total_input`` ``{input: max ∫u dt}``."""

    max_volume: Annotated[float, Field(gt=0, allow_inf_nan=False)] | None = None
    volume: Name = "V"
    bounds: Annotated[dict[Name, Range], Field(max_length=50)] = Field(default_factory=dict)
    total_input: Annotated[dict[Name, Annotated[float, Field(ge=0, allow_inf_nan=False)]], Field(max_length=10)] = (
        Field(default_factory=dict))


class DesignCreate(_In):
    """A design request. ``rivals`` ``["EFFECT:TARGET", "current", …]`` (discrimination; default:
    the two best by BIC among the current model and the diagnosis's candidates); ``experiment_id``: redesign the FUTURE
    inputs of that (running) experiment instead of a new one (``id``, default ``design_N``)."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, json_schema_extra={"examples": [
        {"objective": "precision", "criterion": "D", "pieces": 10, "samples": 12, "t_end": 96.0,
         "initial_state": {"c_S": [5.0, 40.0], "c_X": [0.5, 5.0]}, "inputs": {"u_S": [0.0, 0.01]},
         "constraints": {"max_volume": 2.0, "bounds": {"c_S": [0.0, 40.0]}}, "seed": 0},
        {"objective": "discrimination", "rivals": ["maintenance:m_S", "death:m_X"], "pieces": 6, "samples": 8},
    ]})

    objective: Literal["precision", "discrimination"] = "precision"
    criterion: Literal["D", "A", "E", "Ds"] = "D"
    parameters: Annotated[list[Name], Field(max_length=50)] = Field(default_factory=list,
                                                                    description="Ds: parameters of interest")
    robust: Annotated[int, Field(ge=0, le=50)] = 0
    rivals: Annotated[list[Annotated[str, Field(max_length=130)]], Field(max_length=5)] = Field(default_factory=list)
    pieces: Annotated[int, Field(ge=0, le=40)] | None = None
    samples: Annotated[int, Field(ge=1, le=200)] | None = None
    t_end: Annotated[float, Field(gt=0, allow_inf_nan=False)] | None = None
    initial_state: Annotated[dict[Name, Range], Field(max_length=50)] = Field(default_factory=dict)
    inputs: Annotated[dict[Name, Range], Field(max_length=10)] = Field(default_factory=dict)
    min_spacing: Annotated[float, Field(ge=0, allow_inf_nan=False)] = 0.0
    window: Range | None = None
    constraints: DesignConstraintsIn = Field(default_factory=DesignConstraintsIn)
    budget: Annotated[int, Field(ge=20, le=5000)] = 300
    seed: Annotated[int, Field(ge=0, le=2**31 - 1)] | None = None
    experiment_id: Annotated[str, Field(max_length=64)] | None = None
    id: Annotated[str, Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9_.\-]{0,63}$")] | None = None


_DESIGN_EXAMPLE: Any = {
    "id": 1, "status": "done", "objective": "precision", "model_version": 1, "revision": 60,
    "request": {"objective": "precision", "criterion": "D", "pieces": 10, "samples": 12},
    "result": {"criterion": "D", "criterion_value": 16.7, "baseline_value": 11.1, "gain": 3.8e5,
               "design": {"id": "design_1", "role": "fit", "initial_state": {"c_S": 20.0, "c_X": 1.5, "c_P": 0.0,
                                                                          "V": 1.0},
                          "inputs": {"u_S": [[0.0, 9.6, 0.004]]}, "constants": {"c_S_in": 100.0}, "t_end": 96.0,
                          "t_samples": {"c_S": [6.0, 12.0], "c_X": [6.0, 12.0], "c_P": [6.0, 12.0]}},
               "text": "D-optimal fed-batch: …", "seed": 0, "seconds": 9.4},
    "error": None, "seed": 0, "seconds": 9.4, "applied_to": None,
    "created_at": "2026-12-17T05:00:00Z", "finished_at": "2026-12-17T05:00:10Z",
}


class DesignPublic(BaseModel):
    """A design: its status (queued | running | done | failed), the request, and when done the
    ``result`` (``DesignResult.to_json``: ``design`` in the ``POST /experiments`` body shape plus
    ``t_samples``, ``criterion``, ``criterion_value``, ``baseline_value``, ``gain``,
    ``separation_sigma`` / ``ci_before`` / ``ci_after``, rivals' ``predictions`` and ``part_most``,
    ``text``, ``seed``, ``seconds``); when failed the ``error`` ``{field, message}``."""

    model_config = ConfigDict(from_attributes=True, json_schema_extra={"examples": [_DESIGN_EXAMPLE]})

    id: int
    status: str
    objective: str
    model_version: int
    revision: int
    request: dict[str, Any]
    result: dict[str, Any] | None = None
    error: dict[str, Any] | None = None
    seed: int
    seconds: float | None = None
    applied_to: str | None = None
    created_at: UtcDatetime
    finished_at: UtcDatetime | None = None


class DesignsPublic(BaseModel):
    model_config = ConfigDict(json_schema_extra={"examples": [{"count": 1, "data": [_DESIGN_EXAMPLE]}]})

    data: list[DesignPublic]
    count: int


def _ranges(items: Mapping[str, Sequence[float]]) -> tuple[tuple[str, float, float], ...]:
    return tuple((k, float(v[0]), float(v[1])) for k, v in items.items())


def space_options(req: Mapping[str, Any], pk: int) -> SpaceOptions:
    """The decision variables and constraints of a stored request (``DesignCreate`` dump)."""
    c = req.get("constraints") or {}
    window = req.get("window")
    return SpaceOptions(
        t_end=req.get("t_end"), samples=req.get("samples"), pieces=req.get("pieces"),
        initial=_ranges(req.get("initial_state") or {}), inputs=_ranges(req.get("inputs") or {}),
        min_spacing=float(req.get("min_spacing") or 0.0),
        window=(float(window[0]), float(window[1])) if window else None,
        max_volume=c.get("max_volume"), volume=c.get("volume") or "V", bounds=_ranges(c.get("bounds") or {}),
        total_input=tuple((k, float(v)) for k, v in (c.get("total_input") or {}).items()),
        reference=req.get("experiment_id"), redesign=req.get("experiment_id") is not None,
        new_id=req.get("id") or f"design_{pk}",
    )


def parse_rivals(texts: Sequence[str]) -> tuple[tuple[str, str], ...]:
    out = []
    for t in texts:
        effect, _, target = t.partition(":")
        out.append(("current", "") if t == "current" else (effect, target))
    return tuple(out)


def design_input_from_request(req: Mapping[str, Any], config: Any, exps: Any, meas: Any,
                              params: Mapping[str, float | None], pk: int, seed: int,
                              candidates: tuple[tuple[str, str, Mapping[str, float], float], ...]) -> Any:
    """The typed ``DesignInput`` of a stored request (``candidates``: the diagnosis's
    ``(effect, target, {name: value}, ΔBIC)``, best first)."""
    from .compute import DesignInput
    from .designs import default_rivals

    rivals = parse_rivals(req.get("rivals") or [])
    if req.get("objective") == "discrimination" and not rivals:
        rivals = default_rivals([(e, t, d) for e, t, _, d in candidates])
    if len(rivals) == 1 and rivals[0][0] != "current":
        rivals = (("current", ""), *rivals)
    return DesignInput(
        config=config, experiments=exps, measurements=meas, parameters=dict(params), design_pk=pk,
        objective=str(req.get("objective", "precision")), criterion=str(req.get("criterion", "D")),
        space=space_options(req, pk), seed=seed, budget=int(req.get("budget") or 300),
        robust=int(req.get("robust") or 0), parameters_of_interest=tuple(req.get("parameters") or ()),
        rivals=rivals, candidates=candidates,
    )

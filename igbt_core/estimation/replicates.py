"""Between-replicate scatter against the joint fit's confidence intervals.

Given a joint fit of replicates (e.g. 8 wells per strain, μ_max per strain, the calibration
shared) and a separate fit of each replicate, :func:`replicate_scatter` says, per parameter and
group, how far the replicate estimates scatter compared with the joint 95 % interval. If the
replicates differ only by measurement noise, each separate estimate has a standard error about
``√n`` times the joint one, so the between-replicate SD of log10 θ̂ is about ``√n · sd_joint``:
``excess = sd_between / (√n · sd_joint)`` ≈ 1. An excess well above 1 says the replicates differ
by more than the noise model explains (real well-to-well variation, or model error), and the joint
interval, which assumes one true value per group, is then too narrow for a new replicate.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from igbt_core.estimation.config import StudyConfig
from igbt_core.estimation.estimate import Estimate, ParameterEstimate
from igbt_core.estimation.groups import PerGroup, group_parameter
from igbt_core.estimation.problem import Measurement
from igbt_core.simulate.experiment import Experiment

__all__ = ["ReplicateScatter", "replicate_scatter", "separate_fits"]


@dataclass(frozen=True)
class ReplicateScatter:
    """One parameter of one group (``group`` ``None``: a shared parameter, over all replicates).

    ``parameter``: the base name (``mu_max``); ``joint_name``: its name in the joint estimate
    (``mu_max__s1``). ``values``: the separate estimates of the replicates ``experiments`` (NaN
    where a separate fit gave none). ``sd_between``: their SD in log10 (ddof 1); ``inside_ci``: how
    many lie inside the joint 95 % interval; ``excess``: ``sd_between / (√n · joint_log10_sd)``."""

    parameter: str
    joint_name: str
    group: str | None
    experiments: tuple[str, ...]
    joint_value: float | None
    joint_ci95: tuple[float, float] | None
    joint_log10_sd: float | None
    values: tuple[float, ...]
    sd_between: float | None
    inside_ci: int
    excess: float | None

    @property
    def n(self) -> int:
        """Replicates with a separate estimate."""
        return sum(1 for v in self.values if math.isfinite(v))


def replicate_scatter(
    joint: Mapping[str, ParameterEstimate],
    separate: Mapping[str, Mapping[str, ParameterEstimate]],
    groups: Mapping[str, str | None],
    per_group: PerGroup,
    parameters: Sequence[str] | None = None,
) -> tuple[ReplicateScatter, ...]:
    """The scatter of each parameter's separate estimates against its joint interval.

    ``joint``: the joint fit's parameters (expanded names, ``Estimate.parameters``); ``separate``:
    ``{experiment id: parameters of its own fit}`` (base names); ``groups``: ``{experiment id:
    group}``; ``parameters``: the base parameters to report (default: every parameter of the
    separate fits, in the order of the first). A per-group parameter gets one row per group (its
    replicates: the experiments of that group); a shared one a row over every experiment."""
    if parameters is None:
        first = next(iter(separate.values()), {})
        parameters = tuple(first)
    listed = dict(per_group.parameters)
    rows: list[ReplicateScatter] = []
    for name in parameters:
        if name in listed:
            for g in listed[name]:
                exps = tuple(e for e in separate if groups.get(e) == g)
                rows.append(_row(name, group_parameter(name, g), g, exps, joint, separate))
        else:
            rows.append(_row(name, name, None, tuple(separate), joint, separate))
    return tuple(rows)


def _row(name: str, joint_name: str, group: str | None, exps: tuple[str, ...],
         joint: Mapping[str, ParameterEstimate], separate: Mapping[str, Mapping[str, ParameterEstimate]]
         ) -> ReplicateScatter:
    j = joint.get(joint_name)
    values = tuple(_value(separate[e].get(name)) for e in exps)
    finite = np.log10([v for v in values if math.isfinite(v) and v > 0])
    sd = float(np.std(finite, ddof=1)) if finite.size >= 2 else None
    ci = j.ci95 if j is not None else None
    inside = sum(1 for v in values if ci is not None and math.isfinite(v) and ci[0] <= v <= ci[1])
    jsd = j.log10_sd if j is not None else None
    excess = (sd / (math.sqrt(finite.size) * jsd)) if sd is not None and jsd and math.isfinite(jsd) else None
    return ReplicateScatter(
        parameter=name, joint_name=joint_name, group=group, experiments=exps,
        joint_value=j.value if j is not None else None, joint_ci95=ci, joint_log10_sd=jsd, values=values,
        sd_between=sd, inside_ci=inside, excess=excess,
    )


def _value(p: ParameterEstimate | None) -> float:
    return float(p.value) if p is not None and p.value is not None else math.nan


def separate_fits(
    config: StudyConfig, experiments: Sequence[Experiment], measurements: Sequence[Measurement]
) -> dict[str, Estimate]:
    """Each fit experiment fitted alone (one :func:`~igbt_core.estimation.online.reidentify` per
    experiment, cold, the study's seed): ``{experiment id: estimate}``. ``config`` is the study
    *without* ``per_group`` (one experiment sees one group: every parameter is its own)."""
    from igbt_core.estimation.online import reidentify

    if config.per_group:
        raise ValueError("separate fits take the study config without per_group (the base model)")
    out: dict[str, Estimate] = {}
    for e in experiments:
        if e.role != "fit":
            continue
        own = [m for m in measurements if m.experiment_id == e.id]
        if own:
            out[e.id], _ = reidentify(config, [e], own, None)
    return out

"""How a study is identified: ``StudyConfig`` (model, noise model, budgets, the M_id source).

The JSON form (:meth:`StudyConfig.to_json` / :meth:`StudyConfig.from_json`) can leave the model
out (``include_model=False``): a store that keeps the model elsewhere (the service's model
versions) stores the settings only and passes the model back in ``from_json(data, model=…)``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from igbt_core.errors import ConfigError, SpecError
from igbt_core.estimation.groups import PerGroup
from igbt_core.estimation.noise import NoiseModel
from igbt_core.identifiability.assumption import IdentifiabilityAssumption
from igbt_core.models.builtin import fedbatch, get_builtin
from igbt_core.models.spec import ModelSpec

if TYPE_CHECKING:  # the integrator (numba) loads only where experiments are simulated
    from igbt_core.simulate.experiment import Experiment

__all__ = ["ConfigError", "StudyConfig"]

_INTS = ("n_sim", "n_best", "n_ref", "seed", "max_nfev", "explore_every")
_FIELDS = {"model", "noise", "m_id", "bounds", "identifiability", "per_group", *_INTS}


@dataclass(frozen=True)
class StudyConfig:
    """How a study is identified: model, noise model, budgets and the M_id source.

    Invalid values raise :class:`~igbt_core.errors.ConfigError` naming the ``field``.

    ``per_group``: parameters estimated once per group of experiments (``groups.PerGroup``); then
    ``model`` is the expanded model (``mu_max__s1`` …, built here from the model given) and the
    experiments go through :meth:`assign_groups` before they are simulated.
    """

    model: ModelSpec
    noise: NoiseModel
    n_sim: int = 500
    n_best: int = 10
    n_ref: int = 5
    m_id: str | list[list[int]] = "computed"  # "computed" | "table3" | explicit (outputs × params)
    seed: int = 0
    max_nfev: int = 100
    # warm updates: the exploration starts run on every ``explore_every``-th update, whenever the
    # warm start's Φ rose more than the new data explain (χ² test), and for the first updates
    explore_every: int = 4
    # the assumptions of the computed M_id (initial conditions, inputs, known values)
    identifiability: IdentifiabilityAssumption = IdentifiabilityAssumption()
    per_group: PerGroup = PerGroup()

    def __post_init__(self) -> None:
        if self.per_group:  # the one place the model is expanded (unchanged if it is already)
            object.__setattr__(self, "model", self.per_group.expand(self.model))
        ranges = {"n_sim": (10, 20_000), "n_best": (1, self.n_sim), "n_ref": (1, 50), "max_nfev": (5, 2000),
                  "explore_every": (1, 1000)}
        for name, (lo, hi) in ranges.items():
            if not lo <= getattr(self, name) <= hi:
                upper = "n_sim" if name == "n_best" else hi
                raise ConfigError(f"must be between {lo} and {upper}", field=name)
        missing = [o for o in self.model.output_names if o not in self.noise.outputs]
        if missing:
            raise ConfigError(f"no noise model for output {missing[0]!r}", field="noise")
        self._check_m_id()
        if not self.identifiability.is_default:  # the default names nothing to check
            self.identifiability.check(self.model.to_symbolic())

    def _check_m_id(self) -> None:
        if isinstance(self.m_id, str):
            if self.m_id not in ("computed", "table3"):
                raise ConfigError("must be 'computed', 'table3' or a 0/1 matrix", field="m_id")
            if self.m_id == "table3" and self.model.parameter_names != fedbatch().parameter_names:
                raise ConfigError("'table3' applies to the case-study parameters only", field="m_id")
            return
        m = np.asarray(self.m_id)
        if m.shape != (len(self.model.output_names), len(self.model.parameter_names)) or not np.isin(m, (0, 1)).all():
            raise ConfigError("must be a 0/1 matrix of shape (outputs, parameters)", field="m_id")

    def to_json(self, *, include_model: bool = True) -> dict[str, Any]:
        """The config as JSON; ``include_model=False`` leaves the model out (stored elsewhere)."""
        out: dict[str, Any] = {"model": self.model.to_json()} if include_model else {}
        return out | {
            "noise": self.noise.to_dict(),
            "n_sim": self.n_sim,
            "n_best": self.n_best,
            "n_ref": self.n_ref,
            "m_id": self.m_id,
            "seed": self.seed,
            "max_nfev": self.max_nfev,
            "explore_every": self.explore_every,
            "identifiability": self.identifiability.to_json(),
        } | ({"per_group": self.per_group.to_json()} if self.per_group else {})

    @classmethod
    def from_json(cls, data: Mapping[str, Any], *, model: ModelSpec | None = None) -> StudyConfig:
        """Build from JSON. The model is ``model`` if given (then ``data`` must not hold one), else
        ``data["model"]``: a built-in name or a spec object (default ``"fedbatch"``). Raises
        :class:`ConfigError` (or ``SpecError`` for the model) naming the field."""
        if not isinstance(data, Mapping):
            raise ConfigError("must be an object", field="config")
        unknown = set(data) - _FIELDS
        if unknown:
            raise ConfigError("unknown field", field=sorted(unknown)[0])
        if model is not None and "model" in data:
            raise ConfigError("given twice (in the config and as the model argument)", field="model")
        spec = model if model is not None else _model(data.get("model", "fedbatch"))
        if "bounds" in data:
            spec = _with_bounds(spec, data["bounds"])
        noise = _noise(data["noise"]) if "noise" in data else NoiseModel.case_study()
        kwargs = {k: data[k] for k in (*_INTS, "m_id") if k in data}
        for k in _INTS:
            if k in kwargs and (not isinstance(kwargs[k], int) or isinstance(kwargs[k], bool)):
                raise ConfigError("must be an integer", field=k)
        assumption = IdentifiabilityAssumption.from_json(data.get("identifiability"))
        per_group = PerGroup.from_json(data.get("per_group"))
        return cls(model=spec, noise=noise, identifiability=assumption, per_group=per_group, **kwargs)

    @classmethod
    def default(cls) -> StudyConfig:
        """The built-in candidate model with the case study's prior bounds and noise model."""
        return cls(model=fedbatch(), noise=NoiseModel.case_study())

    def with_model(self, model: ModelSpec) -> StudyConfig:
        """The same settings for another model (e.g. one with an effect added): an M_id given for
        the original model (``table3`` or a matrix) does not carry over, so it is ``computed``
        (under the same identifiability assumption; known values of symbols the new model lacks
        are dropped)."""
        assumption = self.identifiability
        if not assumption.is_default:  # the default names no symbols
            assumption = assumption.restricted_to(model.to_symbolic())
        return replace(self, model=model, m_id="computed", identifiability=assumption)

    def computed_m_id(self) -> tuple[np.ndarray, str]:
        """M_id computed from the model under the study's assumption, with the assumption text
        (per-group parameters: the group indicators are known constants, ``PerGroup.m_id``)."""
        if self.per_group:
            return self.per_group.m_id(self.model.to_symbolic(), self.identifiability)
        return self.identifiability.m_id(self.model.to_symbolic())

    def assign_groups(self, experiments: Sequence[Experiment]) -> tuple[Experiment, ...]:
        """The experiments with their group indicators set (unchanged without ``per_group``);
        an experiment the setting cannot place is a ``ConfigError`` naming its ``group``."""
        return self.per_group.assign(experiments)


def _model(raw: Any) -> ModelSpec:
    return get_builtin(raw) if isinstance(raw, str) else ModelSpec.from_json(raw)


def _with_bounds(spec: ModelSpec, bounds: Any) -> ModelSpec:
    if not isinstance(bounds, Mapping):
        raise SpecError("must be an object {parameter: [lower, upper]}", field="bounds")
    return spec.with_bounds({k: (float(v[0]), float(v[1])) for k, v in bounds.items()}).validate()


def _noise(data: Any) -> NoiseModel:
    try:
        return NoiseModel.from_dict(data)
    except (TypeError, ValueError) as exc:  # NoiseModel's own checks: message only, no field
        raise ConfigError(str(exc), field="noise") from None

"""How a study is identified: ``StudyConfig`` (model, noise model, budgets, the M_id source)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from igbt_core.estimation.noise import NoiseModel
from igbt_core.models.builtin import fedbatch, get_builtin
from igbt_core.models.spec import ModelSpec, SpecError

__all__ = ["StudyConfig"]


@dataclass(frozen=True)
class StudyConfig:
    """How a study is identified: model, noise model, budgets and the M_id source."""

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

    def __post_init__(self) -> None:
        if not 10 <= self.n_sim <= 20_000:
            raise ValueError("n_sim: must be between 10 and 20000")
        if not 1 <= self.n_best <= self.n_sim:
            raise ValueError("n_best: must be between 1 and n_sim")
        if not 1 <= self.n_ref <= 50:
            raise ValueError("n_ref: must be between 1 and 50")
        if not 5 <= self.max_nfev <= 2000:
            raise ValueError("max_nfev: must be between 5 and 2000")
        if not 1 <= self.explore_every <= 1000:
            raise ValueError("explore_every: must be between 1 and 1000")
        missing = [o for o in self.model.output_names if o not in self.noise.outputs]
        if missing:
            raise ValueError(f"noise: no noise model for output {missing[0]!r}")
        if isinstance(self.m_id, str):
            if self.m_id not in ("computed", "table3"):
                raise ValueError("m_id: must be 'computed', 'table3' or a 0/1 matrix")
            if self.m_id == "table3" and self.model.parameter_names != fedbatch().parameter_names:
                raise ValueError("m_id: 'table3' applies to the case-study parameters only")
        else:
            m = np.asarray(self.m_id)
            if (
                m.shape != (len(self.model.output_names), len(self.model.parameter_names))
                or not np.isin(m, (0, 1)).all()
            ):
                raise ValueError("m_id: must be a 0/1 matrix of shape (outputs, parameters)")

    def to_json(self) -> dict[str, Any]:
        return {
            "model": self.model.to_json(),
            "noise": self.noise.to_dict(),
            "n_sim": self.n_sim,
            "n_best": self.n_best,
            "n_ref": self.n_ref,
            "m_id": self.m_id,
            "seed": self.seed,
            "max_nfev": self.max_nfev,
            "explore_every": self.explore_every,
        }

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> StudyConfig:
        """Build from JSON; ``model`` may be a built-in name or a spec object. Errors name the field."""
        if not isinstance(data, Mapping):
            raise ValueError("config: must be an object")
        unknown = set(data) - {"model", "noise", "n_sim", "n_best", "n_ref", "m_id", "seed", "max_nfev", "bounds",
                               "explore_every"}
        if unknown:
            raise ValueError(f"{sorted(unknown)[0]}: unknown field")
        raw_model = data.get("model", "fedbatch")
        model = get_builtin(raw_model) if isinstance(raw_model, str) else ModelSpec.from_json(raw_model)
        if "bounds" in data:
            bounds = data["bounds"]
            if not isinstance(bounds, Mapping):
                raise SpecError("must be an object {parameter: [lower, upper]}", field="bounds")
            model = model.with_bounds({k: (float(v[0]), float(v[1])) for k, v in bounds.items()}).validate()
        noise = NoiseModel.from_dict(data["noise"]) if "noise" in data else NoiseModel.case_study()
        ints = ("n_sim", "n_best", "n_ref", "seed", "max_nfev", "explore_every")
        kwargs = {k: data[k] for k in (*ints, "m_id") if k in data}
        for k in ints:
            if k in kwargs and (not isinstance(kwargs[k], int) or isinstance(kwargs[k], bool)):
                raise ValueError(f"{k}: must be an integer")
        return cls(model=model, noise=noise, **kwargs)

    @classmethod
    def default(cls) -> StudyConfig:
        """The built-in candidate model with the case study's prior bounds and noise model."""
        return cls(model=fedbatch(), noise=NoiseModel.case_study())

    def with_model(self, model: ModelSpec) -> StudyConfig:
        m_id = self.m_id if isinstance(self.m_id, str) and self.m_id == "computed" else "computed"
        return replace(self, model=model, m_id=m_id)

"""Create a study from a PEtab v1 problem (``igbt admin create-study --petab PROBLEM.yaml`` and
:func:`create_study_from_petab`).

The problem is mapped by :func:`igbt_core.petab.to_study.import_study` (model, noise model,
bounds, experiments, measurements; docs/petab.md). The study, its experiments and measurements
are written in ONE transaction, each experiment and measurement through the checks of the HTTP
routes (the request schemas, ``validate_experiment``, ``check_measurement`` and the study's
limits): a problem that fails anywhere stores nothing.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from pydantic import ValidationError
from sqlalchemy.orm import Session

from igbt_core.errors import IgbtError

from . import jobs, store
from .admin import _engine, _insert_study, resolve_config
from .db import make_sessionmaker, write_session
from .errors import AlreadyExistsError, InputValidationError, PayloadTooLargeError, field_path, from_core_error
from .models import Experiment
from .settings import Settings

if TYPE_CHECKING:
    from igbt_core.petab.to_study import ImportedStudy

__all__ = ["PetabStudy", "create_study_from_petab", "import_petab", "store_dataset"]


@dataclass(frozen=True)
class PetabStudy:
    """What :func:`create_study_from_petab` created."""

    study_id: str
    name: str
    experiments: int
    measurements: int
    revision: int
    renamed: dict[str, str]  # PEtab/SBML ids renamed to igbt names


def import_petab(yaml_path: str | Path, name: str | None = None) -> ImportedStudy:
    """The mapped problem, or ``InputValidationError`` naming the row or element (``petab.…``)."""
    from igbt_core.petab.to_study import import_study

    try:
        import libsbml  # noqa: F401
        import petab.v1  # noqa: F401
        import sbmlmath  # noqa: F401
    except ImportError:  # a deployment without the extra
        raise InputValidationError("this service cannot import PEtab problems (its 'petab' extra is not "
                                   "installed)", field="petab") from None
    if not Path(yaml_path).is_file():
        raise InputValidationError("no such file", field="petab")
    try:
        return import_study(yaml_path, name=name)
    except IgbtError as exc:
        raise from_core_error(exc, "petab") from None


def create_study_from_petab(settings: Settings, name: str, yaml_path: str | Path, *,
                            data: bool = True) -> PetabStudy:
    """Create the study ``name`` from the PEtab problem ``yaml_path``: its model, noise model and
    bounds, and (``data``) its experiments and measurements. Raises ``InputValidationError``
    naming the field; then nothing is stored."""
    if not name or len(name) > 200:
        raise InputValidationError("must be 1 to 200 characters", field="name")
    imported = import_petab(yaml_path, name)
    config = resolve_config(settings, {"model": imported.model.to_json(), **imported.study_json()})
    engine = _engine(settings)
    try:
        with write_session(make_sessionmaker(engine)[1]) as session:
            study_id = _insert_study(session, name, config)
            revision = store_dataset(session, settings, study_id, imported) if data else 0
    finally:
        engine.dispose()
    return PetabStudy(study_id, name, len(imported.experiments) if data else 0,
                      len(imported.measurements) if data else 0, revision, imported.names)


def store_dataset(session: Session, settings: Settings, study_id: str, imported: ImportedStudy) -> int:
    """Store the experiments and measurements through the routes' checks (one data revision and
    one queued re-identification); returns the revision."""
    from .schemas import ExperimentCreate, MeasurementsCreate
    from .validation import check_measurement, measurement_limits, validate_experiment

    study = store.lock_study(session, study_id)
    if store.count_experiments(session, study.id) + len(imported.experiments) > settings.max_experiments_per_study:
        raise InputValidationError(f"a study holds at most {settings.max_experiments_per_study} experiments",
                                   field="petab.experiments")
    mv = store.get_model_version(session, study.id, study.model_version)
    assert mv is not None, "every study has its current model version"
    revision = store.bump_revision(session, study)
    outputs = set(mv.spec["outputs"])
    for i, exp in enumerate(imported.experiments):
        where = f"petab.experiments[{i}]"
        if store.get_experiment(session, study.id, exp.id) is not None:
            raise AlreadyExistsError(f"experiment {exp.id!r} exists in the study", field=f"{where}.id")
        body = _validated(ExperimentCreate, exp.to_json() | {"t_out": []}, where)
        try:
            validate_experiment(mv.spec, body | {"id": exp.id})
        except InputValidationError as exc:
            raise InputValidationError(exc.message, field=f"{where}.{exc.field}" if exc.field else where) from None
        row = Experiment(study_id=study.id, exp_id=exp.id, role=body["role"], initial_state=body["initial_state"],
                         inputs=body["inputs"], constants=body["constants"], t0=body["t0"], t_end=body["t_end"],
                         t_out=[], description=body.get("description") or "imported from PEtab")
        store.add_experiment(session, row, revision)
        limits = measurement_limits(mv.spec, study.config.get("noise"), row.initial_state, row.constants,
                                    content_hash=mv.content_hash)
        rows = _measurements(imported, exp.id, exp.t0, outputs)
        if len(rows) > settings.max_measurements_per_request * 100:
            raise PayloadTooLargeError(f"more than {settings.max_measurements_per_request * 100} measurements in one "
                                       "experiment", field=f"{where}.measurements")
        for k, chunk in enumerate(_chunks(rows, settings.max_measurements_per_request)):
            ms = _validated(MeasurementsCreate, {"measurements": chunk}, f"{where}")["measurements"]
            for j, m in enumerate(ms):
                check_measurement(limits, f"{where}.measurements[{k * settings.max_measurements_per_request + j}].",
                                  m["output"], m["value"], m["sigma"])
            store.add_measurements(session, row.pk, [(m["t"], m["output"], m["value"], m["sigma"]) for m in ms],
                                   revision)
    jobs.enqueue(session, study.id, revision)
    return revision


def _measurements(imported: ImportedStudy, exp_id: str, t0: float, outputs: set[str]) -> list[dict[str, Any]]:
    out, seen = [], set()
    for i, m in enumerate(imported.measurements):
        if m.experiment_id != exp_id:
            continue
        if m.output not in outputs:
            raise InputValidationError(f"unknown output {m.output!r}; the model has {', '.join(sorted(outputs))}",
                                       field=f"petab.measurements[{i}].output")
        if m.t < t0:
            raise InputValidationError(f"before the experiment starts (t0={t0:g})", field=f"petab.measurements[{i}].t")
        key = (m.t, m.output, m.value)
        if key in seen:  # the routes store an identical measurement once
            continue
        seen.add(key)
        out.append({"t": m.t, "output": m.output, "value": m.value, "sigma": m.sigma})
    return out


def _chunks(rows: Sequence[dict[str, Any]], size: int) -> list[Sequence[dict[str, Any]]]:
    return [rows[i:i + size] for i in range(0, len(rows), size)]


def _validated(schema: Any, body: dict[str, Any], where: str) -> dict[str, Any]:
    try:
        return dict(schema.model_validate(body).model_dump())
    except ValidationError as exc:
        first = exc.errors()[0]
        raise InputValidationError(str(first["msg"]), field=field_path(first["loc"], where)) from None

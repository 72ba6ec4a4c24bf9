"""``POST /experiments/import/petab``: a PEtab problem's experiments and measurements, uploaded as
a zip, stored into the key's study through the checks of ``POST /experiments`` and ``POST
…/measurements`` (``service.petab_import.store_dataset``; docs/petab.md).

The zip is bounded (the app's body limit, at most :data:`MAX_FILES` files and
:data:`MAX_UNZIPPED_BYTES` unpacked, read with the limit enforced, not trusted from the headers)
and may hold only plain files at its root: a name with a directory part, ``..``, an absolute
path or a symbolic link is refused, and so is a YAML that names a file not in the zip. Errors
never show the server's temporary directory.
"""

from __future__ import annotations

import io
import tempfile
import zipfile
from pathlib import Path
from typing import Any

from fastapi import APIRouter, Request, status
from fastapi.concurrency import run_in_threadpool

from ..db import write_session
from ..deps import SettingsDep, WriteAuth, WriterDep
from ..errors import InputValidationError, PayloadTooLargeError, ServiceError, error_responses
from ..schemas import ExperimentsPublic
from ..settings import Settings
from ._common import experiments_public, wake_worker

router = APIRouter(prefix="/experiments", tags=["experiments"], responses=error_responses(422))

MAX_FILES = 20
MAX_UNZIPPED_BYTES = 20_000_000
_ZIP_BODY = {"requestBody": {"required": True, "content": {"application/octet-stream": {"schema": {
    "type": "string", "format": "binary", "description": "a zip of the PEtab problem: its YAML, SBML and "
    "tables as plain files at the zip's root"}, "example": "<zip: problem.yaml, model.xml, conditions.tsv, "
    "observables.tsv, measurements.tsv, parameters.tsv>"}}}}


@router.post("/import/petab", status_code=status.HTTP_201_CREATED, response_model=ExperimentsPublic,
             responses=error_responses(400, 401, 403, 409, 413, 422), openapi_extra=_ZIP_BODY)
async def import_petab_zip(request: Request, principal: WriteAuth, writer: WriterDep,
                           settings: SettingsDep) -> ExperimentsPublic:
    """Store a PEtab problem's conditions (as experiments) and measurements in this study (one data
    revision). The problem must map onto the study's model (docs/petab.md, "Import into a
    study"); anything that fails stores nothing and is 422 naming the field (``petab.…``)."""
    body = await request.body()  # bounded by the app's body limit (IGBT_MAX_BODY_BYTES)
    out = await run_in_threadpool(_import, body, principal.study_id, writer, settings)
    wake_worker(request, principal.study_id)
    return out


def _import(body: bytes, study_id: str, writer: Any, settings: Settings) -> ExperimentsPublic:
    from service.petab_import import import_petab, store_dataset

    with tempfile.TemporaryDirectory(prefix="igbt-petab-") as tmp:
        try:
            yaml_path = _extract(body, Path(tmp))
            imported = import_petab(yaml_path)
        except ServiceError as exc:
            raise type(exc)(exc.message.replace(tmp + "/", "").replace(tmp, "<zip>"), field=exc.field) from None
    with write_session(writer) as session:
        store_dataset(session, settings, study_id, imported)
        from .. import store

        exps = [e for e in store.list_experiments(session, study_id)
                if e.exp_id in {x.id for x in imported.experiments}]
        return ExperimentsPublic(data=experiments_public(session, exps), count=len(exps))


def _extract(body: bytes, root: Path) -> Path:
    """Unpack the zip's plain root files into ``root``; the path of its one YAML file."""
    try:
        archive = zipfile.ZipFile(io.BytesIO(body))
    except zipfile.BadZipFile:
        raise InputValidationError("must be a zip archive of the PEtab problem", field="body") from None
    infos = [i for i in archive.infolist() if not i.is_dir()]
    if not infos or len(infos) > MAX_FILES:
        raise InputValidationError(f"the zip must hold 1 to {MAX_FILES} files", field="body")
    total = 0
    names: set[str] = set()
    for info in infos:
        name = info.filename
        if "/" in name or "\\" in name or name in (".", "..") or name.startswith(".") or ":" in name:
            raise InputValidationError("only plain files at the zip's root are accepted", field=f"body.{name[:80]}")
        if (info.external_attr >> 16) & 0o170000 == 0o120000:
            raise InputValidationError("symbolic links are refused", field=f"body.{name[:80]}")
        with archive.open(info) as src:
            data = src.read(MAX_UNZIPPED_BYTES - total + 1)
        total += len(data)
        if total > MAX_UNZIPPED_BYTES:
            raise PayloadTooLargeError(f"more than {MAX_UNZIPPED_BYTES} bytes unpacked", field="body")
        (root / name).write_bytes(data)
        names.add(name)
    yamls = [n for n in names if n.endswith((".yaml", ".yml"))]
    if len(yamls) != 1:
        raise InputValidationError("the zip must hold exactly one PEtab YAML file", field="body")
    _check_references(root / yamls[0], names)
    return root / yamls[0]


def _check_references(yaml_path: Path, names: set[str]) -> None:
    """Every file the YAML names is one of the zip's files (nothing outside the zip is read)."""
    import yaml

    try:
        data = yaml.safe_load(yaml_path.read_text())
    except (UnicodeDecodeError, yaml.YAMLError):
        raise InputValidationError("is not valid YAML", field="petab.yaml") from None
    if not isinstance(data, dict):
        raise InputValidationError("is not a PEtab problem", field="petab.yaml")
    refs: list[tuple[str, Any]] = [("parameter_file", data.get("parameter_file"))]
    for i, problem in enumerate(data.get("problems") or []):
        if not isinstance(problem, dict):
            raise InputValidationError("must be a mapping", field=f"petab.problems[{i}]")
        for key, value in problem.items():
            if key.endswith("_files"):
                refs.append((f"problems[{i}].{key}", value))
    for where, value in refs:
        for ref in value if isinstance(value, list) else [value]:
            if ref is None:
                continue
            if not isinstance(ref, str) or ref not in names:
                raise InputValidationError("names a file that is not at the zip's root", field=f"petab.{where}")

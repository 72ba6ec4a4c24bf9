"""``igbt petab export --out DIR``: a study (model, experiments, data, noise, bounds, θ) as PEtab v1.

Without source options it writes the pinned case study: model ``fedbatch``, the AV1 and AV2 noisy
data, Table II's noise model, Table I's prior bounds and the case study's reference θ
(:func:`case_study_nominal`). ``--dataset``, ``--model``, ``--config`` and
``--parameters`` replace the parts they name (docs/petab.md, "Export").
"""

from __future__ import annotations

import argparse
import json
import math
import os
from typing import Any

from service.cli._common import CliError, argument, load_dataset_arg, load_model, print_result, read_json, require_dir

__all__ = ["add_export_parser", "case_study_nominal", "run_export"]


def case_study_nominal() -> dict[str, float]:
    """The pinned case study's reference parameter values (the paper's Table I pseudo-true θ)."""
    from igbt_core.study.casestudy import case_study

    cs = case_study()
    return {n: float(v) for n, v in zip(cs.parameter_names, cs.pseudo_true_paper, strict=True)}


def add_export_parser(psub: Any) -> argparse.ArgumentParser:
    p: argparse.ArgumentParser = psub.add_parser(
        "export",
        help="write a study as a PEtab v1 problem (SBML, four tables, YAML)",
        description="Write a study as a PEtab v1 problem. With no source options: the pinned case study "
        "(fedbatch, AV1+AV2 noisy data, Table II noise, Table I bounds, the reference parameters).",
    )
    p.add_argument("--out", required=True, help="directory to write the problem into (created if missing)")
    p.add_argument("--dataset", default=None, help="a dataset directory (experiments.json + measurements.csv)")
    p.add_argument("--model", default=None, help="built-in model name or spec JSON file (default fedbatch)")
    p.add_argument("--config", default=None, help="StudyConfig JSON file: its model, bounds and noise model")
    p.add_argument("--url", default=None, help="export a live study: the service's base URL (default $IGBT_URL "
                   "when --key is given)")
    p.add_argument("--key", default=None, help="an API key of the study, read role is enough (default "
                   "$IGBT_API_KEY when --url is given)")
    p.add_argument("--parameters", default=None,
                   help="JSON object {parameter: value} (linear scale) written as the nominal values")
    p.add_argument("--noise", choices=("data", "simulated"), default="data",
                   help="'data': sigma at the measured values, igbt's objective (default); "
                   "'simulated': noiseFormula b + a*abs(observable formula)")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    return p


def _parameters(path: str) -> dict[str, float]:
    data = read_json(path, "parameters")
    if isinstance(data, dict) and isinstance(data.get("parameters"), dict):
        data = data["parameters"]  # the form GET /estimate returns
    if not isinstance(data, dict):
        raise CliError("parameters", "must be a JSON object {parameter: value}")
    out: dict[str, float] = {}
    for key, value in data.items():
        if not isinstance(value, int | float) or isinstance(value, bool) or not math.isfinite(value):
            raise CliError(f"parameters.{key}", "must be a finite number")
        out[str(key)] = float(value)
    return out


def _live_study(url: str, key: str) -> tuple[Any, Any, list[Any], list[Any], dict[str, float] | None]:
    """Model, noise model, experiments, measurements (not excluded, not superseded) and the current
    estimate (``None`` while there is none) of the study behind ``key``, read through the client."""
    import igbt_client as ig

    from igbt_core.estimation.noise import NoiseModel
    from igbt_core.estimation.problem import Measurement
    from igbt_core.models.spec import ModelSpec
    from igbt_core.study.dataset import experiment_from_body

    with ig.Client(url, key) as client:
        study = client.study.get()
        spec = client.model.get().spec
        experiments = client.experiments.list().data
        records = {e.id: client.measurements.list(e.id).data for e in experiments}
        estimate = client.estimate.get()
    with argument("model"):
        model = ModelSpec.from_json(spec)
    with argument("config.noise"):
        noise = NoiseModel.from_dict(study.config["noise"]) if "noise" in study.config else NoiseModel.case_study()
    exps = []
    for e in experiments:
        if getattr(e, "withdrawals", None):  # a field of newer services
            raise CliError(f"experiments[{e.id}].withdrawals", "sample withdrawals are not exported "
                           "(they need SBML events)")
        body = {"id": e.id, "role": e.role, "initial_state": e.initial_state, "inputs": e.inputs,
                "constants": e.constants, "t_end": e.t_end, "t0": e.t0}
        with argument(f"experiments[{e.id}]"):
            exps.append(experiment_from_body(body, f"experiments[{e.id}]"))
    meas = [Measurement(eid, m.t, m.output, m.value, m.sigma) for eid, ms in records.items() for m in ms
            if not m.excluded and m.superseded_by is None]
    theta = None
    if estimate.status == "ok" and all(p.value is not None for p in estimate.parameters.values()):
        theta = {n: float(p.value) for n, p in estimate.parameters.items() if p.value is not None}
    return model, noise, exps, meas, theta


def _connection(exc: Exception) -> CliError | None:
    """The client's errors as one line naming ``url`` or ``key`` (never a traceback)."""
    import igbt_client as ig

    if isinstance(exc, ig.AuthenticationError | ig.PermissionDeniedError):
        return CliError("key", f"refused by the service ({exc.__class__.__name__})")
    if isinstance(exc, ig.APIConnectionError | ig.APIStatusError):
        return CliError("url", f"the service could not be read ({exc.__class__.__name__})")
    return None


def run_export(args: argparse.Namespace) -> int:
    if args.url is not None or args.key is not None:
        return _run_live(args)
    if args.dataset is not None:
        require_dir(args.dataset, "dataset")
    given = _parameters(args.parameters) if args.parameters else None
    config = read_json(args.config, "config") if args.config else None
    try:
        import libsbml  # noqa: F401
        import petab.v1  # noqa: F401
    except ImportError as exc:
        raise CliError("", f"the PEtab export needs the 'petab' extra (pip install 'igbt[petab]'): {exc}") from None
    from igbt_core.estimation.config import StudyConfig
    from igbt_core.estimation.noise import NoiseModel
    from igbt_core.study.dataset import case_study_dataset

    model = load_model(args.model) if args.model else None
    if config is not None:
        with argument("config"):
            study = StudyConfig.from_json(config, model=model)
        model, noise = study.model, study.noise
    else:
        from igbt_core.models.builtin import fedbatch

        model, noise = model or fedbatch(), NoiseModel.case_study()
    dataset = load_dataset_arg(args.dataset) if args.dataset is not None else case_study_dataset("noisy")
    if model.parameter_names == tuple(case_study_nominal()):  # the case study's reference θ by default
        given = case_study_nominal() | (given or {})
    return _write(args, model, list(dataset.experiments), list(dataset.measurements), noise, given)


def _run_live(args: argparse.Namespace) -> int:
    url = args.url or os.environ.get("IGBT_URL")
    key = args.key or os.environ.get("IGBT_API_KEY")
    if not url:
        raise CliError("url", "give --url (or set IGBT_URL) with --key")
    if not key:
        raise CliError("key", "give --key (or set IGBT_API_KEY) with --url")
    for other in ("dataset", "model", "config"):
        if getattr(args, other) is not None:
            raise CliError(other, "not with --url: the live study gives it")
    given = _parameters(args.parameters) if args.parameters else None
    try:
        model, noise, exps, meas, estimate = _live_study(url, key)
    except Exception as exc:
        error = _connection(exc)
        if error is None:
            raise
        raise error from None
    theta = given if given is not None else estimate
    if theta is None:
        raise CliError("parameters", "the study has no estimate yet: give --parameters FILE")
    return _write(args, model, exps, meas, noise, theta)


def _write(args: argparse.Namespace, model: Any, exps: list[Any], meas: list[Any], noise: Any,
           theta: dict[str, float] | None) -> int:
    from igbt_core.petab.export import export_study

    exported = export_study(args.out, model, exps, meas, noise, theta, noise_mode=args.noise)
    data = {
        "yaml": str(exported.yaml),
        "files": [str(p.name) for p in (exported.sbml, exported.condition_table, exported.observable_table,
                                        exported.measurement_table, exported.parameter_table)],
        "conditions": exported.condition_ids,
        "observables": exported.observable_ids,
        "input_pieces": exported.pieces,
        "nominal": exported.nominal,
        "n_measurements": exported.n_measurements,
        "noise": exported.noise,
    }
    print_result(data, args.json, _human)
    return 0


def _human(d: dict[str, Any]) -> str:
    return (f"wrote {d['yaml']} ({', '.join(d['files'])}): {len(d['conditions'])} conditions, "
            f"{d['n_measurements']} measurements, noise {d['noise']}\nnominal {json.dumps(d['nominal'])}")

"""The closed loop against a running service, as a lab's automation would drive it: only through
the Python client (``igbt_client``) over HTTP.

Round 0 creates the plant file's starting experiments and streams the plant's measurements of
them in; every later round proposes a design (``client.design.propose`` → ``wait`` → ``apply``),
lets the plant run the applied experiment with noise and streams those measurements in. After
the data of a round: wait for the estimate of that revision (``client.estimate.wait``) and its
diagnosis (``client.diagnostics.wait``), read the ranking, decide (:mod:`service.loop.decide`),
and when one effect leads decisively add it (``client.model.add_effect``) and check the improved
model's estimate and diagnosis. Every wait is bounded by ``wait_timeout`` and the whole run by
``max_seconds``; running out stops the loop with ``stopped: "timeout"`` and the field that waited.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from igbt_core.estimation.problem import Measurement
from igbt_core.models import ModelSpec
from igbt_core.simulate import Experiment

from .decide import Ranked, RoundDecision, decide, margin_of, ranked_candidates
from .plant import PlantScenario, plant_data

__all__ = ["LoopSettings", "LoopStoppedError", "LoopRun"]

MAX_ADDS_PER_ROUND = 3


@dataclass(frozen=True)
class LoopSettings:
    """``rounds``: designed experiments at most; ``margin``: the decisive ΔBIC margin; ``seed``:
    the plant's noise Generator and the designs' seeds; ``wait_timeout``: seconds per wait;
    ``max_seconds``: the whole run."""

    rounds: int
    margin: float = 10.0
    seed: int = 0
    wait_timeout: float = 900.0
    max_seconds: float = 7200.0


class LoopStoppedError(Exception):
    """The loop cannot go on: ``stopped`` (timeout | failed | design_failed), the ``field`` that
    waited or failed (``estimate``, ``diagnostics``, ``design``, ``model``…) and why."""

    def __init__(self, stopped: str, field: str, message: str) -> None:
        super().__init__(f"{field}: {message}")
        self.stopped, self.field, self.message = stopped, field, message


def _num(x: Any, digits: int = 6) -> float | None:
    return round(float(x), digits) if isinstance(x, int | float) and math.isfinite(x) else None


def _parameters(est: Any) -> dict[str, dict[str, Any]]:
    out = {}
    for name, p in est.parameters.items():
        ci = p.ci95 if isinstance(getattr(p, "ci95", None), list) else None
        out[name] = {"value": _num(p.value), "ci95": [_num(v) for v in ci] if ci else None}
    return out


def _batches(measurements: list[Measurement], n: int) -> list[list[Measurement]]:
    """Measurements in time order, cut into ``n`` (or fewer) batches of whole sampling times."""
    times = sorted({m.t for m in measurements})
    groups = [g for g in np.array_split(np.array(times), min(n, len(times))) if len(g)]
    return [[m for m in measurements if g[0] <= m.t <= g[-1]] for g in groups]


@dataclass
class _Clock:
    settings: LoopSettings
    started: float = field(default_factory=time.monotonic)

    def budget(self, what: str) -> float:
        left = self.settings.max_seconds - (time.monotonic() - self.started)
        if left <= 0:
            raise LoopStoppedError("timeout", what, f"the run exceeded --max-seconds {self.settings.max_seconds:g}")
        return min(self.settings.wait_timeout, left)

    def elapsed(self) -> float:
        return round(time.monotonic() - self.started, 1)


class LoopRun:
    """One run of the loop on ``client``'s study (see the module docstring); :meth:`run` returns
    the JSON of ``igbt loop --json``. ``produced`` and ``experiments`` keep what the plant made."""

    def __init__(self, client: Any, plant: PlantScenario, model: ModelSpec, settings: LoopSettings) -> None:
        self.client, self.plant, self.model, self.settings = client, plant, model, settings
        self.rng = np.random.default_rng(settings.seed)
        self.clock = _Clock(settings)
        self.rounds: list[dict[str, Any]] = []
        self.produced: list[Measurement] = []
        self.experiments: list[Experiment] = []
        self._next: RoundDecision | None = None

    # ------------------------------------------------------------------------------ the run
    def run(self) -> dict[str, Any]:
        import igbt_client

        stopped, decided, error = "rounds", None, None
        try:
            self._check_study()
            for r in range(self.settings.rounds + 1):
                decision = self._round(r)
                if decision == "decided":
                    stopped, decided = "decided", self.rounds[-1]["improved"][-1]["effect"]
                    break
        except LoopStoppedError as exc:
            stopped, error = exc.stopped, {"field": exc.field, "message": exc.message}
        except igbt_client.APIStatusError as exc:  # the service refused a request of the loop
            stopped = "failed"
            error = {"field": exc.field or "service", "message": f"{exc.status_code} {exc.type}: {exc.message}"}
        except igbt_client.IgbtError as exc:  # the service could not be reached
            stopped, error = "failed", {"field": "service", "message": str(exc)}
        except ValueError as exc:  # the plant cannot run an experiment (plant_measurements)
            stopped, error = "failed", {"field": "plant", "message": str(exc)}
        except KeyboardInterrupt:
            stopped, error = "interrupted", {"field": "loop", "message": "interrupted"}
        return self._result(stopped, decided, error)

    def _check_study(self) -> None:
        """The study starts from ``--model`` and has none of the starting experiments yet."""
        current = ModelSpec.from_json(self.client.model.get().spec)
        if current.content_hash() != self.model.content_hash():
            effects = ", ".join(current.effects) or "no effects"
            raise LoopStoppedError("failed", "model", f"the study's current model is {current.name!r} ({effects}), "
                                                      f"not {self.model.name!r}")
        existing = {e.id for e in self.client.experiments.list().data}
        for i, s in enumerate(self.plant.experiments):
            if s.experiment.id in existing:
                raise LoopStoppedError("failed", f"experiments[{i}].id", f"the study already has experiment "
                                                                   f"{s.experiment.id!r}")

    def _round(self, r: int) -> str:
        t0 = time.monotonic()
        timings: dict[str, float] = {}
        design, revision, posted = self._data(r, timings)
        record = self._observe(r, revision, timings)
        record.update(design=design, posted=posted)
        decision = decide(record["_ranking"], threshold=self.settings.margin, objective=self.plant.objective)
        record["improved"] = []
        self.rounds.append(record)
        outcome = "continue"
        while decision.action == "add" and len(record["improved"]) < MAX_ADDS_PER_ROUND:
            assert decision.leader is not None
            improved = self._improve(decision.leader, timings)
            record["improved"].append(improved)
            if improved["adequate"]:
                outcome = "decided"
                break
            decision = decide(improved.pop("_ranking"), threshold=self.settings.margin,
                              objective=self.plant.objective)
        for imp in record["improved"]:
            imp.pop("_ranking", None)
        record["next"] = None if outcome == "decided" else {"objective": decision.objective,
                                                            "rivals": list(decision.rivals) or None}
        self._next = decision
        record.pop("_ranking")
        record["timings"] = {k: round(v, 1) for k, v in timings.items()}
        record["seconds"] = round(time.monotonic() - t0, 1)
        return outcome

    # --------------------------------------------------------------------------- data in
    def _data(self, r: int, timings: dict[str, float]) -> tuple[dict[str, Any] | None, int, dict[str, Any]]:
        """Round 0: the starting experiments; later rounds: the designed one. Returns the design's
        record, the data revision after the last post, and what was posted."""
        if r == 0:
            revision, ids, n = 0, [], 0
            for s in self.plant.experiments:
                self.client.experiments.create(s.body)
                revision, k = self._stream(s.experiment, s.t_samples, timings)
                ids.append(s.experiment.id)
                n += k
            return None, revision, {"experiments": ids, "measurements": n}
        assert self._next is not None
        design, exp, t_samples = self._design(r, self._next, timings)
        revision, n = self._stream(exp, t_samples, timings)
        return design, revision, {"experiments": [exp.id], "measurements": n}

    def _stream(self, exp: Experiment, t_samples: dict[str, tuple[float, ...]], timings: dict[str, float]
                ) -> tuple[int, int]:
        """The plant runs ``exp``; its measurements are posted in time order, in batches."""
        t = time.monotonic()
        data = plant_data(self.plant, exp, t_samples, self.rng)
        timings["plant"] = timings.get("plant", 0.0) + time.monotonic() - t
        self.experiments.append(exp)
        self.produced += data
        revision = 0
        t = time.monotonic()
        for batch in _batches(data, self.plant.batches):
            body = [{"t": m.t, "output": m.output, "value": m.value} for m in batch]
            revision = self.client.measurements.add(exp.id, body).revision
        timings["post"] = timings.get("post", 0.0) + time.monotonic() - t
        return revision, len(data)

    # ------------------------------------------------------------------------ estimate, diagnosis
    def _estimate(self, revision: int, timings: dict[str, float], model_version: int | None = None) -> Any:
        import igbt_client

        t = time.monotonic()
        try:
            est = self.client.estimate.wait(revision, timeout=self.clock.budget("estimate"))
        except igbt_client.WaitTimeoutError as exc:
            raise LoopStoppedError("timeout", "estimate", str(exc)) from None
        timings["estimate"] = timings.get("estimate", 0.0) + time.monotonic() - t
        if est.status != "ok" or (model_version is not None and est.model_version != model_version):
            raise LoopStoppedError("failed", "estimate", f"the estimate of revision {est.revision} (model version "
                                                    f"{est.model_version}) is {est.status}: {est.error or ''}")
        return est

    def _diagnosis(self, est: Any, timings: dict[str, float]) -> Any:
        import igbt_client

        t = time.monotonic()
        while True:
            try:
                d = self.client.diagnostics.wait(self.clock.budget("diagnostics"), model_version=est.model_version)
            except igbt_client.WaitTimeoutError as exc:
                raise LoopStoppedError("timeout", "diagnostics", str(exc)) from None
            if d.status != "ok":
                raise LoopStoppedError("failed", "diagnostics", f"the diagnosis of revision {d.revision} is "
                                                           f"{d.status}: {d.error or ''}")
            if d.revision is not None and d.revision >= est.revision:
                break
            time.sleep(0.5)  # a diagnosis of an older estimate: the one of ours follows
        timings["diagnosis"] = timings.get("diagnosis", 0.0) + time.monotonic() - t
        return d

    def _observe(self, r: int, revision: int, timings: dict[str, float]) -> dict[str, Any]:
        est = self._estimate(revision, timings)
        d = self._diagnosis(est, timings)
        return {"round": r, **self._state(est, d)}

    def _state(self, est: Any, d: Any) -> dict[str, Any]:
        ranking = ranked_candidates(d.candidates)
        margin = margin_of(ranking)
        return {
            "model_version": est.model_version, "revision": est.revision,
            "ranking": [c.to_json() for c in ranking],
            "leader": ranking[0].label if ranking else None,
            "margin": _num(margin, 3) if margin is not None else None,
            "adequate": d.adequate, "verdict": d.verdict,
            "parameters": _parameters(est), "nrmse": _num(est.nrmse_total), "objective": _num(est.objective),
            "n_measurements": est.n_measurements, "_ranking": ranking,
        }

    # --------------------------------------------------------------------------- improve, design
    def _improve(self, leader: Ranked, timings: dict[str, float]) -> dict[str, Any]:
        """Add the decisive leader (a new model version) and read its estimate and diagnosis."""
        import igbt_client

        t0 = time.monotonic()
        try:
            change = self.client.model.add_effect(leader.effect, leader.target)
        except igbt_client.APIStatusError as exc:
            raise LoopStoppedError("failed", exc.field or "model", exc.message) from None
        own: dict[str, float] = {}
        est = self._estimate(change.data_revision, own, model_version=change.version)
        d = self._diagnosis(est, own)
        state = self._state(est, d)
        timings["improve"] = timings.get("improve", 0.0) + time.monotonic() - t0
        return {"effect": leader.label, **state, "timings": {k: round(v, 1) for k, v in own.items()},
                "seconds": round(time.monotonic() - t0, 1)}

    def _design(self, r: int, decision: RoundDecision, timings: dict[str, float]
                ) -> tuple[dict[str, Any], Experiment, dict[str, tuple[float, ...]]]:
        """Propose, wait, apply; returns the design's record, the applied experiment and its samples."""
        import igbt_client

        from igbt_core.study.dataset import experiment_from_body

        t0 = time.monotonic()
        opts = dict(self.plant.design)
        criterion = str(opts.pop("criterion", "D"))
        if decision.objective == "discrimination":
            opts["rivals"] = list(decision.rivals)
        seed = int(np.random.SeedSequence([self.settings.seed, r]).generate_state(1)[0] % (2**31 - 1))
        taken = {e.id for e in self.experiments}
        exp_id = next(f"loop_{r}{s}" for s in ("", "a", "b", "c", "d") if f"loop_{r}{s}" not in taken)
        try:
            proposed = self.client.design.propose(str(decision.objective), criterion, seed=seed, id=exp_id, **opts)
            done = self.client.design.wait(proposed.id, timeout=self.clock.budget("design"))
        except igbt_client.WaitTimeoutError as exc:
            raise LoopStoppedError("timeout", "design", str(exc)) from None
        except igbt_client.APIStatusError as exc:
            where = f"design.{exc.field}" if exc.field else "design"
            raise LoopStoppedError("design_failed", where, exc.message) from None
        if done.status != "done" or not done.result:
            err = done.error or {}
            raise LoopStoppedError("design_failed", f"design.{err.get('field')}" if err.get("field") else "design",
                              str(err.get("message") or done.status))
        applied = self.client.design.apply(done.id)
        body = dict(done.result["design"])
        t_samples = {o: tuple(float(t) for t in ts) for o, ts in body.pop("t_samples").items()}
        exp = experiment_from_body(body, "design").with_t_out(())
        assert applied.applied_to == exp.id, (applied.applied_to, exp.id)
        timings["design"] = time.monotonic() - t0
        res = done.result
        record = {
            "id": done.id, "objective": decision.objective, "criterion": res.get("criterion"),
            "rivals": list(decision.rivals) or None, "experiment": exp.id, "gain": _num(res.get("gain")),
            "separation_sigma": _num(res.get("separation_sigma")),
            "robust_separation_sigma": _num(res.get("robust_separation_sigma")),
            "seed": done.seed, "seconds": _num(done.seconds, 1), "text": res.get("text"),
            "body": {**body, "t_samples": {o: list(ts) for o, ts in t_samples.items()}},
        }
        return record, exp, t_samples

    # ------------------------------------------------------------------------------ the answer
    def _result(self, stopped: str, decided: str | None, error: dict[str, Any] | None) -> dict[str, Any]:
        last = self.rounds[-1] if self.rounds else None
        final = (last["improved"][-1] if last and last["improved"] else last) or {}
        out: dict[str, Any] = {
            "plant": self.plant.summary(), "model": self.model.name, "seed": self.settings.seed,
            "margin_threshold": self.settings.margin, "rounds": self.rounds, "stopped": stopped,
            "decided": decided, "verdict": final.get("verdict"), "adequate": final.get("adequate"),
            "final_model_version": final.get("model_version"),
            "designed_experiments": sum(1 for r in self.rounds if r.get("design")),
            "seconds": self.clock.elapsed(),
        }
        if error is not None:
            out["error"] = error
        out["text"] = _text(out, self.plant)
        return out


def _text(out: dict[str, Any], plant: PlantScenario) -> str:
    n = out["designed_experiments"]
    hidden = ", ".join(plant.hidden) or "none"
    if out["stopped"] == "decided":
        right = "the hidden effect" if out["decided"] in plant.hidden else f"NOT the hidden effect ({hidden})"
        return (f"Decided after {n} designed experiment(s): {out['decided']} ({right}) led by ΔBIC "
                f"{out['rounds'][-1]['margin']:.1f} and the model with it is adequate.")
    if out["stopped"] == "rounds":
        return (f"Not decided within {n} designed experiment(s) (hidden: {hidden}); last leader "
                f"{out['rounds'][-1]['leader'] if out['rounds'] else None}.")
    err = out.get("error") or {}
    return f"Stopped ({out['stopped']}) at {err.get('field')}: {err.get('message')}"

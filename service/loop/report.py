"""The readable per-round table of ``igbt loop`` (without ``--json``)."""

from __future__ import annotations

from typing import Any

__all__ = ["human"]


def _f(x: Any, fmt: str = ".3g") -> str:
    return "—" if x is None else format(x, fmt)


def _top(ranking: list[dict[str, Any]], k: int = 3) -> str:
    return ", ".join(f"{c['label']} {_f(c['delta_bic'], '+.1f')}" for c in ranking[:k]) or "no candidate"


def _design(d: dict[str, Any] | None) -> str:
    if not d:
        return "—"
    what = " vs ".join(d["rivals"]) if d.get("rivals") else d.get("criterion") or ""
    return (f"{d['objective']} ({what}) → {d['experiment']}, gain {_f(d.get('gain'))}, seed {d['seed']}, "
            f"{_f(d.get('seconds'), '.0f')} s")


def _round_lines(r: dict[str, Any]) -> list[str]:
    data = ", ".join(r["posted"]["experiments"])
    lines = [
        f"round {r['round']}: data {data} ({r['posted']['measurements']} measurements) · design {_design(r['design'])}",
        f"  model v{r['model_version']} (revision {r['revision']}): NRMSE {_f(r['nrmse'])}, "
        f"adequate {'yes' if r['adequate'] else 'no'}, verdict {r['verdict']}",
        f"  ranking (ΔBIC): {_top(r['ranking'])} · leader {r['leader']} by margin {_f(r['margin'], '.1f')}",
    ]
    for imp in r.get("improved") or []:
        lines.append(f"  + {imp['effect']} → model v{imp['model_version']}: NRMSE {_f(imp['nrmse'])}, adequate "
                     f"{'yes' if imp['adequate'] else 'no'}, verdict {imp['verdict']}")
    params = r["improved"][-1]["parameters"] if r.get("improved") else r["parameters"]
    lines.append("  parameters: " + ", ".join(
        f"{n} {_f(p['value'])} [{_f((p['ci95'] or [None])[0])}, {_f((p['ci95'] or [None, None])[1])}]"
        for n, p in params.items()))
    lines.append(f"  {r['seconds']:.0f} s (" + ", ".join(f"{k} {v:.0f}" for k, v in r["timings"].items()) + ")")
    return lines


def human(result: dict[str, Any]) -> str:
    """Per round: the data, the design used, the model version, NRMSE, adequacy, the top of the
    ranking and the margin, parameters with 95 % CIs, seconds; then how the loop stopped."""
    plant = result["plant"]
    lines = [f"igbt loop: plant {plant['name']!r} (hidden {', '.join(plant['hidden']) or 'none'}), model "
             f"{result['model']}, seed {result['seed']}, margin {result['margin_threshold']:g}", ""]
    for r in result["rounds"]:
        lines += _round_lines(r) + [""]
    lines.append(f"stopped: {result['stopped']} after {result['seconds']:.0f} s — {result['text']}")
    return "\n".join(lines)

"""The study's statistics: Table IV (median and IQR per method and setting), the matched-budget
comparison, and their JSON, CSV and Markdown files (see :mod:`igbt_core.study.reproduce`)."""

from __future__ import annotations

import csv
import json
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from igbt_core.estimation.metrics import median_iqr, success_fraction
from igbt_core.study.reproduce_tasks import rounded, setting_order, setting_value

__all__ = [
    "SUCCESS_RTOLS",
    "PAPER_TABLE4",
    "values_of",
    "group_stats",
    "by_setting",
    "table4",
    "matched",
    "table4_markdown",
    "matched_rows",
    "write_json",
    "write_csv",
]

SUCCESS_RTOLS = (1e-6, 1e-4, 1e-2)
PAPER_TABLE4: dict[str, tuple[float, float, float, float]] = {  # NRMSE median, IQR, ε̄ median, IQR
    "M1": (8.9, 0.1, 1.5, 0.1),
    "M2": (8.9, 0.1, 1.5, 0.1),
    "M3": (6.6, 0.3, 1.0, 0.2),
    "M4": (7.6, 0.3, 1.2, 0.3),
    "M5": (7.5, 0.2, 1.1, 0.2),
    "M6": (7.1, 0.2, 0.8, 0.2),
}

Groups = Mapping[tuple[str, str], Sequence[Mapping[str, Any]]]


# --------------------------------------------------------------------------- files


def write_json(path: Path, data: Any) -> None:
    path.write_text(json.dumps(data, indent=1, allow_nan=False) + "\n")


def write_csv(path: Path, rows: Sequence[Mapping[str, Any]]) -> None:
    if not rows:
        path.write_text("")
        return
    with path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)


# --------------------------------------------------------------------------- statistics


def values_of(recs: Iterable[Mapping[str, Any]], field: str) -> np.ndarray:
    return np.array([np.inf if r.get(field) is None else float(r[field]) for r in recs], dtype=float)


def _stats(values: np.ndarray) -> dict[str, float | int | None]:
    v = np.asarray(values, float)
    v = v[~np.isnan(v)]
    if v.size == 0:
        return {"median": None, "iqr": None, "q25": None, "q75": None, "n": 0}
    big = np.where(np.isfinite(v), v, 1e300)
    q25, q75 = np.percentile(big, [25.0, 75.0])
    med, iqr = median_iqr(big)
    return {
        "median": rounded(med, 8) if med < 1e299 else None,
        "iqr": rounded(iqr, 8) if q75 < 1e299 else None,
        "q25": rounded(q25, 8) if q25 < 1e299 else None,
        "q75": rounded(q75, 8) if q75 < 1e299 else None,
        "n": int(v.size),
    }


def _box_stats(
    ok: Sequence[Mapping[str, Any]], x_opt: np.ndarray | None, names: Sequence[str]
) -> dict[str, Any] | None:
    """How often the tightened box contained θ^pseudo and the noisy-data optimum (BT methods only)."""
    boxed = [r for r in ok if r.get("box_log10") is not None]
    if not boxed:
        return None
    pt = np.array([r["box_contains_pseudo_true"] for r in boxed], bool)
    out: dict[str, Any] = {
        "n": len(boxed),
        "contains_pseudo_true_all": float(pt.all(axis=1).mean()),
        "contains_pseudo_true": {n: float(v) for n, v in zip(names, pt.mean(axis=0), strict=True)},
    }
    if x_opt is not None:
        lo = np.array([r["box_log10"][0] for r in boxed], float)
        hi = np.array([r["box_log10"][1] for r in boxed], float)
        inside = (lo <= x_opt + 1e-6) & (x_opt - 1e-6 <= hi)
        out["contains_noisy_optimum_all"] = float(inside.all(axis=1).mean())
        out["contains_noisy_optimum"] = {n: float(v) for n, v in zip(names, inside.mean(axis=0), strict=True)}
        out["median_log10_width"] = {n: float(v) for n, v in zip(names, np.median(hi - lo, axis=0), strict=True)}
    return out


def group_stats(
    recs: Sequence[Mapping[str, Any]], phi_star: float, names: Sequence[str], x_opt: np.ndarray | None = None
) -> dict[str, Any]:
    ok = [r for r in recs if "error" not in r]
    phi = values_of(ok, "objective")
    gap = (phi - phi_star) / abs(phi_star)
    eps = np.array([[np.inf if v is None else v for v in r["eps"]] for r in ok], float).reshape(len(ok), len(names))
    out: dict[str, Any] = {
        "n_runs": len(recs),
        "n_errors": len(recs) - len(ok),
        "nrmse_total": _stats(values_of(ok, "nrmse_total")),
        "eps_bar": _stats(values_of(ok, "eps_bar")),
        "eps_identifiable": _stats(values_of(ok, "eps_identifiable")),
        "n_eval": _stats(values_of(ok, "n_eval")),
        "nrmse_fit": _stats(values_of(ok, "nrmse_fit")),
        "nrmse_cv": _stats(values_of(ok, "nrmse_cv")),
        "objective": _stats(phi),
        "gap": _stats(gap),
        "success": {f"{t:g}": success_fraction(phi, phi_star, t) if ok else None for t in SUCCESS_RTOLS},
        "seconds": _stats(values_of(ok, "seconds")),
        "sensitivity_sims": _stats(values_of(ok, "sensitivity_sims")),
        "eps_per_parameter": {n: _stats(eps[:, j]) for j, n in enumerate(names)},
        "box": _box_stats(ok, x_opt, names),
    }
    return out


def by_setting(records: Iterable[Mapping[str, Any]]) -> dict[tuple[str, str], list[Mapping[str, Any]]]:
    out: dict[tuple[str, str], list[Mapping[str, Any]]] = {}
    for r in records:
        out.setdefault((r["method"], r["setting"]), []).append(r)
    for v in out.values():
        v.sort(key=lambda r: r["seed"])
    return out




def _fmt(st: Mapping[str, Any], spec: str = ".3g") -> str:
    """``median [IQR]`` with the format ``spec`` for both."""
    if st["median"] is None:
        return "–"
    iqr = "–" if st["iqr"] is None else format(st["iqr"], spec)
    return f"{format(st['median'], spec)} [{iqr}]"


def table4_markdown(table4: Mapping[str, Mapping[str, Any]], subset_names: Sequence[str]) -> str:
    lines = [
        "| Method | setting | NRMSE_total (this) | NRMSE_total (paper) | ε̄ (this) | ε̄ (paper) | "
        f"ε̄ identifiable ({', '.join(subset_names)}) | N_eval | success (gap ≤ 1e-4) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for m, st in table4.items():
        p = PAPER_TABLE4.get(m)
        paper_n = f"{p[0]:g} [{p[1]:g}]" if p else "–"
        paper_e = f"{p[2]:g} [{p[3]:g}]" if p else "–"
        lines.append(
            f"| {m} | {st['setting']} | {_fmt(st['nrmse_total'], '.4f')} | {paper_n} | {_fmt(st['eps_bar'])} | "
            f"{paper_e} | {_fmt(st['eps_identifiable'], '.4f')} | {_fmt(st['n_eval'], '.0f')} | "
            f"{st['success']['0.0001']:.2f} |"
        )
    lines += [
        "",
        "All grid settings (median [IQR] over runs):",
        "",
        "| Method | setting | NRMSE_total | ε̄ | ε̄ identifiable | N_eval | Φ | success 1e-4 | "
        "box ∋ θ^pseudo | box ∋ noisy optimum |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for m, st in table4.items():
        for s, g in st["grid"].items():
            box = g.get("box") or {}
            b1 = f"{box['contains_pseudo_true_all']:.2f}" if box else "–"
            b2 = f"{box['contains_noisy_optimum_all']:.2f}" if "contains_noisy_optimum_all" in box else "–"
            lines.append(
                f"| {m} | {s} | {_fmt(g['nrmse_total'], '.4f')} | {_fmt(g['eps_bar'])} | "
                f"{_fmt(g['eps_identifiable'], '.4f')} | {_fmt(g['n_eval'], '.0f')} | {_fmt(g['objective'], '.3f')} | "
                f"{g['success']['0.0001']:.2f} | {b1} | {b2} |"
            )
    return "\n".join(lines) + "\n"




# --------------------------------------------------------------------------- Table IV and matched budgets


def table4(
    groups: Groups,
    methods: Sequence[str],
    heads: Mapping[str, str],
    phi_star: float,
    names: Sequence[str],
    x_opt: np.ndarray,
) -> dict[str, Any]:
    """Per method: the headline setting's statistics and those of every grid setting (``grid``)."""
    out: dict[str, Any] = {}
    for m in methods:
        grid_part = {
            s: group_stats(recs, phi_star, names, x_opt)
            for (mm, s), recs in sorted(groups.items(), key=lambda kv: setting_order(kv[0][1]))
            if mm == m and not s.startswith("budget=")
        }
        head = grid_part.get(heads[m]) or group_stats(groups.get((m, heads[m]), []), phi_star, names, x_opt)
        out[m] = {"setting": heads[m], **head, "grid": grid_part}
    return out


def matched(
    groups: Groups, methods: Sequence[str], phi_star: float, names: Sequence[str], x_opt: np.ndarray
) -> dict[str, Any]:
    """Per method with budget runs: statistics per budget (keys ``"150"``, …), budgets ascending."""
    per_method = {
        m: {
            s.removeprefix("budget="): group_stats(recs, phi_star, names, x_opt)
            for (mm, s), recs in sorted(groups.items(), key=lambda kv: setting_value(kv[0][1], "budget") or 0)
            if mm == m and s.startswith("budget=")
        }
        for m in methods
    }
    return {m: v for m, v in per_method.items() if v}


def matched_rows(matched_stats: Mapping[str, Mapping[str, Any]]) -> list[dict[str, Any]]:
    """The rows of ``matched.csv``."""
    return [
        {
            "method": m,
            "budget": int(b),
            "n_eval_median": st["n_eval"]["median"],
            "nrmse_total_median": st["nrmse_total"]["median"],
            "nrmse_total_iqr": st["nrmse_total"]["iqr"],
            "eps_bar_median": st["eps_bar"]["median"],
            "eps_identifiable_median": st["eps_identifiable"]["median"],
            "eps_identifiable_iqr": st["eps_identifiable"]["iqr"],
            "gap_median": st["gap"]["median"],
            **{f"success_{k}": v for k, v in st["success"].items()},
        }
        for m, per in matched_stats.items()
        for b, st in per.items()
    ]

"""The study's figures: Figs 1–4 of the paper and the matched-budget figure, each as PNG with its
data beside it (JSON/CSV; see :mod:`igbt_core.study.reproduce`)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from igbt_core.estimation.problem import Problem
from igbt_core.estimation.screening import screen, tighten
from igbt_core.estimation.tightening import joint_elites, output_elites
from igbt_core.study.pseudo_true import Predictor
from igbt_core.study.reproduce_tables import values_of, write_csv, write_json
from igbt_core.study.reproduce_tasks import HISTORY_GRID, rounded, setting_value

__all__ = ["COLORS", "PRIMARY_RTOL", "fig1", "fig2", "fig3", "fig4", "fig_matched"]

PRIMARY_RTOL = 1e-4
BT_METHODS = ("M3", "M4", "M5", "M6")


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


COLORS = {"M1": "#9467bd", "M2": "#000000", "M3": "#e69f00", "M4": "#d55e00", "M5": "#56b4e9", "M6": "#0072b2"}


def fig1(out: Path, problem: Problem, m_id: np.ndarray, theta_ref: np.ndarray, x_opt: np.ndarray, seed: int) -> None:
    """Stage-1 screening at N_sim = 300, n_best = 10 (paper Fig. 1)."""
    plt = _plt()
    rng = np.random.default_rng(seed)
    cache, ranking = screen(problem, 300, rng)
    lo, hi = problem.log10_bounds()
    u = (np.log10(cache.samples) - lo) / (hi - lo)
    je = joint_elites(ranking.phi, 10, ranking.feasible)
    oe = output_elites(ranking.phi_out, 10, ranking.feasible)
    names = problem.parameter_names
    pools = [sorted({int(i) for ell, e in enumerate(oe) if m_id[ell, j] for i in e}) for j in range(len(names))]
    boxes = {
        mode: tighten(
            cache.samples,
            ranking,
            mode=mode,
            n_best=10,
            m_id=m_id,
            prior_lower=problem.prior_lower,
            prior_upper=problem.prior_upper,
            output_names=problem.output_names,
        )
        for mode in ("joint", "ig")
    }
    u_ref = (np.log10(theta_ref) - lo) / (hi - lo)
    u_opt = (np.asarray(x_opt) - lo) / (hi - lo)
    data = {
        "n_sim": 300,
        "n_best": 10,
        "seed": seed,
        "parameter_names": list(names),
        "normalisation": "u = (log10 theta - log10 LB) / (log10 UB - log10 LB)",
        "samples_u": [[rounded(v, 5) for v in row] for row in u],
        "feasible": [bool(f) for f in ranking.feasible],
        "joint_elites": [int(i) for i in je],
        "output_elites": {o: [int(i) for i in e] for o, e in zip(problem.output_names, oe, strict=True)},
        "ig_pools": {n: p for n, p in zip(names, pools, strict=True)},
        "pseudo_true_u": [rounded(v) for v in u_ref],
        "noisy_optimum_u": [rounded(v) for v in u_opt],
        "boxes_u": {
            m: [
                [rounded(v) for v in (np.log10(b.lower) - lo) / (hi - lo)],
                [rounded(v) for v in (np.log10(b.upper) - lo) / (hi - lo)],
            ]
            for m, b in boxes.items()
        },
    }
    write_json(out / "fig1.json", data)
    fig, axes = plt.subplots(2, 4, figsize=(12, 5.2), sharex=True)
    bins = np.linspace(0, 1, 21)
    for j, ax in enumerate(axes.ravel()):
        feas = ranking.feasible
        ax.hist(u[feas, j], bins=bins, density=True, color="0.75", label="LHS samples")
        ax.hist(u[je, j], bins=bins, density=True, color="#f0c000", alpha=0.75, label="joint elites (M3–M4)")
        if pools[j]:
            ax.hist(u[pools[j], j], bins=bins, density=True, color="#3070d0", alpha=0.6, label="IG elites (M5–M6)")
        ax.axvline(u_ref[j], color="red", lw=2, label="pseudo-true")
        ax.axvline(u_opt[j], color="k", lw=1, ls="--", label="noisy-data optimum")
        top = ax.get_ylim()[1]
        for k, (m, col) in enumerate((("joint", "#f0c000"), ("ig", "#3070d0"))):
            b = boxes[m]
            a0, a1 = (np.log10(b.lower[j]) - lo[j]) / (hi[j] - lo[j]), (np.log10(b.upper[j]) - lo[j]) / (hi[j] - lo[j])
            ax.plot([a0, a1], [top * (1.04 + 0.05 * k)] * 2, color=col, lw=3, solid_capstyle="butt")
        ax.set_ylim(0, top * 1.14)
        ax.set_title(names[j] + ("" if pools[j] else " (IG: prior kept)"), fontsize=9)
        ax.set_yticks([])
    for ax in axes[1]:
        ax.set_xlabel("normalised log10 θ")
    axes[0, 0].legend(fontsize=6, loc="upper left")
    fig.suptitle(
        "Stage-1 screening, N_sim = 300, n_best = 10 (bars on top: tightened intervals joint / IG)", fontsize=10
    )
    fig.tight_layout()
    fig.savefig(out / "fig1.png", dpi=100)
    plt.close(fig)


def _curve_stats(recs: Sequence[Mapping[str, Any]]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    h = np.array([[np.inf if v is None else v for v in r["history"]] for r in recs if "error" not in r], float)
    if h.size == 0:
        nan = np.full(len(HISTORY_GRID), np.nan)
        return nan, nan, nan
    h = np.where(np.isfinite(h), h, 1e300)
    q25, q50, q75 = np.percentile(h, [25, 50, 75], axis=0)
    return tuple(np.where(q < 1e299, q, np.nan) for q in (q25, q50, q75))  # type: ignore[return-value]


def fig2(
    out: Path,
    groups: Mapping[tuple[str, str], Sequence[Mapping[str, Any]]],
    heads: Mapping[str, str],
    grid_stats: Mapping[str, Mapping[str, Any]],
    phi_star: float,
) -> None:
    """Convergence over N_eval (paper Fig. 2): best Φ and gap vs N_eval, and NRMSE vs N_eval per setting."""
    plt = _plt()
    curves: dict[str, Any] = {}
    fig, axes = plt.subplots(1, 3, figsize=(14, 4.2))
    grid = np.asarray(HISTORY_GRID)
    for m, s in heads.items():
        recs = groups.get((m, s), [])
        if not recs:
            continue
        q25, q50, q75 = _curve_stats(recs)
        n_fin = np.median(values_of(recs, "n_eval"))
        keep = grid <= max(n_fin, grid[0])
        curves[m] = {
            "setting": s,
            "n_eval": grid.tolist(),
            "q25": [rounded(v, 8) for v in q25],
            "median": [rounded(v, 8) for v in q50],
            "q75": [rounded(v, 8) for v in q75],
            "median_final_n_eval": n_fin,
        }
        col = COLORS.get(m)
        axes[0].plot(grid[keep], q50[keep], color=col, label=f"{m} ({s})")
        axes[0].fill_between(grid[keep], q25[keep], q75[keep], color=col, alpha=0.2)
        g50 = np.maximum((q50 - phi_star) / phi_star, 1e-9)
        g25, g75 = (np.maximum((q - phi_star) / phi_star, 1e-9) for q in (q25, q75))
        axes[1].plot(grid[keep], g50[keep], color=col, label=m)
        axes[1].fill_between(grid[keep], g25[keep], g75[keep], color=col, alpha=0.2)
        # the final result (after the last history grid point, e.g. the GA's closing local run)
        phi_fin = float(np.median(values_of(recs, "objective")))
        axes[0].plot([n_fin], [phi_fin], marker="o", color=col, ms=5)
        axes[1].plot([n_fin], [max((phi_fin - phi_star) / phi_star, 1e-9)], marker="o", color=col, ms=5)
        curves[m]["median_final_objective"] = phi_fin
    rows = []
    for m, per in grid_stats.items():
        xs, ys, es = [], [], []
        for s, st in per.items():
            if st["n_eval"]["median"] is None or st["nrmse_total"]["median"] is None:
                continue
            xs.append(st["n_eval"]["median"])
            ys.append(st["nrmse_total"]["median"])
            es.append(st["nrmse_total"]["iqr"] or 0.0)
            rows.append(
                {
                    "method": m,
                    "setting": s,
                    "n_eval_median": xs[-1],
                    "nrmse_total_median": ys[-1],
                    "nrmse_total_iqr": es[-1],
                    "eps_bar_median": st["eps_bar"]["median"],
                    "gap_median": st["gap"]["median"],
                    "success_1e-4": st["success"]["0.0001"],
                }
            )
        if xs:
            order = np.argsort(xs)
            axes[2].errorbar(
                np.array(xs)[order],
                np.array(ys)[order],
                yerr=np.array(es)[order] / 2,
                marker="o",
                color=COLORS.get(m),
                label=m,
                capsize=2,
            )
    axes[0].set(
        xscale="log",
        yscale="log",
        xlabel="N_eval",
        ylabel="best Φ_PI so far",
        title="convergence, headline settings (median, IQR)",
    )
    axes[1].set(
        xscale="log",
        yscale="log",
        xlabel="N_eval",
        ylabel="(Φ_best − Φ*)/Φ*  (floor 1e-9)",
        title="relative gap to the global optimum",
    )
    axes[2].set(
        xscale="log", xlabel="median N_eval", ylabel="NRMSE_total (median, bar = IQR)", title="all grid settings"
    )
    from matplotlib.ticker import NullFormatter

    axes[2].xaxis.set_minor_formatter(NullFormatter())
    for ax in axes:
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
    fig.text(0.01, 0.01, "dots: median final result (N_eval, Φ)", fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "fig2.png", dpi=100)
    plt.close(fig)
    write_json(out / "fig2.json", {"phi_star": phi_star, "curves": curves, "settings": rows})
    write_csv(out / "fig2.csv", rows)


def fig3(out: Path, grid_stats: Mapping[str, Mapping[str, Any]], head_stats: Mapping[str, Mapping[str, Any]]) -> None:
    """NRMSE_total, ε̄ and ε̄ (identifiable subset) vs N_sim for M3–M6 (paper Fig. 3)."""
    plt = _plt()
    fields = (("nrmse_total", "NRMSE_total"), ("eps_bar", "ε̄ (all 8)"), ("eps_identifiable", "ε̄ (identifiable subset)"))
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.9))
    rows = []
    for m in BT_METHODS:
        per = grid_stats.get(m, {})
        pts = sorted((v, s) for s in per if (v := setting_value(s, "n_sim")) is not None)
        if not pts:
            continue
        ns = np.array([p[0] for p in pts])
        for ax, (f, _) in zip(axes, fields, strict=True):
            st = [per[s][f] for _, s in pts]
            med = np.array([np.nan if x["median"] is None else x["median"] for x in st])
            q25 = np.array([np.nan if x["q25"] is None else x["q25"] for x in st])
            q75 = np.array([np.nan if x["q75"] is None else x["q75"] for x in st])
            ax.plot(ns, med, marker="o", color=COLORS[m], label=m)
            ax.fill_between(ns, q25, q75, color=COLORS[m], alpha=0.15)
        for n, s in pts:
            rows.append(
                {
                    "method": m,
                    "n_sim": n,
                    **{f"{f}_{k}": per[s][f][k] for f, _ in fields for k in ("median", "q25", "q75")},
                }
            )
    for ax, (f, lab) in zip(axes, fields, strict=True):
        for m in ("M1", "M2"):
            if m in head_stats and head_stats[m][f]["median"] is not None:
                ax.axhline(
                    head_stats[m][f]["median"],
                    color=COLORS[m],
                    ls=":" if m == "M1" else "--",
                    lw=1,
                    label=f"{m} (headline)",
                )
        ax.set(xlabel="N_sim", ylabel=lab)
        _log_ticks(ax, sorted({int(r["n_sim"]) for r in rows}) or [100, 1000])
        if f != "nrmse_total":
            ax.set_yscale("log")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.suptitle("Effect of the screening budget N_sim (median, IQR band)", fontsize=10)
    fig.tight_layout()
    fig.savefig(out / "fig3.png", dpi=100)
    plt.close(fig)
    write_json(out / "fig3.json", rows)
    write_csv(out / "fig3.csv", rows)


def _median_run(recs: Sequence[Mapping[str, Any]]) -> Mapping[str, Any] | None:
    ok = [r for r in recs if "error" not in r and r.get("nrmse_total") is not None]
    if not ok:
        return None
    med = float(np.median([r["nrmse_total"] for r in ok]))
    return min(ok, key=lambda r: (abs(r["nrmse_total"] - med), r["seed"]))


def fig4(
    out: Path,
    groups: Mapping[tuple[str, str], Sequence[Mapping[str, Any]]],
    heads: Mapping[str, str],
    predictor: Predictor,
    theta_ref: np.ndarray,
) -> None:
    """c_X of the median runs (by NRMSE_total) of M2 and M6 in AV1, AV2, CV (paper Fig. 4)."""
    plt = _plt()
    pick = [m for m in ("M2", "M6") if (m, heads.get(m, "")) in groups] or list(heads)[:2]
    lines: dict[str, Any] = {}
    for m in pick:
        r = _median_run(groups.get((m, heads[m]), []))
        if r is not None:
            theta = 10.0 ** np.array(r["log10_theta"], float)
            lines[m] = {
                "setting": heads[m],
                "seed": r["seed"],
                "nrmse_total": r["nrmse_total"],
                "parameters": [float(v) for v in theta],
                "trajectories": predictor.dense(theta),
            }
    lines["pseudo-true"] = {"parameters": [float(v) for v in theta_ref], "trajectories": predictor.dense(theta_ref)}
    exps = [e.id for e in predictor.experiments]
    fig, axes = plt.subplots(1, len(exps), figsize=(13, 3.8))
    rows = []
    for ax, e in zip(axes, exps, strict=True):
        t = [float(v) for v in predictor.experiments[exps.index(e)].t_out]
        ym = predictor.measured[e]["c_X"]
        ax.plot(t, ym, "o", ms=4, color="k", mfc="none", label="noisy measurements")
        for name, d in lines.items():
            tr = d["trajectories"][e]
            style = {
                "M2": dict(color="#444444", ls="--", lw=1.0),
                "M6": dict(color="#0072b2", ls="--", lw=2.5),
                "pseudo-true": dict(color="red", ls="-", lw=0.8, alpha=0.7),
            }.get(name, dict(ls="--"))
            lab = name if name == "pseudo-true" else f"{name} median run (seed {d['seed']})"
            ax.plot(tr["t"], tr["c_X"], label=lab, **style)
        for k, tk in enumerate(t):
            rows.append({"experiment": e, "t": tk, "c_X_noisy": float(ym[k])})
        ax.set(title=e, xlabel="t [h]", ylabel="c_X [g/L]")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "fig4.png", dpi=100)
    plt.close(fig)
    write_json(
        out / "fig4.json",
        {"measured_c_X": {e: [float(v) for v in predictor.measured[e]["c_X"]] for e in exps}, "lines": lines},
    )
    write_csv(out / "fig4.csv", rows)


def _log_ticks(ax: Any, values: Sequence[int]) -> None:
    from matplotlib.ticker import NullFormatter

    ax.set_xscale("log")
    ax.set_xticks(list(values))
    ax.set_xticklabels([str(v) for v in values], fontsize=7)
    ax.xaxis.set_minor_formatter(NullFormatter())


def fig_matched(out: Path, matched: Mapping[str, Mapping[str, Any]]) -> None:
    """Matched total N_eval: NRMSE_total, ε̄, ε̄ (identifiable), gap and success fractions vs budget."""
    plt = _plt()
    fig, axes = plt.subplots(2, 3, figsize=(14, 7))
    spec = (
        ("nrmse_total", "NRMSE_total"),
        ("eps_bar", "ε̄ (all 8)"),
        ("eps_identifiable", "ε̄ (identifiable subset)"),
        ("gap", "(Φ − Φ*)/Φ*  (floor 1e-9)"),
    )
    flat = axes.ravel()
    budgets: set[int] = set()
    for m, per in matched.items():
        pts = sorted((int(b), st) for b, st in per.items())
        if not pts:
            continue
        bs = np.array([p[0] for p in pts])
        budgets |= set(bs.tolist())
        for ax, (f, _) in zip(flat[:4], spec, strict=True):
            med = np.array([np.nan if p[1][f]["median"] is None else p[1][f]["median"] for p in pts], float)
            q25 = np.array([np.nan if p[1][f]["q25"] is None else p[1][f]["q25"] for p in pts], float)
            q75 = np.array([np.nan if p[1][f]["q75"] is None else p[1][f]["q75"] for p in pts], float)
            if f == "gap":
                med, q25, q75 = (np.maximum(v, 1e-9) for v in (med, q25, q75))
            ls = ":" if m == "M1" else "-"
            ax.plot(bs, med, marker="o", ms=4, ls=ls, color=COLORS.get(m), label=m)
            ax.fill_between(bs, q25, q75, color=COLORS.get(m), alpha=0.12)
        for ax, tol in ((flat[4], f"{PRIMARY_RTOL:g}"), (flat[5], "0.01")):
            ls = ":" if m == "M1" else "-"
            ax.plot(bs, [p[1]["success"][tol] for p in pts], marker="o", ms=4, ls=ls, color=COLORS.get(m), label=m)
    for ax, (f, lab) in zip(flat[:4], spec, strict=True):
        ax.set(ylabel=lab)
        if f != "nrmse_total":
            ax.set_yscale("log")
    flat[4].set(ylabel=f"fraction with gap ≤ {PRIMARY_RTOL:g}", ylim=(-0.03, 1.03))
    flat[5].set(ylabel="fraction with gap ≤ 0.01", ylim=(-0.03, 1.03))
    for ax in flat:
        _log_ticks(ax, sorted(budgets))
        ax.set_xlabel("total N_eval budget")
        ax.grid(alpha=0.3)
    flat[0].legend(fontsize=7)
    fig.suptitle("Matched total N_eval (median, IQR band); M1 dotted", fontsize=10)
    fig.tight_layout()
    fig.savefig(out / "fig_matched.png", dpi=100)
    plt.close(fig)

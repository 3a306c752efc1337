"""Figures of the tolerance studies: Monte Carlo histograms of RMSE and MAXE with the spec, the most
influential parameter against the RMSE, and the sensitivity indices as a ranked bar chart (all in um, ranked)."""
from __future__ import annotations

import numpy as np

from twin.studies.result import ExperimentResult
from twin.viz.plots import new_figure


def draw_study(result: ExperimentResult) -> dict:
    """{file stem: Figure} of a monte-carlo or sensitivity result."""
    if result.name == "monte-carlo":
        return {"monte_carlo": _monte_carlo(result.data)}
    return {} if result.data["indices"] is None else {"sensitivity": _sensitivity(result.data)}


def _monte_carlo(d: dict):
    names = d["trajectories"]
    fig = new_figure(figsize=(13, 3.6 * len(names)))
    axes = fig.subplots(len(names), 3, squeeze=False)
    for row, name in zip(axes, names):
        ok = [u for u in d["units"] if "rmse_m" in u["results"][name]]
        rmse = np.array([u["results"][name]["rmse_m"] for u in ok]) * 1e6
        maxe = np.array([u["results"][name]["maxe_m"] for u in ok]) * 1e6
        for ax, values, label, spec in ((row[0], rmse, "RMSE", d["spec"]["rmse_m"]),
                                        (row[1], maxe, "MAXE", d["spec"]["maxe_m"])):
            ax.hist(values, bins=max(5, min(40, len(values) // 5)), color="tab:blue", alpha=0.8)
            if spec:
                ax.axvline(spec * 1e6, color="tab:red", label=f"spec {spec * 1e6:g} um")
                ax.legend()
            ax.set(xlabel=f"{label} (um)", ylabel="stages", title=f"{name}: {label}, {len(values)} stages")
            ax.grid(alpha=0.3)
        top = d["influence"][name][0]["parameter"] if d["influence"][name] else None
        ax = row[2]
        if top is not None:
            x = np.array([u["parameters"][top] for u in ok])
            ax.scatter(x, rmse, s=8, alpha=0.6)
            rho = d["influence"][name][0]["spearman_rho_deviation"]
            nominal = next(t["nominal"] for t in d["tolerances"] if t["name"] == top)
            ax.axvline(nominal, color="grey", lw=0.8, label="nominal (the controller's model)")
            ax.legend()
            ax.set(xlabel=top, ylabel="RMSE (um)", title=f"most influential: Spearman rho of |deviation| {rho:+.2f}")
        ax.grid(alpha=0.3)
    fig.suptitle(f"Monte Carlo: {d['runs']} stages ({d['sampler']}, seed {d['seed']}), yield "
                 f"{100 * d['yield']:.1f} %, {len(d['failed_runs'])} failed runs")
    return fig


def _sensitivity(d: dict):
    rows = d["indices"][::-1]  # the most influential at the top
    names = [r["parameter"] for r in rows]
    fig = new_figure(figsize=(9, 0.45 * len(rows) + 1.8))
    ax = fig.subplots()
    y = np.arange(len(rows))
    if d["method"] == "sobol":
        ax.barh(y + 0.2, [r["ST"] for r in rows], 0.4, xerr=[r["ST_conf"] for r in rows], label="total ST")
        ax.barh(y - 0.2, [r["S1"] for r in rows], 0.4, xerr=[r["S1_conf"] for r in rows], label="first-order S1")
        ax.set_xlabel("Sobol' index (95 % confidence)")
    else:
        ax.barh(y + 0.2, [r["mu_star"] * 1e9 for r in rows], 0.4, xerr=[r["mu_star_conf"] * 1e9 for r in rows],
                label="mu*")
        ax.barh(y - 0.2, [r["sigma"] * 1e9 for r in rows], 0.4, label="sigma")
        ax.set_xlabel(f"Morris elementary effect on {d['metric']} (nm, 95 % confidence)")
    ax.set_yticks(y, names)
    ax.legend()
    ax.grid(alpha=0.3, axis="x")
    ax.set_title(f"{d['method']} sensitivity of {d['metric']} on {d['trajectory']}, {d['runs']} runs")
    return fig

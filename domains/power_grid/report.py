"""The case study's outputs: the comparison table in physical units, paired per-day confidence
intervals against ETO and against the nominal dispatch, and the plots (dispatch with the voltage
envelope, the price and net-load bands against the truth, cost against violations)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd
import torch

import tbro
from tbro.io import atomic_write_text
from tbro.report import (
    Column,
    format_paired,
    format_table,
    paired_differences,
    pyplot,
    save_figure,
    summarize,
    write_table,
)

if TYPE_CHECKING:
    from tbro_domains.power_grid.domain import PowerGridDomain

METHOD_LABELS = {"eto": "ETO", "nominal": "nominal (point forecast, q = 0)",
                 "oracle": "perfect foresight", "e2e": "NeuRO (E2E)", "e2e_gvm": "NeuRO-GVM",
                 "eto_online": "ETO, online calibration"}

COLUMNS = (
    Column("cost_usd", "realised cost, OpenDSS ($/day)", ".1f"),
    Column("regret_usd", "regret vs perfect foresight ($/day)", ".1f"),
    Column("energy_usd", "battery energy bill ($/day)", ".1f"),
    Column("dss_violation", "violation, OpenDSS (p.u.·h/day)", ".4f"),
    Column("lin_violation", "violation, LinDistFlow (p.u.·h/day)", ".4f"),
    Column("objective_usd", "robust objective ($/day, paper's metric)", ".1f"),
    Column("price_mse", "price MSE (($/MWh)²)", ".1f"),
    Column("coverage", "coverage", ".3f"),
)


def case_table(results: pd.DataFrame, task_scale: float) -> tuple[pd.DataFrame, str]:
    """Per (set, method, α): mean and s.d. over seeds of the case study's figures (see
    :data:`COLUMNS`); regret against the perfect-foresight row of the same seed."""
    r = results.copy()
    cost = "extra_cost_usd" if "extra_cost_usd" in r else "extra_cost_lin_usd"
    r["cost_usd"] = r[cost]
    oracle = r[r["method"] == "oracle"].groupby("seed")["cost_usd"].mean()
    r["regret_usd"] = r["cost_usd"] - r["seed"].map(oracle)
    r["energy_usd"] = r.get("extra_energy_usd")
    r["dss_violation"] = r.get("extra_dss_violation_puh", np.nan)
    r["lin_violation"] = r.get("extra_lin_violation_puh")
    r["objective_usd"] = r["objective"] * task_scale
    r["price_mse"] = r.get("extra_price_mse", np.nan)
    keys = [c.key for c in COLUMNS if c.key in r]
    out = summarize(r[["seed", "set", "method", "alpha", *keys]], metrics=keys)
    return out, format_table(out, COLUMNS, labels={"method": METHOD_LABELS})


def paired_tables(run_dir: Path, results: pd.DataFrame) -> str:
    """Markdown: paired per-day differences (method − baseline) of the OpenDSS realised cost and
    violation against ETO and against the nominal dispatch, 95 % block-bootstrap CIs."""
    parts = []
    col = "cost_usd" if "extra_cost_usd" in results else "cost_lin_usd"
    for baseline in ("eto", "nominal"):
        if baseline not in set(results["method"]):
            continue
        for column, unit in ((col, "$/day"), ("dss_violation_puh", "p.u.·h/day")):
            t = paired_differences(run_dir, results, baseline, column=column)
            if t.empty:
                continue
            write_table(run_dir / f"paired_{column}_vs_{baseline}", t,
                        format_paired(t, baseline, unit))
            parts.append(f"**{column} vs {baseline}** ({unit}; negative = better than "
                         f"{baseline})\n\n{format_paired(t, baseline, unit)}")
    return "\n\n".join(parts)


def write_case_study(domain: PowerGridDomain, run_dir: Path, results: pd.DataFrame,
                     models: dict, splits: dict) -> None:
    """``case_study.{csv,json,md}``, paired tables, ``summary.md`` (printed by the CLI), plots."""
    table, md = case_table(results, domain.config.task_scale)
    write_table(run_dir / "case_study", table, md)
    paired = paired_tables(run_dir, results)
    core = (run_dir / "summary.md").read_text() if (run_dir / "summary.md").exists() else ""
    atomic_write_text(run_dir / "summary.md",
                      md + "\n\n" + paired + "\n\n(core summary, standardised units)\n\n" + core)
    seed = domain.config.seeds[0]
    sp = splits.get(seed) or domain.data(seed)
    alpha = float(domain.config.alphas[0])
    chosen = {k[2]: v for k, v in models.items() if k[1] == "box" and k[3] == alpha}
    if chosen:
        band_plot(domain, chosen, sp, alpha, run_dir / "bands.png")
        dispatch_plot(domain, chosen, sp, alpha, run_dir / "dispatch.png")
    cost_violation_plot(table, run_dir / "cost_vs_violation.png")


def _calibrated(model: tbro.SetPredictor, splits: tbro.DataSplits, alpha: float,
                x: torch.Tensor) -> tuple[torch.Tensor, ...]:
    model = model.at_level(alpha)
    model.eval()
    with torch.no_grad():
        q = tbro.ConformalCalibrator(alpha).calibrate(model.score(*splits.cal))
        return model.set_params(x, q)


def band_plot(domain: PowerGridDomain, models: dict, splits: tbro.DataSplits, alpha: float,
              path: Path) -> None:
    """Price, load-factor and PV-factor bands (box sets, physical units) against the truth over
    the first ``plot_days`` test days, for each trained model."""
    plt = pyplot()
    n = min(domain.config.plot_days, len(splits.test[0]))
    x, y = splits.test[0][:n], splits.test[1][:n]
    truth = domain.physical(y.double(), splits).numpy().reshape(n, 3, 24)
    fig, axes = plt.subplots(3, 1, figsize=(11, 8), sharex=True)
    hours = np.arange(n * 24)
    names = ("price ($/MWh)", "load factor", "PV factor")
    for b, ax in enumerate(axes):
        ax.plot(hours, truth[:, b].reshape(-1), "k", lw=1.2, label="truth")
        ax.set_ylabel(names[b])
    for method, model in models.items():
        if method not in ("eto", "e2e"):
            continue
        params = _calibrated(model, splits, alpha, x)
        if len(params) != 6:  # box blocks only: (c, r) for price, load and PV
            continue
        c = torch.cat([params[0], params[2], params[4]], -1)
        r = torch.cat([params[1], params[3], params[5]], -1)
        lo = domain.physical((c - r).double(), splits).numpy().reshape(n, 3, 24)
        hi = domain.physical((c + r).double(), splits).numpy().reshape(n, 3, 24)
        for b, ax in enumerate(axes):
            ax.fill_between(hours, lo[:, b].reshape(-1), hi[:, b].reshape(-1), alpha=0.3,
                            label=f"{METHOD_LABELS.get(method, method)} box, α = {alpha:g}")
    axes[0].legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("hour of the test period")
    fig.suptitle("Calibrated boxes against the truth (first test days)")
    save_figure(fig, path)


def dispatch_plot(domain: PowerGridDomain, models: dict, splits: tbro.DataSplits, alpha: float,
                  path: Path) -> None:
    """On the test day with the most violation when the batteries idle: each battery's dispatch
    per method, and the feeder's lowest and highest voltage by LinDistFlow and OpenDSS."""
    plt = pyplot()
    m = domain.model
    yp = domain.physical(splits.test[1].double(), splits).numpy()
    zeros = torch.zeros((m.n_batteries, m.T), dtype=torch.float64)
    # the LP's view of the idle feeder: LinDistFlow moved by the margins
    idle = m.realised_cost(torch.as_tensor(yp), zeros, zeros)["violation"].numpy()
    day = int(np.argmax(idle))
    task = domain.task(splits)
    x1, y1 = splits.test[0][day:day + 1], splits.test[1][day:day + 1]
    decisions = {"perfect foresight": task.decide_point(y1)}
    for method, model in models.items():
        if method in ("eto", "e2e", "e2e_gvm"):
            uset = model.make_set()
            decisions[METHOD_LABELS.get(method, method)] = task.decide(
                uset, _calibrated(model, splits, alpha, x1), x1)
        if method == "eto":
            decisions["nominal (point forecast)"] = task.decide_point(model.point(x1).detach())
    fig, axes = plt.subplots(m.n_batteries + 2, 1, figsize=(10, 2.2 * (m.n_batteries + 2)),
                             sharex=True)
    hours = np.arange(m.T)
    bats = domain.network.batteries
    for label, res in decisions.items():
        p_ch, p_dis = (t.detach().double().numpy()[0] for t in m.powers(*res.solution))
        for b in range(m.n_batteries):
            axes[b].step(hours, 1000 * (p_dis[b] - p_ch[b]) * len(bats[b].phases), where="post",
                         label=label)
        w = m.voltages_sq(torch.as_tensor(yp[day]), torch.as_tensor(p_ch), torch.as_tensor(p_dis))
        v_lin = w.clamp_min(0).sqrt().numpy()
        axes[-2].plot(hours, v_lin.min(1), label=f"{label} (LinDistFlow)")
        axes[-1].plot(hours, v_lin.max(1), label=f"{label} (LinDistFlow)")
        if domain.opendss() is not None:
            v, _ = domain.nonlinear_voltages(yp[day], p_ch, p_dis)
            axes[-2].plot(hours, v.min(1), ls="--", label=f"{label} (OpenDSS)")
            axes[-1].plot(hours, v.max(1), ls="--", label=f"{label} (OpenDSS)")
    for b in range(m.n_batteries):
        axes[b].set_ylabel(f"{bats[b].bus} kW\n(+ discharge)")
    for ax, lim, name in ((axes[-2], m.v_min, "lowest |V|"), (axes[-1], m.v_max, "highest |V|")):
        ax.axhline(lim, color="k", lw=0.8)
        ax.set_ylabel(f"{name} (p.u.)")
    axes[0].legend(fontsize=7, loc="upper right")
    axes[-1].legend(fontsize=6, loc="upper right", ncol=2)
    axes[-1].set_xlabel("hour")
    fig.suptitle(f"Dispatch on test day {day} (idle violation, LinDistFlow with margins: "
                 f"{idle[day]:.3f} p.u.·h), α = {alpha:g}")
    save_figure(fig, path)


def cost_violation_plot(table: pd.DataFrame, path: Path) -> None:
    """Realised cost against OpenDSS violation per (set, method), means over seeds."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7, 5))
    xcol = "dss_violation_mean" if "dss_violation_mean" in table else "lin_violation_mean"
    for _, r in table.iterrows():
        if not np.isfinite(r.get(xcol, np.nan)):
            continue
        ax.scatter(r[xcol], r["cost_usd_mean"], marker="o" if r["set"] == "box" else "^")
        ax.annotate(f"{METHOD_LABELS.get(r['method'], r['method'])} ({r['set']}, α={r['alpha']:g})",
                    (r[xcol], r["cost_usd_mean"]), fontsize=6)
    ax.set_xlabel("voltage violation (p.u.·h per day)")
    ax.set_ylabel("realised cost ($ per day)")
    ax.set_title("Cost against violations (test days)")
    save_figure(fig, path)

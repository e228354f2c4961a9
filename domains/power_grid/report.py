"""The case study's outputs: Table 6 in physical units and the paper's Fig. 6 style plots."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd
import torch

import tbro
from tbro.report import Column, format_table, pyplot, save_figure, summarize

if TYPE_CHECKING:
    from tbro_domains.power_grid.domain import PowerGridDomain

METHOD_LABELS = {"eto": "ETO", "nominal": "nominal (point forecast)", "oracle": "perfect foresight",
                 "e2e": "NeuRO (0.8/0.2)", "e2e_gvm": "NeuRO-GVM"}


COLUMNS = (
    Column("mse_usd2", "prediction MSE ($/MWh)^2", ".1f"),
    Column("task_loss_usd", "task loss ($/day)", ".1f"),
    Column("objective_usd", "robust objective ($/day, paper's metric)", ".1f"),
    Column("savings_usd", "savings vs idle ($/day)", ".1f"),
    Column("regret_usd", "regret vs oracle ($/day)", ".1f"),
    Column("coverage", "coverage", ".3f"),
)


def table6(results: pd.DataFrame, price_scale: float, task_scale: float) -> tuple[pd.DataFrame, str]:
    """Per (set, method, alpha): mean and std over seeds of prediction MSE (($/MWh)^2), task loss
    ($/day: realised cost of the robust dispatch under the true prices), savings against idle
    batteries and regret against perfect foresight ($/day), and empirical test coverage."""
    r = results.copy()
    r["mse_usd2"] = r["mse"] * price_scale**2
    r["task_loss_usd"] = r["task_loss"] * task_scale
    if "objective" in r:
        r["objective_usd"] = r["objective"] * task_scale
    if "extra_idle_cost_usd" in r:
        r["savings_usd"] = r["extra_idle_cost_usd"] - r["task_loss_usd"]
    if "extra_oracle_cost_usd" in r:
        r["regret_usd"] = r["task_loss_usd"] - r["extra_oracle_cost_usd"]
    keys = [c.key for c in COLUMNS if c.key in r]
    out = summarize(r[["seed", "set", "method", "alpha", *keys]], metrics=keys)
    return out, format_table(out, COLUMNS, labels={"method": METHOD_LABELS})


def _calibrated_boxes(
    model: tbro.SetPredictor, splits: tbro.DataSplits, alpha: float, x: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    model = model.at_level(alpha)
    with torch.no_grad():
        cal = tbro.ConformalCalibrator(alpha)
        q = cal.calibrate(model.score(*splits.cal))
        c, r = model.set_params(x, q)
    return c, r


def price_band_plot(
    domain: PowerGridDomain,
    models: dict[str, tbro.SetPredictor],
    splits: tbro.DataSplits,
    alpha: float,
    path: Path,
) -> None:
    """True test prices with each method's calibrated box band over ``plot_days`` days."""
    plt = pyplot()

    days = min(domain.config.plot_days, len(splits.test[0]))
    X, Y = splits.test[0][:days], splits.test[1][:days]
    T = Y.shape[1]
    hours = np.arange(days * T)
    fig, axes = plt.subplots(len(models), 1, figsize=(11, 2.8 * len(models)), sharex=True, squeeze=False)
    truth = domain.to_price(Y).reshape(-1).numpy()
    for ax, (method, model) in zip(axes[:, 0], models.items(), strict=True):
        c, r = _calibrated_boxes(model, splits, alpha, X)
        lo = domain.to_price(c - r).reshape(-1).numpy()
        hi = domain.to_price(c + r).reshape(-1).numpy()
        mid = domain.to_price(c).reshape(-1).numpy()
        ax.fill_between(hours, lo, hi, color="0.8", label=f"box ({1 - alpha:.0%} conformal)")
        ax.plot(hours, mid, color="tab:blue", lw=1, label="box midpoint")
        ax.plot(hours, truth, color="k", lw=1, label="true price")
        inside = float(np.mean((truth >= lo) & (truth <= hi)))
        ax.set_title(f"{METHOD_LABELS.get(method, method)}: hourly coverage {inside:.2f}")
        ax.set_ylabel("$/MWh")
        ax.legend(loc="upper left", fontsize=8, ncol=3)
    axes[-1, 0].set_xlabel("hour of the test period")
    fig.tight_layout()
    save_figure(fig, path)


def dispatch_plot(
    domain: PowerGridDomain,
    models: dict[str, tbro.SetPredictor],
    splits: tbro.DataSplits,
    alpha: float,
    path: Path,
) -> None:
    """SOC of every battery and the substation import per hour on the first test day."""
    plt = pyplot()

    m = domain.model
    x, y = splits.test[0][:1], splits.test[1][:1]
    fig, (ax_p, ax_soc, ax_imp) = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
    hours = np.arange(y.shape[1])
    ax_p.plot(hours, domain.to_price(y[0]).numpy(), "k", label="true price")
    ax_p.set_ylabel("$/MWh")
    ax_imp.step(
        np.append(hours, hours[-1] + 1),
        np.append(m.load_total, m.load_total[-1]),
        where="post",
        color="k",
        ls=":",
        label="idle batteries (load)",
    )
    for i, (method, model) in enumerate(models.items()):
        c, r = _calibrated_boxes(model, splits, alpha, x)
        res = domain.decide("box", (c, r), x)
        p_ch, p_dis = m.powers(*(s.detach() for s in res.solution))
        soc = m.soc(p_ch[0].numpy(), p_dis[0].numpy())
        p0 = m.substation_import(p_ch, p_dis)[0].numpy()
        cost = float(domain.realised_cost_usd(y, res)[0])
        label = f"{METHOD_LABELS.get(method, method)} (cost ${cost:.0f})"
        color = f"C{i}"
        ax_p.plot(hours, domain.to_price(c[0]).numpy(), color=color, lw=1, label=f"{label} mid")
        for b in range(soc.shape[0]):
            ax_soc.plot(
                np.arange(soc.shape[1]), soc[b], color=color, alpha=0.8, label=label if b == 0 else None
            )
        ax_imp.step(
            np.append(hours, hours[-1] + 1), np.append(p0, p0[-1]), where="post", color=color, label=label
        )
    ax_soc.set_ylabel("battery energy (MWh)")
    ax_imp.set_ylabel("substation import (MW)")
    ax_imp.set_xlabel("hour")
    for ax in (ax_p, ax_soc, ax_imp):
        ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, path)

"""The Domain plug-in contract (DESIGN 2.8) and the generic ETO-vs-E2E experiment runner."""

from __future__ import annotations

import abc
import copy
import math
import time
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, ClassVar

import pandas as pd
import torch

from tbro.config import from_dict, to_dict
from tbro.io import (
    atomic_torch_save,
    atomic_write_csv,
    atomic_write_json,
    atomic_write_text,
    load_checkpoint,
)
from tbro.layers import LayerResult
from tbro.predictors import SetPredictor
from tbro.provenance import provenance
from tbro.training import E2ETrainer, ETOTrainer, TrainConfig, evaluate


@dataclass(frozen=True)
class DataSplits:
    """Chronological or random splits, each an ``(X, Y)`` pair of tensors.

    ``cal`` is used only for conformal calibration and ``val`` only for early stopping.
    """

    train: tuple[torch.Tensor, torch.Tensor]
    cal: tuple[torch.Tensor, torch.Tensor]
    val: tuple[torch.Tensor, torch.Tensor]
    test: tuple[torch.Tensor, torch.Tensor]

    def __post_init__(self) -> None:
        for f in fields(self):
            X, Y = getattr(self, f.name)
            if len(X) != len(Y):
                raise ValueError(f"split '{f.name}' has {len(X)} inputs but {len(Y)} targets")
            if len(X) == 0:
                raise ValueError(f"split '{f.name}' is empty")
            if not (torch.isfinite(X).all() and torch.isfinite(Y).all()):
                raise ValueError(f"split '{f.name}' contains NaN or inf values")


class Domain(abc.ABC):
    """A plug-in problem: typed config, presets, and ``run`` writing into a run folder.

    Register a domain through the ``tbro.domains`` entry-point group (or
    :func:`tbro.registry.register_domain`); the CLI then offers ``tbro run NAME``.
    """

    name: ClassVar[str] = ""
    Config: ClassVar[type] = object
    presets: ClassVar[dict[str, dict[str, Any]]] = {"quick": {}, "full": {}}

    def __init__(self, config: Any | None = None) -> None:
        self.config = config if config is not None else self.Config()
        if not isinstance(self.config, self.Config):
            raise TypeError(f"config must be a {self.Config.__name__}, got "
                            f"{type(self.config).__name__}")

    @classmethod
    def from_preset(cls, preset: str = "quick", overrides: dict[str, Any] | None = None) -> Domain:
        """Build the domain from a named preset plus ``key=value`` overrides."""
        if preset not in cls.presets:
            raise ValueError(f"preset must be one of {sorted(cls.presets)} for domain "
                             f"'{cls.name}', got {preset!r}")
        return cls(from_dict(cls.Config, {**cls.presets[preset], **(overrides or {})}))

    @abc.abstractmethod
    def run(self, run_dir: Path, progress: bool = True) -> dict[str, Any]:
        """Run the domain's experiment, write results into ``run_dir``, return final metrics."""


@dataclass(frozen=True)
class SupervisedConfig:
    """Fields every supervised domain's config shares (domains extend this dataclass)."""

    seeds: tuple[int, ...] = (0,)
    sets: tuple[str, ...] = ("box",)
    methods: tuple[str, ...] = ("eto", "e2e")
    alphas: tuple[float, ...] = (0.1,)
    epochs: int = 30
    e2e_epochs: int = 10
    batch_size: int = 64
    lr: float = 1e-3
    e2e_lr: float = 5e-4
    weight_decay: float = 0.0
    w_pred: float = 0.8
    w_task: float = 0.2
    patience: int = 5

    def __post_init__(self) -> None:
        bad = [m for m in self.methods if m not in METHODS]
        if bad:
            raise ValueError(f"methods must be drawn from {list(METHODS)}, got {bad}")
        if not self.seeds:
            raise ValueError("seeds must not be empty")


#: method name -> aggregator used by E2E (None: ETO)
METHODS: dict[str, str | None] = {"eto": None, "e2e": "weighted", "e2e_gvm": "gvm"}
METRICS = ("mse", "task_loss", "coverage")


class SupervisedDomain(Domain):
    """A domain with (x, y) data, a set predictor, a robust layer and a task loss.

    Implement ``data(seed)``, ``make_predictor(set_kind)``, ``decide(set_kind, set_params, x)``
    and ``task_loss(y, result, x)``; :meth:`run` then trains ETO and E2E for every
    (seed, set, method, α) cell, writes ``results.csv`` row by row (a rerun skips finished
    cells), and a summary table (mean ± std over seeds) as CSV, JSON and markdown.
    """

    @abc.abstractmethod
    def data(self, seed: int) -> DataSplits:
        """The splits for ``seed`` (deterministic per seed)."""

    @abc.abstractmethod
    def make_predictor(self, set_kind: str) -> SetPredictor:
        """A fresh predictor for ``set_kind`` (``"box"``, ``"ellipsoid"``, ``"picnn"``)."""

    @abc.abstractmethod
    def decide(self, set_kind: str, set_params: tuple[torch.Tensor, ...],
               x: torch.Tensor) -> LayerResult:
        """Solve the robust problem for a batch of calibrated sets."""

    @abc.abstractmethod
    def task_loss(self, y: torch.Tensor, result: LayerResult, x: torch.Tensor) -> torch.Tensor:
        """Realised cost (B,) of the decisions in ``result`` under the true data ``y``."""

    def train_config(self, method: str, seed: int, alpha: float) -> TrainConfig:
        c = self.config
        if method == "eto":
            return TrainConfig(epochs=c.epochs, batch_size=c.batch_size, lr=c.lr,
                               weight_decay=c.weight_decay, alpha=alpha, patience=c.patience,
                               seed=seed)
        return TrainConfig(epochs=c.e2e_epochs, batch_size=c.batch_size, lr=c.e2e_lr,
                           weight_decay=c.weight_decay, alpha=alpha, w_pred=c.w_pred,
                           w_task=c.w_task, aggregator=METHODS[method], patience=c.patience,
                           seed=seed)

    def extra_metrics(self, set_kind: str, model: SetPredictor, splits: DataSplits,
                      alpha: float) -> dict[str, float]:
        """Domain-specific metrics added to every result row (override; default none)."""
        return {}

    def report(self, run_dir: Path, results: pd.DataFrame, summary: pd.DataFrame,
               models: dict[tuple[int, str, str, float], SetPredictor],
               splits: dict[int, DataSplits]) -> None:
        """Hook for plots and extra tables once all cells are done (override; default none)."""

    def run(self, run_dir: Path, progress: bool = True) -> dict[str, Any]:
        run_dir = Path(run_dir)
        run_dir.mkdir(parents=True, exist_ok=True)
        (run_dir / "models").mkdir(exist_ok=True)
        atomic_write_json(run_dir / "config.json", {"domain": self.name, **to_dict(self.config)})
        csv_path = run_dir / "results.csv"
        rows = pd.read_csv(csv_path).to_dict("records") if csv_path.exists() else []
        prov = provenance({"domain": self.name, **to_dict(self.config)})
        mixed = sorted({str(r.get("code_hash")) for r in rows} - {prov["code_hash"]})
        if mixed:
            raise ValueError(f"{csv_path} holds rows from other code (code_hash {mixed}, this is "
                             f"{prov['code_hash']}); results of different code versions are "
                             "never mixed in one table: use a new run folder (--out)")
        done = {(int(r["seed"]), r["set"], r["method"], float(r["alpha"])) for r in rows}
        c = self.config
        models: dict[tuple[int, str, str, float], SetPredictor] = {}
        splits_by_seed: dict[int, DataSplits] = {}
        for seed in c.seeds:
            splits = self.data(seed)
            splits_by_seed[seed] = splits
            for kind in c.sets:
                eto = self._eto_model(run_dir, kind, seed, splits, progress)
                for alpha in c.alphas:
                    for method in c.methods:
                        key = (seed, kind, method, float(alpha))
                        model, seconds = eto, 0.0
                        if method != "eto":
                            model, seconds = self._e2e_model(run_dir, kind, seed, alpha, method,
                                                             eto, splits, progress)
                        if seed == c.seeds[0]:
                            models[key] = model
                        if key in done:
                            continue
                        m = evaluate(model, self, kind, splits, alpha)
                        m.update(self.extra_metrics(kind, model, splits, alpha))
                        rows.append({"seed": seed, "set": kind, "method": method,
                                     "alpha": alpha, **m, "train_seconds": seconds, **prov})
                        atomic_write_csv(csv_path, rows)
                        done.add(key)
        results = pd.DataFrame(rows)
        summary = summarize(results)
        write_summary(run_dir, summary)
        self.report(run_dir, results, summary, models, splits_by_seed)
        return {"results": str(csv_path), "summary": summary.to_dict("records")}

    def _eto_model(self, run_dir: Path, kind: str, seed: int, splits: DataSplits,
                   progress: bool) -> SetPredictor:
        torch.manual_seed(seed)
        model = self.make_predictor(kind)
        path = run_dir / "models" / f"eto_{kind}_seed{seed}.pt"
        if path.exists():
            model.load_state_dict(load_checkpoint(path))
            model.eval()
            return model
        cfg = self.train_config("eto", seed, self.config.alphas[0])
        ck = run_dir / "models" / f"eto_{kind}_seed{seed}.ckpt"
        ETOTrainer(cfg, checkpoint=ck, progress=progress,
                   desc=f"ETO {kind} seed {seed}").fit(model, splits)
        atomic_torch_save(model.state_dict(), path)
        ck.unlink(missing_ok=True)
        return model

    def _e2e_model(self, run_dir: Path, kind: str, seed: int, alpha: float, method: str,
                   eto: SetPredictor, splits: DataSplits,
                   progress: bool) -> tuple[SetPredictor, float]:
        model = copy.deepcopy(eto)
        path = run_dir / "models" / f"{method}_{kind}_a{alpha}_seed{seed}.pt"
        if path.exists():
            model.load_state_dict(load_checkpoint(path))
            model.eval()
            return model, math.nan
        t0 = time.perf_counter()
        cfg = self.train_config(method, seed, alpha)
        ck = run_dir / "models" / f"{method}_{kind}_a{alpha}_seed{seed}.ckpt"
        trainer = E2ETrainer(self, kind, cfg, checkpoint=ck, progress=progress,
                             desc=f"{method} {kind} a={alpha} seed {seed}")
        trainer.fit(model, splits)
        atomic_torch_save(model.state_dict(), path)
        atomic_write_csv(run_dir / "models" / f"{method}_{kind}_a{alpha}_seed{seed}_history.csv",
                         trainer.history)
        ck.unlink(missing_ok=True)
        return model, time.perf_counter() - t0


def summarize(results: pd.DataFrame, metrics: tuple[str, ...] = METRICS) -> pd.DataFrame:
    """Mean and std over seeds of each metric, per (set, method, alpha)."""
    if results.empty:
        return pd.DataFrame()
    metrics = tuple(m for m in metrics if m in results.columns) + tuple(
        m for m in results.columns if m.startswith("extra_"))
    g = results.groupby(["set", "method", "alpha"], sort=False)
    out = g[list(metrics)].agg(["mean", "std"])
    out.columns = [f"{m}_{s}" for m, s in out.columns]
    out["seeds"] = g.size()
    return out.reset_index()


def format_table(summary: pd.DataFrame, metrics: tuple[str, ...] = METRICS) -> str:
    """Markdown table with ``mean ± std`` cells."""
    if summary.empty:
        return "(no results)"
    metrics = tuple(m for m in metrics if f"{m}_mean" in summary.columns)
    head = ["set", "method", "alpha", *metrics, "seeds"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for _, r in summary.iterrows():
        cells = [str(r["set"]), str(r["method"]), f"{r['alpha']:g}"]
        for m in metrics:
            sd = r[f"{m}_std"]
            cells.append(f"{r[f'{m}_mean']:.4g} ± {0.0 if pd.isna(sd) else sd:.2g}")
        cells.append(str(int(r["seeds"])))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def write_summary(run_dir: Path, summary: pd.DataFrame) -> None:
    """Write the summary table as CSV, JSON and markdown, and a task-loss bar chart."""
    atomic_write_csv(run_dir / "summary.csv", summary)
    atomic_write_json(run_dir / "summary.json", summary.to_dict("records"))
    atomic_write_text(run_dir / "summary.md", format_table(summary) + "\n")
    if not summary.empty and "task_loss_mean" in summary.columns:
        plot_summary(summary, run_dir / "summary.png")


def plot_summary(summary: pd.DataFrame, path: Path) -> None:
    """Bar chart of test task loss (mean ± std over seeds) per set and method, one panel per α."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    alphas = sorted(summary["alpha"].unique())
    fig, axes = plt.subplots(1, len(alphas), figsize=(4 + 3 * len(alphas), 3.5), squeeze=False)
    for ax, a in zip(axes[0], alphas, strict=True):
        part = summary[summary["alpha"] == a]
        labels = [f"{r['set']}\n{r['method']}" for _, r in part.iterrows()]
        ax.bar(range(len(part)), part["task_loss_mean"], yerr=part["task_loss_std"].fillna(0),
               color=["#4c72b0" if m == "eto" else "#dd8452" for m in part["method"]])
        ax.set_xticks(range(len(part)), labels, fontsize=8)
        ax.set_title(f"alpha = {a:g}")
        ax.set_ylabel("test task loss")
    fig.tight_layout()
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp, dpi=120)
    plt.close(fig)
    tmp.replace(path)

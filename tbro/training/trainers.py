"""ETO and end-to-end (NeuRO) training loops.

E2E and :func:`evaluate` need only a :class:`DecisionTask` — an object with ``decide`` and
``task_loss`` (a :class:`tbro.RobustTask` is one) — not a domain.

* ETO: fit the predictor on its prediction loss; calibrate on the calibration split; solve.
* E2E: loss = w_pred · L_pred + w_task · L_task, where L_task is the realised cost of the robust
  decision under the true data, back-propagated through the layer; the conformal threshold is
  computed inside the loop from one half of each batch (the task loss uses the other half), and
  early stopping uses the validation split with q from the calibration split.

Checkpoints are written atomically every epoch; a run resumed from its checkpoint reproduces
the uninterrupted run exactly (batch order and batch splits come from per-epoch generators).
"""

from __future__ import annotations

import abc
import copy
import dataclasses
import math
import time
import warnings
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import torch
from tqdm.auto import tqdm

from tbro._validation import check_alpha
from tbro.aggregators import AGGREGATORS, make_aggregator
from tbro.calibration import ConformalCalibrator, conformal_quantile
from tbro.io import atomic_torch_save, load_checkpoint
from tbro.predictors import SetPredictor

if TYPE_CHECKING:
    from tbro.domain import DataSplits
    from tbro.layers import LayerResult
    from tbro.sets import UncertaintySet


@runtime_checkable
class DecisionTask(Protocol):
    """What the E2E trainer and :func:`evaluate` need: robust decisions and their realised cost."""

    def decide(self, uset: UncertaintySet, set_params: tuple[torch.Tensor, ...],
               x: torch.Tensor) -> LayerResult:
        """Robust decisions for a batch of sets of ``uset``'s family."""

    def task_loss(self, y: torch.Tensor, result: LayerResult, x: torch.Tensor) -> torch.Tensor:
        """Realised cost (B,) of the decisions in ``result`` under the true data ``y``."""


#: where E2E's validation loss takes its conformal threshold (see ``TrainConfig.select_q``)
SELECT_Q = ("cal", "val_split")


@dataclass(frozen=True)
class TrainConfig:
    """Hyper-parameters shared by both trainers (E2E uses ``w_pred``/``w_task``/``aggregator``).

    ``keep_start``: the starting model is validated before the first epoch and is a candidate
    for the best-on-validation model, so fine-tuning (E2E from ETO) never returns a model worse
    on validation than the one it started from. ``q_penalty``: E2E adds ``q_penalty · q²`` (q the
    batch's conformal threshold) to the task loss.

    ``select_q``: where E2E's validation task loss (early stopping, best-on-validation, the
    choice among candidates) takes its conformal threshold. ``"cal"`` — from the calibration
    split, as the final evaluation does: then the selected model depends on the calibration
    data, so the split-conformal guarantee of its final threshold no longer holds exactly
    (selection can favour epochs whose calibration quantile happens to be low). ``"val_split"``
    — from one half of the validation split (a fixed permutation), the task loss on the other
    half: the calibration split is left to the final threshold alone. ``"cal"`` is the default
    because every committed E2E table used it.
    """

    epochs: int = 20
    batch_size: int = 64
    lr: float = 1e-3
    weight_decay: float = 0.0
    alpha: float = 0.1
    w_pred: float = 0.8
    w_task: float = 0.2
    aggregator: str = "weighted"
    patience: int = 5
    seed: int = 0
    grad_clip: float = 10.0
    keep_start: bool = True
    q_penalty: float = 0.0
    select_q: str = "cal"

    def __post_init__(self) -> None:
        check_alpha(self.alpha)
        if self.select_q not in SELECT_Q:
            raise ValueError(f"select_q must be one of {SELECT_Q}, got {self.select_q!r}")
        for name in ("epochs", "batch_size", "patience"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.lr <= 0:
            raise ValueError(f"lr must be positive, got {self.lr}")
        if not self.q_penalty >= 0:
            raise ValueError(f"q_penalty must be >= 0, got {self.q_penalty}")
        if self.aggregator not in AGGREGATORS:
            raise ValueError(f"aggregator must be one of {sorted(AGGREGATORS)}, got "
                             f"{self.aggregator!r}")


def _batches(n: int, batch_size: int, seed: int, epoch: int) -> list[torch.Tensor]:
    g = torch.Generator().manual_seed(1_000_003 * seed + epoch)
    perm = torch.randperm(n, generator=g)
    return [perm[i: i + batch_size] for i in range(0, n, batch_size)]


class _Trainer(abc.ABC):
    """Shared epoch loop: optimiser, early stopping, atomic checkpoints, resume, history."""

    def __init__(self, config: TrainConfig, checkpoint: str | Path | None = None,
                 progress: bool = True, desc: str = "train") -> None:
        self.config = config
        self.checkpoint = None if checkpoint is None else Path(checkpoint)
        self.progress, self.desc = progress, desc
        self.history: list[dict[str, Any]] = []

    @abc.abstractmethod
    def _epoch(self, model: SetPredictor, splits: DataSplits, epoch: int,
               opt: torch.optim.Optimizer) -> dict[str, float]:
        """Run one epoch and return its statistics."""

    @abc.abstractmethod
    def _val_metric(self, model: SetPredictor, splits: DataSplits) -> float:
        """Validation metric used for early stopping (lower is better)."""

    def fit(self, model: SetPredictor, splits: DataSplits,
            stop_after: int | None = None) -> list[dict[str, Any]]:
        """Train ``model`` in place; the best-on-validation state (the start included, see
        ``keep_start``) is restored at the end, also when ``stop_after`` epochs end it early."""
        cfg = self.config
        torch.manual_seed(cfg.seed)
        opt = torch.optim.Adam(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
        start, best, best_state, bad = 0, math.inf, copy.deepcopy(model.state_dict()), 0
        if self.checkpoint is not None and self.checkpoint.exists():
            ck = load_checkpoint(self.checkpoint)
            model.load_state_dict(ck["model"])
            opt.load_state_dict(ck["optim"])
            start, best, best_state, bad = ck["epoch"] + 1, ck["best"], ck["best_state"], ck["bad"]
            self.history = ck["history"]
            torch.set_rng_state(ck["rng"])
        elif cfg.keep_start:
            model.eval()
            with torch.random.fork_rng():  # a stochastic validation loss must not shift training
                val0 = self._val_metric(model, splits)
            if math.isfinite(val0):
                best = val0
            self.history.append({"epoch": -1, "val": val0, "best_val": best, "seconds": 0.0})
        done = start >= cfg.epochs or bad >= cfg.patience
        bar = tqdm(range(start, cfg.epochs), desc=self.desc, disable=not self.progress or done,
                   leave=False)
        ran = 0
        for epoch in bar:
            if bad >= cfg.patience:
                break
            t0 = time.perf_counter()
            model.train()
            stats = self._epoch(model, splits, epoch, opt)
            model.eval()
            val = self._val_metric(model, splits)
            if val < best - 1e-9:
                best, best_state, bad = val, copy.deepcopy(model.state_dict()), 0
            else:
                bad += 1
            rec = {"epoch": epoch, **stats, "val": val, "best_val": best,
                   "seconds": time.perf_counter() - t0}
            self.history.append(rec)
            bar.set_postfix(loss=f"{stats.get('loss', float('nan')):.4g}", val=f"{val:.4g}")
            if self.checkpoint is not None:
                atomic_torch_save({"model": model.state_dict(), "optim": opt.state_dict(),
                                   "epoch": epoch, "best": best, "best_state": best_state,
                                   "bad": bad, "history": self.history,
                                   "rng": torch.get_rng_state(), "config": asdict(cfg)},
                                  self.checkpoint)
            ran += 1
            if stop_after is not None and ran >= stop_after:
                break
        model.load_state_dict(best_state)
        model.eval()
        return self.history


class ETOTrainer(_Trainer):
    """Estimate-then-optimise: minimise the predictor's prediction loss only."""

    def _epoch(self, model, splits, epoch, opt):
        X, Y = splits.train
        total, count = 0.0, 0
        for idx in _batches(len(X), self.config.batch_size, self.config.seed, epoch):
            opt.zero_grad()
            loss = model.pred_loss(X[idx], Y[idx])
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), self.config.grad_clip)
            opt.step()
            total += float(loss.detach()) * len(idx)
            count += len(idx)
        return {"loss": total / max(count, 1)}

    @torch.no_grad()
    def _val_metric(self, model, splits):
        X, Y = splits.val
        return float(model.pred_loss(X, Y))


class E2ETrainer(_Trainer):
    """End-to-end (NeuRO) training through a task's robust layer."""

    def __init__(self, task: DecisionTask, config: TrainConfig,
                 checkpoint: str | Path | None = None, progress: bool = True,
                 desc: str = "e2e") -> None:
        super().__init__(config, checkpoint, progress, desc)
        if not isinstance(task, DecisionTask):
            raise TypeError(f"task must have decide() and task_loss(), got {type(task).__name__}")
        self.task = task
        self.aggregator = make_aggregator(config.aggregator, [config.w_pred, config.w_task])

    def _epoch(self, model, splits, epoch, opt):
        cfg = self.config
        X, Y = splits.train
        g = torch.Generator().manual_seed(7_919 * cfg.seed + epoch)
        sums = {"loss": 0.0, "pred": 0.0, "task": 0.0, "failed": 0.0, "skipped": 0.0}
        uset = model.make_set()
        at = model.at_level(cfg.alpha)  # shares the parameters; the set of level α
        nb = 0
        for idx in _batches(len(X), cfg.batch_size, cfg.seed, epoch):
            half = len(idx) // 2
            perm = idx[torch.randperm(len(idx), generator=g)]
            cal, tsk = perm[:half], perm[half:]
            if half < 1 or math.ceil((half + 1) * (1 - cfg.alpha)) > half:
                sums["skipped"] += 1
                continue
            opt.zero_grad()
            q = conformal_quantile(at.score(X[cal], Y[cal]), cfg.alpha)
            params = at.set_params(X[tsk], q)
            res = self.task.decide(uset, params, X[tsk])
            losses = self.task.task_loss(Y[tsk], res, X[tsk])
            ok = res.ok if res.ok.ndim else res.ok.unsqueeze(0)
            if not bool(ok.any()):
                sums["failed"] += float(len(tsk))
                continue
            task = losses[ok].mean()
            if cfg.q_penalty:  # keeps a task-only objective from inflating the sets
                task = task + cfg.q_penalty * q**2
            pred = model.pred_loss(X[idx], Y[idx])
            params_list = [p for p in model.parameters() if p.requires_grad]
            self.aggregator.backward([pred, task], params_list)
            torch.nn.utils.clip_grad_norm_(params_list, cfg.grad_clip)
            opt.step()
            sums["loss"] += float((cfg.w_pred * pred + cfg.w_task * task).detach())
            sums["pred"] += float(pred.detach())
            sums["task"] += float(task.detach())
            sums["failed"] += float((~ok).sum())
            nb += 1
        out = {k: (v / max(nb, 1) if k in ("loss", "pred", "task") else v) for k, v in sums.items()}
        return out

    @torch.no_grad()
    def _val_metric(self, model, splits):
        if self.config.select_q == "val_split":
            splits = validation_halves(splits, self.config.alpha)
        m = evaluate(model, self.task, splits, self.config.alpha, split="val",
                     batch_size=max(self.config.batch_size, 128))
        return m["task_loss"] if math.isfinite(m["task_loss"]) else math.inf


def validation_halves(splits: DataSplits, alpha: float) -> DataSplits:
    """``splits`` with ``cal`` and ``val`` replaced by the two halves of the validation split
    (a fixed permutation): a threshold from the first half, the loss on the second, so that
    model selection never reads the calibration split."""
    Xv, Yv = splits.val
    n = len(Xv)
    half = n // 2
    if half < 1 or math.ceil((half + 1) * (1 - alpha)) > half:
        raise ValueError(f"select_q='val_split': half of the validation split ({half} of {n} "
                         f"members) is too small for a finite conformal threshold at alpha = "
                         f"{alpha}; use a larger validation split or select_q='cal'")
    perm = torch.randperm(n, generator=torch.Generator().manual_seed(104_729))
    a, b = perm[:half], perm[half:]
    return dataclasses.replace(splits, cal=(Xv[a], Yv[a]), val=(Xv[b], Yv[b]))


#: how a cell decides: over the calibrated set, at the point forecast (no set), or at the truth
DECISIONS = ("robust", "online", "nominal", "oracle")


@torch.no_grad()
def evaluate(model: SetPredictor, task: DecisionTask, splits: DataSplits, alpha: float,
             split: str = "test", batch_size: int = 256) -> dict[str, float]:
    """Calibrate on ``splits.cal`` and report MSE, task loss and coverage on ``split``.

    Task loss is averaged over members whose robust problem solved; ``failed`` counts the rest.
    """
    return evaluate_with_losses(model, task, splits, alpha, split, batch_size)[0]


@torch.no_grad()
def evaluate_with_losses(model: SetPredictor | None, task: Any, splits: DataSplits, alpha: float,
                         split: str = "test", batch_size: int = 256, decision: str = "robust",
                         online: dict[str, Any] | None = None,
                         members: dict[str, torch.Tensor] | None = None
                         ) -> tuple[dict[str, float], torch.Tensor]:
    """:func:`evaluate` plus the realised loss of every member of ``split`` (NaN where unsolved).

    ``decision``: ``"robust"`` — over the calibrated set (needs ``task.decide``); ``"online"`` —
    the same sets with member t's threshold from :class:`tbro.OnlineConformal` over the
    calibration scores and the scores of members < t (``online``: its ``gamma`` / ``window``;
    thresholds clipped to the range of the reference scores; ``q`` reports their mean);
    ``"nominal"`` —
    the nominal problem at the model's point forecast, no set (``task.decide_point``); ``"oracle"``
    — the nominal problem at the true data: perfect foresight, the lower bound of every method
    (``model`` unused; MSE 0). Coverage and q are NaN where there is no set. ``objective``: the
    mean optimal value of the solved problems (``task.objective_value`` if the task has it, else
    ``result.value``) — for robust decisions the worst case over the set, the paper's metric.
    Pass a dict as ``members`` to evaluate the task's ``decision_metrics`` too: their means over
    solved members are added as ``extra_<name>`` and the dict receives them per member (NaN where
    unsolved).
    """
    if decision not in DECISIONS:
        raise ValueError(f"decision must be one of {DECISIONS}, got {decision!r}")
    X, Y = getattr(splits, split)
    out = {"mse": 0.0, "task_loss": math.nan, "coverage": math.nan, "q": math.nan, "failed": 0,
           "coverage_lo": math.nan, "coverage_hi": math.nan, "n": len(X), "objective": math.nan}
    objective = getattr(task, "objective_value", lambda r: r.value)
    values: list[torch.Tensor] = []
    q = math.nan
    if decision != "oracle":
        if model is None:
            raise ValueError(f"model is required for decision={decision!r}")
        model = model.at_level(alpha)
        model.eval()
        out["mse"] = float(((model.point(X) - Y) ** 2).mean())
    if decision == "robust":
        Xc, Yc = splits.cal
        cal = ConformalCalibrator(alpha)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            q = cal.calibrate(model.score(Xc, Yc))
        out["coverage"] = cal.coverage(model.score(X, Y))
        out["q"] = q
        out["coverage_lo"], out["coverage_hi"] = cal.bounds
    if decision == "online":
        from tbro.online_calibration import OnlineConformal

        opts = dict(online or {})
        oc = OnlineConformal(model.score(*splits.cal), alpha, gamma=opts.get("gamma", 0.005),
                             window=opts.get("window") or None)
        qs, cov = oc.thresholds(model.score(X, Y), clip=True)
        q_all = torch.tensor(qs, dtype=torch.float64)
        q = float(q_all.mean())
        out.update({"coverage": float(cov.mean()), "q": q})
    if decision in ("robust", "online"):
        uset = model.make_set()
    losses = torch.full((len(X),), math.nan, dtype=torch.float64)
    # decision metrics can be costly (a domain may re-solve every decision in a simulator): only
    # where the caller asks for them per member, not in every validation pass
    metrics_of = getattr(task, "decision_metrics", None) if members is not None else None
    per_member: dict[str, torch.Tensor] = {}
    if decision not in ("robust", "online") or math.isfinite(q):
        for i in range(0, len(X), batch_size):
            xb, yb = X[i: i + batch_size], Y[i: i + batch_size]
            if decision == "robust":
                res = task.decide(uset, model.set_params(xb, q), xb)
            elif decision == "online":
                res = task.decide(uset, model.set_params(xb, q_all[i: i + len(xb)]), xb)
            else:
                res = task.decide_point(model.point(xb) if decision == "nominal" else yb, xb)
            tl = task.task_loss(yb, res, xb)
            ok = res.ok if res.ok.ndim else res.ok.unsqueeze(0)
            losses[i: i + len(xb)] = torch.where(ok, tl.detach().to(torch.float64),
                                                 torch.tensor(math.nan, dtype=torch.float64))
            out["failed"] += int((~ok).sum())
            values.append(torch.atleast_1d(objective(res)).detach().to(torch.float64)[ok])
            if metrics_of is not None:
                for k, v in metrics_of(yb, res, xb).items():
                    col = per_member.setdefault(k, torch.full((len(X),), math.nan,
                                                              dtype=torch.float64))
                    v = torch.atleast_1d(torch.as_tensor(v)).detach().to(torch.float64)
                    col[i: i + len(xb)] = torch.where(ok, v, torch.tensor(math.nan,
                                                                          dtype=torch.float64))
    for k, col in per_member.items():
        good = col[~torch.isnan(col)]
        out[f"extra_{k}"] = float(good.mean()) if len(good) else math.nan
    if members is not None:
        members.update(per_member)
    solved = losses[~torch.isnan(losses)]
    if len(solved):
        out["task_loss"] = float(solved.mean())
        out["objective"] = float(torch.cat(values).mean())
    return out, losses

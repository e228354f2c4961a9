"""The Domain plug-in contract (DESIGN 2.8): ``Domain``, and the declarative ``SupervisedDomain``.

A supervised domain is a declaration — data, a set predictor, the nominal problem and a task
loss; the core (:mod:`tbro.task`) builds the robust counterpart and layer for each predicted set
family, and :mod:`tbro.experiment` runs the ETO / E2E grid.
"""

from __future__ import annotations

import abc
import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import pandas as pd
import torch

from tbro.aggregators import AGGREGATORS
from tbro.config import from_dict
from tbro.data import AffineMap
from tbro.layers import LayerResult
from tbro.predictors import SetPredictor
from tbro.task import NominalProblem, RobustTask
from tbro.training import SELECT_Q, TrainConfig

SPLITS = ("train", "cal", "val", "test")


@dataclass(frozen=True)
class DataSplits:
    """Chronological or random splits, each an ``(X, Y)`` pair of tensors.

    ``cal`` is used only for conformal calibration and ``val`` only for early stopping. State that
    depends on the data travels here, not on the domain object: ``target_map`` maps the targets'
    (e.g. standardised) units to the problem's units, ``info`` holds anything else a domain needs
    later (scalers, day indices), keyed by name.
    """

    train: tuple[torch.Tensor, torch.Tensor]
    cal: tuple[torch.Tensor, torch.Tensor]
    val: tuple[torch.Tensor, torch.Tensor]
    test: tuple[torch.Tensor, torch.Tensor]
    target_map: AffineMap | None = None
    info: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name in SPLITS:
            X, Y = getattr(self, name)
            if len(X) != len(Y):
                raise ValueError(f"split '{name}' has {len(X)} inputs but {len(Y)} targets")
            if len(X) == 0:
                raise ValueError(f"split '{name}' is empty")
            if not (torch.isfinite(X).all() and torch.isfinite(Y).all()):
                raise ValueError(f"split '{name}' contains NaN or inf values")
        if self.target_map is not None:
            if not isinstance(self.target_map, AffineMap):
                raise TypeError(f"target_map must be a tbro AffineMap, got "
                                f"{type(self.target_map).__name__}")
            n = self.train[1].shape[-1]
            if self.target_map.shift.shape[0] != n:
                raise ValueError(f"target_map has dimension {self.target_map.shift.shape[0]}, "
                                 f"the targets {n}")


class Domain(abc.ABC):
    """A plug-in problem: typed config, presets, and ``run`` writing into a run folder.

    Register a domain through the ``tbro.domains`` entry-point group (or
    :func:`tbro.registry.register_domain`); the CLI then offers ``tbro run NAME``.
    """

    name: ClassVar[str] = ""
    Config: ClassVar[type] = object
    presets: ClassVar[dict[str, dict[str, Any]]] = {"quick": {}, "full": {}}
    #: one line per preset saying what it is for (``tbro run NAME --help`` prints it)
    preset_docs: ClassVar[dict[str, str]] = {}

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

    def check_inputs(self) -> None:
        """Check that the run's inputs (e.g. data files) exist before anything is written.

        Raise ``FileNotFoundError`` naming the missing input and the config key that sets it;
        the command line reports it in one line. Default: nothing to check.
        """
        return None

    @abc.abstractmethod
    def run(self, run_dir: Path, progress: bool = True) -> dict[str, Any]:
        """Run the domain's experiment, write results into ``run_dir``, return final metrics."""


@dataclass(frozen=True)
class SupervisedConfig:
    """Fields every supervised domain's config shares. Domains subclass it, add their own fields
    and override defaults; ``set_kinds`` lists the set families a domain supports.

    Every (seed, set, method, α) combination is one cell of the grid; the doc under each field is
    what ``tbro run DOMAIN --help`` prints for it.
    """

    set_kinds: ClassVar[tuple[str, ...]] = ("box", "ellipsoid", "picnn")

    seeds: tuple[int, ...] = (0,)
    """Training seeds (network initialisation; where the domain says so, also the data split)."""
    sets: tuple[str, ...] = ("box",)
    """Set families to predict, drawn from the domain's ``set_kinds``."""
    methods: tuple[str, ...] = ("eto", "nominal", "oracle", "e2e")
    """Methods to compare: eto, eto_online, nominal, oracle, e2e, e2e_<aggregator> (e.g. e2e_gvm)."""
    alphas: tuple[float, ...] = (0.1,)
    """Miscoverage levels α: each set is calibrated to contain the truth with probability ≥ 1 − α."""
    epochs: int = 30
    """Most ETO (prediction-loss) training epochs."""
    e2e_epochs: int = 10
    """Most end-to-end fine-tuning epochs, starting from the ETO model."""
    batch_size: int = 64
    """ETO batch size (and E2E's when ``e2e_batch_size`` is 0)."""
    lr: float = 1e-3
    """ETO learning rate (Adam)."""
    e2e_lr: float = 5e-4
    """E2E learning rate (Adam)."""
    weight_decay: float = 0.0
    """Adam weight decay of both trainers."""
    w_pred: float = 0.8
    """E2E weight of the prediction loss."""
    w_task: float = 0.2
    """E2E weight of the task loss."""
    patience: int = 5
    """Early-stopping patience, in epochs without improvement on the validation split."""
    e2e_batch_size: int = 0
    """E2E batch size, each batch split in halves (conformal threshold, task loss); 0: as ETO."""
    e2e_patience: int = 0
    """E2E early-stopping patience; 0: as ETO."""
    online_gamma: float = 0.005
    """``eto_online``: step size γ of adaptive conformal inference (0: rolling window only)."""
    online_window: int = 0
    """``eto_online``: rolling window of labelled scores (0: all of them)."""
    e2e_lrs: tuple[float, ...] = ()
    """E2E candidate learning rates, the best kept on the validation task loss (empty: ``e2e_lr``)."""
    e2e_w_preds: tuple[float, ...] = ()
    """E2E candidate prediction weights (task weight 1 − w_pred; empty: ``w_pred`` / ``w_task``)."""
    q_penalty: float = 0.0
    """E2E adds ``q_penalty · q²`` (q: the batch's conformal threshold) to the task loss."""
    e2e_select_q: str = "cal"
    """Where E2E's validation task loss takes its threshold: ``cal`` (the calibration split, as
    every committed table) or ``val_split`` (half of the validation split, so that model
    selection never reads the calibration split; see ``TrainConfig.select_q``)."""

    def __post_init__(self) -> None:
        bad = [m for m in self.methods if m not in METHODS]
        if bad:
            raise ValueError(f"methods must be drawn from {list(METHODS)}, got {bad}")
        bad = [s for s in self.sets if s not in self.set_kinds]
        if bad:
            raise ValueError(f"sets must be drawn from {list(self.set_kinds)}, got {bad}")
        for name in ("seeds", "sets", "methods", "alphas"):
            if not getattr(self, name):
                raise ValueError(f"{name} must not be empty")
        for a in self.alphas:
            if not 0.0 < float(a) < 1.0:
                raise ValueError(f"alphas must each be in (0, 1), got {a}")
        for name in ("epochs", "e2e_epochs", "batch_size", "patience"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        for name in ("e2e_batch_size", "e2e_patience"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0 (0: as ETO), got {getattr(self, name)}")
        if not (self.online_gamma >= 0 and self.online_window >= 0):
            raise ValueError("online_gamma and online_window must be >= 0, got "
                             f"{self.online_gamma}, {self.online_window}")
        if any(not lr > 0 for lr in self.e2e_lrs):
            raise ValueError(f"e2e_lrs must all be positive, got {self.e2e_lrs}")
        if any(not 0 <= w <= 1 for w in self.e2e_w_preds):
            raise ValueError(f"e2e_w_preds must lie in [0, 1], got {self.e2e_w_preds}")
        if not self.q_penalty >= 0:
            raise ValueError(f"q_penalty must be >= 0, got {self.q_penalty}")
        if self.e2e_select_q not in SELECT_Q:
            raise ValueError(f"e2e_select_q must be one of {SELECT_Q}, got {self.e2e_select_q!r}")
        if not (self.lr > 0 and self.e2e_lr > 0):
            raise ValueError(f"lr and e2e_lr must be positive, got {self.lr}, {self.e2e_lr}")


#: suffix of an E2E method decided with online recalibration: ``e2e_online`` is the model of
#: ``e2e`` (trained once and shared: the online cell waits for the ``e2e`` cell of the same
#: grid) with member t's threshold from :class:`tbro.OnlineConformal`, as ``eto_online`` is to
#: ``eto``.
ONLINE_SUFFIX = "_online"
_E2E_METHODS = {"e2e": "weighted", **{f"e2e_{a}": a for a in AGGREGATORS if a != "weighted"}}
#: method name -> aggregator used by E2E (None: no E2E training); derived from the one aggregator
#: registry: ``e2e`` is the weighted sum, ``e2e_NAME`` every other aggregator in
#: :data:`tbro.aggregators.AGGREGATORS`, each also as ``<method>_online``. The baselines:
#: ``eto`` (robust over the ETO model's calibrated set), ``nominal`` (the ETO model's point
#: forecast, no set, no robustness) and ``oracle`` (perfect foresight: the nominal problem at
#: the true data). ``eto_online`` is ``eto`` with the threshold recalibrated online as test days
#: arrive (:class:`tbro.OnlineConformal`, settings ``online_gamma`` / ``online_window``).
METHODS: dict[str, str | None] = {"eto": None, "eto_online": None, "nominal": None, "oracle": None,
                                  **_E2E_METHODS,
                                  **{m + ONLINE_SUFFIX: a for m, a in _E2E_METHODS.items()}}
#: how each non-E2E method decides (E2E methods decide robustly, ``*_online`` ones online)
BASELINE_DECISIONS = {"eto": "robust", "eto_online": "online", "nominal": "nominal",
                      "oracle": "oracle"}


def method_decision(method: str) -> str:
    """How ``method``'s cells decide: ``robust``, ``online``, ``nominal`` or ``oracle``."""
    if method not in METHODS:
        raise ValueError(f"method must be one of {list(METHODS)}, got {method!r}")
    if method in BASELINE_DECISIONS:
        return BASELINE_DECISIONS[method]
    return "online" if method.endswith(ONLINE_SUFFIX) else "robust"


def trained_method(method: str) -> str:
    """The method whose model ``method``'s cells use: ``eto`` for the baselines, the E2E method
    without ``_online`` for the online E2E variants, else ``method`` itself."""
    if method not in METHODS:
        raise ValueError(f"method must be one of {list(METHODS)}, got {method!r}")
    if method in BASELINE_DECISIONS:
        return "eto"
    return method.removesuffix(ONLINE_SUFFIX)


class SupervisedDomain(Domain):
    """A domain declared by its data, set predictor, nominal problem and task loss.

    Implement ``data(seed)``, ``make_predictor(set_kind, splits)``, ``nominal(splits)`` (a fresh
    :class:`tbro.NominalProblem`: the cvxpy problem, its uncertain parameter, the variables a
    decision returns) and ``task_loss(y, result, x, splits)``. The core builds the robust
    counterpart for each predicted set family and caches one layer per set structure
    (:meth:`task`); :meth:`run` trains ETO and E2E for every (seed, set, method, α) cell through
    an executor and writes ``results.csv`` cell by cell (a rerun skips finished cells).
    """

    #: keyword arguments for every :class:`tbro.RobustLayer` of this domain (backend, solver_args)
    layer_options: ClassVar[dict[str, Any]] = {}

    @abc.abstractmethod
    def data(self, seed: int) -> DataSplits:
        """The splits for ``seed`` (deterministic per seed)."""

    @abc.abstractmethod
    def make_predictor(self, set_kind: str, splits: DataSplits) -> SetPredictor:
        """A fresh predictor for ``set_kind`` (``"box"``, ``"ellipsoid"``, ``"picnn"``)."""

    @abc.abstractmethod
    def nominal(self, splits: DataSplits) -> NominalProblem:
        """A fresh nominal problem (called once per set structure; may depend on the data)."""

    @abc.abstractmethod
    def task_loss(self, y: torch.Tensor, result: LayerResult, x: torch.Tensor,
                  splits: DataSplits) -> torch.Tensor:
        """Realised cost (B,) of the decisions in ``result`` under the true data ``y``
        (predictor units; ``splits.target_map`` maps them to the problem's)."""

    def task(self, splits: DataSplits) -> RobustTask:
        """The robust decision task for ``splits``: what trainers and :func:`tbro.evaluate` use."""
        return RobustTask(lambda: self.nominal(splits),
                          lambda y, res, x: self.task_loss(y, res, x, splits),
                          target_map=splits.target_map,
                          objective=lambda res: self.objective_value(res, splits),
                          metrics=lambda y, res, x: self.decision_metrics(y, res, x, splits),
                          **self.layer_options)

    def decision_metrics(self, y: torch.Tensor, result: LayerResult, x: torch.Tensor,
                         splits: DataSplits) -> dict[str, torch.Tensor]:
        """Per-member figures of the decisions beyond the task loss, name -> (B,) (override;
        default none). The runner averages them into each row as ``extra_<name>`` and keeps them
        per member in the loss files, so they get paired statistics like the loss."""
        return {}

    def objective_value(self, result: LayerResult, splits: DataSplits) -> torch.Tensor:
        """The decision problem's optimal value in the task loss's units (override where the
        problem is scaled differently; default ``result.value``)."""
        return result.value

    def train_config(self, method: str, seed: int, alpha: float) -> TrainConfig:
        """Trainer settings of a cell (ETO: ``epochs``/``lr``; E2E: ``e2e_*`` and the weights)."""
        c = self.config
        if method == "eto":
            return TrainConfig(epochs=c.epochs, batch_size=c.batch_size, lr=c.lr,
                               weight_decay=c.weight_decay, alpha=alpha, patience=c.patience,
                               seed=seed)
        return TrainConfig(epochs=c.e2e_epochs, batch_size=c.e2e_batch_size or c.batch_size,
                           lr=c.e2e_lr, weight_decay=c.weight_decay, alpha=alpha, w_pred=c.w_pred,
                           w_task=c.w_task, aggregator=METHODS[method],
                           patience=c.e2e_patience or c.patience, seed=seed,
                           q_penalty=c.q_penalty, select_q=c.e2e_select_q)

    def e2e_candidates(self, method: str, seed: int, alpha: float) -> list[TrainConfig]:
        """The E2E configurations a cell tries (one unless ``e2e_lrs`` / ``e2e_w_preds`` are set)."""
        base = self.train_config(method, seed, alpha)
        c = self.config
        if not (c.e2e_lrs or c.e2e_w_preds):
            return [base]
        return [dataclasses.replace(base, lr=lr, w_pred=w, w_task=1.0 - w)
                for lr in (c.e2e_lrs or (base.lr,)) for w in (c.e2e_w_preds or (base.w_pred,))]

    def extra_metrics(self, set_kind: str, model: SetPredictor, splits: DataSplits,
                      alpha: float, task: RobustTask) -> dict[str, float]:
        """Domain-specific metrics added to every result row (override; default none)."""
        return {}

    def report(self, run_dir: Path, results: pd.DataFrame, summary: pd.DataFrame,
               models: dict[tuple[int, str, str, float], SetPredictor],
               splits: dict[int, DataSplits]) -> None:
        """Hook for plots and extra tables once all cells are done (override; default none)."""

    def run(self, run_dir: Path, progress: bool = True, executor: str = "inline",
            workers: int = 1, address: str | None = None, threads: int = 0) -> dict[str, Any]:
        """Run the grid (see :func:`tbro.experiment.run_experiment`)."""
        from tbro.experiment import run_experiment

        return run_experiment(self, run_dir, progress=progress, executor=executor,
                              workers=workers, address=address, threads=threads)

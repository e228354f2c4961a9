"""tbro — task-based robust optimization.

A network predicts an uncertainty set for unknown problem data, conformal calibration gives the
set a coverage guarantee, the decision solves a robust optimization problem over the set, and
everything trains end to end through a differentiable optimization layer.
"""

from tbro import errors, io, provenance, report
from tbro.aggregators import GVM, Aggregator, WeightedSum, min_norm_weights
from tbro.calibration import (
    ConformalCalibrator,
    box_score,
    conformal_quantile,
    conformal_rank,
    coverage_bounds,
    ellipsoid_score,
)
from tbro.config import from_dict
from tbro.data import AffineMap
from tbro.domain import DataSplits, Domain, SupervisedConfig, SupervisedDomain
from tbro.experiment import IncompleteGridError, run_experiment  # noqa: E402  (needs the above)
from tbro.layers import LayerBackend, LayerResult, RobustLayer
from tbro.nn import PICNN, PolyhedralLift
from tbro.online_calibration import OnlineConformal
from tbro.predictors import (
    AdditiveBoxPredictor,
    BoxPredictor,
    EllipsoidPredictor,
    PICNNPredictor,
    ProductPredictor,
    QuantileBandPredictor,
    SetPredictor,
    pinball_loss,
)
from tbro.registry import available_domains, get_domain, register_domain
from tbro.robust import NonAffineUncertaintyError, RobustProblem, robust_counterpart
from tbro.sets import BoxSet, EllipsoidSet, PICNNSet, PolyhedralSet, ProductSet, UncertaintySet
from tbro.task import NominalProblem, RobustTask
from tbro.training import DecisionTask, E2ETrainer, ETOTrainer, TrainConfig, evaluate

__version__ = "0.1.0"

__all__ = [
    "errors", "AdditiveBoxPredictor", "AffineMap", "OnlineConformal", "DecisionTask", "IncompleteGridError",
    "NominalProblem", "RobustTask", "report",
    "run_experiment", "GVM", "PICNN", "Aggregator", "BoxPredictor", "BoxSet", "ConformalCalibrator",
    "DataSplits",
    "Domain", "E2ETrainer", "ETOTrainer", "EllipsoidPredictor", "EllipsoidSet", "LayerBackend",
    "LayerResult", "NonAffineUncertaintyError", "PICNNPredictor", "PICNNSet", "PolyhedralLift",
    "PolyhedralSet", "ProductPredictor", "ProductSet", "QuantileBandPredictor", "RobustLayer",
    "RobustProblem", "SetPredictor",
    "SupervisedConfig",
    "SupervisedDomain", "TrainConfig", "UncertaintySet", "WeightedSum", "available_domains",
    "box_score", "conformal_quantile", "conformal_rank", "coverage_bounds", "ellipsoid_score",
    "evaluate", "from_dict", "get_domain", "io", "provenance", "min_norm_weights", "pinball_loss",
    "register_domain",
    "robust_counterpart",
]

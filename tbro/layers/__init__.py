"""Differentiable robust layers and their solver backends."""

from tbro.layers.backend import (
    BACKENDS,
    BackendOutput,
    CvxpyLayersBackend,
    LayerBackend,
    SolverFailure,
    register_backend,
)
from tbro.layers.conic_backend import ConicBackend
from tbro.layers.dense_backend import DenseBackend
from tbro.layers.qp_backend import QPBackend
from tbro.layers.residuals import Residuals, residuals
from tbro.layers.robust_layer import LayerResult, RobustLayer

register_backend("qp", QPBackend)
register_backend("conic", ConicBackend)
register_backend("dense", DenseBackend)

__all__ = ["BACKENDS", "BackendOutput", "ConicBackend", "CvxpyLayersBackend", "DenseBackend",
           "LayerBackend",
           "LayerResult", "QPBackend", "Residuals", "RobustLayer", "SolverFailure",
           "register_backend", "residuals"]

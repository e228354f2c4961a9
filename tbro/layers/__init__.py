"""Differentiable robust layers and their solver backends."""

from tbro.layers.backend import BACKENDS, CvxpyLayersBackend, LayerBackend
from tbro.layers.robust_layer import LayerResult, RobustLayer

__all__ = ["BACKENDS", "CvxpyLayersBackend", "LayerBackend", "LayerResult", "RobustLayer"]

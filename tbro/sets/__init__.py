"""Uncertainty sets: each gives its support function as DPP cvxpy pieces."""

from tbro.sets.base import UncertaintySet
from tbro.sets.box import BoxSet
from tbro.sets.ellipsoid import EllipsoidSet
from tbro.sets.polyhedral import PICNNSet, PolyhedralSet
from tbro.sets.product import ProductSet

__all__ = ["UncertaintySet", "BoxSet", "EllipsoidSet", "PICNNSet", "PolyhedralSet", "ProductSet"]

"""Neural building blocks: the PICNN score network and its exact polyhedral lift."""

from tbro.nn.picnn import PICNN, PolyhedralLift

__all__ = ["PICNN", "PolyhedralLift"]

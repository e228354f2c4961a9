"""Robust battery dispatch on a 3-phase LinDistFlow feeder (NeuRO Appendix G)."""

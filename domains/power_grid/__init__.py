"""Robust battery dispatch on a 3-phase LinDistFlow feeder (the NeuRO paper's Appendix G case study)."""

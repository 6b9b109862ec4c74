"""roadload: stochastic simulation of road-induced fatigue loads across a customer population."""

__version__ = "0.1.0"

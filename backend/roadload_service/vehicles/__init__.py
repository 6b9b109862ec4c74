"""Vehicles: the quarter-car parameters of ``vehicle.json``."""

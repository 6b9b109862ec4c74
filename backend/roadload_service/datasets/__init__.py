"""Regions and their immutable, versioned datasets (road statistics, usage, survey)."""

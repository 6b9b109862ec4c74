"""roadload's service layer: settings, database models and migrations, services.

The numerical core lives in `roadload`; this package stores its inputs and outputs (datasets,
vehicles, measurements, jobs, campaigns) and depends on it, never the other way round.
"""

"""The ``roadload`` console script."""

"""Celery app and thin tasks of roadload: load ids, call roadload, store, report progress."""

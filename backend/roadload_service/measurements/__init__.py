"""Uploaded measurement files (profiles, vehicle signals)."""

"""Revision scripts (a package so they are installed with roadload_service)."""

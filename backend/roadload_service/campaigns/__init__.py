"""Campaigns, their chunks of simulated customers, and comparisons between campaigns."""

"""Sensitivity studies (issue 13): a baseline and one-at-a-time variations as one job."""

"""Proving-ground schedules over HTTP (issue 14): a job kind deriving a schedule from a campaign."""

"""Acceptance: gate files and verdicts."""

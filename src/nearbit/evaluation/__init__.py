"""Scoring results against truth and against the physical limit."""
from .metrics import AngleStats, align, evaluate, format_table, steady_seconds, to_json  # noqa: F401

"""Fusion stages: from sensor readings to survey angles."""
from .direct import DirectSurvey, process_direct  # noqa: F401

"""nearbit: dynamic near-bit surveying from accelerometer, fluxgate and rate-gyro streams.

Frames and signs: docs/conventions.md (industry/ISCWSA tool frame, NED navigation frame).
"""
__version__ = "0.1.0"

from .api import DEFAULT_METHOD, METHODS, process  # noqa: E402,F401
from .streams import ReferenceField, SensorStream, read_stream, write_stream  # noqa: E402,F401

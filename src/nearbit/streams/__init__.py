"""Sensor streams and their file formats (docs/io-contract.md)."""
from .stream import (  # noqa: F401
    FLAG_GAP, FLAG_NAN, FLAG_SATURATED, G_STANDARD, ReferenceField, SensorStream, flag_reasons,
)
from .io import (  # noqa: F401
    ACCEL_UNITS, DEPTH_UNITS, GYRO_UNITS, MAG_UNITS, SensorRanges, StreamError, Units,
    ReadReport, read_stream, read_table, stream_from_columns, write_stream, write_table,
)

"""Reading a command's sensor stream whole (:func:`load_stream`; ``process`` reads block by
block through :func:`nearbit.runs.process_file`), with the unit and full-scale options of
:func:`nearbit.cli.options.with_unit_options` and the reader's warnings passed to the running
command; and the progress bar of a long input (:func:`progress_of`)."""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from .errors import warn
from .options import check_range


def units_and_ranges(accel_unit, mag_unit, gyro_unit, depth_unit, accel_range_g, mag_range_ut, gyro_range_dps):
    """The reader's Units and SensorRanges of the unit and full-scale options (range-checked)."""
    for name, v in (("--accel-range-g", accel_range_g), ("--mag-range-ut", mag_range_ut),
                    ("--gyro-range-dps", gyro_range_dps)):
        if v is not None:
            check_range(name, v)
    from ..streams.io import G_STANDARD, SensorRanges, Units

    return (Units(accel_unit, mag_unit, gyro_unit, depth_unit),
            SensorRanges(None if accel_range_g is None else accel_range_g * G_STANDARD, mag_range_ut,
                         None if gyro_range_dps is None else np.radians(gyro_range_dps)))


def load_stream(path, accel_unit, mag_unit, gyro_unit, depth_unit, accel_range_g, mag_range_ut,
                gyro_range_dps, reference=None):
    """The whole stream of ``path`` in memory (for a method that needs all of it); the
    reader's warnings are passed on to the running command."""
    from ..streams.io import read_stream

    stream, report = read_stream(
        path, *units_and_ranges(accel_unit, mag_unit, gyro_unit, depth_unit, accel_range_g, mag_range_ut,
                                gyro_range_dps),
        reference=reference,
    )
    for line in report.warnings:
        warn(line)
    return stream


class _Progress:
    """A progress bar on the terminal (stderr) for a long input; silent otherwise, and when
    the output is not a terminal (a pipe, a log, CI)."""

    #: inputs shorter than this many rows finish too fast for a bar
    MIN_ROWS = 1_000_000

    def __init__(self, total_rows):
        self.bar = None
        if total_rows is None or total_rows < self.MIN_ROWS or not sys.stderr.isatty():
            return
        from tqdm import tqdm

        self.bar = tqdm(total=int(total_rows), unit=" rows", unit_scale=True, file=sys.stderr, leave=False,
                        desc="nearbit")

    def update(self, piece) -> None:
        if self.bar is not None:
            self.bar.update(len(piece))

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def progress_of(path) -> _Progress:
    """A progress bar sized to ``path``'s rows: exact for Parquet (its metadata), estimated
    from the file size and the first lines for CSV."""
    path = Path(path)
    try:
        if path.suffix.lower() in (".parquet", ".pq"):
            import pyarrow.parquet as pq

            return _Progress(pq.ParquetFile(path).metadata.num_rows)
        size = path.stat().st_size
        with open(path, "rb") as fh:
            head = fh.read(1 << 16)
        lines = max(head.count(b"\n") - 1, 1)
        return _Progress(size / (len(head) / lines) if len(head) < size else lines)
    except Exception:  # a bar is a courtesy: never fail on it
        return _Progress(None)

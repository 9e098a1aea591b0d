"""The Python API: ``nearbit.process(stream, method=..., ...)``; the CLI is a thin wrapper."""
from __future__ import annotations

from typing import Optional

from .streams.results import SurveyResult
from .streams.stream import ReferenceField, SensorStream

#: method names; ``DEFAULT_METHOD`` is the project's best
METHODS = ("direct", "paper", "nearbit", "nearbit-offline")
DEFAULT_METHOD = "nearbit"


def process(
    stream: SensorStream,
    method: str = DEFAULT_METHOD,
    reference: Optional[ReferenceField] = None,
    accel_offset_m=(0.0, 0.0),
    config=None,
) -> SurveyResult:
    """Survey angles for every sample of ``stream``.

    reference: the geomagnetic reference (defaults to ``stream.reference``); accel_offset_m:
    radial offset (rx, ry) of the accelerometers, metres; config: method settings (a mapping
    or a settings object). Returns a SurveyResult (``.to_dataframe()`` for pandas).
    """
    reference = reference or stream.reference
    if reference is None:
        raise ValueError("a reference field is needed (total field, dip, declination)")
    if method == "nearbit-offline":
        from .fusion.smoother import process_offline

        settings = _settings(method, config)
        return process_offline(_clean(stream, reference), reference, accel_offset_m, settings)
    return StreamProcessor(method, reference, accel_offset_m, config).process(stream)


def process_blocks(blocks, method: str = DEFAULT_METHOD, reference: Optional[ReferenceField] = None,
                   accel_offset_m=(0.0, 0.0), config=None):
    """Survey angles for a stream handed as consecutive blocks (e.g. the blocks of
    :func:`nearbit.streams.io.iter_stream`), in bounded memory whatever its length: yields
    each block's rows in order; joined, they equal :func:`process` over the whole stream.
    The real-time methods run block by block; ``nearbit-offline`` makes its passes over the
    blocks (the backward pass over state spilled to a temporary folder)."""
    if reference is None:
        raise ValueError("a reference field is needed (total field, dip, declination)")
    pieces = (p for b in blocks for p in _pieces(b, PIECE_ROWS))
    if method == "nearbit-offline":
        from .fusion.smoother import process_offline_blocks

        settings = _settings(method, config)
        return process_offline_blocks((_clean(p, reference) for p in pieces), reference, accel_offset_m, settings)
    # the processor screens each piece itself (once: a second screen would also flag the
    # triads the first set to NaN as NaN readings)
    runner = StreamProcessor(method, reference, accel_offset_m, config)
    return (runner.process(p) for p in pieces)


#: rows the methods compute at a time in :func:`process_blocks` (their per-row intermediates
#: are about 1 KB a row in the Python stages)
PIECE_ROWS = 1 << 15


def _pieces(stream: SensorStream, rows: int):
    """A stream as consecutive slices of at most ``rows`` rows."""
    if len(stream) <= rows:
        yield stream
        return
    for i in range(0, len(stream), rows):
        yield stream.slice(i, i + rows)


class StreamProcessor:
    """A real-time method run over a stream handed in consecutive pieces (blocks of a long
    file, packets of a live feed): ``process(piece)`` returns that piece's rows, and the
    pieces' rows joined equal :func:`process` over the whole stream (tested). The memory
    method ``nearbit-offline`` needs the whole stream and is not taken here."""

    def __init__(self, method: str = DEFAULT_METHOD, reference: Optional[ReferenceField] = None,
                 accel_offset_m=(0.0, 0.0), config=None):
        if method not in METHODS:
            raise ValueError(f"unknown method '{method}' (choose from {', '.join(METHODS)})")
        if method == "nearbit-offline":
            raise ValueError("nearbit-offline needs the whole stream: use nearbit.process")
        if reference is None:
            raise ValueError("a reference field is needed (total field, dip, declination)")
        self.method = method
        self.reference = reference
        self._pipeline = None
        if method != "direct":
            from .fusion.pipeline import PaperPipeline

            self._pipeline = PaperPipeline(reference, accel_offset_m, _settings(method, config))
        elif isinstance(config, dict):
            _check_tables(config, method)

    def process(self, stream: SensorStream) -> SurveyResult:
        stream = _clean(stream, self.reference)
        if self._pipeline is None:
            return process_direct_method(stream, self.reference)
        result = self._pipeline.batch(stream)
        result.method = self.method
        return result


def _settings(method: str, config):
    """The method's settings from ``config`` (a PaperSettings, or a mapping of TOML tables)."""
    from .fusion.pipeline import PaperSettings

    if isinstance(config, PaperSettings):
        return config
    if isinstance(config, dict):
        _check_tables(config, method)
    if method == "paper":
        return PaperSettings.from_dict((config or {}).get("paper"))
    return PaperSettings.from_dict((config or {}).get("nearbit"), "[nearbit]", PaperSettings.nearbit())


def _clean(stream: SensorStream, reference: ReferenceField) -> SensorStream:
    """Rows every method must see flagged: NaN/inf readings and gross errors."""
    return flag_gross_errors(_flag_nonfinite(stream), reference)


def _check_tables(config: dict, method: str) -> None:
    """A settings file holds the table of the method it is used with: another method's table
    (or an unknown one) would be ignored silently, so it is refused."""
    from .config import ConfigError

    own = {"paper": "paper", "nearbit": "nearbit", "nearbit-offline": "nearbit"}.get(method)
    for table in config:
        if table != own:
            hint = f"this method reads [{own}]" if own else f"--method {method} takes no settings"
            raise ConfigError(f"settings table [{table}] does not apply to --method {method} ({hint})")


def process_direct_method(stream, reference):
    from .fusion.direct import process_direct

    return process_direct(stream, reference)


def _flag_nonfinite(stream: SensorStream) -> SensorStream:
    """A stream built in memory carries no flags: mark its NaN/inf rows as a reader would, so
    every method reports them ('nan_reading') instead of returning NaN angles marked 'ok'."""
    import dataclasses

    import numpy as np

    from .streams.stream import FLAG_NAN

    bad = ~np.isfinite(np.hstack([stream.acc, stream.mag, stream.gyr])).all(axis=1)
    if not (bad & ((stream.flags & FLAG_NAN) == 0)).any():
        return stream
    return dataclasses.replace(stream, flags=(stream.flags | np.where(bad, FLAG_NAN, 0)).astype(np.uint8))


#: readings no motion of a downhole tool explains (whatever the sensors' own ranges):
#: |acc| beyond this many g (shocks of a drilling BHA stay below ~50 g), |mag| beyond this
#: many times the reference total field (an external disturbance of casing or a magnetised
#: string is tens of µT), |ω| beyond this on any gyro axis (3440 °/s, 570 rpm), and a triad
#: reading exactly zero on all three axes (a dead sensor)
GROSS_ACC_G = 60.0
GROSS_MAG_FACTOR = 4.0
GROSS_GYRO_RAD_S = 60.0


def flag_gross_errors(stream: SensorStream, reference: ReferenceField) -> SensorStream:
    """Keep physically impossible readings out of every method (issue: one gross sample must
    not spoil the rest of a stream): the implausible sensor's triad is set to NaN on that row
    (the other sensors carry on) and the row is flagged ``outlier``. Smaller errors are the
    filters' to judge (KF1's accelerometer gate, its fluxgate disturbance tests)."""
    import dataclasses

    import numpy as np

    from .streams.stream import FLAG_OUTLIER

    def norm(v):
        with np.errstate(over="ignore", invalid="ignore"):
            return np.sqrt(np.sum(np.square(v, dtype=float), axis=1))

    g = reference.gravity
    # NaN and inf are the reader's ('nan_reading'); finite values beyond belief are ours
    fin = [np.isfinite(v).all(axis=1) for v in (stream.acc, stream.mag, stream.gyr)]
    with np.errstate(invalid="ignore", over="ignore"):
        bad_acc = fin[0] & ((norm(stream.acc) > GROSS_ACC_G * g) | np.all(stream.acc == 0.0, axis=1))
        bad_mag = fin[1] & ((norm(stream.mag) > GROSS_MAG_FACTOR * reference.total_ut)
                            | np.all(stream.mag == 0.0, axis=1))
        bad_gyr = fin[2] & np.any(np.abs(stream.gyr) > GROSS_GYRO_RAD_S, axis=1)
    bad = bad_acc | bad_mag | bad_gyr
    if not bad.any():
        return stream
    acc, mag, gyr = stream.acc.copy(), stream.mag.copy(), stream.gyr.copy()
    acc[bad_acc] = np.nan
    mag[bad_mag] = np.nan
    gyr[bad_gyr] = np.nan
    flags = (stream.flags | np.where(bad, FLAG_OUTLIER, 0)).astype(np.uint8)
    return dataclasses.replace(stream, acc=acc, mag=mag, gyr=gyr, flags=flags)

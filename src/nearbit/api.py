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
    if isinstance(config, dict):
        _check_tables(config, method)
    stream = _flag_nonfinite(stream)
    if method == "direct":
        return process_direct_method(stream, reference)
    if method == "paper":
        from .fusion.pipeline import PaperSettings, process_paper

        settings = config if isinstance(config, PaperSettings) else PaperSettings.from_dict((config or {}).get("paper"))
        return process_paper(stream, reference, accel_offset_m, settings)
    if method == "nearbit":
        from .fusion.pipeline import PaperSettings, process_paper

        if isinstance(config, PaperSettings):
            settings = config
        else:
            settings = PaperSettings.from_dict((config or {}).get("nearbit"), "[nearbit]", PaperSettings.nearbit())
        result = process_paper(stream, reference, accel_offset_m, settings)
        result.method = "nearbit"
        return result
    if method == "nearbit-offline":
        from .fusion.pipeline import PaperSettings
        from .fusion.smoother import process_offline

        if isinstance(config, PaperSettings):
            settings = config
        else:
            settings = PaperSettings.from_dict((config or {}).get("nearbit"), "[nearbit]", PaperSettings.nearbit())
        return process_offline(stream, reference, accel_offset_m, settings)
    raise ValueError(f"unknown method '{method}' (choose from {', '.join(METHODS)})")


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

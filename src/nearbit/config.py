"""Method settings from a TOML file (``nearbit process --config FILE``).

The file holds one table per method, e.g. ``[paper]``; keys are the settings' names as
documented by each method. Unknown tables or keys are refused by the method that reads them.
"""
from __future__ import annotations

import sys
from pathlib import Path

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib


class ConfigError(ValueError):
    """A settings file that cannot be used; str() is the one line shown to the user."""


def load_config(path) -> dict:
    p = Path(path)
    if not p.exists():
        raise ConfigError(f"{p}: no such settings file")
    try:
        text = p.read_bytes().decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{p}: not a UTF-8 TOML file (byte 0x{exc.object[exc.start]:02x} at offset "
                          f"{exc.start})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: not valid TOML: {exc}") from None
    for key, value in data.items():
        if not isinstance(value, dict):
            raise ConfigError(f"{p}: '{key}' must be a table of settings ([{key}]), not {value!r}")
    return data

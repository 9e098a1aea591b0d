"""A user's mistake and how it is reported: :class:`UserError`, the one-line message
(:func:`one_line`), the warnings of the running command (:func:`warn`, printed as one line when
it ends) and :func:`report_user_errors`, the wrapper every command runs in (a mistake is
``nearbit: <file>: <where>: <what>`` on stderr and exit status 2, no traceback).

In a module of its own so every command module uses the same class and the same warnings
buffer (``python -m nearbit.cli.main`` runs ``main`` as ``__main__``; nothing imports it back).
"""
from __future__ import annotations

import functools
import sys

import click

from ..config import ConfigError
from ..sim.scenario import ScenarioError
from ..streams.io import StreamError

EXIT_USAGE = 2


class UserError(Exception):
    """A mistake of the user's, reported in one line."""


#: warnings of the running command, printed as one line when it ends: a run that is refused
#: says only its one line (a warning about a file that is then refused would be a second)
_PENDING_WARNINGS: list = []


def one_line(text: str) -> str:
    """A message as one line: a control character quoted from a damaged file (a newline in a
    cell) is shown escaped, as Python would write it, instead of breaking the line."""
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)


def _flush_warnings(keep: bool) -> None:
    lines = list(dict.fromkeys(_PENDING_WARNINGS)) if keep else []
    _PENDING_WARNINGS.clear()
    if lines:
        click.echo(f"nearbit: warning: {one_line('; '.join(lines))}", err=True)


def report_user_errors(fn):
    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        _PENDING_WARNINGS.clear()
        try:
            out = fn(*args, **kwargs)
        except (StreamError, ScenarioError, ConfigError, UserError) as exc:
            _flush_warnings(False)
            click.echo(f"nearbit: {one_line(str(exc))}", err=True)
            sys.exit(EXIT_USAGE)
        except SystemExit as exc:
            _flush_warnings(exc.code != EXIT_USAGE)
            raise
        except UnicodeDecodeError as exc:
            _flush_warnings(False)
            # a reader without its own check met a file that is not UTF-8 text
            click.echo(f"nearbit: an input file is not UTF-8 text (byte 0x{exc.object[exc.start]:02x} at "
                       f"offset {exc.start}); save it as UTF-8", err=True)
            sys.exit(EXIT_USAGE)
        except BrokenPipeError:  # pragma: no cover - `nearbit ... | head`
            sys.exit(0)
        _flush_warnings(True)
        return out
    return wrapper


def warn(line: str) -> None:
    """A warning line of the running command (printed when it ends, unless it is refused)."""
    _PENDING_WARNINGS.append(line)

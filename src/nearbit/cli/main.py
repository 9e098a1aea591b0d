"""The ``nearbit`` command line (docs/io-contract.md): a thin layer over the Python API.

This module builds the click group, adds the commands (:mod:`.commands`: simulate, process,
settings, evaluate, demo; :mod:`.live_cmd`: live; :mod:`.batch_cmd`: batch; :mod:`.survey_cmds`: field, survey, qc, axial, report) and is the entry
point, :func:`main`. The shared helpers are in :mod:`.errors`, :mod:`.options` and
:mod:`.inputs`; imports go one way, nothing imports this module back.

A user's mistake (a file that is not a stream, a bad option value) is one line on stderr,
``nearbit: <file>: <where>: <what>``, and exit status 2; no traceback.
"""
from __future__ import annotations

import sys

import click
import numpy as np

from .commands import demo, evaluate, process, settings, simulate
from .errors import EXIT_USAGE, one_line
from .batch_cmd import batch
from .live_cmd import live
from .survey_cmds import axial_cmd, field_cmd, qc_cmd, report_cmd, survey_cmd


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="nearbit")
def cli():
    """nearbit: dynamic near-bit surveying (inclination, azimuth, toolface, depth).

    Frames and signs follow the industry/ISCWSA tool frame: z downhole along the axis, y at
    the high side at toolface 0; files in m/s², µT, rad/s, s, m; angles in degrees.
    """


for _command in (simulate, process, live, batch, settings, evaluate, demo, field_cmd, survey_cmd, qc_cmd, axial_cmd, report_cmd):
    cli.add_command(_command)
del _command


def main(argv=None):
    """The `nearbit` command. A mistake in the command line (an unknown option, a value of
    the wrong kind, a folder given as a file) is one line and exit 2, like every other user
    error, not click's usage screen (`nearbit COMMAND --help` shows that)."""
    import signal
    import warnings

    # a stopped run cleans up after itself: SIGTERM unwinds like an exit, so the writers'
    # finally blocks remove their hidden temporaries and no half result is left
    signal.signal(signal.SIGTERM, lambda signum, frame: sys.exit(128 + signum))
    # NaN rows are reported in the status column, not as numpy's warnings on stderr
    warnings.filterwarnings("ignore", category=RuntimeWarning, module=r"numpy(\..*)?")
    np.seterr(all="ignore")
    no_args = getattr(click.exceptions, "NoArgsIsHelpError", ())  # click >= 8.2
    try:
        cli.main(args=argv, prog_name="nearbit", standalone_mode=False)
    except no_args as exc:  # bare `nearbit`: the help
        click.echo(exc.ctx.get_help() if exc.ctx is not None else exc.format_message())
        sys.exit(0)
    except click.UsageError as exc:
        sub = exc.ctx.command_path.split(" ", 1)[1:] if exc.ctx is not None else []
        where = f"{sub[0]}: " if sub else ""
        click.echo(f"nearbit: {where}{one_line(exc.format_message())}", err=True)
        sys.exit(EXIT_USAGE)
    except click.exceptions.Abort:
        click.echo("nearbit: aborted", err=True)
        sys.exit(1)
    except click.exceptions.Exit as exc:
        sys.exit(exc.exit_code)


if __name__ == "__main__":  # pragma: no cover
    main()

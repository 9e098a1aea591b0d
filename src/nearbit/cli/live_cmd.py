"""``nearbit live``: the real-time chain on a stream as it arrives (docs/io-contract.md).

CSV lines, header first, from standard input (``nearbit live -``); result rows on standard
output as they are computed (``--every S`` thins them for a display), and with ``-o`` a tail
file with every row, the same file ``nearbit process`` writes for the same lines
(:mod:`nearbit.streams.live` says where the two may differ). A malformed line is skipped,
counted and named on stderr; the stream goes on. SIGINT and SIGTERM end the run cleanly (the
last rows flushed, the tail file whole); the counts of lines in, rows out and rows dropped
go to stderr at the end and on SIGUSR1.
"""
from __future__ import annotations

import os
import signal
import sys
from pathlib import Path

import click

from .errors import UserError, one_line, report_user_errors
from .inputs import units_and_ranges
from .options import in_range, parse_pair, reference_options, reference_with_dip_sigma, with_unit_options

#: real-time methods (the memory method needs the whole stream)
LIVE_METHODS = ("nearbit", "paper", "direct")
#: at most this many malformed lines are named one by one on stderr; the rest are counted
MAX_NAMED = 20


def _say(line: str) -> None:
    """A warning on stderr at once (a live run has no end to keep it for)."""
    click.echo(f"nearbit: warning: {one_line(line)}", err=True)


class _Stop(Exception):
    """SIGTERM: end the run as at the end of the input."""


class _Output:
    """Rows to one consumer (standard output, the tail file): written whole; a consumer that
    has gone (a closed pipe) costs no row of the others, its rows are counted as dropped."""

    def __init__(self, name, binary_stream, every_s=None):
        self.name = name
        self.out = binary_stream
        self.every_s = every_s
        self.t_next = -float("inf")
        self.sent = self.dropped = self.thinned = 0
        self.gone = False
        self.header_sent = False

    def send(self, result, text, header):
        """result's rows; text: all of them formatted (shared by the outputs that take all)."""
        import numpy as np

        from ..streams.live import format_rows

        n = len(result)
        if self.every_s:
            t = np.asarray(result.time, float)
            keep = np.zeros(n, bool)
            for i, ti in enumerate(t):
                if ti >= self.t_next:
                    keep[i] = True
                    self.t_next = ti + self.every_s
            self.thinned += int(n - keep.sum())
            if not keep.any():
                return
            if not keep.all():
                text = format_rows(result, np.flatnonzero(keep))
                n = int(keep.sum())
        if self.gone:
            self.dropped += n
            return
        try:
            if not self.header_sent:
                self.out.write(header)
                self.header_sent = True
            self.out.write(text)
            self.out.flush()
            self.sent += n
        except (BrokenPipeError, ConnectionError, ValueError, OSError):
            self.gone = True
            self.dropped += n

    def counts(self):
        extra = f", {self.thinned} thinned (--every)" if self.every_s else ""
        return f"{self.name}: {self.sent} row(s) sent, {self.dropped} dropped{extra}"


def _read_header_line(fd) -> str:
    """The first line of fd, read byte by byte (a buffered read would take data lines too)."""
    out = bytearray()
    while True:
        b = os.read(fd, 1)
        if not b or b == b"\n":
            return out.decode("utf-8", errors="replace")
        out += b


@click.command("live")
@click.argument("source")
@click.option("-o", "--output", "tail_path", type=click.Path(dir_okay=False), default=None,
              help="tail file: every row as computed, the same CSV `nearbit process` writes")
@reference_options
@click.option("--accel-offset-m", default="0,0", show_default=True,
              help=f"radial offset RX,RY of the accelerometers, m, each {in_range('--accel-offset-m')}")
@click.option("--method", type=click.Choice(LIVE_METHODS), default="nearbit", show_default=True,
              help="a real-time method")
@click.option("--config", "config_path", type=click.Path(dir_okay=False), default=None,
              help="method settings, TOML with a [paper] or [nearbit] table")
@click.option("--dip-sigma-deg", type=float, default=None,
              help=f"how well the reference dip is known, 1σ degrees, {in_range('--dip-sigma-deg')}")
@click.option("--every", "every_s", type=float, default=None,
              help="at most one row every S seconds of stream time on standard output (the tail file keeps all)")
@with_unit_options
@report_user_errors
def live(source, tail_path, field_ut, dip_deg, declination_deg, lat, lon, date_text, alt_m, model, gravity_ms2,
         accel_offset_m, method, config_path, dip_sigma_deg, every_s, accel_unit, mag_unit, gyro_unit, depth_unit,
         accel_range_g, mag_range_ut, gyro_range_dps):
    """The real-time chain on SOURCE as it arrives: '-' is standard input (CSV lines, header
    first, the columns of `nearbit process`). Rows go to standard output as they are
    computed."""
    import numpy as np

    from ..config import ConfigError, load_config
    from ..streams.io import StreamError
    from ..streams.live import LiveSession

    if source != "-":
        raise UserError(f"{source}: live reads standard input ('-')")
    if every_s is not None and not (np.isfinite(every_s) and every_s > 0):
        raise UserError(f"--every: {every_s!r} is not a positive number of seconds")
    if tail_path is not None and Path(tail_path).suffix.lower() != ".csv":
        raise UserError(f"{tail_path}: the tail file is written as .csv")
    units, ranges = units_and_ranges(accel_unit, mag_unit, gyro_unit, depth_unit, accel_range_g, mag_range_ut,
                                     gyro_range_dps)
    reference = reference_with_dip_sigma(field_ut, dip_deg, declination_deg, lat, lon, date_text, alt_m, model,
                                         gravity_ms2, dip_sigma_deg)
    offset = parse_pair(accel_offset_m, "--accel-offset-m")
    config = None
    if config_path:
        config = load_config(config_path)

    stdin = sys.stdin.buffer
    header = _read_header_line(stdin.fileno())
    if not header.strip():
        raise UserError("<stdin>: empty stream (no header line)")
    try:
        session = LiveSession(header, method, reference, offset, config, units, ranges, source="<stdin>")
    except ConfigError as exc:
        raise UserError(f"{config_path}: {exc}") from None
    for line in session.report.warnings:
        _say(line)
    outputs = [_Output("stdout", sys.stdout.buffer, every_s)]
    tail = None
    if tail_path is not None:
        try:
            tail = open(tail_path, "wb")
        except OSError as exc:
            raise UserError(f"{tail_path}: cannot write: {exc.strerror or exc}") from None
        outputs.append(_Output(f"tail {tail_path}", tail))

    def counts():
        return "; ".join([f"live: {session.counts()}"] + [o.counts() for o in outputs])

    def on_usr1(signum, frame):
        print(counts(), file=sys.stderr, flush=True)

    def on_term(signum, frame):
        raise _Stop()

    old = {s: signal.getsignal(s) for s in (signal.SIGTERM, signal.SIGUSR1)}
    signal.signal(signal.SIGTERM, on_term)
    signal.signal(signal.SIGUSR1, on_usr1)
    named = 0
    stopped = None
    header_text = [None]

    def send(result):
        if result is None:
            return
        from ..streams.live import format_rows, header_line

        if header_text[0] is None:
            header_text[0] = header_line(result)
        text = format_rows(result)
        for o in outputs:
            o.send(result, text, header_text[0])

    fd = stdin.fileno()
    rest = b""
    try:
        try:
            while True:
                # whatever has arrived: the lines that came together are computed together
                chunk = os.read(fd, 1 << 16)
                if not chunk:
                    break
                lines = (rest + chunk).split(b"\n")
                rest = lines.pop()
                for raw in lines:
                    if not session.feed(raw.decode("utf-8", errors="replace")):
                        if named < MAX_NAMED:
                            _say(f"{session.last_problem}; line skipped")
                        named += 1
                try:
                    send(session.take())
                except StreamError as exc:  # a check over the start-up rows (units)
                    raise UserError(str(exc)) from None
            if rest.strip():  # a last line without its newline
                if not session.feed(rest.decode("utf-8", errors="replace")):
                    _say(f"{session.last_problem}; line skipped")
                    named += 1
        except (KeyboardInterrupt, _Stop) as exc:
            stopped = "SIGINT" if isinstance(exc, KeyboardInterrupt) else "SIGTERM"
        send(session.flush())
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        if tail is not None:
            tail.close()
        if named > MAX_NAMED:
            _say(f"<stdin>: {named - MAX_NAMED} more malformed line(s) skipped")
        print(counts() + (f" (stopped by {stopped})" if stopped else ""), file=sys.stderr, flush=True)

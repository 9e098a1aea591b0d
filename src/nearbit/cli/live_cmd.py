"""``nearbit live``: the real-time chain on a stream as it arrives (docs/io-contract.md).

CSV lines, header first, from standard input (``nearbit live -``) or from TCP connections
(``--listen HOST:PORT``, one source at a time: a source that reconnects goes on with the same
stream); result rows as they are computed on standard output or to TCP clients (``--serve
HOST:PORT``), as CSV or WITS level 0 records (``--format wits0``), ``--every S`` thinning them
for a display; with ``-o`` a tail file with every row, the same file ``nearbit process``
writes for the same lines (:mod:`nearbit.streams.live` says where the two may differ). A
malformed line is skipped, counted and named on stderr; the stream goes on. One ``select``
loop drives the input and the clients, so a slow client never holds the chain back
(:mod:`nearbit.streams.live_net`). SIGINT and SIGTERM end the run cleanly (the last rows
flushed, the tail file whole); the counts of lines in, rows out and rows dropped per output
go to stderr at the end and on SIGUSR1.
"""
from __future__ import annotations

import os
import select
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
        from ..streams.live import Thinner

        self.every_s = every_s
        self.thinner = Thinner(every_s) if every_s else None
        self.sent = self.dropped = self.thinned = 0
        self.gone = False
        self.header_sent = False

    def send(self, result, text, header, formatter=None):
        """result's rows; text: all of them formatted (shared by the outputs that take all);
        formatter(result, rows): the text of some of them (for --every)."""

        n = len(result)
        if self.every_s:
            keep = self.thinner.keep(result.time)
            self.thinned += int(n - len(keep))
            if not len(keep):
                return
            if len(keep) < n:
                text = formatter(result, keep)
                n = len(keep)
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


class _Input:
    """Lines of the stream, connection by connection (standard input is one connection):
    the first line of each is its header. Drives the session, says what happens on stderr."""

    def __init__(self, make_session, name):
        self.make_session = make_session
        self.name = name
        self.session = None
        self.names = None
        self.rest = b""
        self.header_seen = False
        self.named = 0

    def start_connection(self):
        self.rest = b""
        self.header_seen = False

    def lines(self, chunk: bytes, final: bool = False):
        """Feed a chunk; returns False when the connection's header is refused."""
        lines = (self.rest + chunk).split(b"\n")
        self.rest = lines.pop()
        if final and self.rest.strip():
            lines.append(self.rest)
            self.rest = b""
        for raw in lines:
            text = raw.decode("utf-8", errors="replace")
            if not self.header_seen:
                if not text.strip():
                    continue
                self.header_seen = True
                if not self._header(text):
                    return False
                continue
            if not self.session.feed(text):
                if self.named < MAX_NAMED:
                    _say(f"{self.session.last_problem}; line skipped")
                self.named += 1
        return True

    def _header(self, text) -> bool:
        import csv

        names = [c.strip() for c in next(csv.reader([text.lstrip("\ufeff")]), [])]
        if self.session is None:
            self.session = self.make_session(text, self.name)  # StreamError: the caller's
            self.names = names
            for line in self.session.report.warnings:
                _say(line)
            return True
        if names != self.names:
            _say(f"{self.name}: line 1 of connection: header {','.join(names)!r} is not the stream's "
                 f"({','.join(self.names)}); connection closed")
            return False
        self.session.line_no += 1  # the header line of a new connection is no sample
        return True


@click.command("live")
@click.argument("source", required=False)
@click.option("--listen", "listen", default=None, metavar="HOST:PORT",
              help="read the stream from TCP connections on this address (loopback when HOST is empty), "
                   "one source at a time; a source that reconnects goes on with the same stream")
@click.option("--serve", "serve", default=None, metavar="HOST:PORT",
              help="send the rows to every TCP client of this address (loopback when HOST is empty) instead of "
                   "standard output; each client gets every row from when it joins")
@click.option("--web", "web", default=None, metavar="HOST:PORT",
              help="serve the rig-floor page on this address (loopback when HOST is empty): toolface dial with "
                   "its trail, inclination and azimuth with σ, rpm, status; any number of browsers")
@click.option("--format", "fmt", type=click.Choice(["csv", "wits0"]), default="csv", show_default=True,
              help="rows as CSV (the RESULT columns) or WITS level 0 records (record 7; README)")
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
              help="at most one row every S seconds of stream time to the display (stdout or each client; "
                   "the tail file keeps all)")
@with_unit_options
@report_user_errors
def live(source, listen, serve, web, fmt, tail_path, field_ut, dip_deg, declination_deg, lat, lon, date_text, alt_m,
         model, gravity_ms2, accel_offset_m, method, config_path, dip_sigma_deg, every_s, accel_unit, mag_unit,
         gyro_unit, depth_unit, accel_range_g, mag_range_ut, gyro_range_dps):
    """The real-time chain on a stream as it arrives: SOURCE '-' is standard input, or
    --listen HOST:PORT a TCP source (CSV lines, header first, the columns of `nearbit
    process`). Rows go to standard output, or to TCP clients with --serve, as they are
    computed."""
    import numpy as np

    from ..api import StreamProcessor
    from ..config import ConfigError, load_config
    from ..streams.io import StreamError
    from ..streams.live import LiveSession, format_rows, format_wits0, header_line
    from ..streams.live_net import RowServer, TcpSource, listening_socket, parse_address
    from ..streams.live_web import DisplayFeed, WebServer

    if (source is None) == (listen is None):
        raise UserError("live reads standard input ('nearbit live -') or a TCP source (--listen HOST:PORT): "
                        "give one")
    if source is not None and source != "-":
        raise UserError(f"{source}: live reads standard input ('-') or --listen HOST:PORT")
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
    try:
        if config_path:
            config = load_config(config_path)
        StreamProcessor(method, reference, offset, config)  # the settings, checked before any input
    except ConfigError as exc:
        raise UserError(f"{config_path}: {exc}") from None
    try:
        tcp = TcpSource(listening_socket(*parse_address(listen, "--listen"), "--listen")) if listen else None
        server = RowServer(listening_socket(*parse_address(serve, "--serve"), "--serve")) if serve else None
        webs = WebServer(listening_socket(*parse_address(web, "--web"), "--web")) if web else None
    except ValueError as exc:
        raise UserError(str(exc)) from None
    if tcp is not None:
        _say(f"{tcp.name}: waiting for the source")
    if server is not None:
        host, port = server.listener.getsockname()[:2]
        _say(f"serving rows on tcp {host}:{port}")
    feed = DisplayFeed() if webs is not None else None
    if webs is not None:
        host, port = webs.listener.getsockname()[:2]
        _say(f"rig-floor page on http://{host}:{port}/")

    inp = _Input(lambda header, name: LiveSession(header, method, reference, offset, config, units, ranges,
                                                  source=name), "<stdin>" if tcp is None else tcp.name)
    outputs = [] if server is not None else [_Output("stdout", sys.stdout.buffer, every_s)]
    tail = None
    if tail_path is not None:
        try:
            tail = open(tail_path, "wb")
        except OSError as exc:
            raise UserError(f"{tail_path}: cannot write: {exc.strerror or exc}") from None
    tail_out = _Output(f"tail {tail_path}", tail) if tail is not None else None

    def counts():
        parts = [f"live: {inp.session.counts() if inp.session else 'no stream yet'}"]
        parts += [o.counts() for o in outputs + ([tail_out] if tail_out else [])]
        if tcp is not None:
            parts.append(f"{tcp.name}: {tcp.connections} connection(s)")
        if server is not None:
            parts += server.counts()
        if webs is not None:
            parts.append(webs.counts())
        return "; ".join(parts)

    def on_usr1(signum, frame):
        print(counts(), file=sys.stderr, flush=True)

    def on_term(signum, frame):
        raise _Stop()

    csv_header = [None]
    display = format_wits0 if fmt == "wits0" else (lambda r, rows=None: format_rows(r, rows))

    def send(result):
        if result is None:
            return
        if csv_header[0] is None:
            csv_header[0] = header_line(result)
        csv_text = format_rows(result)
        shown = csv_text if fmt == "csv" else format_wits0(result)
        shown_header = csv_header[0] if fmt == "csv" else b""
        for o in outputs:
            o.send(result, shown, shown_header, display)
        if tail_out is not None:
            tail_out.send(result, csv_text, csv_header[0])
        if server is not None:
            server.send(shown, shown_header, len(result), every_s, result, display)
        if webs is not None:
            block = inp.session.last_block
            update = feed.update(result, None if block is None else block.gyr[:, 2])
            if update is not None:
                webs.publish(update)

    def step(chunk, final=False):
        try:
            ok = inp.lines(chunk, final)
            send(inp.session.take() if inp.session else None)
        except StreamError as exc:
            if tcp is None:
                raise UserError(str(exc)) from None
            _say(f"{exc}; connection closed")  # a source's bad header: the next may do better
            ok = False
        return ok

    old = {s: signal.getsignal(s) for s in (signal.SIGTERM, signal.SIGUSR1)}
    signal.signal(signal.SIGTERM, on_term)
    signal.signal(signal.SIGUSR1, on_usr1)
    stopped = None
    failed = False
    try:
        try:
            if tcp is None:
                # the header alone first: a bad one is refused before anything is written
                first = _read_header_line(sys.stdin.buffer.fileno())
                if not first.strip():
                    raise UserError("<stdin>: empty stream (no header line)")
                step(first.encode() + b"\n")
            while True:
                watch = [tcp.fileno_to_watch()] if tcp is not None else [sys.stdin.buffer.fileno()]
                if server is not None:
                    watch += [server.listener] + [c.sock for c in server.clients]
                if webs is not None:
                    watch += [webs.listener] + webs.sockets()
                wants = (server.wants_write() if server else []) + (webs.wants_write() if webs else [])
                ready, writable, _ = select.select(watch, wants, [], 0.25 if webs is not None else 1.0)
                if webs is not None:
                    if webs.listener in ready:
                        webs.accept()
                    webs.on_readable(ready)
                    webs.flush()
                    if feed.state is not None and feed.state is not webs.last:
                        webs.publish(feed.state)  # the latest rows while the input is quiet
                if server is not None:
                    if server.listener in ready:
                        server.accept()
                    server.poll_closed(ready)
                    if writable:
                        server.flush()
                if tcp is None:
                    if sys.stdin.buffer.fileno() in ready:
                        # whatever has arrived: the lines that came together are computed together
                        chunk = os.read(sys.stdin.buffer.fileno(), 1 << 16)
                        if not chunk:
                            step(b"", final=True)
                            break
                        step(chunk)
                    continue
                if tcp.fileno_to_watch() not in ready and not (tcp.conn is None and tcp.listener in ready):
                    continue
                event = tcp.on_readable()
                if event is None:
                    continue
                kind, what = event
                if kind == "open":
                    inp.start_connection()
                    _say(f"{tcp.name}: source {what[0]}:{what[1]} connected")
                elif kind == "data":
                    if not step(what) and tcp.conn is not None:
                        tcp.conn.close()
                        tcp.conn = None
                else:
                    step(b"", final=True)
                    _say(f"{tcp.name}: source {what[0]}:{what[1]} disconnected; waiting for it to reconnect")
        except (KeyboardInterrupt, _Stop) as exc:
            stopped = "SIGINT" if isinstance(exc, KeyboardInterrupt) else "SIGTERM"
        if inp.session is not None:
            send(inp.session.flush())
    except UserError:
        failed = True  # one line, no counts: nothing was read
        raise
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        if tail is not None:
            tail.close()
        if server is not None:
            server.close()
        if webs is not None:
            webs.close()
        if tcp is not None:
            tcp.close()
        if inp.named > MAX_NAMED:
            _say(f"{inp.name}: {inp.named - MAX_NAMED} more malformed line(s) skipped")
        if not failed:
            print(counts() + (f" (stopped by {stopped})" if stopped else ""), file=sys.stderr, flush=True)

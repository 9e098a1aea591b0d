"""`nearbit live`: the real-time chain on a stream as it arrives (stdin), against `process`."""
from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from conftest import run_cli
from nearbit.streams.live import STARTUP_ROWS, LiveSession, format_rows, header_line


@pytest.fixture(scope="module")
def lab_run(tmp_path_factory):
    """16 s of the shipped lab scenario (rotating, 1-3 g, 200 Hz) as CSV, its `process` result
    file and the reference options."""
    d = tmp_path_factory.mktemp("live")
    r = run_cli("simulate", "lab", "--out", d, "--duration-s", "16")
    assert r.returncode == 0, r.stderr
    ref = json.loads((d / "run.json").read_text())["reference"]
    opts = ["--field-ut", ref["total_ut"], "--dip-deg", ref["dip_deg"], "--declination-deg",
            ref["declination_deg"], "--dip-sigma-deg", 0, "--accel-offset-m", "0.01,0"]
    r = run_cli("process", d / "sensors.csv", "-o", d / "proc.csv", *opts)
    assert r.returncode == 0, r.stderr
    return d, [str(o) for o in opts]


def live_proc(opts, *extra):
    return subprocess.Popen([sys.executable, "-m", "nearbit.cli.main", "live", "-", *opts, *map(str, extra)],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE)


def drain(stream, into):
    """Read a pipe to the end in a thread (so the child never blocks on a full pipe)."""
    t = threading.Thread(target=lambda: into.append(stream.read()), daemon=True)
    t.start()
    return t


def test_session_rows_equal_process_line_by_line_and_in_bursts(lab_run):
    """The rows of lines fed one at a time, and in bursts of arbitrary size, are the bytes of
    the process result file."""
    import nearbit
    from nearbit.streams.io import read_stream

    d, _ = lab_run
    want = (d / "proc.csv").read_bytes()
    ref = nearbit.ReferenceField(**{k: v for k, v in json.loads((d / "run.json").read_text())["reference"].items()})
    lines = (d / "sensors.csv").read_text().splitlines()
    rng = np.random.default_rng(3)
    for burst in (1, None):
        s = LiveSession(lines[0], "nearbit", ref, (0.01, 0.0))
        parts = []
        i = 1
        while i < len(lines):
            n = 1 if burst else int(rng.integers(1, 40))
            for line in lines[i:i + n]:
                assert s.feed(line)
            i += n
            r = s.take()
            if r is not None:
                parts.append(r)
        if (r := s.flush()) is not None:
            parts.append(r)
        got = header_line(parts[0]) + b"".join(format_rows(p) for p in parts)
        assert got == want
        assert s.rows_out == len(lines) - 1 and s.malformed == 0
    # the first rows leave together once the start-up samples are in
    s = LiveSession(lines[0], "nearbit", ref, (0.01, 0.0))
    for line in lines[1:STARTUP_ROWS]:
        s.feed(line)
        assert s.take() is None
    s.feed(lines[STARTUP_ROWS])
    assert len(s.take()) == STARTUP_ROWS
    stream, _ = read_stream(d / "sensors.csv")
    assert len(stream) == len(lines) - 1


def test_cli_stdout_and_tail_equal_process(lab_run, tmp_path):
    d, opts = lab_run
    tail = tmp_path / "tail.csv"
    r = subprocess.run([sys.executable, "-m", "nearbit.cli.main", "live", "-", *opts, "-o", str(tail)],
                       stdin=open(d / "sensors.csv", "rb"), capture_output=True, timeout=120)
    assert r.returncode == 0, r.stderr
    want = (d / "proc.csv").read_bytes()
    assert r.stdout == want
    assert tail.read_bytes() == want
    n = want.count(b"\n") - 1
    assert f"{n} line(s) in, {n} row(s) computed, 0 malformed".encode() in r.stderr


def test_malformed_lines_are_named_counted_and_skipped(lab_run, tmp_path):
    """Bad lines in the middle of a stream: each named by line on stderr, counted, skipped;
    the rows of the good lines are those of process on the file without them."""
    d, opts = lab_run
    lines = (d / "sensors.csv").read_bytes().split(b"\n")
    bad = [b"garbage", b"1,2,3", lines[300].replace(b",", b",x", 1), lines[299]]  # the last: time repeats
    feed = lines[:400] + bad + lines[400:]
    p = live_proc(opts, "-o", tmp_path / "tail.csv")
    out, err = p.communicate(b"\n".join(feed), timeout=120)
    assert p.returncode == 0, err
    want = (d / "proc.csv").read_bytes()
    assert out == want
    text = err.decode()
    for k, what in enumerate(("1 fields, the header has 10", "3 fields, the header has 10",
                              "is not a number", "time not strictly increasing")):
        assert f"<stdin>: line {401 + k}" in text and what in text.split(f"line {401 + k}", 1)[1].split("\n")[0]
    assert "4 malformed line(s) skipped" in text


def test_a_pause_is_a_gap_then_the_chain_goes_on(lab_run):
    """Samples stop for 2 s (stream time) and come back: the first row after the pause is
    flagged time_gap, and the chain re-acquires (rows with angles again)."""
    import nearbit

    d, _ = lab_run
    ref = nearbit.ReferenceField(**json.loads((d / "run.json").read_text())["reference"])
    lines = (d / "sensors.csv").read_text().splitlines()
    s = LiveSession(lines[0], "nearbit", ref, (0.01, 0.0))
    parts = []
    cut = 1800  # 9 s: the estimate is up (the lab warm-up is about 7 s)
    for k, line in enumerate(lines[1:], start=1):
        if k > cut:
            t, rest = line.split(",", 1)
            line = f"{float(t) + 2.0!r},{rest}"
        s.feed(line)
        if (r := s.take()) is not None:
            parts.append(r)
    rows = np.concatenate([p.status for p in parts])
    inc = np.concatenate([p.inc for p in parts])
    assert "time_gap" in str(rows[cut])
    assert not any("time_gap" in str(x) for x in rows[cut + 1:])
    assert np.isfinite(inc[cut - 50:cut]).all()
    assert np.isfinite(inc[-50:]).all()


def test_every_thins_stdout_not_the_tail(lab_run, tmp_path):
    from nearbit.streams.results import read_result

    d, opts = lab_run
    tail = tmp_path / "tail.csv"
    r = subprocess.run([sys.executable, "-m", "nearbit.cli.main", "live", "-", *opts, "-o", str(tail),
                        "--every", "0.5"], stdin=open(d / "sensors.csv", "rb"), capture_output=True, timeout=120)
    assert r.returncode == 0, r.stderr
    (tmp_path / "out.csv").write_bytes(r.stdout)
    t = read_result(tmp_path / "out.csv").time
    assert len(t) == 32  # 16 s at one row every 0.5 s
    assert np.all(np.diff(t) >= 0.5 - 1e-9)
    assert tail.read_bytes() == (d / "proc.csv").read_bytes()
    assert b"thinned (--every)" in r.stderr


def test_sigterm_and_sigint_flush_and_leave_a_valid_tail(lab_run, tmp_path):
    """Half the stream, then a signal: exit 0, every row of the lines sent is in the tail
    file (a valid CSV, the first rows of process's), the counts on stderr; SIGUSR1 prints
    the counts while running."""
    from nearbit.streams.results import read_result

    d, opts = lab_run
    lines = (d / "sensors.csv").read_bytes().split(b"\n")
    want = (d / "proc.csv").read_bytes().split(b"\n")
    for sig in (signal.SIGTERM, signal.SIGINT):
        tail = tmp_path / f"tail{int(sig)}.csv"
        p = live_proc(opts, "-o", tail)
        got = []
        reader = drain(p.stdout, got)
        p.stdin.write(b"\n".join(lines[:501]) + b"\n")
        p.stdin.flush()
        deadline = time.time() + 60
        while time.time() < deadline and (not tail.exists() or tail.read_bytes().count(b"\n") < 501):
            time.sleep(0.05)
        p.send_signal(signal.SIGUSR1)
        time.sleep(0.3)
        p.send_signal(sig)
        p.wait(timeout=60)
        reader.join(timeout=10)
        err = p.stderr.read().decode()
        assert p.returncode == 0, err
        assert "500 line(s) in, 500 row(s) computed" in err
        assert f"stopped by {'SIGTERM' if sig == signal.SIGTERM else 'SIGINT'}" in err
        assert err.count("live: 500 line(s) in") == 2  # SIGUSR1, then the end
        assert tail.read_bytes() == b"\n".join(want[:501]) + b"\n"
        assert len(read_result(tail).time) == 500
        assert got[0] == tail.read_bytes()


@pytest.mark.parametrize("header,message", [
    (b"", "empty stream"),
    (b"time_s,acc_x,acc_y\n1,2,3\n", "missing columns"),
    (b"time_s;acc_x;acc_y;acc_z;mag_x;mag_y;mag_z;gyr_x;gyr_y;gyr_z\n", "semicolon-separated"),
])
def test_bad_header_is_one_line_exit_2(lab_run, header, message):
    _, opts = lab_run
    p = live_proc(opts)
    out, err = p.communicate(header, timeout=60)
    assert p.returncode == 2
    assert message in err.decode() and len(err.decode().strip().splitlines()) == 1
    assert b"Traceback" not in err


def test_live_refuses_the_memory_method_and_bad_every(lab_run):
    _, opts = lab_run
    r = run_cli("live", "-", *opts, "--method", "nearbit-offline")
    assert r.returncode == 2 and "nearbit-offline" in r.stderr
    r = run_cli("live", "-", *opts, "--every", "-1")
    assert r.returncode == 2 and "--every" in r.stderr


def test_row_text_is_pyarrows_for_any_double():
    """format_double writes what pyarrow's CSV writer writes (the result file's text), on
    values over the whole double range, the thresholds of the two notations and the ends."""
    import io

    import pyarrow as pa
    import pyarrow.csv as pacsv

    from nearbit.streams.live import format_double

    rng = np.random.default_rng(7)
    vals = rng.normal(size=60000) * 10.0 ** rng.integers(-320, 308, 60000).astype(float)
    vals = np.concatenate([vals, rng.normal(size=40000) * 10.0 ** rng.integers(-9, 12, 40000).astype(float),
                           [0.0, -0.0, 1.0, -1.0, 1e-6, 9.999999999999999e-7, 1e10, 9999999999.999998, 5e-324,
                            1.7976931348623157e308, 2.0 ** 53, 0.1, 100.0, 123456789.0, np.inf, -np.inf]])
    vals = vals[np.isfinite(vals) | np.isinf(vals)]
    buf = io.BytesIO()
    pacsv.write_csv(pa.table({"x": pa.array(vals)}), buf,
                    write_options=pacsv.WriteOptions(include_header=False, quoting_style="none"))
    want = buf.getvalue().decode().split("\n")[:-1]
    got = [format_double(v) for v in vals.tolist()]
    bad = [(v, w, g) for v, w, g in zip(vals, want, got) if w != g]
    assert not bad, bad[:5]
    assert format_double(float("nan")) == ""


# ---------------------------------------------------------------- TCP (real loopback sockets)
import os  # noqa: E402
import re  # noqa: E402
import socket  # noqa: E402


class _LiveServer:
    """`nearbit live --listen 127.0.0.1:0 --serve 127.0.0.1:0 ...` with its ports read from
    its stderr."""

    def __init__(self, opts, *extra, env=None):
        self.p = subprocess.Popen([sys.executable, "-m", "nearbit.cli.main", "live", "--listen", "127.0.0.1:0",
                                   "--serve", "127.0.0.1:0", *opts, *map(str, extra)],
                                  stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                  env={**os.environ, **(env or {})})
        self.err = b""
        self.src_port = self.srv_port = None
        deadline = time.time() + 60
        while time.time() < deadline and (self.src_port is None or self.srv_port is None):
            line = self.p.stderr.readline()
            self.err += line
            m = re.search(rb"tcp 127\.0\.0\.1:(\d+): waiting for the source", line)
            if m:
                self.src_port = int(m.group(1))
            m = re.search(rb"serving rows on tcp 127\.0\.0\.1:(\d+)", line)
            if m:
                self.srv_port = int(m.group(1))
        assert self.src_port and self.srv_port, self.err
        self._rest = []
        threading.Thread(target=lambda: self._rest.append(self.p.stderr.read()), daemon=True).start()

    def client(self, rcvbuf=None):
        c = socket.socket()
        if rcvbuf:
            c.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
        c.connect(("127.0.0.1", self.srv_port))
        return c

    def source(self):
        return socket.create_connection(("127.0.0.1", self.src_port))

    def send(self, data: bytes):
        """One source connection that sends ``data`` and closes."""
        src = self.source()
        src.sendall(data)
        src.close()

    def stop(self):
        self.p.send_signal(signal.SIGTERM)
        self.p.wait(timeout=60)
        time.sleep(0.2)
        return (self.err + b"".join(self._rest)).decode()


def _read_all(sock, into):
    def run():
        chunks = []
        while True:
            b = sock.recv(1 << 16)
            if not b:
                break
            chunks.append(b)
        into.append(b"".join(chunks))
    t = threading.Thread(target=run, daemon=True)
    t.start()
    return t


def _wait_rows(path, n, timeout=60):
    deadline = time.time() + timeout
    while time.time() < deadline:
        if path.exists() and path.read_bytes().count(b"\n") >= n + 1:
            return
        time.sleep(0.05)
    raise AssertionError(f"{path}: fewer than {n} rows after {timeout} s")


def test_tcp_source_reconnects_and_clients_get_rows_from_when_they_join(lab_run, tmp_path):
    """The source sends the first half, disconnects, reconnects (header again) and sends the
    rest: the stream goes on as one; a client there from the start gets the bytes of
    process, a client that joins midway gets the header and every row from then on, and the
    tail file is process's."""
    d, opts = lab_run
    tail = tmp_path / "tail.csv"
    srv = _LiveServer(opts, "-o", tail)
    want = (d / "proc.csv").read_bytes()
    lines = (d / "sensors.csv").read_bytes().split(b"\n")
    body = [l for l in lines[1:] if l]
    early, got_early = srv.client(), []
    t_early = _read_all(early, got_early)
    time.sleep(0.3)
    src = srv.source()
    src.sendall(lines[0] + b"\n" + b"\n".join(body[:1500]) + b"\n")
    _wait_rows(tail, 1500)
    src.close()
    time.sleep(0.3)
    late, got_late = srv.client(), []
    t_late = _read_all(late, got_late)
    time.sleep(0.3)
    srv.send(lines[0] + b"\n" + b"\n".join(body[1500:]) + b"\n")
    _wait_rows(tail, len(body))
    err = srv.stop()
    t_early.join(10)
    t_late.join(10)
    assert srv.p.returncode == 0, err
    assert tail.read_bytes() == want
    assert got_early[0] == want
    rows = want.split(b"\n")
    late_rows = got_late[0].split(b"\n")
    assert late_rows[0] == rows[0]  # the header first
    k = rows.index(late_rows[1])
    assert k >= 1500 and late_rows[1:] == rows[k:]
    assert "disconnected; waiting for it to reconnect" in err and "2 connection(s)" in err
    assert f"{len(body)} line(s) in, {len(body)} row(s) computed" in err


def test_a_client_that_does_not_read_never_holds_the_chain(lab_run, tmp_path):
    """A client connects and never reads: its rows beyond a small buffer are dropped and
    counted; the other client and the tail get every row."""
    d, opts = lab_run
    tail = tmp_path / "tail.csv"
    srv = _LiveServer(opts, "-o", tail, env={"NEARBIT_LIVE_CLIENT_BUFFER_BYTES": "20000"})
    want = (d / "proc.csv").read_bytes()
    stuck = srv.client(rcvbuf=4096)
    good, got = srv.client(), []
    t = _read_all(good, got)
    time.sleep(0.3)
    srv.send((d / "sensors.csv").read_bytes())
    _wait_rows(tail, want.count(b"\n") - 1)
    err = srv.stop()
    t.join(10)
    assert srv.p.returncode == 0, err
    assert got[0] == want and tail.read_bytes() == want
    drops = [int(x) for x in re.findall(r"client 127\.0\.0\.1:\d+: \d+ row\(s\) queued, (\d+) dropped", err)]
    assert len(drops) == 2 and max(drops) > 0 and min(drops) == 0, err
    stuck.close()


def test_wits0_records_carry_the_rows(lab_run, tmp_path):
    """--format wits0: one record per row ('&&', items, '!!', CR LF), inclination (0713),
    azimuth (0715), toolfaces (0716/0717) as the rows have them, an angle without an
    estimate left out, the status in 0712; --every thins them."""
    from nearbit.streams.results import read_result

    d, opts = lab_run
    srv = _LiveServer(opts, "--format", "wits0", "--every", "0.1")
    c, got = srv.client(), []
    t = _read_all(c, got)
    time.sleep(0.3)
    srv.send((d / "sensors.csv").read_bytes())
    time.sleep(3.0)
    srv.stop()
    t.join(10)
    text = got[0].decode("ascii")
    records = text.split("&&\r\n")[1:]
    assert all(r.endswith("!!\r\n") for r in records)
    res = read_result(d / "proc.csv")
    assert len(records) == 160  # 16 s, one every 0.1 s
    idx = np.searchsorted(res.time, np.arange(160) * 0.1 - 1e-9)
    for rec, i in zip(records, idx):
        items = {ln[:4]: ln[4:] for ln in rec[:-4].split("\r\n") if ln}
        assert items["0712"] == str(res.status[i])[:8]
        for item, col, tol in (("0713", res.inc, 0.0051), ("0715", res.azi, 0.0051), ("0717", res.gtf, 0.051)):
            if np.isfinite(col[i]):
                assert abs(float(items[item]) - col[i]) <= tol  # 2 and 1 decimals
            else:
                assert item not in items
    assert any("0713" in r for r in records) and any("0713" not in r for r in records)


def test_tcp_malformed_lines_a_pause_a_client_that_leaves_and_sigint(lab_run, tmp_path):
    """Over loopback sockets: malformed lines are named and skipped, the stream goes on; the
    source pauses (2 s of wall clock, 2 s of stream time missing) and the row after it is a
    time_gap, then angles again; a client that disconnects midway is counted gone and the
    other gets every row; SIGINT ends the run with the tail file whole."""
    from nearbit.streams.results import read_result

    d, opts = lab_run
    tail = tmp_path / "tail.csv"
    srv = _LiveServer(opts, "-o", tail)
    lines = (d / "sensors.csv").read_bytes().split(b"\n")
    header, body = lines[0], [l for l in lines[1:] if l]
    shifted = []
    for k, l in enumerate(body):
        if k >= 1800:
            t, rest = l.split(b",", 1)
            l = repr(float(t) + 2.0).encode() + b"," + rest
        shifted.append(l)
    stay, got = srv.client(), []
    t_stay = _read_all(stay, got)
    leave = srv.client()
    time.sleep(0.3)
    src = srv.source()
    src.sendall(header + b"\n" + b"\n".join(shifted[:900]) + b"\nnot,a,sample\n" + b"\n".join(shifted[900:1800]) + b"\n")
    _wait_rows(tail, 1800)
    leave.close()
    time.sleep(2.0)  # the pause
    src.sendall(b"\n".join(shifted[1800:]) + b"\n")
    src.close()
    _wait_rows(tail, len(body))
    srv.p.send_signal(signal.SIGINT)
    srv.p.wait(timeout=60)
    time.sleep(0.2)
    err = (srv.err + b"".join(srv._rest)).decode()
    t_stay.join(10)
    assert srv.p.returncode == 0, err
    assert "line 902: 3 fields, the header has 10; line skipped" in err
    assert f"{len(body) + 1} line(s) in, {len(body)} row(s) computed, 1 malformed" in err
    assert "stopped by SIGINT" in err and "(gone)" in err
    res = read_result(tail)
    assert len(res.time) == len(body)
    assert "time_gap" in str(res.status[1800])
    assert np.isfinite(res.inc[1750:1800]).all() and np.isfinite(res.inc[-50:]).all()
    assert got[0] == tail.read_bytes()


def test_bad_addresses_are_one_line_exit_2(lab_run):
    _, opts = lab_run
    for args, what in ((["--listen", "127.0.0.1:notaport"], "is not HOST:PORT"),
                       (["--listen", "127.0.0.1:70000"], "port 70000"),
                       (["-", "--serve", "192.0.2.1:5000"], "cannot listen on 192.0.2.1:5000"),
                       (["-", "--listen", ":5000"], "give one")):
        r = run_cli("live", *args, *opts)
        assert r.returncode == 2 and what in r.stderr and len(r.stderr.strip().splitlines()) == 1, (args, r.stderr)


def test_display_feed_is_green_only_for_ok_rows():
    """The page's state: 'ok' only for an ok row, 'alarm' for a disturbed field or a rejected
    sample; any other status is neither (the page shows it amber)."""
    from nearbit.streams.live_web import DisplayFeed
    from nearbit.streams.results import SurveyResult

    for status, ok, alarm in (("ok", True, False), ("mag_disturbed", False, True), ("outlier", False, True),
                              ("no_heading", False, False), ("near_vertical", False, False)):
        r = SurveyResult(time=np.array([1.0]), inc=np.array([10.0]), azi=np.array([20.0]), gtf=np.array([30.0]),
                         mtf=np.array([40.0]), status=np.array([status], dtype=object))
        s = DisplayFeed().update(r)
        assert (s["ok"], s["alarm"]) == (ok, alarm), status

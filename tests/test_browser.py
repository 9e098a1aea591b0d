"""The report and the live page in a real browser (headless Chromium over the DevTools
protocol, tests/cdp.py): they render, and what they show is what was sent, read back from
the page. Skipped where no Chromium is installed."""
from __future__ import annotations

import json
import re
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from cdp import Browser, find_chromium
from conftest import run_cli

pytestmark = pytest.mark.skipif(find_chromium() is None, reason="no chromium")


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    d = tmp_path_factory.mktemp("browser")
    r = run_cli("simulate", "lab", "--out", d, "--duration-s", "14")
    assert r.returncode == 0, r.stderr
    ref = json.loads((d / "run.json").read_text())["reference"]
    opts = ["--field-ut", ref["total_ut"], "--dip-deg", ref["dip_deg"], "--declination-deg", ref["declination_deg"],
            "--dip-sigma-deg", 0, "--accel-offset-m", "0.01,0"]
    r = run_cli("process", d / "sensors.csv", "-o", d / "RESULT.csv", *opts)
    assert r.returncode == 0, r.stderr
    return d, [str(o) for o in opts]


def test_report_renders_the_values_it_was_given(lab, tmp_path):
    pytest.importorskip("plotly")
    from nearbit.streams.results import read_result
    from nearbit.survey.report import MAX_POINTS

    d, _ = lab
    out = tmp_path / "report.html"
    r = run_cli("report", d / "RESULT.csv", "-o", out, "--sensors", d / "sensors.csv")
    assert r.returncode == 0, r.stderr
    res = read_result(d / "RESULT.csv")
    b = Browser()
    try:
        b.open(out.as_uri())
        b.wait_for("document.querySelectorAll('.main-svg').length >= 2")
        # the plotted inclination, as plotly holds it in the page, is the result's
        shown = b.eval("Array.from(document.getElementById('fig-0')._fullData.find(t => t.name === 'inc').y)")
        k = max(1, int(np.ceil(len(res) / MAX_POINTS)))
        y = np.array([np.nan if v is None else v for v in shown], float)
        np.testing.assert_allclose(y, res.inc[::k], atol=1e-9, equal_nan=True)
        # drawn: a line for each angle and its band, and y ticks that span the inclination
        assert b.eval("document.querySelectorAll('#fig-0 .scatterlayer .trace').length") >= 8
        ticks = [float(t.replace("\u2212", "-")) for t in
                 b.eval("Array.from(document.querySelectorAll('#fig-0 .yaxislayer-above .ytick text'))"
                        ".map(e => e.textContent)") if re.fullmatch(r"[\u2212\-]?\d+(\.\d+)?", t)]
        assert ticks and min(ticks) <= np.nanmax(res.inc) and max(ticks) >= np.nanmin(res.inc)
        # the status timeline names every status word of the rows
        cats = b.eval("Array.from(document.querySelectorAll('.js-plotly-plot')).find(g => (g._fullLayout.title.text "
                      "|| '').startsWith('status'))._fullLayout.yaxis._categories")
        words = {w for s in res.status for w in str(s).split("+")}
        assert words <= set(cats)
        assert b.eval("document.querySelectorAll('table.qc tr').length") >= 2
    finally:
        b.close()


def _live_with_web(opts, tail):
    p = subprocess.Popen([sys.executable, "-m", "nearbit.cli.main", "live", "--listen", "127.0.0.1:0", "--web",
                          "127.0.0.1:0", "-o", str(tail), *opts], stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                         stderr=subprocess.PIPE)
    err, src, web = b"", None, None
    deadline = time.time() + 60
    while time.time() < deadline and (src is None or web is None):
        line = p.stderr.readline()
        err += line
        m = re.search(rb"tcp 127\.0\.0\.1:(\d+): waiting", line)
        src = int(m.group(1)) if m else src
        m = re.search(rb"rig-floor page on http://127\.0\.0\.1:(\d+)/", line)
        web = int(m.group(1)) if m else web
    assert src and web, err
    rest = []
    threading.Thread(target=lambda: rest.append(p.stderr.read()), daemon=True).start()
    return p, src, web, rest


def test_live_page_shows_the_rows_sent_to_two_browsers(lab, tmp_path):
    """Two browsers watch the live page while a stream comes in over TCP: each shows the
    inclination, azimuth, toolface (the dial's needle) and status of a row the chain
    computed (the tail file's row at the time the page shows)."""
    from nearbit.streams.results import read_result

    d, opts = lab
    tail = tmp_path / "tail.csv"
    p, src_port, web_port, rest = _live_with_web(opts, tail)
    browsers = []
    try:
        for _ in range(2):
            b = Browser(width=1000, height=700)
            b.open(f"http://127.0.0.1:{web_port}/")
            b.wait_for("document.getElementById('banner') !== null")
            browsers.append(b)
        src = socket.create_connection(("127.0.0.1", src_port))
        src.sendall((d / "sensors.csv").read_bytes())
        src.close()
        n = len(read_result(d / "RESULT.csv").time)
        deadline = time.time() + 60
        while time.time() < deadline and (not tail.exists() or tail.read_bytes().count(b"\n") < n + 1):
            time.sleep(0.1)
        time.sleep(1.0)
        res = read_result(tail)
        for b in browsers:
            b.wait_for("Number(document.body.getAttribute('data-updates') || 0) >= 2")
            b.wait_for(f"Math.abs(Number(document.getElementById('t').textContent) - {res.time[-1]}) < 0.01")
            shown = b.eval("({t: document.getElementById('t').textContent, inc: document.getElementById('inc')"
                           ".textContent, azi: document.getElementById('azi').textContent, tf: document"
                           ".getElementById('needle').getAttribute('data-toolface'), kind: document.getElementById("
                           "'tfkind').textContent, status: document.getElementById('banner').textContent, cls: "
                           "document.getElementById('banner').className, trail: document.getElementById('trail')"
                           ".childElementCount})")
            i = int(np.argmin(np.abs(res.time - float(shown["t"]))))
            assert abs(float(shown["inc"]) - res.inc[i]) <= 0.006
            assert abs(float(shown["azi"]) - res.azi[i]) <= 0.006
            tf = res.mtf[i] if shown["kind"] == "MTF" else res.gtf[i]
            assert shown["kind"] == ("MTF" if res.inc[i] < 5.0 else "GTF")
            assert abs(float(shown["tf"]) - tf) <= 0.051
            assert shown["status"] == str(res.status[i])
            st = str(res.status[i])
            assert shown["cls"] == ("alarm" if "mag_disturbed" in st else "ok" if st == "ok" else "caution")
            assert shown["trail"] >= 10
    finally:
        for b in browsers:
            b.close()
        p.terminate()
        p.wait(timeout=30)
    time.sleep(0.2)
    assert "2 page(s) served" in b"".join(rest).decode()

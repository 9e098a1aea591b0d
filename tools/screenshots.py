"""The screenshots in docs/: the report of the shipped field scenario and the live page fed
by the lab scenario over a loopback socket, taken with headless Chromium
(tests/cdp.py).

    python tools/screenshots.py   # writes docs/report.png, docs/report-trajectory.png, docs/live.png
"""
from __future__ import annotations

import json
import re
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
from cdp import Browser  # noqa: E402


def nearbit(*args, cwd=None):
    r = subprocess.run([sys.executable, "-m", "nearbit.cli.main", *map(str, args)], capture_output=True, text=True,
                       cwd=cwd)
    if r.returncode:
        raise SystemExit(r.stderr)
    return r


def main() -> int:
    docs = ROOT / "docs"
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        nearbit("simulate", "field", "--out", tmp / "field")
        ref = json.loads((tmp / "field" / "run.json").read_text())
        rr = ref["reference"]
        opts = ["--field-ut", rr["total_ut"], "--dip-deg", rr["dip_deg"], "--declination-deg", rr["declination_deg"],
                "--dip-sigma-deg", 0, "--accel-offset-m", ",".join(map(str, ref["accel_offset_m"]))]
        nearbit("process", "sensors.csv", "-o", "RESULT.csv", *opts, cwd=tmp / "field")
        nearbit("report", "RESULT.csv", "-o", "report.html", "--sensors", "sensors.csv", cwd=tmp / "field")
        b = Browser(width=1280, height=1700)
        b.open((tmp / "field" / "report.html").as_uri())
        b.wait_for("document.querySelectorAll('.main-svg').length >= 5", timeout=60)
        time.sleep(1.0)
        b.screenshot(docs / "report.png", full_page=False)
        # the trajectory views with their uncertainty ellipses, further down the page
        b.eval("document.getElementById('uncertainty').scrollIntoView()")
        time.sleep(0.5)
        b.screenshot(docs / "report-trajectory.png", full_page=False)
        b.close()

        nearbit("simulate", "lab", "--out", tmp / "lab", "--duration-s", "30")
        lr = json.loads((tmp / "lab" / "run.json").read_text())["reference"]
        p = subprocess.Popen([sys.executable, "-m", "nearbit.cli.main", "live", "--listen", "127.0.0.1:0", "--web",
                              "127.0.0.1:0", "--field-ut", str(lr["total_ut"]), "--dip-deg", str(lr["dip_deg"]),
                              "--accel-offset-m", "0.01,0"], stderr=subprocess.PIPE, stdout=subprocess.DEVNULL)
        src = web = None
        while src is None or web is None:
            line = p.stderr.readline()
            m = re.search(rb"tcp 127\.0\.0\.1:(\d+): waiting", line)
            src = int(m.group(1)) if m else src
            m = re.search(rb"page on http://127\.0\.0\.1:(\d+)/", line)
            web = int(m.group(1)) if m else web
        b = Browser(width=1000, height=600)
        b.open(f"http://127.0.0.1:{web}/")
        lines = (tmp / "lab" / "sensors.csv").read_bytes().split(b"\n")
        s = socket.create_connection(("127.0.0.1", src))
        s.sendall(lines[0] + b"\n")
        for i in range(1, len(lines), 40):  # at about the stream's pace, so the trail is a real one
            s.sendall(b"\n".join(lines[i:i + 40]) + b"\n")
            time.sleep(0.02)
        b.wait_for("Number(document.body.getAttribute('data-updates') || 0) >= 5")
        time.sleep(0.5)
        b.screenshot(docs / "live.png", full_page=False)
        b.close()
        s.close()
        p.terminate()
        p.wait()
    print(f"wrote {docs / 'report.png'}, {docs / 'report-trajectory.png'} and {docs / 'live.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

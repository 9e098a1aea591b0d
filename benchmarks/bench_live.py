"""Benchmark: latency of `nearbit live` from a line's arrival to its row leaving.

Feeds a simulated lab stream (rotating, 1-3 g) to `nearbit live -` through a pipe at the
stream's own pace (100 Hz and 1 kHz: the lab physics resampled by the simulator's rate), and
reads the rows as they come; the latency of a row is the time from writing its line to
reading its row. Prints the 50th/99th percentile and the largest latency, the rate kept up
and whether a backlog grew (the latency of the last tenth against the first).
Goal (issue 11): under 2 ms at the 99th percentile, no growing backlog.

    python benchmarks/bench_live.py [--seconds 20] [--rates 100 1000]
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np


def stream_lines(rate_hz: float, seconds: float, folder: Path):
    import dataclasses

    from nearbit.sim import load_scenario, simulate
    from nearbit.streams.io import write_stream

    sc = dataclasses.replace(load_scenario("lab"), sample_rate_hz=rate_hz)
    stream, _ = simulate(sc, seconds + 10.0)
    path = folder / f"sensors_{int(rate_hz)}.csv"
    write_stream(stream, path)
    return path.read_bytes().split(b"\n"), stream.reference


def run(rate_hz: float, seconds: float, folder: Path):
    lines, ref = stream_lines(rate_hz, seconds, folder)
    header, body = lines[0], [l for l in lines[1:] if l][: int(seconds * rate_hz) + int(10 * rate_hz)]
    cmd = [sys.executable, "-m", "nearbit.cli.main", "live", "-", "--field-ut", str(ref.total_ut),
           "--dip-deg", str(ref.dip_deg), "--declination-deg", str(ref.declination_deg)]
    p = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, bufsize=0)
    sent = {}
    got = {}

    def reader():
        first = True
        buf = b""
        while True:
            chunk = os.read(p.stdout.fileno(), 1 << 16)
            if not chunk:
                return
            now = time.perf_counter()
            buf += chunk
            *rows, buf = buf.split(b"\n")
            for r in rows:
                if first:
                    first = False
                    continue
                got[r.split(b",", 1)[0]] = now

    t = threading.Thread(target=reader, daemon=True)
    t.start()
    p.stdin.write(header + b"\n")
    # the first 10 s (start-up, warm-up) as fast as it goes, then at the stream's pace
    warm = int(10 * rate_hz)
    p.stdin.write(b"\n".join(body[:warm]) + b"\n")
    time.sleep(2.0)
    t0 = time.perf_counter()
    period = 1.0 / rate_hz
    keys = []
    for k, line in enumerate(body[warm:]):
        target = t0 + k * period
        now = time.perf_counter()
        if target > now:
            time.sleep(target - now)  # no spinning: the reader thread and the child need the CPUs
        p.stdin.write(line + b"\n")
        key = line.split(b",", 1)[0]
        sent[key] = time.perf_counter()
        keys.append(key)
    p.stdin.close()
    p.wait(timeout=120)
    t.join(timeout=10)

    out_keys = {float(k): v for k, v in got.items() if k}
    lat = np.array([out_keys[float(k)] - sent[k] for k in keys if float(k) in out_keys]) * 1e3
    missing = len(keys) - len(lat)
    n10 = max(1, len(lat) // 10)
    return {
        "rate_hz": rate_hz, "rows": len(keys), "missing": missing,
        "p50_ms": float(np.percentile(lat, 50)), "p99_ms": float(np.percentile(lat, 99)), "max_ms": float(lat.max()),
        "first_tenth_p50_ms": float(np.median(lat[:n10])), "last_tenth_p50_ms": float(np.median(lat[-n10:])),
        "stderr": p.stderr.read().decode().strip().splitlines()[-1:],
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--rates", type=float, nargs="+", default=[100.0, 1000.0])
    ap.add_argument("--json", help="write the numbers here")
    args = ap.parse_args(argv)
    out = []
    with tempfile.TemporaryDirectory() as tmp:
        for rate in args.rates:
            r = run(rate, args.seconds, Path(tmp))
            out.append(r)
            backlog = "growing" if r["last_tenth_p50_ms"] > 3 * r["first_tenth_p50_ms"] + 1.0 else "none"
            print(f"{rate:6.0f} Hz, {r['rows']} rows at the stream's pace: latency p50 {r['p50_ms']:.2f} ms, "
                  f"p99 {r['p99_ms']:.2f} ms, max {r['max_ms']:.1f} ms; backlog {backlog} "
                  f"(median first/last tenth {r['first_tenth_p50_ms']:.2f}/{r['last_tenth_p50_ms']:.2f} ms); "
                  f"rows missing {r['missing']}", flush=True)
    import resource

    print(f"peak RSS of this script {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MiB; "
          f"of the live process {resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024:.0f} MiB")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Benchmark: load a 1,000,000-row sensor CSV with nearbit.streams.read_stream.

Writes the file (a simulated stream with vibration and noise, so every cell is a full
double), then loads it in a fresh process and prints rows/s, the wall time and the peak
memory of that process (peak RSS, and the part above the interpreter + imports). The target
of issue 2 is a load in under 3 s; the exit status is 1 if it is missed.

    python benchmarks/bench_csv_load.py [--rows N] [--file PATH] [--keep]
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _common import peak_rss_mb  # noqa: E402


TARGET_S = 3.0


def make_file(path: Path, rows: int) -> None:
    import numpy as np

    from nearbit.sim import load_scenario, simulate
    from nearbit.streams import write_stream

    sc = load_scenario("lab")
    fs = sc.sample_rate_hz
    scale = rows / fs / sc.duration_s
    for seg in sc.segments:
        seg.duration_s *= scale * 1.0001
        if seg.ramp_s is not None:
            seg.ramp_s *= scale
    stream, _ = simulate(sc)
    assert len(stream) >= rows, (len(stream), rows)
    write_stream(stream.slice(0, rows), path)
    assert np.isfinite(stream.acc).all()


def load(path: Path) -> dict:
    """Runs in the child process: time read_stream and measure memory."""
    import pyarrow as pa

    from nearbit.streams import read_stream

    base = peak_rss_mb()
    t0 = time.perf_counter()
    stream, report = read_stream(path)
    wall = time.perf_counter() - t0
    return {"rows": len(stream), "seconds": wall, "rows_per_s": len(stream) / wall,
            "peak_rss_mb": peak_rss_mb(), "rss_above_imports_mb": peak_rss_mb() - base,
            "arrow_pool_peak_mb": pa.default_memory_pool().max_memory() / 2**20,
            "warnings": report.warnings}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", type=int, default=1_000_000)
    ap.add_argument("--file", type=Path, default=None, help="use (or create) this CSV")
    ap.add_argument("--keep", action="store_true", help="keep the generated file")
    ap.add_argument("--child", type=Path, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child is not None:
        print(json.dumps(load(args.child)))
        return 0
    tmpdir = None
    path = args.file
    if path is None:
        tmpdir = tempfile.TemporaryDirectory(prefix="nearbit-bench-")
        path = Path(tmpdir.name) / "sensors.csv"
    if not path.exists():
        t0 = time.perf_counter()
        make_file(path, args.rows)
        print(f"wrote {args.rows:,} rows ({path.stat().st_size / 2**20:.0f} MiB) in {time.perf_counter() - t0:.1f} s")
    try:
        out = subprocess.run([sys.executable, __file__, "--child", str(path)], capture_output=True, text=True,
                             check=True)
        r = json.loads(out.stdout)
    finally:
        if tmpdir is not None and not args.keep:
            tmpdir.cleanup()
    ok = r["seconds"] < TARGET_S
    print(f"read_stream: {r['rows']:,} rows in {r['seconds']:.2f} s = {r['rows_per_s']:,.0f} rows/s "
          f"(target < {TARGET_S:g} s: {'PASS' if ok else 'FAIL'})")
    print(f"peak memory: {r['peak_rss_mb']:.0f} MiB RSS, {r['rss_above_imports_mb']:.0f} MiB above the "
          f"interpreter and imports (Arrow pool peak {r['arrow_pool_peak_mb']:.0f} MiB)")
    print(f"cpus: {os.cpu_count()}, warnings: {len(r['warnings'])}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())

"""Benchmark: `nearbit batch` on Dask against a plain loop of `nearbit.runs.process_file`.

A fleet of simulated runs (the lab scenario's physics at 100 Hz, DURATION s each, different
seeds), processed (1) one after the other in this process, (2) by `nearbit batch` on a local
cluster of 1 and of 2 worker processes. Prints runs/s and rows/s of each, and the wall clock
including the cluster's start (the batch command's own cost).

    python benchmarks/bench_batch.py [--runs 8] [--duration-s 120]
"""
from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=8)
    ap.add_argument("--duration-s", type=float, default=120.0)
    ap.add_argument("--method", default="nearbit")
    args = ap.parse_args(argv)

    import dataclasses

    from nearbit.runs import process_file
    from nearbit.sim import load_scenario, simulate
    from nearbit.streams.io import write_stream

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        sc = dataclasses.replace(load_scenario("lab"), sample_rate_hz=100.0)
        files = []
        for i in range(args.runs):
            stream, _ = simulate(dataclasses.replace(sc, seed=100 + i), args.duration_s)
            path = tmp / f"run{i:02d}.csv"
            write_stream(stream, path)
            files.append(path)
        ref = stream.reference
        rows = len(stream) * args.runs
        t0 = time.perf_counter()
        for f in files:
            process_file(f, tmp / "loop" / f.stem / "RESULT.csv", args.method, ref)
        loop_s = time.perf_counter() - t0
        print(f"{args.runs} runs of {args.duration_s:g} s at 100 Hz ({rows:,} rows), method {args.method}")
        print(f"plain loop (this process):  {loop_s:7.2f} s  {args.runs / loop_s:6.2f} runs/s  {rows / loop_s:10,.0f} rows/s")
        for workers in (1, 2):
            out = tmp / f"batch{workers}"
            t0 = time.perf_counter()
            r = subprocess.run([sys.executable, "-m", "nearbit.cli.main", "batch", *map(str, files), "--out", str(out),
                                "--workers", str(workers), "--no-progress", "--method", args.method,
                                "--field-ut", str(ref.total_ut), "--dip-deg", str(ref.dip_deg),
                                "--declination-deg", str(ref.declination_deg)], capture_output=True, text=True)
            wall = time.perf_counter() - t0
            if r.returncode != 0:
                print(r.stdout, r.stderr)
                return 1
            print(f"nearbit batch, {workers} worker(s): {wall:7.2f} s  {args.runs / wall:6.2f} runs/s  "
                  f"{rows / wall:10,.0f} rows/s  (wall clock of the command: interpreter, cluster start, runs)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

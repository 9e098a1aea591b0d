"""Benchmark: simulate one hour at 100 Hz (360,000 samples) with nearbit.sim.simulate.

The run is the shipped lab scenario stretched to 3600 s: rotation 20-50 rpm, 1-3 g
vibration, sensor noise and biases, a radial accelerometer offset, attitude ramps. Prints
samples/s, the wall time and the peak memory (peak RSS and the part above the interpreter +
imports; Python-level allocations by tracemalloc in a second, untimed run). The target of
issue 2 is under 5 s; the exit status is 1 if it is missed.

    python benchmarks/bench_simulate.py [--hours H] [--rate HZ]
"""
from __future__ import annotations

import argparse
import os
import resource
import sys
import time
import tracemalloc
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _common import lab_scenario, peak_rss_mb  # noqa: E402


TARGET_S = 5.0


def hour_scenario(hours: float, rate: float):
    return lab_scenario(hours * 3600.0, rate)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hours", type=float, default=1.0)
    ap.add_argument("--rate", type=float, default=100.0)
    args = ap.parse_args(argv)
    from nearbit.sim import simulate

    sc = hour_scenario(args.hours, args.rate)
    base = peak_rss_mb()
    t0 = time.perf_counter()
    stream, truth = simulate(sc)
    wall = time.perf_counter() - t0
    rss = peak_rss_mb()
    n = len(stream)
    del stream, truth
    tracemalloc.start()
    simulate(sc)
    _, traced = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    target = TARGET_S * args.hours * args.rate / 100.0
    ok = wall < target
    print(f"simulate: {n:,} samples ({args.hours:g} h at {args.rate:g} Hz) in {wall:.2f} s = {n / wall:,.0f} samples/s "
          f"(target < {target:g} s: {'PASS' if ok else 'FAIL'})")
    print(f"peak memory: {rss:.0f} MiB RSS, {rss - base:.0f} MiB above the interpreter and imports; "
          f"tracemalloc peak {traced / 2**20:.0f} MiB ({traced / n:.0f} bytes/sample)")
    print(f"cpus: {os.cpu_count()}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())

"""Benchmark: the offline method (``--method nearbit-offline``, the forward-backward smoother)
on a long stream, its speed and peak memory, beside VQF's offline mode (``vqf.offlineVQF``)
on the same data, with a profile of where the offline method's time goes.

The stream is the shipped lab scenario's physics (E1: 20-50 rpm, 1-3 g vibration, noise and
biases, a 10 mm accelerometer offset, holds with ramps) at 100 Hz, ``--minutes`` long (one
hour by default), written as CSV (bench_process.write_long_stream). Each figure is a fresh
subprocess (peak memory is the child's VmHWM / ru_maxrss; time is wall clock):

* in-process: ``nearbit.api.process(stream, method='nearbit-offline')`` on the stream read
  into memory (the time of process only; the peak includes the stream held in memory);
* end to end: ``nearbit process FILE -o OUT --method nearbit-offline`` (read in blocks, three
  passes, write);
* VQF: ``offlineVQF(gyr, acc, mag, Ts)`` on the same file read with pyarrow, the filter alone
  and read + filter + write of its quaternions.

Then a cProfile of api.process on the first ``--profile-minutes`` (10) of the stream.

    python benchmarks/bench_offline.py [--minutes 60] [--profile-minutes 10] [--keep DIR] [--no-vqf]

A script, not a test: it asserts nothing; it prints samples/s and peak MiB per run against
the 400 k samples/s goal of issue 10.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_process import run_child, write_long_stream  # noqa: E402

RATE_HZ = 100.0
GOAL = 400_000

IN_PROCESS = r"""
import sys, time, json
sys.path.insert(0, sys.argv[3])
from _common import peak_rss_mb
from nearbit import api
from nearbit.streams.io import read_stream
from nearbit.streams.stream import ReferenceField
opts = json.loads(sys.argv[2])
ref = ReferenceField(opts["--field-ut"], opts["--dip-deg"], opts["--declination-deg"])
stream, _ = read_stream(sys.argv[1], reference=ref)
before = peak_rss_mb()
t0 = time.perf_counter()
res = api.process(stream, method="nearbit-offline", reference=ref, accel_offset_m=(0.01, 0.0))
wall = time.perf_counter() - t0
print(json.dumps({"rows": len(stream), "s": wall, "peak_mib": peak_rss_mb(), "peak_before_mib": before}))
"""

VQF_OFFLINE = r"""
import sys, time, json, resource
import numpy as np, pyarrow as pa, pyarrow.csv as pacsv
from vqf import offlineVQF
path, out = sys.argv[1], sys.argv[2]
t0 = time.perf_counter()
tab = pacsv.read_csv(path)
col = lambda names: np.ascontiguousarray(np.column_stack([tab.column(c).to_numpy() for c in names]))
t = tab.column("time_s").to_numpy()
gyr, acc, mag = col(["gyr_x", "gyr_y", "gyr_z"]), col(["acc_x", "acc_y", "acc_z"]), col(["mag_x", "mag_y", "mag_z"])
del tab
t1 = time.perf_counter()
res = offlineVQF(gyr, acc, mag, float(np.median(np.diff(t[:1000]))))
t2 = time.perf_counter()
q = res["quat9D"]
pacsv.write_csv(pa.table({"time_s": t, "q0": q[:, 0], "q1": q[:, 1], "q2": q[:, 2], "q3": q[:, 3]}), out)
t3 = time.perf_counter()
print(json.dumps({"rows": len(t), "filter_s": t2 - t1, "total_s": t3 - t0,
                  "peak_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0}))
"""

PROFILE = r"""
import sys, cProfile, pstats, io
sys.path.insert(0, sys.argv[2])
from _common import lab_scenario
from nearbit import api
from nearbit.sim.simulate import simulate
stream, _ = simulate(lab_scenario(float(sys.argv[1]) * 60.0, 100.0))
api.process(stream.slice(0, 2000), method="nearbit-offline")  # imports, first calls
pr = cProfile.Profile()
pr.enable()
api.process(stream, method="nearbit-offline")
pr.disable()
st = pstats.Stats(pr, stream=sys.stdout)
total = st.total_tt
print(f"{len(stream):,} rows, {total:.3f} s under the profiler ({total / len(stream) * 1e6:.2f} us/row)")
rows = sorted(st.stats.items(), key=lambda kv: -kv[1][2])[:12]
for (file, line, name), (cc, nc, tt, ct, callers) in rows:
    where = name if file == "~" else f"{file.split('/src/')[-1].split('/site-packages/')[-1]}:{line}({name})"
    print(f"  {tt / len(stream) * 1e6:6.2f} us/row  {100 * tt / total:5.1f} %  {where}")
"""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--minutes", type=float, default=60.0)
    ap.add_argument("--profile-minutes", type=float, default=10.0)
    ap.add_argument("--keep", type=Path, default=None, help="keep the files in this folder")
    ap.add_argument("--no-vqf", action="store_true")
    args = ap.parse_args()
    here = os.path.dirname(os.path.abspath(__file__))
    tmp = tempfile.TemporaryDirectory(prefix="nearbit-bench-") if args.keep is None else None
    folder = args.keep or Path(tmp.name)
    folder.mkdir(parents=True, exist_ok=True)
    rows = int(args.minutes * 60 * RATE_HZ)
    src = folder / f"sensors-{rows}.csv"
    if not src.exists():
        opts = write_long_stream(src, rows, "csv")
        (folder / f"{src.name}.json").write_text(json.dumps(opts))
    opts = json.loads((folder / f"{src.name}.json").read_text())
    print(f"nearbit-offline on lab physics at {RATE_HZ:g} Hz, {args.minutes:g} min ({rows:,} rows, "
          f"{src.stat().st_size / 1e6:.0f} MB CSV); load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores; "
          f"compiled smoother core: {_have_core()}")
    print(f"{'run':<44} {'s':>8} {'samples/s':>11} {'of goal':>8} {'peak MiB':>9}")

    def line(what, s, peak, n=rows, goal=True):
        g = f"{n / s / GOAL:>7.0%}" if goal else " " * 7
        print(f"{what:<44} {s:>8.2f} {n / s:>11,.0f} {g:>8} {peak:>9.0f}", flush=True)

    _, _, out = run_child([sys.executable, "-c", IN_PROCESS, str(src), json.dumps(opts), here])
    r = json.loads(out.strip().splitlines()[-1])
    line("api.process (stream in memory)", r["s"], r["peak_mib"], r["rows"])
    argv = [sys.executable, "-m", "nearbit.cli.main", "process", str(src), "-o", str(folder / "result.csv"),
            "--method", "nearbit-offline", "--accel-offset-m", "0.01,0"]
    for k, v in opts.items():
        argv += [k, str(v)]
    wall, peak, _ = run_child(argv)
    line("nearbit process (read, compute, write)", wall, peak)
    if not args.no_vqf:
        _, _, out = run_child([sys.executable, "-c", VQF_OFFLINE, str(src), str(folder / "vqf.csv")])
        v = json.loads(out.strip().splitlines()[-1])
        line("VQF offlineVQF (filter alone)", v["filter_s"], v["peak_mib"], v["rows"], goal=False)
        line("VQF offlineVQF (read, filter, write)", v["total_s"], v["peak_mib"], v["rows"], goal=False)
    print(f"\nprofile of api.process on {args.profile_minutes:g} min (tottime per row):")
    r = subprocess.run([sys.executable, "-c", PROFILE, str(args.profile_minutes), here], capture_output=True, text=True)
    print(r.stdout if r.returncode == 0 else r.stderr)
    (folder / "result.csv").unlink(missing_ok=True)
    (folder / "vqf.csv").unlink(missing_ok=True)
    if tmp is not None:
        tmp.cleanup()


def _have_core() -> str:
    r = subprocess.run([sys.executable, "-c", "import nearbit.fusion.smoother as s; print(s._compiled_smoother() "
                        "is not None)"], capture_output=True, text=True)
    return r.stdout.strip() or "?"


if __name__ == "__main__":
    main()

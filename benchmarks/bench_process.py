"""Benchmark: ``nearbit process`` end to end (read the file, compute, write RESULT) on long
streams, its speed and its peak memory, beside VQF's ``updateBatch`` on the same data.

The stream is the shipped lab scenario's physics (E1: 20-50 rpm, 1-3 g white vibration, noise
and biases, a 10 mm accelerometer offset, six holds with ramps) at 100 Hz, one hour simulated
and then repeated with its time shifted on, to ``--rows`` rows (so a 50 M-row file costs
what writing it costs, not a 6-day simulation). Each run is a fresh ``nearbit process``
subprocess; its peak resident memory is the child's ru_maxrss (VmHWM of the child), the time
is wall clock. VQF (``vqf.offline_vqf`` is not used: ``VQF.updateBatch``, the real-time filter
over arrays) runs on the same file, read with pyarrow, in another subprocess, timed for the
read + filter + write of its quaternions, as nearbit is.

    python benchmarks/bench_process.py [--rows 2000000] [--format csv|parquet]
        [--method nearbit] [--keep DIR] [--no-vqf]

A script, not a test: it asserts nothing; it prints samples/s and peak MiB per run.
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

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _common import lab_scenario  # noqa: E402

RATE_HZ = 100.0


def write_long_stream(path: Path, rows: int, fmt: str) -> dict:
    """One simulated hour at 100 Hz, repeated (time shifted on) to ``rows`` rows; returns the
    reference field as process options."""
    import pyarrow as pa
    import pyarrow.csv as pacsv
    import pyarrow.parquet as pq

    from nearbit.sim.simulate import simulate

    base_rows = int(min(rows, 3600 * RATE_HZ))
    stream, _ = simulate(lab_scenario(base_rows / RATE_HZ, RATE_HZ))
    ref = stream.reference
    cols = {"time_s": stream.time}
    for i, c in enumerate(("acc_x", "acc_y", "acc_z")):
        cols[c] = stream.acc[:, i]
    for i, c in enumerate(("mag_x", "mag_y", "mag_z")):
        cols[c] = stream.mag[:, i]
    for i, c in enumerate(("gyr_x", "gyr_y", "gyr_z")):
        cols[c] = stream.gyr[:, i]
    base = pa.table(cols)
    period = base_rows / RATE_HZ
    writer = None
    written = 0
    k = 0
    while written < rows:
        n = min(base_rows, rows - written)
        t = base.slice(0, n)
        t = t.set_column(0, "time_s", pa.array(stream.time[:n] + k * period))
        if writer is None:
            writer = (pq.ParquetWriter(path, t.schema) if fmt == "parquet"
                      else pacsv.CSVWriter(path, t.schema, write_options=pacsv.WriteOptions(quoting_style="none")))
        writer.write_table(t)
        written += n
        k += 1
    writer.close()
    return {"--field-ut": ref.total_ut, "--dip-deg": ref.dip_deg, "--declination-deg": ref.declination_deg}


VQF_SCRIPT = r"""
import sys, time, resource
import numpy as np, pyarrow as pa, pyarrow.csv as pacsv, pyarrow.parquet as pq
from vqf import VQF
path, out = sys.argv[1], sys.argv[2]
t0 = time.perf_counter()
tab = pq.read_table(path) if path.endswith(".parquet") else pacsv.read_csv(path)
col = lambda names: np.ascontiguousarray(np.column_stack([tab.column(c).to_numpy() for c in names]))
t = tab.column("time_s").to_numpy()
gyr, acc, mag = col(["gyr_x", "gyr_y", "gyr_z"]), col(["acc_x", "acc_y", "acc_z"]), col(["mag_x", "mag_y", "mag_z"])
del tab
f = VQF(float(np.median(np.diff(t[:1000]))))
res = f.updateBatch(gyr, acc, mag)
q = res["quat9D"]
pacsv.write_csv(pa.table({"time_s": t, "q0": q[:, 0], "q1": q[:, 1], "q2": q[:, 2], "q3": q[:, 3]}), out)
print(time.perf_counter() - t0, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0)
"""


def run_child(argv) -> tuple:
    """(wall s, peak MiB of the child, stdout) of one subprocess."""
    t0 = time.perf_counter()
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    out, err = proc.stdout.read(), proc.stderr.read()
    if os.waitstatus_to_exitcode(status) != 0:
        raise SystemExit(f"{' '.join(map(str, argv))} failed:\n{err}")
    return wall, usage.ru_maxrss / 1024.0, out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rows", type=int, nargs="+", default=[2_000_000])
    ap.add_argument("--format", choices=["csv", "parquet"], default="csv")
    ap.add_argument("--method", default="nearbit")
    ap.add_argument("--keep", type=Path, default=None, help="keep the files in this folder")
    ap.add_argument("--no-vqf", action="store_true")
    ap.add_argument("--write-only", type=Path, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.write_only is not None:
        opts = write_long_stream(args.write_only, args.rows[0], args.format)
        args.write_only.with_name(f"{args.write_only.name}.json").write_text(json.dumps(opts))
        return
    tmp = tempfile.TemporaryDirectory(prefix="nearbit-bench-") if args.keep is None else None
    folder = args.keep or Path(tmp.name)
    folder.mkdir(parents=True, exist_ok=True)
    print(f"nearbit process {args.method}, {args.format}, lab physics at {RATE_HZ:g} Hz; load average "
          f"{os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    print(f"{'rows':>11} {'file MB':>8} | {'nearbit s':>9} {'samples/s':>10} {'peak MiB':>8} | "
          f"{'VQF s':>7} {'samples/s':>10} {'peak MiB':>8}")
    for rows in args.rows:
        src = folder / f"sensors-{rows}.{args.format}"
        if not src.exists():
            # written by a process of its own: a child forked from a parent that holds the
            # stream's arrays starts with their pages, and ru_maxrss would count them
            subprocess.run([sys.executable, __file__, "--write-only", str(src), "--rows", str(rows), "--format",
                            args.format], check=True)
        opts = json.loads((folder / f"{src.name}.json").read_text())
        out = folder / f"result-{rows}.{args.format}"
        argv = [sys.executable, "-m", "nearbit.cli.main", "process", str(src), "-o", str(out),
                "--method", args.method, "--accel-offset-m", "0.01,0"]
        for k, v in opts.items():
            argv += [k, str(v)]
        wall, peak, _ = run_child(argv)
        line = (f"{rows:>11,} {src.stat().st_size / 1e6:>8.0f} | {wall:>9.2f} {rows / wall:>10,.0f} {peak:>8.0f} |")
        if not args.no_vqf:
            vwall, vpeak, _ = run_child([sys.executable, "-c", VQF_SCRIPT, str(src), str(folder / "vqf.csv")])
            line += f" {vwall:>7.2f} {rows / vwall:>10,.0f} {vpeak:>8.0f}"
        print(line, flush=True)
        out.unlink(missing_ok=True)
    if tmp is not None:
        tmp.cleanup()


if __name__ == "__main__":
    main()

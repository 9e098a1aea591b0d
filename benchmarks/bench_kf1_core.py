"""Benchmark: KF1 (AttitudeEKF) in Python against its compiled C core, on one hour at 100 Hz.

The stream is the shipped lab scenario stretched to ``--duration-s`` (default 3600 s:
rotation 20-50 rpm, 1-3 g vibration, noise, biases). Prints, for batch() and for the
per-sample update() of both paths: samples/s and wall time; the largest difference between the
two over the run; the peak memory of the C batch (tracemalloc of the outputs, and peak RSS);
and the footprint a firmware engineer needs: sizeof(nb_kf1_state) / sizeof(nb_kf1_settings),
and, where a C compiler is at hand, the core's code size and per-function stack use
(gcc -fstack-usage).

    python benchmarks/bench_kf1_core.py [--duration-s S] [--rate HZ] [--python-s S]

``--python-s`` limits the Python runs to the first S seconds (default: the whole stream; the
Python loop takes of the order of a minute for an hour of data).
"""
from __future__ import annotations

import argparse
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _common import lab_scenario, peak_rss_mb  # noqa: E402


def stream_of(duration_s: float, rate: float):
    from nearbit.sim import simulate

    stream, _ = simulate(lab_scenario(duration_s, rate))
    return stream


def reset_peak_rss() -> bool:
    """Reset VmHWM to the current RSS (Linux >= 4.0), so the next peak is this step's."""
    try:
        with open("/proc/self/clear_refs", "w") as fh:
            fh.write("5")
        return True
    except OSError:
        return False


def c_footprint(core_dir: Path) -> list[str]:
    """Code size and stack use of nb_kf1.c as compiled here, if a compiler exists."""
    cc = shutil.which(os.environ.get("CC", "cc")) or shutil.which("gcc")
    if cc is None:
        return ["(no C compiler: code size and stack use not measured)"]
    out = []
    with tempfile.TemporaryDirectory() as tmp:
        for opt in ("-Os", "-O3"):
            obj = Path(tmp) / f"nb_kf1{opt}.o"
            r = subprocess.run([cc, "-std=c99", opt, "-ffp-contract=off", "-fstack-usage", "-c",
                                str(core_dir / "nb_kf1.c"), "-o", str(obj)], capture_output=True, text=True, cwd=tmp)
            if r.returncode != 0:
                return [f"(compiling nb_kf1.c failed: {r.stderr.strip()[:200]})"]
            size = shutil.which("size")
            if size:
                lines = subprocess.run([size, str(obj)], capture_output=True, text=True).stdout.splitlines()
                if len(lines) == 2:
                    text, data, bss = lines[1].split()[:3]
                    out.append(f"nb_kf1.o ({opt}, {Path(cc).name}): text {int(text):,} B, data {data} B, bss {bss} B "
                               "(no static state, no heap)")
        su = obj.with_suffix(".su")
        if su.exists():
            rows = [line.split("\t") for line in su.read_text().splitlines() if line.strip()]
            stack = {r[0].rsplit(":", 1)[-1]: int(r[1]) for r in rows}
            # nb_kf1_update's deepest chain: update -> measure (-> solve / rotate_by) or propagate
            deep = stack.get("nb_kf1_update", 0) + max(stack.get("measure", 0) + max(stack.get("solve", 0),
                                                                                      stack.get("rotate_by", 0)),
                                                         stack.get("propagate", 0) + stack.get("rotate_by", 0),
                                                         stack.get("finish_alignment", 0))
            top = ", ".join(f"{k} {v}" for k, v in sorted(stack.items(), key=lambda kv: -kv[1])[:5])
            out.append(f"stack at -O3 (bytes): {top}; worst chain under nb_kf1_update <= {deep} B "
                       "(static functions may be inlined into their callers)")
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration-s", type=float, default=3600.0)
    ap.add_argument("--rate", type=float, default=100.0)
    ap.add_argument("--python-s", type=float, default=None, help="limit the Python runs to the first S seconds")
    args = ap.parse_args(argv)

    import numpy as np

    import nearbit
    from nearbit._core import kf1_sizeof_settings, kf1_sizeof_state
    from nearbit.fusion.kf1 import HAVE_CORE, AttitudeEKF

    if not HAVE_CORE:
        print("the compiled KF1 core is not built (pip install -e . with a C compiler); nothing to compare")
        return 1
    t0 = time.perf_counter()
    st = stream_of(args.duration_s, args.rate)
    n = len(st)
    ref = st.reference
    m_n, g = ref.ned_ut(), ref.gravity
    print(f"stream: lab scenario, {n:,} samples ({args.duration_s:g} s at {args.rate:g} Hz), "
          f"simulated in {time.perf_counter() - t0:.1f} s")
    n_py = n if args.python_s is None else min(n, int(round(args.python_s * args.rate)))
    inputs = (st.time, st.gyr, st.acc, st.mag)

    def use_python(pure):
        if pure:
            os.environ["NEARBIT_PURE_PYTHON"] = "1"
        else:
            os.environ.pop("NEARBIT_PURE_PYTHON", None)

    def run_batch(pure, m):
        use_python(pure)
        ekf = AttitudeEKF(m_n, g)
        t = time.perf_counter()
        out = ekf.batch(*(a[:m] for a in inputs), acc_raw=st.acc[:m])
        return out, time.perf_counter() - t

    def run_update(pure, m):
        use_python(pure)
        ekf = AttitudeEKF(m_n, g)
        tm, gy, ac, mg = (a[:m] for a in inputs)
        t = time.perf_counter()
        for k in range(m):
            ekf.update(tm[k], gy[k], ac[k], mg[k], ac[k])
        return time.perf_counter() - t

    cleared = reset_peak_rss()
    base_rss = peak_rss_mb()
    (qc, pc, sc, _), wc = run_batch(False, n)
    rss = peak_rss_mb()
    tracemalloc.start()
    run_batch(False, n)
    _, traced = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    (qp, pp, sp, _), wp = run_batch(True, n_py)
    os.environ.pop("NEARBIT_PURE_PYTHON", None)

    m_up = min(n_py, 60_000)
    wu_c = run_update(False, m_up)
    wu_p = run_update(True, m_up)
    os.environ.pop("NEARBIT_PURE_PYTHON", None)

    rate_c, rate_p = n / wc, n_py / wp
    print(f"batch  C core : {rate_c:>12,.0f} samples/s  ({wc:.2f} s for {n:,}; {1e6 / rate_c:.2f} us/sample)")
    print(f"batch  Python : {rate_p:>12,.0f} samples/s  ({wp:.2f} s for {n_py:,}; {1e6 / rate_p:.1f} us/sample)")
    print(f"batch  speed-up: {rate_c / rate_p:,.0f}x")
    print(f"update C core : {m_up / wu_c:>12,.0f} samples/s   Python: {m_up / wu_p:,.0f} samples/s  "
          f"(speed-up {wu_p / wu_c:,.0f}x over {m_up:,} samples; the state round-trips through the object)")
    ok = np.isfinite(qp[:, 0])
    same_status = list(sc[:n_py]) == list(sp)
    print(f"C vs Python over {n_py:,} samples: max |dq| {np.abs(qc[:n_py][ok] - qp[ok]).max():.1e}, "
          f"max |dP_att| {np.abs(pc[:n_py][ok] - pp[ok]).max():.1e} rad^2, status identical: {same_status}")
    print(f"peak memory (C batch): tracemalloc {traced / 2**20:.1f} MiB = {traced / n:.0f} bytes/sample "
          f"(the outputs q, P_att, vib, status); peak RSS {rss:.0f} MiB, {rss - base_rss:.0f} MiB above "
          + ("the RSS before the batch" if cleared else "the earlier peak (simulation)"))
    print(f"footprint: sizeof(nb_kf1_state) = {kf1_sizeof_state()} B (settings included), "
          f"sizeof(nb_kf1_settings) = {kf1_sizeof_settings()} B; no heap, no static mutable data")
    for line in c_footprint(Path(nearbit.__file__).resolve().parent / "_core"):
        print(line)
    return 0 if same_status else 1


if __name__ == "__main__":
    sys.exit(main())

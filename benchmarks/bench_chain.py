"""Benchmark: the compiled real-time chain (nearbit._core._chain, nb_chain.c) beside the Python
pipeline and VQF, on the same stream in the same run.

The stream is the shipped lab scenario's physics stretched to ``--duration-s`` (default 3600 s)
at ``--rate`` Hz (default 100: 360,000 samples). Prints samples per second and wall time of

* the chain from arrays (Chain.batch over the whole stream; the loop runs without the GIL),
  with the paper and the nearbit settings;
* the chain per sample from Python (Chain.update, one call per row) on the first
  ``--update-s`` seconds, from Python lists and from numpy rows, and PaperPipeline.update on
  the chain (the dict per row);
* the Python pipeline (PaperPipeline's Python stages, KF1 on its own core) on the first
  ``--python-s`` seconds;
* VQF's updateBatch (the ``vqf`` package: a 6D/9D orientation filter, for scale) on the
  whole stream;

with the peak of Python-level allocations of each run (tracemalloc; numpy's arrays included)
and the process's peak RSS (VmHWM). Then, where ``perf`` works, a profile of the chain's batch:
the share of the time in each stage's core (inclusive, from call graphs). A script, not a
test: it asserts nothing. Goals (issue 10): >= 1 M samples/s from arrays, >= 100 k samples/s
per sample from Python.

    python benchmarks/bench_chain.py [--duration-s S] [--rate HZ] [--update-s S] [--python-s S] [--no-profile]
"""
from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
import tracemalloc

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _common import lab_scenario, peak_rss_mb  # noqa: E402

STAGES = [("nb_kf1_update", "KF1 (attitude EKF)"), ("nb_angle_sigmas", "KF1 angles' 1 sigma"),
          ("nb_attitude_angles", "KF1 angles, MTF"), ("nb_stations_step", "KF3 (stations, carry)"),
          ("nb_kf2_step", "KF2 (depth)"), ("nb_m8_update", "M8 (interference)"), ("nb_m2_step", "M2 (assist)"),
          ("nb_m3_step", "M3 (rotation)"), ("nb_toolface_update", "M7 (toolface)")]


def timed(fn, memory=True):
    """(wall s, result, peak traced MiB) of fn() (the peak from a second, traced run)."""
    t0 = time.perf_counter()
    out = fn()
    wall = time.perf_counter() - t0
    peak = float("nan")
    if memory:
        tracemalloc.start()
        fn()
        peak = tracemalloc.get_traced_memory()[1] / 2**20
        tracemalloc.stop()
    return wall, out, peak


def profile(npz, settings_kind):
    """Inclusive share of each stage's core in the chain's batch, from perf call graphs."""
    perf = shutil.which("perf")
    if perf is None:
        return None, "no perf on PATH"
    code = (
        "import numpy as np, sys\n"
        "from nearbit.streams.stream import ReferenceField\n"
        "from nearbit.fusion.pipeline import PaperSettings\n"
        "from nearbit._core import _chain\n"
        f"d = np.load({npz!r}); r = d['ref']\n"
        "ref = ReferenceField(*r[:4], dip_sigma_deg=None if np.isnan(r[4]) else r[4])\n"
        f"s = PaperSettings() if {settings_kind!r} == 'paper' else PaperSettings.nearbit()\n"
        "c = _chain.Chain(s, ref, tuple(d['offset']))\n"
        "c.batch(d['time'], d['acc'], d['mag'], d['gyr'], None, d['flags'])\n")
    with tempfile.TemporaryDirectory() as tmp:
        data = os.path.join(tmp, "perf.data")
        r = subprocess.run([perf, "record", "-q", "-o", data, "--call-graph", "dwarf,16384", "-F", "4000",
                            sys.executable, "-c", code], capture_output=True, text=True)
        if r.returncode != 0:
            return None, "perf record failed: " + r.stderr.strip()[-200:]
        r = subprocess.run([perf, "report", "-i", data, "--children", "--sort", "symbol", "--stdio", "-g", "none",
                            "--percent-limit", "0.05"], capture_output=True, text=True)
    share = {}
    for line in r.stdout.splitlines():
        parts = line.split()
        if len(parts) >= 4 and parts[0].endswith("%") and parts[2] == "[.]":
            share.setdefault(parts[3], float(parts[0][:-1]))
    total = share.get("nb_chain_step")
    if not total:
        return None, "no samples in nb_chain_step (perf without call graphs here?)"
    return {name: share.get(name, 0.0) / total for name, _ in STAGES}, None


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration-s", type=float, default=3600.0)
    ap.add_argument("--rate", type=float, default=100.0)
    ap.add_argument("--update-s", type=float, default=600.0)
    ap.add_argument("--python-s", type=float, default=60.0)
    ap.add_argument("--no-profile", action="store_true")
    args = ap.parse_args(argv)

    from nearbit._core import _chain
    from nearbit.fusion.pipeline import PaperPipeline, PaperSettings
    from nearbit.sim import simulate

    if _chain is None:
        print("the compiled chain (nearbit._core._chain) is not built")
        return 1
    t0 = time.perf_counter()
    stream, _ = simulate(lab_scenario(args.duration_s, args.rate))
    print(f"stream: lab scenario, {len(stream):,} samples ({args.duration_s:g} s at {args.rate:g} Hz), "
          f"simulated in {time.perf_counter() - t0:.1f} s; load average {os.getloadavg()[0]:.2f} "
          f"on {os.cpu_count()} CPUs")
    ref = stream.reference
    offset = (0.01, 0.0)
    n = len(stream)
    rss0 = peak_rss_mb()
    rows = []

    def add(what, samples, wall, peak):
        rows.append((what, samples, wall, samples / wall if wall > 0 else float("inf"), peak))

    for kind, settings in (("paper", PaperSettings), ("nearbit", PaperSettings.nearbit)):
        def run(settings=settings):
            c = _chain.Chain(settings(), ref, offset)
            return c.batch(stream.time, stream.acc, stream.mag, stream.gyr, stream.md, stream.flags)

        wall, _, peak = timed(run)
        add(f"chain batch ({kind})", n, wall, peak)
    rss_chain = peak_rss_mb()

    m = min(n, int(args.update_s * args.rate))
    t, md = stream.time[:m].tolist(), (stream.md[:m] if stream.md is not None else np.full(m, np.nan)).tolist()
    acc, mag, gyr = stream.acc[:m].tolist(), stream.mag[:m].tolist(), stream.gyr[:m].tolist()
    flags = stream.flags[:m].tolist()

    def upd_lists():
        c = _chain.Chain(PaperSettings(), ref, offset)
        u = c.update
        for k in range(m):
            u(t[k], acc[k], mag[k], gyr[k], md[k], flags[k])

    def upd_numpy():
        c = _chain.Chain(PaperSettings(), ref, offset)
        u = c.update
        a, b, g, tt = stream.acc, stream.mag, stream.gyr, stream.time
        for k in range(m):
            u(tt[k], a[k], b[k], g[k], md[k], flags[k])

    def upd_pipeline():
        p = PaperPipeline(ref, offset, PaperSettings())
        for k in range(m):
            p.update(t[k], acc[k], mag[k], gyr[k], md[k], flags[k])

    for what, fn in (("chain update, lists (paper)", upd_lists), ("chain update, numpy rows (paper)", upd_numpy),
                     ("PaperPipeline.update on the chain", upd_pipeline)):
        wall, _, peak = timed(fn, memory=False)
        add(what, m, wall, peak)

    k = min(n, int(args.python_s * args.rate))
    head = stream.slice(0, k)

    def python_pipeline():
        p = PaperPipeline(ref, offset, PaperSettings())
        p._path = "python"  # the Python stages (the reference)
        return p.batch(head)

    wall, _, peak = timed(python_pipeline)
    add("Python pipeline batch (paper)", k, wall, peak)

    try:
        from vqf import VQF
    except ImportError:
        VQF = None
    if VQF is not None:
        gyr_c = np.ascontiguousarray(np.nan_to_num(stream.gyr))
        acc_c = np.ascontiguousarray(np.nan_to_num(stream.acc))
        mag_c = np.ascontiguousarray(np.nan_to_num(stream.mag))
        for what, fn in (("VQF updateBatch 9D", lambda: VQF(1.0 / args.rate).updateBatch(gyr_c, acc_c, mag_c)),
                         ("VQF updateBatch 6D", lambda: VQF(1.0 / args.rate).updateBatch(gyr_c, acc_c))):
            wall, _, peak = timed(fn)
            add(what, n, wall, peak)
    else:
        print("(vqf not installed: no VQF rows)")

    print(f"\n{'run':38s} {'samples':>10s} {'wall s':>8s} {'samples/s':>12s} {'peak MiB':>9s}")
    for what, samples, wall, rate, peak in rows:
        print(f"{what:38s} {samples:10,d} {wall:8.3f} {rate:12,.0f} {peak:9.1f}")
    print(f"\nper-sample state: nb_chain_state {_chain.sizeof_state():,} bytes (double build); "
          f"settings {_chain.sizeof_settings():,} bytes")
    print(f"peak RSS {peak_rss_mb():.0f} MiB (before the chain runs {rss0:.0f}, after them {rss_chain:.0f}); the "
          "chain's batch allocates only its outputs (18 float64 columns + a uint32 status per row) "
          "and a uint32 copy of the flags")
    print("goals (issue 10): from arrays >= 1,000,000 samples/s; per sample from Python >= 100,000 samples/s")

    if not args.no_profile:
        with tempfile.TemporaryDirectory() as tmp:
            npz = os.path.join(tmp, "stream.npz")
            sl = stream.slice(0, min(n, int(600 * args.rate)))
            np.savez(npz, time=sl.time, acc=sl.acc, mag=sl.mag, gyr=sl.gyr, flags=sl.flags, offset=np.array(offset),
                     ref=np.array([ref.total_ut, ref.dip_deg, ref.declination_deg, ref.gravity,
                                   np.nan if ref.dip_sigma_deg is None else ref.dip_sigma_deg]))
            for kind in ("paper", "nearbit"):
                share, why = profile(npz, kind)
                if share is None:
                    print(f"\nprofile ({kind}): skipped ({why})")
                    continue
                print(f"\nprofile of the chain's batch ({kind} settings; perf, inclusive share of nb_chain_step):")
                for name, label in STAGES:
                    print(f"  {label:28s} {name:20s} {100 * share[name]:5.1f} %")
                print(f"  {'the chain itself (screen, tests, status)':49s} {100 * (1 - sum(share.values())):5.1f} %")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Benchmark: the paper pipeline (``--method paper`` and ``nearbit``) on one hour at 100 Hz.

The stream is the shipped lab scenario's physics (E1: 20-50 rpm, 1-3 g white vibration, sensor
noise and biases, a 10 mm accelerometer offset, attitude ramps between six holds) stretched to
``--duration-s`` (default 3600 s) and sampled at ``--rate`` (default 100 Hz: 360,000 samples).
Prints a table of samples per second and wall time of

* the whole pipeline's batch (PaperPipeline.batch, what ``nearbit process`` runs), for the
  paper and the nearbit settings;
* the per-sample path (PaperPipeline.update, the real-time path) on the first
  ``--update-s`` seconds;
* each stage on its own, fed the inputs the pipeline gives it: M8 interference correction,
  M3 rotation compensation, M2 fluxgate assist, the fluxgate-trust bookkeeping, KF1, the
  angle read-back and 1σ, KF2, KF3 (stations and carry), M7;

and the peak memory: the growth of the process's peak RSS (VmHWM) over the whole-stream
pipeline runs, and per run and stage the peak of Python-level allocations (tracemalloc, numpy
included) in a second, untimed pass over the first ``--memory-s`` seconds (tracemalloc slows
per-sample Python several-fold), also given per sample. ``--no-memory`` skips that pass.
Timings are wall clock on whatever else the machine runs: the load average is printed.
A script, not a test: it asserts nothing.

    python benchmarks/bench_pipeline.py [--duration-s S] [--rate HZ] [--update-s S] [--memory-s S] [--no-memory]
"""
from __future__ import annotations

import argparse
import os
import resource
import sys
import time
import tracemalloc

import numpy as np
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _common import lab_scenario, peak_rss_mb  # noqa: E402


def stage_plan(stream, offset, settings):
    """The pipeline's batch path cut into its stages: a list of (name, fn) where each fn runs
    one stage on fresh state over the whole stream from the previous stages' outputs (kept in
    a shared dict, so running the list in order reproduces PaperPipeline.batch)."""
    from nearbit.conventions.rotations import angles_from_quat, dcm_from_quat
    from nearbit.fusion.kf1 import angle_sigmas
    from nearbit.fusion.pipeline import PaperPipeline, _usable
    from nearbit.fusion.toolface import dynamic_toolface
    from nearbit.streams.stream import FLAG_GAP

    ref = stream.reference
    data = {}

    def new():
        return PaperPipeline(ref, offset, settings())

    def inputs():
        data["t"] = stream.time
        data["acc"], data["mag"], data["gyr"] = _usable(stream.acc, stream.mag, stream.gyr, stream.flags)

    def m8():
        data["mag_c"], data["corr"], data["valid"] = new().magnetic.batch(data["t"], data["mag"], data["gyr"][:, 2])

    def m3():
        data["acc_c"] = new().rotation.batch(data["acc"], data["gyr"], data["t"])

    def m2():
        data["acc_a"] = new().assist.batch(data["acc_c"], data["mag_c"], data["gyr"], data["t"])

    def trust():
        data["trusted"], data["reopen"] = new()._mag_state(data["corr"], data["valid"], data["gyr"][:, 2])

    def kf1():
        data["q"], data["p"], _, data["vib"] = new().kf1.batch(
            data["t"], data["gyr"], data["acc_a"], data["mag_c"], acc_raw=data["acc_c"],
            gap=(stream.flags & FLAG_GAP) != 0, mag_trusted=data["trusted"], reopen=data["reopen"])

    def angles():
        m_n = ref.ned_ut()
        data["inc1"], data["azi1"], data["gtf1"] = angles_from_quat(data["q"])
        hm = np.einsum("nji,j->ni", dcm_from_quat(data["q"]), m_n)
        data["mtf1"] = np.mod(np.arctan2(hm[:, 0], hm[:, 1]), 2 * np.pi)
        data["sig"] = angle_sigmas(data["q"], data["p"], m_n)

    def kf2():
        p = new()
        s = p.s
        a_ax = ref.gravity * np.cos(data["inc1"]) - data["acc_c"][:, 2]
        rest = (np.abs(data["gyr"][:, 2]) * 60.0 / (2 * np.pi) < s.rest_rpm) & (
            np.sum(np.nan_to_num(data["vib"], nan=np.inf), axis=1) < 3 * (s.rest_vibration_g * ref.gravity) ** 2)
        md = stream.md if stream.md is not None else np.full(len(stream), np.nan)
        vib_z = np.where(np.isfinite(data["vib"][:, 2]), data["vib"][:, 2], 1.0)
        data["md"], _ = p.kf2.batch(data["t"], a_ax, vib_z, md, rest)
        seen = np.logical_or.accumulate(np.isfinite(md))
        data["md_out"] = np.where(seen, data["md"], np.nan)

    def kf3():
        data["inc3"], data["azi3"] = new().stations.batch(data["t"], data["md_out"], data["inc1"], data["azi1"],
                                                          data["sig"][:, 0], data["sig"][:, 1])

    def m7():
        p = new()
        azi_mag = np.mod(data["azi3"] - np.radians(ref.declination_deg), 2 * np.pi)
        dynamic_toolface(data["inc3"], azi_mag, data["mtf1"], np.radians(ref.dip_deg), data["gtf1"], p.s.toolface)

    return [("(inputs)", inputs), ("M8 interference correction", m8), ("M3 rotation compensation", m3),
            ("M2 fluxgate assist", m2), ("fluxgate trust / reopen", trust), ("KF1 attitude EKF", kf1),
            ("angles + 1-sigma", angles), ("KF2 depth", kf2), ("KF3 trajectory UKF", kf3),
            ("M7 dynamic toolface", m7)]


def timed(fn):
    t0 = time.perf_counter()
    out = fn()
    return time.perf_counter() - t0, out


def traced_peak_mb(fn) -> float:
    tracemalloc.start()
    try:
        fn()
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    return peak / 2**20


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration-s", type=float, default=3600.0, help="stream length, s (default: one hour)")
    ap.add_argument("--rate", type=float, default=100.0, help="sample rate, Hz")
    ap.add_argument("--update-s", type=float, default=60.0, help="seconds run through the per-sample path")
    ap.add_argument("--memory-s", type=float, default=300.0, help="seconds run through the tracemalloc pass")
    ap.add_argument("--no-memory", action="store_true", help="skip the tracemalloc pass")
    args = ap.parse_args(argv)

    from nearbit.fusion.pipeline import PaperPipeline, PaperSettings
    from nearbit.sim import simulate

    sc = lab_scenario(args.duration_s, args.rate)
    t_sim, (stream, _) = timed(lambda: simulate(sc))
    n = len(stream)
    offset = tuple(sc.accel.offset_m)
    ref = stream.reference
    rss_base = peak_rss_mb()
    print(f"stream: lab physics stretched to {args.duration_s:g} s at {args.rate:g} Hz = {n:,} samples "
          f"(simulated in {t_sim:.2f} s); cpus: {os.cpu_count()}; load average {os.getloadavg()[0]:.2f}; "
          f"numpy {np.__version__}")

    rows = []  # (what, samples, wall, traced MiB or None)
    results = {}
    for name, settings in (("paper", PaperSettings), ("nearbit", PaperSettings.nearbit)):
        wall, res = timed(lambda: PaperPipeline(ref, offset, settings()).batch(stream))
        results[name] = res
        rows.append((f"pipeline batch ({name})", n, wall, None))
    rss_pipeline = peak_rss_mb()

    m = min(n, int(round(args.update_s * args.rate)))
    head = stream.slice(0, m)
    md = head.md if head.md is not None else np.full(m, np.nan)

    def per_sample():
        p = PaperPipeline(ref, offset, PaperSettings())
        for k in range(m):
            p.update(head.time[k], head.acc[k], head.mag[k], head.gyr[k], md[k], head.flags[k])

    wall, _ = timed(per_sample)
    rows.append(("pipeline update, per sample (paper)", m, wall, None))

    plan = stage_plan(stream, offset, PaperSettings)
    stage_rows = []
    for name, fn in plan:
        wall, _ = timed(fn)
        if name != "(inputs)":
            stage_rows.append([name, n, wall, None])
    rss_stages = peak_rss_mb()

    mem_n = min(n, int(round(args.memory_s * args.rate)))
    if not args.no_memory:
        prefix = stream.slice(0, mem_n)
        rows[0] = rows[0][:3] + (traced_peak_mb(lambda: PaperPipeline(ref, offset, PaperSettings()).batch(prefix)),)
        rows[1] = rows[1][:3] + (traced_peak_mb(
            lambda: PaperPipeline(ref, offset, PaperSettings.nearbit()).batch(prefix)),)
        plan = stage_plan(prefix, offset, PaperSettings)
        i = 0
        for name, fn in plan:
            peak = traced_peak_mb(fn)
            if name != "(inputs)":
                stage_rows[i][3] = peak
                i += 1

    total_stage = sum(r[2] for r in stage_rows)
    w = max(len(r[0]) for r in rows + stage_rows) + 2
    print()
    def mem_cols(mem):
        if mem is None:
            return f"{'':>10}{'':>8}"
        return f"{mem:>10.1f}{mem * 2**20 / mem_n:>8.0f}"

    print(f"{'what':<{w}}{'samples':>10}{'wall s':>10}{'samples/s':>12}{'share':>8}{'peak MiB':>10}{'B/smp':>8}")
    print("-" * (w + 58))
    for what, k, wall, mem in rows:
        print(f"{what:<{w}}{k:>10,}{wall:>10.2f}{k / wall:>12,.0f}{'':>8}{mem_cols(mem)}")
    print("-" * (w + 58))
    for what, k, wall, mem in stage_rows:
        print(f"{what:<{w}}{k:>10,}{wall:>10.2f}{k / wall:>12,.0f}{100 * wall / total_stage:>7.1f}%{mem_cols(mem)}")
    print(f"{'sum of stages':<{w}}{n:>10,}{total_stage:>10.2f}{n / total_stage:>12,.0f}{'100.0%':>8}")
    print()
    if not args.no_memory:
        print(f"peak MiB, B/smp: tracemalloc peak of Python/numpy allocations of that run alone over the first "
              f"{mem_n:,} samples (untimed pass), and per sample")
    print(f"peak RSS: {rss_base:.0f} MiB after simulating (stream + truth + imports), {rss_pipeline:.0f} MiB after "
          f"the whole-stream pipeline runs (+{rss_pipeline - rss_base:.0f} MiB), {rss_stages:.0f} MiB after the stage "
          f"runs; the stream's arrays are {(stream.acc.nbytes * 3 + stream.time.nbytes * 2) / 2**20:.0f} MiB")
    print(f"load average at the end: {', '.join(f'{x:.2f}' for x in os.getloadavg())} on {os.cpu_count()} cpus")
    for name, res in results.items():
        print(f"{name}: {len(res):,} rows, {np.isfinite(res.gtf).mean() * 100:.1f} % with a GTF")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Peers on the shipped scenarios: accuracy, distance to the physical limit, speed, memory.

    python benchmarks/peers.py [--scenarios lab interference field] [--peers vqf fusion ...]
                               [--settle-s 10] [--no-memory] [--tau-sweep]

For each scenario (simulated with its own seed) and each peer of nearbit.evaluation.peers
(plus nearbit's direct method as the baseline), prints evaluate()'s statistics over all rows
and over rows steady for at least --settle-s seconds, the ratio of the RMS error over the last
second of every steady hold to the Cramér-Rao bound of that hold (nearbit.evaluation.bound;
1.0 = at the limit), samples per second (wall clock, one run, no tracing) and the peak of
Python-traced memory during a second run (tracemalloc: numpy arrays and Python objects, not
a C++ library's internal heap). Needs ``pip install nearbit[peers]``.
"""
from __future__ import annotations

import argparse
import time
import tracemalloc

import numpy as np

from nearbit.evaluation.bound import hold_bounds, hold_ratios
from nearbit.evaluation.metrics import evaluate, format_table
from nearbit.evaluation.peers import PEERS, PeerUnavailable, run_peer
from nearbit.fusion.direct import process_direct
from nearbit.sim import load_scenario, simulate


def _run(name, stream, **options):
    if name == "direct":
        return process_direct(stream, stream.reference)
    return run_peer(name, stream, stream.reference, **options)


def _timed(name, stream, memory: bool, **options):
    t0 = time.perf_counter()
    res = _run(name, stream, **options)
    dt = time.perf_counter() - t0
    peak = float("nan")
    if memory:
        tracemalloc.start()
        _run(name, stream, **options)
        peak = tracemalloc.get_traced_memory()[1] / 2**20
        tracemalloc.stop()
    return res, len(stream) / dt, peak


def _summary_line(name, stats, rate, peak):
    cells = "".join(f"{stats[a].rms:>9.3f}{stats[a].max:>9.2f}" for a in ("inc", "azi", "gtf", "mtf"))
    return f"{name:<13}{rate:>11.0f}{peak:>9.1f}{cells}"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", nargs="+", default=["lab", "interference", "field"])
    ap.add_argument("--peers", nargs="+", default=list(PEERS))
    ap.add_argument("--settle-s", type=float, default=10.0)
    ap.add_argument("--no-memory", action="store_true", help="skip the tracemalloc run")
    ap.add_argument("--tau-sweep", action="store_true", help="also sweep VQF tauAcc on each scenario")
    ap.add_argument("--full", action="store_true", help="print evaluate()'s full table per method")
    args = ap.parse_args(argv)

    methods = ["direct"] + [p for p in args.peers if p != "direct"]
    for sc_name in args.scenarios:
        sc = load_scenario(sc_name)
        stream, truth = simulate(sc)
        tc = truth.columns()
        holds = hold_bounds(sc, truth)
        print(f"\n=== {sc_name}: {sc.description}")
        print(f"    {len(stream)} samples at {sc.sample_rate_hz:g} Hz ({sc.duration_s:g} s), seed {sc.seed}; "
              f"field {sc.total_ut} uT, dip {sc.dip_deg}, declination {sc.declination_deg}")
        results = {}
        for m in methods:
            try:
                results[m] = _timed(m, stream, not args.no_memory)
            except PeerUnavailable as exc:
                print(f"    {m}: skipped ({exc})")
        for settle, what in ((0.0, "all rows"), (args.settle_s, f"rows steady >= {args.settle_s:g} s")):
            print(f"\n  -- {what}: RMS and max |error| (deg); samples/s; peak traced MiB")
            print(f"{'method':<13}{'samples/s':>11}{'MiB':>9}" + "".join(
                f"{a + ' rms':>9}{a + ' max':>9}" for a in ("inc", "azi", "gtf", "mtf")))
            for m, (res, rate, peak) in results.items():
                stats = evaluate(res.columns(), tc, settle_s=settle)
                print(_summary_line(m, stats, rate, peak))
                if args.full:
                    print(format_table(stats, title=f"{m} ({sc_name}, {what})"))
        if holds:
            print("\n  -- Cramér-Rao bound (1 sigma, deg) at the end of each steady hold, and each method's"
                  "\n     RMS error over the hold's last second divided by it (inc/azi; 1.0 = at the limit)")
            head = f"{'hold':<22}{'n':>7}{'inc':>7}{'azi':>8}{'sig_a':>7}{'bnd inc':>9}{'bnd azi':>9}"
            print(head + "".join(f"{m:>16}" for m in results))
            ratios = {m: hold_ratios(res, truth, holds, end_s=1.0) for m, (res, _, _) in results.items()}
            for i, h in enumerate(holds):
                flag = "" if h.white else "*"
                line = (f"{(h.label + flag)[:21]:<22}{h.n:>7d}{h.inc_deg:>7.1f}{h.azi_deg:>8.1f}"
                        f"{h.sigma_acc_ms2[0] / sc.gravity:>6.2f}g{h.bound['inc_deg']:>9.4f}{h.bound['azi_deg']:>9.4f}")
                for m in results:
                    r = ratios[m][i]
                    line += f"{r['inc_ratio']:>8.1f}/{r['azi_ratio']:<7.1f}"
                print(line)
            if any(not h.white for h in holds):
                print("     * window holds band-limited vibration or shocks: the white-noise bound is optimistic there")
            extra = sorted({u for h in holds for u in h.unmodelled})
            if extra:
                print("     not in the bound's model but in this scenario: " + ", ".join(extra))
        if args.tau_sweep and "vqf" in " ".join(args.peers):
            print("\n  -- VQF tauAcc sweep (rows steady >= settle): inc rms / azi rms / gtf rms (deg)")
            for tau in (3.0, 10.0, 30.0, 100.0, 300.0):
                res = run_peer("vqf-tuned", stream, stream.reference, tau_acc=tau)
                st = evaluate(res.columns(), tc, settle_s=args.settle_s)
                print(f"     tauAcc {tau:>5g} s: {st['inc'].rms:.3f} / {st['azi'].rms:.3f} / {st['gtf'].rms:.3f}")


if __name__ == "__main__":
    main()

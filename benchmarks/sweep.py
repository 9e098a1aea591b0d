"""Accuracy against vibration σ and sample rate: every method on a lab-like run, against the bound.

    python benchmarks/sweep.py [--quick] [--rates 50 100 200 500 1000] [--sigmas 0.1 0.3 1 2 3]
                               [--methods direct paper nearbit vqf-tuned fusion]
                               [--seconds 20] [--settle-s 10] [--seeds 1] [--jobs 1]
                               [--out-dir sweep-results]

The run (built with nearbit.sim.scenario_from_dict): four steady holds at inclinations 20, 35,
50 and 70° and azimuths 100, 200, 300 and 30°, each ``--seconds`` long after a 5 s smooth move
from the previous one (the first starts at its attitude), the string turning at 30 rpm, with
white Gaussian vibration of σ g on each axis, and the sensor errors and reference field of the
shipped ``lab`` scenario (accelerometer noise, bias, 10 mm radial offset; fluxgate noise; gyro
noise and bias). Only σ and the sample rate change between conditions; each condition is
simulated with the same seed(s).

Per method, σ and rate it prints and writes (``sweep.csv``):

* ``inc_rms``, ``azi_rms``, ``gtf_rms``: evaluate()'s RMS error (deg) over rows steady for at
  least ``--settle-s`` seconds (azimuth where inc >= 5°, toolface where >= 3°, all holds);
* ``inc_bound``, ``azi_bound``: the Cramér-Rao 1σ of each hold's whole steady window (mean over
  holds; nearbit.evaluation.bound.hold_bounds) and ``inc_ratio``, ``azi_ratio``: the RMS error
  over the last second of each hold divided by that hold's bound, RMS over holds and seeds
  (1 = an estimator at the limit). The bound does not model the lab's biases, offset and gyro
  errors, so at low σ those, not the vibration, set a floor and the ratio grows. It also counts
  only the hold's own window, while a filter with a good gyro carries what it learnt in the
  earlier holds through the 5 s moves, so holds 2-4 can sit below 1; ``inc_ratio_h1``,
  ``azi_ratio_h1`` are the first hold's ratios, with no earlier data (RMS over seeds);
* ``missing_pct`` (rows of the scored set with no inclination estimate) and ``samples_per_s``.

With ``--seeds N`` every figure is the mean over N simulated runs. ``sweep.png`` draws the RMS
(and the mean of the two ratios) against σ, one line per method, one column per rate. The peers
(vqf-tuned, fusion) are skipped with a note when their libraries are not installed.
"""
from __future__ import annotations

import argparse
import csv
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

import nearbit
from nearbit.api import METHODS as OWN_METHODS
from nearbit.evaluation.bound import hold_bounds, hold_ratios
from nearbit.evaluation.metrics import evaluate
from nearbit.evaluation.peers import PeerUnavailable, run_peer
from nearbit.evaluation.plots import format_conditions, plot_sweep
from nearbit.sim import load_scenario, scenario_from_dict, simulate

RATES = (50.0, 100.0, 200.0, 500.0, 1000.0)
SIGMAS = (0.1, 0.3, 1.0, 2.0, 3.0)
METHODS = ("direct", "paper", "nearbit", "vqf-tuned", "fusion")
HOLDS = ((20.0, 100.0), (35.0, 200.0), (50.0, 300.0), (70.0, 30.0))  # (inc, azi) deg
RPM = 30.0
MOVE_S = 5.0
SEED = 21
QUICK = dict(rates=(100.0, 500.0), sigmas=(0.3, 2.0), seconds=10.0)
COLUMNS = ("method", "sigma_g", "rate_hz", "inc_rms", "azi_rms", "gtf_rms", "inc_bound", "azi_bound",
           "inc_ratio", "azi_ratio", "inc_ratio_h1", "azi_ratio_h1", "missing_pct", "samples", "samples_per_s", "seeds")


def sweep_scenario(sigma_g: float, rate_hz: float, seconds: float, seed: int = SEED):
    """The lab-like run of this sweep at one vibration σ (g per axis) and sample rate."""
    lab = load_scenario("lab")
    segments = []
    for i, (inc, azi) in enumerate(HOLDS):
        seg = {"label": f"hold {i + 1} (inc {inc:g}, azi {azi:g})", "inclination_deg": inc,
               "azimuth_deg": azi, "rpm": RPM, "vibration_g": [sigma_g] * 3}
        if i == 0:
            seg["duration_s"] = seconds
        else:
            seg.update(duration_s=MOVE_S + seconds, ramp_s=MOVE_S)
        segments.append(seg)
    a, m, g = lab.accel, lab.mag, lab.gyro
    data = {
        "name": f"sweep-{sigma_g:g}g-{rate_hz:g}hz", "sample_rate_hz": float(rate_hz), "seed": int(seed),
        "description": f"sweep: {len(HOLDS)} holds of {seconds:g} s, {RPM:g} rpm, {sigma_g:g} g, {rate_hz:g} Hz",
        "field": {"total_ut": lab.total_ut, "dip_deg": lab.dip_deg, "declination_deg": lab.declination_deg,
                  "latitude_deg": lab.latitude_deg},
        "initial": {"inclination_deg": HOLDS[0][0], "azimuth_deg": HOLDS[0][1], "toolface_deg": 0.0},
        "sensors": {
            "accel": {"noise_ms2": a.noise_ms2, "bias_ms2": list(a.bias_ms2), "offset_m": list(a.offset_m)},
            "mag": {"noise_ut": m.noise_ut, "hard_iron_ut": list(m.hard_iron_ut)},
            "gyro": {"noise_dps": g.noise_dps, "bias_dps": list(g.bias_dps)},
        },
        "segment": segments,
    }
    return scenario_from_dict(data, "<sweep>")


def _rms(values) -> float:
    v = np.asarray(values, float)
    v = v[np.isfinite(v)]
    return float(np.sqrt(np.mean(v**2))) if v.size else float("nan")


def _run(method, stream):
    if method in OWN_METHODS:
        return nearbit.process(stream, method=method)
    return run_peer(method, stream, stream.reference)


def run_condition(sigma_g, rate_hz, methods, seconds, settle_s, seeds):
    """One (σ, rate): simulate, run every method, score. Returns (rows, notes)."""
    acc = {m: [] for m in methods}
    notes = []
    skipped = set()
    n_samples = 0
    for k in range(seeds):
        sc = sweep_scenario(sigma_g, rate_hz, seconds, SEED + k)
        stream, truth = simulate(sc)
        tc = truth.columns()
        holds = hold_bounds(sc, truth)
        n_samples = len(stream)
        for m in methods:
            if m in skipped:
                continue
            t0 = time.perf_counter()
            try:
                res = _run(m, stream)
            except PeerUnavailable as exc:
                skipped.add(m)
                notes.append(f"{m}: skipped ({exc})")
                continue
            dt = time.perf_counter() - t0
            st = evaluate(res.columns(), tc, settle_s=settle_s)
            hr = hold_ratios(res, truth, holds)
            scored = st["inc"].n_scored + st["inc"].n_missing
            acc[m].append({
                "inc_rms": st["inc"].rms, "azi_rms": st["azi"].rms, "gtf_rms": st["gtf"].rms,
                "inc_bound": np.mean([h["inc_bound"] for h in hr]), "azi_bound": np.mean([h["azi_bound"] for h in hr]),
                # RMS over holds: 1.0 for an estimator at the bound (a mean of |ratio| would be ~0.8)
                "inc_ratio": _rms([h["inc_ratio"] for h in hr]),
                "azi_ratio": _rms([h["azi_ratio"] for h in hr]),
                "inc_ratio_h1": hr[0]["inc_ratio"] if hr else float("nan"),
                "azi_ratio_h1": hr[0]["azi_ratio"] if hr else float("nan"),
                "missing_pct": 100.0 * st["inc"].n_missing / scored if scored else float("nan"),
                "samples_per_s": len(stream) / dt if dt > 0 else float("inf"),
            })
    rows = []
    for m in methods:
        if not acc[m]:
            continue
        row = {"method": m, "sigma_g": float(sigma_g), "rate_hz": float(rate_hz)}
        for key in acc[m][0]:
            vals = np.array([a[key] for a in acc[m]], float)
            # RMS over seeds for errors and ratios, mean for the rest
            rms = key.endswith("_rms") or "_ratio" in key
            row[key] = _rms(vals) if rms else float(np.nanmean(vals))
        row["samples"] = n_samples
        row["seeds"] = seeds
        rows.append(row)
    return rows, notes


def format_row(r):
    return (f"{r['method']:<11}{r['sigma_g']:>6g}{r['rate_hz']:>7g}{r['inc_rms']:>9.3f}{r['azi_rms']:>9.3f}"
            f"{r['gtf_rms']:>9.3f}{r['inc_bound']:>9.3f}{r['azi_bound']:>9.3f}{r['inc_ratio']:>8.2f}"
            f"{r['azi_ratio']:>8.2f}{r['inc_ratio_h1']:>7.2f}{r['azi_ratio_h1']:>7.2f}"
            f"{r['missing_pct']:>6.1f}{r['samples_per_s']:>10.0f}")


HEADER = (f"{'method':<11}{'σ g':>6}{'Hz':>7}{'inc rms':>9}{'azi rms':>9}{'gtf rms':>9}{'inc CRB':>9}"
          f"{'azi CRB':>9}{'inc/CRB':>8}{'azi/CRB':>8}{'h1 inc':>7}{'h1 azi':>7}{'miss%':>6}{'samples/s':>10}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    ap.add_argument("--quick", action="store_true",
                    help=f"rates {QUICK['rates']}, σ {QUICK['sigmas']}, {QUICK['seconds']:g} s holds "
                         "(explicit --rates/--sigmas/--seconds still win)")
    ap.add_argument("--rates", nargs="+", type=float, help="sample rates, Hz")
    ap.add_argument("--sigmas", nargs="+", type=float, help="vibration σ per axis, g")
    ap.add_argument("--methods", nargs="+", default=list(METHODS))
    ap.add_argument("--seconds", type=float, help="steady seconds per hold (default 20, quick 10)")
    ap.add_argument("--settle-s", type=float, help="score rows steady this long (default: half a hold)")
    ap.add_argument("--seeds", type=int, default=1, help="simulated runs per condition (mean)")
    ap.add_argument("--jobs", type=int, default=1, help="conditions run in parallel processes")
    ap.add_argument("--out-dir", default="sweep-results")
    args = ap.parse_args(argv)

    rates = tuple(args.rates or (QUICK["rates"] if args.quick else RATES))
    sigmas = tuple(args.sigmas or (QUICK["sigmas"] if args.quick else SIGMAS))
    seconds = args.seconds or (QUICK["seconds"] if args.quick else 20.0)
    settle_s = args.settle_s if args.settle_s is not None else seconds / 2
    if not 0 <= settle_s < seconds:
        ap.error("--settle-s must be in [0, --seconds)")
    out = Path(args.out_dir)
    out.mkdir(parents=True, exist_ok=True)

    conditions = format_conditions(
        rpm=RPM, holds=f"{len(HOLDS)} × {seconds:g} s at inc {min(h[0] for h in HOLDS):g}-{max(h[0] for h in HOLDS):g}°",
        scored=f"rows steady ≥ {settle_s:g} s", sensors="lab errors", seeds=args.seeds)
    print(f"sweep: {conditions}; rates {', '.join(f'{r:g}' for r in rates)} Hz; "
          f"σ {', '.join(f'{s:g}' for s in sigmas)} g; methods {', '.join(args.methods)}", flush=True)
    grid = [(s, r) for r in rates for s in sigmas]
    rows, notes = [], []
    t_start = time.perf_counter()
    print(HEADER, flush=True)
    if args.jobs > 1:
        pool = ProcessPoolExecutor(max_workers=args.jobs)
        futures = [pool.submit(run_condition, s, r, args.methods, seconds, settle_s, args.seeds) for s, r in grid]
        results = (f.result() for f in futures)
    else:
        pool = None
        results = (run_condition(s, r, args.methods, seconds, settle_s, args.seeds) for s, r in grid)
    for rws, nts in results:
        for r in rws:
            print(format_row(r), flush=True)
        rows += rws
        for n in nts:
            if n not in notes:
                notes.append(n)
                print("  " + n, flush=True)
        # write as we go, so a long run interrupted still leaves its table
        with open(out / "sweep.csv", "w", newline="", encoding="utf-8") as f:
            w = csv.DictWriter(f, fieldnames=COLUMNS, extrasaction="ignore")
            w.writeheader()
            for r in rows:
                w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()})
    if pool:
        pool.shutdown()
    print(f"\n{len(grid)} conditions in {time.perf_counter() - t_start:.0f} s", flush=True)

    rows.sort(key=lambda r: (args.methods.index(r["method"]), r["sigma_g"], r["rate_hz"]))
    print("\nsorted by method, σ, rate (degrees; CRB = Cramér-Rao 1σ of a hold, mean over holds;"
          " ratio = RMS over each hold's last second ÷ its CRB, RMS over holds and seeds; h1 = first hold only)")
    print(HEADER)
    last = None
    for r in rows:
        if last is not None and r["method"] != last:
            print()
        print(format_row(r))
        last = r["method"]
    png = plot_sweep(rows, out / "sweep.png", title="Accuracy against vibration σ and sample rate",
                     conditions=conditions)
    print(f"\nwrote {out / 'sweep.csv'} and {png}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

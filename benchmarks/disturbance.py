"""Benchmark: magnetic disturbance on the shipped `disturbance` scenario, and σ coverage.

    python benchmarks/disturbance.py [--methods nearbit nearbit-offline paper] [--coverage]

Part 1 runs each method on the `disturbance` scenario (100 Hz, 360 s, 60-100 rpm, 1-1.5 g,
three depth-fixed anomalies of 2, 4 and 6 µT and a 1.5 µT axial step of the string's
magnetisation) and on the same scenario without the disturbances (same noise and motion),
and prints per stretch (clean / anomaly) the RMS inclination, azimuth and GTF error of both
runs, the share of rows flagged `mag_disturbed`, and the azimuth error over the last 10 s of
each clean stretch.

Part 2 (``--coverage``): the share of rows whose |error| is within the reported 1σ and 2σ
(68 % and 95 % if σ is honest), per angle, on the shipped scenarios, rows steady ≥ 10 s.
``--ensemble N``: the same over N runs of each scenario, each with its own noise and its own
sensor biases drawn from the filter's priors: a shipped run's biases are one draw that all
its rows share, so its coverage says how that draw fell, not whether σ is honest.
A script, not a test: it asserts nothing.
"""
from __future__ import annotations

import argparse
import copy
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _common import peak_rss_mb  # noqa: E402

import nearbit  # noqa: E402
from nearbit.sim import load_scenario, simulate  # noqa: E402
from nearbit.sim.simulate import truth_angles_deg  # noqa: E402


def _wrap(x):
    return (x + 180.0) % 360.0 - 180.0


def _rms(x):
    x = x[np.isfinite(x)]
    return float(np.sqrt(np.mean(x * x))) if len(x) else float("nan")


def _run(sc, method):
    stream, truth = simulate(sc)
    t0 = time.perf_counter()
    res = nearbit.process(stream, method=method, reference=stream.reference, accel_offset_m=tuple(sc.accel.offset_m))
    return res, truth, len(stream) / (time.perf_counter() - t0)


def _errors(res, truth):
    tr = truth_angles_deg(truth)
    return (res.inc - tr["inc_deg"], _wrap(res.azi - tr["azi_deg"]), _wrap(res.gtf - tr["gtf_deg"]))


def disturbance_table(methods):
    sc = load_scenario("disturbance")
    clean = copy.deepcopy(sc)
    clean.anomalies = []
    clean.magnetisation_steps = []
    print("disturbance scenario: 100 Hz, 360 s, 60-100 rpm, 1-1.5 g white vibration, inc 36-39°, "
          "F 53.74 µT, dip 55.8°; anomalies 2, 4, 6 µT fixed in depth, then a 1.5 µT axial step")
    print("RMS error, degrees: disturbed run (its clean twin); flagged = rows with status mag_disturbed")
    for m in methods:
        res_d, truth, rate = _run(sc, m)
        res_c, _, _ = _run(clean, m)
        ed, ec = _errors(res_d, truth), _errors(res_c, truth)
        dist = np.asarray(truth.mag_disturbed, bool)
        flag = np.array(["mag_disturbed" in s for s in res_d.status])
        t = truth.time
        edges = np.flatnonzero(np.diff(dist.astype(int))) + 1
        print(f"\n{m} ({rate / 1e3:.0f} k samples/s): flagged {flag[dist].mean() * 100:.0f} % of disturbed rows, "
              f"{flag[~dist].mean() * 100:.2f} % of clean rows (clean twin: "
              f"{np.mean(['mag_disturbed' in s for s in res_c.status]) * 100:.2f} %)")
        print(f"  {'stretch':<22}{'inc':>16}{'azi':>16}{'gtf':>16}{'flagged':>9}   azi, last 10 s")
        for idx in np.split(np.arange(len(t)), edges):
            lab = ("anomaly" if dist[idx[0]] else "clean") + f" {t[idx[0]]:.0f}-{t[idx[-1]]:.0f} s"
            cells = "".join(f"{_rms(a[idx]):>8.3f} ({_rms(b[idx]):.3f})" for a, b in zip(ed, ec))
            line = f"  {lab:<22}{cells}{flag[idx].mean() * 100:>8.0f}%"
            if not dist[idx[0]]:
                last = idx[t[idx] >= t[idx[-1]] - 10.0]
                line += f"   {_rms(ed[1][last]):.3f} ({_rms(ec[1][last]):.3f})"
            print(line)


def _coverage_cells(res, truth):
    """|error|/σ of the steady rows (≥ 10 s; azimuth where inc ≥ 5°, GTF ≥ 3°) per angle."""
    errs = _errors(res, truth)
    tr = truth_angles_deg(truth)
    steady = np.asarray(truth.steady_s) >= 10.0
    out = []
    for e, key, need_inc in zip(errs, ("inc_sigma_deg", "azi_sigma_deg", "gtf_sigma_deg"), (0.0, 5.0, 3.0)):
        s = res.extra.get(key)
        k = steady & np.isfinite(e) & np.isfinite(s) & (tr["inc_deg"] >= need_inc)
        out.append(np.abs(e[k]) / s[k])
    return out


def _cells(zs):
    cells = ""
    for z in zs:
        cells += (f"{np.mean(z <= 1) * 100:>7.0f}/{np.mean(z <= 2) * 100:<4.0f}" if len(z) else f"{'-':>7s}/{'-':<4s}")
    return cells


def coverage_table(methods, names=("lab", "interference", "field", "disturbance"), ensemble=0,
                   draw=("accel", "gyro")):
    print("\nσ coverage: share of rows (steady >= 10 s; azimuth where inc >= 5°) with |error| <= 1σ / 2σ "
          "(honest: 68 / 95 %)")
    if ensemble:
        drawn = [x for x, on in (("accelerometer N(0, 0.003 m/s²)", "accel" in draw),
                                  ("gyro N(0, 0.2 °/s)", "gyro" in draw),
                                  ("the fluxgate triad turned against the accelerometers' by N(0, 0.1°) about each "
                                   "axis (the chain's mag_misalignment_deg)", "misalign" in draw)) if on]
        print(f"  over {ensemble} runs a scenario: each its own noise (seeds 500-{499 + ensemble})"
              + (f" and its own sensor biases drawn from the filter's priors ({', '.join(drawn)} per axis; the others "
                 f"as shipped)" if drawn else "") + "; the shipped run's biases are one draw, shared by all its rows")
    print(f"  {'scenario':<14}{'method':<17}{'inc':>12}{'azi':>12}{'gtf':>12}")
    for name in names:
        base = load_scenario(name)
        for m in methods:
            if not ensemble:
                res, truth, _ = _run(base, m)
                print(f"  {name:<14}{m:<17}{_cells(_coverage_cells(res, truth))}")
                continue
            acc = [[], [], []]
            for i in range(ensemble):
                rng = np.random.default_rng(1000 + i)
                sc = copy.deepcopy(base)
                sc.seed = 500 + i
                acc_b, gyr_b = rng.normal(0.0, 0.003, 3), rng.normal(0.0, 0.2, 3)
                rx, ry, rz = np.radians(rng.normal(0.0, 0.1, 3))
                if "misalign" in draw:
                    # the fluxgate triad turned by r against the accelerometers' (which are the tool
                    # frame, the truth's): its readings (I − [r×]) S b, S the scenario's soft iron
                    turn = np.array([[1.0, rz, -ry], [-rz, 1.0, rx], [ry, -rx, 1.0]])
                    sc.mag.soft_iron = tuple(map(tuple, turn @ np.asarray(sc.mag.soft_iron, float)))
                if "accel" in draw:
                    sc.accel.bias_ms2 = tuple(acc_b)
                if "gyro" in draw:
                    sc.gyro.bias_dps = tuple(gyr_b)
                res, truth, _ = _run(sc, m)
                for j, z in enumerate(_coverage_cells(res, truth)):
                    acc[j].append(z)
            print(f"  {name:<14}{m:<17}{_cells([np.concatenate(a) for a in acc])}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--methods", nargs="+", default=["nearbit", "nearbit-offline", "paper"])
    ap.add_argument("--coverage", action="store_true", help="also the σ coverage on the shipped scenarios")
    ap.add_argument("--ensemble", type=int, default=0, metavar="N",
                    help="the coverage over N runs of each scenario, noise and sensor biases drawn anew each run")
    ap.add_argument("--draw", default="accel,gyro",
                    help="with --ensemble: which errors are drawn from the filter's priors (accel, gyro, misalign: "
                         "the triads' misalignment; 'none')")
    args = ap.parse_args(argv)
    disturbance_table(args.methods)
    if args.coverage or args.ensemble:
        coverage_table([m for m in args.methods if m != "paper"] or args.methods, ensemble=args.ensemble,
                       draw=tuple(x for x in args.draw.split(",") if x in ("accel", "gyro", "misalign")))
    print(f"\npeak RSS {peak_rss_mb():.0f} MiB")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

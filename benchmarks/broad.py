"""Benchmark: nearbit and VQF on BROAD's real IMU trials with optical truth (8 trials).

    python benchmarks/broad.py [--data DIR] [--trials SUBSTR ...] [--methods vqf nearbit ...]
                               [--json FILE] [--max-lag N] [--no-memory]

BROAD: D. Laidig, M. Caruso, A. Cereatti, T. Seel, "A Benchmark for Robust Inertial Orientation
Estimation", Data 6(7), 2021 (data CC BY 4.0). The trials are read from ``../shared/data/broad/``
next to the repository (or ``--data``); without them the script says so and exits 0. Scoring is
BROAD's own ``broad_utils.calculateRMSE`` (imported from the data folder, not copied): total,
heading and inclination RMSE in degrees over the movement rows, no heading offset removed.

Methods: ``vqf`` / ``vqf-offline`` (pip package vqf, default parameters, on BROAD's raw data in
its own frame: ``VQF(Ts).updateBatch`` quat9D and ``offlineVQF`` quat9D) and nearbit's
``nearbit`` (online, real time), ``nearbit-offline`` and ``paper`` through ``nearbit.process``.

How a BROAD trial becomes a nearbit stream (one fixed rule for every trial, no tuning):

* rest rows: the rows before ``movement`` first becomes true, at most the first ``REST_S`` s;
* tool axes: BROAD's IMU lies about flat, so its own z would be nearbit's near-vertical tool
  axis, where azimuth and toolface are undefined. Tool z is the IMU axis e_k most perpendicular
  to the mean specific force over the rest rows (k = argmin |mean f_k|, + sign); tool x, y are
  the next two IMU axes in cyclic order (e_{k+1}, e_{k+2}), a right-handed frame. C_Sb holds
  the tool axes in S as columns and every sensor is fed as C_Sbᵀ·v; the accelerometer as
  acc_tool = −C_Sbᵀ·f (nearbit reads gravity, BROAD specific force);
* reference: F = mean |mag| over the rest rows, dip = 90° − angle(mean mag, mean gravity)
  over the rest rows, declination 0 (BROAD's north is the horizontal field the IMU sees),
  gravity the standard value; accelerometer radial offset 0;
* back to BROAD: C_bn = Rz(A)·Ry(I)·Rz(T − 90°) from the result's inc/azi/gtf; rows where one
  of them is NaN (warm-up, near-vertical blanking) take KF1's raw angles (``*_kf1_deg`` extra
  columns) where the result has them, else hold the last valid attitude (leading rows take
  the first one); C_ES = C_En·C_bn·C_Sbᵀ with C_nE = [[0,1,0],[1,0,0],[0,0,−1]].

Checks before scoring: the truth sent through the same chain (q_ES → C_bn → I, A, T in degrees
→ C_bn → q_ES) must come back to 1e-9, and nearbit's estimate must agree with the truth on the
rest rows before the first movement (after the warm-up) to a few degrees (a 90°/180° error
there is a frame bug); both are printed per trial.

Also measured per trial and method: the output lag, the time shift τ (samples, −N..+N in
quarter samples) for which the estimate read at t + τ (quaternions interpolated component-wise
on a sign-continuous track, then normalised) has the least total RMSE; τ > 0 means the
estimate is late. Samples/s is wall clock of the method's call alone (one run); peak MiB is the
tracemalloc peak of a second, untimed run on the first trial (Python/numpy allocations; not a
C++ library's own heap), and the process's peak RSS is printed at the end.
A script, not a test: it asserts nothing except the frame chain's round trip.
"""
from __future__ import annotations

import argparse
import importlib.util
import json
import os
import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _common import peak_rss_mb  # noqa: E402

from nearbit.streams.calibration import fluxgate_delay  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
DEFAULT_DATA = REPO.parent / "shared" / "data" / "broad"

METHODS = ("vqf", "vqf-offline", "nearbit", "nearbit-offline", "paper")
UNDISTURBED = ("03", "07", "11", "16")
DISTURBED = ("24", "27", "30", "33")
REST_S = 3.0  #: at most this much of the initial rest gives C_Sb and the reference field
REST_WARN_DEG = 5.0  #: a rest-row error above this is flagged (a frame bug shows as 90° or 180°)
METRICS = ("total_rmse_deg", "heading_rmse_deg", "inclination_rmse_deg")

#: ENU (BROAD's earth frame E) <-> NED (nearbit's n): C_nE maps E vectors to n; symmetric
C_NE = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
C_EN = C_NE.T


# --------------------------------------------------------------------------- data


def load_broad_utils(data_dir):
    """BROAD's own broad_utils.py, imported from the data folder by path."""
    path = Path(data_dir) / "broad_utils.py"
    spec = importlib.util.spec_from_file_location("broad_utils", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def trial_files(data_dir, filters=None):
    files = sorted(Path(data_dir).glob("*.npz"))
    if filters:
        files = [f for f in files if any(s in f.stem for s in filters)]
    return files


def load_trial(path, max_s=None):
    """One trial as float64 arrays (optionally only the first max_s seconds)."""
    with np.load(path) as d:
        fs = float(d["fs"])
        n = len(d["acc"]) if max_s is None else min(len(d["acc"]), int(round(max_s * fs)))
        out = {k: np.ascontiguousarray(d[k][:n], dtype=float) for k in ("gyr", "acc", "mag", "opt_quat")}
        out["movement"] = np.asarray(d["movement"][:n], dtype=bool)
    out["fs"] = fs
    out["name"] = Path(path).stem
    return out


def rest_rows(movement, fs, max_s=REST_S):
    """Number of initial rest rows: before the first movement row, at most max_s seconds."""
    first = int(np.argmax(movement)) if movement.any() else len(movement)
    return max(1, min(first, int(round(max_s * fs))))


# --------------------------------------------------------------------------- frames


def choose_c_sb(acc, n_rest):
    """C_Sb (tool axes in S as columns) by the fixed rule: tool z = the IMU axis most
    perpendicular to the mean specific force over the rest rows, x and y the next two IMU
    axes in cyclic order (right-handed)."""
    f = acc[:n_rest].mean(axis=0)
    k = int(np.argmin(np.abs(f / np.linalg.norm(f))))
    eye = np.eye(3)
    return np.column_stack([eye[(k + 1) % 3], eye[(k + 2) % 3], eye[k]])


def reference_from_rest(acc, mag, n_rest):
    """ReferenceField from the rest rows: F = mean |mag|, dip from the angle between the mean
    field and mean gravity (= −mean specific force), declination 0."""
    from nearbit import ReferenceField

    m = mag[:n_rest].mean(axis=0)
    g_down = -acc[:n_rest].mean(axis=0)
    cosang = np.dot(m, g_down) / (np.linalg.norm(m) * np.linalg.norm(g_down))
    dip = 90.0 - np.degrees(np.arccos(np.clip(cosang, -1.0, 1.0)))
    total = float(np.mean(np.linalg.norm(mag[:n_rest], axis=1)))
    return ReferenceField(total_ut=total, dip_deg=float(dip), declination_deg=0.0)


def to_stream(trial, c_sb):
    """nearbit SensorStream of a trial: v_b = C_Sbᵀ·v_S for every sensor, acc_tool = −f_b."""
    from nearbit import SensorStream

    n = len(trial["acc"])
    return SensorStream(
        time=np.arange(n) / trial["fs"], acc=-(trial["acc"] @ c_sb), mag=trial["mag"] @ c_sb,
        gyr=trial["gyr"] @ c_sb, source=trial["name"],
    )


def q_es_from_c_bn(c_bn, c_sb):
    """q_ES (scalar first, S → ENU) of tool attitudes C_bn (n, 3, 3): C_ES = C_En·C_bn·C_Sbᵀ."""
    from nearbit.conventions.rotations import quat_from_dcm

    return quat_from_dcm(C_EN @ c_bn @ c_sb.T)


def c_bn_from_q_es(q_es, c_sb):
    """Tool attitudes C_bn = C_nE·C_ES·C_Sb of BROAD quaternions q_ES."""
    from nearbit.conventions.rotations import dcm_from_quat

    q = q_es / np.linalg.norm(q_es, axis=1, keepdims=True)
    return C_NE @ dcm_from_quat(q) @ c_sb


def c_bn_from_angles_deg(inc, azi, gtf):
    from nearbit.conventions.rotations import dcm_from_angles

    return dcm_from_angles(np.radians(inc), np.radians(azi), np.radians(gtf))


def angles_deg_from_c_bn(c_bn):
    from nearbit.conventions.rotations import angles_from_dcm

    return tuple(np.degrees(a) for a in angles_from_dcm(c_bn))


def quat_distance(p, q):
    """Row-wise min(|p − q|, |p + q|) (q and −q are the same rotation)."""
    return np.minimum(np.linalg.norm(p - q, axis=1), np.linalg.norm(p + q, axis=1))


def truth_round_trip(trial, c_sb):
    """Largest quaternion difference of the truth through q_ES → C_bn → (I, A, T) degrees →
    C_bn → q_ES, over the rows where the truth is known."""
    q = trial["opt_quat"]
    ok = np.isfinite(q).all(axis=1)
    q = q[ok] / np.linalg.norm(q[ok], axis=1, keepdims=True)
    inc, azi, gtf = angles_deg_from_c_bn(c_bn_from_q_es(q, c_sb))
    back = q_es_from_c_bn(c_bn_from_angles_deg(inc, azi, gtf), c_sb)
    return float(np.max(quat_distance(back, q)))


def result_angles(res):
    """(inc, azi, gtf) degrees of a SurveyResult with every row filled, and the counts:
    blank = rows where the reported inc, azi or gtf is NaN; kf1 = of those, filled from KF1's
    raw angles; held = filled by holding the last (or, leading, the first) valid attitude."""
    ang = np.column_stack([res.inc, res.azi, res.gtf]).astype(float)
    blank = ~np.isfinite(ang).all(axis=1)
    n_kf1 = 0
    cols = ("inc_kf1_deg", "azi_kf1_deg", "gtf_kf1_deg")
    if all(c in res.extra for c in cols):
        kf1 = np.column_stack([res.extra[c] for c in cols]).astype(float)
        use = blank & np.isfinite(kf1).all(axis=1)
        ang[use] = kf1[use]
        n_kf1 = int(use.sum())
    bad = ~np.isfinite(ang).all(axis=1)
    n_held = int(bad.sum())
    if bad.all():
        raise RuntimeError("no row has an estimate")
    if bad.any():
        idx = np.where(~bad, np.arange(len(ang)), 0)
        np.maximum.accumulate(idx, out=idx)
        first = int(np.argmax(~bad))
        idx[:first] = first
        ang = ang[idx]
    return ang[:, 0], ang[:, 1], ang[:, 2], {"blank": int(blank.sum()), "kf1": n_kf1, "held": n_held}


def q_es_from_result(res, c_sb):
    inc, azi, gtf, counts = result_angles(res)
    return q_es_from_c_bn(c_bn_from_angles_deg(inc, azi, gtf), c_sb), counts


# --------------------------------------------------------------------------- scoring


def score(utils, q_est, trial):
    r = utils.calculateRMSE(q_est, trial["opt_quat"], trial["movement"])
    return {k: float(r[k]) for k in METRICS}


def rest_check(utils, q_est, trial, skip_s=REST_S):
    """Total and inclination RMSE (deg) over the rest rows before the first movement, after the
    first skip_s seconds (warm-up, alignment), or None if there are no such rows."""
    first = int(np.argmax(trial["movement"])) if trial["movement"].any() else len(trial["movement"])
    rows = np.zeros(len(q_est), bool)
    rows[int(round(skip_s * trial["fs"])):first] = True
    rows &= np.isfinite(trial["opt_quat"]).all(axis=1)
    if not rows.any():
        return None
    r = utils.calculateRMSE(q_est, trial["opt_quat"], rows)
    return {k: float(r[k]) for k in METRICS}


def continuous(q):
    """The same rotations with signs chosen so that consecutive quaternions have q·q' ≥ 0."""
    q = np.asarray(q, float) / np.linalg.norm(q, axis=1, keepdims=True)
    flip = np.ones(len(q))
    flip[1:] = np.where(np.sum(q[1:] * q[:-1], axis=1) < 0.0, -1.0, 1.0)
    return q * np.cumprod(flip)[:, None]


def shifted(q, tau):
    """q read at row i + tau (component-wise linear interpolation, ends clamped, normalised)."""
    n = len(q)
    x = np.clip(np.arange(n) + tau, 0, n - 1)
    i0 = np.floor(x).astype(int)
    i1 = np.minimum(i0 + 1, n - 1)
    w = (x - i0)[:, None]
    out = (1.0 - w) * q[i0] + w * q[i1]
    return out / np.linalg.norm(out, axis=1, keepdims=True)


def output_lag(utils, q_est, trial, max_lag=3.0, step=0.25):
    """The shift τ (samples) minimising total RMSE of q_est(t + τ) against the truth."""
    qc = continuous(q_est)
    taus = np.arange(-max_lag, max_lag + 0.5 * step, step)
    costs = [utils.calculateRMSE(shifted(qc, t), trial["opt_quat"], trial["movement"])["total_rmse_deg"]
             for t in taus]
    k = int(np.argmin(costs))
    return float(taus[k]), float(costs[k])


# --------------------------------------------------------------------------- methods


def run_method(method, trial, c_sb, reference, config=None):
    """q_ES estimate (n, 4), counts of filled rows (nearbit methods) and status counts."""
    if method in ("vqf", "vqf-offline"):
        from vqf import VQF, offlineVQF

        ts = 1.0 / trial["fs"]
        gyr, acc, mag = (np.ascontiguousarray(trial[k]) for k in ("gyr", "acc", "mag"))
        if method == "vqf":
            out = VQF(ts).updateBatch(gyr, acc, mag)
        else:
            out = offlineVQF(gyr, acc, mag, ts, None)
        return np.asarray(out["quat9D"], float), None, None
    import nearbit

    stream = to_stream(trial, c_sb)
    # a settings file holds one method's tables ([nearbit] for nearbit and nearbit-offline,
    # [paper] for paper); the others run at their defaults
    table = "paper" if method == "paper" else "nearbit"
    if config is not None and table not in config:
        config = None
    res = nearbit.process(stream, method=method, reference=reference, config=config)
    q, counts = q_es_from_result(res, c_sb)
    states, nums = np.unique(np.asarray(res.status, dtype=str), return_counts=True)
    return q, counts, {str(s): int(c) for s, c in zip(states, nums)}


def traced_peak_mb(fn) -> float:
    tracemalloc.start()
    try:
        fn()
        return tracemalloc.get_traced_memory()[1] / 2**20
    finally:
        tracemalloc.stop()


# --------------------------------------------------------------------------- main


def _mean(rows, names, metric):
    vals = [rows[n][metric] for n in names if n in rows]
    return float(np.mean(vals)) if vals else float("nan"), len(vals)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=str(DEFAULT_DATA), help=f"folder of the trials (default {DEFAULT_DATA})")
    ap.add_argument("--trials", nargs="+", help="only trials whose name contains one of these")
    ap.add_argument("--methods", nargs="+", default=list(METHODS), choices=METHODS)
    ap.add_argument("--json", help="write the numbers to this file")
    ap.add_argument("--max-lag", type=float, default=3.0, help="lag search range ± samples (quarter steps)")
    ap.add_argument("--no-memory", action="store_true", help="skip the tracemalloc pass")
    ap.add_argument("--config", help="a TOML settings file for the nearbit methods, as `nearbit process --config`")
    args = ap.parse_args(argv)
    config = None
    if args.config:
        import tomllib

        with open(args.config, "rb") as fh:
            config = tomllib.load(fh)
        print(f"settings of {args.config} for the methods whose table it holds ({', '.join(sorted(config))}); "
              "the others at their defaults")

    data = Path(args.data)
    files = trial_files(data, args.trials) if data.is_dir() else []
    if not data.is_dir() or not (data / "broad_utils.py").is_file() or not files:
        print(f"BROAD trials not found in {data} (need *.npz and broad_utils.py): nothing to do")
        return 0
    utils = load_broad_utils(data)
    print(f"BROAD (Laidig et al., Data 6(7), 2021): {len(files)} trials from {data}; cpus {os.cpu_count()}, "
          f"load average {os.getloadavg()[0]:.2f}")

    print("per trial and method: RMSE total/heading/inclination (deg); lag (samples, * = at the search edge); "
          f"rest: total/inclination RMSE on the rest rows after {REST_S:g} s with truth (deg, (!) above "
          f"{REST_WARN_DEG:g}); NaN rows of the result and how they were filled; statuses other than ok")
    results = {m: {} for m in args.methods}
    lags = {m: {} for m in args.methods}
    rates = {m: [0, 0.0] for m in args.methods}
    extra = {m: {} for m in args.methods}
    trials_info = {}
    delays = []
    first_trial = None
    for path in files:
        trial = load_trial(path)
        name = trial["name"]
        n = len(trial["acc"])
        n_rest = rest_rows(trial["movement"], trial["fs"])
        c_sb = choose_c_sb(trial["acc"], n_rest)
        ref = reference_from_rest(trial["acc"], trial["mag"], n_rest)
        rt = truth_round_trip(trial, c_sb)
        axis = "xyz"[int(np.argmax(c_sb[:, 2]))]
        delay = fluxgate_delay(np.arange(n) / trial["fs"], trial["gyr"], trial["mag"])
        delays.append(delay.delay_s)
        print(f"\n{name}: {n} rows ({n / trial['fs']:.0f} s), rest rows {n_rest}, tool z = IMU {axis}, "
              f"F {ref.total_ut:.2f} uT, dip {ref.dip_deg:.2f} deg; truth round trip {rt:.1e}; "
              f"magnetometer delay behind the gyros {delay.delay_s * 1e3:.2f} ± {delay.sigma_s * 1e3:.2f} ms")
        if not rt < 1e-9:
            raise AssertionError(f"{name}: frame chain round trip {rt:.3g} > 1e-9")
        trials_info[name] = {"rows": n, "rest_rows": n_rest, "tool_z_imu_axis": axis, "c_sb": c_sb.tolist(),
                             "reference": ref.as_dict(), "round_trip": rt, "mag_delay_s": delay.delay_s}
        if first_trial is None:
            first_trial = (trial, c_sb, ref)
        for m in args.methods:
            t0 = time.perf_counter()
            q, counts, status = run_method(m, trial, c_sb, ref, config)
            wall = time.perf_counter() - t0
            rates[m][0] += n
            rates[m][1] += wall
            results[m][name] = score(utils, q, trial)
            lag, lag_cost = output_lag(utils, q, trial, args.max_lag)
            lags[m][name] = lag
            rc = rest_check(utils, q, trial)
            extra[m][name] = {"lag_samples": lag, "rmse_at_lag": lag_cost, "rest_check": rc, "filled": counts,
                              "status": status, "samples_per_s": n / wall}
            r = results[m][name]
            nan = float("nan")
            line = (f"  {m:<16}{r['total_rmse_deg']:>8.2f}{r['heading_rmse_deg']:>8.2f}"
                    f"{r['inclination_rmse_deg']:>8.2f}   lag {lag:+5.2f}{'*' if abs(lag) >= args.max_lag else ' '}"
                    f"   rest {rc['total_rmse_deg'] if rc else nan:5.2f}/{rc['inclination_rmse_deg'] if rc else nan:4.2f}"
                    f"{' (!)' if rc and rc['total_rmse_deg'] > REST_WARN_DEG else ''}")
            if counts is not None:
                line += f"   NaN rows {counts['blank']} (KF1 {counts['kf1']}, held {counts['held']})"
                others = {s: c for s, c in status.items() if s != "ok"}
                if others:
                    line += "   " + ", ".join(f"{s} {c}" for s, c in sorted(others.items(), key=lambda x: -x[1]))
            print(line, flush=True)

    peaks = {}
    if not args.no_memory and first_trial is not None:
        trial, c_sb, ref = first_trial
        for m in args.methods:
            peaks[m] = traced_peak_mb(lambda: run_method(m, trial, c_sb, ref, config))

    names = [p.stem for p in files]
    groups = (("all", names), ("undisturbed", [n for n in names if n[:2] in UNDISTURBED]),
              ("disturbed", [n for n in names if n[:2] in DISTURBED]))
    w = max(len(n) for n in names) + 2
    print("\nRMSE over the movement rows, deg (BROAD's calculateRMSE): total / heading / inclination")
    head = "".join(f"{m:>24}" for m in args.methods)
    print(f"{'trial':<{w}}{head}")
    print("-" * (w + 24 * len(args.methods)))

    def cells(get):
        return "".join(f"{get(m)[0]:>8.2f}{get(m)[1]:>8.2f}{get(m)[2]:>8.2f}" for m in args.methods)

    for n in names:
        print(f"{n:<{w}}" + cells(lambda m: [results[m][n][k] for k in METRICS]))
    print("-" * (w + 24 * len(args.methods)))
    averages = {}
    for g, members in groups:
        if not members:
            continue
        averages[g] = {m: {k: _mean(results[m], members, k)[0] for k in METRICS} for m in args.methods}
        print(f"{'mean ' + g + f' ({len(members)})':<{w}}" + cells(lambda m: [averages[g][m][k] for k in METRICS]))
    if "all" in averages and len(names) == 8:
        ref_vqf = {"vqf": (2.49, 2.34, 0.65), "vqf-offline": (2.24, 2.13, 0.53)}
        for m, v in ref_vqf.items():
            if m in averages["all"]:
                got = tuple(averages["all"][m][k] for k in METRICS)
                print(f"{m}: mean {' / '.join(f'{x:.2f}' for x in got)} vs README (VQF 2.1.2) "
                      f"{' / '.join(f'{x:.2f}' for x in v)}")

    if delays:
        d = np.array(delays) * 1e3
        used = (config or {}).get("nearbit", {}).get("kf1", {}).get("mag_delay_s")
        print(f"magnetometer delay behind the gyros (nearbit.streams.calibration.fluxgate_delay: gyros and "
              f"magnetometer alone, no truth): median {np.median(d):.2f} ms, range {d.min():.2f}-{d.max():.2f} ms "
              f"over {len(d)} trials; the settings' kf1.mag_delay_s: "
              + ("0 (not set)" if used is None else f"{1e3 * used:.2f} ms"))

    print(f"\n{'method':<18}{'median lag':>11}{'lags (samples, + = late)':>28}{'samples/s':>12}{'peak MiB':>10}")
    lag_median = {}
    for m in args.methods:
        vals = [lags[m][n] for n in names]
        lag_median[m] = float(np.median(vals))
        rate = rates[m][0] / rates[m][1]
        print(f"{m:<18}{lag_median[m]:>+11.2f}{'  ' + ' '.join(f'{v:+.2f}' for v in vals):>28}{rate:>12,.0f}"
              f"{peaks.get(m, float('nan')):>10.1f}")
    print(f"samples/s: wall clock of the method call alone, all trials; peak MiB: tracemalloc peak of a second run on "
          f"{names[0]} ({len(first_trial[0]['acc'])} rows); process peak RSS {peak_rss_mb():.0f} MiB")

    if args.json:
        out = {
            "data": str(data), "methods": args.methods, "trials": trials_info, "rmse_deg": results,
            "averages": averages, "lag_samples": lags, "lag_median_samples": lag_median,
            "details": extra, "samples_per_s": {m: rates[m][0] / rates[m][1] for m in args.methods},
            "traced_peak_mb": peaks, "peak_rss_mb": peak_rss_mb(),
        }
        with open(args.json, "w") as fh:
            json.dump(out, fh, indent=1)
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""``nearbit demo``: the seed's three experiments, reproduced side by side with the paper.

Simulates the shipped scenarios (``lab`` = E1, ``interference`` = E2, ``field`` = E3), runs
every method on them, prints the paper's figures beside ours with the conditions they hold
for, and writes the results and PNG plots into one folder:

* E1: error statistics of inclination and azimuth (max, min, mean |error|, variance) and of
  the gravity toolface, against the simulator's truth; the ratio of each method's error at
  the end of every steady hold to the Cramér-Rao bound of that hold (1.0 = the limit);
* E2: the magnetic toolface at rest after rotating, before and after the interference
  correction;
* E3: dynamic (while drilling) against static surveys at the connections.
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from . import api
from .conventions.formulas import angle_diff_deg
from .evaluation.metrics import evaluate
from .evaluation.stations import dynamic_vs_static, summarise
from .sim import load_scenario, simulate

#: the seed's published figures (§3)
PAPER_E1 = {"inc": dict(max=1.30, min=0.02, mean=0.12, variance=1.26),
            "azi": dict(max=1.95, min=0.15, mean=0.57, variance=2.46),
            "gtf_max": 10.0, "direct_gtf_max": 40.0}
PAPER_E2 = {"truth": 30.0, "before": 23.56, "after": 29.82}
PAPER_E3 = {"inc": dict(mean_abs=0.19, variance=0.9342), "azi": dict(mean_abs=1.19, variance=1.943642),
            "gtf_max": 5.0}

FUSION_METHODS = ("paper", "nearbit", "nearbit-offline")


def conditions(sc) -> str:
    rot = sorted({s.rpm for s in sc.segments if not s.static and s.rpm > 0})
    vib = sorted({max(s.vibration_g) for s in sc.segments if not s.static})
    return (f"{sc.sample_rate_hz:g} Hz, {sc.duration_s:.0f} s, rpm {', '.join(f'{r:g}' for r in rot) or '0'}, "
            f"vibration σ {', '.join(f'{v:g}' for v in vib)} g per axis (white), "
            f"F {sc.total_ut:g} µT, dip {sc.dip_deg:g}°, accel offset {tuple(sc.accel.offset_m)} m")


def _methods(with_peers: bool):
    names = ["direct", *FUSION_METHODS]
    if with_peers:
        from .evaluation.peers import PeerUnavailable, _import

        for peer, module in (("vqf-tuned", "vqf"), ("vqf", "vqf"), ("fusion", "imufusion")):
            try:
                _import(module)
                names.append(peer)
            except PeerUnavailable:
                pass
    return names


def _run(method, stream, sc):
    if method in api.METHODS:
        return api.process(stream, method=method, reference=stream.reference, accel_offset_m=sc.accel.offset_m)
    from .evaluation.peers import run_peer

    return run_peer(method, stream, stream.reference)


def _fmt(v, w=8, p=2):
    return f"{v:>{w}.{p}f}" if np.isfinite(v) else f"{'-':>{w}}"


def run_demo(out_dir: Path, full: bool = False, plots: bool = True, echo=print, peers: bool = False) -> dict:
    from tqdm import tqdm

    out_dir.mkdir(parents=True, exist_ok=True)
    methods = _methods(peers)
    names = {"lab": "lab", "interference": "interference", "field": "field-full" if full else "field"}
    steps = tqdm(total=len(names) * (1 + len(methods)), desc="nearbit demo", unit="step", leave=False)
    report = {}
    runs = {}
    t_start = time.perf_counter()
    for key, name in names.items():
        sc = load_scenario(name)
        steps.set_postfix_str(f"simulate {name}")
        stream, truth = simulate(sc)
        steps.update()
        results = {}
        for m in methods:
            steps.set_postfix_str(f"{name}: {m}")
            t0 = time.perf_counter()
            results[m] = _run(m, stream, sc)
            results[m].extra_rate = len(stream) / (time.perf_counter() - t0)
            results[m].write(out_dir / f"{sc.name}-{m}.csv")
            steps.update()
        runs[key] = (sc, stream, truth, results)
    steps.close()

    echo(_e1(runs["lab"], report))
    echo(_e2(runs["interference"], report))
    echo(_e3(runs["field"], report))
    if plots:
        paths = _plots(runs, out_dir)
        echo("\nplots: " + ", ".join(str(p) for p in paths))
    echo(f"\nresults and plots in {out_dir}/  ({time.perf_counter() - t_start:.0f} s)")
    return report


def _e1(run, report):
    from .evaluation.bound import crlb_whole_run, hold_bounds, hold_ratios

    sc, stream, truth, results = run
    tru = truth.columns()
    holds = hold_bounds(sc, truth)
    whole = crlb_whole_run(sc, truth, [h.t_end for h in holds])
    lines = [f"\n== E1 lab test ({sc.name}): {conditions(sc)}",
             "   errors against truth, degrees; all rows with an estimate (azimuth where inc >= 5°, GTF where inc >= 3°)",
             f"{'method':<16}{'inc max':>8}{'min':>7}{'mean':>7}{'var':>8} |{'azi max':>8}{'min':>7}{'mean':>7}{'var':>8}"
             f" |{'gtf mean':>9}{'p95':>7}{'max':>7} |{'hold-bound':>14}{'run-bound':>14}{'samples/s':>11}"]
    p = PAPER_E1
    lines.append(f"{'seed paper':<16}{p['inc']['max']:>8.2f}{p['inc']['min']:>7.2f}{p['inc']['mean']:>7.2f}{p['inc']['variance']:>8.2f} |"
                 f"{p['azi']['max']:>8.2f}{p['azi']['min']:>7.2f}{p['azi']['mean']:>7.2f}{p['azi']['variance']:>8.2f} |"
                 f"{'-':>9}{'-':>7}{'<10':>7} |{'-':>14}{'-':>14}{'-':>11}")
    report["E1"] = {}
    for m, r in results.items():
        s = evaluate(r.columns(), tru)
        hr = hold_ratios(r, truth, holds)
        ri = np.nanmean([h["inc_ratio"] for h in hr])
        ra = np.nanmean([h["azi_ratio"] for h in hr])
        wi = np.nanmean([h["inc_rms"] / b for h, b in zip(hr, whole["inc_deg"])])
        wa = np.nanmean([h["azi_rms"] / b for h, b in zip(hr, whole["azi_deg"])])
        report["E1"][m] = {"stats": {a: v.as_dict() for a, v in s.items()}, "hold_ratio_inc": ri, "hold_ratio_azi": ra,
                           "run_ratio_inc": wi, "run_ratio_azi": wa}
        i, a, g = s["inc"], s["azi"], s["gtf"]
        lines.append(f"{m:<16}{_fmt(i.max)}{_fmt(i.min, 7)}{_fmt(i.mean, 7)}{_fmt(i.variance)} |"
                     f"{_fmt(a.max)}{_fmt(a.min, 7)}{_fmt(a.mean, 7)}{_fmt(a.variance)} |"
                     f"{_fmt(g.mean, 9)}{_fmt(g.p95, 7)}{_fmt(g.max, 7)} |{f'{ri:.2f}/{ra:.2f}':>14}{f'{wi:.2f}/{wa:.2f}':>14}"
                     f"{r.extra_rate:>11.0f}")
    lines.append("   bound ratios inc/azi: RMS error over the last second of each steady hold divided by the Cramér-Rao"
                 " bound, mean over holds (1.0 = the limit); hold-bound: from that hold's samples alone;"
                 " run-bound: from every sample so far, the gyro linking them (perfect gyro)")
    bounds = " ".join(f"{h['inc_bound']:.2f}/{h['azi_bound']:.2f}" for h in hold_ratios(results["direct"], truth, holds))
    lines.append(f"   hold-bounds inc/azi (deg): {bounds}")
    lines.append("   run-bounds  inc/azi (deg): " + " ".join(f"{i:.2f}/{a:.2f}" for i, a in zip(whole["inc_deg"], whole["azi_deg"])))
    return "\n".join(lines)


def _e2(run, report):
    sc, stream, truth, results = run
    rest = truth.static & (truth.rpm < 0.01)
    true_mtf = float(np.degrees(np.mean(truth.mtf[rest])))
    lines = [f"\n== E2 interference test ({sc.name}): {conditions(sc)}",
             f"   hard iron {tuple(sc.mag.hard_iron_ut)} µT, soft iron diag "
             f"{tuple(float(x) for x in np.diag(np.asarray(sc.mag.soft_iron)))}; MTF at rest after rotating, degrees",
             f"{'':<24}{'MTF':>8}{'error':>8}",
             f"{'seed paper: truth':<24}{PAPER_E2['truth']:>8.2f}",
             f"{'seed paper: before':<24}{PAPER_E2['before']:>8.2f}{PAPER_E2['before'] - PAPER_E2['truth']:>8.2f}",
             f"{'seed paper: after':<24}{PAPER_E2['after']:>8.2f}{PAPER_E2['after'] - PAPER_E2['truth']:>8.2f}",
             f"{'truth':<24}{true_mtf:>8.2f}"]
    report["E2"] = {"truth": true_mtf}
    for m, r in results.items():
        v = r.mtf[rest]
        v = v[np.isfinite(v)]
        mean = float(np.degrees(np.angle(np.mean(np.exp(1j * np.radians(v)))))) % 360 if v.size else float("nan")
        err = float(angle_diff_deg(mean, true_mtf))
        label = "direct (uncorrected)" if m == "direct" else m
        report["E2"][m] = {"mtf": mean, "error": err}
        lines.append(f"{label:<24}{_fmt(mean)}{_fmt(err)}")
    return "\n".join(lines)


def _e3(run, report):
    sc, stream, truth, results = run
    lines = [f"\n== E3 field test ({sc.name}): {conditions(sc)}",
             "   dynamic (while drilling) against static surveys at the connections, degrees",
             f"{'method':<16}{'n':>4}{'inc mean':>10}{'var':>9}{'max':>8} |{'azi mean':>10}{'var':>11}{'max':>8} |{'tf max':>8}",
             f"{'seed paper':<16}{'-':>4}{PAPER_E3['inc']['mean_abs']:>10.2f}{PAPER_E3['inc']['variance']:>9.4f}{'-':>8} |"
             f"{PAPER_E3['azi']['mean_abs']:>10.2f}{PAPER_E3['azi']['variance']:>11.4f}{'-':>8} |{'<5':>8}"]
    report["E3"] = {}
    for m, r in results.items():
        st = dynamic_vs_static(r, stream, truth.static, truth.rpm, truth.md, stream.reference)
        s = summarise(st)
        report["E3"][m] = {"summary": s, "stations": {k: v.tolist() for k, v in st.items()}}
        i, a, g = s["inc"], s["azi"], s["gtf"]
        lines.append(f"{m:<16}{i['n']:>4}{_fmt(i['mean_abs'], 10)}{_fmt(i['variance'], 9, 4)}{_fmt(i['max_abs'])} |"
                     f"{_fmt(a['mean_abs'], 10)}{_fmt(a['variance'], 11, 4)}{_fmt(a['max_abs'])} |{_fmt(g['max_abs'])}")
    lines.append("   static = classic formulas on the readings averaged at rest (carries the string's interference, as in the"
                 " field); dynamic inc/azi = last estimate before the stop; dynamic tf = first estimate at rest")
    return "\n".join(lines)


def _plots(runs, out_dir):
    from .evaluation import plots

    paths = []
    sc, stream, truth, results = runs["lab"]
    paths.append(plots.plot_error_vs_time(truth.columns(), results, out_dir / "e1-lab-error-vs-time.png",
                                          title="E1 lab: error against time", conditions=conditions(sc)))
    dyn = results.get("nearbit") or results.get("paper")
    paths.append(plots.plot_toolface_error(truth.columns(), dyn, results["direct"], out_dir / "e1-lab-toolface-error.png",
                                           title="E1 lab: gravity toolface error, dynamic vs direct (fig. 7)",
                                           conditions=conditions(sc)))
    sc, stream, truth, results = runs["interference"]
    paths.append(plots.plot_error_vs_time(truth.columns(), results, out_dir / "e2-interference-error-vs-time.png",
                                          angles=("inc", "mtf"), title="E2 interference: error against time",
                                          conditions=conditions(sc)))
    sc, stream, truth, results = runs["field"]
    m = "nearbit" if "nearbit" in results else "paper"
    st = dynamic_vs_static(results[m], stream, truth.static, truth.rpm, truth.md, stream.reference)
    paths.append(plots.plot_dynamic_vs_static(st, out_dir / "e3-field-dynamic-vs-static.png",
                                              title=f"E3 field: dynamic ({m}) vs static surveys (figs. 8-10)",
                                              conditions=conditions(sc)))
    return paths

"""Position uncertainty on the shipped field scenario: the static ISCWSA MWD Rev 5 model against
the dynamic term built from nearbit's own per-station σ, and both against the truth.

For each seed: simulate the field scenario (E3: 300 m from 3800 m, slide and rotate, 20 Hz),
run nearbit (and nearbit-offline), place stations every --md-step metres on the RESULT and on
the simulator's truth, compute both minimum-curvature trajectories from the first common
station (the tie-on) and the error of nearbit's position at every station. Then, per model:
the 2σ high-side and lateral uncertainty at TD, and how often the actual error lies inside
the model's 1σ and 2σ (|e_H|/σ_H and |e_L|/σ_L) over all stations of all seeds.

The simulator's reference field is exact (no declination or crustal error) and its depth is
known at the connections only, so the static model's reference and depth terms have nothing to
cover here: it is expected to be far larger than the error. The dynamic-only model is the test
of nearbit's σ: it covers what the angles' errors do to the position, and nothing else.

    python benchmarks/uncertainty_field.py [--seeds 8] [--md-step 10]
"""
from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np


MODELS = (("iscwsa-mwd", float("inf")), ("iscwsa-mwd+dynamic", float("inf")), ("dynamic", float("inf")),
          ("dynamic", 0.0))


def run(seed, md_step, methods, depth="own"):
    from nearbit import process
    from nearbit.sim import load_scenario, simulate
    from nearbit.streams.stream import ReferenceField
    from nearbit.survey.stations import stations_at_md_step
    from nearbit.survey.trajectory import minimum_curvature
    from nearbit.survey.uncertainty import borehole_axes, survey_uncertainty

    sc = dataclasses.replace(load_scenario("field"), seed=seed)
    stream, truth = simulate(sc)
    ref = ReferenceField(sc.total_ut, sc.dip_deg, sc.declination_deg, sc.gravity)
    tcols = {"time_s": truth.time, "inc_deg": np.degrees(truth.inclination), "azi_deg": np.degrees(truth.azimuth),
             "md_m": truth.md}
    true_st = stations_at_md_step(tcols, md_step)
    out = {}
    for method in methods:
        res = process(stream, method=method, reference=ref)
        cols = dict(res.columns())
        if depth == "true":  # the angles' part alone: each row at its true depth
            cols["md_m"] = truth.md
        st = stations_at_md_step(cols, md_step)
        common = np.intersect1d(np.round(st.md, 6), np.round(true_st.md, 6))
        a = np.isin(np.round(st.md, 6), common)
        b = np.isin(np.round(true_st.md, 6), common)
        tr = minimum_curvature(st.md[a], st.inc[a], st.azi[a])
        tt = minimum_curvature(true_st.md[b], true_st.inc[b], true_st.azi[b])
        err = np.stack([tr.north - tt.north, tr.east - tt.east, tr.tvd - tt.tvd], axis=-1)
        _, h, lat = borehole_axes(tr.inc, tr.azi)
        e_h = np.einsum("ni,ni->n", err, h)
        e_l = np.einsum("ni,ni->n", err, lat)
        extra = {k: np.asarray(v)[a] for k, v in st.extra.items()}
        models = {}
        for name, corr in MODELS:
            u = survey_uncertainty(name, tr.md, tr.inc, tr.azi, tr.tvd, ref, extra=extra, dynamic_corr_s=corr)
            hs_s, lat_s, _ = u.borehole_sigmas()
            k = slice(1, None)  # the tie-on has no error and no uncertainty
            z = np.concatenate([e_h[k] / hs_s[k], e_l[k] / lat_s[k]])
            models[(name, corr)] = {"hs2": 2 * hs_s[-1], "lat2": 2 * lat_s[-1], "z": z,
                                    "e_h": e_h[-1], "e_l": e_l[-1]}
        out[method] = models
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=8)
    ap.add_argument("--md-step", type=float, default=10.0)
    ap.add_argument("--methods", default="nearbit,nearbit-offline")
    args = ap.parse_args()
    methods = args.methods.split(",")
    t0 = time.perf_counter()
    for depth in ("own", "true"):
        runs = [run(33 + i, args.md_step, methods, depth) for i in range(args.seeds)]
        print(f"\nfield scenario (3800-4100 m, 20 Hz, 0.5-1.5 g vibration, 60 rpm rotating intervals), "
              f"stations every {args.md_step:g} m, seeds 33-{32 + args.seeds}; depth: "
              + ("the run's own md_m (known at the connections)" if depth == "own"
                 else "each row at its true depth (the angles' part alone)"))
        print(f"{'method':16s} {'model':28s} {'2σ HS at TD':>12s} {'2σ lat at TD':>13s} "
              f"{'|e_H| at TD':>12s} {'|e_L| at TD':>12s} {'|z|<1':>7s} {'|z|<2':>7s}")
        for method in methods:
            for name, corr in MODELS:
                rs = [r[method][(name, corr)] for r in runs]
                z = np.abs(np.concatenate([r["z"] for r in rs]))
                label = name + ("" if name == "iscwsa-mwd" else (" (systematic)" if np.isinf(corr) else " (independent)"))
                print(f"{method:16s} {label:28s} {np.mean([r['hs2'] for r in rs]):10.3f} m "
                      f"{np.mean([r['lat2'] for r in rs]):11.3f} m {np.mean([abs(r['e_h']) for r in rs]):10.3f} m "
                      f"{np.mean([abs(r['e_l']) for r in rs]):10.3f} m {100 * np.mean(z < 1):6.1f}% {100 * np.mean(z < 2):6.1f}%")
    print(f"\n|z|: the high-side and lateral error of every station (but the tie-on) over its model σ; "
          f"expected 68 % and 95 %. {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()

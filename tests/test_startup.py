"""Start-up at a low rate under heavy vibration (issue 8, item 5): 50 Hz, 1-3 g, one 20 s
hold at 30 rpm with the lab's sensor errors, eight noise realisations each. From the first
estimate (after the interference correction's first revolution and the alignment) the rows
are within a few σ of the truth, and by the end of the hold inclination is near the bound of
the hold's own samples."""
from __future__ import annotations

import numpy as np
import pytest

import nearbit
from nearbit.evaluation.bound import hold_bounds, hold_ratios
from nearbit.sim import load_scenario, scenario_from_dict, simulate


def _scenario(sigma_g: float, seed: int):
    lab = load_scenario("lab")
    a, m, g = lab.accel, lab.mag, lab.gyro
    return scenario_from_dict({
        "name": "startup", "sample_rate_hz": 50.0, "seed": seed, "description": "start-up at 50 Hz",
        "field": {"total_ut": lab.total_ut, "dip_deg": lab.dip_deg, "declination_deg": lab.declination_deg,
                  "latitude_deg": lab.latitude_deg},
        "initial": {"inclination_deg": 35.0, "azimuth_deg": 200.0, "toolface_deg": 0.0},
        "sensors": {"accel": {"noise_ms2": a.noise_ms2, "bias_ms2": list(a.bias_ms2), "offset_m": list(a.offset_m)},
                    "mag": {"noise_ut": m.noise_ut}, "gyro": {"noise_dps": g.noise_dps, "bias_dps": list(g.bias_dps)}},
        "segment": [{"label": "hold", "duration_s": 20.0, "inclination_deg": 35.0, "azimuth_deg": 200.0,
                     "rpm": 30.0, "vibration_g": [sigma_g] * 3}],
    }, "<startup>")


def _wrap(x):
    return (x + 180.0) % 360.0 - 180.0


@pytest.fixture(scope="module")
def runs():
    out = {}
    for sigma_g in (1.0, 2.0, 3.0):
        for seed in range(8):
            sc = _scenario(sigma_g, seed)
            stream, truth = simulate(sc)
            res = nearbit.process(stream, method="nearbit", reference=stream.reference,
                                  accel_offset_m=sc.accel.offset_m)
            out[sigma_g, seed] = (sc, truth, res)
    return out


def test_the_first_estimate_comes_within_seconds_and_within_a_few_sigma(runs):
    z = {"inc": [], "azi": [], "gtf": []}
    for (sigma_g, seed), (_, truth, res) in runs.items():
        c, tc = res.columns(), truth.columns()
        have = np.isfinite(c["inc_deg"])
        # the first revolution (2 s at 30 rpm, the interference correction's first fit), then
        # the alignment at once at 1-2 g (align_s has passed), later at 3 g (align_target_deg)
        assert c["time_s"][np.argmax(have)] < (4.0 if sigma_g < 3.0 else 8.0), (sigma_g, seed)
        assert have[c["time_s"] > 8.0].all()
        z["inc"].append(np.abs(c["inc_deg"] - tc["inc_deg"])[have] / c["inc_sigma_deg"][have])
        z["azi"].append(np.abs(_wrap(c["azi_deg"] - tc["azi_deg"]))[have] / c["azi_sigma_deg"][have])
        z["gtf"].append(np.abs(_wrap(c["gtf_deg"] - tc["gtf_deg"]))[have] / c["gtf_sigma_deg"][have])
    for k, v in z.items():
        v = np.concatenate(v)
        v = v[np.isfinite(v)]  # azimuth and GTF may be blanked (their σ too wide to give)
        assert len(v) > 0.9 * 24 * 700, (k, len(v))
        # from the first row on: inclination within 2σ on 98 %, 3σ on 99.6 % (measured); azimuth
        # and GTF within 3σ on 99.9-100 %, but their 1σ and 2σ are short in these first
        # seconds (55-56 % and 89-92 % measured: open), and none is wildly off
        lo2 = 0.95 if k == "inc" else 0.88
        assert np.mean(v <= 2.0) > lo2 and np.mean(v <= 3.0) > 0.99, (k, np.mean(v <= 2.0), np.mean(v <= 3.0))
        assert v.max() < 5.0, (k, v.max())


def test_the_end_of_the_first_hold_is_near_its_bound(runs):
    ratios = []
    for (sigma_g, seed), (sc, truth, res) in runs.items():
        hr = hold_ratios(res, truth, hold_bounds(sc, truth))
        ratios.append(hr[0]["inc_ratio"])
    # RMS over the 24 runs of (end-of-hold RMS error) / (the hold's own bound): 1.0 is the limit,
    # VQF, which starts from the mean of its first samples, is at 1.0; nearbit measured 1.32
    # (1.57 before the alignment counted the first revolution's accelerometers)
    assert np.sqrt(np.mean(np.square(ratios))) < 1.35

"""Magnetic disturbance on the shipped `disturbance` scenario (100 Hz, 60-100 rpm, 1-1.5 g):
three depth-fixed field anomalies (2, 4, 6 µT: dip, heading, both) and a step of the string's
magnetisation, against the same run without them (same noise, same motion).

What a driller must be able to trust: inclination (a gravity quantity) is not moved by the
disturbed fluxgates, the disturbed rows say so, and azimuth comes back once the field is the
reference again. Tolerances are stated per test; the figures they guard are in the README.
"""
from __future__ import annotations

import copy

import numpy as np
import pytest

import nearbit
from nearbit.sim import load_scenario, simulate
from nearbit.sim.simulate import truth_angles_deg


def _wrap(x):
    return (x + 180.0) % 360.0 - 180.0


def _rms(x):
    return float(np.sqrt(np.nanmean(np.square(x))))


@pytest.fixture(scope="module")
def runs():
    sc = load_scenario("disturbance")
    clean = copy.deepcopy(sc)
    clean.anomalies = []
    clean.magnetisation_steps = []
    out = {}
    for name, s in (("disturbed", sc), ("clean", clean)):
        stream, truth = simulate(s)
        res = nearbit.process(stream, method="nearbit", reference=stream.reference,
                              accel_offset_m=tuple(s.accel.offset_m))
        out[name] = (res, truth)
    return out


def _spans(flag):
    """(start, stop) index pairs of the runs of True in flag."""
    f = np.concatenate([[False], flag, [False]]).astype(int)
    d = np.flatnonzero(np.diff(f))
    return list(zip(d[::2], d[1::2]))


def test_the_clean_run_is_never_flagged(runs):
    res, _ = runs["clean"]
    assert not any("mag_disturbed" in s for s in res.status)


def test_disturbed_rows_are_flagged(runs):
    res, truth = runs["disturbed"]
    flagged = np.array(["mag_disturbed" in s for s in res.status])
    dist = np.asarray(truth.mag_disturbed, bool)
    anomalies = _spans(dist)[:3]  # the fourth run is the magnetisation step, to the end
    for a, b in anomalies:
        # the edges of an anomaly are below any test's tolerance: 80 % of its rows at least
        assert flagged[a:b].mean() > 0.8, (truth.time[a], truth.time[b - 1], flagged[a:b].mean())
    clean_rows = ~dist
    # a false alarm costs the row its fluxgates, not its angles; keep them rare
    assert flagged[clean_rows].mean() < 0.01
    # flagged rows still carry angles (the gyro carries heading)
    assert np.isfinite(res.inc[flagged]).all() and np.isfinite(res.azi[flagged]).all()


def test_inclination_is_not_moved_by_the_anomalies(runs):
    res_d, truth = runs["disturbed"]
    res_c, _ = runs["clean"]
    tr = truth_angles_deg(truth)
    dist = np.asarray(truth.mag_disturbed, bool)
    for a, b in _spans(dist)[:3]:
        e_d = _rms((res_d.inc - tr["inc_deg"])[a:b])
        e_c = _rms((res_c.inc - tr["inc_deg"])[a:b])
        # the anomalies are 2-6 µT (dip errors of 1-6°): the disturbed run's inclination stays
        # within the clean run's error plus 0.15° (what a sub-tolerance onset can pull before
        # the tests reject it)
        assert e_d <= e_c + 0.15, (truth.time[a], e_d, e_c)
        # and within its own reported 2σ (RMS over the span: 0.44° at σ 0.53° in the first)
        assert e_d <= 2.0 * _rms(res_d.extra["inc_sigma_deg"][a:b]), (truth.time[a], e_d)


def test_azimuth_comes_back_after_each_anomaly(runs):
    res_d, truth = runs["disturbed"]
    res_c, _ = runs["clean"]
    tr = truth_angles_deg(truth)
    t = truth.time
    dist = np.asarray(truth.mag_disturbed, bool)
    spans = _spans(dist)
    for (a, b), (c, _) in zip(spans[:3], spans[1:4]):
        # the last 10 s before the next disturbance
        k = (t >= t[c] - 10.0) & (t < t[c])
        e_d = np.abs(_wrap(res_d.azi - tr["azi_deg"]))[k]
        e_c = np.abs(_wrap(res_c.azi - tr["azi_deg"]))[k]
        sigma = res_d.extra["azi_sigma_deg"][k]
        # back: within its reported 2σ, and within the clean run's error plus 1σ
        assert np.mean(e_d <= 2.0 * sigma) > 0.95
        assert np.mean(e_d) <= np.mean(e_c) + np.mean(sigma), (t[c], np.mean(e_d), np.mean(e_c))


def test_magnetisation_step_is_reacquired(runs):
    res, truth = runs["disturbed"]
    t = truth.time
    step_t = load_scenario("disturbance").magnetisation_steps[0].time_s
    flagged = np.array(["mag_disturbed" in s for s in res.status])
    after = t > step_t + 20.0
    # the new axial bias is learnt: the fluxgates are back in use well before the end
    assert flagged[after].mean() < 0.05
    tr = truth_angles_deg(truth)
    assert _rms((res.inc - tr["inc_deg"])[t > step_t]) < 0.3
    assert _rms(_wrap(res.azi - tr["azi_deg"])[after]) < 1.5

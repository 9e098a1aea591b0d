"""Reported 1σ: what the filter does not estimate still counts in the σ it reports."""
from __future__ import annotations

import numpy as np

import nearbit
from nearbit.sim import simulate
from nearbit.sim.simulate import truth_angles_deg


def _wrap(x):
    return (x + 180.0) % 360.0 - 180.0

def test_tilt_floor_sets_the_inclination_sigma_of_a_perfect_filter():
    from nearbit.conventions import quat_from_angles
    from nearbit.fusion.kf1 import angle_sigmas

    inc, azi, tf = np.radians([[30.0, 60.0, 89.0]]), np.radians([[100.0, 200.0, 300.0]]), np.radians([[10.0, 0.0, 250.0]])
    q = quat_from_angles(inc[0], azi[0], tf[0])
    p = np.zeros((3, 3, 3))
    m_n = np.array([20.0, 2.0, 45.0])
    floor = np.radians(0.02)
    sig = angle_sigmas(q, p, m_n, tilt_floor_rad=floor)
    np.testing.assert_allclose(sig[:, 0], floor, rtol=1e-5)  # inclination: the floor itself
    assert np.all(sig[:, 1] > 0) and np.all(sig[:, 2] > 0)  # azimuth and GTF feel the tilt
    np.testing.assert_array_equal(angle_sigmas(q, p, m_n), 0.0)


def test_field_scenario_sigma_covers_the_errors():
    # E3 field (20 Hz, 0.5-1.5 g, 0.3-0.4 mg accelerometer biases the filter does not
    # estimate): before the bias floor, 2σ covered 73 / 51 / 76 % of the inc / azi / gtf errors
    from nearbit.sim import load_scenario

    sc = load_scenario("field")
    stream, truth = simulate(sc)
    res = nearbit.process(stream, method="nearbit", reference=stream.reference, accel_offset_m=tuple(sc.accel.offset_m))
    tr = truth_angles_deg(truth)
    steady = np.asarray(truth.steady_s) >= 10.0
    for est, key, sig in ((res.inc, "inc_deg", "inc_sigma_deg"), (res.azi, "azi_deg", "azi_sigma_deg"),
                          (res.gtf, "gtf_deg", "gtf_sigma_deg")):
        e = _wrap(est - tr[key]) if key != "inc_deg" else est - tr[key]
        s = res.extra[sig]
        k = steady & np.isfinite(e) & np.isfinite(s)
        r = np.abs(e[k]) / s[k]
        assert np.mean(r <= 2.0) > 0.8, (key, np.mean(r <= 1.0), np.mean(r <= 2.0))

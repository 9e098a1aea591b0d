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


def _held(seed, misalignment_deg):
    """Two 240 s holds (inc 38° and 88°) at 100 Hz, 0.3 g, 40 and 60 rpm, with 0.1-0.2° of fluxgate cross-axis
    (soft-iron) error that no stage estimates; the reference dip exact (the simulator's)."""
    from nearbit.sim.scenario import scenario_from_dict

    holds = [(38.0, 215.0), (88.0, 200.0)]
    segs = [{"duration_s": 240.0, "inclination_deg": i, "azimuth_deg": a, "rpm": (40.0, 60.0)[k],
             "vibration_g": [0.3] * 3, **({"ramp_s": 15.0} if k else {})} for k, (i, a) in enumerate(holds)]
    sc = scenario_from_dict({
        "name": "misaligned", "sample_rate_hz": 100.0, "seed": seed, "md_channel": "none",
        "field": {"total_ut": 50.0, "dip_deg": 62.0, "latitude_deg": 50.0},
        "initial": {"inclination_deg": 38.0, "azimuth_deg": 215.0},
        "sensors": {"accel": {"noise_ms2": 0.005}, "gyro": {"noise_dps": 0.05, "bias_dps": [0.05, -0.05, 0.1]},
                    "mag": {"noise_ut": 0.05,
                            "soft_iron": [[1.003, 0.002, -0.002], [0.001, 0.998, 0.002], [0.002, -0.0015, 1.002]]}},
        "segment": segs})
    stream, truth = simulate(sc)
    res = nearbit.process(stream, method="nearbit", config={"nearbit": {"mag_misalignment_deg": misalignment_deg}})
    ends = [np.searchsorted(stream.time, 240.0 * (k + 1) - 1.0) for k in range(2)]
    err = res.inc[ends] - np.degrees(truth.inclination[ends])
    return err / res.extra["inc_sigma_deg"][ends]


def test_a_fluxgate_misalignment_does_not_hold_inclination_beyond_its_sigma():
    # against an exact dip the fluxgates pinned inclination to their own misalignment: the
    # end-of-hold errors were 2.7-3.9σ in both noise realisations, with the same sign (a bias,
    # not noise); the triads' misalignment (0.1°) in the dip state brings them inside 3σ
    for seed in (1, 2):
        without = np.abs(_held(seed, 0.0))
        with_floor = np.abs(_held(seed, 0.1))
        assert without.max() > 3.0
        assert with_floor.max() < 3.0 and with_floor.mean() < without.mean() - 0.5

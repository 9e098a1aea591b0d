"""The memory-data smoother (forward-backward KF1) against truth and against the real-time
filter."""
import numpy as np

import nearbit
from nearbit.conventions import quat_from_angles, quat_multiply, quat_from_rotvec, angles_from_quat
from nearbit.evaluation import evaluate
from nearbit.fusion.smoother import fuse_two_filters
from nearbit.sim import scenario_from_dict, simulate


def _lab_like(vib=1.5, seconds=40, rate=100.0, seed=8):
    return scenario_from_dict({
        "sample_rate_hz": rate, "seed": seed,
        "field": {"total_ut": 53.74, "dip_deg": 55.8},
        "initial": {"inclination_deg": 30.0, "azimuth_deg": 80.0},
        "sensors": {"accel": {"noise_ms2": 0.005}, "mag": {"noise_ut": 0.05},
                    "gyro": {"noise_dps": 0.05, "bias_dps": [0.05, -0.05, 0.1]}},
        "segment": [
            {"duration_s": seconds / 2, "rpm": 30, "vibration_g": [vib, vib, vib]},
            {"duration_s": seconds / 2, "ramp_s": 5, "inclination_deg": 50.0, "azimuth_deg": 140.0, "rpm": 40,
             "vibration_g": [vib, vib, vib]},
        ],
    })


def test_fusion_of_equal_estimates_is_their_midpoint_and_halves_the_covariance():
    q0 = quat_from_angles(np.radians([40.0]), np.radians([100.0]), np.radians([10.0]))
    d = np.array([[0.02, -0.01, 0.03]])
    qf = quat_multiply(q0, quat_from_rotvec(-0.5 * d))
    qb = quat_multiply(q0, quat_from_rotvec(0.5 * d))
    p = np.eye(3)[None] * 1e-4
    q, ps = fuse_two_filters(qf, p, qb, p)
    np.testing.assert_allclose(angles_from_quat(q), angles_from_quat(q0), atol=1e-6)
    np.testing.assert_allclose(ps, p / 2, rtol=1e-12)
    # one side missing: the other is taken as it is
    q2, p2 = fuse_two_filters(np.full((1, 4), np.nan), np.full((1, 3, 3), np.nan), qb, p)
    np.testing.assert_array_equal(q2, qb)
    np.testing.assert_array_equal(p2, p)


def test_offline_has_every_row_and_beats_the_real_time_filter():
    sc = _lab_like()
    stream, truth = simulate(sc)
    online = nearbit.process(stream, method="nearbit")
    offline = nearbit.process(stream, method="nearbit-offline")
    assert len(offline) == len(stream)
    assert np.isfinite(offline.inc).all() and np.isfinite(offline.gtf).all()
    assert set(offline.status) == {"ok"}
    e_on = evaluate(online.columns(), truth.columns())
    e_off = evaluate(offline.columns(), truth.columns())
    assert e_off["inc"].n_missing == 0 and e_on["inc"].n_missing > 0
    # the smoother sees the whole record: its RMS error (over every row, the causal filter's
    # warm-up included) is well below the causal filter's over the rows it has
    assert e_off["inc"].rms < 0.8 * e_on["inc"].rms
    assert e_off["azi"].rms < 0.8 * e_on["azi"].rms
    assert e_off["gtf"].rms < 0.8 * e_on["gtf"].rms
    # and of the size the vibration allows: within 3x the bound of the whole record (perfect
    # gyro, 1.5 g at 100 Hz for 40 s)
    from nearbit.evaluation.bound import crlb_whole_run

    b = crlb_whole_run(sc, truth, [truth.time[-1]])
    assert e_off["inc"].rms < 3.0 * b["inc_deg"][0], (e_off["inc"].rms, b["inc_deg"][0])
    assert e_off["azi"].rms < 3.0 * b["azi_deg"][0], (e_off["azi"].rms, b["azi_deg"][0])


def test_offline_noise_free_recovers_the_truth():
    sc = _lab_like(vib=0.0, seconds=20)
    sc.accel.noise_ms2 = 0.0
    sc.mag.noise_ut = 0.0
    sc.gyro.noise_dps = 0.0
    sc.gyro.bias_dps = (0.0, 0.0, 0.0)
    stream, truth = simulate(sc)
    # the smoother itself is exact to 0.01° ...
    r = nearbit.process(stream, method="nearbit-offline", config={"nearbit": {"accel_assist": {"form": "off"}}})
    e = evaluate(r.columns(), truth.columns())
    for a in ("inc", "azi", "gtf", "mtf"):
        assert e[a].max < 0.01, (a, e[a].max)
    # ... and the M2 pre-filter (on by default) lags the 4°/s move by a few samples
    r = nearbit.process(stream, method="nearbit-offline")
    e = evaluate(r.columns(), truth.columns())
    for a in ("inc", "azi", "gtf", "mtf"):
        assert e[a].max < 0.2, (a, e[a].max)

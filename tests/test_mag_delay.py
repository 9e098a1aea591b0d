"""The fluxgates' delay behind the gyros: simulated (sim mag.delay_s), compensated in KF1
(kf1.mag_delay_s, online and in the offline method's backward pass) and calibrated from a
recording (nearbit.streams.calibration.fluxgate_delay)."""
import dataclasses

import numpy as np
import pytest

import nearbit
from nearbit.sim.scenario import load_scenario
from nearbit.sim.simulate import simulate
from nearbit.streams.calibration import fluxgate_delay

DELAY_S = 0.010


def _lab(delay_s, holds=3):
    """The lab scenario's first holds (20-40 rpm, 1-3 g, 200 Hz) with the fluxgates delay_s late."""
    sc = load_scenario("lab")
    sc = dataclasses.replace(sc, segments=sc.segments[:holds], mag=dataclasses.replace(sc.mag, delay_s=delay_s))
    return simulate(sc)[:2]


def _wrap(x):
    return (np.asarray(x, float) + 180.0) % 360.0 - 180.0


def test_the_simulator_delays_the_fluxgate_readings():
    (s0, truth), (s1, _) = _lab(0.0, holds=1), _lab(DELAY_S, holds=1)
    # the same noise draws: the difference is the field δ earlier minus the field now
    t = truth.time
    late = np.stack([np.interp(t - DELAY_S, t, truth.field_b[:, i]) for i in range(3)], axis=1)
    np.testing.assert_allclose(s1.mag - s0.mag, late - truth.field_b, atol=1e-9)
    # at 20 rpm the field turns 1.2° in 10 ms: about 1 µT of 50 across the tool
    assert 0.5 < np.median(np.linalg.norm(s1.mag - s0.mag, axis=1)) < 1.5
    np.testing.assert_array_equal(s1.gyr, s0.gyr)


@pytest.mark.parametrize("method", ["nearbit", "nearbit-offline"])
def test_a_compensated_delay_gives_the_run_without_one(method):
    (s0, truth), (s1, _) = _lab(0.0), _lab(DELAY_S)
    base = nearbit.process(s0, method=method)
    late = nearbit.process(s1, method=method)
    comp = nearbit.process(s1, method=method, config={"nearbit": {"kf1": {"mag_delay_s": DELAY_S}}})
    for k in ("inc", "azi", "gtf", "mtf"):
        d = _wrap(np.asarray(getattr(comp, k)) - np.asarray(getattr(base, k)))
        np.testing.assert_array_equal(np.isnan(d), np.isnan(np.asarray(getattr(base, k), float)))
        # what is left is the interpolation of the simulated delay (a chord of 0.9-1.2° turns)
        assert np.sqrt(np.nanmean(d**2)) < 0.02, (k, np.sqrt(np.nanmean(d**2)))
    assert np.mean(np.asarray(comp.status) != np.asarray(base.status)) < 1e-3
    # left uncompensated the magnetic toolface runs ω·δ behind (1.2-2.4° at 20-40 rpm) and the
    # innovation test rejects many readings of an undisturbed field
    mtf_late = _wrap(np.asarray(late.mtf) - np.degrees(truth.mtf))
    mtf_comp = _wrap(np.asarray(comp.mtf) - np.degrees(truth.mtf))
    assert np.nanmean(mtf_late) < -1.0 and abs(np.nanmean(mtf_comp)) < 0.05
    assert np.mean(np.asarray(late.status) == "mag_disturbed") > 0.2
    assert np.mean(np.asarray(comp.status) == "mag_disturbed") < 0.01


@pytest.mark.parametrize("delay_s", [0.0, DELAY_S, 0.025])
def test_the_delay_is_calibrated_from_gyros_and_fluxgates_alone(delay_s):
    # the disturbance scenario: stick-slip and rotation changes make the rate vary; its
    # anomalies and the string's magnetisation step are there too
    sc = load_scenario("disturbance")
    sc = dataclasses.replace(sc, mag=dataclasses.replace(sc.mag, delay_s=delay_s))
    stream = simulate(sc)[0]
    est = fluxgate_delay(stream.time, stream.gyr, stream.mag)
    assert abs(est.delay_s - delay_s) < 1e-3 and abs(est.delay_s - delay_s) < 5.0 * est.sigma_s + 2e-4, est
    assert 0.0 < est.sigma_s < 1e-3 and est.rows > 10_000


def test_the_calibration_says_when_the_recording_cannot_tell():
    t = np.arange(2000) / 100.0
    gyr = np.zeros((2000, 3))
    mag = np.tile([20.0, 0.0, 40.0], (2000, 1))
    with pytest.raises(ValueError, match="rows turn faster than 20 °/s"):
        fluxgate_delay(t, gyr, mag)
    with pytest.raises(ValueError, match="same length"):
        fluxgate_delay(t, gyr[:10], mag)


def test_the_delay_setting_has_its_range():
    from nearbit.fusion.kf1 import AttitudeFilterSettings
    from nearbit.settings import SettingError

    assert AttitudeFilterSettings(mag_delay_s=-0.01).mag_delay_s == -0.01
    with pytest.raises(SettingError, match="mag_delay_s"):
        AttitudeFilterSettings(mag_delay_s=0.6)

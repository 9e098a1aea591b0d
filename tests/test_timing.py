"""Output timing: every row is the estimate at that row's time_s (issue: no lag against truth).

A steady error proportional to a rate is a lag: the mean toolface error at a constant string
speed, and the mean inclination error during a constant build, divided by the change per
sample, is the lag in samples. Simulated without vibration (so the mean is not noise), with
the sensors' white noise, 100 Hz.
"""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import nearbit
from nearbit.config import ConfigError
from nearbit.fusion.accel_assist import AccelAssistSettings, FluxgateAssistedAccel
from nearbit.sim import scenario_from_dict, simulate
from nearbit.sim.simulate import truth_angles_deg

RATE = 100.0
SENSORS = {"accel": {"noise_ms2": 0.005}, "mag": {"noise_ut": 0.05}, "gyro": {"noise_dps": 0.05}}
FIELD = {"total_ut": 50.0, "dip_deg": 60.0, "declination_deg": 0.0}


def _wrap(x):
    return (x + 180.0) % 360.0 - 180.0


def _run(segments, method):
    sc = scenario_from_dict({"name": "timing", "sample_rate_hz": RATE, "seed": 5, "field": FIELD,
                             "initial": {"inclination_deg": 30.0, "azimuth_deg": 70.0, "toolface_deg": 0.0},
                             "sensors": SENSORS, "segment": segments})
    stream, truth = simulate(sc)
    res = nearbit.process(stream, method=method, reference=stream.reference)
    return res, truth_angles_deg(truth), truth.time


@pytest.mark.parametrize("method", ["nearbit", "nearbit-offline", "paper"])
def test_no_toolface_lag_at_constant_string_speed(method):
    rpm = 60.0
    res, truth, t = _run([{"duration_s": 40.0, "rpm": rpm, "wobble_deg": 0.0}], method)
    k = t > 15.0
    step = rpm * 6.0 / RATE  # degrees the string turns per sample
    for est, name in ((res.gtf, "gtf_deg"), (res.mtf, "mtf_deg")):
        err = _wrap(est - truth[name])[k]
        assert np.isfinite(err).all()
        lag = np.mean(err) / step
        assert abs(lag) < 0.02, f"{method} {name}: {lag:+.3f} samples"


@pytest.mark.parametrize("method", ["nearbit", "nearbit-offline"])
def test_no_inclination_lag_during_a_build(method):
    # 1.5°/s build while rotating: before M2 carried its average by the gyros, KF1 read a
    # gravity 4 samples late (κ = 0.2: (1 − κ)/κ)
    segs = [{"duration_s": 20.0, "rpm": 60.0, "wobble_deg": 0.0},
            {"duration_s": 30.0, "rpm": 60.0, "inclination_deg": 60.0, "ramp_s": 30.0, "wobble_deg": 0.0}]
    res, truth, t = _run(segs, method)
    k = (t > 30.0) & (t < 40.0)
    rate = np.mean(np.gradient(truth["inc_deg"], t)[k])
    assert rate > 1.0  # deg/s: the build is on
    lag = np.mean((res.inc - truth["inc_deg"])[k]) / rate * RATE
    assert abs(lag) < 0.25, f"{method}: inclination {lag:+.2f} samples off"


def _tumbling_gravity(n=400, dt=0.01):
    """Body-frame gravity of a sensor tumbling about all three axes (no noise), and the gyro."""
    t = np.arange(n) * dt
    w = np.column_stack([1.5 * np.sin(2.0 * t + 1.0), -2.0 * np.cos(1.3 * t), 3.0 + np.sin(t)])  # rad/s
    g = np.empty((n, 3))
    g[0] = (0.0, 0.0, 9.81)
    for i in range(1, n):
        v = -0.5 * (w[i] + w[i - 1]) * dt
        a = np.linalg.norm(v)
        kx = v / a
        x = g[i - 1]
        g[i] = x * np.cos(a) + np.cross(kx, x) * np.sin(a) + kx * (kx @ x) * (1.0 - np.cos(a))
    return t, w, g


def test_m2_gyro_form_is_exact_for_any_motion():
    t, w, g = _tumbling_gravity()
    mag = np.tile([20.0, 5.0, 40.0], (len(t), 1))  # unused by the gyro form
    out = FluxgateAssistedAccel(AccelAssistSettings(form="gyro", gain=0.2)).batch(g, mag, w, t)
    np.testing.assert_allclose(out, g, rtol=0, atol=1e-9)


def test_m2_gyro_form_batch_equals_update_and_chunks():
    t, w, g = _tumbling_gravity()
    g = g + np.random.default_rng(1).normal(0.0, 1.0, g.shape)
    mag = np.zeros_like(g)
    s = AccelAssistSettings(form="gyro", gain=0.3)
    one = FluxgateAssistedAccel(s).batch(g, mag, w, t)
    f = FluxgateAssistedAccel(s)
    two = np.vstack([f.batch(g[:150], mag[:150], w[:150], t[:150]), f.batch(g[150:], mag[150:], w[150:], t[150:])])
    np.testing.assert_array_equal(one, two)
    f = FluxgateAssistedAccel(s)
    step = np.array([f.update(g[i], mag[i], w[i], t[i] - t[i - 1] if i else 0.0).copy() for i in range(len(t))])
    np.testing.assert_array_equal(one, step)


def test_m2_gyro_form_needs_the_gyro():
    with pytest.raises(ValueError, match="needs the gyro"):
        FluxgateAssistedAccel(AccelAssistSettings(form="gyro")).batch(np.zeros((3, 3)), np.zeros((3, 3)))



# ------------------------------------------------------------------ what a gyro sample is
# A MEMS IMU's gyro sample is the mean rate over the interval before its time (its digital
# filter and decimation), not the rate at that time: gyro_step_weight = 1 integrates a step by
# that sample alone, as VQF does; 0.5 (the default) is the trapezoid of two rates at their times.

def _interval_samples(gyr):
    """Interval means of a rate sampled at its times, for a rate linear over each step: the
    trapezoid of the two samples bounding the step (the first row kept)."""
    out = gyr.copy()
    out[1:] = 0.5 * (gyr[1:] + gyr[:-1])
    return out


def _stick_slip_run():
    sc = scenario_from_dict({"name": "timing", "sample_rate_hz": RATE, "seed": 5, "field": FIELD,
                             "initial": {"inclination_deg": 30.0, "azimuth_deg": 70.0, "toolface_deg": 0.0},
                             "sensors": {**SENSORS, "mag": {"noise_ut": 0.3}},
                             "segment": [{"duration_s": 30.0, "rpm": 60.0, "stick_slip": 0.9, "wobble_deg": 0.0}]})
    stream, truth = simulate(sc)
    return stream, truth_angles_deg(truth), truth.time


def _weighted(w):
    return {"nearbit": {"kf1": {"gyro_step_weight": w}, "accel_assist": {"gyro_step_weight": w}}}


@pytest.mark.parametrize("method", ["nearbit", "nearbit-offline"])
def test_interval_gyro_samples_integrate_as_the_trapezoid_of_the_rates(method):
    # the same steps two ways: interval samples with weight 1, the rates at their times with
    # the trapezoid, so the results are equal (the offline method's backward pass, in
    # reversed time, must take the other sample of each step: 1 − w); and with the trapezoid
    # on interval samples (half a sample late in stick-slip's rate changes) the toolface is worse
    stream, truth, t = _stick_slip_run()
    interval = dataclasses.replace(stream, gyr=_interval_samples(stream.gyr))
    a = nearbit.process(stream, method=method, reference=stream.reference)
    b = nearbit.process(interval, method=method, reference=stream.reference, config=_weighted(1.0))
    # equal but for M3, which reads the gyro's z sample itself (its spin-acceleration
    # tracker) and so sees the interval samples half a sample late: at most 2e-4° here; the
    # backward pass without its 1 − w was 0.1° off
    for col in ("inc", "azi", "gtf", "mtf"):
        np.testing.assert_allclose(getattr(b, col), getattr(a, col), rtol=0, atol=1e-3, err_msg=col)
    wrong = nearbit.process(interval, method=method, reference=stream.reference)
    k = t > 10.0

    def rms(res):
        return float(np.sqrt(np.nanmean(_wrap(res.gtf - truth["gtf_deg"])[k] ** 2)))

    assert rms(wrong) > 4.0 * rms(b), (rms(wrong), rms(b))


def test_a_step_weight_the_two_stages_disagree_on_is_refused():
    stream, _, _ = _stick_slip_run()
    with pytest.raises(ConfigError, match="accel_assist.gyro_step_weight .1. differs from kf1.gyro_step_weight .0.5."):
        nearbit.process(stream, method="nearbit", reference=stream.reference,
                        config={"nearbit": {"accel_assist": {"gyro_step_weight": 1.0}}})


@pytest.mark.parametrize("weight", [0.0, 1.0])
def test_m2_gyro_form_with_interval_samples_is_exact(weight):
    # gravity carried by Exp(−w_k dt) each step, w_k the interval's rate: exact with weight 1;
    # in reversed time (negated rate, rows reversed) the step's rate is the previous row's: 0
    t, w, _ = _tumbling_gravity()
    dt = t[1] - t[0]
    g = np.empty((len(t), 3))
    g[0] = (0.0, 0.0, 9.81)
    for i in range(1, len(t)):
        v = -w[i] * dt
        a = np.linalg.norm(v)
        kx = v / a
        x = g[i - 1]
        g[i] = x * np.cos(a) + np.cross(kx, x) * np.sin(a) + kx * (kx @ x) * (1.0 - np.cos(a))
    mag = np.zeros_like(g)
    if weight == 0.0:  # the backward pass's view of the same motion
        r = slice(None, None, -1)
        g, w, t = g[r], -w[r], -t[r]
    s = AccelAssistSettings(form="gyro", gain=0.2, gyro_step_weight=weight)
    impls = [FluxgateAssistedAccel]
    try:
        from nearbit._core import _prefilter
        impls.append(_prefilter.FluxgateAssistedAccel)
    except ImportError:  # no compiled core: the Python stage alone
        pass
    for cls in impls:
        out = cls(s).batch(g, mag, w, t)
        np.testing.assert_allclose(out, g, rtol=0, atol=1e-9, err_msg=str(cls))
        off = cls(s.replace(gyro_step_weight=0.5)).batch(g, mag, w, t)
        assert np.max(np.abs(off - g)) > 1e-3

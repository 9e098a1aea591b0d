"""Each stage of the paper pipeline (issue 3) against an analytic case.

KF1 (M4) on noise-free rotating data, KF3 (M6) on an exact circular arc and its recursion
against a closed-form great circle, M8 against known hard and soft iron, M3 against a known
centripetal and tangential term, M2 against the clean radial accelerometer and the variance
reduction κ/(2−κ) of a constant-gain filter, M7 against the classic GTF, KF2 against a known
depth. Tolerances are stated beside each assertion, with where they come from.
"""
from __future__ import annotations

import numpy as np
import pytest

from nearbit.conventions.formulas import gravity_toolface, magnetic_toolface
from nearbit.conventions.rotations import (
    angles_from_quat, dcm_from_angles, dcm_from_quat, earth_field_ned, quat_from_rotvec, quat_multiply,
)
from nearbit.fusion.accel_assist import AccelAssistSettings, FluxgateAssistedAccel
from nearbit.fusion.kf1 import AttitudeEKF, angle_sigmas
from nearbit.fusion.kf2 import DepthFilter, DepthFilterSettings
from nearbit.fusion.kf3 import (
    TrajectoryFilterSettings, TrajectoryUKF, angles_of, axis, constant_curvature_step, dogleg, extrapolate_arc,
)
from nearbit.fusion.magnetic import MagneticCorrectionSettings, MagneticInterferenceCorrector, fit_ellipse_lsq, fit_minmax
from nearbit.fusion.rotation import RotationCompensationSettings, RotationCompensator
from nearbit.fusion.toolface import DynamicToolface, ToolfaceSettings, dynamic_toolface
from nearbit.sim import simulate

DEG = np.pi / 180.0
TWO_PI = 2.0 * np.pi

#: a steady inclined attitude (far from vertical and from the field direction of NOISE_FREE)
STEADY = {"initial": {"inclination_deg": 40.0, "azimuth_deg": 120.0, "toolface_deg": 25.0}}


def steady_rotation(duration_s=20.0, rpm=30.0, **extra):
    seg = {"duration_s": duration_s, "rpm": rpm, "rpm_ramp_s": 1.0, "inclination_deg": 40.0, "azimuth_deg": 120.0}
    seg.update(extra)
    return [seg]


def wrapped_err_deg(a, b):
    """|a − b| in degrees, a and b in radians, wrapped to [0, 180]."""
    return np.degrees(np.abs(np.mod(np.asarray(a) - np.asarray(b) + np.pi, TWO_PI) - np.pi))


def clean_gravity(truth, g):
    """C_bnᵀ (0, 0, g): what a static tool of the true attitude reads."""
    return np.einsum("nji,j->ni", dcm_from_quat(truth.quaternion), np.array([0.0, 0.0, g]))


# ====================================================================================== KF1
def _kf1_angle_errors(stream, truth, perturb_deg=None):
    """Run KF1 sample by sample; optionally kick the attitude by a rotation vector (deg) right
    after the alignment. Returns times and per-sample errors (deg) of inc, azi, gtf, mtf."""
    ref = stream.reference
    m_n = ref.ned_ut()
    kf = AttitudeEKF(m_n, ref.gravity)
    n = len(stream)
    q = np.full((n, 4), np.nan)
    kicked = False
    for k in range(n):
        have = kf.update(stream.time[k], stream.gyr[k], stream.acc[k], stream.mag[k])
        if have and perturb_deg is not None and not kicked:
            kf.q = quat_multiply(kf.q, quat_from_rotvec(np.radians(perturb_deg)))
            kf.reopen()  # an honest covariance for the kicked state
            kicked = True
        if have:
            q[k] = kf.q
    ok = np.isfinite(q[:, 0])
    inc, azi, gtf = angles_from_quat(q[ok])
    hm = np.einsum("nji,j->ni", dcm_from_quat(q[ok]), m_n)
    mtf = np.arctan2(hm[:, 0], hm[:, 1])
    err = np.stack([wrapped_err_deg(inc, truth.inclination[ok]), wrapped_err_deg(azi, truth.azimuth[ok]),
                    wrapped_err_deg(gtf, truth.gtf[ok]), wrapped_err_deg(mtf, truth.mtf[ok])], axis=1)
    return stream.time[ok], err, kf


def test_kf1_converges_from_a_kicked_attitude_on_noise_free_rotating_data(scenario):
    # 30 rpm, steady attitude, no noise; 2 s after the alignment (t = 2 s) the estimate is
    # kicked by (3, −4, 5)° — an 7° attitude error. All four angles must be within 0.01° of
    # the truth from t = 6 s on (4 s after the kick) and stay there.
    stream, truth = simulate(scenario(STEADY, steady_rotation(20.0)))
    t, err, _ = _kf1_angle_errors(stream, truth, perturb_deg=(3.0, -4.0, 5.0))
    assert t[0] == pytest.approx(2.0, abs=0.011)  # align_s = 2 s
    assert err[0].max() > 1.0  # the kick is real
    late = t >= 6.0
    assert err[late].max() < 0.01, err[late].max(axis=0)


def test_kf1_estimates_a_gyro_bias_and_converges(scenario):
    # noise-free readings but a constant gyro bias (0.1, −0.1, 0.2) °/s that the alignment's
    # de-rotation does not know: within 0.01° on all angles from t = 5 s (3 s after alignment);
    # the bias estimate within 0.005 °/s per axis at the end.
    bias = np.array([0.1, -0.1, 0.2])
    stream, truth = simulate(scenario(STEADY, steady_rotation(20.0), gyro={"bias_dps": tuple(bias)}))
    t, err, kf = _kf1_angle_errors(stream, truth)
    assert err[t >= 5.0].max() < 0.01, err[t >= 5.0].max(axis=0)
    np.testing.assert_allclose(np.degrees(kf.bias), bias, atol=0.005)


def test_kf1_follows_a_changing_attitude_at_60_rpm(scenario):
    # inclination 40→55°, azimuth 120→140° over 15 s while turning at 60 rpm (3.6° a sample):
    # noise-free, within 0.01° on all angles at every sample after the alignment
    segs = steady_rotation(20.0, rpm=60.0, inclination_deg=55.0, azimuth_deg=140.0, ramp_s=15.0)
    stream, truth = simulate(scenario(STEADY, segs))
    t, err, _ = _kf1_angle_errors(stream, truth)
    assert np.ptp(np.degrees(truth.inclination)) > 14.0
    assert err.max() < 0.01, err.max(axis=0)


def test_kf1_batch_equals_update_and_sigmas_are_finite(scenario):
    stream, _ = simulate(scenario(STEADY, steady_rotation(4.0, rpm=45.0)))
    ref = stream.reference
    a = AttitudeEKF(ref.ned_ut(), ref.gravity)
    q, p, status, _ = a.batch(stream.time, stream.gyr, stream.acc, stream.mag)
    b = AttitudeEKF(ref.ned_ut(), ref.gravity)
    for k in range(len(stream)):
        if b.update(stream.time[k], stream.gyr[k], stream.acc[k], stream.mag[k]):
            np.testing.assert_array_equal(q[k], b.q)
        else:
            assert np.isnan(q[k]).all() and status[k] == "warm_up"
    sig = angle_sigmas(q, p, ref.ned_ut())
    ok = np.isfinite(q[:, 0])
    assert np.isfinite(sig[ok]).all() and (sig[ok] > 0).all()
    assert np.isnan(sig[~ok]).all()


# ====================================================================================== KF3
def _great_circle(t0, seed=1):
    """(t(s) = cos(κs)·t0 + sin(κs)·n): a unit vector n ⟂ t0 from a seeded draw."""
    u = np.random.default_rng(seed).normal(size=3)
    n = u - (u @ t0) * t0
    return n / np.linalg.norm(n)


@pytest.mark.parametrize("gamma_deg", [0.01, 1.0, 10.0, 60.0, 150.0])
def test_recursion_equals_closed_form_great_circle(gamma_deg):
    # t(k+1) = [sin(γ+Δγ) t(k) − sin(Δγ) t(k−1)]/sin γ with Δγ = γ·ratio lies on the great
    # circle t(s) = cos(s) t0 + sin(s) n at s = γ(1 + ratio): to 1e-12 rad for any γ, ratio
    rng = np.random.default_rng(int(gamma_deg * 100))
    for _ in range(20):
        t0 = axis(rng.uniform(0.05, np.pi - 0.05), rng.uniform(0, TWO_PI))
        n = _great_circle(t0, int(rng.integers(1 << 30)))
        g = np.radians(gamma_deg)
        ratio = rng.uniform(0.1, 3.0)
        t_next = constant_curvature_step(t0, np.cos(g) * t0 + np.sin(g) * n, ratio)
        s = g * (1.0 + ratio)
        expected = np.cos(s) * t0 + np.sin(s) * n
        assert dogleg(t_next, expected) < 1e-12
        # the vectorised carry is the same formula
        x = np.array([[*angles_of(np.cos(g) * t0 + np.sin(g) * n), *angles_of(t0)]])
        i, a = extrapolate_arc(x, np.array([1.0]), np.array([ratio]))
        assert dogleg(axis(i[0], a[0]), expected) < 1e-9


def test_recursion_small_dogleg_limit():
    # γ → 0: the recursion tends to the straight-line extrapolation (1+ρ)t(k) − ρ t(k−1),
    # normalised, and is continuous across the switch at γ = 1e-9: the two branches agree
    # to 1e-12 rad at γ just above and below it, and both are on the great circle to O(γ³)
    t0 = axis(0.7, 2.1)
    n = _great_circle(t0, 7)
    ratio = 1.7
    for g in (2e-9, 5e-10, 1e-12, 0.0):
        t1 = np.cos(g) * t0 + np.sin(g) * n
        t2 = constant_curvature_step(t0, t1, ratio)
        s = g * (1.0 + ratio)
        assert dogleg(t2, np.cos(s) * t0 + np.sin(s) * n) < 1e-12
        lin = (1.0 + ratio) * t1 - ratio * t0
        assert dogleg(t2, lin / np.linalg.norm(lin)) < 1e-12
    # straight hole: the next axis is the same axis
    np.testing.assert_allclose(constant_curvature_step(t0, t0, 3.0), t0, atol=1e-15)


@pytest.mark.parametrize("use_depth", [True, False])
def test_kf3_reproduces_a_constant_curvature_arc(use_depth):
    # stations of an exact 3°/30 m arc (inc 30°, azi 40° to start, a random plane), spaced
    # 9.5 m then alternately 4 m and 12 m (ratio ≠ 1): after the third station the estimate
    # is on the arc to 1e-5°, and the carry between and beyond stations (¼, ½, 1, 2 intervals)
    # matches the arc to 1e-5° too (the UKF's sigma-point spread is the measurement floor,
    # 0.05°; the process model is exact for this path, so only the unscented mean's
    # second-order term remains, ~1e-7°)
    t0 = axis(np.radians(30.0), np.radians(40.0))
    n = _great_circle(t0, 3)
    kappa = np.radians(3.0) / 30.0

    def arc(s):
        return np.cos(kappa * s) * t0 + np.sin(kappa * s) * n

    spacings = [0.0, 9.5] + [4.0, 12.0] * 10
    ukf = TrajectoryUKF(TrajectoryFilterSettings(), use_depth=use_depth)
    s = 0.0
    worst_est = worst_carry = 0.0
    for k, ds in enumerate(spacings):
        s += ds
        i, a = angles_of(arc(s))
        ukf.station(ds, ds, i, a, np.radians(0.05), np.radians(0.05))
        assert ukf.n_stations == k + 1
        if ukf.n_stations < 3:
            # no curvature yet: the estimate is the measurement
            assert dogleg(axis(ukf.x[0], ukf.x[1]), arc(s)) < 1e-12
            continue
        worst_est = max(worst_est, dogleg(axis(ukf.x[0], ukf.x[1]), arc(s)))
        worst_est = max(worst_est, dogleg(axis(ukf.x[2], ukf.x[3]), arc(s - ds)))
        for f in (0.25, 0.5, 1.0, 2.0):
            ii, aa = ukf.extrapolate(f * ds)
            worst_carry = max(worst_carry, dogleg(axis(ii, aa), arc(s + f * ds)))
    assert np.degrees(worst_est) < 1e-5
    assert np.degrees(worst_carry) < 1e-5
    # the arc turned by 3°/30 m · 169.5 m: a carry of the last station alone would be far off
    assert np.degrees(kappa * s) > 16.0


def test_kf3_extrapolation_of_a_first_station_is_the_station():
    ukf = TrajectoryUKF()
    assert np.isnan(ukf.extrapolate(1.0)).all()
    ukf.station(0.0, 0.0, 0.5, 1.0, 0.01, 0.01)
    assert ukf.extrapolate(5.0) == pytest.approx((0.5, 1.0), abs=1e-12)


# ====================================================================================== M8
HARD = (4.0, -2.5, 0.0)
SOFT = ((1.08, 0.0, 0.0), (0.0, 0.93, 0.0), (0.0, 0.0, 1.0))


@pytest.mark.parametrize("method", ["lsq", "minmax"])
@pytest.mark.parametrize("noise_ut", [0.0, 0.02])
def test_m8_removes_known_hard_and_soft_iron(scenario, method, noise_ut):
    # hard iron (4, −2.5) µT and axis-aligned soft iron (1.08, 0.93) on x/y, 30 rpm, steady
    # attitude, then a 4 s survey stop. Offsets to 0.05 µT, scales to 0.05 µT / r₀; the
    # corrected radial field equals the clean Earth field to 0.05 µT (beyond the sensor noise
    # 3σ) at every sample from the first fit on, including the stop (the last good correction
    # stays in use while not rotating).
    segs = steady_rotation(12.0) + [{"duration_s": 4.0, "static": True, "rpm_ramp_s": 0.5}]
    stream, truth = simulate(scenario(STEADY, segs, mag={"hard_iron_ut": HARD, "soft_iron": SOFT,
                                                         "noise_ut": noise_ut}))
    m8 = MagneticInterferenceCorrector(stream.reference.total_ut, MagneticCorrectionSettings(method=method))
    out, corr, valid = m8.batch(stream.time, stream.mag, stream.gyr[:, 2])
    c = m8.correction
    r0 = np.sqrt(stream.reference.total_ut**2 - np.mean(truth.field_b[:, 2]) ** 2)
    assert c.valid and m8.n_fits >= 4 and m8.n_rejected == 0 and not m8.dead_axes
    assert abs(c.offset_x - HARD[0]) < 0.05 and abs(c.offset_y - HARD[1]) < 0.05
    assert abs(c.scale_x - 1 / 1.08) * r0 < 0.05 and abs(c.scale_y - 1 / 0.93) * r0 < 0.05
    first = int(np.flatnonzero(valid)[0])
    assert stream.time[first] < 3.5  # one revolution (2 s at 30 rpm) after the spin-up
    assert not valid[:first].any()
    assert np.abs(out[first:, :2] - truth.field_b[first:, :2]).max() < 0.05 + 3 * noise_ut
    np.testing.assert_array_equal(out[:, 2], stream.mag[:, 2])  # z is not M8's to touch
    # uncorrected, the error is the interference itself (µT, not 0.05)
    assert np.abs(stream.mag[first:, :2] - truth.field_b[first:, :2]).max() > 3.0
    # while stopped: correction frozen and valid
    stop = truth.static
    assert stop.sum() > 300
    assert valid[stop].all() and np.ptp(corr[stop], axis=0).max() == 0.0
    np.testing.assert_array_equal(corr[stop][0], (c.offset_x, c.offset_y, c.scale_x, c.scale_y))


def test_m8_fitters_on_an_exact_ellipse():
    # the two estimators on 360 points of an exact axis-aligned ellipse (1e-9 µT for the lsq
    # fit, the minmax one to the sampling of the extremes, r(1 − cos(0.5°)) ≈ 1e-3 µT)
    phi = np.arange(360) * DEG
    r0 = 30.0
    bx = 3.0 + 1.1 * r0 * np.cos(phi)
    by = -1.5 + 0.9 * r0 * np.sin(phi)
    for fit, tol in ((fit_ellipse_lsq, 1e-9), (fit_minmax, 2e-3)):
        cx, cy, sx, sy, radius = fit(bx, by, r0)
        assert abs(cx - 3.0) < tol and abs(cy + 1.5) < tol
        assert abs(1.0 / sx - 1.1) * r0 < tol and abs(1.0 / sy - 0.9) * r0 < tol
        assert radius == pytest.approx(r0, abs=tol)
    assert fit_ellipse_lsq(np.ones(10), np.ones(10), r0) is None  # degenerate: no ellipse


def test_m8_rejects_a_window_where_the_attitude_changes(scenario):
    # rotating while the inclination ramps 40→80° (Bz moves by µT within a turn): no window
    # may be fitted; once the attitude holds, fits resume
    segs = steady_rotation(12.0, inclination_deg=80.0, ramp_s=12.0) + steady_rotation(8.0, inclination_deg=80.0)
    stream, truth = simulate(scenario(STEADY, segs, mag={"hard_iron_ut": HARD}))
    m8 = MagneticInterferenceCorrector(stream.reference.total_ut)
    _, _, valid = m8.batch(stream.time, stream.mag, stream.gyr[:, 2])
    ramp = stream.time < 12.0
    assert np.ptp(stream.mag[ramp, 2]) > 10.0
    assert not valid[ramp].any()
    assert m8.n_rejected >= 4
    assert valid[-1] and m8.n_fits >= 2
    assert abs(m8.correction.offset_x - HARD[0]) < 0.05 and abs(m8.correction.offset_y - HARD[1]) < 0.05


@pytest.mark.parametrize("axis_index, name", [(0, "x"), (1, "y")])
def test_m8_reports_a_dead_axis(scenario, axis_index, name):
    stream, _ = simulate(scenario(STEADY, steady_rotation(8.0)))
    mag = stream.mag.copy()
    mag[:, axis_index] = 0.0
    m8 = MagneticInterferenceCorrector(stream.reference.total_ut)
    out, _, valid = m8.batch(stream.time, mag, stream.gyr[:, 2])
    assert m8.dead_axes == {name}
    assert not valid.any() and m8.n_fits == 0 and m8.n_rejected >= 2
    np.testing.assert_array_equal(out, mag)  # no correction applied from a dead axis
    # per row: dead from the first full revolution (2 s at 30 rpm after a 1 s spin-up) on
    dead = m8.dead_rows
    assert dead.shape == (len(stream),) and dead[-1] and not dead[0]
    first = stream.time[np.argmax(dead)]
    assert 1.5 < first < 3.5 and dead[np.argmax(dead):].all()


def test_m8_not_rotating_never_fits(scenario):
    stream, _ = simulate(scenario(STEADY, [{"duration_s": 6.0, "static": True}], mag={"hard_iron_ut": HARD}))
    m8 = MagneticInterferenceCorrector(stream.reference.total_ut)
    out, _, valid = m8.batch(stream.time, stream.mag, stream.gyr[:, 2])
    assert not valid.any() and m8.n_fits == 0
    np.testing.assert_array_equal(out, stream.mag)


def test_m8_two_chunks_equal_one_batch(scenario):
    stream, _ = simulate(scenario(STEADY, steady_rotation(10.0), mag={"hard_iron_ut": HARD, "noise_ut": 0.05}))
    whole = MagneticInterferenceCorrector(stream.reference.total_ut).batch(stream.time, stream.mag, stream.gyr[:, 2])
    m8 = MagneticInterferenceCorrector(stream.reference.total_ut)
    k = 433
    a = m8.batch(stream.time[:k], stream.mag[:k], stream.gyr[:k, 2])
    b = m8.batch(stream.time[k:], stream.mag[k:], stream.gyr[k:, 2])
    for w, x, y in zip(whole, a, b):
        np.testing.assert_array_equal(w, np.concatenate([x, y]))


# ====================================================================================== M3
R_OFFSET = (0.02, -0.012)


def test_m3_removes_the_centripetal_term_to_the_gyro_noise(scenario):
    # 120 rpm (ω = 12.6 rad/s), accelerometers 23 mm off the axis: ω²r = 3.7 m/s². No noise
    # but the gyro's (0.05 °/s). The compensated x/y equal the clean gravity reading to the
    # limit the gyro sets: per axis δ = (ω̃² − ω²) r_i ≈ 2ω σ_ω r_i, rms over x, y
    # 2ω σ_ω |r|/√2; asserted within 25 % of it, and max within 5× it. z untouched.
    sigma_w = 0.05 * DEG
    stream, truth = simulate(scenario(STEADY, steady_rotation(12.0, rpm=120.0, rpm_ramp_s=2.0),
                                      accel={"offset_m": R_OFFSET}, gyro={"noise_dps": 0.05}))
    clean = clean_gravity(truth, stream.reference.gravity)
    rc = RotationCompensator(RotationCompensationSettings(offset_m=R_OFFSET))
    out = rc.batch(stream.acc, stream.gyr, stream.time)
    sel = stream.time > 4.0  # steady rpm
    w = np.mean(truth.gyro[sel, 2])
    assert np.abs(stream.acc[sel, :2] - clean[sel, :2]).max() > 0.9 * w**2 * np.hypot(*R_OFFSET) / np.sqrt(2)
    limit = 2.0 * w * sigma_w * np.hypot(*R_OFFSET) / np.sqrt(2.0)
    e = out[sel, :2] - clean[sel, :2]
    rms = np.sqrt(np.mean(e**2))
    assert 0.75 * limit < rms < 1.25 * limit, (rms, limit)
    assert np.abs(e).max() < 5.0 * limit
    np.testing.assert_array_equal(out[:, 2], stream.acc[:, 2])


def test_m3_exact_on_noise_free_constant_rpm(scenario):
    # noise-free gyro: exact once the tracked ω̇ has decayed after the spin-up (a double
    # pole at tc = 0.25 s: 4 s after the ramp, 16 tc, what remains is ~1e-6 of it)
    stream, truth = simulate(scenario(STEADY, steady_rotation(8.0, rpm=120.0, rpm_ramp_s=2.0),
                                      accel={"offset_m": R_OFFSET}))
    clean = clean_gravity(truth, stream.reference.gravity)
    out = RotationCompensator(RotationCompensationSettings(offset_m=R_OFFSET)).batch(stream.acc, stream.gyr, stream.time)
    sel = stream.time > 6.0
    assert np.abs(out[sel] - clean[sel]).max() < 1e-6


@pytest.mark.parametrize("tc", [0.05, 0.1])
def test_m3_removes_the_tangential_term_under_stick_slip(scenario, tc):
    # stick-slip ±50 % about 120 rpm, period 4 s: ω̇ up to 9.9 rad/s², tangential term ω̇·|r|
    # up to 0.23 m/s². The α-β tracker's ω̇ lags by 2·tc (a type-2 loop's rate estimate:
    # 1/(1 + tc s)²), which is the stage's accuracy limit here: the residual is below the
    # first-order lag bound 2·tc·|ω̈|·|r| (rms) plus the gyro-noise term, and the ω̇ estimate
    # best matches the truth delayed by 2·tc (±2 samples). Without compensating the
    # tangential term the residual would be the whole term.
    stream, truth = simulate(scenario(STEADY, steady_rotation(16.0, rpm=120.0, stick_slip=0.5, rpm_ramp_s=2.0),
                                      accel={"offset_m": R_OFFSET}, gyro={"noise_dps": 0.05}))
    g = stream.reference.gravity
    clean = clean_gravity(truth, g)
    rc = RotationCompensator(RotationCompensationSettings(offset_m=R_OFFSET, rate_tracker_tc_s=tc))
    fs = 100.0
    wdot_est = np.empty(len(stream))
    out = np.empty_like(stream.acc)
    for k in range(len(stream)):
        out[k] = rc.update(stream.acc[k], stream.gyr[k], 1.0 / fs)
        wdot_est[k] = rc.omega_dot
    sel = stream.time > 4.0
    wdot = np.gradient(truth.gyro[:, 2], 1.0 / fs)
    wddot = np.gradient(wdot, 1.0 / fs)
    r = np.hypot(*R_OFFSET)
    tangential_rms = r * np.sqrt(np.mean(wdot[sel] ** 2))
    assert tangential_rms > 0.1
    resid = np.sqrt(np.mean((out[sel, :2] - clean[sel, :2]) ** 2, axis=0))
    lag_bound = 2.0 * tc * r * np.sqrt(np.mean(wddot[sel] ** 2)) + 2 * 2.0 * np.mean(truth.gyro[sel, 2]) * 0.05 * DEG * r
    assert (resid < lag_bound).all(), (resid, lag_bound, tangential_rms)
    assert (resid < 0.5 * tangential_rms).all()
    lags = np.arange(0, 40)
    cost = [np.mean((wdot_est[np.flatnonzero(sel)] - wdot[np.flatnonzero(sel) - L]) ** 2) for L in lags]
    assert abs(int(np.argmin(cost)) - 2 * tc * fs) <= 2


def test_m3_inactive_without_offset(scenario):
    stream, _ = simulate(scenario(STEADY, steady_rotation(3.0, rpm=120.0)))
    rc = RotationCompensator()
    assert not rc.active
    np.testing.assert_array_equal(rc.batch(stream.acc, stream.gyr, stream.time), stream.acc)


def test_m3_two_chunks_equal_one_batch_across_a_gap(scenario):
    # the tracker's dt at a chunk boundary is the real step (here a 0.5 s gap), not a
    # nominal one
    stream, _ = simulate(scenario(STEADY, steady_rotation(8.0, rpm=120.0, stick_slip=0.5),
                                  accel={"offset_m": R_OFFSET}, gyro={"noise_dps": 0.05}))
    keep = np.ones(len(stream), bool)
    keep[300:350] = False
    t, acc, gyr = stream.time[keep], stream.acc[keep], stream.gyr[keep]
    whole = RotationCompensator(RotationCompensationSettings(offset_m=R_OFFSET)).batch(acc, gyr, t)
    rc = RotationCompensator(RotationCompensationSettings(offset_m=R_OFFSET))
    k = 300  # the first row after the gap starts the second chunk
    parts = np.concatenate([rc.batch(acc[:k], gyr[:k], t[:k]), rc.batch(acc[k:], gyr[k:], t[k:])])
    np.testing.assert_array_equal(parts, whole)


# ====================================================================================== M2
def test_m2_rotation_form_reproduces_the_clean_radial_accelerometer(scenario):
    # zero noise, steady attitude, 45 rpm with its spin-up: Ĝ_r(k+1) = R(δ) Ĝ_r(k) carries the
    # clean reading exactly (δ from the fluxgate phase), so the output equals it to 1e-9 m/s²
    # for any κ; the printed eq. (2)-(4) (per-axis ratio B(k+1)/B(k)) does not (Δω ≠ 0 here)
    stream, truth = simulate(scenario(STEADY, steady_rotation(10.0, rpm=45.0, rpm_ramp_s=2.0)))
    clean = clean_gravity(truth, stream.reference.gravity)
    for kappa in (0.05, 0.2, 1.0):
        out = FluxgateAssistedAccel(AccelAssistSettings(form="rotation", gain=kappa)).batch(stream.acc, stream.mag)
        assert np.abs(out - clean).max() < 1e-9
    paper = FluxgateAssistedAccel(AccelAssistSettings(form="paper", gain=0.2)).batch(stream.acc, stream.mag)
    assert np.abs(paper - clean).max() > 0.1


@pytest.mark.parametrize("kappa", [0.1, 0.2, 0.5])
def test_m2_reduces_radial_variance_by_kappa_over_two_minus_kappa(scenario, kappa):
    # white vibration of 1 g per axis, noise-free fluxgates: the constant-gain filter in the
    # de-rotated frame leaves var(out − clean)/var(in − clean) = κ/(2 − κ) (steady state of
    # x ← (1−κ)x + κz); 3000 samples, correlation ~2/κ samples: within 20 %
    stream, truth = simulate(scenario(STEADY, steady_rotation(32.0, rpm=45.0, vibration_g=[1.0, 1.0, 1.0])))
    clean = clean_gravity(truth, stream.reference.gravity)
    out = FluxgateAssistedAccel(AccelAssistSettings(form="rotation", gain=kappa)).batch(stream.acc, stream.mag)
    sel = stream.time > 2.0
    ratio = np.var((out - clean)[sel], axis=0) / np.var((stream.acc - clean)[sel], axis=0)
    expected = kappa / (2.0 - kappa)
    np.testing.assert_allclose(ratio, expected, rtol=0.2)
    # and the error stays centred: no bias from the de-rotation (below 4σ of the mean of the
    # raw error over the same samples, σ = 1 g/√N)
    assert np.abs(np.mean((out - clean)[sel, :2], axis=0)).max() < 4 * 9.80665 / np.sqrt(sel.sum())


def test_m2_nan_sample_restarts_and_settings_are_checked():
    f = FluxgateAssistedAccel()
    a = np.array([1.0, 2.0, 9.0])
    b = np.array([20.0, 10.0, 40.0])
    np.testing.assert_array_equal(f.update(a, b), a)
    nan = np.full(3, np.nan)
    assert np.isnan(f.update(nan, b)).all()
    np.testing.assert_array_equal(f.update(a + 1, b), a + 1)  # restarted from the measurement
    with pytest.raises(ValueError):
        FluxgateAssistedAccel(AccelAssistSettings(gain=0.0))
    with pytest.raises(ValueError):
        FluxgateAssistedAccel(AccelAssistSettings(form="spline"))


# ====================================================================================== M7
def _random_attitudes(rng, n, dip):
    inc = rng.uniform(2.0, 178.0, n) * DEG
    azi = rng.uniform(0.0, 360.0, n) * DEG
    tf = rng.uniform(0.0, 360.0, n) * DEG
    c = dcm_from_angles(inc, azi, tf)
    g_b = np.einsum("nji,j->ni", c, np.array([0.0, 0.0, 9.80665]))
    b_b = np.einsum("nji,j->ni", c, earth_field_ned(50.0, dip, 0.0))
    return inc, azi, tf, g_b, b_b


@pytest.mark.parametrize("dip_deg", [-72.0, -20.0, 0.0, 35.0, 66.0])
def test_m7_equals_the_classic_gtf_on_noise_free_data(dip_deg):
    # random attitudes, both hemispheres: MTF + Δ(I, A_mag, θ) equals atan2(−Gx, −Gy) to
    # 1e-9° wherever the geometry allows (not near vertical, axis not near the field)
    rng = np.random.default_rng(abs(int(dip_deg)) + 1)
    dip = dip_deg * DEG
    inc, azi, tf, g_b, b_b = _random_attitudes(rng, 2000, dip)
    mtf = magnetic_toolface(b_b[:, 0], b_b[:, 1])
    gtf_classic = gravity_toolface(g_b[:, 0], g_b[:, 1])
    gtf, vertical, along = dynamic_toolface(inc, azi, mtf, dip, np.full(len(inc), -1.0))
    ok = ~vertical & ~along
    assert ok.sum() > 1900
    assert wrapped_err_deg(gtf[ok], gtf_classic[ok]).max() < 1e-9
    assert wrapped_err_deg(gtf_classic, tf).max() < 1e-9  # and the classic one is the truth
    # the streaming wrapper gives the same numbers
    m7 = DynamicToolface(dip_deg)
    for k in np.flatnonzero(ok)[:20]:
        assert m7.update(inc[k], azi[k], mtf[k], -1.0) == pytest.approx(gtf[k], abs=1e-12)


def test_m7_reports_near_vertical_and_along_field_geometry():
    s = ToolfaceSettings(vertical_inc_deg=1.0, along_field_deg=3.0)
    dip = 55.8 * DEG
    # near vertical: GTF undefined (NaN), flagged; 1.5° is not near vertical
    gtf, vertical, along = dynamic_toolface(np.array([0.0, 0.5, 0.99, 1.5]) * DEG, np.full(4, 1.0),
                                            np.full(4, 0.3), dip, np.full(4, 0.7), s)
    assert vertical.tolist() == [True, True, True, False]
    assert np.isnan(gtf[:3]).all() and np.isfinite(gtf[3])
    # an inclination within 3σ of zero is near vertical too: 1.5 ± 0.4° is, 1.5 ± 0.3° is not
    for sigma, expect in ((0.4, True), (0.3, False)):
        gtf, vertical, _ = dynamic_toolface(np.array([1.5 * DEG]), np.array([1.0]), np.array([0.3]), dip,
                                            np.array([0.7]), s, inc_sigma=np.array([sigma * DEG]))
        assert vertical[0] == expect and np.isnan(gtf[0]) == expect
    # along the field: axis at I = 90° − θ, A_mag = 0 (parallel) and I = 90° + θ, A = 180°
    # (antiparallel); 2.9° off still counts, 3.5° does not; GTF falls back to the given one
    inc = np.array([90.0 - 55.8, 90.0 + 55.8, 90.0 - 55.8 + 2.9, 90.0 - 55.8 + 3.5]) * DEG
    azi = np.array([0.0, 180.0, 0.0, 0.0]) * DEG
    gtf, vertical, along = dynamic_toolface(inc, azi, np.full(4, 0.3), dip, np.full(4, 0.7), s)
    assert along.tolist() == [True, True, True, False]
    assert not vertical.any()
    np.testing.assert_array_equal(gtf[:3], 0.7)
    assert gtf[3] != pytest.approx(0.7)


# ====================================================================================== KF2
def test_kf2_known_depth_wins_over_a_biased_axial_accelerometer():
    # 30 m/h for 60 s with a known md every sample (1 cm noise) while the axial
    # acceleration carries a 0.05 m/s² bias and 1 g of vibration: md is the channel (it wins;
    # within 5σ of its noise over 6000 samples), the rate within 5 m/h of 30 m/h after 20 s
    rng = np.random.default_rng(4)
    fs, rop = 100.0, 30.0 / 3600.0
    t = np.arange(6000) / fs
    md_true = 1500.0 + rop * t
    md_known = md_true + rng.normal(0.0, 0.01, t.size)
    a = 0.05 + rng.normal(0.0, 9.80665, t.size)
    kf = DepthFilter(DepthFilterSettings(start_md_m=0.0))
    md, r = kf.batch(t, a, np.full(t.size, 9.80665**2), md_known)
    assert np.abs(md[10:] - md_true[10:]).max() < 0.05
    np.testing.assert_array_equal(md, md_known)
    assert np.abs(r[t > 20] - rop).max() * 3600 < 5.0
    # without a known depth the rate comes from the accelerometer alone (the paper's KF2),
    # whose bias cannot drive it beyond its bounds
    free = DepthFilter(DepthFilterSettings(start_md_m=1500.0, accel_sigma_ms2=0.01))
    _, r_free = free.batch(t, np.full(t.size, 0.05), np.ones(t.size))
    assert (r_free >= 0).all() and (r_free * 3600 <= 400.0 + 1e-9).all()


def test_kf2_rate_never_negative_and_bounded():
    rng = np.random.default_rng(5)
    t = np.arange(4000) / 100.0
    for bias in (-0.5, -0.01, 0.0, 0.01, 0.5):
        kf = DepthFilter(DepthFilterSettings(max_rop_m_per_h=200.0))
        md, r = kf.batch(t, bias + rng.normal(0.0, 3.0, t.size), np.full(t.size, 9.0))
        assert (r >= 0.0).all() and (r <= 200.0 / 3600.0 + 1e-15).all()
        # the depth never goes back and advances at most at the bounded rate
        assert np.isfinite(md).all() and (np.diff(md) >= 0.0).all()
        assert (np.diff(md) <= 200.0 / 3600.0 * 0.01 + 1e-12).all()
    # a negative bias cannot make it drill backwards
    assert r[-1] >= 0.0


def test_kf2_zero_rate_at_rest():
    # 30 m/h learnt from known depths, then a survey stop: the rate goes to zero (below
    # 0.02 m/h) at the first rest sample and md stands still, even with an accelerometer bias
    t = np.arange(3000) / 100.0
    md_known = np.where(t < 20.0, 100.0 + 30.0 / 3600.0 * t, np.nan)
    rest = t >= 20.0
    kf = DepthFilter()
    md, r = kf.batch(t, np.full(t.size, 0.02), np.full(t.size, 1.0), md_known, rest)
    assert r[t < 20][-1] * 3600 == pytest.approx(30.0, abs=3.0)
    assert (r[rest] * 3600 < 0.02).all()
    assert np.ptp(md[rest]) < 1e-3


def test_kf2_two_chunks_equal_one_batch():
    rng = np.random.default_rng(6)
    t = np.arange(2000) / 100.0
    a = rng.normal(0.0, 2.0, t.size)
    md_known = np.where(np.arange(t.size) % 100 == 0, 10.0 + 0.01 * t, np.nan)
    whole = DepthFilter().batch(t, a, np.full(t.size, 4.0), md_known)
    kf = DepthFilter()
    k = 777
    p1 = kf.batch(t[:k], a[:k], np.full(k, 4.0), md_known[:k])
    p2 = kf.batch(t[k:], a[k:], np.full(t.size - k, 4.0), md_known[k:])
    np.testing.assert_array_equal(np.concatenate([p1[0], p2[0]]), whole[0])
    np.testing.assert_array_equal(np.concatenate([p1[1], p2[1]]), whole[1])

"""Reported 1σ: what the filter does not estimate still counts in the σ it reports."""
from __future__ import annotations

import numpy as np
import pytest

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
    # end-of-hold errors were 2.7-3.8σ in both noise realisations, with the same sign (a bias,
    # not noise); with the triads' misalignment in the dip state (0.15°: this sensor's
    # cross-axis terms are 0.0015-0.003, 0.09-0.17°) they are inside 3σ
    for seed in (1, 2):
        without = np.abs(_held(seed, 0.0))
        with_floor = np.abs(_held(seed, 0.15))
        assert without.max() > 3.0
        assert with_floor.max() < 3.0 and with_floor.mean() < without.mean() - 0.5


def _startup(seed, sigma_g=3.0, rate_hz=50.0):
    """The sweep's run (benchmarks/sweep.py): holds at (20°, 100°) and (35°, 200°), 20 s
    each after a 5 s move, 30 rpm, σ g of white vibration per axis, the lab's sensors."""
    from nearbit.sim import load_scenario
    from nearbit.sim.scenario import scenario_from_dict

    lab = load_scenario("lab")
    a, m, g = lab.accel, lab.mag, lab.gyro
    sc = scenario_from_dict({
        "name": "startup", "sample_rate_hz": rate_hz, "seed": seed,
        "field": {"total_ut": lab.total_ut, "dip_deg": lab.dip_deg, "latitude_deg": lab.latitude_deg},
        "initial": {"inclination_deg": 20.0, "azimuth_deg": 100.0},
        "sensors": {"accel": {"noise_ms2": a.noise_ms2, "bias_ms2": list(a.bias_ms2), "offset_m": list(a.offset_m)},
                    "mag": {"noise_ut": m.noise_ut}, "gyro": {"noise_dps": g.noise_dps, "bias_dps": list(g.bias_dps)}},
        "segment": [{"duration_s": 20.0, "inclination_deg": 20.0, "azimuth_deg": 100.0, "rpm": 30.0,
                     "vibration_g": [sigma_g] * 3},
                    {"duration_s": 25.0, "ramp_s": 5.0, "inclination_deg": 35.0, "azimuth_deg": 200.0, "rpm": 30.0,
                     "vibration_g": [sigma_g] * 3}]})
    stream, truth = simulate(sc)
    res = nearbit.process(stream, method="nearbit", accel_offset_m=tuple(sc.accel.offset_m))
    return res, truth


def test_the_first_estimates_under_heavy_vibration_are_within_a_few_sigma():
    # 3 g at 50 Hz. Seed 23's alignment came out 32° off about the field, and during the move
    # its inclination was up to 38σ off: at that attitude the rotation about the field leaves
    # inclination unchanged to first order, and the Jacobian's σ missed the curvature of the
    # large error. The unscented σ sees it: under 7σ (the alignment's own covariance is still
    # isotropic, too tight about the field by 1/cos(dip): the start-up item). Seed
    # 22, a typical alignment, stays within 3σ.
    for seed, limit in ((23, 7.0), (22, 3.0)):
        res, truth = _startup(seed)
        have = np.isfinite(res.inc)
        assert have.mean() > 0.6
        ratio = np.abs(res.inc - np.degrees(truth.inclination))[have] / res.extra["inc_sigma_deg"][have]
        azi = np.abs(_wrap(res.azi - np.degrees(truth.azimuth)))[have] / res.extra["azi_sigma_deg"][have]
        assert ratio.max() < limit and np.nanmax(azi) < limit, (seed, ratio.max(), np.nanmax(azi))


# ------------------------------------------------------------------ angle_sigmas' Jacobian and square root
def _ang(q, m_n):
    from nearbit.conventions.rotations import angles_from_quat, dcm_from_quat

    i, a, g = angles_from_quat(q)
    hm = np.einsum("nji,j->ni", dcm_from_quat(q), m_n)
    return np.stack([i, a, g, np.arctan2(hm[:, 0], hm[:, 1])], axis=-1)


def _central_jacobian(q, m_n, h=1e-3):
    """∂(I, A, GTF, MTF)/∂δθ of q ⊗ Exp(δθ) by the five-point central difference (error ~h⁴)."""
    from nearbit.conventions.rotations import quat_from_rotvec, quat_multiply

    base = _ang(q, m_n)
    jac = np.empty((len(q), 4, 3))
    for j in range(3):
        f = {}
        for k in (-2, -1, 1, 2):
            d = np.zeros((len(q), 3))
            d[:, j] = k * h
            diff = _ang(quat_multiply(q, quat_from_rotvec(d)), m_n) - base
            diff[:, 1:] = np.mod(diff[:, 1:] + np.pi, 2 * np.pi) - np.pi
            f[k] = diff
        jac[:, :, j] = (8.0 * (f[1] - f[-1]) - (f[2] - f[-2])) / (12.0 * h)
    return jac


def test_closed_form_jacobian_equals_central_differences():
    # random attitudes (also unnormalised quaternions: the angles do not see the scale) away
    # from the singular points: the tool axis at least 15° from the vertical and from the field
    from nearbit.conventions.rotations import dcm_from_quat, quat_normalize
    from nearbit.fusion.kf1 import _angle_jacobian

    rng = np.random.default_rng(7)
    q = quat_normalize(rng.normal(size=(20000, 4))) * rng.uniform(0.5, 2.0, size=(20000, 1))
    m_n = np.array([20.0, 2.0, 45.0])
    c = dcm_from_quat(q)
    hm = np.einsum("nji,j->ni", c, m_n)
    sin_v = np.hypot(c[:, 2, 0], c[:, 2, 1]) / np.linalg.norm(c[:, 2], axis=1)
    sin_f = np.hypot(hm[:, 0], hm[:, 1]) / np.linalg.norm(hm, axis=1)
    ok = (sin_v > np.sin(np.radians(15.0))) & (sin_f > np.sin(np.radians(15.0)))
    assert ok.sum() > 10000
    jc = _angle_jacobian(c[ok], m_n)
    jd = _central_jacobian(q[ok], m_n)
    scale = np.abs(jc).max(axis=2, keepdims=True)  # per angle: relative to the row's largest entry
    rel = np.abs(jc - jd) / scale
    assert rel.max() < 1e-8, rel.max()
    # the structure: inclination's gradient a unit vector normal to gravity, no slope of
    # inclination or azimuth about the tool axis, unit slope of both toolfaces about it
    np.testing.assert_allclose(np.linalg.norm(jc[:, 0], axis=1), 1.0, rtol=1e-14)
    np.testing.assert_array_equal(jc[:, :2, 2], 0.0)
    np.testing.assert_array_equal(jc[:, 2:, 2], 1.0)


def test_jacobian_at_the_singular_points_is_finite():
    # vertical, upside down and along the field, exactly and within 1e-12 rad: σ stay finite
    # (KF3 weighs by them), the inclination's slope a unit vector, the divided sines held at
    # _SIN_MIN
    from nearbit.conventions.rotations import dcm_from_quat, quat_from_angles, quat_from_rotvec, quat_multiply
    from nearbit.fusion.kf1 import _SIN_MIN, _angle_jacobian, angle_sigmas

    dip = np.radians(60.0)
    m_n = 50.0 * np.array([np.cos(dip), 0.0, np.sin(dip)])
    q = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [np.cos(0.3), 0.0, 0.0, np.sin(0.3)]])
    q = np.concatenate([q, quat_multiply(q, quat_from_rotvec(np.array([[1e-12, 0.0, 0.0]] * 3))),
                        quat_from_angles(np.array([np.pi / 2 - dip]), np.array([0.0]), np.array([1.0]))])
    jac = _angle_jacobian(dcm_from_quat(q), m_n)
    assert np.isfinite(jac).all()
    np.testing.assert_allclose(np.linalg.norm(jac[:, 0], axis=1), 1.0, rtol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(jac[:6, 1], axis=1), 1.0 / _SIN_MIN, rtol=1e-12)  # 1 / sin I held
    np.testing.assert_allclose(np.linalg.norm(jac[:6, 2, :2], axis=1), 1.0 / _SIN_MIN, rtol=1e-12)  # cot I likewise
    assert 1e6 < np.abs(jac[6, 3, :2]).max() <= 1.0 / _SIN_MIN * (1 + 1e-12)  # MTF along the field
    sig = angle_sigmas(q, np.broadcast_to(np.eye(3) * 1e-4, (len(q), 3, 3)), m_n, tilt_floor_rad=3e-4)
    assert np.isfinite(sig).all()
    # at the vertical inclination is the 2-D tilt's length: its σ is that vector's RMS error,
    # both tilt axes (each the covariance's 1e-4 plus the floor's 9e-8; 1e-12 rad off it the
    # bound's taper takes 1e-11 of it)
    np.testing.assert_allclose(sig[:6, 0], np.sqrt(2.0 * (1e-4 + 9e-8)), rtol=1e-10)


def test_unscented_sigma_are_continuous_in_a_degenerate_covariance():
    # an isotropic P (the tilt floor on top: a repeated eigenvalue) moved by 1e-15 of itself:
    # the eigenvectors the sigma points were taken from before jumped (σ by up to 65 %), the
    # Cholesky factor moves by rounding
    from nearbit.conventions.rotations import quat_normalize
    from nearbit.fusion.kf1 import angle_sigmas

    rng = np.random.default_rng(8)
    n = 2000
    q = quat_normalize(rng.normal(size=(n, 4)))
    m_n = np.array([20.0, 2.0, 45.0])
    p = np.radians(rng.uniform(3.0, 20.0, size=(n, 1, 1))) ** 2 * np.eye(3)[None]
    e = rng.normal(size=(n, 3, 3))
    p2 = p * (1.0 + 1e-15 * (e + np.swapaxes(e, 1, 2)))
    for floor in (0.0, 3e-4):
        a = angle_sigmas(q, p, m_n, tilt_floor_rad=floor)
        b = angle_sigmas(q, p2, m_n, tilt_floor_rad=floor)
        assert np.max(np.abs(a - b) / a) < 1e-11


def _rest_after_drilling(bias_dps):
    """60 s rotating at 60 rpm under 0.5 g, then 60 s at rest, 20 Hz, inc 40°: the rest's
    toolface and azimuth errors (mean |error| over its last 30 s, and their σ), with a gyro
    bias the filter estimates."""
    from nearbit.sim.scenario import scenario_from_dict

    sc = scenario_from_dict({
        "name": "gyro-bias", "sample_rate_hz": 20.0, "seed": 9, "md_channel": "none",
        "field": {"total_ut": 53.7, "dip_deg": 55.8, "latitude_deg": 39.0},
        "initial": {"inclination_deg": 40.0, "azimuth_deg": 118.0},
        "sensors": {"accel": {"noise_ms2": 0.005}, "gyro": {"noise_dps": 0.05, "bias_dps": list(bias_dps)},
                    "mag": {"noise_ut": 0.05}},
        "segment": [{"duration_s": 60.0, "inclination_deg": 40.0, "azimuth_deg": 118.0, "rpm": 60.0,
                     "vibration_g": [0.5, 0.5, 0.3]},
                    {"duration_s": 60.0, "static": True}]})
    stream, truth = simulate(sc)
    res = nearbit.process(stream, method="nearbit")
    tr = truth_angles_deg(truth)
    k = stream.time >= 90.0
    return ({key: float(np.mean(np.abs(_wrap(getattr(res, key)[k] - tr[key + "_deg"][k])))) for key in ("gtf", "azi")},
            {key: float(np.median(res.extra[key + "_sigma_deg"][k])) for key in ("gtf", "azi")})


def test_a_gyro_bias_the_filter_has_learnt_does_not_turn_the_assisted_gravity():
    """M2 carries its gravity estimate by the rate less KF1's bias: with the raw rate a
    −0.5 °/s axial bias held the toolface b·t_s·(1 − κ)/κ = 0.1° off at rest at 20 Hz, outside
    its σ, while KF1 knew the bias."""
    clean, sig = _rest_after_drilling((0.0, 0.0, 0.0))
    biased, _ = _rest_after_drilling((0.02, -0.02, -0.5))
    assert biased["gtf"] - clean["gtf"] < 0.3 * sig["gtf"], (biased, clean, sig)
    assert biased["azi"] - clean["azi"] < 0.3 * sig["azi"], (biased, clean, sig)
    assert biased["gtf"] < 2.0 * sig["gtf"]


def test_the_accelerometer_bias_floor_holds_the_heading_it_costs():
    """A static hold with a 0.3 mg accelerometer bias on one axis at a time (noise-free, the
    fluxgates exact): the azimuth errors it leaves, added over the three axes (a bias of 1σ
    on each), against the floor's azimuth σ alone (P = 0). The pure-tilt floor gave 0.022°
    against 0.051° here; the floor about the field 0.041°."""
    from nearbit.conventions import quat_from_angles
    from nearbit.fusion.kf1 import angle_sigmas
    from nearbit.sim.scenario import scenario_from_dict

    inc, azi, b = 38.0, 118.0, 0.003
    errs = []
    for axis in range(3):
        bias = [0.0, 0.0, 0.0]
        bias[axis] = b
        sc = scenario_from_dict({
            "name": "bias", "sample_rate_hz": 20.0, "seed": 1, "md_channel": "none",
            "field": {"total_ut": 53.74, "dip_deg": 55.8, "latitude_deg": 39.0},
            "initial": {"inclination_deg": inc, "azimuth_deg": azi, "toolface_deg": 30.0},
            "sensors": {"accel": {"bias_ms2": bias}}, "segment": [{"duration_s": 120.0, "static": True}]})
        stream, truth = simulate(sc)
        res = nearbit.process(stream, method="nearbit", config={"nearbit": {"mag_misalignment_deg": 0.0}})
        k = stream.time > 100.0
        errs.append(np.mean(_wrap(res.azi[k] - truth_angles_deg(truth)["azi_deg"][k])))
    observed = float(np.sqrt(np.sum(np.square(errs))))
    q = np.asarray(quat_from_angles(np.radians(inc), np.radians(azi), np.radians(30.0)), float).reshape(1, 4)
    dip = np.radians(55.8)
    m_n = 53.74 * np.array([np.cos(dip), 0.0, np.sin(dip)])
    floor = np.degrees(angle_sigmas(q, np.zeros((1, 3, 3)), m_n, tilt_floor_rad=b / 9.80665)[0, 1])
    assert 0.7 < observed / floor < 1.35, (observed, floor, errs)


@pytest.mark.parametrize("pure", [True, False], ids=["python", "core"])
def test_inclination_sigma_near_vertical_covers_the_length_of_a_2d_error(pure, monkeypatch):
    # draws of a 1° isotropic attitude error about a tool 0.3° off vertical: the estimate's
    # inclination is the length of a 2-D tilt, so it errs high (Rice); the along-tilt σ alone
    # covered 55 % / 92 % of the draws within 1σ / 2σ, with the bound (a length's error is at
    # most its vector's, tapered off at 4σ) 66 % / 94.5 %. Far from vertical (30°) the bound
    # is off and σ is the Jacobian's: 68 % / 95.6 %.
    from nearbit.conventions.rotations import angles_from_quat, quat_from_angles, quat_from_rotvec, quat_multiply
    from nearbit.fusion import kf1 as kf1_mod

    if pure:
        sigmas = kf1_mod.angle_sigmas
    else:
        try:
            from nearbit._core import _angles
        except ImportError:
            pytest.skip("the compiled angles core (nearbit._core._angles) is not built")
        sigmas = _angles.angle_sigmas
    dip = np.radians(60.0)
    m_n = 50.0 * np.array([np.cos(dip), 0.0, np.sin(dip)])
    rng = np.random.default_rng(4)
    n = 20000
    s = np.radians(1.0)
    p = np.broadcast_to(np.eye(3) * s * s, (n, 3, 3)).copy()
    for inc_deg, lo1, hi1, lo2, hi2 in ((0.3, 0.62, 0.72, 0.93, 0.98), (30.0, 0.66, 0.70, 0.94, 0.97)):
        q_true = np.repeat(quat_from_angles(np.radians([inc_deg]), np.radians([40.0]), np.radians([70.0])), n, axis=0)
        q_est = quat_multiply(q_true, quat_from_rotvec(rng.normal(0.0, s, (n, 3))))
        err = angles_from_quat(q_est)[0] - angles_from_quat(q_true)[0]
        z = np.abs(err) / np.asarray(sigmas(q_est, p, m_n))[:, 0]
        assert lo1 < np.mean(z <= 1.0) < hi1 and lo2 < np.mean(z <= 2.0) <= hi2, (inc_deg, np.mean(z <= 1), np.mean(z <= 2))


def _kf1_path(pure, monkeypatch):
    """The Python stages (pure) or the compiled KF1 (skipped where it is not built)."""
    if pure:
        monkeypatch.setenv("NEARBIT_PURE_PYTHON", "1")
        return
    from nearbit.fusion import kf1 as kf1_mod

    if not kf1_mod.HAVE_CORE:
        pytest.skip("compiled KF1 core not built")
    monkeypatch.delenv("NEARBIT_PURE_PYTHON", raising=False)


@pytest.mark.parametrize("pure", [True, False], ids=["python", "core"])
@pytest.mark.parametrize("assisted", [False, True], ids=["raw", "averaged"])
def test_the_alignment_covariance_is_honest_about_the_field(pure, assisted, monkeypatch):
    # A field-first TRIAD takes the rotation about the field from gravity's component across
    # it, cos(dip) of gravity: that rotation's error is 1/cos(dip) the tilt's, and the
    # alignment's covariance must say so (200 alignments of a tool at rest, 6 m/s² of white
    # vibration per axis, 2 s at 100 Hz: the tilt's 1σ is 2.5°, above the 2° floor). When KF1
    # is given an average (M2's, here an exponential one with κ = 0.2) with the raw reading
    # beside it, the spread is the raw reading's: the average's is (2 − κ)/κ times smaller,
    # and the covariance would be 3 times too small.
    from nearbit.conventions.rotations import dcm_from_angles, quat_conjugate, quat_from_dcm, quat_multiply
    from nearbit.fusion.kf1 import AttitudeEKF, AttitudeFilterSettings

    _kf1_path(pure, monkeypatch)
    dip = np.radians(60.0)
    m_n = 50.0 * np.array([np.cos(dip), 0.0, np.sin(dip)])
    c = dcm_from_angles(np.radians([50.0]), np.radians([70.0]), np.radians([30.0]))[0]
    q_true = np.asarray(quat_from_dcm(c), float)
    b = c.T @ m_n / 50.0  # the field's direction in the tool frame
    u = np.cross(b, c[2])
    u /= np.linalg.norm(u)  # a direction across the field
    rng = np.random.default_rng(7)
    n = 210
    t = np.arange(n) / 100.0
    zb, zu = [], []
    for _ in range(200):
        raw = np.tile(c.T @ np.array([0.0, 0.0, 9.80665]), (n, 1)) + rng.normal(0.0, 6.0, (n, 3))
        mag = np.tile(c.T @ m_n, (n, 1)) + rng.normal(0.0, 0.05, (n, 3))
        acc = raw
        if assisted:
            acc = raw.copy()
            for k in range(1, n):
                acc[k] = acc[k - 1] + 0.2 * (raw[k] - acc[k - 1])
        q, p, _, _ = AttitudeEKF(m_n, 9.80665, AttitudeFilterSettings()).batch(
            t, np.zeros((n, 3)), acc, mag, acc_raw=raw)
        k0 = int(np.argmax(np.isfinite(q[:, 0])))
        d = quat_multiply(quat_conjugate(q_true), q[k0])
        err = 2.0 * np.sign(d[0]) * np.asarray(d[1:])  # the body-frame error, rad
        zb.append(err @ b / np.sqrt(b @ p[k0] @ b))
        zu.append(err @ u / np.sqrt(u @ p[k0] @ u))
    # along the field the error is what the covariance says; across it the field pins the
    # attitude, far inside the covariance (which the fluxgates then shrink at once)
    assert 0.85 < np.std(zb) < 1.15, np.std(zb)
    assert np.std(zu) < 0.2, np.std(zu)


@pytest.mark.parametrize("pure", [True, False], ids=["python", "core"])
def test_the_alignment_counts_the_accelerometers_while_the_fluxgates_wait(pure, monkeypatch):
    # While the fluxgates await their interference correction (mag_trusted false) the
    # accelerometers still count towards the gravity average, and the field average takes only
    # the corrected readings that follow: here 3 s untrusted, with a 15 µT error (17° of
    # direction) in the readings, then trusted and exact.
    from nearbit.conventions.rotations import dcm_from_angles, quat_conjugate, quat_from_dcm, quat_multiply
    from nearbit.fusion.kf1 import AttitudeEKF, AttitudeFilterSettings

    _kf1_path(pure, monkeypatch)
    dip = np.radians(60.0)
    m_n = 50.0 * np.array([np.cos(dip), 0.0, np.sin(dip)])
    c = dcm_from_angles(np.radians([40.0]), np.radians([120.0]), np.radians([10.0]))[0]
    rng = np.random.default_rng(3)
    n = 600
    t = np.arange(n) / 100.0
    trusted = t >= 3.0
    acc = np.tile(c.T @ np.array([0.0, 0.0, 9.80665]), (n, 1)) + rng.normal(0.0, 3.0, (n, 3))
    mag = np.tile(c.T @ m_n, (n, 1)) + rng.normal(0.0, 0.05, (n, 3))
    mag[~trusted] += np.array([15.0, 0.0, 0.0])
    ekf = AttitudeEKF(m_n, 9.80665, AttitudeFilterSettings())
    q, p, _, _ = ekf.batch(t, np.zeros((n, 3)), acc, mag, acc_raw=acc, mag_trusted=trusted)
    k0 = int(np.argmax(np.isfinite(q[:, 0])))
    assert abs(t[k0] - 3.02) < 0.005  # align_s has passed: three corrected readings suffice
    st = ekf.state()
    # the gravity average holds every row up to the alignment, the field only the trusted ones
    assert st["_n_ga"] == k0 + 1 and st["_n_align"] == k0 + 1 - int(np.sum(~trusted))
    d = quat_multiply(quat_conjugate(np.asarray(quat_from_dcm(c), float)), q[k0])
    err = np.degrees(2.0 * np.linalg.norm(d[1:]))
    # 303 samples at 3 m/s²: 1σ 1.0° per axis, 1/cos(dip) more about the field (the untrusted
    # field's 17° would show)
    assert err < 5.0, err


def test_inclination_sigma_counts_the_curvature_where_the_jacobian_is_flat():
    # After an alignment the error is largest about the field; at an attitude whose azimuth is
    # near magnetic south, that rotation leaves inclination unchanged to first order, and the
    # Jacobian's σ says almost nothing while the error's second-order part does not vanish.
    # The σ (J P Jᵀ + 2 tr(MPMP) + tr(MP)², the mean square about the estimate) matches the
    # Monte Carlo RMS of the inclination error for errors drawn from P; M is the inclination's
    # half Hessian in the body-frame error (held to central differences).
    from nearbit.conventions.rotations import angles_from_quat, dcm_from_angles, quat_from_dcm, quat_from_rotvec
    from nearbit.conventions.rotations import quat_multiply
    from nearbit.fusion.kf1 import _angle_jacobian, angle_sigmas

    dip = np.radians(55.8)
    m_n = 50.0 * np.array([np.cos(dip), 0.0, np.sin(dip)])
    rng = np.random.default_rng(11)
    for azi in (182.0, 190.0, 120.0):
        c = dcm_from_angles(np.radians([34.0]), np.radians([azi]), np.radians([40.0]))[0]
        q = np.asarray(quat_from_dcm(c), float)
        b = c.T @ m_n / 50.0
        p = np.radians(5.0) ** 2 * np.outer(b, b) + np.radians(0.1) ** 2 * np.eye(3)
        sig = angle_sigmas(q[None], p[None], m_n)[0, 0]
        d = rng.multivariate_normal(np.zeros(3), p, 20000)
        inc0 = angles_from_quat(q[None])[0][0]
        err = angles_from_quat(quat_multiply(np.tile(q, (len(d), 1)), quat_from_rotvec(d)))[0] - inc0
        rms = np.sqrt(np.mean(err**2))
        assert 0.95 * rms < sig < 1.1 * rms, (azi, np.degrees(sig), np.degrees(rms))
        jac = _angle_jacobian(c[None], m_n)[0, 0]
        if abs(azi - 180.0) < 5.0:
            assert np.sqrt(jac @ p @ jac) < 0.5 * rms  # the first order alone falls short
    # the half Hessian against central differences
    c = dcm_from_angles(np.radians([35.0]), np.radians([190.0]), np.radians([40.0]))[0]
    q = np.asarray(quat_from_dcm(c), float)
    g = c[2]
    s = np.hypot(g[0], g[1])
    m = g[2] / (2 * s) * np.eye(3)
    m[2, :] -= g / (4 * s)
    m[:, 2] -= g / (4 * s)
    v = np.array([g[1], -g[0], 0.0])
    m -= g[2] / (2 * s**3) * np.outer(v, v)

    def f(x):
        return angles_from_quat(quat_multiply(q[None], quat_from_rotvec(np.asarray(x)[None])))[0][0]

    h, e = 1e-4, np.eye(3)
    hess = np.array([[(f(h * e[i] + h * e[j]) - f(h * e[i] - h * e[j]) - f(-h * e[i] + h * e[j])
                       + f(-h * e[i] - h * e[j])) / (4 * h * h) for j in range(3)] for i in range(3)])
    np.testing.assert_allclose(hess / 2.0, m, atol=1e-6)

"""Conventions (docs/conventions.md): rotations, quaternions, the classic formulas, angle arithmetic.

Random attitudes cover inclination 0-180° (with 0.01° and 179.99° always included), every
azimuth and toolface, and dips from -85° to 85° (both hemispheres). Forward model, then the
formulas, must give the angles back to 1e-9°.
"""
from __future__ import annotations

import numpy as np
import pytest

from nearbit.conventions import (
    angle_diff_deg, angles_from_dcm, angles_from_quat, circular_mean, circular_std, dcm_from_angles,
    dcm_from_quat, dip_angle, earth_field_ned, gravity_toolface, inclination, magnetic_azimuth,
    magnetic_toolface, quat_conjugate, quat_from_angles, quat_from_dcm, quat_from_rotvec,
    quat_multiply, quat_normalize, rot_x, rot_y, rot_z, rotvec_from_quat, skew, survey_angles,
    tool_axis, toolface_offset, total_field, total_gravity, wrap_2pi, wrap_deg, wrap_pi,
)

G = 9.80665
F = 50.0
TOL_DEG = 1e-9
N = 20000


def err_deg(a_rad, b_rad):
    """|a − b| in degrees, wrapped: a circular difference of two angles in radians."""
    return np.abs(angle_diff_deg(np.degrees(a_rad), np.degrees(b_rad)))


@pytest.fixture(scope="module")
def attitudes():
    """Random I, A, T, dip (rad); extremes of inclination and dip always present."""
    rng = np.random.default_rng(20240601)
    inc = rng.uniform(0.0, 180.0, N)
    inc[:6] = [0.01, 179.99, 0.01, 179.99, 90.0, 0.5]
    azi = rng.uniform(0.0, 360.0, N)
    azi[6:10] = [0.0, 90.0, 180.0, 270.0]
    tf = rng.uniform(0.0, 360.0, N)
    tf[10:14] = [0.0, 90.0, 180.0, 270.0]
    dip = rng.uniform(-85.0, 85.0, N)
    dip[:4] = [-85.0, 85.0, 85.0, -85.0]
    return tuple(np.radians(x) for x in (inc, azi, tf, dip))


def readings(inc, azi, tf, dip, declination=0.0):
    """Forward model of docs/conventions.md: G_b = C_bnᵀ (0, 0, g), B_b = C_bnᵀ m_n."""
    c = dcm_from_angles(inc, azi, tf)
    g_b = np.einsum("...ji,j->...i", c, [0.0, 0.0, G])
    m_n = earth_field_ned(F, dip, declination)
    b_b = np.einsum("...ji,...j->...i", c, m_n)
    return g_b, b_b


# --- rotation matrices -------------------------------------------------------------------

def test_axis_rotations_are_the_printed_matrices():
    a = np.radians(37.0)
    c, s = np.cos(a), np.sin(a)
    assert np.allclose(rot_z(a), [[c, -s, 0], [s, c, 0], [0, 0, 1]], atol=0, rtol=0)
    assert np.allclose(rot_y(a), [[c, 0, s], [0, 1, 0], [-s, 0, c]], atol=0, rtol=0)
    assert np.allclose(rot_x(a), [[1, 0, 0], [0, c, -s], [0, s, c]], atol=0, rtol=0)


def test_rotations_orthonormal_and_vectorised(attitudes):
    inc, azi, tf, _ = (x[:60].reshape(3, 4, 5) for x in attitudes)
    c = dcm_from_angles(inc, azi, tf)
    assert c.shape == (3, 4, 5, 3, 3)
    eye = np.einsum("...ji,...jk->...ik", c, c)
    assert np.abs(eye - np.eye(3)).max() < 1e-14
    assert np.abs(np.linalg.det(c) - 1.0).max() < 1e-14
    # element (1, 2, 3) of the batch equals the scalar call
    assert np.array_equal(c[1, 2, 3], dcm_from_angles(inc[1, 2, 3], azi[1, 2, 3], tf[1, 2, 3]))
    # definition C_bn = Rz(A) Ry(I) Rz(T - 90°)
    ref = rot_z(azi) @ rot_y(inc) @ rot_z(tf - np.pi / 2)
    assert np.abs(c - ref).max() < 1e-15


def test_dcm_reproduces_iscwsa_reading_formulas(attitudes):
    """The printed Gx, Gy, Gz and Bx, By, Bz formulas of docs/conventions.md, magnetic azimuth."""
    inc, azi, tf, dip = attitudes
    g_b, b_b = readings(inc, azi, tf, dip)
    si, ci, sa, ca, st, ct = np.sin(inc), np.cos(inc), np.sin(azi), np.cos(azi), np.sin(tf), np.cos(tf)
    sd, cd = np.sin(dip), np.cos(dip)
    gx, gy, gz = -G * si * st, -G * si * ct, G * ci
    bx = F * (cd * (ci * ca * st + sa * ct) - sd * si * st)
    by = F * (cd * (ci * ca * ct - sa * st) - sd * si * ct)
    bz = F * (cd * si * ca + sd * ci)
    assert np.abs(g_b - np.stack([gx, gy, gz], -1)).max() < 1e-13 * G
    assert np.abs(b_b - np.stack([bx, by, bz], -1)).max() < 1e-13 * F


def test_dcm_read_back_and_tool_axis(attitudes):
    inc, azi, tf, _ = attitudes
    c = dcm_from_angles(inc, azi, tf)
    i2, a2, t2 = angles_from_dcm(c)
    assert np.abs(np.degrees(i2 - inc)).max() < TOL_DEG
    assert err_deg(a2, azi).max() < TOL_DEG
    assert err_deg(t2, tf).max() < TOL_DEG
    assert (i2 >= 0).all() and (i2 <= np.pi).all()
    assert (a2 >= 0).all() and (a2 < 2 * np.pi).all() and (t2 >= 0).all() and (t2 < 2 * np.pi).all()
    # the tool axis (z) in n is (sin I cos A, sin I sin A, cos I)
    assert np.abs(c[..., :, 2] - tool_axis(inc, azi)).max() < 1e-15
    # at T = 0 the y axis points to the high side: the upward direction projected on the tool face
    c0 = dcm_from_angles(inc[20:30], azi[20:30], np.zeros(10))
    up = -np.array([0.0, 0.0, 1.0])
    high = up - (tool_axis(inc[20:30], azi[20:30]) @ up)[:, None] * tool_axis(inc[20:30], azi[20:30])
    high /= np.linalg.norm(high, axis=1, keepdims=True)
    assert np.abs(c0[:, :, 1] - high).max() < 1e-12


# --- quaternions -------------------------------------------------------------------------

def test_hamilton_product_scalar_first():
    one, i, j, k = np.eye(4)
    assert np.array_equal(quat_multiply(i, j), k)
    assert np.array_equal(quat_multiply(j, k), i)
    assert np.array_equal(quat_multiply(k, i), j)
    assert np.array_equal(quat_multiply(j, i), -k)
    for u in (i, j, k):
        assert np.array_equal(quat_multiply(u, u), -one)
    assert np.array_equal(quat_multiply(one, j), j)


def test_quaternion_matrix_angles_round_trip(attitudes):
    inc, azi, tf, _ = attitudes
    q = quat_from_angles(inc, azi, tf)
    c = dcm_from_angles(inc, azi, tf)
    assert q.shape == (N, 4)
    assert np.abs(np.linalg.norm(q, axis=-1) - 1.0).max() < 1e-15
    assert (q[:, 0] >= 0).all()
    assert np.abs(dcm_from_quat(q) - c).max() < 1e-14  # C_bn(q), the seed's eq. (1)
    q2 = quat_from_dcm(c)
    # q and −q are the same rotation; both have q0 >= 0, so compare up to that sign only
    s = np.sign(np.sum(q * q2, axis=-1))
    assert np.abs(q2 * s[:, None] - q).max() < 1e-14
    i2, a2, t2 = angles_from_quat(q)
    assert np.abs(np.degrees(i2 - inc)).max() < TOL_DEG
    assert err_deg(a2, azi).max() < TOL_DEG
    assert err_deg(t2, tf).max() < TOL_DEG


def test_quat_from_dcm_near_half_turn():
    """Shepperd's branches: rotations by ~180° about each axis stay exact."""
    for axis in np.eye(3):
        for ang in (np.pi, np.pi - 1e-9, np.pi - 1e-4):
            q = quat_from_rotvec(axis * ang)
            q2 = quat_from_dcm(dcm_from_quat(q))
            assert np.abs(dcm_from_quat(q2) - dcm_from_quat(q)).max() < 1e-14


def test_product_composes_matrices_and_conjugate_inverts(attitudes):
    inc, azi, tf, _ = attitudes
    p = quat_from_angles(inc[:100], azi[:100], tf[:100])
    q = quat_from_angles(inc[100:200], azi[100:200], tf[100:200])
    assert np.abs(dcm_from_quat(quat_multiply(p, q)) - dcm_from_quat(p) @ dcm_from_quat(q)).max() < 1e-14
    ident = quat_normalize(quat_multiply(quat_conjugate(p), p))
    assert np.abs(ident - [1.0, 0.0, 0.0, 0.0]).max() < 1e-15
    assert np.abs(dcm_from_quat(quat_conjugate(p)) - np.swapaxes(dcm_from_quat(p), -1, -2)).max() < 1e-15
    # the vector rotation v_n = q ⊗ (0, v_b) ⊗ q* equals C_bn v_b
    v = np.random.default_rng(3).normal(size=(100, 3))
    vq = np.concatenate([np.zeros((100, 1)), v], axis=1)
    rot = quat_multiply(quat_multiply(p, vq), quat_conjugate(p))[:, 1:]
    assert np.abs(rot - np.einsum("nij,nj->ni", dcm_from_quat(p), v)).max() < 1e-14


def test_rotation_vector_exp_log():
    rng = np.random.default_rng(4)
    axes = rng.normal(size=(500, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = np.concatenate([rng.uniform(0, np.pi, 490), [0.0, 1e-12, 1e-8, 1e-5, 9.99e-5, 1e-4,
                                                          1.01e-4, np.pi - 1e-6, np.pi - 1e-3, 1.0]])
    rv = axes * angles[:, None]
    q = quat_from_rotvec(rv)
    assert np.abs(np.linalg.norm(q, axis=1) - 1.0).max() < 1e-15
    assert np.abs(rotvec_from_quat(q) - rv).max() < 1e-12
    # the matrix of exp(rv) is Rodrigues' formula
    k = skew(axes)
    th = angles[:, None, None]
    rod = np.eye(3) + np.sin(th) * k + (1 - np.cos(th)) * (k @ k)
    assert np.abs(dcm_from_quat(q) - rod).max() < 1e-14
    # rotation about z by a is Rz(a)
    assert np.abs(dcm_from_quat(quat_from_rotvec([0.0, 0.0, 0.7])) - rot_z(0.7)).max() < 1e-15


def test_kinematics_body_rate():
    """q̇ = ½ q ⊗ (0, ω_b): with a constant body rate q(t) = q0 ⊗ exp(ω t), and
    C_bnᵀ Ċ_bn = [ω×]."""
    q0 = quat_from_angles(np.radians(40.0), np.radians(120.0), np.radians(10.0))
    w = np.array([0.3, -0.2, 2.5])
    h = 1e-5

    def q_at(t):
        return quat_multiply(q0, quat_from_rotvec(w * t))

    t = 0.37
    qdot = (q_at(t + h) - q_at(t - h)) / (2 * h)
    expected = 0.5 * quat_multiply(q_at(t), np.concatenate([[0.0], w]))
    assert np.abs(qdot - expected).max() < 1e-9
    cdot = (dcm_from_quat(q_at(t + h)) - dcm_from_quat(q_at(t - h))) / (2 * h)
    assert np.abs(dcm_from_quat(q_at(t)).T @ cdot - skew(w)).max() < 1e-9
    assert np.array_equal(skew(w) @ [1.0, 2.0, 3.0], np.cross(w, [1.0, 2.0, 3.0]))


# --- classic formulas --------------------------------------------------------------------

def test_formulas_give_back_the_angles(attitudes):
    inc, azi, tf, dip = attitudes
    g_b, b_b = readings(inc, azi, tf, dip)
    s = survey_angles(g_b, b_b)
    assert np.abs(np.degrees(s["inc"] - inc)).max() < TOL_DEG
    assert err_deg(s["azi_mag"], azi).max() < TOL_DEG
    assert err_deg(s["gtf"], tf).max() < TOL_DEG
    assert np.abs(np.degrees(s["dip"] - dip)).max() < TOL_DEG
    assert np.abs(s["gtotal"] - G).max() < 1e-12 * G
    assert np.abs(s["btotal"] - F).max() < 1e-12 * F
    # the single-formula functions are the same numbers
    gx, gy, gz = g_b.T
    bx, by, bz = b_b.T
    assert np.array_equal(inclination(gx, gy, gz), s["inc"])
    assert np.array_equal(magnetic_azimuth(gx, gy, gz, bx, by, bz), s["azi_mag"])
    assert np.array_equal(gravity_toolface(gx, gy), s["gtf"])
    assert np.array_equal(magnetic_toolface(bx, by), s["mtf"])
    assert np.array_equal(total_gravity(gx, gy, gz), s["gtotal"])
    assert np.array_equal(total_field(bx, by, bz), s["btotal"])
    assert np.array_equal(dip_angle(gx, gy, gz, bx, by, bz), s["dip"])
    # ranges: inc in [0, π], the others in [0, 2π)
    assert (s["inc"] >= 0).all() and (s["inc"] <= np.pi).all()
    for k in ("azi_mag", "gtf", "mtf"):
        assert (s[k] >= 0).all() and (s[k] < 2 * np.pi).all()


def test_true_azimuth_is_magnetic_plus_declination(attitudes):
    inc, azi_true, tf, dip = (x[:2000] for x in attitudes)
    dec = np.radians(-13.4)
    g_b, b_b = readings(inc, azi_true, tf, dip, declination=dec)
    s = survey_angles(g_b, b_b)
    assert err_deg(s["azi_mag"] + dec, azi_true).max() < TOL_DEG


def test_formulas_are_unit_free(attitudes):
    """G in g instead of m/s², B in nT instead of µT: the same angles."""
    inc, azi, tf, dip = (x[:500] for x in attitudes)
    g_b, b_b = readings(inc, azi, tf, dip)
    a, b = survey_angles(g_b, b_b), survey_angles(g_b / G, b_b * 1000.0)
    for k in ("inc", "azi_mag", "gtf", "mtf", "dip"):
        assert err_deg(a[k], b[k]).max() < 1e-10


def test_gtf_minus_mtf_is_delta(attitudes):
    """GTF − MTF = Δ(I, A, θ) = atan2(−sin A, cos I cos A − tan θ sin I), both hemispheres."""
    inc, azi, tf, dip = attitudes
    g_b, b_b = readings(inc, azi, tf, dip)
    s = survey_angles(g_b, b_b)
    # Δ is 0/0 where the tool axis lies along the field; keep attitudes at least 1e-3 away
    ok = np.hypot(np.sin(azi), np.cos(inc) * np.cos(azi) - np.tan(dip) * np.sin(inc)) > 1e-3
    assert ok.mean() > 0.99
    delta = toolface_offset(inc, azi, dip)
    assert err_deg(s["gtf"] - s["mtf"], delta)[ok].max() < TOL_DEG
    assert err_deg(s["mtf"] + delta, tf)[ok].max() < TOL_DEG  # GTF recovered from MTF
    assert (delta >= 0).all() and (delta < 2 * np.pi).all()
    assert (dip < 0).sum() > N // 3 and (dip > 0).sum() > N // 3


def test_mtf_tends_to_gtf_plus_azimuth_near_vertical(attitudes):
    _, azi, tf, dip = (x[:1000] for x in attitudes)
    assert err_deg(toolface_offset(np.zeros(1000), azi, dip), -azi).max() < 1e-12
    inc = np.full(1000, np.radians(1e-6))
    g_b, b_b = readings(inc, azi, tf, dip)
    s = survey_angles(g_b, b_b)
    # the deviation from MTF = GTF + A is of the order of I·tan θ (here < 1e-4°)
    assert err_deg(s["mtf"], s["gtf"] + s["azi_mag"]).max() < 1e-4
    assert err_deg(s["mtf"], tf + azi).max() < 1e-4


def test_survey_angles_vectorised_shapes(attitudes):
    inc, azi, tf, dip = (x[:24].reshape(2, 3, 4) for x in attitudes)
    g_b, b_b = readings(inc, azi, tf, dip)
    assert g_b.shape == (2, 3, 4, 3)
    s = survey_angles(g_b, b_b)
    assert s["inc"].shape == (2, 3, 4)
    one = survey_angles(g_b[1, 2, 3], b_b[1, 2, 3])
    for k in s:
        assert float(one[k]) == pytest.approx(float(s[k][1, 2, 3]), abs=1e-15)


def test_earth_field_ned():
    m = earth_field_ned(F, np.radians(60.0), np.radians(10.0))
    assert np.allclose(m, F * np.array([np.cos(np.radians(60)) * np.cos(np.radians(10)),
                                        np.cos(np.radians(60)) * np.sin(np.radians(10)),
                                        np.sin(np.radians(60))]), rtol=0, atol=1e-14)
    assert np.linalg.norm(m) == pytest.approx(F, rel=1e-15)
    assert earth_field_ned(F, np.radians(-60.0))[2] < 0  # southern hemisphere: field points up


# --- angle arithmetic --------------------------------------------------------------------

def test_wrapping_ranges_and_edges():
    tiny = 1e-17
    assert float(wrap_2pi(-tiny)) == 0.0
    assert float(wrap_2pi(2 * np.pi)) == 0.0
    assert float(wrap_2pi(-np.pi / 2)) == pytest.approx(1.5 * np.pi, abs=1e-15)
    assert float(wrap_deg(-1e-14)) == 0.0
    assert float(wrap_deg(720.0)) == 0.0
    assert float(wrap_deg(-90.0)) == 270.0
    assert np.isnan(wrap_deg(np.nan))
    # [−π, π): π maps to −π, and so does anything that rounds onto it from below
    assert float(wrap_pi(np.pi)) == -np.pi
    assert float(wrap_pi(np.nextafter(-np.pi, -4.0))) == pytest.approx(-np.pi, abs=1e-15)
    assert float(wrap_pi(3 * np.pi / 2)) == pytest.approx(-np.pi / 2, abs=1e-15)
    x = np.random.default_rng(5).uniform(-50, 50, 100000)
    for fn, lo, hi in ((wrap_2pi, 0, 2 * np.pi), (wrap_pi, -np.pi, np.pi)):
        w = fn(x)
        assert (w >= lo).all() and (w < hi).all()
        assert np.abs(np.sin(w) - np.sin(x)).max() < 1e-13 and np.abs(np.cos(w) - np.cos(x)).max() < 1e-13
    d = angle_diff_deg(x * 20, x)
    assert (d >= -180).all() and (d < 180).all()


def test_angle_diff_across_zero():
    assert float(angle_diff_deg(359.0, 1.0)) == pytest.approx(-2.0, abs=1e-12)
    assert float(angle_diff_deg(1.0, 359.0)) == pytest.approx(2.0, abs=1e-12)
    assert float(angle_diff_deg(180.0, 0.0)) == -180.0
    assert float(angle_diff_deg(-180.0 - 1e-14, 0.0)) == pytest.approx(-180.0, abs=1e-12)
    assert np.array_equal(angle_diff_deg([10.0, 350.0], [350.0, 10.0]), [20.0, -20.0])


def test_circular_mean_and_std():
    r = np.radians
    assert float(circular_mean(r([350.0, 10.0]))) == pytest.approx(0.0, abs=1e-15)
    assert float(np.degrees(circular_mean(r([355.0, 15.0])))) == pytest.approx(5.0, abs=1e-12)
    assert float(np.degrees(circular_mean(r([170.0, 190.0])))) == pytest.approx(180.0, abs=1e-12)
    # weights and axis
    assert float(np.degrees(circular_mean(r([0.0, 90.0]), weights=[1.0, 3.0]))) == pytest.approx(
        np.degrees(np.arctan2(3.0, 1.0)), abs=1e-12)
    m = circular_mean(r([[350.0, 10.0, 0.0], [80.0, 100.0, 90.0]]), axis=1)
    assert np.allclose(np.degrees(m), [0.0, 90.0], atol=1e-12)
    # no mean direction where the resultant vanishes
    assert np.isnan(circular_mean(r([0.0, 180.0])))
    assert np.isnan(circular_mean(r([0.0, 120.0, 240.0])))
    # std: R = cos δ for ±δ around any mean
    d = r(20.0)
    assert float(circular_std(np.array([1.0 - d, 1.0 + d]))) == pytest.approx(np.sqrt(-2 * np.log(np.cos(d))), rel=1e-12)
    assert float(circular_std(r([359.0, 1.0, 359.0, 1.0]))) == pytest.approx(np.sqrt(-2 * np.log(np.cos(r(1.0)))), rel=1e-9)
    assert abs(float(circular_std(r([42.0] * 5)))) < 1e-7
    # a large sample of a wrapped normal: std ≈ σ, mean ≈ μ across 0/360
    rng = np.random.default_rng(6)
    a = rng.normal(r(359.0), r(5.0), 200000)
    assert float(np.degrees(circular_std(a))) == pytest.approx(5.0, abs=0.05)
    assert float(angle_diff_deg(np.degrees(circular_mean(a)), 359.0)) == pytest.approx(0.0, abs=0.05)

"""The compiled angles core (nearbit/_core: nb_angles.c + the _angles binding) against the
Python references: rotations and survey formulas (conventions), KF1's angles and their σ
(kf1.angle_sigmas, PaperPipeline._finish), M7 (fusion.toolface) and the direct method's rows
(fusion.direct.process_direct).

Agreement, and why it is what it is:

* quaternion products, C_bn(q) and the rotation-vector exponential are the same operations in
  the same order: bit for bit;
* angles agree to 1e-15 rad, not bit for bit: numpy computes arctan2, hypot, tan and arcsin
  with its own SIMD (AVX-512) kernels, which round differently from the C library in the last
  bit;
* the σ of angle_sigmas (the Jacobian in closed form, the sigma points from the Cholesky
  factor of P + 1e-12·trace P·I) agree to 1e-12 relative plus 1e-14 rad (the unscented
  deviations are differences of O(1) angles, each rounded to 1e-16 rad: on the pipeline run
  an inclination σ of 9e-4 rad differs by 1.4e-15 rad, 1.5e-12 of itself), measured 7e-15
  relative on positive definite P of σ above 1e-6 rad, isotropic ones and the tilt floor's
  degenerate ones included; the exception is a rank-1 P of
  tens of degrees at the inclination's fold (vertical, upside down): the ridge's 1e-6-long
  columns follow a pivot of 1e-12 ± 1e-16 and inclination reads their length, so there 1e-10
  (measured 5e-11). (Before: forward differences of eps = 1e-6 rad turned the last bit of an
  angle into 4e-10 of a Jacobian entry, 2e-8 relative, and with a repeated eigenvalue the
  reference's σ hung on LAPACK's arbitrary eigenvectors.)

Skipped when the extension was not built; the standalone C99 checks need gcc on PATH.
"""
from __future__ import annotations

import copy
import shutil
import subprocess

import numpy as np
import pytest

import nearbit
from nearbit.conventions import formulas as F
from nearbit.conventions import rotations as R
from nearbit.fusion import kf1 as kf1_mod
from nearbit.fusion import toolface as tf_mod
from nearbit.fusion.direct import REST_RATE_RAD_S, DirectSurvey, process_direct
from nearbit.fusion.kf1 import UT_MIN_TRACE_RAD2, angle_sigmas
from nearbit.sim import scenario_from_dict, simulate
from nearbit.streams.stream import FLAG_NAN, FLAG_SATURATED, G_STANDARD
from conftest import CORE_DIR, GCC, needs_gcc, SINGLE, STRICT

try:
    from nearbit._core import _angles as A
except ImportError:  # not built (no compiler at install time)
    A = None

needs_core = pytest.mark.skipif(A is None, reason="the compiled angles core (nearbit._core._angles) is not built")

ANGLE_ATOL = 1e-12  # rad; measured 9e-16
SIG_RTOL = 1e-12    # relative to σ ...
SIG_ATOL = 1e-14    # ... plus this (rad; see the module docstring)
SIG_RTOL_FOLD = 1e-10  # a rank-1 P at the inclination's fold

DIP = 63.5
DEC = 7.25
M_N = 48.3 * np.array([np.cos(np.radians(DIP)) * np.cos(np.radians(DEC)),
                       np.cos(np.radians(DIP)) * np.sin(np.radians(DEC)), np.sin(np.radians(DIP))])


def _wrapped_close(a, b, atol):
    """Angles equal to atol, 0 and 2π the same, NaN where NaN."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    np.testing.assert_array_equal(np.isnan(a), np.isnan(b))
    ok = ~np.isnan(a)
    d = np.abs(np.mod(a[ok] - b[ok] + np.pi, 2 * np.pi) - np.pi)
    assert d.size == 0 or d.max() <= atol, d.max()


def _assert_sigmas(sc, sp, rtol=SIG_RTOL, atol=SIG_ATOL):
    np.testing.assert_array_equal(np.isnan(sc), np.isnan(sp))
    tol = rtol * np.nan_to_num(sp) + atol
    d = np.nan_to_num(np.abs(sc - sp))
    assert np.all(d <= tol), (d.max(), np.unravel_index(np.argmax(d - tol), d.shape))
    return np.max(d / (np.nan_to_num(sp) + SIG_ATOL), initial=0.0)


# ------------------------------------------------------------------ inputs
def _quats(rng, n):
    """Attitudes of every geometry the σ must survive (each with random azimuth/toolface)."""
    u = lambda: rng.uniform(0.0, 2 * np.pi, n)  # noqa: E731
    dip = np.radians(DIP)
    return {
        "random": R.quat_normalize(rng.normal(size=(n, 4))),
        "near_vertical": R.quat_from_angles(10 ** rng.uniform(-9, -1.5, n), u(), u()),
        "vertical": R.quat_from_angles(np.zeros(n), u(), u()),
        "along_field": R.quat_from_angles(np.pi / 2 - dip + rng.normal(0, 0.01, n),
                                          np.radians(DEC) + rng.normal(0, 0.01, n), u()),
        "horizontal": R.quat_from_angles(np.pi / 2 + rng.normal(0, 1e-3, n), u(), u()),
        "upside_down": R.quat_from_angles(np.pi - 10 ** rng.uniform(-6, -1, n), u(), u()),
    }


def _covs(rng, n, kind):
    if kind == "wide":  # 0.0006° to 115° of σ: many above the UT threshold
        L = rng.normal(size=(n, 3, 3)) * 10 ** rng.uniform(-5, 0.3, size=(n, 1, 1))
        return L @ np.swapaxes(L, 1, 2)
    if kind == "rank1":
        v = rng.normal(size=(n, 3, 1)) * 10 ** rng.uniform(-3, 0, size=(n, 1, 1))
        return v @ np.swapaxes(v, 1, 2)
    if kind == "rank2":
        L = rng.normal(size=(n, 3, 2)) * 10 ** rng.uniform(-3, 0, size=(n, 1, 1))
        return L @ np.swapaxes(L, 1, 2)
    if kind == "zero":
        return np.zeros((n, 3, 3))
    if kind == "isotropic":  # exactly diagonal: both solvers keep the axes
        return 10 ** rng.uniform(-4, 0, size=(n, 1, 1)) * np.eye(3)[None]
    if kind == "heading_only":  # the rotation about the body z axis only
        return 10 ** rng.uniform(-3, 0, size=(n, 1, 1)) * np.diag([0.0, 0.0, 1.0])[None]
    raise ValueError(kind)  # pragma: no cover


# ------------------------------------------------------------------ rotations and formulas
@needs_core
def test_rotations_bit_for_bit_and_angles_to_rounding():
    rng = np.random.default_rng(1)
    q = rng.normal(size=(3000, 4))  # not normalised, both signs of q0
    q[:500] = R.quat_normalize(q[:500])
    q[7] = np.nan
    q[8, 2] = np.inf
    np.testing.assert_array_equal(A.dcm_from_quat(q), R.dcm_from_quat(q))
    p = rng.normal(size=q.shape)
    np.testing.assert_array_equal(A.quat_multiply(p, q), R.quat_multiply(p, q))
    rv = rng.normal(size=(3000, 3)) * 10 ** rng.uniform(-9, 0.7, size=(3000, 1))  # across the Taylor branch
    rv[0] = 0.0
    rv[1] = [1e-4, 0.0, 0.0]
    rv[2] = np.nan
    np.testing.assert_array_equal(A.quat_from_rotvec(rv), R.quat_from_rotvec(rv))
    for c, py in zip(A.angles_from_quat(q), R.angles_from_quat(q)):
        _wrapped_close(c, py, ANGLE_ATOL)
    # shapes as the reference's: a single quaternion gives 0-d angles, (2, 5, 4) gives (2, 5)
    inc, _, _ = A.angles_from_quat(q[0])
    assert np.shape(inc) == () and A.dcm_from_quat(q[:10].reshape(2, 5, 4)).shape == (2, 5, 3, 3)
    with pytest.raises(ValueError, match="q"):
        A.angles_from_quat(q[:, :3])
    with pytest.raises(ValueError, match="q"):
        A.quat_multiply(p[:10], q[:9])


@needs_core
def test_wrap_2pi_edges():
    a = np.array([0.0, -0.0, -1e-17, 2 * np.pi, -2 * np.pi, 4 * np.pi + 1e-9, -1e-300, 1e300, np.nan,
                  np.inf, -np.inf, np.nextafter(2 * np.pi, 0), 7.0, -7.0])
    with np.errstate(invalid="ignore"):
        ref = F.wrap_2pi(a)
    c = A.wrap_2pi(a)
    np.testing.assert_array_equal(c, ref)
    assert np.all(c[np.isfinite(c)] < 2 * np.pi)


@needs_core
def test_survey_angles_and_toolface_offset():
    rng = np.random.default_rng(2)
    n = 4000
    g = rng.normal(size=(n, 3)) * 9.8
    b = rng.normal(size=(n, 3)) * 48.0
    g[0] = 0.0                       # no gravity: 0/0 dip
    b[1] = 0.0                       # no field
    b[2] = 3.0 * g[2]                # parallel: G·B/(|G||B|) rounds to 1 (the clip)
    b[3] = -2.0 * g[3]               # antiparallel
    g[4, 1] = np.nan
    b[5, 2] = np.inf
    g[6] = [0.0, 0.0, 9.8]           # vertical: GTF atan2(-0, -0)
    with np.errstate(invalid="ignore", divide="ignore"):
        ref = F.survey_angles(g, b)
    c = A.survey_angles(g, b)
    assert set(c) == set(ref)
    for k in ref:
        if k in ("gtotal", "btotal"):
            np.testing.assert_array_equal(c[k], ref[k])
        else:
            _wrapped_close(c[k], ref[k], ANGLE_ATOL)
    inc, azi = rng.uniform(0, np.pi, n), rng.uniform(0, 2 * np.pi, n)
    dip = np.radians(DIP)
    # near the axis-along-field singularity (A = 0, I = 90° − θ), but not on it: there the
    # offset is 0/0 and the last bit of tan(θ) decides between 0 and π
    inc[:100] = np.pi / 2 - dip + 1e-6 * rng.normal(size=100)
    azi[:100] = 1e-6 * rng.normal(size=100)
    _wrapped_close(A.toolface_offset(inc, azi, dip), F.toolface_offset(inc, azi, dip), 1e-9)
    dips = rng.uniform(-1.4, 1.4, n)
    _wrapped_close(A.toolface_offset(inc, azi, dips), F.toolface_offset(inc, azi, dips), ANGLE_ATOL)
    # at I = 0 the offset is −A (docs/conventions.md)
    _wrapped_close(A.toolface_offset(np.zeros(n), azi, dip), F.wrap_2pi(-azi), ANGLE_ATOL)


# ------------------------------------------------------------------ σ of the angles
@needs_core
def test_ut_threshold_and_constants_are_the_reference_ones():
    assert A.UT_MIN_TRACE_RAD2 == UT_MIN_TRACE_RAD2
    assert A.ANGLE_SIGMAS_EPS == 1e-6  # kept for the callers, unused
    assert A.ANGLE_SIN_MIN == kf1_mod._SIN_MIN
    assert A.CHOL_JITTER == kf1_mod._CHOL_JITTER
    assert A.VERTICAL_SIGMAS == tf_mod.VERTICAL_SIGMAS
    assert A.G_STANDARD == G_STANDARD


KINDS = ["wide", "rank1", "rank2", "zero", "isotropic", "heading_only"]


@needs_core
@pytest.mark.parametrize("kind", KINDS)
def test_angle_sigmas_equal_the_reference(kind):
    rng = np.random.default_rng(KINDS.index(kind) + 20)
    n = 300
    worst = 0.0
    for geometry, q in _quats(rng, n).items():
        p = _covs(rng, n, kind)
        q = q.copy()
        q[5] = np.nan  # a row before the alignment
        fold = kind == "rank1" and geometry in ("vertical", "near_vertical", "upside_down")
        # with the floor isotropic and heading_only P have a repeated eigenvalue
        for tilt, heading in ((0.0, 0.0), (3.06e-4, 0.0), (0.0, 1.745e-3), (3.06e-4, 1.745e-3)):
            sp = angle_sigmas(q, p, M_N, tilt_floor_rad=tilt, heading_floor_rad=heading)
            sc = A.angle_sigmas(q, p, M_N, tilt_floor_rad=tilt, heading_floor_rad=heading)
            # a heading floor alone (P = 0 but for it, rank 1 about the vertical) leaves inclination
            # a σ of rounding, 1e-17 of it: the builds' sums differ there by 5e-14 rad
            worst = max(worst, _assert_sigmas(sc, sp, SIG_RTOL_FOLD if fold else SIG_RTOL,
                                              SIG_ATOL + 1e-10 * heading))
            assert np.isnan(sc[5]).all() and np.isfinite(sc[np.arange(n) != 5]).all()
    if kind == "wide":  # both branches are exercised
        tr = np.einsum("nii->n", p)
        assert (tr > UT_MIN_TRACE_RAD2).any() and (tr < UT_MIN_TRACE_RAD2).any()


@needs_core
def test_angle_sigmas_ignore_the_eps_and_reject_bad_shapes():
    rng = np.random.default_rng(4)
    q = R.quat_normalize(rng.normal(size=(50, 4)))
    p = _covs(rng, 50, "wide")
    ref = angle_sigmas(q, p, M_N, tilt_floor_rad=1e-3)
    for eps in (1e-5, 1e-7):
        np.testing.assert_array_equal(angle_sigmas(q, p, M_N, eps=eps, tilt_floor_rad=1e-3), ref)
        np.testing.assert_array_equal(A.angle_sigmas(q, p, M_N, eps=eps, tilt_floor_rad=1e-3),
                                      A.angle_sigmas(q, p, M_N, tilt_floor_rad=1e-3))
    _assert_sigmas(A.angle_sigmas(q, p, M_N, tilt_floor_rad=1e-3), ref)
    assert A.angle_sigmas(q[:0], p[:0], M_N).shape == (0, 4)
    with pytest.raises(ValueError, match="angle_sigmas"):
        A.angle_sigmas(q, p[:-1], M_N)
    with pytest.raises(ValueError, match="p_att"):
        A.angle_sigmas(q, p[:, :2], M_N)
    with pytest.raises(ValueError, match="angle_sigmas"):
        A.angle_sigmas(q, p, np.ones((2, 3)))


@needs_core
def test_degenerate_covariances(monkeypatch):
    """A repeated eigenvalue (s I, and s I or a heading-only P with the floor about the two
    axes normal to gravity), a P within 1e-18 of isotropic, and covariances that are not
    positive semidefinite (the eigen fallback, which then also runs in the C core), NaN and Inf:
    C and reference agree, and the reference never asks an eigen solver for a positive definite
    P."""
    rng = np.random.default_rng(5)
    n = 300
    qs = _quats(rng, n)
    cases = [(_covs(rng, n, "isotropic"), 3.06e-4),
             (_covs(rng, n, "heading_only"), 3.06e-4),
             (10 ** rng.uniform(-2, 0, size=(n, 1, 1)) * (np.eye(3)[None] + 1e-18 * rng.normal(size=(n, 3, 3))), 0.0)]
    c_results = [[A.angle_sigmas(q, p, M_N, tilt_floor_rad=t) for q in qs.values()] for p, t in cases]

    def no_eigh(*a, **k):
        raise AssertionError("eigh asked for a positive definite P")

    with monkeypatch.context() as mp:
        mp.setattr(np.linalg, "eigh", no_eigh)
        for (p, t), cs in zip(cases, c_results):
            for q, sc in zip(qs.values(), cs):
                _assert_sigmas(sc, angle_sigmas(q, p, M_N, tilt_floor_rad=t))
    # not positive semidefinite: a negative eigenvalue of a tenth (garbage in: the eigen
    # square root with it taken as zero, distinct eigenvalues so the basis is the same up to
    # sign), and non-finite rows
    q = qs["random"][:40]
    v = R.dcm_from_quat(R.quat_normalize(rng.normal(size=(40, 4))))
    w = np.radians(rng.uniform(5.0, 20.0, size=(40, 3))) ** 2 * np.array([-0.1, 1.0, 2.0])
    p = np.einsum("nij,nj,nkj->nik", v, w, v)
    p[3, 1, 1] = np.nan
    p[4, 2, 2] = np.inf
    _assert_sigmas(A.angle_sigmas(q, p, M_N), angle_sigmas(q, p, M_N))
    assert np.isnan(angle_sigmas(q, p, M_N)[3]).all()


@needs_core
def test_chol3_is_the_cholesky_factor():
    rng = np.random.default_rng(9)
    n = 2000
    a = _covs(rng, n, "wide") + 1e-12 * np.eye(3)[None]
    l, ok = A.chol3(a)
    assert ok.all() and l.dtype == float and ok.dtype == bool
    scale = np.abs(a).max(axis=(1, 2))[:, None, None]
    assert np.all(np.abs(l @ np.swapaxes(l, 1, 2) - a) <= 1e-15 * scale)
    # LAPACK's factor to rounding times the condition (the last pivot of an ill-conditioned P)
    cond = np.linalg.cond(a)[:, None, None]
    assert np.all(np.abs(l - np.linalg.cholesky(a)) <= 1e-15 * np.sqrt(scale) * cond)
    np.testing.assert_array_equal(np.triu(l, 1), 0.0)
    bad = np.stack([np.diag([1.0, -1.0, 1.0]), np.zeros((3, 3)), np.full((3, 3), np.nan), np.eye(3)])
    l, ok = A.chol3(bad)
    np.testing.assert_array_equal(ok, [False, False, False, True])
    assert np.isnan(l[:3]).all() and np.array_equal(l[3], np.eye(3))


@needs_core
def test_eigh3_is_an_eigen_decomposition():
    rng = np.random.default_rng(6)
    n = 2000
    a = rng.normal(size=(n, 3, 3)) * 10 ** rng.uniform(-8, 2, size=(n, 1, 1))
    a = 0.5 * (a + np.swapaxes(a, 1, 2))
    a[:200] = _covs(rng, 200, "rank1")
    a[200:300] = np.diag([3.0, 1.0, 2.0])
    w, v = A.eigh3(a)
    wp, vp = np.linalg.eigh(a)
    scale = np.abs(wp).max(axis=1, keepdims=True)
    assert np.all(np.abs(w - wp) <= 1e-14 * scale)
    assert np.all(np.diff(w, axis=1) >= 0)  # ascending as LAPACK's
    np.testing.assert_allclose(np.einsum("nij,nkj->nik", v, v), np.broadcast_to(np.eye(3), a.shape), atol=1e-14)
    back = np.einsum("nij,nj,nkj->nik", v, w, v)
    assert np.all(np.abs(back - a) <= 1e-14 * scale[:, :, None])
    # separated eigenvalues: the same vectors up to sign
    gap = np.diff(wp, axis=1).min(axis=1) / scale[:, 0]
    sep = gap > 1e-6
    dots = np.abs(np.einsum("nij,nij->nj", v[sep], vp[sep]))
    np.testing.assert_allclose(dots, 1.0, atol=1e-9)
    # a diagonal matrix is kept as it is (no rotation), NaN and Inf give NaN (and return)
    np.testing.assert_array_equal(np.abs(v[200]), np.eye(3)[:, [1, 2, 0]])
    bad = np.eye(3)[None].repeat(3, axis=0)
    bad[0, 0, 1] = np.nan
    bad[1, 2, 2] = np.inf
    w, v = A.eigh3(bad)
    assert np.isnan(w[:2]).all() and np.isnan(v[:2]).all() and np.array_equal(w[2], [1.0, 1.0, 1.0])


# ------------------------------------------------------------------ a pipeline run
BASE = {
    "name": "core-angles",
    "sample_rate_hz": 100.0,
    "seed": 11,
    "field": {"total_ut": 48.3, "dip_deg": DIP, "declination_deg": DEC, "latitude_deg": 52.0},
    "initial": {"inclination_deg": 0.3, "azimuth_deg": 340.0, "toolface_deg": 25.0},
    "sensors": {"accel": {"noise_ms2": 0.02},
                "mag": {"noise_ut": 0.2, "axial_ut": 1.5},
                "gyro": {"noise_dps": 0.05, "bias_dps": [0.1, -0.1, 0.2]}},
    "segment": [
        {"duration_s": 2.5, "static": True},  # near vertical
        {"duration_s": 3.0, "rpm": 60.0, "rpm_ramp_s": 1.0, "wobble_deg": 0.6, "inclination_deg": 35.0,
         "azimuth_deg": 15.0, "vibration_g": [3.0, 3.0, 0.5]},
        {"duration_s": 3.0, "rpm": 80.0, "ramp_s": 1.0, "inclination_deg": 90.0 - DIP, "azimuth_deg": DEC},  # along the field
        {"duration_s": 3.0, "rpm": 110.0, "stick_slip": 0.5, "ramp_s": 2.0, "inclination_deg": 96.0,
         "azimuth_deg": 215.0, "wobble_deg": 1.2, "vibration_g": [1.0, 1.0, 0.3], "shock_rate_hz": 2.0,
         "shock_g": 8.0},
        {"duration_s": 1.5, "static": True, "rpm_ramp_s": 0.5},
    ],
}


@pytest.fixture(scope="module")
def stream():
    s, _ = simulate(scenario_from_dict(copy.deepcopy(BASE), "<core-angles>"))
    return s


@pytest.fixture(scope="module")
def pipeline_run(stream):
    """PaperPipeline.batch on the stream, with the inputs and outputs of its angle_sigmas and
    dynamic_toolface calls recorded."""
    from nearbit.fusion import pipeline as pl

    cap = {}
    mp = pytest.MonkeyPatch()

    def sig(q, p, m_n, **kw):
        out = angle_sigmas(q, p, m_n, **kw)
        cap["sig"] = (q.copy(), p.copy(), np.array(m_n), kw, out)
        return out

    def tf(*args, **kw):
        out = tf_mod.dynamic_toolface(*args, **kw)
        cap["tf"] = (args, kw, out)
        return out

    mp.setattr(pl, "angle_sigmas", sig)
    mp.setattr(pl, "dynamic_toolface", tf)
    mp.setenv("NEARBIT_PURE_PYTHON", "1")  # the Python stages, whose calls are recorded
    try:
        pipe = pl.PaperPipeline(stream.reference)
        pipe.batch(stream)
    finally:
        mp.undo()
    return pipe, cap


@needs_core
def test_pipeline_run_sigmas_and_kf1_angles(pipeline_run):
    pipe, cap = pipeline_run
    q, p, m_n, kw, sp = cap["sig"]
    have = np.isfinite(q[:, 0])
    assert have.sum() > 500 and (~have).sum() > 0 and kw["tilt_floor_rad"] > 0
    tr = np.einsum("nii->n", p[have])
    assert (tr > UT_MIN_TRACE_RAD2).any()  # the sigma points are exercised
    sc = A.angle_sigmas(q, p, m_n, **kw)
    _assert_sigmas(sc, sp)
    d, sp = np.nan_to_num(np.abs(sc - sp)), np.nan_to_num(sp)
    assert np.all(d <= 1e-13 * sp + 1e-14), (d / sp).max()  # measured 3.8e-15 rad at most (at σ 0.3°)
    # KF1's angles and MTF as _finish takes them
    inc, azi, gtf, mtf = A.attitude_angles(q, m_n)
    for c, py in zip((inc, azi, gtf), R.angles_from_quat(q)):
        _wrapped_close(c, py, ANGLE_ATOL)
    hm = np.einsum("nji,j->ni", R.dcm_from_quat(q), m_n)
    _wrapped_close(mtf, np.mod(np.arctan2(hm[:, 0], hm[:, 1]), 2 * np.pi), ANGLE_ATOL)
    assert np.all(mtf[have] < 2 * np.pi)
    with pytest.raises(ValueError, match="field_ned_ut"):
        A.attitude_angles(q, m_n[:2])


@needs_core
def test_pipeline_run_toolface(pipeline_run, stream):
    pipe, cap = pipeline_run
    (inc, azi_mag, mtf, dip, fallback, settings), kw, (g, vertical, along) = cap["tf"]
    t = A.DynamicToolface(stream.reference.dip_deg, settings.vertical_inc_deg, settings.along_field_deg)
    assert t.dip == dip
    gc, vc, ac = t.batch(inc, azi_mag, mtf, fallback, inc_sigma=kw["inc_sigma"])
    np.testing.assert_array_equal(vc, vertical)
    np.testing.assert_array_equal(ac, along)
    assert vertical.any() and (~vertical).any() and along.any() and (~along & ~vertical).any()
    _wrapped_close(gc, g, ANGLE_ATOL)


# ------------------------------------------------------------------ M7
def _toolface_inputs(rng, n):
    inc = rng.uniform(0, np.pi, n)
    azi = rng.uniform(0, 2 * np.pi, n)
    mtf = rng.uniform(0, 2 * np.pi, n)
    fb = rng.uniform(0, 2 * np.pi, n)
    sig = 10 ** rng.uniform(-5, -1, n)
    dip = np.radians(DIP)
    inc[:200] = np.radians(rng.uniform(0, 1.5, 200))     # around vertical_inc_deg
    sig[200:300] = inc[200:300] / 4 * rng.uniform(0.9, 1.1, 100)  # around 4σ
    inc[300:400] = np.pi / 2 - dip + np.radians(rng.uniform(-4, 4, 100))  # around the along-field cone
    azi[300:400] = np.radians(rng.uniform(-4, 4, 100)) % (2 * np.pi)
    inc[400:420] = np.pi / 2 + dip + np.radians(rng.uniform(-2, 2, 20))  # antiparallel
    azi[400:420] = np.pi + np.radians(rng.uniform(-2, 2, 20))
    inc[420] = np.nan
    azi[421] = np.nan
    mtf[422] = np.nan
    fb[423] = np.nan
    sig[424:430] = np.nan
    inc[430] = 0.0
    return inc, azi, mtf, fb, sig


@needs_core
@pytest.mark.parametrize("settings", [tf_mod.ToolfaceSettings(), tf_mod.ToolfaceSettings(0.5, 8.0)],
                         ids=["default", "wide_cone"])
def test_dynamic_toolface_equals_the_reference(settings):
    rng = np.random.default_rng(7)
    inc, azi, mtf, fb, sig = _toolface_inputs(rng, 2000)
    ref = tf_mod.DynamicToolface(DIP, settings)
    t = A.DynamicToolface(DIP, vertical_inc_deg=settings.vertical_inc_deg, along_field_deg=settings.along_field_deg)
    assert t.dip == ref.dip and t.vertical_inc_deg == settings.vertical_inc_deg
    for s in (sig, None):
        with np.errstate(invalid="ignore"):
            gp, vp, ap = ref.batch(inc, azi, mtf, fb, inc_sigma=s)
        gc, vc, ac = t.batch(inc, azi, mtf, fb, inc_sigma=s)
        assert vc.dtype == bool and ac.dtype == bool
        np.testing.assert_array_equal(vc, vp)
        np.testing.assert_array_equal(ac, ap)
        assert vp.sum() > 50 and ap.sum() > 20 and (~vp & ~ap).sum() > 1000
        _wrapped_close(gc, gp, ANGLE_ATOL)
        # update() is batch() row by row, as the Python update() is
        for k in list(range(0, 440)) + list(range(1990, 2000)):
            sk = None if s is None else s[k]
            with np.errstate(invalid="ignore"):
                p1 = ref.update(inc[k], azi[k], mtf[k], fb[k], sk)
            c1 = t.update(inc[k], azi[k], mtf[k], fb[k], sk)
            assert (np.isnan(c1) and np.isnan(gc[k])) or c1 == gc[k]
            _wrapped_close([c1], [p1], ANGLE_ATOL)
    # a scalar broadcast; chunks == one batch
    g1, _, _ = t.batch(inc, azi, mtf, 1.25, inc_sigma=1e-3)
    with np.errstate(invalid="ignore"):
        g2, _, _ = ref.batch(inc, azi, mtf, np.full(2000, 1.25), inc_sigma=np.full(2000, 1e-3))
    _wrapped_close(g1, g2, ANGLE_ATOL)
    parts = [t.batch(inc[sl], azi[sl], mtf[sl], fb[sl], sig[sl]) for sl in (slice(0, 777), slice(777, None))]
    one = t.batch(inc, azi, mtf, fb, sig)
    for i in range(3):
        np.testing.assert_array_equal(np.concatenate([p[i] for p in parts]), one[i])


@needs_core
def test_near_vertical_and_along_field_functions():
    rng = np.random.default_rng(8)
    inc, azi, _, _, sig = _toolface_inputs(rng, 2000)
    with np.errstate(invalid="ignore"):
        for s in (sig, None, 2e-3):
            np.testing.assert_array_equal(A.near_vertical(inc, s, 1.0), tf_mod.near_vertical(inc, s, 1.0))
        for d in (np.radians(DIP), rng.uniform(-1.5, 1.5, 2000)):
            np.testing.assert_array_equal(A.along_field(inc, azi, d, 3.0), tf_mod.along_field(inc, azi, d, 3.0))
    with pytest.raises(ValueError, match="inc_sigma"):
        A.near_vertical(inc, sig[:5], 1.0)


@needs_core
def test_toolface_state_round_trip():
    rng = np.random.default_rng(9)
    inc, azi, mtf, fb, sig = _toolface_inputs(rng, 500)
    a = A.DynamicToolface(DIP, vertical_inc_deg=0.7, along_field_deg=5.0)
    b = A.DynamicToolface(-20.0)
    assert len(a.state()) == A.DynamicToolface.sizeof_state() == a.sizeof_state()
    b.restore(a.state())
    assert b.state() == a.state() and b.dip == a.dip and b.along_field_deg == 5.0
    for x, y in zip(a.batch(inc, azi, mtf, fb, sig), b.batch(inc, azi, mtf, fb, sig)):
        np.testing.assert_array_equal(x, y)
    with pytest.raises(ValueError, match="bytes"):
        b.restore(a.state()[:-1])
    with pytest.raises(TypeError):
        A.DynamicToolface()


# ------------------------------------------------------------------ the direct method
DIRECT = {
    **{k: v for k, v in BASE.items() if k not in ("sensors", "segment")},
    "sensors": {"accel": {"noise_ms2": 0.004}, "mag": {"noise_ut": 0.05}, "gyro": {"noise_dps": 0.05}},
    "segment": [
        {"duration_s": 2.0, "static": True},  # near vertical, at rest: QC passes on quiet rows
        {"duration_s": 2.0, "rpm": 30.0, "rpm_ramp_s": 0.5, "ramp_s": 1.5, "inclination_deg": 90.0 - DIP,
         "azimuth_deg": DEC},  # turning, then along the field
        {"duration_s": 1.5, "static": True, "rpm_ramp_s": 0.5},  # at rest along the field
        {"duration_s": 2.0, "rpm": 90.0, "ramp_s": 1.5, "inclination_deg": 70.0, "azimuth_deg": 200.0,
         "vibration_g": [0.5, 0.5, 0.2]},
        {"duration_s": 1.5, "static": True, "rpm_ramp_s": 0.5},
    ],
}

REASONS = {"near_vertical": 1, "along_field": 2, "not_at_rest": 4, "qc_fail": 8}


@pytest.fixture(scope="module")
def direct_stream():
    s, _ = simulate(scenario_from_dict(copy.deepcopy(DIRECT), "<core-angles-direct>"))
    n = len(s)
    s.acc[100:103] = np.nan
    s.flags[100:103] |= FLAG_NAN
    s.mag[500] = np.nan
    s.flags[500] |= FLAG_NAN
    s.flags[650:655] |= FLAG_SATURATED
    s.gyr[300, 1] = np.nan  # a NaN gyro alone: not shown at rest
    s.gyr[120] = [0.0, REST_RATE_RAD_S, 0.0]  # exactly the limit: not at rest
    assert n > 800
    return s


@needs_core
def test_process_direct_rows_equal_the_reference(direct_stream):
    s = direct_stream
    ref = s.reference
    res = process_direct(s, ref)
    ds = A.DirectSurvey(ref.declination_deg, gravity=ref.gravity, total_ut=ref.total_ut, dip_deg=ref.dip_deg)
    unusable = (s.flags & (FLAG_NAN | FLAG_SATURATED)) != 0
    inc, azi, gtf, mtf, why = ds.batch_rows(s.acc, s.mag, s.gyr, unusable)
    assert why.dtype == np.uint8
    for c, py in ((inc, res.inc), (azi, res.azi), (gtf, res.gtf), (mtf, res.mtf)):
        _wrapped_close(np.degrees(c), py, 1e-9)
    # the reasons: the bits against the status words
    seen = 0
    for k in range(len(s)):
        words = set(res.status[k].split("+"))
        bits = sum(v for w, v in REASONS.items() if w in words)
        if unusable[k]:
            assert why[k] == A.UNUSABLE
        else:
            assert why[k] == bits, (k, res.status[k], why[k])
        seen |= int(why[k])
    assert seen == 31  # every reason occurs
    assert np.sum(why == 0) > 20  # and rows that pass every check
    # update_row() == batch_rows()
    for k in list(range(95, 130)) + [300, 500, 652] + list(range(len(s) - 5, len(s))):
        r = ds.update_row(s.acc[k], s.mag[k], s.gyr[k], bool(unusable[k]))
        np.testing.assert_array_equal(np.array(r[:4]), np.array([inc[k], azi[k], gtf[k], mtf[k]]))
        assert r[4] == why[k]
    # without flags no row is unusable (NaN readings then give NaN angles and fail QC)
    _, _, _, _, why2 = ds.batch_rows(s.acc, s.mag, s.gyr)
    assert not np.any(why2 & A.UNUSABLE) and np.all(why2[100:103] & A.QC_FAIL)
    # chunks == one batch
    parts = [ds.batch_rows(s.acc[sl], s.mag[sl], s.gyr[sl], unusable[sl]) for sl in (slice(0, 333), slice(333, None))]
    for i in range(5):
        np.testing.assert_array_equal(np.concatenate([p[i] for p in parts]), (inc, azi, gtf, mtf, why)[i])


@needs_core
def test_direct_survey_angles_equal_the_reference(direct_stream):
    s = direct_stream
    for dec in (0.0, -6.5, 359.0):
        py = DirectSurvey(dec)
        ds = A.DirectSurvey(dec)
        assert ds.declination == py.declination
        with np.errstate(invalid="ignore"):
            ref = py.batch(s.acc, s.mag)
        c = ds.batch(s.acc, s.mag)
        for x, y in zip(c, ref):
            _wrapped_close(x, y, ANGLE_ATOL)
        for k in (0, 101, 500, 700):
            with np.errstate(invalid="ignore"):
                p1 = py.update(s.acc[k], s.mag[k])
            c1 = ds.update(s.acc[k], s.mag[k])
            _wrapped_close(c1, p1, ANGLE_ATOL)
            np.testing.assert_array_equal(np.array(c1), np.array([x[k] for x in c]))
    with pytest.raises(ValueError, match="mag"):
        ds.batch(s.acc, s.mag[:-1])
    with pytest.raises(ValueError, match="acc"):
        ds.update([1.0, 2.0], [1.0, 2.0, 3.0])


@needs_core
def test_direct_settings_and_state_round_trip(direct_stream):
    s = direct_stream
    ref = s.reference
    loose = A.DirectSurvey(ref.declination_deg, gravity=ref.gravity, total_ut=ref.total_ut, dip_deg=ref.dip_deg,
                           gravity_mg=5000.0, total_field_nt=5000.0, qc_dip_deg=180.0, rest_rate_rad_s=100.0,
                           vertical_inc_deg=0.0, along_field_deg=0.0)
    strict = A.DirectSurvey()
    assert np.isnan(strict.total_ut) and strict.gravity == G_STANDARD
    unusable = (s.flags & (FLAG_NAN | FLAG_SATURATED)) != 0
    out = loose.batch_rows(s.acc, s.mag, s.gyr, unusable)
    ok = ~unusable & np.isfinite(s.gyr).all(axis=1)
    assert np.all(out[4][ok] == 0)  # nothing fails with limits that wide
    assert len(loose.state()) == A.DirectSurvey.sizeof_state()
    strict.restore(loose.state())
    for x, y in zip(strict.batch_rows(s.acc, s.mag, s.gyr, unusable), out):
        np.testing.assert_array_equal(x, y)
    with pytest.raises(ValueError, match="bytes"):
        strict.restore(b"\0" * 3)
    with pytest.raises(ValueError, match="unusable"):
        loose.batch_rows(s.acc, s.mag, s.gyr, unusable[:-1])


@needs_core
def test_footprint_is_small():
    # settings, the reference and the precomputed trigonometry, no more (double build)
    assert A.DynamicToolface.sizeof_state() == 8 * 8
    assert A.DirectSurvey.sizeof_state() == 14 * 8


def test_settings_defaults_match_the_c_header():
    text = (CORE_DIR / "nb_angles.h").read_text()

    def initialiser(name):
        init = text.split(f"#define {name}", 1)[1].split("\n", 1)[0]
        return [float(x.strip().replace("NB_R(", "").rstrip(")")) for x in init.strip().strip("{}").split(",")]

    from dataclasses import fields

    from nearbit.survey.qc import QCTolerances

    d = tf_mod.ToolfaceSettings()
    assert initialiser("NB_TOOLFACE_SETTINGS_DEFAULT") == [getattr(d, f.name) for f in fields(d)]
    t = QCTolerances()
    assert initialiser("NB_DIRECT_SETTINGS_DEFAULT") == [d.vertical_inc_deg, d.along_field_deg, t.gravity_mg,
                                                         t.total_field_nt, t.dip_deg, REST_RATE_RAD_S]


# ------------------------------------------------------------------ the core as plain C

DRIVER = r"""
#include <stdio.h>
#include "nb_angles.h"
/* stdin: rows of q[4] P[9] m_n[3] tilt_floor heading_floor; stdout per row: inc azi gtf mtf sig[4] */
int main(void) {
    double v[18];
    nb_real q[4], P[9], m[3], a[4], s[4];
    int i;
    for (;;) {
        for (i = 0; i < 18; ++i)
            if (scanf("%lf", &v[i]) != 1) return 0;
        for (i = 0; i < 4; ++i) q[i] = (nb_real)v[i];
        for (i = 0; i < 9; ++i) P[i] = (nb_real)v[4 + i];
        for (i = 0; i < 3; ++i) m[i] = (nb_real)v[13 + i];
        nb_attitude_angles(q, m, a);
        nb_angle_sigmas(q, P, m, NB_ANGLE_SIGMAS_EPS, (nb_real)v[16], (nb_real)v[17], s);
        for (i = 0; i < 4; ++i) printf("%.17g ", (double)a[i]);
        for (i = 0; i < 4; ++i) printf("%.17g ", (double)s[i]);
        printf("\n");
    }
}
"""


def _gcc(*args, cwd):
    r = subprocess.run([GCC, *map(str, args)], capture_output=True, text=True, cwd=cwd)
    assert r.returncode == 0, r.stdout + r.stderr
    return r


@needs_gcc
@pytest.mark.parametrize("single", [False, True], ids=["double", "single"])
def test_core_compiles_strict_without_heap(tmp_path, single):
    obj = tmp_path / "nb_angles.o"
    _gcc(*STRICT, *(SINGLE if single else []), "-c", CORE_DIR / "nb_angles.c", "-o", obj, cwd=tmp_path)
    nm = shutil.which("nm")
    if nm is None:
        pytest.skip("no nm to list the object's symbols")
    lines = subprocess.run([nm, str(obj)], capture_output=True, text=True).stdout.splitlines()
    undefined = {ln.split()[-1] for ln in lines if ln.split()[-2:-1] == ["U"]}
    f = "f" if single else ""
    assert undefined <= {x + f for x in ("sqrt", "sin", "cos", "tan", "atan2", "asin", "hypot", "fmod")} | {
        "__stack_chk_fail"}, undefined
    # no writable static data: no .data/.bss symbols (d, b)
    assert not [ln for ln in lines if ln.split()[-2:-1] in (["d"], ["D"], ["b"], ["B"])], lines


@needs_gcc
@needs_core
def test_plain_c_single_and_double_builds(tmp_path):
    """The core driven from a C program (as firmware would): the double build gives the
    binding's numbers exactly; the single build (float) the reference's angles to 1e-5 rad and
    its σ to 3e-5 (5e-6 on 99 % of the rows; measured 2.6e-6 and 9e-7: with the Jacobian in
    closed form there is no step to choose; with forward differences of a step of 3e-4 the
    single build's σ were 1.5 % and 0.2 % off)."""
    src = tmp_path / "driver.c"
    src.write_text(DRIVER)
    rng = np.random.default_rng(10)
    n = 600
    q = R.quat_from_angles(np.radians(rng.uniform(5, 175, n)), rng.uniform(0, 2 * np.pi, n),
                           rng.uniform(0, 2 * np.pi, n))
    L = rng.normal(size=(n, 3, 3)) * np.radians(10 ** rng.uniform(-1.5, 1.3, size=(n, 1, 1)))
    p = L @ np.swapaxes(L, 1, 2)
    tilt, heading = 3.06e-4, 1.745e-3
    text = "\n".join(" ".join(repr(float(x)) for x in (*q[k], *p[k].ravel(), *M_N, tilt, heading))
                     for k in range(n)) + "\n"
    out = {}
    for name, extra in (("double", []), ("single", ["-DNB_SINGLE"])):
        exe = tmp_path / f"driver_{name}"
        _gcc("-std=c99", "-O2", "-ffp-contract=off", *extra, "-I", CORE_DIR, src, CORE_DIR / "nb_angles.c", "-o", exe,
             "-lm", cwd=tmp_path)
        r = subprocess.run([str(exe)], input=text, capture_output=True, text=True)
        assert r.returncode == 0, r.stderr
        out[name] = np.array([[float(x) for x in line.split()] for line in r.stdout.splitlines()])
    d = out["double"]
    np.testing.assert_array_equal(d[:, 4:], A.angle_sigmas(q, p, M_N, tilt_floor_rad=tilt, heading_floor_rad=heading))
    np.testing.assert_array_equal(d[:, :4], np.stack(A.attitude_angles(q, M_N), axis=-1))
    s = out["single"]
    _wrapped_close(s[:, :4], d[:, :4], 1e-5)
    sp = angle_sigmas(q, p, M_N, tilt_floor_rad=tilt, heading_floor_rad=heading)
    rel = np.abs(s[:, 4:] - sp) / sp
    assert rel.max() < 3e-5 and np.percentile(rel, 99) < 5e-6, (rel.max(), np.percentile(rel, 99))

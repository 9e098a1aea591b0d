"""The compiled KF1 core (nearbit/_core: nb_kf1.c + the _kf1 binding) against the Python
reference (AttitudeEKF with NEARBIT_PURE_PYTHON set), on shared simulated streams.

The two are the same recursion in a different order of floating-point operations (numpy's
BLAS/LAPACK against plain loops), so they agree to rounding: 1e-9 rad on the quaternions,
1e-9 relative on the covariances and the vibration estimate, identical status strings. Within
one implementation the results are exact: two chunks == one batch, update() == batch(), and
update() and batch() mixed on one object == one batch.

Skipped when the extension was not built (no compiler at install time); the standalone C99
checks need a C compiler on PATH.
"""
from __future__ import annotations

import copy
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

import nearbit
from nearbit.fusion import kf1 as kf1_mod
from nearbit.fusion.kf1 import HAVE_CORE, AttitudeEKF, AttitudeFilterSettings
from nearbit.conventions.rotations import dcm_from_quat
from nearbit.fusion.kf1 import angles_from_quat
from nearbit.sim import scenario_from_dict, simulate

needs_core = pytest.mark.skipif(not HAVE_CORE, reason="the compiled KF1 core (nearbit._core._kf1) is not built")
CORE_DIR = Path(nearbit.__file__).resolve().parent / "_core"

Q_ATOL = 1e-9  # rad (a quaternion component is half the angle)
P_RTOL = 1e-9  # relative to the largest element of the row's attitude block
VIB_RTOL = 1e-9

BASE = {
    "name": "core-xcheck",
    "sample_rate_hz": 100.0,
    "seed": 11,
    "field": {"total_ut": 48.3, "dip_deg": 63.5, "declination_deg": 7.25, "latitude_deg": 52.0},
    "initial": {"inclination_deg": 12.0, "azimuth_deg": 340.0, "toolface_deg": 25.0},
    "sensors": {"accel": {"noise_ms2": 0.02},
                "mag": {"noise_ut": 0.2, "axial_ut": 1.5},
                "gyro": {"noise_dps": 0.05, "bias_dps": [0.1, -0.1, 0.2]}},
    "segment": [
        {"duration_s": 3.0, "rpm": 60.0, "rpm_ramp_s": 1.0, "wobble_deg": 0.6,
         "inclination_deg": 35.0, "azimuth_deg": 15.0, "vibration_g": [0.5, 0.5, 0.2]},
        {"duration_s": 3.0, "rpm": 110.0, "stick_slip": 0.5, "ramp_s": 2.0, "inclination_deg": 96.0,
         "azimuth_deg": 215.0, "wobble_deg": 1.2, "vibration_g": [1.0, 1.0, 0.3],
         "shock_rate_hz": 2.0, "shock_g": 8.0},
        {"duration_s": 1.5, "static": True, "rpm_ramp_s": 0.5},
    ],
}


def _stream(overrides=None):
    d = copy.deepcopy(BASE)
    d.update(overrides or {})
    stream, _ = simulate(scenario_from_dict(d, "<core-xcheck>"))
    return stream


@pytest.fixture(scope="module")
def stream():
    return _stream()


def _case(stream, kind):
    """Inputs of AttitudeEKF.batch for a named case (arrays copied, the stream untouched)."""
    n = len(stream)
    t, gyr, acc, mag = stream.time.copy(), stream.gyr.copy(), stream.acc.copy(), stream.mag.copy()
    kw = {}
    if kind == "plain":
        pass
    elif kind == "dirty":
        # NaN rows of each sensor (one during the alignment), a gap, an untrusted start then a
        # reopen, the raw accelerometer given (shocks gated on it)
        acc[120:123] = np.nan
        acc[300:305] = np.nan
        gyr[400:402] = np.nan
        mag[500:510] = np.nan
        acc[640:642] = np.nan
        mag[640:642] = np.nan
        gap = np.zeros(n, bool)
        gap[450] = True
        trusted = np.ones(n, bool)
        trusted[:150] = False
        reopen = np.zeros(n, bool)
        reopen[[100, 600]] = True  # the first before the alignment: a no-op
        raw = acc + np.random.default_rng(3).normal(0.0, 0.05, acc.shape)
        kw = dict(acc_raw=raw, gap=gap, mag_trusted=trusted, reopen=reopen)
    elif kind == "reversed":
        # time running backwards (the smoother's backward pass)
        r = slice(None, None, -1)
        t, gyr, acc, mag = -t[r], -gyr[r], acc[r], mag[r]
        gap = np.zeros(n, bool)
        gap[200] = True
        kw = dict(acc_raw=acc, gap=gap)
    elif kind == "disturbed":
        # a field anomaly fixed in the navigation frame (pulls dip and heading) over rows
        # 300-449 with smooth edges, then a step of the axial magnetisation from row 600
        ref = stream.reference
        d_n = np.array([1.5, -3.0, 2.5])
        w = np.zeros(n)
        k = np.arange(300, 450)
        w[k] = np.sin(np.pi * (k - 300) / 150.0) ** 2
        c = dcm_from_quat(_truth_q(stream))
        mag = mag + w[:, None] * np.einsum("nji,j->ni", c, d_n)
        mag[600:, 2] += 2.0
        kw = dict(acc_raw=acc)
    elif kind == "heading_jump":
        # from row 300 the field the tool sees is turned 25° about the vertical: total field
        # and dip stay the reference, only the innovation tells (a lost heading, or a
        # heading-only anomaly)
        m_n = stream.reference.ned_ut()
        a = np.radians(25.0)
        rz = np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])
        c = dcm_from_quat(_truth_q(stream))
        mag[300:] += np.einsum("nji,j->ni", c[300:], rz @ m_n - m_n)
        kw = dict(acc_raw=acc)
    elif kind == "no_fluxgates":
        # no fluxgate reading for the first 4 s: aligned on gravity alone (no heading), then
        # the heading is acquired once the field has been the reference for mag_return_s
        mag[:400] = np.nan
        kw = dict(acc_raw=acc)
    elif kind == "never_trusted":
        # the fluxgates are never trusted: the alignment gives up waiting after align_wait_s
        kw = dict(mag_trusted=np.zeros(n, bool))
    else:  # pragma: no cover
        raise ValueError(kind)
    return (t, gyr, acc, mag), kw


_TRUTH = {}


def _truth_q(stream):
    """The simulated attitude of the module's stream (the anomaly turns with it)."""
    if id(stream) not in _TRUTH:
        _, truth = simulate(scenario_from_dict(copy.deepcopy(BASE), "<core-xcheck>"))
        _TRUTH[id(stream)] = truth.quaternion
    return _TRUTH[id(stream)]


def _run(stream, settings, args, kw, pure, monkeypatch):
    if pure:
        monkeypatch.setenv("NEARBIT_PURE_PYTHON", "1")
    else:
        monkeypatch.delenv("NEARBIT_PURE_PYTHON", raising=False)
    ref = stream.reference
    ekf = AttitudeEKF(ref.ned_ut(), ref.gravity, settings)
    out = ekf.batch(*args, **kw)
    return out, ekf


def _assert_close(py, c):
    (qp, pp, sp, vp), (qc, pc, sc, vc) = py, c
    assert sc.dtype == object and list(sc) == list(sp)
    np.testing.assert_array_equal(np.isnan(qc), np.isnan(qp))
    np.testing.assert_allclose(qc, qp, rtol=0, atol=Q_ATOL)
    ok = np.isfinite(qp[:, 0])
    scale = np.abs(pp[ok]).reshape(ok.sum(), -1).max(axis=1)[:, None, None]
    assert np.all(np.abs(pc[ok] - pp[ok]) <= P_RTOL * scale)
    np.testing.assert_array_equal(np.isnan(pc), np.isnan(pp))
    np.testing.assert_allclose(vc[ok], vp[ok], rtol=VIB_RTOL, atol=0)
    np.testing.assert_array_equal(np.isnan(vc), np.isnan(vp))


@pytest.mark.parametrize("pure", [True, False], ids=["python", "core"])
def test_noise_of_assisted_reading_ignores_the_raw_reading(stream, pure, monkeypatch):
    """noise_of_assisted_reading: the noise is learnt from the reading given, so the raw
    reading changes nothing (the run equals one without it, exactly), where by default it
    sets the noise (the runs differ)."""
    if not pure and not HAVE_CORE:
        pytest.skip("compiled core not built")
    args, kw = _case(stream, "dirty")
    # a raw reading 3 m/s² noisier per axis than the one given (an average's input)
    kw["acc_raw"] = kw["acc_raw"] + np.random.default_rng(5).normal(0.0, 3.0, args[2].shape)
    no_raw = {k: v for k, v in kw.items() if k != "acc_raw"}
    on = AttitudeFilterSettings(noise_of_assisted_reading=True)
    a, _ = _run(stream, on, args, kw, pure, monkeypatch)
    b, _ = _run(stream, on, args, no_raw, pure, monkeypatch)
    for x, y in zip(a, b):
        if x.dtype == object:
            assert list(x) == list(y)
        else:
            np.testing.assert_array_equal(x, y)
    d, _ = _run(stream, AttitudeFilterSettings(), args, kw, pure, monkeypatch)
    # by default the raw reading's extra 9 (m/s²)² is in the noise (the mean over the last
    # 0.5 s, when the estimate (time constant 1 s) has settled; the shock gate clips a little)
    extra = (d[3] - a[3])[-50:]
    assert 7.0 < np.nanmean(extra) < 10.0


@needs_core
@pytest.mark.parametrize("change", [{"noise_of_assisted_reading": True}, {"gyro_step_weight": 1.0},
                                    {"gyro_step_weight": 0.0}, {"mag_delay_s": 0.012}, {"mag_delay_s": -0.012}],
                         ids=["assisted_noise", "step_1", "step_0", "mag_delay", "mag_delay_negative"])
def test_c_equals_python_with_the_newer_settings(stream, change, monkeypatch):
    s = AttitudeFilterSettings(align_wait_s=1.5, **change)
    args, kw = _case(stream, "dirty")
    _assert_close(_run(stream, s, args, kw, True, monkeypatch)[0], _run(stream, s, args, kw, False, monkeypatch)[0])


def test_have_core_is_exposed():
    assert isinstance(HAVE_CORE, bool)
    assert HAVE_CORE == nearbit._core.HAVE_KF1


@needs_core
@pytest.mark.parametrize("axial_ut", [0.0, 2.0], ids=["axial_off", "axial_on"])
@pytest.mark.parametrize("kind", ["plain", "dirty", "reversed", "never_trusted", "disturbed",
                                  "disturbed_projected", "heading_jump", "no_fluxgates"])
def test_c_batch_equals_python_reference(stream, kind, axial_ut, monkeypatch):
    s = AttitudeFilterSettings(axial_mag_bias_ut=axial_ut, align_wait_s=1.5,
                               mag_sharpens_inclination=kind != "disturbed_projected")
    if kind.startswith("disturbed") or kind == "heading_jump":
        # short re-acquisition times, so the 7.5 s stream reaches the heading and the axial
        # bias re-acquisitions
        s = AttitudeFilterSettings(**{**s.__dict__, "mag_reacquire_s": 0.5, "axial_refit_s": 0.3})
    if kind == "no_fluxgates":
        s = AttitudeFilterSettings(**{**s.__dict__, "align_max_s": 1.0})
    kind = kind.replace("_projected", "")
    args, kw = _case(stream, kind)
    py, e_py = _run(stream, s, args, kw, True, monkeypatch)
    c, e_c = _run(stream, s, args, kw, False, monkeypatch)
    _assert_close(py, c)
    status = set(py[2])
    # without the axial-bias state this stream's 1.5 µT axial field fails the total-field test:
    # the fluxgates are then never the reference field (mag_disturbed from the alignment on)
    assert ("ok" in status or axial_ut == 0.0) and "warm_up" in status
    if kind == "dirty":
        assert "predicted" in status and e_py.n_gated > 0
    if kind == "disturbed":
        assert "mag_disturbed" in status and e_py.n_mag_rejected > 50
        if axial_ut > 0:
            assert e_py.n_reacquired > 0
    if kind == "no_fluxgates":
        assert "no_heading" in status
    if kind == "no_fluxgates" and axial_ut > 0:  # without the axial state the field never passes
        first_ok = list(py[2]).index("ok")
        assert set(py[2][:first_ok]) == {"warm_up", "no_heading"} and first_ok > 400
        assert e_py.heading_known and e_c.heading_known
        # after the acquisition the heading is the truth's (gravity and one field reading)
        _, azi_est, _ = angles_from_quat(py[0][first_ok:first_ok + 1])
        _, azi_true, _ = angles_from_quat(_truth_q(stream)[first_ok:first_ok + 1])
        assert abs((np.degrees(azi_est - azi_true)[0] + 180) % 360 - 180) < 3.0
    if kind == "heading_jump" and axial_ut > 0:
        assert "mag_disturbed" in status and e_py.n_reacquired > 0
    assert e_c.n_mag_rejected == e_py.n_mag_rejected and e_c.n_reacquired == e_py.n_reacquired
    assert abs(e_c.dip_error - e_py.dip_error) < 1e-9
    # the state the two leave behind
    assert e_c.n_gated == e_py.n_gated and e_c.aligned == e_py.aligned and e_c.status == e_py.status
    np.testing.assert_allclose(e_c.bias, e_py.bias, rtol=0, atol=1e-12)
    assert abs(e_c.mag_bias_z - e_py.mag_bias_z) < 1e-9
    if axial_ut == 0.0:
        assert e_c.mag_bias_z == 0.0 and e_c.P[6, 6] == 0.0
    else:
        assert e_py.mag_bias_z != 0.0


@needs_core
def test_shocks_and_vibration_are_exercised(stream, monkeypatch):
    # the streams above do reach the vibration learning and the shock gate of both paths
    args, kw = _case(stream, "dirty")
    (_, _, _, vib), ekf = _run(stream, AttitudeFilterSettings(), args, kw, False, monkeypatch)
    ok = np.isfinite(vib[:, 0])
    assert ekf.n_gated >= 3
    assert np.nanmax(vib[ok]) > 2 * np.nanmin(vib[ok])  # it follows the vibration


@needs_core
@pytest.mark.parametrize("kind", ["dirty", "disturbed", "no_fluxgates"])
def test_structured_covariance_stays_symmetric_and_positive(stream, kind, monkeypatch):
    # the core forms the propagation and the Joseph updates over the known structure (one
    # triangle mirrored): every row's P is exactly symmetric but in the attitude block (the
    # double build's propagation keeps the reference's two sums there), and positive
    # semi-definite
    s = AttitudeFilterSettings(axial_mag_bias_ut=2.0, align_wait_s=1.5, mag_reacquire_s=0.5, axial_refit_s=0.3,
                               align_max_s=1.0 if kind == "no_fluxgates" else 10.0)
    args, kw = _case(stream, kind)
    (q, P, status, _), _ = _run(stream, s, args, kw, False, monkeypatch)
    ok = np.isfinite(q[:, 0]) & (status != "predicted")
    assert ok.sum() > 100
    Pk = P[ok]
    d = np.abs(Pk - np.swapaxes(Pk, 1, 2))
    assert np.all(d[:, 3:, :] == 0.0) and np.all(d[:, :, 3:] == 0.0)
    assert np.all(d <= 1e-14 * np.abs(Pk).max(axis=(1, 2))[:, None, None])
    lam = np.linalg.eigvalsh(Pk)
    assert np.all(lam[:, 0] >= -1e-12 * lam[:, -1])


@needs_core
@pytest.mark.parametrize("split", [1, 150, 199, 200, 201, 451, 700])
@pytest.mark.parametrize("pure", [False, True], ids=["c", "python"])
def test_two_chunks_equal_one_batch(stream, split, pure, monkeypatch):
    s = AttitudeFilterSettings(axial_mag_bias_ut=2.0)
    args, kw = _case(stream, "dirty")
    (q1, p1, s1, v1), _ = _run(stream, s, args, kw, pure, monkeypatch)
    ref = stream.reference
    ekf = AttitudeEKF(ref.ned_ut(), ref.gravity, s)
    parts = []
    for sl in (slice(None, split), slice(split, None)):
        parts.append(ekf.batch(*(a[sl] for a in args), **{k: v[sl] for k, v in kw.items()}))
    np.testing.assert_array_equal(np.concatenate([p[0] for p in parts]), q1)
    np.testing.assert_array_equal(np.concatenate([p[1] for p in parts]), p1)
    np.testing.assert_array_equal(np.concatenate([p[3] for p in parts]), v1)
    assert list(np.concatenate([p[2] for p in parts])) == list(s1)


@needs_core
def test_update_and_batch_mixed_on_one_object_equal_one_batch(stream, monkeypatch):
    monkeypatch.delenv("NEARBIT_PURE_PYTHON", raising=False)
    s = AttitudeFilterSettings(axial_mag_bias_ut=2.0)
    (t, gyr, acc, mag), kw = _case(stream, "dirty")
    ref = stream.reference
    q1, p1, s1, v1 = AttitudeEKF(ref.ned_ut(), ref.gravity, s).batch(t, gyr, acc, mag, **kw)
    ekf = AttitudeEKF(ref.ned_ut(), ref.gravity, s)
    a, b = 220, 480
    for k in range(a):  # sample by sample, the pipeline's real-time path
        if kw["reopen"][k]:
            ekf.reopen()
        have = ekf.update(t[k], gyr[k], acc[k], mag[k], kw["acc_raw"][k], bool(kw["gap"][k]),
                          bool(kw["mag_trusted"][k]))
        assert ekf.status == s1[k] and have == np.isfinite(q1[k, 0])
        if have:
            np.testing.assert_array_equal(ekf.q, q1[k])
            np.testing.assert_array_equal(ekf.P[:3, :3], p1[k])
            np.testing.assert_array_equal(ekf._vib, v1[k])
    sl = slice(a, b)
    q2, p2, s2, v2 = ekf.batch(t[sl], gyr[sl], acc[sl], mag[sl], **{k: v[sl] for k, v in kw.items()})
    np.testing.assert_array_equal(q2, q1[sl])
    np.testing.assert_array_equal(p2, p1[sl])
    assert list(s2) == list(s1[sl])
    for k in range(b, b + 5):
        ekf.update(t[k], gyr[k], acc[k], mag[k], kw["acc_raw"][k], bool(kw["gap"][k]), True)
        np.testing.assert_array_equal(ekf.q, q1[k])


@needs_core
def test_switching_paths_mid_stream_stays_on_the_reference(stream, monkeypatch):
    # the state lives in the Python object: Python for the first part, C for the rest
    s = AttitudeFilterSettings(axial_mag_bias_ut=2.0)
    args, kw = _case(stream, "dirty")
    py, _ = _run(stream, s, args, kw, True, monkeypatch)
    ref = stream.reference
    ekf = AttitudeEKF(ref.ned_ut(), ref.gravity, s)
    parts = []
    for sl, pure in ((slice(None, 350), True), (slice(350, None), False)):
        if pure:
            monkeypatch.setenv("NEARBIT_PURE_PYTHON", "1")
        else:
            monkeypatch.delenv("NEARBIT_PURE_PYTHON")
        parts.append(ekf.batch(*(a[sl] for a in args), **{k: v[sl] for k, v in kw.items()}))
    c = tuple(np.concatenate([p[i] for p in parts]) for i in range(4))
    _assert_close(py, c)


@needs_core
def test_state_set_on_the_object_is_seen_by_the_core(stream, monkeypatch):
    # a kick of the attitude (as the KF1 convergence test does) and a changed setting
    from nearbit.conventions.rotations import quat_from_rotvec, quat_multiply

    args, kw = _case(stream, "plain")
    outs = []
    for pure in (True, False):
        if pure:
            monkeypatch.setenv("NEARBIT_PURE_PYTHON", "1")
        else:
            monkeypatch.delenv("NEARBIT_PURE_PYTHON")
        ref = stream.reference
        ekf = AttitudeEKF(ref.ned_ut(), ref.gravity)
        ekf.batch(*(a[:300] for a in args))
        ekf.q = quat_multiply(ekf.q, quat_from_rotvec(np.radians([3.0, -4.0, 5.0])))
        ekf.reopen()
        ekf.s = AttitudeFilterSettings(mag_noise_ut=0.5)
        outs.append(ekf.batch(*(a[300:] for a in args)))
    _assert_close(*outs)


@needs_core
def test_bad_shapes_are_refused(stream, monkeypatch):
    monkeypatch.delenv("NEARBIT_PURE_PYTHON", raising=False)
    ref = stream.reference
    ekf = AttitudeEKF(ref.ned_ut(), ref.gravity)
    t, g = stream.time[:10], stream.gyr[:10]
    with pytest.raises(ValueError, match="gyr"):
        ekf.batch(t, g[:9], g, g)
    with pytest.raises(ValueError, match="gap"):
        ekf.batch(t, g, g, g, gap=np.zeros(9, bool))
    with pytest.raises(ValueError, match="acc"):
        ekf.update(0.0, [0.0, 0.0, 0.0], [1.0, 2.0], [1.0, 2.0, 3.0])
    q, p, s, v = ekf.batch(t[:0], g[:0], g[:0], g[:0])
    assert q.shape == (0, 4) and p.shape == (0, 3, 3) and s.shape == (0,) and v.shape == (0, 3)


@needs_core
def test_footprint_is_small():
    from nearbit._core import kf1_sizeof_settings, kf1_sizeof_state

    from dataclasses import fields

    # one double per setting of the Python reference
    assert kf1_sizeof_settings() == len(fields(kf1_mod.AttitudeFilterSettings)) * 8
    # 8 error states: the covariance is 512 of the bytes; the whole state stays under 1.25 KiB
    assert kf1_sizeof_state() < 1280


# ------------------------------------------------------------------ the core as plain C
CC = shutil.which(os.environ.get("CC", "cc")) or shutil.which("gcc") or shutil.which("clang")
needs_cc = pytest.mark.skipif(CC is None, reason="no C compiler on PATH")

DRIVER = r"""
#include <stdio.h>
#include <stdlib.h>
#include "nb_kf1.h"
/* stdin: n, field[3], gravity, then n rows of t gyr[3] acc[3] mag[3] gap trusted reopen;
 * stdout: the default settings, then per row status q[4] P[0][0] P[1][1] P[2][2] */
int main(void) {
    nb_kf1_state st; /* on the stack: the core needs no heap */
    const nb_kf1_settings d = NB_KF1_SETTINGS_DEFAULT;
    double f[3], g, t, gy[3], ac[3], mg[3], q[4], P[NB_KF1_NX * NB_KF1_NX];
    int gap, tr, ro;
    long n, k;
    if (scanf("%ld %lf %lf %lf %lf", &n, &f[0], &f[1], &f[2], &g) != 5) return 2;
    printf("%.17g %.17g %.17g %.17g %.17g %.17g %.17g %.17g %.17g %.17g %.17g\n", d.gyro_noise_dps,
           d.gyro_bias_dps, d.gyro_bias_walk_dps_per_sqrt_s, d.accel_noise_ms2, d.mag_noise_ut,
           d.vibration_tc_s, d.align_s, d.align_wait_s, d.gate_sigma, d.reopen_deg, d.axial_mag_bias_ut);
    nb_kf1_init(&st, NULL, f, g);
    for (k = 0; k < n; ++k) {
        if (scanf("%lf %lf %lf %lf %lf %lf %lf %lf %lf %lf %d %d %d", &t, &gy[0], &gy[1], &gy[2], &ac[0],
                  &ac[1], &ac[2], &mg[0], &mg[1], &mg[2], &gap, &tr, &ro) != 13) return 3;
        if (ro) nb_kf1_reopen(&st);
        nb_kf1_update(&st, t, gy, ac, mg, NULL, gap, tr);
        nb_kf1_get_q(&st, q);
        nb_kf1_get_P(&st, P);
        printf("%d %d %.17g %.17g %.17g %.17g %.17g %.17g %.17g\n", nb_kf1_status(&st), nb_kf1_aligned(&st),
               q[0], q[1], q[2], q[3], P[0], P[NB_KF1_NX + 1], P[2 * (NB_KF1_NX + 1)]);
    }
    return 0;
}
"""


def _cc(*args, cwd):
    r = subprocess.run([CC, *map(str, args)], capture_output=True, text=True, cwd=cwd)
    assert r.returncode == 0, r.stdout + r.stderr
    return r


@needs_cc
def test_core_is_strict_c99_without_heap(tmp_path):
    obj = tmp_path / "nb_kf1.o"
    _cc("-std=c99", "-pedantic", "-Wall", "-Wextra", "-Werror", "-O2", "-c", CORE_DIR / "nb_kf1.c", "-o", obj,
        cwd=tmp_path)
    nm = shutil.which("nm")
    if nm is None:
        pytest.skip("no nm to list the object's symbols")
    undefined = {line.split()[-1] for line in subprocess.run([nm, "-u", str(obj)], capture_output=True,
                                                             text=True).stdout.splitlines() if line.strip()}
    assert not undefined & {"malloc", "calloc", "realloc", "free"}, undefined
    # atan2: the toolface re-phase after a gap; asin, hypot: the dip of a fluxgate reading
    # (all standard in every embedded libm)
    assert undefined <= {"sqrt", "sin", "cos", "sincos", "atan2", "asin", "hypot", "copysign", "fabs",
                         "__stack_chk_fail"}, undefined


@needs_cc
@needs_core
def test_plain_c_api_equals_the_binding(stream, tmp_path, monkeypatch):
    """nb_kf1_init/_update/_reopen and the readers, driven from a C program (as firmware would),
    give the binding's results to the last printed digit, and the C defaults are the Python
    ones."""
    src = tmp_path / "driver.c"
    src.write_text(DRIVER)
    exe = tmp_path / "driver"
    _cc("-std=c99", "-O2", "-ffp-contract=off", "-I", CORE_DIR, src, CORE_DIR / "nb_kf1.c", "-o", exe, "-lm",
        cwd=tmp_path)
    (t, gyr, acc, mag), kw = _case(stream, "dirty")
    n = 500
    gap, tr, ro = kw["gap"][:n], kw["mag_trusted"][:n], kw["reopen"][:n]
    ref = stream.reference
    f = ref.ned_ut()
    lines = [f"{n} " + " ".join(repr(float(x)) for x in (*f, ref.gravity))]
    for k in range(n):
        vals = [t[k], *gyr[k], *acc[k], *mag[k]]
        lines.append(" ".join("nan" if np.isnan(v) else repr(float(v)) for v in vals)
                     + f" {int(gap[k])} {int(tr[k])} {int(ro[k])}")
    r = subprocess.run([str(exe)], input="\n".join(lines) + "\n", capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    out = r.stdout.splitlines()
    d = AttitudeFilterSettings()
    assert [float(x) for x in out[0].split()] == [
        d.gyro_noise_dps, d.gyro_bias_dps, d.gyro_bias_walk_dps_per_sqrt_s, d.accel_noise_ms2, d.mag_noise_ut,
        d.vibration_tc_s, d.align_s, d.align_wait_s, d.gate_sigma, d.reopen_deg, d.axial_mag_bias_ut]
    rows = np.array([[float(x) for x in line.split()] for line in out[1:]])
    monkeypatch.delenv("NEARBIT_PURE_PYTHON", raising=False)
    q, p, status, _ = AttitudeEKF(f, ref.gravity).batch(t[:n], gyr[:n], acc[:n], mag[:n], gap=gap, mag_trusted=tr,
                                                       reopen=ro)
    codes = {"warm_up": 0, "ok": 1, "predicted": 2, "mag_disturbed": 3}
    assert list(rows[:, 0].astype(int)) == [codes[s] for s in status]
    have = rows[:, 1] == 1
    np.testing.assert_array_equal(have, np.isfinite(q[:, 0]))
    np.testing.assert_array_equal(rows[have, 2:6], q[have])
    np.testing.assert_array_equal(rows[have, 6:9], np.diagonal(p[have], axis1=1, axis2=2))


def test_settings_defaults_match_the_c_header():
    # the header's NB_KF1_SETTINGS_DEFAULT initialiser lists AttitudeFilterSettings' defaults in order
    text = (CORE_DIR / "nb_kf1.h").read_text()
    init = text.split("#define NB_KF1_SETTINGS_DEFAULT", 1)[1].replace("\\\n", " ").split("\n", 1)[0]
    values = [float(x) for x in init.strip().strip("{}").split(",")]
    from dataclasses import fields

    d = AttitudeFilterSettings()
    assert values == [getattr(d, f.name) for f in fields(d)]
    body = text.split("} nb_kf1_settings;")[0].split("typedef struct {")[1]
    names = [line.split("double", 1)[1].split(";")[0].strip() for line in body.splitlines() if "double " in line]
    assert names == [f.name for f in fields(d)]
    # the one list every binding reads the settings by (NB_KF1_SETTINGS_FIELDS) is the struct's
    xs = text.split("#define NB_KF1_SETTINGS_FIELDS(X)", 1)[1].split("\n\n", 1)[0]
    import re

    assert re.findall(r"X\((\w+)\)", xs) == names


def test_pure_python_switch(monkeypatch):
    monkeypatch.setenv("NEARBIT_PURE_PYTHON", "1")
    assert not kf1_mod._use_core()
    monkeypatch.delenv("NEARBIT_PURE_PYTHON")
    assert kf1_mod._use_core() == HAVE_CORE


@needs_core
def test_a_missing_state_attribute_is_an_error_not_a_default():
    # the binding reads the filter's whole state from the object: a field that is not there
    # must fail loudly, never run on a made-up value
    ekf = AttitudeEKF(np.array([20.0, 0.0, 40.0]), 9.81)
    del ekf._t_axial_since
    t = np.arange(3) * 0.01
    with pytest.raises(AttributeError, match="_t_axial_since"):
        ekf.batch(t, np.zeros((3, 3)), np.tile([0.0, 0.0, 9.81], (3, 1)), np.tile([20.0, 0.0, 40.0], (3, 1)))

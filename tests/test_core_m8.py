"""The compiled M8 core (nearbit/_core: nb_m8.c + the _m8 binding's MagneticCorrector) against
the Python reference (nearbit.fusion.magnetic.MagneticInterferenceCorrector), on shared
simulated streams and on synthetic windows for the branches a simulation does not reach.

Both accumulate the same window sums in the same order and solve the same 4x4 normal
equations by the same Cholesky, so they agree to rounding (asserted: 1e-9 µT on the offsets
and the corrected readings, 1e-9 relative on the scales; in practice they are identical), with
the same fit and rejection counts and dead rows. Within the C type: update() == batch(), two
chunks == one batch, and state()/restore() carries a run on exactly. The reference's own
fit from the sums is checked against a fit of the samples (numpy's lstsq, the geometric
residual). The core compiles as strict C99 in double and in single precision, and the single
build stays within the firmware's tolerance of the double one.

Skipped when the extension was not built; the standalone C checks need gcc on PATH.
"""
from __future__ import annotations

import copy
import shutil
import subprocess
from dataclasses import asdict, fields

import numpy as np
import pytest

import nearbit
from nearbit.fusion import magnetic as mag_mod
from nearbit.fusion.magnetic import MagneticCorrectionSettings, MagneticInterferenceCorrector
from nearbit.sim import scenario_from_dict, simulate

from conftest import CORE_DIR, GCC, needs_gcc, SINGLE, STRICT, unchecked

try:
    from nearbit._core import _m8
except ImportError:  # not built: the C checks skip
    _m8 = None

needs_core = pytest.mark.skipif(_m8 is None, reason="the compiled M8 core (nearbit._core._m8) is not built")

ATOL_UT = 1e-9
RTOL = 1e-9

BASE = {
    "name": "m8-xcheck",
    "sample_rate_hz": 100.0,
    "seed": 8,
    "field": {"total_ut": 50.2, "dip_deg": 58.0, "declination_deg": 3.0, "latitude_deg": 45.0},
    "initial": {"inclination_deg": 40.0, "azimuth_deg": 120.0, "toolface_deg": 25.0},
    "sensors": {"accel": {"noise_ms2": 0.01},
                "mag": {"noise_ut": 0.03, "hard_iron_ut": [3.0, -2.0, 0.0],
                        "soft_iron": [[1.07, 0.0, 0.0], [0.0, 0.94, 0.0], [0.0, 0.0, 1.0]]},
                "gyro": {"noise_dps": 0.05}},
    "segment": [
        {"duration_s": 7.0, "rpm": 40.0, "rpm_ramp_s": 1.0, "inclination_deg": 40.0, "azimuth_deg": 120.0,
         "vibration_g": [0.5, 0.5, 0.2]},
        {"duration_s": 2.0, "static": True, "rpm_ramp_s": 0.5},
        {"duration_s": 6.0, "rpm": 90.0, "rpm_ramp_s": 1.0, "stick_slip": 0.4},
        {"duration_s": 5.0, "rpm": 60.0, "inclination_deg": 75.0, "ramp_s": 4.0},  # Bz moves: rejected
        {"duration_s": 4.0, "rpm": 60.0},
    ],
}


def _stream(**overrides):
    d = copy.deepcopy(BASE)
    d.update(overrides)
    stream, _ = simulate(scenario_from_dict(d, "<m8-xcheck>"))
    return stream


@pytest.fixture(scope="module")
def stream():
    return _stream()


def _case(stream, kind):
    """(time, mag, omega_z, gap) for a named case (copies; the stream is untouched)."""
    n = len(stream)
    t, mag, wz = stream.time.copy(), stream.mag.copy(), stream.gyr[:, 2].copy()
    gap = np.zeros(n, bool)
    if kind == "dirty":
        mag[150:153] = np.nan  # NaN rows of the fluxgates (skipped, the window goes on)
        mag[400, 1] = np.nan
        wz[600:602] = np.nan  # NaN gyro: not rotating, the window restarts
        gap[1200] = gap[1800] = True  # gaps: the window restarts, dt 0
        mag[1500, 2] = np.inf
    elif kind == "dead_x":
        mag[:, 0] = 0.0
    elif kind == "dead_y":
        mag[:, 1] = 7.5
    elif kind == "reversed":  # the stream played backwards (time negated: still increasing)
        r = slice(None, None, -1)
        t, mag, wz = -t[r], mag[r], -wz[r]
    elif kind != "plain":  # pragma: no cover
        raise ValueError(kind)
    return t, mag, wz, gap


def _c_type(total, settings):
    return _m8.MagneticCorrector(total, **asdict(settings))


def _assert_same(py_out, c_out):
    (op, cp, vp), (oc, cc, vc) = py_out, c_out
    np.testing.assert_array_equal(np.isnan(oc), np.isnan(op))
    np.testing.assert_allclose(oc, op, rtol=0, atol=ATOL_UT)
    np.testing.assert_allclose(cc[:, :2], cp[:, :2], rtol=0, atol=ATOL_UT)
    np.testing.assert_allclose(cc[:, 2:], cp[:, 2:], rtol=RTOL, atol=0)
    np.testing.assert_array_equal(vc, vp)
    assert vc.dtype == bool and oc.shape == op.shape and cc.shape == cp.shape


def _run_both(total, settings, t, mag, wz, gap):
    py = MagneticInterferenceCorrector(total, settings)
    c = _c_type(total, settings)
    a = py.batch(t, mag, wz, gap)
    b = c.batch(t, mag, wz, gap)
    _assert_same(a, b)
    np.testing.assert_array_equal(c.dead_rows, py.dead_rows)
    assert (c.n_fits, c.n_rejected) == (py.n_fits, py.n_rejected)
    assert c.dead_axes == py.dead_axes and c.valid == py.correction.valid
    cor = py.correction
    np.testing.assert_allclose(c.correction, (cor.offset_x, cor.offset_y, cor.scale_x, cor.scale_y), rtol=RTOL,
                               atol=ATOL_UT)
    assert c.fit_time == cor.time or (np.isnan(c.fit_time) and np.isnan(cor.time))
    assert c.t_last == py._t_last and c.count == py._count and c.angle == pytest.approx(py._angle, abs=1e-12)
    return py, c, a


# ------------------------------------------------------------------ C against the reference
@needs_core
@pytest.mark.parametrize("radius", ["field", "mean"])
@pytest.mark.parametrize("method", ["lsq", "minmax", "off"])
@pytest.mark.parametrize("kind", ["plain", "dirty", "dead_x", "dead_y", "reversed"])
def test_c_batch_equals_python_reference(stream, kind, method, radius):
    s = MagneticCorrectionSettings(method=method, radius=radius)
    t, mag, wz, gap = _case(stream, kind)
    py, c, (out, corr, valid) = _run_both(stream.reference.total_ut, s, t, mag, wz, gap)
    if method == "off":
        assert py.n_fits == py.n_rejected == 0 and not valid.any()
        np.testing.assert_array_equal(out[np.isfinite(mag)], mag[np.isfinite(mag)])
    elif kind.startswith("dead"):
        assert py.dead_axes == {kind[-1]} and py.n_fits == 0 and py.n_rejected >= 3 and py.dead_rows[-1]
    else:  # (reversed: the stream played backwards, as the smoother's backward pass)
        # fits on the spin-ups, rejections on the inclination ramp (Bz moves by µT)
        assert py.n_fits >= 8 and py.n_rejected >= 2 and valid[-1]


@needs_core
@pytest.mark.parametrize("overrides, expect", [
    ({"max_residual_ut": 0.02}, "residual"),  # the sensor's noise is 0.03 µT: residual rejections
    ({"radius_tolerance": 0.001}, "radius"),  # soft iron 1.07/0.94: the mean radius 0.5 % off r0
    ({"smoothing_fits": 1}, "fits"),
    ({"smoothing_fits": 0}, "fits"),  # taken as 1
    ({"revs_per_fit": 2.5}, "fits"),
    ({"window_max": 120}, "window"),  # 40 rpm at 100 Hz: 150 samples a turn, not fitted; 90 rpm fitted
    ({"window_max": 16}, "none"),  # no window short enough
    ({"min_rpm": 70.0}, "fits"),  # only the 90 rpm segment counts as rotating
    ({"max_bz_change_ut": 50.0, "dead_axis_ut": 0.0}, "fits"),
])
def test_c_equals_python_on_every_setting(stream, overrides, expect):
    t, mag, wz, gap = _case(stream, "dirty")
    for method in ("lsq", "minmax"):
        s = unchecked(MagneticCorrectionSettings, method=method, **overrides)  # smoothing_fits 0: outside the rule
        py, c, (out, corr, valid) = _run_both(stream.reference.total_ut, s, t, mag, wz, gap)
        base = MagneticInterferenceCorrector(stream.reference.total_ut, MagneticCorrectionSettings(method=method))
        base.batch(t, mag, wz, gap)
        if expect == "residual":
            assert py.n_rejected > base.n_rejected + 3
        elif expect == "radius":
            assert py.n_rejected > base.n_rejected and py.n_fits < base.n_fits
        elif expect == "window":
            assert 0 < py.n_fits < base.n_fits
            first = stream.time[np.argmax(valid)]
            assert first > 9.0  # not on the 40 rpm turns, on the 90 rpm ones
        elif expect == "none":
            assert py.n_fits == 0 and py.n_rejected == 0 and not valid.any()
        else:
            assert py.n_fits > 0


def _circle(n_turns=3, per_turn=200, r=30.0, bz=35.0, centre=(2.0, -1.0), axes=(1.05, 0.95), noise=0.0, seed=1):
    """A synthetic stream turning at 60 rpm (100 Hz): the radial field on an exact ellipse."""
    n = n_turns * (per_turn + 1) + 2  # a turn takes per_turn + 1 samples (dt rounding), the first none
    phi = np.arange(n) * (2 * np.pi / per_turn)
    rng = np.random.default_rng(seed)
    mag = np.column_stack([centre[0] + axes[0] * r * np.cos(phi), centre[1] + axes[1] * r * np.sin(phi),
                           np.full(n, bz)]) + rng.normal(0.0, noise, (n, 3))
    t = np.arange(n) * 0.01
    wz = np.full(n, 2 * np.pi / (per_turn * 0.01))
    return t, mag, wz, np.hypot(r, bz)


@needs_core
@pytest.mark.parametrize("method", ["lsq", "minmax"])
def test_c_equals_python_on_synthetic_branches(method):
    s = MagneticCorrectionSettings(method=method)
    # an exact ellipse: every turn fitted; the lsq fit finds it to rounding
    t, mag, wz, total = _circle()
    py, c, (out, corr, valid) = _run_both(total, s, t, mag, wz, None)
    assert py.n_fits == 3 and py.n_rejected == 0
    if method == "lsq":
        cor = py.correction
        assert abs(cor.offset_x - 2.0) < 1e-9 and abs(cor.offset_y + 1.0) < 1e-9
        assert abs(cor.scale_x - 1 / 1.05) < 1e-11 and abs(cor.scale_y - 1 / 0.95) < 1e-11
    # the tool axis along the field: r0 below 2 % of F, windows skipped (neither fit nor rejection)
    t, mag, wz, _ = _circle(r=0.5, bz=50.0, axes=(1.0, 1.0))
    py, c, (_, _, valid) = _run_both(50.0, s, t, mag, wz, None)
    assert py.n_fits == py.n_rejected == 0 and not valid.any()
    # the radial points on a line (Bx = By): the normal equations are singular (lsq rejects;
    # minmax fits a circle it cannot see, whose residual rejects it)
    t, mag, wz, total = _circle()
    mag[:, 1] = mag[:, 0]
    py, c, (_, _, valid) = _run_both(total, s, t, mag, wz, None)
    assert py.n_fits == 0 and py.n_rejected == 3
    # a stop between turns and a rate below min_rpm
    t, mag, wz, total = _circle(n_turns=4, noise=0.02)
    wz[250] = 0.1
    wz[500:] = 0.3
    py, c, (_, _, valid) = _run_both(total, s, t, mag, wz, None)
    assert py.n_fits == 2  # the first turn, then the one from 251 to 450


# ------------------------------------------------------------------ the C type on its own
@needs_core
@pytest.mark.parametrize("method", ["lsq", "minmax"])
def test_update_equals_batch_and_chunks_equal_one_batch(stream, method):
    s = MagneticCorrectionSettings(method=method, radius="mean")
    t, mag, wz, gap = _case(stream, "dirty")
    total = stream.reference.total_ut
    whole = _c_type(total, s).batch(t, mag, wz, gap)
    dead_whole = None
    c = _c_type(total, s)
    c.batch(t, mag, wz, gap)
    dead_whole = c.dead_rows.copy()
    # sample by sample (dt from the previous sample, as batch does)
    c = _c_type(total, s)
    prev = t[0]
    for k in range(len(t)):
        o = c.update(t[k], mag[k], wz[k], t[k] - prev, bool(gap[k]))
        prev = t[k]
        np.testing.assert_array_equal(o, whole[0][k])
        np.testing.assert_array_equal(c.correction, whole[1][k])
        assert c.valid == whole[2][k] and bool(c.dead_axes) == dead_whole[k]
    # chunks, with an empty one among them
    for cuts in ([433], [1, 999, 1000, 2200], [0, 1500, 1500]):
        c = _c_type(total, s)
        parts, dead = [], []
        for sl in (slice(a, b) for a, b in zip([0, *cuts], [*cuts, len(t)])):
            parts.append(c.batch(t[sl], mag[sl], wz[sl], gap[sl]))
            dead.append(c.dead_rows)
        for i in range(3):
            np.testing.assert_array_equal(np.concatenate([p[i] for p in parts]), whole[i])
        np.testing.assert_array_equal(np.concatenate(dead), dead_whole)
    # and the Python reference's own two chunks (the pipeline's continuation)
    py = MagneticInterferenceCorrector(total, s)
    a = py.batch(t[:700], mag[:700], wz[:700], gap[:700])
    b = py.batch(t[700:], mag[700:], wz[700:], gap[700:])
    _assert_same(tuple(np.concatenate([x, y]) for x, y in zip(a, b)), whole)


@needs_core
def test_state_round_trip(stream):
    s = MagneticCorrectionSettings()
    t, mag, wz, gap = _case(stream, "dirty")
    total = stream.reference.total_ut
    whole = _c_type(total, s).batch(t, mag, wz, gap)
    for k in (0, 350, 1234, 2000):  # 350: inside a window, sums half full
        a = _c_type(total, s)
        a.batch(t[:k], mag[:k], wz[:k], gap[:k])
        saved = a.state()
        assert isinstance(saved, bytes) and len(saved) == _m8.sizeof_state() == a.sizeof_state()
        b = _m8.MagneticCorrector(1.0, method="minmax", window_max=16)  # settings come with the state
        b.restore(saved)
        assert b.state() == saved and b.n_fits == a.n_fits and b.correction == a.correction
        rest = b.batch(t[k:], mag[k:], wz[k:], gap[k:])
        for i in range(3):
            np.testing.assert_array_equal(rest[i], whole[i][k:])
    with pytest.raises(ValueError, match="bytes of state"):
        b.restore(saved[:-1])
    bad = bytearray(saved)
    bad[48:52] = (7).to_bytes(4, "little")  # method (the first int32 after the six reals)
    with pytest.raises(ValueError, match="not the state"):
        b.restore(bytes(bad))


@needs_core
def test_binding_checks_its_arguments(stream):
    with pytest.raises(ValueError, match="lsq, minmax or off"):
        _m8.MagneticCorrector(50.0, method="bogus")
    with pytest.raises(ValueError, match="field or mean"):
        _m8.MagneticCorrector(50.0, radius="bogus")
    with pytest.raises(TypeError):
        _m8.MagneticCorrector(50.0, "lsq")  # settings by keyword only
    c = _m8.MagneticCorrector(50.0)
    t = stream.time[:10]
    with pytest.raises(ValueError, match="mag"):
        c.batch(t, stream.mag[:9], stream.gyr[:10, 2])
    with pytest.raises(ValueError, match="omega_z"):
        c.batch(t, stream.mag[:10], stream.gyr[:9, 2])
    with pytest.raises(ValueError, match="gap"):
        c.batch(t, stream.mag[:10], stream.gyr[:10, 2], np.zeros(9, bool))
    with pytest.raises(ValueError, match="mag"):
        c.update(0.0, [1.0, 2.0], 0.0, 0.01)
    o, cr, v = c.batch(t[:0], stream.mag[:0], stream.gyr[:0, 2])
    assert o.shape == (0, 3) and cr.shape == (0, 4) and v.shape == (0,) and c.dead_rows.shape == (0,)
    # lists and non-contiguous views are converted
    o, _, _ = c.batch(list(t), stream.mag[:10, :], np.asfortranarray(stream.gyr[:10])[:, 2])
    np.testing.assert_array_equal(o[:, 2], stream.mag[:10, 2])


@needs_core
def test_footprint_is_small():
    # six reals and four int32 of settings; the whole state (13 sums, min/max, the correction,
    # two times) well under half a kilobyte in double, about 200 bytes in single
    assert _m8.sizeof_settings() == 6 * 8 + 4 * 4
    assert _m8.sizeof_state() <= 400


def test_settings_defaults_match_the_c_header():
    text = (CORE_DIR / "nb_m8.h").read_text()
    init = text.split("#define NB_M8_SETTINGS_DEFAULT", 1)[1].replace("\\\n", " ").split("\n", 1)[0]
    items = [x.strip() for x in init.strip().strip("{}").split(",")]
    reals = [float(x[5:-1]) for x in items[:6]]  # NB_R(x)
    d = MagneticCorrectionSettings()
    assert reals == [d.revs_per_fit, d.min_rpm, d.radius_tolerance, d.max_residual_ut, d.max_bz_change_ut,
                     d.dead_axis_ut]
    assert items[6:] == ["NB_M8_LSQ", "NB_M8_RADIUS_FIELD", str(d.window_max), str(d.smoothing_fits)]
    assert d.method == "lsq" and d.radius == "field" and len(fields(d)) == 10


# ------------------------------------------------------------------ the reference's fit from sums
def test_fit_from_sums_equals_a_fit_of_the_samples():
    rng = np.random.default_rng(4)
    phi = np.sort(rng.uniform(0, 2 * np.pi, 300))
    bx = 2.5 + 31.0 * np.cos(phi) + rng.normal(0, 0.05, phi.size)
    by = -3.0 + 27.0 * np.sin(phi) + rng.normal(0, 0.05, phi.size)
    F = 50.0
    x0, y0 = bx[0], by[0]
    u, v = (bx - x0) / F, (by - y0) / F
    m = mag_mod.moments(u, v)
    a = np.column_stack([v * v, u, v, np.ones_like(u)])
    ref, *_ = np.linalg.lstsq(a, -(u * u), rcond=None)
    # the Cholesky of the normal equations against LAPACK's solve of the same 4x4 and lstsq
    nm = np.array([[m[11], m[7], m[8], m[4]], [m[7], m[2], m[3], m[0]], [m[8], m[3], m[4], m[1]],
                   [m[4], m[0], m[1], phi.size]])
    rhs = -np.array([m[10], m[5], m[6], m[2]])
    x = mag_mod.solve_normal4(nm.tolist(), rhs.tolist())
    np.testing.assert_allclose(x, np.linalg.solve(nm, rhs), rtol=1e-9)
    np.testing.assert_allclose(x, ref, rtol=1e-7)
    uc, vc, ru, rv = mag_mod.ellipse_from_moments(m, phi.size)
    assert abs(F * uc + x0 - 2.5) < 0.02 and abs(F * vc + y0 + 3.0) < 0.02
    # the algebraic residual from the sums = the one of the samples, and the geometric one to
    # first order (0.05 µT noise: the two differ by far less than the noise)
    r0 = 29.0
    sx, sy = r0 / (F * ru), r0 / (F * rv)
    xs, ys = (bx - (x0 + F * uc)) * sx, (by - (y0 + F * vc)) * sy
    alg = np.sqrt(np.mean(((xs ** 2 + ys ** 2 - r0 ** 2) / (2 * r0)) ** 2))
    geo = np.sqrt(np.mean((np.hypot(xs, ys) - r0) ** 2))
    rms = mag_mod.algebraic_rms(m, phi.size, uc, vc, sx, sy, r0 / F) * F * F / (2 * r0)
    assert rms == pytest.approx(alg, rel=1e-7)
    assert abs(alg - geo) < 2e-3 * geo + 1e-4
    assert mag_mod.solve_normal4(np.zeros((4, 4)).tolist(), [0.0] * 4) is None


# ------------------------------------------------------------------ the core as plain C


@needs_gcc
@pytest.mark.parametrize("single", [False, True], ids=["double", "single"])
def test_core_is_strict_c99_without_heap(tmp_path, single):
    obj = tmp_path / "nb_m8.o"
    r = subprocess.run([GCC, *STRICT, *(SINGLE if single else []), "-c", str(CORE_DIR / "nb_m8.c"), "-o",
                        str(obj)], capture_output=True, text=True, cwd=tmp_path)
    assert r.returncode == 0, r.stdout + r.stderr
    nm = shutil.which("nm")
    if nm is None:
        pytest.skip("no nm to list the object's symbols")
    undefined = {line.split()[-1] for line in subprocess.run([nm, "-u", str(obj)], capture_output=True,
                                                             text=True).stdout.splitlines() if line.strip()}
    assert undefined <= {"sqrt", "sqrtf", "fabs", "fabsf", "__stack_chk_fail"}, undefined
    # no mutable static data (the defaults are const: .rodata)
    sym = subprocess.run([nm, str(obj)], capture_output=True, text=True).stdout
    assert not [line for line in sym.splitlines() if line.split()[-2:-1] and line.split()[-2] in "bBdD"], sym


DRIVER = r"""
#include <stdio.h>
#include "nb_m8.h"
/* stdin: n total, then n rows of t bx by bz wz gap; stdout: the state's size, then per row the
 * corrected x y and the correction, and the counts at the end */
int main(void) {
    nb_m8_state st; /* on the stack: the core needs no heap */
    double total, t, b[3], w, prev = 0.0;
    int gap, i;
    long n, k;
    if (scanf("%ld %lf", &n, &total) != 2) return 2;
    printf("%u\n", (unsigned)sizeof st);
    nb_m8_init(&st, NULL, (nb_real)total);
    for (k = 0; k < n; ++k) {
        nb_real m[3], out[3], c[4];
        if (scanf("%lf %lf %lf %lf %lf %d", &t, &b[0], &b[1], &b[2], &w, &gap) != 6) return 3;
        for (i = 0; i < 3; ++i) m[i] = (nb_real)b[i];
        nb_m8_update(&st, t, m, (nb_real)w, (nb_real)(k ? t - prev : 0.0), gap, out);
        prev = t;
        nb_m8_correction(&st, c);
        printf("%.9g %.9g %.9g %.9g %.9g %.9g %d\n", (double)out[0], (double)out[1], (double)c[0], (double)c[1],
               (double)c[2], (double)c[3], st.valid);
    }
    printf("%d %d\n", (int)st.n_fits, (int)st.n_rejected);
    return 0;
}
"""


@needs_gcc
def test_single_precision_build_stays_near_the_reference(stream, tmp_path):
    """The firmware's build (float): the moments about the window's first sample, over F, keep
    the fit within 5e-4 µT of the offsets and 5e-5 of the scales of the double reference (seen:
    3e-5 µT, 5e-6), with the same fits and rejections; the double build driven from plain C is
    the reference to print precision."""
    t, mag, wz, gap = _case(stream, "dirty")
    mag = np.where(np.isfinite(mag), mag, np.nan)
    lines = [f"{len(t)} {stream.reference.total_ut!r}"]
    for k in range(len(t)):
        lines.append(" ".join("nan" if np.isnan(x) else repr(float(x)) for x in (t[k], *mag[k], wz[k]))
                     + f" {int(gap[k])}")
    src = tmp_path / "driver.c"
    src.write_text(DRIVER)
    py = MagneticInterferenceCorrector(stream.reference.total_ut)
    out, corr, valid = py.batch(t, mag, wz, gap)
    sizes = {}
    for name, extra, tol_ut, tol_s in (("double", [], 1e-6, 1e-8), ("single", ["-DNB_SINGLE"], 5e-4, 5e-5)):
        exe = tmp_path / name
        r = subprocess.run([GCC, "-std=c99", "-O2", "-ffp-contract=off", *extra, "-I", str(CORE_DIR), str(src),
                            str(CORE_DIR / "nb_m8.c"), "-o", str(exe), "-lm"], capture_output=True, text=True)
        assert r.returncode == 0, r.stderr
        r = subprocess.run([str(exe)], input="\n".join(lines) + "\n", capture_output=True, text=True)
        assert r.returncode == 0, r.stderr
        rows = r.stdout.splitlines()
        sizes[name] = int(rows[0])
        res = np.array([[float(x) for x in line.split()] for line in rows[1:-1]])
        n_fits, n_rej = (int(x) for x in rows[-1].split())
        assert (n_fits, n_rej) == (py.n_fits, py.n_rejected), name
        np.testing.assert_array_equal(res[:, 6].astype(bool), valid)
        np.testing.assert_allclose(res[:, 2:4], corr[:, :2], rtol=0, atol=tol_ut)
        np.testing.assert_allclose(res[:, 4:6], corr[:, 2:], rtol=0, atol=tol_s)
        ok = np.isfinite(out[:, 0])
        np.testing.assert_allclose(res[ok, 0:2], out[ok, :2], rtol=0, atol=tol_ut + 60 * tol_s)
    assert sizes["single"] < 0.6 * sizes["double"] and sizes["double"] == (_m8.sizeof_state() if _m8 else
                                                                           sizes["double"])

"""The offline method's compiled core (nearbit/_core/nb_smoother.c, the _smoother binding's Pass
and Smoother) against its Python reference (nearbit.fusion.smoother's pass loops,
fuse_two_filters and _offline_rows), on shipped scenarios (short) and on dirty streams: NaN rows,
saturated rows, gaps, gross errors, a dead fluxgate axis from the start and found later, no
fluxgate at first, blocks.

What agrees how:
* the compiled offline method against the reference run with the same M8/M3 and KF1 cores
  (smoother._compiled_smoother replaced by None, the Python pass loops on AttitudeEKF's core,
  fuse_two_filters, _offline_rows): inc, azi, gtf, mtf to 1e-9 degrees, NaN where the reference
  has NaN, the M8 columns exactly, identical status strings; the four 1 sigma columns to 1e-10
  relative (nb_angle_sigmas and kf1.angle_sigmas are the same closed form, see
  tests/test_core_angles.py). The near-vertical
  and along-field flags depend on the sigma only through I < 4 sigma_I: none of these streams
  has a row within 1e-10 of that edge, so they agree;
* the same fully in Python (NEARBIT_PURE_PYTHON: M8, M3, M2, KF1 in Python too) on one stream;
* _reopen_rows == PaperPipeline._mag_state's reopen, exactly, over chunked calls;
* fuse == fuse_two_filters (1e-12), every side missing or present;
* within the C types, exactly: update() == batch(), chunks == one batch, the reverse batch ==
  updates over the reversed rows, state()/restore() carries a run on.
The core compiles as strict C99 in double and single, without heap.

Skipped when the extension was not built; the standalone C checks need gcc on PATH.
"""
from __future__ import annotations

import shutil
import subprocess

import numpy as np
import pytest

import nearbit
from nearbit import api
from nearbit.fusion import smoother as sm
from nearbit.fusion.pipeline import PaperPipeline, PaperSettings
from nearbit.sim import simulate
from nearbit.sim.scenario import load_scenario
from nearbit.streams.stream import FLAG_GAP

from conftest import CORE_DIR, dirty_stream, GCC, needs_gcc, replace_stream, SINGLE, STRICT, XCHECK, xcheck_stream

try:
    from nearbit._core import _smoother
except ImportError:  # not built: the C checks skip
    _smoother = None

needs_core = pytest.mark.skipif(_smoother is None, reason="nearbit._core._smoother is not built")

TOL = 1e-9
SIGMA_RTOL = 1e-10
SIGMA_COLS = ("inc_sigma_deg", "azi_sigma_deg", "gtf_sigma_deg", "mtf_sigma_deg")
ANGLE_COLS = ("inc_deg", "azi_deg", "gtf_deg", "mtf_deg")
OFFSET = (0.012, -0.004)
SCENARIOS = ("lab", "interference", "field", "disturbance")
WORST: dict = {}

pytestmark = needs_core


def _run(stream, settings=None, offset=OFFSET, compiled=True, pure=False, blocks=None):
    """The offline method's columns (compiled: this core; else the reference path)."""
    with pytest.MonkeyPatch.context() as mp:
        if not compiled:
            mp.setattr(sm, "_compiled_smoother", lambda: None)
        if pure:
            mp.setenv("NEARBIT_PURE_PYTHON", "1")
        ref = stream.reference
        s = settings or PaperSettings.nearbit()
        clean = api._clean(stream, ref)
        if blocks:
            pieces = [clean.slice(i, i + blocks) for i in range(0, len(clean), blocks)]
            res = sm.concat_results(list(sm.process_offline_blocks(pieces, ref, offset, s, spill_memory_bytes=50_000)))
        else:
            res = sm.process_offline(clean, ref, offset, s)
    cols = res.columns()
    return cols


def _match(ref, got, what=""):
    assert list(ref) == list(got), what
    assert list(ref["status"]) == list(got["status"]), what
    for k in ref:
        if k == "status" or ref[k] is None:
            assert got[k] is None or k == "status", (what, k)
            continue
        a = np.asarray(ref[k], float)
        b = np.asarray(got[k], float)
        np.testing.assert_array_equal(np.isnan(a), np.isnan(b), err_msg=f"{what} {k}")
        fin = np.isfinite(a)
        if not fin.any():
            continue
        d = np.abs(a[fin] - b[fin])
        if k in SIGMA_COLS:
            err = d / np.maximum(1e-300, np.abs(a[fin]))
            tol = SIGMA_RTOL
        else:
            err = d / np.maximum(1.0, np.abs(a[fin]))
            tol = TOL if k in ANGLE_COLS else 1e-12
        assert err.max() <= tol, (what, k, err.max(), np.flatnonzero(fin)[np.argmax(err)])
        WORST[k] = max(WORST.get(k, 0.0), float(err.max()))


# ------------------------------------------------------------------ streams
@pytest.fixture(scope="module")
def shipped():
    return {name: simulate(load_scenario(name), duration_s=25.0)[0] for name in SCENARIOS}


@pytest.fixture(scope="module")
def dirty():
    return dirty_stream(xcheck_stream())


@pytest.fixture(scope="module")
def no_fluxgate():
    """No usable fluxgate for the first 30 s (a dead x axis), then the axis lives."""
    s = xcheck_stream(segment=XCHECK["segment"] + [{"duration_s": 12.0, "rpm": 50.0}])
    mag = s.mag.copy()
    mag[s.time < 30.0, 0] = 7.5
    return replace_stream(s, mag=mag, md=None)


@pytest.fixture(scope="module")
def dead_later():
    s = xcheck_stream()
    mag = s.mag.copy()
    mag[1500:, 1] = -3.0
    return replace_stream(s, mag=mag)


# ------------------------------------------------------------------ the offline method
@pytest.mark.parametrize("name", SCENARIOS)
def test_shipped_scenarios_match_the_reference(shipped, name):
    stream = shipped[name]
    _match(_run(stream, compiled=False), _run(stream), name)


@pytest.mark.parametrize("case", ["dirty", "no_fluxgate", "dead_later", "dead_always"])
def test_dirty_streams_match_the_reference(dirty, no_fluxgate, dead_later, case):
    if case == "dead_always":
        s = xcheck_stream()
        mag = s.mag.copy()
        mag[:, 0] = 7.5
        stream = replace_stream(s, mag=mag, md=None)
    else:
        stream = {"dirty": dirty, "no_fluxgate": no_fluxgate, "dead_later": dead_later}[case]
    ref = _run(stream, compiled=False)
    got = _run(stream)
    _match(ref, got, case)
    statuses = set("+".join(got["status"]).split("+"))
    if case == "dirty":
        assert {"nan_reading", "saturated", "time_gap", "outlier"} <= statuses
    elif case == "dead_always":
        assert {"mag_dead_axis", "no_heading"} <= statuses  # neither pass has a heading
    else:
        assert "mag_dead_axis" in statuses  # the other pass gives the heading


def test_paper_settings_and_blocks(dirty):
    s = PaperSettings()  # the paper's M2 form (rotation), no axial bias state, lsq radius 'field'
    _match(_run(dirty, s, compiled=False), _run(dirty, s), "paper settings")
    # blocks (spilled to disk): the compiled path over blocks == the reference over blocks
    _match(_run(dirty, compiled=False, blocks=700), _run(dirty, blocks=700), "blocks")


def test_imu_profile_matches_the_reference(dirty):
    # the backward pass takes 1 − gyro_step_weight (the other sample of each step) in both paths
    s = PaperSettings.nearbit()
    s = s.replace(accel_assist=s.accel_assist.replace(gain=0.02, gyro_step_weight=1.0),
                  kf1=s.kf1.replace(noise_of_assisted_reading=True, gyro_step_weight=1.0))
    _match(_run(dirty, s, compiled=False), _run(dirty, s), "imu profile")


def test_fully_python_reference(dirty):
    stream = dirty.slice(0, 1500)
    _match(_run(stream, compiled=False, pure=True), _run(stream), "pure python")


def test_near_vertical_and_along_field_rows():
    # near vertical (no azimuth, no GTF), then the tool axis along the field (no MTF)
    stream = xcheck_stream(initial={"inclination_deg": 0.4, "azimuth_deg": 0.0, "toolface_deg": 40.0},
                          segment=[{"duration_s": 8.0, "rpm": 60.0},
                                   {"duration_s": 8.0, "rpm": 60.0, "inclination_deg": 29.0, "azimuth_deg": 175.5,
                                    "ramp_s": 4.0}])
    ref = _run(stream, compiled=False)
    got = _run(stream)
    _match(ref, got, "vertical / along")
    statuses = set("+".join(got["status"]).split("+"))
    assert "near_vertical" in statuses


# ------------------------------------------------------------------ pieces
def test_reopen_rows_equal_mag_state():
    rng = np.random.default_rng(5)
    ref = api._clean(xcheck_stream(), xcheck_stream().reference).reference
    n = 3000
    corr = np.repeat(rng.normal(0.0, 1.0, (60, 4)) * [2.0, 2.0, 0.02, 0.02] + [0, 0, 1, 1], 50, axis=0)
    corr[1000:1100] += 1e-3  # small changes: below the threshold
    corr[2000:2050, 0] = np.nan
    valid = rng.random(n) > 0.2
    valid[:300] = False
    a = PaperPipeline(ref, (0, 0), PaperSettings.nearbit())
    b = PaperPipeline(ref, (0, 0), PaperSettings.nearbit())
    for lo, hi in ((0, 1), (1, 777), (777, 778), (778, 3000)):
        _, want = a._mag_state(corr[lo:hi], valid[lo:hi], np.zeros(hi - lo))
        got = sm._reopen_rows(b, corr[lo:hi], valid[lo:hi])
        np.testing.assert_array_equal(want, got)
        assert (a._corr_prev is None) == (b._corr_prev is None)
        if a._corr_prev is not None:
            np.testing.assert_array_equal(a._corr_prev, b._corr_prev)
    assert 10 < got.sum() + want.sum()


def _random_side(rng, n):
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    a = rng.normal(size=(n, 3, 3)) * rng.uniform(1e-4, 0.2, (n, 1, 1))
    p = a @ np.swapaxes(a, 1, 2) + 1e-8 * np.eye(3)
    return q, p


def test_fuse_equals_fuse_two_filters():
    rng = np.random.default_rng(1)
    n = 400
    q_f, p_f = _random_side(rng, n)
    q_b, p_b = _random_side(rng, n)
    q_b[:100] = q_f[:100] * -1.0  # the same rotation, the other sign
    q_f[100:150] = np.nan
    p_b[150:200, 1, 2] = np.nan
    q_b[190:210] = np.nan
    q_f[200:205] = np.nan
    want_q, want_p = sm.fuse_two_filters(q_f, p_f, q_b, p_b)
    got_q, got_p = np.empty((n, 4)), np.empty((n, 3, 3))
    _smoother.fuse(q_f, p_f, q_b, p_b, got_q, got_p)
    np.testing.assert_array_equal(np.isnan(want_q), np.isnan(got_q))
    np.testing.assert_array_equal(np.isnan(want_p), np.isnan(got_p))
    np.testing.assert_allclose(got_q, want_q, rtol=0, atol=1e-12)
    np.testing.assert_allclose(got_p, want_p, rtol=1e-10, atol=1e-15)


def _pass(stream, s):
    pipe = PaperPipeline(stream.reference, OFFSET, s)
    return _smoother.Pass(pipe.m_n, stream.reference.gravity, pipe.s.kf1, pipe.s.accel_assist)


def _inputs(dirty):
    c = api._clean(dirty, dirty.reference)
    acc = np.where(np.isfinite(c.acc), c.acc, np.nan)
    mag = np.ascontiguousarray(c.mag)
    gap = (c.flags & FLAG_GAP) != 0
    reopen = np.zeros(len(c), bool)
    reopen[[400, 1600]] = True
    return c.time, np.ascontiguousarray(acc), mag, np.ascontiguousarray(c.gyr), gap, reopen


@pytest.mark.parametrize("reverse", [False, True])
def test_pass_update_batch_chunks_state(dirty, reverse):
    s = PaperSettings.nearbit()
    t, acc, mag, gyr, gap, reopen = _inputs(dirty)
    n = len(t)

    def out(m):
        return np.empty((m, 4)), np.empty((m, 3, 3)), np.empty(m, np.int8)

    one = _pass(dirty, s)
    q1, p1, s1 = out(n)
    one.batch(t, acc, mag, gyr, gap, reopen, q1, p1, s1, reverse)
    assert np.isfinite(q1).all(axis=1).sum() > n / 2  # (raw fluxgates: mostly mag_disturbed)
    # update over the rows in the pass's order
    up = _pass(dirty, s)
    order = range(n - 1, -1, -1) if reverse else range(n)
    for k in order:
        sign = -1.0 if reverse else 1.0
        have, q, p, st = up.update(sign * t[k], acc[k], mag[k], sign * gyr[k], bool(gap[k]), bool(reopen[k]))
        assert st == s1[k]
        np.testing.assert_array_equal(np.array(q), q1[k])
        np.testing.assert_array_equal(np.array(p), p1[k].ravel())
    # chunks (in the pass's order), with a state()/restore() into a fresh object between them
    ch = _pass(dirty, s)
    q2, p2, s2 = out(n)
    cuts = [0, 1, 333, 334, 1800, n]
    spans = list(zip(cuts[:-1], cuts[1:]))
    for j, (lo, hi) in enumerate(reversed(spans) if reverse else spans):
        if j == 2:
            fresh = _pass(dirty, s)
            fresh.restore(ch.state())
            ch = fresh
        sl = slice(lo, hi)
        ch.batch(t[sl], acc[sl], mag[sl], gyr[sl], gap[sl], reopen[sl], q2[sl], p2[sl], s2[sl], reverse)
    np.testing.assert_array_equal(q1, q2)
    np.testing.assert_array_equal(p1, p2)
    np.testing.assert_array_equal(s1, s2)
    assert len(ch.state()) == _smoother.Pass.sizeof_state()
    with pytest.raises(ValueError):
        ch.restore(b"x")


def test_smoother_update_equals_batch(dirty):
    s = PaperSettings.nearbit()
    t, acc, mag, gyr, gap, reopen = _inputs(dirty)
    n = len(t)
    f, b = _pass(dirty, s), _pass(dirty, s)
    q_f, p_f, st_f = np.empty((n, 4)), np.empty((n, 3, 3)), np.empty(n, np.int8)
    q_b, p_b, st_b = np.empty((n, 4)), np.empty((n, 3, 3)), np.empty(n, np.int8)
    f.batch(t, acc, mag, gyr, gap, reopen, q_f, p_f, st_f)
    b.batch(t, acc, mag, gyr, gap, reopen, q_b, p_b, st_b, True)
    ref = dirty.reference
    rows = _smoother.Smoother(PaperPipeline(ref, OFFSET, s).m_n, ref.gravity, s.accel_bias_ms2, ref.dip_deg,
                              ref.declination_deg, s.toolface.vertical_inc_deg, s.toolface.along_field_deg)
    flags = np.ascontiguousarray(dirty.flags, np.uint8)
    dead = np.zeros(n, bool)
    dead[100:200] = True
    out, codes = np.empty((8, n)), np.empty(n, np.uint32)
    rows.batch(q_f, p_f, st_f, q_b, p_b, st_b, flags, dead, out, codes)
    for k in range(0, n, 7):
        vals, code = rows.update(q_f[k], p_f[k].ravel(), int(st_f[k]), q_b[k], p_b[k].ravel(), int(st_b[k]),
                                 int(flags[k]), bool(dead[k]))
        assert code == codes[k]
        np.testing.assert_array_equal(np.array(vals), out[:, k])
    assert (codes[100:200] & 512).all() and not (codes[:100] & 512).any()
    fresh = _smoother.Smoother(np.zeros(3), 9.8, 0.0, 0.0, 0.0)
    fresh.restore(rows.state())
    assert fresh.state() == rows.state() and len(rows.state()) == _smoother.Smoother.sizeof_state()
    assert _smoother.STATUS_NAMES == ("nan_reading", "saturated", "time_gap", "outlier", "no_estimate",
                                      "mag_disturbed", "no_heading", "near_vertical", "along_field", "mag_dead_axis")


# ------------------------------------------------------------------ strict C99
@needs_gcc
@pytest.mark.parametrize("single", [False, True])
def test_core_is_strict_c99_without_heap(tmp_path, single):
    obj = tmp_path / "nb_smoother.o"
    r = subprocess.run([GCC, *STRICT, *(SINGLE if single else []), "-c", str(CORE_DIR / "nb_smoother.c"), "-o",
                        str(obj)], capture_output=True, text=True, cwd=tmp_path)
    assert r.returncode == 0, r.stdout + r.stderr
    nm = shutil.which("nm")
    if nm is None:
        pytest.skip("no nm to list the object's symbols")
    undefined = {line.split()[-1] for line in subprocess.run([nm, "-u", str(obj)], capture_output=True,
                                                             text=True).stdout.splitlines() if line.strip()}
    assert not any(x in undefined for x in ("malloc", "calloc", "free", "realloc")), undefined


def test_report_worst_differences():
    # printed with -s: the largest differences seen above
    for k, v in sorted(WORST.items()):
        print(f"{k}: {v:.3g}")

"""The compiled pre-filter cores (nearbit/_core: nb_m3.c, nb_m2.c, nb_kf2.c + the _prefilter
binding) against their Python references (RotationCompensator, FluxgateAssistedAccel,
DepthFilter), on shared simulated streams.

The C types own their state; they are driven with the same inputs as the Python stages and
agree to 1e-9 (relative to the size of the quantity, 1e-9 absolute at least): rotation
offsets, stick-slip, NaN rows of every sensor, gaps and repeated / backward times, survey
stops, every M2 form, the depth filter with the md channel absent, at the stops only, on
every row (noisy) and arriving late. Within the C types the results are exact:
update() == batch(), chunks == one batch, and state()/restore() continues bit for bit.

Skipped when the extension was not built; the strict C99 compiles need gcc.
"""
from __future__ import annotations

import copy
import os
import shutil
import subprocess
from dataclasses import asdict, fields

import numpy as np
import pytest

import nearbit
from nearbit.fusion.accel_assist import AccelAssistSettings
from nearbit.fusion.accel_assist import FluxgateAssistedAccel as PyM2
from nearbit.fusion.kf2 import DepthFilter as PyKF2
from nearbit.fusion.kf2 import DepthFilterSettings
from nearbit.fusion.rotation import RotationCompensationSettings
from nearbit.fusion.rotation import RotationCompensator as PyM3
from nearbit.sim import load_scenario, scenario_from_dict, simulate

from conftest import CORE_DIR, needs_gcc, SINGLE, STRICT, unchecked

try:
    from nearbit._core import _prefilter as C
except ImportError:  # not built (no compiler at install time)
    C = None

needs_core = pytest.mark.skipif(C is None, reason="the compiled pre-filter core (nearbit._core._prefilter) is not built")
RTOL = 1e-9
FORMS = ("gyro", "rotation", "paper", "off")

BASE = {
    "name": "core-prefilter",
    "sample_rate_hz": 100.0,
    "seed": 5,
    "start_md_m": 1200.0,
    "stick_slip_period_s": 1.5,
    "field": {"total_ut": 50.2, "dip_deg": 61.0, "declination_deg": 3.0, "latitude_deg": 48.0},
    "initial": {"inclination_deg": 18.0, "azimuth_deg": 75.0, "toolface_deg": 40.0},
    "sensors": {"accel": {"noise_ms2": 0.01, "bias_ms2": [0.002, -0.003, 0.004], "offset_m": [0.015, -0.006]},
                "mag": {"noise_ut": 0.1, "hard_iron_ut": [0.3, -0.2, 0.0]},
                "gyro": {"noise_dps": 0.05, "bias_dps": [0.05, -0.04, 0.06]}},
    "segment": [
        {"duration_s": 3.0, "rpm": 90.0, "rpm_ramp_s": 1.0, "stick_slip": 0.8, "rop_m_per_h": 60.0,
         "inclination_deg": 22.0, "vibration_g": [1.0, 1.0, 0.4], "wobble_deg": 0.5},
        {"duration_s": 2.0, "static": True, "rpm_ramp_s": 0.5},
        {"duration_s": 4.0, "rpm": 140.0, "stick_slip": 0.5, "rop_m_per_h": 120.0, "azimuth_deg": 80.0,
         "vibration_g": [1.5, 1.5, 0.5], "shock_rate_hz": 1.0, "shock_g": 10.0},
        {"duration_s": 1.5, "static": True, "rpm_ramp_s": 0.5},
        {"duration_s": 3.0, "rpm": 0.0, "rop_m_per_h": 90.0, "vibration_g": [0.3, 0.3, 0.2]},
    ],
}


def _simulate(md_channel="none"):
    d = copy.deepcopy(BASE)
    d["md_channel"] = md_channel
    return simulate(scenario_from_dict(d, "<core-prefilter>"))


@pytest.fixture(scope="module")
def sim():
    return _simulate("all")


def _dirty(stream):
    """A copy of the stream's arrays with NaN rows of each sensor, a gap (rows removed), a
    repeated time and a small step back."""
    t, acc, mag, gyr = (a.copy() for a in (stream.time, stream.acc, stream.mag, stream.gyr))
    acc[50:53] = np.nan  # during the first samples' start-up
    acc[400, 1] = np.nan
    gyr[120:124] = np.nan
    gyr[700, 2] = np.nan
    gyr[701, 0] = np.nan
    mag[200:206] = np.nan
    mag[900, 0] = np.nan
    acc[1000:1002] = np.nan
    mag[1000:1003] = np.nan
    t[600] = t[599]  # a repeated time (dt = 0)
    t[800] = t[799] - 0.002  # a step back
    keep = np.ones(len(t), bool)
    keep[300:340] = False  # 0.4 s lost
    keep[1100:1103] = False
    return t[keep], acc[keep], mag[keep], gyr[keep]


def _clean(stream):
    return stream.time.copy(), stream.acc.copy(), stream.mag.copy(), stream.gyr.copy()


def _close(c, py, what=""):
    """Agreement to RTOL relative to the quantity (1e-9 absolute at least); NaN where NaN."""
    c, py = np.asarray(c, float), np.asarray(py, float)
    assert c.shape == py.shape, what
    np.testing.assert_array_equal(np.isnan(c), np.isnan(py), err_msg=what)
    ok = np.isfinite(py)
    if ok.any():
        scale = max(1.0, float(np.max(np.abs(py[ok]))))
        err = float(np.max(np.abs(c[ok] - py[ok])))
        assert err <= RTOL * scale, f"{what}: max difference {err:.3g} (scale {scale:.3g})"
        return err
    return 0.0


def _m3_update_dts(t):
    """dt of each row as PaperPipeline.update hands it to M3 (t - t_prev, 1e-3 when not > 0)."""
    out = np.empty(len(t))
    prev = np.nan
    for k, tk in enumerate(t):
        dt = 0.0 if not np.isfinite(prev) else tk - prev
        prev = tk
        out[k] = dt if dt > 0 else 1e-3
    return out


def _pipeline_dts(t):
    """dt of each row as PaperPipeline.update hands it to M2 and KF2 (0 on the first row)."""
    return np.diff(t, prepend=t[0])


# ------------------------------------------------------------------ M3
M3_CASES = {
    "both": dict(offset_m=(0.015, -0.006)),
    "rx": dict(offset_m=(0.02, 0.0), rate_tracker_tc_s=0.02),
    "ry": dict(offset_m=(0.0, 0.01), rate_tracker_tc_s=0.2),
    "off": dict(offset_m=(0.0, 0.0)),
}


@needs_core
@pytest.mark.parametrize("dirty", [False, True], ids=["clean", "dirty"])
@pytest.mark.parametrize("case", list(M3_CASES))
def test_m3_equals_python(sim, case, dirty):
    stream, _ = sim
    t, acc, _, gyr = _dirty(stream) if dirty else _clean(stream)
    s = RotationCompensationSettings(**M3_CASES[case])
    py, c = PyM3(s), C.RotationCompensator(s)
    with np.errstate(all="ignore"):  # the repeated time's 0/0 (see the next test)
        out_py = py.batch(acc, gyr, t)
    out_c = c.batch(acc, gyr, t)
    _close(out_c, out_py, "batch")
    assert c.active == py.active and c.t_last == py._t_last or (np.isnan(c.t_last) and np.isnan(py._t_last))
    if py.active:
        assert abs(c.omega - py.omega) <= RTOL * max(1.0, abs(py.omega))
        assert abs(c.omega_dot - py.omega_dot) <= RTOL * max(1.0, abs(py.omega_dot))
        # the compensation is real: stick-slip's tangential term and the centripetal term
        assert np.nanmax(np.abs(out_py - acc)) > 0.05
    else:
        np.testing.assert_array_equal(out_c, acc)
    # the per-sample path with the pipeline's dt
    py, c = PyM3(s), C.RotationCompensator(s)
    dts = _m3_update_dts(t)
    up_py = np.array([py.update(acc[k], gyr[k], dts[k]).copy() for k in range(len(t))])
    up_c = np.array([c.update(acc[k], gyr[k], dts[k]) for k in range(len(t))])
    _close(up_c, up_py, "update")


@needs_core
def test_m3_repeated_time_is_the_reference_nan(sim):
    # a repeated time gives the tracker dt = 0: beta = 0/0 in both, two NaN rows, then a restart
    stream, _ = sim
    t, acc, _, gyr = _dirty(stream)
    s = RotationCompensationSettings(offset_m=(0.015, -0.006))
    with np.errstate(all="ignore"):
        out_py = PyM3(s).batch(acc, gyr, t)
    out_c = C.RotationCompensator(s).batch(acc, gyr, t)
    rep = int(np.flatnonzero(np.diff(t) == 0)[0]) + 1
    assert np.isnan(out_py[rep, :2]).all() and np.isnan(out_c[rep, :2]).all()
    assert np.isfinite(out_c[rep + 2]).all()
    _close(out_c, out_py)


# ------------------------------------------------------------------ M2
@needs_core
@pytest.mark.parametrize("dirty", [False, True], ids=["clean", "dirty"])
@pytest.mark.parametrize("form", FORMS)
def test_m2_equals_python(sim, form, dirty):
    stream, _ = sim
    t, acc, mag, gyr = _dirty(stream) if dirty else _clean(stream)
    with np.errstate(all="ignore"):
        acc = PyM3(RotationCompensationSettings(offset_m=(0.015, -0.006))).batch(acc, gyr, t)
    s = AccelAssistSettings(form=form, gain=0.25, paper_min_ut=3.0)
    with np.errstate(all="ignore"):
        out_py = PyM2(s).batch(acc, mag, gyr, t)
    c = C.FluxgateAssistedAccel(s)
    out_c = c.batch(acc, mag, gyr, t)
    _close(out_c, out_py, "batch")
    assert c.t_last == t[-1]
    if form != "off":
        assert np.nanmax(np.abs(out_py - acc)) > 0.5  # it filters
    # the per-sample path as the pipeline calls it
    dts = _pipeline_dts(t)
    py, c = PyM2(s), C.FluxgateAssistedAccel(s)
    with np.errstate(all="ignore"):
        up_py = np.array([py.update(acc[k], mag[k], gyr[k], dts[k]).copy() for k in range(len(t))])
    up_c = np.array([c.update(acc[k], mag[k], gyr[k], dts[k]) for k in range(len(t))])
    _close(up_c, up_py, "update")
    np.testing.assert_array_equal(c.g, py._g)


@needs_core
@pytest.mark.parametrize("form", ("rotation", "paper", "off"))
def test_m2_without_gyro_equals_python(sim, form):
    # batch(acc, mag): no gyro, no time (the fluxgate forms); t_last stays untouched
    stream, _ = sim
    t, acc, mag, gyr = _dirty(stream)
    s = AccelAssistSettings(form=form, gain=0.1)
    py, c = PyM2(s), C.FluxgateAssistedAccel(s)
    _close(c.batch(acc, mag), py.batch(acc, mag))
    assert np.isnan(c.t_last)
    up_py = np.array([py.update(acc[k], mag[k]).copy() for k in range(len(t))])
    up_c = np.array([c.update(acc[k], mag[k]) for k in range(len(t))])
    _close(up_c, up_py)


@needs_core
def test_m2_paper_guard_and_gain_one(sim):
    stream, _ = sim
    t, acc, mag, gyr = _clean(stream)
    # the paper form's guard is taken on both radial axes (the field crosses zero each turn)
    assert (np.abs(mag[:, 0]) < 3.0).sum() > 20 and (np.abs(mag[:, 1]) < 3.0).sum() > 20
    for form in FORMS:
        s = AccelAssistSettings(form=form, gain=1.0)
        out_c = C.FluxgateAssistedAccel(s).batch(acc, mag, gyr, t)
        _close(out_c, PyM2(s).batch(acc, mag, gyr, t))
        np.testing.assert_allclose(out_c, acc, rtol=0, atol=1e-12)  # κ = 1 passes it through


@needs_core
def test_m2_reset_and_settings_checks():
    c = C.FluxgateAssistedAccel(form="gyro", gain=0.5)
    py = PyM2(AccelAssistSettings(form="gyro", gain=0.5))
    a, m, w = np.array([0.1, 0.2, 9.8]), np.array([20.0, 5.0, 40.0]), np.array([0.0, 0.0, 3.0])
    for obj in (c, py):
        obj.update(a, m, w, 0.01)
        obj.update(a * 1.01, m, w, 0.01)
    np.testing.assert_array_equal(c.g, py._g)
    c.reset()
    py.reset()
    assert np.isnan(c.g).all()
    np.testing.assert_array_equal(c.update(a, m, w, 0.01), py.update(a, m, w, 0.01))
    with pytest.raises(ValueError, match="gyro, rotation, paper or off"):
        C.FluxgateAssistedAccel(form="fluxgate")
    with pytest.raises(ValueError, match=r"\(0, 1\]"):
        C.FluxgateAssistedAccel(gain=0.0)
    with pytest.raises(ValueError, match=r"\(0, 1\]"):
        C.FluxgateAssistedAccel(gain=1.5)
    with pytest.raises(ValueError, match="needs the gyro and the time"):
        C.FluxgateAssistedAccel(form="gyro").batch(np.zeros((2, 3)), np.zeros((2, 3)))
    with pytest.raises(ValueError, match="needs the time"):
        C.FluxgateAssistedAccel().batch(np.zeros((2, 3)), np.zeros((2, 3)), np.zeros((2, 3)))
    assert C.FluxgateAssistedAccel(AccelAssistSettings(form="paper"), gain=0.3).form == "paper"
    assert C.FluxgateAssistedAccel(AccelAssistSettings(form="paper"), gain=0.3).gain == 0.3


# ------------------------------------------------------------------ KF2
def _kf2_inputs(stream, truth, md_mode, dirty):
    """KF2's inputs as the pipeline forms them: a_axial = g cos I − acc_z, KF1's axial
    vibration variance (here a stand-in with tiny and large values), at rest at the stops."""
    rng = np.random.default_rng(7)
    t = stream.time.copy()
    n = len(t)
    a_ax = stream.reference.gravity * np.cos(truth.inclination) - stream.acc[:, 2]
    var = np.where(truth.static, 1e-8, 0.3 + 0.2 * np.sin(t))  # below the 1e-6 floor at the stops
    rest = truth.static.astype(bool).copy()
    md_true = truth.md
    if md_mode == "none":
        md = None
    elif md_mode == "stops":
        md = np.where(rest, md_true, np.nan)
    elif md_mode == "all":
        md = md_true + rng.normal(0.0, 0.01, n)  # noisy: some windows slope backwards
    elif md_mode == "late":
        md = np.where(t >= 4.0, md_true, np.nan)
    else:  # pragma: no cover
        raise ValueError(md_mode)
    if dirty:
        a_ax[[10, 11, 500, 501, 502]] = np.nan
        rest[700:705] = True  # a pause while drilling
        if md is not None:
            md[[620, 621]] = np.nan  # dropped rows of the depth channel
        keep = np.ones(n, bool)
        keep[300:340] = False  # a gap
        t, a_ax, var, rest = t[keep], a_ax[keep], var[keep], rest[keep]
        md = None if md is None else md[keep]
        t[600] = t[599]  # a repeated time
    return t, a_ax, var, md, rest


KF2_SETTINGS = {
    "default": dict(start_md_m=1200.0),
    "sigma": dict(start_md_m=1200.0, accel_sigma_ms2=0.3, rop_window_s=2.0),
    "tight": dict(start_md_m=1200.0, max_rop_m_per_h=50.0, rop_window_s=1.0, jerk_sigma=1e-3, accel_decay_s=0.5),
    "window0": dict(start_md_m=1200.0, rop_window_s=0.0, rop_walk_m_per_h_per_sqrt_s=20.0),
}


@needs_core
@pytest.mark.parametrize("dirty", [False, True], ids=["clean", "dirty"])
@pytest.mark.parametrize("md_mode", ["none", "stops", "all", "late"])
@pytest.mark.parametrize("case", list(KF2_SETTINGS))
def test_kf2_equals_python(sim, case, md_mode, dirty):
    stream, truth = sim
    t, a_ax, var, md, rest = _kf2_inputs(stream, truth, md_mode, dirty)
    s = unchecked(DepthFilterSettings, **KF2_SETTINGS[case])  # window0: rop_window_s = 0, outside the rule
    py, c = PyKF2(s), C.DepthFilter(s)
    md_py, rop_py = py.batch(t, a_ax, var, md, rest)
    md_c, rop_c = c.batch(t, a_ax, var, md, rest)
    _close(md_c, md_py, "md")
    _close(rop_c * 3600.0, rop_py * 3600.0, "rop (m/h)")
    _close(c.x, py.x, "x")
    _close(c.P, py.P, "P")
    assert c.have_depth == py.have_depth == (md_mode != "none")
    assert c.t_last == py._t_last == t[-1]
    assert np.all(rop_c[rest] == 0.0)
    if md_mode in ("stops", "all", "late") and case in ("sigma", "tight"):
        assert rop_py.max() > 0.0  # a rate was learnt (within the 10 s of drilling)
    if case == "tight" and md_mode == "all":
        assert rop_py.max() == pytest.approx(50.0 / 3600.0)  # clipped to max_rop
    # the per-sample path as the pipeline calls it (dt = t − t_prev, 0 first)
    py, c = PyKF2(s), C.DepthFilter(s)
    dts = _pipeline_dts(t)
    mdk = np.full(len(t), np.nan) if md is None else md
    up_py = np.array([py.update(dts[k], a_ax[k], var[k], mdk[k], bool(rest[k])) for k in range(len(t))])
    up_c = np.array([c.update(dts[k], a_ax[k], var[k], mdk[k], bool(rest[k])) for k in range(len(t))])
    _close(up_c[:, 0], up_py[:, 0], "update md")
    _close(up_c[:, 1] * 3600.0, up_py[:, 1] * 3600.0, "update rop")


@needs_core
def test_kf2_scalar_variance_and_nan_variance(sim):
    stream, truth = sim
    t, a_ax, _, md, rest = _kf2_inputs(stream, truth, "none", False)
    s = DepthFilterSettings(start_md_m=1200.0)
    # one variance for every row (np.ndim(accel_var) == 0)
    _close(C.DepthFilter(s).batch(t, a_ax, 0.25, md, rest)[0], PyKF2(s).batch(t, a_ax, 0.25, md, rest)[0])
    # a NaN variance without accel_sigma_ms2: Python's max(nan, 1e-6) keeps the NaN, and so does C
    var = np.full(len(t), 0.25)
    assert not rest[200] and np.isfinite(a_ax[200])
    var[200] = np.nan
    md_py, _ = PyKF2(s).batch(t, a_ax, var, None, rest)
    md_c, _ = C.DepthFilter(s).batch(t, a_ax, var, None, rest)
    _close(md_c, md_py)
    assert np.isnan(md_c[200:]).all() and np.isfinite(md_c[:200]).all()
    # with accel_sigma_ms2 the variance is not read at all
    s = DepthFilterSettings(start_md_m=1200.0, accel_sigma_ms2=0.2)
    assert C.DepthFilter(s).accel_sigma_ms2 == 0.2 and C.DepthFilter().accel_sigma_ms2 is None
    _close(C.DepthFilter(s).batch(t, a_ax, var, None, rest)[0], PyKF2(s).batch(t, a_ax, var, None, rest)[0])
    assert C.DepthFilter(s).update(0.01, 0.1, None) == PyKF2(s).update(0.01, 0.1, None)
    with pytest.raises(TypeError):
        C.DepthFilter().update(0.01, 0.1, None)


# ------------------------------------------------------------------ the shipped field scenario
@pytest.fixture(scope="module")
def field():
    # E3's first stand (stick-slip while rotating, 12 mm accelerometer offset, the depth known
    # at the connection stop from 544 s), 20 Hz; its first 600 s
    return simulate(load_scenario("field"), duration_s=600.0)


@needs_core
def test_field_scenario_chain_equals_python(field):
    """M3 -> M2 (gyro form, the project's) -> KF2 on the shipped field scenario, each stage fed
    the Python reference's previous output."""
    stream, truth = field
    t, acc, mag, gyr = stream.time, stream.acc, stream.mag, stream.gyr
    s3 = RotationCompensationSettings(offset_m=(0.012, 0.0))
    a3 = PyM3(s3).batch(acc, gyr, t)
    _close(C.RotationCompensator(s3).batch(acc, gyr, t), a3, "M3")
    for form in ("rotation", "gyro"):  # (every form on the shorter streams above)
        s2 = AccelAssistSettings(form=form)
        a2 = PyM2(s2).batch(a3, mag, gyr, t)
        _close(C.FluxgateAssistedAccel(s2).batch(a3, mag, gyr, t), a2, form)
    a_ax = stream.reference.gravity * np.cos(truth.inclination) - a2[:, 2]
    rest = truth.static.astype(bool)
    assert rest.any() and np.isfinite(stream.md).any()
    s = DepthFilterSettings(start_md_m=3800.0)
    for md in (None, stream.md):
        py, c = PyKF2(s).batch(t, a_ax, 0.5, md, rest), C.DepthFilter(s).batch(t, a_ax, 0.5, md, rest)
        _close(c[0], py[0], "md")
        _close(c[1] * 3600.0, py[1] * 3600.0, "rop")


# ------------------------------------------------------------------ within C: exact
def _runs(stream, truth):
    """(type, settings, a function running batch over a row slice) of each stage."""
    t, acc, mag, gyr = _dirty(stream)
    tk, a_ax, var, md, rest = _kf2_inputs(stream, truth, "late", True)
    return {
        "m3": (C.RotationCompensator, dict(offset_m=(0.015, -0.006)),
               lambda o, sl: o.batch(acc[sl], gyr[sl], t[sl]), len(t)),
        "m2_gyro": (C.FluxgateAssistedAccel, dict(form="gyro"),
                    lambda o, sl: o.batch(acc[sl], mag[sl], gyr[sl], t[sl]), len(t)),
        "m2_rotation": (C.FluxgateAssistedAccel, dict(form="rotation"),
                        lambda o, sl: o.batch(acc[sl], mag[sl], gyr[sl], t[sl]), len(t)),
        "m2_paper": (C.FluxgateAssistedAccel, dict(form="paper"),
                     lambda o, sl: o.batch(acc[sl], mag[sl], gyr[sl], t[sl]), len(t)),
        "kf2": (C.DepthFilter, dict(start_md_m=1200.0, rop_window_s=1.0),
                lambda o, sl: np.column_stack(o.batch(tk[sl], a_ax[sl], var[sl], md[sl], rest[sl])), len(tk)),
    }


@needs_core
@pytest.mark.parametrize("stage", ["m3", "m2_gyro", "m2_rotation", "m2_paper", "kf2"])
def test_chunks_equal_one_batch_and_state_round_trip(sim, stage):
    stream, truth = sim
    typ, kw, run, n = _runs(stream, truth)[stage]
    whole = run(typ(**kw), slice(None))
    for cuts in ([1], [299, 300], [599, 600, 601], [n // 3, 2 * n // 3], [n - 1]):
        o = typ(**kw)
        edges = [0, *cuts, n]
        parts = [run(o, slice(a, b)) for a, b in zip(edges[:-1], edges[1:])]
        np.testing.assert_array_equal(np.concatenate(parts), whole, err_msg=str(cuts))
    # an empty chunk changes nothing
    o = typ(**kw)
    first = run(o, slice(0, 500))
    before = o.state()
    assert len(run(o, slice(500, 500))) == 0 and o.state() == before
    # state() / restore(): a checkpoint continues bit for bit, in a new object
    assert len(before) == typ.sizeof_state() == o.sizeof_state()
    o2 = typ()
    o2.restore(before)
    assert o2.state() == before
    np.testing.assert_array_equal(np.concatenate([first, run(o2, slice(500, None))]), whole)
    with pytest.raises(ValueError, match="bytes of state"):
        o2.restore(before[:-1])


@needs_core
def test_update_equals_batch(sim):
    """The C step functions driven row by row with the batch's dt give the batch's numbers."""
    stream, truth = sim
    t, acc, mag, gyr = _dirty(stream)
    n = len(t)
    # M3: the first row's dt is time[0] - (time[0] - (time[1] - time[0]))
    o = C.RotationCompensator(offset_m=(0.015, -0.006))
    whole = o.batch(acc, gyr, t)
    o = C.RotationCompensator(offset_m=(0.015, -0.006))
    prev = t[0] - (t[1] - t[0])
    rows = []
    for k in range(n):
        rows.append(o.update(acc[k], gyr[k], t[k] - prev))
        prev = t[k]
    np.testing.assert_array_equal(np.array(rows), whole)
    for form in FORMS:
        whole = C.FluxgateAssistedAccel(form=form).batch(acc, mag, gyr, t)
        o = C.FluxgateAssistedAccel(form=form)
        dts = np.concatenate([[0.0], np.diff(t)])
        rows = [o.update(acc[k], mag[k], gyr[k], dts[k]) for k in range(n)]
        np.testing.assert_array_equal(np.array(rows), whole, err_msg=form)
    tk, a_ax, var, md, rest = _kf2_inputs(stream, truth, "late", True)
    whole = np.column_stack(C.DepthFilter(rop_window_s=1.0).batch(tk, a_ax, var, md, rest))
    o = C.DepthFilter(rop_window_s=1.0)
    dts = np.diff(tk, prepend=tk[0])
    rows = [o.update(dts[k], a_ax[k], var[k], md[k], bool(rest[k])) for k in range(len(tk))]
    np.testing.assert_array_equal(np.array(rows), whole)


@needs_core
def test_pipeline_style_update_then_batch(sim):
    """The pipeline's per-sample path sets t_last after every sample, then a batch continues:
    the C types do what the Python stages do on the same calls."""
    stream, truth = sim
    t, acc, mag, gyr = _dirty(stream)
    tk, a_ax, var, md, rest = _kf2_inputs(stream, truth, "all", False)
    split = 450
    s3 = RotationCompensationSettings(offset_m=(0.015, -0.006))
    s2 = AccelAssistSettings(form="gyro")
    s5 = DepthFilterSettings(start_md_m=1200.0, rop_window_s=1.0)
    outs = []
    for m3, m2, kf2 in ((PyM3(s3), PyM2(s2), PyKF2(s5)), (C.RotationCompensator(s3), C.FluxgateAssistedAccel(s2),
                                                           C.DepthFilter(s5))):
        t_prev = np.nan
        r3, r2, r5 = [], [], []
        for k in range(split):
            dt = 0.0 if not np.isfinite(t_prev) else t[k] - t_prev
            t_prev = t[k]
            a = np.array(m3.update(acc[k], gyr[k], dt if dt > 0 else 1e-3))
            m3._t_last = t[k]
            r3.append(a)
            r2.append(np.array(m2.update(a, mag[k], gyr[k], dt)))
            m2._t_last = t[k]
            dk = 0.0 if k == 0 else tk[k] - tk[k - 1]
            r5.append(kf2.update(dk, a_ax[k], var[k], md[k], bool(rest[k])))
            kf2._t_last = tk[k]
        sl = slice(split, None)
        with np.errstate(all="ignore"):
            b3 = m3.batch(acc[sl], gyr[sl], t[sl])
            b2 = m2.batch(b3, mag[sl], gyr[sl], t[sl])
        b5 = np.column_stack(kf2.batch(tk[sl], a_ax[sl], var[sl], md[sl], rest[sl]))
        outs.append((np.concatenate([r3, b3]), np.concatenate([r2, b2]), np.concatenate([r5, b5])))
    for py, c in zip(*outs):
        _close(c, py)


@needs_core
def test_settings_defaults_and_construction():
    m3, m2, kf2 = C.RotationCompensator(), C.FluxgateAssistedAccel(), C.DepthFilter()
    d3, d2, d5 = RotationCompensationSettings(), AccelAssistSettings(), DepthFilterSettings()
    assert m3.offset_m == tuple(d3.offset_m) and m3.rate_tracker_tc_s == d3.rate_tracker_tc_s
    assert not m3.active and np.isnan(m3.omega) and m3.omega_dot == 0.0 and np.isnan(m3.t_last)
    assert (m2.form, m2.gain, m2.paper_min_ut) == (d2.form, d2.gain, d2.paper_min_ut)
    assert np.isnan(m2.g).all()
    for f in fields(d5):
        assert getattr(kf2, f.name) == getattr(d5, f.name), f.name
    np.testing.assert_array_equal(kf2.x, PyKF2().x)
    np.testing.assert_array_equal(kf2.P, PyKF2().P)
    assert not kf2.have_depth
    # from the Python settings object, keywords overriding it, or keywords alone: the same state
    s = DepthFilterSettings(accel_sigma_ms2=0.4, rop_window_s=3.0)
    a = C.DepthFilter(s)
    b = C.DepthFilter(**asdict(s))
    c = C.DepthFilter(DepthFilterSettings(), accel_sigma_ms2=0.4, rop_window_s=3.0)
    assert a.state() == b.state() == c.state()
    assert C.RotationCompensator(RotationCompensationSettings(offset_m=(0.01, 0.0))).state() == \
        C.RotationCompensator(offset_m=[0.01, 0.0]).state()
    with pytest.raises(TypeError, match="unexpected keyword"):
        C.DepthFilter(rop_window=3.0)
    with pytest.raises(ValueError, match="offset_m"):
        C.RotationCompensator(offset_m=(0.01,))
    # t_last is writable (the pipeline's per-sample path sets it) under both names
    m3._t_last = 5.0
    assert m3.t_last == 5.0
    with pytest.raises(AttributeError):
        m3.omega = 1.0


@needs_core
def test_bad_shapes_are_refused():
    m3 = C.RotationCompensator(offset_m=(0.01, 0.0))
    z3 = np.zeros((10, 3))
    t = np.arange(10) * 0.01
    with pytest.raises(ValueError, match="gyr"):
        m3.batch(z3, z3[:9], t)
    with pytest.raises(ValueError, match="acc"):
        m3.batch(np.zeros((10, 2)), z3, t)
    with pytest.raises(ValueError, match="acc"):
        m3.update([1.0, 2.0], [0.0, 0.0, 1.0], 0.01)
    with pytest.raises(ValueError, match="time"):
        m3.batch(z3, z3, np.zeros((10, 1)))
    assert m3.batch(z3[:0], z3[:0], t[:0]).shape == (0, 3)
    m2 = C.FluxgateAssistedAccel(form="gyro")
    with pytest.raises(ValueError, match="time"):
        m2.batch(z3, z3, z3, t[:9])
    assert m2.batch(z3[:0], z3[:0], z3[:0], t[:0]).shape == (0, 3)
    kf2 = C.DepthFilter()
    with pytest.raises(ValueError, match="accel_var"):
        kf2.batch(t, t, t[:9])
    with pytest.raises(ValueError, match="at_rest"):
        kf2.batch(t, t, t, None, np.zeros(9, bool))
    md, rop = kf2.batch(t[:0], t[:0], 1.0)
    assert md.shape == rop.shape == (0,)
    # lists and non-contiguous views are taken as numpy.asarray takes them
    big = np.zeros((10, 6))
    np.testing.assert_array_equal(m3.batch(big[:, ::2], big[:, 1::2].tolist(), list(t)), np.zeros((10, 3)))


@needs_core
def test_footprint_is_small():
    # firmware budget: the three pre-filter stages together well under 0.5 KiB (double build)
    sizes = [C.RotationCompensator.sizeof_state(), C.FluxgateAssistedAccel.sizeof_state(),
             C.DepthFilter.sizeof_state()]
    assert sum(sizes) <= 512, sizes


# ------------------------------------------------------------------ the cores as plain C
GCC = shutil.which(os.environ.get("CC", "gcc")) or shutil.which("gcc")
LIBM = {"exp", "expf", "pow", "powf", "sin", "sinf", "cos", "cosf", "sincos", "sincosf", "atan2", "atan2f",
        "sqrt", "sqrtf", "fabs", "fabsf", "__stack_chk_fail"}


def _gcc(*args, cwd):
    r = subprocess.run([GCC, *map(str, args)], capture_output=True, text=True, cwd=cwd)
    assert r.returncode == 0, r.stdout + r.stderr
    return r


@needs_gcc
@pytest.mark.parametrize("single", [False, True], ids=["double", "single"])
@pytest.mark.parametrize("core", ["nb_m3", "nb_m2", "nb_kf2"])
def test_core_is_strict_c99_without_heap(tmp_path, core, single):
    obj = tmp_path / f"{core}.o"
    _gcc(*STRICT, *(SINGLE if single else []), "-c", CORE_DIR / f"{core}.c", "-o", obj, cwd=tmp_path)
    nm = shutil.which("nm")
    if nm is None:
        pytest.skip("no nm to list the object's symbols")
    out = subprocess.run([nm, "-u", str(obj)], capture_output=True, text=True).stdout
    undefined = {line.split()[-1] for line in out.splitlines() if line.strip()}
    assert undefined <= LIBM, undefined
    # no mutable static data: no .data / .bss symbols of the object's own
    out = subprocess.run([nm, str(obj)], capture_output=True, text=True).stdout
    assert not [line for line in out.splitlines() if line.split()[-2:-1] and line.split()[-2] in "bBdD"], out


DRIVER = r"""
#include <stdio.h>
#include "nb_m3.h"
#include "nb_m2.h"
#include "nb_kf2.h"
/* stdin: n, then rows t acc[3] mag[3] gyr[3] a_axial md rest; stdout: the state sizes, then per
 * row M3 out[3], M2 (gyro form) out[3], KF2 md rop. Built double and single (NB_SINGLE). */
#define NMAX 2000
static nb_stamp t[NMAX];
static nb_real acc[3 * NMAX], mag[3 * NMAX], gyr[3 * NMAX], aax[NMAX], md[NMAX], o3[3 * NMAX], o2[3 * NMAX];
static nb_real omd[NMAX], orop[NMAX];
static unsigned char rest[NMAX];
int main(void) {
    nb_m3_state m3; /* on the stack: the cores need no heap */
    nb_m2_state m2;
    nb_kf2_state kf2;
    nb_m3_settings s3 = NB_M3_SETTINGS_DEFAULT;
    nb_m2_settings s2 = NB_M2_SETTINGS_DEFAULT;
    nb_kf2_settings s5 = NB_KF2_SETTINGS_DEFAULT;
    long n, k;
    int j, r;
    double v[12];
    if (scanf("%ld", &n) != 1 || n > NMAX) return 2;
    for (k = 0; k < n; ++k) {
        for (j = 0; j < 12; ++j)
            if (scanf("%lf", &v[j]) != 1) return 3;
        if (scanf("%d", &r) != 1) return 3;
        t[k] = v[0];
        for (j = 0; j < 3; ++j) {
            acc[3 * k + j] = (nb_real)v[1 + j];
            mag[3 * k + j] = (nb_real)v[4 + j];
            gyr[3 * k + j] = (nb_real)v[7 + j];
        }
        aax[k] = (nb_real)v[10];
        md[k] = (nb_real)v[11];
        rest[k] = (unsigned char)r;
    }
    s3.offset_m[0] = NB_R(0.015);
    s3.offset_m[1] = NB_R(-0.006);
    s2.form = NB_M2_GYRO;
    s5.start_md_m = NB_R(1200.0);
    s5.rop_window_s = NB_R(1.0);
    nb_m3_init(&m3, &s3);
    nb_m2_init(&m2, &s2);
    nb_kf2_init(&kf2, &s5);
    printf("%d %d %d\n", (int)sizeof m3, (int)sizeof m2, (int)sizeof kf2);
    nb_m3_batch(&m3, n, t, acc, gyr, o3);
    if (nb_m2_batch(&m2, n, o3, mag, gyr, t, o2) != 0) return 4;
    nb_kf2_batch(&kf2, n, t, aax, NULL, NB_R(0.3), md, rest, omd, orop);
    for (k = 0; k < n; ++k)
        printf("%.17g %.17g %.17g %.17g %.17g %.17g %.17g %.17g\n", (double)o3[3 * k], (double)o3[3 * k + 1],
               (double)o3[3 * k + 2], (double)o2[3 * k], (double)o2[3 * k + 1], (double)o2[3 * k + 2],
               (double)omd[k], (double)orop[k]);
    return 0;
}
"""


@needs_gcc
@needs_core
def test_plain_c_api_double_and_single(sim, tmp_path):
    """The C API driven from a C program (as firmware would): the double build gives the
    binding's numbers to the last digit, the single build (float) stays close to them."""
    stream, truth = sim
    t, acc, mag, gyr = _dirty(stream)
    _, a_ax, _, md, rest = _kf2_inputs(stream, truth, "late", False)
    n = len(t)
    a_ax, md, rest = a_ax[:n], md[:n], rest[:n]
    (tmp_path / "driver.c").write_text(DRIVER)
    srcs = [CORE_DIR / f"nb_{c}.c" for c in ("m3", "m2", "kf2")]
    text = f"{n}\n" + "\n".join(
        " ".join(repr(float(x)) for x in (t[k], *acc[k], *mag[k], *gyr[k], a_ax[k], md[k])) + f" {int(rest[k])}"
        for k in range(n)) + "\n"
    results = {}
    for single in (False, True):
        exe = tmp_path / ("single" if single else "double")
        _gcc(*STRICT, *(SINGLE if single else []), "-O2", "-ffp-contract=off", "-I", CORE_DIR,
             tmp_path / "driver.c", *srcs, "-o", exe, "-lm", cwd=tmp_path)
        r = subprocess.run([str(exe)], input=text, capture_output=True, text=True)
        assert r.returncode == 0, r.stderr
        lines = r.stdout.splitlines()
        results[single] = ([int(x) for x in lines[0].split()], np.array([[float(x) for x in ln.split()]
                                                                          for ln in lines[1:]]))
    sizes_d, rows_d = results[False]
    sizes_s, rows_s = results[True]
    assert sizes_d == [C.RotationCompensator.sizeof_state(), C.FluxgateAssistedAccel.sizeof_state(),
                       C.DepthFilter.sizeof_state()]
    assert sum(sizes_s) < sum(sizes_d)
    o3 = C.RotationCompensator(offset_m=(0.015, -0.006)).batch(acc, gyr, t)
    o2 = C.FluxgateAssistedAccel(form="gyro").batch(o3, mag, gyr, t)
    omd, orop = C.DepthFilter(start_md_m=1200.0, rop_window_s=1.0).batch(t, a_ax, 0.3, md, rest)
    ref = np.column_stack([o3, o2, omd, orop])
    np.testing.assert_array_equal(rows_d, ref)
    # float: the accelerometers to a few 1e-5 m/s² of g, the depth to a mm, the rate to 1 m/h
    # (the rate is a least-squares slope of depths ~1200 m over 1 s of drilling)
    np.testing.assert_array_equal(np.isnan(rows_s[:, :6]), np.isnan(ref[:, :6]))
    assert np.nanmax(np.abs(rows_s[:, :3] - ref[:, :3])) < 1e-4
    assert np.nanmax(np.abs(rows_s[:, 3:6] - ref[:, 3:6])) < 1e-4
    assert np.max(np.abs(rows_s[:, 6] - ref[:, 6])) < 1e-3
    assert np.max(np.abs(rows_s[:, 7] - ref[:, 7])) * 3600.0 < 1.0

"""The compiled KF3 core (nearbit/_core: nb_kf3.c + the _kf3 binding) against the Python
reference: TrajectoryUKF and the kf3 helpers (nearbit.fusion.kf3) and the StationDriver
(nearbit.fusion.pipeline), on synthetic KF1-like angle streams and on the angles a real
PaperPipeline run hands to KF3.

The two are the same recursion in a different order of floating-point operations (numpy's
BLAS/LAPACK against plain loops, a Jacobi eigen solver against LAPACK's), so they agree to
rounding: 1e-9 rad on the angles (azimuths compared on the circle), 1e-9 relative on the
covariances. Within the C types the results are exact: update() == batch(), two chunks == one
batch, a restored state() continues exactly. The Python StationDriver's update and batch are
checked to be identical too (the C step follows batch's rows).

Skipped when the extension was not built; the strict C99 compiles need gcc on PATH.
"""
from __future__ import annotations

import copy
import dataclasses
import shutil
import subprocess

import numpy as np
import pytest

import nearbit
from nearbit.fusion import kf3 as py3
from nearbit.fusion import pipeline as pipeline_mod
from nearbit.fusion.kf3 import TrajectoryFilterSettings, TrajectoryUKF
from nearbit.fusion.pipeline import PaperPipeline, StationDriver
from nearbit.sim import scenario_from_dict, simulate
from conftest import CORE_DIR, SINGLE, STRICT

try:
    from nearbit._core import _kf3
except ImportError:  # not built
    _kf3 = None

needs_core = pytest.mark.skipif(_kf3 is None, reason="the compiled KF3 core (nearbit._core._kf3) is not built")

ATOL = 1e-9  # rad
P_RTOL = 1e-9  # relative to the largest element of the covariance
TWO_PI = 2.0 * np.pi


def circ(a, b):
    """|a - b| on the circle (rad), NaN where either is NaN."""
    return np.abs(np.mod(np.asarray(a, float) - np.asarray(b, float) + np.pi, TWO_PI) - np.pi)


def assert_angles(ci, ca, pi, pa, atol=ATOL):
    ci, ca, pi, pa = (np.asarray(v, float) for v in (ci, ca, pi, pa))
    np.testing.assert_array_equal(np.isnan(ci), np.isnan(pi))
    np.testing.assert_array_equal(np.isnan(ca), np.isnan(pa))
    ok = np.isfinite(pi)
    assert np.all(np.abs(ci[ok] - pi[ok]) <= atol), np.max(np.abs(ci[ok] - pi[ok]), initial=0.0)
    ok = np.isfinite(pa)
    assert np.all(circ(ca[ok], pa[ok]) <= atol), np.max(circ(ca[ok], pa[ok]), initial=0.0)
    # both in [0, 2 pi) (a value at 2 pi - tiny on one side is 0 + tiny on the other: the circle)
    assert np.all((ca[ok] >= 0) & (ca[ok] < TWO_PI))


def assert_state(x_c, p_c, x_py, p_py):
    x_c, x_py = np.asarray(x_c, float), np.asarray(x_py, float)
    np.testing.assert_array_equal(np.isnan(x_c), np.isnan(x_py))
    ok = np.isfinite(x_py)
    d = np.where([False, True, False, True], circ(x_c, x_py), np.abs(x_c - x_py))
    assert np.all(d[ok] <= ATOL), d
    p_c, p_py = np.asarray(p_c, float), np.asarray(p_py, float)
    np.testing.assert_array_equal(np.isnan(p_c), np.isnan(p_py))
    if np.isfinite(p_py).all():
        scale = max(np.abs(p_py).max(), 1e-300)
        assert np.abs(p_c - p_py).max() <= P_RTOL * scale, (np.abs(p_c - p_py).max(), scale)


def settings_kw(s: TrajectoryFilterSettings) -> dict:
    return dataclasses.asdict(s)


# ============================================================================ helpers
@needs_core
def test_defaults_are_the_dataclass_defaults():
    assert _kf3.TrajectoryUKF().settings == settings_kw(TrajectoryFilterSettings())
    assert _kf3.StationDriver().settings == settings_kw(TrajectoryFilterSettings())
    u = _kf3.TrajectoryUKF(use_depth=False, station_spacing_m=2.5)
    assert not u.use_depth and u.settings["station_spacing_m"] == 2.5
    assert u.n_stations == 0 and np.isnan(u.x).all() and not u.P.any() and np.isnan(u.last_ds)
    assert np.isnan(u.extrapolate(1.0)).all()
    with pytest.raises(TypeError):
        _kf3.TrajectoryUKF(1.0)  # keyword-only
    with pytest.raises(TypeError):
        _kf3.StationDriver(use_depth=True)  # not a driver setting


@needs_core
def test_helpers_match_python():
    rng = np.random.default_rng(7)
    for _ in range(200):
        inc, azi = rng.uniform(0, np.pi), rng.uniform(-7, 7)
        np.testing.assert_allclose(_kf3.axis(inc, azi), py3.axis(inc, azi), rtol=0, atol=1e-15)
        t = rng.normal(size=3)
        i_c, a_c = _kf3.angles_of(t)
        i_p, a_p = py3.angles_of(t)
        assert abs(i_c - i_p) < 1e-15 and circ(a_c, a_p) < 1e-15
    for t in ([1.0, 0.0, 0.0], [1.0, -0.0, 0.5], [-1.0, -1e-300, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, -1.0]):
        # np.mod's zero is +0 (atan2 gives -0 here), just below 0 is 2 pi - ...: as numpy
        c, p = _kf3.angles_of(np.array(t)), py3.angles_of(np.array(t))
        assert c == p and np.signbit(c[1]) == np.signbit(p[1])
    t0 = py3.axis(0.4, 1.0)
    pairs = [(t0, t0), (t0, py3.axis(0.4 + 1e-10, 1.0)), (t0, py3.axis(0.4 + 2e-9, 1.0)), (t0, -t0),
             (py3.axis(0.0, 0.0), py3.axis(1e-3, 5.0))]
    pairs += [(py3.axis(*rng.uniform(0, 3, 2)), py3.axis(*rng.uniform(0, 3, 2))) for _ in range(50)]
    for a, b in pairs:
        assert abs(_kf3.dogleg(a, b) - py3.dogleg(a, b)) < 1e-15
        for ratio in (0.0, 0.3, 1.0, 10.0):
            np.testing.assert_allclose(_kf3.constant_curvature_step(a, b, ratio),
                                       py3.constant_curvature_step(a, b, ratio), rtol=0, atol=1e-12)
    # extrapolate_arc rows: every branch of the ratio (last_ds <= 0, NaN, since <= 0, clipped
    # at 10) and of the dogleg (zero, below 1e-9, large), a NaN state
    n = 400
    x = np.column_stack([rng.uniform(0, np.pi, n), rng.uniform(0, TWO_PI, n), rng.uniform(0, np.pi, n),
                         rng.uniform(0, TWO_PI, n)])
    x[:40, 2:] = x[:40, :2]
    x[40:60, 2] = x[40:60, 0] + 3e-10
    x[60:80, 2] = x[60:80, 0] + 1e-4
    x[80, 1] = np.nan
    last = rng.uniform(0.1, 2.0, n)
    since = rng.uniform(0.0, 3.0, n)
    last[100:110] = 0.0
    last[110:120] = -1.0
    last[120:130] = np.nan
    since[130:140] = 0.0
    since[140:150] = 50.0
    i_c, a_c = _kf3.extrapolate_arc(x, last, since)
    i_p, a_p = py3.extrapolate_arc(x, last, since)
    assert_angles(i_c, a_c, i_p, a_p, atol=1e-12)
    assert np.isnan(i_c[80]) and np.isfinite(i_c[:80]).all()


# ============================================================================ the UKF
def _station_rows(use_depth, seed=3, n=60):
    """(ds, dt, inc, azi, sig_inc, sig_azi) per station: a curving path whose azimuth wraps
    through 0, with stops (ds 0 and < 0), sigmas below the floor, a near-vertical stretch."""
    rng = np.random.default_rng(seed)
    k = np.arange(n)
    inc = np.radians(20 + 15 * np.sin(k / 12)) + rng.normal(0, 2e-3, n)
    azi = np.mod(np.radians(340 + 2.0 * k) + rng.normal(0, 4e-3, n), TWO_PI)
    inc[40:48] = np.radians([0.8, 0.4, 0.15, 0.05, 0.1, 0.3, 0.6, 1.0])  # near vertical
    azi[40:48] = np.radians([10, 60, 140, 250, 300, 20, 35, 40])
    ds = rng.uniform(0.5, 1.5, n)
    ds[[10, 11, 25]] = 0.0
    ds[30] = -0.3
    dt = rng.uniform(0.8, 1.2, n)
    si = np.full(n, 2e-3)
    sa = np.full(n, 4e-3)
    si[5:8] = 1e-5  # below min_measurement_sigma_deg
    sa[20] = 0.5
    if not use_depth:
        ds = dt.copy()
    return ds, dt, inc, azi, si, sa


@needs_core
@pytest.mark.parametrize("use_depth", [True, False], ids=["depth", "time"])
def test_ukf_stations_match_python(use_depth):
    rows = _station_rows(use_depth)
    s = TrajectoryFilterSettings()
    py = TrajectoryUKF(s, use_depth=use_depth)
    c = _kf3.TrajectoryUKF(use_depth=use_depth, **settings_kw(s))
    for k in range(len(rows[0])):
        args = [float(r[k]) for r in rows]
        py.station(*args)
        c.station(*args)
        assert c.n_stations == py.n_stations
        assert (np.isnan(c.last_ds) and np.isnan(py.last_ds)) or c.last_ds == py.last_ds
        assert_state(c.x, c.P, py.x, py.P)
        for since in (0.0, 0.4, 1.0, 25.0):
            ci, ca = c.extrapolate(since)
            pi, pa = py.extrapolate(since)
            assert_angles([ci], [ca], [pi], [pa])
    # the re-measurement of stops left the station count behind
    assert py.n_stations == len(rows[0]) - (4 if use_depth else 0)


@needs_core
def test_ukf_batch_equals_stations_and_python():
    rows = _station_rows(True, seed=9)
    c1 = _kf3.TrajectoryUKF()
    xs, ps = c1.batch(*rows)
    c2 = _kf3.TrajectoryUKF()
    py = TrajectoryUKF()
    for k in range(len(rows[0])):
        c2.update(*(float(r[k]) for r in rows))
        py.station(*(float(r[k]) for r in rows))
        np.testing.assert_array_equal(xs[k], c2.x)
        np.testing.assert_array_equal(ps[k], c2.P)
        assert_state(xs[k], ps[k], py.x, py.P)
    assert c1.state() == c2.state()


def _same_sigma_set(pc, pp, atol):
    """The point sets agree: x, then each ±column pair in either order (the sign of an
    eigenvector is the solver's choice)."""
    assert np.abs(pc[0] - pp[0]).max() <= atol
    for i in range(4):
        same = max(np.abs(pc[1 + i] - pp[1 + i]).max(), np.abs(pc[5 + i] - pp[5 + i]).max())
        swapped = max(np.abs(pc[1 + i] - pp[5 + i]).max(), np.abs(pc[5 + i] - pp[1 + i]).max())
        assert min(same, swapped) <= atol, (i, same, swapped)


@needs_core
def test_sigma_points_cholesky_match_python():
    rows = _station_rows(True)
    py = TrajectoryUKF()
    c = _kf3.TrajectoryUKF()
    for k in range(12):
        py.station(*(float(r[k]) for r in rows))
        c.station(*(float(r[k]) for r in rows))
    pts, chol = c.sigma_points()
    assert chol
    np.testing.assert_allclose(pts, py._sigma_points(), rtol=0, atol=1e-15)


@needs_core
@pytest.mark.parametrize("case", ["one_negative", "two_negative"])
def test_ukf_eigen_fallback_matches_python(case):
    # P not positive definite: numpy.linalg.cholesky refuses, both take the eigen-decomposition
    # (numpy.linalg.eigh there, the Jacobi solver here) with the eigenvalues floored at 1e-18
    rng = np.random.default_rng(2 if case == "one_negative" else 5)
    v, _ = np.linalg.qr(rng.normal(size=(4, 4)))
    w = np.array([-2e-7, 1e-6, 3e-6, 8e-6]) if case == "one_negative" else np.array([-1e-7, -3e-8, 2e-6, 6e-6])
    p = v @ np.diag(w) @ v.T
    if case == "two_negative":
        p[0, 1] += 1e-9  # unsymmetric: 0.5 (P + P^T) is what is decomposed
    with pytest.raises(np.linalg.LinAlgError):
        np.linalg.cholesky(4.0 * p)
    x = np.array([0.6, 6.25, 0.58, 6.20])
    for use_depth in (True, False):
        py = TrajectoryUKF(use_depth=use_depth)
        c = _kf3.TrajectoryUKF(use_depth=use_depth)
        py.x, py.P, py.n_stations, py.last_ds = x.copy(), p.copy(), 3, 0.8
        c.x, c.P, c.n_stations, c.last_ds = x, p, 3, 0.8
        pts, chol = c.sigma_points()
        assert not chol
        _same_sigma_set(pts, py._sigma_points(), 1e-15)
        py.station(1.0, 1.0, 0.62, 0.02, 2e-3, 4e-3)
        c.station(1.0, 1.0, 0.62, 0.02, 2e-3, 4e-3)
        assert_state(c.x, c.P, py.x, py.P)
        assert c.sigma_points()[1]  # positive definite again after the update
        py.station(1.1, 1.0, 0.63, 0.05, 2e-3, 4e-3)  # and on from there (Cholesky again)
        c.station(1.1, 1.0, 0.63, 0.05, 2e-3, 4e-3)
        assert_state(c.x, c.P, py.x, py.P)


@needs_core
def test_ukf_nan_sigma_and_unknown_last_ds():
    # a NaN 1σ is not floored (Python's max keeps a NaN first argument): the state goes NaN in
    # both; last_ds NaN (a time filter's state handed to the depth filter): ratio 1
    for seq in ([0.01, 0.01, np.nan, 0.01], [0.01, 0.01, 0.01, 0.01]):
        py = TrajectoryUKF()
        c = _kf3.TrajectoryUKF()
        for k, sig in enumerate(seq):
            if k == 2:
                py.last_ds = c.last_ds = np.nan
            py.station(1.0, 1.0, 0.5 + 0.01 * k, 0.1 * k, sig, 0.01)
            c.station(1.0, 1.0, 0.5 + 0.01 * k, 0.1 * k, sig, 0.01)
            assert_state(c.x, c.P, py.x, py.P)
        assert np.isnan(c.x).all() == bool(np.isnan(seq).any())


# ============================================================================ the station driver
def _angles_stream(kind, n=1600, rate=20.0, seed=4):
    """KF1-like per-sample angles: smooth curves with noise, NaN gaps, azimuth through 0/360,
    a stop; md per kind."""
    rng = np.random.default_rng(seed)
    t = 100.0 + np.arange(n) / rate
    u = np.arange(n) / rate
    inc = np.radians(35 + 8 * np.sin(u / 25)) + rng.normal(0, 3e-3, n)
    azi = np.mod(np.radians(355 + 12 * np.sin(u / 18)) + rng.normal(0, 5e-3, n), TWO_PI)
    si = 2e-3 + 1e-3 * np.abs(np.sin(u / 7))
    sa = 4e-3 + 2e-3 * np.abs(np.cos(u / 9))
    md = 2500.0 + 0.2 * u
    md[600:800] = md[600]  # a stop (connection): the depth stands still
    md[800:] -= md[800] - md[600]
    inc[200:230] = np.nan  # a gap of KF1's angles (e.g. no heading)
    azi[500:505] = np.nan
    inc[1000] = np.nan
    if kind == "md_absent":
        md = None
    elif kind == "md_late":
        md[:700] = np.nan  # the depth becomes known during the stop
    elif kind == "md_stops":
        md = np.where((u > 30) & (u < 40) | (u > 60), md, np.nan)  # known, lost, known again
    elif kind == "md_backwards":
        md[900:950] -= np.linspace(0, 1.5, 50)  # a depth correction backwards (ds clipped to 0)
    elif kind == "near_vertical":
        tx, ty = np.sin(np.radians(2.5)) * np.cos(u / 20), 0.003 + 0.0 * u
        inc = np.arctan2(np.hypot(tx, ty), 1.0) + rng.normal(0, 1e-3, n)
        azi = np.mod(np.arctan2(ty, tx) + rng.normal(0, 0.02, n), TWO_PI)
        sa = np.full(n, 0.3)
    elif kind == "late_angles":
        inc[:300] = np.nan  # no angle for 15 s: no station, NaN rows
        md[:100] = np.nan
    elif kind == "fast_time":
        pass  # (settings below: stations every 0.25 s)
    elif kind == "one_station":
        n = 15  # shorter than a station interval: only the first station (n_stations == 1)
        t, md, inc, azi, si, sa = t[:n], md[:n], inc[:n], azi[:n], si[:n], sa[:n]
    elif kind != "md_present":  # pragma: no cover
        raise ValueError(kind)
    return t, md, inc, azi, si, sa


KINDS = ["md_present", "md_absent", "md_late", "md_stops", "md_backwards", "near_vertical", "late_angles",
         "fast_time", "one_station"]


def _settings_for(kind):
    if kind == "fast_time":
        return TrajectoryFilterSettings(station_spacing_s=0.25, station_spacing_m=0.5)
    return TrajectoryFilterSettings()


def _python_rows(s, args, per_sample):
    drv = StationDriver(s)
    if not per_sample:
        return drv.batch(*args), drv
    t, md, *rest = args
    mdv = np.full(len(t), np.nan) if md is None else md
    out = np.array([drv.update(t[k], mdv[k], *(r[k] for r in rest)) for k in range(len(t))]).reshape(-1, 2)
    return (out[:, 0], out[:, 1]), drv


def _assert_driver_state(c, py):
    assert c.active == (None if py.ukf is None else ("depth" if py.ukf is py.ukf_depth else "time"))
    assert c.n == py._n
    np.testing.assert_allclose(c.sum, py._sum, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(c.sig, np.array(py._sig, float))
    np.testing.assert_array_equal([c.t_station, c.md_station], [py._t_station, py._md_station])
    for which, u in (("depth", py.ukf_depth), ("time", py.ukf_time)):
        f = c.filter_state(which)
        assert f["n_stations"] == u.n_stations and f["use_depth"] == u.use_depth
        np.testing.assert_array_equal(f["last_ds"], u.last_ds)
        assert_state(f["x"], f["P"], u.x, u.P)


@needs_core
@pytest.mark.parametrize("kind", KINDS)
def test_driver_matches_python(kind):
    s = _settings_for(kind)
    args = _angles_stream(kind)
    (pi, pa), py = _python_rows(s, args, per_sample=False)
    c = _kf3.StationDriver(**settings_kw(s))
    ci, ca = c.batch(*args)
    assert_angles(ci, ca, pi, pa)
    _assert_driver_state(c, py)
    if kind == "one_station":
        assert py.ukf.n_stations == 1 and np.isfinite(pi).all()
    elif kind == "late_angles":
        assert np.isnan(pi[:300]).all() and np.isfinite(pi[300:]).all()
    else:
        assert py.ukf.n_stations > 30 and np.isfinite(pi).all()
    if kind in ("md_late", "md_stops"):
        assert py.ukf is py.ukf_depth and py.ukf_time.n_stations > 5  # the switch happened
    if kind == "md_absent":
        assert py.ukf is py.ukf_time


@needs_core
@pytest.mark.parametrize("kind", ["md_present", "md_late", "one_station", "late_angles"])
def test_python_update_equals_python_batch_and_c(kind):
    # the Python per-sample path and its batch give the same rows, bit for bit (the row of a
    # station included, and n_stations == 1); the C step equals both
    s = _settings_for(kind)
    args = _angles_stream(kind)
    (bi, ba), _ = _python_rows(s, args, per_sample=False)
    (ui, ua), py = _python_rows(s, args, per_sample=True)
    np.testing.assert_array_equal(ui, bi)
    np.testing.assert_array_equal(ua, ba)
    c = _kf3.StationDriver(**settings_kw(s))
    t, md, *rest = args
    mdv = np.full(len(t), np.nan) if md is None else md
    cu = np.array([c.update(t[k], mdv[k], *(r[k] for r in rest)) for k in range(len(t))])
    assert_angles(cu[:, 0], cu[:, 1], ui, ua)
    _assert_driver_state(c, py)


@needs_core
@pytest.mark.parametrize("kind", ["md_late", "md_stops", "near_vertical"])
def test_c_update_equals_batch_and_chunks_equal_one_batch(kind):
    args = _angles_stream(kind)
    n = len(args[0])
    whole = _kf3.StationDriver()
    wi, wa = whole.batch(*args)
    # per sample
    c = _kf3.StationDriver()
    t, md, *rest = args
    cu = np.array([c.update(t[k], md[k], *(r[k] for r in rest)) for k in range(n)])
    np.testing.assert_array_equal(cu[:, 0], wi)
    np.testing.assert_array_equal(cu[:, 1], wa)
    assert c.state() == whole.state()
    # chunks (a one-row chunk, a cut at a station row, at the switch), mixed with update()
    c = _kf3.StationDriver()
    edges = [0, 1, 2, 333, 700, 701, 1200, n]
    parts = []
    for a, b in zip(edges[:-1], edges[1:]):
        if b - a == 1:
            parts.append(np.array([c.update(*(x[a] for x in args))]))
        else:
            parts.append(np.column_stack(c.batch(*(x[a:b] for x in args))))
    joined = np.concatenate(parts)
    np.testing.assert_array_equal(joined[:, 0], wi)
    np.testing.assert_array_equal(joined[:, 1], wa)
    assert c.state() == whole.state()


@needs_core
def test_state_round_trip():
    args = _angles_stream("md_late")
    k = 777
    whole = _kf3.StationDriver(station_spacing_m=0.7)
    wi, wa = whole.batch(*args)
    a = _kf3.StationDriver(station_spacing_m=0.7)
    a.batch(*(x[:k] for x in args))
    saved = a.state()
    assert len(saved) == _kf3.StationDriver.sizeof_state() == a.sizeof_state()
    b = _kf3.StationDriver()  # other settings: restore brings the saved ones
    b.restore(saved)
    assert b.settings["station_spacing_m"] == 0.7 and b.state() == saved
    bi, ba = b.batch(*(x[k:] for x in args))
    np.testing.assert_array_equal(bi, wi[k:])
    np.testing.assert_array_equal(ba, wa[k:])
    assert b.state() == whole.state()
    with pytest.raises(ValueError):
        b.restore(saved[:-8])
    with pytest.raises(ValueError):
        b.restore(bytes(len(saved)))  # the time filter would have use_depth 0, the depth filter 0 too
    # the UKF alone
    rows = _station_rows(True)
    u = _kf3.TrajectoryUKF()
    u.batch(*(r[:20] for r in rows))
    v = _kf3.TrajectoryUKF(use_depth=False)
    v.restore(u.state())
    assert v.use_depth and len(u.state()) == _kf3.TrajectoryUKF.sizeof_state()
    xs_u, _ = u.batch(*(r[20:] for r in rows))
    xs_v, _ = v.batch(*(r[20:] for r in rows))
    np.testing.assert_array_equal(xs_u, xs_v)
    with pytest.raises(ValueError):
        v.restore(b"\0" * 8)


@needs_core
def test_bad_arguments():
    c = _kf3.StationDriver()
    with pytest.raises(ValueError):
        c.batch(np.zeros(3), None, np.zeros(2), np.zeros(3), np.zeros(3), np.zeros(3))
    with pytest.raises(ValueError):
        c.filter_state("other")
    i, a = c.batch([], None, [], [], [], [])
    assert i.shape == (0,) and a.shape == (0,)
    assert c.active is None and np.isnan(c.update(0.0, np.nan, np.nan, 0.0, 0.0, 0.0)).all()


# ============================================================================ a pipeline run
FIELD = {
    "name": "kf3-xcheck", "sample_rate_hz": 20.0, "seed": 21, "start_md_m": 3000.0,
    "field": {"total_ut": 53.74, "dip_deg": 55.8, "declination_deg": -6.5, "latitude_deg": 39.0},
    "initial": {"inclination_deg": 32.0, "azimuth_deg": 354.0, "toolface_deg": 0.0},
    "sensors": {"accel": {"noise_ms2": 0.005, "offset_m": [0.012, 0.0]},
                "mag": {"noise_ut": 0.05, "hard_iron_ut": [0.4, -0.3, 0.0]},
                "gyro": {"noise_dps": 0.05, "bias_dps": [0.05, -0.04, 0.08]}},
    "segment": [
        {"duration_s": 40.0, "ramp_s": 40.0, "inclination_deg": 36.0, "azimuth_deg": 3.0, "rpm": 60,
         "vibration_g": [1.0, 1.0, 0.5], "rop_m_per_h": 900.0},
        {"duration_s": 10.0, "static": True},
        {"duration_s": 30.0, "ramp_s": 30.0, "inclination_deg": 38.0, "azimuth_deg": 358.0, "rpm": 50,
         "vibration_g": [1.5, 1.5, 0.8], "rop_m_per_h": 600.0},
    ],
}


@needs_core
@pytest.mark.parametrize("md_channel", ["all", "stops", "none"])
def test_pipeline_kf3_inputs_match(md_channel, monkeypatch):
    # the KF1 angles and 1σ a default PaperPipeline (use_kf3) hands to its StationDriver, fed
    # to the Python driver and the C type
    d = copy.deepcopy(FIELD)
    d["md_channel"] = md_channel
    stream, _ = simulate(scenario_from_dict(d, "<kf3-xcheck>"))
    seen = []
    original = pipeline_mod.StationDriver.batch

    def recording(self, *args):
        seen.append(tuple(None if a is None else np.array(a, float) for a in args))
        return original(self, *args)

    monkeypatch.setattr(pipeline_mod.StationDriver, "batch", recording)
    monkeypatch.setenv("NEARBIT_PURE_PYTHON", "1")  # the Python stages, whose calls are recorded
    pipe = PaperPipeline(stream.reference, (0.012, 0.0))
    assert pipe.s.use_kf3
    result = pipe.batch(stream)
    assert len(seen) == 1
    args = seen[0]
    (pi, pa), py = _python_rows(pipe.s.kf3, args, per_sample=False)
    c = _kf3.StationDriver(**settings_kw(pipe.s.kf3))
    ci, ca = c.batch(*args)
    assert_angles(ci, ca, pi, pa)
    _assert_driver_state(c, py)
    assert py.ukf.n_stations > 20 and np.isfinite(pi).mean() > 0.5
    # the azimuth passed through north
    az = np.degrees(pa[np.isfinite(pa)])
    assert (az > 350).any() and (az < 10).any()
    # and the rows are the pipeline's own KF3 inclination where KF1 has a heading
    inc_res = np.radians(np.asarray(result.inc, float))
    ok = np.isfinite(pi) & np.isfinite(args[2])
    np.testing.assert_allclose(inc_res[ok], ci[ok], rtol=0, atol=1e-9)
    if md_channel == "stops":
        assert py.ukf is py.ukf_depth and py.ukf_time.n_stations > 0


# ============================================================================ strict C99


@pytest.mark.skipif(shutil.which("gcc") is None, reason="no gcc on PATH")
@pytest.mark.parametrize("extra", [[], SINGLE], ids=["double", "single"])
def test_core_compiles_strict_c99(tmp_path, extra):
    src = CORE_DIR / "nb_kf3.c"
    out = tmp_path / "nb_kf3.o"
    r = subprocess.run(["gcc", *STRICT, *extra, "-c", str(src), "-o", str(out)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert out.exists()

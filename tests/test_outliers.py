"""Gross errors: one impossible sample must not spoil the rest of a stream, in any method.

60 s of the lab scenario (200 Hz, 1-1.5 g, 20-30 rpm); one reading replaced by a value no
motion of a tool explains. The row is flagged `outlier`, the other sensors of that row carry
on, and every later inclination stays within 0.05° of the same run without the error
(before: 10-100° off for the rest of the run, or blank rows that said `ok`).
"""
from __future__ import annotations

import copy

import numpy as np
import pytest

import nearbit
from nearbit.sim import load_scenario, simulate

METHODS = ("nearbit", "paper", "nearbit-offline", "direct")
ROW = 4000


@pytest.fixture(scope="module")
def lab():
    sc = load_scenario("lab")
    stream, _ = simulate(sc, 60.0)
    offset = tuple(sc.accel.offset_m)
    clean = {m: nearbit.process(stream, method=m, accel_offset_m=offset) for m in METHODS}
    return stream, offset, clean


@pytest.mark.parametrize("channel,axis,value", [
    ("acc", 0, 1e12), ("acc", 0, 1e6), ("acc", 1, 1e308), ("acc", 2, -5e3),
    ("mag", 0, 1e6), ("mag", 2, -1e4), ("gyr", 2, 1000.0), ("gyr", 0, -1e9),
])
@pytest.mark.parametrize("method", METHODS)
def test_one_gross_sample_is_flagged_and_harmless(lab, method, channel, axis, value):
    stream, offset, clean = lab
    bad = copy.deepcopy(stream)
    getattr(bad, channel)[ROW, axis] = value
    res = nearbit.process(bad, method=method, accel_offset_m=offset)
    assert len(res) == len(stream)
    assert "outlier" in res.status[ROW]
    assert sum("outlier" in s for s in res.status) == 1
    after = np.arange(len(stream)) > ROW
    ref = clean[method]
    np.testing.assert_array_equal(np.isfinite(res.inc[after]), np.isfinite(ref.inc[after]))
    assert np.nanmax(np.abs(res.inc[after] - ref.inc[after])) < 0.05
    # a row says ok only with its angles
    ok = np.asarray(res.status) == "ok"
    assert np.isfinite(res.inc[ok]).all()


@pytest.mark.parametrize("method", ["nearbit", "direct"])
def test_a_dead_triad_is_an_outlier_on_every_row_and_the_others_carry_on(lab, method):
    stream, offset, _ = lab
    bad = copy.deepcopy(stream)
    bad.mag[2000:3000] = 0.0  # the magnetometer reads exactly zero for 5 s
    res = nearbit.process(bad, method=method, accel_offset_m=offset)
    flagged = np.array(["outlier" in s for s in res.status])
    assert flagged[2000:3000].all() and not flagged[:2000].any() and not flagged[3000:].any()
    if method == "nearbit":
        # the gyro and accelerometers carry the attitude through the 5 s
        assert np.isfinite(res.inc[2000:3000]).all()


def test_burst_of_gross_samples(lab):
    stream, offset, clean = lab
    bad = copy.deepcopy(stream)
    bad.acc[ROW:ROW + 20, 0] = 1e9
    res = nearbit.process(bad, method="nearbit", accel_offset_m=offset)
    assert all("outlier" in s for s in res.status[ROW:ROW + 20])
    after = np.arange(len(stream)) >= ROW + 20
    assert np.nanmax(np.abs(res.inc[after] - clean["nearbit"].inc[after])) < 0.05


def test_short_collar_on_a_dead_magnetometer_says_so(lab):
    # before: azimuth 0 reported 'ok' on an all-zero magnetometer
    from nearbit.survey.axial import correct_stream

    stream, _, _ = lab
    bad = copy.deepcopy(stream)
    bad.mag[100:200] = 0.0
    res = correct_stream(bad, bad.reference)
    assert all(s == "outlier" for s in res.status[100:200])
    assert np.isnan(res.azi[100:200]).all()
    ok = np.asarray(res.status) == "ok"
    assert np.isfinite(res.inc[ok]).all() and np.isfinite(res.azi[ok]).all()

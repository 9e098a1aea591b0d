"""Statuses that are true, in every method (issue: a row is `ok` only with its angles, and
every other row names its reason).

One 90 s stream at 100 Hz (0.5 g vibration, 30 rpm) walks through every geometry and every
kind of bad sample: 25 s near vertical (inc 0.4°), a hold with the tool axis along the field
(inc 30°, azimuth 0°, dip 60°), a hold at inc 60° azimuth 120° with a 10 s, 10 µT anomaly
(68-78 s), one NaN reading (80 s), one saturated accelerometer (82 s), ten lost samples
(84 s) and one impossible gyro reading (86 s). A second stream has a radial fluxgate dead
from the start.
"""
from __future__ import annotations

import re
import tomllib
from pathlib import Path

import numpy as np
import pytest

import nearbit
from nearbit.sim import simulate
from nearbit.sim.scenario import scenario_from_dict
from nearbit.streams.io import SensorRanges, stream_from_columns
from nearbit.streams.results import STATUS_REASONS

SCENARIO = """
name = "statuses"
sample_rate_hz = 100.0
seed = 5
md_channel = "none"
[field]
total_ut = 50.0
dip_deg = 60.0
[initial]
inclination_deg = 0.4
[sensors.accel]
noise_ms2 = 0.005
[sensors.mag]
noise_ut = 0.05
[sensors.gyro]
noise_dps = 0.05
bias_dps = [0.03, -0.02, 0.05]
[[segment]]
duration_s = 25
inclination_deg = 0.4
rpm = 30
vibration_g = [0.5, 0.5, 0.5]
[[segment]]
duration_s = 25
ramp_s = 8
inclination_deg = 30.0
rpm = 30
vibration_g = [0.5, 0.5, 0.5]
[[segment]]
duration_s = 40
ramp_s = 8
inclination_deg = 60.0
azimuth_deg = 120.0
rpm = 30
vibration_g = [0.5, 0.5, 0.5]
[[anomaly]]
start_s = 68
duration_s = 10
edge_s = 1
field_ned_ut = [0.0, 8.0, 6.0]
"""
NAN_ROW, SAT_ROW, GAP_ROWS, OUTLIER_ROW = 8000, 8200, (8400, 8410), 8600
G = 9.80665
#: the reasons each method must give on this stream
EXPECTED = {
    # the classic formulas on a rotating, vibrating tool: no row is a static survey
    "direct": {"qc_fail", "near_vertical", "along_field", "nan_reading", "saturated", "time_gap", "outlier"},
    "paper": {"ok", "warm_up", "near_vertical", "along_field", "mag_disturbed", "nan_reading", "saturated",
              "time_gap", "outlier", "predicted", "trajectory_lag"},
    "nearbit": {"ok", "warm_up", "near_vertical", "along_field", "mag_disturbed", "nan_reading", "saturated",
                "time_gap", "outlier", "predicted"},
    "nearbit-offline": {"ok", "near_vertical", "along_field", "mag_disturbed", "nan_reading", "saturated",
                        "time_gap", "outlier"},
}


def _columns(stream):
    cols = {"time_s": stream.time.copy()}
    for i, a in enumerate("xyz"):
        for name, arr in (("acc", stream.acc), ("mag", stream.mag), ("gyr", stream.gyr)):
            cols[f"{name}_{a}"] = arr[:, i].copy()
    return cols


@pytest.fixture(scope="module")
def walk():
    stream, truth = simulate(scenario_from_dict(tomllib.loads(SCENARIO)))
    cols = _columns(stream)
    cols["acc_x"][NAN_ROW] = np.nan
    cols["acc_y"][SAT_ROW] = 16 * G
    cols["gyr_z"][OUTLIER_ROW] = 1000.0
    keep = np.ones(len(stream.time), bool)
    keep[GAP_ROWS[0]:GAP_ROWS[1]] = False
    damaged, report = stream_from_columns({k: v[keep] for k, v in cols.items()},
                                          ranges=SensorRanges(accel=16 * G))
    assert len(report.warnings) == 1  # one line counting NaN, saturation and the gap
    results = {m: nearbit.process(damaged, method=m, reference=stream.reference) for m in nearbit.api.METHODS}
    return damaged, truth, keep, results


def _reasons(status):
    return set(r for s in status for r in s.split("+"))


@pytest.mark.parametrize("method", nearbit.api.METHODS)
def test_every_status_of_every_method_is_true(walk, method):
    damaged, truth, keep, results = walk
    res = results[method]
    status = np.asarray(res.status, dtype=object)
    assert len(status) == len(damaged.time)
    reasons = _reasons(status)
    assert reasons <= set(STATUS_REASONS), reasons - set(STATUS_REASONS)
    assert EXPECTED[method] <= reasons, EXPECTED[method] - reasons
    angles = np.vstack([res.inc, res.azi, res.gtf, res.mtf]).T
    ok = status == "ok"
    # ok: all four angles, in range
    assert np.isfinite(angles[ok]).all()
    assert (res.inc[ok] >= 0).all() and (res.inc[ok] <= 180).all()
    assert ((angles[ok][:, 1:] >= 0) & (angles[ok][:, 1:] < 360)).all()
    # a row without inclination is never ok and says why
    no_inc = ~np.isfinite(res.inc)
    assert not (no_inc & ok).any()
    # near vertical: no azimuth or gravity toolface; along the field: no magnetic toolface
    vertical = np.array(["near_vertical" in s for s in status])
    along = np.array(["along_field" in s for s in status])
    assert np.isnan(res.azi[vertical]).all() and np.isnan(res.gtf[vertical]).all()
    assert np.isnan(res.mtf[along]).all()
    # each bad sample names its reason on its own row (row numbers after the 10 lost samples)
    gap_row = GAP_ROWS[0]
    for row, reason in ((NAN_ROW, "nan_reading"), (SAT_ROW, "saturated"), (gap_row, "time_gap"),
                        (OUTLIER_ROW - 10, "outlier")):
        assert reason in status[row].split("+"), (row, status[row])
    for reason in ("nan_reading", "saturated", "time_gap", "outlier"):
        assert sum(reason in s for s in status) == 1


@pytest.mark.parametrize("method", ["direct", "paper", "nearbit", "nearbit-offline"])
def test_ok_rows_deserve_it(walk, method):
    # never a confident wrong answer: an ok angle is within 4σ of the truth (4σ: 1 row in
    # 16,000 of a Gaussian; σ of the row, at least 0.1°); nearbit's inclination on disturbed
    # rows is as good (a gravity quantity)
    damaged, truth, keep, results = walk
    res = results[method]
    status = np.asarray(res.status, dtype=object)
    ok = status == "ok"
    assert (ok.sum() == 0) == (method == "direct")
    if method == "direct":
        return
    inc_true = np.degrees(truth.inclination[keep])
    inc_err = np.abs(res.inc - inc_true)
    azi_err = np.abs((res.azi - np.degrees(truth.azimuth[keep]) + 180) % 360 - 180)
    sig_inc = np.maximum(res.extra["inc_sigma_deg"], 0.1)
    sig_azi = np.maximum(res.extra["azi_sigma_deg"], 0.1)
    assert (inc_err[ok] <= 4 * sig_inc[ok]).all(), np.max(inc_err[ok] / sig_inc[ok])
    assert (azi_err[ok] <= 4 * sig_azi[ok]).all(), np.max(azi_err[ok] / sig_azi[ok])
    if method != "paper":  # the seed's method has no protection of its own (README)
        disturbed = np.array(["mag_disturbed" in s for s in status])
        assert disturbed.sum() > 900
        assert (inc_err[disturbed] <= 4 * sig_inc[disturbed]).all()
        assert np.max(inc_err[disturbed]) < 0.5


def test_direct_rows_of_a_static_survey_are_ok():
    data = tomllib.loads(SCENARIO)
    data["segment"] = [{"duration_s": 5, "inclination_deg": 40.0, "azimuth_deg": 200.0, "static": True}]
    data["anomaly"] = []
    data["initial"] = {"inclination_deg": 40.0, "azimuth_deg": 200.0}
    stream, truth = simulate(scenario_from_dict(data))
    res = nearbit.process(stream, method="direct")
    ok = np.asarray(res.status) == "ok"
    assert ok.mean() > 0.99
    assert np.max(np.abs(res.inc[ok] - np.degrees(truth.inclination[ok]))) < 0.2


@pytest.mark.parametrize("method", ["paper", "nearbit", "nearbit-offline"])
def test_a_dead_fluxgate_from_the_start_leaves_inclination_and_gravity_toolface(walk, method):
    # the y fluxgate is stuck for the whole run: every row names it, none says ok, and the
    # accelerometers and gyro carry on alone (aligned on gravity after align_wait_s): an
    # inclination and a gravity toolface within 4σ of the truth, no azimuth, no magnetic
    # toolface ('no_heading')
    stream, truth = simulate(scenario_from_dict(tomllib.loads(SCENARIO)), 40.0)
    cols = _columns(stream)
    cols["mag_y"][:] = 12.5  # stuck: does not vary while the tool turns
    dead, _ = stream_from_columns(cols)
    res = nearbit.process(dead, method=method, reference=stream.reference)
    status = np.asarray(res.status, dtype=object)
    assert _reasons(status) <= set(STATUS_REASONS)
    assert not (status == "ok").any()
    t = dead.time
    late = t >= 10.0  # found dead within the first revolutions
    assert all("mag_dead_axis" in s for s in status[late])
    have = np.isfinite(res.inc)
    assert have[t >= 32.0].all()  # align_wait_s 20 s + align_max_s 10 s (online)
    assert all("no_heading" in s for s in status[have])
    assert np.isnan(res.azi).all() and np.isnan(res.mtf).all()
    inc_err = np.abs(res.inc - np.degrees(truth.inclination))
    sig = np.maximum(res.extra["inc_sigma_deg"], 0.1)
    assert (inc_err[have] <= 4 * sig[have]).all(), np.nanmax(inc_err / sig)
    hold = t >= 34.0  # inc 30°, 1 s after the ramp
    gtf_err = np.abs((res.gtf - np.degrees(truth.gtf) + 180) % 360 - 180)
    assert np.nanmax(inc_err[hold]) < 2.5 and np.nanmax(gtf_err[hold]) < 6.0
    assert (gtf_err[hold] <= 4 * res.extra["gtf_sigma_deg"][hold]).all()


def test_the_readme_explains_every_status():
    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text(encoding="utf-8")
    table = set(re.findall(r"^\| `([a-z_]+)` \|", readme, flags=re.M))
    assert table == set(STATUS_REASONS)

"""Magnetic disturbances in the simulator: field anomalies fixed in space (by measured depth or
by time) and steps of the drill string's magnetisation (scenarios/README.md).

Noise-free runs give B_b = S·C_bnᵀ(m_n + d_n(md)) + h + Δh(t) to 1e-9 with raised-cosine
edges, exactly zero outside; the disturbances draw no random numbers, so the same scenario
without them has the same noise and differs only by Δb where the truth says so; the shipped
``disturbance`` scenario has the timeline its README states.
"""
from __future__ import annotations

import copy

import numpy as np
import pytest

from nearbit.conventions import dcm_from_quat, earth_field_ned
from nearbit.sim import ScenarioError, load_scenario, scenario_from_dict, simulate
from nearbit.sim.simulate import DISTURBED_UT

#: drilling at 360 m/h (0.1 m/s; md = 1000 + 0.1 (t − 0.5) after the 1 s ramp), rotating,
#: then a 2 s stop
DRILL = [{"duration_s": 4.0, "rpm": 60.0, "rpm_ramp_s": 1.0, "rop_m_per_h": 360.0, "wobble_deg": 0.5,
          "inclination_deg": 40.0, "azimuth_deg": 75.0},
         {"duration_s": 2.0, "static": True, "rpm_ramp_s": 0.5}]
START = {"start_md_m": 1000.0, "initial": {"inclination_deg": 38.0, "azimuth_deg": 70.0}}


def raised_cosine(x, lo, hi, edge):
    """Expected weight: 0 outside [lo, hi), ½(1 − cos πu) on the edges inside it, 1 between."""
    w = np.zeros_like(x)
    w[(x >= lo + edge) & (x <= hi - edge)] = 1.0
    up = (x > lo) & (x < lo + edge)
    w[up] = 0.5 * (1 - np.cos(np.pi * (x[up] - lo) / edge))
    down = (x > hi - edge) & (x < hi)
    w[down] = 0.5 * (1 - np.cos(np.pi * (hi - x[down]) / edge))
    return w


def earth_and_attitude(sc, truth):
    cbn = dcm_from_quat(truth.quaternion)
    m_n = earth_field_ned(sc.total_ut, np.radians(sc.dip_deg), np.radians(sc.declination_deg))
    return cbn, m_n


def test_anomaly_is_added_in_the_navigation_frame_at_the_tools_depth(scenario):
    """Drilling through a 0.2 m anomaly (0.05 m edges) and stopping inside a second one: the
    fluxgates read C_bnᵀ(m_n + w(md)·d) to 1e-9, with w the raised cosine of the true md;
    exactly the Earth field outside; constant while stopped in it."""
    _, base = simulate(scenario(START, segments=DRILL))
    stop_md = base.md[-1]
    d1, d2 = np.array([1.5, -2.5, 3.0]), np.array([0.0, 4.0, -1.0])
    sc = scenario({**START, "anomaly": [
        {"md_m": 1000.2, "length_m": 0.2, "edge_m": 0.05, "field_ned_ut": list(d1)},
        {"md_m": stop_md, "length_m": 0.1, "edge_m": 0.02, "field_ned_ut": list(d2), "label": "stopped here"},
    ]}, segments=DRILL)
    stream, truth = simulate(sc)
    assert np.array_equal(truth.md, base.md) and np.array_equal(truth.quaternion, base.quaternion)
    cbn, m_n = earth_and_attitude(sc, truth)
    w1 = raised_cosine(truth.md, 1000.1, 1000.3, 0.05)
    w2 = raised_cosine(truth.md, stop_md - 0.05, stop_md + 0.05, 0.02)
    d_n = w1[:, None] * d1 + w2[:, None] * d2
    expect = np.einsum("nji,nj->ni", cbn, m_n + d_n)
    assert np.abs(stream.mag - expect).max() < 1e-9
    assert np.abs(truth.anomaly_n - d_n).max() < 1e-9  # md ~ 1000 m: its rounding times the edge slope
    # the tool passes through the first one while drilling: t 1.5-3.5 s, full from 2.0 to 3.0 s
    t = truth.time
    inside = (t > 2.05) & (t < 2.95)
    assert np.all(w1[inside] == 1.0) and np.abs(truth.anomaly_n[inside] - d1).max() < 1e-12
    j = int(np.argmin(np.abs(t - 2.5)))  # a sample in the middle of the first anomaly
    assert np.abs(stream.mag[j] - cbn[j].T @ (m_n + d1)).max() < 1e-9
    assert np.linalg.norm(stream.mag[j] - truth.field_b[j]) == pytest.approx(np.linalg.norm(d1), rel=1e-12)
    # zero outside, exactly: the reading is the Earth field's
    outside = (w1 == 0.0) & (w2 == 0.0)
    assert outside.sum() > 150 and (t[outside] < 1.5).any() and ((t[outside] > 3.5) & (t[outside] < 4.0)).any()
    assert np.array_equal(stream.mag[outside], truth.field_b[outside])
    assert np.all(truth.columns()["mag_anomaly_ut"][outside] == 0.0)
    # smooth edges: half strength at the middle of each edge, small steps between samples
    # (at most the raised cosine's slope π/(2·edge) · Δmd), no jump anywhere
    a = truth.columns()["mag_anomaly_ut"]
    md_mid = 1000.125
    k = int(np.argmin(np.abs(truth.md - md_mid)))
    assert a[k] == pytest.approx(0.5 * np.linalg.norm(d1), abs=np.linalg.norm(d1) * np.pi / 0.1 * 0.001)
    first = t < 3.7  # the second anomaly (0.02 m edges) starts at 3.75 s
    dmd = np.abs(np.diff(truth.md))
    steps = np.abs(np.diff(a))[first[1:]]
    assert steps.max() <= np.linalg.norm(d1) * np.pi / (2 * 0.05) * dmd.max() * (1 + 1e-9)
    assert steps.max() < 0.1 * np.linalg.norm(d1)
    # stopped inside the second one: it stays, at full strength
    stop = t > 4.6
    assert np.ptp(truth.md[stop]) == 0.0
    assert np.abs(truth.anomaly_n[stop] - d2).max() < 1e-12
    assert np.all(truth.mag_disturbed[stop])


def test_soft_iron_acts_on_the_anomaly_hard_iron_does_not(scenario):
    """B_b = S·C_bnᵀ(m_n + d_n) + h: the tool's soft iron responds to the whole external field."""
    soft = [[1.05, 0.02, 0.0], [0.01, 0.97, 0.0], [0.0, 0.03, 1.0]]
    hard = [2.0, -1.0, 0.5]
    d = np.array([3.0, 1.0, -2.0])
    sc = scenario({**START, "anomaly": [{"md_m": 1000.2, "length_m": 0.2, "edge_m": 0.05, "field_ned_ut": list(d)}]},
                  segments=DRILL, mag={"soft_iron": soft, "hard_iron_ut": hard, "axial_ut": 0.6})
    stream, truth = simulate(sc)
    cbn, m_n = earth_and_attitude(sc, truth)
    h = np.array(hard) + [0.0, 0.0, 0.6]
    expect = np.einsum("nji,nj->ni", cbn, m_n + truth.anomaly_n) @ np.array(soft).T + h
    assert np.abs(stream.mag - expect).max() < 1e-9
    db = np.einsum("nji,nj->ni", cbn, truth.anomaly_n) @ np.array(soft).T
    assert np.abs(truth.disturbance_b - db).max() < 1e-12
    assert np.abs(truth.anomaly_n).max() == pytest.approx(3.0)


def test_time_defined_anomaly(scenario):
    """start_s/duration_s/edge_s: the anomaly acts by time, wherever the tool is (here while
    it is stopped: the time form is not tied to depth)."""
    d = np.array([0.0, 0.0, 5.0])
    sc = scenario({**START, "anomaly": [{"start_s": 4.5, "duration_s": 1.0, "edge_s": 0.25, "field_ned_ut": list(d)}]},
                  segments=DRILL)
    stream, truth = simulate(sc)
    w = raised_cosine(truth.time, 4.5, 5.5, 0.25)
    assert np.abs(truth.anomaly_n - w[:, None] * d).max() < 1e-12
    cbn, m_n = earth_and_attitude(sc, truth)
    assert np.abs(stream.mag - np.einsum("nji,nj->ni", cbn, m_n + truth.anomaly_n)).max() < 1e-9
    assert np.all(w[(truth.time >= 4.75) & (truth.time <= 5.25)] == 1.0)
    assert np.ptp(truth.md[truth.time > 4.5]) == 0.0  # the tool does not move meanwhile


def test_magnetisation_step_appears_in_the_tool_frame(scenario):
    """A step at 1.0 s (no ramp) and a ramped one at 2.0-2.5 s add Δh to the hard iron in the
    tool frame: mag − C_bnᵀ m_n = h + Δh(t) on a rotating tool, the MTF error it causes turns
    with the toolface; no anomaly, so mag_anomaly_ut stays 0 while mag_disturbed is set."""
    h0 = np.array([0.4, -0.3, 0.6])
    s1, s2 = np.array([0.0, 0.0, 1.5]), np.array([0.8, -0.6, 0.2])
    segs = [{"duration_s": 3.5, "rpm": 90.0, "rpm_ramp_s": 0.5, "inclination_deg": 40.0, "azimuth_deg": 75.0}]
    sc = scenario({"initial": {"inclination_deg": 40.0, "azimuth_deg": 75.0}, "magnetisation_step": [
        {"time_s": 1.0, "hard_iron_ut": list(s1)},
        {"time_s": 2.0, "hard_iron_ut": list(s2), "ramp_s": 0.5},
    ]}, segments=segs, mag={"hard_iron_ut": [0.4, -0.3, 0.0], "axial_ut": 0.6})
    stream, truth = simulate(sc)
    t = truth.time
    offset = stream.mag - truth.field_b  # the Earth field as the tool sees it, removed
    u = np.clip((t - 2.0) / 0.5, 0.0, 1.0)
    expect = h0 + (t >= 1.0)[:, None] * s1 + (0.5 * (1 - np.cos(np.pi * u)))[:, None] * s2
    assert np.abs(offset - expect).max() < 1e-12
    assert not truth.disturbance_b[t < 1.0].any()  # exactly the initial iron before the first step
    assert np.abs(offset[t >= 2.5] - (h0 + s1 + s2)).max() < 1e-12
    # the step is in the tool frame: constant there while the tool turns (by > 1 revolution)
    late = t >= 2.5
    assert np.ptp(np.degrees(np.unwrap(truth.gtf[late]))) > 360.0
    assert np.ptp(offset[late], axis=0).max() < 1e-12
    # truth: no anomaly, disturbed from the first step on
    cols = truth.columns()
    assert np.all(cols["mag_anomaly_ut"] == 0.0)
    assert np.array_equal(cols["mag_disturbed"].astype(bool), t >= 1.0)
    assert cols["mag_disturbance_ut"][-1] == pytest.approx(np.linalg.norm(s1 + s2), rel=1e-12)


def test_truth_columns_only_with_disturbances(scenario):
    """Without disturbances the truth has exactly its former columns (shipped outputs keep
    their bytes); with them it gains mag_anomaly_ut, mag_disturbance_ut, mag_disturbed."""
    former = ["time_s", "inc_deg", "azi_deg", "gtf_deg", "mtf_deg", "md_m", "rpm", "steady_s", "segment",
              "static", "q0", "q1", "q2", "q3"]
    _, plain = simulate(scenario(START, segments=DRILL))
    assert list(plain.columns()) == former and plain.anomaly_n is None and plain.mag_disturbed is None
    d = [0.0, 2.0, 0.0]
    sc = scenario({**START, "anomaly": [{"md_m": 1000.2, "length_m": 0.2, "edge_m": 0.05, "field_ned_ut": d}]},
                  segments=DRILL)
    _, truth = simulate(sc)
    cols = truth.columns()
    assert list(cols) == former + ["mag_anomaly_ut", "mag_disturbance_ut", "mag_disturbed"]
    w = raised_cosine(truth.md, 1000.1, 1000.3, 0.05)
    assert np.abs(cols["mag_anomaly_ut"] - 2.0 * w).max() < 1e-9
    assert np.abs(cols["mag_disturbance_ut"] - 2.0 * w).max() < 1e-9  # no soft iron: |Δb| = |d|
    assert cols["mag_disturbed"].dtype == np.int8
    assert np.array_equal(cols["mag_disturbed"] == 1, 2.0 * w > DISTURBED_UT)
    assert 0 < (cols["mag_disturbed"] == 1).sum() < (w > 0).sum()  # the edges' feet are below 0.05 µT
    # an anomaly the run never reaches still gives the columns, all zero, and the same readings
    far = scenario({**START, "anomaly": [{"md_m": 2000.0, "length_m": 1.0, "field_ned_ut": d}]}, segments=DRILL)
    s_far, t_far = simulate(far)
    s_plain, _ = simulate(scenario(START, segments=DRILL))
    assert np.array_equal(s_far.mag, s_plain.mag)
    assert not t_far.columns()["mag_disturbed"].any() and not t_far.columns()["mag_anomaly_ut"].any()


@pytest.fixture(scope="module")
def shipped():
    """The shipped disturbance scenario, and the same without its disturbances."""
    sc = load_scenario("disturbance")
    quiet = copy.deepcopy(sc)
    quiet.anomalies, quiet.magnetisation_steps = [], []
    return sc, simulate(sc), quiet, simulate(quiet)


def test_same_noise_with_and_without_disturbances(shipped):
    """Adding the anomalies and the step changes no random draw: accelerometer, gyro, motion
    identical; fluxgates differ by exactly Δb, nowhere else, and by more than 0.05 µT exactly
    where the truth says disturbed."""
    sc, (stream, truth), quiet, (s0, t0) = shipped
    assert not quiet.has_disturbances and sc.has_disturbances
    assert np.array_equal(stream.acc, s0.acc) and np.array_equal(stream.gyr, s0.gyr)
    assert np.array_equal(truth.quaternion, t0.quaternion) and np.array_equal(truth.md, t0.md)
    diff = stream.mag - s0.mag
    assert np.abs(diff - truth.disturbance_b).max() < 1e-12
    clean = np.linalg.norm(truth.disturbance_b, axis=1) == 0.0
    assert clean.mean() > 0.4
    assert np.array_equal(stream.mag[clean], s0.mag[clean])
    dist = truth.mag_disturbed
    size = np.linalg.norm(diff, axis=1)
    assert np.all(size[dist] > DISTURBED_UT - 1e-12) and np.all(size[~dist] <= DISTURBED_UT + 1e-12)
    # the noise is there (same in both): 0.05 µT per axis
    noise = s0.mag - (truth.field_b + np.array([0.4, -0.3, 0.6]))
    assert noise.std(axis=0) == pytest.approx([0.05] * 3, rel=0.03)
    # truth columns of the run without disturbances: as before
    assert "mag_anomaly_ut" not in t0.columns()


def stretches(mask):
    edges = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(int), [0]])))
    return list(zip(edges[::2], edges[1::2] - 1))


def test_shipped_disturbance_scenario_timeline(shipped):
    """100 Hz, 360 s, drilling and rotating at inclination 36-39°; ≥ 30 s undisturbed first;
    three anomalies of 2, 4 and 6 µT (one mostly vertical, one mostly horizontal) lasting
    tens of seconds, ≥ 40 s apart; a magnetisation step (1.5 µT axial) with ≥ 40 s after it."""
    sc, (stream, truth), _, _ = shipped
    assert sc.sample_rate_hz == 100.0 and sc.duration_s == 360.0 and len(stream) == 36000
    assert (sc.total_ut, sc.dip_deg) == (53.74, 55.8)
    t, md = truth.time, truth.md
    inc = np.degrees(truth.inclination)
    assert 35.0 < inc.min() and inc.max() < 40.0
    assert truth.rpm[t > 5].min() > 40.0 and truth.rpm.max() <= 125.0 + 1e-9  # 60-100 rpm ± stick-slip
    a = truth.columns()["mag_anomaly_ut"]
    spans = stretches(a > 0)
    assert len(spans) == 3
    peaks = [a[i:j + 1].max() for i, j in spans]
    assert peaks == pytest.approx([2.0, 4.0, 6.0], abs=0.01)
    vertical = [abs(x.field_ned_ut[2]) / np.linalg.norm(x.field_ned_ut) for x in sc.anomalies]
    assert vertical[0] > 0.95 and vertical[1] < 0.15
    times = [(t[i], t[j]) for i, j in spans]
    assert np.abs(np.subtract(times, [(43.5, 79.5), (129.0, 174.0), (226.5, 271.5)])).max() <= 0.011
    mds = [(md[i], md[j]) for i, j in spans]
    assert np.abs(np.subtract(mds, [(2402.8, 2405.2), (2408.5, 2411.5), (2415.0, 2418.0)])).max() <= 0.001
    assert times[0][0] >= 30.0
    for (_, end), (start, _) in zip(times, times[1:]):
        assert start - end >= 40.0
    for start, end in times:
        assert 20.0 <= end - start <= 60.0
    # the step: 1.5 µT axial at 312 s, ≥ 40 s of it to the end, ≥ 40 s after the last anomaly
    (step,) = sc.magnetisation_steps
    assert step.hard_iron_ut[2] == 1.5 and step.time_s - times[-1][1] >= 40.0
    assert t[-1] - (step.time_s + step.ramp_s) >= 40.0
    dist = stretches(truth.mag_disturbed)
    assert len(dist) == 4 and t[dist[-1][0]] == pytest.approx(312.23, abs=0.011) and dist[-1][1] == len(t) - 1
    db = truth.columns()["mag_disturbance_ut"]
    assert db[-1] == pytest.approx(np.linalg.norm(step.hard_iron_ut), rel=1e-12)


def test_disturbance_tables_refuse_mistakes():
    base = {"sample_rate_hz": 10, "segment": [{"duration_s": 1}]}
    cases = [
        ({"anomaly": [{"md_m": 10, "length_m": 2}]}, "field_ned_ut .* is required"),
        ({"anomaly": [{"md_m": 10, "length_m": 2, "field_ned_ut": [1, 2]}]}, "field_ned_ut needs 3 numbers"),
        ({"anomaly": [{"md_m": 10, "field_ned_ut": [1, 2, 3]}]}, "md_m and length_m"),
        ({"anomaly": [{"md_m": 10, "length_m": 2, "start_s": 1, "field_ned_ut": [1, 2, 3]}]}, "not both"),
        ({"anomaly": [{"md_m": 10, "length_m": 2, "edge_m": 1.5, "field_ned_ut": [1, 2, 3]}]},
         r"edge_m must be in \[0, length_m/2\]"),
        ({"anomaly": [{"start_s": 1, "duration_s": 0, "field_ned_ut": [1, 2, 3]}]}, "duration_s = 0: must be > 0"),
        ({"anomaly": [{"md_m": 10, "length_m": 2, "field_ned_ut": [1, 2, 3], "strength": 2}]}, "unknown key strength"),
        ({"anomaly": {"md_m": 10}}, r"\[\[anomaly\]\] tables"),
        ({"magnetisation_step": [{"hard_iron_ut": [0, 0, 1]}]}, "time_s is required"),
        ({"magnetisation_step": [{"time_s": 1, "hard_iron_ut": [0, 0, 1], "ramp_s": -1}]}, "ramp_s = -1: must be >= 0"),
        ({"magnetisation_step": [{"time_s": "1", "hard_iron_ut": [0, 0, 1]}]}, "time_s must be a finite number"),
        ({"anomalies": []}, r"unknown key anomalies \(use \[\[anomaly\]\] tables\)"),
    ]
    for extra, match in cases:
        with pytest.raises(ScenarioError, match=match):
            scenario_from_dict({**base, **extra}, "<t>")
    sc = scenario_from_dict({**base, "anomaly": [{"start_s": 0.2, "duration_s": 0.5, "field_ned_ut": [1, 2, 3]}]})
    assert sc.anomalies[0].field_ned_ut == (1.0, 2.0, 3.0) and sc.anomalies[0].md_m is None

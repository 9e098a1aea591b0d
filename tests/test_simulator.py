"""The simulator against the physics of docs/conventions.md.

Noise-free streams give the truth back through the classic formulas; the gyro is the
derivative of the attitude; the lever-arm terms are ω²r and ω̇×r; iron acts in the tool
frame; saturation, quantisation and the Earth rate are applied as documented; the same seed
gives the same bytes.
"""
from __future__ import annotations

import numpy as np
import pytest

from nearbit.conventions import (
    angle_diff_deg, angles_from_quat, dcm_from_quat, earth_field_ned, quat_conjugate, quat_multiply,
    rotvec_from_quat, survey_angles,
)
from nearbit.sim import ScenarioError, load_scenario, scenario_from_dict, shipped_scenarios, simulate
from nearbit.sim.simulate import EARTH_RATE
from nearbit.streams import SensorRanges, read_stream, write_stream

TOL_DEG = 1e-9


def clean_gravity(sc, truth):
    """C_bnᵀ (0, 0, g) from the truth attitude: the reading of a still, centred accelerometer."""
    return np.einsum("nji,j->ni", dcm_from_quat(truth.quaternion), [0.0, 0.0, sc.gravity])


def err(a_deg, b_deg):
    return np.abs(angle_diff_deg(a_deg, b_deg))


def scenario_dict():
    from conftest import NOISE_FREE

    return NOISE_FREE


def test_noise_free_stream_gives_back_the_truth(scenario):
    """Rotation with stick-slip, inclination/azimuth ramps, wobble, a survey stop; declination
    7.25°: the classic formulas on every sample give the truth to 1e-9°."""
    sc = scenario()
    stream, truth = simulate(sc)
    assert len(stream) == 750
    s = survey_angles(stream.acc, stream.mag)
    inc = np.degrees(s["inc"])
    azi = np.degrees(s["azi_mag"]) + sc.declination_deg
    assert np.abs(inc - np.degrees(truth.inclination)).max() < TOL_DEG
    assert err(azi, np.degrees(truth.azimuth)).max() < TOL_DEG
    assert err(np.degrees(s["gtf"]), np.degrees(truth.gtf)).max() < TOL_DEG
    assert err(np.degrees(s["mtf"]), np.degrees(truth.mtf)).max() < TOL_DEG
    assert np.abs(s["gtotal"] - sc.gravity).max() < 1e-12 * sc.gravity
    assert np.abs(s["btotal"] - sc.total_ut).max() < 1e-12 * sc.total_ut
    assert np.abs(np.degrees(s["dip"]) - sc.dip_deg).max() < TOL_DEG
    # the truth angles are those of the full attitude (wobble included) ...
    i, a, t = (np.degrees(x) for x in angles_from_quat(truth.quaternion))
    assert np.abs(i - np.degrees(truth.inclination)).max() < TOL_DEG
    assert err(a, np.degrees(truth.azimuth)).max() < TOL_DEG
    assert err(t, np.degrees(truth.gtf)).max() < TOL_DEG
    # ... which differ from the nominal (wobble-free) attitude by the coning (so this is not
    # trivial): up to the 1.2° wobble amplitude
    segs = [dict(seg, wobble_deg=0.0) for seg in scenario_dict()["segment"]]
    _, nominal = simulate(scenario(segments=segs))
    dev = np.degrees(truth.inclination - nominal.inclination)
    assert 0.6 < np.abs(dev).max() <= 1.2 + 1e-9
    # the tool really turned: gtf covers the circle, and rpm went from 60 up and down to 0
    assert np.ptp(np.degrees(truth.gtf)) > 300
    assert truth.rpm.max() > 110 and truth.rpm[-1] == 0.0


def test_noise_free_southern_hemisphere_near_vertical(scenario):
    sc = scenario({"field": {"dip_deg": -72.0, "declination_deg": -4.0},
                   "initial": {"inclination_deg": 0.3, "azimuth_deg": 200.0}},
                  segments=[{"duration_s": 2.0, "rpm": 30.0, "inclination_deg": 178.5, "azimuth_deg": 10.0}])
    stream, truth = simulate(sc)
    s = survey_angles(stream.acc, stream.mag)
    assert np.abs(np.degrees(s["inc"] - truth.inclination)).max() < TOL_DEG
    assert err(np.degrees(s["azi_mag"]) + sc.declination_deg, np.degrees(truth.azimuth)).max() < TOL_DEG
    assert err(np.degrees(s["gtf"]), np.degrees(truth.gtf)).max() < TOL_DEG
    assert np.degrees(truth.inclination).min() < 0.5 and np.degrees(truth.inclination).max() > 178


def test_gyro_is_the_derivative_of_the_attitude(scenario):
    """rotvec(q(k)⁻¹ ⊗ q(k+1)) / dt against the mean gyro over the step. Both are second-order
    approximations of the mean body rate, so they differ by O(dt²): < 5e-3 rad/s at 100 Hz for
    rates up to 14 rad/s with wobble and stick-slip, and 16x less at 4x the rate."""
    errs = {}
    for fs in (100.0, 400.0):
        sc = scenario({"sample_rate_hz": fs})
        stream, truth = simulate(sc)
        assert np.array_equal(stream.gyr, truth.gyro)  # no gyro errors in this scenario
        dq = quat_multiply(quat_conjugate(truth.quaternion[:-1]), truth.quaternion[1:])
        rate = rotvec_from_quat(dq) * fs
        mean = 0.5 * (stream.gyr[:-1] + stream.gyr[1:])
        errs[fs] = np.linalg.norm(rate - mean, axis=1).max()
        assert np.linalg.norm(mean, axis=1).max() > 12.0
    assert errs[100.0] < 5e-3
    assert 12.0 < errs[100.0] / errs[400.0] < 20.0


def test_gyro_sign_and_axis_on_a_pure_rotation(scenario):
    """Constant 90 rpm about the tool axis: ω = (0, 0, 3π) rad/s; GTF increases (clockwise
    looking downhole)."""
    sc = scenario({"initial": {"inclination_deg": 30.0, "azimuth_deg": 60.0}},
                  segments=[{"duration_s": 2.0, "rpm": 90.0, "rpm_ramp_s": 0.5}])
    stream, truth = simulate(sc)
    steady = truth.time > 0.5
    assert np.abs(stream.gyr[steady] - [0.0, 0.0, 3 * np.pi]).max() < 1e-12
    step = angle_diff_deg(np.degrees(truth.gtf[1:]), np.degrees(truth.gtf[:-1]))[steady[1:]]
    assert np.abs(step - 540.0 / sc.sample_rate_hz).max() < 1e-9  # 90 rpm = 540 °/s


def test_centripetal_term(scenario):
    """Constant rpm, radial offset r, no noise: acc − clean gravity reading = ω² (rx, ry, 0)."""
    rx, ry = 0.012, -0.007
    sc = scenario({"initial": {"inclination_deg": 40.0, "azimuth_deg": 100.0}},
                  segments=[{"duration_s": 2.0, "rpm": 120.0, "rpm_ramp_s": 0.5}],
                  accel={"offset_m": [rx, ry]})
    stream, truth = simulate(sc)
    w = 120.0 * 2 * np.pi / 60
    d = (stream.acc - clean_gravity(sc, truth))[truth.time > 0.55]
    assert np.abs(d - [w**2 * rx, w**2 * ry, 0.0]).max() < 1e-12
    assert w**2 * rx == pytest.approx(1.895, abs=1e-3)  # the term is not small


def test_tangential_term_under_stick_slip(scenario):
    """acc − clean = ω²r − ω̇×r with ω = (0, 0, ω_z(t)), ω_z = 2π/60·rpm·(1 + a sin(2πt/P)).
    The simulator differentiates the exact rate numerically (second order): 1e-4 m/s² here,
    where the term reaches 0.3 m/s²."""
    rx, ry = 0.012, -0.007
    sc = scenario({"stick_slip_period_s": 2.0, "sample_rate_hz": 200.0,
                   "initial": {"inclination_deg": 40.0, "azimuth_deg": 100.0}},
                  segments=[{"duration_s": 5.0, "rpm": 100.0, "rpm_ramp_s": 0.5, "stick_slip": 0.8}],
                  accel={"offset_m": [rx, ry]})
    stream, truth = simulate(sc)
    t = truth.time
    k = 2 * np.pi / 2.0
    wz = 100.0 * 2 * np.pi / 60 * (1 + 0.8 * np.sin(k * t))
    dwz = 100.0 * 2 * np.pi / 60 * 0.8 * k * np.cos(k * t)
    m = (t > 0.55) & (t < t[-2])
    assert np.abs(stream.gyr[m, 2] - wz[m]).max() < 1e-12
    d = stream.acc - clean_gravity(sc, truth)
    expect_x = wz**2 * rx + dwz * ry
    expect_y = wz**2 * ry - dwz * rx
    assert np.abs(d[m, 0] - expect_x[m]).max() < 1e-4
    assert np.abs(d[m, 1] - expect_y[m]).max() < 1e-4
    assert np.abs(d[m, 2]).max() < 1e-12
    assert np.abs(dwz * rx).max() > 0.3


def test_iron_acts_in_the_tool_frame(scenario):
    """mag = S · C_bnᵀ m_n + h + (0, 0, axial): the offsets turn with the tool, so the MTF
    error they cause changes with the toolface."""
    soft = [[1.06, 0.02, 0.0], [0.01, 0.96, 0.0], [0.0, 0.03, 1.0]]
    hard = [2.5, -3.0, 0.4]
    sc = scenario({"initial": {"inclination_deg": 40.0, "azimuth_deg": 100.0}},
                  segments=[{"duration_s": 2.0, "rpm": 60.0}], mag={"hard_iron_ut": hard, "soft_iron": soft, "axial_ut": 0.6})
    stream, truth = simulate(sc)
    m_n = earth_field_ned(sc.total_ut, np.radians(sc.dip_deg), np.radians(sc.declination_deg))
    b_earth = np.einsum("nji,j->ni", dcm_from_quat(truth.quaternion), m_n)
    assert np.abs(truth.field_b - b_earth).max() < 1e-12
    assert np.abs(stream.mag - (b_earth @ np.array(soft).T + hard + np.array([0.0, 0.0, 0.6]))).max() < 1e-12
    mtf_err = angle_diff_deg(np.degrees(survey_angles(stream.acc, stream.mag)["mtf"]), np.degrees(truth.mtf))
    assert np.ptp(mtf_err[truth.time > 1.0]) > 5.0


def test_saturation_and_quantisation(scenario, tmp_path):
    rng_g, lsb_acc, rng_ut, lsb_ut, rng_dps, lsb_dps = 2.0, 0.01, 60.0, 0.1, 500.0, 0.5
    base = dict(segments=[{"duration_s": 3.0, "rpm": 60.0, "vibration_g": [1.0, 1.0, 1.0]}])
    sensors = dict(accel={"range_g": rng_g, "lsb_ms2": lsb_acc, "noise_ms2": 0.003},
                   mag={"range_ut": rng_ut, "lsb_ut": lsb_ut}, gyro={"range_dps": rng_dps, "lsb_dps": lsb_dps})
    stream, truth = simulate(scenario(**base, **sensors))
    raw, _ = simulate(scenario(**base, accel={"noise_ms2": 0.003}))  # same draws, no range, no LSB
    full = rng_g * 9.80665
    assert np.abs(stream.acc).max() <= full
    clipped = np.abs(raw.acc) >= full
    assert 10 < clipped.sum() < 0.2 * clipped.size
    # every reading is a whole number of LSBs, within half an LSB of the unclipped reading
    for x, lsb in ((stream.acc, lsb_acc), (stream.mag, lsb_ut), (np.degrees(stream.gyr), lsb_dps)):
        assert np.abs(x / lsb - np.round(x / lsb)).max() < 1e-6
    ok = ~clipped
    assert np.abs(stream.acc - raw.acc)[ok].max() <= 0.5 * lsb_acc + 1e-12
    assert np.abs(stream.acc[clipped]).min() >= full - lsb_acc
    assert np.abs(stream.mag).max() < rng_ut and np.abs(np.degrees(stream.gyr)).max() < rng_dps  # within range
    # the reader flags the clipped rows, with and without the range given
    path = tmp_path / "sat.csv"
    write_stream(stream, path)
    rows = clipped.any(axis=1)
    s1, _ = read_stream(path, ranges=SensorRanges(accel=full))
    s2, _ = read_stream(path)
    assert np.array_equal((s1.flags & 2) != 0, rows)
    # without it, clipping is seen where readings pile up at a rail (>= 3 of them): all
    # flagged rows are clipped, and nearly all clipped rows are flagged (a rail hit once
    # cannot be told from a peak)
    f2 = (s2.flags & 2) != 0
    assert not (f2 & ~rows).any()
    assert f2.sum() >= 0.9 * rows.sum()


def test_gyro_clipped_by_a_steady_rotation(scenario, tmp_path):
    """60 rpm (360 °/s) on a ±300 °/s gyro: clipped on every rotating row. Only the given
    range can tell that from a steady rate; with it, the reader flags those rows."""
    sc = scenario(segments=[{"duration_s": 2.0, "rpm": 60.0, "rpm_ramp_s": 0.5}], gyro={"range_dps": 300.0})
    stream, truth = simulate(sc)
    over = truth.rpm * 6.0 >= 300.0
    assert np.array_equal(np.degrees(np.abs(stream.gyr[:, 2])) >= 300.0 - 1e-9, over)
    path = tmp_path / "gyr.csv"
    write_stream(stream, path)
    s, report = read_stream(path, ranges=SensorRanges(gyro=np.radians(300.0)))
    assert np.array_equal((s.flags & 2) != 0, over) and report.n_saturated == over.sum()


def test_earth_rate(scenario):
    """A still tool reads ω_ie = Ω (cos φ, 0, −sin φ) (NED) in its own frame."""
    lat = 52.0
    sc = scenario({"initial": {"inclination_deg": 63.0, "azimuth_deg": 221.0, "toolface_deg": 75.0}},
                  segments=[{"duration_s": 1.0, "static": True}], gyro={"earth_rate": True})
    stream, truth = simulate(sc)
    w_ie = EARTH_RATE * np.array([np.cos(np.radians(lat)), 0.0, -np.sin(np.radians(lat))])
    expect = np.einsum("nji,j->ni", dcm_from_quat(truth.quaternion), w_ie)
    assert np.abs(truth.gyro).max() == 0.0
    assert np.abs(stream.gyr - expect).max() < 1e-18
    assert np.linalg.norm(stream.gyr, axis=1) == pytest.approx(EARTH_RATE, rel=1e-12)
    assert EARTH_RATE == pytest.approx(7.2921159e-5, rel=1e-8)
    # vertical, toolface 0, azimuth 0: y points north, z down
    sc = scenario({"initial": {"inclination_deg": 0.0, "azimuth_deg": 0.0, "toolface_deg": 0.0}},
                  segments=[{"duration_s": 0.1, "static": True}], gyro={"earth_rate": True})
    s2, _ = simulate(sc)
    assert np.abs(s2.gyr[0] - [0.0, w_ie[0], w_ie[2]]).max() < 1e-18


def test_sensor_errors_bias_scale_noise(scenario):
    sc = scenario(segments=[{"duration_s": 20.0, "static": True}],
                  accel={"bias_ms2": [0.01, -0.02, 0.03], "noise_ms2": 0.005, "scale": [0.001, 0.0, -0.002]},
                  gyro={"bias_dps": [0.1, 0.0, -0.1], "noise_dps": 0.05})
    stream, truth = simulate(sc)
    clean = clean_gravity(sc, truth)
    expect = clean * (1 + np.array([0.001, 0.0, -0.002])) + [0.01, -0.02, 0.03]
    d = stream.acc - expect
    n = len(stream)
    assert np.abs(d.mean(axis=0)).max() < 4 * 0.005 / np.sqrt(n)
    assert d.std(axis=0) == pytest.approx([0.005] * 3, rel=0.05)
    g = np.degrees(stream.gyr)
    assert g.mean(axis=0) == pytest.approx([0.1, 0.0, -0.1], abs=4 * 0.05 / np.sqrt(n))
    assert g.std(axis=0) == pytest.approx([0.05] * 3, rel=0.05)


def test_same_seed_same_numbers_other_seed_differs():
    sc = load_scenario("lab")
    a, ta = simulate(sc, 3.0)
    b, tb = simulate(sc, 3.0)
    for k in ("acc", "mag", "gyr"):
        assert np.array_equal(getattr(a, k), getattr(b, k))
    sc.seed += 1
    c, tc = simulate(sc, 3.0)
    assert not np.array_equal(a.acc, c.acc)
    assert np.array_equal(ta.quaternion, tc.quaternion)  # the motion does not depend on the seed


def test_same_seed_same_bytes_via_cli(cli, tmp_path):
    outs = {}
    for name, extra in (("a", []), ("b", []), ("c", ["--seed", "12"])):
        p = cli("simulate", "lab", "--out", tmp_path / name, "--duration-s", "2")
        if extra:
            p = cli("simulate", "lab", "--out", tmp_path / name, "--duration-s", "2", *extra)
        assert p.returncode == 0, p.stderr
        outs[name] = {f: (tmp_path / name / f).read_bytes() for f in ("sensors.csv", "truth.csv", "run.json")}
    assert outs["a"] == outs["b"]
    assert outs["a"]["sensors.csv"] != outs["c"]["sensors.csv"]
    assert outs["a"]["truth.csv"] == outs["c"]["truth.csv"]
    assert len(outs["a"]["sensors.csv"].splitlines()) == 1 + round(2 * load_scenario("lab").sample_rate_hz)


def test_shorter_run_is_a_prefix_of_the_whole_run():
    """--duration-s keeps the motion of the whole run, also when the scenario aligns its
    toolface at a time beyond the shorter run (interference: MTF 30° at t = 75 s)."""
    for name in ("interference", "lab"):
        sc = load_scenario(name)
        _, whole = simulate(sc)
        _, short = simulate(sc, 10.0)
        n = len(short.time)
        assert n == round(10.0 * sc.sample_rate_hz)
        assert np.array_equal(short.quaternion, whole.quaternion[:n]), name
    sc = load_scenario("interference")
    _, whole = simulate(sc)
    j = int(np.flatnonzero(np.isclose(whole.time, 75.0))[0])
    assert np.degrees(whole.mtf[j]) == pytest.approx(30.0, abs=1e-9)
    assert whole.rpm[j] == 0.0 and whole.static[j]


def test_measured_depth_follows_the_rate_of_penetration(scenario):
    sc = scenario({"start_md_m": 3800.0, "md_channel": "all"},
                  segments=[{"duration_s": 4.0, "rop_m_per_h": 36.0, "rpm_ramp_s": 1.0},
                            {"duration_s": 2.0, "static": True, "rpm_ramp_s": 0.5}])
    stream, truth = simulate(sc)
    v = 36.0 / 3600.0
    t = truth.time
    # the ramp ½(1 − cos πu) over 1 s covers half its length: md = v (t − 0.5) after it
    steady = (t > 1.0) & (t <= 4.0)
    assert np.abs(truth.md[steady] - (3800.0 + v * (t[steady] - 0.5))).max() < 1e-9
    assert np.array_equal(stream.md, truth.md)
    stop = t > 4.5
    assert np.ptp(truth.md[stop]) == 0.0


def test_scenarios_load_and_refuse_mistakes():
    assert set(shipped_scenarios()) >= {"lab", "interference", "field", "field-full"}
    for name in shipped_scenarios():
        sc = load_scenario(name)
        assert sc.duration_s > 0 and sc.sample_rate_hz > 0
    assert load_scenario("lab").duration_s == 410.0
    assert load_scenario("interference").duration_s == 90.0
    with pytest.raises(ScenarioError, match="unknown key.*rpmm"):
        scenario_from_dict({"sample_rate_hz": 10, "segment": [{"duration_s": 1, "rpmm": 3}]})
    with pytest.raises(ScenarioError, match="duration_s = 0: must be > 0"):
        scenario_from_dict({"sample_rate_hz": 10, "segment": [{"duration_s": 0}]})
    with pytest.raises(ScenarioError, match="no such scenario"):
        load_scenario("no-such-scenario")


@pytest.mark.parametrize("patch, message", [
    ({"sample_rate_hz": "fast"}, "sample_rate_hz must be a finite number"),
    ({"sample_rate_hz": float("inf")}, "sample_rate_hz must be a finite number"),
    ({"sample_rate_hz": 1e7}, "sample_rate_hz = 1e+07: must be > 0 and <= 100000"),
    ({"seed": -1}, "seed = -1: must be >= 0"),
    ({"seed": 1.5}, "seed = 1.5: must be a whole number"),
    ({"seed": "abc"}, "seed must be a finite number"),
    ({"segment": [{"duration_s": "long"}]}, "duration_s must be a finite number"),
    ({"segment": [{"duration_s": 5, "vibration_g": [-1, 0, 0]}]}, "vibration_g = -1: must be >= 0"),
    ({"segment": [{"duration_s": 5, "inclination_deg": 500}]}, "inclination_deg = 500: must be >= 0 and <= 180"),
    ({"segment": [{"duration_s": 5, "static": 1}]}, "static = 1: must be true or false"),
    ({"initial": {"inclination_deg": 500}}, "initial_inclination_deg = 500"),
    ({"field": {"total_ut": 0}}, "total_ut = 0: must be > 0"),
    ({"field": {"total_ut": -53.74}}, "total_ut = -53.74: must be > 0"),
    ({"field": {"dip_deg": 200}}, "dip_deg = 200: must be >= -90 and <= 90"),
    ({"sensors": {"gyro": {"noise_dps": "low"}}}, "noise_dps must be a finite number"),
    ({"sensors": {"accel": {"noise_ms2": -0.005}}}, "noise_ms2 = -0.005: must be >= 0"),
    ({"sensors": {"mag": {"noise_ut": float("nan")}}}, "noise_ut must be a finite number"),
    ({"sensors": {"accel": {"range_g": 0}}}, "range_g = 0: must be > 0"),
    ({"sensors": {"accel": {"lsb_ms2": 0}}}, "lsb_ms2 = 0: must be > 0"),
    ({"sensors": {"mag": {"lsb_ut": -0.01}}}, "lsb_ut = -0.01: must be > 0"),
    ({"sensors": {"mag": {"soft_iron": [[1, 0], [0, 1]]}}}, "soft_iron needs 3 x 3 numbers"),
    ({"sensors": {"accel": {"offset_m": [0.01]}}}, "offset_m needs 2 numbers"),
    ({"sensors": {"accel": {"bias_ms2": [0.01, "x", 0]}}}, "bias_ms2 must be a finite number"),
])
def test_scenario_values_of_the_wrong_kind_or_range_are_one_line(patch, message):
    # before: tracebacks (a text rate, a 2 x 2 soft iron, a negative seed) or silent nonsense
    # (a negative noise made the sensor noiseless, range_g = 0 clipped every reading to 0)
    base = {"name": "t", "sample_rate_hz": 10.0, "segment": [{"duration_s": 5}]}
    data = {**base, **patch}
    with pytest.raises(ScenarioError) as exc:
        scenario_from_dict(data)
    assert message in str(exc.value) and "\n" not in str(exc.value)


def test_a_run_too_long_to_simulate_is_refused_before_the_memory_runs_out():
    from nearbit.sim.simulate import MAX_SAMPLES

    sc = scenario_from_dict({"name": "long", "sample_rate_hz": 1000.0, "segment": [{"duration_s": 1e6}]})
    with pytest.raises(ScenarioError, match="more than the simulator's"):
        simulate(sc)
    assert MAX_SAMPLES * 1e-3 < 1e6

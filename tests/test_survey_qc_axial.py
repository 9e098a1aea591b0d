"""Survey QC on simulated static surveys with known biases, and the short-collar correction."""
import numpy as np
import pytest

from nearbit.conventions import dcm_from_angles, earth_field_ned
from nearbit.conventions.formulas import magnetic_azimuth
from nearbit.sim import load_scenario
from nearbit.sim.simulate import simulate
from nearbit.streams import ReferenceField
from nearbit.survey.axial import GEOMETRY_LIMIT, correct_stream, short_collar
from nearbit.survey.qc import QCTolerances, find_static_stops, qc_readings, qc_stops, qc_stream, qc_values

REF = ReferenceField(53.74, 55.8, -6.5)

SCENARIO = """
name = "qc-test"
sample_rate_hz = 20.0
seed = 5
start_md_m = 1000.0
md_channel = "stops"
[field]
total_ut = 53.74
dip_deg = 55.8
declination_deg = -6.5
latitude_deg = 39.0
[initial]
inclination_deg = 30.0
azimuth_deg = 60.0
toolface_deg = 40.0
[sensors.accel]
noise_ms2 = 0.003
bias_ms2 = [0.0, 0.0, {gz_bias}]
[sensors.mag]
noise_ut = 0.03
axial_ut = {axial}
[sensors.gyro]
noise_dps = 0.05
[[segment]]
duration_s = 20
rpm = 60
vibration_g = [1.0, 1.0, 0.5]
rop_m_per_h = 60
[[segment]]
duration_s = 25
static = true
[[segment]]
duration_s = 30
inclination_deg = 60.0
azimuth_deg = 200.0
rpm = 0
vibration_g = [0.5, 0.5, 0.3]
rop_m_per_h = 60
[[segment]]
duration_s = 25
static = true
[[segment]]
duration_s = 30
inclination_deg = 75.0
azimuth_deg = 300.0
rpm = 80
vibration_g = [1.0, 1.0, 0.5]
rop_m_per_h = 60
[[segment]]
duration_s = 25
static = true
"""

ATTITUDES = [(30.0, 60.0), (60.0, 200.0), (75.0, 300.0)]  # inc, true azimuth of the three stops


def _sim(tmp_path, axial=0.0, gz_bias=0.0):
    p = tmp_path / f"sc_{axial}_{gz_bias}.toml"
    p.write_text(SCENARIO.format(axial=axial, gz_bias=gz_bias))
    return simulate(load_scenario(str(p)))


def _expected_field_error_nt(inc, azi_true, axial):
    """|B_earth + axial ẑ| − F for the attitude (toolface does not matter)."""
    b = dcm_from_angles(np.radians(inc), np.radians(azi_true), 0.0).T @ earth_field_ned(
        REF.total_ut, np.radians(REF.dip_deg), np.radians(REF.declination_deg))
    b[2] += axial
    return (np.linalg.norm(b) - REF.total_ut) * 1000.0


def test_clean_static_survey_passes_and_is_found(tmp_path):
    stream, truth = _sim(tmp_path)
    stops = find_static_stops(stream)
    assert len(stops) == 3
    # each stop lies inside a true static interval and covers most of it (25 s less ramp-down)
    for s in stops:
        assert truth.static[s.start:s.stop].all()
        assert s.t_end - s.t_start > 18.0
        assert np.isfinite(s.md)
    rep = qc_stops(stops, REF)
    assert rep.passed.all(), rep.format()
    assert np.abs(rep.d_field_nt).max() < 30 and np.abs(rep.d_gravity_mg).max() < 0.3
    assert np.abs(rep.d_dip_deg).max() < 0.05
    assert np.allclose(rep.extra["inc_deg"], [a[0] for a in ATTITUDES], atol=0.05)


def test_axial_bias_fails_total_field_with_reason(tmp_path):
    axial = 1.5
    stream, _ = _sim(tmp_path, axial=axial)
    rep = qc_stops(find_static_stops(stream), REF, axial=True)
    expected = np.array([_expected_field_error_nt(i, a, axial) for i, a in ATTITUDES])
    assert np.allclose(rep.d_field_nt, expected, atol=20)
    should_fail = np.abs(expected) > 300
    assert should_fail.any() and not should_fail.all()  # the scenario spans both outcomes
    assert np.array_equal(~rep.passed, should_fail | (np.abs(rep.d_dip_deg) > 0.45))
    for i in np.flatnonzero(should_fail):
        assert "Btotal" in rep.reason[i] and "limit ±300" in rep.reason[i]
    # the short-collar azimuth removes the axial error; the classic one does not
    az_true = np.array([a[1] for a in ATTITUDES])
    err_classic = np.abs((rep.extra["azi_deg"] - az_true + 180) % 360 - 180)
    err_sc = np.abs((rep.extra["azi_sc_deg"] - az_true + 180) % 360 - 180)
    assert err_classic.max() > 1.0
    assert err_sc.max() < 0.15
    assert np.allclose(rep.extra["axial_ut"], axial, atol=0.1)


def test_gravity_bias_fails_gravity_and_tolerances_are_configurable(tmp_path):
    stream, _ = _sim(tmp_path, gz_bias=0.06)  # 6.1 mg along z: Gtotal off by 6.1 mg · cos I
    stops = find_static_stops(stream)
    rep = qc_stops(stops, REF)
    expected = 0.06 * np.cos(np.radians([a[0] for a in ATTITUDES])) / 9.80665e-3
    assert np.allclose(rep.d_gravity_mg, expected, atol=0.2)
    assert np.array_equal(~rep.passed, expected > 3.0)
    assert all("Gtotal" in r for r, p in zip(rep.reason, rep.passed) if not p)
    loose = qc_stops(stops, REF, QCTolerances(gravity_mg=6.0, dip_deg=1.0))
    assert loose.passed.all()


def test_qc_values_boundaries_and_missing():
    tol = QCTolerances()
    g = REF.gravity
    rep = qc_values([g, g + 2.99e-3 * 9.80665, g, np.nan], [53.74, 53.74 + 0.2999, 53.74 + 0.3001, np.nan],
                    [55.8, 55.8 - 0.449, 55.8, np.nan], REF, tol)
    assert list(rep.passed) == [True, True, False, False]
    assert rep.reason[3] == "no QC data" and "Btotal +300 nT" in rep.reason[2]
    with pytest.raises(ValueError):
        QCTolerances(total_field_nt=-1)


def test_dynamic_stream_qc_marks_drilling_windows(tmp_path):
    stream, truth = _sim(tmp_path)
    rep = qc_stream(stream, REF, window_s=5.0)
    # windows fully inside a stop pass; drilling windows fail on gravity (vibration)
    t0 = np.arange(len(rep)) * 5.0
    static_window = np.array([truth.static[(truth.time >= a) & (truth.time < a + 5)].all() for a in t0])
    assert rep.passed[static_window].mean() > 0.8
    assert not rep.passed[~static_window].any()
    assert np.nanmean(rep.extra["frac_b_ok"][~static_window]) > 0.9  # the magnetometer is not shaken


def test_short_collar_exact_on_noise_free_readings():
    rng = np.random.default_rng(7)
    n = 3000
    inc = np.arccos(rng.uniform(-0.3, 1.0, n))
    azi = rng.uniform(0, 2 * np.pi, n)
    tf = rng.uniform(0, 2 * np.pi, n)
    for dip in (55.8, -40.0, 5.0):
        ref = ReferenceField(50.0, dip, 3.0)
        c = dcm_from_angles(inc, azi, tf)
        m = earth_field_ned(ref.total_ut, np.radians(dip), 0.0)  # magnetic frame: A is magnetic
        g = np.einsum("nji,j->ni", c, [0, 0, 9.81])
        b = np.einsum("nji,j->ni", c, m)
        axial = rng.uniform(-3, 3, n)
        b[:, 2] += axial
        sc = short_collar(g, b, ref)
        err = np.degrees(np.abs((sc.azimuth_mag - azi + np.pi) % (2 * np.pi) - np.pi))
        # exact (to the solver's tolerance) wherever the ± cos A ambiguity is resolvable by Bz
        resolvable = 2 * ref.total_ut * np.cos(np.radians(dip)) * np.sin(inc) * np.abs(np.cos(azi)) > np.abs(axial) + 0.1
        resolvable |= np.cos(inc) > 0.2
        assert err[resolvable].max() < 1e-6
        assert np.abs(sc.axial_interference - axial)[resolvable].max() < 1e-6
        assert np.allclose(np.degrees(sc.azimuth_true), (np.degrees(sc.azimuth_mag) + 3.0) % 360)
        assert np.array_equal(sc.weak, np.abs(np.sin(inc) * np.sin(sc.azimuth_mag)) > GEOMETRY_LIMIT)


def test_short_collar_error_gain_and_warning_near_horizontal_east_west():
    rng = np.random.default_rng(8)
    ref = ReferenceField(50.0, 60.0, 0.0)
    n = 4000
    noise = 0.05

    def azimuth_error(inc_deg, azi_deg):
        inc = np.full(n, np.radians(inc_deg))
        azi = np.full(n, np.radians(azi_deg))
        tf = rng.uniform(0, 2 * np.pi, n)
        c = dcm_from_angles(inc, azi, tf)
        g = np.einsum("nji,j->ni", c, [0, 0, 9.81])
        b = np.einsum("nji,j->ni", c, earth_field_ned(50.0, np.radians(60.0), 0.0)) + rng.normal(0, noise, (n, 3))
        b[:, 2] += 2.0
        sc = short_collar(g, b, ref)
        e = np.degrees((sc.azimuth_mag - azi + np.pi) % (2 * np.pi) - np.pi)
        return np.std(e), sc

    h = 50.0 * np.cos(np.radians(60.0))
    # north-going: gain 1, error ≈ noise / H rad
    s_n, sc_n = azimuth_error(60.0, 10.0)
    assert not sc_n.weak.any()
    # horizontal, 80° from north: sin I sin A = 0.985 > 0.94, flagged, and the error grows as
    # 1/√(1 − sin²I sin²A) (about 5.8 times here)
    s_e, sc_e = azimuth_error(90.0, 80.0)
    assert sc_e.weak.all()
    gain = 1 / np.sqrt(1 - np.sin(np.radians(80.0)) ** 2)
    assert s_e / s_n == pytest.approx(gain * np.sqrt(1 - (np.sin(np.radians(60)) * np.sin(np.radians(10))) ** 2),
                                      rel=0.25)
    assert s_n == pytest.approx(np.degrees(noise / h), rel=0.25)
    # with noise 0.05 µT and 2 µT of axial field, the classic azimuth is off by ~degrees, the
    # short-collar one by < 0.2° where the geometry is good
    assert s_n < 0.2


def test_correct_stream_flags_status(tmp_path):
    stream, truth = _sim(tmp_path, axial=1.0)
    res = correct_stream(stream, REF)
    assert len(res) == len(stream.time)
    static = truth.static.astype(bool)
    err = np.abs((res.azi - np.degrees(truth.azimuth) + 180) % 360 - 180)
    assert np.median(err[static]) < 0.1
    classic = np.degrees(magnetic_azimuth(*stream.acc.T, *stream.mag.T)) + REF.declination_deg
    err_classic = np.abs((classic - np.degrees(truth.azimuth) + 180) % 360 - 180)
    assert np.median(err_classic[static]) > 0.5
    assert np.median(res.extra["axial_ut"][static]) == pytest.approx(1.0, abs=0.05)

"""Minimum curvature: closed-form arcs, wellpathpy cross-check, a published real survey."""
import io

import numpy as np
import pytest

from nearbit.survey.trajectory import TieIn, dogleg_angle, interpolate, minimum_curvature, ratio_factor


def test_ratio_factor_series_and_limits():
    b = np.array([0.0, 1e-6, 1e-4 * 0.999, 1e-4, 0.1, 1.0, 3.0])
    rf = ratio_factor(b)
    exact = np.where(b > 0, 2 / np.where(b > 0, b, 1) * np.tan(b / 2), 1.0)
    assert np.allclose(rf, exact, rtol=1e-14, atol=1e-15)
    assert rf[0] == 1.0


def test_dogleg_angle_matches_vector_angle():
    rng = np.random.default_rng(3)
    i1, i2 = rng.uniform(0, np.pi, (2, 500))
    a1, a2 = rng.uniform(0, 2 * np.pi, (2, 500))
    t1 = np.stack([np.sin(i1) * np.cos(a1), np.sin(i1) * np.sin(a1), np.cos(i1)], -1)
    t2 = np.stack([np.sin(i2) * np.cos(a2), np.sin(i2) * np.sin(a2), np.cos(i2)], -1)
    ref = np.arctan2(np.linalg.norm(np.cross(t1, t2), axis=1), np.sum(t1 * t2, axis=1))
    assert np.abs(dogleg_angle(i1, a1, i2, a2) - ref).max() < 1e-12


def test_vertical_build_arc_closed_form():
    # constant build in a vertical plane at azimuth φ: radius R, I = s/R from vertical;
    # TVD = R sin I, horizontal = R (1 − cos I) - exact for minimum curvature at any spacing
    R, phi = 572.9578, np.radians(35.0)
    md = np.array([0.0, 7.0, 100.0, 333.3, 600.0, 900.0])
    inc = md / R
    t = minimum_curvature(md, inc, np.full(md.shape, phi), section_azimuth=phi)
    horiz = R * (1 - np.cos(inc))
    assert np.abs(t.tvd - R * np.sin(inc)).max() < 1e-9
    assert np.abs(t.north - horiz * np.cos(phi)).max() < 1e-9
    assert np.abs(t.east - horiz * np.sin(phi)).max() < 1e-9
    assert np.abs(t.vertical_section - horiz).max() < 1e-9
    # DLS of a 572.9578 m radius is 3°/30 m; build the same, turn 0
    assert np.allclose(np.degrees(t.dls[1:]), 30.0 / R * 180 / np.pi, atol=1e-9)
    assert np.allclose(np.degrees(t.build[1:]), np.degrees(t.dls[1:]), atol=1e-9)
    assert np.allclose(t.turn, 0.0, atol=1e-12)


def test_horizontal_turn_arc_closed_form():
    # horizontal (I = 90°) turn from north toward east at radius R: N = R sin A, E = R (1 − cos A)
    R = 400.0
    md = np.linspace(0.0, 500.0, 6)
    azi = md / R
    t = minimum_curvature(md, np.full(md.shape, np.pi / 2), azi, TieIn(md=0.0, tvd=1500.0, north=10.0, east=-5.0))
    assert np.abs(t.north - (10.0 + R * np.sin(azi))).max() < 1e-9
    assert np.abs(t.east - (-5.0 + R * (1 - np.cos(azi)))).max() < 1e-9
    assert np.abs(t.tvd - 1500.0).max() < 1e-9
    assert np.allclose(np.degrees(t.turn[1:]), np.degrees(30.0 / R), atol=1e-9)
    assert np.allclose(t.closure_distance, np.hypot(t.north, t.east))


def test_tie_in_at_a_later_station_shifts_everything():
    md = np.array([100.0, 200.0, 300.0])
    inc = np.radians([0.0, 10.0, 20.0])
    azi = np.radians([0.0, 45.0, 45.0])
    a = minimum_curvature(md, inc, azi)
    b = minimum_curvature(md, inc, azi, TieIn(md=200.0, tvd=1000.0, north=1.0, east=2.0))
    assert b.tvd[1] == 1000.0 and b.north[1] == 1.0 and b.east[1] == 2.0
    assert np.allclose(b.tvd - a.tvd, 1000.0 - a.tvd[1])
    with pytest.raises(ValueError, match="not the MD of a station"):
        minimum_curvature(md, inc, azi, TieIn(md=250.0))
    with pytest.raises(ValueError, match="not greater"):
        minimum_curvature(np.array([0.0, 10.0, 10.0]), inc, azi)


def test_interpolation_along_arc_is_on_the_arc():
    R = 500.0
    md = np.array([0.0, 300.0])
    t = minimum_curvature(md, md / R, np.zeros(2))
    inc, azi = interpolate(t, np.array([0.0, 75.0, 150.0, 300.0]))
    assert np.allclose(inc, np.array([0.0, 75.0, 150.0, 300.0]) / R, atol=1e-12)


wellpathpy = pytest.importorskip("wellpathpy.mincurve", reason="wellpathpy (crosscheck extra) not installed")


def _random_well(seed, n=300):
    rng = np.random.default_rng(seed)
    md = np.concatenate([[0.0], np.cumsum(rng.uniform(0.5, 60.0, n - 1))])
    inc = np.clip(np.cumsum(rng.normal(0.8, 2.5, n)), 0.0, 178.0)
    azi = np.mod(40.0 + np.cumsum(rng.normal(0.0, 6.0, n)), 360.0)
    inc[0] = 0.0
    return md, inc, azi


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_against_wellpathpy(seed):
    md, inc, azi = _random_well(seed)
    tvd, n, e, dls = wellpathpy.minimum_curvature(md, inc, azi, course_length=30)
    t = minimum_curvature(md, np.radians(inc), np.radians(azi))
    assert np.max(np.abs(t.north)) > 100 and np.max(np.abs(t.east)) > 100  # a real 3-D path
    assert np.abs(t.tvd - tvd).max() < 1e-6
    assert np.abs(t.north - n).max() < 1e-6
    assert np.abs(t.east - e).max() < 1e-6
    assert np.abs(np.degrees(t.dls) - dls).max() < 1e-9


def test_against_wellpathpy_on_the_field_scenario_stops():
    # the eleven survey stops of the shipped field scenario (truth), tie-in at the first
    md = np.array([3827.2727, 3854.5455, 3881.8182, 3909.0909, 3936.3636, 3963.6364, 3990.9091,
                   4018.1818, 4045.4545, 4072.7273, 4100.0])
    inc = np.array([34.002, 34.002, 36.503, 37.501, 37.501, 39.497, 40.998, 41.0, 40.001, 40.5, 40.505])
    azi = np.array([119.702, 119.896, 122.092, 121.299, 121.498, 124.202, 125.399, 125.597, 127.802,
                    128.504, 128.699])
    tvd, n, e, dls = wellpathpy.minimum_curvature(md, inc, azi, course_length=30)
    t = minimum_curvature(md, np.radians(inc), np.radians(azi))
    for a, b in ((t.tvd, tvd), (t.north, n), (t.east, e), (np.degrees(t.dls), dls)):
        assert np.abs(a - b).max() < 1e-6


# A published real survey listing: the Sperry Drilling MWD survey of Shell's Schrock 3510
# 12-1SWD (Barber County, Kansas, API 15-007-23748, January 2012), a public record of the
# Kansas Geological Survey, as LAS 2.0 (copy in agilescientific/LASinfections,
# examples/ex4_1044782786.las). Feet; DLS in °/100 ft; the first row is the tie-in.
SCHROCK_LAS = """~Version Information
 VERS.                  2.0:   CWLS log ASCII Standard -VERSION 2.0
 WRAP.                   NO:   One line per depth step
~Well Information Block
 STRT.F                 173.00: START DEPTH
 STOP.F                5580.00: STOP DEPTH
 STEP.F                   0.00: STEP DEPTH
 NULL.                 -999.25: NULL VALUE
 WELL.     Schrock 3510 12-1SWD:  WELL NAME
~Curve Information Block
 DEPT.F                 00 000 000 000:  Survey Depth
 INC .deg               00 000 000 000:  Inclination
 AZI .deg               00 000 000 000:  Azimuth
 TVD .ft                00 000 000 000:  True Vertical Depth
 +N/-S.ft               00 000 000 000:  Latitude North/South
 +E/-W.ft               00 000 000 000:  Departure East/West
 VSEC.ft                00 000 000 000:  Vertical Section
 DLS .deg/100ft         00 000 000 000:  Dog-Leg Severity
~A  DEPT   INC   AZI     TVD   +N/-S  +E/-W  VSEC  DLS
    173.00 0.34 109.34  173.00  -0.17  0.49  -0.17 0.20
    204.00 0.31  95.05  204.00  -0.21  0.66  -0.21 0.28
    236.00 0.56 135.06  236.00  -0.33  0.86  -0.33 1.17
    267.00 0.75 127.45  267.00  -0.56  1.13  -0.56 0.67
    297.00 0.59 145.25  296.99  -0.80  1.37  -0.80 0.87
    327.00 0.33 117.00  326.99  -0.97  1.54  -0.97 1.11
    358.00 0.56 102.12  357.99  -1.04  1.76  -1.04 0.80
    420.00 0.62 138.94  419.99  -1.36  2.28  -1.36 0.61
    481.00 0.46 141.84  480.99  -1.80  2.64  -1.80 0.27
    579.00 0.49 142.65  578.98  -2.43  3.14  -2.43 0.03
    673.00 0.57 115.97  672.98  -2.96  3.80  -2.96 0.27
    745.00 0.65  91.74  744.97  -3.12  4.53  -3.12 0.37
    828.00 0.52 124.98  827.97  -3.35  5.30  -3.35 0.43
    891.00 0.22 152.06  890.97  -3.63  5.59  -3.63 0.53
    984.00 0.52 131.12  983.97  -4.07  6.00  -4.07 0.35
   1078.00 0.51 140.93 1077.96  -4.67  6.59  -4.67 0.10
   1173.00 0.62 121.11 1172.96  -5.27  7.30  -5.27 0.24
   1268.00 0.68 124.42 1267.95  -5.85  8.20  -5.85 0.07
   1363.00 0.47 143.86 1362.95  -6.49  8.90  -6.49 0.30
   1458.00 0.62 155.87 1457.94  -7.27  9.34  -7.27 0.19
   1552.00 0.44 142.98 1551.94  -8.02  9.76  -8.02 0.22
   1647.00 0.34 137.13 1646.94  -8.52 10.18  -8.52 0.11
   1742.00 0.26 100.46 1741.94  -8.77 10.58  -8.77 0.22
   1837.00 0.26  95.82 1836.94  -8.83 11.02  -8.83 0.02
   1932.00 0.40  95.95 1931.93  -8.89 11.57  -8.89 0.15
   2027.00 0.25  52.87 2026.93  -8.80 12.06  -8.80 0.30
   2122.00 0.35 117.03 2121.93  -8.81 12.49  -8.81 0.35
   2217.00 0.23 171.96 2216.93  -9.13 12.77  -9.13 0.30
   2312.00 0.22 229.81 2311.93  -9.44 12.66  -9.44 0.23
   2407.00 0.19 156.04 2406.93  -9.70 12.58  -9.70 0.26
   2502.00 0.20 188.81 2501.93 -10.00 12.62 -10.00 0.11
   2597.00 0.39 198.96 2596.93 -10.47 12.49 -10.47 0.21
   2691.00 0.44 185.67 2690.92 -11.14 12.35 -11.14 0.11
   2786.00 0.61 183.67 2785.92 -12.00 12.28 -12.00 0.18
   2881.00 0.32 166.12 2880.92 -12.76 12.31 -12.76 0.33
   2976.00 0.21 225.22 2975.92 -13.14 12.25 -13.14 0.29
   3071.00 0.59 208.94 3070.91 -13.69 11.89 -13.69 0.42
   3166.00 0.48 225.20 3165.91 -14.40 11.37 -14.40 0.19
   3261.00 0.40 207.26 3260.91 -14.98 10.94 -14.98 0.17
   3356.00 0.44 206.17 3355.90 -15.60 10.62 -15.60 0.04
   3451.00 0.27 205.97 3450.90 -16.13 10.36 -16.13 0.19
   3546.00 0.25  23.21 3545.90 -16.14 10.35 -16.14 0.54
   3647.00 0.25  23.96 3646.90 -15.73 10.52 -15.73 0.01
   3742.00 0.25   0.34 3741.90 -15.34 10.61 -15.34 0.11
   3837.00 0.38  44.10 3836.90 -14.91 10.83 -14.91 0.28
   3931.00 0.16 296.98 3930.90 -14.63 10.93 -14.63 0.48
   4026.00 0.27 285.80 4025.90 -14.51 10.60 -14.51 0.12
   4121.00 0.34 276.86 4120.90 -14.41 10.11 -14.41 0.09
   4216.00 0.33 266.56 4215.90 -14.40  9.55 -14.40 0.06
   4311.00 0.32 294.20 4310.89 -14.30  9.04 -14.30 0.16
   4405.00 0.36 282.88 4404.89 -14.13  8.51 -14.13 0.08
   4500.00 0.33 283.23 4499.89 -14.00  7.95 -14.00 0.03
   4595.00 0.45 354.62 4594.89 -13.57  7.65 -13.57 0.49
   4690.00 0.46 323.96 4689.89 -12.90  7.39 -12.90 0.25
   4709.00 0.20 290.05 4708.89 -12.82  7.31 -12.82 1.64
   4895.00 0.59 287.56 4894.88 -12.42  6.09 -12.42 0.21
   4975.00 0.40 283.25 4974.88 -12.23  5.42 -12.23 0.25
   5070.00 0.60 294.43 5069.87 -11.95  4.65 -11.95 0.23
   5164.00 0.75 320.55 5163.87 -11.27  3.81 -11.27 0.36
   5259.00 0.42 338.15 5258.86 -10.47  3.28 -10.47 0.39
   5354.00 0.48 340.99 5353.86  -9.77  3.02  -9.77 0.07
   5449.00 0.46 338.87 5448.86  -9.04  2.76  -9.04 0.03
   5512.00 0.39 355.76 5511.85  -8.58  2.65  -8.58 0.23
   5580.00 0.39 355.76 5579.85  -8.12  2.61  -8.12 0.00
"""


def test_published_real_survey_listing(tmp_path):
    from nearbit.survey.las import read_las_stations

    p = tmp_path / "schrock.las"
    p.write_text(SCHROCK_LAS)
    st = read_las_stations(p)
    assert len(st) == 64
    assert st.tie_in is not None and st.tie_in.tvd == pytest.approx(173.0 * 0.3048)
    assert st.tie_in.north == pytest.approx(-0.17 * 0.3048) and st.tie_in.east == pytest.approx(0.49 * 0.3048)
    t = minimum_curvature(st.md, st.inc, st.azi, st.tie_in, course_length=100 * 0.3048)
    rows = np.loadtxt(io.StringIO(SCHROCK_LAS.split("~A")[1].split("\n", 1)[1]))
    ft = 0.3048
    # The listing prints positions to 0.01 ft and angles to 0.01°. Per course, our increments
    # must match its increments to the printing of two positions (0.01 ft) plus what the
    # rounding of the printed angles can change over the course (±0.005° on I and on
    # sinI·A: ΔMD · 8.8e-5 ft/ft); cumulated, to the random walk of that rounding (0.05 ft).
    dmd = np.diff(rows[:, 0])
    bound = 0.0101 + dmd * 8.8e-5
    for ours, col in ((t.tvd, 3), (t.north, 4), (t.east, 5), (t.vertical_section, 6)):
        assert np.all(np.abs(np.diff(ours / ft) - np.diff(rows[:, col])) <= bound)
        assert np.abs(ours / ft - rows[:, col]).max() <= 0.05
    assert np.abs(t.tvd / ft - rows[:, 3]).max() <= 0.0075
    # DLS per 100 ft, printed to 0.01, from inclinations printed to 0.01° (a dogleg can move
    # by 0.01° over the course)
    assert np.all(np.abs(np.degrees(t.dls[1:]) - rows[1:, 7]) <= 0.0051 + 0.01 * 100 / dmd)

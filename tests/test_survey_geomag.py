"""Geomagnetic reference: IGRF-14 (ppigrf) and WMM (pygeomag) against published test values,
grid convergence, and the ReferenceField the lead wires into `nearbit process`."""
import datetime as dt

import numpy as np
import pytest

from nearbit.streams import ReferenceField
from nearbit.survey.geomag import (
    GeomagError, decimal_year, field_at, grid_azimuth_deg, grid_convergence_deg, reference_from_location,
    true_azimuth_deg, utm_central_meridian,
)

# NOAA/BGS WMM2025 test values (WMM2025 report / WMM2025_TestValues): decimal year, height
# above the ellipsoid (km), geodetic lat, lon, X, Y, Z (nT), D (deg).
WMM2025_TEST = [
    (2025.0, 0.0, 80.0, 0.0, 6521.6, 145.9, 54791.5, 1.28),
    (2025.0, 0.0, 0.0, 120.0, 39677.8, -109.6, -10580.2, -0.16),
    (2025.0, 0.0, -80.0, 240.0, 6117.5, 15751.9, -52022.5, 68.78),
    (2025.0, 100.0, 80.0, 0.0, 6216.0, 92.4, 52598.8, 0.85),
    (2027.5, 100.0, -80.0, 240.0, 5984.0, 14760.1, -49317.7, 67.93),
    (2025.0, 65.0, 43.0, 93.0, 24299.852822, 210.517066, 50037.923998, 0.50),
]

# IGRF-14 check values of the official igrf14syn synthesis program (geodetic; as tabulated in
# SatelliteToolboxGeomagneticField.jl test/IGRF14_test_geodetic.txt): decimal year, height
# (km), geodetic colatitude, east longitude, X, Y, Z, F (nT).
IGRF14_TEST = [
    (2012.2, 77.18, 4.81, 190.69, 750.03774, 394.68103, 55395.16588, 55401.64919),
    (1990.6, 34.18, 34.51, 24.06, 16779.17251, 1244.60056, 46474.73203, 49426.61609),
    (2022.1, 829.10, 46.47, 114.85, 17590.40262, -1731.07191, 33147.28408, 37565.42714),
    (2019.6, 861.84, 41.70, 23.47, 14724.38753, 1061.14256, 30350.70774, 33750.54181),
    (1985.1, 1008.02, 0.05, 0.32, 678.99083, -1271.85929, 37824.89930, 37852.36666),
]


def _date_of(year):
    y = int(year)
    start, end = dt.datetime(y, 1, 1), dt.datetime(y + 1, 1, 1)
    return (start + (end - start) * (year - y)).date()


@pytest.mark.parametrize("row", WMM2025_TEST)
def test_wmm2025_test_values(row):
    year, h_km, lat, lon, x, y, z, d = row
    day = _date_of(year)
    assert decimal_year(day) == pytest.approx(year, abs=1.5e-3)
    f = field_at(lat, lon, day, alt_m=h_km * 1000.0, model="wmm")
    # published to 0.1 nT and 0.01°; our date is the day, not the exact decimal year (≤ 0.5 day
    # of secular variation, < 0.1 nT)
    assert f.north_nt == pytest.approx(x, abs=0.15)
    assert f.east_nt == pytest.approx(y, abs=0.15)
    assert f.down_nt == pytest.approx(z, abs=0.15)
    assert f.declination_deg == pytest.approx(d, abs=0.006)
    assert f.model == "WMM2025"


@pytest.mark.parametrize("row", IGRF14_TEST)
def test_igrf14_check_values(row):
    year, h_km, colat, lon, x, y, z, total = row
    f = field_at(90.0 - colat, lon, _date_of(year), alt_m=h_km * 1000.0, model="igrf")
    # the date is rounded to the day (≤ 0.5 day of secular variation: < 0.1 nT)
    assert f.north_nt == pytest.approx(x, abs=0.1)
    assert f.east_nt == pytest.approx(y, abs=0.1)
    assert f.down_nt == pytest.approx(z, abs=0.1)
    assert f.total_nt == pytest.approx(total, abs=0.1)


def test_igrf14_project_reference_point():
    # REFERENCES.md: 39.0 N 117.5 E on 2021-06-01, IGRF-14 gives 54124.9 nT, dip 57.976°, D −7.344°
    ref = reference_from_location(39.0, 117.5, "2021-06-01")
    assert isinstance(ref, ReferenceField)
    assert ref.total_ut * 1000 == pytest.approx(54124.9, abs=0.1)
    assert ref.dip_deg == pytest.approx(57.976, abs=0.001)
    assert ref.declination_deg == pytest.approx(-7.344, abs=0.001)


def test_igrf_and_wmm_agree_where_both_valid():
    a = field_at(39.0, 117.5, "2026-03-01", model="igrf")
    b = field_at(39.0, 117.5, "2026-03-01", model="wmm")
    assert abs(a.total_nt - b.total_nt) < 150
    assert abs(a.dip_deg - b.dip_deg) < 0.1
    assert abs(a.declination_deg - b.declination_deg) < 0.2


def test_altitude_below_ellipsoid_increases_field():
    up = field_at(60.0, 5.0, "2025-06-01", alt_m=0.0)
    down = field_at(60.0, 5.0, "2025-06-01", alt_m=-4000.0)
    # a dipole-like field grows as r^-3: about 3 * 4/6371 relative
    assert down.total_nt / up.total_nt - 1 == pytest.approx(3 * 4.0 / 6371.0, rel=0.2)


@pytest.mark.parametrize("args", [
    (95.0, 0.0, "2025-01-01"), (10.0, 0.0, "2031-01-01"), (10.0, 0.0, "2025-13-01"), (10.0, 0.0, "yesterday"),
])
def test_bad_site_or_date(args):
    with pytest.raises(GeomagError):
        reference_from_location(*args)
    with pytest.raises(GeomagError):
        field_at(10.0, 0.0, "2019-06-01", model="wmm")


def test_grid_convergence():
    assert utm_central_meridian(117.5) == 117.0
    assert utm_central_meridian(-98.36) == -99.0
    assert grid_convergence_deg(39.0, 117.0) == 0.0
    assert grid_convergence_deg(0.0, 119.0, 117.0) == pytest.approx(0.0, abs=1e-12)
    # sphere limit atan(tan Δλ sin φ); the ellipsoid terms add O(η² Δλ³), under 1e-5° here
    for lat, dl in ((39.0, 0.5), (60.0, 2.9), (-35.0, -2.5)):
        sphere = np.degrees(np.arctan(np.tan(np.radians(dl)) * np.sin(np.radians(lat))))
        assert grid_convergence_deg(lat, 117.0 + dl, 117.0) == pytest.approx(sphere, abs=5e-5)
    # east of the central meridian in the north: grid north east of true north, γ > 0
    assert grid_convergence_deg(50.0, 118.0, 117.0) > 0
    assert grid_convergence_deg(-50.0, 118.0, 117.0) < 0


def test_azimuth_references():
    assert true_azimuth_deg(10.0, -6.5) == pytest.approx(3.5)
    assert true_azimuth_deg(3.0, -6.5) == pytest.approx(356.5)
    assert grid_azimuth_deg(3.5, 0.315) == pytest.approx(3.185)

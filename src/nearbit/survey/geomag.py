"""Geomagnetic reference field at a well site, declination and grid convergence.

The field comes from a maintained model library, never from coefficients of our own:

* IGRF-14 (International Geomagnetic Reference Field, 14th generation, IAGA V-MOD, valid
  1900-2030) through ``ppigrf`` (``ppigrf.igrf(lon, lat, h_km, datetime)``, geodetic
  coordinates, returns east/north/up in nT);
* WMM2025 (World Magnetic Model 2025, NOAA/BGS, valid 2025.0-2030.0; WMM2020 for 2020-2025)
  through ``pygeomag`` (``GeoMag(...).calculate(glat, glon, alt_km, decimal_year)``).

Both are checked in ``tests/test_survey_geomag.py`` against the models' test values (NOAA's
WMM2025 test values; IGRF-14 values of the official ``igrf14syn`` synthesis program).

Angles: dip (inclination of the field) down positive, declination east positive, both in
degrees at this module's boundary, as in :class:`nearbit.streams.ReferenceField`. Azimuths
(docs/conventions.md): true = magnetic + declination; grid = true − grid convergence.
"""
from __future__ import annotations

import datetime as _dt
from dataclasses import dataclass

import numpy as np

from ..streams.stream import G_STANDARD, ReferenceField

MODELS = ("igrf", "wmm")

#: WGS84 ellipsoid (semi-major axis m, flattening)
WGS84_A = 6378137.0
WGS84_F = 1.0 / 298.257223563


class GeomagError(ValueError):
    """A location or date the model cannot serve; str() is one line for the user."""


@dataclass(frozen=True)
class GeomagneticField:
    """The main field at a site: components in nT (north, east, down), and derived angles."""

    north_nt: float
    east_nt: float
    down_nt: float
    model: str
    latitude_deg: float
    longitude_deg: float
    altitude_m: float
    date: _dt.date

    @property
    def total_nt(self) -> float:
        return float(np.sqrt(self.north_nt**2 + self.east_nt**2 + self.down_nt**2))

    @property
    def horizontal_nt(self) -> float:
        return float(np.hypot(self.north_nt, self.east_nt))

    @property
    def dip_deg(self) -> float:
        """Dip θ = atan2(Z, H), down positive."""
        return float(np.degrees(np.arctan2(self.down_nt, self.horizontal_nt)))

    @property
    def declination_deg(self) -> float:
        """Declination D = atan2(Y, X), east positive."""
        return float(np.degrees(np.arctan2(self.east_nt, self.north_nt)))

    def reference(self, gravity: float = G_STANDARD) -> ReferenceField:
        return ReferenceField(self.total_nt / 1000.0, self.dip_deg, self.declination_deg, gravity)

    def as_dict(self) -> dict:
        return {
            "model": self.model, "latitude_deg": self.latitude_deg, "longitude_deg": self.longitude_deg,
            "altitude_m": self.altitude_m, "date": self.date.isoformat(),
            "total_nt": self.total_nt, "total_ut": self.total_nt / 1000.0,
            "horizontal_nt": self.horizontal_nt, "north_nt": self.north_nt, "east_nt": self.east_nt,
            "down_nt": self.down_nt, "dip_deg": self.dip_deg, "declination_deg": self.declination_deg,
        }


def parse_date(text) -> _dt.date:
    """A date from 'YYYY-MM-DD' (or a date/datetime object)."""
    if isinstance(text, _dt.datetime):
        return text.date()
    if isinstance(text, _dt.date):
        return text
    try:
        return _dt.date.fromisoformat(str(text).strip())
    except ValueError:
        raise GeomagError(f"date '{text}' is not YYYY-MM-DD") from None


def decimal_year(date: _dt.date) -> float:
    """Decimal year of a date at 00:00 UTC: year + day-of-year fraction (leap years counted)."""
    start = _dt.date(date.year, 1, 1)
    length = (_dt.date(date.year + 1, 1, 1) - start).days
    return date.year + (date - start).days / length


def _check_site(lat, lon, alt_m):
    if not np.isfinite(lat) or not -90.0 <= lat <= 90.0:
        raise GeomagError(f"latitude {lat!r}: must be within ±90°")
    if not np.isfinite(lon) or not -180.0 <= lon <= 360.0:
        raise GeomagError(f"longitude {lon!r}: must be within -180..360°")
    if not np.isfinite(alt_m) or not -12_000.0 <= alt_m <= 2_000_000.0:
        raise GeomagError(f"altitude {alt_m!r} m: outside -12 km..2000 km")


def field_at(lat, lon, date, alt_m: float = 0.0, model: str = "igrf") -> GeomagneticField:
    """Main geomagnetic field at geodetic latitude/longitude (°), altitude above the WGS84
    ellipsoid (m; negative below it, e.g. true vertical depth below a sea-level datum) and
    date, from IGRF-14 (``model='igrf'``, 1900-2030) or WMM (``'wmm'``, 2020-2030)."""
    lat, lon, alt_m = float(lat), float(lon), float(alt_m)
    _check_site(lat, lon, alt_m)
    day = parse_date(date)
    model = str(model).lower()
    if model not in MODELS:
        raise GeomagError(f"unknown model '{model}' (choose from {', '.join(MODELS)})")
    year = decimal_year(day)
    lon180 = lon - 360.0 if lon > 180.0 else lon
    if model == "igrf":
        if not 1900.0 <= year < 2030.0:
            raise GeomagError(f"date {day.isoformat()}: IGRF-14 is defined for 1900-2029")
        import ppigrf

        be, bn, bu = ppigrf.igrf(lon180, lat, alt_m / 1000.0, _dt.datetime(day.year, day.month, day.day))
        north, east, down = float(np.ravel(bn)[0]), float(np.ravel(be)[0]), -float(np.ravel(bu)[0])
        name = "IGRF-14"
    else:
        if not 2020.0 <= year < 2030.0:
            raise GeomagError(f"date {day.isoformat()}: WMM is available here for 2020-2029 (WMM2020, WMM2025)")
        from pygeomag import GeoMag

        cof = "wmm/WMM_2025.COF" if year >= 2025.0 else "wmm/WMM_2020.COF"
        res = GeoMag(coefficients_file=cof).calculate(glat=lat, glon=lon180, alt=alt_m / 1000.0, time=year)
        north, east, down = float(res.x), float(res.y), float(res.z)
        name = "WMM2025" if year >= 2025.0 else "WMM2020"
    return GeomagneticField(north, east, down, name, lat, lon, alt_m, day)


def reference_from_location(lat, lon, date, alt_m: float = 0.0, model: str = "igrf",
                            gravity: float = G_STANDARD) -> ReferenceField:
    """The :class:`ReferenceField` (F µT, dip °, declination °) of a site and date.

    ``lat``, ``lon`` geodetic degrees (east positive); ``date`` 'YYYY-MM-DD' or a date;
    ``alt_m`` metres above the WGS84 ellipsoid; ``model`` 'igrf' (IGRF-14) or 'wmm'.
    Raises :class:`GeomagError` (a ValueError) for a site or date the model cannot serve.
    """
    return field_at(lat, lon, date, alt_m, model).reference(gravity)


def utm_central_meridian(lon) -> float:
    """Central meridian (°) of the UTM zone containing longitude ``lon`` (no Norway/Svalbard
    exceptions)."""
    lon180 = ((float(lon) + 180.0) % 360.0) - 180.0
    zone = min(int((lon180 + 180.0) // 6.0) + 1, 60)
    return -183.0 + 6.0 * zone


def grid_convergence_deg(lat, lon, central_meridian_deg=None) -> float:
    """Grid convergence γ (°) of a Transverse Mercator grid: the angle from true north to
    grid north, positive when grid north lies east of true north (east of the central
    meridian in the northern hemisphere). Grid azimuth = true azimuth − γ.

    Redfearn's series on the WGS84 ellipsoid (Redfearn 1948, Empire Survey Review 9(69);
    as printed e.g. in Snyder 1987, USGS Prof. Paper 1395, and the OSGB "Guide to coordinate
    systems in Great Britain"):

        γ = Δλ sinφ [1 + (Δλ² cos²φ / 3)(1 + 3η² + 2η⁴) + (Δλ⁴ cos⁴φ / 15)(2 − tan²φ)],

    Δλ = λ − λ0 (rad), η² = e'² cos²φ. Good to well under 0.001° within a 6° UTM zone. On a
    sphere (η = 0) it is the series of atan(tan Δλ sin φ). ``central_meridian_deg`` defaults
    to the UTM zone's.
    """
    lam0 = utm_central_meridian(lon) if central_meridian_deg is None else float(central_meridian_deg)
    dl = np.radians(((float(lon) - lam0 + 180.0) % 360.0) - 180.0)
    phi = np.radians(float(lat))
    e2 = WGS84_F * (2.0 - WGS84_F)
    ep2 = e2 / (1.0 - e2)
    eta2 = ep2 * np.cos(phi) ** 2
    c2 = np.cos(phi) ** 2
    t2 = np.tan(phi) ** 2
    gamma = dl * np.sin(phi) * (1.0 + dl**2 * c2 / 3.0 * (1.0 + 3.0 * eta2 + 2.0 * eta2**2)
                                + dl**4 * c2**2 / 15.0 * (2.0 - t2))
    return float(np.degrees(gamma))


def true_azimuth_deg(magnetic_azimuth_deg, declination_deg):
    """True azimuth = magnetic + declination (east positive), wrapped to [0, 360)."""
    return np.mod(np.asarray(magnetic_azimuth_deg, float) + declination_deg, 360.0)


def grid_azimuth_deg(true_azimuth, convergence_deg):
    """Grid azimuth = true − convergence, wrapped to [0, 360)."""
    return np.mod(np.asarray(true_azimuth, float) - convergence_deg, 360.0)

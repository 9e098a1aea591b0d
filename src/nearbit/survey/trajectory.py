"""Well trajectory from survey stations by the minimum-curvature method.

Between stations 1 and 2 (measured depths M1 < M2, inclinations I, azimuths A, radians)
the path is a circular arc. Its dogleg angle is

    β = 2 asin √( sin²((I2 − I1)/2) + sinI1 sinI2 sin²((A2 − A1)/2) )

(the haversine form of cos β = cos(I2 − I1) − sinI1 sinI2 (1 − cos(A2 − A1)), accurate for
small β), and the ratio factor RF = (2/β) tan(β/2) (→ 1 + β²/12 as β → 0) turns the
balanced-tangential steps into the arc's:

    ΔN   = ΔM/2 (sinI1 cosA1 + sinI2 cosA2) RF
    ΔE   = ΔM/2 (sinI1 sinA1 + sinI2 sinA2) RF
    ΔTVD = ΔM/2 (cosI1 + cosI2) RF

Sources: API Bulletin D20 (1985), "Directional Drilling Survey Calculation Methods and
Terminology"; Sawaryn & Thorogood 2005, "A Compendium of Directional Calculations Based on
the Minimum Curvature Method", SPE Drilling & Completion 20(1), SPE 84246.

Rates (per 30 m, the course length of the metric convention): dogleg severity
DLS = β/ΔM · 30 m, build = ΔI/ΔM · 30 m, turn = ΔA/ΔM · 30 m with ΔA wrapped to ±180°;
reported at the lower station of each course, 0 at the first. Vertical section:
VS = (N − N0) cos φ + (E − E0) sin φ for the section azimuth φ and origin (N0, E0).
Lengths in metres; angles in radians here, degrees in files.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

COURSE_LENGTH_M = 30.0


@dataclass(frozen=True)
class TieIn:
    """Position (TVD, N, E, m) of the station at measured depth ``md``; None: the first
    station, at 0, 0, 0."""

    md: float | None = None
    tvd: float = 0.0
    north: float = 0.0
    east: float = 0.0


@dataclass
class Trajectory:
    """Positions and rates per station (arrays): md, inc, azi (rad), tvd, north, east (m),
    dogleg (rad, course ending at the station), dls, build, turn (rad per ``course_length``
    metres), vertical_section (m), closure distance (m) and direction (rad)."""

    md: np.ndarray
    inc: np.ndarray
    azi: np.ndarray
    tvd: np.ndarray
    north: np.ndarray
    east: np.ndarray
    dogleg: np.ndarray
    dls: np.ndarray
    build: np.ndarray
    turn: np.ndarray
    vertical_section: np.ndarray
    section_azimuth: float
    course_length: float = COURSE_LENGTH_M

    @property
    def closure_distance(self):
        return np.hypot(self.north, self.east)

    @property
    def closure_azimuth(self):
        return np.mod(np.arctan2(self.east, self.north), 2 * np.pi)

    def columns(self) -> dict:
        """File columns, degrees and metres (CSV of ``nearbit survey``)."""
        k = np.degrees(1.0)
        cl = int(self.course_length) if float(self.course_length).is_integer() else self.course_length
        return {
            "md_m": self.md, "inc_deg": self.inc * k, "azi_deg": np.mod(self.azi * k, 360.0),
            "tvd_m": self.tvd, "north_m": self.north, "east_m": self.east,
            f"dls_deg_{cl}m": self.dls * k, f"build_deg_{cl}m": self.build * k,
            f"turn_deg_{cl}m": self.turn * k, "vsect_m": self.vertical_section,
            "closure_m": self.closure_distance, "closure_azi_deg": self.closure_azimuth * k,
            "dogleg_deg": self.dogleg * k,
        }


def dogleg_angle(inc1, azi1, inc2, azi2):
    """Dogleg β between two stations (rad), haversine form (see module docstring)."""
    x = np.sin(0.5 * (inc2 - inc1)) ** 2 + np.sin(inc1) * np.sin(inc2) * np.sin(0.5 * (azi2 - azi1)) ** 2
    return 2.0 * np.arcsin(np.sqrt(np.clip(x, 0.0, 1.0)))


def ratio_factor(beta):
    """RF = (2/β) tan(β/2); series 1 + β²/12 + β⁴/120 below β = 1e-4 rad."""
    beta = np.asarray(beta, float)
    small = beta < 1e-4
    safe = np.where(small, 1.0, beta)
    return np.where(small, 1.0 + beta**2 / 12.0 + beta**4 / 120.0, 2.0 / safe * np.tan(0.5 * safe))


def minimum_curvature(md, inc, azi, tie_in: TieIn = TieIn(), section_azimuth: float = 0.0,
                      section_origin=(0.0, 0.0), course_length: float = COURSE_LENGTH_M) -> Trajectory:
    """Minimum-curvature trajectory of stations md (m, strictly increasing), inc, azi (rad).

    ``tie_in`` fixes the position of the station at ``tie_in.md`` (which must be one of the
    stations' MDs; default the first); ``section_azimuth`` (rad) and ``section_origin``
    (N0, E0, m) define the vertical section.
    """
    md = np.asarray(md, float)
    inc = np.asarray(inc, float)
    azi = np.asarray(azi, float)
    n = len(md)
    if n == 0:
        raise ValueError("no stations")
    if n > 1 and not (np.diff(md) > 0).all():
        i = int(np.flatnonzero(np.diff(md) <= 0)[0])
        raise ValueError(f"station {i + 2}: measured depth {md[i + 1]:g} m not greater than {md[i]:g} m")
    dmd = np.diff(md)
    beta = dogleg_angle(inc[:-1], azi[:-1], inc[1:], azi[1:])
    rf = ratio_factor(beta)
    half = 0.5 * dmd * rf
    dn = half * (np.sin(inc[:-1]) * np.cos(azi[:-1]) + np.sin(inc[1:]) * np.cos(azi[1:]))
    de = half * (np.sin(inc[:-1]) * np.sin(azi[:-1]) + np.sin(inc[1:]) * np.sin(azi[1:]))
    dv = half * (np.cos(inc[:-1]) + np.cos(inc[1:]))
    north = np.concatenate([[0.0], np.cumsum(dn)])
    east = np.concatenate([[0.0], np.cumsum(de)])
    tvd = np.concatenate([[0.0], np.cumsum(dv)])
    if tie_in.md is None:
        k = 0
    else:
        hit = np.flatnonzero(np.abs(md - tie_in.md) <= 1e-6 * max(1.0, abs(tie_in.md)))
        if hit.size == 0:
            raise ValueError(f"tie-in MD {tie_in.md:g} m is not the MD of a station "
                             f"(stations from {md[0]:g} to {md[-1]:g} m)")
        k = int(hit[0])
    north += tie_in.north - north[k]
    east += tie_in.east - east[k]
    tvd += tie_in.tvd - tvd[k]
    scale = course_length / np.where(dmd > 0, dmd, np.nan)
    dazi = np.mod(azi[1:] - azi[:-1] + np.pi, 2 * np.pi) - np.pi
    z = np.zeros(1)
    vs = (north - section_origin[0]) * np.cos(section_azimuth) + (east - section_origin[1]) * np.sin(section_azimuth)
    return Trajectory(
        md=md, inc=inc, azi=azi, tvd=tvd, north=north, east=east,
        dogleg=np.concatenate([z, beta]), dls=np.concatenate([z, beta * scale]),
        build=np.concatenate([z, (inc[1:] - inc[:-1]) * scale]), turn=np.concatenate([z, dazi * scale]),
        vertical_section=vs, section_azimuth=float(section_azimuth), course_length=course_length,
    )


def interpolate(traj: Trajectory, md_new) -> tuple:
    """Inclination and azimuth (rad) at measured depths ``md_new`` inside the surveyed
    interval, along the minimum-curvature arcs (Sawaryn & Thorogood 2005, eq. for the
    tangent at a fraction of the arc: t(s) = [sin((1−s)β) t1 + sin(sβ) t2] / sin β)."""
    md_new = np.asarray(md_new, float)
    j = np.clip(np.searchsorted(traj.md, md_new, side="right") - 1, 0, len(traj.md) - 2)
    m1, m2 = traj.md[j], traj.md[j + 1]
    s = (md_new - m1) / (m2 - m1)

    def unit(i, a):
        return np.stack([np.sin(i) * np.cos(a), np.sin(i) * np.sin(a), np.cos(i)], axis=-1)

    t1 = unit(traj.inc[j], traj.azi[j])
    t2 = unit(traj.inc[j + 1], traj.azi[j + 1])
    beta = traj.dogleg[j + 1]
    small = beta < 1e-9
    sb = np.where(small, 1.0, np.sin(beta))
    w1 = np.where(small, 1.0 - s, np.sin((1.0 - s) * beta) / sb)
    w2 = np.where(small, s, np.sin(s * beta) / sb)
    t = w1[:, None] * t1 + w2[:, None] * t2
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    inc = np.arctan2(np.hypot(t[:, 0], t[:, 1]), t[:, 2])
    azi = np.mod(np.arctan2(t[:, 1], t[:, 0]), 2 * np.pi)
    return inc, azi

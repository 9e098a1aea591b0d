"""M7: dynamic gravity toolface from the magnetic toolface (seed §2.4, eq. 25-26).

Vibration swamps the radial accelerometers of a rotating tool, but hardly touches the
fluxgates. Since GTF − MTF = Δ(I, A, θ) depends only on the slowly varying inclination and
azimuth (CONVENTIONS.md),

    GTF = MTF + Δ(I, A_mag, θ),   Δ = atan2(−sin A, cos I cos A − tan θ sin I)

with I, A from KF3 and MTF from KF1 (the fluxgates carried through the gyro).

Deviation: eq. (25) is printed with arctan (the quadrant is lost) and a −90° offset tied to the
authors' toolface reference; the form above is derived in our conventions and is exact.

Geometries where an angle does not exist are reported, not computed:
* near vertical (I < ``vertical_inc_deg``): azimuth and GTF are undefined; MTF is kept;
* tool axis near the field vector (angle < ``along_field_deg``): MTF and Δ are undefined;
  GTF is then taken from KF1's attitude (gravity) when the hole is inclined.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..conventions.formulas import toolface_offset, wrap_2pi


@dataclass
class ToolfaceSettings:
    vertical_inc_deg: float = 1.0
    along_field_deg: float = 3.0


def along_field(inc, azi_mag, dip, along_field_deg):
    """Rows whose tool axis is within ``along_field_deg`` of the field vector (either way),
    where MTF and Δ are undefined: cos(axis, field) = sin I cos A cos θ + cos I sin θ."""
    cos_axis_field = np.sin(inc) * np.cos(azi_mag) * np.cos(dip) + np.cos(inc) * np.sin(dip)
    return np.abs(cos_axis_field) > np.cos(np.radians(along_field_deg))


def dynamic_toolface(inc, azi_mag, mtf, dip, gtf_fallback, settings: ToolfaceSettings = ToolfaceSettings()):
    """Vectorised M7 over arrays (rad). Returns (gtf, near_vertical, along_field) where gtf is
    NaN where it is undefined."""
    inc = np.asarray(inc, float)
    azi_mag = np.asarray(azi_mag, float)
    delta = toolface_offset(inc, azi_mag, dip)
    gtf = wrap_2pi(np.asarray(mtf, float) + delta)
    along = along_field(inc, azi_mag, dip, settings.along_field_deg)
    vertical = inc < np.radians(settings.vertical_inc_deg)
    gtf = np.where(along, gtf_fallback, gtf)
    gtf = np.where(vertical, np.nan, gtf)
    return gtf, vertical, along


class DynamicToolface:
    """Streaming M7: ``update(inc, azi_mag, mtf, gtf_fallback) -> gtf`` (rad, NaN where
    undefined); ``batch`` is :func:`dynamic_toolface`."""

    def __init__(self, dip_deg: float, settings: ToolfaceSettings = ToolfaceSettings()):
        self.dip = np.radians(dip_deg)
        self.s = settings

    def update(self, inc, azi_mag, mtf, gtf_fallback):
        g, _, _ = dynamic_toolface(np.array([inc]), np.array([azi_mag]), np.array([mtf]), self.dip,
                                   np.array([gtf_fallback]), self.s)
        return float(g[0])

    def batch(self, inc, azi_mag, mtf, gtf_fallback):
        return dynamic_toolface(inc, azi_mag, mtf, self.dip, gtf_fallback, self.s)

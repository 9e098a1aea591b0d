"""M7: dynamic gravity toolface from the magnetic toolface (seed §2.4, eq. 25-26).

Vibration swamps the radial accelerometers of a rotating tool, but hardly touches the
fluxgates. Since GTF − MTF = Δ(I, A, θ) depends only on the slowly varying inclination and
azimuth (docs/conventions.md),

    GTF = MTF + Δ(I, A_mag, θ),   Δ = atan2(−sin A, cos I cos A − tan θ sin I)

with I, A from KF3 and MTF from KF1 (the fluxgates carried through the gyro).

Deviation: eq. (25) is printed with arctan (the quadrant is lost) and a −90° offset tied to the
authors' toolface reference; the form above is derived in our conventions and is exact.

Geometries where an angle does not exist are reported, not computed:
* near vertical (I < ``vertical_inc_deg``, or I < 4σ of inclination): azimuth and GTF are
  undefined; MTF is kept. The σ test is ours: with I within its own error of zero the
  direction of the tilt is unknown and the linearised σ of azimuth (∝ 1/sin I) no longer
  bounds it (at a true 0.4° an estimate of 1.7 ± 0.8° had its azimuth 75° off); 4σ, because a
  tilt error that large is 1 row in 16,000 of a Gaussian;
* tool axis near the field vector (angle < ``along_field_deg``): MTF and Δ are undefined;
  GTF is then taken from KF1's attitude (gravity) when the hole is inclined.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..conventions.formulas import toolface_offset, wrap_2pi
from ..settings import Settings, setting
from .stage import StageState, restore_fields, snapshot


@dataclass(frozen=True)
class ToolfaceSettings(Settings):
    """M7's limits of the geometries where an angle is not defined (see the module docstring)."""

    vertical_inc_deg: float = setting(
        1.0, unit="°", meaning="below this inclination (or below 4σ of the inclination) the hole counts as "
        "vertical: no azimuth and no gravity toolface (the magnetic toolface is kept)")
    along_field_deg: float = setting(
        3.0, unit="°", meaning="a tool axis within this angle of the field vector (either way) leaves the "
        "magnetic toolface undefined: the gravity toolface is then taken from KF1's attitude")


#: inclination within this many of its own σ of zero: no azimuth or GTF
VERTICAL_SIGMAS = 4.0


def near_vertical(inc, inc_sigma, vertical_inc_deg):
    """Rows where the hole is not measurably off vertical (rad in, bool out): I below
    ``vertical_inc_deg`` or below VERTICAL_SIGMAS·σ_I (NaN σ: the threshold alone)."""
    inc = np.asarray(inc, float)
    lim = np.radians(vertical_inc_deg)
    if inc_sigma is not None:
        lim = np.fmax(lim, VERTICAL_SIGMAS * np.asarray(inc_sigma, float))
    return inc < lim


def along_field(inc, azi_mag, dip, along_field_deg):
    """Rows whose tool axis is within ``along_field_deg`` of the field vector (either way),
    where MTF and Δ are undefined: cos(axis, field) = sin I cos A cos θ + cos I sin θ."""
    cos_axis_field = np.sin(inc) * np.cos(azi_mag) * np.cos(dip) + np.cos(inc) * np.sin(dip)
    return np.abs(cos_axis_field) > np.cos(np.radians(along_field_deg))


def dynamic_toolface(inc, azi_mag, mtf, dip, gtf_fallback, settings: ToolfaceSettings = ToolfaceSettings(),
                     inc_sigma=None):
    """Vectorised M7 over arrays (rad). Returns (gtf, near_vertical, along_field) where gtf is
    NaN where it is undefined; ``inc_sigma`` (rad) widens the near-vertical test."""
    inc = np.asarray(inc, float)
    azi_mag = np.asarray(azi_mag, float)
    delta = toolface_offset(inc, azi_mag, dip)
    gtf = wrap_2pi(np.asarray(mtf, float) + delta)
    along = along_field(inc, azi_mag, dip, settings.along_field_deg)
    vertical = near_vertical(inc, inc_sigma, settings.vertical_inc_deg)
    gtf = np.where(along, gtf_fallback, gtf)
    gtf = np.where(vertical, np.nan, gtf)
    return gtf, vertical, along


class DynamicToolface:
    """Streaming M7: ``update(inc, azi_mag, mtf, gtf_fallback, inc_sigma=None) -> gtf`` (rad,
    NaN where undefined); ``batch`` is :func:`dynamic_toolface` (new arrays). A function of
    the row alone: no state and no clock, so ``state()`` is an empty snapshot and ``restore``
    only checks it (the stage interface of :mod:`nearbit.fusion.pipeline`)."""

    #: no mutable state
    STATE_FIELDS = ()

    def __init__(self, dip_deg: float, settings: ToolfaceSettings = ToolfaceSettings()):
        self.dip = np.radians(dip_deg)
        self.s = settings

    def state(self) -> StageState:
        """The (empty) snapshot."""
        return snapshot(self, self.STATE_FIELDS)

    def restore(self, state: StageState) -> None:
        """Check that ``state`` is a snapshot of this stage (there is nothing to set)."""
        restore_fields(self, state, self.STATE_FIELDS)

    def update(self, inc, azi_mag, mtf, gtf_fallback, inc_sigma=None):
        g, _, _ = dynamic_toolface(np.array([inc]), np.array([azi_mag]), np.array([mtf]), self.dip,
                                   np.array([gtf_fallback]), self.s,
                                   None if inc_sigma is None else np.array([inc_sigma]))
        return float(g[0])

    def batch(self, inc, azi_mag, mtf, gtf_fallback, inc_sigma=None):
        return dynamic_toolface(inc, azi_mag, mtf, self.dip, gtf_fallback, self.s, inc_sigma)

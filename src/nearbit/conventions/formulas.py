"""Classic single-sample survey formulas and angle arithmetic (docs/conventions.md).

These are the static-survey equations of MWD practice in the ISCWSA tool frame; applied to
every sample of a rotating tool they are the seed's "direct NWD measurement", the baseline of
every method. Inputs are arrays of shape (...); G in any consistent unit, B likewise; angles
returned in radians, azimuth and toolfaces in [0, 2π), inclination in [0, π].
"""
from __future__ import annotations

import numpy as np

TWO_PI = 2.0 * np.pi


def wrap_2pi(a):
    """Angle wrapped to [0, 2π)."""
    out = np.mod(a, TWO_PI)
    # np.mod can return exactly 2π for tiny negative inputs
    return np.where(out >= TWO_PI, 0.0, out)


def wrap_pi(a):
    """Angle wrapped to [−π, π): the signed difference form."""
    out = np.mod(np.asarray(a, float) + np.pi, TWO_PI) - np.pi
    # np.mod returns exactly 2π for tiny negative arguments: that is −π, not π
    return np.where(out >= np.pi, out - TWO_PI, out)


def wrap_deg(a):
    """Degrees wrapped to [0, 360)."""
    out = np.mod(a, 360.0)
    return np.where(out >= 360.0, 0.0, out)


def angle_diff_deg(a, b):
    """Signed difference a − b in degrees, wrapped to [−180, 180)."""
    out = np.mod(np.asarray(a, float) - np.asarray(b, float) + 180.0, 360.0) - 180.0
    return np.where(out >= 180.0, out - 360.0, out)


def circular_mean(a, axis=None, weights=None):
    """Circular mean of angles (rad), in [0, 2π); NaN where the resultant vanishes."""
    a = np.asarray(a, float)
    w = np.ones_like(a) if weights is None else np.asarray(weights, float)
    s = np.sum(w * np.sin(a), axis=axis)
    c = np.sum(w * np.cos(a), axis=axis)
    r = np.hypot(s, c)
    with np.errstate(invalid="ignore"):
        return np.where(r > 1e-15 * np.sum(w, axis=axis), wrap_2pi(np.arctan2(s, c)), np.nan)


def circular_std(a, axis=None):
    """Circular standard deviation √(−2 ln R) of angles (rad)."""
    a = np.asarray(a, float)
    r = np.hypot(np.mean(np.sin(a), axis=axis), np.mean(np.cos(a), axis=axis))
    return np.sqrt(-2.0 * np.log(np.clip(r, 1e-300, 1.0)))


def inclination(gx, gy, gz):
    """I = atan2(√(Gx² + Gy²), Gz)."""
    return np.arctan2(np.hypot(gx, gy), gz)


def gravity_toolface(gx, gy):
    """GTF = atan2(−Gx, −Gy), clockwise from the high side looking downhole."""
    return wrap_2pi(np.arctan2(-np.asarray(gx, float), -np.asarray(gy, float)))


def magnetic_toolface(bx, by):
    """MTF = atan2(Bx, By), clockwise from magnetic north projected on the tool face."""
    return wrap_2pi(np.arctan2(bx, by))


def magnetic_azimuth(gx, gy, gz, bx, by, bz):
    """A (magnetic) = atan2((Gx·By − Gy·Bx)·|G|, Bz·(Gx² + Gy²) − Gz·(Gx·Bx + Gy·By))."""
    g = np.sqrt(gx * gx + gy * gy + gz * gz)
    num = (gx * by - gy * bx) * g
    den = bz * (gx * gx + gy * gy) - gz * (gx * bx + gy * by)
    return wrap_2pi(np.arctan2(num, den))


def total_gravity(gx, gy, gz):
    """Gtotal = |G|."""
    return np.sqrt(gx * gx + gy * gy + gz * gz)


def total_field(bx, by, bz):
    """Btotal = |B|."""
    return np.sqrt(bx * bx + by * by + bz * bz)


def dip_angle(gx, gy, gz, bx, by, bz):
    """Magnetic dip θ = asin((G·B)/(|G||B|)), down positive."""
    gb = gx * bx + gy * by + gz * bz
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.arcsin(np.clip(gb / (total_gravity(gx, gy, gz) * total_field(bx, by, bz)), -1, 1))


def toolface_offset(inclination_rad, magnetic_azimuth_rad, dip_rad):
    """Δ = GTF − MTF = atan2(−sin A, cos I cos A − tan θ sin I), A magnetic (seed eq. 25).

    Deviation from the seed: eq. (25) is printed as −90° + arctan(sin A / (cos I cos A −
    tan θ sin I)); the arctan loses the quadrant and the −90° belongs to the authors' toolface
    reference. The form here is derived from the readings of docs/conventions.md and holds to machine
    precision. It is undefined (0/0) only where the tool axis lies along the field vector:
    A = 0 with I = 90° − θ (parallel) or A = 180° with I = 90° + θ (antiparallel). At I = 0
    it reduces to −A, so MTF = GTF + A there, as docs/conventions.md states.
    """
    a = np.asarray(magnetic_azimuth_rad, float)
    i = np.asarray(inclination_rad, float)
    return wrap_2pi(np.arctan2(-np.sin(a), np.cos(i) * np.cos(a) - np.tan(dip_rad) * np.sin(i)))


def survey_angles(g, b):
    """All classic single-sample angles of readings g (..., 3) and b (..., 3).

    Returns a dict of arrays: inc, azi_mag, gtf, mtf (rad), gtotal, btotal (input units),
    dip (rad).
    """
    g = np.asarray(g, float)
    b = np.asarray(b, float)
    gx, gy, gz = g[..., 0], g[..., 1], g[..., 2]
    bx, by, bz = b[..., 0], b[..., 1], b[..., 2]
    return {
        "inc": inclination(gx, gy, gz),
        "azi_mag": magnetic_azimuth(gx, gy, gz, bx, by, bz),
        "gtf": gravity_toolface(gx, gy),
        "mtf": magnetic_toolface(bx, by),
        "gtotal": total_gravity(gx, gy, gz),
        "btotal": total_field(bx, by, bz),
        "dip": dip_angle(gx, gy, gz, bx, by, bz),
    }

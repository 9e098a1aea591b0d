"""Axial (drill-string) magnetic interference correction: the "short-collar" azimuth.

Magnetised steel above and below the non-magnetic collar adds a field along the tool axis
that biases Bz, and so the azimuth, by about ΔBz·sinI·sinA / (F cosθ) (rad). The
short-collar methods (Russell & Roesler 1985, SPE 13476; Grindrod & Wolff 1983, IADC/SPE
11382; textbook treatment in Jamieson, "Introduction to Wellbore Positioning", 2012, ch. 5)
do not use Bz: the azimuth is solved from the radial fluxgates and the known reference field.

Formulation used here (our own, in docs/conventions.md's frame). With I and the gravity toolface
T from the accelerometers, the radial readings rotate to the high-side / right-side axes:

    B_hs = Bx sinT + By cosT = H cosI cosA − V sinI
    B_rs = Bx cosT − By sinT = H sinA

with H = F cosθ and V = F sinθ the horizontal and vertical reference field and A the
magnetic azimuth. Bz does not appear. A is the least-squares solution of these two equations,

    min_A  (B_hs + V sinI − H cosI cosA)² + (B_rs − H sinA)²,

solved by Gauss-Newton from several starts. Its Jacobian has squared norm
H²(cos²A + cos²I sin²A) = H²(1 − sin²I sin²A): the radial field stops depending on the
azimuth where sinI·|sinA| → 1, the tool horizontal and pointing magnetic east or west. This
is the 1 − sin²I sin²A denominator of the ISCWSA error model's terms for axially corrected
surveys. A reading error δ then becomes an azimuth error of about
δ / (H √(1 − sin²I sin²A)); we warn above :data:`GEOMETRY_LIMIT` = 0.94 for sinI·|sinA|,
where that gain is more than 2.9 times its value at north/south or vertical.

Near horizontal, A and 180° − A give the same radial field (cos A is only seen through
cosI); of two solutions that fit equally well, the one whose predicted axial field
Bz = H sinI cosA + V cosI is nearer the measured Bz is taken, which is right as long as the
axial interference is smaller than 2H·sinI·|cosA|.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..conventions.formulas import gravity_toolface, inclination, magnetic_azimuth, wrap_2pi
from ..streams.stream import ReferenceField

#: sin I · |sin A| above which the short-collar geometry is reported as failing
GEOMETRY_LIMIT = 0.94


@dataclass
class ShortCollar:
    """Result per sample (arrays, radians for angles, µT for fields).

    azimuth_mag / azimuth_true: the corrected azimuth; inclination, toolface: from G;
    bz_solved: the axial field the reference predicts; axial_interference: measured Bz minus
    that; residual: rms misfit of the two radial equations; geometry: sinI·|sinA|;
    weak: geometry > limit (the correction is ill-conditioned there).
    """

    azimuth_mag: np.ndarray
    azimuth_true: np.ndarray
    inclination: np.ndarray
    toolface: np.ndarray
    bz_solved: np.ndarray
    axial_interference: np.ndarray
    residual: np.ndarray
    geometry: np.ndarray
    weak: np.ndarray
    limit: float = GEOMETRY_LIMIT


def _misfit(a, p, q, h, c):
    return (p - h * c * np.cos(a)) ** 2 + (q - h * np.sin(a)) ** 2


def short_collar(g, b, reference: ReferenceField, limit: float = GEOMETRY_LIMIT,
                 iterations: int = 60) -> ShortCollar:
    """Short-collar azimuth from readings g (n, 3) (any unit) and b (n, 3) µT, and the
    reference field (F µT, dip, declination). See the module docstring for the method."""
    g = np.atleast_2d(np.asarray(g, float))
    b = np.atleast_2d(np.asarray(b, float))
    inc = inclination(g[:, 0], g[:, 1], g[:, 2])
    tf = gravity_toolface(g[:, 0], g[:, 1])
    theta = np.radians(reference.dip_deg)
    h = reference.total_ut * np.cos(theta)
    v = reference.total_ut * np.sin(theta)
    s_t, c_t = np.sin(tf), np.cos(tf)
    b_hs = b[:, 0] * s_t + b[:, 1] * c_t
    b_rs = b[:, 0] * c_t - b[:, 1] * s_t
    c, s = np.cos(inc), np.sin(inc)
    p = b_hs + v * s
    q = b_rs

    classic = magnetic_azimuth(g[:, 0], g[:, 1], g[:, 2], b[:, 0], b[:, 1], b[:, 2])
    starts = [np.nan_to_num(classic), np.arctan2(q, np.where(np.abs(c) > 1e-3, p / np.where(c == 0, 1, c), 0.0))]
    starts += [np.full(len(inc), a0) for a0 in np.radians([0.0, 90.0, 180.0, 270.0])]
    sols, fits = [], []
    for a in starts:
        a = np.array(a, float)
        f = _misfit(a, p, q, h, c)
        for _ in range(iterations):
            r1 = p - h * c * np.cos(a)
            r2 = q - h * np.sin(a)
            j1 = h * c * np.sin(a)
            j2 = -h * np.cos(a)
            step = -(j1 * r1 + j2 * r2) / (j1 * j1 + j2 * j2 + 1e-12 * h * h)
            step = np.clip(step, -0.5, 0.5)
            a_new = a + step
            f_new = _misfit(a_new, p, q, h, c)
            worse = f_new > f
            a_half = a + 0.25 * step
            f_half = _misfit(a_half, p, q, h, c)
            a = np.where(worse, np.where(f_half < f, a_half, a), a_new)
            f = np.where(worse, np.minimum(f_half, f), f_new)
            if np.nanmax(np.abs(step), initial=0.0) < 1e-12:
                break
        sols.append(wrap_2pi(a))
        fits.append(f)
    sols = np.array(sols)
    fits = np.array(fits)
    f_min = fits.min(axis=0)
    # ties (within 1e-6 F² or 1 % of the misfit): choose by the measured axial field
    tie = fits <= f_min + np.maximum(1e-6 * reference.total_ut**2, 0.01 * f_min)
    bz_pred = h * s * np.cos(sols) + v * c
    dist = np.where(tie, np.abs(b[:, 2] - bz_pred), np.inf)
    pick = np.argmin(dist, axis=0)
    cols = np.arange(sols.shape[1])
    azi = sols[pick, cols]
    f_best = fits[pick, cols]
    bz = h * s * np.cos(azi) + v * c
    geom = np.abs(s * np.sin(azi))
    bad = ~(np.isfinite(g).all(axis=1) & np.isfinite(b).all(axis=1))
    azi = np.where(bad, np.nan, azi)
    return ShortCollar(
        azimuth_mag=azi,
        azimuth_true=wrap_2pi(azi + np.radians(reference.declination_deg)),
        inclination=inc, toolface=tf, bz_solved=bz, axial_interference=b[:, 2] - bz,
        residual=np.sqrt(f_best / 2.0), geometry=geom, weak=geom > limit, limit=limit,
    )


def correct_stream(stream, reference: ReferenceField, limit: float = GEOMETRY_LIMIT):
    """Short-collar correction of every sample of a sensor stream; returns a
    :class:`nearbit.streams.results.SurveyResult` (true azimuth where the declination is
    known) with extra columns axial_ut (measured − solved Bz, µT), sc_geometry (sinI·|sinA|)
    and sc_residual_ut, and status 'short_collar_geometry' where the geometry is weak."""
    from ..conventions.formulas import magnetic_toolface
    from ..streams.results import SurveyResult
    from ..streams.stream import flag_reasons

    from ..api import flag_gross_errors

    # a reading no tool explains (a dead, all-zero magnetometer) is no survey: flagged outlier
    stream = flag_gross_errors(stream, reference)
    with np.errstate(invalid="ignore", divide="ignore"):
        sc = short_collar(stream.acc, stream.mag, reference, limit)
    status = flag_reasons(stream.flags) if stream.flags is not None else np.full(len(stream.time), "", dtype=object)
    status = np.where(sc.weak, np.where(status == "", "short_collar_geometry", status + "+short_collar_geometry"), status)
    # a row says ok only with its angles
    blank = ~(np.isfinite(sc.inclination) & np.isfinite(sc.azimuth_true))
    status = np.where(blank & (status == ""), "no_estimate", status)
    status = np.where(status == "", "ok", status).astype(object)
    mtf = magnetic_toolface(stream.mag[:, 0], stream.mag[:, 1])
    return SurveyResult(
        time=stream.time, inc=np.degrees(sc.inclination), azi=np.degrees(sc.azimuth_true),
        gtf=np.degrees(sc.toolface), mtf=np.degrees(mtf), status=status, md=stream.md,
        method="short_collar", reference=reference,
        extra={"axial_ut": sc.axial_interference, "sc_geometry": sc.geometry, "sc_residual_ut": sc.residual},
    )

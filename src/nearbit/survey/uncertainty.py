"""Position uncertainty of a survey: the ISCWSA MWD error model (revision 5) and a dynamic term
from nearbit's own per-station σ.

The propagation is that of Williamson (2000), "Accuracy Prediction for Directional
Measurement While Drilling", SPE 67616 (SPE Drill. & Completion 15(4)), Appendix A:

* An error source of magnitude σ with weights w = (w_D, w_I, w_A) at station k moves that
  station's measured depth, inclination and azimuth by σ·w. Through the balanced-tangential
  step Δr_j = ΔMD_j/2 (t_{j−1} + t_j), t = (sin I cos A, sin I sin A, cos I) in north, east,
  vertical (down), it moves the interval before station k and the interval after it:

      a_k = σ [ w_D (t_{k−1} + t_k)/2 + ΔMD_k/2 (w_I ∂t/∂I + w_A ∂t/∂A)_k ]     (before)
      b_k = σ [ −w_D (t_k + t_{k+1})/2 + ΔMD_{k+1}/2 (w_I ∂t/∂I + w_A ∂t/∂A)_k ] (after)

  and the position error at station K from station k is a_k + b_k for k < K and a_K at K.
* Random sources are independent from station to station: C_K = Σ_{k<K} (a_k + b_k)(a_k +
  b_k)ᵀ + a_K a_Kᵀ. Systematic, well-by-well and global sources are one draw for the whole
  survey (one tool, one well): the vectors are summed first, C_K = E_K E_Kᵀ with E_K =
  Σ_{k<K} (a_k + b_k) + a_K. The total covariance is the sum over the sources.
* ∂t/∂A carries sin I, so a weight with 1/sin I (ABXY-TI2, XYM3E, XYM4E, XCLA) is multiplied
  by sin I analytically: each weight function here returns w_A·sin I, finite at vertical, and
  the azimuth column is (−sin A, cos A, 0). At a vertical station this is the published
  'singularity' formula (e.g. ABXY-TI2: north −sin A/G, east cos A/G), evaluated at the
  station's own azimuth.

The first station is where the covariance starts:

* at MD 0 it is the slot and, as in ISCWSA's Rev 5.1 diagnostics, an ordinary error source
  with a zero-length interval before it (t_{−1} = t_0, ΔMD_0 = 0): a depth term moves it along
  its own direction (DRFR: 0.35 m along hole at MD 0). XYM3E and XYM4E have no weight there
  (√(10/ΔMD) with ΔMD = 0); as in the diagnostics, the slot is then no source of its own and
  the first interval's angle derivative counts twice at station 1;
* deeper, it is a tie-on to the survey above, and the covariance is relative to it: the
  tie-on's own position error (that survey's) is not known here, and the tie-on station is no
  error source ("uncertainty at the tie line is zero", SPE 67616 Table 3). Depth terms still
  use the absolute MD. This is also welleng's reading (the cross-check agrees to rounding).

XCLA and XCLH ("long course length", Codling, SPE 187249) are position-direct: a station's
error tilts only the interval ending there, by its full course length: a_k = σ ΔMD_k (w_I
∂t/∂I + w_A ∂t/∂A)_k, b_k = 0.

Terms and magnitudes: ISCWSA MWD Rev 5 (OWSG MWD Rev 2, "ISCWSA MWD (Fixed Rig) Rev5", 2019),
the published weighting functions as carried by the ISCWSA error-model library
(github.com/iscwsa/error-models, ``library/iscwsa/rev5.json``) with its proposed errata for
XYM3E/XYM4E (|cos I|). Checked against ISCWSA's own Rev 5.1 diagnostics of the three ISCWSA
test wells (tests/test_survey_uncertainty.py).

Beyond the static model, :func:`dynamic_terms` builds two random terms from the stations' own
1σ of inclination and azimuth (nearbit's filter σ): see its docstring for what it assumes.

Units: metres, radians, nT, m/s² inside; degrees only in the file columns.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from ..conventions.formulas import wrap_pi

#: the XCL terms' default tortuosity as published, rad/m (1° per 100 ft)
XCL_TORTUOSITY_RAD_PER_M = 0.000572615

_D = np.pi / 180.0


@dataclass(frozen=True)
class Geometry:
    """What the weighting functions read, per station (arrays of one length) and for the
    site (scalars). inc, azi_true, azi_mag in rad; md, tvd, dmd (course length ending at the
    station, 0 at the first) in m; dip in rad, b_nt in nT, g in m/s²."""

    md: np.ndarray
    tvd: np.ndarray
    inc: np.ndarray
    azi_true: np.ndarray
    azi_mag: np.ndarray
    dmd: np.ndarray
    inc_prev: np.ndarray
    azi_prev: np.ndarray
    dip: float
    b_nt: float
    g: float
    tortuosity: float = XCL_TORTUOSITY_RAD_PER_M
    extra: dict | None = None


@dataclass(frozen=True)
class ErrorTerm:
    """One error source: ``weights(geometry) -> (w_D, w_I, w_A·sin I)`` per station, its 1σ
    ``magnitude`` (SI: m, 1, 1/m, m/s², nT, rad, rad·nT) and ``propagation``: 'random',
    'systematic', 'well' or 'global' (one draw for the survey: the same for one well), or
    'markov' (stations correlated by exp(−|Δt|/``corr_time_s``), the dynamic term).
    ``position_direct``: the XCL terms; ``slot_doubled``: XYM3E/4E's rule at the slot."""

    name: str
    magnitude: float
    propagation: str
    weights: Callable
    description: str = ""
    position_direct: bool = False
    slot_doubled: bool = False
    corr_time_s: float = 0.0


def _w(d=None, i=None, a_sin=None, like=None):
    z = np.zeros_like(like)
    return (z if d is None else d, z if i is None else i, z if a_sin is None else a_sin)


# ---- weighting functions (ISCWSA Rev 5; each returns w_D, w_I, w_A·sin I) ----------------
def _drf(g):
    return _w(d=np.ones_like(g.inc), like=g.inc)


def _dsf(g):
    return _w(d=g.md, like=g.inc)


def _dst(g):
    return _w(d=g.md * g.tvd, like=g.inc)


def _abxy_ti1(g):
    ci, si = np.cos(g.inc), np.sin(g.inc)
    return _w(i=-ci / g.g, a_sin=np.tan(g.dip) * ci * np.sin(g.azi_mag) / g.g * si, like=g.inc)


def _abxy_ti2(g):
    # (cot I − tan Dip cos AzM)/G, times sin I: finite at vertical
    ci, si = np.cos(g.inc), np.sin(g.inc)
    return _w(a_sin=(ci - np.tan(g.dip) * np.cos(g.azi_mag) * si) / g.g, like=g.inc)


def _abz(g):
    si = np.sin(g.inc)
    return _w(i=-si / g.g, a_sin=np.tan(g.dip) * si * np.sin(g.azi_mag) / g.g * si, like=g.inc)


def _asxy_ti1(g):
    ci, si = np.cos(g.inc), np.sin(g.inc)
    return _w(i=si * ci / np.sqrt(2), a_sin=-np.tan(g.dip) * si * ci * np.sin(g.azi_mag) / np.sqrt(2) * si,
              like=g.inc)


def _asxy_ti2(g):
    ci, si = np.cos(g.inc), np.sin(g.inc)
    return _w(i=si * ci / 2, a_sin=-np.tan(g.dip) * si * ci * np.sin(g.azi_mag) / 2 * si, like=g.inc)


def _asxy_ti3(g):
    ci, si = np.cos(g.inc), np.sin(g.inc)
    return _w(a_sin=(np.tan(g.dip) * si * np.cos(g.azi_mag) - ci) / 2 * si, like=g.inc)


def _asz(g):
    ci, si = np.cos(g.inc), np.sin(g.inc)
    return _w(i=-si * ci, a_sin=np.tan(g.dip) * si * ci * np.sin(g.azi_mag) * si, like=g.inc)


def _bh(g):
    return g.b_nt * np.cos(g.dip)


def _mbxy_ti1(g):
    return _w(a_sin=-np.cos(g.inc) * np.sin(g.azi_mag) / _bh(g) * np.sin(g.inc), like=g.inc)


def _mbxy_ti2(g):
    return _w(a_sin=np.cos(g.azi_mag) / _bh(g) * np.sin(g.inc), like=g.inc)


def _mbz(g):
    si = np.sin(g.inc)
    return _w(a_sin=-si * np.sin(g.azi_mag) / _bh(g) * si, like=g.inc)


def _msxy_ti1(g):
    ci, si, ca, sa, td = np.cos(g.inc), np.sin(g.inc), np.cos(g.azi_mag), np.sin(g.azi_mag), np.tan(g.dip)
    return _w(a_sin=si * sa * (td * ci + si * ca) / np.sqrt(2) * si, like=g.inc)


def _msxy_ti2(g):
    ci, si, ca, sa, td = np.cos(g.inc), np.sin(g.inc), np.cos(g.azi_mag), np.sin(g.azi_mag), np.tan(g.dip)
    return _w(a_sin=sa * (td * si * ci - ci * ci * ca - ca) / 2 * si, like=g.inc)


def _msxy_ti3(g):
    ci, si, ca, sa, td = np.cos(g.inc), np.sin(g.inc), np.cos(g.azi_mag), np.sin(g.azi_mag), np.tan(g.dip)
    return _w(a_sin=(ci * ca * ca - ci * sa * sa - td * si * ca) / 2 * si, like=g.inc)


def _msz(g):
    ci, si, ca, sa, td = np.cos(g.inc), np.sin(g.inc), np.cos(g.azi_mag), np.sin(g.azi_mag), np.tan(g.dip)
    return _w(a_sin=-(si * ca + td * ci) * si * sa * si, like=g.inc)


def _az(g):
    return _w(a_sin=np.sin(g.inc), like=g.inc)


def _dbh(g):
    return _w(a_sin=np.sin(g.inc) / _bh(g), like=g.inc)


def _amil(g):
    si = np.sin(g.inc)
    return _w(a_sin=si * np.sin(g.azi_mag) / _bh(g) * si, like=g.inc)


def _sag(g):
    return _w(i=np.sin(g.inc) ** 0.25, like=g.inc)


def _xym1(g):
    return _w(i=np.abs(np.sin(g.inc)), like=g.inc)


def _xym2(g):
    return _w(a_sin=-np.sin(g.inc), like=g.inc)


def _course_factor(g):
    # max(1, √(10 m/ΔMD)): short courses do not shrink the random misalignment's total
    with np.errstate(divide="ignore"):
        return np.where(g.dmd > 0, np.maximum(1.0, np.sqrt(10.0 / np.where(g.dmd > 0, g.dmd, 1.0))), 0.0)


def _xym3e(g):
    f, c = _course_factor(g), np.abs(np.cos(g.inc))
    return _w(i=c * np.cos(g.azi_true) * f, a_sin=-c * np.sin(g.azi_true) * f, like=g.inc)


def _xym4e(g):
    f, c = _course_factor(g), np.abs(np.cos(g.inc))
    return _w(i=c * np.sin(g.azi_true) * f, a_sin=c * np.cos(g.azi_true) * f, like=g.inc)


def _xcla(g):
    # max(sin|ΔA|, τ ΔMD/sin I), times sin I; from a vertical station ΔA is 0
    da = np.where(g.inc_prev > 0, wrap_pi(g.azi_true - g.azi_prev), 0.0)
    return _w(a_sin=np.maximum(np.abs(np.sin(da)) * np.sin(g.inc), g.tortuosity * g.dmd), like=g.inc)


def _xclh(g):
    return _w(i=np.maximum(np.abs(g.inc - g.inc_prev), g.tortuosity * g.dmd), like=g.inc)


def _term(name, mag, prop, fn, desc, **kw):
    return ErrorTerm(name, float(mag), prop, fn, desc, **kw)


def iscwsa_mwd_rev5() -> list[ErrorTerm]:
    """The terms of ISCWSA MWD Rev 5 with their published 1σ magnitudes (SI)."""
    nt_deg = _D  # deg·nT → rad·nT
    return [
        _term("DRFR", 0.35, "random", _drf, "depth reference, random (m)"),
        _term("DSFS", 0.00056, "systematic", _dsf, "depth scale factor, systematic"),
        _term("DSTG", 2.5e-7, "global", _dst, "depth stretch, global (1/m)"),
        _term("ABXY-TI1S", 0.004, "systematic", _abxy_ti1, "x/y accelerometer bias, toolface independent 1 (m/s²)"),
        _term("ABXY-TI2S", 0.004, "systematic", _abxy_ti2, "x/y accelerometer bias, toolface independent 2 (m/s²)"),
        _term("ABZ", 0.004, "systematic", _abz, "z accelerometer bias (m/s²)"),
        _term("ASXY-TI1S", 0.0005, "systematic", _asxy_ti1, "x/y accelerometer scale factor 1"),
        _term("ASXY-TI2S", 0.0005, "systematic", _asxy_ti2, "x/y accelerometer scale factor 2"),
        _term("ASXY-TI3S", 0.0005, "systematic", _asxy_ti3, "x/y accelerometer scale factor 3"),
        _term("ASZ", 0.0005, "systematic", _asz, "z accelerometer scale factor"),
        _term("MBXY-TI1S", 70.0, "systematic", _mbxy_ti1, "x/y magnetometer bias 1 (nT)"),
        _term("MBXY-TI2S", 70.0, "systematic", _mbxy_ti2, "x/y magnetometer bias 2 (nT)"),
        _term("MBZ", 70.0, "systematic", _mbz, "z magnetometer bias (nT)"),
        _term("MSXY-TI1S", 0.0016, "systematic", _msxy_ti1, "x/y magnetometer scale factor 1"),
        _term("MSXY-TI2S", 0.0016, "systematic", _msxy_ti2, "x/y magnetometer scale factor 2"),
        _term("MSXY-TI3S", 0.0016, "systematic", _msxy_ti3, "x/y magnetometer scale factor 3"),
        _term("MSZ", 0.0016, "systematic", _msz, "z magnetometer scale factor"),
        _term("DEC-U", 0.16 * _D, "well", _az, "declination, uncorrelated (rad)"),
        _term("DEC-OS", 0.24 * _D, "global", _az, "declination, crustal omission, standard models (rad)"),
        _term("DEC-OH", 0.21 * _D, "global", _az, "declination, crustal omission, HD models (rad)"),
        _term("DEC-OI", 0.05 * _D, "global", _az, "declination, crustal omission, IFR models (rad)"),
        _term("DECR", 0.1 * _D, "random", _az, "declination, random (rad)"),
        _term("DBH-U", 2350 * nt_deg, "well", _dbh, "B_h-dependent declination, uncorrelated (rad·nT)"),
        _term("DBH-OS", 3359 * nt_deg, "global", _dbh, "B_h-dependent declination, standard models (rad·nT)"),
        _term("DBH-OH", 2840 * nt_deg, "global", _dbh, "B_h-dependent declination, HD models (rad·nT)"),
        _term("DBH-OI", 356 * nt_deg, "global", _dbh, "B_h-dependent declination, IFR models (rad·nT)"),
        _term("DBHR", 3000 * nt_deg, "random", _dbh, "B_h-dependent declination, random (rad·nT)"),
        _term("AMIL", 220.0, "systematic", _amil, "axial magnetic interference, sin I sin A (nT)"),
        _term("SAGE", 0.2 * _D, "systematic", _sag, "sag (rad)"),
        _term("XYM1", 0.1 * _D, "systematic", _xym1, "x/y misalignment 1 (rad)"),
        _term("XYM2", 0.1 * _D, "systematic", _xym2, "x/y misalignment 2 (rad)"),
        _term("XYM3E", 0.3 * _D, "random", _xym3e, "x/y misalignment 3 (rad)", slot_doubled=True),
        _term("XYM4E", 0.3 * _D, "random", _xym4e, "x/y misalignment 4 (rad)", slot_doubled=True),
        _term("XCLA", 0.167, "random", _xcla, "long course length, azimuth", position_direct=True),
        _term("XCLH", 0.167, "random", _xclh, "long course length, inclination", position_direct=True),
    ]


def dynamic_terms(corr_time_s: float = float("inf")) -> list[ErrorTerm]:
    """Two terms from the stations' own 1σ (``inc_sigma_deg`` and ``azi_sigma_deg`` of
    nearbit's dynamic survey, carried in the geometry's ``extra``): DYN-I moves a station's
    inclination by its σ_I, DYN-A its azimuth by its σ_A, magnitude 1 (the σ are the weights).

    What it assumes, exactly:

    * the per-station σ is the 1σ of that station's angles given this run's noise, vibration,
      rotation and the filter's own model (nearbit's σ includes the unestimated accelerometer
      bias as a tilt floor, ``accel_bias_ms2``). On the field scenario the rows' errors are
      within it (z-rms 0.85-1.06, benchmarks/uncertainty_field.py);
    * how the errors of different stations are related is ``corr_time_s``: by default
      (infinite) they are one error of the run, scaled at each station by its σ (systematic
      propagation). A filter's error holds biases that outlast any station spacing: on the
      field scenario, taken as independent (random propagation, ``corr_time_s`` 0) the offline
      method's positions fell inside the 2σ ellipse at 58 % of the stations, as systematic at
      95 % (the online method: 95 % and 99 %). A finite ``corr_time_s`` correlates stations
      t_i, t_j by exp(−|t_i − t_j|/τ) (a first-order Gauss-Markov error; it needs the
      stations' ``time_s``);
    * it covers the angles only. The depth of a station is the run's md_m; where that is
      interpolated between known depths (a surface tally at the connections), its error is
      not in this term, and the static model's depth terms assume a depth measured at every
      station. On the field scenario that depth error, not the angles, dominates the position
      error (README, "Position uncertainty");
    * it adds to, and does not replace, the static model's terms (model
      ``iscwsa-mwd+dynamic``): the rev 5 sensor terms stand for the calibration residuals a
      dynamic filter cannot see, and the reference, depth and misalignment terms are unchanged.
      The accelerometer-bias floor is so counted twice, at 0.3 mg against ABXY's 4 mg.
    """
    def dyn_i(g):
        s = _station_sigma(g, "inc_sigma_deg")
        return _w(i=s, like=g.inc)

    def dyn_a(g):
        s = _station_sigma(g, "azi_sigma_deg")
        return _w(a_sin=s * np.sin(g.inc), like=g.inc)

    if not corr_time_s >= 0:
        raise ValueError(f"the dynamic term's correlation time {corr_time_s!r} s must be >= 0")
    prop = "systematic" if np.isinf(corr_time_s) else ("random" if corr_time_s == 0 else "markov")
    return [_term("DYN-I", 1.0, prop, dyn_i, "nearbit's station σ of inclination (rad)", corr_time_s=corr_time_s),
            _term("DYN-A", 1.0, prop, dyn_a, "nearbit's station σ of azimuth (rad)", corr_time_s=corr_time_s)]


def _station_sigma(g, name):
    v = None if g.extra is None else g.extra.get(name)
    if v is None:
        raise ValueError(f"the dynamic error term needs the stations' '{name}' (a RESULT of nearbit's "
                         f"dynamic survey, or a stations file with that column)")
    v = np.radians(np.asarray(v, float))
    if g.md[0] > 0.0 and len(v) and not np.isfinite(v[0]):
        v = v.copy()
        v[0] = 0.0  # a tie-on (e.g. one added by --tie-in) is no error source: its σ is not needed
    bad = ~np.isfinite(v)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise ValueError(f"the dynamic error term: station {i + 1} (md {g.md[i]:g} m) has no '{name}'")
    return v


#: the models ``nearbit survey --error-model`` offers
MODELS = {
    "iscwsa-mwd": ("ISCWSA MWD Rev5", lambda corr: iscwsa_mwd_rev5()),
    "iscwsa-mwd+dynamic": ("ISCWSA MWD Rev5 + nearbit dynamic σ",
                           lambda corr: iscwsa_mwd_rev5() + dynamic_terms(corr)),
    "dynamic": ("nearbit dynamic σ only", lambda corr: dynamic_terms(corr)),
}


def geometry(md, inc, azi_true, tvd, *, dip_deg, total_nt, declination_deg, gravity=9.80665,
             extra=None, tortuosity=XCL_TORTUOSITY_RAD_PER_M) -> Geometry:
    """A :class:`Geometry` from station arrays (md, tvd in m; inc, azi_true in rad) and the
    reference field (dip and declination in degrees, total field in nT)."""
    md, inc, azi = (np.asarray(x, float) for x in (md, inc, azi_true))
    dmd = np.concatenate([[0.0], np.diff(md)])
    inc_prev = np.concatenate([inc[:1], inc[:-1]])
    azi_prev = np.concatenate([azi[:1], azi[:-1]])
    return Geometry(md, np.asarray(tvd, float), inc, azi, azi - np.radians(declination_deg), dmd,
                    inc_prev, azi_prev, np.radians(dip_deg), float(total_nt), float(gravity),
                    float(tortuosity), extra)


def borehole_axes(inc, azi):
    """Unit vectors (N×3, NEV) along hole t = (sin I cos A, sin I sin A, cos I), high side
    H = (cos I cos A, cos I sin A, −sin I) = ∂t/∂I and lateral L = (−sin A, cos A, 0) =
    (∂t/∂A)/sin I (right of the high side looking down hole): the borehole frame, and the
    derivatives the propagation moves the stations along."""
    si, ci, sa, ca = np.sin(inc), np.cos(inc), np.sin(azi), np.cos(azi)
    t = np.stack([si * ca, si * sa, ci], axis=-1)
    h = np.stack([ci * ca, ci * sa, -si], axis=-1)
    lat = np.stack([-sa, ca, np.zeros_like(sa)], axis=-1)
    return t, h, lat


def term_vectors(term: ErrorTerm, g: Geometry):
    """The per-station position-error vectors (a_k, b_k) of one term, N×3 each (m)."""
    n = len(g.md)
    t, dti, dta = borehole_axes(g.inc, g.azi_true)
    wd, wi, was = (np.broadcast_to(np.asarray(x, float), (n,)) for x in term.weights(g))
    v = wi[:, None] * dti + was[:, None] * dta
    s = term.magnitude
    if term.position_direct:  # the first station has ΔMD 0: no error of its own either way
        return s * g.dmd[:, None] * v, np.zeros((n, 3))
    t_prev = np.concatenate([t[:1], t[:-1]])
    t_next = np.concatenate([t[1:], t[-1:]])
    dmd_next = np.concatenate([g.dmd[1:], [0.0]])
    a = s * (wd[:, None] * 0.5 * (t_prev + t) + 0.5 * g.dmd[:, None] * v)
    b = s * (-wd[:, None] * 0.5 * (t + t_next) + 0.5 * dmd_next[:, None] * v)
    b[-1] = 0.0
    if g.md[0] > 0.0:
        a[0] = 0.0  # a tie-on: exact by definition, the covariance is relative to it
        b[0] = 0.0
    elif term.slot_doubled and n > 1:
        # no weight at the slot (ΔMD = 0): the first interval counts twice at station 1
        a[1] = 2.0 * a[1]
        a[0] = 0.0
        b[0] = 0.0
    return a, b


def term_covariance(term: ErrorTerm, g: Geometry) -> np.ndarray:
    """N×3×3 NEV covariance (m²) of one term at every station."""
    a, b = term_vectors(term, g)
    ab = a + b
    if term.propagation == "random":
        outer = ab[:, :, None] * ab[:, None, :]
        before = np.concatenate([np.zeros((1, 3, 3)), np.cumsum(outer, axis=0)[:-1]])
        return before + a[:, :, None] * a[:, None, :]
    if term.propagation in ("systematic", "well", "global"):
        e = np.concatenate([np.zeros((1, 3)), np.cumsum(ab, axis=0)[:-1]]) + a
        return e[:, :, None] * e[:, None, :]
    if term.propagation == "markov":
        return _markov_covariance(a, ab, _station_times(g), term.corr_time_s)
    raise ValueError(f"error term {term.name}: unknown propagation '{term.propagation}'")


def _station_times(g):
    t = None if g.extra is None else g.extra.get("time_s")
    if t is None:
        raise ValueError("the dynamic error term needs the stations' 'time_s' (when each was measured)")
    t = np.asarray(t, float)
    if g.md[0] > 0.0 and len(t) > 1 and not np.isfinite(t[0]):
        t = t.copy()
        t[0] = t[1]  # a tie-on added above the first station: no error source, any time will do
    if not np.isfinite(t).all():
        i = int(np.flatnonzero(~np.isfinite(t))[0])
        raise ValueError(f"the dynamic error term: station {i + 1} (md {g.md[i]:g} m) has no 'time_s'")
    return t


def _markov_covariance(a, c, t, tau):
    """Covariance of Σ_{k<K} c_k x_k + a_K x_K for a unit first-order Gauss-Markov x over the
    stations' times t (correlation exp(−|t_i − t_j|/τ)), by the recursion over stations
    (O(N)): m_K = Cov(Y_K, x_K) = φ_K m_{K−1} + c_K and V_K = V_{K−1} + c_K c_Kᵀ + φ_K (c_K
    m_{K−1}ᵀ + m_{K−1} c_Kᵀ) for Y_K = Σ_{k≤K} c_k x_k, φ_K = exp(−|t_K − t_{K−1}|/τ)."""
    n = len(a)
    out = np.zeros((n, 3, 3))
    v = np.zeros((3, 3))
    m = np.zeros(3)
    for k in range(n):
        phi = 0.0 if k == 0 or tau <= 0.0 else float(np.exp(-abs(t[k] - t[k - 1]) / tau))
        pm = phi * m
        out[k] = v + np.outer(a[k], a[k]) + np.outer(a[k], pm) + np.outer(pm, a[k])
        v = v + np.outer(c[k], c[k]) + np.outer(c[k], pm) + np.outer(pm, c[k])
        m = pm + c[k]
    return out


@dataclass
class Uncertainty:
    """Position uncertainty per station: ``cov`` N×3×3 NEV covariance (m², 1σ), ``by_term``
    (name → N×3×3), the model's name, and the directions (inc, azi, rad) for the borehole
    frame."""

    model: str
    cov: np.ndarray
    by_term: dict
    inc: np.ndarray
    azi: np.ndarray

    def to_grid(self, convergence_rad: float) -> "Uncertainty":
        """The same uncertainty in a frame whose north is grid north (grid azimuth = true −
        convergence): the covariance's N and E turned by the convergence, the directions too."""
        c, s = np.cos(convergence_rad), np.sin(convergence_rad)
        r = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])  # true (N, E, V) -> grid
        turn = lambda m: r @ m @ r.T  # noqa: E731
        return Uncertainty(self.model, turn(self.cov), {k: turn(v) for k, v in self.by_term.items()}, self.inc,
                           np.mod(self.azi - convergence_rad, 2 * np.pi))

    def semi_axes(self):
        """1σ semi-axes of the ellipsoid (m), N×3, largest first."""
        w = np.linalg.eigvalsh(self.cov)
        return np.sqrt(np.clip(w[:, ::-1], 0.0, None))

    def horizontal_ellipse(self):
        """The plan-view 1σ ellipse of the NE block: semi-major, semi-minor (m) and the
        semi-major axis' azimuth (rad, 0..π, from north towards east)."""
        nn, ee, ne = self.cov[:, 0, 0], self.cov[:, 1, 1], self.cov[:, 0, 1]
        mean, diff = 0.5 * (nn + ee), np.hypot(0.5 * (nn - ee), ne)
        major = np.sqrt(np.clip(mean + diff, 0.0, None))
        minor = np.sqrt(np.clip(mean - diff, 0.0, None))
        theta = np.mod(0.5 * np.arctan2(2 * ne, nn - ee), np.pi)
        return major, minor, theta

    def borehole_sigmas(self):
        """1σ (m) along the high side, lateral and along-hole axes of each station:
        H = (cos I cos A, cos I sin A, −sin I), L = (−sin A, cos A, 0), A = t."""
        t, h, lat = borehole_axes(self.inc, self.azi)
        out = []
        for u in (h, lat, t):
            out.append(np.sqrt(np.clip(np.einsum("ni,nij,nj->n", u, self.cov, u), 0.0, None)))
        return tuple(out)

    def columns(self, sigma: float = 2.0) -> dict:
        """File columns: the 1σ covariance (m²), the 1σ ellipsoid semi-axes and plan-view
        ellipse (m, degrees), and the high-side, lateral, along-hole and vertical uncertainty
        at ``sigma`` (m)."""
        c = self.cov
        ax = self.semi_axes()
        major, minor, theta = self.horizontal_ellipse()
        hs, lat, ah = self.borehole_sigmas()
        return {
            "cov_nn_m2": c[:, 0, 0], "cov_ee_m2": c[:, 1, 1], "cov_vv_m2": c[:, 2, 2],
            "cov_ne_m2": c[:, 0, 1], "cov_nv_m2": c[:, 0, 2], "cov_ev_m2": c[:, 1, 2],
            "ellipsoid_major_m": ax[:, 0], "ellipsoid_mid_m": ax[:, 1], "ellipsoid_minor_m": ax[:, 2],
            "horiz_major_m": major, "horiz_minor_m": minor, "horiz_major_azi_deg": np.degrees(theta),
            "unc_highside_m": sigma * hs, "unc_lateral_m": sigma * lat, "unc_alonghole_m": sigma * ah,
            "unc_vertical_m": sigma * np.sqrt(np.clip(c[:, 2, 2], 0.0, None)),
            "unc_sigma": np.full(len(c), float(sigma)),
        }


def position_uncertainty(terms, g: Geometry, model: str = "") -> Uncertainty:
    """Sum of the terms' covariances at every station of ``g``."""
    by = {t.name: term_covariance(t, g) for t in terms}
    cov = np.zeros((len(g.md), 3, 3))
    for v in by.values():
        cov += v
    return Uncertainty(model, cov, by, g.inc, g.azi_true)


def survey_uncertainty(model: str, md, inc, azi_true, tvd, reference, extra=None,
                       dynamic_corr_s: float = float("inf")) -> Uncertainty:
    """The uncertainty of stations (md, tvd m; inc, azi true, rad) under ``model`` (a key of
    :data:`MODELS`) with the reference field ``reference`` (a ReferenceField: total_ut,
    dip_deg, declination_deg, gravity); ``dynamic_corr_s``: the dynamic term's correlation
    time (see :func:`dynamic_terms`)."""
    if model not in MODELS:
        raise ValueError(f"unknown error model '{model}' (choose from {', '.join(MODELS)})")
    long_name, make = MODELS[model]
    g = geometry(md, inc, azi_true, tvd, dip_deg=reference.dip_deg, total_nt=reference.total_ut * 1000.0,
                 declination_deg=reference.declination_deg or 0.0, gravity=reference.gravity, extra=extra)
    return position_uncertainty(make(dynamic_corr_s), g, long_name)

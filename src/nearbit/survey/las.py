"""LAS 2.0 (Canadian Well Logging Society Log ASCII Standard, version 2.0) through lasio.

Two logs: the dynamic log (one row per sample of a RESULT, indexed by TIME in seconds) and
the station log (one row per survey station, indexed by DEPT, measured depth in metres).
NULL is -999.25, as is customary. Curve mnemonics and units:

dynamic: TIME s, MD m, INC deg, AZI deg, GTF deg, MTF deg (+ numeric extra columns);
stations: DEPT m, INC deg, AZI deg, TVD m, NS m, EW m, DLS deg/30m, BUR deg/30m,
TUR deg/30m, VS m (+ GTF, MTF where known).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..streams.io import StreamError
from .stations import Stations
from .trajectory import TieIn, Trajectory

LAS_NULL = -999.25
LENGTH_SCALE = {"m": 1.0, "": 1.0, "f": 0.3048, "ft": 0.3048, "feet": 0.3048}


def _new_las(well: str, index_mnemonic: str):
    import lasio

    las = lasio.LASFile()
    las.well["NULL"].value = LAS_NULL
    las.well["WELL"].value = well
    las.well["COMP"].value = ""
    las.well["SRVC"].value = "nearbit"
    las.other = f"Written by nearbit; index {index_mnemonic}."
    return las


def _write(las, path):
    from ..streams.io import atomic_path

    with atomic_path(path) as tmp, open(tmp, "w", encoding="utf-8") as fh:
        las.write(fh, version=2.0, fmt="%.6f")


def write_las_dynamic(result, path, well: str = "") -> None:
    """The per-sample log of a :class:`~nearbit.streams.results.SurveyResult` (index TIME)."""
    las = _new_las(well, "TIME")
    las.append_curve("TIME", np.asarray(result.time, float), unit="s", descr="sample time")
    md = result.md if result.md is not None else np.full(len(result), np.nan)
    las.append_curve("MD", np.asarray(md, float), unit="m", descr="measured depth")
    for mn, arr, d in (("INC", result.inc, "inclination"), ("AZI", result.azi, "azimuth"),
                       ("GTF", result.gtf, "gravity toolface"), ("MTF", result.mtf, "magnetic toolface")):
        las.append_curve(mn, np.asarray(arr, float), unit="deg", descr=d)
    for k, v in result.extra.items():
        v = np.asarray(v)
        if v.dtype != object and v.ndim == 1:
            las.append_curve(k.upper()[:16], v.astype(float), unit="", descr=k)
    if result.reference is not None:
        ref = result.reference
        las.params.append(_param("BTOT", "uT", ref.total_ut, "reference total field"))
        las.params.append(_param("DIP", "deg", ref.dip_deg, "reference dip"))
        las.params.append(_param("DECL", "deg", ref.declination_deg, "declination applied"))
    _write(las, path)


def _param(mn, unit, value, descr):
    import lasio

    return lasio.HeaderItem(mnemonic=mn, unit=unit, value=value, descr=descr)


#: LAS curves of the position uncertainty: (mnemonic, column of Uncertainty.columns, unit, meaning)
UNCERTAINTY_CURVES = (
    ("CNN", "cov_nn_m2", "m2", "covariance north-north, 1 sigma"),
    ("CEE", "cov_ee_m2", "m2", "covariance east-east, 1 sigma"),
    ("CVV", "cov_vv_m2", "m2", "covariance vertical-vertical, 1 sigma"),
    ("CNE", "cov_ne_m2", "m2", "covariance north-east, 1 sigma"),
    ("CNV", "cov_nv_m2", "m2", "covariance north-vertical, 1 sigma"),
    ("CEV", "cov_ev_m2", "m2", "covariance east-vertical, 1 sigma"),
    ("EMAJ", "ellipsoid_major_m", "m", "ellipsoid semi-axis 1 (largest), 1 sigma"),
    ("EMID", "ellipsoid_mid_m", "m", "ellipsoid semi-axis 2, 1 sigma"),
    ("EMIN", "ellipsoid_minor_m", "m", "ellipsoid semi-axis 3 (smallest), 1 sigma"),
    ("HMAJ", "horiz_major_m", "m", "horizontal ellipse semi-major, 1 sigma"),
    ("HMIN", "horiz_minor_m", "m", "horizontal ellipse semi-minor, 1 sigma"),
    ("HAZ", "horiz_major_azi_deg", "deg", "horizontal ellipse semi-major azimuth"),
    ("UHS", "unc_highside_m", "m", "high-side uncertainty at ESIG sigma"),
    ("ULAT", "unc_lateral_m", "m", "lateral uncertainty at ESIG sigma"),
    ("UAH", "unc_alonghole_m", "m", "along-hole uncertainty at ESIG sigma"),
    ("UVER", "unc_vertical_m", "m", "vertical uncertainty at ESIG sigma"),
)


def write_las_stations(traj: Trajectory, stations: Stations, path, well: str = "", meta: dict | None = None,
                       uncertainty=None, sigma: float = 2.0) -> None:
    """The station log: trajectory positions and rates (index DEPT); with ``uncertainty`` (an
    :class:`nearbit.survey.uncertainty.Uncertainty`) also its curves (UNCERTAINTY_CURVES) and
    the parameters EMOD (the error model) and ESIG (the confidence of the U* curves). LAS 2.0
    has no place of its own for a covariance; curves are where a log carries per-depth values."""
    las = _new_las(well, "DEPT")
    k = np.degrees(1.0)
    cl = traj.course_length
    las.append_curve("DEPT", traj.md, unit="m", descr="measured depth")
    las.append_curve("INC", traj.inc * k, unit="deg", descr="inclination")
    las.append_curve("AZI", np.mod(traj.azi * k, 360.0), unit="deg", descr=f"azimuth ({stations.azimuth_reference})")
    las.append_curve("TVD", traj.tvd, unit="m", descr="true vertical depth")
    las.append_curve("NS", traj.north, unit="m", descr="north displacement")
    las.append_curve("EW", traj.east, unit="m", descr="east displacement")
    las.append_curve("DLS", traj.dls * k, unit=f"deg/{cl:g}m", descr="dogleg severity")
    las.append_curve("BUR", traj.build * k, unit=f"deg/{cl:g}m", descr="build rate")
    las.append_curve("TUR", traj.turn * k, unit=f"deg/{cl:g}m", descr="turn rate")
    las.append_curve("VS", traj.vertical_section, unit="m", descr="vertical section")
    for name, mn in (("gtf_deg", "GTF"), ("mtf_deg", "MTF")):
        v = stations.get(name)
        if v is not None and len(v) == len(traj.md) and np.isfinite(v.astype(float)).any():
            las.append_curve(mn, v.astype(float), unit="deg", descr=name)
    las.params.append(_param("VSAZ", "deg", float(np.degrees(traj.section_azimuth)), "vertical section azimuth"))
    if uncertainty is not None:
        cols = uncertainty.columns(sigma)
        for mn, col, unit, descr in UNCERTAINTY_CURVES:
            las.append_curve(mn, cols[col], unit=unit, descr=descr)
        las.params.append(_param("EMOD", "", uncertainty.model, "position error model"))
        las.params.append(_param("ESIG", "", float(sigma), "confidence of UHS, ULAT, UAH, UVER (sigma)"))
    for key, value in (meta or {}).items():
        if isinstance(value, (int, float)) and np.isfinite(value):
            las.params.append(_param(key.upper()[:8], "", float(value), key))
    _write(las, path)


def read_las_stations(path) -> Stations:
    """Stations from a LAS file indexed by depth (DEPT/DEPTH/MD, m or ft) with inclination
    (INC/INCL/DEVI) and azimuth (AZI/AZIM/HAZI) curves in degrees; TVD/NS/EW of the first
    row, if present, are the file's tie-in."""
    import lasio

    from ..streams.io import require_text

    path = Path(path)
    require_text(path)
    import logging

    # lasio logs what it cannot convert; the checks below say it in one line
    logging.getLogger("lasio").setLevel(logging.CRITICAL)
    import warnings

    try:
        with warnings.catch_warnings():  # numpy's "empty input" and the like: ours below
            warnings.simplefilter("ignore")
            las = lasio.read(str(path), ignore_header_errors=False)
    except Exception as exc:  # lasio raises many kinds; one line for the user
        raise StreamError(f"{path}: not a readable LAS file: {str(exc).splitlines()[0] if str(exc) else type(exc).__name__}") from None
    mn = {c.mnemonic.upper(): c for c in las.curves}
    if not las.curves:
        raise StreamError(f"{path}: no ~Curve section")
    index = las.curves[0]
    if index.mnemonic.upper() not in ("DEPT", "DEPTH", "MD"):
        raise StreamError(f"{path}: index curve '{index.mnemonic}' is not a depth (DEPT); a TIME-indexed "
                          f"dynamic log is not a stations file")

    def curve(*names):
        for n in names:
            if n in mn:
                return mn[n]
        return None

    inc, azi = curve("INC", "INCL", "DEVI"), curve("AZI", "AZIM", "HAZI")
    if inc is None or azi is None:
        raise StreamError(f"{path}: ~Curve section: need an inclination (INC) and an azimuth (AZI) curve")
    unit = (index.unit or "m").strip().lower()
    scale = LENGTH_SCALE.get(unit)
    if scale is None:
        raise StreamError(f"{path}: ~Curve section: depth unit '{index.unit}' not understood (m or ft)")
    for c in (inc, azi):
        u = (c.unit or "deg").strip().lower()
        if u not in ("deg", "dega", "degrees", ""):
            raise StreamError(f"{path}: ~Curve '{c.mnemonic}': unit '{c.unit}', expected degrees")
    def numbers(c):
        try:
            return np.asarray(c.data, float)
        except (TypeError, ValueError):
            raise StreamError(f"{path}: ~ASCII section: curve '{c.mnemonic}' has a value that is not a number") from None

    md = numbers(index) * scale
    if md.size == 0:
        raise StreamError(f"{path}: ~ASCII section: no data rows")
    inc_deg, azi_deg = numbers(inc), numbers(azi)
    for c, x, hi in ((inc, inc_deg, 180.0), (azi, azi_deg, 360.0)):
        bad = np.isfinite(x) & ((x < 0) | (x > hi))
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise StreamError(f"{path}: ~ASCII row {i + 1}, curve '{c.mnemonic}': {x[i]:g}° is outside 0..{hi:g}")
    tie = None
    tv = curve("TVD")
    ns = curve("NS", "DISPNS", "+N/-S", "N/S", "NORTH")
    ew = curve("EW", "DISPEW", "+E/-W", "E/W", "EAST")
    if tv is not None and ns is not None and ew is not None:
        v = [float(numbers(c)[0]) * LENGTH_SCALE.get((c.unit or unit).strip().lower(), scale)
             for c in (tv, ns, ew)]
        if all(np.isfinite(v)):
            tie = TieIn(float(md[0]), *v)
    extra = {}
    for name, c in (("gtf_deg", curve("GTF")), ("mtf_deg", curve("MTF"))):
        if c is not None:
            extra[name] = numbers(c)
    return Stations(md, np.radians(inc_deg), np.radians(azi_deg), extra, tie, str(path))

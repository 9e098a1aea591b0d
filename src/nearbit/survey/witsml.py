"""WITSML 1.4.1.1 trajectory objects: write and read, with the standard library's
``xml.etree.ElementTree`` (no maintained WITSML library exists for Python).

Written (namespace ``http://www.witsml.org/schemas/1series``, ``version="1.4.1.1"``): one
``trajectorys/trajectory`` with nameWell, nameWellbore, name, mdMn, mdMx, magDeclUsed,
gridCorUsed, aziVertSect, dispNsVertSectOrig, dispEwVertSectOrig, aziRef and one
``trajectoryStation`` per station, children in the schema's sequence order: typeTrajStation,
md, tvd, incl, azi, mtf, gtf, dispNs, dispEw, vertSect, dls, rateTurn, rateBuild,
modelToolError (with an error model), the reference field (gravTotalFieldReference,
magTotalFieldReference, magDipAngleReference), rawData (gravAxialRaw, gravTran1Raw,
gravTran2Raw, magAxialRaw, magTran1Raw, magTran2Raw), valid (magTotalFieldCalc,
magDipAngleCalc, gravTotalFieldCalc) where known, and matrixCov (the position covariance, with
an error model). Units as the standard spells them: ``m``, ``dega``, ``dega/30m``, ``m/s2``,
``nT``, ``m2``.

Mapping of the tool axes (docs/conventions.md) to rawData: Axial = z, Tran1 = x, Tran2 = y.

Read: any 1.4.1.1 (or 1.3.1.1-like) trajectory, namespace or not; vendors' extra elements
(``priv_*``, extensions) are ignored; lengths in ``m`` or ``ft``; angles in ``dega`` or
``rad``; the null values 999.25 and -999.25 are read as unknown; a station's matrixCov into
``cov_*_m2``. Errors name the file and the
line of the offending element.
"""
from __future__ import annotations

import xml.etree.ElementTree as ET
import xml.parsers.expat
from pathlib import Path

import numpy as np

from ..streams.io import StreamError
from .stations import Stations
from .trajectory import TieIn, Trajectory

NS = "http://www.witsml.org/schemas/1series"
VERSION = "1.4.1.1"
NULLS = (999.25, -999.25)

LENGTH_UNITS = {"m": 1.0, "ft": 0.3048, "usft": 1200.0 / 3937.0, "km": 1000.0, "cm": 0.01}
ANGLE_UNITS = {"dega": np.pi / 180.0, "rad": 1.0, "deg": np.pi / 180.0, "0.001 rad": 1e-3}
ACCEL_UNITS = {"m/s2": 1.0, "g": 9.80665, "mgn": 9.80665e-3, "ft/s2": 0.3048, "gal": 0.01, "mgal": 1e-5}
MAGNETIC_UNITS = {"nT": 1e-3, "uT": 1.0, "mT": 1e3, "T": 1e6, "gauss": 100.0, "mgauss": 0.1, "gamma": 1e-3}

RAW = (("gravAxialRaw", "raw_gz", "acc"), ("gravTran1Raw", "raw_gx", "acc"), ("gravTran2Raw", "raw_gy", "acc"),
       ("magAxialRaw", "raw_bz", "mag"), ("magTran1Raw", "raw_bx", "mag"), ("magTran2Raw", "raw_by", "mag"))
VALID = (("magTotalFieldCalc", "valid_btotal_ut", "mag"), ("magDipAngleCalc", "valid_dip_deg", "angle"),
         ("gravTotalFieldCalc", "valid_gtotal_ms2", "acc"))


# --------------------------------------------------------------------------- writing

def _q(tag):
    return f"{{{NS}}}{tag}"


def _sub(parent, tag, text=None, uom=None):
    el = ET.SubElement(parent, _q(tag))
    if uom is not None:
        el.set("uom", uom)
    if text is not None:
        el.text = text
    return el


def _num(x, digits=9):
    return f"{float(x):.{digits}g}" if abs(float(x)) >= 1e-300 else "0"


def write_trajectory(path, traj: Trajectory, stations: Stations, well: str = "well", wellbore: str = "wellbore",
                     name: str = "nearbit survey", uid: str = "nearbit-trajectory", reference=None,
                     declination_deg=None, grid_convergence_deg=None, tie_in_md=None, uncertainty=None) -> None:
    """Write a 1.4.1.1 trajectory of the trajectory ``traj`` and its ``stations`` (for
    toolfaces, raw readings and QC values found in ``stations.extra``). With ``uncertainty``
    (:class:`nearbit.survey.uncertainty.Uncertainty`) each station also carries the schema's
    own places for it: ``modelToolError`` (the model's name) and ``matrixCov`` (varianceNN,
    varianceNE, varianceNVert, varianceEE, varianceEVert, varianceVertVert in m², 1σ; the
    bias elements 0: the models here are unbiased)."""
    ET.register_namespace("", NS)
    root = ET.Element(_q("trajectorys"), {"version": VERSION})
    tr = ET.SubElement(root, _q("trajectory"), {"uidWell": _uid(well), "uidWellbore": _uid(wellbore), "uid": uid})
    _sub(tr, "nameWell", well)
    _sub(tr, "nameWellbore", wellbore)
    _sub(tr, "name", name)
    _sub(tr, "mdMn", _num(traj.md[0]), "m")
    _sub(tr, "mdMx", _num(traj.md[-1]), "m")
    if declination_deg is not None:
        _sub(tr, "magDeclUsed", _num(declination_deg), "dega")
    if grid_convergence_deg is not None:
        _sub(tr, "gridCorUsed", _num(grid_convergence_deg), "dega")
    _sub(tr, "aziVertSect", _num(np.degrees(traj.section_azimuth)), "dega")
    _sub(tr, "dispNsVertSectOrig", "0", "m")
    _sub(tr, "dispEwVertSectOrig", "0", "m")
    _sub(tr, "aziRef", stations.azimuth_reference if stations.azimuth_reference in
         ("magnetic north", "grid north", "true north") else "true north")
    k = np.degrees(1.0)
    cl = traj.course_length
    dls_uom = "dega/30m" if cl == 30.0 else ("dega/m" if cl == 1.0 else None)
    scale = 1.0 if dls_uom == "dega/30m" else (1.0 / cl if dls_uom == "dega/m" else 30.0 / cl)
    dls_uom = dls_uom or "dega/30m"
    gtf = _extra(stations, "gtf_deg", len(traj.md))
    mtf = _extra(stations, "mtf_deg", len(traj.md))
    tie_md = traj.md[0] if tie_in_md is None else tie_in_md
    for i in range(len(traj.md)):
        st = ET.SubElement(tr, _q("trajectoryStation"), {"uid": f"stn-{i + 1:04d}"})
        _sub(st, "typeTrajStation", "tie in point" if abs(traj.md[i] - tie_md) < 1e-9 else "magnetic MWD")
        _sub(st, "md", _num(traj.md[i], 12), "m")
        _sub(st, "tvd", _num(traj.tvd[i], 12), "m")
        _sub(st, "incl", _num(traj.inc[i] * k, 12), "dega")
        _sub(st, "azi", _num(np.mod(traj.azi[i] * k, 360.0), 12), "dega")
        if np.isfinite(mtf[i]):
            _sub(st, "mtf", _num(mtf[i]), "dega")
        if np.isfinite(gtf[i]):
            _sub(st, "gtf", _num(gtf[i]), "dega")
        _sub(st, "dispNs", _num(traj.north[i], 12), "m")
        _sub(st, "dispEw", _num(traj.east[i], 12), "m")
        _sub(st, "vertSect", _num(traj.vertical_section[i], 12), "m")
        _sub(st, "dls", _num(traj.dls[i] * k * scale, 12), dls_uom)
        _sub(st, "rateTurn", _num(traj.turn[i] * k * scale, 12), dls_uom)
        _sub(st, "rateBuild", _num(traj.build[i] * k * scale, 12), dls_uom)
        if uncertainty is not None:
            _sub(st, "modelToolError", uncertainty.model)
        if reference is not None:
            _sub(st, "gravTotalFieldReference", _num(reference.gravity), "m/s2")
            _sub(st, "magTotalFieldReference", _num(reference.total_ut * 1000.0), "nT")
            _sub(st, "magDipAngleReference", _num(reference.dip_deg), "dega")
        raw = [(tag, _extra(stations, key, len(traj.md))[i], kind) for tag, key, kind in RAW]
        if any(np.isfinite(v) for _, v, _ in raw):
            rd = _sub(st, "rawData")
            for tag, v, kind in raw:
                if np.isfinite(v):
                    _sub(rd, tag, _num(v * (1000.0 if kind == "mag" else 1.0)), "nT" if kind == "mag" else "m/s2")
        val = [(tag, _extra(stations, key, len(traj.md))[i], kind) for tag, key, kind in VALID]
        if any(np.isfinite(v) for _, v, _ in val):
            vd = _sub(st, "valid")
            for tag, v, kind in val:
                if np.isfinite(v):
                    if kind == "mag":
                        _sub(vd, tag, _num(v * 1000.0), "nT")
                    elif kind == "angle":
                        _sub(vd, tag, _num(v), "dega")
                    else:
                        _sub(vd, tag, _num(v), "m/s2")
        if uncertainty is not None:
            c = uncertainty.cov[i]
            mc = _sub(st, "matrixCov")
            for tag, (r, q) in MATRIX_COV:
                _sub(mc, tag, _num(c[r, q], 12), "m2")
            for tag in ("biasN", "biasE", "biasVert"):
                _sub(mc, tag, "0", "m")
    ET.indent(root, space="  ")
    from ..streams.io import atomic_path

    with atomic_path(path) as tmp:
        ET.ElementTree(root).write(tmp, encoding="utf-8", xml_declaration=True)


#: the 1.4.1.1 matrixCov elements, in schema order, and their place in the NEV covariance
MATRIX_COV = (("varianceNN", (0, 0)), ("varianceNE", (0, 1)), ("varianceNVert", (0, 2)),
              ("varianceEE", (1, 1)), ("varianceEVert", (1, 2)), ("varianceVertVert", (2, 2)))


#: the extra columns a read matrixCov fills (m², as nearbit survey writes them)
COV_KEYS = ("cov_nn_m2", "cov_ne_m2", "cov_nv_m2", "cov_ee_m2", "cov_ev_m2", "cov_vv_m2")
AREA_UNITS = {"m2": 1.0, "ft2": 0.09290304, "cm2": 1e-4}


def _uid(text):
    s = "".join(ch if ch.isalnum() or ch in "-_." else "-" for ch in str(text))
    return s or "uid"


def _extra(stations, key, n):
    v = stations.get(key)
    if v is None or len(v) != n:
        return np.full(n, np.nan)
    return np.asarray(v, float)


# --------------------------------------------------------------------------- reading

def _parse_with_lines(path):
    """ElementTree of the file plus {element: line}; malformed XML is a one-line error."""
    builder = ET.TreeBuilder()
    lines = {}
    parser = xml.parsers.expat.ParserCreate()
    parser.buffer_text = True

    def start(tag, attrs):
        el = builder.start(tag, attrs)
        lines[el] = parser.CurrentLineNumber

    parser.StartElementHandler = start
    parser.EndElementHandler = lambda tag: builder.end(tag)
    parser.CharacterDataHandler = builder.data
    try:
        with open(path, "rb") as fh:
            parser.ParseFile(fh)
    except xml.parsers.expat.ExpatError as exc:
        raise StreamError(f"{path}: line {exc.lineno}, column {exc.offset + 1}: not well-formed XML "
                          f"({xml.parsers.expat.ErrorString(exc.code)})") from None
    return builder.close(), lines


def _local(tag):
    tag = tag.split("}")[-1]
    return tag.split(":")[-1]  # namespaces are not expanded by the bare expat parser


def _child(el, name):
    for c in el:
        if _local(c.tag) == name:
            return c
    return None


class _Reader:
    def __init__(self, path, lines):
        self.path = path
        self.lines = lines

    def where(self, el):
        return f"{self.path}: line {self.lines.get(el, '?')}"

    def value(self, parent, name, table=None, kind="", required=False, default_uom=None):
        el = _child(parent, name)
        if el is None:
            if required:
                raise StreamError(f"{self.where(parent)}: <{_local(parent.tag)}> has no <{name}>")
            return np.nan
        text = (el.text or "").strip()
        if text == "":
            if required:
                raise StreamError(f"{self.where(el)}: <{name}> is empty")
            return np.nan
        try:
            x = float(text)
        except ValueError:
            raise StreamError(f"{self.where(el)}: <{name}> value '{text[:30]}' is not a number") from None
        if x in NULLS or not np.isfinite(x):
            if required:
                raise StreamError(f"{self.where(el)}: <{name}> is the null value {text}")
            return np.nan
        if table is None:
            return x
        uom = el.get("uom", default_uom)
        if uom is None:
            raise StreamError(f"{self.where(el)}: <{name}> has no uom attribute")
        if uom not in table:
            raise StreamError(f"{self.where(el)}: <{name}> unit '{uom}' not understood for {kind} "
                              f"(expected one of {', '.join(table)})")
        return x * table[uom]


def read_trajectory(path) -> Stations:
    """Stations of the first trajectory of a WITSML trajectory file (see module docstring).

    md, incl, azi per station (rad, m); extra: tvd_m, north_m, east_m, gtf_deg, mtf_deg,
    raw_* (m/s², µT), valid_* (µT, °, m/s²), type; the tie-in is the station typed
    'tie in point' or else the first station, when it carries tvd, dispNs and dispEw.
    Stations without an inclination or azimuth (null or absent) are kept as NaN; the count
    is in ``meta['incomplete']``.
    """
    path = Path(path)
    if not path.exists():
        raise StreamError(f"{path}: no such file")
    root, lines = _parse_with_lines(path)
    rd = _Reader(path, lines)
    if _local(root.tag) == "trajectory":
        traj = root
    else:
        traj = next((el for el in root.iter() if _local(el.tag) == "trajectory"), None)
    if traj is None:
        raise StreamError(f"{path}: line {lines.get(root, 1)}: no <trajectory> element (root is <{_local(root.tag)}>)")
    stations = [el for el in traj if _local(el.tag) == "trajectoryStation"]
    if not stations:
        raise StreamError(f"{rd.where(traj)}: <trajectory> has no <trajectoryStation>")
    cols = {k: [] for k in ("md", "inc", "azi", "tvd_m", "north_m", "east_m", "gtf_deg", "mtf_deg", "line")}
    for _, key, _ in RAW + VALID:
        cols[key] = []
    for key in COV_KEYS:
        cols[key] = []
    types = []
    deg = np.degrees(1.0)
    for st in stations:
        cols["md"].append(rd.value(st, "md", LENGTH_UNITS, "a length", required=True))
        cols["inc"].append(rd.value(st, "incl", ANGLE_UNITS, "an angle"))
        cols["azi"].append(rd.value(st, "azi", ANGLE_UNITS, "an angle"))
        cols["tvd_m"].append(rd.value(st, "tvd", LENGTH_UNITS, "a length"))
        cols["north_m"].append(rd.value(st, "dispNs", LENGTH_UNITS, "a length"))
        cols["east_m"].append(rd.value(st, "dispEw", LENGTH_UNITS, "a length"))
        cols["gtf_deg"].append(rd.value(st, "gtf", ANGLE_UNITS, "an angle") * deg)
        cols["mtf_deg"].append(rd.value(st, "mtf", ANGLE_UNITS, "an angle") * deg)
        cols["line"].append(lines.get(st, 0))
        t = _child(st, "typeTrajStation")
        types.append((t.text or "").strip() if t is not None else "")
        raw = _child(st, "rawData")
        for tag, key, kind in RAW:
            cols[key].append(np.nan if raw is None else rd.value(
                raw, tag, ACCEL_UNITS if kind == "acc" else MAGNETIC_UNITS, "a reading"))
        val = _child(st, "valid")
        for tag, key, kind in VALID:
            if val is None:
                cols[key].append(np.nan)
            elif kind == "angle":
                cols[key].append(rd.value(val, tag, ANGLE_UNITS, "an angle") * deg)
            else:
                cols[key].append(rd.value(val, tag, ACCEL_UNITS if kind == "acc" else MAGNETIC_UNITS, "a field"))
        mc = _child(st, "matrixCov")
        for (tag, _), key in zip(MATRIX_COV, COV_KEYS):
            cols[key].append(np.nan if mc is None else rd.value(mc, tag, AREA_UNITS, "an area"))
    arr = {k: np.array(v, float) for k, v in cols.items()}
    for key, hi, what in (("inc", np.pi, "inclination"), ("azi", 2.0 * np.pi, "azimuth")):
        x = arr[key]
        bad = np.isfinite(x) & ((x < 0.0) | (x > hi * (1.0 + 1e-12)))
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise StreamError(f"{path}: line {int(arr['line'][i])}: {what} {np.degrees(x[i]):g}° is outside "
                              f"0..{np.degrees(hi):g}")
    extra = {k: v for k, v in arr.items() if k not in ("md", "inc", "azi", "line") and np.isfinite(v).any()}
    extra["line"] = arr["line"]
    tie = None
    pick = next((i for i, t in enumerate(types) if t.lower() == "tie in point"), 0)
    pos = [arr[c][pick] for c in ("tvd_m", "north_m", "east_m")]
    if all(np.isfinite(pos)):
        tie = TieIn(float(arr["md"][pick]), *map(float, pos))
    ref_el = _child(traj, "aziRef")
    azi_ref = (ref_el.text or "").strip() if ref_el is not None and ref_el.text else "true north"
    out = Stations(arr["md"], arr["inc"], arr["azi"], extra, tie, str(path), azi_ref)
    incomplete = ~(np.isfinite(arr["inc"]) & np.isfinite(arr["azi"]))
    out.meta["incomplete"] = int(incomplete.sum())
    if incomplete.any():
        out.meta["first_incomplete_line"] = int(arr["line"][np.flatnonzero(incomplete)[0]])
    for tag in ("magDeclUsed", "gridCorUsed", "aziVertSect"):
        v = rd.value(traj, tag, ANGLE_UNITS, "an angle")
        if np.isfinite(v):
            out.meta[tag] = float(np.degrees(v))
    for tag in ("nameWell", "nameWellbore", "name"):
        el = _child(traj, tag)
        if el is not None and el.text:
            out.meta[tag] = el.text.strip()
    return out

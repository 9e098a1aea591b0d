"""Survey quality control: Gtotal, Btotal and dip against the reference field.

A survey passes when each measured quantity lies within its tolerance of the reference
(ISCWSA / MWD practice, e.g. the ISCWSA MWD error-model papers, Williamson 2000, SPE 67616,
and operators' survey-management standards built on them):

* |Gtotal − g| ≤ 3 mg (``gravity_mg``), 1 mg = 9.80665e-3 m/s²;
* |Btotal − F| ≤ 300 nT (``total_field_nt``);
* |dip − θ| ≤ 0.45° (``dip_deg``; practice uses 0.25-0.45°, the looser end by default).

Gtotal = |G|, Btotal = |B|, dip = asin(G·B / (|G||B|)) (docs/conventions.md). Static surveys are
checked station by station; the dynamic stream window by window (medians of the per-sample
values over ``window_s``), which shows where the rotating, vibrating readings stop being
fit for a survey.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..conventions.formulas import circular_mean, survey_angles
from ..streams.stream import G_STANDARD, ReferenceField

MG = G_STANDARD * 1e-3  #: one milli-g in m/s²


@dataclass(frozen=True)
class QCTolerances:
    """Acceptance limits: gravity in mg, total field in nT, dip in degrees."""

    gravity_mg: float = 3.0
    total_field_nt: float = 300.0
    dip_deg: float = 0.45

    def __post_init__(self):
        for name in ("gravity_mg", "total_field_nt", "dip_deg"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"tolerance {name} must be a positive number, got {v!r}")


@dataclass
class QCReport:
    """Per-station (or per-window) QC.

    label: station name or window; md (m, NaN unknown); gtotal (m/s²), btotal (µT), dip (°);
    the errors against the reference: d_gravity_mg, d_field_nt, d_dip_deg (NaN where the
    quantity was not measured); passed (bool); reason ('ok' or the failed checks).
    """

    label: list
    md: np.ndarray
    gtotal: np.ndarray
    btotal: np.ndarray
    dip: np.ndarray
    d_gravity_mg: np.ndarray
    d_field_nt: np.ndarray
    d_dip_deg: np.ndarray
    passed: np.ndarray
    reason: np.ndarray
    reference: ReferenceField
    tolerances: QCTolerances
    extra: dict = field(default_factory=dict)

    def __len__(self):
        return len(self.label)

    @property
    def n_failed(self) -> int:
        return int(np.sum(~self.passed))

    def columns(self) -> dict:
        cols = {
            "station": np.array(self.label, dtype=object), "md_m": self.md,
            "gtotal_ms2": self.gtotal, "btotal_ut": self.btotal, "dip_deg": self.dip,
            "d_gravity_mg": self.d_gravity_mg, "d_field_nt": self.d_field_nt, "d_dip_deg": self.d_dip_deg,
        }
        cols.update(self.extra)
        cols["qc"] = np.where(self.passed, "pass", "fail").astype(object)
        cols["reason"] = np.asarray(self.reason, dtype=object)
        return cols

    def as_dict(self) -> dict:
        rows = []
        for i in range(len(self)):
            row = {k: (v[i].item() if isinstance(v[i], np.generic) else v[i]) for k, v in self.columns().items()}
            rows.append({k: (None if isinstance(x, float) and not np.isfinite(x) else x) for k, x in row.items()})
        return {
            "reference": self.reference.as_dict(),
            "tolerances": {"gravity_mg": self.tolerances.gravity_mg, "total_field_nt": self.tolerances.total_field_nt,
                           "dip_deg": self.tolerances.dip_deg},
            "n": len(self), "n_failed": self.n_failed, "stations": rows,
        }

    def format(self, title: str = "") -> str:
        ref, tol = self.reference, self.tolerances
        lines = []
        if title:
            lines.append(title)
        lines.append(
            f"reference: g {ref.gravity:.5f} m/s², F {ref.total_ut * 1000:.0f} nT, dip {ref.dip_deg:.3f}°; "
            f"tolerances: {tol.gravity_mg:g} mg, {tol.total_field_nt:g} nT, {tol.dip_deg:g}°")
        extra_keys = list(self.extra)
        head = f"{'station':<18}{'md_m':>10}{'dG_mg':>9}{'dB_nT':>9}{'dDip_deg':>10}"
        for k in extra_keys:
            head += f"{k:>14}"
        lines.append(head + "  qc    reason")
        for i in range(len(self)):
            def f(x, fmt):
                return format(x, fmt) if np.isfinite(x) else "-".rjust(len(format(0.0, fmt)))
            row = (f"{str(self.label[i]):<18}{f(self.md[i], '10.2f')}{f(self.d_gravity_mg[i], '9.2f')}"
                   f"{f(self.d_field_nt[i], '9.0f')}{f(self.d_dip_deg[i], '10.3f')}")
            for k in extra_keys:
                v = self.extra[k][i]
                row += f"{v:14.3f}" if isinstance(v, (float, np.floating)) else f"{str(v):>14}"
            lines.append(row + f"  {'pass' if self.passed[i] else 'FAIL'}  {self.reason[i]}")
        lines.append(f"{len(self) - self.n_failed} of {len(self)} pass")
        return "\n".join(lines)


def qc_values(gtotal, btotal, dip_deg, reference: ReferenceField, tolerances: QCTolerances = QCTolerances(),
              labels=None, md=None, extra=None) -> QCReport:
    """QC of measured Gtotal (m/s²), Btotal (µT) and dip (°); NaN = not measured (not checked).

    A station with nothing measured fails with reason 'no QC data'.
    """
    gtotal = np.atleast_1d(np.asarray(gtotal, float))
    n = len(gtotal)
    btotal = np.broadcast_to(np.asarray(btotal, float), (n,)).copy()
    dip = np.broadcast_to(np.asarray(dip_deg, float), (n,)).copy()
    dg = (gtotal - reference.gravity) / MG
    db = (btotal - reference.total_ut) * 1000.0
    dd = dip - reference.dip_deg
    passed = np.ones(n, bool)
    reasons = []
    for i in range(n):
        why = []
        if np.isfinite(dg[i]) and abs(dg[i]) > tolerances.gravity_mg:
            why.append(f"Gtotal {dg[i]:+.2f} mg (limit ±{tolerances.gravity_mg:g})")
        if np.isfinite(db[i]) and abs(db[i]) > tolerances.total_field_nt:
            why.append(f"Btotal {db[i]:+.0f} nT (limit ±{tolerances.total_field_nt:g})")
        if np.isfinite(dd[i]) and abs(dd[i]) > tolerances.dip_deg:
            why.append(f"dip {dd[i]:+.3f}° (limit ±{tolerances.dip_deg:g})")
        if not (np.isfinite(dg[i]) or np.isfinite(db[i]) or np.isfinite(dd[i])):
            why.append("no QC data")
        passed[i] = not why
        reasons.append("; ".join(why) if why else "ok")
    labels = [f"{i + 1}" for i in range(n)] if labels is None else list(labels)
    md = np.full(n, np.nan) if md is None else np.asarray(md, float)
    return QCReport(labels, md, gtotal, btotal, dip, dg, db, dd, passed, np.array(reasons, dtype=object),
                    reference, tolerances, dict(extra or {}))


def qc_readings(g, b, reference: ReferenceField, tolerances: QCTolerances = QCTolerances(),
                labels=None, md=None, extra=None) -> QCReport:
    """QC of static readings g (n, 3) m/s² and b (n, 3) µT (tool frame, docs/conventions.md)."""
    g = np.atleast_2d(np.asarray(g, float))
    b = np.atleast_2d(np.asarray(b, float))
    s = survey_angles(g, b)
    return qc_values(s["gtotal"], s["btotal"], np.degrees(s["dip"]), reference, tolerances, labels, md, extra)


@dataclass
class StaticStop:
    """A stop found in a sensor stream: rows [start, stop), mean readings, md if known."""

    start: int
    stop: int
    t_start: float
    t_end: float
    g: np.ndarray
    b: np.ndarray
    md: float


def find_static_stops(stream, min_duration_s: float = 10.0, max_rate_dps: float = 1.0,
                      max_accel_std: float = 0.05, window_s: float = 1.0) -> list:
    """Static surveys in a sensor stream.

    A row is quiet when the gyro rate |ω| is below ``max_rate_dps`` (°/s: the string is not
    turning, nor is the tool swinging) and the accelerometer's moving standard deviation over
    ``window_s`` is below ``max_accel_std`` (m/s², each axis: no drilling vibration), with no
    row flag; a stop is a run of quiet rows lasting at least ``min_duration_s``. Its readings
    are the means over the run (the tool does not turn, so the vectors are constant), its md
    the median of the known md over the run (NaN if none).
    """
    t = stream.time
    n = len(t)
    if n < 3:
        return []
    fs = 1.0 / float(np.median(np.diff(t)))
    w = max(int(round(window_s * fs)), 3)
    acc = np.nan_to_num(stream.acc, nan=1e9)
    kernel = np.ones(w) / w
    quiet = np.linalg.norm(np.nan_to_num(stream.gyr, nan=1e9), axis=1) < np.radians(max_rate_dps)
    for k in range(3):
        m1 = np.convolve(acc[:, k], kernel, mode="same")
        m2 = np.convolve(acc[:, k] ** 2, kernel, mode="same")
        sd = np.sqrt(np.maximum(m2 - m1 * m1, 0.0))
        quiet &= sd < max_accel_std
    if stream.flags is not None:
        quiet &= stream.flags == 0
    stops = []
    edges = np.flatnonzero(np.diff(np.concatenate([[0], quiet.astype(np.int8), [0]])))
    for a, z in zip(edges[::2], edges[1::2]):
        if t[z - 1] - t[a] + 1.0 / fs < min_duration_s:
            continue
        md = np.nan
        if stream.md is not None:
            known = stream.md[a:z][np.isfinite(stream.md[a:z])]
            if known.size:
                md = float(np.median(known))
        stops.append(StaticStop(int(a), int(z), float(t[a]), float(t[z - 1]),
                                stream.acc[a:z].mean(axis=0), stream.mag[a:z].mean(axis=0), md))
    return stops


def qc_stops(stops, reference: ReferenceField, tolerances: QCTolerances = QCTolerances(),
             axial: bool = False) -> QCReport:
    """QC of the stops of :func:`find_static_stops`, with their survey angles as extra
    columns (inc, magnetic-corrected true azimuth) and, with ``axial``, the short-collar
    azimuth and the axial field it implies (see :mod:`nearbit.survey.axial`)."""
    if not stops:
        raise ValueError("no static stops")
    g = np.array([s.g for s in stops])
    b = np.array([s.b for s in stops])
    a = survey_angles(g, b)
    extra = {
        "t_start_s": np.array([s.t_start for s in stops]),
        "inc_deg": np.degrees(a["inc"]),
        "azi_deg": np.mod(np.degrees(a["azi_mag"]) + reference.declination_deg, 360.0),
    }
    if axial:
        from .axial import short_collar

        sc = short_collar(g, b, reference)
        extra["azi_sc_deg"] = np.degrees(sc.azimuth_true)
        extra["axial_ut"] = sc.axial_interference
        extra["sc_geom"] = sc.geometry
    labels = [f"stop {i + 1}" for i in range(len(stops))]
    return qc_readings(g, b, reference, tolerances, labels, [s.md for s in stops], extra)


def qc_stream(stream, reference: ReferenceField, tolerances: QCTolerances = QCTolerances(),
              window_s: float = 10.0) -> QCReport:
    """Windowed QC of a whole (dynamic) stream: per window of ``window_s`` seconds, the
    medians of the per-sample Gtotal, Btotal and dip over its clean rows, checked as a
    station would be. Extra columns: the fraction of samples inside each tolerance."""
    s = survey_angles(stream.acc, stream.mag)
    t = stream.time
    clean = np.isfinite(s["gtotal"]) & np.isfinite(s["btotal"])
    if stream.flags is not None:
        clean &= stream.flags == 0
    k = np.floor((t - t[0]) / window_s).astype(int)
    nwin = int(k[-1]) + 1
    gt, bt, dp, md = (np.full(nwin, np.nan) for _ in range(4))
    fg, fb, fd = (np.full(nwin, np.nan) for _ in range(3))
    dipd = np.degrees(s["dip"])
    order = np.argsort(k, kind="stable")
    bounds = np.searchsorted(k[order], np.arange(nwin + 1))
    for w in range(nwin):
        idx = order[bounds[w]:bounds[w + 1]]
        idx = idx[clean[idx]]
        if idx.size == 0:
            continue
        gt[w] = np.median(s["gtotal"][idx])
        bt[w] = np.median(s["btotal"][idx])
        dp[w] = np.median(dipd[idx])
        fg[w] = np.mean(np.abs(s["gtotal"][idx] - reference.gravity) / MG <= tolerances.gravity_mg)
        fb[w] = np.mean(np.abs(s["btotal"][idx] - reference.total_ut) * 1000 <= tolerances.total_field_nt)
        fd[w] = np.mean(np.abs(dipd[idx] - reference.dip_deg) <= tolerances.dip_deg)
        if stream.md is not None:
            mm = stream.md[idx][np.isfinite(stream.md[idx])]
            md[w] = np.median(mm) if mm.size else np.nan
    labels = [f"{t[0] + w * window_s:.0f}-{t[0] + (w + 1) * window_s:.0f} s" for w in range(nwin)]
    return qc_values(gt, bt, dp, reference, tolerances, labels, md,
                     {"frac_g_ok": fg, "frac_b_ok": fb, "frac_dip_ok": fd})


def mean_azimuth_deg(azi_deg):
    """Circular mean of azimuths in degrees."""
    return float(np.degrees(circular_mean(np.radians(np.asarray(azi_deg, float)))))

"""Survey stations, the model: what a trajectory is computed from, and how stations are
picked out of a per-sample table.

A :class:`Stations` holds md (m), inc, azi (rad) and what else is known per station (gtf,
mtf, time, raw readings, QC values, a status); :meth:`Stations.sorted_checked` gives the
stations a trajectory is computed on. From a RESULT-like table (columns as arrays) stations
are placed either every ``md_step`` metres (:func:`stations_at_md_step`) or at the static
stops (:func:`stations_at_stops`, rule: :func:`stop_mask`); :func:`resample` places them
every ``md_step`` metres along the minimum-curvature path of given stations.

Reading and writing files is elsewhere: :mod:`nearbit.survey.formats` (any input, by
extension and content; the stations CSV), :mod:`nearbit.survey.witsml`, :mod:`.las`.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from ..conventions.formulas import circular_mean
from ..streams.io import StreamError
from .trajectory import TieIn, interpolate, minimum_curvature

#: a row is 'bit stationary' when the measured depth changes slower than this (m/s; 3.6 m/h,
#: far below drilling rates of penetration, far above the noise of a depth tally)
STOP_MAX_SPEED = 1e-3
#: shortest stop (s)
STOP_MIN_DURATION = 10.0
#: |ω_z| below this (rad/s, 1 rpm) is 'not rotating' where a gyro column is present
STOP_MAX_ROTATION = 2 * np.pi / 60.0
#: a station this near vertical (°) may lack an azimuth (it has none): it is taken as 0
VERTICAL_INC_DEG = 1.0


@dataclass
class Stations:
    """Survey stations (arrays of one length): md (m), inc and azi (rad; azi true unless
    ``azimuth_reference`` says otherwise), and optional per-station data in ``extra``
    (arrays, file units: gtf_deg, mtf_deg, time_s, raw_* in m/s² and µT, valid_* ...).
    ``tie_in``: the file's own tie-in, if it has one. ``source``: where they came from."""

    md: np.ndarray
    inc: np.ndarray
    azi: np.ndarray
    extra: dict = field(default_factory=dict)
    tie_in: Optional[TieIn] = None
    source: str = "<memory>"
    azimuth_reference: str = "true north"
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        self.md = np.asarray(self.md, float)
        self.inc = np.asarray(self.inc, float)
        self.azi = np.mod(np.asarray(self.azi, float), 2 * np.pi)

    def __len__(self):
        return len(self.md)

    def get(self, name):
        v = self.extra.get(name)
        return None if v is None else np.asarray(v)

    def sorted_checked(self) -> "Stations":
        """The stations a trajectory is computed on: each with md, inclination and azimuth, md
        strictly increasing. A station without azimuth within VERTICAL_INC_DEG of vertical
        gets azimuth 0 (it has none, and minimum curvature does not use it there). Other
        incomplete stations are left out and counted in ``meta['skipped']`` (with
        ``meta['first_skipped']`` naming the first) for the caller's warning line: vendor files
        carry such stations (a tie-in with md only), and nothing may vanish without a word."""
        inc_ok = np.isfinite(self.inc)
        vertical = inc_ok & ~np.isfinite(self.azi) & (self.inc < np.radians(VERTICAL_INC_DEG))
        azi = np.where(vertical, 0.0, self.azi)
        bad = ~(np.isfinite(self.md) & inc_ok & np.isfinite(azi))
        if bad.all():
            raise StreamError(f"{self.source}: no station with md, inclination and azimuth all known")
        keep = ~bad
        meta = dict(self.meta)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            meta["skipped"] = int(bad.sum())
            meta["first_skipped"] = f"station {i + 1}, md {self.md[i]:g} m"
        out = Stations(self.md[keep], self.inc[keep], azi[keep],
                       {k: np.asarray(v)[keep] for k, v in self.extra.items()},
                       self.tie_in, self.source, self.azimuth_reference, meta)
        d = np.diff(out.md)
        if (d <= 0).any():
            i = int(np.flatnonzero(d <= 0)[0])
            raise StreamError(f"{self.source}: station {i + 2}: md {out.md[i + 1]:g} m is not greater "
                              f"than the previous station's {out.md[i]:g} m")
        return out


def _ok_rows(cols):
    n = len(cols["time_s"])
    ok = np.isfinite(cols["inc_deg"]) & np.isfinite(cols["azi_deg"])
    if "status" in cols:
        st = cols["status"]
        ok &= np.array([(s == "" or s == "ok" or "static" in s or "stop" in s) for s in st]) if n else ok
    return ok


def _circ_deg(x):
    return float(np.degrees(circular_mean(np.radians(x))))


#: the per-row 1σ columns a station carries (the RMS over its rows: the rows of one station
#: share most of their error, so their mean is not √n better)
SIGMA_COLUMNS = ("inc_sigma_deg", "azi_sigma_deg")


def _rms(x):
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    return float(np.sqrt(np.mean(x * x))) if x.size else np.nan


def stop_mask(cols, min_duration_s: float = STOP_MIN_DURATION, max_speed: float = STOP_MAX_SPEED):
    """Rows of a RESULT-like table that belong to a static stop, and the rule that was used.

    The rule, in order of precedence:

    1. a ``static`` column (the simulator's truth): rows where it is non-zero;
    2. otherwise, rows where md_m is known and the bit is stationary (|Δmd/Δt| below
       ``max_speed`` m/s to both neighbours), and, where the table has them, the status says
       'static'/'stop' or a rotation column says not rotating (``rpm`` below 1, or
       ``gyr_z``/``omega_z_rad_s`` below 1 rpm in rad/s);

    then runs shorter than ``min_duration_s`` are dropped. Rows without an angle estimate
    never count.
    """
    t = cols["time_s"]
    n = len(t)
    ok = _ok_rows(cols)
    if "static" in cols:
        mask = np.nan_to_num(cols["static"]) != 0
        rule = "static column"
    else:
        if "md_m" not in cols:
            raise StreamError("cannot find stops: no md_m column (and no static column)")
        md = cols["md_m"]
        known = np.isfinite(md)
        speed_ok = np.ones(n, bool)
        if n > 1:
            dt = np.diff(t)
            v = np.abs(np.diff(md)) / np.where(dt > 0, dt, np.nan)
            step_ok = np.isfinite(v) & (v < max_speed)
            speed_ok[1:] &= step_ok    # quiet since the previous row
            speed_ok[:-1] &= step_ok   # and until the next
        mask = known & speed_ok
        rule = "md_m known and not changing (< %.3g m/s)" % max_speed
        if "rpm" in cols:
            mask &= np.abs(np.nan_to_num(cols["rpm"], nan=1e9)) < 1.0
            rule += ", rpm < 1"
        for c in ("gyr_z", "omega_z_rad_s"):
            if c in cols:
                mask &= np.abs(np.nan_to_num(cols[c], nan=1e9)) < STOP_MAX_ROTATION
                rule += f", |{c}| < 1 rpm"
        if "status" in cols and any(("static" in s or "stop" in s) for s in cols["status"]):
            mask &= np.array([("static" in s or "stop" in s) for s in cols["status"]])
            rule += ", status marks static"
    mask &= ok
    edges = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(np.int8), [0]])))
    runs = []
    for a, z in zip(edges[::2], edges[1::2]):
        if t[z - 1] - t[a] >= min_duration_s:
            runs.append((int(a), int(z)))
    return runs, rule


def stations_at_stops(cols, source="<memory>", min_duration_s: float = STOP_MIN_DURATION) -> Stations:
    """One station per static stop of a RESULT-like table (rule: :func:`stop_mask`):
    md = median md over the stop, inc = mean, azi/gtf/mtf = circular means."""
    runs, rule = stop_mask(cols, min_duration_s)
    if not runs:
        raise StreamError(f"{source}: no static stop found (rule: {rule}, at least {min_duration_s:g} s)")
    md, inc, azi, gtf, mtf, t0, t1, nrow = [], [], [], [], [], [], [], []
    sig = {c: [] for c in SIGMA_COLUMNS if c in cols}
    for a, z in runs:
        sl = slice(a, z)
        m = cols["md_m"][sl] if "md_m" in cols else np.full(z - a, np.nan)
        m = m[np.isfinite(m)]
        md.append(float(np.median(m)) if m.size else np.nan)
        inc.append(float(np.mean(cols["inc_deg"][sl])))
        azi.append(_circ_deg(cols["azi_deg"][sl]))
        gtf.append(_circ_deg(cols["gtf_deg"][sl]) if "gtf_deg" in cols else np.nan)
        mtf.append(_circ_deg(cols["mtf_deg"][sl]) if "mtf_deg" in cols else np.nan)
        t0.append(float(cols["time_s"][a]))
        t1.append(float(cols["time_s"][z - 1]))
        nrow.append(z - a)
        for c in sig:
            sig[c].append(_rms(cols[c][sl]))
    md = np.array(md)
    if not np.isfinite(md).any():
        raise StreamError(f"{source}: stops found but md_m is unknown at all of them")
    st = Stations(md, np.radians(inc), np.radians(azi),
                  {"gtf_deg": np.array(gtf), "mtf_deg": np.array(mtf), "time_s": np.array(t0),
                   "time_end_s": np.array(t1), "samples": np.array(nrow, float),
                   **{c: np.array(v) for c, v in sig.items()}}, None, str(source))
    st.meta["stop_rule"] = rule
    return st


def stations_at_md_step(cols, md_step: float, source="<memory>", window_m: float | None = None) -> Stations:
    """Stations every ``md_step`` metres from a RESULT-like table.

    Rows with an estimate and a known md are used; where md_m is known only at some rows
    (e.g. a depth tally at connections), it is interpolated linearly in time between them
    (never extrapolated). Station k sits at MD = ceil(md_min / step)·step + k·step; its
    inclination is the mean and its azimuth/toolfaces the circular means of the rows within
    ±``window_m``/2 (default: one step) of it; a station with no row there is left out.
    """
    if not (np.isfinite(md_step) and md_step > 0):
        raise StreamError(f"--md-step must be a positive number of metres, got {md_step!r}")
    if "md_m" not in cols:
        raise StreamError(f"{source}: no md_m column, cannot place stations by measured depth")
    t = cols["time_s"]
    md = np.array(cols["md_m"], float)
    known = np.isfinite(md)
    if known.sum() < 2:
        raise StreamError(f"{source}: column 'md_m': fewer than two rows with a known depth")
    interpolated = not known.all()
    if interpolated:
        inside = (t >= t[known][0]) & (t <= t[known][-1])
        md = np.where(inside, np.interp(t, t[known], md[known]), np.nan)
    ok = _ok_rows(cols) & np.isfinite(md)
    if not ok.any():
        raise StreamError(f"{source}: no row with both an angle estimate and a measured depth")
    window = md_step if window_m is None else float(window_m)
    lo, hi = float(np.min(md[ok])), float(np.max(md[ok]))
    targets = np.arange(np.ceil(lo / md_step - 1e-9) * md_step, hi + 1e-9, md_step)
    order = np.argsort(md[ok], kind="stable")
    mds = md[ok][order]
    sub = {c: np.asarray(cols[c])[ok][order] for c in ("inc_deg", "azi_deg", "gtf_deg", "mtf_deg", "time_s")
           + SIGMA_COLUMNS if c in cols}
    out = {k: [] for k in ("md", "inc", "azi", "gtf", "mtf", "time", "n") + SIGMA_COLUMNS}
    for m in targets:
        a = np.searchsorted(mds, m - 0.5 * window, side="left")
        z = np.searchsorted(mds, m + 0.5 * window, side="right")
        if z <= a:
            continue
        out["md"].append(m)
        out["inc"].append(float(np.mean(sub["inc_deg"][a:z])))
        out["azi"].append(_circ_deg(sub["azi_deg"][a:z]))
        out["gtf"].append(_circ_deg(sub["gtf_deg"][a:z]) if "gtf_deg" in sub else np.nan)
        out["mtf"].append(_circ_deg(sub["mtf_deg"][a:z]) if "mtf_deg" in sub else np.nan)
        out["time"].append(float(np.median(sub["time_s"][a:z])))
        out["n"].append(z - a)
        for c in SIGMA_COLUMNS:
            if c in sub:
                out[c].append(_rms(sub[c][a:z]))
    if not out["md"]:
        raise StreamError(f"{source}: no station could be placed at a {md_step:g} m spacing")
    st = Stations(np.array(out["md"]), np.radians(out["inc"]), np.radians(out["azi"]),
                  {"gtf_deg": np.array(out["gtf"]), "mtf_deg": np.array(out["mtf"]),
                   "time_s": np.array(out["time"]), "samples": np.array(out["n"], float),
                   **{c: np.array(out[c]) for c in SIGMA_COLUMNS if c in sub}}, None, str(source))
    st.meta["md_interpolated"] = interpolated
    return st


def resample(st: Stations, md_step: float) -> Stations:
    """Stations every ``md_step`` m along the minimum-curvature path of ``st`` (its end
    stations kept)."""
    if not (np.isfinite(md_step) and md_step > 0):
        raise StreamError(f"--md-step must be a positive number of metres, got {md_step!r}")
    s = st.sorted_checked()
    if len(s) < 2:
        return s
    traj = minimum_curvature(s.md, s.inc, s.azi)
    grid = np.arange(np.ceil(s.md[0] / md_step) * md_step, s.md[-1], md_step)
    md_new = np.unique(np.concatenate([[s.md[0]], grid, [s.md[-1]]]))
    inc, azi = interpolate(traj, md_new)
    out = Stations(md_new, inc, azi, {}, s.tie_in, s.source, s.azimuth_reference, dict(s.meta))
    return out

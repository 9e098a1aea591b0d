"""Figures of the seed's section 3 and of the sweeps: PNG files drawn with matplotlib's Agg.

Every function takes data and an output path, writes one PNG of exactly ``size`` inches times
``dpi`` (default 100) pixels, and returns the path. Nothing is shown on screen: figures are
built on :class:`matplotlib.figure.Figure` with the Agg canvas, never through pyplot, so no
display, no global figure state and no backend switch are involved.

* :func:`plot_error_vs_time` - error of each method against time, one panel per angle.
* :func:`plot_toolface_error` - the seed's fig. 7: gravity-toolface error of the dynamic and
  the direct method against time.
* :func:`plot_dynamic_vs_static` - the seed's figs. 8-10: dynamic against static survey values
  per station, against measured depth, with the difference.
* :func:`plot_sweep` - RMS error (and distance to the Cramér-Rao bound) against vibration σ,
  one line per method, one column per sample rate (``benchmarks/sweep.py``).

Errors are estimate − truth, azimuth and toolfaces wrapped to [−180, 180); azimuth is shown
only where the true inclination is >= 5°, gravity toolface where it is >= 3°, as in
:func:`nearbit.evaluation.metrics.evaluate`. NaN (no estimate) leaves a gap.
"""
from __future__ import annotations

import warnings
from collections.abc import Mapping
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.ticker import FixedFormatter, FixedLocator, NullFormatter

from ..conventions.formulas import angle_diff_deg
from .metrics import MIN_INC_FOR

ANGLE_LABELS = {"inc": "inclination", "azi": "azimuth", "gtf": "gravity toolface",
                "mtf": "magnetic toolface"}
#: fixed colours for the project's methods and the peers, so every figure agrees
METHOD_COLOURS = {
    "direct": "0.55", "paper": "tab:blue", "nearbit": "tab:red", "vqf": "tab:olive",
    "vqf-tuned": "tab:green", "vqf-offline": "tab:cyan", "fusion": "tab:purple",
    "madgwick": "tab:brown", "mahony": "tab:pink",
}
#: markers and line styles of the sweep's lines, so methods that agree still show apart
METHOD_MARKERS = {"direct": ("o", "-"), "paper": ("s", "--"), "nearbit": ("o", "-"), "vqf": ("^", "-"),
                  "vqf-tuned": ("v", "-"), "vqf-offline": ("^", ":"), "fusion": ("D", "-"),
                  "madgwick": ("<", "-"), "mahony": (">", "-")}
_OTHER_COLOURS = ("tab:orange", "tab:gray", "gold", "navy", "teal", "maroon")
#: most points drawn per line; longer series are reduced to the min and max of each bin, so
#: spikes stay visible
MAX_POINTS = 20000


def format_conditions(sample_rate_hz=None, rpm=None, vibration_g=None, **extra) -> str:
    """One line of test conditions, e.g. ``100 Hz, 30 rpm, vibration σ 1 g per axis``.

    vibration_g: a number or the per-axis triple (g); extra: further ``name=value`` items,
    written as given. Items that are None are left out.
    """
    parts = []
    if sample_rate_hz is not None:
        parts.append(f"{sample_rate_hz:g} Hz")
    if rpm is not None:
        parts.append(f"{rpm:g} rpm")
    if vibration_g is not None:
        v = np.atleast_1d(np.asarray(vibration_g, float))
        if v.size > 1 and np.allclose(v, v[0]):
            parts.append(f"vibration σ {v[0]:g} g per axis")
        elif v.size > 1:
            parts.append("vibration σ (" + ", ".join(f"{x:g}" for x in v) + ") g")
        else:
            parts.append(f"vibration σ {v[0]:g} g")
    parts += [f"{k.replace('_', ' ')} {v}" for k, v in extra.items() if v is not None]
    return ", ".join(parts)


def _conditions_text(conditions) -> str:
    if conditions is None:
        return ""
    if isinstance(conditions, Mapping):
        return format_conditions(**conditions)
    return str(conditions)


def _figure(nrows, ncols, size, dpi, sharex=True, sharey=False):
    fig = Figure(figsize=size, dpi=dpi, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrows, ncols, sharex=sharex, sharey=sharey, squeeze=False)
    return fig, axes


def _titles(fig, title, conditions):
    cond = _conditions_text(conditions)
    text = "\n".join(s for s in (title, cond) if s)
    if text:
        fig.suptitle(text, fontsize=11)


def _save(fig, path) -> Path:
    path = Path(path)
    if path.parent and not path.parent.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, format="png", dpi=fig.dpi)  # no bbox_inches: the size stays as asked
    return path


def _colour(name, i):
    return METHOD_COLOURS.get(name, _OTHER_COLOURS[i % len(_OTHER_COLOURS)])


def _decimate(t, y, max_points=MAX_POINTS):
    """At most ~max_points points: the min and max of y in each bin (NaN bins stay NaN)."""
    n = len(t)
    if n <= max_points:
        return t, y
    k = int(np.ceil(2 * n / max_points))
    m = n // k * k
    tb = t[:m].reshape(-1, k)
    yb = y[:m].reshape(-1, k)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN bins
        lo = np.nanmin(yb, axis=1)
        hi = np.nanmax(yb, axis=1)
    tt = np.repeat(tb.mean(axis=1), 2)
    yy = np.column_stack([lo, hi]).ravel()
    if m < n:
        tt = np.concatenate([tt, t[m:]])
        yy = np.concatenate([yy, y[m:]])
    return tt, yy


def _result_columns(result):
    if result is None:
        return None
    cols = result.columns() if hasattr(result, "columns") else result
    if cols is None or len(np.asarray(cols.get("time_s", []))) == 0:
        return None
    return cols


def angle_errors(truth_cols, result, angle: str):
    """(time, error) of one result for one angle (deg), on the result's rows that have a truth
    row at the same time; the error is NaN where the result has no estimate or where the angle
    is not scored (azimuth below 5° true inclination, gravity toolface below 3°)."""
    cols = _result_columns(result)
    if cols is None:
        return np.zeros(0), np.zeros(0)
    r_t = np.asarray(cols["time_s"], float)
    t = np.asarray(truth_cols["time_s"], float)
    if len(t) == 0:
        return np.zeros(0), np.zeros(0)
    j = np.clip(np.searchsorted(t, r_t - 1e-6), 0, len(t) - 1)
    ok = np.abs(t[j] - r_t) <= 1e-6
    est = np.asarray(cols[f"{angle}_deg"], float)[ok]
    j = j[ok]
    tru = np.asarray(truth_cols[f"{angle}_deg"], float)[j]
    err = est - tru if angle == "inc" else angle_diff_deg(est, tru)
    lim = MIN_INC_FOR.get(angle)
    if lim is not None:
        err = np.where(np.asarray(truth_cols["inc_deg"], float)[j] >= lim, err, np.nan)
    return r_t[ok], err


def _shade_moving(ax, truth_cols):
    """Light grey spans where the true inclination/azimuth is changing (steady_s == 0)."""
    if "steady_s" not in truth_cols:
        return False
    t = np.asarray(truth_cols["time_s"], float)
    moving = np.asarray(truth_cols["steady_s"], float) <= 0.0
    if not moving.any() or len(t) < 2:
        return False
    edges = np.flatnonzero(np.diff(np.concatenate([[0], moving.astype(np.int8), [0]])))
    for a, b in zip(edges[::2], edges[1::2]):
        ax.axvspan(t[a], t[min(b, len(t) - 1)], color="0.9", lw=0, zorder=0)
    return True


def _set_error_scale(ax, scale, linthresh, clip_deg):
    if scale == "symlog":
        ax.set_yscale("symlog", linthresh=linthresh, linscale=1.0)
        ax.set_ylim(-200, 200)
        ticks = [t for t in (-100, -10, -1, 0, 1, 10, 100) if abs(t) >= linthresh or t == 0]
        ax.set_yticks(ticks)
        ax.set_yticklabels([f"{t:g}" for t in ticks])
    elif scale == "clip":
        ax.set_ylim(-clip_deg, clip_deg)
    elif scale != "linear":
        raise ValueError(f"scale must be 'symlog', 'clip' or 'linear', not {scale!r}")


def plot_error_vs_time(truth_cols, results, path, angles=("inc", "azi", "gtf"), title="",
                       conditions="", scale="symlog", linthresh=1.0, clip_deg=20.0,
                       size=(10.0, 7.0), dpi=100):
    """Error of each method against time, one panel per angle.

    truth_cols: the truth's columns (``Truth.columns()``: time_s, inc_deg, azi_deg, gtf_deg,
    mtf_deg, optionally steady_s, whose zero rows, the moves between holds, are shaded).
    results: ``{name: SurveyResult or its columns() dict}``; a method with no rows (or None)
    gets a legend entry marked "no estimate". scale: "symlog" (default; linear within
    ±linthresh degrees, logarithmic beyond, so the direct method's tens of degrees and a fused
    method's tenths share one axis), "clip" (linear, y limited to ±clip_deg, points beyond
    drawn at the edge) or "linear". Returns the path of the PNG.
    """
    angles = tuple(angles)
    fig, axes = _figure(len(angles), 1, size, dpi)
    handles = {}
    for r, angle in enumerate(angles):
        ax = axes[r, 0]
        moving = _shade_moving(ax, truth_cols)
        for i, (name, res) in enumerate(results.items()):
            t, e = angle_errors(truth_cols, res, angle)
            label = name if len(t) and np.isfinite(e).any() else f"{name} (no estimate)"
            if scale == "clip":
                e = np.clip(e, -clip_deg, clip_deg)
            tt, ee = _decimate(t, e)
            back = name == "direct"  # the noisy baseline: faint and behind the fused methods
            (h,) = ax.plot(tt, ee, lw=0.5 if back else 0.9, color=_colour(name, i), label=label,
                           alpha=0.35 if back else 0.95, zorder=1 if back else 2 + i)
            handles.setdefault(name, h)
        ax.axhline(0.0, color="k", lw=0.5)
        _set_error_scale(ax, scale, linthresh, clip_deg)
        lim = MIN_INC_FOR.get(angle)
        where = f" (true inc ≥ {lim:g}°)" if lim is not None else ""
        ax.set_ylabel(f"{ANGLE_LABELS.get(angle, angle)}\nerror (deg)")
        ax.set_title(f"{ANGLE_LABELS.get(angle, angle).capitalize()} error{where}", fontsize=10, loc="left")
        ax.grid(True, which="major", lw=0.3, alpha=0.6)
    axes[-1, 0].set_xlabel("time (s)")
    if handles:
        lab = [h.get_label() for h in handles.values()]
        if moving:
            from matplotlib.patches import Patch

            handles["_moving"] = Patch(color="0.9", label="attitude changing")
            lab.append("attitude changing")
        fig.legend(list(handles.values()), lab, loc="outside lower center", fontsize=8,
                   ncol=min(6, len(lab)))
    _titles(fig, title or "Error against time", conditions)
    return _save(fig, path)


def plot_toolface_error(truth_cols, dynamic, direct, path, title="", conditions="",
                        dynamic_label="dynamic (fused)", direct_label="direct calculation",
                        band_deg=10.0, scale="linear", linthresh=1.0, size=(10.0, 4.5), dpi=100):
    """The seed's fig. 7: gravity-toolface error of the dynamic method and of the direct method
    against time (where the true inclination is >= 3°).

    dynamic, direct: SurveyResult (or columns dicts; None or empty = no estimate). band_deg:
    dashed lines at ±band_deg (the seed's claim: dynamic toolface error < 10°; None for none).
    scale: "linear" (as the seed draws it, y within ±180) or "symlog". The legend gives each
    method's RMS and max |error|. Returns the path.
    """
    fig, axes = _figure(1, 1, size, dpi)
    ax = axes[0, 0]
    moving = _shade_moving(ax, truth_cols)
    for res, label, colour, lw, z, alpha in ((direct, direct_label, METHOD_COLOURS["direct"], 0.5, 2, 0.5),
                                             (dynamic, dynamic_label, "tab:red", 1.0, 3, 1.0)):
        t, e = angle_errors(truth_cols, res, "gtf")
        fin = np.isfinite(e)
        if fin.any():
            label = f"{label}: RMS {np.sqrt(np.mean(e[fin] ** 2)):.2f}°, max {np.max(np.abs(e[fin])):.1f}°"
        else:
            label = f"{label} (no estimate)"
        tt, ee = _decimate(t, e)
        ax.plot(tt, ee, lw=lw, color=colour, label=label, zorder=z, alpha=alpha)
    if band_deg:
        for s in (-1, 1):
            ax.axhline(s * band_deg, color="k", lw=0.8, ls="--", label=f"±{band_deg:g}°" if s > 0 else None)
    ax.axhline(0.0, color="k", lw=0.4)
    if scale == "linear":
        ax.set_ylim(-185, 185)
        ax.set_yticks(np.arange(-180, 181, 45))
    else:
        _set_error_scale(ax, scale, linthresh, 180.0)
    if moving:
        ax.axvspan(np.nan, np.nan, color="0.9", label="attitude changing")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("gravity toolface error (deg)")
    ax.grid(True, lw=0.3, alpha=0.6)
    ax.legend(loc="upper right", fontsize=8, framealpha=0.85)
    _titles(fig, title or "Gravity toolface error: dynamic against direct calculation", conditions)
    return _save(fig, path)


def _col(stations, key, n):
    v = stations.get(key)
    if v is None:
        return np.full(n, np.nan)
    v = np.asarray(v, float).ravel()
    if len(v) != n:
        raise ValueError(f"stations[{key!r}] has {len(v)} values, md_m has {n}")
    return v


def _unwrap_pair(static, dynamic, diff):
    """Azimuths of a well crossing north drawn continuously: the static series unwrapped, the
    dynamic one placed at static + wrapped difference (its own value where static is NaN)."""
    fin = np.isfinite(static)
    if fin.sum() < 2:
        return static, dynamic, False
    un = static.copy()
    un[fin] = np.degrees(np.unwrap(np.radians(static[fin])))
    if np.allclose(un[fin], static[fin]):
        return static, dynamic, False
    dy = np.where(np.isfinite(diff), un + diff, dynamic)
    return un, dy, True


def plot_dynamic_vs_static(stations, path, title="", conditions="", size=(11.0, 9.0), dpi=100,
                           dynamic_label="dynamic", static_label="static survey"):
    """The seed's figs. 8-10 in one figure: per survey station, the dynamic value against the
    static one versus measured depth (left) and their difference (right), for inclination,
    azimuth and gravity toolface.

    stations: a mapping of equal-length arrays md_m, static_inc_deg, dynamic_inc_deg,
    static_azi_deg, dynamic_azi_deg, static_gtf_deg, dynamic_gtf_deg (a missing key or NaN
    = no value at that station). Differences are dynamic − static, azimuth and toolface
    wrapped; each difference panel's title gives mean |difference| and max. Returns the path.
    """
    md = np.asarray(stations.get("md_m", []), float).ravel()
    n = len(md)
    order = np.argsort(md, kind="stable")
    md = md[order]
    fig, axes = _figure(3, 2, size, dpi, sharex=True)
    for r, angle in enumerate(("inc", "azi", "gtf")):
        st = _col(stations, f"static_{angle}_deg", n)[order]
        dy = _col(stations, f"dynamic_{angle}_deg", n)[order]
        d = dy - st if angle == "inc" else angle_diff_deg(dy, st)
        name = ANGLE_LABELS[angle]
        unwrapped = False
        if angle == "azi":
            st, dy, unwrapped = _unwrap_pair(st, dy, d)
        ax, axd = axes[r, 0], axes[r, 1]
        ax.plot(md, st, "o", ms=5, mfc="none", mec="k", label=static_label)
        ax.plot(md, dy, "x", ms=5, color="tab:red", label=dynamic_label)
        ax.set_ylabel(f"{name} (deg{', unwrapped' if unwrapped else ''})")
        ax.set_title(name.capitalize(), fontsize=10, loc="left")
        ax.grid(True, lw=0.3, alpha=0.6)
        fin = np.isfinite(d)
        axd.axhline(0.0, color="k", lw=0.5)
        axd.plot(md, d, "o-", ms=3.5, lw=0.6, color="tab:red")
        if fin.any():
            stats = f"mean |Δ| {np.mean(np.abs(d[fin])):.2f}°, max |Δ| {np.max(np.abs(d[fin])):.2f}°, {fin.sum()} stations"
        else:
            stats = "no station with both values"
        axd.set_title("dynamic − static", fontsize=10, loc="left")
        axd.text(0.99, 0.97, stats, transform=axd.transAxes, ha="right", va="top", fontsize=8,
                 bbox=dict(boxstyle="round", fc="white", ec="0.7", alpha=0.85))
        axd.set_ylabel(f"Δ {name} (deg)")
        axd.grid(True, lw=0.3, alpha=0.6)
        if r == 0:
            ax.legend(loc="best", fontsize=8)
    for ax in axes[-1]:
        ax.set_xlabel("measured depth (m)")
    _titles(fig, title or "Dynamic against static surveys", conditions)
    return _save(fig, path)


def _records(table) -> list:
    if hasattr(table, "to_dict"):  # pandas DataFrame
        return list(table.to_dict("records"))
    if isinstance(table, Mapping):
        keys = list(table)
        n = len(table[keys[0]]) if keys else 0
        return [{k: table[k][i] for k in keys} for i in range(n)]
    return [dict(r) for r in table]


def _num(v):
    try:
        return float(v)
    except (TypeError, ValueError):
        return float("nan")


def plot_sweep(table, path, angles=("inc", "azi", "gtf"), ratio=True, title="", conditions="",
               size=None, dpi=100):
    """RMS error against vibration σ, one line per method, one column per sample rate.

    table: rows (a list of dicts, a dict of columns or a pandas DataFrame) with method,
    sigma_g, rate_hz and, per angle, ``<angle>_rms`` (deg); optional ``inc_bound``/``azi_bound``
    (the Cramér-Rao 1σ, drawn as a dashed black line) and ``inc_ratio``/``azi_ratio`` (RMS
    over the last second of each hold ÷ bound, mean over holds). One row of panels per angle
    (log-log axes), plus, when ratio is true and the table has them, a last row with the mean
    of inc_ratio and azi_ratio (1 = at the physical limit). size: inches, default 3.2 per
    column by 2.6 per row. Returns the path.
    """
    rows = _records(table)
    rates = sorted({_num(r.get("rate_hz")) for r in rows if np.isfinite(_num(r.get("rate_hz")))}) or [float("nan")]
    methods = list(dict.fromkeys(str(r.get("method")) for r in rows))
    sigmas = sorted({x for x in (_num(r.get("sigma_g")) for r in rows) if np.isfinite(x) and x > 0})
    has_ratio = ratio and any(np.isfinite(_num(r.get("inc_ratio"))) or np.isfinite(_num(r.get("azi_ratio")))
                              for r in rows)
    panels = list(angles) + (["ratio"] if has_ratio else [])
    ncols = len(rates)
    if size is None:
        size = (max(6.0, 3.2 * ncols + 1.5), 2.6 * len(panels) + 1.0)
    fig, axes = _figure(len(panels), ncols, size, dpi, sharex=True, sharey="row")
    lines = {}

    def series(rate, method, key):
        pts = [(_num(r.get("sigma_g")), _num(r.get(key))) for r in rows
               if str(r.get("method")) == method and (_num(r.get("rate_hz")) == rate or not np.isfinite(rate))]
        pts = sorted(p for p in pts if np.isfinite(p[0]) and np.isfinite(p[1]) and p[0] > 0 and p[1] > 0)
        return np.array(pts).reshape(-1, 2)

    def mean_ratio(r):
        v = [_num(r.get(k)) for k in ("inc_ratio", "azi_ratio")]
        v = [x for x in v if np.isfinite(x)]
        return float(np.mean(v)) if v else float("nan")

    for r in rows:
        r["_ratio"] = mean_ratio(r)
    for c, rate in enumerate(rates):
        for p, panel in enumerate(panels):
            ax = axes[p, c]
            key = "_ratio" if panel == "ratio" else f"{panel}_rms"
            for i, m in enumerate(methods):
                s = series(rate, m, key)
                if len(s):
                    mk, ls = METHOD_MARKERS.get(m, ("o", "-"))
                    (h,) = ax.plot(s[:, 0], s[:, 1], marker=mk, ls=ls, ms=4.5 if mk == "s" else 3.5,
                                   mfc="none" if mk == "s" else None, lw=1.2, color=_colour(m, i), label=m)
                    lines.setdefault(m, h)
            if panel in ("inc", "azi"):
                b = series(rate, methods[0], f"{panel}_bound") if methods else np.zeros((0, 2))
                if len(b):
                    (h,) = ax.plot(b[:, 0], b[:, 1], "k--", lw=1.0, label="Cramér-Rao bound")
                    lines.setdefault("_bound", h)
            if panel == "ratio":
                ax.axhline(1.0, color="k", lw=0.8, ls="--")
            ax.set_xscale("log")
            ax.set_yscale("log")
            if sigmas:
                ax.xaxis.set_major_locator(FixedLocator(sigmas))
                ax.xaxis.set_major_formatter(FixedFormatter([f"{x:g}" for x in sigmas]))
                ax.xaxis.set_minor_formatter(NullFormatter())
            ax.grid(True, which="both", lw=0.3, alpha=0.5)
            if p == 0:
                ax.set_title(f"{rate:g} Hz" if np.isfinite(rate) else "", fontsize=10)
            if c == 0:
                ax.set_ylabel("RMS at hold end ÷ bound\n(mean of inc, azi)" if panel == "ratio"
                              else f"{ANGLE_LABELS.get(panel, panel)}\nRMS error (deg)")
            if p == len(panels) - 1:
                ax.set_xlabel("vibration σ (g per axis)")
    for r in rows:
        r.pop("_ratio", None)
    if lines:
        fig.legend(list(lines.values()), [h.get_label() for h in lines.values()], loc="outside lower center",
                   ncol=min(7, len(lines)), fontsize=8)
    _titles(fig, title or "Accuracy against vibration and sample rate", conditions)
    return _save(fig, path)

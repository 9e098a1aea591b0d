"""``nearbit report RESULT.csv -o report.html``: one self-contained HTML file a client can
open with no network: the angles against time and depth with their 1σ bands, the status
timeline, the QC table (with the sensor stream), plan and section views of the trajectory
with the position uncertainty's ellipses (:mod:`nearbit.survey.uncertainty`, stations every
10 m, relative to the first), and the run's reference field, method and settings
(RESULT.json).

The plots are plotly's (interactive: zoom, hover; its script is embedded once, about 4.6 MB,
so the file opens offline). Long runs are thinned for the angle plots to at most
:data:`MAX_POINTS` points a trace (every k-th row); the status timeline is built from every
row, so no flagged row is hidden by the thinning.
"""
from __future__ import annotations

import html
import json
from pathlib import Path

import numpy as np

#: points per trace of the angle plots at most (every k-th row beyond)
MAX_POINTS = 5000
#: the status words shown on the timeline, in order (others follow as they appear)
STATUS_ORDER = ("ok", "warm_up", "mag_disturbed", "outlier", "nan_reading", "saturated", "time_gap", "rest",
                "no_heading", "near_vertical", "along_field", "predicted")
#: the angle plots: (title, column, σ column)
ANGLES = (("inclination (°)", "inc", "inc_sigma_deg"), ("azimuth (°)", "azi", "azi_sigma_deg"),
          ("gravity toolface (°)", "gtf", "gtf_sigma_deg"), ("magnetic toolface (°)", "mtf", "mtf_sigma_deg"))


def _stride(n: int) -> int:
    return max(1, int(np.ceil(n / MAX_POINTS)))


def status_segments(time, status) -> dict:
    """word -> list of (t_start, t_end) where the rows' status carries that word (every row;
    a segment ends half a sample past its last row)."""
    t = np.asarray(time, float)
    words = [str(s).split("+") for s in status]
    half = 0.5 * float(np.median(np.diff(t))) if len(t) > 1 else 0.5
    out = {}
    for w in dict.fromkeys(x for ws in words for x in ws):
        has = np.array([w in ws for ws in words])
        edges = np.flatnonzero(np.diff(np.concatenate([[0], has.astype(int), [0]])))
        out[w] = [(float(t[a]) - half, float(t[b - 1]) + half) for a, b in zip(edges[::2], edges[1::2])]
    return dict(sorted(out.items(), key=lambda kv: (STATUS_ORDER.index(kv[0]) if kv[0] in STATUS_ORDER else 99,
                                                     kv[0])))


def _angle_figure(res, x, xlabel, title):
    import plotly.graph_objects as go
    from plotly.subplots import make_subplots

    fig = make_subplots(rows=4, cols=1, shared_xaxes=True, vertical_spacing=0.04,
                        subplot_titles=[a[0] for a in ANGLES])
    k = _stride(len(x))
    xs = np.asarray(x, float)[::k]
    for row, (_, col, scol) in enumerate(ANGLES, start=1):
        y = np.asarray(getattr(res, col), float)[::k]
        sig = res.extra.get(scol)
        if sig is not None:
            s = np.asarray(sig, float)[::k]
            fig.add_trace(go.Scatter(x=xs, y=y + s, mode="lines", line=dict(width=0), showlegend=False,
                                     hoverinfo="skip", name=f"{col} + 1σ"), row=row, col=1)
            fig.add_trace(go.Scatter(x=xs, y=y - s, mode="lines", line=dict(width=0), fill="tonexty",
                                     fillcolor="rgba(31,119,180,0.25)", showlegend=row == 1, name="±1σ",
                                     hoverinfo="skip"), row=row, col=1)
        # toolfaces as dots: a line would jump across the dial at every pass through 0°/360°
        tf = col in ("gtf", "mtf")
        fig.add_trace(go.Scatter(x=xs, y=y, mode="markers" if tf else "lines", marker=dict(size=2, color="#1f77b4"),
                                 line=dict(width=1.2, color="#1f77b4"), name=col, showlegend=False), row=row, col=1)
    fig.update_xaxes(title_text=xlabel, row=4, col=1)
    fig.update_layout(height=900, title=title + (f" (every {k}th row)" if k > 1 else ""), margin=dict(t=60, b=40))
    return fig


def _status_figure(res):
    import plotly.graph_objects as go

    segs = status_segments(res.time, res.status)
    fig = go.Figure()
    colours = {"ok": "#2ca02c", "warm_up": "#7f7f7f", "mag_disturbed": "#d62728", "outlier": "#ff7f0e",
               "nan_reading": "#8c564b", "saturated": "#e377c2", "time_gap": "#bcbd22", "rest": "#17becf"}
    for w, spans in segs.items():
        xs, ys = [], []
        for a, b in spans:
            xs += [a, b, None]
            ys += [w, w, None]
        fig.add_trace(go.Scatter(x=xs, y=ys, mode="lines", line=dict(width=14, color=colours.get(w, "#9467bd")),
                                 name=w, hovertemplate=f"{w}<br>%{{x:.2f}} s<extra></extra>"))
    fig.update_layout(height=120 + 40 * len(segs), title="status timeline (every row)",
                      xaxis_title="time (s)", showlegend=False, margin=dict(t=50, b=40))
    fig.update_yaxes(categoryorder="array", categoryarray=list(segs)[::-1])
    return fig


#: at most this many uncertainty ellipses a view (every k-th station beyond, and the last)
MAX_ELLIPSES = 40


def ellipse_points(center, cov2, k: float, n: int = 48):
    """Points (n+1, 2) of the k-σ ellipse of the 2×2 covariance ``cov2`` about ``center``."""
    w, v = np.linalg.eigh(np.asarray(cov2, float))
    a = np.linspace(0.0, 2.0 * np.pi, n + 1)
    unit = np.stack([np.cos(a), np.sin(a)], axis=-1)
    return np.asarray(center, float) + k * (unit * np.sqrt(np.clip(w, 0.0, None))) @ v.T


def _ellipse_trace(go, centers, covs, k, name):
    step = max(1, int(np.ceil(len(centers) / MAX_ELLIPSES)))
    idx = sorted(set(range(0, len(centers), step)) | {len(centers) - 1})
    xs, ys = [], []
    for i in idx:
        p = ellipse_points(centers[i], covs[i], k)
        xs += list(p[:, 0]) + [None]
        ys += list(p[:, 1]) + [None]
    return go.Scatter(x=xs, y=ys, mode="lines", line=dict(width=1, color="rgba(214,39,40,0.7)"), name=name,
                      hoverinfo="skip")


def _trajectory_figures(result_path, meta=None, error_model="iscwsa-mwd+dynamic", sigma=2.0):
    """Plan and section views from stations along the result's depth, with the ``sigma``
    uncertainty ellipses of ``error_model`` where the reference field is known (RESULT.json);
    returns ((plan, section, stations, uncertainty summary or reason), None) or (None, reason)."""
    import plotly.graph_objects as go

    from ..streams.io import StreamError
    from ..streams.stream import ReferenceField
    from .formats import read_stations
    from .trajectory import TieIn, minimum_curvature
    from .uncertainty import survey_uncertainty

    try:
        st = read_stations(result_path, md_step=10.0).sorted_checked()
        if len(st) < 2:
            return None, "fewer than two survey stations (10 m apart) with inclination and azimuth"
        traj = minimum_curvature(st.md, st.inc, st.azi)
        # the section along the closure at the last station, as a report's section view is drawn
        traj = minimum_curvature(st.md, st.inc, st.azi, TieIn(), float(traj.closure_azimuth[-1]))
    except (StreamError, ValueError) as exc:
        return None, f"no trajectory: {exc}"
    unc, why, fallback = None, "no RESULT.json beside the result: the reference field is unknown, so no uncertainty", ""
    if meta is not None and "reference" in meta:
        model = error_model
        if "dynamic" in model and st.get("inc_sigma_deg") is None:
            model, fallback = "iscwsa-mwd", "; the result has no per-row σ, so the static model alone"
        try:
            unc = survey_uncertainty(model, traj.md, traj.inc, traj.azi, traj.tvd, ReferenceField(**meta["reference"]),
                                     extra=st.extra)
            why = None
        except (ValueError, TypeError) as exc:
            unc, why = None, f"no uncertainty: {exc}"
    label = f"{sigma:g}σ ellipses, {unc.model}" if unc is not None else ""
    plan = go.Figure(go.Scatter(x=traj.east, y=traj.north, mode="lines+markers", marker=dict(size=4),
                                text=[f"MD {m:.1f} m" for m in traj.md], hovertemplate="%{text}<br>E %{x:.2f} m, "
                                "N %{y:.2f} m<extra></extra>", name="plan"))
    phi = traj.section_azimuth
    section = go.Figure(go.Scatter(x=traj.vertical_section, y=traj.tvd, mode="lines+markers", marker=dict(size=4),
                                   text=[f"MD {m:.1f} m" for m in traj.md],
                                   hovertemplate="%{text}<br>VS %{x:.2f} m, TVD %{y:.2f} m<extra></extra>",
                                   name="section"))
    summary = why
    if unc is not None:
        c = unc.cov
        plan.add_trace(_ellipse_trace(go, np.stack([traj.east, traj.north], -1), c[:, [1, 0]][:, :, [1, 0]],
                                      sigma, label))
        u = np.array([np.cos(phi), np.sin(phi), 0.0])
        uu = np.einsum("i,nij,j->n", u, c, u)
        uv = np.einsum("i,ni->n", u, c[:, :, 2])
        sec = np.stack([np.stack([uu, uv], -1), np.stack([uv, c[:, 2, 2]], -1)], -2)
        section.add_trace(_ellipse_trace(go, np.stack([traj.vertical_section, traj.tvd], -1), sec, sigma, label))
        hs, lat, _ = unc.borehole_sigmas()
        summary = (f"{unc.model}, at {traj.md[-1]:.1f} m: high side {sigma * hs[-1]:.2f} m, lateral "
                   f"{sigma * lat[-1]:.2f} m, vertical {sigma * np.sqrt(c[-1, 2, 2]):.2f} m at {sigma:g}σ "
                   f"(relative to the first station, the tie-on{fallback})")
    plan.update_layout(title="plan view" + (f" ({label})" if label else ""), xaxis_title="east (m)",
                       yaxis_title="north (m)", height=520, yaxis=dict(scaleanchor="x", scaleratio=1))
    section.update_layout(title=f"section view (azimuth {np.degrees(phi):.1f}°)" + (f" ({label})" if label else ""),
                          xaxis_title="vertical section (m)", yaxis_title="TVD (m)", height=520,
                          yaxis=dict(autorange="reversed"))
    return (plan, section, len(st), summary, unc), None


def _qc_html(sensors, reference) -> str:
    from ..streams.io import read_stream
    from .qc import find_static_stops, qc_stops, qc_stream

    stream, _ = read_stream(sensors, reference=reference)
    parts = []
    stops = find_static_stops(stream)
    if stops:
        parts.append(_table_html("static stops", qc_stops(stops, reference)))
    rep = qc_stream(stream, reference)
    parts.append(_table_html(f"the dynamic stream, {len(rep)} windows of 10 s", rep, limit=200))
    return "\n".join(parts)


def _table_html(title, rep, limit=None) -> str:
    n = len(rep)
    rows = range(n) if limit is None else range(min(n, limit))
    head = ("", "MD (m)", "Gtotal (m/s²)", "Btotal (µT)", "dip (°)", "ΔG (mg)", "ΔB (nT)", "Δdip (°)", "")
    out = [f"<h3>QC: {html.escape(title)}: {n - rep.n_failed} of {n} pass</h3>", "<table class='qc'><tr>" +
           "".join(f"<th>{h}</th>" for h in head) + "</tr>"]
    for i in rows:
        ok = bool(rep.passed[i])
        cells = (rep.label[i], f"{rep.md[i]:.1f}" if np.isfinite(rep.md[i]) else "", f"{rep.gtotal[i]:.4f}",
                 f"{rep.btotal[i]:.3f}", f"{rep.dip[i]:.3f}", f"{rep.d_gravity_mg[i]:+.2f}",
                 f"{rep.d_field_nt[i]:+.0f}", f"{rep.d_dip_deg[i]:+.3f}", str(rep.reason[i]))
        out.append(f"<tr class='{'pass' if ok else 'fail'}'>" + "".join(f"<td>{html.escape(c)}</td>" for c in cells)
                   + "</tr>")
    out.append("</table>")
    if limit is not None and n > limit:
        out.append(f"<p>(the first {limit} windows of {n}; failed: {rep.n_failed})</p>")
    return "\n".join(out)


def _meta_html(meta: dict | None, result_path) -> str:
    if not meta:
        return f"<p>No RESULT.json beside {html.escape(str(result_path))}: reference, method and settings unknown.</p>"
    ref = meta.get("reference", {})
    rows = [("input", meta.get("input")), ("method", meta.get("method")), ("rows", meta.get("rows")),
            ("total field F", f"{ref.get('total_ut')} µT"), ("dip", f"{ref.get('dip_deg')}°"),
            ("declination", f"{ref.get('declination_deg')}°"), ("gravity", f"{ref.get('gravity')} m/s²"),
            ("dip σ", f"{ref['dip_sigma_deg']}°" if "dip_sigma_deg" in ref else "the method's"),
            ("site", json.dumps(meta.get("site"))), ("accelerometer offset", f"{meta.get('accel_offset_m')} m"),
            ("settings changed", json.dumps(meta.get("settings_changed", {}))),
            ("status counts", ", ".join(f"{k}: {v}" for k, v in meta.get("status_counts", {}).items()))]
    return "<table class='meta'>" + "".join(f"<tr><th>{html.escape(k)}</th><td>{html.escape(str(v))}</td></tr>"
                                            for k, v in rows) + "</table>"


def write_report(result_path, output, sensors=None, title=None, error_model="iscwsa-mwd+dynamic",
                 sigma=2.0) -> dict:
    """Write the HTML report of ``result_path`` (with the QC of ``sensors`` if given) to
    ``output``; the trajectory views carry the ``sigma`` ellipses of ``error_model``. Returns
    what it holds (for the caller's line and the tests)."""
    from ..streams.io import atomic_path
    from ..streams.results import read_result
    from ..streams.stream import ReferenceField

    res = read_result(result_path)
    js = Path(result_path).with_suffix(".json")
    meta = json.loads(js.read_text()) if js.is_file() else None
    figs = [("angles against time", _angle_figure(res, res.time, "time (s)", "angles against time"))]
    md = None if res.md is None else np.asarray(res.md, float)
    if md is not None and np.isfinite(md).sum() > 1:
        figs.append(("angles against depth", _angle_figure(res, md, "measured depth (m)", "angles against depth")))
    figs.append(("status", _status_figure(res)))
    traj, why = _trajectory_figures(result_path, meta, error_model, sigma)
    if traj is not None:
        figs += [("plan", traj[0]), ("section", traj[1])]
    qc = "<p>No sensor stream given (<code>--sensors</code>): no QC table.</p>"
    if sensors is not None:
        if meta is None:
            qc = "<p>No RESULT.json: the reference for the QC is unknown.</p>"
        else:
            ref = ReferenceField(**meta["reference"])
            qc = _qc_html(sensors, ref)
    parts = []
    for i, (name, fig) in enumerate(figs):
        parts.append(f"<section id='{name.replace(' ', '-')}'>" +
                     fig.to_html(include_plotlyjs=(i == 0), full_html=False, div_id=f"fig-{i}") + "</section>")
    by_name = {name: part for (name, _), part in zip(figs, parts)}
    body = ["<h2>Reference field, method and settings</h2>", _meta_html(meta, result_path)]
    for name in ("angles against time", "angles against depth"):
        if name in by_name:
            body += [f"<h2>{name.capitalize()}</h2>", by_name[name]]
    body += ["<h2>Status</h2>", by_name["status"], "<h2>QC against the reference</h2>", qc, "<h2>Trajectory</h2>"]
    if traj is not None:
        body += [f"<p id='uncertainty'>{html.escape(traj[3])}</p>", by_name["plan"], by_name["section"]]
    else:
        body += [f"<p class='note'>{html.escape(why)}</p>"]
    body = "\n".join(body)
    title = title or f"nearbit survey report: {Path(result_path).name}"
    counts = "" if meta is None else ", ".join(f"{k} {v}" for k, v in meta.get("status_counts", {}).items())
    doc = f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{html.escape(title)}</title>
<style>
body {{ font-family: sans-serif; margin: 1.5em; max-width: 1200px; }}
table {{ border-collapse: collapse; margin: 0.5em 0 1.5em; font-size: 0.9em; }}
th, td {{ border: 1px solid #ccc; padding: 2px 8px; text-align: right; }}
table.meta th {{ text-align: left; background: #f4f4f4; }} table.meta td {{ text-align: left; }}
tr.fail td {{ background: #fde0e0; }} tr.pass td {{ background: #e8f5e8; }}
.note {{ color: #555; }}
</style></head><body>
<h1>{html.escape(title)}</h1>
<p>{len(res)} rows, {float(res.time[0]):.2f}-{float(res.time[-1]):.2f} s. {html.escape(counts)}</p>
{body}
<p class="note">Written by nearbit. Plots: plotly (interactive; its script is embedded, the file needs no
network).</p>
</body></html>
"""
    with atomic_path(Path(output)) as tmp:
        tmp.write_text(doc, encoding="utf-8")
    return {"rows": len(res), "figures": [n for n, _ in figs], "stations": traj[2] if traj else 0,
            "qc": sensors is not None and meta is not None, "bytes": len(doc.encode()),
            "uncertainty": None if traj is None or traj[4] is None else traj[4].model}

"""Dynamic against static surveys at the survey stops: the seed's field test E3 (figs. 8-10).

In the field the static survey (drilling stopped, no rotation, no vibration, no interference
from the moving string) is taken as the truth, and the dynamic measurement taken while
drilling is compared with it. Here, per stop:

* static: the classic formulas on the readings averaged over the stop, once the string has
  come to rest (``settle_s`` after the stop begins), as an MWD static survey is computed;
* dynamic inclination and azimuth: the method's estimate at the last sample before the stop,
  i.e. while still drilling;
* dynamic toolface: the method's gravity toolface at the first sample the string is at rest,
  i.e. what it had tracked through the rotation, against the static toolface.
"""
from __future__ import annotations

import numpy as np

from ..conventions.formulas import angle_diff_deg, survey_angles
from ..streams.stream import ReferenceField, SensorStream


def stop_intervals(static: np.ndarray) -> list:
    """(start, stop) index pairs of runs of True in a static mask (stop exclusive)."""
    s = np.asarray(static, bool).astype(np.int8)
    edges = np.diff(np.concatenate([[0], s, [0]]))
    return list(zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)))


def static_survey(stream: SensorStream, i0: int, i1: int, reference: ReferenceField) -> dict:
    """Classic angles (degrees) of the readings averaged over rows [i0, i1)."""
    g = np.nanmean(stream.acc[i0:i1], axis=0)
    b = np.nanmean(stream.mag[i0:i1], axis=0)
    a = survey_angles(g, b)
    return {
        "inc": float(np.degrees(a["inc"])),
        "azi": float(np.mod(np.degrees(a["azi_mag"]) + reference.declination_deg, 360.0)),
        "gtf": float(np.degrees(a["gtf"])),
        "mtf": float(np.degrees(a["mtf"])),
    }


def dynamic_vs_static(result, stream: SensorStream, static_mask, rpm, md, reference: ReferenceField,
                      settle_s: float = 5.0) -> dict:
    """Per survey stop: md_m, static_*_deg, dynamic_*_deg, diff_*_deg for inc, azi, gtf.

    result: a SurveyResult on the stream's rows; static_mask, rpm, md: per-row arrays (from
    the truth or the operator's log) marking the stops, the string speed and the depth.
    """
    rows = {k: [] for k in ("md_m", "static_inc_deg", "dynamic_inc_deg", "static_azi_deg", "dynamic_azi_deg",
                            "static_gtf_deg", "dynamic_gtf_deg")}
    t = stream.time
    for i0, i1 in stop_intervals(static_mask):
        if i0 == 0:
            continue  # no drilling before it to compare
        j0 = int(np.searchsorted(t, t[i0] + settle_s))
        if j0 >= i1 - 2:
            continue
        st = static_survey(stream, j0, i1, reference)
        before = i0 - 1
        rest = i0 + int(np.argmax(np.asarray(rpm[i0:i1]) < 0.5))
        rows["md_m"].append(float(md[i0]))
        rows["static_inc_deg"].append(st["inc"])
        rows["dynamic_inc_deg"].append(float(result.inc[before]))
        rows["static_azi_deg"].append(st["azi"])
        rows["dynamic_azi_deg"].append(float(result.azi[before]))
        rows["static_gtf_deg"].append(st["gtf"])
        rows["dynamic_gtf_deg"].append(float(result.gtf[rest]))
    out = {k: np.asarray(v, float) for k, v in rows.items()}
    for a in ("inc", "azi", "gtf"):
        d = out[f"dynamic_{a}_deg"] - out[f"static_{a}_deg"]
        out[f"diff_{a}_deg"] = d if a == "inc" else angle_diff_deg(out[f"dynamic_{a}_deg"], out[f"static_{a}_deg"])
    return out


def summarise(stations: dict) -> dict:
    """Mean absolute difference, variance and maximum per angle (the paper's E3 figures)."""
    out = {}
    for a in ("inc", "azi", "gtf"):
        d = stations[f"diff_{a}_deg"]
        d = d[np.isfinite(d)]
        out[a] = {
            "n": int(d.size),
            "mean_abs": float(np.mean(np.abs(d))) if d.size else float("nan"),
            "variance": float(np.var(d)) if d.size else float("nan"),
            "max_abs": float(np.max(np.abs(d))) if d.size else float("nan"),
        }
    return out

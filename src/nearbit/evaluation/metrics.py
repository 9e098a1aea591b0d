"""Scoring a result against truth: the statistics of the seed's section 3.

Per angle: max, min and mean absolute error and the variance of the (signed, wrapped) error,
plus RMS, 95th percentile and how many rows were scored or had no estimate. Azimuth is scored
where the true inclination is >= 5°, gravity toolface where it is >= 3° (below that they are
not defined well enough to score); angles are wrapped before differencing.
"""
from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np

from ..conventions.formulas import angle_diff_deg
from ..streams.io import StreamError

ANGLES = ("inc", "azi", "gtf", "mtf")
MIN_INC_FOR = {"inc": None, "azi": 5.0, "gtf": 3.0, "mtf": None}
#: with no steady_s column in the truth, a row is "moving" where inc or azi changed by more
#: than this from the previous row (deg)
STEADY_STEP_TOL_DEG = 1e-6


@dataclass
class AngleStats:
    n_scored: int
    n_missing: int
    max: float
    min: float
    mean: float
    variance: float
    rms: float
    p95: float

    def as_dict(self):
        return dict(self.__dict__)


def _stats(err: np.ndarray, n_missing: int) -> AngleStats:
    if err.size == 0:
        nan = float("nan")
        return AngleStats(0, n_missing, nan, nan, nan, nan, nan, nan)
    a = np.abs(err)
    return AngleStats(
        n_scored=int(err.size), n_missing=int(n_missing), max=float(a.max()), min=float(a.min()),
        mean=float(a.mean()), variance=float(err.var()), rms=float(np.sqrt(np.mean(err**2))),
        p95=float(np.percentile(a, 95)),
    )


def steady_seconds(truth: dict) -> np.ndarray:
    """Seconds each row's true inclination/azimuth has been steady."""
    if "steady_s" in truth:
        return np.asarray(truth["steady_s"], float)
    t = truth["time_s"]
    d_inc = np.abs(np.diff(truth["inc_deg"], prepend=truth["inc_deg"][0]))
    d_azi = np.abs(angle_diff_deg(truth["azi_deg"], np.concatenate([[truth["azi_deg"][0]], truth["azi_deg"][:-1]])))
    moving = (d_inc > STEADY_STEP_TOL_DEG) | (d_azi > STEADY_STEP_TOL_DEG)
    last = np.maximum.accumulate(np.where(moving, t, -np.inf))
    return np.where(np.isfinite(last), t - last, t - t[0])


def align(result_time: np.ndarray, truth_time: np.ndarray, tol: float = 1e-6) -> np.ndarray:
    """Index into truth of each result row (times must match within tol)."""
    j = np.searchsorted(truth_time, result_time - tol)
    j = np.clip(j, 0, len(truth_time) - 1)
    ok = np.abs(truth_time[j] - result_time) <= tol
    if not ok.all():
        i = int(np.flatnonzero(~ok)[0])
        raise StreamError(f"result row {i + 1} at t = {result_time[i]:.9g} s has no truth row at that time")
    return j


def evaluate(result: dict, truth: dict, settle_s: float = 0.0, mask=None) -> dict:
    """Statistics per angle of result against truth (both dicts of arrays, degrees).

    settle_s: score only rows whose true attitude has been steady that long. mask: optional
    extra boolean selection over result rows.
    """
    j = align(np.asarray(result["time_s"], float), np.asarray(truth["time_s"], float))
    true_inc = np.asarray(truth["inc_deg"], float)[j]
    sel = np.ones(len(j), bool) if mask is None else np.asarray(mask, bool).copy()
    if settle_s > 0:
        sel &= steady_seconds(truth)[j] >= settle_s
    out = {}
    for a in ANGLES:
        est = np.asarray(result[f"{a}_deg"], float)
        tru = np.asarray(truth[f"{a}_deg"], float)[j]
        rows = sel.copy()
        if MIN_INC_FOR[a] is not None:
            rows &= true_inc >= MIN_INC_FOR[a]
        have = np.isfinite(est)
        err = angle_diff_deg(est[rows & have], tru[rows & have]) if a != "inc" else (est - tru)[rows & have]
        out[a] = _stats(err, int((rows & ~have).sum()))
    return out


def format_table(stats: dict, title: str = "") -> str:
    """Plain-text table of evaluate()'s output (degrees)."""
    lines = []
    if title:
        lines.append(title)
    lines.append(f"{'angle':<6}{'n':>9}{'missing':>9}{'max':>10}{'min':>10}{'mean':>10}{'variance':>11}{'rms':>10}{'p95':>10}")
    for a, s in stats.items():
        lines.append(
            f"{a:<6}{s.n_scored:>9d}{s.n_missing:>9d}{s.max:>10.3f}{s.min:>10.4f}{s.mean:>10.3f}"
            f"{s.variance:>11.4f}{s.rms:>10.3f}{s.p95:>10.3f}")
    lines.append("(degrees; max/min/mean of |error|; variance of the signed error in deg²)")
    return "\n".join(lines)


def _finite_or_none(v):
    return None if isinstance(v, float) and not np.isfinite(v) else v


def to_json(stats: dict, **meta) -> str:
    """JSON of evaluate()'s output; a statistic with no scored rows (NaN) is null, so the text
    is strict JSON."""
    body = {a: {k: _finite_or_none(v) for k, v in s.as_dict().items()} for a, s in stats.items()}
    return json.dumps({**meta, **body}, indent=2, allow_nan=False)

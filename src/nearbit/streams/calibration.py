"""Calibration of a sensor package from its own streams: the fluxgates' delay behind the gyros.

A fluxgate's electronics (excitation, demodulation, anti-alias and decimation filters) put its
reading a group delay δ behind the field; a MEMS magnetometer's output filter does the same. Against
the gyros this is invisible at rest and while the rate is constant (the field then lags by a fixed
turn ω·δ about the rotation axis, the same as an offset of the magnetic toolface); it shows when the
rate changes. A field fixed in space seen from a turning body obeys ḃ = −ω × b, so with the reading
m(t) = b(t − δ) + o (o: an offset fixed in the tool, the hard iron left over)

    ṁ(t) + ω(t − δ) × (m(t) − o) = 0.

:func:`fluxgate_delay` finds the δ (and o) that best satisfy this over a recording, by least
squares: for each trial δ the offset and the gyro bias are linear (to first order), and δ is the minimum of the residual over a grid,
refined by a parabola through the three best points. It needs the gyros and the fluxgates only, no
truth and no reference field, so it calibrates a tool from any recording in which it turns at a
varying rate (stick-slip, rotation starting and stopping, a hand moving it). The result is the
setting ``kf1.mag_delay_s``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..conventions.rotations import skew


@dataclass(frozen=True)
class DelayEstimate:
    """The fluxgates' delay behind the gyros: ``delay_s`` (s, + = the fluxgates late), its 1σ
    ``sigma_s`` (from the residual's curvature and spread, white residuals assumed: a floor), the
    tool-fixed offset ``offset_ut`` (µT) and the gyro bias ``gyro_bias_dps`` fitted with it
    (a bias b adds b × m, which under a slowly changing rate is as large as the delay's own
    term: left out, 0.1 °/s put 3 ms into the lab scenario's estimate), ``rows`` used and the RMS residual
    ``residual_ut_per_s`` of ṁ + ω × (m − o)."""

    delay_s: float
    sigma_s: float
    offset_ut: tuple
    gyro_bias_dps: tuple
    rows: int
    residual_ut_per_s: float


def _at(t, x, tq):
    """x (n, 3) linearly interpolated at the times tq (ends held)."""
    return np.stack([np.interp(tq, t, x[:, i]) for i in range(3)], axis=1)


def fluxgate_delay(time, gyr, mag, *, max_delay_s: float = 0.05, step_s: float | None = None,
                   min_rate_dps: float = 20.0, span_s: float = 0.01) -> DelayEstimate:
    """The delay of the fluxgate readings ``mag`` (n, 3, µT) behind the gyros ``gyr`` (n, 3,
    rad/s) at the times ``time`` (n, s, increasing), searched in ±``max_delay_s`` on a grid of
    ``step_s`` (default: a quarter sample). ṁ is the central difference over ±``span_s`` (at
    least one sample each side; the same span on both sides adds no delay); only rows turning
    faster than ``min_rate_dps`` count (slower ones carry no information on δ and only noise).
    Raises ValueError when the recording cannot tell (too few rows that turn)."""
    t = np.asarray(time, float)
    w = np.asarray(gyr, float)
    m = np.asarray(mag, float)
    if not (t.ndim == 1 and w.shape == m.shape == (len(t), 3)):
        raise ValueError("time (n,), gyr (n, 3) and mag (n, 3) of the same length are needed")
    n = len(t)
    if n < 8 or not np.all(np.diff(t) > 0):
        raise ValueError("the times must increase, over at least 8 rows")
    ts = float(np.median(np.diff(t)))
    h = max(1, int(round(span_s / ts)))
    k = np.arange(h, n - h)
    tk = t[k]
    dm = (m[k + h] - m[k - h]) / (t[k + h] - t[k - h])[:, None]
    mk = m[k]
    rate = np.linalg.norm(w[k], axis=1)
    use = (np.isfinite(dm).all(axis=1) & np.isfinite(mk).all(axis=1) & np.isfinite(w[k]).all(axis=1)
           & np.isfinite(w[k - h]).all(axis=1) & np.isfinite(w[k + h]).all(axis=1)
           & (rate > np.radians(min_rate_dps)))
    if use.sum() < 50:
        raise ValueError(f"only {int(use.sum())} rows turn faster than {min_rate_dps:g} °/s with finite readings: "
                         "the delay needs a recording in which the tool turns")
    tk, dm, mk = tk[use], dm[use], mk[use]
    good = np.isfinite(w).all(axis=1)
    tg, wg = t[good], w[good]
    step = 0.25 * ts if step_s is None else float(step_s)
    delays = np.arange(-max_delay_s, max_delay_s + 0.5 * step, step)

    sm = skew(mk)

    def fit(d):
        wd = _at(tg, wg, tk - d)
        y = dm + np.cross(wd, mk)
        # (ω_d − b) × (m − o) ≈ ω_d × m − ω_d × o − b × m (b × o: second order): linear in the
        # offset o and the gyro bias b, y = [ω_d×] o − [m×] b, by least squares over all rows
        a = np.concatenate([skew(wd), -sm], axis=2)
        ata = np.einsum("nji,njk->ik", a, a)
        aty = np.einsum("nji,nj->i", a, y)
        x = np.linalg.lstsq(ata, aty, rcond=None)[0]
        r = y - np.einsum("nij,j->ni", a, x)
        return float(np.sum(r * r)), x

    costs = np.array([fit(d)[0] for d in delays])
    i = int(np.argmin(costs))
    if i == 0 or i == len(delays) - 1:
        raise ValueError(f"the delay is at the edge of the search (±{max_delay_s:g} s): widen max_delay_s "
                         "or check the gyro's and the fluxgates' axes and units")
    c0, c1, c2 = costs[i - 1], costs[i], costs[i + 1]
    curv = (c0 - 2.0 * c1 + c2) / step**2  # d²cost/dδ²
    shift = 0.5 * (c0 - c2) / (c0 - 2.0 * c1 + c2) if curv > 0 else 0.0
    d = float(delays[i] + shift * step)
    cost, x = fit(d)
    o, b = x[:3], x[3:]
    dof = max(1, 3 * len(tk) - 7)
    s2 = cost / dof
    # cost ≈ Σr²: its curvature is 2 Σ|∂r/∂δ|², so σ² = s² / Σ|∂r/∂δ|² = 2 s² / curvature
    sigma = float(np.sqrt(2.0 * s2 / curv)) if curv > 0 else float("inf")
    return DelayEstimate(delay_s=d, sigma_s=sigma, offset_ut=tuple(float(v) for v in o),
                         gyro_bias_dps=tuple(float(v) for v in np.degrees(b)), rows=int(len(tk)),
                         residual_ut_per_s=float(np.sqrt(cost / len(tk))))

"""M8: correction of x/y fluxgate interference from one revolution (seed §2.5, eq. 27-33).

While the tool turns, the radial fluxgate vector (Bx, By) of an undisturbed tool draws a
circle of radius √(F² − Bz²) (eq. 27: |B| = F is constant and Bz does not change over a
revolution). Hard iron fixed to the tool shifts the circle's centre; soft iron along x or y
stretches it into an axis-aligned ellipse. Over a sliding window of at least one revolution
this stage estimates per-axis offsets c and scales r and corrects

    B' = (B − c) · r₀ / r,    r₀ = √(F² − B̄z²)

Two estimators, selectable:

* ``minmax`` (the paper's): c = (max + min)/2, r = (max − min)/2 per axis. Deviation: eq. (29)
  and (32) contradict each other and scale to the larger range (eq. 28, 31); the form here is
  their evident intent (SEED-NOTES.md) with the common radius r₀ of eq. (27).
* ``lsq``: a linear least-squares fit of the axis-aligned ellipse
  Bx² + β·By² + C·Bx + D·By + E = 0 over the window; robust to vibration noise and to a window
  that is not a whole number of turns, where max/min are biased.

Rotation is counted from the z gyro (∫ω_z dt); a window is fitted each time another
``revs_per_fit`` turns have been seen. A fit is kept only when it is plausible (radius within
``radius_tolerance`` of r₀, residual small); the last good correction stays in use while the
tool is not rotating. An axis whose readings do not vary while the tool turns is reported dead.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

TWO_PI = 2.0 * np.pi


@dataclass
class MagneticCorrectionSettings:
    """method: 'lsq' or 'minmax' (the paper's), or 'off'. radius: the common radius r₀ the
    corrected circle is scaled to: 'field' = √(F² − B̄z²) as eq. (27) has it, or 'mean' = the
    geometric mean of the fitted semi-axes (equalises x and y only). 'field' turns any axial
    (z) interference into a radial scale error as well, since B̄z then carries it; 'mean'
    does not. revs_per_fit: turns per window.
    min_rpm: slower than this the tool counts as not rotating. window_max: buffer size in
    samples (fixed, so the stage allocates nothing per sample). radius_tolerance: a fit whose
    mean radius differs from r₀ by more than this fraction is rejected. max_residual_ut: a fit
    whose RMS residual exceeds this is rejected. max_bz_change_ut: a window over which Bz
    changed more than this is not a revolution in place (the attitude was changing) and is not
    fitted (eq. 27 assumes Bz constant over the turn). smoothing_fits: the correction in use is
    the running mean of the last accepted fits (up to this many; 1 uses each fit alone)."""

    method: str = "lsq"
    radius: str = "field"
    revs_per_fit: float = 1.0
    min_rpm: float = 5.0
    window_max: int = 8192
    radius_tolerance: float = 0.35
    max_residual_ut: float = 0.5
    max_bz_change_ut: float = 1.0
    smoothing_fits: int = 8
    dead_axis_ut: float = 0.05


@dataclass
class MagneticCorrection:
    """The correction in use: B' = (B − offset)·scale on x and y (µT, dimensionless)."""

    offset_x: float = 0.0
    offset_y: float = 0.0
    scale_x: float = 1.0
    scale_y: float = 1.0
    valid: bool = False
    time: float = np.nan  # time of the fit


def fit_minmax(bx, by, r0):
    """Paper's max/min estimator over one window: (offset_x, offset_y, scale_x, scale_y)."""
    cx = 0.5 * (bx.max() + bx.min())
    cy = 0.5 * (by.max() + by.min())
    rx = 0.5 * (bx.max() - bx.min())
    ry = 0.5 * (by.max() - by.min())
    return cx, cy, r0 / rx, r0 / ry, 0.5 * (rx + ry)


def fit_ellipse_lsq(bx, by, r0):
    """Least-squares axis-aligned ellipse: −Bx² = β By² + C Bx + D By + E.

    Centre cx = −C/2, cy = −D/(2β); semi-axes rx² = cx² + β cy² − E, ry² = rx²/β.
    Returns (offset_x, offset_y, scale_x, scale_y, mean_radius) or None when degenerate.
    """
    # centre the data first for conditioning
    mx, my = bx.mean(), by.mean()
    x = bx - mx
    y = by - my
    a = np.column_stack([y * y, x, y, np.ones_like(x)])
    sol, *_ = np.linalg.lstsq(a, -(x * x), rcond=None)
    beta, c, d, e = sol
    if not beta > 0:
        return None
    cx = -0.5 * c
    cy = -0.5 * d / beta
    rx2 = cx * cx + beta * cy * cy - e
    if not rx2 > 0:
        return None
    rx = np.sqrt(rx2)
    ry = rx / np.sqrt(beta)
    return cx + mx, cy + my, r0 / rx, r0 / ry, 0.5 * (rx + ry)


class MagneticInterferenceCorrector:
    """Streaming M8. ``update(t, mag, omega_z, dt) -> mag_corrected`` per sample; ``batch``
    over arrays gives the same numbers. ``correction`` is the correction in use;
    ``dead_axes`` the radial axes found dead ('x', 'y')."""

    def __init__(self, total_field_ut: float, settings: MagneticCorrectionSettings = MagneticCorrectionSettings()):
        if settings.method not in ("lsq", "minmax", "off"):
            raise ValueError(f"magnetic correction method must be lsq, minmax or off, not {settings.method!r}")
        if settings.radius not in ("field", "mean"):
            raise ValueError(f"magnetic correction radius must be field or mean, not {settings.radius!r}")
        self.s = settings
        self.total = float(total_field_ut)
        n = int(settings.window_max)
        self._buf = np.zeros((n, 3))
        self._rot = np.zeros(n)  # rotation angle accumulated at each buffered sample
        self._head = 0
        self._count = 0
        self._angle = 0.0  # ∫|ω_z| dt since start
        self._angle_at_fit = 0.0
        self.correction = MagneticCorrection()
        self.dead_axes = set()
        self.n_fits = 0
        self.n_rejected = 0
        self._n_avg = 0
        self._avg = np.zeros(4)
        self._out = np.zeros(3)
        self._t_last = np.nan  # time of the last sample seen (batch continues from it)
        self.dead_rows = np.zeros(0, bool)  # per row of the last batch: a radial axis was dead

    def _window(self):
        n = self._buf.shape[0]
        if self._count < n:
            return self._buf[: self._count], self._rot[: self._count]
        idx = (np.arange(n) + self._head) % n
        return self._buf[idx], self._rot[idx]

    def _fit(self, t):
        buf, rot = self._window()
        # keep the last revs_per_fit turns only
        need = TWO_PI * self.s.revs_per_fit
        keep = rot >= rot[-1] - need
        if rot[-1] - rot[keep][0] < 0.98 * need:
            return
        b = buf[keep]
        if np.ptp(b[:, 2]) > self.s.max_bz_change_ut:
            self.n_rejected += 1
            return
        bz = float(np.mean(b[:, 2]))
        r0sq = self.total**2 - bz**2
        if r0sq <= (0.02 * self.total) ** 2:
            return  # axis along the field: the radial circle has (almost) no radius
        r0 = np.sqrt(r0sq)
        dead = set()
        for k, name in ((0, "x"), (1, "y")):
            if np.ptp(b[:, k]) < self.s.dead_axis_ut:
                dead.add(name)
        self.dead_axes = dead
        if dead:
            self.n_rejected += 1
            return
        fit = fit_minmax(b[:, 0], b[:, 1], r0) if self.s.method == "minmax" else fit_ellipse_lsq(b[:, 0], b[:, 1], r0)
        if fit is None:
            self.n_rejected += 1
            return
        cx, cy, sx, sy, radius = fit
        r0_field = r0
        if self.s.radius == "mean":
            # r0 / r = scale, so the semi-axes are r0/sx, r0/sy; rescale to their geometric mean
            rx, ry = r0 / sx, r0 / sy
            r0 = np.sqrt(rx * ry)
            sx, sy = r0 / rx, r0 / ry
        xs = (b[:, 0] - cx) * sx
        ys = (b[:, 1] - cy) * sy
        resid = np.sqrt(np.mean((np.hypot(xs, ys) - r0) ** 2))
        if abs(radius / r0_field - 1.0) > self.s.radius_tolerance or resid > self.s.max_residual_ut:
            self.n_rejected += 1
            return
        # running mean of the recent fits: each revolution's fit carries noise of its own
        k = min(self._n_avg + 1, max(1, int(self.s.smoothing_fits)))
        self._n_avg = k
        new = np.array([cx, cy, sx, sy])
        self._avg = new if k == 1 else self._avg + (new - self._avg) / k
        cx, cy, sx, sy = self._avg
        self.correction = MagneticCorrection(float(cx), float(cy), float(sx), float(sy), True, float(t))
        self.n_fits += 1

    def update(self, t, mag, omega_z, dt, gap=False):
        self._t_last = t
        if gap:
            # the turns over a gap were not seen: the window restarts (as after a stop)
            self._count = 0
            self._head = 0
            self._angle_at_fit = self._angle
            dt = 0.0
        if np.isfinite(mag).all():
            rotating = np.isfinite(omega_z) and abs(omega_z) * 60.0 / TWO_PI >= self.s.min_rpm
            if rotating:
                self._angle += abs(omega_z) * dt
                n = self._buf.shape[0]
                self._buf[self._head] = mag
                self._rot[self._head] = self._angle
                self._head = (self._head + 1) % n
                self._count = min(self._count + 1, n)
                if self.s.method != "off" and self._angle - self._angle_at_fit >= TWO_PI * self.s.revs_per_fit:
                    self._fit(t)
                    self._angle_at_fit = self._angle
            else:
                # a stop breaks the window: the next fit needs a fresh revolution
                self._count = 0
                self._head = 0
                self._angle_at_fit = self._angle
        c = self.correction
        self._out[0] = (mag[0] - c.offset_x) * c.scale_x
        self._out[1] = (mag[1] - c.offset_y) * c.scale_y
        self._out[2] = mag[2]
        return self._out

    def batch(self, time, mag, omega_z, gap=None):
        """Correct arrays; returns (mag_corrected (n, 3), corrections (n, 4) of
        offset_x, offset_y, scale_x, scale_y in use at each sample, valid (n,)).
        ``dead_rows`` (n,) then tells the rows at which a radial axis was known dead."""
        n = len(time)
        out = np.empty((n, 3))
        corr = np.empty((n, 4))
        valid = np.zeros(n, bool)
        if n == 0:
            self.dead_rows = np.zeros(0, bool)
            return out, corr, valid
        # a later chunk continues from the last sample seen, so chunks equal one batch
        prev = self._t_last if np.isfinite(self._t_last) else time[0]
        dts = np.diff(time, prepend=prev)
        dead = np.zeros(n, bool)
        for k in range(n):
            out[k] = self.update(time[k], mag[k], omega_z[k], dts[k], False if gap is None else bool(gap[k]))
            c = self.correction
            corr[k] = (c.offset_x, c.offset_y, c.scale_x, c.scale_y)
            valid[k] = c.valid
            dead[k] = bool(self.dead_axes)
        self.dead_rows = dead
        return out, corr, valid

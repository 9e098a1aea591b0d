"""M8: correction of x/y fluxgate interference from one revolution (seed §2.5, eq. 27-33).

While the tool turns, the radial fluxgate vector (Bx, By) of an undisturbed tool draws a
circle of radius √(F² − Bz²) (eq. 27: |B| = F is constant and Bz does not change over a
revolution). Hard iron fixed to the tool shifts the circle's centre; soft iron along x or y
stretches it into an axis-aligned ellipse. Over a window of at least one revolution this stage
estimates per-axis offsets c and scales r and corrects

    B' = (B − c) · r₀ / r,    r₀ = √(F² − B̄z²)

Two estimators, selectable:

* ``minmax`` (the paper's): c = (max + min)/2, r = (max − min)/2 per axis. Deviation: eq. (29)
  and (32) contradict each other and scale to the larger range (eq. 28, 31); the form here is
  their evident intent (docs/seed-deviations.md) with the common radius r₀ of eq. (27).
* ``lsq``: a linear least-squares fit of the axis-aligned ellipse
  −Bx² = β·By² + C·Bx + D·By + E over the window; robust to vibration noise and to a window
  that is not a whole number of turns, where max/min are biased.

Rotation is counted from the z gyro (∫|ω_z| dt); a window is fitted each time another
``revs_per_fit`` turns have been seen. A fit is kept only when it is plausible (radius within
``radius_tolerance`` of r₀, residual small); the last good correction stays in use while the
tool is not rotating. An axis whose readings do not vary while the tool turns is reported dead.

Streaming form, fixed size (no sample buffer, so the compiled core, ``nb_m8.c``, fits a
firmware's few kilobytes). A window is the samples since the previous fit trigger; it restarts
as well on a stop, a gap and a NaN-free non-rotating sample. Per window the stage keeps only
the count, the rotation since its start, running min/max of Bx, By, Bz (minmax, the dead-axis
test, the Bz-change test), and running sums of the moments of

    u = (Bx − Bx₀)/F,  v = (By − By₀)/F,  w = (Bz − Bz₀)/F

about the window's first sample (Bx₀, By₀, Bz₀), scaled by the total field F so that every sum
stays O(1), in single precision too: Σu, Σv, Σu², Σuv, Σv², Σu³, Σu²v, Σuv², Σv³, Σu⁴, Σu²v²,
Σv⁴ and Σw. At the fit, the least-squares normal equations of −u² = β v² + C u + D v + E (4x4,
from the sums) are solved by Cholesky (``solve_normal4``, written out so the C core does the
same operations); the fit is the same least-squares ellipse as a fit of the samples, and
invariant to the shift and scale. The Python class is the reference of the C core.

Deviations from the buffered form this replaced (each window was the last ``revs_per_fit``
turns of an 8192-sample ring buffer): the window starts after the previous trigger rather than
exactly ``revs_per_fit`` turns back (the same samples to within the one at the boundary), and
the plausibility residual is the RMS *algebraic* residual (x′² + y′² − r₀²)/(2 r₀) of the
corrected readings (x′, y′) rather than the geometric |(x′, y′)| − r₀: the two agree to first
order in the residual (they differ by its square over 2 r₀, under 1e-2 µT at the 0.5 µT
limit), and the algebraic one is a quadratic form in the window's moments, so it is exact from
the sums, where the geometric one needs every sample. The expansion cancels terms of size F⁴
to leave one of size (2 r₀ · residual)²: exact to rounding in double precision; a single
precision build resolves the residual to a few hundredths of a µT, well under the 0.5 µT gate.
``window_max`` keeps its meaning: a window of more samples than this (a turn slower than the
buffer could hold) is not fitted.
"""
from __future__ import annotations

from dataclasses import dataclass
from math import isfinite, sqrt

import numpy as np

from ..settings import Settings, setting
from .stage import StageState, restore_fields, snapshot

TWO_PI = 2.0 * np.pi

#: Cholesky pivot below this fraction of its diagonal element: the normal equations are
#: singular (a degenerate window), no ellipse
PIVOT_TOL = 1e-9

# indices of the window's moment sums (u, v, w as in the module docstring)
_U, _V, _UU, _UV, _VV, _UUU, _UUV, _UVV, _VVV, _UUUU, _UUVV, _VVVV, _W = range(13)
N_SUMS = 13


@dataclass(frozen=True)
class MagneticCorrectionSettings(Settings):
    """M8's estimator, its window and the plausibility tests of a fit (see the module docstring)."""

    method: str = setting(
        "lsq", choices=("lsq", "minmax", "off"), meaning="the estimator of the offsets and scales: 'lsq' (a "
        "least-squares ellipse) or 'minmax' (the paper's), or 'off' (no correction)")
    radius: str = setting(
        "field", choices=("field", "mean"), meaning="the common radius r₀ the corrected circle is scaled to: "
        "'field' = √(F² − B̄z²) as eq. (27) has it, or 'mean' = the geometric mean of the fitted semi-axes "
        "(equalises x and y only). 'field' turns any axial (z) interference into a radial scale error as well, "
        "since B̄z then carries it; 'mean' does not")
    revs_per_fit: float = setting(1.0, unit="turns", positive=True, meaning="turns of the tool per fitted window")
    min_rpm: float = setting(5.0, unit="rpm", meaning="slower than this the tool counts as not rotating")
    window_max: int = setting(
        8192, unit="samples", low=16, high=1_000_000, integer=True, meaning="a window holding more samples than "
        "this is not fitted (the stage keeps no samples, only sums: this is the limit the former ring buffer of "
        "window_max samples set)")
    radius_tolerance: float = setting(
        0.35, meaning="a fit whose mean radius differs from r₀ by more than this fraction is rejected")
    max_residual_ut: float = setting(
        0.5, unit="µT", meaning="a fit whose RMS (algebraic) residual exceeds this is rejected")
    max_bz_change_ut: float = setting(
        1.0, unit="µT", meaning="a window over which Bz changed more than this is not a revolution in place (the "
        "attitude was changing) and is not fitted (eq. 27 assumes Bz constant over the turn)")
    smoothing_fits: int = setting(
        8, unit="fits", positive=True, high=1000, integer=True, meaning="the correction in use is the running "
        "mean of the last accepted fits, up to this many (1 uses each fit alone)")
    dead_axis_ut: float = setting(
        0.05, unit="µT", meaning="a radial fluxgate axis whose readings span less than this over a window due for a "
        "fit is reported dead (status 'mag_dead_axis') and the window is not fitted")


@dataclass
class MagneticCorrection:
    """The correction in use: B' = (B − offset)·scale on x and y (µT, dimensionless)."""

    offset_x: float = 0.0
    offset_y: float = 0.0
    scale_x: float = 1.0
    scale_y: float = 1.0
    valid: bool = False
    time: float = np.nan  # time of the fit


# ----------------------------------------------------------------- window moments and the fit
def moments(u, v):
    """The window sums of u and v (arrays, already shifted and scaled), in the order of the
    stage's ``_m`` (Σw left 0): a list of N_SUMS floats."""
    u = np.asarray(u, float)
    v = np.asarray(v, float)
    uu, uv, vv = u * u, u * v, v * v
    m = [u.sum(), v.sum(), uu.sum(), uv.sum(), vv.sum(), (uu * u).sum(), (uu * v).sum(), (u * vv).sum(),
         (vv * v).sum(), (uu * uu).sum(), (uu * vv).sum(), (vv * vv).sum(), 0.0]
    return [float(x) for x in m]


def solve_normal4(a, b):
    """Solve the symmetric positive definite 4x4 system a·x = b (lists) by Cholesky, the
    operations written out as the C core does them. None when a pivot falls to PIVOT_TOL of
    its diagonal element or below (singular: a degenerate window)."""
    L = [[0.0] * 4 for _ in range(4)]
    for j in range(4):
        s = a[j][j]
        for k in range(j):
            s = s - L[j][k] * L[j][k]
        if not s > PIVOT_TOL * a[j][j]:
            return None
        d = sqrt(s)
        L[j][j] = d
        for i in range(j + 1, 4):
            s = a[i][j]
            for k in range(j):
                s = s - L[i][k] * L[j][k]
            L[i][j] = s / d
    y = [0.0] * 4
    for i in range(4):
        s = b[i]
        for k in range(i):
            s = s - L[i][k] * y[k]
        y[i] = s / L[i][i]
    x = [0.0] * 4
    for i in range(3, -1, -1):
        s = y[i]
        for k in range(i + 1, 4):
            s = s - L[k][i] * x[k]
        x[i] = s / L[i][i]
    return x


def ellipse_from_moments(m, n):
    """Least-squares axis-aligned ellipse −u² = β v² + C u + D v + E from the window sums m
    (``moments``) of n samples, through its 4x4 normal equations. Centre uc = −C/2,
    vc = −D/(2β); semi-axes ru² = uc² + β vc² − E, rv² = ru²/β. Returns (uc, vc, ru, rv) in
    the units of u and v, or None when degenerate."""
    a = [[m[_VVVV], m[_UVV], m[_VVV], m[_VV]],
         [m[_UVV], m[_UU], m[_UV], m[_U]],
         [m[_VVV], m[_UV], m[_VV], m[_V]],
         [m[_VV], m[_U], m[_V], float(n)]]
    b = [-m[_UUVV], -m[_UUU], -m[_UUV], -m[_UU]]
    sol = solve_normal4(a, b)
    if sol is None:
        return None
    beta, c, d, e = sol
    if not beta > 0:
        return None
    uc = -0.5 * c
    vc = -0.5 * d / beta
    ru2 = uc * uc + beta * vc * vc - e
    if not ru2 > 0:
        return None
    ru = sqrt(ru2)
    rv = ru / sqrt(beta)
    return uc, vc, ru, rv


def algebraic_rms(m, n, uc, vc, su, sv, rho):
    """RMS over the window of q = su²(u − uc)² + sv²(v − vc)² − ρ², from the sums m of n
    samples (q expanded in the moments; a negative mean square, rounding, counts as 0)."""
    A = su * su
    G = sv * sv
    du = -2.0 * uc * A
    ev = -2.0 * vc * G
    k = A * uc * uc + G * vc * vc - rho * rho
    s = (A * A * m[_UUUU] + G * G * m[_VVVV] + 2.0 * A * G * m[_UUVV]
         + du * du * m[_UU] + ev * ev * m[_VV] + k * k * n
         + 2.0 * A * du * m[_UUU] + 2.0 * A * ev * m[_UUV] + 2.0 * A * k * m[_UU]
         + 2.0 * G * du * m[_UVV] + 2.0 * G * ev * m[_VVV] + 2.0 * G * k * m[_VV]
         + 2.0 * du * ev * m[_UV] + 2.0 * du * k * m[_U] + 2.0 * ev * k * m[_V])
    ms = s / n
    return sqrt(ms) if ms > 0 else 0.0


def fit_minmax(bx, by, r0):
    """Paper's max/min estimator over one window: (offset_x, offset_y, scale_x, scale_y,
    mean_radius)."""
    cx = 0.5 * (bx.max() + bx.min())
    cy = 0.5 * (by.max() + by.min())
    rx = 0.5 * (bx.max() - bx.min())
    ry = 0.5 * (by.max() - by.min())
    return cx, cy, r0 / rx, r0 / ry, 0.5 * (rx + ry)


def fit_ellipse_lsq(bx, by, r0):
    """Least-squares axis-aligned ellipse −Bx² = β By² + C Bx + D By + E over samples, by the
    stage's own route: the moments about the first sample scaled by r₀, then the normal
    equations (``ellipse_from_moments``). Returns (offset_x, offset_y, scale_x, scale_y,
    mean_radius) or None when degenerate."""
    bx = np.asarray(bx, float)
    by = np.asarray(by, float)
    x0, y0 = float(bx[0]), float(by[0])
    inv = 1.0 / r0
    fit = ellipse_from_moments(moments((bx - x0) * inv, (by - y0) * inv), len(bx))
    if fit is None:
        return None
    uc, vc, ru, rv = fit
    rx, ry = r0 * ru, r0 * rv
    return x0 + r0 * uc, y0 + r0 * vc, r0 / rx, r0 / ry, 0.5 * (rx + ry)


class MagneticInterferenceCorrector:
    """Streaming M8. ``update(t, mag, omega_z, dt) -> mag_corrected`` per sample (a new
    array); ``batch`` over arrays gives the same numbers. ``correction`` is the correction in
    use; ``dead_axes`` the radial axes found dead ('x', 'y'). The stage keeps its own clock
    (``t_last``, the time of the last sample: a batch continues from it); ``state()`` /
    ``restore()`` snapshot and set the whole state (the stage interface of
    :mod:`nearbit.fusion.pipeline`)."""

    #: the mutable state (``state()`` copies these); the rest is settings
    STATE_FIELDS = ("_count", "_angle", "_ref", "_m", "_min", "_max", "correction", "dead_axes", "n_fits",
                    "n_rejected", "_n_avg", "_avg", "_t_last", "dead_rows")

    def __init__(self, total_field_ut: float, settings: MagneticCorrectionSettings = MagneticCorrectionSettings()):
        if settings.method not in ("lsq", "minmax", "off"):
            raise ValueError(f"magnetic correction method must be lsq, minmax or off, not {settings.method!r}")
        if settings.radius not in ("field", "mean"):
            raise ValueError(f"magnetic correction radius must be field or mean, not {settings.radius!r}")
        self.s = settings
        self.total = float(total_field_ut)
        self._inv = 1.0 / self.total
        self._window_max = int(settings.window_max)
        # the window: samples since the last fit trigger (or restart)
        self._count = 0  # samples in it (stops at window_max + 1: too long to be fitted)
        self._angle = 0.0  # ∫|ω_z| dt over it, rad
        self._ref = [0.0, 0.0, 0.0]  # its first sample (Bx₀, By₀, Bz₀), µT
        self._m = [0.0] * N_SUMS  # moment sums of u, v, w
        self._min = [0.0, 0.0, 0.0]
        self._max = [0.0, 0.0, 0.0]
        self.correction = MagneticCorrection()
        self.dead_axes = set()
        self.n_fits = 0
        self.n_rejected = 0
        self._n_avg = 0
        self._avg = np.zeros(4)
        self._t_last = np.nan  # time of the last sample seen (batch continues from it)
        self.dead_rows = np.zeros(0, bool)  # per row of the last batch: a radial axis was dead

    @property
    def t_last(self) -> float:
        """Time of the last sample seen (NaN before any): the stage's clock."""
        return self._t_last

    def state(self) -> StageState:
        """A snapshot of the whole state (copies): ``restore`` sets it back."""
        return snapshot(self, self.STATE_FIELDS)

    def restore(self, state: StageState) -> None:
        """Set the state from a snapshot of ``state()`` (of a corrector with the same settings)."""
        restore_fields(self, state, self.STATE_FIELDS)

    def _restart(self):
        self._count = 0
        self._angle = 0.0

    def _add(self, bx, by, bz):
        """One sample into the window's min/max and sums."""
        n = self._count
        if n == 0:
            self._ref = [bx, by, bz]
            self._m = [0.0] * N_SUMS  # the first sample is the reference: u = v = w = 0
            self._min = [bx, by, bz]
            self._max = [bx, by, bz]
            self._count = 1
            return
        if n > self._window_max:
            return  # too long to be fitted: nothing more to learn
        self._count = n + 1
        mn, mx = self._min, self._max
        if bx < mn[0]:
            mn[0] = bx
        if bx > mx[0]:
            mx[0] = bx
        if by < mn[1]:
            mn[1] = by
        if by > mx[1]:
            mx[1] = by
        if bz < mn[2]:
            mn[2] = bz
        if bz > mx[2]:
            mx[2] = bz
        ref, inv, m = self._ref, self._inv, self._m
        u = (bx - ref[0]) * inv
        v = (by - ref[1]) * inv
        uu = u * u
        uv = u * v
        vv = v * v
        m[0] += u
        m[1] += v
        m[2] += uu
        m[3] += uv
        m[4] += vv
        m[5] += uu * u
        m[6] += uu * v
        m[7] += u * vv
        m[8] += vv * v
        m[9] += uu * uu
        m[10] += uu * vv
        m[11] += vv * vv
        m[12] += (bz - ref[2]) * inv

    def _fit(self, t):
        n = self._count
        if n > self._window_max:
            return  # more samples than a window may hold (a very slow turn): not fitted
        mn, mx, ref, m = self._min, self._max, self._ref, self._m
        if mx[2] - mn[2] > self.s.max_bz_change_ut:
            self.n_rejected += 1
            return
        total = self.total
        bz = ref[2] + total * (m[_W] / n)
        r0sq = total * total - bz * bz
        if r0sq <= (0.02 * total) * (0.02 * total):
            return  # axis along the field: the radial circle has (almost) no radius
        r0 = sqrt(r0sq)
        dead = set()
        if mx[0] - mn[0] < self.s.dead_axis_ut:
            dead.add("x")
        if mx[1] - mn[1] < self.s.dead_axis_ut:
            dead.add("y")
        self.dead_axes = dead
        if dead:
            self.n_rejected += 1
            return
        inv = self._inv
        if self.s.method == "minmax":
            cx = 0.5 * (mx[0] + mn[0])
            cy = 0.5 * (mx[1] + mn[1])
            rx = 0.5 * (mx[0] - mn[0])
            ry = 0.5 * (mx[1] - mn[1])
            uc = (cx - ref[0]) * inv
            vc = (cy - ref[1]) * inv
        else:
            fit = ellipse_from_moments(m, n)
            if fit is None:
                self.n_rejected += 1
                return
            uc, vc, ru, rv = fit
            cx = ref[0] + total * uc
            cy = ref[1] + total * vc
            rx = total * ru
            ry = total * rv
        radius = 0.5 * (rx + ry)
        r0_field = r0
        if self.s.radius == "mean":
            r0 = sqrt(rx * ry)  # the geometric mean of the semi-axes
        sx = r0 / rx
        sy = r0 / ry
        # RMS of (x′² + y′² − r₀²)/(2 r₀) over the window, x′ = (Bx − cx)·sx = F·sx·(u − uc):
        # the sums give it over F² (O(1) terms)
        rms = algebraic_rms(m, n, uc, vc, sx, sy, r0 * inv)
        resid = rms * (total * total) / (2.0 * r0)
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
            self._restart()
            dt = 0.0
        bx, by, bz = float(mag[0]), float(mag[1]), float(mag[2])
        if isfinite(bx) and isfinite(by) and isfinite(bz):
            w = float(omega_z)
            if isfinite(w) and abs(w) * 60.0 / TWO_PI >= self.s.min_rpm:
                if self.s.method != "off":
                    self._angle += abs(w) * dt
                    self._add(bx, by, bz)
                    if self._angle >= TWO_PI * self.s.revs_per_fit:
                        self._fit(t)
                        self._restart()
            else:
                # a stop breaks the window: the next fit needs a fresh revolution
                self._restart()
        c = self.correction
        return np.array([(bx - c.offset_x) * c.scale_x, (by - c.offset_y) * c.scale_y, mag[2]], float)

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

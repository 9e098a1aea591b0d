"""M5 / KF2: along-hole motion and measured depth (seed §2.2, eq. 13-17).

State x = (h, v, a): measured depth (m), rate of penetration (m/s) and along-hole
acceleration (m/s²), with the constant-acceleration model

    F = [[1, t_s, t_s²/2], [0, 1, t_s], [0, 0, 1]]

Deviations from the printed equations (docs/seed-deviations.md):

* eq. (16) as printed, [[1, t_s, t_s²], [0, 1, 0], [0, 0, 1]], never lets the acceleration
  reach the velocity; F above is the constant-acceleration model it intends.
* eq. (13) Δa_z = a_z − g cos α is restated in our sign convention. The MWD accelerometer
  reads G_b = C_bnᵀ(g_n − a_n), so its axial channel is g cos I − a_axial and the
  along-hole (downhole-positive) acceleration is a_axial = g cos I − acc_z.
* The axial accelerometer alone cannot hold a rate of penetration for long: its bias
  integrates twice and vibration is orders of magnitude larger than the acceleration of a
  drill string (mm/s²). So once a depth is known (an ``md_m`` channel, or the surface depth
  tally at the connections) the filter becomes depth tracking: a known depth is the depth;
  between known depths it advances at the rate learnt from them (least-squares slope of the
  known depths against drilling time, over at least ``rop_window_s``), stands still at rest
  (not rotating, quiet accelerometers: a survey stop) and reports rate 0 there. Only without
  any known depth does the accelerometer drive the filter, as in the seed; the estimate is
  then kept physical: the rate is clipped to [0, ``max_rop_m_per_h``] (a near-bit tool does
  not drill backwards) and the depth advances by at most that rate and never goes back.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..settings import Settings, setting
from .stage import StageState, restore_fields, snapshot


@dataclass(frozen=True)
class DepthFilterSettings(Settings):
    """KF2's noise model, its limits and how it learns the rate of penetration."""

    accel_sigma_ms2: float | None = setting(
        None, unit="m/s²", meaning="1σ of the along-hole acceleration measurement (vibration dominates); unset "
        "takes the vibration estimate handed in per sample")
    jerk_sigma: float = setting(1e-6, unit="m/s³", positive=True, meaning="process noise on the acceleration")
    max_rop_m_per_h: float = setting(
        400.0, unit="m/h", positive=True, meaning="upper bound of the rate of penetration (without a known depth "
        "the rate is clipped to 0 to this)")
    rop_walk_m_per_h_per_sqrt_s: float = setting(
        2.0, unit="m/h/√s", positive=True, meaning="how fast the rate of penetration may change (its random walk)")
    start_md_m: float = setting(0.0, unit="m", meaning="the measured depth the filter starts from (before any "
                                "known depth)")
    accel_decay_s: float = setting(
        10.0, unit="s", positive=True, meaning="the along-hole acceleration is zero-mean; its state relaxes to 0 "
        "with this time constant (a constant-acceleration model would otherwise extrapolate a stop's "
        "deceleration into the next stand)")
    rop_window_s: float = setting(
        10.0, unit="s", positive=True, meaning="the rate of penetration between known depths is learnt as Δmd over "
        "the drilling time (time not at rest) between two known depths at least this far apart in drilling time")


class DepthFilter:
    """Streaming KF2. ``update(dt, a_axial, accel_var, md_known, at_rest, t=None) -> (md, rop)``;
    ``batch`` over arrays gives the same numbers (new arrays). The filter keeps its own clock
    ``t_last`` (the time of the last sample, from which a batch continues: set by ``batch`` and
    by ``update(..., t=...)``); ``state()`` / ``restore()`` snapshot and set the whole state
    (the stage interface of :mod:`nearbit.fusion.pipeline`)."""

    #: the mutable state (``state()`` copies these); the rest is settings and work arrays
    STATE_FIELDS = ("x", "P", "have_depth", "_anchor_md", "_drill_time", "_last_md", "_since_known", "_fit",
                    "_t_last")

    def __init__(self, settings: DepthFilterSettings = DepthFilterSettings()):
        self.s = settings
        self.x = np.array([settings.start_md_m, 0.0, 0.0])
        self.P = np.diag([1e4, (50.0 / 3600.0) ** 2, 1e-8])
        self.have_depth = False
        self._anchor_md = np.nan  # last known depth used to learn the rate
        self._drill_time = 0.0  # drilling time since that anchor
        self._last_md = np.nan  # the last known depth
        self._since_known = 0.0  # drilling time since it
        self._fit = np.zeros(5)  # n, Σt, Σd, Σt², Σtd of known depths since the anchor
        # work arrays (every entry they are read by is written first)
        self._F = np.eye(3)
        self._Q = np.zeros((3, 3))
        self._t_last = np.nan  # time of the last sample seen (batch, or update with t=)

    @property
    def t_last(self) -> float:
        """Time of the last sample (NaN before any): the filter's clock, from which a batch
        continues."""
        return self._t_last

    def state(self) -> StageState:
        """A snapshot of the whole state (copies): ``restore`` sets it back."""
        return snapshot(self, self.STATE_FIELDS)

    def restore(self, state: StageState) -> None:
        """Set the state from a snapshot of ``state()`` (of a filter with the same settings)."""
        restore_fields(self, state, self.STATE_FIELDS)

    def update(self, dt, a_axial, accel_var, md_known=np.nan, at_rest=False, *, t=None):
        """One sample dt (s) after the previous one: along-hole acceleration (m/s²) and its
        variance, the known depth (m, NaN when unknown), at rest or not; ``t`` (s), when
        given, is recorded as the filter's clock (a later batch continues from it)."""
        if t is not None:
            self._t_last = t
        s = self.s
        h_prev = self.x[0]
        if at_rest:
            # a survey stop: the bit does not move. The filter is frozen (no propagation, no
            # acceleration update) rather than told "rate = 0", so the rate of penetration it
            # learns from the depth jump between two stops survives the stop; the rate
            # reported while at rest is 0.
            dt = 0.0
        if not at_rest:
            self._drill_time += max(dt, 0.0)
        if np.isfinite(md_known) or self.have_depth:
            return self._depth_tracking(md_known, dt, at_rest)
        if dt > 0:
            F = self._F
            F[0, 1] = dt
            F[0, 2] = 0.5 * dt * dt
            F[1, 2] = dt
            self.x = F @ self.x
            q = self._Q
            q[:] = 0.0
            j2 = s.jerk_sigma**2
            # white-jerk process noise plus a random walk of the rate of penetration
            # the powers as products (the C core's order: no pow call in its per-sample path)
            dt2 = dt * dt
            dt3 = dt2 * dt
            dt4 = dt3 * dt
            q[0, 0] = j2 * (dt4 * dt) / 20.0
            q[0, 1] = q[1, 0] = j2 * dt4 / 8.0
            q[0, 2] = q[2, 0] = j2 * dt3 / 6.0
            q[1, 1] = j2 * dt3 / 3.0 + (s.rop_walk_m_per_h_per_sqrt_s / 3600.0) ** 2 * dt
            q[1, 2] = q[2, 1] = j2 * dt2 / 2.0
            q[2, 2] = j2 * dt
            self.P = F @ self.P @ F.T + q
            # Gauss-Markov acceleration: relaxes to zero
            decay = np.exp(-dt / s.accel_decay_s)
            self.x[2] *= decay
            self.P[2, :] *= decay
            self.P[:, 2] *= decay
        if not at_rest and np.isfinite(a_axial):
            # only until a depth is known (then _depth_tracking wins): the axial
            # accelerometer's bias (a few 0.01 m/s² from the sensor and from the inclination
            # error in g cos I) would otherwise steer a rate of penetration it cannot observe
            var = s.accel_sigma_ms2**2 if s.accel_sigma_ms2 is not None else max(float(accel_var), 1e-6)
            self._scalar_update(2, a_axial, var)
        # keep it physical
        vmax = s.max_rop_m_per_h / 3600.0
        if self.x[1] < 0.0:
            self.x[1] = 0.0
        elif self.x[1] > vmax:
            self.x[1] = vmax
        if not np.isfinite(md_known):
            # the depth too: without a known depth it only advances, at most vmax·dt per step
            # (the accelerometer's innovations otherwise move it through the depth-acceleration
            # cross-covariance by cm a sample, backwards as often as forwards)
            step = self.x[0] - h_prev
            self.x[0] = h_prev + min(max(step, 0.0), vmax * max(dt, 0.0))
        return float(self.x[0]), (0.0 if at_rest else float(self.x[1]))

    def _depth_tracking(self, md_known, dt, at_rest):
        """With known depths: the known depth wins; between known depths the depth advances
        at the rate learnt from the last two known depths (Δmd over the drilling time between
        them), and stands still at rest; it is what a driller's depth tracking does."""
        s = self.s
        if not self.have_depth:
            self.have_depth = True
            self._anchor_md = self._last_md = float(md_known)
            self._drill_time = self._since_known = 0.0
            self._fit[:] = 0.0
            self.x = np.array([md_known, 0.0, 0.0])
        if np.isfinite(md_known):
            # least-squares slope of the known depths against drilling time since the anchor:
            # two stops give Δmd/Δt exactly, a depth on every row a slope robust to its noise
            f = self._fit
            tt, dd = self._drill_time, md_known - self._anchor_md
            f += (1.0, tt, dd, tt * tt, tt * dd)
            if self._drill_time >= s.rop_window_s:
                n, st_, sd, stt, std = f
                den = n * stt - st_ * st_
                if den > 0:
                    rate = (n * std - st_ * sd) / den
                    self.x[1] = min(max(rate, 0.0), s.max_rop_m_per_h / 3600.0)
                self._anchor_md = float(md_known)
                self._drill_time = 0.0
                f[:] = (1.0, 0.0, 0.0, 0.0, 0.0)
            self._last_md = float(md_known)
            self._since_known = 0.0
        elif not at_rest:
            self._since_known += max(dt, 0.0)
        self.x[0] = self._last_md + self.x[1] * self._since_known if not np.isfinite(md_known) else md_known
        self.x[2] = 0.0
        return float(self.x[0]), (0.0 if at_rest else float(self.x[1]))

    def _scalar_update(self, i, z, r):
        P = self.P
        s = P[i, i] + r
        k = P[:, i] / s
        self.x = self.x + k * (z - self.x[i])
        # Joseph form for a scalar measurement on state i
        ikh = np.eye(3)
        ikh[:, i] -= k
        self.P = ikh @ P @ ikh.T + r * np.outer(k, k)

    def batch(self, time, a_axial, accel_var, md_known=None, at_rest=None):
        n = len(time)
        md = np.empty(n)
        rop = np.empty(n)
        if n == 0:
            return md, rop
        # a later chunk continues from the previous chunk's last time, so chunks equal one batch
        prev = self._t_last if np.isfinite(self._t_last) else time[0]
        dts = np.diff(time, prepend=prev)
        self._t_last = float(time[-1])
        for k in range(n):
            md[k], rop[k] = self.update(
                dts[k], a_axial[k], accel_var[k] if np.ndim(accel_var) else accel_var,
                np.nan if md_known is None else md_known[k], False if at_rest is None else bool(at_rest[k]))
        return md, rop

"""M6 / KF3: the trajectory UKF with a constant-curvature process model (seed §2.3, eq. 18-24).

Between stations the well path is taken as a circular arc: the tool axis stays on one great
circle and turns at a constant rate per unit length. With unit axis vectors t(k−1), t(k)
separated by the dogleg γ (eq. 19) and the next station Δs further, Δγ = γ·Δs(k+1)/Δs(k)
(eq. 20) and

    t(k+1) = [sin(γ + Δγ)·t(k) − sin(Δγ)·t(k−1)] / sin γ

(with its limit (1 + ρ)·t(k) − ρ·t(k−1), ρ = Δs(k+1)/Δs(k), normalised, as γ → 0).

Deviation: eq. (21)-(22) are misprinted (docs/seed-deviations.md); the recursion above is what
"constant curvature" means and reduces to them where they are right. Between raw samples the
dogleg is far below the noise, so the filter runs on stations spaced in measured depth
(``station_spacing_m``) or, with no depth, in time (``station_spacing_s``); its state is the
(inclination, azimuth) of the last two stations, its measurements KF1's angles averaged over
the station interval (mean axis vector), with KF1's 1σ as their noise. Its estimate is carried
to every sample by extrapolating the arc from the last station by the depth (or time) gone
since: causal, so usable in real time.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..settings import Settings, setting
from .stage import StageState, restore_fields, snapshot

TWO_PI = 2.0 * np.pi


def axis(inc, azi):
    return np.array([np.sin(inc) * np.cos(azi), np.sin(inc) * np.sin(azi), np.cos(inc)])


def angles_of(t):
    inc = np.arctan2(np.hypot(t[0], t[1]), t[2])
    azi = np.mod(np.arctan2(t[1], t[0]), TWO_PI)
    return inc, azi


def dogleg(t0, t1):
    """Angle between two unit vectors (rad), accurate for small and large angles."""
    return float(np.arctan2(np.linalg.norm(np.cross(t0, t1)), np.dot(t0, t1)))


def constant_curvature_step(t_prev, t_cur, ratio):
    """Next axis on the great circle through t_prev, t_cur, ``ratio`` = Δs(k+1)/Δs(k)."""
    g = dogleg(t_prev, t_cur)
    if g > 1e-9:
        dg = g * ratio
        t = (np.sin(g + dg) * t_cur - np.sin(dg) * t_prev) / np.sin(g)
    else:
        t = (1.0 + ratio) * t_cur - ratio * t_prev
    return t / np.linalg.norm(t)


@dataclass(frozen=True)
class TrajectoryFilterSettings(Settings):
    """KF3's stations and process noise. A station is taken every ``station_spacing_m`` of depth
    (when the depth is known) or every ``station_spacing_s``, whichever comes first; the arc
    length Δs is the depth increment when the depth is known, else the time increment. How far
    the path may depart from constant curvature over one interval (1σ) is
    curvature_sigma_deg_per_30m·Δmd/30 plus curvature_sigma_deg_per_s·Δt."""

    station_spacing_m: float = setting(
        1.0, unit="m", positive=True, meaning="a station is taken every this much of depth, when the depth is "
        "known (or every station_spacing_s, whichever comes first)")
    station_spacing_s: float = setting(
        1.0, unit="s", positive=True, meaning="a station is taken every this many seconds (or every "
        "station_spacing_m of depth, whichever comes first)")
    curvature_sigma_deg_per_30m: float = setting(
        3.0, unit="°/30 m", meaning="1σ departure of the path from constant curvature per 30 m of depth over one "
        "station interval")
    curvature_sigma_deg_per_s: float = setting(
        0.2, unit="°/s", positive=True, meaning="1σ departure of the path from constant curvature per second over "
        "one station interval (lets the path follow a steering change while the depth stands still or is unknown)")
    min_measurement_sigma_deg: float = setting(
        0.05, unit="°", meaning="floor of the station measurement noise (KF1's 1σ of inclination and azimuth)")


class TrajectoryUKF:
    """UKF on x = (I_k, A_k, I_{k−1}, A_{k−1}) (rad). ``station(ds, dt, inc, azi, sig_inc,
    sig_azi)`` adds one station; ``extrapolate(ds_since)`` gives the carried estimate.
    use_depth: whether arc length is depth (m) or time (s). ``state()`` / ``restore()`` snapshot
    and set the state (x, P, the station count and the last interval; the stage interface of
    :mod:`nearbit.fusion.pipeline`). The filter has no clock of its own: its steps are the
    stations' (ds, dt), which :class:`nearbit.fusion.pipeline.StationDriver` keeps."""

    #: the mutable state (``state()`` copies these); the rest is settings and sigma-point weights
    STATE_FIELDS = ("x", "P", "n_stations", "last_ds")

    def __init__(self, settings: TrajectoryFilterSettings = TrajectoryFilterSettings(), use_depth=True):
        self.s = settings
        self.use_depth = use_depth
        self.x = np.full(4, np.nan)
        self.P = np.zeros((4, 4))
        self.n_stations = 0
        self.last_ds = np.nan
        n = 4
        alpha, beta, kappa = 1.0, 2.0, 0.0
        lam = alpha**2 * (n + kappa) - n
        self._c = n + lam
        self._wm = np.full(2 * n + 1, 0.5 / self._c)
        self._wc = self._wm.copy()
        self._wm[0] = lam / self._c
        self._wc[0] = lam / self._c + (1 - alpha**2 + beta)

    def state(self) -> StageState:
        """A snapshot of the whole state (copies): ``restore`` sets it back."""
        return snapshot(self, self.STATE_FIELDS)

    def restore(self, state: StageState) -> None:
        """Set the state from a snapshot of ``state()`` (of a filter with the same settings and
        use_depth)."""
        restore_fields(self, state, self.STATE_FIELDS)

    def _q_sigma(self, ds, dt):
        depth_part = self.s.curvature_sigma_deg_per_30m / 30.0 * ds if self.use_depth else 0.0
        return np.radians(depth_part + self.s.curvature_sigma_deg_per_s * dt)

    def _sigma_points(self):
        try:
            L = np.linalg.cholesky(self._c * self.P)
        except np.linalg.LinAlgError:
            w, v = np.linalg.eigh(0.5 * (self.P + self.P.T))
            L = v @ np.diag(np.sqrt(np.maximum(w, 1e-18) * self._c))
        pts = np.empty((9, 4))
        pts[0] = self.x
        for i in range(4):
            pts[1 + i] = self.x + L[:, i]
            pts[5 + i] = self.x - L[:, i]
        return pts

    def _mean(self, pts, w):
        m = w @ pts
        for j in (1, 3):
            m[j] = np.mod(np.arctan2(w @ np.sin(pts[:, j]), w @ np.cos(pts[:, j])), TWO_PI)
        return m

    @staticmethod
    def _resid(a, b):
        d = a - b
        d[..., 1] = np.mod(d[..., 1] + np.pi, TWO_PI) - np.pi
        if d.shape[-1] == 4:
            d[..., 3] = np.mod(d[..., 3] + np.pi, TWO_PI) - np.pi
        return d

    def station(self, ds, dt, inc, azi, sig_inc, sig_azi):
        """Add a station ds (arc-length units) and dt (s) after the previous one, measured
        (inc, azi) with 1σ (rad)."""
        floor = np.radians(self.s.min_measurement_sigma_deg)
        r = np.diag([max(sig_inc, floor) ** 2, max(sig_azi, floor) ** 2])
        if self.n_stations == 0:
            self.x = np.array([inc, azi, inc, azi])
            self.P = np.diag([r[0, 0], r[1, 1], r[0, 0], r[1, 1]])
            self.n_stations = 1
            self.last_ds = ds
            return
        if self.n_stations == 1:
            # second station: no curvature known yet; take the measurement, keep the first
            self.x = np.array([inc, azi, self.x[0], self.x[1]])
            self.P = np.diag([r[0, 0], r[1, 1], self.P[0, 0], self.P[1, 1]])
            self.n_stations = 2
            self.last_ds = ds
            return
        if self.use_depth and ds <= 0:
            # no depth drilled since the last station (a stop, or sliding with the depth not
            # yet known): the same station is measured again; shifting it into the previous
            # one would erase the curvature the filter knows
            xm = self.x.copy()
            P = self.P.copy()
        else:
            ratio = ds / self.last_ds if self.last_ds > 0 else 1.0
            ratio = min(ratio, 10.0)
            pts = self._sigma_points()
            prop = np.empty_like(pts)
            for i, p in enumerate(pts):
                t_prev = axis(p[2], p[3])
                t_cur = axis(p[0], p[1])
                nxt = constant_curvature_step(t_prev, t_cur, ratio)
                ni, na = angles_of(nxt)
                prop[i] = (ni, na, p[0], p[1])
            xm = self._mean(prop, self._wm)
            d = self._resid(prop, xm)
            P = (self._wc[:, None] * d).T @ d
        q = self._q_sigma(ds, dt) ** 2
        sin_i = max(np.sin(xm[0]), 0.02)
        P[0, 0] += q
        P[1, 1] += q / sin_i**2
        # measurement: the new station's (I, A) - linear in the state, a plain KF update
        H = np.zeros((2, 4))
        H[0, 0] = H[1, 1] = 1.0
        z = np.array([inc, azi])
        y = self._resid(z[None, :], xm[None, :2])[0]
        S = H @ P @ H.T + r
        K = P @ H.T @ np.linalg.inv(S)
        self.x = xm + K @ y
        self.x[1] = np.mod(self.x[1], TWO_PI)
        self.x[3] = np.mod(self.x[3], TWO_PI)
        ikh = np.eye(4) - K @ H
        self.P = ikh @ P @ ikh.T + K @ r @ K.T
        if self.use_depth and ds <= 0:
            return
        self.n_stations += 1
        self.last_ds = ds

    def extrapolate(self, ds_since):
        """(inc, azi) carried ds_since beyond the last station along the arc."""
        if self.n_stations == 0:
            return np.nan, np.nan
        x = np.array(self.x) if self.n_stations > 1 else np.array([self.x[0], self.x[1], self.x[0], self.x[1]])
        i, a = extrapolate_arc(x[None], np.array([self.last_ds]), np.array([ds_since]))
        return float(i[0]), float(a[0])


def extrapolate_arc(x, last_ds, ds_since):
    """Vectorised carry of KF3 states x (n, 4) = (I_k, A_k, I_{k−1}, A_{k−1}) by ds_since
    beyond station k along the constant-curvature arc (Δs(k) = last_ds). Returns (inc, azi)."""
    x = np.asarray(x, float)
    t_cur = np.stack([np.sin(x[:, 0]) * np.cos(x[:, 1]), np.sin(x[:, 0]) * np.sin(x[:, 1]), np.cos(x[:, 0])], -1)
    t_prev = np.stack([np.sin(x[:, 2]) * np.cos(x[:, 3]), np.sin(x[:, 2]) * np.sin(x[:, 3]), np.cos(x[:, 2])], -1)
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = np.where((last_ds > 0) & (ds_since > 0), np.minimum(ds_since / np.where(last_ds > 0, last_ds, 1.0), 10.0), 0.0)
    g = np.arctan2(np.linalg.norm(np.cross(t_prev, t_cur), axis=-1), np.sum(t_prev * t_cur, axis=-1))
    big = g > 1e-9
    gs = np.where(big, g, 1.0)
    dg = g * ratio
    a = np.where(big, np.sin(g + dg) / np.sin(gs), 1.0 + ratio)
    b = np.where(big, np.sin(dg) / np.sin(gs), ratio)
    t = a[:, None] * t_cur - b[:, None] * t_prev
    t /= np.linalg.norm(t, axis=-1, keepdims=True)
    inc = np.arctan2(np.hypot(t[:, 0], t[:, 1]), t[:, 2])
    azi = np.mod(np.arctan2(t[:, 1], t[:, 0]), TWO_PI)
    return inc, azi

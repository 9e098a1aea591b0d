"""M2: fluxgate-assisted prediction and correction of the radial accelerometers (seed eq. 2-4).

Vibration hardly disturbs the fluxgates, so the rotation they see between two samples can
carry the previous accelerometer estimate forward. Both radial vectors, gravity's
G_r = (Gx, Gy) and the field's B_r = (Bx, By), are fixed vectors of the navigation frame seen
from a frame turning about z; over one sample both turn by the same angle δ, the change of the
fluxgate phase atan2(By, Bx). So

    Ĝ_r⁻(k+1) = R(δ) Ĝ_r(k),         R(δ) = [[cos δ, −sin δ], [sin δ, cos δ]]
    Ĝ_r(k+1)  = Ĝ_r⁻(k+1) + κ (G_r(k+1) − Ĝ_r⁻(k+1))

a constant-gain filter in the de-rotated frame; κ sets the averaging length (≈ 2/κ samples).
The axial channel does not rotate and gets the same κ without the rotation.

``form='gyro'`` (the project's choice, ``--method nearbit``) carries the previous estimate by the
whole rotation the gyros measure over the step, not by the fluxgate phase alone:

    Ĝ⁻(k+1) = Exp(−[ω̄ t_s ×]) Ĝ(k),     ω̄ the mean of the two gyro samples bounding the step
                                          (or the sample alone: ``gyro_step_weight``, as KF1's)

In the chain the rates M2 is given are the gyros' less KF1's gyro-bias estimate of the previous
sample (:func:`nearbit.fusion.pipeline.assist_and_attitude`): with the raw rate a bias b turns
the carried estimate, and the average holds it b·t_s·(1 − κ)/κ behind (0.1° of toolface for
0.5 °/s at 20 Hz), which no σ counts.

Gravity is fixed in the navigation frame, so this is exact for any motion. The fluxgate phase
sees only the turn about the tool axis: while the axis itself turns (a build or a turn, a
wobble, a hand-held sensor) the carried estimate falls behind by (1 − κ)/κ samples (4 at
κ = 0.2), and the attitude filter then reads a late gravity (measured: inclination 4 samples
behind on a 1.5°/s build at 100 Hz; none with the gyro form).

Deviation: the printed eq. (2)-(4) scale each axis by B(k+1)/B(k); that divides by Bx, By,
which cross zero twice a turn, and is exact only when the gravity and field radial vectors are
in phase (Δω = 0, docs/seed-deviations.md). ``form='paper'`` keeps that form for comparison, with the
ratio replaced by the measurement where |B(k)| is below ``paper_min_ut`` (where it blows up).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..settings import Settings, setting
from .stage import StageState, restore_fields, snapshot


@dataclass(frozen=True)
class AccelAssistSettings(Settings):
    """M2's form and gain (see the module docstring)."""

    form: str = setting(
        "rotation", choices=("gyro", "rotation", "paper", "off"), meaning="how the previous estimate is carried "
        "to the next sample: 'gyro' by the gyros' rotation (exact for any motion), 'rotation' by the fluxgate "
        "phase about the axis (the seed's idea made physical), 'paper' eq. 2-4 as printed (guarded), 'off' no "
        "assist")
    gain: float = setting(
        0.2, positive=True, high=1.0, meaning="κ, the weight of the new measurement (1 passes it through; the "
        "average spans about 2/κ samples)")
    gyro_step_weight: float = setting(
        0.5, high=1.0, meaning="form 'gyro': a step turns by w·(this gyro sample) + (1 − w)·(the previous one); "
        "kf1.gyro_step_weight says what it is and must be the same")
    paper_min_ut: float = setting(
        2.0, unit="µT", meaning="form 'paper': below this |B(k)| of a radial fluxgate its ratio is not used (the "
        "measurement is taken instead)")


class FluxgateAssistedAccel:
    """Streaming M2. ``update(acc, mag, gyr=None, dt=0.0, t=None) -> acc_estimate`` (a new
    array); ``batch`` gives the same numbers. State: the estimate, the previous fluxgate and
    gyro readings and the clock ``t_last`` (the time of the last sample, from which a batch
    continues); ``state()`` / ``restore()`` snapshot and set it (the stage interface of
    :mod:`nearbit.fusion.pipeline`)."""

    #: the mutable state (``state()`` copies these); the rest is settings
    STATE_FIELDS = ("_g", "_b_prev", "_w_prev", "_t_last")

    def __init__(self, settings: AccelAssistSettings = AccelAssistSettings()):
        if settings.form not in ("gyro", "rotation", "paper", "off"):
            raise ValueError(f"accelerometer assist form must be gyro, rotation, paper or off, not {settings.form!r}")
        if not 0.0 < settings.gain <= 1.0:
            raise ValueError("accelerometer assist gain must be in (0, 1]")
        self.s = settings
        self._g = np.full(3, np.nan)
        self._b_prev = np.full(3, np.nan)
        self._w_prev = np.full(3, np.nan)
        self._t_last = np.nan  # time of the last sample seen (batch, or update with t=)

    @property
    def t_last(self) -> float:
        """Time of the last sample (NaN before any): the stage's clock, from which a batch
        continues (set by ``batch`` and by ``update(..., t=...)``)."""
        return self._t_last

    def state(self) -> StageState:
        """A snapshot of the whole state (copies): ``restore`` sets it back."""
        return snapshot(self, self.STATE_FIELDS)

    def restore(self, state: StageState) -> None:
        """Set the state from a snapshot of ``state()`` (of a stage with the same settings)."""
        restore_fields(self, state, self.STATE_FIELDS)

    def reset(self):
        self._g[:] = np.nan
        self._b_prev[:] = np.nan

    def update(self, acc, mag, gyr=None, dt=0.0, *, t=None):
        """One sample: acc m/s², mag µT; for form 'gyro' also gyr rad/s and dt (s) since the
        previous sample (a step without a finite gyro, or dt <= 0, restarts the average).
        ``t`` (s), when given, is recorded as the stage's clock (a later batch continues from
        it)."""
        if t is not None:
            self._t_last = t
        gyro = self.s.form == "gyro"
        if gyro:
            w = np.full(3, np.nan) if gyr is None else np.asarray(gyr, float)
            w_prev = self._w_prev.copy()
            self._w_prev[:] = w
            step_ok = bool(np.isfinite(w).all() and np.isfinite(w_prev).all() and dt > 0)
            usable = bool(np.isfinite(acc).all())
        else:
            usable = bool(np.isfinite(acc).all() and np.isfinite(mag).all())
        if self.s.form == "off" or not usable:
            if not usable:
                self.reset()
            return np.array(acc, float)
        if gyro and not step_ok:
            self.reset()
        if not np.isfinite(self._g[0]):
            self._g[:] = acc
            self._b_prev[:] = mag
            return np.array(acc, float)
        k = self.s.gain
        g = self._g
        bp = self._b_prev
        if gyro:
            a = self.s.gyro_step_weight
            px, py, pz = _rotate(-(a * w + (1.0 - a) * w_prev) * dt, g)
            g[0] = px + k * (acc[0] - px)
            g[1] = py + k * (acc[1] - py)
            g[2] = pz + k * (acc[2] - pz)
            return g.copy()
        if self.s.form == "rotation":
            d = np.arctan2(mag[1], mag[0]) - np.arctan2(bp[1], bp[0])
            c, s = np.cos(d), np.sin(d)
            px = c * g[0] - s * g[1]
            py = s * g[0] + c * g[1]
        else:
            px = g[0] * mag[0] / bp[0] if abs(bp[0]) >= self.s.paper_min_ut else acc[0]
            py = g[1] * mag[1] / bp[1] if abs(bp[1]) >= self.s.paper_min_ut else acc[1]
        g[0] = px + k * (acc[0] - px)
        g[1] = py + k * (acc[1] - py)
        g[2] = g[2] + k * (acc[2] - g[2])
        bp[:] = mag
        return g.copy()

    def batch(self, acc, mag, gyr=None, time=None):
        """Over arrays (gyr and time needed by form 'gyro'); continues from the last call."""
        n = len(acc)
        out = np.empty((n, 3))
        if self.s.form == "gyro" and (gyr is None or time is None):
            raise ValueError("accelerometer assist form 'gyro' needs the gyro and the time")
        t_prev = self._t_last
        for i in range(n):
            if gyr is None:
                out[i] = self.update(acc[i], mag[i])
                continue
            dt = time[i] - t_prev if np.isfinite(t_prev) else 0.0
            t_prev = time[i]
            out[i] = self.update(acc[i], mag[i], gyr[i], dt)
        self._t_last = t_prev
        return out


def _rotate(v, x):
    """Exp([v×]) x (Rodrigues), v a rotation vector (rad); scalar code (the per-sample path)."""
    vx, vy, vz = float(v[0]), float(v[1]), float(v[2])
    x0, x1, x2 = float(x[0]), float(x[1]), float(x[2])
    a = math.sqrt(vx * vx + vy * vy + vz * vz)
    cx, cy, cz = vy * x2 - vz * x1, vz * x0 - vx * x2, vx * x1 - vy * x0  # v × x
    if a < 1e-12:
        return x0 + cx, x1 + cy, x2 + cz
    s1 = math.sin(a) / a
    c1 = (1.0 - math.cos(a)) / (a * a)
    # v × (v × x) = v (v·x) − x |v|²
    d = vx * x0 + vy * x1 + vz * x2
    return (x0 + s1 * cx + c1 * (vx * d - x0 * a * a), x1 + s1 * cy + c1 * (vy * d - x1 * a * a),
            x2 + s1 * cz + c1 * (vz * d - x2 * a * a))

"""M3: rotation-speed compensation of the radial accelerometers (seed §2, "转速补偿").

An accelerometer at radial offset r = (rx, ry, 0) from the tool axis of a string turning at
ω_z reads, besides gravity (docs/conventions.md),

    − (ω̇ × r + ω × (ω × r)) = ω_z² (rx, ry, 0) − ω̇_z (−ry, rx, 0)

(the centripetal term outward, the tangential term against the spin-up). This stage adds the
opposite back. ω_z comes from the z gyro; ω̇_z from a constant-acceleration (α-β) tracker of
the gyro, which is causal and has two numbers of state. The seed gives no equation for this
step; this is the physics it names.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..settings import Settings, setting
from .stage import StageState, restore_fields, snapshot


@dataclass(frozen=True)
class RotationCompensationSettings(Settings):
    """M3's geometry and rate tracker."""

    offset_m: tuple = setting(
        (0.0, 0.0), unit="m", low=None, meaning="(rx, ry) of the accelerometers from the tool axis (the pipeline "
        "takes it from --accel-offset-m, or accel_offset_m in the API)")
    rate_tracker_tc_s: float = setting(
        0.05, unit="s", positive=True, meaning="time constant of the tracker of the spin acceleration dω_z/dt "
        "(shorter follows stick-slip better, longer is less noisy)")


class RotationCompensator:
    """Per-sample: ``update(acc, gyr, dt, t=None) -> acc_compensated`` (a new array); ``batch``
    over arrays gives the same numbers. State: the tracked (ω_z, ω̇_z) and the clock
    ``t_last`` (the time of the last sample, from which a batch continues); ``state()`` /
    ``restore()`` snapshot and set it (the stage interface of :mod:`nearbit.fusion.pipeline`)."""

    #: the mutable state (``state()`` copies these); the rest is settings
    STATE_FIELDS = ("omega", "omega_dot", "_t_last")

    def __init__(self, settings: RotationCompensationSettings = RotationCompensationSettings()):
        self.s = settings
        self.rx, self.ry = (float(v) for v in settings.offset_m)
        self.omega = np.nan
        self.omega_dot = 0.0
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
        """Set the state from a snapshot of ``state()`` (of a compensator with the same settings)."""
        restore_fields(self, state, self.STATE_FIELDS)

    @property
    def active(self) -> bool:
        return self.rx != 0.0 or self.ry != 0.0

    def _gains(self, dt):
        # critically damped α-β tracker with time constant tc: poles at exp(-dt/tc)
        p = np.exp(-dt / self.s.rate_tracker_tc_s)
        alpha = 1.0 - p * p
        beta = (1.0 - p) ** 2 / dt
        return alpha, beta

    def update(self, acc, gyr, dt, *, t=None):
        """One sample: acc m/s², gyr rad/s, dt (s) since the previous sample; ``t`` (s), when
        given, is recorded as the stage's clock (a later batch continues from it)."""
        if t is not None:
            self._t_last = t
        wz = gyr[2]
        if not np.isfinite(wz):
            return np.array(acc, float)
        if not np.isfinite(self.omega):
            self.omega, self.omega_dot = wz, 0.0
        else:
            alpha, beta = self._gains(dt)
            pred = self.omega + self.omega_dot * dt
            resid = wz - pred
            self.omega = pred + alpha * resid
            self.omega_dot = self.omega_dot + beta * resid
        w2 = wz * wz
        return np.array([acc[0] - w2 * self.rx - self.omega_dot * self.ry,
                         acc[1] - w2 * self.ry + self.omega_dot * self.rx, acc[2]], float)

    def batch(self, acc, gyr, time):
        """Compensate arrays acc (n, 3), gyr (n, 3) at times time (n,)."""
        acc = np.asarray(acc, float)
        out = acc.copy()
        if not self.active:
            return out
        n = len(time)
        if n == 0:
            return out
        # a later chunk continues from the previous chunk's last time, so chunks equal one batch
        if np.isfinite(self._t_last):
            prev = self._t_last
        else:
            prev = time[0] - (time[1] - time[0] if n > 1 else 1.0)
        dts = np.diff(time, prepend=prev)
        self._t_last = float(time[-1])
        for k in range(n):
            out[k] = self.update(acc[k], gyr[k], dts[k])
        return out

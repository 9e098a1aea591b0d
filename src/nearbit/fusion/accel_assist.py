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

Deviation: the printed eq. (2)-(4) scale each axis by B(k+1)/B(k); that divides by Bx, By,
which cross zero twice a turn, and is exact only when the gravity and field radial vectors are
in phase (Δω = 0, SEED-NOTES.md). ``form='paper'`` keeps that form for comparison, with the
ratio replaced by the measurement where |B(k)| is below ``paper_min_ut`` (where it blows up).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class AccelAssistSettings:
    """form: 'rotation' (physically correct), 'paper' (eq. 2-4 as printed, guarded) or 'off'.
    gain: κ, 0 < κ <= 1 (1 passes the measurement through). paper_min_ut: below this |B(k)|
    the paper form's ratio is not used."""

    form: str = "rotation"
    gain: float = 0.2
    paper_min_ut: float = 2.0


class FluxgateAssistedAccel:
    """Streaming M2. ``update(acc, mag) -> acc_estimate``; ``batch`` gives the same numbers."""

    def __init__(self, settings: AccelAssistSettings = AccelAssistSettings()):
        if settings.form not in ("rotation", "paper", "off"):
            raise ValueError(f"accelerometer assist form must be rotation, paper or off, not {settings.form!r}")
        if not 0.0 < settings.gain <= 1.0:
            raise ValueError("accelerometer assist gain must be in (0, 1]")
        self.s = settings
        self._g = np.full(3, np.nan)
        self._b_prev = np.full(3, np.nan)
        self._out = np.zeros(3)

    def reset(self):
        self._g[:] = np.nan
        self._b_prev[:] = np.nan

    def update(self, acc, mag):
        if self.s.form == "off" or not (np.isfinite(acc).all() and np.isfinite(mag).all()):
            self._out[:] = acc
            if not (np.isfinite(acc).all() and np.isfinite(mag).all()):
                self.reset()
            return self._out
        if not np.isfinite(self._g[0]):
            self._g[:] = acc
            self._b_prev[:] = mag
            self._out[:] = acc
            return self._out
        k = self.s.gain
        g = self._g
        bp = self._b_prev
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
        self._out[:] = g
        return self._out

    def batch(self, acc, mag):
        n = len(acc)
        out = np.empty((n, 3))
        for i in range(n):
            out[i] = self.update(acc[i], mag[i])
        return out

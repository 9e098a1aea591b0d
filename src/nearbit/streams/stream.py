"""The in-memory sensor stream: arrays plus what is known about them.

A :class:`SensorStream` holds canonical units only (m/s², µT, rad/s, s, m); readers convert
on request and say so. Every input row stays a row: readings that cannot be used are kept and
marked in ``flags`` (a bit mask per row), never dropped.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

import numpy as np

#: per-row flag bits
FLAG_NAN = 1  #: a NaN or inf reading in a sensor channel
FLAG_SATURATED = 2  #: a reading at the sensor's range
FLAG_GAP = 4  #: the time step before this row is longer than 2.5 nominal steps (two samples or more lost)

FLAG_OUTLIER = 8  #: a reading no motion of a tool explains (set by the method, not the reader)
FLAG_NAMES = {FLAG_NAN: "nan_reading", FLAG_SATURATED: "saturated", FLAG_GAP: "time_gap",
              FLAG_OUTLIER: "outlier"}

G_STANDARD = 9.80665  #: m/s², standard gravity


def flag_reasons(flags):
    """Status text per row for a flag array: '' where clean, else 'a+b' of FLAG_NAMES."""
    flags = np.asarray(flags)
    out = np.full(flags.shape, "", dtype=object)
    for bit, name in FLAG_NAMES.items():
        hit = (flags & bit) != 0
        if hit.any():
            prev = out[hit]
            out[hit] = np.where(prev == "", name, prev + "+" + name)
    return out


@dataclass(frozen=True)
class ReferenceField:
    """The geomagnetic reference of a run: total field F (µT), dip θ (°, down positive),
    declination D (°, east positive), gravity g (m/s²); dip_sigma_deg: how well the dip is
    known (1σ, °; None: the method's default, KF1's mag_dip_sigma_deg; 0: exactly, as a
    simulator's reference is)."""

    total_ut: float
    dip_deg: float
    declination_deg: float = 0.0
    gravity: float = G_STANDARD
    dip_sigma_deg: Optional[float] = None

    def ned_ut(self) -> np.ndarray:
        """m_n = F·(cos θ cos D, cos θ sin D, sin θ) in µT."""
        t, d = np.radians(self.dip_deg), np.radians(self.declination_deg)
        return self.total_ut * np.array([np.cos(t) * np.cos(d), np.cos(t) * np.sin(d), np.sin(t)])

    def as_dict(self) -> dict:
        return {
            "total_ut": self.total_ut,
            "dip_deg": self.dip_deg,
            "declination_deg": self.declination_deg,
            "gravity": self.gravity,
            **({} if self.dip_sigma_deg is None else {"dip_sigma_deg": self.dip_sigma_deg}),
        }


@dataclass
class SensorStream:
    """Sensor readings of one run, canonical units, one row per sample.

    time (n,) s; acc (n, 3) m/s² in the MWD gravity convention; mag (n, 3) µT; gyr (n, 3)
    rad/s; md (n,) m or None (NaN where unknown); flags (n,) uint8 of FLAG_* bits.
    """

    time: np.ndarray
    acc: np.ndarray
    mag: np.ndarray
    gyr: np.ndarray
    md: Optional[np.ndarray] = None
    flags: Optional[np.ndarray] = None
    reference: Optional[ReferenceField] = None
    source: str = "<memory>"
    units: dict = field(default_factory=lambda: {"acc": "m/s2", "mag": "uT", "gyr": "rad/s", "md": "m"})

    def __post_init__(self):
        self.time = np.ascontiguousarray(self.time, dtype=float)
        n = self.time.shape[0]
        for name in ("acc", "mag", "gyr"):
            arr = np.ascontiguousarray(getattr(self, name), dtype=float)
            if arr.shape != (n, 3):
                raise ValueError(f"{name} must have shape ({n}, 3), got {arr.shape}")
            setattr(self, name, arr)
        if self.md is not None:
            self.md = np.ascontiguousarray(self.md, dtype=float)
            if self.md.shape != (n,):
                raise ValueError(f"md must have shape ({n},), got {self.md.shape}")
        if self.flags is None:
            self.flags = np.zeros(n, dtype=np.uint8)

    def __len__(self) -> int:
        return self.time.shape[0]

    @property
    def sample_period_s(self) -> float:
        """Nominal sample period: the median time step (s)."""
        if len(self) < 2:
            return float("nan")
        return float(np.median(np.diff(self.time)))

    @property
    def sample_rate_hz(self) -> float:
        return 1.0 / self.sample_period_s

    def slice(self, start: int, stop: int) -> "SensorStream":
        """Rows [start, stop) as a new stream sharing metadata."""
        return SensorStream(
            time=self.time[start:stop], acc=self.acc[start:stop], mag=self.mag[start:stop],
            gyr=self.gyr[start:stop], md=None if self.md is None else self.md[start:stop],
            flags=self.flags[start:stop], reference=self.reference, source=self.source,
            units=dict(self.units),
        )

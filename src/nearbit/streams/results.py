"""The survey result of a run: one row per input sample, in input order (docs/io-contract.md).

Angles are degrees in files and here (inclination in [0, 180], the others in [0, 360)); NaN
means "no estimate" and is written as an empty field, with the reason in ``status``.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from ..conventions.formulas import wrap_deg
from .io import StreamError, read_table
from .stream import ReferenceField

ANGLE_COLUMNS = ("inc_deg", "azi_deg", "gtf_deg", "mtf_deg")

#: every reason a row's ``status`` can give (joined by '+'), and what it means for the angles;
#: the README's status table lists the same (a test checks it)
STATUS_REASONS = {
    "ok": "all four angles, from measurements that passed every test",
    "warm_up": "the filter is not aligned yet (start of the run): no angles",
    "predicted": "no usable accelerometer or fluxgate reading on this row: the attitude is carried by the gyro",
    "mag_disturbed": "the fluxgate reading failed the reference-field or innovation test and was not used: "
                     "inclination from the accelerometers, heading and toolfaces carried by the gyro",
    "no_heading": "no usable fluxgate reading since the start (a dead or absent magnetometer): aligned on "
                  "gravity alone; inclination and gravity toolface, no azimuth or magnetic toolface",
    "near_vertical": "inclination below 1° or within 4σ of zero: no azimuth and no gravity toolface",
    "along_field": "the tool axis within 3° of the field: no magnetic toolface",
    "trajectory_lag": "paper method: KF3's trajectory estimate is more than 3σ from the attitude filter's "
                      "(it lags a fast change of attitude); angles kept",
    "mag_dead_axis": "a radial fluxgate does not vary while the tool turns: no fluxgate measurement",
    "nan_reading": "a NaN or inf reading (reader): that sensor is not used on this row",
    "saturated": "a reading at the sensor's full scale (reader): accelerometers and fluxgates not used on this row",
    "time_gap": "samples lost before this row (a step over 2.5 nominal steps, reader): "
                "the attitude is carried across with grown σ and the toolface re-phased on the fluxgates",
    "outlier": "a reading no motion of a tool explains: that sensor is not used on this row",
    "not_at_rest": "direct method: the gyro shows the tool moving (an axis above 1.7 °/s), so the reading is "
                   "no static survey; angles kept",
    "qc_fail": "direct method: the reading fails static-survey QC (Gtotal within 3 mg of g, Btotal within 300 nT "
               "of F, dip within 0.45°), so the classic formulas do not hold on it; angles kept",
    "no_estimate": "no estimate exists for this row (offline smoother, axial correction)",
    "short_collar_geometry": "axial correction: the geometry does not determine the axial error (nearly "
                             "east-west and horizontal)",
}


def join_status(*parts):
    """Per-row status from reason arrays ('' = none): the reasons joined by '+', 'ok' where
    there is none."""
    out = None
    for p in parts:
        p = np.asarray(p, dtype=object)
        if out is None:
            out = p.copy()
            continue
        out = np.where((out != "") & (p != ""), out + "+" + p, np.where(out == "", p, out))
    return np.where(out == "", "ok", out)


@dataclass
class SurveyResult:
    """Per-sample survey angles of one run.

    time (s); inc, azi (true north when the declination is known), gtf, mtf in degrees, NaN
    where there is no estimate; md (m, NaN where unknown); status: 'ok' or the reasons;
    extra: further per-sample columns (1σ, corrections in use, ...), written after the
    contract's columns.
    """

    time: np.ndarray
    inc: np.ndarray
    azi: np.ndarray
    gtf: np.ndarray
    mtf: np.ndarray
    status: np.ndarray
    md: Optional[np.ndarray] = None
    method: str = ""
    reference: Optional[ReferenceField] = None
    extra: dict = field(default_factory=dict)

    def __post_init__(self):
        n = len(self.time)
        self.inc = np.asarray(self.inc, float)
        self.azi = wrap_deg(np.asarray(self.azi, float))
        self.gtf = wrap_deg(np.asarray(self.gtf, float))
        self.mtf = wrap_deg(np.asarray(self.mtf, float))
        self.status = np.asarray(self.status, dtype=object)
        for name in ("inc", "azi", "gtf", "mtf", "status"):
            if len(getattr(self, name)) != n:
                raise ValueError(f"result column {name} has {len(getattr(self, name))} rows, time has {n}")

    def __len__(self):
        return len(self.time)

    def columns(self) -> dict:
        cols = {
            "time_s": self.time, "inc_deg": self.inc, "azi_deg": self.azi,
            "gtf_deg": self.gtf, "mtf_deg": self.mtf,
        }
        cols["md_m"] = self.md if self.md is not None else np.full(len(self), np.nan)
        cols["status"] = self.status
        cols.update(self.extra)
        return cols

    def to_dataframe(self):
        import pandas as pd

        return pd.DataFrame(self.columns())

    def write(self, path) -> None:
        from .io import TableWriter

        with TableWriter(path) as out:
            self.write_to(out)

    def write_to(self, out) -> None:
        """Append these rows to an open :class:`~nearbit.streams.io.TableWriter` (a result
        written piece by piece is the same file as one written whole)."""
        cols = self.columns()
        masks = {k: ~np.isfinite(np.asarray(v, float)) for k, v in cols.items()
                 if k not in ("time_s", "status") and np.asarray(v).dtype != object}
        out.write(cols, masks)


def read_result(path) -> SurveyResult:
    """Read a RESULT.csv written by nearbit (or any file with the contract's columns)."""
    cols = read_table(path, required=("time_s",) + ANGLE_COLUMNS)
    n = len(cols["time_s"])
    for c in ANGLE_COLUMNS:
        bad = np.isfinite(cols[c]) & ((cols[c] < 0) | (cols[c] > (180.0 if c == "inc_deg" else 360.0)))
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise StreamError(f"{path}: line {i + 2}, column '{c}': angle {cols[c][i]!r} out of range")
    status = cols.get("status", np.full(n, "ok", dtype=object))
    extra = {k: v for k, v in cols.items() if k not in ("time_s", "md_m", "status") + ANGLE_COLUMNS}
    return SurveyResult(
        time=cols["time_s"], inc=cols["inc_deg"], azi=cols["azi_deg"], gtf=cols["gtf_deg"],
        mtf=cols["mtf_deg"], status=status, md=cols.get("md_m"), extra=extra,
    )

"""The direct method: the classic static-survey formulas applied to every sample.

This is the seed's "NWD direct measurement" (§3, fig. 7), the baseline every fusion method is
measured against: no filtering, no compensation. Azimuth is magnetic + declination.
"""
from __future__ import annotations

import numpy as np

from ..conventions.formulas import survey_angles
from ..streams.stream import FLAG_NAN, FLAG_SATURATED, ReferenceField, SensorStream, flag_reasons
from ..streams.results import SurveyResult, join_status
from .toolface import ToolfaceSettings, along_field


class DirectSurvey:
    """Per-sample classic formulas as a streaming stage (no state beyond the settings).

    ``update(acc, mag)`` returns (inc, azi, gtf, mtf) in radians for one sample;
    ``batch(acc, mag)`` the same over arrays (identical numbers).
    """

    def __init__(self, declination_deg: float = 0.0):
        self.declination = np.radians(declination_deg)

    def update(self, acc, mag):
        a = self.batch(np.asarray(acc, float)[None, :], np.asarray(mag, float)[None, :])
        return tuple(float(x[0]) for x in a)

    def batch(self, acc, mag):
        s = survey_angles(acc, mag)
        azi = np.mod(s["azi_mag"] + self.declination, 2 * np.pi)
        return s["inc"], azi, s["gtf"], s["mtf"]


def process_direct(stream: SensorStream, reference: ReferenceField,
                   settings: ToolfaceSettings = ToolfaceSettings()) -> SurveyResult:
    """Run the direct method over a stream; rows with NaN or saturated readings get no angles.
    Where an angle is not defined it is reported, not computed (as for the fused methods):
    near vertical (sample inclination < ``vertical_inc_deg``) no azimuth or GTF, with the
    axis along the field no MTF."""
    inc, azi, gtf, mtf = DirectSurvey(reference.declination_deg).batch(stream.acc, stream.mag)
    unusable = (stream.flags & (FLAG_NAN | FLAG_SATURATED)) != 0
    vertical = inc < np.radians(settings.vertical_inc_deg)
    along = along_field(inc, azi - np.radians(reference.declination_deg), np.radians(reference.dip_deg),
                        settings.along_field_deg)
    deg = [np.where(unusable, np.nan, np.degrees(x)) for x in (inc, azi, gtf, mtf)]
    deg[1] = np.where(vertical, np.nan, deg[1])
    deg[2] = np.where(vertical, np.nan, deg[2])
    deg[3] = np.where(along, np.nan, deg[3])
    status = join_status(flag_reasons(stream.flags), np.where(vertical & ~unusable, "near_vertical", ""),
                         np.where(along & ~unusable, "along_field", ""))
    return SurveyResult(
        time=stream.time, inc=deg[0], azi=deg[1], gtf=deg[2], mtf=deg[3], status=status,
        md=stream.md, method="direct", reference=reference,
    )

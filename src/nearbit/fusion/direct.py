"""The direct method: the classic static-survey formulas applied to every sample.

This is the seed's "NWD direct measurement" (§3, fig. 7), the baseline every fusion method is
measured against: no filtering, no compensation. Azimuth is magnetic + declination.

The formulas hold only for a reading of the tool at rest in the reference field, so each row is
checked as a static survey is, and a row that fails keeps its angles and says why:
``not_at_rest`` where the gyro shows the tool moving (an axis above ``REST_RATE_RAD_S``), and
``qc_fail`` where the reading fails survey QC (``survey/qc.py``: |G| within 3 mg of g, |B|
within 300 nT of F, dip within 0.45°). On a rotating, vibrating tool that is every row: its
angles are not a survey (a vibration that happens to leave |G| near g still tilts the reading
by degrees; at 0.5 g one row in 9,000 passed QC 19° off).
"""
from __future__ import annotations

import numpy as np

from ..conventions.formulas import survey_angles
from ..streams.stream import FLAG_NAN, FLAG_SATURATED, ReferenceField, SensorStream, flag_reasons
from ..streams.results import SurveyResult, join_status
from .stage import StageState, restore_fields, snapshot
from .toolface import ToolfaceSettings, along_field


#: a static survey is taken with the tool at rest: every gyro axis below this (rad/s, 1.7 °/s)
REST_RATE_RAD_S = 0.03


class DirectSurvey:
    """Per-sample classic formulas as a streaming stage (no state beyond the settings).

    ``update(acc, mag)`` returns (inc, azi, gtf, mtf) in radians for one sample;
    ``batch(acc, mag)`` the same over arrays (identical numbers, new arrays). No state and no
    clock: ``state()`` is an empty snapshot and ``restore`` only checks it (the stage
    interface of :mod:`nearbit.fusion.pipeline`).
    """

    #: no mutable state
    STATE_FIELDS = ()

    def __init__(self, declination_deg: float = 0.0):
        self.declination = np.radians(declination_deg)

    def state(self) -> StageState:
        """The (empty) snapshot."""
        return snapshot(self, self.STATE_FIELDS)

    def restore(self, state: StageState) -> None:
        """Check that ``state`` is a snapshot of this stage (there is nothing to set)."""
        restore_fields(self, state, self.STATE_FIELDS)

    def update(self, acc, mag):
        a = self.batch(np.asarray(acc, float)[None, :], np.asarray(mag, float)[None, :])
        return tuple(float(x[0]) for x in a)

    def batch(self, acc, mag):
        return self.angles(survey_angles(acc, mag))

    def angles(self, s):
        """(inc, azi, gtf, mtf) from survey_angles' dict: azimuth magnetic + declination."""
        return s["inc"], np.mod(s["azi_mag"] + self.declination, 2 * np.pi), s["gtf"], s["mtf"]


def process_direct(stream: SensorStream, reference: ReferenceField,
                   settings: ToolfaceSettings = ToolfaceSettings()) -> SurveyResult:
    """Run the direct method over a stream; rows with NaN or saturated readings get no angles,
    rows that are no static survey say ``not_at_rest`` or ``qc_fail``.
    Where an angle is not defined it is reported, not computed (as for the fused methods):
    near vertical (sample inclination < ``vertical_inc_deg``) no azimuth or GTF, with the
    axis along the field no MTF."""
    from ..survey.qc import MG, QCTolerances

    with np.errstate(invalid="ignore", over="ignore"):
        s = survey_angles(stream.acc, stream.mag)
    inc, azi, gtf, mtf = DirectSurvey(reference.declination_deg).angles(s)
    unusable = (stream.flags & (FLAG_NAN | FLAG_SATURATED)) != 0
    vertical = inc < np.radians(settings.vertical_inc_deg)
    along = along_field(inc, s["azi_mag"], np.radians(reference.dip_deg), settings.along_field_deg)
    tol = QCTolerances()
    with np.errstate(invalid="ignore"):
        moving = ~unusable & ~np.all(np.abs(stream.gyr) < REST_RATE_RAD_S, axis=1)  # NaN: not shown at rest
        static = ((np.abs(s["gtotal"] - reference.gravity) <= tol.gravity_mg * MG)
                  & (np.abs(s["btotal"] - reference.total_ut) * 1000.0 <= tol.total_field_nt)
                  & (np.abs(np.degrees(s["dip"]) - reference.dip_deg) <= tol.dip_deg))
    qc_fail = ~unusable & ~static
    deg = [np.where(unusable, np.nan, np.degrees(x)) for x in (inc, azi, gtf, mtf)]
    deg[1] = np.where(vertical, np.nan, deg[1])
    deg[2] = np.where(vertical, np.nan, deg[2])
    deg[3] = np.where(along, np.nan, deg[3])
    status = join_status(flag_reasons(stream.flags), np.where(vertical & ~unusable, "near_vertical", ""),
                         np.where(along & ~unusable, "along_field", ""), np.where(moving, "not_at_rest", ""),
                         np.where(qc_fail, "qc_fail", ""))
    return SurveyResult(
        time=stream.time, inc=deg[0], azi=deg[1], gtf=deg[2], mtf=deg[3], status=status,
        md=stream.md, method="direct", reference=reference,
    )

"""Memory-data processing: the attitude filter run forward and backward, fused per sample.

A real-time filter knows at time t only the samples up to t, so just after a start, a gap or
a change of attitude its error is as large as the few samples it has seen allow. Recorded
(memory) data have the future too. This stage runs KF1 (:mod:`.kf1`) twice, forward over the
stream and backward over the time-reversed stream (gyro negated), and fuses the two
estimates at every sample as independent measurements of the attitude (two-filter smoother):

    δ = Log(q_f⁻¹ ⊗ q_b),   δ_s = P_f (P_f + P_b)⁻¹ δ,   q_s = q_f ⊗ Exp(δ_s),
    P_s = P_f − P_f (P_f + P_b)⁻¹ P_f

with P the body-frame attitude-error covariances. Every sample then draws on all samples the
gyro links it to, which is what the whole-run bound of :mod:`nearbit.evaluation.bound`
assumes, and no row is left in warm-up. Beyond the seed (which is real time only).

The fluxgates are corrected by M8 in the forward pass; rows before its first fit take that
first fit (in memory data it is known). M2 pre-filters the accelerometers in each direction
(forward for the forward pass, backward for the backward one); KF3 is not needed (the
smoothed attitude already uses every sample; the constant-curvature model adds nothing
between stations in time); GTF and MTF come from the smoothed attitude.
"""
from __future__ import annotations

import numpy as np

from ..conventions.rotations import angles_from_quat, dcm_from_quat, quat_from_rotvec, quat_multiply, \
    quat_conjugate, rotvec_from_quat, quat_normalize
from ..streams.results import SurveyResult, join_status
from ..streams.stream import FLAG_GAP, ReferenceField, SensorStream, flag_reasons
from .accel_assist import FluxgateAssistedAccel
from .kf1 import AttitudeEKF, angle_sigmas
from .pipeline import PaperPipeline, PaperSettings, _usable
from .toolface import along_field, near_vertical

TWO_PI = 2.0 * np.pi


def fuse_two_filters(q_f, p_f, q_b, p_b):
    """Per-sample fusion of forward and backward attitude estimates (see module docstring).
    Rows where one side is missing (NaN) take the other."""
    n = len(q_f)
    q = np.full((n, 4), np.nan)
    p = np.full((n, 3, 3), np.nan)
    have_f = np.isfinite(q_f).all(axis=1) & np.isfinite(p_f).all(axis=(1, 2))
    have_b = np.isfinite(q_b).all(axis=1) & np.isfinite(p_b).all(axis=(1, 2))
    both = have_f & have_b
    only_f = have_f & ~have_b
    only_b = have_b & ~have_f
    q[only_f], p[only_f] = q_f[only_f], p_f[only_f]
    q[only_b], p[only_b] = q_b[only_b], p_b[only_b]
    if both.any():
        qf, pf, qb, pb = q_f[both], p_f[both], q_b[both], p_b[both]
        delta = rotvec_from_quat(quat_multiply(quat_conjugate(qf), qb))
        s = pf + pb
        gain = np.linalg.solve(s, np.swapaxes(pf, 1, 2))  # (P_f + P_b)⁻¹ P_fᵀ
        gain = np.swapaxes(gain, 1, 2)  # P_f (P_f + P_b)⁻¹
        ds = np.einsum("nij,nj->ni", gain, delta)
        q[both] = quat_normalize(quat_multiply(qf, quat_from_rotvec(ds)))
        ps = pf - np.einsum("nij,njk->nik", gain, pf)
        p[both] = 0.5 * (ps + np.swapaxes(ps, 1, 2))
    return q, p


def process_offline(stream: SensorStream, reference: ReferenceField, accel_offset_m=(0.0, 0.0),
                    settings: PaperSettings | None = None) -> SurveyResult:
    """Survey angles of recorded data with the forward-backward attitude smoother."""
    s = settings or PaperSettings.nearbit()
    pipe = PaperPipeline(reference, accel_offset_m, s)
    t = stream.time
    acc, mag, gyr = _usable(stream.acc, stream.mag, stream.gyr, stream.flags)
    mag_c, corr, valid = pipe.magnetic.batch(t, mag, gyr[:, 2], (stream.flags & FLAG_GAP) != 0)
    if valid.any() and not valid[0]:
        # rows before the first fit: apply that fit (memory data know it)
        k = int(np.argmax(valid))
        ox, oy, sx, sy = corr[k]
        early = np.arange(len(t)) < k
        mag_c[early, 0] = (mag[early, 0] - ox) * sx
        mag_c[early, 1] = (mag[early, 1] - oy) * sy
        corr[early] = corr[k]
        valid[early] = True
    # a radial fluxgate found dead: KF1 must not use the fluxgates on those rows (as online)
    dead = pipe.magnetic.dead_rows.copy()
    if dead.any():
        first = int(np.argmax(dead))
        if not valid[:first].any():
            # no live fit before it was found: the axis was dead from the start (memory data
            # know it), its first revolutions too
            dead[:first] = True
        mag_c = np.where(dead[:, None], np.nan, mag_c)
    acc_c = pipe.rotation.batch(acc, gyr, t)
    gap = (stream.flags & FLAG_GAP) != 0

    # M2 as a pre-filter in each direction (it is causal: run it backward for the backward pass)
    acc_f = FluxgateAssistedAccel(s.accel_assist).batch(acc_c, mag_c, gyr, t)
    s = pipe.s  # the pipeline's copy (the reference's dip σ applied)
    fwd = AttitudeEKF(pipe.m_n, reference.gravity, s.kf1)
    # a change of the interference correction reopens KF1 as online (heading, toolface, the
    # axial bias, the disturbance tests); rows before the first fit already carry it
    _, reopen = pipe._mag_state(corr, valid, gyr[:, 2])
    q_f, p_f, st_f, _ = fwd.batch(t, gyr, acc_f, mag_c, acc_raw=acc_c, gap=gap, reopen=reopen)
    # backward: reversed time, negated gyro; a gap flagged on row k (step k−1 → k) belongs to
    # row k−1 in reverse order
    r = slice(None, None, -1)
    gap_b = np.zeros_like(gap)
    gap_b[:-1] = gap[1:]
    # likewise a correction that changed at row k changed between k − 1 and k
    reopen_b = np.zeros_like(reopen)
    reopen_b[:-1] = reopen[1:]
    bwd = AttitudeEKF(pipe.m_n, reference.gravity, s.kf1)
    acc_b = FluxgateAssistedAccel(s.accel_assist).batch(acc_c[r], mag_c[r], -gyr[r], -t[r])
    q_b, p_b, st_b, _ = bwd.batch(-t[r], -gyr[r], acc_b, mag_c[r], acc_raw=acc_c[r], gap=gap_b[r],
                                  reopen=reopen_b[r])
    q_b, p_b, st_b = q_b[r], p_b[r], st_b[r]

    q, p = fuse_two_filters(q_f, p_f, q_b, p_b)
    inc, azi, gtf = angles_from_quat(q)
    hm = np.einsum("nji,j->ni", dcm_from_quat(q), pipe.m_n)
    mtf = np.mod(np.arctan2(hm[:, 0], hm[:, 1]), TWO_PI)
    sig = angle_sigmas(q, p, pipe.m_n, tilt_floor_rad=s.accel_bias_ms2 / reference.gravity)
    vertical = near_vertical(inc, sig[:, 0], s.toolface.vertical_inc_deg)
    along = along_field(inc, azi - np.radians(reference.declination_deg), np.radians(reference.dip_deg),
                        s.toolface.along_field_deg)
    have = np.isfinite(q).all(axis=1)
    # a heading exists where either pass has one (a pass aligned on gravity alone has none)
    heading = (np.isfinite(q_f).all(axis=1) & (st_f != "no_heading")) | (np.isfinite(q_b).all(axis=1)
                                                                        & (st_b != "no_heading"))
    no_heading = have & ~heading
    along &= ~no_heading

    # a fluxgate reading either pass rejected as disturbed gave that pass no heading: say so
    disturbed = (st_f == "mag_disturbed") | (st_b == "mag_disturbed")
    status = join_status(flag_reasons(stream.flags), np.where(~have, "no_estimate", ""),
                         np.where(have & disturbed, "mag_disturbed", ""), np.where(no_heading, "no_heading", ""),
                         np.where(have & vertical, "near_vertical", ""), np.where(have & along, "along_field", ""),
                         np.where(dead, "mag_dead_axis", ""))
    deg = np.degrees
    res = SurveyResult(
        time=t, inc=deg(inc), azi=np.where(vertical | no_heading, np.nan, deg(azi)),
        gtf=np.where(vertical, np.nan, deg(gtf)), mtf=np.where(along | no_heading, np.nan, deg(mtf)), status=status, md=_depth(pipe, stream, inc), method="nearbit-offline",
        reference=reference,
        extra={
            "inc_sigma_deg": deg(sig[:, 0]), "azi_sigma_deg": deg(sig[:, 1]), "gtf_sigma_deg": deg(sig[:, 2]),
            "mtf_sigma_deg": deg(sig[:, 3]),
            "mag_offset_x_ut": corr[:, 0], "mag_offset_y_ut": corr[:, 1], "mag_scale_x": corr[:, 2],
            "mag_scale_y": corr[:, 3], "mag_corrected": valid.astype(np.int8),
        },
    )
    return res


def _depth(pipe, stream, inc):
    """Measured depth for memory data: a known md channel interpolated linearly in time
    between its samples (the depth tally is what the rig knows); NaN without one."""
    if stream.md is None or not np.isfinite(stream.md).any():
        return None
    md = stream.md
    ok = np.isfinite(md)
    out = np.interp(stream.time, stream.time[ok], md[ok])
    out[stream.time < stream.time[ok][0]] = np.nan
    out[stream.time > stream.time[ok][-1]] = np.nan
    return out

"""M4 / KF1: the quaternion attitude EKF (seed §2.1, eq. 5-12).

State: the attitude quaternion q (tool to NED, Hamilton, scalar first) and the gyro bias b.
Propagation by the three gyros, q̇ = ½ q ⊗ (0, ω − b); update with the fluxgate and
accelerometer readings predicted through C_bnᵀ:

    h(q) = [C_bn(q)ᵀ m_n ; C_bn(q)ᵀ (0, 0, g)]         (eq. 7, six readings)

Deviations from the printed equations, each for a reason given in SEED-NOTES.md:

* eq. (5)/(8) lack the ½ of q̇ = ½ Ω(ω) q, and the first-order step (I + t_s Ω) is not a
  rotation at 1-12° per sample; the step here is the exact exponential
  q(k) = q(k−1) ⊗ Exp(ω̄ t_s), ω̄ the mean of the two gyro samples bounding the step.
* eq. (7): C_bnᵀ (navigation to tool) predicts the readings; the stray "0" row is dropped.
* The filter is the multiplicative (error-state) form of the quaternion EKF: the covariance is
  kept on the 3-vector attitude error δθ (q_true = q ⊗ Exp(δθ)) plus the gyro-bias error, 6×6
  in all. A 4×4 covariance on q itself is singular along the norm and drifts off the unit
  sphere; the error-state form keeps q normalised and P positive (Joseph update).
  H = [[ĥ_m×], 0; [ĥ_g×], 0] since C_trueᵀ v = ĥ + ĥ × δθ. The error transition over a step
  is the exact rotation Exp(−[ω̄ t_s ×]), not I − [ω×] t_s (the trap of a spinning tool).
* eq. (9)-(12) are aerospace roll/yaw formulas; angles come from C_bn by the ISCWSA read-back
  of CONVENTIONS.md. MTF is that of the field predicted by the estimate, atan2(ĥ_mx, ĥ_my).
* The accelerometers' measurement noise is the sensor specification plus the vibration
  measured on the fly: an exponentially weighted mean square of the accelerometer innovation
  per axis (time constant ``vibration_tc_s``), so 0.1 g and 3 g of vibration are both weighted
  right without tuning. Lateral shocks beyond ``gate_sigma`` are not used.
* The filter starts from an alignment, not from a guess: over the first ``align_s`` seconds
  the readings are de-rotated into the first sample's frame with the gyro and averaged, and
  the attitude is solved from the mean field (exact) and mean gravity (TRIAD, field first).
  Its covariance starts honest (the averaged vibration), so the EKF does not collapse along a
  wrong linearisation.
"""
from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from .._core import HAVE_KF1 as HAVE_CORE
from .._core import kf1_batch as _core_batch
from .._core import kf1_update as _core_update
from ..conventions.rotations import angles_from_quat, dcm_from_quat, quat_from_dcm, quat_multiply, quat_normalize

DEG = np.pi / 180.0


def _use_core():
    """The compiled core (nearbit/_core/nb_kf1.c) runs ``update`` and ``batch`` when it was built
    (HAVE_CORE) and NEARBIT_PURE_PYTHON is not set to a non-empty value; else the Python code
    below, the reference, does. Either way the state lives in this object's attributes (the
    core reads them and writes them back), so the two paths, and update and batch, mix freely."""
    return HAVE_CORE and not os.environ.get("NEARBIT_PURE_PYTHON")


@dataclass
class AttitudeFilterSettings:
    """Sensor specification and tuning of KF1 (units in the names).

    gyro_noise_dps: white noise σ of one gyro sample. gyro_bias_dps: 1σ of the initial bias.
    gyro_bias_walk_dps_per_sqrt_s: bias random walk. accel_noise_ms2: sensor noise floor.
    mag_noise_ut: fluxgate noise plus what the interference correction leaves (a floor).
    vibration_tc_s: time constant of the on-the-fly vibration estimate. align_s: alignment
    window (at least). align_target_deg / align_max_s: the alignment goes on past align_s
    until the averaged accelerometer pins the attitude to about align_target_deg
    (σ_vib/(g·√N)), at most align_max_s: under heavy vibration at a low rate a 2 s average
    leaves the EKF tens of degrees off in its weak direction, which it then linearises
    about. align_wait_s: how long the alignment waits for a trusted fluxgate reading (the
    interference correction's first fit) before aligning on what it has. gate_sigma:
    innovations beyond this many σ on any accelerometer axis are shocks. reopen_deg: 1σ the
    attitude covariance is reopened to when the fluxgate model changes under the filter
    (a new interference correction). axial_mag_bias_ut: 1σ prior of an axial (drill-string)
    fluxgate bias estimated as a seventh state (0 = not estimated, the paper's model). The
    radial fluxgates' offsets are M8's job; the axial one no revolution can show, but the
    known field (F, dip) and gravity make it observable. rephase_deg: 1σ about the axis after
    the toolface is re-phased from the fluxgates following a gap.
    """

    gyro_noise_dps: float = 0.05
    gyro_bias_dps: float = 0.2
    gyro_bias_walk_dps_per_sqrt_s: float = 1e-4
    accel_noise_ms2: float = 0.01
    mag_noise_ut: float = 0.3
    vibration_tc_s: float = 1.0
    align_s: float = 2.0
    align_wait_s: float = 20.0
    gate_sigma: float = 4.0
    reopen_deg: float = 10.0
    axial_mag_bias_ut: float = 0.0
    rephase_deg: float = 5.0
    align_target_deg: float = 3.0
    align_max_s: float = 10.0


def _qmul(p, q):
    """Hamilton product of two 4-sequences (scalar code: this is the per-sample path)."""
    p0, p1, p2, p3 = p
    q0, q1, q2, q3 = q
    return np.array([
        p0 * q0 - p1 * q1 - p2 * q2 - p3 * q3,
        p0 * q1 + p1 * q0 + p2 * q3 - p3 * q2,
        p0 * q2 - p1 * q3 + p2 * q0 + p3 * q1,
        p0 * q3 + p1 * q2 - p2 * q1 + p3 * q0,
    ])


def _qnorm(q):
    n = np.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    return q / n if q[0] >= 0.0 else -q / n


def _dcm(q):
    """C_bn(q), eq. (1), scalar code."""
    q0, q1, q2, q3 = q
    return np.array([
        [q0 * q0 + q1 * q1 - q2 * q2 - q3 * q3, 2.0 * (q1 * q2 - q0 * q3), 2.0 * (q1 * q3 + q0 * q2)],
        [2.0 * (q1 * q2 + q0 * q3), q0 * q0 - q1 * q1 + q2 * q2 - q3 * q3, 2.0 * (q2 * q3 - q0 * q1)],
        [2.0 * (q1 * q3 - q0 * q2), 2.0 * (q2 * q3 + q0 * q1), q0 * q0 - q1 * q1 - q2 * q2 + q3 * q3],
    ])


def _exp_quat(vx, vy, vz):
    a = np.sqrt(vx * vx + vy * vy + vz * vz)
    if a < 1e-8:
        return np.array([1.0 - a * a / 8.0, 0.5 * vx, 0.5 * vy, 0.5 * vz])
    s = np.sin(0.5 * a) / a
    return np.array([np.cos(0.5 * a), s * vx, s * vy, s * vz])


def _rot_from_vec(vx, vy, vz):
    """Rotation matrix Exp([v×]) (Rodrigues)."""
    a = np.sqrt(vx * vx + vy * vy + vz * vz)
    k = np.array([[0.0, -vz, vy], [vz, 0.0, -vx], [-vy, vx, 0.0]])
    if a < 1e-8:
        return np.eye(3) + k + 0.5 * k @ k
    return np.eye(3) + (np.sin(a) / a) * k + ((1.0 - np.cos(a)) / (a * a)) * (k @ k)


def _skew_into(out, v):
    out[0, 0] = 0.0
    out[0, 1] = -v[2]
    out[0, 2] = v[1]
    out[1, 0] = v[2]
    out[1, 1] = 0.0
    out[1, 2] = -v[0]
    out[2, 0] = -v[1]
    out[2, 1] = v[0]
    out[2, 2] = 0.0


def triad(field_body, gravity_body, field_nav, gravity_nav):
    """C_bn from two vector pairs, the first (field) exact, the second fixing the rotation
    about it (TRIAD)."""
    def frame(a, b):
        t1 = a / np.linalg.norm(a)
        t2 = np.cross(a, b)
        t2 /= np.linalg.norm(t2)
        return np.column_stack([t1, t2, np.cross(t1, t2)])

    return frame(field_nav, gravity_nav) @ frame(field_body, gravity_body).T


class AttitudeEKF:
    """Streaming KF1. ``update(t, gyr, acc, mag, acc_raw=None)`` per sample returns True when
    an estimate exists (after the alignment); ``q``, ``P`` and ``status`` hold the state.
    ``batch`` runs the same recursion over arrays and returns quaternions, the attitude
    covariance blocks and a status per sample."""

    def __init__(self, field_ned_ut, gravity=9.80665, settings: AttitudeFilterSettings = AttitudeFilterSettings()):
        self.s = settings
        self.m_n = np.asarray(field_ned_ut, float)
        self.g_n = np.array([0.0, 0.0, float(gravity)])
        self.g = float(gravity)
        self.q = np.array([1.0, 0.0, 0.0, 0.0])
        self.bias = np.zeros(3)
        self.mag_bias_z = 0.0
        self.P = np.zeros((7, 7))
        self.aligned = False
        self.status = "warm_up"
        # alignment accumulators
        self._q_rel = np.array([1.0, 0.0, 0.0, 0.0])
        self._sum_g = np.zeros(3)
        self._sum_b = np.zeros(3)
        self._sum_gg = 0.0
        self._n_align = 0
        self._t0 = np.nan
        self._t_prev = np.nan
        self._w_prev = np.full(3, np.nan)
        self._vib = np.full(3, np.nan)
        # work arrays (no allocation in the update's linear algebra beyond numpy temporaries)
        self._H = np.zeros((6, 7))
        self._R = np.zeros((6, 6))
        self._phi = np.eye(7)
        self._eye = np.eye(7)
        self.n_gated = 0

    # ------------------------------------------------------------------ propagation
    def _mean_rate(self, gyr):
        ok = np.isfinite(gyr).all()
        if ok and np.isfinite(self._w_prev).all():
            w = 0.5 * (gyr + self._w_prev)
        elif ok:
            w = gyr
        else:
            w = self._w_prev if np.isfinite(self._w_prev).all() else np.zeros(3)
        if ok:
            self._w_prev = np.array(gyr, float)
        return w, ok

    def _propagate(self, w, dt, gyro_ok, gap):
        wb = w - self.bias
        vx, vy, vz = wb * dt
        self.q = _qnorm(_qmul(self.q, _exp_quat(vx, vy, vz)))
        phi = self._phi
        phi[:3, :3] = _rot_from_vec(-vx, -vy, -vz)
        phi[:3, 3:6] = -dt * np.eye(3)
        q_th = (self.s.gyro_noise_dps * DEG * dt) ** 2
        q_b = (self.s.gyro_bias_walk_dps_per_sqrt_s * DEG) ** 2 * dt
        self.P = phi @ self.P @ phi.T
        self.P[0, 0] += q_th
        self.P[1, 1] += q_th
        self.P[2, 2] += q_th
        self.P[3, 3] += q_b
        self.P[4, 4] += q_b
        self.P[5, 5] += q_b
        if not gyro_ok or gap:
            # the rotation over this step is not known: open the attitude, mostly about z
            self.P[2, 2] += (np.pi * dt) ** 2 + 0.01
            self.P[0, 0] += (0.05 * dt) ** 2
            self.P[1, 1] += (0.05 * dt) ** 2

    def _rephase(self, mag):
        """After a gap (or a step without gyro) the string's rotation over it is unknown, and
        an EKF linearised about a toolface that may be 180° off does not come back. The
        fluxgates' radial phase gives the rotation about the axis directly: turn the estimate
        about body z so that the predicted radial field points where the measured one does,
        and let the covariance about z start from a few degrees."""
        c = _dcm(self.q)
        hm = c.T @ self.m_n
        floor = 0.1 * np.sqrt(self.m_n @ self.m_n)
        if np.hypot(hm[0], hm[1]) < floor or np.hypot(mag[0], mag[1]) < floor:
            return  # axis along the field: the radial phase is not defined
        d = np.arctan2(hm[1], hm[0]) - np.arctan2(mag[1], mag[0])
        self.q = _qnorm(_qmul(self.q, (np.cos(0.5 * d), 0.0, 0.0, np.sin(0.5 * d))))
        self.P[2, :] = 0.0
        self.P[:, 2] = 0.0
        self.P[2, 2] = (self.s.rephase_deg * DEG) ** 2

    # ------------------------------------------------------------------ alignment
    def _accumulate_alignment(self, w, dt, acc, mag):
        if self._n_align > 0:
            vx, vy, vz = w * dt
            self._q_rel = _qnorm(_qmul(self._q_rel, _exp_quat(vx, vy, vz)))
        if np.isfinite(acc).all() and np.isfinite(mag).all():
            c = _dcm(self._q_rel)  # current tool frame -> first sample's frame
            self._sum_g += c @ acc
            self._sum_b += c @ mag
            self._sum_gg += float(acc @ acc)
            self._n_align += 1

    def _align_sigma(self):
        """1σ (rad) the accumulated accelerometer average pins the attitude to."""
        n = self._n_align
        g0 = self._sum_g / n
        var_total = max(self._sum_gg / n - float(g0 @ g0), 3 * self.s.accel_noise_ms2**2)
        return np.sqrt(var_total / 3.0 / n) / self.g

    def _finish_alignment(self):
        n = self._n_align
        g0 = self._sum_g / n
        b0 = self._sum_b / n
        c0 = triad(b0, g0, self.m_n, self.g_n)
        q0 = quat_from_dcm(c0)
        self.q = _qnorm(_qmul(q0, self._q_rel))
        # per-axis vibration variance from the spread of |acc|² about g²
        var_total = max(self._sum_gg / n - float(g0 @ g0), 3 * self.s.accel_noise_ms2**2)
        self._vib[:] = var_total / 3.0
        sig = np.sqrt(self._vib[0] / n) / self.g
        s_att = min(max(3.0 * sig, 2.0 * DEG), 30.0 * DEG)
        self.P[:] = 0.0
        self.P[0, 0] = self.P[1, 1] = self.P[2, 2] = s_att**2
        sb = (self.s.gyro_bias_dps * DEG) ** 2
        self.P[3, 3] = self.P[4, 4] = self.P[5, 5] = sb
        self.P[6, 6] = self.s.axial_mag_bias_ut**2
        self.aligned = True

    # ------------------------------------------------------------------ update
    def _measure(self, acc, mag, acc_raw, use_acc, use_mag):
        c = _dcm(self.q)
        hm = c.T @ self.m_n
        hm_field = hm.copy()
        hm[2] += self.mag_bias_z
        hg = c[2] * self.g
        H = self._H
        H[:] = 0.0
        _skew_into(H[0:3, 0:3], hm_field)
        _skew_into(H[3:6, 0:3], hg)
        H[2, 6] = 1.0
        R = self._R
        R[:] = 0.0
        rm = self.s.mag_noise_ut**2
        rows = []
        if use_mag:
            R[0, 0] = R[1, 1] = R[2, 2] = rm
            rows += [0, 1, 2]
        if use_acc:
            # vibration from the raw accelerometer innovation (before any pre-filter)
            e_raw = (acc_raw if acc_raw is not None else acc) - hg
            # at most a fifth per sample: after a gap dt/tc is large, and one sample must
            # never replace the estimate (its own square would then be its noise)
            lam = min(0.2, self._dt / self.s.vibration_tc_s)
            floor = self.s.accel_noise_ms2**2
            gate = self.s.gate_sigma**2
            vib = self._vib
            r_acc = np.maximum(vib, floor)
            e2 = e_raw * e_raw
            shock = bool(np.any(e2 > gate * r_acc))
            # the vibration estimate always learns (clipped, so a shock moves it little and an
            # underestimate cannot lock every later sample out)
            vib += lam * (np.minimum(e2, gate * r_acc) - vib)
            if shock:
                self.n_gated += 1
            else:
                # R from the estimate before this sample, so a sample does not weigh itself
                R[3, 3], R[4, 4], R[5, 5] = r_acc
                rows += [3, 4, 5]
        if not rows:
            return False
        z = np.concatenate([mag - hm, acc - hg])
        if len(rows) == 6:
            Hs, Rs, zs = H, R, z
        else:
            idx = np.array(rows)
            Hs = H[idx]
            Rs = R[np.ix_(idx, idx)]
            zs = z[idx]
        P = self.P
        PHt = P @ Hs.T
        S = Hs @ PHt + Rs
        K = np.linalg.solve(S, PHt.T).T
        dx = K @ zs
        ikh = self._eye - K @ Hs
        self.P = ikh @ P @ ikh.T + K @ Rs @ K.T
        self.P = 0.5 * (self.P + self.P.T)
        self.q = _qnorm(_qmul(self.q, _exp_quat(dx[0], dx[1], dx[2])))
        self.bias += dx[3:6]
        self.mag_bias_z += dx[6]
        return True

    def reopen(self):
        """The fluxgate model changed (new interference correction): reopen the attitude
        covariance so the filter moves to the corrected readings instead of bending the bias."""
        if not self.aligned:
            return
        s2 = (self.s.reopen_deg * DEG) ** 2
        for i in range(3):
            self.P[i, i] = max(self.P[i, i], s2)
        sb = (self.s.gyro_bias_dps * DEG) ** 2
        for i in range(3, 6):
            self.P[i, i] = max(self.P[i, i], sb)

    def update(self, t, gyr, acc, mag, acc_raw=None, gap=False, mag_trusted=True):
        """Process one sample at time t (s): gyr rad/s, acc m/s² (the update's input), mag µT,
        acc_raw: accelerometer before any pre-filter (for the vibration estimate);
        mag_trusted: False while the fluxgates still await their interference correction."""
        if _use_core():
            return _core_update(self, t, gyr, acc, mag, acc_raw, gap, mag_trusted)
        dt = 0.0 if not np.isfinite(self._t_prev) else t - self._t_prev
        self._t_prev = t
        self._dt = dt if dt > 0 else 1e-3
        w, gyro_ok = self._mean_rate(np.asarray(gyr, float))
        if not self.aligned:
            if not np.isfinite(self._t0):
                self._t0 = t
                self._t_first = t
            if not mag_trusted and t - self._t_first < self.s.align_wait_s:
                # restart the window: align on corrected fluxgates only
                self._t0 = t
                self._n_align = 0
                self._sum_g[:] = 0.0
                self._sum_b[:] = 0.0
                self._sum_gg = 0.0
                self._q_rel[:] = (1.0, 0.0, 0.0, 0.0)
                self.status = "warm_up"
                return False
            self._accumulate_alignment(w, dt, acc, mag)
            span = t - self._t0
            if span >= self.s.align_s and self._n_align >= 3 and (
                    span >= self.s.align_max_s or self._align_sigma() <= self.s.align_target_deg * DEG):
                self._finish_alignment()
                self.status = "ok"
                return True
            self.status = "warm_up"
            return False
        self._propagate(w, dt, gyro_ok, gap)
        if (gap or not gyro_ok) and np.isfinite(mag).all():
            self._rephase(mag)
        use_acc = bool(np.isfinite(acc).all())
        use_mag = bool(np.isfinite(mag).all())
        updated = self._measure(acc, mag, acc_raw, use_acc, use_mag)
        self.status = "ok" if updated else "predicted"
        return True

    def angles(self):
        """(I, A, GTF, MTF) in radians of the current estimate."""
        inc, azi, gtf = angles_from_quat(self.q)
        c = dcm_from_quat(self.q)
        hm = c.T @ self.m_n
        return float(inc), float(azi), float(gtf), float(np.mod(np.arctan2(hm[0], hm[1]), 2 * np.pi))

    def batch(self, time, gyr, acc, mag, acc_raw=None, gap=None, mag_trusted=None, reopen=None):
        """Run over arrays. Returns (q (n, 4) NaN before alignment, P_att (n, 3, 3),
        status (n,) object, vibration variance per axis (n, 3) in (m/s²)²)."""
        if _use_core():
            return _core_batch(self, time, gyr, acc, mag, acc_raw, gap, mag_trusted, reopen)
        n = len(time)
        qs = np.full((n, 4), np.nan)
        ps = np.full((n, 3, 3), np.nan)
        vib = np.full((n, 3), np.nan)
        status = np.empty(n, dtype=object)
        for k in range(n):
            if reopen is not None and reopen[k]:
                self.reopen()
            have = self.update(time[k], gyr[k], acc[k], mag[k],
                               None if acc_raw is None else acc_raw[k],
                               False if gap is None else bool(gap[k]),
                               True if mag_trusted is None else bool(mag_trusted[k]))
            status[k] = self.status
            if have:
                qs[k] = self.q
                ps[k] = self.P[:3, :3]
                vib[k] = self._vib
        return qs, ps, status, vib


def angle_sigmas(q, p_att, field_ned_ut, eps=1e-6):
    """1σ (rad) of inclination, azimuth, GTF and MTF from the attitude covariance, by the
    Jacobian of the angles with respect to the body-frame error δθ (finite differences,
    vectorised). Rows with NaN q give NaN."""
    from ..conventions.rotations import quat_from_rotvec

    q = np.asarray(q, float)
    ok = np.isfinite(q).all(axis=1)
    out = np.full((len(q), 4), np.nan)
    if not ok.any():
        return out
    qq = q[ok]
    m_n = np.asarray(field_ned_ut, float)

    def ang(qx):
        i, a, g = angles_from_quat(qx)
        hm = np.einsum("nji,j->ni", dcm_from_quat(qx), m_n)
        return np.stack([i, a, g, np.arctan2(hm[:, 0], hm[:, 1])], axis=-1)

    base = ang(qq)
    jac = np.empty((len(qq), 4, 3))
    for j in range(3):
        d = np.zeros((len(qq), 3))
        d[:, j] = eps
        diff = ang(quat_multiply(qq, quat_from_rotvec(d))) - base
        diff[:, 1:] = np.mod(diff[:, 1:] + np.pi, 2 * np.pi) - np.pi
        jac[:, :, j] = diff / eps
    cov = np.einsum("nij,njk,nlk->nil", jac, p_att[ok], jac)
    out[ok] = np.sqrt(np.maximum(np.einsum("nii->ni", cov), 0.0))
    return out

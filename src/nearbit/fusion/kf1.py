"""M4 / KF1: the quaternion attitude EKF (seed §2.1, eq. 5-12).

State: the attitude quaternion q (tool to NED, Hamilton, scalar first), the gyro bias b, the
axial fluxgate bias and the error of the reference dip.
Propagation by the three gyros, q̇ = ½ q ⊗ (0, ω − b); update with the fluxgate and
accelerometer readings predicted through C_bnᵀ:

    h(q) = [C_bn(q)ᵀ m_n ; C_bn(q)ᵀ (0, 0, g)]         (eq. 7, six readings)

Deviations from the printed equations, each for a reason given in docs/seed-deviations.md:

* eq. (5)/(8) lack the ½ of q̇ = ½ Ω(ω) q, and the first-order step (I + t_s Ω) is not a
  rotation at 1-12° per sample; the step here is the exact exponential
  q(k) = q(k−1) ⊗ Exp(ω̄ t_s), ω̄ the mean of the two gyro samples bounding the step
  (``gyro_step_weight`` 0.5), or the sample alone (1) where a sample is the mean rate over
  the interval before it, as a MEMS IMU's output is: on BROAD's trials the trapezoid put the
  estimate half a sample later than VQF's (1.25 against 0.75 samples behind the truth).
* eq. (7): C_bnᵀ (navigation to tool) predicts the readings; the stray "0" row is dropped.
* The filter is the multiplicative (error-state) form of the quaternion EKF: the covariance is
  kept on the 3-vector attitude error δθ (q_true = q ⊗ Exp(δθ)) plus the gyro-bias error, the
  axial fluxgate bias and the dip error, 8×8 in all. A 4×4 covariance on q itself is singular
  along the norm and drifts off the unit sphere; the error-state form keeps q normalised and P
  positive (Joseph update). H_m = [[ĥ_m×], 0, e_z, C_bnᵀ ∂m_n/∂θ], H_g = [[ĥ_g×], 0, 0, 0]
  since C_trueᵀ v = ĥ + ĥ × δθ. The error transition over a step
  is the exact rotation Exp(−[ω̄ t_s ×]), not I − [ω×] t_s (the trap of a spinning tool).
* eq. (9)-(12) are aerospace roll/yaw formulas; angles come from C_bn by the ISCWSA read-back
  of docs/conventions.md. MTF is that of the field predicted by the estimate, atan2(ĥ_mx, ĥ_my).
* The accelerometers' measurement noise is the sensor specification plus the vibration
  measured on the fly: an exponentially weighted mean square of the accelerometer innovation
  per axis (time constant ``vibration_tc_s``), so 0.1 g and 3 g of vibration are both weighted
  right without tuning. Lateral shocks beyond ``gate_sigma`` are not used.
* ``noise_of_assisted_reading`` (off by default; on in the hand-held IMU profile of
  ``benchmarks/broad_imu.toml``) learns that noise from M2's gyro-carried average instead of
  the raw reading. Counting each averaged sample as independent at the average's own spread
  over-weights it by about the average's length, knowingly: it pairs with a gyro whose error
  under real motion the white-noise model does not carry (on BROAD's fast translation the gyro
  alone, from the true attitude with the rest bias removed, drifts 7.7° in 100 s, about 60
  times its model). The honest pair, a scale-factor process noise along the rate with the
  average's noise scaled to its length, was tried: without fluxgates it was as accurate
  (trials 03 and 30: 0.57° and 1.62°), with them it diverged (the innovation, which then holds
  the filter's own tilt error, fed the noise estimate: 20° on trial 30).
* Beyond the seed, the fluxgates are used only while they read the reference field
  (:meth:`AttitudeEKF._mag_check`: total field, dip and innovation tests; a rejected reading
  leaves heading and toolface to the gyro and the row says ``mag_disturbed``), and even then
  they sharpen inclination no further than the reference dip is known: the dip's error is an
  eighth error state with prior ``mag_dip_sigma_deg`` (or the reference's own
  ``dip_sigma_deg``). The fluxgates update first, then the accelerometers, each a Joseph
  update linearised about the estimate the previous one left.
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
from ..conventions.rotations import angles_from_quat, dcm_from_quat, quat_from_dcm, quat_multiply
from ..settings import Settings, setting
from .stage import StageState, restore_fields, snapshot
from .toolface import VERTICAL_SIGMAS

DEG = np.pi / 180.0
#: the alignment's attitude 1σ is at least this (deg): the accelerometer biases no state
#: estimates and the EKF's first linearisation
_ALIGN_SIGMA_MIN_DEG = 2.0
_NAN3 = np.full(3, np.nan)

#: error states: attitude 3, gyro bias 3, axial fluxgate bias 1, reference dip 1
NX = 8
#: below this sin I the fluxgates correct only the rotation about the vertical (3°)
_SIN_VERTICAL = float(np.sin(3.0 * DEG))


def _use_core():
    """The compiled core (nearbit/_core/nb_kf1.c) runs ``update`` and ``batch`` when it was built
    (HAVE_CORE) and NEARBIT_PURE_PYTHON is not set to a non-empty value; else the Python code
    below, the reference, does. Either way the state lives in this object's attributes (the
    core reads them and writes them back), so the two paths, and update and batch, mix freely."""
    return HAVE_CORE and not os.environ.get("NEARBIT_PURE_PYTHON")


@dataclass(frozen=True)
class AttitudeFilterSettings(Settings):
    """Sensor specification and tuning of KF1 (units in the names). Magnetic disturbance: see
    :meth:`AttitudeEKF._mag_check` (the mag_* tests)."""

    gyro_noise_dps: float = setting(0.05, unit="°/s", meaning="white noise σ of one gyro sample")
    gyro_bias_dps: float = setting(0.2, unit="°/s", meaning="1σ of the initial gyro bias")
    gyro_bias_walk_dps_per_sqrt_s: float = setting(
        1e-4, unit="°/s/√s", positive=True, meaning="the gyro bias' random walk")
    accel_noise_ms2: float = setting(0.01, unit="m/s²", meaning="the accelerometers' noise floor")
    mag_noise_ut: float = setting(
        0.3, unit="µT", meaning="fluxgate noise plus what the interference correction leaves (a floor)")
    vibration_tc_s: float = setting(
        1.0, unit="s", positive=True, meaning="time constant of the on-the-fly vibration estimate")
    align_s: float = setting(2.0, unit="s", positive=True, meaning="the alignment window (at least)")
    align_wait_s: float = setting(
        20.0, unit="s", meaning="how long the alignment waits for a trusted fluxgate reading (the interference "
        "correction's first fit) before aligning on what it has; when no usable fluxgate reading came in that "
        "long (a dead or absent magnetometer) it aligns on gravity alone, with the heading unknown (status "
        "'no_heading': inclination and gravity toolface, no azimuth, until a reading of the reference field "
        "fixes the heading)")
    gate_sigma: float = setting(
        4.0, unit="σ", positive=True, meaning="innovations beyond this many σ on any accelerometer axis are shocks")
    reopen_deg: float = setting(
        10.0, unit="°", meaning="1σ the attitude covariance is reopened to when the fluxgate model changes under "
        "the filter (a new interference correction)")
    axial_mag_bias_ut: float = setting(
        0.0, unit="µT", meaning="1σ prior of an axial (drill-string) fluxgate bias estimated as a seventh state "
        "(0 = not estimated, the paper's model). The radial fluxgates' offsets are M8's job; the axial one no "
        "revolution can show, but the known field (F, dip) and gravity make it observable")
    rephase_deg: float = setting(
        5.0, unit="°", meaning="1σ about the axis after the toolface is re-phased from the fluxgates following a "
        "gap")
    align_target_deg: float = setting(
        9.0, unit="°", meaning="the alignment goes on past align_s until the averaged accelerometer pins the "
        "attitude to about this (1σ, σ_vib/(g·√N) from the raw reading's spread), at most align_max_s: under "
        "heavy vibration at a low rate a 2 s average leaves the EKF tens of degrees off in its weak direction, which it then linearises about (9°: "
        "the EKF takes over at 1σ of 9° as well as at 3°, and starts sooner: the sweep at 50-100 Hz, 0.3-3 g, "
        "within a few % either way)")
    align_max_s: float = setting(
        10.0, unit="s", positive=True, meaning="the longest the alignment goes on for align_target_deg")
    mag_total_tol_ut: float = setting(
        0.3, unit="µT", meaning="survey-QC tolerance of the total field against the reference (300 nT, that of "
        "nearbit.survey.qc), widened by what the filter does not know (its tilt σ, the axial bias σ)")
    mag_dip_tol_deg: float = setting(
        0.45, unit="°", meaning="survey-QC tolerance of the dip against the reference (0.45°, that of "
        "nearbit.survey.qc), widened as mag_total_tol_ut")
    mag_gate_sigma: float = setting(
        4.0, unit="σ", meaning="a fluxgate innovation beyond this Mahalanobis distance from the filter's own "
        "prediction is not the reference field")
    mag_test_tc_s: float = setting(
        0.5, unit="s", positive=True, meaning="time constant of the low-passed total-field and dip residuals")
    mag_return_s: float = setting(
        1.0, unit="s", positive=True, meaning="how long the field must pass every test before the fluxgates are "
        "used again")
    mag_reacquire_s: float = setting(
        30.0, unit="s", positive=True, meaning="how long the field may pass QC while the innovation still fails "
        "before the heading is taken as lost and re-acquired from the fluxgates (long: a heading-only anomaly "
        "looks the same, and while σ is honest the widening gate lets the reference field back in by itself)")
    axial_refit_s: float = setting(
        5.0, unit="s", positive=True, meaning="how long a step of the axial bias must explain a field that fails "
        "QC before it is taken as a change of the string's magnetisation")
    axial_bias_min_obs: float = setting(
        0.34, meaning="the axial fluxgate bias is corrected only where the tool axis is out of the plane "
        "perpendicular to the magnetic meridian by more than this (√(1 − sin²I sin²A_m); 0.34 is "
        "sin I·|sin A_m| < 0.94, where the short-collar noise gain passes 2.9): nearer to magnetic east or west, "
        "horizontal, the bias and the heading trade (a Schmidt \"consider\" state there: its σ counts, its value "
        "is not moved)")
    mag_dip_sigma_deg: float = setting(
        0.15, unit="°", meaning="1σ of the reference dip (an eighth state, a constant): the fluxgates can tell "
        "inclination no better than the dip is known, however many samples agree, so a verified reading "
        "sharpens inclination only that far (IGRF/WMM dip: 0.1-0.2°); a reference's own dip σ replaces it")
    mag_sharpens_inclination: bool = setting(
        True, meaning="false: the fluxgates never move inclination, not even a verified reading (the gain is "
        "projected onto heading and toolface, as VQF's magnetometer corrects heading only)")
    noise_of_assisted_reading: bool = setting(
        False, meaning="true: the accelerometers' noise is learnt from the reading KF1 is given (M2's "
        "gyro-carried average), not from the reading before it. False is right for white vibration (the average "
        "then carries the raw reading's information rate); true for a MEMS IMU moved by hand, whose "
        "accelerations average out over seconds and whose gyro errs under motion far beyond its white-noise "
        "model (see the module docstring)")
    gyro_step_weight: float = setting(
        0.5, high=1.0, meaning="what a gyro sample is: a step turns by w·(this sample) + (1 − w)·(the previous "
        "one). 0.5, the trapezoid, for a rate sampled at its row's time (the simulator's); 1 for a sample that is "
        "the mean rate over the interval ending at its time (a MEMS IMU's output after its digital filter: VQF "
        "integrates so). The offline method's backward pass uses 1 − w. accel_assist.gyro_step_weight must be "
        "the same")
    mag_delay_s: float = setting(
        0.0, unit="s", low=-0.5, high=0.5, meaning="how far the fluxgate readings lag the gyros (the group delay "
        "of the fluxgates' electronics and filters, measured on the sensor package: "
        "nearbit.streams.calibration.fluxgate_delay): each reading is turned forward through the gyro by this "
        "long before it is used, m(t) = Exp(−ω δ) m_read, so that it is the field at its row's time. A rotating "
        "tool turns the field past its fluxgates at ω, and a reading δ late puts the magnetic toolface ω·δ "
        "behind (1.8° at 30 rpm for 10 ms) and fails the innovation test under fast rotation. 0: the readings "
        "are on time (the simulator's, unless its mag.delay_s is set)")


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
    covariance blocks and a status per sample (new arrays). The filter keeps its own clock (the
    time of the last sample, from ``update``'s t); ``vibration`` is the on-the-fly vibration
    estimate; ``state()`` / ``restore()`` snapshot and set the whole state, on either path
    (the compiled core reads and writes these attributes; the stage interface of
    :mod:`nearbit.fusion.pipeline`)."""

    #: the mutable state (``state()`` copies these; the attributes the compiled core reads and
    #: writes besides the settings s, m_n and g); the rest is settings and work arrays
    STATE_FIELDS = ("q", "bias", "mag_bias_z", "dip_error", "P", "aligned", "status", "_q_rel", "_sum_b",
                    "_n_align", "_sum_ga", "_sum_gga", "_n_ga", "heading_known", "_t_heading_since",
                    "_t0", "_t_first", "_t_prev", "_dt", "_w_prev", "_vib", "n_gated", "_mag_avg",
                    "_mag_avg_bz",
                    "_t_mag_bad", "_t_qc_bad", "_t_inno_good", "_t_axial_since", "n_mag_rejected",
                    "n_reacquired")

    def __init__(self, field_ned_ut, gravity=9.80665, settings: AttitudeFilterSettings = AttitudeFilterSettings()):
        self.s = settings
        self.m_n = np.asarray(field_ned_ut, float)
        self.g_n = np.array([0.0, 0.0, float(gravity)])
        self.g = float(gravity)
        self.q = np.array([1.0, 0.0, 0.0, 0.0])
        self.bias = np.zeros(3)
        self.mag_bias_z = 0.0
        self.dip_error = 0.0  # rad, the reference dip's error (state 8)
        self.P = np.zeros((NX, NX))
        self.aligned = False
        self.status = "warm_up"
        # alignment accumulators
        self._q_rel = np.array([1.0, 0.0, 0.0, 0.0])
        self._sum_b = np.zeros(3)  # the finite fluxgate readings, de-rotated
        self._n_align = 0
        self._sum_ga = np.zeros(3)  # the accelerometer (rows with a usable one), de-rotated
        self._sum_gga = 0.0  # and its squares
        self._n_ga = 0
        self.heading_known = True
        self._t_heading_since = np.nan
        self._t0 = np.nan
        self._t_first = np.nan  # time of the first sample (the alignment's wait counts from it)
        self._t_prev = np.nan
        self._dt = 1e-3  # the last step (set by every update before use; nb_kf1_init's value)
        self._w_prev = np.full(3, np.nan)
        self._vib = np.full(3, np.nan)
        # work arrays (no allocation in the update's linear algebra beyond numpy temporaries)
        self._H = np.zeros((6, NX))
        self._R = np.zeros((6, 6))
        self._phi = np.eye(NX)
        self._proj = np.eye(NX)
        self._eye = np.eye(NX)
        self.n_gated = 0
        # magnetic disturbance detector: low-passed (|B| − F, dip − dip_ref), the last time a
        # fluxgate test failed, QC failed, and the innovation passed
        self._mag_avg = np.full(3, np.nan)  # low-passed field in the tool frame, µT
        self._mag_avg_bz = 0.0  # the axial bias _mag_avg is corrected by
        self._t_mag_bad = np.nan
        self._t_qc_bad = np.nan
        self._t_inno_good = np.nan
        self._t_axial_since = np.nan  # since when a step of the axial bias explains the field
        self.n_mag_rejected = 0
        self.n_reacquired = 0

    @property
    def vibration(self) -> np.ndarray:
        """The vibration estimate: variance per accelerometer axis, (m/s²)² (a copy; NaN
        until the alignment)."""
        return self._vib.copy()

    @property
    def t_last(self) -> float:
        """Time of the last sample (NaN before any): the filter's clock."""
        return self._t_prev

    def state(self) -> StageState:
        """A snapshot of the whole state (copies): ``restore`` sets it back."""
        return snapshot(self, self.STATE_FIELDS)

    def restore(self, state: StageState) -> None:
        """Set the state from a snapshot of ``state()`` (of a filter with the same settings,
        field and gravity)."""
        restore_fields(self, state, self.STATE_FIELDS)

    # ------------------------------------------------------------------ propagation
    def _mean_rate(self, gyr):
        ok = np.isfinite(gyr).all()
        if ok and np.isfinite(self._w_prev).all():
            a = self.s.gyro_step_weight
            w = a * gyr + (1.0 - a) * self._w_prev
        elif ok:
            w = gyr
        else:
            w = self._w_prev if np.isfinite(self._w_prev).all() else np.zeros(3)
        if ok:
            self._w_prev = np.array(gyr, float)
        return w, ok

    def _on_time(self, mag, w):
        """The fluxgate reading turned forward by its delay δ (``mag_delay_s``) through the
        step's rate less the gyro bias: the body sees a fixed field turn by −ω, so the field at
        the row's time is Exp(−ω δ) applied to the reading, the field δ earlier (exact for a
        constant rate; Rodrigues' formula). A tool-fixed offset in the reading is turned too:
        by ω·δ of it, 0.07 µT of a 2 µT offset at 200 °/s and 10 ms."""
        if not np.isfinite(mag).all():
            return mag
        vx = -(w[0] - self.bias[0]) * self.s.mag_delay_s
        vy = -(w[1] - self.bias[1]) * self.s.mag_delay_s
        vz = -(w[2] - self.bias[2]) * self.s.mag_delay_s
        th = np.sqrt(vx * vx + vy * vy + vz * vz)
        if not th > 0.0:
            return mag
        kx, ky, kz = vx / th, vy / th, vz / th
        c, sn = np.cos(th), np.sin(th)
        kd = (kx * mag[0] + ky * mag[1] + kz * mag[2]) * (1.0 - c)
        return np.array([mag[0] * c + (ky * mag[2] - kz * mag[1]) * sn + kx * kd,
                         mag[1] * c + (kz * mag[0] - kx * mag[2]) * sn + ky * kd,
                         mag[2] * c + (kx * mag[1] - ky * mag[0]) * sn + kz * kd])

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
        self._mag_avg[:] = phi[:3, :3] @ self._mag_avg
        self.P[0, 0] += q_th
        self.P[1, 1] += q_th
        self.P[2, 2] += q_th
        self.P[3, 3] += q_b
        self.P[4, 4] += q_b
        self.P[5, 5] += q_b
        if not gyro_ok or gap:
            self._mag_avg[:] = np.nan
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
    def _accumulate_alignment(self, w, dt, acc, mag, acc_raw=None):
        """Sum the sample, de-rotated by the gyro into the window's first tool frame: the
        accelerometer reading the vibration estimate learns from (acc_raw when given, acc with
        noise_of_assisted_reading), whose mean is gravity and whose spread over √N is the
        mean's own σ (white vibration), and the finite fluxgate readings."""
        if self._n_ga > 0 or self._n_align > 0:
            vx, vy, vz = w * dt
            self._q_rel = _qnorm(_qmul(self._q_rel, _exp_quat(vx, vy, vz)))
        a = acc if acc_raw is None or self.s.noise_of_assisted_reading else acc_raw
        c = None
        if np.isfinite(acc).all() and np.isfinite(a).all():
            c = _dcm(self._q_rel)  # current tool frame -> first sample's frame
            self._sum_ga += c @ a
            self._sum_gga += float(a @ a)
            self._n_ga += 1
        if np.isfinite(mag).all():
            if c is None:
                c = _dcm(self._q_rel)
            self._sum_b += c @ mag
            self._n_align += 1

    def _reset_field_average(self):
        """Start the alignment's field average again (the accelerometers' goes on)."""
        self._n_align = 0
        self._sum_b[:] = 0.0

    def _reset_alignment(self, t):
        """Start the alignment window again at t."""
        self._t0 = t
        self._reset_field_average()
        self._n_ga = 0
        self._sum_ga[:] = 0.0
        self._sum_gga = 0.0
        self._q_rel[:] = (1.0, 0.0, 0.0, 0.0)

    def _align_spread(self):
        """The accelerometer reading's spread about its de-rotated mean, (m/s²)² (at least
        three times the noise floor's variance)."""
        n = self._n_ga
        g0 = self._sum_ga / n
        return max(self._sum_gga / n - float(g0 @ g0), 3 * self.s.accel_noise_ms2**2)

    def _align_sigma(self, var_total=None):
        """1σ (rad) the accumulated accelerometer average pins the attitude to: the reading's
        spread (var_total, else :meth:`_align_spread`) over √N (white vibration: the mean of N
        samples)."""
        if var_total is None:
            var_total = self._align_spread()
        return np.sqrt(var_total / 3.0 / self._n_ga) / self.g

    def _finish_alignment(self, t):
        """TRIAD on the averaged readings, field first (exact) when the averaged field passes
        the total-field test against the reference; gravity first otherwise (the field then
        fixes only the rotation about the vertical), with heading and toolface opened to 30°
        and the fluxgates held off for mag_return_s: an alignment inside a disturbance must
        not hand its tilt to the field. (No dip test here: it reads the averaged gravity's
        tilt, degrees off under heavy vibration, and a false alarm costs the alignment its
        exact field: at 2 g and 50 Hz the RMS inclination error went from 3.4° to 5.6°.)
        Returns the row's status."""
        g0 = self._sum_ga / self._n_ga
        b0 = self._sum_b / self._n_align
        s = self.s
        F = float(np.sqrt(self.m_n @ self.m_n))
        bn = float(np.sqrt(b0 @ b0))
        gn = float(np.sqrt(g0 @ g0))
        field_ok = False
        if bn > 0.0 and gn > 0.0:
            mh = b0 / bn
            tol_b = s.mag_total_tol_ut + 2.0 * abs(mh[2]) * s.axial_mag_bias_ut
            field_ok = abs(bn - F) <= tol_b
        c0 = triad(b0, g0, self.m_n, self.g_n) if field_ok else triad(g0, b0, self.g_n, self.m_n)
        self._start(c0)
        if field_ok:
            # the field is taken as exact, and the rotation about it comes from gravity's part
            # across it, cos(dip) of gravity: 1/cos(dip) as uncertain as the tilt
            cos_dip = max(float(np.hypot(self.m_n[0], self.m_n[1])) / F, 1e-3)
            b = self._field_direction()
            self.P[:3, :3] = self.P[0, 0] * (np.eye(3) + (1.0 / (cos_dip * cos_dip) - 1.0) * np.outer(b, b))
            return "ok"
        self._open_heading_toolface((30.0 * DEG) ** 2)
        self._t_mag_bad = t
        self.n_mag_rejected += 1
        return "mag_disturbed"

    def _start(self, c0):
        """The common end of an alignment: the attitude C_bn = c0 at the window's first
        sample carried to now, the vibration estimate from the spread of the accelerometer
        reading, and the initial covariance: the gravity average's own (that spread over N,
        :meth:`_align_sigma`), within _ALIGN_SIGMA_MIN_DEG-30°; the priors of the other
        states.

        Deviation (from the alignment before, whose prior was 3σ of the average of M2's
        output): M2's gyro-carried average has the raw reading's mean but a spread (2 − κ)/κ
        times smaller, 9 times at the downhole κ = 0.2, so its σ was taken three times over
        and the EKF then discarded most of what the alignment had averaged; on the sweep's
        first hold at 50 Hz, 1-3 g, the end-of-hold inclination error was 1.3-1.4 times the
        bound (VQF, whose filter starts from the mean of its first samples: 1.0)."""
        s = self.s
        var_noise = self._align_spread()
        s_att = min(max(self._align_sigma(var_noise), _ALIGN_SIGMA_MIN_DEG * DEG), 30.0 * DEG)
        self.q = _qnorm(_qmul(np.asarray(quat_from_dcm(c0), float), self._q_rel))
        self._vib[:] = var_noise / 3.0
        self.P[:] = 0.0
        self.P[0, 0] = self.P[1, 1] = self.P[2, 2] = s_att**2
        sb = (s.gyro_bias_dps * DEG) ** 2
        self.P[3, 3] = self.P[4, 4] = self.P[5, 5] = sb
        self.P[6, 6] = s.axial_mag_bias_ut**2
        self.P[7, 7] = (s.mag_dip_sigma_deg * DEG) ** 2
        self.aligned = True

    def _finish_gravity_alignment(self):
        """No usable fluxgate reading for align_wait_s: align on the averaged gravity alone.
        Inclination and gravity toolface are as good as gravity makes them; the rotation about
        the vertical is unknown (an arbitrary heading, its σ opened to 180°) and stays so,
        carried by the gyro, until :meth:`_acquire_heading`. Returns 'no_heading'."""
        g0 = self._sum_ga / self._n_ga
        # any body vector not along gravity fixes the (arbitrary) rotation about it
        ref = np.array([1.0, 0.0, 0.0]) if abs(g0[0]) < 0.9 * float(np.sqrt(g0 @ g0)) else np.array([0.0, 1.0, 0.0])
        self._start(triad(g0, ref, self.g_n, self.m_n))
        gb = _dcm(self.q)[2]
        self.P[:3, :3] += np.pi**2 * np.outer(gb, gb)
        self.aligned = True
        self.heading_known = False
        self._t_heading_since = np.nan
        return "no_heading"

    def _acquire_heading(self, t, mag):
        """While the heading is unknown: once the fluxgates have read the reference field
        (total field and dip against the filter's gravity, within the QC tolerances widened as
        in :meth:`_mag_check`, on every sample) for mag_return_s, solve the heading from them (gravity kept exactly) and give
        it reopen_deg of σ; the normal tests take over from there. Returns True when done."""
        s = self.s
        c = _dcm(self.q)
        gb = c[2]
        F = float(np.sqrt(self.m_n @ self.m_n))
        mc = np.array([mag[0], mag[1], mag[2] - self.mag_bias_z])
        nb = float(np.sqrt(mc @ mc))
        good = False
        if nb > 0.0:
            sin_dip = min(1.0, max(-1.0, float(mc @ gb) / nb))
            cos_dip = max(np.sqrt(1.0 - sin_dip * sin_dip), 1e-3)
            sig_tilt = self._dip_sigma_of_tilt(mc / nb, gb, cos_dip)
            sig_bz = np.sqrt(max(self.P[6, 6], 0.0))
            ddip_db = abs(gb[2] - sin_dip * mc[2] / nb) / nb / cos_dip  # rad/µT
            good = (abs(nb - F) <= s.mag_total_tol_ut + 2.0 * abs(mc[2] / nb) * sig_bz
                    and abs(np.arcsin(sin_dip) - np.arcsin(self.m_n[2] / F))
                    <= s.mag_dip_tol_deg * DEG + 2.0 * (sig_tilt + ddip_db * sig_bz))
        if not good:
            self._t_heading_since = np.nan
            return False
        if not np.isfinite(self._t_heading_since):
            self._t_heading_since = t
        if t - self._t_heading_since < s.mag_return_s:
            return False
        # drop the unknown rotation about the vertical from P (gravity, hence the vertical in
        # the tool frame, is kept), then solve the heading and give it reopen_deg
        proj = np.eye(3) - np.outer(gb, gb)
        self.P[:3, :3] = proj @ self.P[:3, :3] @ proj
        self.P[:3, 3:] = proj @ self.P[:3, 3:]
        self.P[3:, :3] = self.P[:3, 3:].T
        m_eff, _ = self._field_nav()
        self._reacquire_heading(mc, m_eff)
        self.heading_known = True
        self._mag_avg[:] = np.nan
        self._t_mag_bad = self._t_qc_bad = self._t_axial_since = np.nan
        self._t_inno_good = t
        return True

    def _open_heading_toolface(self, s2):
        """Add s2 (rad²) to the attitude covariance about the vertical and about the tool axis
        (its part orthogonal to the vertical): the two rotations that leave inclination."""
        gb = _dcm(self.q)[2]
        ci = float(gb[2])
        si = float(np.sqrt(max(1.0 - ci * ci, 0.0)))
        self.P[:3, :3] += s2 * np.outer(gb, gb)
        if si > 1e-9:
            u2 = (np.array([0.0, 0.0, 1.0]) - ci * gb) / si
            self.P[:3, :3] += s2 * np.outer(u2, u2)

    # ------------------------------------------------------------------ update
    def _kalman(self, Hs, Rs, zs, proj=None):
        """One EKF update on the rows given (Joseph form, valid for any gain). proj: per-state
        weights that scale the gain's rows, or None. Returns the state correction dx."""
        P = self.P
        PHt = P @ Hs.T
        S = Hs @ PHt + Rs
        K = np.linalg.solve(S, PHt.T).T
        if proj is not None:
            K = proj @ K
        dx = K @ zs
        ikh = self._eye - K @ Hs
        P = ikh @ P @ ikh.T + K @ Rs @ K.T
        self.P = 0.5 * (P + P.T)
        return dx

    def _accel_update(self, acc, acc_raw):
        """Accelerometer update: gravity predicted through C_bnᵀ, noise = vibration measured
        on the fly; False when the sample is a shock (only the vibration estimate learns)."""
        c = _dcm(self.q)
        hg = c[2] * self.g
        # vibration from the raw accelerometer innovation (before any pre-filter), or from
        # the reading given (noise_of_assisted_reading)
        e_raw = (acc_raw if acc_raw is not None and not self.s.noise_of_assisted_reading else acc) - hg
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
            return False
        H = self._H[3:6]
        H[:] = 0.0
        _skew_into(H[:, 0:3], hg)
        # R from the estimate before this sample, so a sample does not weigh itself
        dx = self._kalman(H, np.diag(r_acc), acc - hg)
        self.q = _qnorm(_qmul(self.q, _exp_quat(dx[0], dx[1], dx[2])))
        self.bias += dx[3:6]
        self.mag_bias_z += dx[6]
        self.dip_error += dx[7]
        return True

    def _field_nav(self):
        """The reference field with the dip error estimated so far (NED, µT), and its
        derivative with respect to the dip (µT/rad): F (cos θ cos D, cos θ sin D, sin θ)."""
        m = self.m_n
        F = float(np.sqrt(m @ m))
        h = float(np.hypot(m[0], m[1]))
        cd, sd = (m[0] / h, m[1] / h) if h > 0 else (1.0, 0.0)
        dip = float(np.arctan2(m[2], h)) + self.dip_error
        c, s = np.cos(dip), np.sin(dip)
        return (np.array([F * c * cd, F * c * sd, F * s]), np.array([-F * s * cd, -F * s * sd, F * c]))

    def _mag_model(self, c):
        """Predicted fluxgate reading and its Jacobian rows (3 × NX) at attitude C_bn = c."""
        m_eff, dm = self._field_nav()
        hm_field = c.T @ m_eff
        hm = hm_field.copy()
        hm[2] += self.mag_bias_z
        H = self._H[0:3]
        H[:] = 0.0
        _skew_into(H[:, 0:3], hm_field)
        H[2, 6] = 1.0
        H[:, 7] = c.T @ dm
        return hm, H, m_eff

    def _dip_sigma_of_tilt(self, mh, gb, cos_dip):
        """1σ (rad) of the dip a field direction mh shows against the filter's vertical gb,
        from the attitude covariance (the tilt about mh × gb)."""
        x = np.cross(mh, gb)
        return np.sqrt(max(float(x @ self.P[:3, :3] @ x), 0.0)) / cos_dip

    def _mag_check(self, t, mag):
        """Is this fluxgate reading the reference field? Returns the linearisation for
        :meth:`_mag_update` (C_bn, predicted reading, Jacobian; computed once for both) when
        it is, None when it is not. Three tests, any failure rejects it:

        * total field: |B − b_z e_z| − F within mag_total_tol_ut;
        * dip: the angle between the reading and the filter's gravity direction, less the
          reference dip, within mag_dip_tol_deg;
          (both on the reading low-passed with mag_test_tc_s, de-rotated by the gyro into
          the current tool frame as the alignment does, so the current tilt reads its dip;
          the tolerances widened by 2σ of what the filter does not know: the axial bias,
          and for the dip the tilt);
        * innovation: the reading against the filter's own prediction, Mahalanobis distance
          within mag_gate_sigma (S = H P Hᵀ + R: the gyro-grown σ counts).

        After a failure the field must pass for mag_return_s before the fluxgates are used
        again. When QC passes for that long but the innovation keeps failing for
        mag_reacquire_s, the field is the reference and the filter's heading is what is
        wrong: it is re-acquired (:meth:`_reacquire_heading`). When QC keeps failing for
        mag_reacquire_s in a way a step of the axial bias explains (:meth:`_axial_step`), the
        string's magnetisation has changed: the bias is re-acquired.

        Taken from VQF's magnetic disturbance rejection (Laidig and Seel 2023, Information
        Fusion 91, §3.3): the norm and dip tests against a reference, the low-passed test
        quantities, the gyro carrying heading while rejected, and a way out of a rejection
        that would otherwise last for ever. Different: VQF learns its reference (norm, dip)
        from the data, where a survey knows it (IGRF/WMM and the site), so the tolerances are
        those of survey QC, far tighter than VQF's 10 % and 10°; VQF's way out is a timed
        slow correction (after 60 s), ours is the innovation test and a heading re-acquisition
        as soon as the field is the reference again; and VQF's heading correction is its
        whole use of the magnetometer, where here the fluxgates also carry toolface, so a
        rejected reading leaves both to the gyro."""
        s = self.s
        if not np.isfinite(self._t_inno_good):
            self._t_inno_good = t  # a (re)start: the re-acquisition clock starts here
        c = _dcm(self.q)
        gb = c[2]
        F = float(np.sqrt(self.m_n @ self.m_n))
        mc = np.array([mag[0], mag[1], mag[2] - self.mag_bias_z])
        if not np.linalg.norm(mc) > 0.0:
            return None
        # the tests read the low-passed field, de-rotated by the gyro into the current tool
        # frame (so the average is of one vector, and the current tilt reads its dip)
        lam = min(1.0, self._dt / s.mag_test_tc_s)
        avg = self._mag_avg
        if not np.isfinite(avg).all():
            avg[:] = mc
        else:
            # carry the average to the current axial bias (a rotation about z leaves e_z)
            avg[2] -= self.mag_bias_z - self._mag_avg_bz
            avg += lam * (mc - avg)
        self._mag_avg_bz = self.mag_bias_z
        nb = float(np.sqrt(avg @ avg))
        mh = avg / nb
        sin_dip = min(1.0, max(-1.0, float(mh @ gb)))
        res = (nb - F, np.arcsin(sin_dip) - np.arcsin(self.m_n[2] / F))
        cos_dip = max(np.sqrt(1.0 - sin_dip * sin_dip), 1e-3)
        ddip_db = abs(gb[2] - sin_dip * mh[2]) / nb / cos_dip  # rad/µT
        sig_bz = np.sqrt(max(self.P[6, 6], 0.0))
        sig_tilt = self._dip_sigma_of_tilt(mh, gb, cos_dip)
        tol_b = s.mag_total_tol_ut + 2.0 * abs(mh[2]) * sig_bz
        tol_d = s.mag_dip_tol_deg * DEG + 2.0 * (sig_tilt + ddip_db * sig_bz)
        qc_ok = abs(res[0]) <= tol_b and abs(res[1]) <= tol_d
        hm, H, m_eff = self._mag_model(c)
        S = H @ self.P @ H.T + np.eye(3) * s.mag_noise_ut**2
        nu = mag - hm
        inno_ok = float(nu @ np.linalg.solve(S, nu)) <= s.mag_gate_sigma**2
        if not qc_ok:
            self._t_qc_bad = t
        if inno_ok:
            self._t_inno_good = t
        if qc_ok and inno_ok:
            # back to the fluxgates only once they have passed for mag_return_s (NaN: never bad)
            return None if t - self._t_mag_bad < s.mag_return_s else (c, hm, H)
        self._t_mag_bad = t
        if qc_ok and not (t - self._t_qc_bad < s.mag_reacquire_s) and not (t - self._t_inno_good < s.mag_reacquire_s):
            # QC has passed all along, the innovation failed all along: the heading is lost
            self._reacquire_heading(mc, m_eff)
            self._t_inno_good = t
            return self._linearise()
        db = np.nan if qc_ok else self._axial_step(avg, c, F, s.mag_dip_tol_deg * DEG + 2.0 * sig_tilt, nu, S)
        if not np.isfinite(db):
            self._t_axial_since = np.nan
            return None
        if not np.isfinite(self._t_axial_since):
            self._t_axial_since = t
        if t - self._t_axial_since < s.axial_refit_s:
            return None
        # the string's magnetisation changed: take the new axial bias, with its prior σ
        self.mag_bias_z += db
        self.P[6, :] = 0.0
        self.P[:, 6] = 0.0
        self.P[6, 6] = s.axial_mag_bias_ut**2
        self._t_qc_bad = self._t_axial_since = np.nan
        self._t_inno_good = t
        self.n_reacquired += 1
        return self._linearise()

    def _linearise(self):
        """C_bn, the predicted fluxgate reading and its Jacobian at the current state."""
        c = _dcm(self.q)
        hm, H, _ = self._mag_model(c)
        return c, hm, H

    def _axial_observable(self, c):
        """Is the axial fluxgate bias observable at attitude C_bn = c? Where the tool axis
        lies out of the plane perpendicular to the magnetic meridian by more than
        axial_bias_min_obs (√(1 − (axis · magnetic east)²) = √(1 − sin²I sin²A_m))."""
        hh = self.m_n[:2] / max(float(np.hypot(self.m_n[0], self.m_n[1])), 1e-12)
        dz = float(c[0, 2] * -hh[1] + c[1, 2] * hh[0])  # tool axis · magnetic east
        return bool(np.sqrt(max(1.0 - dz * dz, 0.0)) >= self.s.axial_bias_min_obs)

    def _axial_step(self, avg, c, F, tol_dip, nu, S):
        """The change of the axial fluxgate bias (µT) that makes the low-passed field the
        reference in total field and dip and the reading agree with the prediction, or NaN
        if none does (or the bias is not estimated, or not observable in this attitude). A
        step of the drill string's magnetisation fails QC for ever otherwise; an anomaly of
        the field is not explained by a shift along the tool axis (three tests, one
        unknown), save by chance."""
        s = self.s
        if s.axial_mag_bias_ut <= 0.0:
            return np.nan
        if not self._axial_observable(c):
            return np.nan
        h2 = F * F - avg[0] * avg[0] - avg[1] * avg[1]
        if not h2 > 0.0:
            return np.nan
        z_new = np.copysign(np.sqrt(h2), avg[2])
        db = float(avg[2] - z_new)
        if not abs(db) >= s.mag_total_tol_ut:
            return np.nan
        gb = c[2]
        sin_dip = (avg[0] * gb[0] + avg[1] * gb[1] + z_new * gb[2]) / F
        dip = np.arcsin(min(1.0, max(-1.0, sin_dip))) - np.arcsin(self.m_n[2] / F)
        if not abs(dip) <= tol_dip:
            return np.nan
        nu = np.array([nu[0], nu[1], nu[2] - db])
        return db if float(nu @ np.linalg.solve(S, nu)) <= s.mag_gate_sigma**2 else np.nan

    def _reacquire_heading(self, mc, m_eff):
        """The field has been the reference for a while but the innovation says the heading
        is off (lost during a long disturbance): solve the attitude again from the filter's
        gravity direction (kept exactly: inclination and gravity toolface do not move) and the
        fluxgate reading (which then fixes the rotation about the vertical), and open the
        heading's σ to reopen_deg."""
        c = _dcm(self.q)
        c_new = triad(c[2] * self.g, mc, self.g_n, m_eff)
        self.q = _qnorm(np.asarray(quat_from_dcm(c_new), float))
        gb = _dcm(self.q)[2]
        self.P[:3, :3] += (self.s.reopen_deg * DEG) ** 2 * np.outer(gb, gb)
        self.n_reacquired += 1

    def _mag_update(self, mag, lin):
        """Fluxgate update of a reading :meth:`_mag_check` accepted; lin: the linearisation
        (C_bn, predicted reading, Jacobian) the check left, at the current state.

        The reading is the reference field (within survey QC and the filter's prediction),
        so it may sharpen inclination, but only as far as the reference dip is known: the
        dip's error is a state (mag_dip_sigma_deg), and however many samples agree the
        fluxgates cannot pin inclination beyond it; the rest comes from the accelerometers.
        With mag_sharpens_inclination false the gain's attitude part is projected onto the
        rotations about the vertical (heading) and about the tool axis (toolface), the two
        that leave inclination unchanged, and the correction is applied as those two exact
        rotations (a rotation vector in their span would move inclination at second order).
        The axial fluxgate bias is corrected only where it is observable
        (axial_bias_min_obs); elsewhere it and the heading would trade."""
        c, hm, H = lin
        gb = c[2]
        proj = self._proj
        proj[:] = self._eye
        ci = float(gb[2])
        si = float(np.sqrt(max(1.0 - ci * ci, 0.0)))
        u2 = np.zeros(3)
        sharpen = bool(self.s.mag_sharpens_inclination)
        if not sharpen:
            # u2: the tool axis' part orthogonal to the vertical (toolface beyond heading);
            # near vertical the two coincide and only the rotation about the vertical is kept
            w = 1.0 if si >= _SIN_VERTICAL else (si / _SIN_VERTICAL) ** 2
            proj[:3, :3] = np.outer(gb, gb)
            if si > 1e-9:
                u2 = (np.array([0.0, 0.0, 1.0]) - ci * gb) / si
                proj[:3, :3] += w * np.outer(u2, u2)
        if not self._axial_observable(c):
            proj[6, 6] = 0.0
        dx = self._kalman(H, np.eye(3) * self.s.mag_noise_ut**2, mag - hm, proj)
        if sharpen:
            self.q = _qnorm(_qmul(self.q, _exp_quat(dx[0], dx[1], dx[2])))
        else:
            a = float(dx[:3] @ gb)
            b = float(dx[:3] @ u2)
            alpha = b / si if si > 1e-9 else 0.0  # about the tool axis
            beta = a - b * ci / si if si > 1e-9 else a  # about the vertical
            q = _qmul(self.q, _exp_quat(beta * gb[0], beta * gb[1], beta * gb[2]))
            self.q = _qnorm(_qmul(q, _exp_quat(0.0, 0.0, alpha)))
        self.bias += dx[3:6]
        self.mag_bias_z += dx[6]
        self.dip_error += dx[7]

    def _measure(self, t, acc, mag, acc_raw, use_acc, use_mag):
        """The fluxgates' update if they pass :meth:`_mag_check`, then the accelerometers'
        (the precise sensor first: the noisy one is then linearised about the better
        estimate; under 3 g at 50 Hz the other order left 12 % more inclination error).
        Returns 'ok', 'mag_disturbed' (the fluxgates were rejected) or 'predicted'; while the
        heading is unknown 'no_heading' (accelerometers only) until the fluxgates give it."""
        if not self.heading_known:
            if not (use_mag and self._acquire_heading(t, mag)):
                if use_acc:
                    self._accel_update(acc, acc_raw)
                return "no_heading"
            if use_acc:
                self._accel_update(acc, acc_raw)
            return "ok"
        if use_mag:
            lin = self._mag_check(t, mag)
            if lin is not None:
                self._mag_update(mag, lin)
                if use_acc:
                    self._accel_update(acc, acc_raw)
                return "ok"
            self.n_mag_rejected += 1
            if use_acc:
                self._accel_update(acc, acc_raw)
            return "mag_disturbed"
        used = self._accel_update(acc, acc_raw) if use_acc else False
        return "ok" if used else "predicted"

    def reopen(self):
        """The fluxgate model changed (new interference correction): reopen the heading and
        toolface covariance (the rotations about the vertical and about the tool axis) by
        reopen_deg so the filter moves to the corrected readings instead of bending the bias.
        Inclination is not reopened: a fluxgate model says nothing about it (reopening it let
        the vibrating accelerometers walk it by degrees while it re-converged)."""
        if not self.aligned:
            return
        self._open_heading_toolface((self.s.reopen_deg * DEG) ** 2)
        sb = (self.s.gyro_bias_dps * DEG) ** 2
        for i in range(3, 6):
            self.P[i, i] = max(self.P[i, i], sb)
        # the axial bias learnt on the old readings is no better than its prior, and the
        # disturbance tests start afresh on the new ones
        self.P[6, 6] = max(self.P[6, 6], self.s.axial_mag_bias_ut**2)
        self._mag_avg[:] = np.nan
        self._t_mag_bad = self._t_qc_bad = self._t_inno_good = self._t_axial_since = np.nan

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
        if self.s.mag_delay_s != 0.0:
            mag = self._on_time(np.asarray(mag, float), w)
        if not self.aligned:
            if not np.isfinite(self._t0):
                self._t0 = t
                self._t_first = t
            if not mag_trusted and t - self._t_first < self.s.align_wait_s:
                # the fluxgates await their correction: the field's average starts again (on
                # corrected readings only), the accelerometers still count (within align_max_s,
                # so that the gyro's drift over the window stays bounded)
                if t - self._t0 > self.s.align_max_s:
                    self._reset_alignment(t)
                self._reset_field_average()
                self._accumulate_alignment(w, dt, acc, _NAN3, acc_raw)
                self.status = "warm_up"
                return False
            self._accumulate_alignment(w, dt, acc, mag, acc_raw)
            span = t - self._t0
            if span >= self.s.align_s and self._n_align >= 3 and self._n_ga >= 3 and (
                    span >= self.s.align_max_s or self._align_sigma() <= self.s.align_target_deg * DEG):
                self.status = self._finish_alignment(t)
                return True
            # gravity alone: the whole align_max_s of averaging (no fluxgate pins the attitude)
            if (self._n_align < 3 and self._n_ga >= 3 and t - self._t_first >= self.s.align_wait_s
                    and span >= self.s.align_max_s):
                self.status = self._finish_gravity_alignment()
                return True
            self.status = "warm_up"
            return False
        self._propagate(w, dt, gyro_ok, gap)
        if (gap or not gyro_ok) and np.isfinite(mag).all():
            self._rephase(mag)
        use_acc = bool(np.isfinite(acc).all())
        use_mag = bool(np.isfinite(mag).all())
        self.status = self._measure(t, acc, mag, acc_raw, use_acc, use_mag)
        return True

    def _field_direction(self):
        """The reference field's direction in the tool frame (the estimate's)."""
        return _dcm(self.q).T @ self.m_n / float(np.sqrt(self.m_n @ self.m_n))

    def attitude_covariance(self):
        """The attitude error's covariance the rows report (3×3, rad²; a copy of the filter's).
        It is honest from the alignment on (:meth:`_finish_alignment`): the field-first
        TRIAD's rotation about the field is 1/cos(dip) as uncertain as the tilt, and the
        alignment's prior says so."""
        return self.P[:3, :3].copy()

    def angles(self):
        """(I, A, GTF, MTF) in radians of the current estimate."""
        inc, azi, gtf = angles_from_quat(self.q)
        c = dcm_from_quat(self.q)
        hm = c.T @ self.m_n
        return float(inc), float(azi), float(gtf), float(np.mod(np.arctan2(hm[0], hm[1]), 2 * np.pi))

    def batch(self, time, gyr, acc, mag, acc_raw=None, gap=None, mag_trusted=None, reopen=None, acc_of=None):
        """Run over arrays. Returns (q (n, 4) NaN before alignment, P_att (n, 3, 3),
        status (n,) object, vibration variance per axis (n, 3) in (m/s²)²).

        ``acc_of(k)``, when given, stands for ``acc[k]`` and is called just before row k's
        update, so it may read this filter's state as of row k − 1 (the chain's M2 reads the
        gyro bias: :func:`nearbit.fusion.pipeline.assist_and_attitude`)."""
        if _use_core() and acc_of is None:
            return _core_batch(self, time, gyr, acc, mag, acc_raw, gap, mag_trusted, reopen)
        n = len(time)
        qs = np.full((n, 4), np.nan)
        ps = np.full((n, 3, 3), np.nan)
        vib = np.full((n, 3), np.nan)
        status = np.empty(n, dtype=object)
        for k in range(n):
            if reopen is not None and reopen[k]:
                self.reopen()
            have = self.update(time[k], gyr[k], acc[k] if acc_of is None else acc_of(k), mag[k],
                               None if acc_raw is None else acc_raw[k],
                               False if gap is None else bool(gap[k]),
                               True if mag_trusted is None else bool(mag_trusted[k]))
            status[k] = self.status
            if have:
                qs[k] = self.q
                ps[k] = self.P[:3, :3]
                vib[k] = self._vib
        return qs, ps, status, vib


#: _tilt_floor_shape holds the sine of the angle between the field and the vertical at no less
#: than this (89.94° of dip): at the magnetic pole the heading is undefined
TILT_FLOOR_MIN_COS_DIP = 1e-3


def _tilt_floor_shape(c, m_n):
    """(n, 3, 3): the body-frame attitude error, per unit of gravity-direction error, that an
    unmodelled tilt (an accelerometer bias, 1 rad isotropic in the plane normal to gravity)
    leaves in a filter that holds the attitude to the reference field.

    A gravity error along e1 = ĝ × m̂/|ĝ × m̂| (magnetic east) cannot be met by a turn about
    the horizontal alone while the field pins its own direction: the attitude turns about the
    field m̂ instead, by δ/cos(dip), i.e. δ about the horizontal (the tilt) plus δ·tan(dip)
    about the vertical (heading). One along the magnetic meridian is a turn about e1 (the
    fluxgates do not sharpen inclination). So the shape is e1 e1ᵀ + r r ᵀ with
    r = m̂/cos(dip), all in the tool frame.

    Deviation (from I − ĝ ĝᵀ, a pure tilt): with a 0.3 mg bias on each axis at rest, a static
    run's azimuth errors were 0.051, 0.018 and 0.029° at inclination 38, 60 and 85°, where the
    pure tilt gave 0.022, 0.010 and 0.0015° of σ and this gives 0.041, 0.019 and 0.027°;
    inclination and GTF are as before. The offline method's fusion, which shrinks the
    filters' own σ, left the azimuth short by that heading term (tests/test_sigma.py)."""
    gb, hb, e1, cd, has_field = _vertical_and_field(c, m_n)
    if not has_field.all():  # no field: a pure tilt
        return np.eye(3)[None] - gb[:, :, None] * gb[:, None, :]
    e1 = e1 / cd[:, None]
    r = hb / cd[:, None]
    return e1[:, :, None] * e1[:, None, :] + r[:, :, None] * r[:, None, :]


def _vertical_and_field(c, m_n):
    """The floors' geometry at attitudes C_bn = c (n, 3, 3), all in the tool frame: the
    vertical ĝ, the reference field's direction ĥ, e1 = ĝ × ĥ, cos(dip) = |e1| (at least
    TILT_FLOOR_MIN_COS_DIP) and where there is a field at all (ĥ, e1 and cos dip are
    meaningless elsewhere). The sums are written out left to right, as the C core forms them
    (nb_angle_sigmas: the σ agree to rounding)."""
    gb = c[:, 2, :]
    hb = (c[:, 0, :] * m_n[0] + c[:, 1, :] * m_n[1]) + c[:, 2, :] * m_n[2]
    hn = np.sqrt((hb[:, 0] * hb[:, 0] + hb[:, 1] * hb[:, 1]) + hb[:, 2] * hb[:, 2])
    has_field = hn > 0.0
    hb = hb / np.where(has_field, hn, 1.0)[:, None]
    e1 = np.cross(gb, hb)
    cd = np.maximum(np.sqrt((e1[:, 0] * e1[:, 0] + e1[:, 1] * e1[:, 1]) + e1[:, 2] * e1[:, 2]), TILT_FLOOR_MIN_COS_DIP)
    return gb, hb, e1, cd, has_field


#: attitude covariance trace (rad²) above which angle_sigmas also takes the sigma points: 3 × (3°)²
UT_MIN_TRACE_RAD2 = 3.0 * (3.0 * DEG) ** 2

#: angle_sigmas' Jacobian: the sine of the angle between the tool axis and the vertical (azimuth,
#: GTF) or the field (MTF) is taken as at least this where it divides (at the singular points)
_SIN_MIN = 1e-9
#: angle_sigmas' unscented factor is that of P + _CHOL_JITTER·trace(P)·I: a ridge that makes a
#: semidefinite P (a pivot of ±1e-17 in rounding) factor alike in every build
_CHOL_JITTER = 1e-12


def _angle_jacobian(c, m_n):
    """(n, 4, 3): ∂(I, A, GTF, MTF)/∂δθ at C_bn = c (n, 3, 3), q ⊗ Exp(δθ), in closed form (see
    angle_sigmas)."""
    g0, g1, g2 = c[:, 2, 0], c[:, 2, 1], c[:, 2, 2]  # the vertical in the tool frame, Cᵀ e_D
    hm = np.einsum("nji,j->ni", c, m_n)              # the field in the tool frame, Cᵀ m_n
    h0, h1, h2 = hm[:, 0], hm[:, 1], hm[:, 2]
    rho, r = np.hypot(g0, g1), np.hypot(h0, h1)
    ng = np.sqrt(g0 * g0 + g1 * g1 + g2 * g2)
    nh = np.sqrt(h0 * h0 + h1 * h1 + h2 * h2)
    with np.errstate(invalid="ignore", divide="ignore"):
        n0, n1, m0, m1 = g0 / rho, g1 / rho, h0 / r, h1 / r
        # exactly on a singular point the direction is the one the reported angle names
        zero = rho == 0.0
        if zero.any():
            t = np.arctan2(-g0[zero], -g1[zero])  # GTF: (−g0, −g1) = ρ (sin T, cos T)
            n0[zero], n1[zero] = -np.sin(t), -np.cos(t)
        zero = r == 0.0
        if zero.any():
            t = np.arctan2(h0[zero], h1[zero])    # MTF: (h0, h1) = r (sin M, cos M)
            m0[zero], m1[zero] = np.sin(t), np.cos(t)
        k_azi = ng / np.maximum(rho, _SIN_MIN * ng)   # 1 / sin I
        k_gtf = -g2 / np.maximum(rho, _SIN_MIN * ng)  # −cos I / sin I
        k_mtf = -h2 / np.maximum(r, _SIN_MIN * nh)    # −cot of the axis-field angle
    jac = np.zeros((len(c), 4, 3))
    jac[:, 0, 0], jac[:, 0, 1] = n1, -n0
    jac[:, 1, 0], jac[:, 1, 1] = n0 * k_azi, n1 * k_azi
    jac[:, 2, 0], jac[:, 2, 1], jac[:, 2, 2] = n0 * k_gtf, n1 * k_gtf, 1.0
    jac[:, 3, 0], jac[:, 3, 1], jac[:, 3, 2] = m0 * k_mtf, m1 * k_mtf, 1.0
    return jac


def _ut_sqrt(s):
    """(n, 3, 3) L with L Lᵀ ≈ s (symmetric): the lower Cholesky factor of s + _CHOL_JITTER·
    trace(s)·I; where Cholesky rejects that (s not positive semidefinite), √max(λ, 0) v by
    eigenvalues; NaN for a non-finite s. Rejected rows are found by bisection."""
    try:
        return np.linalg.cholesky(s + (_CHOL_JITTER * np.einsum("nii->n", s))[:, None, None] * np.eye(3))
    except np.linalg.LinAlgError:
        pass
    if len(s) > 1:
        h = len(s) // 2
        return np.concatenate([_ut_sqrt(s[:h]), _ut_sqrt(s[h:])])
    if not np.isfinite(s).all():
        return np.full_like(s, np.nan)
    w, v = np.linalg.eigh(s)
    return v * np.sqrt(np.maximum(w, 0.0))[:, None, :]


def _heading_floor(c, m_n, heading_floor_rad):
    """(n, 3, 3): the body-frame attitude covariance a misalignment of the fluxgate triad
    against the accelerometers' (1σ heading_floor_rad about each axis, tool-fixed: no rotation
    averages it) leaves in a filter whose tilt is the accelerometers'. The readings turn by r,
    so the attitude turns by r plus any turn about the field (the fluxgates cannot see one)
    and by none off the vertical (gravity holds the tilt): with r = r_n n + r_e e + r_v v
    (magnetic north, east, down) that is the heading turn r_v − r_n·tan(dip) about the
    vertical (r_e changes the dip the tool sees, which the dip's σ carries), of variance
    σ²(1 + tan² dip) = σ²/cos² dip. The cosine of the dip is |ĝ × ĥ| of the estimate, as in
    :func:`_tilt_floor_shape`; no field, no heading: nothing."""
    gb, _, _, cd, has_field = _vertical_and_field(c, m_n)
    hf2 = np.where(has_field, (heading_floor_rad * heading_floor_rad) / (cd * cd), 0.0)
    return hf2[:, None, None] * (gb[:, :, None] * gb[:, None, :])


def angle_sigmas(q, p_att, field_ned_ut, eps=1e-6, tilt_floor_rad=0.0, heading_floor_rad=0.0):
    """1σ (rad) of inclination, azimuth, GTF and MTF from the attitude covariance, by the
    larger of the Jacobian's J P Jᵀ and, where the attitude is uncertain (trace P above
    UT_MIN_TRACE_RAD2; below it the two agree), the unscented transform of the body-frame
    error δθ (six sigma points ±√3·L_j, L the lower Cholesky factor of P; the mean square of
    the angles' deviations from the estimate's), and below it, for inclination, the
    second-order part in closed form (:func:`_inclination_second_order_var`). Rows with NaN q
    give NaN. eps: accepted and unused (the step of the finite differences the Jacobian was taken
    by before).

    Deviation from the first version (the Jacobian J P Jᵀ): with the rotation about the field
    still ~10° uncertain after an alignment under heavy vibration, at some attitudes that
    rotation leaves inclination unchanged to first order, so the Jacobian's σ fell to 0.1°
    while the second-order part of a 30° error held inclination 4° off (40σ); the sigma
    points see the curvature. The Jacobian is kept where it is the larger: near vertical
    inclination folds at zero, where the sigma points' spread shrinks but the error does not.

    The Jacobian in closed form (a deviation from the earlier forward differences of eps =
    1e-6 rad, which turned the last bit of an angle into 4e-10 of a Jacobian entry, so two
    builds of the same chain agreed on σ only to ~2e-8, the single-precision build needed a
    step of its own, and the three extra evaluations of the angles were a fifth of the compiled
    chain's time). The error is body-frame, q_true = q ⊗ Exp(δθ), so C_bn(q_true) = C (I + [δθ×])
    to first order: ∂C/∂δθ_j = C [e_j×]. The angles read two tool-frame vectors, the vertical
    g = Cᵀ e_D (row 2 of C) and the field h = Cᵀ m_n, and both move as δv = −[δθ×] v = v × δθ:
    ∂v/∂δθ = [v×]. With ρ = √(g0² + g1²) = |g| sin I, n = (g0, g1)/ρ, r = √(h0² + h1²) and
    m = (h0, h1)/r:

    * I = acos(g2/|g|) (angles_from_dcm's atan2(√(C02² + C12²), C22)): ∂g2 = g0 δθ_y − g1 δθ_x,
      ∂I = −∂g2/ρ: J_I = (n1, −n0, 0);
    * A = atan2(C12, C02), the tool axis u = C e_z with ∂u/∂δθ = (−C e_y, C e_x, 0):
      ∂A = (u0 ∂u1 − u1 ∂u0)/(u0² + u1²), which by the orthogonality of C (C02 C11 − C12 C01 =
      −C20 |g|, C02 C10 − C12 C00 = C21 |g|) is J_A = (n0, n1, 0)/sin I;
    * GTF = atan2(−g0, −g1): ∂GTF = (g1 ∂g0 − g0 ∂g1)/ρ² with ∂g = g × δθ:
      J_GTF = (−n0 cot I, −n1 cot I, 1);
    * MTF = atan2(h0, h1), likewise: J_MTF = (−m0 h2/r, −m1 h2/r, 1).

    (tests/test_sigma.py holds them to central differences to 1e-8 relative.) At the singular
    points the closed form stays finite, as the differences did: where the axis is vertical or
    upside down (ρ = 0) or along the field (r = 0) the sine that divides is held at no less
    than _SIN_MIN = 1e-9 (σ of azimuth, GTF or MTF up to 1e9 times the tilt's: no information,
    but finite for KF3's weights and within float's range), and exactly on the point n (m) is
    the unit vector of the reported GTF (MTF), so J_I is a unit vector there too (the
    inclination's one-sided slope).

    The sigma points from the Cholesky factor (a deviation from the square root by eigenvalues,
    √λ_j v_j): where P has a repeated eigenvalue (isotropic, or made so by the tilt floor about
    the two axes normal to gravity) the eigenvectors are an arbitrary basis of the eigenspace
    and the unscented σ changed with the eigen solver's choice (by up to 65 % for 3-20° of
    isotropic error); the Cholesky factor is unique and continuous in P. It is taken of
    P + 1e-12·trace(P)·I (_CHOL_JITTER): without the ridge a semidefinite P (rank-deficient,
    pivots of ±1e-17 in rounding) is accepted by one factorisation and rejected by another
    (LAPACK and the C core disagreed on such rows, and at the inclination's fold near vertical,
    where inclination reads the length of the columns after that pivot, their σ then differed
    by 3e-6); with it the two agree to rounding, and the ridge itself moves σ by ~1e-12
    relative (~1e-6 at that fold, for a singular P).
    A P still rejected (not positive semidefinite: garbage) takes the eigen square root with
    negative eigenvalues as zero.

    tilt_floor_rad: 1σ of a tilt error the filter does not model (an accelerometer bias b
    tilts the measured gravity by b/g however long it is averaged), added to the covariance
    before the angles' σ are read, as the attitude error such a tilt leaves (see
    :func:`_tilt_floor_shape`).

    heading_floor_rad: 1σ of the fluxgate triad's misalignment against the accelerometers'
    about each axis, added likewise as the heading error it leaves (:func:`_heading_floor`).
    Without it (before this release) a 0.1° misalignment drawn in the field scenario's
    ensemble left azimuth within its 1σ on 32 % of the rows (2σ: 59 %)."""
    from ..conventions.rotations import quat_from_rotvec

    del eps  # unused: the Jacobian is in closed form
    q = np.asarray(q, float)
    ok = np.isfinite(q).all(axis=1)
    out = np.full((len(q), 4), np.nan)
    if not ok.any():
        return out
    qq = q[ok]
    m_n = np.asarray(field_ned_ut, float)
    pp = p_att[ok]
    c = dcm_from_quat(qq)
    if tilt_floor_rad > 0.0:
        pp = pp + tilt_floor_rad**2 * _tilt_floor_shape(c, m_n)
    if heading_floor_rad > 0.0:
        pp = pp + _heading_floor(c, m_n, heading_floor_rad)

    # the local (Jacobian) σ: near vertical inclination folds at zero (|tilt|), which shrinks
    # the sigma points' spread but not the error, so it stays where it is the larger
    jac = _angle_jacobian(c, m_n)
    var = np.einsum("nii->ni", np.einsum("nij,njk,nlk->nil", jac, pp, jac))
    var_inc_jac = var[:, 0].copy()
    # the sigma points where the attitude is uncertain enough for curvature to count (a σ of
    # 3° leaves a second-order part under 0.08°)
    big = np.einsum("nii->n", pp) > UT_MIN_TRACE_RAD2
    if big.any():
        def ang(qx):
            i, a, g = angles_from_quat(qx)
            hm = np.einsum("nji,j->ni", dcm_from_quat(qx), m_n)
            return np.stack([i, a, g, np.arctan2(hm[:, 0], hm[:, 1])], axis=-1)

        qb, pb = qq[big], pp[big]
        bb = ang(qb)
        cols = np.sqrt(3.0) * _ut_sqrt(0.5 * (pb + np.swapaxes(pb, 1, 2)))  # √3 L
        dev = np.empty((len(qb), 6, 4))
        for j in range(3):
            for k, sign in enumerate((1.0, -1.0)):
                d = ang(quat_multiply(qb, quat_from_rotvec(sign * cols[:, :, j]))) - bb
                d[:, 1:] = np.mod(d[:, 1:] + np.pi, 2 * np.pi) - np.pi
                dev[:, 2 * j + k] = d
        # the mean square about the estimate (the angle a row reports), not about the sigma
        # points' mean: a curvature's mean shift is error too (for a quadratic along one
        # direction exactly the Gaussian √3 c σ² that _inclination_second_order_var gives)
        var_ut = np.mean(dev**2, axis=1)
        var[big] = np.maximum(var[big], var_ut)
    # where the sigma points are not taken, the second-order part in closed form
    small = ~big
    if small.any():
        var[small, 0] = np.maximum(var[small, 0],
                                   _inclination_second_order_var(c[small], pp[small], var_inc_jac[small]))
    var[:, 0] = np.maximum(var[:, 0], _vertical_length_var(c, pp))
    out[ok] = np.sqrt(np.maximum(var, 0.0))
    return out


def _inclination_second_order_var(c, pp, var_jac):
    """Inclination's mean square error about the estimate to second order in the attitude
    error δθ ~ N(0, P): J P Jᵀ + 2 tr(M P M P) + tr(M P)², where ΔI = J δθ + δθᵀ M δθ. With
    g = Cᵀ e_D (row 2 of C; cos I = g2, s = sin I) moving as g' = g − δθ × g + ½ δθ × (δθ × g)
    and acos(g2 + u) = I − u/s − cos I u²/(2 s³):
    M = (cos I/(2s)) I₃ − (e₂ gᵀ + g e₂ᵀ)/(4s) − (cos I/(2s³)) v vᵀ, v = (g1, −g0, 0).
    At an attitude where the weak direction of the error (after an alignment, the rotation
    about the field) leaves inclination unchanged to first order, J P Jᵀ says almost nothing
    while a 2-3σ error there holds inclination a degree off (at 50 Hz, 1 g, inc 35°, azimuth
    near magnetic south: errors of 4-10σ on 4 of 40 runs; the unscented transform, taken only
    for a larger P, sees the curvature in its mean, not its spread). Capped at E|δθ × g|²
    (tr P − gᵀ P g), which bounds the error of the angle g makes with the vertical; so near
    vertical, where the series fails, the bound and _vertical_length_var take over (rad²).

    Taken only where it can count: ‖M‖ ≤ 3/(2s), so the second-order part is at most
    6.75 tr(P)²/s², and rows where that is below 1e-3 of J P Jᵀ (a converged filter away from
    vertical) keep J P Jᵀ (σ within 0.05 %; the firmware's per-sample cost)."""
    g0, g1, g2 = c[:, 2, 0], c[:, 2, 1], c[:, 2, 2]
    s2 = np.maximum(g0 * g0 + g1 * g1, _SIN_MIN * _SIN_MIN)
    t = np.einsum("nii->n", pp)
    out = np.array(var_jac, float)
    use = 6.75 * (t * t) >= 1e-3 * (s2 * var_jac)
    if not use.any():
        return out
    c, pp, var_jac, s2, t = c[use], pp[use], var_jac[use], s2[use], t[use]
    g0, g1, g2 = c[:, 2, 0], c[:, 2, 1], c[:, 2, 2]
    s = np.sqrt(s2)
    n = len(g0)
    m = np.zeros((n, 3, 3))
    a = g2 / (2.0 * s)
    m[:, 0, 0] = m[:, 1, 1] = m[:, 2, 2] = a
    g = c[:, 2, :]
    m[:, 2, :] -= g / (4.0 * s)[:, None]
    m[:, :, 2] -= g / (4.0 * s)[:, None]
    v = np.stack([g1, -g0, np.zeros(n)], axis=-1)
    m -= (g2 / (2.0 * s**3))[:, None, None] * v[:, :, None] * v[:, None, :]
    mp = m @ pp
    tr = np.einsum("nii->n", mp)
    var2 = var_jac + 2.0 * np.einsum("nij,nji->n", mp, mp) + tr * tr
    cap = t - np.einsum("ni,nij,nj->n", g, pp, g)
    out[use] = np.minimum(var2, cap)
    return out


def _vertical_length_var(c, pp):
    """Near vertical, inclination is the length of the vertical's tool-frame x/y part g_xy
    (sin I), and a length's error is at most its vector's (|‖a‖ − ‖b‖| ≤ ‖a − b‖), whose mean
    square is tr(J P Jᵀ): g = Cᵀ e_D (row 2 of C) moves as δg = g × δθ, so
    J = [(0, −g2, g1), (g2, 0, −g0)]; a turn about the vertical leaves g, and so the bound, as
    it is (the heading's σ does not count). The along-tilt Jacobian counts only the error's
    component along g_xy; within a few σ of vertical the across component lengthens g_xy too
    (second order, |tilt| folds at zero), so inclination errs high: on the interference
    scenario (0.5°, 32 runs) the online error was +1.3σ on average with a spread of 0.55σ, 40 %
    of rows within 1σ and 89 % within 2σ, the Rayleigh law of a 2-D error's length. The bound
    counts fully at the vertical and tapers linearly to nothing at VERTICAL_SIGMAS of it, where
    near-vertical blanking also stops (mean square of the bound, rad², per row)."""
    g0, g1, g2 = c[:, 2, 0], c[:, 2, 1], c[:, 2, 2]
    # the two quadratic forms with J's zeros taken out (the same sums as the C core's)
    var_h = (((g2 * g2) * pp[:, 1, 1] - 2.0 * (g2 * g1) * pp[:, 1, 2]) + (g1 * g1) * pp[:, 2, 2]) \
        + (((g2 * g2) * pp[:, 0, 0] - 2.0 * (g2 * g0) * pp[:, 0, 2]) + (g0 * g0) * pp[:, 2, 2])
    length2 = g0 * g0 + g1 * g1  # sin² I
    # rows farther than VERTICAL_SIGMAS of it (most) need no roots: the taper is 0 there
    near = VERTICAL_SIGMAS * VERTICAL_SIGMAS * var_h > length2
    taper = np.zeros(len(var_h))
    taper[near] = 1.0 - np.sqrt(length2[near]) / (VERTICAL_SIGMAS * np.sqrt(var_h[near]))
    return var_h * np.clip(taper, 0.0, 1.0)

"""The near-bit simulator: attitude, motion and sensor readings, exactly as docs/conventions.md.

Attitude: ``C_bn = Rz(A) · Ry(I) · Rz(ψ) · Rx(α) · Ry(β)`` with ψ = T_nominal − 90° the string's
rotation angle and (α, β) the coning (wobble) of the axis. Each scalar profile is an analytic
function of time with an analytic derivative, so the gyro is the exact body rate of that
attitude (C_bnᵀ Ċ_bn = [ω×]), not a finite difference:

    ω_b = Wᵀ[(Ry(I) Rz(ψ))ᵀ Ȧ e_z + Rz(ψ)ᵀ İ e_y + ψ̇ e_z] + Ry(β)ᵀ α̇ e_x + β̇ e_y,   W = Rx(α) Ry(β)

ψ(t) is the integral of the string speed, by Simpson's rule on the sample grid and its
midpoints (error far below 1e-9 rad for the smooth rpm profiles used here).

Readings (MWD gravity convention): G_b = C_bnᵀ(g_n − a_n) − (ω̇ × r + ω × (ω × r)), with a_n
the vibration, shocks and along-hole acceleration of the centre line and r the radial offset;
B_b = C_bnᵀ m_n, then soft iron, hard iron (+ axial drill-string field) in the tool frame;
gyro ω_b (+ Earth rate C_bnᵀ ω_ie). Then scale factor, misalignment, bias, noise, saturation
and quantisation. The random draws come from one ``numpy.random.Generator`` seeded by the
scenario, in a fixed order: same seed, same numbers, same bytes on disk.

Magnetic disturbances (optional ``[[anomaly]]`` and ``[[magnetisation_step]]`` tables): an
anomaly d_n, fixed in space, is added to the Earth field where the tool is (by its true
measured depth, or by time), and a magnetisation step Δh(t) to the hard iron:
B_b = S · C_bnᵀ (m_n + d_n(md)) + h + Δh(t). They draw no random numbers, so a scenario with
and without them has the same noise, vibration and shocks; the readings differ by exactly
Δb = S · C_bnᵀ d_n + Δh(t), which the truth records (``mag_anomaly_ut`` = |d_n|,
``mag_disturbance_ut`` = |Δb|, ``mag_disturbed`` = |Δb| > 0.05 µT). The truth angles stay
those of the attitude (azimuth true north, MTF of the Earth field alone).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np

from ..conventions.formulas import magnetic_toolface, wrap_2pi
from ..conventions.rotations import angles_from_dcm, earth_field_ned, quat_from_dcm, rot_x, rot_y, rot_z
from ..streams.stream import ReferenceField, SensorStream
from .scenario import Scenario, ScenarioError

EARTH_RATE = 7.2921159e-5  # rad/s
DISTURBED_UT = 0.05  # truth's mag_disturbed: |Δb| above this, µT


@dataclass
class Truth:
    """What really happened, per sample: attitude (rad), depth, rotation and steadiness."""

    time: np.ndarray
    inclination: np.ndarray
    azimuth: np.ndarray  # true north
    gtf: np.ndarray
    mtf: np.ndarray
    md: np.ndarray
    rpm: np.ndarray
    steady_s: np.ndarray  # time since the nominal inclination/azimuth last changed
    segment: np.ndarray
    static: np.ndarray
    quaternion: np.ndarray  # (n, 4), tool to navigation
    gyro: np.ndarray  # exact body rate, rad/s (n, 3)
    specific_gravity: np.ndarray  # G_b without sensor errors (n, 3), m/s²
    field_b: np.ndarray  # B_b of the Earth field alone (n, 3), µT
    # only for scenarios with magnetic disturbances ([[anomaly]], [[magnetisation_step]]):
    anomaly_n: Optional[np.ndarray] = None  # d_n, the anomaly field at the tool (n, 3), NED, µT
    disturbance_b: Optional[np.ndarray] = None  # Δb = S·C_bnᵀ d_n + Δh (n, 3), tool frame, µT

    @property
    def mag_disturbed(self) -> Optional[np.ndarray]:
        """Where the field the tool sees differs from reference plus initial iron by more
        than DISTURBED_UT (None without disturbances)."""
        if self.disturbance_b is None:
            return None
        return np.linalg.norm(self.disturbance_b, axis=1) > DISTURBED_UT

    def columns(self) -> dict:
        cols = {
            "time_s": self.time,
            "inc_deg": np.degrees(self.inclination),
            "azi_deg": np.degrees(self.azimuth),
            "gtf_deg": np.degrees(self.gtf),
            "mtf_deg": np.degrees(self.mtf),
            "md_m": self.md,
            "rpm": self.rpm,
            "steady_s": self.steady_s,
            "segment": self.segment,
            "static": self.static.astype(np.int8),
            "q0": self.quaternion[:, 0], "q1": self.quaternion[:, 1],
            "q2": self.quaternion[:, 2], "q3": self.quaternion[:, 3],
        }
        if self.disturbance_b is not None:
            cols["mag_anomaly_ut"] = np.linalg.norm(self.anomaly_n, axis=1)
            cols["mag_disturbance_ut"] = np.linalg.norm(self.disturbance_b, axis=1)
            cols["mag_disturbed"] = self.mag_disturbed.astype(np.int8)
        return cols


def _smooth(u):
    """½(1 − cos πu) on [0, 1] and its derivative d/du."""
    u = np.clip(u, 0.0, 1.0)
    return 0.5 * (1.0 - np.cos(np.pi * u)), 0.5 * np.pi * np.sin(np.pi * u)


def span_weight(x, lo, hi, edge):
    """Weight of the span [lo, hi) with raised-cosine edges of length ``edge`` inside it
    (edge <= (hi − lo)/2): exactly 0 outside, ½(1 − cos πu) over each edge, exactly 1
    between them; a plain window for edge = 0."""
    x = np.asarray(x, float)
    if edge > 0:
        up, _ = _smooth((x - lo) / edge)
        down, _ = _smooth((hi - x) / edge)
        return up * down
    return ((x >= lo) & (x < hi)).astype(float)


def anomaly_field(sc: Scenario, t, md):
    """d_n (n, 3), NED, µT: the sum of the scenario's anomalies where the tool is, at the
    true measured depth md (or time t, for time-defined anomalies)."""
    d = np.zeros((len(t), 3))
    for a in sc.anomalies:
        if a.md_m is not None:
            w = span_weight(md, a.md_m - 0.5 * a.length_m, a.md_m + 0.5 * a.length_m, a.edge_m)
        else:
            w = span_weight(t, a.start_s, a.start_s + a.duration_s, a.edge_s)
        d += w[:, None] * np.asarray(a.field_ned_ut, float)
    return d


def magnetisation_change(sc: Scenario, t):
    """Δh(t) (n, 3), tool frame, µT: the sum of the magnetisation steps so far."""
    dh = np.zeros((len(t), 3))
    for m in sc.magnetisation_steps:
        if m.ramp_s > 0:
            w, _ = _smooth((t - m.time_s) / m.ramp_s)
        else:
            w = (t >= m.time_s).astype(float)
        dh += w[:, None] * np.asarray(m.hard_iron_ut, float)
    return dh


def ramped_profile(t, starts, values, ramps, initial=None):
    """Piecewise profile: in segment k it goes from values[k-1] (``initial`` before the first
    segment; values[0] if None) to values[k] over ramps[k] seconds with the cosine
    smoothstep, then holds. Returns (value, d/dt) at times t."""
    starts = np.asarray(starts, float)
    values = np.asarray(values, float)
    ramps = np.asarray(ramps, float)
    k = np.clip(np.searchsorted(starts, t, side="right") - 1, 0, len(starts) - 1)
    prev = np.concatenate([[values[0] if initial is None else initial], values[:-1]])
    r = np.maximum(ramps[k], 1e-12)
    s, ds = _smooth((t - starts[k]) / r)
    v0, v1 = prev[k], values[k]
    inside = (t - starts[k]) < r
    return v0 + (v1 - v0) * s, np.where(inside, (v1 - v0) * ds / r, 0.0)


def _segment_arrays(sc: Scenario):
    segs = sc.segments
    starts = np.cumsum([0.0] + [s.duration_s for s in segs[:-1]])
    inc = []
    azi = []
    cur_i, cur_a = sc.initial_inclination_deg, sc.initial_azimuth_deg
    for s in segs:
        ti = cur_i if s.inclination_deg is None else s.inclination_deg
        ta = cur_a if s.azimuth_deg is None else s.azimuth_deg
        # azimuth takes the short way round
        ta = cur_a + ((ta - cur_a + 180.0) % 360.0 - 180.0)
        inc.append(ti)
        azi.append(ta)
        cur_i, cur_a = ti, ta
    ramps = [s.duration_s if s.ramp_s is None else min(s.ramp_s, s.duration_s) for s in segs]
    rpm_ramps = [min(s.rpm_ramp_s, s.duration_s) for s in segs]
    return starts, np.radians(inc), np.radians(azi), ramps, rpm_ramps


#: the longest run simulate() makes in one piece (it holds about 1 KB per sample: 10 GB)
MAX_SAMPLES = 10_000_000


def simulate(sc: Scenario, duration_s: float | None = None) -> tuple[SensorStream, Truth]:
    """Simulate a scenario; returns the sensor stream and its truth (see module docstring)."""
    if duration_s is not None and not duration_s > 0:
        raise ScenarioError(f"{sc.name}: duration {duration_s:g} s: must be > 0")
    rng = np.random.default_rng(sc.seed)
    fs = float(sc.sample_rate_hz)
    total = sc.duration_s if duration_s is None else min(duration_s, sc.duration_s)
    if not total * fs <= MAX_SAMPLES:
        raise ScenarioError(f"{sc.name}: {total:g} s at {fs:g} Hz is {total * fs:.3g} samples, more than the "
                            f"simulator's {MAX_SAMPLES:.0e} (a shorter --duration-s, or a lower rate)")
    n = int(np.floor(total * fs + 1e-9))
    t = np.arange(n) / fs
    segs = sc.segments
    starts, inc_t, azi_t, ramps, rpm_ramps = _segment_arrays(sc)
    seg_idx = np.clip(np.searchsorted(starts, t, side="right") - 1, 0, len(segs) - 1)
    is_static = np.array([s.static for s in segs])[seg_idx]

    # nominal attitude profiles and their derivatives, from the initial attitude
    inc, dinc = ramped_profile(t, starts, inc_t, ramps, np.radians(sc.initial_inclination_deg))
    azi, dazi = ramped_profile(t, starts, azi_t, ramps, np.radians(sc.initial_azimuth_deg))

    rpm_v = np.array([0.0 if s.static else s.rpm for s in segs])
    ss_v = np.array([0.0 if s.static else s.stick_slip for s in segs])
    wob_v = np.radians([0.0 if s.static else s.wobble_deg for s in segs])
    rop_v = np.array([0.0 if s.static else s.rop_m_per_h for s in segs]) / 3600.0
    w_ss = 2.0 * np.pi / sc.stick_slip_period_s

    def string_rate(tt):
        """String speed ω_z = 2π/60 · rpm(t)·(1 + a(t) sin(w t)) from rest, and rpm."""
        rpm, _ = ramped_profile(tt, starts, rpm_v, rpm_ramps, 0.0)
        amp, _ = ramped_profile(tt, starts, ss_v, rpm_ramps, 0.0)
        rpm_now = rpm * (1.0 + amp * np.sin(w_ss * tt))
        return 2.0 * np.pi / 60.0 * rpm_now, rpm_now

    def string_angle(tt):
        """ψ on the sample grid tt = arange(m)/fs (Simpson on samples and midpoints)."""
        om, _ = string_rate(tt)
        if len(tt) > 1:
            om_mid, _ = string_rate(tt[:-1] + 0.5 / fs)
            steps = (om[:-1] + 4.0 * om_mid + om[1:]) / (6.0 * fs)
            out = np.concatenate([[0.0], np.cumsum(steps)])
        else:
            out = np.zeros(len(tt))
        return out + (np.radians(sc.initial_toolface_deg) - 0.5 * np.pi)

    omega_z, rpm_now = string_rate(t)
    psi = string_angle(t)

    # wobble: coning of the axis at wobble_hz, amplitude ramped with the segment
    wamp, dwamp = ramped_profile(t, starts, wob_v, rpm_ramps, 0.0)
    wf = 2.0 * np.pi * sc.wobble_hz
    alpha = wamp * np.sin(wf * t)
    beta = wamp * np.cos(wf * t)
    dalpha = dwamp * np.sin(wf * t) + wamp * wf * np.cos(wf * t)
    dbeta = dwamp * np.cos(wf * t) - wamp * wf * np.sin(wf * t)

    m_n = earth_field_ned(sc.total_ut, np.radians(sc.dip_deg), np.radians(sc.declination_deg))

    if sc.align_mtf is not None:
        # shift the toolface phase so that the clean MTF at the given time is the given value
        # (the sample of the whole run, even when only a shorter prefix is simulated, so
        # that --duration-s gives the first rows of the whole run)
        t_al, mtf_target = float(sc.align_mtf[0]), np.radians(float(sc.align_mtf[1]))
        n_full = int(np.floor(sc.duration_s * fs + 1e-9))
        j = int(np.clip(round(t_al * fs), 0, max(n_full - 1, 0)))
        if j < n:
            c_j = _dcm(azi[j:j + 1], inc[j:j + 1], psi[j:j + 1], alpha[j:j + 1], beta[j:j + 1])[0]
        else:
            tj = np.arange(j + 1) / fs
            t1 = tj[-1:]
            wamp_j, _ = ramped_profile(t1, starts, wob_v, rpm_ramps, 0.0)
            c_j = _dcm(ramped_profile(t1, starts, azi_t, ramps, np.radians(sc.initial_azimuth_deg))[0],
                       ramped_profile(t1, starts, inc_t, ramps, np.radians(sc.initial_inclination_deg))[0],
                       string_angle(tj)[-1:], wamp_j * np.sin(wf * t1), wamp_j * np.cos(wf * t1))[0]
        b_j = c_j.T @ m_n
        psi += mtf_target - float(magnetic_toolface(b_j[0], b_j[1]))

    cbn = _dcm(azi, inc, psi, alpha, beta)
    cnb = np.swapaxes(cbn, -1, -2)

    # exact body rate of that attitude
    ez = np.array([0.0, 0.0, 1.0])
    ey = np.array([0.0, 1.0, 0.0])
    ex = np.array([1.0, 0.0, 0.0])
    r_ip = rot_y(inc) @ rot_z(psi)
    w_mat = rot_x(alpha) @ rot_y(beta)
    inner = (np.einsum("nji,j->ni", r_ip, ez) * dazi[:, None]
             + np.einsum("nji,j->ni", rot_z(psi), ey) * dinc[:, None]
             + ez[None, :] * omega_z[:, None])
    omega_b = (np.einsum("nji,nj->ni", w_mat, inner)
               + np.einsum("nji,j->ni", rot_y(beta), ex) * dalpha[:, None]
               + ey[None, :] * dbeta[:, None])
    # angular acceleration for the tangential term ω̇ × r: second-order differences of the
    # exact rate (the term is a few 0.01 m/s² at most, far below what that error could matter)
    if n > 2:
        domega_b = np.gradient(omega_b, 1.0 / fs, axis=0)
    else:
        domega_b = np.zeros_like(omega_b)

    # along-hole motion
    md = sc.start_md_m + _integrate_rop(t, starts, rop_v, rpm_ramps, fs)
    _, drop = ramped_profile(t, starts, rop_v, rpm_ramps, 0.0)

    g = sc.gravity
    g_n = np.array([0.0, 0.0, g])
    # vibration and shocks are accelerations of the centre line, taken in the tool frame
    vib = _vibration(rng, t, seg_idx, segs, fs) * g
    shocks = _shocks(rng, t, seg_idx, segs, fs) * g
    a_b = vib + shocks
    a_b[:, 2] += drop
    clean_g = np.einsum("nji,j->ni", cbn, g_n)
    r = np.array([sc.accel.offset_m[0], sc.accel.offset_m[1], 0.0])
    rot_terms = np.cross(domega_b, r) + np.cross(omega_b, np.cross(omega_b, r))
    g_b = clean_g - a_b - rot_terms

    b_earth = np.einsum("nji,j->ni", cbn, m_n)
    soft = np.asarray(sc.mag.soft_iron, float)
    hard = np.asarray(sc.mag.hard_iron_ut, float) + np.array([0.0, 0.0, sc.mag.axial_ut])
    if sc.has_disturbances:
        # no random draws here: the noise of the same scenario without them is unchanged
        d_n = anomaly_field(sc, t, md)
        b_anom = np.einsum("nji,nj->ni", cbn, d_n)
        dh = magnetisation_change(sc, t)
        b_b = (b_earth + b_anom) @ soft.T + (hard + dh)
        delta_b = b_anom @ soft.T + dh
    else:
        d_n = delta_b = None
        b_b = b_earth @ soft.T + hard

    if sc.mag.delay_s > 0.0 and n > 1:
        # the fluxgates read the field of delay_s earlier: each component interpolated at t − δ
        # between the true samples (before the first sample, the first)
        b_b = np.stack([np.interp(t - sc.mag.delay_s, t, b_b[:, i]) for i in range(3)], axis=1)

    w_b = omega_b.copy()
    if sc.gyro.earth_rate:
        lat = np.radians(sc.latitude_deg)
        w_ie = EARTH_RATE * np.array([np.cos(lat), 0.0, -np.sin(lat)])
        w_b += np.einsum("nji,j->ni", cbn, w_ie)

    acc = _sensor(rng, g_b, sc.accel.scale, sc.accel.misalignment_rad, sc.accel.bias_ms2,
                  sc.accel.noise_ms2, None if sc.accel.range_g is None else sc.accel.range_g * g,
                  sc.accel.lsb_ms2)
    mag = _sensor(rng, b_b, (0.0, 0.0, 0.0), (0.0,) * 6, (0.0, 0.0, 0.0), sc.mag.noise_ut,
                  sc.mag.range_ut, sc.mag.lsb_ut)
    d2r = np.pi / 180.0
    gyr = _sensor(rng, w_b, sc.gyro.scale, (0.0,) * 6, tuple(np.asarray(sc.gyro.bias_dps) * d2r),
                  sc.gyro.noise_dps * d2r, None if sc.gyro.range_dps is None else sc.gyro.range_dps * d2r,
                  None if sc.gyro.lsb_dps is None else sc.gyro.lsb_dps * d2r)

    inc_true, azi_true, gtf_true = angles_from_dcm(cbn)
    mtf_true = magnetic_toolface(b_earth[:, 0], b_earth[:, 1])
    moving = (dinc != 0.0) | (dazi != 0.0)
    last_move = np.maximum.accumulate(np.where(moving, t, -np.inf)) if n else t
    steady = np.where(np.isfinite(last_move), t - last_move, t - (t[0] if n else 0.0))

    md_channel = None
    if sc.md_channel == "all":
        md_channel = md.copy()
    elif sc.md_channel == "stops":
        md_channel = np.where(is_static, md, np.nan)

    # the simulated Earth field is the reference exactly (the disturbances are not in it)
    reference = ReferenceField(sc.total_ut, sc.dip_deg, sc.declination_deg, g, dip_sigma_deg=0.0)
    stream = SensorStream(time=t, acc=acc, mag=mag, gyr=gyr, md=md_channel, reference=reference,
                          source=f"simulated:{sc.name}")
    truth = Truth(
        time=t, inclination=inc_true, azimuth=azi_true, gtf=gtf_true, mtf=mtf_true, md=md,
        rpm=rpm_now, steady_s=steady, segment=seg_idx, static=is_static,
        quaternion=quat_from_dcm(cbn), gyro=omega_b, specific_gravity=clean_g - a_b - rot_terms,
        field_b=b_earth, anomaly_n=d_n, disturbance_b=delta_b,
    )
    return stream, truth


def _dcm(azi, inc, psi, alpha, beta):
    return rot_z(azi) @ rot_y(inc) @ rot_z(psi) @ rot_x(alpha) @ rot_y(beta)


def _integrate_rop(t, starts, rop_v, ramps, fs):
    n = len(t)
    if n < 2:
        return np.zeros(n)
    v, _ = ramped_profile(t, starts, rop_v, ramps, 0.0)
    vm, _ = ramped_profile(t[:-1] + 0.5 / fs, starts, rop_v, ramps, 0.0)
    inc = (v[:-1] + 4.0 * vm + v[1:]) / (6.0 * fs)
    return np.concatenate([[0.0], np.cumsum(inc)])


def _vibration(rng, t, seg_idx, segs, fs):
    """Per-axis vibration in g: white Gaussian, or band-limited white noise rescaled to σ."""
    n = len(t)
    out = np.zeros((n, 3))
    white = rng.standard_normal((n, 3))
    for k, s in enumerate(segs):
        rows = seg_idx == k
        if not rows.any() or s.static:
            continue
        sigma = np.asarray(s.vibration_g, float)
        if s.vibration_band_hz is not None:
            from scipy.signal import butter, sosfiltfilt

            lo, hi = (float(x) for x in s.vibration_band_hz)
            hi = min(hi, 0.45 * fs)
            sos = butter(4, [lo, hi], btype="bandpass", fs=fs, output="sos")
            seg = white[rows]
            if seg.shape[0] > 30:
                seg = sosfiltfilt(sos, seg, axis=0)
                std = seg.std(axis=0)
                seg = seg / np.where(std > 0, std, 1.0)
            out[rows] = seg * sigma
        else:
            out[rows] = white[rows] * sigma
    return out


def _shocks(rng, t, seg_idx, segs, fs):
    """Lateral shocks: Poisson arrivals, half-sine pulses in a random radial direction (g)."""
    n = len(t)
    out = np.zeros((n, 3))
    dt = 1.0 / fs
    for k, s in enumerate(segs):
        if s.static or s.shock_rate_hz <= 0 or s.shock_g <= 0:
            continue
        rows = np.flatnonzero(seg_idx == k)
        if rows.size == 0:
            continue
        count = rng.poisson(s.shock_rate_hz * rows.size * dt)
        starts = rng.choice(rows, size=count, replace=True) if count else np.array([], int)
        dirs = rng.uniform(0.0, 2.0 * np.pi, count)
        amps = s.shock_g * rng.uniform(0.5, 1.0, count)
        width = max(1, int(round(s.shock_ms * 1e-3 * fs)))
        for j0, d, a in zip(starts, dirs, amps):
            j1 = min(n, j0 + width)
            pulse = a * np.sin(np.pi * (np.arange(j1 - j0) + 0.5) / width)
            out[j0:j1, 0] += pulse * np.cos(d)
            out[j0:j1, 1] += pulse * np.sin(d)
    return out


def _sensor(rng, true, scale, misalignment, bias, noise, full_scale, lsb):
    """Sensor model: (I + S + M)·x + bias + noise, then saturation and quantisation."""
    m = np.eye(3) + np.diag(np.asarray(scale, float))
    xy, xz, yx, yz, zx, zy = (float(v) for v in misalignment)
    m += np.array([[0.0, xy, xz], [yx, 0.0, yz], [zx, zy, 0.0]])
    out = true @ m.T + np.asarray(bias, float)
    if noise > 0:
        out += noise * rng.standard_normal(out.shape)
    if full_scale is not None:
        out = np.clip(out, -full_scale, full_scale)
    if lsb is not None and lsb > 0:
        out = np.round(out / lsb) * lsb
    return out


def truth_angles_deg(truth: Truth) -> dict:
    """Truth angles in degrees, wrapped as in files."""
    return {
        "inc_deg": np.degrees(truth.inclination),
        "azi_deg": np.degrees(wrap_2pi(truth.azimuth)),
        "gtf_deg": np.degrees(truth.gtf),
        "mtf_deg": np.degrees(truth.mtf),
    }

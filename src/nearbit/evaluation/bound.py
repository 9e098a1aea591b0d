"""The physical limit: Cramér-Rao lower bound on inclination and azimuth of a steady window.

Model (docs/conventions.md frames and signs). Over a steady window the inclination I and azimuth A
are fixed and the tool turns about its own axis, T(t_k) = T0 + φ_k, with φ_k known (a perfect
gyro). Parameters θ = (I, A, T0), radians. Each sample k gives

    G_k = C_bn(I, A, T0 + φ_k)ᵀ · (0, 0, g)  + N(0, diag(σ_a,k²))     (m/s², MWD gravity sign)
    B_k = C_bn(I, A, T0 + φ_k)ᵀ · m_n        + N(0, diag(σ_m,k²))     (µT)

with m_n = F·(cos θ cos D, cos θ sin D, sin θ) the known reference field. The noise is white
and independent between samples and axes; σ_a per tool axis combines the vibration
(σ_g·g) and the accelerometer noise in quadrature. The Fisher information is

    J = Σ_k  S_G,kᵀ R_a,k⁻¹ S_G,k + S_B,kᵀ R_m,k⁻¹ S_B,k,      S_·,k = ∂h_k/∂θ (3 × 3),

computed analytically: a change dθ of the angles turns the attitude by a small rotation δ in n,
dC_bn = [δ×]·C_bn, with δ = Rz(A)·e_y dI + e_z dA + t dT (t the tool axis in n), so the
predicted reading h = C_bnᵀ·v changes by dh = C_bnᵀ (v × δ). The bound is diag(J⁻¹)^½.

What it assumes, and so what it means:

* white, independent, Gaussian vibration and noise (band-limited vibration of the same σ
  carries fewer independent samples, so there the white-noise figure is optimistic);
* the gyro is perfect (φ known exactly): any gyro error only adds unknowns, so this lowers the
  bound; biases, scale factors, misalignments, radial offsets, wobble, shocks, saturation and
  quantisation are not in the model (the simulator's truth may contain them);
* the reference field (F, dip, declination) and g are known exactly (optionally the dip is a
  nuisance parameter with a prior σ, ``dip_sigma_deg``). A known dip lets the magnetometer
  fix inclination too, except for the rotation about the field vector, so with the field known
  exactly σ_I can be far below the accelerometer-only σ_a/(g·√N) (near north/south azimuths);
* the attitude is exactly steady over the whole window, and the estimator may use every sample
  of it. A filter that forgets (finite memory) cannot reach it, which is fair: the bound is the
  limit of the data, not of a particular filter.

For isotropic noise per sensor, J does not depend on the toolface sequence at all: in terms of
δ it is N·(g²/σ_a²·(I − e_z e_zᵀ) + F²/σ_m²·(I − u u ᵀ)), u = m_n/F. With the accelerometers
alone, σ_I = σ_a/(g·√N) exactly and the azimuth is not observable (reported as inf).
Unobservable combinations (vertical tool: A and T0 inseparable) are reported as inf.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..conventions.formulas import angle_diff_deg, circular_mean
from ..conventions.rotations import dcm_from_angles, earth_field_ned

PARAMS = ("inc", "azi", "tf")
#: σ below this (sensor units) is treated as this, so a noise-free channel gives a tiny, finite
#: bound instead of a division by zero
SIGMA_FLOOR = 1e-12


def _sigma_array(sigma, n: int) -> np.ndarray:
    """σ as (n, 3): a scalar (all axes), (3,) per axis, or (n, 3) per sample; inf = no sensor."""
    s = np.asarray(sigma, float)
    if s.ndim == 0:
        s = np.full((n, 3), float(s))
    elif s.shape == (3,):
        s = np.broadcast_to(s, (n, 3))
    elif s.shape == (n,):
        s = np.repeat(s[:, None], 3, axis=1)
    elif s.shape != (n, 3):
        raise ValueError(f"sigma must be a scalar, (3,), ({n},) or ({n}, 3); got shape {s.shape}")
    if np.any(np.isnan(s)) or np.any(s < 0):
        raise ValueError("sigma must be >= 0 (inf for an absent sensor)")
    return np.maximum(s, SIGMA_FLOOR)


def sensitivities(inc, azi, toolface, vec_n) -> np.ndarray:
    """∂(C_bnᵀ·v)/∂(I, A, T) for each sample, shape (n, 3 readings, 3 parameters).

    inc, azi scalars (rad); toolface (n,) rad; vec_n the reference vector in n (any unit: the
    result carries it per radian).
    """
    tf = np.atleast_1d(np.asarray(toolface, float))
    c = dcm_from_angles(np.full(tf.shape, float(inc)), np.full(tf.shape, float(azi)), tf)
    v = np.asarray(vec_n, float)
    axis_t = c[:, :, 2]  # tool axis in n
    d_inc = np.array([-np.sin(azi), np.cos(azi), 0.0])
    d_azi = np.array([0.0, 0.0, 1.0])
    deltas = np.stack([np.broadcast_to(d_inc, axis_t.shape), np.broadcast_to(d_azi, axis_t.shape),
                       axis_t], axis=-1)  # (n, 3, 3 params), columns δ per unit parameter
    v_cross = np.cross(v[None, :, None], deltas, axis=1)  # v × δ, (n, 3, 3)
    return np.einsum("nji,njp->nip", c, v_cross)  # C_bnᵀ (v × δ)


def fisher_steady(inc_rad, azi_rad, toolface_rad, sigma_acc_ms2, sigma_mag_ut, total_ut, dip_deg,
                  gravity: float = 9.80665, declination_deg: float = 0.0,
                  dip_sigma_deg: float = 0.0) -> np.ndarray:
    """Fisher information (per rad²) of θ = (I, A, T0) over the samples of a steady window,
    toolface_rad (n,) = T0 + φ_k. σ's as in :func:`crlb_steady` (also (n,) or (n, 3) per
    sample); azi_rad is the true azimuth when declination_deg is given (else magnetic).

    dip_sigma_deg = 0: the dip is known exactly (3 × 3). > 0: the dip is a fourth unknown with
    a Gaussian prior of that σ (inf: no prior; the data still fix it through G·B), and J is
    4 × 4 over (I, A, T0, dip)."""
    tf = np.atleast_1d(np.asarray(toolface_rad, float))
    n = tf.size
    sa = _sigma_array(sigma_acc_ms2, n)
    sm = _sigma_array(sigma_mag_ut, n)
    m_n = earth_field_ned(total_ut, np.radians(dip_deg), np.radians(declination_deg))
    s_g = sensitivities(inc_rad, azi_rad, tf, np.array([0.0, 0.0, gravity]))
    s_b = sensitivities(inc_rad, azi_rad, tf, m_n)
    if dip_sigma_deg and dip_sigma_deg > 0:
        dip, dec = np.radians(dip_deg), np.radians(declination_deg)
        dm = total_ut * np.array([-np.sin(dip) * np.cos(dec), -np.sin(dip) * np.sin(dec), np.cos(dip)])
        c = dcm_from_angles(np.full(n, float(inc_rad)), np.full(n, float(azi_rad)), tf)
        s_dip = np.einsum("nji,j->ni", c, dm)[:, :, None]
        s_g = np.concatenate([s_g, np.zeros((n, 3, 1))], axis=2)
        s_b = np.concatenate([s_b, s_dip], axis=2)
        prior = np.zeros((4, 4))
        prior[3, 3] = 1.0 / np.radians(dip_sigma_deg) ** 2 if np.isfinite(dip_sigma_deg) else 0.0
    else:
        prior = 0.0
    return prior + (np.einsum("nip,ni,niq->pq", s_g, 1.0 / sa**2, s_g)
            + np.einsum("nip,ni,niq->pq", s_b, 1.0 / sm**2, s_b))


def bound_from_fisher(fisher, rel_tol: float = 1e-12) -> np.ndarray:
    """1σ bound sqrt(diag(J⁻¹)) of a symmetric PSD Fisher matrix, inf for parameters that are
    not observable (J singular along a direction that involves them)."""
    j = np.asarray(fisher, float)
    d = np.sqrt(np.clip(np.diag(j), 0.0, None))
    out = np.full(len(d), np.inf)
    seen = d > 0
    if not seen.any():
        return out
    idx = np.flatnonzero(seen)
    js = j[np.ix_(idx, idx)] / np.outer(d[idx], d[idx])  # unit diagonal: scale-free test
    w, v = np.linalg.eigh(js)
    keep = w > rel_tol * max(w.max(), 1e-300)
    inv = (v[:, keep] / w[keep]) @ v[:, keep].T
    null = v[:, ~keep]
    for a, i in enumerate(idx):
        if null.size and np.max(np.abs(null[a])) > 1e-6:
            continue  # this parameter moves along an unobservable direction
        out[i] = np.sqrt(inv[a, a]) / d[i]
    return out


def crlb_steady(inc_deg, azi_deg, toolface_deg_array, sigma_acc_ms2, sigma_mag_ut, total_ut,
                dip_deg, gravity: float = 9.80665, declination_deg: float = 0.0,
                dip_sigma_deg: float = 0.0) -> dict:
    """Cramér-Rao 1σ lower bounds (degrees) on inclination, azimuth and toolface offset T0.

    inc_deg, azi_deg: the steady attitude (azimuth magnetic, or true when declination_deg is
    given: the bound is the same). toolface_deg_array: gravity toolface of every sample of the
    window (T0 + φ_k; only the known rotation φ matters). sigma_acc_ms2: white accelerometer σ
    per axis (vibration σ_g·g and sensor noise in quadrature), m/s², a scalar, per axis (3,)
    (a diagonal R) or per sample (n,) / (n, 3); sigma_mag_ut likewise in µT; ``inf`` means the
    sensor is absent. total_ut, dip_deg: the reference field; gravity m/s². dip_sigma_deg:
    0 (default) = the dip is known exactly; > 0 = the dip is a nuisance parameter with that
    prior σ (the magnetometer then tells less about inclination; see :func:`fisher_steady`).

    Returns dict(inc_deg=σ_I, azi_deg=σ_A, tf_deg=σ_T0); inf where not observable. See the
    module docstring for what the bound assumes.
    """
    j = fisher_steady(np.radians(inc_deg), np.radians(azi_deg), np.radians(toolface_deg_array),
                      sigma_acc_ms2, sigma_mag_ut, total_ut, dip_deg, gravity, declination_deg,
                      dip_sigma_deg)
    b = np.degrees(bound_from_fisher(j))
    return {"inc_deg": float(b[0]), "azi_deg": float(b[1]), "tf_deg": float(b[2])}


@dataclass
class HoldBound:
    """The bound at the end of one steady hold of a simulated run.

    The window runs from the moment the true inclination/azimuth last stopped changing to the
    last sample of ``segment`` (it may span earlier segments with the same attitude). Times in
    s, angles in degrees; sigma_acc_ms2 is the window's RMS per-axis σ (vibration and noise).
    """

    segment: int
    label: str
    t_start: float
    t_end: float
    n: int
    inc_deg: float
    azi_deg: float
    static: bool
    sigma_acc_ms2: tuple
    sigma_mag_ut: float
    bound: dict
    white: bool = True  #: False if any vibration in the window is band-limited or has shocks
    #: effects present in the scenario over this window that the bound does not model
    #: (sensor biases, scale, misalignment, radial offset, hard/soft iron, gyro errors, wobble,
    #: shocks, band-limited vibration, saturation, quantisation, rate of penetration)
    unmodelled: tuple = ()
    rows: slice = field(default_factory=lambda: slice(0, 0), repr=False)


def _truth_arrays(truth):
    if hasattr(truth, "steady_s"):
        return (np.asarray(truth.time, float), np.degrees(truth.inclination), np.degrees(truth.azimuth),
                np.degrees(truth.gtf), np.asarray(truth.steady_s, float), np.asarray(truth.segment, int))
    return (np.asarray(truth["time_s"], float), np.asarray(truth["inc_deg"], float),
            np.asarray(truth["azi_deg"], float), np.asarray(truth["gtf_deg"], float),
            np.asarray(truth["steady_s"], float), np.asarray(truth["segment"], int))


def _unmodelled(sc, segs) -> tuple:
    a, m, g = sc.accel, sc.mag, sc.gyro
    out = []
    checks = [
        ("accelerometer bias", any(a.bias_ms2)), ("accelerometer scale", any(a.scale)),
        ("accelerometer misalignment", any(a.misalignment_rad)), ("radial offset", any(a.offset_m)),
        ("accelerometer range/lsb", a.range_g is not None or a.lsb_ms2 is not None),
        ("hard iron", any(m.hard_iron_ut) or m.axial_ut != 0.0),
        ("soft iron", not np.allclose(np.asarray(m.soft_iron, float), np.eye(3))),
        ("magnetometer range/lsb", m.range_ut is not None or m.lsb_ut is not None),
        ("gyro errors", g.noise_dps > 0 or any(g.bias_dps) or any(g.scale) or g.earth_rate),
        ("wobble", any((not s.static) and s.wobble_deg > 0 for s in segs)),
        ("shocks", any((not s.static) and s.shock_rate_hz > 0 and s.shock_g > 0 for s in segs)),
        ("band-limited vibration", any((not s.static) and s.vibration_band_hz is not None for s in segs)),
        ("stick-slip", any((not s.static) and s.stick_slip > 0 for s in segs)),
        ("rate of penetration", any((not s.static) and s.rop_m_per_h > 0 for s in segs)),
    ]
    for name, present in checks:
        if present:
            out.append(name)
    return tuple(out)


def hold_bounds(scenario, truth, min_window_s: float = 1.0, dip_sigma_deg: float = 0.0) -> list:
    """The bound at the end of every steady hold of a simulated scenario.

    A hold is a segment whose last sample has been steady (truth ``steady_s``) for at least
    ``min_window_s``; its window is the steady stretch ending there. σ per sample and tool axis:
    the segment's ``vibration_g`` (0 in static segments) times g, with the accelerometer's
    ``noise_ms2`` in quadrature; magnetometer σ = ``noise_ut``; dip_sigma_deg as in
    :func:`crlb_steady` (the simulator's field is exact, so 0 is the bound of its data). truth: a
    :class:`nearbit.sim.Truth` or its ``columns()`` dict. Returns a list of :class:`HoldBound`.
    """
    t, inc, azi, gtf, steady, seg = _truth_arrays(truth)
    g = scenario.gravity
    segs = scenario.segments
    vib = np.array([(0.0, 0.0, 0.0) if s.static else tuple(s.vibration_g) for s in segs], float)
    coloured = np.array([(not s.static) and (s.vibration_band_hz is not None
                                             or (s.shock_rate_hz > 0 and s.shock_g > 0)) for s in segs])
    sa_rows = np.sqrt((vib[seg] * g) ** 2 + scenario.accel.noise_ms2 ** 2)
    sm = float(scenario.mag.noise_ut)
    out = []
    for k, s in enumerate(segs):
        rows_k = np.flatnonzero(seg == k)
        if rows_k.size == 0:
            continue
        j1 = int(rows_k[-1])
        if steady[j1] < min_window_s:
            continue
        t0 = t[j1] - steady[j1]
        j0 = int(np.searchsorted(t, t0 - 1e-9))
        if j0 > 0 and j0 < j1:
            j0 += 1  # that row is the last one still moving
        win = slice(j0, j1 + 1)
        inc_m = float(np.mean(inc[win]))
        azi_m = float(np.degrees(circular_mean(np.radians(azi[win]))))
        b = crlb_steady(inc_m, azi_m, gtf[win], sa_rows[win], sm, scenario.total_ut, scenario.dip_deg,
                        g, scenario.declination_deg, dip_sigma_deg)
        out.append(HoldBound(
            unmodelled=_unmodelled(scenario, [segs[i] for i in np.unique(seg[win])]),
            segment=k, label=s.label or f"segment {k + 1}", t_start=float(t[j0]), t_end=float(t[j1]),
            n=j1 + 1 - j0, inc_deg=inc_m, azi_deg=azi_m, static=bool(s.static),
            sigma_acc_ms2=tuple(float(x) for x in np.sqrt(np.mean(sa_rows[win] ** 2, axis=0))),
            sigma_mag_ut=sm, bound=b, white=not bool(coloured[np.unique(seg[win])].any()), rows=win,
        ))
    return out


def ratio_to_bound(errors_deg, bound_deg):
    """RMS of errors_deg over its last axis divided by bound_deg (1.0 = at the limit).

    errors_deg: the method's errors (deg) at the end of a hold: over Monte-Carlo runs, or over
    the last samples of one run (shape (..., m)); NaNs are ignored. bound_deg: the 1σ bound,
    shape broadcastable to errors_deg.shape[:-1]. A ratio below 1 on many trials means the
    method or the bound's assumptions are wrong; on one run it can happen by chance.
    """
    e = np.asarray(errors_deg, float)
    if e.ndim == 0:
        e = e[None]
    with np.errstate(invalid="ignore"):
        rms = np.sqrt(np.nanmean(e**2, axis=-1))
    return rms / np.asarray(bound_deg, float)


def hold_ratios(result, truth, holds, end_s: float = 1.0) -> list:
    """Per hold: RMS error of a result over the last ``end_s`` seconds of the hold and its ratio
    to the bound, for inclination and azimuth (true azimuth; errors wrapped).

    result: a :class:`nearbit.streams.results.SurveyResult` or a dict with time_s, inc_deg,
    azi_deg; its rows must be the truth's rows (same times). Returns a list of dicts with
    label, t_end, inc_rms, inc_bound, inc_ratio, azi_rms, azi_bound, azi_ratio (degrees).
    """
    cols = result.columns() if hasattr(result, "columns") else result
    t, inc, azi, _, _, _ = _truth_arrays(truth)
    r_t = np.asarray(cols["time_s"], float)
    r_inc = np.asarray(cols["inc_deg"], float)
    r_azi = np.asarray(cols["azi_deg"], float)
    out = []
    for h in holds:
        sel = (t >= h.t_end - end_s + 1e-9) & (t <= h.t_end + 1e-9)
        j = np.flatnonzero(sel)
        ri = np.searchsorted(r_t, t[j] - 1e-9)
        ok = (ri < len(r_t))
        ri, j = ri[ok], j[ok]
        ok = np.abs(r_t[ri] - t[j]) < 1e-6
        ri, j = ri[ok], j[ok]
        e_inc = r_inc[ri] - inc[j]
        e_azi = angle_diff_deg(r_azi[ri], azi[j])
        row = {"label": h.label, "t_end": h.t_end}
        for name, e in (("inc", e_inc), ("azi", e_azi)):
            b = h.bound[f"{name}_deg"]
            rms = float(np.sqrt(np.nanmean(e**2))) if e.size and np.isfinite(e).any() else float("nan")
            row[f"{name}_rms"] = rms
            row[f"{name}_bound"] = b
            row[f"{name}_ratio"] = float(ratio_to_bound(e, b)) if e.size else float("nan")
        out.append(row)
    return out


def crlb_whole_run(scenario, truth, times_s, sigma_mag_ut=None) -> dict:
    """Bound on inclination and azimuth at given times from *all* samples up to each time,
    the gyro taken as perfect (1σ, degrees).

    With a perfect gyro the attitude history is known up to one constant rotation ε of the
    navigation frame, C_est(t) = Exp([ε×])·C(t), so every sample since the start informs the
    same three numbers: a reading of the navigation-frame vector v (gravity or the field) is
    h_k = C_kᵀ v − C_kᵀ [v×] ε, and the Fisher information up to sample n is
    J = Σ_k [v×]ᵀ C_k R_k⁻¹ C_kᵀ [v×] over both sensors. The tool axis then moves by ε × t,
    which maps to (dI, dA). This is the limit of a causal filter that carries what it learnt in
    earlier holds across ramps and rotations, which the per-hold bound of :func:`hold_bounds`
    does not count; it lies below it. Same assumptions otherwise: white, independent samples,
    the scenario's vibration σ per axis and noise, the field and gravity known exactly.
    """
    from ..conventions.rotations import dcm_from_quat, earth_field_ned, skew

    tr = truth.columns() if hasattr(truth, "columns") else truth
    t = np.asarray(tr["time_s"], float)
    q = np.column_stack([tr["q0"], tr["q1"], tr["q2"], tr["q3"]])
    seg = np.asarray(tr["segment"], int)
    g = scenario.gravity
    vib = np.array([(0.0, 0.0, 0.0) if s.static else tuple(s.vibration_g) for s in scenario.segments], float)
    inv_a = 1.0 / ((vib[seg] * g) ** 2 + scenario.accel.noise_ms2 ** 2)  # (n, 3) per tool axis
    sm = float(scenario.mag.noise_ut if sigma_mag_ut is None else sigma_mag_ut)
    c = dcm_from_quat(q)
    # C R⁻¹ Cᵀ per sample for the accelerometer (diagonal R in the tool frame)
    w_acc = np.einsum("nij,nj,nkj->nik", c, inv_a, c)
    sg = skew(np.array([0.0, 0.0, g]))
    sb = skew(earth_field_ned(scenario.total_ut, np.radians(scenario.dip_deg), np.radians(scenario.declination_deg)))
    j_acc = np.einsum("ji,njk,kl->nil", sg, w_acc, sg)
    j_mag = (sb.T @ sb) / sm**2 if sm > 0 else np.zeros((3, 3))
    cum = np.cumsum(j_acc, axis=0)
    out = {"time_s": [], "inc_deg": [], "azi_deg": []}
    for tt in np.atleast_1d(times_s):
        k = int(np.clip(np.searchsorted(t, tt - 1e-9), 0, len(t) - 1))
        J = cum[k] + (k + 1) * j_mag
        cov = np.linalg.pinv(J, rcond=1e-15)
        ax = c[k][:, 2]
        inc = np.arctan2(np.hypot(ax[0], ax[1]), ax[2])
        h = np.hypot(ax[0], ax[1])
        # d(axis) = ε × axis = −[axis×] ε; dI = −d(axis_z)/sin I; dA = (x dy − y dx)/h²
        d_axis = -skew(ax)
        g_inc = -d_axis[2] / max(np.sin(inc), 1e-12)
        g_azi = (ax[0] * d_axis[1] - ax[1] * d_axis[0]) / max(h * h, 1e-24)
        out["time_s"].append(float(t[k]))
        out["inc_deg"].append(float(np.degrees(np.sqrt(max(g_inc @ cov @ g_inc, 0.0)))))
        out["azi_deg"].append(float(np.degrees(np.sqrt(max(g_azi @ cov @ g_azi, 0.0)))))
    return {k: np.asarray(v) for k, v in out.items()}

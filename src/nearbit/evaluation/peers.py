"""Outside attitude filters ("peers") run on nearbit streams, for comparison tables.

Peers: VQF (``vqf``: online with its default tauAcc = 3 s, online with tauAcc tuned for a
steady drilling tool, and the acausal ``offlineVQF``), x-io Fusion (``imufusion``) and
Madgwick / Mahony (``ahrs``). Each is a general-purpose AHRS built for human or vehicle
motion; none knows the reference field's dip, the tool's steadiness or the survey conventions.
Install with ``pip install nearbit[peers]``.

What the adapter does (docs/conventions.md for nearbit's side, each library's own docs for theirs):

* Sensor frame: the ISCWSA tool frame is handed to every peer unchanged (all of them accept any
  right-handed sensor frame).
* Accelerometer: nearbit streams carry the MWD gravity convention (a static tool reads
  G_b = C_bnᵀ(0, 0, g)); every peer wants specific force, f = −G_b: in m/s² for VQF and ahrs,
  in g (÷ the reference gravity) for Fusion. Gyro: rad/s for VQF and ahrs, deg/s for Fusion.
  Magnetometer: µT as is (all peers normalise it or work in arbitrary units).
* Earth frame of each peer: VQF is ENU (checked: its 9D quaternion maps the tool to East-North-
  Up), Madgwick (ahrs) NWU, Mahony (ahrs) ENU, Fusion is set to NED (``settings.convention``
  set as a property). North is the horizontal projection of the measured field, i.e.
  magnetic north. With q the peer's quaternion (sensor to its earth frame e, scalar first)
  and C_en the fixed change of axes from NED to e:
  C_bn(magnetic) = C_enᵀ · C(q); the true-north attitude is Rz(D) · C_bn(magnetic), D the
  reference declination. Inclination, azimuth (true) and GTF are then read back from C_bn as
  in docs/conventions.md.
* MTF is the magnetic toolface of the peer's own attitude: atan2(Bx, By) of the reference
  field predicted in the tool frame, C_bnᵀ·m_n (not the raw magnetometer), so all four angles
  of a row come from one attitude.
* Timing: Fusion, Madgwick and Mahony compare reading k with their prior attitude and then
  integrate gyro sample k over one step, so their output after sample k is the attitude at
  t(k+1). The adapter rotates it back by ω_k·ts about the tool frame (exact exponential) so
  that row k is the attitude at t(k); without this the toolface would be scored one step off
  (1.8° at 30 rpm, 100 Hz). VQF integrates first and corrects after; its output is used as is.
  Inclination and azimuth are unaffected either way (the step is a turn about the tool axis).
* Initialisation: VQF and Fusion initialise themselves. ahrs's Madgwick batch mode starts
  from an NED e-compass while the filter runs in NWU (a library inconsistency), so the
  adapter runs both ahrs filters sample by sample (their ``updateMARG``) from the classic
  static-survey attitude of the first sample, expressed in each filter's own frame.
* Unusable rows (non-finite readings) repeat the last usable readings to the filter and get
  NaN angles, with the reason in ``status``.

Gains are the libraries' defaults unless a method name says otherwise (Fusion: gain 0.5, no
rejection; gyroscope range set to 2000 °/s; Madgwick MARG gain 0.041; Mahony k_P 1, k_I 0.3);
``options`` of :func:`run_peer` override them.
"""
from __future__ import annotations

import numpy as np

from ..conventions.formulas import magnetic_toolface, survey_angles
from ..conventions.rotations import (
    angles_from_dcm, dcm_from_angles, dcm_from_quat, quat_from_dcm, quat_from_rotvec, quat_multiply,
    rot_z,
)
from ..streams.results import SurveyResult
from ..streams.stream import FLAG_NAN, ReferenceField, SensorStream, flag_reasons

#: peer method names accepted by :func:`run_peer`
PEERS = ("vqf", "vqf-tuned", "vqf-offline", "fusion", "madgwick", "mahony")
#: tauAcc (s) of "vqf-tuned": the accelerometer low-pass of VQF long enough to average 1-3 g
#: of vibration over a steady hold (default 3 s is for human motion). Chosen once on the lab
#: scenario among 10, 30, 100 s (benchmarks/peers.py prints the sweep).
VQF_TUNED_TAU_ACC = 30.0

#: fixed change of axes C_en (NED → the peer's earth frame)
FRAMES = {
    "NED": np.eye(3),
    "ENU": np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]]),
    "NWU": np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]]),
}
PEER_FRAME = {"vqf": "ENU", "vqf-tuned": "ENU", "vqf-offline": "ENU", "fusion": "NED",
              "madgwick": "NWU", "mahony": "ENU"}


class PeerUnavailable(ImportError):
    """The peer's library is not installed."""


def _import(module: str):
    try:
        return __import__(module)
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise PeerUnavailable(f"peer library '{module}' is not installed (pip install nearbit[peers])") from exc


def _clean_inputs(stream: SensorStream):
    """Specific force (m/s²), gyro (rad/s), mag (µT) with unusable rows replaced by the last
    usable row (the first usable row before any), and the mask of unusable rows."""
    acc, gyr, mag = stream.acc, stream.gyr, stream.mag
    bad = ~(np.isfinite(acc).all(1) & np.isfinite(gyr).all(1) & np.isfinite(mag).all(1))
    if bad.all():
        raise ValueError("no usable sample in the stream")
    f, w, m = -acc.copy(), gyr.copy(), mag.copy()
    if bad.any():
        good = np.flatnonzero(~bad)
        idx = np.maximum.accumulate(np.where(~bad, np.arange(len(bad)), -1))
        idx = np.where(idx < 0, good[0], idx)
        f, w, m = f[idx], w[idx], m[idx]
    return np.ascontiguousarray(f), np.ascontiguousarray(w), np.ascontiguousarray(m), bad


def _initial_quat(f0, m0, frame: str) -> np.ndarray:
    """Classic static attitude of one sample (specific force f0, field m0), as a quaternion
    from the tool frame to the peer's earth frame (magnetic north)."""
    s = survey_angles(-np.asarray(f0)[None, :], np.asarray(m0)[None, :])
    c_bn = dcm_from_angles(s["inc"], s["azi_mag"], s["gtf"])[0]
    return quat_from_dcm(FRAMES[frame] @ c_bn)


def _step_back(q, gyr, ts):
    """q ⊗ exp(−ω·ts): undo one step of body-rate integration (the peers' one-step lead)."""
    return quat_multiply(q, quat_from_rotvec(-gyr * ts))


def _run_vqf(f, w, m, ts, tau_acc=None, offline=False, **options):
    vqf = _import("vqf")
    if offline:
        params = dict(options)
        if tau_acc is not None:
            params["tauAcc"] = float(tau_acc)
        return np.asarray(vqf.offlineVQF(w, f, m, ts, params=params or None)["quat9D"])
    kw = dict(options)
    if tau_acc is not None:
        kw["tauAcc"] = float(tau_acc)
    filt = vqf.VQF(ts, **kw)
    return np.asarray(filt.updateBatch(w, f, m)["quat9D"])


def _run_fusion(f, w, m, ts, g, **options):
    imufusion = _import("imufusion")
    settings = imufusion.AhrsSettings()
    # the constructor's keywords are not reliable across versions: set the properties
    settings.convention = imufusion.CONVENTION_NED
    settings.sample_rate = 1.0 / ts
    settings.gyroscope_range = float(options.pop("gyroscope_range", 2000.0))
    for k, v in options.items():
        setattr(settings, k, v)
    ahrs = imufusion.Ahrs()
    ahrs.set_settings(settings)
    wd = np.degrees(w)
    fg = f / g
    q = np.empty((len(f), 4))
    for k in range(len(f)):
        ahrs.update(wd[k], fg[k], m[k])
        q[k] = ahrs.get_quaternion()
    return _step_back(q, w, ts)


def _run_ahrs(kind, f, w, m, ts, **options):
    _import("ahrs")
    from ahrs.filters import Madgwick, Mahony

    frame = PEER_FRAME[kind]
    q0 = _initial_quat(f[0], m[0], frame)
    if kind == "madgwick":
        filt = Madgwick(frequency=1.0 / ts, **options)
    else:
        filt = Mahony(frequency=1.0 / ts, **options)
    q = np.empty((len(f), 4))
    prev = q0
    q[0] = q0
    upd = filt.updateMARG
    for k in range(1, len(f)):
        prev = upd(prev, w[k], f[k], m[k])
        q[k] = prev
    q[1:] = _step_back(q[1:], w[1:], ts)
    return q


def peer_quaternions(name: str, stream: SensorStream, reference: ReferenceField, **options) -> np.ndarray:
    """The peer's own quaternions (n, 4), scalar first, tool frame → its earth frame
    (PEER_FRAME[name], magnetic north), one per row at the row's time."""
    if name not in PEERS:
        raise ValueError(f"unknown peer {name!r} (known: {', '.join(PEERS)})")
    f, w, m, _ = _clean_inputs(stream)
    ts = stream.sample_period_s
    if name == "vqf":
        return _run_vqf(f, w, m, ts, **options)
    if name == "vqf-tuned":
        return _run_vqf(f, w, m, ts, tau_acc=options.pop("tau_acc", VQF_TUNED_TAU_ACC), **options)
    if name == "vqf-offline":
        return _run_vqf(f, w, m, ts, offline=True, **options)
    if name == "fusion":
        return _run_fusion(f, w, m, ts, reference.gravity, **options)
    return _run_ahrs(name, f, w, m, ts, **options)


def attitude_from_peer(q, frame: str, declination_deg: float = 0.0) -> np.ndarray:
    """C_bn (tool → true-north NED) of peer quaternions q (tool → peer frame, magnetic north)."""
    c_mag = FRAMES[frame].T @ dcm_from_quat(q)
    return rot_z(np.radians(declination_deg)) @ c_mag


def run_peer(name: str, stream: SensorStream, reference: ReferenceField | None = None,
             **options) -> SurveyResult:
    """Run one peer over a stream and return its survey angles as a nearbit result.

    name: one of :data:`PEERS`. reference: the geomagnetic reference (declination for the true
    azimuth, dip and field for the predicted MTF, gravity for Fusion's units); defaults to the
    stream's. options: passed to the peer (VQF keyword parameters, e.g. ``tau_acc`` for
    "vqf-tuned"; Fusion settings properties; ahrs gains, e.g. ``gain`` or ``k_P``).
    Angles in degrees; azimuth true north; MTF of the peer's attitude (module docstring).
    """
    reference = reference or stream.reference
    if reference is None:
        raise ValueError("run_peer needs a reference field (the stream has none)")
    q = peer_quaternions(name, stream, reference, **dict(options))
    c_bn = attitude_from_peer(q, PEER_FRAME[name], reference.declination_deg)
    inc, azi, gtf = angles_from_dcm(c_bn)
    b_pred = np.einsum("nji,j->ni", c_bn, reference.ned_ut())
    mtf = magnetic_toolface(b_pred[:, 0], b_pred[:, 1])
    _, _, _, bad = _clean_inputs(stream)
    deg = [np.where(bad, np.nan, np.degrees(x)) for x in (inc, azi, gtf, mtf)]
    flags = stream.flags | np.where(bad, FLAG_NAN, 0).astype(stream.flags.dtype)
    status = flag_reasons(flags)
    status = np.where(status == "", "ok", status)
    return SurveyResult(time=stream.time, inc=deg[0], azi=deg[1], gtf=deg[2], mtf=deg[3],
                        status=status, md=stream.md, method=name, reference=reference)

"""Compiled cores of nearbit's fusion stages (optional: the package runs without them).

``_kf1`` is KF1 (nearbit.fusion.kf1.AttitudeEKF) in plain C99: ``nb_kf1.h`` / ``nb_kf1.c``
are the allocation-free core (firmware-ready), ``_kf1.c`` the thin CPython layer. The Python
class stays the reference and the owner of the state: each call reads the object's attributes
into a C struct, runs the core and writes the state back, so ``update`` and ``batch`` can be
mixed freely on one object. ``HAVE_KF1`` says whether the extension was built.

``_chain`` is the whole real-time chain (nearbit.fusion.pipeline.PaperPipeline, M8 -> M3 -> M2 ->
KF1 -> KF2 -> KF3 -> M7, with the api's NaN / gross-error screen) in one C struct
(``nb_chain.h``), linked with every stage's core; its ``Chain`` type owns that state.
``HAVE_CHAIN`` says whether it was built; :func:`chain_status_strings` turns its status bit
masks into the pipeline's status strings.
"""
from __future__ import annotations

import numpy as np

try:
    from . import _kf1
except ImportError:  # no compiler when installed: the pure-Python path serves
    _kf1 = None

HAVE_KF1 = _kf1 is not None

try:
    from . import _chain
except ImportError:  # not built: PaperPipeline runs its Python stages
    _chain = None

HAVE_CHAIN = _chain is not None

#: status codes of the C core, indexed as the strings AttitudeEKF uses
KF1_STATUS = np.array(["warm_up", "ok", "predicted", "mag_disturbed", "no_heading"], dtype=object)


def _flags(x, n, what):
    if x is None:
        return None
    a = np.ascontiguousarray(np.asarray(x).astype(bool, copy=False))
    if a.shape != (n,):
        raise ValueError(f"{what}: expected shape ({n},), got {a.shape}")
    return a


def _vectors(x, n, what):
    a = np.ascontiguousarray(x, dtype=np.float64)
    if a.shape != (n, 3):
        raise ValueError(f"{what}: expected shape ({n}, 3), got {a.shape}")
    return a


def kf1_update(ekf, t, gyr, acc, mag, acc_raw=None, gap=False, mag_trusted=True):
    """AttitudeEKF.update through the C core (same arguments, same return)."""
    return _kf1.update(ekf, t, gyr, acc, mag, acc_raw, gap, mag_trusted)


def kf1_batch(ekf, time, gyr, acc, mag, acc_raw=None, gap=None, mag_trusted=None, reopen=None):
    """AttitudeEKF.batch through the C core (same arguments, same returns)."""
    time = np.ascontiguousarray(time, dtype=np.float64)
    if time.ndim != 1:
        raise ValueError(f"time: expected a 1-D array, got shape {time.shape}")
    n = len(time)
    gyr, acc, mag = _vectors(gyr, n, "gyr"), _vectors(acc, n, "acc"), _vectors(mag, n, "mag")
    acc_raw = None if acc_raw is None else _vectors(acc_raw, n, "acc_raw")
    qs = np.full((n, 4), np.nan)
    ps = np.full((n, 3, 3), np.nan)
    vib = np.full((n, 3), np.nan)
    codes = np.zeros(n, dtype=np.int8)
    _kf1.batch(ekf, time, gyr, acc, mag, acc_raw, _flags(gap, n, "gap"), _flags(mag_trusted, n, "mag_trusted"),
               _flags(reopen, n, "reopen"), qs, ps, codes, vib)
    return qs, ps, KF1_STATUS[codes], vib


def kf1_sizeof_state() -> int:
    """Bytes of one filter's whole state (nb_kf1_state, settings included)."""
    return _kf1.sizeof_state()


def kf1_sizeof_settings() -> int:
    """Bytes of nb_kf1_settings."""
    return _kf1.sizeof_settings()


def chain_status_strings(codes) -> np.ndarray:
    """The chain's status bit masks (n,) as the pipeline's strings: the reasons of the set bits
    in bit order (STATUS_NAMES: flag reasons, KF1's status, near_vertical, along_field,
    trajectory_lag, mag_dead_axis) joined by '+', 'ok' where none is set (the same strings,
    in the same order, as _Rows.status with join_status and flag_reasons)."""
    codes = np.asarray(codes)
    names = _chain.STATUS_NAMES
    uniq, inverse = np.unique(codes, return_inverse=True)
    text = np.empty(len(uniq), dtype=object)
    for j, c in enumerate(uniq.tolist()):
        parts = [names[i] for i in range(len(names)) if (c >> i) & 1]
        text[j] = "+".join(parts) if parts else "ok"
    return text[inverse.reshape(codes.shape)] if len(uniq) else np.empty(codes.shape, dtype=object)

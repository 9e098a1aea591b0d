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

The compiled path: where ``nearbit._core._smoother`` was built and NEARBIT_PURE_PYTHON is not
set, passes 2 and 3 run their M2 + KF1 loops in C (``Pass``, owning its nb_m2 and nb_kf1
state: the backward pass reverses and negates inside), pass 3's rows (the fusion, angles,
MTF, their σ, the near-vertical and along-field tests and the statuses) are ``Smoother``'s
(nb_smoother.h), and the reopen rows are found by :func:`_reopen_rows` (only rows where the
correction changed can reopen). The Python code stays the reference; tests/test_core_smoother.py
holds the two together.
"""
from __future__ import annotations

import dataclasses
import os

import numpy as np

from ..conventions.rotations import angles_from_quat, dcm_from_quat, quat_from_rotvec, quat_multiply, \
    quat_conjugate, rotvec_from_quat, quat_normalize
from ..streams.results import SurveyResult, join_status
from ..streams.stream import FLAG_GAP, ReferenceField, SensorStream, flag_reasons
from .accel_assist import FluxgateAssistedAccel
from .kf1 import DEG, AttitudeEKF, angle_sigmas
from .pipeline import PaperPipeline, PaperSettings, assist_and_attitude, usable_readings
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
    """Survey angles of recorded data with the forward-backward attitude smoother (one
    stream in memory: :func:`process_offline_blocks` over one block)."""
    pieces = list(process_offline_blocks([stream], reference, accel_offset_m, settings))
    return pieces[0] if len(pieces) == 1 else concat_results(pieces)


def concat_results(pieces) -> SurveyResult:
    """Consecutive pieces of one result joined into one."""
    first = pieces[0]
    md = None if all(p.md is None for p in pieces) else np.concatenate(
        [p.md if p.md is not None else np.full(len(p), np.nan) for p in pieces])
    return SurveyResult(
        time=np.concatenate([p.time for p in pieces]), inc=np.concatenate([p.inc for p in pieces]),
        azi=np.concatenate([p.azi for p in pieces]), gtf=np.concatenate([p.gtf for p in pieces]),
        mtf=np.concatenate([p.mtf for p in pieces]), status=np.concatenate([p.status for p in pieces]), md=md,
        method=first.method, reference=first.reference,
        extra={k: np.concatenate([p.extra[k] for p in pieces]) for k in first.extra},
    )


#: per-row state the passes hand on is kept in memory up to this many bytes (about 150,000
#: rows), then spilled to a temporary folder: the memory method's peak stays flat
SPILL_MEMORY_BYTES = 48 << 20

#: the passes' attitude covariances are symmetric: on disk they are written as their 6 distinct
#: entries (exact: a block is packed only when it is symmetric to the bit, and unpacked the
#: same), 27 % fewer bytes spilled; in memory they stay as they are (a packed copy is one more
#: fresh allocation, which costs more than it saves)
_SYMMETRIC = frozenset({"p_f", "p_b"})
_UPPER = np.array([0, 1, 2, 4, 5, 8])  # of the 9 entries, row by row
_FULL = np.array([0, 1, 2, 1, 3, 4, 2, 4, 5])  # of the 6


def _symmetric_bits(a):
    """Is each 3×3 of a (n, 3, 3, C order) symmetric bit for bit (NaN too)? On the bits, no
    temporaries of the whole array: a float comparison would need NaN masks."""
    v = a.reshape(len(a), 9).view(np.uint64)
    return bool((v[:, 1] == v[:, 3]).all() and (v[:, 2] == v[:, 6]).all() and (v[:, 5] == v[:, 7]).all())


def _packed(name, arr):
    """arr as it is written to disk (see _SYMMETRIC)."""
    if (name in _SYMMETRIC and arr.ndim == 3 and arr.shape[1:] == (3, 3) and arr.dtype == np.float64
            and _symmetric_bits(arr)):
        return np.take(arr.reshape(len(arr), 9), _UPPER, axis=1)
    return arr


class _Spill:
    """Per-block arrays kept between the passes: in memory up to ``memory_bytes``, then in
    .npy files of a private temporary folder (removed when the run ends), so a run of any
    length holds a few blocks in memory, never the whole."""

    def __init__(self, memory_bytes=SPILL_MEMORY_BYTES):
        import threading

        self.limit = memory_bytes
        self.held = 0
        self.mem = {}
        self.dir = None
        self.pool = None  # the compiled path's worker thread pool, if any
        self.lock = threading.RLock()  # the compiled path's forward pass puts from a worker thread

    def put(self, k, name, arr):
        with self.lock:
            self._put(k, name, arr)

    def _put(self, k, name, arr):
        arr = np.ascontiguousarray(arr)
        if self.dir is None and self.held + arr.nbytes > self.limit:
            import tempfile

            self.dir = tempfile.TemporaryDirectory(prefix="nearbit-offline-")
            for key, a in self.mem.items():  # everything goes to disk from here on
                np.save(self._file(key), _packed(key[1], a))
            self.mem.clear()
            self.held = 0
        if self.dir is None:
            self.mem[(k, name)] = arr
            self.held += arr.nbytes
        else:
            np.save(self._file((k, name)), _packed(name, arr))

    def get(self, k, name):
        with self.lock:
            if self.dir is None:
                return self.mem[(k, name)]
            arr = np.load(self._file((k, name)))
        if name in _SYMMETRIC and arr.ndim == 2 and arr.shape[1] == 6:
            arr = np.take(arr, _FULL, axis=1).reshape(len(arr), 3, 3)
        return arr

    def _file(self, key):
        from pathlib import Path

        return Path(self.dir.name) / f"{key[0]}-{key[1]}.npy"

    def close(self):
        with self.lock:
            self.mem.clear()
            if self.dir is not None:
                self.dir.cleanup()
                self.dir = None


def process_offline_blocks(blocks, reference: ReferenceField, accel_offset_m=(0.0, 0.0),
                           settings: PaperSettings | None = None, spill_memory_bytes=None):
    """The forward-backward smoother over a stream handed as consecutive blocks (e.g.
    :func:`nearbit.streams.io.iter_stream`), in bounded memory: yields the result block by
    block, in order, identical to :func:`process_offline` over the whole stream (tested).

    Three passes over the blocks: (1) forward as read: M8 and M3 (causal), the first
    interference fit and the first dead axis; (2) backward, blocks in reverse order: M2 and KF1
    on the reversed stream; (3) forward: M2 and KF1, fused per row with the backward pass, and
    the rows written. What the passes hand on per row (the corrected readings, the backward
    attitude and covariance) is spilled to a temporary folder once it exceeds
    ``spill_memory_bytes``; the file is read once."""
    s = settings or PaperSettings.nearbit()
    pipe = PaperPipeline(reference, accel_offset_m, s)
    spill = _Spill(SPILL_MEMORY_BYTES if spill_memory_bytes is None else spill_memory_bytes)
    try:
        yield from _offline_passes(blocks, reference, s, pipe, spill)
    finally:
        if spill.pool is not None:  # the compiled path's worker: done before the spill goes
            spill.pool.shutdown(wait=True)
        spill.close()


def _compiled_stages():
    """The compiled M8 and M3/M2 cores (nearbit._core._m8, _prefilter) when they were built
    and NEARBIT_PURE_PYTHON is not set; else None (the Python stages run). They follow the
    Python stages to rounding (tests/test_core_m8.py, test_core_prefilter.py)."""
    if os.environ.get("NEARBIT_PURE_PYTHON"):
        return None
    try:
        from .._core import _m8, _prefilter
    except ImportError:
        return None
    return _m8, _prefilter


class _Stages:
    """M8, M3 and M2 for the smoother's passes: the compiled cores where built, the Python
    stages otherwise (same calls, same numbers to rounding)."""

    def __init__(self, pipe, s_given):
        core = _compiled_stages()
        self.accel_assist = s_given.accel_assist
        self._core = core
        if core is None:
            self.magnetic, self.rotation = pipe.magnetic, pipe.rotation
            return
        m8, pre = core
        self.magnetic = m8.MagneticCorrector(pipe.ref.total_ut, **dataclasses.asdict(pipe.s.magnetic))
        self.rotation = pre.RotationCompensator(pipe.s.rotation)

    def assist(self, settings=None):
        settings = self.accel_assist if settings is None else settings
        if self._core is None:
            return FluxgateAssistedAccel(settings)
        return self._core[1].FluxgateAssistedAccel(settings)


def _compiled_smoother():
    """nearbit._core._smoother when it was built and NEARBIT_PURE_PYTHON is not set; else None."""
    if os.environ.get("NEARBIT_PURE_PYTHON"):
        return None
    try:
        from .._core import _smoother
    except ImportError:
        return None
    return _smoother


def _reopen_rows(pipe, corr, valid):
    """The reopen rows of ``pipe._mag_state(corr, valid, ...)``, identically, advancing
    ``pipe._corr_prev`` as it does: a row can reopen only where it is valid and the
    correction differs from the row before (or the row before was not valid, or it is the
    call's first row); elsewhere the change against the last reopened correction is the row
    before's, which did not reopen or set it. Only those rows are tested, in order."""
    thr = pipe.s.reopen_correction_ut
    n = len(valid)
    reopen = np.zeros(n, bool)
    if n == 0:
        return reopen
    if not thr >= 0.0:  # the argument above needs a change of 0 not to reopen
        return pipe._mag_state(corr, valid, np.zeros(n))[1]
    valid = np.asarray(valid, bool)
    cand = valid.copy()
    cand[1:] &= ~valid[:-1] | (corr[1:] != corr[:-1]).any(axis=1)
    total = pipe.ref.total_ut
    for k in np.flatnonzero(cand).tolist():
        prev = pipe._corr_prev
        if prev is None or (abs(corr[k, 0] - prev[0]) + abs(corr[k, 1] - prev[1])
                            + total * (abs(corr[k, 2] - prev[2]) + abs(corr[k, 3] - prev[3]))) > thr:
            reopen[k] = True
            pipe._corr_prev = corr[k].copy()
    return reopen


def _status_text(codes, names):
    """Status bit masks (n,) as '+'-joined reason strings in bit order, 'ok' where none."""
    uniq, inverse = np.unique(codes, return_inverse=True)
    text = np.empty(len(uniq), dtype=object)
    for j, c in enumerate(uniq.tolist()):
        parts = [names[i] for i in range(len(names)) if (c >> i) & 1]
        text[j] = "+".join(parts) if parts else "ok"
    return text[inverse.reshape(codes.shape)] if len(uniq) else np.empty(codes.shape, dtype=object)


def _offline_passes(blocks, reference, s_given, pipe, spill):
    stages = _Stages(pipe, s_given)
    core = _compiled_smoother()
    # pass 1: forward as read -------------------------------------------------------------
    n_blocks = 0
    offset = 0
    first_fit = None  # (global row, correction) of the first interference fit
    first_dead = None  # global row where a radial axis was first found dead
    md_known = []  # (time, md) of the first and last known depths
    prev_known = []  # per block: the last known (time, md) before it (None)
    carry = None
    starts = []  # per block: its first row's index in the whole stream
    for stream in blocks:
        if len(stream) == 0:
            continue
        t = stream.time
        acc, mag, gyr = usable_readings(stream.acc, stream.mag, stream.gyr, stream.flags)
        mag_c, corr, valid = stages.magnetic.batch(t, mag, gyr[:, 2], (stream.flags & FLAG_GAP) != 0)
        dead = np.array(stages.magnetic.dead_rows, bool)
        acc_c = stages.rotation.batch(acc, gyr, t)
        if first_fit is None and valid.any():
            k = int(np.argmax(valid))
            first_fit = (offset + k, corr[k].copy())
        if first_dead is None and dead.any():
            first_dead = offset + int(np.argmax(dead))
        md = stream.md
        prev_known.append(carry)
        if md is not None and np.isfinite(md).any():
            ok = np.flatnonzero(np.isfinite(md))
            if not md_known:
                md_known.append((t[ok[0]], md[ok[0]]))
            md_known[1:] = [(t[ok[-1]], md[ok[-1]])]
            carry = (t[ok[-1]], md[ok[-1]])
        for name, arr in (("t", t), ("acc_c", acc_c), ("mag", mag[:, :2]), ("mag_c", mag_c), ("gyr", gyr),
                          ("corr", corr), ("valid", valid), ("dead", dead), ("flags", stream.flags),
                          ("md", np.full(len(t), np.nan) if md is None else md)):
            spill.put(n_blocks, name, arr)
        starts.append(offset)
        n_blocks += 1
        offset += len(t)
    if n_blocks == 0:
        return
    # rows before the first fit take that fit (memory data know it); a radial axis found dead
    # with no live fit before it was dead from the start, its first revolutions too
    dead_from_start = first_dead is not None and not (first_fit is not None and first_dead > 0)

    def block(k, start):
        b = {name: spill.get(k, name) for name in ("t", "acc_c", "mag_c", "gyr", "corr", "valid", "dead", "flags",
                                                    "md")}
        n = len(b["t"])
        if first_fit is not None and first_fit[0] > start:
            early = np.arange(start, start + n) < first_fit[0]
            if early.any():
                ox, oy, sx, sy = first_fit[1]
                raw = spill.get(k, "mag")
                b["mag_c"] = b["mag_c"].copy()
                b["mag_c"][early, 0] = (raw[early, 0] - ox) * sx
                b["mag_c"][early, 1] = (raw[early, 1] - oy) * sy
                b["corr"] = b["corr"].copy()
                b["corr"][early] = first_fit[1]
                b["valid"] = b["valid"] | early
        if first_dead is not None:
            dead = b["dead"].copy()
            if dead_from_start:
                dead |= np.arange(start, start + n) < first_dead
            b["dead"] = dead
            if dead.any():
                b["mag_c"] = np.where(dead[:, None], np.nan, b["mag_c"])
        b["gap"] = (b["flags"] & FLAG_GAP) != 0
        return b

    # a change of the interference correction reopens KF1 as online (heading, toolface, the
    # axial bias, the disturbance tests); rows before the first fit already carry it
    for k in range(n_blocks):
        b = block(k, starts[k])
        if core is None:
            _, reopen = pipe._mag_state(b["corr"], b["valid"], b["gyr"][:, 2])
        else:
            reopen = _reopen_rows(pipe, b["corr"], b["valid"])
        spill.put(k, "reopen", reopen)

    s = pipe.s  # the pipeline's copy (the reference's dip σ applied)
    # pass 2: backward ------------------------------------------------------------------------
    # reversed time, negated gyro; a gap flagged on row k (step k−1 → k) belongs to row k−1 in
    # reverse order, and likewise a change of the correction at row k
    # where a gyro sample is the mean rate over the interval before its time, that interval
    # follows the sample in reversed time: the backward pass weighs the two samples of a step
    # the other way round (1 − w; the trapezoid's 0.5 is its own mirror)
    w_step = s.kf1.gyro_step_weight
    # a reading δ late in real time is δ early in reversed time (with the gyro negated, the
    # same turn Exp(−ω δ) needs −δ)
    kf1_b = s.kf1.replace(gyro_step_weight=1.0 - w_step, mag_delay_s=-s.kf1.mag_delay_s)
    assist_b = s_given.accel_assist.replace(gyro_step_weight=1.0 - w_step)
    if core is None:
        bwd = AttitudeEKF(pipe.m_n, reference.gravity, kf1_b)
        m2_b = stages.assist(assist_b)
    else:
        bwd = core.Pass(pipe.m_n, reference.gravity, kf1_b, assist_b)
        # pass 3's filter (forward M2 + KF1) needs nothing of pass 2: with a second core it runs
        # beside it (the compiled batches release the GIL), its rows spilled as pass 2's are
        pool = spill.pool = _pool()

        def forward_pass():
            fwd = core.Pass(pipe.m_n, reference.gravity, s.kf1, s_given.accel_assist)
            for k in range(n_blocks):
                b = block(k, starts[k])
                q_f, p_f, st_f = _core_pass(fwd, b, b["gap"], spill.get(k, "reopen"), reverse=False)
                spill.put(k, "q_f", q_f)
                spill.put(k, "p_f", p_f)
                spill.put(k, "st_f", st_f)

        forward = pool.submit(forward_pass) if pool is not None else None
    r = slice(None, None, -1)
    next_gap, next_reopen = False, False
    next_known = [None] * n_blocks  # per block: the first known (time, md) after it
    carry = None
    for k in reversed(range(n_blocks)):
        b = block(k, starts[k])
        reopen = spill.get(k, "reopen")
        gap_b = np.empty_like(b["gap"])
        gap_b[:-1] = b["gap"][1:]
        gap_b[-1] = next_gap
        reopen_b = np.empty_like(reopen)
        reopen_b[:-1] = reopen[1:]
        reopen_b[-1] = next_reopen
        next_gap, next_reopen = bool(b["gap"][0]), bool(reopen[0])
        next_known[k] = carry
        ok = np.flatnonzero(np.isfinite(b["md"]))
        if len(ok):
            carry = (b["t"][ok[0]], b["md"][ok[0]])
        t, gyr = b["t"], b["gyr"]
        if core is not None:
            q_b, p_b, st_b = _core_pass(bwd, b, gap_b, reopen_b, reverse=True)
            spill.put(k, "q_b", q_b)
            spill.put(k, "p_b", p_b)
            spill.put(k, "st_b", st_b)
            continue
        q_b, p_b, st_b, _ = assist_and_attitude(m2_b, bwd, -t[r], b["acc_c"][r], b["mag_c"][r], -gyr[r],
                                                acc_raw=b["acc_c"][r], gap=gap_b[r], reopen=reopen_b[r])
        spill.put(k, "q_b", q_b[r])
        spill.put(k, "p_b", p_b[r])
        spill.put(k, "st_b", st_b[r].astype(str))

    # pass 3: forward, fused, written ---------------------------------------------------------
    if core is not None:
        if forward is None:
            forward_pass()
        else:
            forward.result()
        args = (pipe.m_n, reference.gravity, s.accel_bias_ms2, reference.dip_deg, reference.declination_deg,
                s.toolface.vertical_inc_deg, s.toolface.along_field_deg, s.mag_misalignment_deg)
        rows = [core.Smoother(*args), core.Smoother(*args)]
        try:
            for k in range(n_blocks):
                b = block(k, starts[k])
                t = b["t"]
                n = len(t)
                ins = [spill.get(k, name) for name in ("q_f", "p_f", "st_f", "q_b", "p_b", "st_b")]
                ins += [np.ascontiguousarray(b["flags"], np.uint8), np.ascontiguousarray(b["dead"], bool)]
                out = np.empty((8, n))
                codes = np.empty(n, np.uint32)
                # the rows are independent: with a second core, two halves side by side
                half = n // 2 if (pool is not None and n >= 4096) else n
                job = None
                if half < n:
                    out_hi = np.empty((8, n - half))
                    job = pool.submit(rows[1].batch, *[a[half:] for a in ins], out_hi, codes[half:])
                out_lo = out if half == n else np.empty((8, half))
                rows[0].batch(*[a[:half] for a in ins], out_lo, codes[:half])
                if job is not None:
                    job.result()
                    out[:, :half], out[:, half:] = out_lo, out_hi
                md = _depth(t, b["md"], md_known, prev_known[k], next_known[k])
                yield _core_result(t, b, out, _status_text(codes, core.STATUS_NAMES), reference, md)
        finally:
            if pool is not None:
                pool.shutdown(wait=True)
        return
    fwd = AttitudeEKF(pipe.m_n, reference.gravity, s.kf1)
    m2_f = stages.assist()
    for k in range(n_blocks):
        b = block(k, starts[k])
        t, gyr = b["t"], b["gyr"]
        q_f, p_f, st_f, _ = assist_and_attitude(m2_f, fwd, t, b["acc_c"], b["mag_c"], gyr, acc_raw=b["acc_c"],
                                                gap=b["gap"], reopen=spill.get(k, "reopen"))
        q_b, p_b, st_b = spill.get(k, "q_b"), spill.get(k, "p_b"), spill.get(k, "st_b")
        md = _depth(t, b["md"], md_known, prev_known[k], next_known[k])
        yield _offline_rows(t, b, q_f, p_f, st_f, q_b, p_b, st_b, pipe, s, reference, md)


def _pool():
    """A one-worker thread pool for the compiled path where there is a second core, else None."""
    if (os.cpu_count() or 1) < 2:
        return None
    from concurrent.futures import ThreadPoolExecutor

    return ThreadPoolExecutor(max_workers=1, thread_name_prefix="nearbit-offline")


def _core_pass(flt, b, gap, reopen, reverse):
    """One block through a compiled Pass (M2 then KF1; reverse: the backward pass, rows from
    last to first with time and gyro negated, gap/reopen the reversed stream's per original
    row). Returns q (n, 4), P (n, 3, 3) (NaN where no estimate) and KF1's status codes (n,)
    int8, at the original rows."""
    n = len(b["t"])
    q = np.empty((n, 4))
    p = np.empty((n, 3, 3))
    st = np.empty(n, np.int8)
    c64 = np.ascontiguousarray
    flt.batch(c64(b["t"], float), c64(b["acc_c"], float), c64(b["mag_c"], float), c64(b["gyr"], float),
              c64(gap, bool), c64(reopen, bool), q, p, st, reverse)
    return q, p, st


def _core_result(t, b, out, status, reference, md):
    """A block of the smoother's result from the compiled rows (out: (8, n), the columns
    _offline_rows computes, in degrees)."""
    corr, valid = b["corr"], b["valid"]
    return SurveyResult(
        time=t, inc=out[0], azi=out[1], gtf=out[2], mtf=out[3], status=status, md=md, method="nearbit-offline",
        reference=reference,
        extra={
            "inc_sigma_deg": out[4], "azi_sigma_deg": out[5], "gtf_sigma_deg": out[6], "mtf_sigma_deg": out[7],
            "mag_offset_x_ut": corr[:, 0], "mag_offset_y_ut": corr[:, 1], "mag_scale_x": corr[:, 2],
            "mag_scale_y": corr[:, 3], "mag_corrected": valid.astype(np.int8),
        },
    )


def _offline_rows(t, b, q_f, p_f, st_f, q_b, p_b, st_b, pipe, s, reference, md):
    """One block of the smoother's result from the two passes' estimates."""
    q, p = fuse_two_filters(q_f, p_f, q_b, p_b)
    inc, azi, gtf = angles_from_quat(q)
    hm = np.einsum("nji,j->ni", dcm_from_quat(q), pipe.m_n)
    mtf = np.mod(np.arctan2(hm[:, 0], hm[:, 1]), TWO_PI)
    sig = angle_sigmas(q, p, pipe.m_n, tilt_floor_rad=s.accel_bias_ms2 / reference.gravity,
                       heading_floor_rad=s.mag_misalignment_deg * DEG)
    vertical = near_vertical(inc, sig[:, 0], s.toolface.vertical_inc_deg)
    along = along_field(inc, azi - np.radians(reference.declination_deg), np.radians(reference.dip_deg),
                        s.toolface.along_field_deg)
    have = np.isfinite(q).all(axis=1)
    # a heading exists where either pass has one (a pass aligned on gravity alone has none)
    heading = (np.isfinite(q_f).all(axis=1) & (st_f != "no_heading")) | (np.isfinite(q_b).all(axis=1)
                                                                        & (st_b != "no_heading"))
    no_heading = have & ~heading
    along &= ~no_heading
    dead = b["dead"]
    corr, valid = b["corr"], b["valid"]
    # a fluxgate reading either pass rejected as disturbed gave that pass no heading: say so
    disturbed = (st_f == "mag_disturbed") | (st_b == "mag_disturbed")
    status = join_status(flag_reasons(b["flags"]), np.where(~have, "no_estimate", ""),
                         np.where(have & disturbed, "mag_disturbed", ""), np.where(no_heading, "no_heading", ""),
                         np.where(have & vertical, "near_vertical", ""), np.where(have & along, "along_field", ""),
                         np.where(dead, "mag_dead_axis", ""))
    deg = np.degrees
    return SurveyResult(
        time=t, inc=deg(inc), azi=np.where(vertical | no_heading, np.nan, deg(azi)),
        gtf=np.where(vertical, np.nan, deg(gtf)), mtf=np.where(along | no_heading, np.nan, deg(mtf)),
        status=status, md=md, method="nearbit-offline", reference=reference,
        extra={
            "inc_sigma_deg": deg(sig[:, 0]), "azi_sigma_deg": deg(sig[:, 1]), "gtf_sigma_deg": deg(sig[:, 2]),
            "mtf_sigma_deg": deg(sig[:, 3]),
            "mag_offset_x_ut": corr[:, 0], "mag_offset_y_ut": corr[:, 1], "mag_scale_x": corr[:, 2],
            "mag_scale_y": corr[:, 3], "mag_corrected": valid.astype(np.int8),
        },
    )


def _depth(t, md, md_known, before, after):
    """Measured depth for memory data: a known md channel interpolated linearly in time
    between its samples (the depth tally is what the rig knows); NaN before the first and
    after the last known depth, None without any. ``before``/``after``: the known (time, md)
    nearest outside this block, which bracket its first and last rows."""
    if not md_known:
        return None
    ok = np.isfinite(md)
    xp = ([before[0]] if before else []) + list(t[ok]) + ([after[0]] if after else [])
    fp = ([before[1]] if before else []) + list(md[ok]) + ([after[1]] if after else [])
    if not xp:
        return np.full(len(t), np.nan)
    out = np.interp(t, np.asarray(xp, float), np.asarray(fp, float))
    out[t < md_known[0][0]] = np.nan
    out[t > md_known[-1][0]] = np.nan
    return out

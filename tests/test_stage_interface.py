"""The stage interface of nearbit.fusion (the module docstring of nearbit.fusion.pipeline):
every streaming stage has ``state()`` / ``restore()``, keeps its own clock, and its ``update``
and ``batch`` hand out new arrays, never a buffer of its own.

Per stage: half a stream, a snapshot, the rest; the snapshot restored and the rest run again
gives the same outputs bit for bit, and so does the snapshot restored into a fresh stage of the
same settings. Both in ``update`` per sample and in ``batch``; KF1 and the pipeline on the
Python path and, where built, on the compiled one.
"""
from __future__ import annotations

import copy
import dataclasses
import pickle

import numpy as np
import pytest

from nearbit.fusion import pipeline as pipeline_mod
from nearbit.fusion.accel_assist import AccelAssistSettings, FluxgateAssistedAccel
from nearbit.fusion.direct import DirectSurvey
from nearbit.fusion.kf1 import HAVE_CORE, AttitudeEKF, AttitudeFilterSettings
from nearbit.fusion.kf2 import DepthFilter, DepthFilterSettings
from nearbit.fusion.kf3 import TrajectoryFilterSettings, TrajectoryUKF
from nearbit.fusion.magnetic import MagneticCorrectionSettings, MagneticInterferenceCorrector
from nearbit.fusion.pipeline import HAVE_CHAIN, PaperPipeline, PaperSettings, StationDriver, usable_readings
from nearbit.fusion.rotation import RotationCompensationSettings, RotationCompensator
from nearbit.fusion.stage import StageState
from nearbit.fusion.toolface import DynamicToolface
from nearbit.sim import scenario_from_dict, simulate
from nearbit.streams.stream import FLAG_GAP, FLAG_NAN

G = 9.80665
OFFSET = (0.015, -0.006)

#: 9 s at 100 Hz: turning with stick-slip and vibration, drilling ahead, a survey stop
SCENARIO = {
    "name": "stage-interface", "sample_rate_hz": 100.0, "seed": 7, "start_md_m": 1500.0,
    "stick_slip_period_s": 1.5, "md_channel": "all",
    "field": {"total_ut": 50.2, "dip_deg": 61.0, "declination_deg": 3.0, "latitude_deg": 48.0},
    "initial": {"inclination_deg": 28.0, "azimuth_deg": 75.0, "toolface_deg": 40.0},
    "sensors": {"accel": {"noise_ms2": 0.01, "offset_m": list(OFFSET)},
                "mag": {"noise_ut": 0.1, "hard_iron_ut": [0.8, -0.5, 0.0]},
                "gyro": {"noise_dps": 0.05, "bias_dps": [0.05, -0.04, 0.06]}},
    "segment": [
        {"duration_s": 5.0, "rpm": 90.0, "rpm_ramp_s": 1.0, "stick_slip": 0.6, "rop_m_per_h": 80.0,
         "inclination_deg": 30.0, "vibration_g": [0.8, 0.8, 0.3], "wobble_deg": 0.5},
        {"duration_s": 1.5, "static": True, "rpm_ramp_s": 0.5},
        {"duration_s": 2.5, "rpm": 120.0, "rop_m_per_h": 120.0, "azimuth_deg": 78.0, "vibration_g": [1.0, 1.0, 0.4]},
    ],
}


@pytest.fixture(scope="module")
def sim():
    stream, _ = simulate(scenario_from_dict(copy.deepcopy(SCENARIO), "<stage-interface>"))
    stream.acc[333:335] = np.nan  # NaN rows, of each sensor
    stream.mag[512] = np.nan
    stream.gyr[600, 2] = np.nan
    return stream


@pytest.fixture
def pure_python(monkeypatch):
    monkeypatch.setenv("NEARBIT_PURE_PYTHON", "1")


PATHS = ["python"] + (["core"] if HAVE_CORE else [])


@pytest.fixture(params=PATHS)
def kf1_path(request, monkeypatch):
    if request.param == "python":
        monkeypatch.setenv("NEARBIT_PURE_PYTHON", "1")
    else:
        monkeypatch.delenv("NEARBIT_PURE_PYTHON", raising=False)
    return request.param


# ----------------------------------------------------------------------------- comparisons
def assert_same(a, b, where="out"):
    """Exact equality of nested outputs (arrays, numbers, strings, dicts, snapshots); NaN
    equals NaN."""
    if isinstance(a, StageState):
        assert isinstance(b, StageState) and a.stage == b.stage, where
        assert_same(a.values, b.values, f"{where}.{a.stage}")
    elif dataclasses.is_dataclass(a):
        assert type(a) is type(b), where
        assert_same(dataclasses.asdict(a), dataclasses.asdict(b), f"{where}.{type(a).__name__}")
    elif isinstance(a, dict):
        assert isinstance(b, dict) and a.keys() == b.keys(), where
        for k in a:
            assert_same(a[k], b[k], f"{where}[{k!r}]")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b)):
            assert_same(x, y, f"{where}[{i}]")
    elif isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        a, b = np.asarray(a), np.asarray(b)
        assert a.shape == b.shape and a.dtype == b.dtype, where
        if a.dtype.kind == "f":
            np.testing.assert_array_equal(a, b, err_msg=where)  # NaN == NaN here
        else:
            assert a.tolist() == b.tolist(), where
    elif isinstance(a, float) and isinstance(b, float) and np.isnan(a):
        assert np.isnan(b), where
    else:
        assert a == b, where


def check_round_trip(make, run, n, split):
    """Half a stream, snapshot, the rest; the snapshot restored (into the same stage and into a
    fresh one), the rest again: identical outputs and states. Also: the snapshot pickles, a
    stage running on leaves it unchanged, and the first half + the rest equal one run."""
    a = make()
    head = run(a, 0, split)
    snap = a.state()
    frozen = copy.deepcopy(snap)
    rest = run(a, split, n)
    end = a.state()
    assert_same(snap, frozen, "the snapshot after running on")
    a.restore(snap)
    assert_same(a.state(), snap, "state after restore")
    assert_same(run(a, split, n), rest, "rerun after restore")
    assert_same(a.state(), end, "state after the rerun")
    b = make()
    b.restore(pickle.loads(pickle.dumps(snap)))
    assert_same(run(b, split, n), rest, "a fresh stage restored")
    assert_same(b.state(), end, "the fresh stage's state after the rest")
    return head, rest


def check_fields_complete(stage, config):
    """STATE_FIELDS and the settings/constants/work arrays named here are every attribute."""
    names = set(vars(stage))
    assert set(stage.STATE_FIELDS) <= names
    assert names - set(stage.STATE_FIELDS) == set(config), names - set(stage.STATE_FIELDS) - set(config)


def _clocked_dt(stage, t, first=0.0):
    return first if not np.isfinite(stage.t_last) else t - stage.t_last


# ----------------------------------------------------------------------------- M8
@pytest.mark.parametrize("method", ["lsq", "minmax"])
@pytest.mark.parametrize("mode", ["update", "batch"])
def test_m8_state_round_trip(sim, method, mode):
    gap = np.zeros(len(sim), bool)
    gap[700] = True
    wz = sim.gyr[:, 2]

    def make():
        return MagneticInterferenceCorrector(sim.reference.total_ut, MagneticCorrectionSettings(method=method))

    def run(m, a, b):
        if mode == "batch":
            out = m.batch(sim.time[a:b], sim.mag[a:b], wz[a:b], gap[a:b])
            return out, m.dead_rows.copy(), m.n_fits, m.n_rejected
        rows = []
        for k in range(a, b):
            rows.append((m.update(sim.time[k], sim.mag[k], wz[k], _clocked_dt(m, sim.time[k]), bool(gap[k])),
                         m.correction.offset_x, m.correction.valid))
        return rows

    head, rest = check_round_trip(make, run, len(sim), 437)
    m = make()
    whole = run(m, 0, len(sim))
    assert m.n_fits >= 3  # the state that was snapshot held fits
    if mode == "batch":
        for i in range(3):
            assert_same(np.concatenate([head[0][i], rest[0][i]]), whole[0][i])
    else:
        assert_same(head + rest, whole)
    check_fields_complete(m, {"s", "total", "_inv", "_window_max"})


def test_m8_update_returns_a_new_array(sim):
    m = MagneticInterferenceCorrector(sim.reference.total_ut)
    ref = MagneticInterferenceCorrector(sim.reference.total_ut)
    prev = None
    for k in range(300):
        dt = _clocked_dt(m, sim.time[k])
        out = m.update(sim.time[k], sim.mag[k], sim.gyr[k, 2], dt)
        want = ref.update(sim.time[k], sim.mag[k], sim.gyr[k, 2], dt)
        assert out is not prev and not np.shares_memory(out, want)
        assert_same(out, want)
        prev = out
        out[:] = 1e9  # the caller's to keep or change
    assert m.t_last == sim.time[299]


# ----------------------------------------------------------------------------- M3
@pytest.mark.parametrize("mode", ["update", "batch"])
def test_m3_state_round_trip(sim, mode):
    def make():
        return RotationCompensator(RotationCompensationSettings(offset_m=OFFSET))

    def run(m, a, b):
        if mode == "batch":
            return m.batch(sim.acc[a:b], sim.gyr[a:b], sim.time[a:b])
        return [m.update(sim.acc[k], sim.gyr[k], _clocked_dt(m, sim.time[k], 1e-3), t=sim.time[k])
                for k in range(a, b)]

    head, rest = check_round_trip(make, run, len(sim), 437)
    m = make()
    whole = run(m, 0, len(sim))
    assert_same(np.concatenate([head, rest]) if mode == "batch" else head + rest, whole)
    check_fields_complete(m, {"s", "rx", "ry"})


def test_m3_clock_from_update_continues_in_batch(sim):
    # the pipeline's per-sample path: update(..., t=) records the clock, a batch continues
    s = RotationCompensationSettings(offset_m=OFFSET)
    whole = RotationCompensator(s).batch(sim.acc, sim.gyr, sim.time)
    m = RotationCompensator(s)
    dts = np.diff(sim.time, prepend=sim.time[0] - (sim.time[1] - sim.time[0]))
    rows = []
    for k in range(400):
        out = m.update(sim.acc[k], sim.gyr[k], dts[k], t=sim.time[k])
        assert m.t_last == sim.time[k]
        assert not np.shares_memory(out, sim.acc)
        rows.append(out)
        if k:
            assert out is not rows[-2]
    joined = np.concatenate([rows, m.batch(sim.acc[400:], sim.gyr[400:], sim.time[400:])])
    assert_same(joined, whole)
    # without t the clock is not touched (the positional calls the C bindings mimic)
    m2 = RotationCompensator(s)
    m2.update(sim.acc[0], sim.gyr[0], 0.01)
    assert np.isnan(m2.t_last)


# ----------------------------------------------------------------------------- M2
@pytest.mark.parametrize("form", ["gyro", "rotation", "paper", "off"])
@pytest.mark.parametrize("mode", ["update", "batch"])
def test_m2_state_round_trip(sim, form, mode):
    def make():
        return FluxgateAssistedAccel(AccelAssistSettings(form=form))

    def run(m, a, b):
        if mode == "batch":
            return m.batch(sim.acc[a:b], sim.mag[a:b], sim.gyr[a:b], sim.time[a:b])
        return [m.update(sim.acc[k], sim.mag[k], sim.gyr[k], _clocked_dt(m, sim.time[k]), t=sim.time[k])
                for k in range(a, b)]

    head, rest = check_round_trip(make, run, len(sim), 437)
    m = make()
    whole = run(m, 0, len(sim))
    assert_same(np.concatenate([head, rest]) if mode == "batch" else head + rest, whole)
    check_fields_complete(m, {"s"})


def test_m2_update_returns_a_new_array(sim):
    m = FluxgateAssistedAccel(AccelAssistSettings(form="gyro"))
    ref = FluxgateAssistedAccel(AccelAssistSettings(form="gyro"))
    prev = None
    for k in range(400):
        dt = _clocked_dt(m, sim.time[k])
        out = m.update(sim.acc[k], sim.mag[k], sim.gyr[k], dt, t=sim.time[k])
        want = ref.update(sim.acc[k], sim.mag[k], sim.gyr[k], dt)
        assert out is not prev and not np.shares_memory(out, m._g) and not np.shares_memory(out, sim.acc)
        assert_same(out, want)
        prev = out
        out[:] = 1e9
    assert m.t_last == sim.time[399] and np.isnan(ref.t_last)


# ----------------------------------------------------------------------------- KF1
def _kf1_inputs(sim):
    gap = np.zeros(len(sim), bool)
    gap[650] = True
    trusted = np.ones(len(sim), bool)
    trusted[:30] = False
    reopen = np.zeros(len(sim), bool)
    reopen[500] = True
    return gap, trusted, reopen


@pytest.mark.parametrize("mode", ["update", "batch"])
def test_kf1_state_round_trip(sim, kf1_path, mode):
    gap, trusted, reopen = _kf1_inputs(sim)
    m_n = sim.reference.ned_ut()

    def make():
        return AttitudeEKF(m_n, sim.reference.gravity, AttitudeFilterSettings(axial_mag_bias_ut=2.0))

    def run(f, a, b):
        sl = slice(a, b)
        if mode == "batch":
            return f.batch(sim.time[sl], sim.gyr[sl], sim.acc[sl], sim.mag[sl], acc_raw=sim.acc[sl], gap=gap[sl],
                           mag_trusted=trusted[sl], reopen=reopen[sl])
        rows = []
        for k in range(a, b):
            if reopen[k]:
                f.reopen()
            have = f.update(sim.time[k], sim.gyr[k], sim.acc[k], sim.mag[k], sim.acc[k], bool(gap[k]),
                            bool(trusted[k]))
            rows.append((have, f.status, f.q.copy(), f.vibration))
        return rows

    head, rest = check_round_trip(make, run, len(sim), 437)
    f = make()
    whole = run(f, 0, len(sim))
    assert f.aligned and f.t_last == sim.time[-1]
    if mode == "batch":
        for i in range(4):
            assert_same(np.concatenate([head[i], rest[i]]), whole[i])
        # the vibration property is the batch's vibration column, as a copy
        v = f.vibration
        assert_same(v, whole[3][-1])
        v[:] = -1.0
        assert_same(f.vibration, whole[3][-1])
    else:
        assert_same(head + rest, whole)
    check_fields_complete(f, {"s", "m_n", "g_n", "g", "_H", "_R", "_phi", "_proj", "_eye"})


def test_kf1_vibration_is_read_only(sim):
    f = AttitudeEKF(sim.reference.ned_ut(), sim.reference.gravity)
    assert np.isnan(f.vibration).all()
    with pytest.raises(AttributeError):
        f.vibration = np.zeros(3)


@pytest.mark.skipif(not HAVE_CORE, reason="the compiled KF1 core is not built")
def test_kf1_snapshot_moves_between_the_paths(sim, monkeypatch):
    # the state is the object's attributes on either path: a snapshot taken on the Python path
    # continues on the core exactly as the core continues its own state
    gap, trusted, reopen = _kf1_inputs(sim)
    m_n = sim.reference.ned_ut()
    monkeypatch.setenv("NEARBIT_PURE_PYTHON", "1")
    f = AttitudeEKF(m_n, sim.reference.gravity)
    f.batch(sim.time[:437], sim.gyr[:437], sim.acc[:437], sim.mag[:437], gap=gap[:437], mag_trusted=trusted[:437])
    snap = f.state()
    monkeypatch.delenv("NEARBIT_PURE_PYTHON")
    runs = []
    for _ in range(2):
        g = AttitudeEKF(m_n, sim.reference.gravity)
        g.restore(snap)
        runs.append(g.batch(sim.time[437:], sim.gyr[437:], sim.acc[437:], sim.mag[437:], gap=gap[437:]))
    assert_same(runs[0], runs[1])


# ----------------------------------------------------------------------------- KF2
def _kf2_inputs(sim):
    t = sim.time
    a_ax = G * np.cos(np.radians(30.0)) - sim.acc[:, 2]
    var = np.full(len(t), 0.5)
    rest = np.zeros(len(t), bool)
    rest[520:640] = True
    md = sim.md.copy()
    md[:200] = np.nan  # the depth arrives late: the accelerometer drives the filter first
    md[300:380] = np.nan
    return t, np.where(np.isfinite(a_ax), a_ax, np.nan), var, md, rest


@pytest.mark.parametrize("md_known", [True, False])
@pytest.mark.parametrize("mode", ["update", "batch"])
def test_kf2_state_round_trip(sim, mode, md_known):
    t, a_ax, var, md, rest = _kf2_inputs(sim)
    if not md_known:
        md = np.full(len(t), np.nan)

    def make():
        return DepthFilter(DepthFilterSettings(start_md_m=1500.0, rop_window_s=1.0))

    def run(f, a, b):
        if mode == "batch":
            return f.batch(t[a:b], a_ax[a:b], var[a:b], md[a:b], rest[a:b])
        return [f.update(_clocked_dt(f, t[k]), a_ax[k], var[k], md[k], bool(rest[k]), t=t[k]) for k in range(a, b)]

    head, rest_out = check_round_trip(make, run, len(t), 437)
    f = make()
    whole = run(f, 0, len(t))
    if mode == "batch":
        for i in range(2):
            assert_same(np.concatenate([head[i], rest_out[i]]), whole[i])
    else:
        assert_same(head + rest_out, whole)
    assert f.t_last == t[-1]
    check_fields_complete(f, {"s", "_F", "_Q"})


def test_kf2_clock_from_update_continues_in_batch(sim):
    t, a_ax, var, md, rest = _kf2_inputs(sim)
    s = DepthFilterSettings(start_md_m=1500.0, rop_window_s=1.0)
    whole = np.column_stack(DepthFilter(s).batch(t, a_ax, var, md, rest))
    f = DepthFilter(s)
    dts = np.diff(t, prepend=t[0])
    rows = [f.update(dts[k], a_ax[k], var[k], md[k], bool(rest[k]), t=t[k]) for k in range(400)]
    joined = np.concatenate([np.array(rows), np.column_stack(f.batch(t[400:], a_ax[400:], var[400:], md[400:],
                                                                     rest[400:]))])
    assert_same(joined, whole)


# ----------------------------------------------------------------------------- KF3 and the stations
def _station_inputs(sim, n=900):
    k = np.arange(n)
    inc = np.radians(30.0 + 0.002 * k + 0.05 * np.sin(0.07 * k))
    azi = np.radians(75.0 + 0.001 * k + 0.08 * np.cos(0.05 * k))
    sig = np.full(n, np.radians(0.3))
    inc[100:110] = np.nan  # no angles (no heading)
    md = sim.md[:n].copy()
    md[:250] = np.nan  # time stations first, then the depth becomes known
    return sim.time[:n], md, inc, azi, sig


@pytest.mark.parametrize("mode", ["update", "batch"])
def test_station_driver_state_round_trip(sim, mode):
    t, md, inc, azi, sig = _station_inputs(sim)
    s = TrajectoryFilterSettings(station_spacing_s=0.5, station_spacing_m=0.05)

    def run(d, a, b):
        if mode == "batch":
            return d.batch(t[a:b], md[a:b], inc[a:b], azi[a:b], sig[a:b], sig[a:b])
        return [d.update(t[k], md[k], inc[k], azi[k], sig[k], sig[k]) for k in range(a, b)]

    for split in (60, 200, 437):  # before any station, on the time filter, on the depth filter
        head, rest = check_round_trip(lambda: StationDriver(s), run, len(t), split)
    d = StationDriver(s)
    whole = run(d, 0, len(t))
    assert d.ukf is d.ukf_depth and d.ukf_time.n_stations >= 3 and d.ukf_depth.n_stations >= 3
    assert_same(tuple(np.concatenate([h, r]) for h, r in zip(head, rest)) if mode == "batch" else head + rest, whole)
    check_fields_complete(d, {"s", "ukf_depth", "ukf_time", "ukf"})
    assert d.state()["active"] == "depth"


@pytest.mark.parametrize("use_depth", [True, False])
def test_trajectory_ukf_state_round_trip(use_depth):
    rng = np.random.default_rng(3)
    n = 40
    inc = np.radians(40.0 + 0.3 * np.arange(n)) + rng.normal(0, 0.002, n)
    azi = np.radians(120.0 + 0.2 * np.arange(n)) + rng.normal(0, 0.002, n)
    ds = np.where(np.arange(n) % 7 == 3, 0.0, 1.0)  # some stations without depth drilled

    def run(u, a, b):
        out = []
        for k in range(a, b):
            u.station(ds[k], 1.0, inc[k], azi[k], 0.003, 0.004)
            out.append((u.x.copy(), u.P.copy(), u.extrapolate(0.5)))
        return out

    s = TrajectoryFilterSettings()
    check_round_trip(lambda: TrajectoryUKF(s, use_depth), run, n, 17)
    u = TrajectoryUKF(s, use_depth)
    run(u, 0, n)
    check_fields_complete(u, {"s", "use_depth", "_c", "_wm", "_wc"})


# ----------------------------------------------------------------------------- stateless stages
def test_stateless_stages_have_empty_snapshots(sim):
    tf, ds = DynamicToolface(61.0), DirectSurvey(3.0)
    for stage in (tf, ds):
        snap = stage.state()
        assert snap.stage == type(stage).__name__ and snap.values == {}
        stage.restore(snap)
        check_fields_complete(stage, set(vars(stage)))
    with pytest.raises(ValueError, match="snapshot is of a DirectSurvey"):
        tf.restore(ds.state())
    inc, azi, gtf, mtf = ds.batch(sim.acc[:50], sim.mag[:50])
    assert not np.shares_memory(inc, sim.acc) and not np.shares_memory(azi, sim.acc)
    g, vertical, along = tf.batch(inc, azi, mtf, gtf)
    assert not np.shares_memory(g, gtf) and not np.shares_memory(g, mtf)


def test_restore_refuses_another_stage_or_fields(sim):
    m3 = RotationCompensator()
    with pytest.raises(ValueError, match="snapshot is of a FluxgateAssistedAccel"):
        m3.restore(FluxgateAssistedAccel().state())
    with pytest.raises(TypeError, match="expected a StageState"):
        m3.restore({"omega": 1.0})
    bad = StageState("RotationCompensator", {"omega": 1.0})
    with pytest.raises(ValueError, match="missing"):
        m3.restore(bad)


# ----------------------------------------------------------------------------- the pipeline
PIPE_PATHS = ["python"] + (["chain"] if HAVE_CHAIN else [])


@pytest.fixture(params=PIPE_PATHS)
def pipe_path(request, monkeypatch):
    if request.param == "python":
        monkeypatch.setenv("NEARBIT_PURE_PYTHON", "1")
    else:
        monkeypatch.delenv("NEARBIT_PURE_PYTHON", raising=False)
    return request.param


def _pipe_stream(sim):
    s = sim.slice(0, len(sim))
    s.flags = s.flags.copy()
    s.flags[333:335] |= FLAG_NAN
    s.flags[700] |= FLAG_GAP
    return s


@pytest.mark.parametrize("settings", ["paper", "nearbit"])
@pytest.mark.parametrize("mode", ["update", "batch", "mixed"])
def test_pipeline_state_round_trip(sim, pipe_path, settings, mode):
    stream = _pipe_stream(sim)
    ps = PaperSettings() if settings == "paper" else PaperSettings.nearbit()

    def make():
        return PaperPipeline(stream.reference, OFFSET, ps)

    def rows(p, a, b):
        return [p.update(stream.time[k], stream.acc[k], stream.mag[k], stream.gyr[k], stream.md[k], stream.flags[k])
                for k in range(a, b)]

    def run(p, a, b):
        if mode == "update" or (mode == "mixed" and a > 0):
            return rows(p, a, b)
        return p.batch(stream.slice(a, b)).columns()

    check_round_trip(make, run, len(stream), 437)
    p = make()
    run(p, 0, 437)
    snap = p.state()
    assert snap["path"] == ("chain" if pipe_path == "chain" else "python")
    assert (snap["chain"] is None) == (pipe_path == "python")


def test_pipeline_clocks_are_the_stages(sim, pure_python):
    # the per-sample path hands t to every clocked stage; none of it is written from outside
    stream = _pipe_stream(sim)
    p = PaperPipeline(stream.reference, OFFSET, PaperSettings.nearbit())
    for k in range(300):
        p.update(stream.time[k], stream.acc[k], stream.mag[k], stream.gyr[k], stream.md[k], stream.flags[k])
    t = stream.time[299]
    assert p.magnetic.t_last == p.rotation.t_last == p.assist.t_last == p.kf1.t_last == p.kf2.t_last == t
    p.batch(stream.slice(300, 600))
    t = stream.time[599]
    assert p.magnetic.t_last == p.rotation.t_last == p.assist.t_last == p.kf1.t_last == p.kf2.t_last == t
    assert not hasattr(p, "_t_kf2")


def test_python_pipeline_per_sample_equals_batch(sim, pure_python):
    # the Python stages' per-sample path (t= for the clocks, no copies of stage buffers)
    # against their batch path: the same rows
    stream = _pipe_stream(sim)
    for ps in (PaperSettings(), PaperSettings.nearbit()):
        whole = PaperPipeline(stream.reference, OFFSET, ps).batch(stream).columns()
        p = PaperPipeline(stream.reference, OFFSET, ps)
        head = p.batch(stream.slice(0, 250)).columns()
        rows = [p.update(stream.time[k], stream.acc[k], stream.mag[k], stream.gyr[k], stream.md[k], stream.flags[k])
                for k in range(250, 600)]
        tail = p.batch(stream.slice(600, len(stream))).columns()
        for key in ("inc_deg", "azi_deg", "gtf_deg", "mtf_deg", "md_m", "rop_m_per_h", "inc_sigma_deg",
                    "mag_offset_x_ut", "mag_scale_y"):
            joined = np.concatenate([np.asarray(head[key], float), [r[key] for r in rows],
                                     np.asarray(tail[key], float)])
            np.testing.assert_allclose(joined, np.asarray(whole[key], float), rtol=0, atol=1e-12, equal_nan=True,
                                       err_msg=key)


def test_usable_readings_is_public_and_documented():
    assert pipeline_mod._usable is usable_readings and usable_readings.__doc__
    acc = np.ones((3, 3))
    mag = np.full((3, 3), 2.0)
    gyr = np.array([[0.0, 0.0, 1.0], [np.inf, 0.0, 0.0], [0.0, np.nan, 0.0]])
    a, m, g = usable_readings(acc, mag, gyr, np.zeros(3, np.uint8))
    assert a is acc and m is mag and g is gyr  # nothing flagged: as given
    a, m, g = usable_readings(acc, mag, gyr, np.array([0, FLAG_NAN, 0], np.uint8))
    assert np.isnan(a[1]).all() and np.isnan(m[1]).all() and np.isfinite(a[[0, 2]]).all()
    assert np.isnan(g[1, 0]) and np.isnan(g[2, 1]) and g[0, 2] == 1.0
    assert (acc == 1.0).all()  # the input is not changed

"""The compiled chain (nearbit/_core: nb_chain.c + every stage's core, the _chain binding's Chain)
against the Python pipeline (PaperPipeline's Python stages, nearbit.api's screen before them),
on every shipped scenario and on streams with the inputs a reader or a tool can give: NaN rows,
saturated rows, gaps, gross errors, md present / absent / late, no fluxgate at first.

What agrees how:
* every angle column (inc, azi, gtf, mtf and KF1's, degrees), md, rop and the M8 correction to
  1e-9 (absolute in degrees / m / m/h / uT, or relative where larger); NaN where the reference
  has NaN; identical status strings;
* the four 1 sigma columns to 1e-10 relative, and the angles through KF3 (whose measurement
  noise is that 1 sigma) to 1e-10 degrees: angle_sigmas is in closed form and its sigma points
  come from a Cholesky factor, in Python and C alike (seen: 7e-12 and 4e-12);
* within the C type, exactly: update() == batch(), chunks == one batch, state()/restore()
  carries a run on; PaperPipeline on the chain (batch, update, mixed) == the Chain itself.
The reference pipeline's KF1 runs on its own core here (held to the Python AttitudeEKF by
tests/test_core_kf1.py), except one case run fully in Python (NEARBIT_PURE_PYTHON).
The chain compiles as strict C99 in double and single; the single build (the firmware's
float), built as a second binding at test time, stays well inside the method's 1 sigma.

Skipped when the extension was not built; the standalone C checks need gcc on PATH.
"""
from __future__ import annotations

import importlib.util
import shutil
import subprocess
import sysconfig

import numpy as np
import pytest

import nearbit
from nearbit.api import _clean
from nearbit.fusion import pipeline as pl
from nearbit.fusion.pipeline import PaperPipeline, PaperSettings
from nearbit.sim import simulate
from nearbit.sim.scenario import load_scenario

from conftest import CORE_DIR, dirty_stream, GCC, needs_gcc, replace_stream, SINGLE, STRICT, XCHECK, xcheck_stream

try:
    from nearbit._core import _angles, _chain, chain_status_strings
except ImportError:  # not built: the C checks skip
    _chain = None

needs_core = pytest.mark.skipif(_chain is None, reason="the compiled chain (nearbit._core._chain) is not built")
CORE_SOURCES = ["nb_chain.c", "nb_kf1.c", "nb_m8.c", "nb_m3.c", "nb_m2.c", "nb_kf2.c", "nb_kf3.c", "nb_angles.c"]

TOL = 1e-9
SIGMA_RTOL = 1e-10
SIGMA_COLS = ("inc_sigma_deg", "azi_sigma_deg", "gtf_sigma_deg", "mtf_sigma_deg")
KF3_COLS = ("inc_deg", "azi_deg", "gtf_deg", "mtf_deg")  # through KF3, whose noise is KF1's 1 sigma
KF3_ATOL = 1e-10  # degrees: the 1 sigma's rounding, carried through KF3's gain
OFFSET = (0.012, -0.004)
SCENARIOS = ("lab", "interference", "field", "field-full", "disturbance")
DURATION = {"lab": 35.0, "interference": 30.0, "field": 30.0, "field-full": 30.0, "disturbance": 35.0}


def _settings(kind, use_kf3=None):
    s = PaperSettings() if kind == "paper" else PaperSettings.nearbit()
    return s if use_kf3 is None else s.replace(use_kf3=use_kf3)


def _reference(stream, settings, offset=OFFSET, pure=False, c_sigmas=False):
    """The Python pipeline's columns over the api-screened stream (c_sigmas: with the C
    angle_sigmas, which leaves the same differences: the sigma's inputs differ in the last bit)."""
    with pytest.MonkeyPatch.context() as mp:
        if c_sigmas:
            mp.setattr(pl, "angle_sigmas", _angles.angle_sigmas)
        if pure:
            mp.setenv("NEARBIT_PURE_PYTHON", "1")
        pipe = PaperPipeline(stream.reference, offset, settings)
        pipe._path = "python"
        res = pipe.batch(_clean(stream, stream.reference))
    cols = res.columns()
    if cols["md_m"] is None:
        cols["md_m"] = np.full(len(stream), np.nan)
    return cols


def _chain_cols(stream, settings, offset=OFFSET, chain=None):
    chain = chain or _chain.Chain(settings, stream.reference, offset)
    cols, status = chain.batch(stream.time, stream.acc, stream.mag, stream.gyr, stream.md, stream.flags)
    out = dict(zip(_chain.COLUMNS, cols))
    out["status"] = chain_status_strings(status)
    return out, status


WORST: dict = {}


def _assert_match(ref, got, what="", use_kf3=True):
    """Every column of the chain against the reference (see the module docstring)."""
    worst = {}
    assert list(ref["status"]) == list(got["status"]), what
    for k in _chain.COLUMNS:
        a = np.asarray(ref[k], float)
        b = np.asarray(got[k], float)
        np.testing.assert_array_equal(np.isnan(a), np.isnan(b), err_msg=f"{what} {k}")
        fin = np.isfinite(a)
        if not fin.any():
            continue
        d = np.abs(a[fin] - b[fin])
        rel = d / np.maximum(1.0, np.abs(a[fin]))
        tol = SIGMA_RTOL if k in SIGMA_COLS else KF3_ATOL if (use_kf3 and k in KF3_COLS) else TOL
        assert rel.max() <= tol, (what, k, rel.max(), np.flatnonzero(fin)[np.argmax(rel)])
        worst[k] = float(rel.max())
        key = (k, bool(use_kf3 and k in KF3_COLS))
        WORST[key] = max(WORST.get(key, 0.0), worst[k])
    return worst


# ------------------------------------------------------------------ streams
@pytest.fixture(scope="module")
def shipped():
    return {name: simulate(load_scenario(name), duration_s=DURATION[name])[0] for name in SCENARIOS}


@pytest.fixture(scope="module")
def dirty():
    return dirty_stream(xcheck_stream())


@pytest.fixture(scope="module")
def no_fluxgate():
    """No usable fluxgate for the first 32 s (a dead x axis: M8 finds it, KF1 gets no fluxgates
    and aligns on gravity alone after align_wait_s: 'no_heading'), then the axis lives."""
    s = xcheck_stream(segment=XCHECK["segment"] + [{"duration_s": 15.0, "rpm": 50.0}])
    mag = s.mag.copy()
    mag[s.time < 32.0, 0] = 7.5
    return replace_stream(s, mag=mag, md=None)


# ------------------------------------------------------------------ parity
@needs_core
@pytest.mark.parametrize("name", SCENARIOS)
@pytest.mark.parametrize("kind, use_kf3", [("paper", True), ("nearbit", False), ("paper", False), ("nearbit", True)])
def test_shipped_scenarios_match_the_python_pipeline(shipped, name, kind, use_kf3):
    stream = shipped[name]
    s = _settings(kind, use_kf3)
    ref = _reference(stream, s)
    got, _ = _chain_cols(stream, s)
    _assert_match(ref, got, f"{name}/{kind}/kf3={use_kf3}", use_kf3)
    st = np.asarray(ref["status"])
    assert (st != "warm_up").mean() > 0.3  # the comparison is not of warm-up rows


@needs_core
@pytest.mark.parametrize("kind, use_kf3", [("paper", True), ("nearbit", False)])
def test_dirty_stream_matches_and_the_screen_is_idempotent(dirty, kind, use_kf3):
    s = _settings(kind, use_kf3)
    ref = _reference(dirty, s)
    raw, _ = _chain_cols(dirty, s)  # the chain screens the raw stream itself
    _assert_match(ref, raw, f"dirty/{kind}", use_kf3)
    screened, _ = _chain_cols(_clean(dirty, dirty.reference), s)  # ... and a screened one again
    for k in raw:
        np.testing.assert_array_equal(np.asarray(raw[k]), np.asarray(screened[k]), err_msg=k)
    st = list(ref["status"])
    for reason in ("nan_reading", "saturated", "time_gap", "outlier"):
        assert any(reason in x for x in st), reason
    assert np.isnan(ref["md_m"][:500]).all() and np.isfinite(ref["md_m"][-500:]).all()


def _imu_profile():
    """The newer KF1 and M2 settings of a hand-held MEMS IMU (benchmarks/broad_imu.toml): a
    gyro sample is the interval's mean rate, M2 averages long, KF1's noise is M2's output's."""
    s = PaperSettings.nearbit()
    return s.replace(accel_assist=s.accel_assist.replace(gain=0.02, gyro_step_weight=1.0),
                     kf1=s.kf1.replace(noise_of_assisted_reading=True, gyro_step_weight=1.0))


@needs_core
def test_dirty_stream_matches_with_the_imu_profile(dirty):
    s = _imu_profile()
    _assert_match(_reference(dirty, s), _chain_cols(dirty, s)[0], "dirty/imu profile", False)


@needs_core
def test_no_fluxgate_at_first(no_fluxgate):
    for kind, use_kf3 in (("paper", True), ("nearbit", False)):
        s = _settings(kind, use_kf3)
        ref = _reference(no_fluxgate, s)
        got, _ = _chain_cols(no_fluxgate, s)
        _assert_match(ref, got, f"no_fluxgate/{kind}", use_kf3)
        st = np.asarray(ref["status"])
        assert (st == "no_heading+mag_dead_axis").sum() > 100 and (st == "ok").sum() > 100
        assert np.isnan(np.asarray(ref["md_m"], float)).all()


@needs_core
@pytest.mark.parametrize("name", ["lab", "dirty"])
def test_fully_python_reference_and_c_sigmas(shipped, dirty, name):
    # the reference with KF1 in Python too (NEARBIT_PURE_PYTHON), first 25 s; and with the C
    # angle_sigmas in the reference (the same tolerances hold: the sigma's inputs differ in
    # their last bit already, through numpy's trigonometry in M2/M8)
    stream = (dirty if name == "dirty" else shipped[name]).slice(0, 2500)
    s = _settings("paper", True)
    _assert_match(_reference(stream, s, pure=True), _chain_cols(stream, s)[0], f"pure python {name}")
    _assert_match(_reference(stream, s, c_sigmas=True), _chain_cols(stream, s)[0], f"C sigmas {name}")


@needs_core
def test_m8_off_minmax_and_the_other_choices(shipped):
    stream = shipped["interference"]
    for method, radius, form in (("off", "field", "paper"), ("minmax", "mean", "off"), ("lsq", "mean", "gyro")):
        s = _settings("paper")
        s = s.replace(magnetic=s.magnetic.replace(method=method, radius=radius),
                      accel_assist=s.accel_assist.replace(form=form), kf2=s.kf2.replace(accel_sigma_ms2=0.05))
        _assert_match(_reference(stream, s), _chain_cols(stream, s)[0], f"{method}/{radius}/{form}")
        assert (np.asarray(_chain_cols(stream, s)[0]["mag_corrected"]) == 1).any() == (method != "off")


@needs_core
def test_reference_dip_sigma_and_no_offset(shipped):
    stream = shipped["field"]
    ref_field = stream.reference
    import dataclasses

    stream2 = replace_stream(stream, reference=dataclasses.replace(ref_field, dip_sigma_deg=0.0))
    s = _settings("nearbit")
    _assert_match(_reference(stream2, s, offset=(0.0, 0.0)), _chain_cols(stream2, s, offset=(0.0, 0.0))[0], "dip σ",
                  False)



# ------------------------------------------------------------------ within the C type
@needs_core
def test_update_equals_batch_and_chunks_and_state(dirty):
    s = _settings("paper", True)
    ref = dirty.reference
    whole, status = _chain.Chain(s, ref, OFFSET).batch(dirty.time, dirty.acc, dirty.mag, dirty.gyr, dirty.md,
                                                       dirty.flags)
    # update(), row by row, from lists and from numpy rows
    c = _chain.Chain(s, ref, OFFSET)
    rows = [c.update(dirty.time[k], dirty.acc[k], dirty.mag[k].tolist(), tuple(dirty.gyr[k]), dirty.md[k],
                     int(dirty.flags[k])) for k in range(len(dirty))]
    step = np.array([r[1:-1] for r in rows]).T
    np.testing.assert_array_equal(step, whole)
    assert [r[-1] for r in rows] == status.tolist()
    assert [r[0] for r in rows] == dirty.time.tolist()
    # chunks (one of a single row) and update() mixed, with a checkpoint restored in a new chain
    c = _chain.Chain(s, ref, OFFSET)
    parts, stats = [], []
    cuts = (0, 1, 700, 701, 1650, len(dirty))
    for j, (a, b) in enumerate(zip(cuts[:-1], cuts[1:])):
        if j == 3:
            saved = c.state()
            assert len(saved) == _chain.Chain.sizeof_state() == _chain.sizeof_state()
            c = _chain.Chain(_settings("nearbit"), ref)  # other settings: the state carries them
            c.restore(saved)
        cols, st = c.batch(dirty.time[a:b], dirty.acc[a:b], dirty.mag[a:b], dirty.gyr[a:b], dirty.md[a:b],
                           dirty.flags[a:b])
        parts.append(cols)
        stats.append(st)
    np.testing.assert_array_equal(np.concatenate(parts, axis=1), whole)
    np.testing.assert_array_equal(np.concatenate(stats), status)
    empty, st0 = c.batch(np.zeros(0), np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3)))
    assert empty.shape == (len(_chain.COLUMNS), 0) and st0.shape == (0,)
    with pytest.raises(ValueError, match="bytes of state"):
        c.restore(b"123")
    with pytest.raises(ValueError, match="acc"):
        c.batch(dirty.time[:5], dirty.acc[:4], dirty.mag[:5], dirty.gyr[:5])
    with pytest.raises(ValueError, match="acc"):
        c.update(0.0, (1.0, 2.0), (1.0, 2.0, 3.0), (0.0, 0.0, 0.0))


@needs_core
def test_settings_are_read_by_name():
    ref = load_scenario("lab")
    stream = simulate(ref, duration_s=1.0)[0]
    import dataclasses
    import types

    def duck(obj, **changes):
        """obj's fields as a plain (unvalidated, mutable) namespace: the chain checks by itself"""
        return types.SimpleNamespace(**{**{f.name: getattr(obj, f.name) for f in dataclasses.fields(obj)}, **changes})

    d = PaperSettings()
    with pytest.raises(ValueError, match="magnetic.method"):
        _chain.Chain(duck(d, magnetic=duck(d.magnetic, method="fancy")), stream.reference)
    with pytest.raises(ValueError, match="gain"):
        _chain.Chain(duck(d, accel_assist=duck(d.accel_assist, gain=0.0)), stream.reference)
    s = duck(d, kf1=duck(d.kf1))
    del s.kf1.align_s
    with pytest.raises(AttributeError, match="kf1.align_s"):
        _chain.Chain(s, stream.reference)
    s.kf1.align_s = 2.0  # a duck-typed table with every field is fine
    _chain.Chain(s, stream.reference)

    Extra = dataclasses.make_dataclass("Extra", [("new_knob", float, 1.0)], bases=(PaperSettings,), frozen=True)
    with pytest.raises(ValueError, match="unknown setting settings.new_knob"):
        _chain.Chain(Extra(), stream.reference)
    with pytest.raises(AttributeError, match="reference"):
        _chain.Chain(PaperSettings(), object())


@needs_core
def test_pipeline_runs_on_the_chain(dirty, monkeypatch):
    # PaperPipeline's batch and update on one Chain (mixed, chunked) == the Chain itself;
    # NEARBIT_PURE_PYTHON selects the Python stages
    monkeypatch.delenv("NEARBIT_PURE_PYTHON", raising=False)
    s = _settings("paper", True)
    ref = dirty.reference
    cols, status = _chain.Chain(s, ref, OFFSET).batch(dirty.time, dirty.acc, dirty.mag, dirty.gyr, dirty.md,
                                                      dirty.flags)
    pipe = PaperPipeline(ref, OFFSET, s)
    head = pipe.batch(dirty.slice(0, 1000))
    assert pipe._path == "chain"
    rows = [pipe.update(dirty.time[k], dirty.acc[k], dirty.mag[k], dirty.gyr[k], dirty.md[k], dirty.flags[k])
            for k in range(1000, 1300)]
    tail = pipe.batch(dirty.slice(1300, len(dirty)))
    strings = chain_status_strings(status)
    hc, tc = head.columns(), tail.columns()
    for i, k in enumerate(_chain.COLUMNS):
        joined = np.concatenate([np.asarray(hc[k], float), [r[k] for r in rows], np.asarray(tc[k], float)])
        np.testing.assert_array_equal(joined, cols[i], err_msg=k)
    assert list(head.status) + [r["status"] for r in rows] + list(tail.status) == list(strings)
    assert list(rows[0]) == ["time_s", "status", *_chain.COLUMNS]
    assert head.extra["mag_corrected"].dtype == np.int8 and head.method == "paper"
    # the settings object handed in is not changed, and the Python path is selectable
    assert s.rotation.offset_m == (0.0, 0.0) and s.kf1.mag_dip_sigma_deg == 0.15
    monkeypatch.setenv("NEARBIT_PURE_PYTHON", "1")
    p2 = PaperPipeline(ref, OFFSET, s)
    p2.batch(dirty.slice(0, 10))
    assert p2._path == "python" and p2._chain is None


@needs_core
@needs_core
def test_pipeline_path_follows_the_switch(monkeypatch):
    # the chain unless NEARBIT_PURE_PYTHON is set; the path is fixed at the first call
    stream = simulate(load_scenario("lab"), duration_s=3.0)[0]
    monkeypatch.delenv("NEARBIT_PURE_PYTHON", raising=False)
    pipe = PaperPipeline(stream.reference)
    pipe.batch(stream)
    assert pipe._path == "chain"
    monkeypatch.setenv("NEARBIT_PURE_PYTHON", "1")
    pipe2 = PaperPipeline(stream.reference)
    pipe2.batch(stream)
    assert pipe2._path == "python"
    pipe.batch(stream)  # an object keeps its path
    assert pipe._path == "chain"


@needs_core
def test_status_strings():
    names = _chain.STATUS_NAMES
    assert names[:4] == ("nan_reading", "saturated", "time_gap", "outlier")
    codes = np.array([0, 1 | 8, 16, 4 | 256 | 2048, 0], dtype=np.uint32)
    assert chain_status_strings(codes).tolist() == ["ok", "nan_reading+outlier", "warm_up",
                                                     "time_gap+near_vertical+mag_dead_axis", "ok"]
    assert chain_status_strings(np.zeros(0, np.uint32)).shape == (0,)


# ------------------------------------------------------------------ C builds
@needs_gcc
@pytest.mark.parametrize("single", [False, True], ids=["double", "single"])
def test_core_is_strict_c99_without_heap(tmp_path, single):
    obj = tmp_path / "nb_chain.o"
    r = subprocess.run([GCC, *STRICT, *(SINGLE if single else []), "-c", str(CORE_DIR / "nb_chain.c"), "-o", str(obj)],
                       capture_output=True, text=True, cwd=tmp_path)
    assert r.returncode == 0, r.stdout + r.stderr
    nm = shutil.which("nm")
    if nm is None:
        pytest.skip("no nm to list the object's symbols")
    undefined = {line.split()[-1] for line in subprocess.run([nm, "-u", str(obj)], capture_output=True,
                                                             text=True).stdout.splitlines() if line.strip()}
    assert not any(x in undefined for x in ("malloc", "calloc", "free", "realloc")), undefined
    assert not undefined - {"cos", "sin", "hypot", "sqrt", "sqrtf", "cosf", "fabs", "fabsf", "__stack_chk_fail"} - {
        f"nb_{x}" for x in ("m8_init", "m8_update", "m8_correction", "m8_dead", "m3_init", "m3_active", "m3_step",
                            "m2_init", "m2_step", "kf1_init", "kf1_update", "kf1_reopen", "kf1_status", "kf1_get_q",
                            "kf1_attitude_covariance", "kf1_get_vib", "kf1_unbiased_rate", "kf2_init", "kf2_step", "stations_init", "stations_step",
                            "toolface_init", "toolface_update", "attitude_angles", "angle_sigmas", "mod")}, undefined


def _build_single(tmp_path):
    """The _chain binding compiled with -DNB_SINGLE (the firmware's float core) as a module."""
    inc = sysconfig.get_paths()["include"]
    suffix = sysconfig.get_config_var("EXT_SUFFIX") or ".so"
    out = tmp_path / f"_chain{suffix}"
    cmd = [GCC, "-shared", "-fPIC", "-O2", "-std=c99", "-ffp-contract=off", "-DNB_SINGLE", f"-I{inc}",
           f"-I{CORE_DIR}", str(CORE_DIR / "_chain.c"), *[str(CORE_DIR / c) for c in CORE_SOURCES], "-lm", "-o",
           str(out)]
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip("the single-precision binding does not build here: " + r.stderr[-500:])
    spec = importlib.util.spec_from_file_location("_chain", out)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@needs_core
@needs_gcc
def test_single_precision_build_stays_inside_the_sigma(shipped, tmp_path):
    """The float chain against the double one over the lab scenario: the angles' difference is
    a small fraction of the method's own 1 sigma (seen: see the report printed with -s)."""
    single = _build_single(tmp_path)
    assert single.SINGLE == 1 and _chain.SINGLE == 0
    assert single.sizeof_state() < _chain.sizeof_state()
    stream = shipped["lab"]
    s = _settings("nearbit")
    cd, sd = _chain.Chain(s, stream.reference, OFFSET).batch(stream.time, stream.acc, stream.mag, stream.gyr,
                                                            stream.md, stream.flags)
    cf, sf = single.Chain(s, stream.reference, OFFSET).batch(stream.time, stream.acc, stream.mag, stream.gyr,
                                                            stream.md, stream.flags)
    ok = (sd == 0) & (sf == 0)
    assert ok.mean() > 0.5 and (sd != sf).mean() < 0.01
    col = {k: i for i, k in enumerate(_chain.COLUMNS)}
    report = []
    for name, sig in (("inc_deg", "inc_sigma_deg"), ("azi_deg", "azi_sigma_deg"), ("gtf_deg", "gtf_sigma_deg")):
        d = cf[col[name]][ok] - cd[col[name]][ok]
        if name != "inc_deg":
            d = (d + 180.0) % 360.0 - 180.0
        sigma = cd[col[sig]][ok]
        report.append(f"{name}: max {np.abs(d).max():.2e} rms {np.sqrt(np.mean(d * d)):.2e} deg, "
                      f"max/sigma {np.max(np.abs(d) / sigma):.3f}")
        assert np.max(np.abs(d) / sigma) < 0.5
        assert np.sqrt(np.mean(d * d)) < 0.05 * np.median(sigma)
    print("single - double over lab:", "; ".join(report))


def test_report_worst_differences():
    """Prints the largest differences seen by the parity tests above (run with -s)."""
    for (k, via_kf3), v in sorted(WORST.items()):
        print(f"worst {k}{' (through KF3)' if via_kf3 else ''}: {v:.2e}")

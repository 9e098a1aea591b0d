"""Shared, generic test helpers: CLI runners, a CSV writer, a noise-free scenario builder.

Only helpers that several test modules use live here; the cases themselves stay in the
modules that test them.
"""
from __future__ import annotations

import copy
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from nearbit.sim import scenario_from_dict, simulate
from nearbit.streams import write_stream
from nearbit.streams.stream import FLAG_GAP, FLAG_SATURATED, SensorStream

#: a rotating, ramping, wobbling run with no vibration, noise, offset or interference;
#: the reference field is not a round one and the declination is non-zero on purpose
NOISE_FREE = {
    "name": "noise-free",
    "sample_rate_hz": 100.0,
    "seed": 5,
    "field": {"total_ut": 48.3, "dip_deg": 63.5, "declination_deg": 7.25, "latitude_deg": 52.0},
    "initial": {"inclination_deg": 12.0, "azimuth_deg": 340.0, "toolface_deg": 25.0},
    "segment": [
        {"duration_s": 3.0, "rpm": 60.0, "rpm_ramp_s": 1.0, "wobble_deg": 0.6,
         "inclination_deg": 35.0, "azimuth_deg": 15.0},
        {"duration_s": 3.0, "rpm": 110.0, "stick_slip": 0.5, "ramp_s": 2.0,
         "inclination_deg": 96.0, "azimuth_deg": 215.0, "wobble_deg": 1.2},
        {"duration_s": 1.5, "static": True, "rpm_ramp_s": 0.5},
    ],
}


def unchecked(cls, **changes):
    """A settings object of ``cls`` with ``changes`` its rules refuse, for the tests of a stage's
    own handling of such values (the reference a compiled core must follow there too): built
    as cls() and changed past the frozen dataclass' validation."""
    obj = cls()
    for key, value in changes.items():
        object.__setattr__(obj, key, value)
    return obj


def run_cli(*args, cwd=None, timeout=120) -> subprocess.CompletedProcess:
    """Run ``nearbit ARGS...`` in a fresh interpreter; stdout and stderr kept apart."""
    return subprocess.run(
        [sys.executable, "-m", "nearbit.cli.main", *[str(a) for a in args]],
        capture_output=True, text=True, cwd=cwd, timeout=timeout,
    )


@pytest.fixture
def cli_in_process(capsys):
    """``run(argv) -> (exit code, stderr)``: the CLI's ``main`` in this process (fast, for
    property tests that run it many times); numpy's error state and SIGTERM, which main()
    sets, are restored after each run."""
    import signal

    import numpy as np

    def run(argv):
        from nearbit.cli.main import main

        capsys.readouterr()
        old_err, old_term = np.geterr(), signal.getsignal(signal.SIGTERM)
        try:
            with pytest.raises(SystemExit) as exc:
                main([str(a) for a in argv])
                raise SystemExit(0)
        finally:
            np.seterr(**old_err)
            signal.signal(signal.SIGTERM, old_term)
        return exc.value.code or 0, capsys.readouterr().err

    return run


@pytest.fixture(scope="session")
def cli():
    """The CLI runner (a subprocess per call: real exit codes, real stderr)."""
    return run_cli


def make_scenario(overrides: dict | None = None, segments: list | None = None, **sensors):
    """A Scenario from NOISE_FREE with top-level ``overrides`` merged (tables merged one level
    deep), ``segments`` replacing the segment list, and ``accel=``/``mag=``/``gyro=`` sensor
    tables."""
    d = copy.deepcopy(NOISE_FREE)
    for k, v in (overrides or {}).items():
        if isinstance(v, dict) and isinstance(d.get(k), dict):
            d[k].update(v)
        else:
            d[k] = v
    if segments is not None:
        d["segment"] = segments
    if sensors:
        d["sensors"] = sensors
    return scenario_from_dict(d, "<test>")


@pytest.fixture
def scenario():
    """Builder of noise-free scenarios (see make_scenario)."""
    return make_scenario


@pytest.fixture
def write_csv(tmp_path):
    """write_csv(name, header, rows, newline='\\n', trailing_newline=True) -> Path.

    header: list of names or a ready line; rows: lists of cells or ready lines."""

    def write(name, header, rows, newline="\n", trailing_newline=True) -> Path:
        lines = [header if isinstance(header, str) else ",".join(header)]
        for r in rows:
            lines.append(r if isinstance(r, str) else ",".join(str(c) for c in r))
        text = newline.join(lines) + (newline if trailing_newline else "")
        p = tmp_path / name
        p.write_bytes(text.encode("utf-8"))
        return p

    return write


@pytest.fixture(scope="session")
def clean_stream(tmp_path_factory):
    """A short noise-free simulated stream (rotating, 100 Hz, 2 s) and its truth, written as
    CSV; returns (path, stream, truth). Read-only: copy before editing."""
    sc = make_scenario(segments=[{"duration_s": 2.0, "rpm": 40.0, "rpm_ramp_s": 0.5,
                                  "inclination_deg": 12.0, "azimuth_deg": 340.0}])
    stream, truth = simulate(sc)
    path = tmp_path_factory.mktemp("clean") / "sensors.csv"
    write_stream(stream, path)
    return path, stream, truth


@pytest.fixture(scope="session")
def short_sensors_csv(tmp_path_factory):
    """A valid sensors CSV: the first 5 s of the shipped interference scenario (rotating)."""
    from nearbit.sim import load_scenario, simulate
    from nearbit.streams.io import write_stream

    stream, _ = simulate(load_scenario("interference"), 5.0)
    path = tmp_path_factory.mktemp("short") / "sensors.csv"
    write_stream(stream, path)
    return path


#: the accelerometers' offset of XCHECK (m)
XCHECK_OFFSET = (0.012, -0.004)
#: a run for the cross-checks of the compiled cores against the Python reference
#: (tests/test_core_chain.py, test_core_smoother.py): interference, stops, stick-slip, a
#: change of attitude, shocks, a known depth on every row
XCHECK = {
    "name": "core-xcheck",
    "sample_rate_hz": 100.0,
    "seed": 21,
    "md_channel": "all",
    "field": {"total_ut": 49.1, "dip_deg": 61.0, "declination_deg": -4.5, "latitude_deg": 50.0},
    "initial": {"inclination_deg": 28.0, "azimuth_deg": 355.0, "toolface_deg": 40.0},
    "sensors": {"accel": {"noise_ms2": 0.02, "offset_m": list(XCHECK_OFFSET)},
                "mag": {"noise_ut": 0.1, "hard_iron_ut": [2.0, -1.5, 0.0],
                        "soft_iron": [[1.05, 0.0, 0.0], [0.0, 0.96, 0.0], [0.0, 0.0, 1.0]]},
                "gyro": {"noise_dps": 0.05, "bias_dps": [0.05, -0.05, 0.1]}},
    "segment": [
        {"duration_s": 12.0, "rpm": 60.0, "rpm_ramp_s": 1.0, "vibration_g": [0.5, 0.5, 0.2]},
        {"duration_s": 3.0, "static": True, "rpm_ramp_s": 0.5},
        {"duration_s": 10.0, "rpm": 90.0, "stick_slip": 0.3, "inclination_deg": 40.0, "azimuth_deg": 10.0,
         "ramp_s": 6.0, "vibration_g": [1.0, 1.0, 0.3], "shock_rate_hz": 1.0, "shock_g": 8.0},
        {"duration_s": 5.0, "rpm": 60.0},
    ],
}


def xcheck_stream(**overrides):
    """XCHECK simulated, with top-level keys of the scenario replaced."""
    d = copy.deepcopy(XCHECK)
    d.update(overrides)
    return simulate(scenario_from_dict(d, "<core-xcheck>"))[0]


def replace_stream(stream, **kw):
    """The stream with some of its arrays or its reference replaced."""
    args = dict(time=stream.time, acc=stream.acc, mag=stream.mag, gyr=stream.gyr, md=stream.md,
                flags=stream.flags, reference=stream.reference)
    args.update(kw)
    return SensorStream(**args)


def dirty_stream(stream):
    """NaN rows (unflagged, as a stream built in memory), saturated rows, gaps, gross errors of
    each sensor, a late md channel."""
    acc, mag, gyr = stream.acc.copy(), stream.mag.copy(), stream.gyr.copy()
    flags = stream.flags.copy()
    n = len(stream)
    acc[300, 1] = np.nan           # NaN accelerometer (unflagged: the screen flags it)
    mag[1200:1203, 0] = np.nan     # NaN fluxgates while rotating
    gyr[1500, 2] = np.inf          # an infinite gyro reading
    gyr[1501] = np.nan
    flags[900:905] |= FLAG_SATURATED
    acc[1700] = (700.0, 0.0, 0.0)  # gross: beyond 60 g
    mag[1800] = 0.0                # gross: a dead fluxgate triad
    mag[1801] = (300.0, 1.0, 1.0)  # gross: beyond 4 F
    gyr[1900, 0] = 80.0            # gross: beyond 60 rad/s
    acc[2000] = 0.0                # gross: all zero
    keep = np.ones(n, bool)
    keep[2200:2260] = False        # a gap of 0.6 s
    keep[2600:2603] = False
    flags[2260] |= FLAG_GAP
    flags[2603] |= FLAG_GAP
    md = stream.md.copy()
    md[:1000] = np.nan             # the depth known late
    s = replace_stream(stream, acc=acc, mag=mag, gyr=gyr, md=md, flags=flags)
    idx = np.flatnonzero(keep)
    return replace_stream(s, time=s.time[idx], acc=s.acc[idx], mag=s.mag[idx], gyr=s.gyr[idx], md=s.md[idx],
                    flags=s.flags[idx])


#: the compiled cores' sources, and the strict C99 flags every core must pass (double build;
#: SINGLE added for the firmware's float build)
CORE_DIR = Path(__import__("nearbit").__file__).resolve().parent / "_core"
GCC = shutil.which("gcc")
needs_gcc = pytest.mark.skipif(GCC is None, reason="no gcc on PATH")
STRICT = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic"]
SINGLE = ["-DNB_SINGLE", "-Wdouble-promotion", "-Wfloat-conversion"]

"""Shared, generic test helpers: CLI runners, a CSV writer, a noise-free scenario builder.

Only helpers that several test modules use live here; the cases themselves stay in the
modules that test them.
"""
from __future__ import annotations

import copy
import subprocess
import sys
from pathlib import Path

import pytest

from nearbit.sim import scenario_from_dict, simulate
from nearbit.streams import write_stream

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

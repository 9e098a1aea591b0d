"""Property-based: random damage to valid survey files (stations CSV, LAS, WITSML) and to a
per-sample RESULT file is either read or refused with a StreamError naming the file, never
another exception; through the CLI (`survey`, `qc`, `evaluate`) it is a result or exactly one
line and exit 2. Bounded to stay fast (NEARBIT_FUZZ_EXAMPLES for a longer run)."""
from __future__ import annotations

import os

import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from nearbit.streams.io import StreamError, write_table  # noqa: E402
from nearbit.survey.las import write_las_stations  # noqa: E402
from nearbit.survey.formats import read_stations  # noqa: E402
from nearbit.survey.stations import Stations  # noqa: E402
from nearbit.survey.trajectory import TieIn, minimum_curvature  # noqa: E402
from nearbit.survey.witsml import write_trajectory  # noqa: E402

EXAMPLES = int(os.environ.get("NEARBIT_FUZZ_EXAMPLES", "40"))
FUZZ = settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
CLI_FUZZ = settings(max_examples=max(8, EXAMPLES // 4), deadline=None,
                    suppress_health_check=[HealthCheck.function_scoped_fixture])

#: bytes a damaged file may carry: digits and separators, signs, the markers of each format
ALPHABET = list(b"0123456789.,-+e \n\t~#:<>/=\"'&;") + [0xE9, 0x00, 0xFF]


@pytest.fixture(scope="module")
def survey_files(tmp_path_factory):
    """Valid stations CSV, LAS and WITSML files of one 12-station survey."""
    d = tmp_path_factory.mktemp("survey_valid")
    md = 500.0 + 30.0 * np.arange(12)
    inc = np.radians(np.linspace(2.0, 35.0, 12))
    azi = np.radians(np.linspace(350.0, 380.0, 12) % 360.0)
    stations = Stations(md, inc, azi, {"gtf_deg": np.linspace(0.0, 330.0, 12)})
    traj = minimum_curvature(md, inc, azi, TieIn(500.0, 499.0, 0.0, 0.0), 0.0)
    write_table({"md_m": md, "inc_deg": np.degrees(inc), "azi_deg": np.degrees(azi)}, d / "st.csv")
    write_las_stations(traj, stations, d / "st.las", well="W")
    write_trajectory(d / "st.xml", traj, stations, well="W")
    return {ext: (d / f"st.{ext}").read_bytes() for ext in ("csv", "las", "xml")}


def _damage(data, valid: bytes) -> bytes:
    kind = data.draw(st.sampled_from(["flip", "insert", "cut", "swap_lines", "drop_line", "dup_line"]))
    lines = valid.split(b"\n")
    if kind == "flip":
        buf = bytearray(valid)
        for _ in range(data.draw(st.integers(1, 6))):
            buf[data.draw(st.integers(0, len(buf) - 1))] = data.draw(st.sampled_from(ALPHABET))
        return bytes(buf)
    if kind == "insert":
        i = data.draw(st.integers(0, len(valid)))
        return valid[:i] + data.draw(st.binary(min_size=1, max_size=12)) + valid[i:]
    if kind == "cut":
        return valid[: data.draw(st.integers(0, len(valid)))]
    i = data.draw(st.integers(0, len(lines) - 1))
    j = data.draw(st.integers(0, len(lines) - 1))
    if kind == "swap_lines":
        lines[i], lines[j] = lines[j], lines[i]
    elif kind == "drop_line":
        del lines[i]
    else:
        lines.insert(j, lines[i])
    return b"\n".join(lines)


@FUZZ
@given(data=st.data(), ext=st.sampled_from(["csv", "las", "xml"]))
def test_damaged_survey_file_is_read_or_refused(survey_files, tmp_path_factory, data, ext):
    path = tmp_path_factory.mktemp("survey_fuzz") / f"s.{ext}"
    path.write_bytes(_damage(data, survey_files[ext]))
    try:
        stations = read_stations(path).sorted_checked()  # as every command uses them
    except StreamError as exc:
        msg = str(exc)
        assert msg.startswith(str(path)) and "\n" not in msg, msg
        return
    # what is read is a survey: depth increasing, angles in range
    assert len(stations.md) >= 1
    assert np.all(np.diff(stations.md) > 0)
    assert np.isfinite(stations.inc).all() and np.isfinite(stations.azi).all()
    assert np.all((stations.inc >= 0) & (stations.inc <= np.pi))


def _one_line_or_result(code, err, out_paths):
    assert code in (0, 2), (code, err)
    assert "Traceback" not in err
    if code == 2:
        assert len(err.strip().splitlines()) == 1 and err.startswith("nearbit: "), err
        assert not any(p.exists() for p in out_paths)
    else:
        assert all(p.exists() for p in out_paths), err
        assert all(line.startswith("nearbit: warning:") for line in err.strip().splitlines() if line), err


@CLI_FUZZ
@given(data=st.data(), ext=st.sampled_from(["csv", "las", "xml"]),
       out_ext=st.sampled_from(["csv", "las", "xml"]))
def test_damaged_survey_file_through_survey_and_qc(survey_files, tmp_path_factory, cli_in_process, data, ext, out_ext):
    d = tmp_path_factory.mktemp("survey_cli")
    src = d / f"in.{ext}"
    src.write_bytes(_damage(data, survey_files[ext]))
    before = src.read_bytes()
    out = d / f"out.{out_ext}"
    code, err = cli_in_process(["survey", src, "-o", out])
    _one_line_or_result(code, err, [out])
    assert src.read_bytes() == before  # an input is never touched
    code, err = cli_in_process(["qc", src, "--field-ut", "53.74", "--dip-deg", "55.8"])
    assert "Traceback" not in err and code in (0, 1, 2), (code, err)  # 1: QC failed (a verdict)
    if code == 2:
        assert len(err.strip().splitlines()) == 1 and err.startswith("nearbit: "), err


@pytest.fixture(scope="module")
def result_bytes(short_sensors_csv, tmp_path_factory):
    """A valid per-sample RESULT.csv (5 s of the interference scenario) and its bytes."""
    from nearbit.api import process
    from nearbit.streams.io import read_stream

    stream, _ = read_stream(short_sensors_csv)
    res = process(stream, method="direct", reference=stream.reference or _ref())
    path = tmp_path_factory.mktemp("result_valid") / "RESULT.csv"
    res.write(path)
    lines = path.read_bytes().split(b"\n")
    return b"\n".join(lines[:150]) + b"\n"


def _ref():
    from nearbit.streams.stream import ReferenceField

    return ReferenceField(total_ut=53.74, dip_deg=55.8)


@CLI_FUZZ
@given(data=st.data())
def test_damaged_result_through_evaluate_and_survey(result_bytes, tmp_path_factory, cli_in_process, data):
    d = tmp_path_factory.mktemp("result_cli")
    src = d / "RESULT.csv"
    src.write_bytes(_damage(data, result_bytes))
    truth = d / "truth.csv"
    truth.write_bytes(result_bytes)  # a truth of the same rows (its angles are the columns read)
    code, err = cli_in_process(["evaluate", src, truth, "--json"])
    assert "Traceback" not in err and code in (0, 2), (code, err)
    if code == 2:
        assert len(err.strip().splitlines()) == 1 and err.startswith("nearbit: "), err
    out = d / "stations.csv"
    code, err = cli_in_process(["survey", src, "-o", out, "--md-step", "0.5"])
    _one_line_or_result(code, err, [out])

"""What the sweep of bad inputs (benchmarks/bad_inputs.py) found, each kept fixed: every case
is exactly one line and exit 2 (before: a traceback, or exit 0 with a wrong result), and
nearbit reads back every file it writes."""
from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from nearbit.streams.io import write_stream

REF = ["--field-ut", "53.74", "--dip-deg", "55.8"]


def refused(run, argv, *words):
    code, err = run(argv)
    assert code == 2, (code, err)
    assert len(err.strip().splitlines()) == 1 and err.startswith("nearbit: "), err
    for w in words:
        assert w in err, err
    return err


@pytest.fixture(scope="module")
def sensors(tmp_path_factory):
    """20 s of the lab scenario (200 Hz, rotating, 1 g): a valid sensors CSV."""
    from nearbit.sim import load_scenario, simulate

    stream, _ = simulate(load_scenario("lab"), 20.0)
    path = tmp_path_factory.mktemp("sweep") / "sensors.csv"
    write_stream(stream, path)
    return path


def _edit(src, dst, fn):
    d = pd.read_csv(src)
    fn(d)
    d.to_csv(dst, index=False)
    return dst


@pytest.mark.parametrize("name, fn, words", [
    ("us", lambda d: d.__setitem__("time_s", d["time_s"] * 1e6), ["disagree on how fast", "time_s must be seconds"]),
    ("rpm", lambda d: [d.__setitem__(c, d[c] * 60 / (2 * np.pi)) for c in ("gyr_x", "gyr_y", "gyr_z")],
     ["disagree on how fast", "rad/s"]),
    ("ft", lambda d: [d.__setitem__(c, d[c] / 0.3048) for c in ("acc_x", "acc_y", "acc_z")],
     ["gravity", "ft/s²"]),
])
def test_a_unit_no_band_names_is_still_told_by_the_data(sensors, tmp_path, cli_in_process, name, fn, words):
    # before: time in µs, a gyro in rpm and an accelerometer in ft/s² were processed silently
    bad = _edit(sensors, tmp_path / f"{name}.csv", fn)
    refused(cli_in_process, ["process", bad, "-o", tmp_path / "r.csv", *REF], str(bad), *words)
    assert not (tmp_path / "r.csv").exists()


def test_an_unclosed_quote_is_one_line(sensors, tmp_path, cli_in_process):
    # before: _csv.Error: field larger than field limit (131072), a traceback
    lines = sensors.read_text().splitlines()
    lines[900] = '"' + lines[900]
    bad = tmp_path / "quote.csv"
    bad.write_text("\n".join(lines) + "\n")
    refused(cli_in_process, ["process", bad, "-o", tmp_path / "r.csv", *REF], str(bad), "line")


@pytest.mark.parametrize("args, words", [
    (["qc", "{s}", *REF, "--dip-tol-deg", "1e9"], ["--dip-tol-deg"]),
    (["qc", "{s}", *REF, "--gravity-tol-mg", "nan"], ["--gravity-tol-mg"]),
    (["field", "--lat", "39", "--lon", "117", "--date", "2024-06-01", "--central-meridian-deg", "nan"],
     ["--central-meridian-deg"]),
    (["field", "--lat", "91", "--lon", "117", "--date", "2024-06-01"], ["--lat"]),
    (["process", "{s}", "-o", "{d}/r.csv", "--lat", "39", "--lon", "999", "--date", "2024-06-01"], ["--lon"]),
    (["simulate", "lab", "--out", "{d}/sim", "--seed", "-1"], ["--seed"]),
])
def test_options_are_range_checked_where_they_are_parsed(sensors, tmp_path, cli_in_process, args, words):
    argv = [a.replace("{s}", str(sensors)).replace("{d}", str(tmp_path)) for a in args]
    refused(cli_in_process, argv, *words)


def test_survey_log_las_is_checked_before_anything_is_written(tmp_path, cli_in_process):
    # before: -o and --log-las the same file overwrote the stations with the log (exit 0);
    # --log-las on a stations file wrote -o, then refused
    st = tmp_path / "st.csv"
    st.write_text("md_m,inc_deg,azi_deg\n500,2,350\n530,5,352\n560,8,355\n")
    run = cli_in_process
    refused(run, ["survey", st, "-o", tmp_path / "out.las", "--log-las", tmp_path / "out.las"], "--log-las")
    refused(run, ["survey", st, "-o", tmp_path / "out.csv", "--log-las", tmp_path / "log.las"],
            "not a per-sample RESULT")
    assert not (tmp_path / "out.csv").exists() and not (tmp_path / "out.las").exists()
    refused(run, ["survey", st, "-o", tmp_path / "o.csv", "--section-azimuth-deg", "nan"], "--section-azimuth-deg")


def test_nearbit_reads_back_what_it_writes(tmp_path, cli_in_process):
    # before: a stations CSV written by `survey` (it has time_s and toolfaces) was taken for a
    # RESULT and refused, and `qc -o`'s report (text columns) could not be read by `qc`
    from nearbit.sim import load_scenario, simulate

    stream, _ = simulate(load_scenario("field"), 1100.0)  # two survey stops with a known depth
    src = tmp_path / "sensors.csv"
    write_stream(stream, src)
    res = tmp_path / "R.csv"
    code, err = cli_in_process(["process", src, "-o", res, *REF])
    assert code == 0, err
    code, err = cli_in_process(["survey", res, "-o", tmp_path / "st.csv", "--md-step", "1", "--quiet"])
    assert code == 0, err
    code, err = cli_in_process(["survey", tmp_path / "st.csv", "-o", tmp_path / "st2.csv", "--quiet"])
    assert code == 0, err
    a, b = pd.read_csv(tmp_path / "st.csv"), pd.read_csv(tmp_path / "st2.csv")
    np.testing.assert_allclose(a["north_m"], b["north_m"], atol=1e-9)
    code, err = cli_in_process(["qc", src, *REF, "-o", tmp_path / "qc.csv"])
    assert code in (0, 1), err
    code, err = cli_in_process(["qc", tmp_path / "qc.csv", *REF])
    assert code in (0, 1) and "Traceback" not in err, err

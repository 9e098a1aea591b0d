"""LAS and WITSML round trips, vendor WITSML, and the survey / qc / field commands."""
import json

import numpy as np
import pytest
from click.testing import CliRunner

from nearbit.cli.main import cli
from nearbit.streams.io import StreamError, write_table
from nearbit.survey.las import read_las_stations, write_las_stations
from nearbit.survey.formats import read_stations
from nearbit.survey.stations import Stations
from nearbit.survey.trajectory import TieIn, minimum_curvature
from nearbit.survey.witsml import read_trajectory, write_trajectory


def _stations():
    md = np.array([500.0, 530.0, 560.0, 600.0, 650.0])
    inc = np.radians([2.0, 5.5, 9.25, 14.0, 20.0])
    azi = np.radians([350.0, 355.0, 3.0, 10.0, 12.5])
    extra = {"gtf_deg": np.array([10.0, 20.0, np.nan, 40.0, 50.0]), "mtf_deg": np.array([1.0, 2.0, 3.0, 4.0, 5.0]),
             "raw_gx": np.full(5, -0.3), "raw_gy": np.full(5, -0.5), "raw_gz": np.full(5, 9.79),
             "raw_bx": np.full(5, 10.0), "raw_by": np.full(5, 20.0), "raw_bz": np.full(5, 44.0)}
    return Stations(md, inc, azi, extra)


def test_witsml_round_trip(tmp_path):
    st = _stations()
    traj = minimum_curvature(st.md, st.inc, st.azi, TieIn(500.0, 480.0, 3.0, -2.0), np.radians(15.0))
    p = tmp_path / "t.xml"
    write_trajectory(p, traj, st, well="W-1")
    text = p.read_text()
    assert 'version="1.4.1.1"' in text and 'xmlns="http://www.witsml.org/schemas/1series"' in text
    assert '<dls uom="dega/30m">' in text and '<incl uom="dega">' in text and "<gravAxialRaw" in text
    back = read_trajectory(p)
    assert np.allclose(back.md, st.md, atol=1e-9)
    assert np.allclose(back.inc, st.inc, atol=1e-11) and np.allclose(back.azi, st.azi, atol=1e-11)
    assert back.tie_in == pytest.approx(TieIn(500.0, 480.0, 3.0, -2.0)) or (
        back.tie_in.md == 500.0 and back.tie_in.tvd == pytest.approx(480.0))
    assert np.allclose(back.extra["tvd_m"], traj.tvd, atol=1e-8)
    assert np.allclose(back.extra["north_m"], traj.north, atol=1e-8)
    assert np.isnan(back.extra["gtf_deg"][2]) and back.extra["gtf_deg"][3] == pytest.approx(40.0)
    assert np.allclose(back.extra["raw_bz"], 44.0) and np.allclose(back.extra["raw_gz"], 9.79)
    assert back.meta["aziVertSect"] == pytest.approx(15.0)


VENDOR = """<?xml version="1.0" encoding="UTF-8"?>
<trajectorys xmlns="http://www.witsml.org/schemas/1series" xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" version="1.4.1.1">
  <trajectory uidWell="w1" uidWellbore="wb1" uid="t1">
    <nameWell>Vendor well</nameWell>
    <nameWellbore>Vendor wellbore</nameWellbore>
    <name>MWD survey</name>
    <priv_customData><priv_job>123</priv_job></priv_customData>
    <magDeclUsed uom="rad">-0.1134464</magDeclUsed>
    <aziRef>grid north</aziRef>
    <trajectoryStation uid="s0">
      <typeTrajStation>tie in point</typeTrajStation>
      <md uom="ft">1000</md>
      <tvd uom="ft">999.5</tvd>
      <incl uom="rad">0.0174533</incl>
      <azi uom="rad">1.5707963</azi>
      <dispNs uom="ft">1.5</dispNs>
      <dispEw uom="ft">-2.5</dispEw>
      <dls uom="dega/100ft">999.25</dls>
      <priv_stationQuality>good</priv_stationQuality>
    </trajectoryStation>
    <trajectoryStation uid="s1">
      <typeTrajStation>magnetic MWD</typeTrajStation>
      <md uom="ft">1094</md>
      <tvd uom="ft">-999.25</tvd>
      <incl uom="rad">0.0523599</incl>
      <azi uom="rad">1.6580628</azi>
      <mtf uom="rad">999.25</mtf>
      <rawData><gravAxialRaw uom="m/s2">9.79</gravAxialRaw><magAxialRaw uom="nT">44000</magAxialRaw></rawData>
      <valid><magTotalFieldCalc uom="nT">53801</magTotalFieldCalc><magDipAngleCalc uom="dega">55.9</magDipAngleCalc>
        <gravTotalFieldCalc uom="m/s2">9.8071</gravTotalFieldCalc></valid>
      <extensionNameValue uid="e1"><name>vendor</name><value uom="">x</value></extensionNameValue>
    </trajectoryStation>
    <trajectoryStation uid="s2">
      <md uom="ft">1188</md>
      <incl uom="rad">999.25</incl>
      <azi uom="rad">1.7</azi>
    </trajectoryStation>
  </trajectory>
</trajectorys>
"""


def test_vendor_witsml_with_extras_rad_and_nulls(tmp_path):
    p = tmp_path / "vendor.xml"
    p.write_text(VENDOR)
    st = read_trajectory(p)
    assert np.allclose(st.md, np.array([1000, 1094, 1188]) * 0.3048)
    assert np.degrees(st.inc[1]) == pytest.approx(3.0, abs=1e-5)
    assert np.degrees(st.azi[0]) == pytest.approx(90.0, abs=1e-5)
    assert np.isnan(st.inc[2]) and st.meta["incomplete"] == 1 and st.meta["first_incomplete_line"] == 33
    assert np.isnan(st.extra["tvd_m"][1]) and "mtf_deg" not in st.extra  # 999.25 only: unknown
    assert st.tie_in.md == pytest.approx(304.8) and st.tie_in.north == pytest.approx(1.5 * 0.3048)
    assert st.extra["raw_bz"][1] == pytest.approx(44.0) and st.extra["valid_btotal_ut"][1] == pytest.approx(53.801)
    assert st.azimuth_reference == "grid north"
    assert st.meta["magDeclUsed"] == pytest.approx(-6.5, abs=1e-5)
    assert len(st.sorted_checked()) == 2


@pytest.mark.parametrize("text, message", [
    ("<trajectorys><trajectory><trajectoryStation><md uom='m'>1</md>\n</trajectory>", "line 2, column"),
    ("<trajectorys>\n<trajectory>\n<trajectoryStation uid='a'>\n<incl uom='dega'>1</incl></trajectoryStation>"
     "</trajectory></trajectorys>", "line 3: <trajectoryStation> has no <md>"),
    ("<trajectorys><trajectory><trajectoryStation>\n<md uom='m'>abc</md></trajectoryStation></trajectory></trajectorys>",
     "line 2: <md> value 'abc' is not a number"),
    ("<trajectorys><trajectory><trajectoryStation>\n<md uom='furlong'>1</md></trajectoryStation></trajectory></trajectorys>",
     "line 2: <md> unit 'furlong' not understood"),
    ("<wells><well/></wells>", "no <trajectory> element"),
])
def test_bad_witsml_errors(tmp_path, text, message):
    p = tmp_path / "bad.xml"
    p.write_text(text)
    with pytest.raises(StreamError) as exc:
        read_trajectory(p)
    assert message in str(exc.value) and str(p) in str(exc.value)


def test_las_round_trip(tmp_path):
    st = _stations()
    traj = minimum_curvature(st.md, st.inc, st.azi, TieIn(500.0, 480.0, 3.0, -2.0))
    p = tmp_path / "s.las"
    write_las_stations(traj, st, p, well="W-1")
    import lasio

    las = lasio.read(str(p))
    assert las.version["VERS"].value == 2.0 and las.curves[0].mnemonic == "DEPT"
    assert np.allclose(las["TVD"], traj.tvd, atol=1e-6) and np.allclose(las["DLS"], np.degrees(traj.dls), atol=1e-6)
    back = read_las_stations(p)
    assert np.allclose(back.md, st.md, atol=1e-6) and np.allclose(np.degrees(back.inc), np.degrees(st.inc), atol=1e-6)
    assert back.tie_in.tvd == pytest.approx(480.0, abs=1e-6) and back.tie_in.east == pytest.approx(-2.0, abs=1e-6)
    assert np.isnan(back.extra["gtf_deg"][2])


def _result_csv(path, n=600, fs=10.0):
    """A RESULT table: drilling with md increasing, two 20-s stops."""
    t = np.arange(n) / fs
    static = ((t >= 10) & (t < 30)) | ((t >= 40) & (t < 60))
    md = 1000.0 + np.concatenate([[0.0], np.cumsum(np.where(static[1:], 0.0, 0.02 / fs))])
    inc = np.where(t < 35, 10.0, 12.0)
    azi = np.where(t < 35, 359.0, 1.0)
    cols = {"time_s": t, "inc_deg": inc, "azi_deg": azi, "gtf_deg": np.full(n, 10.0), "mtf_deg": np.full(n, 20.0),
            "md_m": np.where(static, md, np.nan), "status": np.full(n, "ok", dtype=object)}
    write_table(cols, path, empty_where_nan=["md_m"])
    return md, static


def test_stations_at_stops_rule(tmp_path):
    p = tmp_path / "result.csv"
    md, static = _result_csv(p)
    st = read_stations(p, at_stops=True)
    assert len(st) == 2
    assert np.allclose(st.md, [1000.2, 1000.2 + 0.2], atol=1e-9)  # 10 s of drilling between stops
    assert np.allclose(np.degrees(st.inc), [10.0, 12.0])
    assert np.degrees(st.azi[0]) == pytest.approx(359.0) and np.degrees(st.azi[1]) == pytest.approx(1.0)
    assert "not changing" in st.meta["stop_rule"]
    with pytest.raises(StreamError, match="give --md-step M or --at-stops"):
        read_stations(p)


def test_survey_command_formats_and_tie_in(tmp_path):
    runner = CliRunner()
    p = tmp_path / "st.csv"
    write_table({"md_m": np.array([0.0, 100.0, 200.0, 300.0]), "inc_deg": np.array([0.0, 3.0, 6.0, 9.0]),
                 "azi_deg": np.array([0.0, 45.0, 45.0, 45.0])}, p)
    for ext in ("csv", "las", "xml"):
        out = tmp_path / f"o.{ext}"
        r = runner.invoke(cli, ["survey", str(p), "-o", str(out), "--tie-in", "0,10,1,2", "--section-azimuth-deg", "45"])
        assert r.exit_code == 0, r.output
        back = read_stations(out)
        assert len(back) == 4
        if ext != "csv":
            assert back.tie_in.tvd == pytest.approx(10.0) and back.tie_in.north == pytest.approx(1.0)
    from nearbit.streams.io import read_table

    cols = read_table(tmp_path / "o.csv")
    ref = minimum_curvature(np.array([0.0, 100, 200, 300]), np.radians([0.0, 3, 6, 9]), np.radians([0.0, 45, 45, 45]),
                            TieIn(0.0, 10.0, 1.0, 2.0), np.radians(45.0))
    assert np.allclose(cols["tvd_m"], ref.tvd) and np.allclose(cols["vsect_m"], ref.vertical_section)
    assert {"dls_deg_30m", "build_deg_30m", "turn_deg_30m", "north_m", "east_m"} <= set(cols)
    # resampling a stations file, and an added tie-in station at surface
    r = runner.invoke(cli, ["survey", str(p), "-o", str(tmp_path / "r.csv"), "--md-step", "30", "--quiet"])
    assert r.exit_code == 0 and len(read_table(tmp_path / "r.csv")["md_m"]) == 11
    r = runner.invoke(cli, ["survey", str(tmp_path / "o.xml"), "-o", str(tmp_path / "x.csv"), "--quiet"])
    assert r.exit_code == 0
    assert np.allclose(read_table(tmp_path / "x.csv")["tvd_m"], ref.tvd)


@pytest.mark.parametrize("content, args, message", [
    ("md_m,inc_deg\n0,1\n", [], "missing column azi_deg"),
    ("md_m,inc_deg,azi_deg\n0,1,2\n10,abc,3\n", [], "line 3, column 'inc_deg': non-numeric value 'abc'"),
    ("md_m,inc_deg,azi_deg\n0,1,2\n10,190,3\n", [], "line 3, column 'inc_deg': 190° is outside 0..180"),
    ("md_m,inc_deg,azi_deg\n0,1,2\n0,1,3\n", [], "station 2: md 0 m is not greater"),
    ("md_m,inc_deg,azi_deg\n0,1,2\n10,1,3\n", ["--tie-in", "5,0,0,0"], "tie-in MD 5 m is not the MD of a station"),
    ("md_m,inc_deg,azi_deg\n0,1,2\n10,1,3\n", ["--tie-in", "5,0"], "--tie-in takes 4 or 6 numbers"),
    ("md_m,inc_deg,azi_deg\n", [], "header only, no data rows"),
])
def test_survey_command_errors(tmp_path, content, args, message):
    p = tmp_path / "bad.csv"
    p.write_text(content)
    r = CliRunner().invoke(cli, ["survey", str(p), "-o", str(tmp_path / "o.csv")] + args)
    assert r.exit_code == 2
    line = r.output.strip().splitlines()[-1]
    assert line.startswith("nearbit: ") and message in line, r.output
    assert "Traceback" not in r.output
    assert not (tmp_path / "o.csv").exists()


def test_bad_las_error(tmp_path):
    p = tmp_path / "bad.las"
    p.write_text("~Version\n VERS. 2.0 : x\n~Curve\n TIME.s : t\n INC.deg : i\n~A\n1 2\n")
    r = CliRunner().invoke(cli, ["survey", str(p), "-o", str(tmp_path / "o.csv")])
    assert r.exit_code == 2 and "is not a depth" in r.output and str(p) in r.output


def test_field_command_json_and_errors():
    runner = CliRunner()
    r = runner.invoke(cli, ["field", "--lat", "39", "--lon", "117.5", "--date", "2021-06-01", "--json"])
    assert r.exit_code == 0
    d = json.loads(r.output)
    assert d["total_nt"] == pytest.approx(54124.9, abs=0.1) and d["dip_deg"] == pytest.approx(57.976, abs=1e-3)
    assert d["declination_deg"] == pytest.approx(-7.344, abs=1e-3) and d["total_ut"] == pytest.approx(54.1249, abs=1e-4)
    r = runner.invoke(cli, ["field", "--lat", "39", "--lon", "117.5", "--date", "2019-06-01", "--model", "wmm"])
    assert r.exit_code == 2 and r.output.startswith("nearbit: ") and "WMM" in r.output
    r = runner.invoke(cli, ["field", "--lat", "39", "--lon", "117.5", "--date", "2021-6-x"])
    assert r.exit_code == 2 and "not YYYY-MM-DD" in r.output


def test_qc_command_on_stations_and_stream(tmp_path):
    runner = CliRunner()
    p = tmp_path / "q.csv"
    write_table({"md_m": np.array([100.0, 200.0]), "gtotal_ms2": np.array([9.80665, 9.80665 + 0.05]),
                 "btotal_ut": np.array([53.74, 53.74]), "dip_deg": np.array([55.8, 55.8])}, p)
    r = runner.invoke(cli, ["qc", str(p), "--field-ut", "53.74", "--dip-deg", "55.8", "--json"])
    assert r.exit_code == 0, r.output
    d = json.loads(r.output)["stations"]
    assert d["n_failed"] == 1 and d["stations"][1]["qc"] == "fail" and "Gtotal +5.10 mg" in d["stations"][1]["reason"]
    r = runner.invoke(cli, ["qc", str(p), "--field-ut", "53.74", "--dip-deg", "55.8", "--gravity-tol-mg", "6", "--strict"])
    assert r.exit_code == 0 and "2 of 2 pass" in r.output
    r = runner.invoke(cli, ["qc", str(p), "--field-ut", "53.74", "--dip-deg", "55.8", "--strict"])
    assert r.exit_code == 1
    r = runner.invoke(cli, ["qc", str(p)])
    assert r.exit_code == 2 and "reference field is needed" in r.output
    r = runner.invoke(cli, ["qc", str(p), "--lat", "39", "--lon", "117"])
    assert r.exit_code == 2 and "--lat, --lon and --date" in r.output

"""Edges of the command-line contract and of the depth tracking found in review."""
import numpy as np
import pandas as pd

from nearbit.fusion.kf2 import DepthFilter
from nearbit.streams.io import G_STANDARD


def _one_line(p):
    lines = [l for l in p.stderr.splitlines() if l.strip()]
    assert p.returncode == 2 and len(lines) == 1 and "Traceback" not in p.stderr, p.stderr
    return lines[0]


def test_accel_unit_g_on_data_in_ms2_is_refused(cli, clean_stream, tmp_path):
    line = _one_line(cli("process", clean_stream[0], "-o", tmp_path / "r.csv", "--field-ut", "48.3",
                         "--dip-deg", "63.5", "--accel-unit", "g", "--method", "direct"))
    assert "m/s² already" in line and "drop --accel-unit g" in line
    assert not (tmp_path / "r.csv").exists()


def test_result_must_be_csv_or_parquet(cli, clean_stream, tmp_path):
    line = _one_line(cli("process", clean_stream[0], "-o", tmp_path / "r.json", "--field-ut", "48.3",
                         "--dip-deg", "63.5"))
    assert "r.json" in line and ".csv or .parquet" in line
    assert not (tmp_path / "r.json").exists()


def test_result_json_beside_the_result(cli, clean_stream, tmp_path):
    import json

    p = cli("process", clean_stream[0], "-o", tmp_path / "r.csv", "--field-ut", "48.3", "--dip-deg", "63.5",
            "--declination-deg", "2.5", "--method", "direct")
    assert p.returncode == 0, p.stderr
    meta = json.loads((tmp_path / "r.json").read_text())
    assert meta["method"] == "direct" and meta["rows"] == len(clean_stream[1])
    assert meta["reference"] == {"total_ut": 48.3, "dip_deg": 63.5, "declination_deg": 2.5, "gravity": G_STANDARD}
    assert sum(meta["status_counts"].values()) == len(clean_stream[1])


def test_settings_of_another_method_or_out_of_range_are_refused(cli, clean_stream, tmp_path):
    cases = [
        ("[paper.kf1]\nmag_noise_ut = 0.2\n", [], "does not apply to --method nearbit"),
        ("[nearbit.kf1]\ngate_sigma = 0\n", [], "gate_sigma: 0 must be > 0"),
        ("[nearbit.kf1]\nmag_noise_ut = -1.0\n", [], "must be a finite number >= 0"),
        ("[nearbit.magnetic]\nwindow_max = 4\n", [], "16 to 1,000,000 samples"),
        ("[nearbit.magnetic]\nwindow_max = 1000000000000\n", [], "16 to 1,000,000 samples"),
        ("[nearbit.rotation]\noffset_m = [1e9, 0.0]\n", [], "given with --accel-offset-m"),
        ("[paper.kf1]\nmag_noise_ut = 0.2\n", ["--method", "direct"], "takes no settings"),
    ]
    for i, (text, extra, expect) in enumerate(cases):
        cfg = tmp_path / f"c{i}.toml"
        cfg.write_text(text)
        line = _one_line(cli("process", clean_stream[0], "-o", tmp_path / "r.csv", "--field-ut", "48.3",
                             "--dip-deg", "63.5", "--config", cfg, *extra))
        assert str(cfg) in line and expect in line, line
    # the own table with a valid value is taken
    cfg = tmp_path / "ok.toml"
    cfg.write_text("[nearbit.kf1]\nmag_noise_ut = 0.2\n")
    p = cli("process", clean_stream[0], "-o", tmp_path / "r.csv", "--field-ut", "48.3", "--dip-deg", "63.5",
            "--config", cfg)
    assert p.returncode == 0, p.stderr


def test_survey_refuses_convergence_on_grid_azimuths(cli, tmp_path):
    st = tmp_path / "st.csv"
    pd.DataFrame({"md_m": [0.0, 30.0, 60.0], "inc_deg": [10.0, 12.0, 14.0], "azi_deg": [100.0, 101.0, 102.0]}).to_csv(st, index=False)
    p = cli("survey", st, "-o", tmp_path / "g.xml", "--convergence-deg", "1.5")
    assert p.returncode == 0, p.stderr
    line = _one_line(cli("survey", tmp_path / "g.xml", "-o", tmp_path / "g2.csv", "--convergence-deg", "1.5"))
    assert "already referenced to grid north" in line


def test_depth_between_stops_advances_at_the_last_stands_rate():
    """Known depth at survey stops only (a surface tally): between two stops the depth
    advances at the rate learnt from the two stops before, stands still at rest, and a stop
    does not wipe the rate."""
    fs = 10.0
    rop = 60.0 / 3600.0
    segs = [(0, 120, True), (120, 720, False), (720, 840, True), (840, 1440, False), (1440, 1560, True)]
    t = np.arange(0, 1560, 1 / fs)
    md_true = np.zeros_like(t)
    rest = np.zeros(t.size, bool)
    depth = 1000.0
    for a, b, at_rest in segs:
        rows = (t >= a) & (t < b)
        rest[rows] = at_rest
        if at_rest:
            md_true[rows] = depth
        else:
            md_true[rows] = depth + rop * (t[rows] - a)
            depth += rop * (b - a)
    md_known = np.where(rest, md_true, np.nan)
    f = DepthFilter()
    md, rate = f.batch(t, np.zeros(t.size), np.ones(t.size), md_known, rest)
    stand2 = (t >= 840) & (t < 1440)
    # the second stand is drilled at the first stand's rate: depth within 1 cm of the truth
    assert np.abs(md[stand2] - md_true[stand2]).max() < 0.01
    assert np.allclose(rate[stand2] * 3600.0, 60.0, atol=0.1)
    assert (rate[rest] == 0.0).all()
    # at the stops the known depth is the depth
    np.testing.assert_array_equal(md[rest], md_true[rest])

"""The paper pipeline as a whole (issue 3): accuracy against the direct method, per-sample
updates equal to the batch, chunked processing equal to one batch, bad input and degenerate
streams (API and CLI), and its settings (PaperSettings.from_dict, a TOML --config file).
"""
from __future__ import annotations

import copy

import numpy as np
import pytest

import nearbit
from nearbit.config import ConfigError
from nearbit.fusion.pipeline import PaperPipeline, PaperSettings
from nearbit.sim import scenario_from_dict, simulate
from nearbit.sim.simulate import truth_angles_deg
from nearbit.streams import SensorRanges, SensorStream, flag_reasons, stream_from_columns, write_stream
from nearbit.streams.results import read_result

G = 9.80665
OFFSET = (0.01, 0.0)

#: lab physics (E1, scenarios/lab.toml) over 60 s: two of its holds (35°/170° at 40 rpm with
#: 3 g, then a 10 s ramp to 50°/240° at 50 rpm with 2 g), its sensor errors and field
LAB_SHORT = {
    "name": "lab-short", "sample_rate_hz": 100.0, "seed": 11,
    "field": {"total_ut": 53.74, "dip_deg": 55.8, "declination_deg": 0.0, "latitude_deg": 39.0},
    "initial": {"inclination_deg": 35.0, "azimuth_deg": 170.0, "toolface_deg": 0.0},
    "sensors": {"accel": {"noise_ms2": 0.005, "bias_ms2": [0.002, -0.002, 0.003], "offset_m": list(OFFSET)},
                "mag": {"noise_ut": 0.05}, "gyro": {"noise_dps": 0.05, "bias_dps": [0.05, -0.05, 0.1]}},
    "segment": [
        {"label": "hold 3", "duration_s": 30, "inclination_deg": 35.0, "azimuth_deg": 170.0, "rpm": 40,
         "vibration_g": [3.0, 3.0, 3.0]},
        {"label": "hold 4", "duration_s": 30, "ramp_s": 10, "inclination_deg": 50.0, "azimuth_deg": 240.0,
         "rpm": 50, "vibration_g": [2.0, 2.0, 2.0]},
    ],
}

#: a short rotating run with some of everything: hard iron, accelerometer offset, 1 g
#: vibration, drilling ahead at 200 m/h, then a survey stop
SHORT = {
    "name": "short", "sample_rate_hz": 100.0, "seed": 3,
    "field": {"total_ut": 53.74, "dip_deg": 55.8, "declination_deg": 3.0},
    "initial": {"inclination_deg": 30.0, "azimuth_deg": 60.0, "toolface_deg": 0.0},
    "sensors": {"accel": {"noise_ms2": 0.005, "offset_m": list(OFFSET)},
                "mag": {"noise_ut": 0.05, "hard_iron_ut": [1.5, -1.0, 0.0]},
                "gyro": {"noise_dps": 0.05, "bias_dps": [0.05, -0.05, 0.1]}},
    "segment": [
        {"duration_s": 9.0, "inclination_deg": 32.0, "azimuth_deg": 62.0, "rpm": 40, "vibration_g": [1.0, 1.0, 1.0],
         "rop_m_per_h": 200.0},
        {"duration_s": 3.0, "static": True},
    ],
}


def sim(base, duration_s=None, **top):
    d = copy.deepcopy(base)
    d.update(top)
    return simulate(scenario_from_dict(d, "<test>"), duration_s)


def columns_of(stream: SensorStream) -> dict:
    c = {"time_s": stream.time}
    for i, a in enumerate("xyz"):
        c["acc_" + a] = stream.acc[:, i]
        c["mag_" + a] = stream.mag[:, i]
        c["gyr_" + a] = stream.gyr[:, i]
    if stream.md is not None:
        c["md_m"] = stream.md
    return c


def revalidate(stream: SensorStream, keep=None, ranges=SensorRanges()) -> SensorStream:
    """The stream (rows ``keep``) validated and flagged as a file would be."""
    cols = columns_of(stream)
    if keep is not None:
        cols = {k: v[keep] for k, v in cols.items()}
    out, _ = stream_from_columns(cols, reference=stream.reference, ranges=ranges)
    return out


def err_deg(a, b):
    return np.abs((np.asarray(a) - np.asarray(b) + 180.0) % 360.0 - 180.0)


def assert_rows_accounted(result, stream):
    """One row per input row, times kept, no angle without a reason: NaN ⇒ status ≠ 'ok'."""
    assert len(result) == len(stream)
    np.testing.assert_array_equal(result.time, stream.time)
    st = np.asarray(result.status, dtype=object)
    assert all(isinstance(x, str) and x for x in st)
    for name in ("inc", "azi", "gtf", "mtf"):
        v = getattr(result, name)
        silent = ~np.isfinite(v) & (st == "ok")
        assert not silent.any(), f"{name}: {silent.sum()} NaN rows with status 'ok', first at row {np.argmax(silent)}"
        assert not np.isinf(v).any()


# ============================================================================ accuracy
@pytest.fixture(scope="module")
def lab_short():
    stream, truth = sim(LAB_SHORT)
    return stream, truth, truth_angles_deg(truth)


@pytest.mark.parametrize("method", ["paper", "nearbit"])
def test_pipeline_beats_direct_fivefold_on_a_short_lab_stream(lab_short, method):
    # 60 s of lab physics (3 g then 2 g vibration, 40-50 rpm, 10 mm offset): the mean GTF
    # error of the fused estimate (over every row that has one; the first seconds are the
    # alignment) at most a fifth of the direct method's; likewise inclination and azimuth
    stream, truth, ta = lab_short
    direct = nearbit.process(stream, method="direct")
    fused = nearbit.process(stream, method=method, accel_offset_m=OFFSET)
    assert fused.method == method
    assert_rows_accounted(fused, stream)
    have = np.isfinite(fused.gtf)
    # warm-up: the first interference fit, then an alignment that under 3 g goes on until the
    # average pins the attitude to 3° (at most 10 s): about 6.5 s of the 60
    assert have.mean() > 0.85
    for name, key in (("gtf", "gtf_deg"), ("inc", "inc_deg"), ("azi", "azi_deg")):
        e_direct = np.nanmean(err_deg(getattr(direct, name), ta[key]))
        e_fused = np.nanmean(err_deg(getattr(fused, name), ta[key]))
        assert 5.0 * e_fused < e_direct, (name, e_fused, e_direct)


# ============================================================================ step == batch, chunks
def _short_stream(md_channel="none"):
    """SHORT with a NaN row, a saturated row and a 0.25 s gap, flagged as a file would be."""
    stream, truth = sim(SHORT, md_channel=md_channel)
    stream.acc[420] = np.nan
    stream.acc[640, 0] = 8.0 * G  # beyond the given range
    keep = np.ones(len(stream), bool)
    keep[700:725] = False
    out = revalidate(stream, keep, SensorRanges(accel=6.0 * G))
    reasons = set("+".join(flag_reasons(out.flags)).split("+"))
    assert {"nan_reading", "saturated", "time_gap"} <= reasons
    return out


def _settings(name):
    return PaperSettings() if name == "paper" else PaperSettings.nearbit()


def assert_results_equal(a_cols: dict, b_cols: dict, atol=0.0):
    assert a_cols.keys() == b_cols.keys()
    for k in a_cols:
        a, b = np.asarray(a_cols[k]), np.asarray(b_cols[k])
        if a.dtype == object or b.dtype == object:
            assert a.tolist() == b.tolist(), k
            continue
        a, b = a.astype(float), b.astype(float)
        np.testing.assert_array_equal(np.isnan(a), np.isnan(b), err_msg=k)
        np.testing.assert_allclose(a, b, rtol=0, atol=atol, equal_nan=True, err_msg=k)


@pytest.mark.parametrize("settings, md_channel", [("paper", "none"), ("nearbit", "all"), ("paper", "stops")])
def test_update_per_sample_equals_batch(settings, md_channel):
    # every column of every row, to 1e-12 (angles in degrees, md in m, 1σ, corrections)
    stream = _short_stream(md_channel)
    batch = PaperPipeline(stream.reference, OFFSET, _settings(settings)).batch(stream)
    pipe = PaperPipeline(stream.reference, OFFSET, _settings(settings))
    md = stream.md if stream.md is not None else np.full(len(stream), np.nan)
    rows = [pipe.update(stream.time[k], stream.acc[k], stream.mag[k], stream.gyr[k], md[k], stream.flags[k])
            for k in range(len(stream))]
    step = {k: np.array([r[k] for r in rows], dtype=object if k == "status" else float) for k in rows[0]}
    cols = batch.columns()
    step_md = step.pop("md_m")
    bmd = cols.pop("md_m")
    np.testing.assert_allclose(step_md, bmd, rtol=0, atol=1e-12, equal_nan=True)
    assert_results_equal({k: cols[k] for k in step}, step, atol=1e-12)
    assert (step["status"] == "ok").sum() > 0.5 * len(stream)  # the comparison is not of warm-up rows


def test_batch_then_update_continues():
    stream = _short_stream("stops")
    whole = PaperPipeline(stream.reference, OFFSET).batch(stream).columns()
    pipe = PaperPipeline(stream.reference, OFFSET)
    k = 437
    head = pipe.batch(stream.slice(0, k)).columns()
    rows = [pipe.update(stream.time[j], stream.acc[j], stream.mag[j], stream.gyr[j], stream.md[j], stream.flags[j])
            for j in range(k, len(stream))]
    for key in ("inc_deg", "gtf_deg", "md_m", "rop_m_per_h", "mag_offset_x_ut"):
        joined = np.concatenate([np.asarray(head[key], float), [r[key] for r in rows]])
        np.testing.assert_allclose(joined, np.asarray(whole[key], float), rtol=0, atol=1e-12, equal_nan=True)


@pytest.mark.parametrize("settings", ["paper", "nearbit"])
@pytest.mark.parametrize("cuts", [(1,), (437,), (700,), (300, 301, 900)])
def test_chunks_equal_one_batch(settings, cuts):
    # the same pipeline object over consecutive chunks (cut after row 1, mid-run, at the row
    # after the gap, and three cuts including a one-row chunk) gives exactly the one batch
    stream = _short_stream("stops")
    whole = PaperPipeline(stream.reference, OFFSET, _settings(settings)).batch(stream).columns()
    pipe = PaperPipeline(stream.reference, OFFSET, _settings(settings))
    edges = (0, *cuts, len(stream))
    parts = [pipe.batch(stream.slice(a, b)).columns() for a, b in zip(edges[:-1], edges[1:])]
    joined = {}
    for k in whole:
        vals = [np.asarray(p[k] if p[k] is not None else np.full(len(p["time_s"]), np.nan)) for p in parts]
        joined[k] = np.concatenate(vals)
    assert_results_equal(whole, joined)


# ============================================================================ bad input: API
BAD = {
    "name": "bad", "sample_rate_hz": 100.0, "seed": 3,
    "field": {"total_ut": 53.74, "dip_deg": 55.8, "declination_deg": 0.0},
    "initial": {"inclination_deg": 30.0, "azimuth_deg": 60.0, "toolface_deg": 0.0},
    "sensors": {"accel": {"noise_ms2": 0.005, "offset_m": list(OFFSET)}, "mag": {"noise_ut": 0.05},
                "gyro": {"noise_dps": 0.05}},
    "segment": [{"duration_s": 20.0, "rpm": 40.0, "vibration_g": [1.0, 1.0, 1.0]}],
}


def bad(**seg):
    d = copy.deepcopy(BAD)
    d["segment"][0].update(seg)
    return d


METHODS = ("direct", "paper", "nearbit", "nearbit-offline")


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("vibration_g", [0.0, 1.0])
def test_no_rotation_at_all(method, vibration_g):
    # never rotating: M8 has no revolution to fit, KF1 trusts the (uncorrected) fluxgates;
    # every row kept, angles after the alignment; quiet: GTF within 0.2° of the truth
    stream, truth = sim(bad(rpm=0.0, vibration_g=[vibration_g] * 3))
    res = nearbit.process(stream, method=method, accel_offset_m=OFFSET)
    assert_rows_accounted(res, stream)
    rows = stream.time > 3.0
    if method == "direct":
        # a vibrating sample may point near vertical: its GTF is reported undefined
        rows &= np.array(["near_vertical" not in s for s in res.status])
    assert np.isfinite(res.gtf[rows]).all()
    if method != "direct":
        assert not res.extra["mag_corrected"].any()
        if vibration_g == 0.0:
            assert np.nanmax(err_deg(res.gtf, np.degrees(truth.gtf))) < 0.2


@pytest.mark.parametrize("method", METHODS)
def test_dead_magnetometer_axis(method):
    stream, _ = sim(bad())
    stream.mag[:, 0] = 0.0
    res = nearbit.process(stream, method=method, accel_offset_m=OFFSET)
    assert_rows_accounted(res, stream)


@pytest.mark.parametrize("method", ["paper", "nearbit", "nearbit-offline"])
def test_dead_magnetometer_axis_is_reported(method):
    stream, _ = sim(bad(duration_s=30.0))
    stream.mag[:, 0] = 0.0
    res = nearbit.process(stream, method=method, accel_offset_m=OFFSET)
    late = stream.time > 25.0
    assert all("dead" in s for s in res.status[late])


@pytest.mark.parametrize("method", METHODS)
def test_saturated_accelerometers(method):
    # accelerometers clipping at ±1.5 g under 1 g vibration (half the rows): flagged rows
    # say 'saturated'; the others have angles once the filters run
    stream, _ = sim(dict(BAD, sensors={**BAD["sensors"], "accel": {**BAD["sensors"]["accel"], "range_g": 1.5}}))
    flagged = revalidate(stream, ranges=SensorRanges(accel=1.5 * G))
    sat = (flagged.flags & 2) != 0
    assert 0.05 < sat.mean() < 0.8
    res = nearbit.process(flagged, method=method, accel_offset_m=OFFSET)
    assert_rows_accounted(res, flagged)
    assert all("saturated" in s for s in res.status[sat])
    assert np.isfinite(res.gtf[~sat & (stream.time > 8.0)]).mean() > 0.9


@pytest.mark.parametrize("method, flagged", [
    ("direct", True), ("paper", True), ("nearbit", True), ("nearbit-offline", True), ("paper", False),
    ("nearbit", False), ("direct", False), ("nearbit-offline", False),
])
def test_nan_rows(method, flagged):
    # NaN and inf readings: via a validated stream (flags set) and via a SensorStream built
    # directly (no flags): rows kept, NaN angles carry a reason
    stream, _ = sim(bad())
    stream.acc[300:310] = np.nan
    stream.mag[1000] = np.nan
    stream.gyr[1400, 2] = np.inf
    stream.acc[1600, 1] = -np.inf
    if flagged:
        stream = revalidate(stream)
    res = nearbit.process(stream, method=method, accel_offset_m=OFFSET)
    assert_rows_accounted(res, stream)
    if flagged:
        for i in (300, 1000, 1400, 1600):
            assert "nan_reading" in res.status[i]
    if method != "direct":
        # the filter carries on: rows after the last bad one have angles
        assert np.isfinite(res.gtf[1700:]).all()


@pytest.mark.parametrize("method", ["paper", "nearbit"])
def test_time_gap(method):
    # 2.5 s of rows dropped after the filter is running: the first row after the gap says
    # 'time_gap'; from 2 s after it the GTF error is within 1.5× (+0.5°) that of the same
    # rows processed without the gap
    stream, truth = sim(bad())
    ta = truth_angles_deg(truth)
    keep = np.ones(len(stream), bool)
    keep[1200:1450] = False
    gapped = revalidate(stream, keep)
    res = nearbit.process(gapped, method=method, accel_offset_m=OFFSET)
    assert_rows_accounted(res, gapped)
    first_after = int(np.flatnonzero(gapped.time >= 14.5)[0])
    assert "time_gap" in res.status[first_after]
    assert sum("time_gap" in s for s in res.status) == 1
    full = nearbit.process(stream, method=method, accel_offset_m=OFFSET)
    late = gapped.time > 16.5
    e_gap = np.nanmean(err_deg(res.gtf[late], ta["gtf_deg"][keep][late]))
    e_full = np.nanmean(err_deg(full.gtf[stream.time > 16.5], ta["gtf_deg"][stream.time > 16.5]))
    assert np.isfinite(res.gtf[late]).all()
    assert e_gap < 1.5 * e_full + 0.5, (e_gap, e_full)


def test_api_without_a_reference_is_a_clear_error():
    stream, _ = sim(bad(duration_s=1.0))
    stream.reference = None
    with pytest.raises(ValueError, match="reference"):
        nearbit.process(stream, method="paper")
    stream2, _ = sim(bad(duration_s=1.0))
    with pytest.raises(ValueError, match="unknown method"):
        nearbit.process(stream2, method="kalman")


# ============================================================================ bad input: CLI
def _process_cli(cli, path, out, *extra, method="paper"):
    return cli("process", path, "-o", out, "--field-ut", 53.74, "--dip-deg", 55.8, "--method", method,
               "--accel-offset-m", "0.01,0", *extra)


def _warnings(stderr: str):
    lines = [ln for ln in stderr.splitlines() if ln.strip()]
    assert all(ln.startswith("nearbit: warning: ") for ln in lines), stderr  # no traceback, nothing else
    return lines


@pytest.mark.parametrize("method", ["paper", "nearbit"])
def test_cli_bad_samples_one_warning_line(cli, tmp_path, method):
    # one file with NaN rows, saturated rows and a gap: exit 0, exactly one warning line that
    # counts every kind, every row in RESULT.csv with a status naming its flag
    stream, _ = sim(bad(duration_s=12.0))
    stream.acc[300:305] = np.nan
    stream.acc[500:503, 0] = 7.0 * G  # beyond the ±6 g range given below
    keep = np.ones(len(stream), bool)
    keep[800:900] = False
    src = revalidate(stream, keep)
    path = tmp_path / "sensors.csv"
    write_stream(src, path)
    out = tmp_path / "result.csv"
    r = _process_cli(cli, path, out, "--accel-range-g", 6.0, method=method)
    assert r.returncode == 0, r.stderr
    lines = _warnings(r.stderr)
    assert len(lines) == 1, lines
    assert "5 row(s) with NaN" in lines[0] and "3 row(s) with saturated" in lines[0]
    assert "1 time gap(s)" in lines[0]
    res = read_result(out)
    assert_rows_accounted(res, src)
    st = list(res.status)
    assert all("nan_reading" in st[i] for i in range(300, 305))
    assert all("saturated" in st[i] for i in range(500, 503))
    assert "time_gap" in st[800]


@pytest.mark.parametrize("case", ["no_rotation", "dead_axis"])
def test_cli_degenerate_streams(cli, tmp_path, case):
    # degenerate but readable: exit 0, no warning (no bad samples), every row accounted for
    stream, _ = sim(bad(duration_s=8.0, rpm=0.0) if case == "no_rotation" else bad(duration_s=8.0))
    if case == "dead_axis":
        stream.mag[:, 1] = 0.0
    path = tmp_path / "sensors.csv"
    write_stream(stream, path)
    out = tmp_path / "result.csv"
    r = _process_cli(cli, path, out)
    assert r.returncode == 0, r.stderr
    assert _warnings(r.stderr) == []
    res = read_result(out)
    assert_rows_accounted(res, stream)
    if case == "no_rotation":
        assert np.isfinite(res.gtf[stream.time > 3.0]).all()


# ============================================================================ settings
def test_from_dict_rejects_unknown_keys_naming_them():
    with pytest.raises(ConfigError, match="'magnetc'"):
        PaperSettings.from_dict({"magnetc": {"method": "minmax"}})
    with pytest.raises(ConfigError, match=r"\[paper\]\.magnetic: unknown setting 'methd'.*known: .*method"):
        PaperSettings.from_dict({"magnetic": {"methd": "minmax"}})
    with pytest.raises(ConfigError, match=r"\[nearbit\]\.kf1: unknown setting 'align'"):
        PaperSettings.from_dict({"kf1": {"align": 3.0}}, "[nearbit]", PaperSettings.nearbit())
    with pytest.raises(ConfigError, match="'magnetic'"):
        PaperSettings.from_dict({"magnetic": 3})  # a sub-table given as a value


def test_from_dict_sets_known_keys_and_keeps_the_rest():
    s = PaperSettings.from_dict({"magnetic": {"method": "minmax", "revs_per_fit": 2.0},
                                 "rotation": {"rate_tracker_tc_s": 0.1}, "kf1": {"align_s": 3.0}, "rest_rpm": 4})
    assert s.magnetic.method == "minmax" and s.magnetic.revs_per_fit == 2.0
    assert s.rotation.rate_tracker_tc_s == 0.1 and s.kf1.align_s == 3.0 and s.rest_rpm == 4.0
    d = PaperSettings()
    assert s.kf2 == d.kf2 and s.kf3 == d.kf3 and s.toolface == d.toolface and s.magnetic.radius == d.magnetic.radius
    nb = PaperSettings.from_dict({"kf1": {"align_s": 3.0}}, "[nearbit]", PaperSettings.nearbit())
    n = PaperSettings.nearbit()
    expected = n.replace(kf1=n.kf1.replace(align_s=3.0))
    assert nb == expected and nb != PaperSettings()
    assert PaperSettings.from_dict(None) == PaperSettings()


@pytest.mark.parametrize("table", [{"magnetic": {"method": "bogus"}}, {"kf1": {"align_s": "abc"}}])
def test_from_dict_rejects_bad_values(table):
    stream, _ = sim(bad(duration_s=3.0))
    with pytest.raises(ConfigError):
        nearbit.process(stream, method="paper", config={"paper": table})


@pytest.fixture(scope="module")
def interference_csv(tmp_path_factory):
    """A rotating run with strong x/y hard iron, written as CSV."""
    d = copy.deepcopy(BAD)
    d["sensors"]["mag"] = {"noise_ut": 0.2, "hard_iron_ut": [6.0, -4.0, 0.0]}
    stream, _ = simulate(scenario_from_dict(d, "<test>"), 10.0)
    path = tmp_path_factory.mktemp("interf") / "sensors.csv"
    write_stream(stream, path)
    return path, stream


@pytest.mark.parametrize("method", ["paper", "nearbit"])
def test_toml_config_changes_behaviour(cli, tmp_path, interference_csv, method):
    # [paper] (or [nearbit]) magnetic.method = 'minmax' in a --config file: the CLI's result
    # equals the API's with the same table and differs from the default (lsq) one in the
    # interference correction it reports and in the angles
    path, stream = interference_csv
    cfg = tmp_path / "settings.toml"
    cfg.write_text(f"[{method}]\nmagnetic.method = \"minmax\"\n")
    out_cfg, out_def = tmp_path / "minmax.csv", tmp_path / "default.csv"
    r1 = _process_cli(cli, path, out_cfg, "--config", cfg, method=method)
    r2 = _process_cli(cli, path, out_def, method=method)
    assert r1.returncode == 0 and r2.returncode == 0, (r1.stderr, r2.stderr)
    a, b = read_result(out_cfg), read_result(out_def)
    ox_a, ox_b = a.extra["mag_offset_x_ut"], b.extra["mag_offset_x_ut"]
    assert (a.extra["mag_corrected"] == 1).any() and (b.extra["mag_corrected"] == 1).any()
    assert np.nanmax(np.abs(ox_a - ox_b)) > 1e-3
    assert np.nanmax(err_deg(a.gtf, b.gtf)) > 1e-3
    # the CLI's reference (--field-ut/--dip-deg): the dip's σ is the method's default
    import dataclasses

    ref = dataclasses.replace(stream.reference, dip_sigma_deg=None)
    api = nearbit.process(stream, method=method, accel_offset_m=OFFSET, reference=ref,
                          config={method: {"magnetic": {"method": "minmax"}}})
    np.testing.assert_allclose(api.extra["mag_offset_x_ut"], ox_a, atol=1e-6)
    np.testing.assert_allclose(api.gtf, a.gtf, atol=1e-6, equal_nan=True)


def test_cli_config_unknown_key_is_one_line(cli, tmp_path, interference_csv):
    path, _ = interference_csv
    cfg = tmp_path / "bad.toml"
    cfg.write_text("[paper]\nkf3.station_spacing = 2.0\n")
    r = _process_cli(cli, path, tmp_path / "out.csv", "--config", cfg)
    assert r.returncode != 0
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "station_spacing" in lines[0] and "Traceback" not in r.stderr
    assert not (tmp_path / "out.csv").exists()

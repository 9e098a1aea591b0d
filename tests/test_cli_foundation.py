"""The foundation end to end through the CLI: simulate → process --method direct → evaluate,
on every shipped scenario (shortened with --duration-s, except interference, run whole)."""
from __future__ import annotations

import json
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

from nearbit.sim import load_scenario, shipped_scenarios
from nearbit.streams.io import read_table

SENSOR_COLUMNS = ["time_s", "acc_x", "acc_y", "acc_z", "mag_x", "mag_y", "mag_z", "gyr_x", "gyr_y", "gyr_z"]
#: seconds simulated per scenario (None: the whole run)
DURATIONS = {"lab": 30.0, "interference": None, "field": 60.0, "field-full": 20.0, "disturbance": 60.0}


def pipeline(cli, name, root):
    out = root / name
    args = ["simulate", name, "--out", out]
    if DURATIONS[name] is not None:
        args += ["--duration-s", DURATIONS[name]]
    steps = {"simulate": cli(*args)}
    if steps["simulate"].returncode:
        return out, steps
    run = json.loads((out / "run.json").read_text())
    ref = run["reference"]
    steps["process"] = cli("process", out / "sensors.csv", "-o", out / "RESULT.csv", "--method", "direct",
                           "--field-ut", ref["total_ut"], "--dip-deg", ref["dip_deg"],
                           "--declination-deg", ref["declination_deg"],
                           "--accel-offset-m", ",".join(str(x) for x in run["accel_offset_m"]))
    steps["evaluate"] = cli("evaluate", out / "RESULT.csv", out / "truth.csv", "--json")
    return out, steps


@pytest.fixture(scope="module")
def runs(cli, tmp_path_factory):
    root = tmp_path_factory.mktemp("e2e")
    with ThreadPoolExecutor(max_workers=4) as pool:
        futures = {n: pool.submit(pipeline, cli, n, root) for n in DURATIONS}
        return {n: f.result() for n, f in futures.items()}


def test_every_shipped_scenario_is_covered():
    assert set(shipped_scenarios()) == set(DURATIONS)


@pytest.mark.parametrize("name", sorted(DURATIONS))
def test_end_to_end(runs, name):
    out, steps = runs[name]
    for step, p in steps.items():
        assert p.returncode == 0, (step, p.stderr)
        assert "Traceback" not in p.stderr
    assert set(steps) == {"simulate", "process", "evaluate"}
    sc = load_scenario(name)
    n = int(round((DURATIONS[name] or sc.duration_s) * sc.sample_rate_hz))
    sensors = read_table(out / "sensors.csv")
    truth = read_table(out / "truth.csv")
    result = read_table(out / "RESULT.csv")
    assert list(sensors)[:10] == SENSOR_COLUMNS
    assert {"time_s", "inc_deg", "azi_deg", "gtf_deg", "mtf_deg", "md_m"} <= set(truth)
    assert list(result)[:7] == ["time_s", "inc_deg", "azi_deg", "gtf_deg", "mtf_deg", "md_m", "status"]
    assert len(sensors["time_s"]) == len(truth["time_s"]) == len(result["time_s"]) == n
    assert np.array_equal(result["time_s"], sensors["time_s"])
    assert np.array_equal(truth["time_s"], sensors["time_s"])
    assert np.all(np.diff(sensors["time_s"]) > 0)
    run = json.loads((out / "run.json").read_text())
    assert run["samples"] == n and run["seed"] == sc.seed and run["reference"]["dip_deg"] == sc.dip_deg
    # angles in range; no bad samples were simulated, so a row is 'ok' unless a sample's
    # geometry leaves an angle undefined (a vibrating sample near vertical or along the field),
    # and exactly those rows have that angle empty
    assert (result["inc_deg"] >= 0).all() and (result["inc_deg"] <= 180).all()
    for c in ("azi_deg", "gtf_deg", "mtf_deg"):
        v = result[c][np.isfinite(result[c])]
        assert (v >= 0).all() and (v < 360).all()
    status = result["status"].astype(str)
    # the direct method on a rotating, vibrating tool: no row is a static survey, and says so
    reasons = set("+".join(status).split("+"))
    assert reasons <= {"ok", "near_vertical", "along_field", "not_at_rest", "qc_fail"}
    moving = truth["rpm"] > 0.5 if "rpm" in truth else np.ones(n, bool)
    assert all("not_at_rest" in s for s in status[moving])
    np.testing.assert_array_equal(~np.isfinite(result["gtf_deg"]), np.char.find(status, "near_vertical") >= 0)
    np.testing.assert_array_equal(~np.isfinite(result["mtf_deg"]), np.char.find(status, "along_field") >= 0)
    stats = json.loads(steps["evaluate"].stdout)
    for a in ("inc", "azi", "gtf", "mtf"):
        assert stats[a]["n_scored"] + stats[a]["n_missing"] <= n
    assert stats["inc"]["n_scored"] == n and stats["mtf"]["n_scored"] + stats["mtf"]["n_missing"] == n
    if sc.md_channel == "stops":  # depth known at the connections only
        assert np.isnan(sensors["md_m"]).any()


def test_interference_whole_run(runs):
    """Inclination 0.5°: azimuth and gravity toolface are not scored (null, strict JSON); the
    fluxgate interference is what the direct MTF gets wrong, by degrees, at rest."""
    out, steps = runs["interference"]
    stats = json.loads(steps["evaluate"].stdout)
    assert stats["azi"]["n_scored"] == 0 and stats["azi"]["max"] is None
    assert stats["gtf"]["n_scored"] == 0
    res = read_table(out / "RESULT.csv")
    tru = read_table(out / "truth.csv")
    rest = (tru["time_s"] >= 70.0) & (tru["time_s"] <= 80.0)
    err = (res["mtf_deg"] - tru["mtf_deg"] + 180.0) % 360.0 - 180.0
    assert np.abs(tru["mtf_deg"][tru["time_s"] == 75.0] - 30.0).max() < 1e-9
    assert 3.0 < np.abs(np.median(err[rest])) < 15.0
    # at rest (no vibration, 0.5 mg noise) the direct inclination is good to a few 0.01°,
    # while the rotating, vibrating part (1 g) spoils it by tens of degrees on average
    assert np.abs(res["inc_deg"] - tru["inc_deg"])[rest].max() < 0.2
    assert stats["inc"]["mean"] > 5.0


def test_lab_direct_suffers_from_vibration(runs):
    """The seed's point: with 1-3 g vibration the direct inclination is off by degrees."""
    stats = json.loads(runs["lab"][1]["evaluate"].stdout)
    assert stats["inc"]["mean"] > 2.0 and stats["gtf"]["max"] > 40.0


def test_simulate_parquet_and_process_it(cli, tmp_path):
    p = cli("simulate", "lab", "--out", tmp_path, "--duration-s", "1", "--format", "parquet")
    assert p.returncode == 0, p.stderr
    p = cli("process", tmp_path / "sensors.parquet", "-o", tmp_path / "R.parquet", "--method", "direct",
            "--field-ut", "53.74", "--dip-deg", "55.8")
    assert p.returncode == 0, p.stderr
    res = read_table(tmp_path / "R.parquet")
    from nearbit.sim import load_scenario

    # one second of the lab scenario: as many rows as its sample rate
    assert len(res["time_s"]) == round(load_scenario("lab").sample_rate_hz)


def test_usage_errors_are_one_line(cli, tmp_path, clean_stream):
    cases = [
        (["simulate", "no-such-scenario", "--out", tmp_path / "x"], "no such scenario"),
        (["process", tmp_path / "missing.csv", "-o", tmp_path / "R.csv", "--field-ut", "50", "--dip-deg", "60",
          "--method", "direct"], "no such file"),
        (["evaluate", tmp_path / "missing.csv", tmp_path / "t.csv"], "no such file"),
    ]
    for args, text in cases:
        p = cli(*args)
        assert p.returncode == 2, args
        assert len(p.stderr.splitlines()) == 1 and text in p.stderr and "Traceback" not in p.stderr
    assert not (tmp_path / "R.csv").exists()


def test_simulate_into_a_folder_named_like_the_scenario(cli, tmp_path):
    """`nearbit simulate lab --out lab`, twice: the second run must still find the shipped
    scenario, not try to read the folder ./lab as a scenario file."""
    for _ in range(2):
        p = cli("simulate", "lab", "--out", "lab", "--duration-s", "0.5", cwd=tmp_path)
        assert p.returncode == 0, p.stderr
    from nearbit.sim import load_scenario

    # header plus half a second of the lab scenario's samples
    assert len((tmp_path / "lab" / "sensors.csv").read_text().splitlines()) == 1 + round(0.5 * load_scenario("lab").sample_rate_hz)
    p = cli("simulate", "lab/", "--out", "x", cwd=tmp_path)
    assert p.returncode == 2 and p.stderr.strip() == "nearbit: lab/: is a directory, not a scenario file"


def test_unwritable_result_is_one_line(cli, tmp_path, clean_stream):
    blocker = tmp_path / "file"
    blocker.write_text("")
    out = blocker / "R.csv"  # a folder that cannot be made: a file is in the way
    p = cli("process", clean_stream[0], "-o", out, "--field-ut", "48.3", "--dip-deg", "63.5", "--method", "direct")
    assert p.returncode == 2 and "Traceback" not in p.stderr
    assert len(p.stderr.splitlines()) == 1 and f"{out}: cannot write" in p.stderr


def test_simulate_refuses_a_non_positive_duration(cli, tmp_path):
    for d in ("0", "-3"):
        p = cli("simulate", "lab", "--out", tmp_path / d, "--duration-s", d)
        assert p.returncode == 2 and "Traceback" not in p.stderr
        assert p.stderr.strip() == f"nearbit: --duration-s {d}: must be a finite number in (0, inf)"
        assert not (tmp_path / d / "sensors.csv").exists()

"""`nearbit batch`: many runs on Dask (a real LocalCluster of two worker processes, and a
scheduler of its own process reached by address), against `nearbit process`."""
from __future__ import annotations

import csv
import json
import os
import shutil
import subprocess
import sys
import time

import pytest

from conftest import run_cli

pytest.importorskip("dask.distributed")


@pytest.fixture(scope="module")
def fleet_files(tmp_path_factory):
    """Two short shipped-scenario runs (lab 8 s, interference 8 s), a file that is not a
    stream, and a manifest naming them (one row with its own reference and offset)."""
    d = tmp_path_factory.mktemp("fleet")
    refs = {}
    for sc in ("lab", "interference"):
        r = run_cli("simulate", sc, "--out", d / sc, "--duration-s", "8")
        assert r.returncode == 0, r.stderr
        shutil.copy(d / sc / "sensors.csv", d / f"{sc}.csv")
        refs[sc] = json.loads((d / sc / "run.json").read_text())
    (d / "broken.csv").write_text("time_s;acc_x\n1;2\n")
    lab, itf = refs["lab"]["reference"], refs["interference"]["reference"]
    with open(d / "manifest.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["file", "field_ut", "dip_deg", "declination_deg", "accel_offset_m", "method"])
        w.writerow(["lab.csv", lab["total_ut"], lab["dip_deg"], lab["declination_deg"], "0.01,0", "nearbit"])
        w.writerow(["interference.csv", "", "", "", "", "nearbit-offline"])
        w.writerow(["broken.csv", "", "", "", "", ""])
    defaults = ["--field-ut", itf["total_ut"], "--dip-deg", itf["dip_deg"], "--declination-deg",
                itf["declination_deg"]]
    return d, [str(x) for x in defaults]


def _process_reference(d, out, name, args):
    r = run_cli("process", name, "-o", out / "RESULT.csv", *args, cwd=d)  # the path as the batch saw it
    assert r.returncode == 0, r.stderr
    return (out / "RESULT.csv").read_bytes(), json.loads((out / "RESULT.json").read_text())


def _summary(path):
    with open(path, newline="") as fh:
        return {r["name"]: r for r in csv.DictReader(fh)}


def _batch(d, *args, env=None, timeout=300):
    return subprocess.run([sys.executable, "-m", "nearbit.cli.main", "batch", *map(str, args)], cwd=d,
                          capture_output=True, text=True, timeout=timeout, env={**os.environ, **(env or {})})


def test_local_cluster_results_equal_process_and_a_rerun_skips(fleet_files, tmp_path):
    d, defaults = fleet_files
    out = tmp_path / "out"
    r = _batch(d, "--manifest", "manifest.csv", "--out", out, "--workers", 2, "--no-progress", *defaults)
    assert r.returncode == 2, r.stderr  # one file of three is broken
    s = _summary(out / "fleet_summary.csv")
    assert s["lab"]["state"] == "done" and s["interference"]["state"] == "done"
    assert s["broken"]["state"] == "failed" and "semicolon-separated" in s["broken"]["error"]
    assert "nearbit: broken:" in r.stderr and "semicolon-separated" in r.stderr
    assert not (out / "broken").exists()
    lab = json.loads((d / "lab" / "run.json").read_text())["reference"]
    want_lab = _process_reference(d, tmp_path / "p_lab", "lab.csv",
                                  ["--field-ut", lab["total_ut"], "--dip-deg", lab["dip_deg"], "--declination-deg",
                                   lab["declination_deg"], "--accel-offset-m", "0.01,0"])
    want_itf = _process_reference(d, tmp_path / "p_itf", "interference.csv",
                                  defaults + ["--method", "nearbit-offline"])
    for name, (csv_bytes, meta) in (("lab", want_lab), ("interference", want_itf)):
        assert (out / name / "RESULT.csv").read_bytes() == csv_bytes
        got = json.loads((out / name / "RESULT.json").read_text())
        assert got == meta
        assert int(s[name]["rows"]) == meta["rows"]
        assert s[name]["status_counts"] == ";".join(f"{k}:{v}" for k, v in sorted(meta["status_counts"].items()))
        assert float(s[name]["seconds"]) > 0 and int(s[name]["qc_windows"]) >= 1
    assert "lab" in r.stdout and "QC pass %" in r.stdout
    # rerun: the complete results are skipped, their QC carried from the last summary
    stamp = (out / "lab" / "RESULT.csv").stat().st_mtime_ns
    r2 = _batch(d, "--manifest", "manifest.csv", "--out", out, "--workers", 2, "--no-progress", *defaults)
    s2 = _summary(out / "fleet_summary.csv")
    assert s2["lab"]["state"] == "skipped" and s2["interference"]["state"] == "skipped"
    assert s2["lab"]["qc_pass_pct"] == s["lab"]["qc_pass_pct"]
    assert (out / "lab" / "RESULT.csv").stat().st_mtime_ns == stamp
    assert "2 skipped" in r2.stdout
    # another setting is another result: run again
    r3 = _batch(d, "interference.csv", "--out", out, "--workers", 1, "--no-progress", "--method", "nearbit-offline",
                *defaults, "--accel-offset-m", "0.005,0")
    assert r3.returncode == 0, r3.stderr
    assert _summary(out / "fleet_summary.csv")["interference"]["state"] == "done"


def test_a_worker_killed_mid_run_is_retried_without_a_partial_result(fleet_files, tmp_path):
    """The first worker to start a run dies after its first block (the tests' fault hook):
    Dask gives the run to another worker, the result is complete and equals process's, and no
    hidden temporary is left."""
    from nearbit.fleet import FAULT_ENV

    d, defaults = fleet_files
    out = tmp_path / "out"
    marker = tmp_path / "died"
    r = _batch(d, "interference.csv", "--out", out, "--workers", 2, "--no-progress", *defaults,
               env={FAULT_ENV: str(marker)})
    assert r.returncode == 0, r.stderr
    assert marker.exists()  # a worker did die
    want, meta = _process_reference(d, tmp_path / "p", "interference.csv", defaults)
    assert (out / "interference" / "RESULT.csv").read_bytes() == want
    assert json.loads((out / "interference" / "RESULT.json").read_text()) == meta
    assert not list(out.rglob("*.partial"))
    assert _summary(out / "fleet_summary.csv")["interference"]["state"] == "done"


def test_a_scheduler_of_its_own_process_by_address(fleet_files, tmp_path):
    d, defaults = fleet_files
    sched_file = tmp_path / "scheduler.json"
    dask_cli = [sys.executable, "-m", "distributed.cli.dask_scheduler"]
    sched = subprocess.Popen([*dask_cli, "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                              "--scheduler-file", str(sched_file)], stdout=subprocess.DEVNULL,
                             stderr=subprocess.DEVNULL)
    worker = None
    try:
        deadline = time.time() + 60
        while time.time() < deadline and not sched_file.exists():
            time.sleep(0.1)
        time.sleep(0.5)
        address = json.loads(sched_file.read_text())["address"]
        worker = subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker", address, "--nworkers", "1",
                                   "--nthreads", "1", "--no-dashboard"], stdout=subprocess.DEVNULL,
                                  stderr=subprocess.DEVNULL)
        out = tmp_path / "out"
        r = _batch(d, "lab.csv", "interference.csv", "--out", out, "--scheduler", address, "--no-progress",
                   *defaults)
        assert r.returncode == 0, r.stderr
        s = _summary(out / "fleet_summary.csv")
        assert s["lab"]["state"] == "done" and s["interference"]["state"] == "done"
        want, _ = _process_reference(d, tmp_path / "p", "lab.csv", defaults)
        assert (out / "lab" / "RESULT.csv").read_bytes() == want
    finally:
        for p in (worker, sched):
            if p is not None:
                p.terminate()
                p.wait(timeout=30)


def test_bad_manifests_and_options_are_one_line_exit_2(fleet_files, tmp_path):
    d, defaults = fleet_files
    (tmp_path / "m1.csv").write_text("path,method\nx.csv,nearbit\n")
    (tmp_path / "m2.csv").write_text("file,colour\nx.csv,red\n")
    (tmp_path / "m3.csv").write_text("file,method\n,nearbit\n")
    for m, what in (("m1.csv", "no column 'file'"), ("m2.csv", "unknown column(s) colour"),
                    ("m3.csv", "line 2, column 'file': empty"), ("nope.csv", "no such file")):
        r = _batch(tmp_path, "--manifest", m, "--out", tmp_path / "o", *defaults)
        assert r.returncode == 2 and what in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
    r = _batch(tmp_path, "--out", tmp_path / "o", *defaults)
    assert r.returncode == 2 and "give INPUT files" in r.stderr
    r = _batch(d, "lab.csv", "--out", tmp_path / "o", "--workers", 0, *defaults)
    assert r.returncode == 2 and "--workers" in r.stderr
    # a row whose reference cannot be made fails alone
    (tmp_path / "m4.csv").write_text(f"file,field_ut\n{d / 'lab.csv'},500\n")
    r = _batch(tmp_path, "--manifest", "m4.csv", "--out", tmp_path / "o4", "--workers", 1, "--no-progress", *defaults)
    assert r.returncode == 2 and "m4.csv: line 2" in r.stderr and "give both --field-ut and --dip-deg" in r.stderr

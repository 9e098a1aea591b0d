"""Fleets of runs: ``nearbit batch`` runs :func:`nearbit.runs.process_file` on many sensor
files at once on Dask (``dask.distributed``): a local cluster of this machine's cores, or an
existing scheduler.

A run is a plain dict (:func:`run_spec`), so it travels to any worker; :func:`run_one` is
what a worker executes: it never raises, a failing file comes back as a summary row with
its one-line error and the others go on. A run whose result is complete for the same input
and settings (RESULT.json's ``content_hash``) is skipped. A worker that dies mid-run leaves
no partial result: the result's hidden temporaries are removed before a run starts again
(Dask gives the run of a lost worker to another one) and once the fleet is done.
"""
from __future__ import annotations

import csv
import os
import time
from pathlib import Path

#: columns of a manifest (one row per run); only ``file`` is required, an empty cell takes
#: the command line's default
MANIFEST_COLUMNS = ("file", "field_ut", "dip_deg", "declination_deg", "lat", "lon", "date", "alt_m", "model",
                    "accel_offset_m", "method", "name")
#: columns of the fleet summary
SUMMARY_COLUMNS = ("name", "file", "method", "state", "rows", "status_counts", "qc_windows", "qc_pass_pct",
                   "seconds", "rows_per_s", "error")
#: environment variable of the tests' fault injection: a worker that finds it set and its
#: marker file absent creates the marker and dies after the run's first block
FAULT_ENV = "NEARBIT_BATCH_TEST_DIE_ONCE"


class ManifestError(ValueError):
    """A manifest that cannot be read (one line naming the file, row and column)."""


def read_manifest(path) -> list:
    """The rows of a manifest CSV as dicts of its known columns (empty cells left out); file
    paths relative to the manifest's folder."""
    path = Path(path)
    if not path.is_file():
        raise ManifestError(f"{path}: no such file")
    try:
        with open(path, newline="", encoding="utf-8-sig") as fh:
            reader = csv.DictReader(fh)
            names = [n.strip() for n in (reader.fieldnames or [])]
            if "file" not in names:
                raise ManifestError(f"{path}: line 1 (the header): no column 'file' (columns: "
                                    f"{', '.join(MANIFEST_COLUMNS)})")
            unknown = [n for n in names if n not in MANIFEST_COLUMNS]
            if unknown:
                raise ManifestError(f"{path}: line 1 (the header): unknown column(s) {', '.join(unknown)} "
                                    f"(columns: {', '.join(MANIFEST_COLUMNS)})")
            rows = []
            for i, raw in enumerate(reader, start=2):
                row = {k.strip(): (v or "").strip() for k, v in raw.items() if k is not None}
                if None in raw:
                    raise ManifestError(f"{path}: line {i}: more fields than the header has")
                if not any(row.values()):
                    continue
                if not row.get("file"):
                    raise ManifestError(f"{path}: line {i}, column 'file': empty")
                f = Path(row["file"])
                row["file"] = str(f if f.is_absolute() else path.parent / f)
                row["_line"] = i
                rows.append({k: v for k, v in row.items() if v != ""})
    except UnicodeDecodeError:
        raise ManifestError(f"{path}: not UTF-8 text") from None
    except csv.Error as exc:
        raise ManifestError(f"{path}: {exc}") from None
    if not rows:
        raise ManifestError(f"{path}: no runs (header only)")
    return rows


def run_spec(name, file, output, method, reference, accel_offset_m, config, units, ranges, site=None) -> dict:
    """A run as a plain dict (picklable, JSON-able): what :func:`run_one` needs."""
    return {
        # absolute paths for workers in other folders (or machines with the same mounts); the
        # user's spelling of the input for RESULT.json, as process writes it
        "name": name, "file": str(file), "path": str(Path(file).resolve()), "output": str(Path(output).resolve()),
        "method": method,
        "reference": reference.as_dict() if reference is not None else None,
        "accel_offset_m": [float(x) for x in accel_offset_m], "config": config, "site": site,
        "units": [units.accel, units.mag, units.gyro, units.depth],
        "ranges": [ranges.accel, ranges.mag, ranges.gyro],
    }


def failed_row(name, file, method, error) -> dict:
    return {"name": name, "file": str(file), "method": method, "state": "failed", "rows": 0, "status_counts": "",
            "qc_windows": 0, "qc_pass_pct": float("nan"), "seconds": 0.0, "rows_per_s": float("nan"),
            "error": error}


def _remove_partials(folder: Path) -> None:
    """The hidden temporaries a stopped writer may leave (``.NAME.*.partial``)."""
    if folder.is_dir():
        for p in folder.glob(".*.partial"):
            try:
                p.unlink()
            except OSError:
                pass


def run_one(spec: dict) -> dict:
    """Run one spec (on a worker); returns its summary row, never raises."""
    import numpy as np

    from .config import ConfigError
    from .runs import content_hash, process_file, result_is_current
    from .streams.io import SensorRanges, StreamError, Units
    from .streams.stream import ReferenceField
    from .survey.qc import qc_stream

    t0 = time.perf_counter()
    row = failed_row(spec["name"], spec["file"], spec["method"], "")
    try:
        reference = ReferenceField(**spec["reference"])
        units, ranges = Units(*spec["units"]), SensorRanges(*spec["ranges"])
        out = Path(spec["output"])
        _remove_partials(out.parent)  # a run a lost worker left half done
        digest = None
        if Path(spec["path"]).is_file():
            digest = content_hash(spec["path"], spec["method"], reference, spec["accel_offset_m"], spec["config"],
                                  units, ranges)
            if result_is_current(out, digest):
                import json

                meta = json.loads(out.with_suffix(".json").read_text())
                # the QC of the earlier run comes from the earlier summary (run_fleet)
                row.update(state="skipped", rows=int(meta["rows"]), error="",
                           status_counts=_counts_text(meta["status_counts"]))
                row["seconds"] = time.perf_counter() - t0
                return row
        qc = {"windows": 0, "passed": 0}
        die = os.environ.get(FAULT_ENV)

        def on_block(block):
            if die and not Path(die).exists():
                Path(die).write_text("died once\n")
                os._exit(17)  # the tests' lost worker, mid-run
            try:
                rep = qc_stream(block, reference)
                qc["windows"] += len(rep)
                qc["passed"] += int(np.sum(rep.passed))
            except (ValueError, IndexError):
                pass

        meta, _, _ = process_file(spec["path"], out, spec["method"], reference, spec["accel_offset_m"],
                                  spec["config"], units, ranges, spec["site"], None, on_block, spec["file"], digest)
        row.update(state="done", rows=int(meta["rows"]), status_counts=_counts_text(meta["status_counts"]),
                   qc_windows=qc["windows"],
                   qc_pass_pct=100.0 * qc["passed"] / qc["windows"] if qc["windows"] else float("nan"))
    except (StreamError, ConfigError, ValueError, OSError) as exc:
        # named as the user spelt it, not by the resolved path the worker read
        row["error"] = " ".join(str(exc).replace(spec["path"], spec["file"]).split())
    except Exception as exc:  # a bug must not stop the fleet either; it is reported
        row["error"] = f"internal error: {type(exc).__name__}: {' '.join(str(exc).split())}"
    row["seconds"] = time.perf_counter() - t0
    if row["state"] == "done" and row["seconds"] > 0:
        row["rows_per_s"] = row["rows"] / row["seconds"]
    return row


def _counts_text(counts: dict) -> str:
    return ";".join(f"{k}:{v}" for k, v in sorted(counts.items()))


def summary_table(rows) -> str:
    """The fleet summary as a fixed-width table."""
    head = ("run", "state", "rows", "ok %", "QC pass %", "s", "rows/s", "error")
    lines = []
    for r in rows:
        counts = dict(x.split(":") for x in r["status_counts"].split(";") if x) if r["status_counts"] else {}
        ok = 100.0 * int(counts.get("ok", 0)) / r["rows"] if r["rows"] else float("nan")
        lines.append((r["name"], r["state"], str(r["rows"]), f"{ok:.1f}", f"{r['qc_pass_pct']:.1f}",
                      f"{r['seconds']:.2f}", f"{r['rows_per_s']:,.0f}" if r["rows_per_s"] == r["rows_per_s"] else "-",
                      r["error"]))
    widths = [max(len(h), *(len(x[i]) for x in lines)) if lines else len(h) for i, h in enumerate(head)]
    fmt = "  ".join(f"{{:{'<' if i in (0, 1, 7) else '>'}{w}}}" for i, w in enumerate(widths))
    out = [fmt.format(*head), fmt.format(*("-" * w for w in widths))]
    out += [fmt.format(*x) for x in lines]
    return "\n".join(s.rstrip() for s in out)


def write_summary(rows, path) -> None:
    from .streams.io import atomic_path

    with atomic_path(Path(path)) as tmp:
        with open(tmp, "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=SUMMARY_COLUMNS)
            w.writeheader()
            for r in rows:
                w.writerow({k: r[k] for k in SUMMARY_COLUMNS})


def run_fleet(specs, failed_rows=(), scheduler=None, workers=None, progress=True):
    """Run the specs on Dask; returns the summary rows (specs' order, then the runs that
    failed before they could start). scheduler: an address, or None for a local cluster of
    ``workers`` processes (default: this machine's cores)."""
    from dask.distributed import Client, LocalCluster, as_completed

    cluster = None
    if scheduler:
        client = Client(scheduler, timeout="30s")
    else:
        n = workers or os.cpu_count() or 1
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None,
                               silence_logs=40)
        client = Client(cluster)
    bar = None
    try:
        futures = client.map(run_one, specs, pure=False, key=[f"nearbit-run-{i}-{s['name']}" for i, s in
                                                               enumerate(specs)])
        order = {f.key: i for i, f in enumerate(futures)}
        results = [None] * len(specs)
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=len(specs), unit="run", file=None, disable=None, dynamic_ncols=True)
        t0 = time.perf_counter()
        rows_done = 0
        for fut in as_completed(futures):
            r = fut.result()
            results[order[fut.key]] = r
            rows_done += r["rows"] if r["state"] == "done" else 0
            if bar is not None:
                bar.update(1)
                bar.set_postfix(rows_per_s=f"{rows_done / max(time.perf_counter() - t0, 1e-9):,.0f}")
    finally:
        if bar is not None:
            bar.close()
        client.close()
        if cluster is not None:
            cluster.close()
    for s in specs:
        _remove_partials(Path(s["output"]).parent)
    return list(results) + list(failed_rows)


def carry_qc(rows, previous_summary) -> None:
    """A skipped run's QC figures from the summary of the run that made its result."""
    path = Path(previous_summary)
    if not path.is_file():
        return
    try:
        with open(path, newline="") as fh:
            old = {(r["name"], r["file"]): r for r in csv.DictReader(fh)}
    except (OSError, csv.Error, KeyError):
        return
    for r in rows:
        o = old.get((r["name"], r["file"]))
        if r["state"] == "skipped" and o is not None and o.get("state") in ("done", "skipped"):
            try:
                r["qc_windows"] = int(o["qc_windows"])
                r["qc_pass_pct"] = float(o["qc_pass_pct"])
            except (KeyError, ValueError):
                pass

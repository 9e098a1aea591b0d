"""One run: a sensor file in, RESULT (CSV or Parquet) and RESULT.json out, as ``nearbit
process`` writes them (docs/io-contract.md); ``nearbit batch`` runs the same function on
each file of a fleet, so its results are the same files.

:func:`process_file` reads the stream block by block (memory stays flat whatever its length),
runs the method over the blocks and writes the result as it comes, and RESULT.json beside it
once all rows are in: both or neither. RESULT.json carries ``content_hash``, a SHA-256 of
the input's bytes and of everything that decides the rows (method, reference, accelerometer
offset, settings, units, full scales, and the package version), so a rerun can tell a
complete result of the same input and settings (:func:`result_is_current`).
"""
from __future__ import annotations

import hashlib
import json
import queue
import threading
from collections import Counter
from pathlib import Path
from typing import Callable, Optional

import numpy as np

#: result pieces waiting for the writer thread at most (each a block of rows)
WRITE_QUEUE = 2


def content_hash(sensors, method: str, reference, accel_offset_m, config, units, ranges) -> str:
    """SHA-256 (hex) of the input file's bytes and of the run's settings."""
    from . import __version__

    h = hashlib.sha256()
    with open(sensors, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    settings = {
        "method": method, "reference": reference.as_dict(), "accel_offset_m": [float(x) for x in accel_offset_m],
        "config": config or {}, "units": [units.accel, units.mag, units.gyro, units.depth],
        "ranges": [ranges.accel, ranges.mag, ranges.gyro], "version": __version__,
    }
    h.update(json.dumps(settings, sort_keys=True, default=str).encode())
    return h.hexdigest()


def result_is_current(output, digest: str) -> bool:
    """Is ``output`` a complete result (it and its RESULT.json exist) of this content hash?"""
    out = Path(output)
    js = out.with_suffix(".json")
    if not (out.is_file() and js.is_file()):
        return False
    try:
        return json.loads(js.read_text()).get("content_hash") == digest
    except (OSError, ValueError):
        return False


def process_file(sensors, output, method: str, reference, accel_offset_m=(0.0, 0.0), config=None,
                 units=None, ranges=None, site=None, progress=None,
                 on_block: Optional[Callable] = None, input_label: Optional[str] = None,
                 digest: Optional[str] = None) -> tuple:
    """Run ``method`` over the sensor file and write RESULT and RESULT.json.

    units, ranges: the reader's Units and SensorRanges; site: the lat/lon/date the reference
    came from (for RESULT.json), or None; progress: an object with update(piece) and close()
    (a bar), or None; on_block(block): called with each input block as it is read (a tee, for
    a per-block summary); input_label: the input as RESULT.json names it (default the path
    as given; a fleet resolves paths for its workers and keeps the user's); digest: the
    input's :func:`content_hash` if the caller has it already (not read twice). Returns (meta, warnings, rows without an estimate): RESULT.json's
    content, the reader's warning lines and the count of rows with no angles. StreamError / ConfigError for a bad input or settings (nothing written)."""
    from . import api
    from .streams.io import SensorRanges, Units, iter_stream

    units = units or Units()
    ranges = ranges or SensorRanges()
    meta = {
        "method": method, "input": str(sensors) if input_label is None else input_label, "rows": 0,
        "reference": reference.as_dict(), "accel_offset_m": list(accel_offset_m),
        "site": site,
        "status_counts": {},
        "settings_changed": config or {},  # the --config tables; everything else is the method's default
    }
    # the reader first: a missing or bad file is its one-line error, before anything else
    blocks, report = iter_stream(sensors, units, ranges, reference=reference)
    meta["content_hash"] = digest or content_hash(sensors, method, reference, accel_offset_m, config, units, ranges)
    if on_block is not None:
        blocks = _tee(blocks, on_block)
    # block by block whatever the method: the memory method makes its passes over the
    # blocks, with its per-row state spilled to a temporary folder
    pieces = api.process_blocks(blocks, method=method, reference=reference, accel_offset_m=accel_offset_m,
                                config=config)
    _, n_no = write_pieces(pieces, output, meta, progress)
    return meta, list(report.warnings), n_no


def _tee(blocks, fn):
    for b in blocks:
        fn(b)
        yield b


class _NoProgress:
    def update(self, piece):
        pass

    def close(self):
        pass


def write_pieces(pieces, output, meta, progress=None) -> tuple:
    """Write a result handed in pieces (blocks of a long file) to ``output`` as it comes, and
    RESULT.json beside it once all rows are in: both or neither (each goes to a hidden
    temporary renamed into place; if the second fails, or a signal stops the run, the first
    is removed again). Returns (rows, rows without an estimate)."""
    from .streams.io import TableWriter, atomic_path

    progress = progress or _NoProgress()
    json_path = Path(output).with_suffix(".json")
    counts = {}
    n_rows = n_no = 0
    done = False
    try:
        with TableWriter(output) as out:
            # a piece is written by a thread of its own while the next is read and computed
            # (the compiled chain and pyarrow's CSV writer both let go of the GIL); at most
            # WRITE_QUEUE pieces wait, so memory stays bounded, and the file is written in order
            q = queue.Queue(maxsize=WRITE_QUEUE)
            failed = []

            def writer():
                while True:
                    piece = q.get()
                    if piece is None:
                        return
                    if not failed:  # after a failure keep draining, so the producer never blocks
                        try:
                            piece.write_to(out)
                        except BaseException as exc:  # handed to the main thread below
                            failed.append(exc)

            thread = threading.Thread(target=writer, name="nearbit-writer", daemon=True)
            thread.start()
            try:
                for piece in pieces:
                    if failed:
                        break
                    q.put(piece)
                    n_rows += len(piece)
                    n_no += int(np.sum(~np.isfinite(piece.inc)))
                    for k, v in Counter(piece.status.tolist()).items():
                        counts[str(k)] = counts.get(str(k), 0) + int(v)
                    progress.update(piece)
            finally:
                q.put(None)
                thread.join()
            if failed:
                raise failed[0]
        meta["rows"] = n_rows
        meta["status_counts"] = dict(sorted(counts.items()))
        with atomic_path(json_path) as tmp:
            tmp.write_text(json.dumps(meta, indent=2) + "\n")
        done = True
    finally:
        progress.close()
        if not done and Path(output).is_file():
            Path(output).unlink()
    return n_rows, n_no

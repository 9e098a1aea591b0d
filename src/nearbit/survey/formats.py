"""Survey stations from files, by format: :func:`read_stations` picks the reader by
extension and content (``.xml`` WITSML 1.4.1.1 trajectory, :mod:`nearbit.survey.witsml`;
``.las`` LAS 2.0, :mod:`nearbit.survey.las`; else CSV/Parquet: a per-sample RESULT, from which
stations are picked by :mod:`nearbit.survey.stations`, or a stations table,
:func:`read_stations_csv`). Stations come from

* a stations CSV: ``md_m, inc_deg, azi_deg`` (+ optional ``gtf_deg, mtf_deg``, and
  ``tvd_m, north_m, east_m`` whose first row is then the file's own tie-in);
* a RESULT.csv of ``nearbit process`` (``time_s, inc_deg, azi_deg, gtf_deg, mtf_deg, md_m,
  status``), sampled either every ``md_step`` metres or at the static stops
  (:func:`nearbit.survey.stations.stations_at_stops`);
* a WITSML 1.4.1.1 trajectory or a LAS file (:mod:`nearbit.survey.witsml`, :mod:`.las`).

Writing: :func:`nearbit.survey.witsml.write_trajectory`, :func:`nearbit.survey.las.write_las_stations`,
or a CSV table (:func:`nearbit.streams.io.write_table`).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..streams.io import StreamError, read_table
from .las import read_las_stations
from .stations import STOP_MIN_DURATION, Stations, resample, stations_at_md_step, stations_at_stops
from .trajectory import TieIn
from .witsml import read_trajectory


def _check_angles(path, cols, line_of):
    for c, hi in (("inc_deg", 180.0), ("azi_deg", 360.0)):
        x = cols[c]
        bad = np.isfinite(x) & ((x < 0) | (x > hi))
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise StreamError(f"{path}: line {line_of(i)}, column '{c}': {x[i]:g}° is outside 0..{hi:g}")


def read_numeric_table(path, required=()) -> dict:
    """:func:`nearbit.streams.io.read_table`, with a parse error located to file, line and
    column (the reader's own message names only the column number)."""
    import contextlib
    import csv
    import re

    try:
        return read_table(path, required=required)
    except StreamError as exc:
        m = re.search(r"column #(\d+)", str(exc))
        if not m or str(path).lower().endswith((".parquet", ".pq")):
            raise
        k = int(m.group(1))
        with open(path, newline="", encoding="utf-8-sig") as fh, contextlib.suppress(csv.Error):
            rows = csv.reader(fh)
            header = [c.strip() for c in next(rows)]
            name = header[k] if k < len(header) else f"#{k + 1}"
            for lineno, row in enumerate(rows, start=2):
                if k >= len(row):
                    raise StreamError(f"{path}: line {lineno}: row too short, no value for column '{name}'") from None
                cell = row[k].strip()
                if cell == "":
                    continue
                try:
                    float(cell)
                except ValueError:
                    # a cell that a stray quote ran over several lines stays on one line here
                    shown = cell[:40].replace("\r", "\\r").replace("\n", "\\n")
                    raise StreamError(f"{path}: line {lineno}, column '{name}': non-numeric value '{shown}'") from None
        raise


def read_stations_csv(path) -> Stations:
    """A stations CSV (md_m, inc_deg, azi_deg [, gtf_deg, mtf_deg, tvd_m, north_m, east_m,
    raw / QC columns]). Empty angle cells are read as unknown (:meth:`Stations.sorted_checked`
    leaves such a station out and counts it, except an azimuth at vertical); a missing column,
    a non-numeric cell or an out-of-range angle is a one-line StreamError naming file, line
    and column."""
    cols = read_numeric_table(path, required=("md_m", "inc_deg", "azi_deg"))
    _check_angles(path, cols, lambda i: i + 2)
    md = cols["md_m"]
    if not np.isfinite(md).all():
        i = int(np.flatnonzero(~np.isfinite(md))[0])
        raise StreamError(f"{path}: line {i + 2}, column 'md_m': missing measured depth")
    tie = None
    if all(c in cols for c in ("tvd_m", "north_m", "east_m")):
        v = [cols[c][0] for c in ("tvd_m", "north_m", "east_m")]
        if all(np.isfinite(v)):
            tie = TieIn(float(md[0]), float(v[0]), float(v[1]), float(v[2]))
    skip = {"md_m", "inc_deg", "azi_deg"}
    extra = {k: v for k, v in cols.items() if k not in skip}
    return Stations(md, np.radians(cols["inc_deg"]), np.radians(cols["azi_deg"]), extra, tie, str(path))


def is_result_table(cols) -> bool:
    """A per-sample RESULT (docs/io-contract.md): time and both toolfaces, and a status column or
    no measured depth; a stations file of ``nearbit survey`` has time_s and toolfaces too, but
    md_m and no status."""
    return ("time_s" in cols and "gtf_deg" in cols and "mtf_deg" in cols
            and ("status" in cols or "md_m" not in cols))


def read_stations(path, md_step: float | None = None, at_stops: bool = False,
                  min_stop_s: float = STOP_MIN_DURATION) -> Stations:
    """Stations from any supported input, by extension and content: ``.xml`` WITSML
    trajectory, ``.las`` LAS 2.0, else CSV/Parquet (a RESULT table when it has time_s,
    gtf_deg and mtf_deg, else a stations table)."""
    path = Path(path)
    if not path.exists():
        raise StreamError(f"{path}: no such file")
    if path.is_dir():
        raise StreamError(f"{path}: is a directory")
    ext = path.suffix.lower()
    if ext == ".xml":
        st = read_trajectory(path)
    elif ext == ".las":
        st = read_las_stations(path)
    else:
        cols = read_numeric_table(path)
        if is_result_table(cols) and "inc_deg" in cols and "azi_deg" in cols:
            from ..streams.results import read_result  # full validation of the contract's columns

            read_result(path)
            if at_stops:
                return stations_at_stops(cols, str(path), min_stop_s)
            if md_step is not None:
                return stations_at_md_step(cols, md_step, str(path))
            raise StreamError(f"{path}: a per-sample RESULT file: give --md-step M or --at-stops to pick stations")
        st = read_stations_csv(path)
    if at_stops:
        raise StreamError(f"{path}: --at-stops applies to a per-sample RESULT file, not to a stations file")
    if md_step is not None:
        st = resample(st, md_step)
    return st

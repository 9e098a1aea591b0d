"""A live stream: CSV lines in as they arrive, result rows out as they are computed
(``nearbit live``, docs/io-contract.md).

:class:`LiveSession` takes the header line, then one line at a time (:meth:`LiveSession.feed`),
and returns the rows ready after each: the real-time chain of :class:`nearbit.api.StreamProcessor`
on each sample as it comes, so the rows joined equal ``nearbit process`` on the same lines
(tested), save for what ``process`` judges over a whole block of the file and a live stream
cannot wait for:

* the nominal sample period (for the ``time_gap`` flags) comes from the first
  :data:`STARTUP_ROWS` samples, whose rows therefore leave together once the last of them is
  in (``process``: the median step of the first block);
* without a full scale (``--accel-range-g`` and the like) a clipped channel is found by its
  run of equal extremes within a block; a live row is its own block, so live flags
  saturation only against a full scale that was given;
* a line that is not a sample (a wrong number of fields, a cell that is not a number, a time
  that is missing or does not increase) stops ``process`` with one error line; live skips it,
  counts it and says which line and why (:attr:`LiveSession.malformed`), and the stream goes
  on. Every other line is a row.

:class:`CsvRowWriter` formats the rows exactly as the ``process`` result file does (the same
writer, header once), for standard output and for the tail file.
"""
from __future__ import annotations

import csv
import io
from pathlib import Path
from typing import Optional

import numpy as np

from .io import (OPTIONAL_COLUMNS, REQUIRED_COLUMNS, ReadReport, SensorRanges, StreamError, Units,
                 _check_columns, _StreamBuilder)
from .results import SurveyResult

#: samples held at the start of a stream to fix its nominal sample period
STARTUP_ROWS = 8


class LiveSession:
    """The real-time chain over a stream handed line by line.

    header: the CSV header line; method, reference, accel_offset_m, config: as
    :func:`nearbit.process` (real-time methods only); units, ranges: as the file readers;
    source: the stream's name in messages ('<stdin>', 'tcp 127.0.0.1:5000')."""

    def __init__(self, header: str, method: str, reference, accel_offset_m=(0.0, 0.0), config=None,
                 units: Units = Units(), ranges: SensorRanges = SensorRanges(), source: str = "<stdin>"):
        from ..api import StreamProcessor

        self.source = source
        self.report = ReadReport()
        try:
            names = [c.strip() for c in next(csv.reader([header.lstrip("\ufeff")]))]
        except (csv.Error, StopIteration):
            raise StreamError(f"{source}: line 1 (the header): not a CSV header") from None
        _check_columns(Path(source), names, self.report)
        self._index = {c: names.index(c) for c in REQUIRED_COLUMNS + OPTIONAL_COLUMNS if c in names}
        self._n_fields = len(names)
        self._processor = StreamProcessor(method, reference, accel_offset_m, config)
        # no clipping found by runs of equal extremes: a live block is whatever lines have
        # arrived together, and the rows must not depend on that
        self._builder = _StreamBuilder(Path(source), units, ranges, reference, self.report, True,
                                       lambda i: self._line_of_row[i], detect_clipping=False)
        self._line_of_row = {}
        self._held = []  # (line number, values) of the start-up rows
        self._t_last = -np.inf
        self.line_no = 1  # the header
        self.lines_in = 0
        self.rows_out = 0
        self.malformed = 0
        self.last_problem: Optional[str] = None
        self.last_block = None

    # ------------------------------------------------------------------ input
    def _parse(self, line: str):
        """The line's values (time, 9 sensors, md or NaN), or None with last_problem set."""
        try:
            fields = next(csv.reader([line]))
        except (csv.Error, StopIteration):
            fields = None
        if fields is None or len(fields) != self._n_fields:
            n = 0 if fields is None else len(fields)
            self.last_problem = f"{self.source}: line {self.line_no}: {n} fields, the header has {self._n_fields}"
            return None
        out = []
        for c in REQUIRED_COLUMNS + OPTIONAL_COLUMNS:
            if c not in self._index:
                out.append(np.nan)
                continue
            cell = fields[self._index[c]].strip()
            if cell == "" and c != "time_s":
                out.append(np.nan)  # a missing reading: kept, flagged nan_reading
                continue
            try:
                out.append(float(cell))
            except ValueError:
                self.last_problem = f"{self.source}: line {self.line_no}, column '{c}': {cell!r} is not a number"
                return None
        t = out[0]
        if not np.isfinite(t):
            self.last_problem = f"{self.source}: line {self.line_no}, column 'time_s': missing or non-finite time"
            return None
        if not t > self._t_last:
            self.last_problem = (f"{self.source}: line {self.line_no}, column 'time_s': time not strictly "
                                 f"increasing ({t!r} after {self._t_last!r})")
            return None
        self._t_last = t
        return out

    def feed(self, line: str) -> bool:
        """One CSV line, held until :meth:`take`; False when it is malformed (then
        :attr:`last_problem` says why and :attr:`malformed` counts it)."""
        self.line_no += 1
        self.last_problem = None
        if not line.strip():
            return True  # a blank line is no sample (as in a file)
        self.lines_in += 1
        values = self._parse(line.rstrip("\r\n"))
        if values is None:
            self.malformed += 1
            return False
        self._held.append((self.line_no, values))
        return True

    def take(self) -> Optional[SurveyResult]:
        """The rows of the lines fed since the last call, computed now as one block (the
        lines that arrived together); None while there are none, or while the start-up
        samples are still coming."""
        if not self._held or (self._builder.n_rows == 0 and len(self._held) < STARTUP_ROWS):
            return None
        return self._run()

    def flush(self) -> Optional[SurveyResult]:
        """The rows of every sample still held (a stream shorter than the start-up)."""
        return self._run() if self._held else None

    def _run(self) -> SurveyResult:
        held, self._held = self._held, []
        v = np.array([h[1] for h in held], dtype=float)
        off = self._builder.n_rows
        for i, (line_no, _) in enumerate(held):
            self._line_of_row[off + i] = line_no
        cols = {c: v[:, k] for k, c in enumerate(REQUIRED_COLUMNS + OPTIONAL_COLUMNS)
                if c in self._index or c in REQUIRED_COLUMNS}
        block = self._builder.block(cols)
        for i in range(len(held)):
            self._line_of_row.pop(off + i, None)
        result = self._processor.process(block)
        self.rows_out += len(result)
        self.last_block = block  # its readings (the display's rpm)
        return result

    def counts(self) -> str:
        return (f"{self.lines_in} line(s) in, {self.rows_out} row(s) computed, "
                f"{self.malformed} malformed line(s) skipped")


#: up to this many rows are formatted here (:func:`format_double`), more by pyarrow's writer
#: (the same text: tested); one row through pyarrow costs about 0.3 ms
FAST_ROWS = 256


def format_double(x: float) -> str:
    """A double as pyarrow's CSV writer writes it (so a live row is the bytes of the
    ``process`` file): the shortest digits that read back the same value (Python's repr has
    the same), in plain decimals for 1e-6 <= |x| < 1e10 and otherwise as d.ddde±N, with no
    trailing '.0'; '' for NaN (the result file's empty field)."""
    if x != x:
        return ""
    if x in (np.inf, -np.inf):
        return "inf" if x > 0 else "-inf"
    sign = "-" if np.copysign(1.0, x) < 0 else ""
    if x == 0.0:
        return sign + "0"
    r = repr(abs(float(x)))
    mant, _, ex = r.partition("e")
    whole, _, frac = mant.partition(".")
    digits = whole + frac
    point = len(whole) + (int(ex) if ex else 0)
    stripped = digits.lstrip("0")
    point -= len(digits) - len(stripped)
    digits = stripped.rstrip("0")
    e = point - 1
    if -6 <= e <= 9:
        if point <= 0:
            text = "0." + "0" * (-point) + digits
        elif point >= len(digits):
            text = digits + "0" * (point - len(digits))
        else:
            text = digits[:point] + "." + digits[point:]
    else:
        text = digits[0] + ("." + digits[1:] if len(digits) > 1 else "") + ("e+" if e >= 0 else "e-") + str(abs(e))
    return sign + text


def _format_small(cols: dict, n: int) -> bytes:
    out = []
    columns = []
    for values in cols.values():
        values = np.asarray(values)
        if values.dtype == object or values.dtype.kind in "US":
            columns.append([str(v) for v in values.tolist()])
        elif values.dtype.kind == "f":
            columns.append([format_double(v) for v in values.tolist()])
        elif values.dtype.kind == "b":
            columns.append(["true" if v else "false" for v in values.tolist()])
        else:
            columns.append([str(int(v)) for v in values.tolist()])
    for i in range(n):
        out.append(",".join(c[i] for c in columns))
    return ("\n".join(out) + "\n").encode() if n else b""


def format_rows(result: SurveyResult, rows=None, header: bool = False) -> bytes:
    """The CSV text of these rows of ``result`` (all, or the indices ``rows``), exactly as the
    ``process`` result file writes them (the same writer and options), with the header line
    first if asked."""
    cols = result.columns()
    if rows is not None:
        cols = {k: np.asarray(v)[rows] for k, v in cols.items()}
    n = len(next(iter(cols.values())))
    if not header and n <= FAST_ROWS:
        return _format_small(cols, n)
    return _format_arrow(cols, header)


def _format_arrow(cols: dict, header: bool) -> bytes:
    import pyarrow as pa
    import pyarrow.csv as pacsv

    arrays = {}
    for name, values in cols.items():
        values = np.asarray(values)
        if values.dtype == object or values.dtype.kind in "US":
            arrays[name] = pa.array([str(x) for x in values.tolist()], type=pa.string())
        elif name != "time_s":
            arrays[name] = pa.array(values, mask=~np.isfinite(values.astype(float)))
        else:
            arrays[name] = pa.array(values)
    buf = io.BytesIO()
    pacsv.write_csv(pa.table(arrays), buf, write_options=pacsv.WriteOptions(quoting_style="none",
                                                                            include_header=header))
    return buf.getvalue()


def header_line(result: SurveyResult) -> bytes:
    """The result CSV's header line."""
    text = format_rows(result, rows=np.zeros(0, dtype=int), header=True)
    return text if text.endswith(b"\n") else text + b"\n"


class Thinner:
    """At most one row per ``every_s`` seconds of stream time, for a display: the first row
    of each interval [k·S, (k+1)·S) (a grid, so the rows shown do not drift with the sample
    period's rounding)."""

    def __init__(self, every_s: float):
        self.every_s = float(every_s)
        self.last = None

    def keep(self, times) -> np.ndarray:
        """Indices of the rows of ``times`` to show (updates the state)."""
        k = np.floor(np.asarray(times, float) / self.every_s + 1e-9)
        out = []
        for i, b in enumerate(k.tolist()):
            if self.last is None or b > self.last:
                out.append(i)
                self.last = b
        return np.asarray(out, dtype=int)


#: WITS level 0 items written for each row (record 7, "Survey / Directional", of the
#: Wellsite Information Transfer Specification; item numbers, names and units as the WITS
#: record definitions give them): (item, result column, decimals)
WITS_ITEMS = (
    ("0708", "md_m", 2),     # DEPTSVYM, Depth Svy/reading (meas), m
    ("0713", "inc_deg", 2),  # SVYINC, Svy Inclination, deg
    ("0715", "azi_deg", 2),  # SVYAZC, Svy Azimuth (corrected: to true north by the declination), deg
    ("0716", "mtf_deg", 1),  # SVYMTF, Svy Magnetic Toolface, deg
    ("0717", "gtf_deg", 1),  # SVYGTF, Svy Gravity Toolface, deg
)
#: 0712, SVYTYPE ("Svy Type", 8 characters): the row's status, so a display shows a
#: disturbed field or a rejected sample with the angles (WITS has no item for it)
WITS_STATUS_ITEM = "0712"


def format_wits0(result: SurveyResult, rows=None) -> bytes:
    """Rows as WITS level 0 records: '&&', one line per item (the four-digit record and item
    number, then the value), '!!', each line ended by CR LF. An angle without an estimate (or
    a depth not known) is left out of its record rather than sent as a number; the status
    always goes (item 0712, its first 8 characters)."""
    cols = result.columns()
    idx = range(len(result)) if rows is None else rows
    out = []
    for i in idx:
        lines = ["&&"]
        for item, col, dec in WITS_ITEMS:
            v = float(cols[col][i])
            if np.isfinite(v):
                lines.append(f"{item}{v:.{dec}f}")
        lines.append(f"{WITS_STATUS_ITEM}{str(cols['status'][i])[:8]}")
        lines.append("!!")
        out.append("\r\n".join(lines) + "\r\n")
    return "".join(out).encode("ascii", errors="replace")

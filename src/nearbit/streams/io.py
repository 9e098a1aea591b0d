"""Reading and writing sensor streams (docs/io-contract.md): CSV and Parquet.

CSV is parsed by pyarrow's multi-threaded reader (a million rows in well under a second here),
Parquet by pyarrow too, so both paths share one validation. A file that cannot be read as a
stream raises :class:`StreamError` with one line naming the file, the line or column and the
problem; the CLI prints that line and exits non-zero. Bad samples inside a readable stream are
kept, flagged per row (``SensorStream.flags``) and summarised in :class:`ReadReport`.
"""
from __future__ import annotations

import contextlib
import csv
import os
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import numpy as np

from .stream import FLAG_GAP, FLAG_NAN, FLAG_SATURATED, G_STANDARD, ReferenceField, SensorStream

SENSOR_COLUMNS = ("acc_x", "acc_y", "acc_z", "mag_x", "mag_y", "mag_z", "gyr_x", "gyr_y", "gyr_z")
REQUIRED_COLUMNS = ("time_s",) + SENSOR_COLUMNS
OPTIONAL_COLUMNS = ("md_m",)

ACCEL_UNITS = {"m/s2": 1.0, "g": G_STANDARD}
MAG_UNITS = {"uT": 1.0, "nT": 1e-3, "gauss": 100.0}
GYRO_UNITS = {"rad/s": 1.0, "deg/s": np.pi / 180.0}
DEPTH_UNITS = {"m": 1.0, "ft": 0.3048}

#: a step longer than this many nominal periods is a gap: two samples or more lost (one lost
#: sample, or timestamps jittered by up to a full period, stay within it)
GAP_FACTOR = 2.5
#: with a full-scale range given, a reading within this fraction of it is saturated: an ADC's
#: top code sits up to one LSB below the nominal range (a 12-bit ±FS converter: 5e-4 FS)
SATURATION_REL_TOL = 1e-3
#: rows per block of a stream read block by block (22 min at 100 Hz, 10 MB of readings):
#: the unit of what is judged over many rows (see :func:`iter_stream`) and of the chunked
#: processing, so memory stays flat whatever the file's length
BLOCK_ROWS = 1 << 17
#: rows per row group of a Parquet file nearbit writes
PARQUET_ROW_GROUP = 1 << 16
#: bytes pyarrow's CSV reader parses at a time (larger blocks read no faster here and hold
#: several times their size in the reader's threads: 16 MiB held 280 MB, 1 MiB 110 MB)
CSV_BLOCK_BYTES = 1 << 20


class StreamError(ValueError):
    """A file that cannot be read as a stream; str() is the one line shown to the user."""


@dataclass
class ReadReport:
    """What the reader noticed in a readable stream: warnings (one line each) and counts."""

    warnings: list = field(default_factory=list)
    n_nan: int = 0
    n_saturated: int = 0
    n_gap: int = 0


@dataclass(frozen=True)
class Units:
    """Units of the input file's channels (converted to canonical on reading)."""

    accel: str = "m/s2"
    mag: str = "uT"
    gyro: str = "rad/s"
    depth: str = "m"

    def __post_init__(self):
        for name, table, value in (
            ("accel", ACCEL_UNITS, self.accel), ("mag", MAG_UNITS, self.mag),
            ("gyro", GYRO_UNITS, self.gyro), ("depth", DEPTH_UNITS, self.depth),
        ):
            if value not in table:
                raise StreamError(f"unknown {name} unit '{value}' (choose from {', '.join(table)})")


@dataclass(frozen=True)
class SensorRanges:
    """Full-scale ranges in canonical units; a reading at or beyond one (within
    SATURATION_REL_TOL) is saturated. None
    means: detect clipping as a run of readings stuck at the channel's extreme."""

    accel: Optional[float] = None
    mag: Optional[float] = None
    gyro: Optional[float] = None


def require_text(path) -> None:
    """Refuse, in one line naming the file and where, a file that is not UTF-8 text: gzip,
    UTF-16, a latin-1 byte, binary (the readers would otherwise fail deep inside with a
    traceback). Reads the file once in 1 MiB chunks (nothing kept)."""
    import codecs

    path = Path(path)
    decoder = codecs.getincrementaldecoder("utf-8")()
    lines = 0
    with open(path, "rb") as fh:
        head = fh.read(2)
        if head == b"\x1f\x8b":
            raise StreamError(f"{path}: a gzip-compressed file, not text (decompress it first)")
        if head in (b"\xff\xfe", b"\xfe\xff"):
            raise StreamError(f"{path}: UTF-16 text; save it as UTF-8")
        fh.seek(0)
        while True:
            chunk = fh.read(1 << 20)
            final = not chunk
            if b"\x00" in chunk:
                k = chunk.index(b"\x00")
                raise StreamError(f"{path}: line {lines + chunk.count(b'%c' % 10, 0, k) + 1}: a NUL byte "
                                  f"(a binary file, not text)")
            try:
                decoder.decode(chunk, final)
            except UnicodeDecodeError as exc:
                # exc.start counts in the bytes the decoder held back plus this chunk
                k = max(0, min(len(chunk), exc.start - (len(exc.object) - len(chunk))))
                bad = exc.object[exc.start]
                raise StreamError(f"{path}: line {lines + chunk.count(b'%c' % 10, 0, k) + 1}: byte 0x{bad:02x} "
                                  f"is not UTF-8 (save the file as UTF-8)") from None
            if final:
                return
            lines += chunk.count(b"\n")


def _read_header(path: Path) -> list:
    require_text(path)
    with open(path, newline="", encoding="utf-8-sig") as fh:
        first = fh.readline()
    if not first.strip():
        raise StreamError(f"{path}: empty file (no header row)")
    try:
        return [c.strip() for c in next(csv.reader([first]))]
    except csv.Error as exc:
        raise StreamError(f"{path}: line 1 (the header): {exc}") from None


def _check_columns(path: Path, names: list, report: ReadReport) -> None:
    seen = set()
    for i, name in enumerate(names):
        if name in seen:
            raise StreamError(f"{path}: duplicate column '{name}' (column {i + 1} of the header)")
        seen.add(name)
    missing = [c for c in REQUIRED_COLUMNS if c not in seen]
    if missing and len(names) == 1:
        for sep, name in ((";", "semicolon"), ("\t", "tab"), ("|", "bar"), (" ", "space")):
            if sep in names[0]:
                raise StreamError(f"{path}: the header is {name}-separated; nearbit reads comma-separated CSV")
    if missing:
        raise StreamError(f"{path}: missing column{'s' if len(missing) > 1 else ''} {', '.join(missing)}")
    extra = [c for c in names if c not in REQUIRED_COLUMNS + OPTIONAL_COLUMNS]
    if extra:
        report.warnings.append(f"{path}: ignoring extra column{'s' if len(extra) > 1 else ''} {', '.join(extra)}")


def _first_bad_cell(path: Path, column: str, names: list) -> str:
    """Locate the first non-numeric cell of a column (slow path, only on error)."""
    col = names.index(column)
    with open(path, newline="", encoding="utf-8-sig") as fh:
        reader = csv.reader(fh)
        next(reader)
        try:
            for row in reader:
                lineno = reader.line_num
                if not row:  # a blank line (the parser skips it too)
                    continue
                if col >= len(row):
                    return f"{path}: line {lineno}: missing value in column '{column}' (row too short)"
                cell = row[col].strip()
                if cell == "":
                    continue
                try:
                    float(cell)
                except ValueError:
                    # a cell that a stray quote ran over several lines stays on one line here
                    shown = cell[:40].replace("\r", "\\r").replace("\n", "\\n")
                    return f"{path}: line {lineno}, column '{column}': non-numeric value '{shown}'"
        except csv.Error as exc:
            return _csv_error(path, reader, exc)
    return f"{path}: column '{column}' is not numeric"


def _csv_error(path: Path, reader, exc: csv.Error) -> str:
    """A line the csv module cannot split (an unclosed quote runs on to the end of the file)."""
    text = str(exc)
    if "field larger than field limit" in text:
        text = "a quote (\") opened and never closed"
    return f"{path}: line {reader.line_num}: {text}"


def _csv_failure(path: Path, names: list, wanted: list, exc) -> StreamError:
    """One line for a pyarrow CSV failure: the bad cell, the short row, or the parser's text."""
    import pyarrow as pa

    text = str(exc)
    if isinstance(exc, pa.ArrowInvalid):
        if "Could not skip initial" in text or "Empty CSV file" in text:
            # a header row without a line end and nothing after it
            return StreamError(f"{path}: header only, no data rows")
        for c in wanted:
            if f"'{c}'" in text or f"column #{names.index(c)}" in text:
                return StreamError(_first_bad_cell(path, c, names))
        if "Expected" in text and "columns" in text:
            return StreamError(_first_bad_row_length(path, len(names)))
    # any other pyarrow failure: still one line, no traceback
    return StreamError(f"{path}: cannot parse as CSV: {text.splitlines()[0] if text else type(exc).__name__}")


def _csv_batches(path: Path, names: list):
    """The stream columns of a CSV file as pyarrow record batches, read as the file is
    parsed (pyarrow's streaming reader), so a long file is never held whole."""
    import pyarrow as pa
    import pyarrow.csv as pacsv

    wanted = [c for c in REQUIRED_COLUMNS + OPTIONAL_COLUMNS if c in names]
    try:
        reader = pacsv.open_csv(
            path,
            # the header as parsed (and stripped) by _read_header, so that "time_s, acc_x"
            # finds its columns too
            read_options=pacsv.ReadOptions(use_threads=True, column_names=names, skip_rows=1,
                                           block_size=CSV_BLOCK_BYTES),
            convert_options=pacsv.ConvertOptions(
                include_columns=wanted,
                column_types={c: pa.float64() for c in wanted},
                strings_can_be_null=True,
            ),
        )
        while True:
            try:
                batch = reader.read_next_batch()
            except StopIteration:
                return
            yield batch
    except pa.ArrowException as exc:
        raise _csv_failure(path, names, wanted, exc) from None


def _first_bad_row_length(path: Path, n_columns: int) -> str:
    """Locate the first row whose field count differs from the header's (slow path, only on
    error)."""
    with open(path, newline="", encoding="utf-8-sig") as fh:
        reader = csv.reader(fh)
        next(reader)
        try:
            for row in reader:
                if row and len(row) != n_columns:
                    return (f"{path}: line {reader.line_num}: {len(row)} fields, the header has "
                            f"{n_columns} columns")
        except csv.Error as exc:
            return _csv_error(path, reader, exc)
    return f"{path}: rows do not all have the header's {n_columns} columns"


def _parquet_batches(path: Path):
    """(column names, record batches) of a Parquet file, read a block at a time."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        # no pre-buffering: with it pyarrow held every row group it had read (800 MB after 8 M rows)
        pf = pq.ParquetFile(path, pre_buffer=False)
    except (pa.ArrowException, OSError) as exc:
        raise StreamError(f"{path}: cannot read as Parquet: {str(exc).splitlines()[0]}") from None
    schema = pf.schema_arrow
    _check_columns(path, list(schema.names), ReadReport())  # duplicates first: a field lookup would be ambiguous
    for c in REQUIRED_COLUMNS + OPTIONAL_COLUMNS:
        if c in schema.names:
            typ = schema.field(c).type
            # a timestamp or a boolean casts to numbers, but not to seconds or readings
            if not (pa.types.is_floating(typ) or pa.types.is_integer(typ) or pa.types.is_decimal(typ)
                    or pa.types.is_null(typ)):
                raise StreamError(f"{path}: column '{c}' is {typ}, not a number"
                                  + (" (time_s is seconds from any origin, as numbers)" if c == "time_s" else ""))

    def batches():
        wanted = [c for c in REQUIRED_COLUMNS + OPTIONAL_COLUMNS if c in schema.names]
        try:
            yield from pf.iter_batches(batch_size=BLOCK_ROWS, columns=wanted)
        except (pa.ArrowException, OSError) as exc:
            raise StreamError(f"{path}: cannot read as Parquet: {str(exc).splitlines()[0]}") from None

    return list(schema.names), batches()


_ARROW_TYPES = {"f8": "float64", "f4": "float32", "i8": "int64", "i4": "int32", "i2": "int16", "i1": "int8",
                "u8": "uint64", "u4": "uint32", "u2": "uint16", "u1": "uint8"}


def _arrow_array(values: np.ndarray, mask=None):
    """A numeric numpy column as an Arrow array (``mask``: True where the cell is empty),
    built from its buffers: ``pa.array`` of a numpy array imports pandas to check for its
    types, 0.2 s of every command's start. The same array as ``pa.array(values, mask=mask)``;
    other dtypes (bool) go that way."""
    import pyarrow as pa

    key = f"{values.dtype.kind}{values.dtype.itemsize}"
    if key not in _ARROW_TYPES or values.dtype.byteorder not in ("=", "|", "<"):
        return pa.array(values) if mask is None else pa.array(values, mask=mask)
    data = np.ascontiguousarray(values)
    n = len(data)
    validity, nulls = None, 0
    if mask is not None:
        mask = np.asarray(mask, bool)
        nulls = int(mask.sum())
        if nulls:
            validity = pa.py_buffer(np.packbits(~mask, bitorder="little"))
    return pa.Array.from_buffers(getattr(pa, _ARROW_TYPES[key])(), n, [validity, pa.py_buffer(data)], nulls)


def _arrow_strings(items):
    """A list of str as an Arrow string array, from its buffers (see :func:`_arrow_array`)."""
    import pyarrow as pa

    enc = [str(x).encode("utf-8") for x in items]
    offsets = np.zeros(len(enc) + 1, dtype=np.int32)
    if enc:
        np.cumsum([len(e) for e in enc], out=offsets[1:])
    return pa.Array.from_buffers(pa.string(), len(enc), [None, pa.py_buffer(offsets), pa.py_buffer(b"".join(enc))])


def _float_column(arr) -> np.ndarray:
    """A numeric Arrow array as float64 numpy, empty cells NaN, read from its buffers: the
    values buffer (integers converted by numpy, exact below 2^53) and the validity bitmap.
    Not through Arrow's to_numpy (which imports pandas for an array with nulls, 0.2 s of every
    command's start) nor its compute module (cast and fill_null: 0.1 s to import). Anything
    else the general way."""
    import pyarrow as pa

    if isinstance(arr, pa.ChunkedArray):
        arr = arr.combine_chunks()
    t = arr.type
    n, off = len(arr), arr.offset
    if pa.types.is_floating(t) or pa.types.is_integer(t):
        dtype = np.dtype(t.to_pandas_dtype())
        if dtype.kind not in "fiu":
            return arr.to_numpy(zero_copy_only=False).astype(float)
        bufs = arr.buffers()
        vals = np.frombuffer(bufs[1], dtype=dtype, count=n, offset=off * dtype.itemsize).astype(np.float64)
        if dtype.kind in "iu" and n and np.abs(vals).max(initial=0.0) >= 2.0 ** 53:
            raise ValueError("integers beyond 2^53 are not exact as floats")
        if arr.null_count:
            bits = np.unpackbits(np.frombuffer(bufs[0], dtype=np.uint8), bitorder="little")[off:off + n]
            vals[bits == 0] = np.nan
        return vals
    return arr.to_numpy(zero_copy_only=False).astype(float)


def _blocks_of(batches, rows: int):
    """Re-cut record batches into column dicts (float64 numpy) of exactly ``rows`` rows (the
    last one shorter), whatever sizes the reader chose; each batch becomes numpy at once, so
    the reader's own buffers are freed as it goes."""
    import pyarrow as pa

    pending, n_pending = [], 0

    def numbers(batch):
        cols = {}
        for c, arr in zip(batch.schema.names, batch.columns):
            try:
                cols[c] = _float_column(arr)
            except (TypeError, ValueError, pa.ArrowException):
                raise StreamError(f"column '{c}' is not numeric") from None
        return cols

    def cut(n):
        nonlocal pending, n_pending
        names = list(pending[0])
        joined = {c: np.concatenate([p[c] for p in pending]) if len(pending) > 1 else pending[0][c] for c in names}
        head = {c: joined[c][:n] for c in names}
        rest = {c: joined[c][n:] for c in names}
        n_pending -= n
        pending = [rest] if n_pending else []
        return head

    for b in batches:
        if b.num_rows == 0:
            continue
        pending.append(numbers(b))
        n_pending += b.num_rows
        while n_pending >= rows:
            yield cut(rows)
    if n_pending:
        yield cut(n_pending)


def read_stream(
    path,
    units: Units = Units(),
    ranges: SensorRanges = SensorRanges(),
    reference: Optional[ReferenceField] = None,
    check_units: bool = True,
) -> tuple[SensorStream, ReadReport]:
    """Read a sensor stream file (CSV or ``.parquet``) per docs/io-contract.md.

    Raises StreamError for a file that is not a stream. Returns the stream and a report whose
    warnings the caller prints (extra columns, NaN/inf readings, saturation, time gaps).
    The same as joining the blocks of :func:`iter_stream`.
    """
    blocks, report = iter_stream(path, units, ranges, reference, check_units)
    parts = list(blocks)
    return (parts[0] if len(parts) == 1 else concat_streams(parts)), report


def iter_stream(
    path,
    units: Units = Units(),
    ranges: SensorRanges = SensorRanges(),
    reference: Optional[ReferenceField] = None,
    check_units: bool = True,
    block_rows: int = None,
):
    """Read a sensor stream file block by block, for files of any length: returns (blocks,
    report), ``blocks`` an iterator of SensorStream of ``block_rows`` rows each (BLOCK_ROWS;
    the last shorter) whose concatenation is what :func:`read_stream` returns, validated as
    they are read. ``report`` is complete once the iterator is exhausted; a StreamError can
    come from any block (a bad cell far into the file).

    What is judged over the file rather than per row is judged the same way however the file
    is read: the nominal sample period (for the gap flags) and the unit checks from the first
    block, a clipped channel's extreme within each block (so a sensor that clips for one hour
    of a ten-day run is still found)."""
    path = Path(path)
    if not path.exists():
        raise StreamError(f"{path}: no such file")
    if path.is_dir():
        raise StreamError(f"{path}: is a directory, not a stream file")
    report = ReadReport()
    block_rows = int(block_rows or BLOCK_ROWS)
    if path.suffix.lower() in (".parquet", ".pq"):
        names, batches = _parquet_batches(path)
        _check_columns(path, names, report)
        line_of = None
    else:
        if os.path.getsize(path) == 0:
            raise StreamError(f"{path}: empty file (no header row)")
        names = _read_header(path)
        _check_columns(path, names, report)
        batches = _csv_batches(path, names)
        line_of = lambda i: _csv_line_of_row(path, i)  # noqa: E731

    builder = _StreamBuilder(path, units, ranges, reference, report, check_units, line_of)

    def blocks():
        try:
            for cols in _blocks_of(batches, block_rows):
                yield builder.block(cols)
        except StreamError as exc:
            text = str(exc)
            raise StreamError(text if text.startswith(str(path)) else f"{path}: {text}") from None
        if builder.n_rows == 0:
            raise StreamError(f"{path}: header only, no data rows")
        builder.finish()

    return _Primed(blocks()), report


class _Primed:
    """An iterator whose first item is read at once, so that a file whose header or first
    block is wrong fails where it is opened, before anything is written."""

    def __init__(self, it):
        self._it = iter(it)
        try:
            self._first = [next(self._it)]
        except StopIteration:
            self._first = []

    def __iter__(self):
        return self

    def __next__(self):
        if self._first:
            return self._first.pop()
        return next(self._it)


def concat_streams(parts) -> SensorStream:
    """Consecutive blocks of one stream joined into one."""
    first = parts[0]
    md = None if first.md is None else np.concatenate([p.md for p in parts])
    return SensorStream(
        time=np.concatenate([p.time for p in parts]), acc=np.concatenate([p.acc for p in parts]),
        mag=np.concatenate([p.mag for p in parts]), gyr=np.concatenate([p.gyr for p in parts]), md=md,
        flags=np.concatenate([p.flags for p in parts]), reference=first.reference, source=first.source,
        units=dict(first.units),
    )


def _csv_line_of_row(path: Path, i: int) -> int:
    """Line number in the file of data row i (0-based), counting blank lines the parser
    skipped; only called for an error or a warning."""
    with open(path, newline="", encoding="utf-8-sig") as fh:
        reader = csv.reader(fh)
        next(reader)
        k = -1
        with contextlib.suppress(csv.Error):  # the count is a courtesy: never fail on it
            for row in reader:
                if row:
                    k += 1
                    if k == i:
                        return reader.line_num
    return i + 2


def stream_from_columns(cols: dict, source="<memory>", units: Units = Units(),
                        ranges: SensorRanges = SensorRanges(), reference=None, check_units=True):
    """Validate and build a stream from a mapping of column name to array (e.g. a DataFrame)."""
    report = ReadReport()
    names = list(cols)
    _check_columns(Path(source), names, report)
    arrays = {c: np.asarray(cols[c], dtype=float) for c in REQUIRED_COLUMNS + OPTIONAL_COLUMNS if c in cols}
    n = len(arrays["time_s"])
    if n == 0:
        raise StreamError(f"{source}: header only, no data rows")
    builder = _StreamBuilder(Path(source), units, ranges, reference, report, check_units)
    parts = [builder.block({c: a[i:i + BLOCK_ROWS] for c, a in arrays.items()}) for i in range(0, n, BLOCK_ROWS)]
    builder.finish()
    return (parts[0] if len(parts) == 1 else concat_streams(parts)), report


def _stuck_at_extreme(x: np.ndarray, min_level: float) -> np.ndarray:
    """Rows whose reading sits at the channel's extreme value, the signature of a clipped
    (saturated) sensor when its range is not given: at least 3 readings at exactly the
    extreme, either 3 in a row or more of them than readings within 2 % below it (clipped
    vibration piles up at the rail; an unclipped tail thins out towards its maximum)."""
    finite = np.isfinite(x)
    if not finite.any():
        return np.zeros(x.shape, bool)
    out = np.zeros(x.shape, bool)
    typical = float(np.median(x[finite]))
    for extreme in (np.nanmax(np.where(finite, x, np.nan)), np.nanmin(np.where(finite, x, np.nan))):
        if abs(extreme) < min_level:
            continue
        if extreme == typical:
            # the channel's usual value (a steady rotation rate, a quantised steady reading):
            # a steady reading, not a clip; only a given range can flag that
            continue
        at = x == extreme
        if at.sum() < 3:
            continue
        # a run of three equal extremes in a row, or a pile-up at the extreme
        run = at[:-2] & at[1:-1] & at[2:]
        near = finite & ~at & (np.abs(x - extreme) <= 0.02 * abs(extreme))
        if run.any() or at.sum() > near.sum():
            out |= at
    return out


class _StreamBuilder:
    """Validates a stream's columns block by block and builds each block's SensorStream; the
    blocks of one file are handed in order, and :meth:`finish` writes the report's one warning
    line. line_of(i): the file line of data row i (default i + 2: one header line, no blank
    lines)."""

    def __init__(self, path, units, ranges, reference, report, check_units, line_of=None, detect_clipping=True):
        self.path, self.units, self.ranges, self.reference = path, units, ranges, reference
        self.detect_clipping = detect_clipping  # runs of equal extremes, where no full scale is given
        self.report, self.check_units = report, check_units
        self.line = line_of or (lambda i: i + 2)
        self.n_rows = 0
        self.period = None  # nominal sample period, from the first block
        self.t_last = None
        self.first = {}  # kind -> (global row, time) of its first flagged row
        self.longest_gap = 0.0

    def block(self, cols) -> SensorStream:
        path, line, units, ranges = self.path, self.line, self.units, self.ranges
        off = self.n_rows
        n = len(cols["time_s"])
        t = cols["time_s"]
        if not np.isfinite(t).all():
            i = int(np.flatnonzero(~np.isfinite(t))[0])
            raise StreamError(f"{path}: line {line(off + i)}, column 'time_s': missing or non-finite time")
        # the steps into this block's rows (the first from the previous block's last time)
        tt = t if self.t_last is None else np.concatenate([[self.t_last], t])
        dt = np.diff(tt)
        if (dt <= 0).any():
            i = int(np.flatnonzero(dt <= 0)[0]) + (1 if self.t_last is None else 0)  # row of this block
            before = float(tt[i - 1 + (0 if self.t_last is None else 1)])
            raise StreamError(
                f"{path}: line {line(off + i)}, column 'time_s': time not strictly increasing "
                f"({float(t[i])!r} after {before!r})"
            )
        acc = np.column_stack([cols[c] for c in SENSOR_COLUMNS[0:3]]) * ACCEL_UNITS[units.accel]
        mag = np.column_stack([cols[c] for c in SENSOR_COLUMNS[3:6]]) * MAG_UNITS[units.mag]
        gyr = np.column_stack([cols[c] for c in SENSOR_COLUMNS[6:9]]) * GYRO_UNITS[units.gyro]
        md = cols["md_m"] * DEPTH_UNITS[units.depth] if "md_m" in cols else None

        if self.check_units and off == 0:
            _check_unit_sizes(path, acc, mag, units)
            _check_rotation_units(path, t, mag, gyr, units)
            _check_gravity_size(path, t, acc, gyr, units)

        flags = np.zeros(n, dtype=np.uint8)
        bad = ~np.isfinite(np.hstack([acc, mag, gyr])).all(axis=1)
        flags[bad] |= FLAG_NAN
        sat = np.zeros(n, bool)
        # plausibility floors: a clip is at least this far out (a ±2 g accelerometer quantised
        # with its top code below 2 g still clips above 1.5 g)
        for arr, rng, floor in ((acc, ranges.accel, 1.5 * G_STANDARD), (mag, ranges.mag, 200.0),
                                (gyr, ranges.gyro, 10.0)):
            for k in range(3):
                x = arr[:, k]
                if rng is not None:
                    sat |= np.abs(x) >= rng * (1.0 - SATURATION_REL_TOL)
                elif self.detect_clipping:
                    sat |= _stuck_at_extreme(x, floor)
        flags[sat] |= FLAG_SATURATED
        if off == 0 and n > 2:
            self.period = float(np.median(dt))
        gap = np.zeros(n, bool)
        if self.period is not None:
            steps = dt if self.t_last is not None else np.concatenate([[0.0], dt])
            gap = steps > GAP_FACTOR * self.period
            if self.t_last is None:
                gap[0] = False
            flags[gap] |= FLAG_GAP
            if gap.any():
                self.longest_gap = max(self.longest_gap, float(steps[gap].max()))
        for kind, rows in (("nan", bad), ("sat", sat), ("gap", gap)):
            if kind not in self.first and rows.any():
                i = int(np.flatnonzero(rows)[0])
                prev = float(t[i - 1]) if i else self.t_last
                self.first[kind] = (off + i, float(t[i]), prev)
        self.report.n_nan += int(bad.sum())
        self.report.n_saturated += int(sat.sum())
        self.report.n_gap += int(gap.sum())
        self.n_rows += n
        self.t_last = float(t[-1])
        return SensorStream(
            time=t, acc=acc, mag=mag, gyr=gyr, md=md, flags=flags, reference=self.reference,
            source=str(path), units={"acc": units.accel, "mag": units.mag, "gyr": units.gyro, "md": units.depth},
        )

    def finish(self) -> None:
        """The report's one warning line for every kind of flagged row."""
        report, line = self.report, self.line
        parts = []
        if report.n_nan:
            i, ti, _ = self.first["nan"]
            parts.append(f"{report.n_nan} row(s) with NaN or inf readings, first at line {line(i)} "
                         f"(t = {ti:.6g} s), flagged 'nan_reading'")
        if report.n_saturated:
            i, ti, _ = self.first["sat"]
            parts.append(f"{report.n_saturated} row(s) with saturated readings, first at line {line(i)} "
                         f"(t = {ti:.6g} s), flagged 'saturated'")
        if report.n_gap:
            i, ti, tp = self.first["gap"]
            parts.append(f"{report.n_gap} time gap(s), first at line {line(i)} "
                         f"({tp:.6g} s to {ti:.6g} s, {ti - tp:.6g} s), longest {self.longest_gap:.6g} s, "
                         f"rows flagged 'time_gap'")
        if parts:
            report.warnings.append(f"{self.path}: " + "; ".join(parts) + "; all kept")


def _check_rotation_units(path, t, mag, gyr, units):
    """While the tool turns, the fluxgates' radial phase turns back by ω_z·dt each sample:
    their ratio tells a time base in milliseconds (1/1000), a gyro in deg/s read as rad/s
    (1/57.3) or the reverse (57.3), which no reading's size shows. Quiet where the tool does
    not turn (nothing to compare)."""
    if len(t) < 3:
        return
    dt = np.diff(t)
    w = 0.5 * (gyr[1:, 2] + gyr[:-1, 2])
    with np.errstate(invalid="ignore"):
        phi = np.arctan2(mag[:, 1], mag[:, 0])
        radial = np.hypot(mag[:, 0], mag[:, 1])
        dphi = np.mod(np.diff(phi) + np.pi, 2 * np.pi) - np.pi
        step = -w * dt
        # rows where the fluxgates see the tool turn (0.1-140° a sample)
        use = (np.isfinite(dphi) & np.isfinite(step) & (radial[1:] > 2.0) & (radial[:-1] > 2.0)
               & (np.abs(dphi) > 0.002) & (np.abs(dphi) < 2.5) & (np.abs(step) > 1e-12))
    if use.sum() < 50:
        return
    ratio = dphi[use] / step[use]
    r = float(np.median(ratio))
    if 0.5 <= r <= 2.0:
        return
    with np.errstate(divide="ignore", invalid="ignore"):
        agree = np.mean(np.abs(np.log(ratio / r)) < np.log(2.0)) if r != 0 else 0.0
    if not agree >= 0.5:
        return  # no one ratio (a tool at rest: the phase steps are the fluxgates' noise): nothing to tell
    rate = f"the fluxgates turn {r:.3g} times the gyro's angle per sample"
    if 0.0005 <= r <= 0.002:
        raise StreamError(f"{path}: column 'time_s' looks like milliseconds ({rate}); convert it to seconds")
    if 0.01 <= r <= 0.03:
        hint = "pass --gyro-unit deg/s" if units.gyro == "rad/s" else "check --gyro-unit"
        raise StreamError(f"{path}: columns gyr_x, gyr_y, gyr_z look like deg/s ({rate}); {hint}")
    if 35.0 <= r <= 90.0:
        hint = "drop --gyro-unit deg/s" if units.gyro == "deg/s" else "check --gyro-unit"
        raise StreamError(f"{path}: columns gyr_x, gyr_y, gyr_z look like rad/s already, or time_s is in "
                          f"minutes ({rate}); {hint}")
    if -2.0 <= r <= -0.5:
        raise StreamError(f"{path}: column gyr_z turns opposite to the fluxgates ({rate}); check the "
                          f"sign convention (gyr_z: the body rate about the downhole tool axis)")
    # any other ratio: a time base or a gyro unit nothing here names (µs, rpm, ...)
    raise StreamError(f"{path}: the gyro and the fluxgates disagree on how fast the tool turns ({rate}): "
                      f"time_s must be seconds and gyr_x, gyr_y, gyr_z rad/s (or --gyro-unit deg/s)")


def _check_gravity_size(path, t, acc, gyr, units):
    """The accelerometers' average over 2 s, carried through the tool's turning about its
    axis by the gyro, is gravity whatever the vibration: its size tells a unit that the median
    of single readings cannot (3 g of vibration per axis puts that near 5 g), e.g. ft/s²
    (32.2 for gravity). Quiet on short files."""
    ok = np.isfinite(acc).all(axis=1) & np.isfinite(gyr[:, 2])
    if ok.sum() < 200:
        return
    tt, a, wz = t[ok], acc[ok], gyr[ok, 2]
    theta = np.concatenate([[0.0], np.cumsum(0.5 * (wz[1:] + wz[:-1]) * np.diff(tt))])
    c, s = np.cos(theta), np.sin(theta)
    fixed = np.column_stack([c * a[:, 0] - s * a[:, 1], s * a[:, 0] + c * a[:, 1], a[:, 2]])
    k = max(10, int(round(2.0 / float(np.median(np.diff(tt))))))
    n_win = len(tt) // k
    if n_win < 3:
        return
    means = fixed[: n_win * k].reshape(n_win, k, 3).mean(axis=1)
    gm = float(np.median(np.sqrt(np.sum(means**2, axis=1))))
    if gm > 20.0:
        unit = "m/s²" if units.accel == "m/s2" else "after conversion"
        hint = "; it looks like ft/s² (32.2): convert to m/s²" if 28.0 < gm < 37.0 else ""
        raise StreamError(f"{path}: columns acc_x, acc_y, acc_z: gravity (the readings averaged over 2 s, "
                          f"through the tool's turning) is {gm:.4g} {unit}, not near 9.81 m/s²{hint}; "
                          f"check --accel-unit")


def _check_unit_sizes(path, acc, mag, units):
    """Refuse readings whose size says the unit is wrong (median over finite rows)."""
    g = np.sqrt(np.nansum(acc**2, axis=1))
    g = g[np.isfinite(g) & (g > 0)]
    if g.size:
        gm = float(np.median(g))
        if units.accel == "g" and gm > 50.0:
            # median |G| of ~5 g and more after multiplying by g: the file was in m/s² already
            # (even 3 g of vibration per axis has a median |G| near 17 m/s²)
            raise StreamError(
                f"{path}: columns acc_x, acc_y, acc_z: median |G| = {gm:.4g} m/s² after --accel-unit g, "
                f"which looks like the file is in m/s² already; drop --accel-unit g")
        if 0.3 < gm < 3.0:
            raise StreamError(
                f"{path}: columns acc_x, acc_y, acc_z: median |G| = {gm:.3g} m/s², which looks like g; "
                f"pass --accel-unit g")
        if gm > 300.0 or gm < 0.3:
            raise StreamError(
                f"{path}: columns acc_x, acc_y, acc_z: median |G| = {gm:.4g} {'m/s²' if units.accel == 'm/s2' else 'after conversion'}"
                f", not near 9.81 m/s²; check --accel-unit")
    b = np.sqrt(np.nansum(mag**2, axis=1))
    b = b[np.isfinite(b) & (b > 0)]
    if b.size:
        bm = float(np.median(b))
        if units.mag != "uT" and not (5.0 <= bm <= 500.0):
            # the hints below are for canonical input; after a conversion, question the option
            raise StreamError(
                f"{path}: columns mag_x, mag_y, mag_z: median |B| = {bm:.4g} µT after --mag-unit {units.mag}, "
                f"not an Earth field; check --mag-unit")
        if 5_000.0 < bm < 500_000.0:
            raise StreamError(
                f"{path}: columns mag_x, mag_y, mag_z: median |B| = {bm:.5g} µT, which looks like nT; "
                f"pass --mag-unit nT")
        if 0.05 < bm < 5.0:
            raise StreamError(
                f"{path}: columns mag_x, mag_y, mag_z: median |B| = {bm:.3g} µT, which looks like gauss; "
                f"pass --mag-unit gauss")
        if bm >= 500_000.0 or bm <= 0.05:
            raise StreamError(
                f"{path}: columns mag_x, mag_y, mag_z: median |B| = {bm:.4g} µT, not an Earth field; check --mag-unit")


def _write_table(columns: dict, path: Path, null_masks: Optional[dict] = None) -> None:
    """Write columns atomically (temp file then rename) as CSV or Parquet by extension, so a
    failure never leaves a partial file that looks complete. NaN in a masked column is written
    as an empty field."""
    with TableWriter(path) as out:
        out.write(columns, null_masks)


class TableWriter:
    """A table written piece by piece (CSV or Parquet by the path's extension), for results
    of any length: each ``write(columns)`` appends rows (the first fixes the columns and
    their types); the rows go to a hidden temporary that is renamed onto ``path`` when the
    writer closes without an error and removed otherwise, so a failure never leaves a
    partial file that looks complete. NaN in a column named in ``null_masks`` is written as an
    empty field. Use as a context manager."""

    def __init__(self, path):
        self.path = Path(path)
        self._stack = contextlib.ExitStack()
        self._tmp = self._stack.enter_context(atomic_path(self.path))
        self._writer = None
        self._schema = None
        self._pending, self._n_pending = [], 0
        self.rows = 0

    def write(self, columns: dict, null_masks: Optional[dict] = None) -> None:
        import pyarrow as pa

        arrays = {}
        for name, values in columns.items():
            values = np.asarray(values)
            if values.dtype == object:
                arrays[name] = _arrow_strings(values.tolist())
            else:
                arrays[name] = _arrow_array(values, null_masks.get(name) if null_masks else None)
        table = pa.table(arrays)
        if self.path.suffix.lower() in (".parquet", ".pq"):
            # whole row groups of PARQUET_ROW_GROUP rows: a row group per small piece would grow
            # the file's footer (held in memory until the end) with the run's length
            self._pending.append(table)
            self._n_pending += table.num_rows
            self.rows += table.num_rows
            if self._n_pending >= PARQUET_ROW_GROUP:
                self._flush()
            return
        self._write(table)
        self.rows += table.num_rows

    def _flush(self) -> None:
        if self._pending:
            import pyarrow as pa

            table = pa.concat_tables(self._pending) if len(self._pending) > 1 else self._pending[0]
            self._pending, self._n_pending = [], 0
            self._write(table)

    def _write(self, table) -> None:
        import pyarrow.csv as pacsv
        import pyarrow.parquet as pq

        try:
            if self._writer is None:
                self._schema = table.schema
                if self.path.suffix.lower() in (".parquet", ".pq"):
                    self._writer = pq.ParquetWriter(self._tmp, self._schema)
                else:
                    self._writer = pacsv.CSVWriter(self._tmp, self._schema,
                                                   write_options=pacsv.WriteOptions(quoting_style="none"))
            elif table.schema != self._schema:
                table = table.cast(self._schema)
            self._writer.write_table(table)
        except OSError as exc:
            raise StreamError(f"{self.path}: cannot write: {exc.strerror or exc}") from None

    def close(self, failed: bool = False) -> None:
        """Finish the file (rename it into place), or with ``failed`` remove the temporary."""
        if not failed:
            self._flush()
        if self._writer is not None:
            writer, self._writer = self._writer, None
            try:
                writer.close()
            except OSError as exc:
                self._abort()
                raise StreamError(f"{self.path}: cannot write: {exc.strerror or exc}") from None
        if failed:
            self._abort()
        else:
            self._stack.close()

    def _abort(self) -> None:
        try:
            raise _Abort()
        except _Abort:
            self._stack.__exit__(*sys.exc_info())

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            self.close()
            return False
        if self._writer is not None:
            with contextlib.suppress(Exception):
                self._writer.close()
            self._writer = None
        self._stack.__exit__(exc_type, exc, tb)
        return False


class _Abort(Exception):
    """Unwinds an atomic write without renaming its temporary."""


def _read_umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


#: the process's umask, read once (reading it means setting it)
_UMASK = _read_umask()


@contextlib.contextmanager
def atomic_path(path):
    """Write ``path`` atomically: the block writes the hidden temporary it is given, which is
    renamed onto ``path`` when the block ends and removed if it fails (a signal unwinds
    through here too), so a failure never leaves a partial file that looks complete. The
    temporary's name is unique: a stale one, or a folder of that name, is never in the way.
    Any OSError (an unwritable folder, a directory in the way, a full disk) is one
    StreamError line naming ``path``."""
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".partial", dir=path.parent)
        os.close(fd)
    except OSError as exc:
        raise StreamError(f"{path}: cannot write: {exc.strerror or exc}") from None
    tmp = Path(name)
    try:
        yield tmp
        # mkstemp makes the temporary private (0600); the result gets the mode any new
        # file of the user gets (0666 less the umask), as a plain open() would give it
        os.chmod(tmp, 0o666 & ~_UMASK)
        os.replace(tmp, path)
    except OSError as exc:
        raise StreamError(f"{path}: cannot write: {exc.strerror or exc}") from None
    finally:
        with contextlib.suppress(OSError):
            tmp.unlink()


def write_stream(stream: SensorStream, path) -> None:
    """Write a stream in canonical units (CSV or Parquet by extension)."""
    cols = {"time_s": stream.time}
    for i, c in enumerate(SENSOR_COLUMNS[0:3]):
        cols[c] = stream.acc[:, i]
    for i, c in enumerate(SENSOR_COLUMNS[3:6]):
        cols[c] = stream.mag[:, i]
    for i, c in enumerate(SENSOR_COLUMNS[6:9]):
        cols[c] = stream.gyr[:, i]
    masks = None
    if stream.md is not None:
        cols["md_m"] = stream.md
        masks = {"md_m": ~np.isfinite(stream.md)}
    _write_table(cols, Path(path), masks)


def write_table(columns: dict, path, empty_where_nan=()) -> None:
    """Write a column mapping as CSV/Parquet, NaN written empty in the named columns."""
    masks = {c: ~np.isfinite(np.asarray(columns[c], float)) for c in empty_where_nan if c in columns}
    _write_table(columns, Path(path), masks)


#: the text columns nearbit writes (a RESULT's status, a QC report's station, qc and reason):
#: read as text, so that every file nearbit writes reads back
TEXT_COLUMNS = ("status", "station", "qc", "reason", "label")


def read_table(path, required=()) -> dict:
    """Read a CSV/Parquet table of numbers (and the TEXT_COLUMNS as text) into arrays."""
    import pyarrow as pa
    import pyarrow.csv as pacsv
    import pyarrow.parquet as pq

    path = Path(path)
    if not path.exists():
        raise StreamError(f"{path}: no such file")
    if path.stat().st_size == 0:
        raise StreamError(f"{path}: empty file (no header row)")
    try:
        if path.suffix.lower() in (".parquet", ".pq"):
            table = pq.read_table(path)
        else:
            names = _read_header(path)
            seen = set()
            for i, c in enumerate(names):
                if c in seen:
                    raise StreamError(f"{path}: duplicate column '{c}' (column {i + 1} of the header)")
                seen.add(c)
            types = {c: (pa.string() if c in TEXT_COLUMNS else pa.float64()) for c in names}
            table = pacsv.read_csv(path, convert_options=pacsv.ConvertOptions(
                column_types=types, strings_can_be_null=True))
    except pa.ArrowInvalid as exc:
        text = str(exc)
        names = _read_header(path)
        for c in names:
            if f"'{c}'" in text:
                raise StreamError(_first_bad_cell(path, c, names)) from None
        raise StreamError(f"{path}: cannot parse: {text.splitlines()[0]}") from None
    missing = [c for c in required if c not in table.column_names]
    if missing:
        raise StreamError(f"{path}: missing column{'s' if len(missing) > 1 else ''} {', '.join(missing)}")
    if table.num_rows == 0:
        raise StreamError(f"{path}: header only, no data rows")
    out = {}
    for c in table.column_names:
        col = table.column(c)
        if pa.types.is_string(col.type) or pa.types.is_large_string(col.type):
            out[c] = np.array(col.fill_null("").to_pylist(), dtype=object)
        else:
            out[c] = col.to_numpy(zero_copy_only=False).astype(float)
    return out


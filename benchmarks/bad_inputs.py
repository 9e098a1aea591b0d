"""Robustness sweep: a few hundred bad inputs through every command, each answer classified.

    python benchmarks/bad_inputs.py [--quick] [--list] [--class NAME ...] [-k TEXT]
                                    [--jobs 2] [--timeout 120] [--mem-gb 8] [--keep DIR]

What it measures: how the ``nearbit`` command line answers inputs that are broken on purpose.
It first makes valid files with the package itself (a 20 s, 100 Hz simulated run that
rotates, stops and rotates again with a depth on every row: sensors CSV and Parquet, truth,
RESULT.csv + RESULT.json, stations CSV, LAS and WITSML, the QC stations file, the settings
and the scenario TOML), then damages them class by class (encodings, CSV structure, time
base, units, gross samples, options, settings TOML, scenario TOML, paths, LAS, WITSML,
stations CSV, Parquet, RESULT/truth files) and runs each case as its own ``nearbit``
process (the console script of this interpreter) in a folder of its own, ``--jobs``
at a time, each under ``ulimit -v`` (``--mem-gb``) and ``--timeout``.

Every answer is classified by the robustness contract:

* refused cleanly: exit 2 and exactly one stderr line ``nearbit: ...``; nothing written,
  the inputs unchanged;
* processed: exit 0 with a valid result: at most one stderr line, and it is
  ``nearbit: warning: ...``; per command, the result exists and is consistent: ``process``
  and ``axial`` give one row per input row (same times) and a status on each, ``ok`` only
  with all four angles, angles in range, the damaged rows flagged with the expected reason,
  RESULT.json beside (``process``; rows as in the result); ``survey`` writes stations with
  md increasing, finite numbers and angles in range, and a LAS/WITSML it reads back;
  ``simulate`` writes sensors, truth and run.json of equal length and a stream that
  ``nearbit`` reads without a NaN row; ``settings`` prints TOML; ``field`` prints no NaN;
* traceback: "Traceback" on stderr, an exit status other than 0 and 2, or no answer
  within the timeout;
* silent damage: exit 0 but the result is wrong without a word (any check above fails, an
  input modified or destroyed, a hidden or ``.partial`` temporary left behind, the content
  of an external XML entity echoed, or exit 0 without a warning for an input that is clearly
  invalid: time in ms, gyro in deg/s, an option out of its range, ...). Other breaches of the
  contract are counted here too, with their reason: exit 2 with more than one stderr line,
  a refusal that leaves an output behind, exit 0 with two warning lines.

A refusal whose one line names neither an input file nor an option of the command line is
listed as a note (not a failure). A valid input that is refused is a note too.

It prints one block per failing case (command line, the damage, first stderr lines), the
notes, then a Markdown table per class of bad input: cases, refused cleanly, processed,
tracebacks, silent damage, and the totals; the exit status is 1 if any case is a traceback
or silent damage. ``--list`` lists the cases without running them; ``--quick`` runs the
first three cases of every class. A script, not a test: the expectations are the contract's,
nothing about the current code is hard-coded.
"""
from __future__ import annotations

import argparse
import csv
import gzip
import hashlib
import io
import json
import math
import os
import re
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Optional

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _common import peak_rss_mb  # noqa: E402

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

# ---------------------------------------------------------------------------------------
# the valid starting point

BASE_SCENARIO = """\
name = "bad-inputs-base"
description = "robustness sweep base: 100 Hz, 20 s, rotate - survey stop - rotate, md on every row"
sample_rate_hz = 100.0
seed = 5
start_md_m = 1000.0
md_channel = "all"

[field]
total_ut = 53.74
dip_deg = 55.8
declination_deg = 0.0

[initial]
inclination_deg = 30.0
azimuth_deg = 120.0

[sensors.accel]
noise_ms2 = 0.005
offset_m = [0.01, 0.0]

[sensors.mag]
noise_ut = 0.05

[sensors.gyro]
noise_dps = 0.05

[[segment]]
label = "rotate 1"
duration_s = 6
inclination_deg = 32
azimuth_deg = 121
rpm = 40
vibration_g = [0.5, 0.5, 0.3]
rop_m_per_h = 1800

[[segment]]
label = "survey"
duration_s = 8
static = true

[[segment]]
label = "rotate 2"
duration_s = 6
inclination_deg = 34
azimuth_deg = 122
rpm = 40
vibration_g = [0.5, 0.5, 0.3]
rop_m_per_h = 1800
"""

REF = ["--field-ut", "53.74", "--dip-deg", "55.8"]
OFFSET = ["--accel-offset-m", "0.01,0"]
SECRET = "NEARBIT-SECRET-7f3a"  # the content of a file an XML external entity points at

REFUSED, PROCESSED, TRACEBACK, DAMAGE = "refused", "processed", "traceback", "damage"


@dataclass
class Base:
    """The valid files every case starts from."""

    dir: Path
    cols: dict  # sensors.csv columns, float arrays
    files: dict  # name -> bytes
    warnings: set = field(default_factory=set)  # warning_shape() of what the valid runs warn

    def __getitem__(self, name) -> bytes:
        return self.files[name]

    def text(self, name) -> str:
        return self.files[name].decode("utf-8")

    @property
    def n(self) -> int:
        return len(self.cols["time_s"])


def nearbit_argv() -> list:
    exe = Path(sys.executable).with_name("nearbit")
    if exe.exists():
        return [str(exe)]
    return [sys.executable, "-c", "import sys; from nearbit.cli.main import main; sys.argv[0] = 'nearbit'; main()"]


def run_nearbit(args, cwd, timeout=120.0, mem_gb=8.0):
    """(exit status or None on timeout, stdout, stderr, seconds) of one nearbit process."""
    env = dict(os.environ, LC_ALL="C.UTF-8", PYTHONIOENCODING="utf-8")
    env.pop("PYTHONWARNINGS", None)
    kb = int(mem_gb * 1024 * 1024)
    cmd = ["bash", "-c", f'ulimit -v {kb} 2>/dev/null; exec "$@"', "bash", *nearbit_argv(), *args]
    t0 = time.perf_counter()
    try:
        p = subprocess.run(cmd, cwd=cwd, capture_output=True, timeout=timeout, env=env, stdin=subprocess.DEVNULL)
        rc, out, err = p.returncode, p.stdout, p.stderr
    except subprocess.TimeoutExpired as exc:
        rc, out, err = None, exc.stdout or b"", exc.stderr or b""
    return rc, out.decode("utf-8", "replace"), err.decode("utf-8", "replace"), time.perf_counter() - t0


def build_base(d: Path) -> Base:
    import pyarrow as pa
    import pyarrow.csv as pacsv

    d.mkdir(parents=True, exist_ok=True)
    (d / "base.toml").write_text(BASE_SCENARIO)
    steps = [
        ["simulate", "base.toml", "--out", "sim"],
        ["simulate", "base.toml", "--out", "simpq", "--format", "parquet"],
        ["process", "sim/sensors.csv", "-o", "res/RESULT.csv", *REF, *OFFSET, "--dip-sigma-deg", "0"],
        ["survey", "res/RESULT.csv", "-o", "st/stations.csv", "--md-step", "1", "--quiet"],
        ["survey", "res/RESULT.csv", "-o", "st/stations.las", "--md-step", "1", "--quiet"],
        ["survey", "res/RESULT.csv", "-o", "st/stations.xml", "--md-step", "1", "--quiet"],
        ["survey", "res/RESULT.csv", "-o", "st/stops.csv", "--at-stops", "--min-stop-s", "3", "--quiet"],
        ["qc", "sim/sensors.csv", *REF, "--min-stop-s", "3", "-o", "st/qc.csv"],
        ["axial", "sim/sensors.csv", "-o", "ax/AX.csv", *REF],
        ["settings"],
        ["settings", "--method", "paper"],
    ]
    warned = set()
    for args in steps:
        rc, out, err, _ = run_nearbit(args, d)
        if rc != 0:
            raise SystemExit(f"bad_inputs: the valid base run failed: nearbit {shlex.join(args)}\n{err}")
        warned |= {warning_shape(ln) for ln in err.splitlines() if ln.startswith("nearbit: warning: ")}
        if args[0] == "settings":
            (d / ("settings_paper.toml" if "paper" in args else "settings.toml")).write_text(out)
    names = {
        "sensors.csv": "sim/sensors.csv", "truth.csv": "sim/truth.csv", "sensors.parquet": "simpq/sensors.parquet",
        "RESULT.csv": "res/RESULT.csv", "RESULT.json": "res/RESULT.json", "stations.csv": "st/stations.csv",
        "stations.las": "st/stations.las", "stations.xml": "st/stations.xml", "qc.csv": "st/qc.csv",
        "settings.toml": "settings.toml", "settings_paper.toml": "settings_paper.toml", "scenario.toml": "base.toml",
    }
    files = {k: (d / v).read_bytes() for k, v in names.items()}
    # survey's own stations CSV carries time_s (and gtf/mtf), which makes it read as a
    # per-sample RESULT; the stations cases start from its station columns only
    files["stations_own.csv"] = files["stations.csv"]
    with open(d / "st/stations.csv", newline="") as fh:
        rows = list(csv.reader(fh))
    keep = [i for i, h in enumerate(rows[0]) if h not in ("time_s", "samples")]
    files["stations.csv"] = "".join(",".join(r[i] for i in keep) + "\n" for r in rows).encode()
    # the same for qc's station report: its text columns (station, qc, reason) are no input
    files["qc_own.csv"] = files["qc.csv"]
    with open(d / "st/qc.csv", newline="") as fh:
        rows = list(csv.reader(fh))
    keep = [i for i, h in enumerate(rows[0]) if h not in ("station", "qc", "reason")]
    files["qc.csv"] = "".join(",".join(r[i] for i in keep) + "\n" for r in rows).encode()
    table = pacsv.read_csv(d / "sim/sensors.csv")
    cols = {c: table.column(c).cast(pa.float64()).to_numpy(zero_copy_only=False).astype(float)
            for c in table.column_names}
    return Base(d, cols, files, warned)


def warning_shape(line: str) -> str:
    """A warning without its paths and numbers, to tell a warning about the damage from one
    the valid file gives too."""
    return re.sub(r"\d+(\.\d+)?", "#", re.sub(r"\S*/\S*", "", line)).strip()


# ---------------------------------------------------------------------------------------
# damage helpers


def cell(x) -> str:
    if isinstance(x, str):
        return x
    x = float(x)
    return "" if math.isnan(x) else repr(x)


def csv_bytes(cols: dict, header=None, sep=",") -> bytes:
    names = list(cols)
    arrs = [cols[k] for k in names]
    out = [sep.join(header or names)]
    for i in range(len(arrs[0])):
        out.append(sep.join(cell(a[i]) for a in arrs))
    return ("\n".join(out) + "\n").encode()


def copy_cols(base: Base) -> dict:
    return {k: v.copy() for k, v in base.cols.items()}


def set_text(cols, name, i, text):
    cols[name] = cols[name].astype(object)
    cols[name][i] = text


def lines_of(b: bytes) -> list:
    return b.decode("utf-8").splitlines()


def join_lines(lines, end="\n") -> bytes:
    return (end.join(lines) + end).encode()


def sub_once(text: str, old: str, new: str, count=1) -> str:
    if old not in text:
        raise RuntimeError(f"bad_inputs: pattern {old!r} not in the base file (script out of date)")
    return text.replace(old, new, count)


def nth_tag(text: str, tag: str, n: int, value: str) -> str:
    """Replace the text of the n-th <tag ...>...</tag> (0-based)."""
    matches = list(re.finditer(rf"(<{tag}\b[^>]*>)([^<]*)(</{tag}>)", text))
    if len(matches) <= n:
        raise RuntimeError(f"bad_inputs: no {n + 1}-th <{tag}> in the base WITSML")
    m = matches[n]
    return text[:m.start(2)] + value + text[m.end(2):]


def parquet_bytes(table) -> bytes:
    import pyarrow.parquet as pq

    buf = io.BytesIO()
    pq.write_table(table, buf)
    return buf.getvalue()


def arrow_table(cols: dict, override=None):
    import pyarrow as pa

    arrays, names = [], []
    for k, v in cols.items():
        arrays.append((override or {}).get(k, pa.array(v)))
        names.append(k)
    return pa.Table.from_arrays(arrays, names=names)


# ---------------------------------------------------------------------------------------
# cases


@dataclass
class Case:
    cls: str
    name: str
    args: list  # after `nearbit`, paths relative to the case folder
    files: dict = field(default_factory=dict)  # relative path -> bytes
    expect: str = "any"  # refuse: clearly invalid (exit 0 needs a warning); accept: valid input; any
    check: str = ""  # what an exit 0 must have produced
    out: str = ""  # the output checked
    rows: Optional[int] = None  # input rows = result rows
    times: Optional[np.ndarray] = None  # input times = result times
    flag: tuple = ()  # (row indices, reasons): rows whose status must carry one of the reasons
    setup: Optional[Callable] = None  # setup(folder) after the files are written
    replaceable: tuple = ()  # files present before the run that the command may replace
    id: int = 0

    def command(self) -> str:
        return "nearbit " + shlex.join(self.args)


class Cases:
    """The case list, built from the base files."""

    def __init__(self, base: Base):
        self.b = base
        self.cases: list = []

    def add(self, case: Case):
        self.cases.append(case)
        return case

    # -- per command constructors (the file is named after what it is, the folder is the case's)
    def process(self, cls, name, data=None, opts=(), ext="csv", ref=True, offset=True, out="out/RESULT.csv",
                rows="base", times="base", **kw):
        data = self.b["sensors.csv"] if data is None else data
        inp = f"in/sensors.{ext}"
        args = ["process", inp, "-o", out] + (REF if ref else []) + (OFFSET if offset else []) + list(opts)
        if rows == "base":
            rows = self.b.n
        if isinstance(times, str) and times == "base":
            times = self.b.cols["time_s"]
        return self.add(Case(cls, name, args, {inp: data}, check="result", out=out, rows=rows, times=times, **kw))

    def stream(self, cls, name, cols, opts=(), flag_rows=(), reasons=(), cmd="process", **kw):
        """A case from damaged columns: rows, times and flagged rows follow the damage."""
        data = csv_bytes(cols)
        t = cols["time_s"]
        times = None if t.dtype == object else t
        flag = (tuple(int(i) for i in flag_rows), tuple(reasons)) if len(flag_rows) else ()
        if cmd == "process":
            return self.process(cls, name, data, opts, rows=len(t), times=times, flag=flag, **kw)
        if cmd == "axial":
            return self.axial(cls, name, data, opts, rows=len(t), times=times, flag=flag, **kw)
        return self.qc(cls, name, data, opts, **kw)

    def qc(self, cls, name, data=None, opts=(), ext="csv", ref=True, **kw):
        data = self.b["sensors.csv"] if data is None else data
        inp = f"in/sensors.{ext}"
        args = ["qc", inp] + (REF if ref else []) + ["--min-stop-s", "3"] + list(opts)
        out = ""
        if "-o" in opts:
            out = list(opts)[list(opts).index("-o") + 1]
        return self.add(Case(cls, name, args, {inp: data}, check="qc", out=out, **kw))

    def qc_stations(self, cls, name, data, ext="csv", opts=(), **kw):
        inp = f"in/stations.{ext}"
        return self.add(Case(cls, name, ["qc", inp, *REF, *opts], {inp: data}, check="qc", **kw))

    def axial(self, cls, name, data=None, opts=(), ext="csv", ref=True, out="out/AX.csv", rows="base",
              times="base", **kw):
        data = self.b["sensors.csv"] if data is None else data
        inp = f"in/sensors.{ext}"
        args = ["axial", inp, "-o", out] + (REF if ref else []) + list(opts)
        if rows == "base":
            rows = self.b.n
        if isinstance(times, str) and times == "base":
            times = self.b.cols["time_s"]
        return self.add(Case(cls, name, args, {inp: data}, check="axial", out=out, rows=rows, times=times, **kw))

    def survey(self, cls, name, data, ext, opts=None, out="out/st.csv", **kw):
        inp = f"in/input.{ext}"
        opts = ["--quiet"] if opts is None else list(opts)
        return self.add(Case(cls, name, ["survey", inp, "-o", out, *opts], {inp: data}, check="survey", out=out, **kw))

    def evaluate(self, cls, name, result=None, truth=None, opts=(), rext="csv", text="csv", **kw):
        result = self.b["RESULT.csv"] if result is None else result
        truth = self.b["truth.csv"] if truth is None else truth
        r, t = f"in/RESULT.{rext}", f"in/truth.{text}"
        return self.add(Case(cls, name, ["evaluate", r, t, *opts], {r: result, t: truth}, check="evaluate", **kw))

    def simulate(self, cls, name, toml=None, opts=(), **kw):
        toml = self.b.text("scenario.toml") if toml is None else toml
        data = toml if isinstance(toml, bytes) else toml.encode()
        return self.add(Case(cls, name, ["simulate", "in/scenario.toml", "--out", "out", *opts],
                             {"in/scenario.toml": data}, check="simulate", out="out", **kw))

    def config(self, cls, name, toml, method=None, **kw):
        data = toml if isinstance(toml, bytes) else toml.encode()
        opts = ["--config", "in/settings.toml"] + (["--method", method] if method else [])
        c = self.process(cls, name, opts=opts, **kw)
        c.files["in/settings.toml"] = data
        return c


def build_cases(b: Base) -> list:
    C = Cases(b)
    n = b.n
    csv0 = b["sensors.csv"]
    L = lines_of(csv0)
    header = L[0]
    names = [h.strip('"') for h in header.split(",")]

    # ------------------------------------------------------------------ encodings
    k = "encodings"
    text = csv0.decode()
    C.process(k, "gzip file renamed .csv", gzip.compress(csv0), expect="refuse")
    C.process(k, "UTF-16 LE with BOM", b"\xff\xfe" + text.encode("utf-16-le"), expect="refuse")
    C.process(k, "UTF-16 BE with BOM", b"\xfe\xff" + text.encode("utf-16-be"), expect="refuse")
    C.process(k, "UTF-16 LE without BOM", text.encode("utf-16-le"), expect="refuse")
    C.process(k, "UTF-8 BOM (valid)", b"\xef\xbb\xbf" + csv0, expect="accept")
    C.process(k, "latin-1 byte in the header (extra column 'temp_\\xb0C')",
              join_lines([header + ',"temp_\xb0C"'] + [x + ",25" for x in L[1:]]).replace(b"\xc2\xb0", b"\xb0"),
              expect="refuse")
    C.process(k, "latin-1 byte in data row 1500", join_lines(L[:1501]).rstrip(b"\n") + b"\xe9\n"
              + join_lines(L[1501:]), expect="refuse")
    rng = np.random.default_rng(7)
    C.process(k, "binary garbage (8 KiB random)", rng.integers(0, 256, 8192, dtype=np.uint8).tobytes(), expect="refuse")
    C.process(k, "NUL bytes in the middle", csv0[:len(csv0) // 2] + b"\x00" * 64 + csv0[len(csv0) // 2:], expect="refuse")
    C.process(k, "empty file", b"", expect="refuse")
    C.process(k, "header only (with line end)", (header + "\n").encode(), expect="refuse")
    C.process(k, "header only (no line end)", header.encode(), expect="refuse")
    C.process(k, "a single line end", b"\n", expect="refuse")
    C.process(k, "whitespace only", b"   \n\t\n  \n", expect="refuse")
    C.process(k, "CRLF line ends (valid)", join_lines(L, "\r\n"), expect="accept")
    C.process(k, "CR-only line ends", join_lines(L, "\r"))
    C.qc(k, "qc: gzip file renamed .csv", gzip.compress(csv0), expect="refuse")
    C.axial(k, "axial: UTF-16 LE with BOM", b"\xff\xfe" + text.encode("utf-16-le"), expect="refuse")
    C.evaluate(k, "evaluate: latin-1 byte in RESULT", b["RESULT.csv"].replace(b"warm_up", b"warm\xe9up", 1),
               expect="refuse")
    C.evaluate(k, "evaluate: TRUTH is binary garbage", truth=rng.integers(0, 256, 4096, dtype=np.uint8).tobytes(),
               expect="refuse")
    C.survey(k, "survey: stations CSV in UTF-16", b"\xff\xfe" + b["stations.csv"].decode().encode("utf-16-le"), "csv",
             expect="refuse")
    C.survey(k, "survey: stations CSV gzip-compressed", gzip.compress(b["stations.csv"]), "csv", expect="refuse")
    C.survey(k, "survey: RESULT with NUL bytes", b["RESULT.csv"][:5000] + b"\x00\x00" + b["RESULT.csv"][5000:], "csv",
             ["--md-step", "1", "--quiet"], expect="refuse")
    C.qc_stations(k, "qc: stations CSV with a latin-1 byte", b["qc_own.csv"].replace(b"stop 1", b"stop\xa01"),
                  expect="refuse")

    # ------------------------------------------------------------------ CSV structure
    k = "csv structure"

    def drop_col(name):
        i = names.index(name)
        return join_lines([",".join(x for j, x in enumerate(r.split(",")) if j != i) for r in L])

    C.process(k, "missing column acc_z", drop_col("acc_z"), expect="refuse")
    C.process(k, "missing column time_s", drop_col("time_s"), expect="refuse")
    C.process(k, "duplicate column gyr_x", join_lines([header.replace('"gyr_y"', '"gyr_x"')] + L[1:]), expect="refuse")
    C.process(k, "semicolon separator", join_lines([r.replace(",", ";") for r in L]), expect="refuse")
    C.process(k, "tab separator", join_lines([r.replace(",", "\t") for r in L]), expect="refuse")
    C.process(k, "space separator", join_lines([r.replace(",", " ") for r in L]), expect="refuse")
    rag = list(L)
    rag[1001] = ",".join(rag[1001].split(",")[:-2])
    C.process(k, "ragged row: line 1002 two fields short", join_lines(rag), expect="refuse")
    rag = list(L)
    rag[1001] = rag[1001] + ",0.5"
    C.process(k, "ragged row: line 1002 one field long", join_lines(rag), expect="refuse")
    bad = list(L)
    parts = bad[701].split(",")
    parts[7] = "abc"
    bad[701] = ",".join(parts)
    C.process(k, "non-numeric cell 'abc' in gyr_x, line 702", join_lines(bad), expect="refuse")
    bad = list(L)
    parts = bad[301].split(",")
    parts[0] = "3.00s"
    bad[301] = ",".join(parts)
    C.process(k, "non-numeric time '3.00s', line 302", join_lines(bad), expect="refuse")
    bad = list(L)
    parts = bad[401].split(",")
    parts[1] = parts[1].replace(".", ",", 1)
    bad[401] = ",".join(parts)
    C.process(k, "decimal comma in acc_x, line 402", join_lines(bad), expect="refuse")
    C.process(k, "every cell quoted (valid)", join_lines([header] + [",".join(f'"{x}"' for x in r.split(","))
                                                                     for r in L[1:]]), expect="accept")
    C.process(k, "header names padded with spaces (valid)", join_lines([", ".join(names)] + L[1:]), expect="accept")
    blank = L[:600] + ["", "", ""] + L[600:]
    C.process(k, "three blank lines in the middle (valid)", join_lines(blank), expect="accept")
    C.process(k, "blank lines at the end (valid)", join_lines(L + ["", ""]), expect="accept")
    c = copy_cols(b)
    c["acc_x"][500] = np.nan
    C.stream(k, "empty cell in acc_x, line 502 (flagged)", c, flag_rows=[500], reasons=["nan_reading"], expect="accept")
    C.process(k, "extra column 'temperature' (warning)", join_lines([header + ",temperature"] + [r + ",25.0" for r in L[1:]]),
              expect="accept")
    order = [names.index(x) for x in reversed(names)]
    C.process(k, "columns in reverse order (valid)",
              join_lines([",".join(r.split(",")[j] for j in order) for r in L]), expect="accept")
    C.process(k, "trailing comma on every line, header too", join_lines([r + "," for r in L]))
    C.process(k, "trailing comma on the data rows only", join_lines([header] + [r + "," for r in L[1:]]),
              expect="refuse")
    C.process(k, "header repeated in the middle (two files concatenated)", join_lines(L + L), expect="refuse")
    C.process(k, "Excel 'sep=,' first line", join_lines(["sep=,"] + L), expect="refuse")
    C.process(k, "comment line '# nearbit' above the header", join_lines(["# nearbit"] + L), expect="refuse")
    bad = list(L)
    bad[900] = '"' + bad[900]
    C.process(k, "unterminated quote, line 901", join_lines(bad), expect="refuse")
    C.process(k, "upper-case header TIME_S, ACC_X, ...", join_lines([header.upper()] + L[1:]), expect="refuse")
    C.process(k, "no header row (data only)", join_lines(L[1:]), expect="refuse")
    C.qc(k, "qc: missing column mag_y", drop_col("mag_y"), expect="refuse")
    C.axial(k, "axial: semicolon separator", join_lines([r.replace(",", ";") for r in L]), expect="refuse")
    rl = lines_of(b["RESULT.csv"])
    rl[40] = ",".join(rl[40].split(",")[:3])
    C.evaluate(k, "evaluate: ragged RESULT row, line 41", join_lines(rl), expect="refuse")
    C.survey(k, "survey: stations CSV semicolon-separated",
             join_lines([r.replace(",", ";") for r in lines_of(b["stations.csv"])]), "csv", expect="refuse")
    sl = lines_of(b["stations.csv"])
    ai = [h.strip('"') for h in sl[0].split(",")].index("azi_deg")
    C.survey(k, "survey: stations CSV without azi_deg",
             join_lines([",".join(x for j, x in enumerate(r.split(",")) if j != ai) for r in sl]), "csv", expect="refuse")

    # ------------------------------------------------------------------ time base
    k = "time base"
    c = copy_cols(b)
    c["time_s"][[900, 901]] = c["time_s"][[901, 900]]
    C.stream(k, "two rows swapped (time not increasing)", c, expect="refuse")
    c = copy_cols(b)
    c["time_s"][1200] = c["time_s"][1199]
    C.stream(k, "duplicate timestamp, line 1202", c, expect="refuse")
    c = copy_cols(b)
    c["time_s"] = c["time_s"] * 1000.0
    C.stream(k, "time in milliseconds", c, expect="refuse")
    c = copy_cols(b)
    c["time_s"] = c["time_s"] * 1e6
    C.stream(k, "time in microseconds", c, expect="refuse")
    c = copy_cols(b)
    c["time_s"] = c["time_s"] / 60.0
    C.stream(k, "time in minutes", c, expect="refuse")
    rng = np.random.default_rng(11)
    c = copy_cols(b)
    c["time_s"] = c["time_s"] + rng.uniform(-0.003, 0.003, n)
    C.stream(k, "timestamps jittered by ±30 % of a step (valid)", c, expect="accept")
    c = copy_cols(b)
    c["time_s"] = c["time_s"] + rng.uniform(-0.0045, 0.0045, n)
    C.stream(k, "timestamps jittered by ±45 % of a step (valid)", c, expect="accept")
    keep = np.r_[0:1000, 1020:n]
    c = {kk: v[keep] for kk, v in copy_cols(b).items()}
    C.stream(k, "20 samples dropped after row 1000 (flagged)", c, flag_rows=[1000], reasons=["time_gap"], expect="accept")
    keep = np.r_[0:1000, 1001:n]
    c = {kk: v[keep] for kk, v in copy_cols(b).items()}
    C.stream(k, "one sample dropped (valid)", c, expect="accept")
    keep = np.r_[0:1000, 1000 + np.flatnonzero(np.arange(n - 1000) % 3 != 2)]
    c = {kk: v[keep] for kk, v in copy_cols(b).items()}
    C.stream(k, "every third sample dropped in the second half", c)
    c = copy_cols(b)
    c["time_s"][1500:] += 3600.0
    C.stream(k, "a one-hour gap at row 1500 (flagged)", c, flag_rows=[1500], reasons=["time_gap"], expect="accept")
    for m in (1, 2, 3):
        c = {kk: v[:m] for kk, v in copy_cols(b).items()}
        C.stream(k, f"{m} row(s) only", c)
    c = copy_cols(b)
    c["time_s"] = c["time_s"] + 1.7e9
    C.stream(k, "epoch seconds (t0 = 1.7e9, valid)", c, expect="accept")
    c = copy_cols(b)
    c["time_s"] = c["time_s"] - 100.0
    C.stream(k, "negative start time (valid)", c, expect="accept")
    c = {kk: v[::-1].copy() for kk, v in copy_cols(b).items()}
    C.stream(k, "rows in reverse order", c, expect="refuse")
    c = copy_cols(b)
    c["time_s"][700] = np.nan
    C.stream(k, "empty time cell, line 702", c, expect="refuse")
    c = copy_cols(b)
    set_text(c, "time_s", n - 1, "inf")
    C.stream(k, "time 'inf' on the last row", c, expect="refuse")
    c = copy_cols(b)
    c["time_s"][:] = 0.0
    C.stream(k, "every time 0", c, expect="refuse")
    c = copy_cols(b)
    c["time_s"][1000:] = c["time_s"][1000] + (c["time_s"][1000:] - c["time_s"][1000]) * 2.0
    C.stream(k, "sample rate halves at row 1000 (time stretched)", c)
    c = copy_cols(b)
    c["time_s"] = c["time_s"] * 1000.0
    C.stream(k, "qc: time in milliseconds", c, cmd="qc", expect="refuse")
    C.stream(k, "axial: time in milliseconds", c, cmd="axial", expect="refuse")
    c = copy_cols(b)
    c["time_s"][1200] = c["time_s"][1199]
    C.stream(k, "axial: duplicate timestamp", c, cmd="axial", expect="refuse")
    c = copy_cols(b)
    c["time_s"][[900, 901]] = c["time_s"][[901, 900]]
    C.stream(k, "qc: two rows swapped", c, cmd="qc", expect="refuse")

    # ------------------------------------------------------------------ units
    k = "units"

    def scaled(group, factor, sign_z=1.0):
        c = copy_cols(b)
        for ax in "xyz":
            c[f"{group}_{ax}"] = c[f"{group}_{ax}"] * factor
        if sign_z != 1.0:
            c[f"{group}_z"] = c[f"{group}_z"] * sign_z
        return c

    deg = 180.0 / np.pi
    C.stream(k, "gyro in deg/s, no --gyro-unit", scaled("gyr", deg), expect="refuse")
    C.stream(k, "gyro in deg/s with --gyro-unit deg/s (valid)", scaled("gyr", deg), ["--gyro-unit", "deg/s"],
             expect="accept")
    C.stream(k, "gyro in rad/s with --gyro-unit deg/s", scaled("gyr", 1.0), ["--gyro-unit", "deg/s"], expect="refuse")
    C.stream(k, "gyro in rpm", scaled("gyr", 60.0 / (2 * np.pi)), expect="refuse")
    C.stream(k, "gyr_z sign flipped", scaled("gyr", 1.0, -1.0), expect="refuse")
    g0 = 9.80665
    C.stream(k, "acc in g, no --accel-unit", scaled("acc", 1 / g0), expect="refuse")
    C.stream(k, "acc in g with --accel-unit g (valid)", scaled("acc", 1 / g0), ["--accel-unit", "g"], expect="accept")
    C.stream(k, "acc in m/s² with --accel-unit g", scaled("acc", 1.0), ["--accel-unit", "g"], expect="refuse")
    C.stream(k, "acc in mg", scaled("acc", 1000 / g0), expect="refuse")
    C.stream(k, "acc in ft/s²", scaled("acc", 1 / 0.3048), expect="refuse")
    C.stream(k, "mag in nT, no --mag-unit", scaled("mag", 1000.0), expect="refuse")
    C.stream(k, "mag in nT with --mag-unit nT (valid)", scaled("mag", 1000.0), ["--mag-unit", "nT"], expect="accept")
    C.stream(k, "mag in gauss, no --mag-unit", scaled("mag", 0.01), expect="refuse")
    C.stream(k, "mag in gauss with --mag-unit gauss (valid)", scaled("mag", 0.01), ["--mag-unit", "gauss"],
             expect="accept")
    C.stream(k, "mag in µT with --mag-unit nT", scaled("mag", 1.0), ["--mag-unit", "nT"], expect="refuse")
    C.stream(k, "mag in µT with --mag-unit gauss", scaled("mag", 1.0), ["--mag-unit", "gauss"], expect="refuse")
    C.stream(k, "mag in mT", scaled("mag", 0.001), expect="refuse")
    c = copy_cols(b)
    c["md_m"] = c["md_m"] / 0.3048
    C.stream(k, "md in ft with --depth-unit ft (valid)", c, ["--depth-unit", "ft"], expect="accept")
    C.stream(k, "qc: gyro in deg/s", scaled("gyr", deg), cmd="qc", expect="refuse")
    C.stream(k, "qc: mag in gauss", scaled("mag", 0.01), cmd="qc", expect="refuse")
    C.stream(k, "axial: acc in g", scaled("acc", 1 / g0), cmd="axial", expect="refuse")
    C.stream(k, "axial: mag in nT", scaled("mag", 1000.0), cmd="axial", expect="refuse")

    # ------------------------------------------------------------------ gross samples
    k = "gross samples"
    OUT = ["outlier", "saturated"]

    def one(col, i, v):
        c = copy_cols(b)
        c[col][i] = v
        return c

    C.stream(k, "acc_x = 1e12 at row 800", one("acc_x", 800, 1e12), flag_rows=[800], reasons=OUT, expect="accept")
    C.stream(k, "mag_y = 1e308 at row 900", one("mag_y", 900, 1e308), flag_rows=[900], reasons=OUT, expect="accept")
    C.stream(k, "acc_z = -1e308 at row 950", one("acc_z", 950, -1e308), flag_rows=[950], reasons=OUT, expect="accept")
    C.stream(k, "gyr_z = 1e12 at row 1000", one("gyr_z", 1000, 1e12), flag_rows=[1000], reasons=OUT, expect="accept")
    c = copy_cols(b)
    set_text(c, "acc_x", 1050, "inf")
    C.stream(k, "acc_x = inf at row 1050", c, flag_rows=[1050], reasons=["nan_reading"], expect="accept")
    c = copy_cols(b)
    set_text(c, "mag_x", 1060, "-inf")
    C.stream(k, "mag_x = -inf at row 1060", c, flag_rows=[1060], reasons=["nan_reading"], expect="accept")
    c = copy_cols(b)
    for s in ("acc", "mag", "gyr"):
        for ax in "xyz":
            c[f"{s}_{ax}"][1200] = np.nan
    C.stream(k, "every reading empty at row 1200", c, flag_rows=[1200], reasons=["nan_reading"], expect="accept")
    c = copy_cols(b)
    for ax in "xyz":
        set_text(c, f"gyr_{ax}", 1210, "NaN")
    C.stream(k, "gyro 'NaN' text at row 1210", c, flag_rows=[1210], reasons=["nan_reading"], expect="accept")
    c = copy_cols(b)
    c["mag_z"][1300:1350] = np.nan
    C.stream(k, "50 NaN rows of mag_z from row 1300", c, flag_rows=range(1300, 1350), reasons=["nan_reading"],
             expect="accept")
    c = copy_cols(b)
    for ax in "xyz":
        c[f"acc_{ax}"][1400] = 0.0
    C.stream(k, "acc triad all zero at row 1400", c, flag_rows=[1400], reasons=["outlier"], expect="accept")
    c = copy_cols(b)
    for ax in "xyz":
        c[f"mag_{ax}"][1410] = 0.0
    C.stream(k, "mag triad all zero at row 1410", c, flag_rows=[1410], reasons=["outlier"], expect="accept")
    c = copy_cols(b)
    for ax in "xyz":
        c[f"gyr_{ax}"][1420] = 0.0
    C.stream(k, "gyro triad all zero at row 1420", c, expect="accept")
    c = copy_cols(b)
    for ax in "xyz":
        c[f"acc_{ax}"][1500:1800] = c[f"acc_{ax}"][1500]
    C.stream(k, "accelerometer stuck for 300 rows while rotating", c)
    c = copy_cols(b)
    for ax in "xyz":
        c[f"mag_{ax}"][1500:1800] = c[f"mag_{ax}"][1500]
    C.stream(k, "fluxgates stuck for 300 rows while rotating", c)
    c = copy_cols(b)
    for ax in "xyz":
        c[f"gyr_{ax}"][1500:1800] = c[f"gyr_{ax}"][1500]
    C.stream(k, "gyro stuck for 300 rows while rotating", c)
    c = copy_cols(b)
    lim = 1.6 * g0
    clipped = set()
    for ax in "xyz":
        x = c[f"acc_{ax}"]
        clipped |= set(np.flatnonzero(np.abs(x) >= lim).tolist())
        c[f"acc_{ax}"] = np.clip(x, -lim, lim)
    clipped = sorted(clipped)
    C.stream(k, f"accelerometers clipped at ±1.6 g ({len(clipped)} rows)", c)
    C.stream(k, "the same, with --accel-range-g 1.6 (flagged)", c, ["--accel-range-g", "1.6"], flag_rows=clipped,
             reasons=["saturated"], expect="accept")
    c = copy_cols(b)
    for ax in "xyz":
        c[f"mag_{ax}"][:] = np.nan
    C.stream(k, "dead magnetometer: every mag cell empty", c, flag_rows=[1000], reasons=["nan_reading"])
    c = copy_cols(b)
    for s in ("acc", "mag", "gyr"):
        for ax in "xyz":
            c[f"{s}_{ax}"][:] = np.nan
    C.stream(k, "every reading empty", c)
    c = copy_cols(b)
    c["acc_y"][1::2] = np.nan
    C.stream(k, "every other acc_y empty", c, flag_rows=[1001], reasons=["nan_reading"])
    c = copy_cols(b)
    idx = np.arange(600, n, 97)
    c["mag_x"][idx] = 1e12
    C.stream(k, f"1e12 spikes in mag_x on {len(idx)} rows", c, flag_rows=idx, reasons=OUT, expect="accept")
    c = copy_cols(b)
    c["acc_x"][idx] = 5e-324
    C.stream(k, "denormal 5e-324 in acc_x", c, expect="accept")
    c = one("md_m", 1100, 1e12)
    C.stream(k, "md_m = 1e12 at row 1100", c)
    c = copy_cols(b)
    c["md_m"][1000:1100] = np.nan
    C.stream(k, "md_m empty on 100 rows (valid)", c, expect="accept")
    c = copy_cols(b)
    c["md_m"] = -c["md_m"]
    C.stream(k, "md_m negative", c)
    c = copy_cols(b)
    c["mag_x"][:] = 1e308
    C.stream(k, "mag_x = 1e308 on every row", c, expect="refuse")
    c = copy_cols(b)
    c["acc_x"][800] = 1e12
    for ax in "xyz":
        c[f"mag_{ax}"][1410] = 0.0
    c["gyr_y"][1200] = np.nan
    for m in ("paper", "direct", "nearbit-offline"):
        C.stream(k, f"--method {m}: 1e12, zero triad, NaN", c, ["--method", m], flag_rows=[800, 1410, 1200],
                 reasons=OUT + ["nan_reading"], expect="accept")
    C.stream(k, "axial: 1e12, zero triad, NaN", c, cmd="axial", flag_rows=[800, 1410, 1200],
             reasons=OUT + ["nan_reading", "no_estimate"], expect="accept")
    C.stream(k, "qc: 1e12, zero triad, NaN", c, cmd="qc", expect="accept")
    c = copy_cols(b)
    c["mag_y"][1000:1100] = 1e308
    C.stream(k, "qc: mag_y = 1e308 on 100 rows", c, cmd="qc", expect="accept")

    # ------------------------------------------------------------------ options
    k = "options"
    V = ["nan", "inf", "-1", "0", "1e9", "abc"]

    def inside(lo, hi, lo_in=True, hi_in=True, anyset=()):
        def f(v):
            if v in anyset:
                return "any"
            try:
                x = float(v)
            except ValueError:
                return "refuse"
            ok = math.isfinite(x) and (x >= lo if lo_in else x > lo) and (x <= hi if hi_in else x < hi)
            return "accept" if ok else "refuse"
        return f

    SITE = ["--lat", "39", "--lon", "117", "--date", "2024-06-01"]
    proc_opts = [
        ("--field-ut", inside(20, 70), ["--dip-deg", "55.8"]),
        ("--dip-deg", inside(-90, 90), ["--field-ut", "53.74"]),
        ("--declination-deg", inside(-180, 180), REF),
        ("--gravity", inside(9.7, 9.9), REF),
        ("--accel-range-g", inside(0, 1000, False), REF),
        ("--mag-range-ut", inside(0, 10000, False), REF),
        ("--gyro-range-dps", inside(0, 100000, False), REF),
        ("--dip-sigma-deg", inside(0, 10), REF),
        ("--alt-m", inside(-20000, 20000), SITE),
        ("--lat", inside(-90, 90), ["--lon", "117", "--date", "2024-06-01"]),
        ("--lon", inside(-180, 180, anyset=("1e9",)), ["--lat", "39", "--date", "2024-06-01"]),
    ]
    for opt, rule, ref in proc_opts:
        for v in V:
            C.process(k, f"process {opt} {v}", opts=ref + [opt, v], ref=False, expect=rule(v))
    for v in V:
        C.process(k, f"process --accel-offset-m {v},0", opts=["--accel-offset-m", f"{v},0"],
                  expect=inside(-0.5, 0.5)(v))
    C.process(k, "process --accel-offset-m 0.01 (one number)", opts=["--accel-offset-m", "0.01"], expect="refuse")
    C.process(k, "process --accel-offset-m 0,0,0 (three numbers)", opts=["--accel-offset-m", "0,0,0"], expect="refuse")
    for d in ("2024-13-40", "1850-01-01", "abc", "2024-02-30"):
        C.process(k, f"process --date {d}", opts=["--lat", "39", "--lon", "117", "--date", d], ref=False,
                  expect="refuse")
    C.process(k, "process --method kalman", opts=["--method", "kalman"], expect="refuse")
    C.process(k, "process --model wmm --date 1990-01-01 (outside WMM)",
              opts=["--lat", "39", "--lon", "117", "--date", "1990-01-01", "--model", "wmm"], ref=False,
              expect="refuse")
    C.process(k, "process --field-ut 53740 (nT given as µT)", opts=["--field-ut", "53740", "--dip-deg", "55.8"],
              ref=False, expect="refuse")
    pos = inside(0, float("inf"), False, anyset=("1e9",))
    qc_opts = [("--gravity-tol-mg", pos), ("--field-tol-nt", pos), ("--dip-tol-deg", inside(0, 90, False)),
               ("--window-s", inside(0, 1e6, False)), ("--min-stop-s", inside(0, 1e6, False))]
    for opt, rule in qc_opts:
        for v in V:
            C.qc(k, f"qc {opt} {v}", opts=[opt, v], expect=rule(v))
    for v in V:
        C.axial(k, f"axial --geometry-limit {v}", opts=["--geometry-limit", v], expect=inside(0, 1, False)(v))
    st = b["stations.csv"]
    res = b["RESULT.csv"]
    for v in V:
        C.survey(k, f"survey --md-step {v} (RESULT)", res, "csv", ["--md-step", v, "--quiet"],
                 expect=inside(0, 1e5, False, anyset=("1e9",))(v))
    for v in V:
        C.survey(k, f"survey --at-stops --min-stop-s {v} (RESULT)", res, "csv", ["--at-stops", "--min-stop-s", v, "--quiet"],
                 expect=inside(0, 1e6, False)(v))
    for v in V:
        C.survey(k, f"survey --section-azimuth-deg {v}", st, "csv", ["--section-azimuth-deg", v, "--quiet"],
                 expect=inside(-360, 360, anyset=("1e9",))(v))
    for v in V:
        C.survey(k, f"survey --convergence-deg {v}", st, "csv", ["--convergence-deg", v, "--quiet"],
                 expect=inside(-10, 10)(v))
    for v in V:
        C.survey(k, f"survey --tie-in {v},0,0,0", st, "csv", ["--tie-in", f"{v},0,0,0", "--quiet"],
                 expect="refuse" if v in ("nan", "inf", "abc") else "any")
    C.survey(k, "survey --tie-in 900,0,0,0,190,0 (inclination 190)", st, "csv",
             ["--tie-in", "900,0,0,0,190,0", "--quiet"], expect="refuse")
    C.survey(k, "survey --tie-in 0,0,0 (three numbers)", st, "csv", ["--tie-in", "0,0,0", "--quiet"], expect="refuse")
    for v in V:
        C.evaluate(k, f"evaluate --settle-s {v}", opts=["--settle-s", v], expect=inside(0, 1e9)(v))
    for v in V:
        C.simulate(k, f"simulate --duration-s {v}", opts=["--duration-s", v],
                   expect=inside(0, 1e12, False, anyset=("inf",))(v))
    for v in ("-1", "0", "1e9", "18446744073709551616", "abc"):
        C.simulate(k, f"simulate --seed {v}", opts=["--seed", v],
                   expect={"-1": "any", "0": "accept", "18446744073709551616": "any"}.get(v, "refuse"))
    fopts = [("--lat", inside(-90, 90)), ("--lon", inside(-180, 360)), ("--alt-m", inside(-20000, 1e6)),
             ("--central-meridian-deg", inside(-180, 180))]
    for opt, rule in fopts:
        for v in V:
            base_args = {"--lat": "39", "--lon": "117", "--date": "2024-06-01"}
            base_args[opt] = v
            args = ["field"] + [x for kv in base_args.items() for x in kv]
            C.add(Case(k, f"field {opt} {v}", args, check="field", expect=rule(v)))

    # ------------------------------------------------------------------ settings TOML
    k = "settings TOML"
    C.config(k, "the printed nearbit defaults (valid)", b["settings.toml"], expect="accept")
    C.config(k, "the printed paper defaults with --method paper (valid)", b["settings_paper.toml"], "paper",
             expect="accept")
    C.config(k, "empty file (valid)", b"", expect="accept")
    C.config(k, "kf1.gyro_noise_dps = \"high\" (string for a number)", '[nearbit.kf1]\ngyro_noise_dps = "high"\n',
             expect="refuse")
    C.config(k, "kf1.mag_noise_ut = true (bool for a number)", "[nearbit.kf1]\nmag_noise_ut = true\n", expect="refuse")
    C.config(k, "kf1.mag_noise_ut = [1, 2] (array for a number)", "[nearbit.kf1]\nmag_noise_ut = [1, 2]\n",
             expect="refuse")
    C.config(k, "use_kf3 = \"yes\"", '[nearbit]\nuse_kf3 = "yes"\n', expect="refuse")
    C.config(k, "unknown key kf1.gyro_nosie_dps", "[nearbit.kf1]\ngyro_nosie_dps = 0.1\n", expect="refuse")
    C.config(k, "unknown key in [nearbit]", "[nearbit]\nfoo = 1\n", expect="refuse")
    C.config(k, "unknown table [nearbit.kf9]", "[nearbit.kf9]\nx = 1\n", expect="refuse")
    C.config(k, "unknown method table [kalman]", "[kalman]\nx = 1\n", expect="refuse")
    C.config(k, "[paper] table with --method nearbit", "[paper.kf1]\ngyro_noise_dps = 0.1\n", expect="refuse")
    C.config(k, "[nearbit] table with --method paper", "[nearbit.kf1]\ngyro_noise_dps = 0.1\n", "paper",
             expect="refuse")
    C.config(k, "[nearbit] table with --method direct", "[nearbit.kf1]\ngyro_noise_dps = 0.1\n", "direct",
             expect="refuse")
    C.config(k, "kf1.gyro_noise_dps = -1", "[nearbit.kf1]\ngyro_noise_dps = -1.0\n", expect="refuse")
    C.config(k, "kf1.mag_noise_ut = nan", "[nearbit.kf1]\nmag_noise_ut = nan\n", expect="refuse")
    C.config(k, "kf1.accel_noise_ms2 = inf", "[nearbit.kf1]\naccel_noise_ms2 = inf\n", expect="refuse")
    C.config(k, "kf1.accel_noise_ms2 = 0", "[nearbit.kf1]\naccel_noise_ms2 = 0.0\n")
    C.config(k, "kf1.mag_noise_ut = 0", "[nearbit.kf1]\nmag_noise_ut = 0.0\n")
    C.config(k, "kf1.gyro_noise_dps = 1e300", "[nearbit.kf1]\ngyro_noise_dps = 1e300\n")
    C.config(k, "kf1.align_s = 1e9", "[nearbit.kf1]\nalign_s = 1e9\n")
    C.config(k, "magnetic.window_max = 8192.5 (float for an integer)", "[nearbit.magnetic]\nwindow_max = 8192.5\n")
    C.config(k, "magnetic.window_max = 10**12", "[nearbit.magnetic]\nwindow_max = 1000000000000\n")
    C.config(k, "magnetic.smoothing_fits = 2.5 (float for an integer)", "[nearbit.magnetic]\nsmoothing_fits = 2.5\n")
    C.config(k, "magnetic.method = \"bogus\"", '[nearbit.magnetic]\nmethod = "bogus"\n', expect="refuse")
    C.config(k, "toolface.vertical_inc_deg = 200", "[nearbit.toolface]\nvertical_inc_deg = 200.0\n")
    C.config(k, "rotation.offset_m = [1e9, 0]", "[nearbit.rotation]\noffset_m = [1e9, 0.0]\n", expect="refuse")
    C.config(k, "use_kf3 = true, kf3.station_spacing_m = 1e-9",
             "[nearbit]\nuse_kf3 = true\n[nearbit.kf3]\nstation_spacing_m = 1e-9\n")
    C.config(k, "a top-level key, not a table", "foo = 1\n", expect="refuse")
    C.config(k, "invalid TOML", "[nearbit.kf1\ngyro_noise_dps = \n", expect="refuse")
    C.config(k, "duplicate key", "[nearbit.kf1]\ngyro_noise_dps = 0.1\ngyro_noise_dps = 0.2\n", expect="refuse")
    C.config(k, "binary garbage", np.random.default_rng(3).integers(0, 256, 2048, dtype=np.uint8).tobytes(),
             expect="refuse")
    C.config(k, "UTF-16 with BOM", b"\xff\xfe" + b["settings.toml"].decode().encode("utf-16-le"), expect="refuse")
    c = C.process(k, "--config is a folder", opts=["--config", "in/cfgdir"], expect="refuse")
    c.setup = lambda d: (d / "in/cfgdir").mkdir()
    C.process(k, "--config file missing", opts=["--config", "in/none.toml"], expect="refuse")
    C.add(Case(k, "settings --method direct", ["settings", "--method", "direct"], check="settings", expect="refuse"))

    # ------------------------------------------------------------------ scenario TOML
    k = "scenario TOML"
    sc = b.text("scenario.toml")
    S = lambda old, new: sub_once(sc, old, new)  # noqa: E731
    C.simulate(k, "the base scenario (valid)", sc, expect="accept")
    C.simulate(k, "sample_rate_hz = \"fast\"", S("sample_rate_hz = 100.0", 'sample_rate_hz = "fast"'), expect="refuse")
    C.simulate(k, "sample_rate_hz missing", S("sample_rate_hz = 100.0\n", ""), expect="refuse")
    for v in ("0", "-100", "nan", "inf"):
        C.simulate(k, f"sample_rate_hz = {v}", S("sample_rate_hz = 100.0", f"sample_rate_hz = {v}"), expect="refuse")
    C.simulate(k, "sample_rate_hz = 1e7 (2e8 samples)", S("sample_rate_hz = 100.0", "sample_rate_hz = 1e7"))
    C.simulate(k, "segment duration_s = 1e9", S("duration_s = 8\n", "duration_s = 1e9\n"))
    for v in ("-5", "0", '"long"', "nan"):
        C.simulate(k, f"segment duration_s = {v}", S("duration_s = 8\n", f"duration_s = {v}\n"), expect="refuse")
    C.simulate(k, "no [[segment]] tables", sc[:sc.index("[[segment]]")], expect="refuse")
    C.simulate(k, "segment = 5 (not a table)", sc[:sc.index("[[segment]]")] + "segment = 5\n", expect="refuse")
    C.simulate(k, "unknown top-level key", S('md_channel = "all"', 'md_channel = "all"\nsampel_rate = 1'),
               expect="refuse")
    C.simulate(k, "unknown key in a segment", S('label = "survey"', 'label = "survey"\nrmp = 3'), expect="refuse")
    C.simulate(k, "vibration_g with 2 values", S("vibration_g = [0.5, 0.5, 0.3]", "vibration_g = [0.5, 0.5]"),
               expect="refuse")
    C.simulate(k, "vibration_g = \"high\"", S("vibration_g = [0.5, 0.5, 0.3]", 'vibration_g = "high"'), expect="refuse")
    C.simulate(k, "vibration_g negative", S("vibration_g = [0.5, 0.5, 0.3]", "vibration_g = [-0.5, 0.5, 0.3]"),
               expect="refuse")
    C.simulate(k, "stick_slip = 2", S("rpm = 40\n", "rpm = 40\nstick_slip = 2\n"), expect="refuse")
    C.simulate(k, "md_channel = \"sometimes\"", S('md_channel = "all"', 'md_channel = "sometimes"'), expect="refuse")
    C.simulate(k, "accel noise_ms2 = -0.005", S("noise_ms2 = 0.005", "noise_ms2 = -0.005"), expect="refuse")
    C.simulate(k, "mag noise_ut = nan", S("noise_ut = 0.05", "noise_ut = nan"), expect="refuse")
    C.simulate(k, "gyro noise_dps = \"low\"", S("noise_dps = 0.05", 'noise_dps = "low"'), expect="refuse")
    C.simulate(k, "accel range_g = 0", S("offset_m = [0.01, 0.0]", "offset_m = [0.01, 0.0]\nrange_g = 0"),
               expect="refuse")
    C.simulate(k, "accel range_g = -16", S("offset_m = [0.01, 0.0]", "offset_m = [0.01, 0.0]\nrange_g = -16"),
               expect="refuse")
    C.simulate(k, "accel lsb_ms2 = 0", S("offset_m = [0.01, 0.0]", "offset_m = [0.01, 0.0]\nlsb_ms2 = 0"),
               expect="refuse")
    C.simulate(k, "mag lsb_ut = -0.01", S("noise_ut = 0.05", "noise_ut = 0.05\nlsb_ut = -0.01"), expect="refuse")
    C.simulate(k, "soft_iron 2x2", S("noise_ut = 0.05", "noise_ut = 0.05\nsoft_iron = [[1, 0], [0, 1]]"),
               expect="refuse")
    C.simulate(k, "accel offset_m = [0.01] (one value)", S("offset_m = [0.01, 0.0]", "offset_m = [0.01]"),
               expect="refuse")
    C.simulate(k, "initial inclination_deg = 500", S("inclination_deg = 30.0", "inclination_deg = 500.0"),
               expect="refuse")
    C.simulate(k, "[field] total_ut = 0", S("total_ut = 53.74", "total_ut = 0.0"), expect="refuse")
    C.simulate(k, "[field] total_ut = -53.74", S("total_ut = 53.74", "total_ut = -53.74"), expect="refuse")
    C.simulate(k, "[field] dip_deg = 200", S("dip_deg = 55.8", "dip_deg = 200.0"), expect="refuse")
    C.simulate(k, "[field] unknown key", S("dip_deg = 55.8", "dip_deg = 55.8\nstrength = 1"), expect="refuse")
    C.simulate(k, "rpm = -40 (reverse rotation)", S("rpm = 40\n", "rpm = -40\n"))
    C.simulate(k, "rop_m_per_h = -1800", S("rop_m_per_h = 1800", "rop_m_per_h = -1800"))
    C.simulate(k, "anomaly with edge_m > length_m / 2",
               sc + '\n[[anomaly]]\nmd_m = 1003.0\nlength_m = 2.0\nedge_m = 5.0\nfield_ned_ut = [1.0, 0.0, 0.0]\n',
               expect="refuse")
    C.simulate(k, "anomaly without field_ned_ut", sc + "\n[[anomaly]]\nmd_m = 1003.0\nlength_m = 2.0\n", expect="refuse")
    C.simulate(k, "magnetisation_step without time_s", sc + "\n[[magnetisation_step]]\nhard_iron_ut = [0, 0, 1.0]\n",
               expect="refuse")
    C.simulate(k, "seed = \"abc\"", S("seed = 5", 'seed = "abc"'), expect="refuse")
    C.simulate(k, "seed = -1", S("seed = 5", "seed = -1"))
    C.simulate(k, "seed = 1.5", S("seed = 5", "seed = 1.5"))
    C.simulate(k, "binary garbage", np.random.default_rng(5).integers(0, 256, 2048, dtype=np.uint8).tobytes(),
               expect="refuse")
    C.simulate(k, "UTF-16 with BOM", b"\xff\xfe" + sc.encode("utf-16-le"), expect="refuse")
    C.simulate(k, "invalid TOML", sc.replace("[[segment]]", "[[segment]", 1), expect="refuse")
    C.simulate(k, "empty file", b"", expect="refuse")
    c = C.add(Case(k, "scenario path is a folder", ["simulate", "in/scen", "--out", "out"], check="simulate",
                   out="out", expect="refuse"))
    c.setup = lambda d: (d / "in/scen").mkdir(parents=True)
    C.add(Case(k, "scenario file missing", ["simulate", "in/none.toml", "--out", "out"], check="simulate", out="out",
               expect="refuse"))
    C.add(Case(k, "unknown shipped scenario name", ["simulate", "labb", "--out", "out"], check="simulate", out="out",
               expect="refuse"))

    # ------------------------------------------------------------------ paths
    k = "paths"
    C.process(k, "process -o the input itself", opts=[], out="in/sensors.csv", expect="refuse")
    c = C.process(k, "process: the input is RESULT.json's name (-o in/data.csv, input in/data.json)", expect="refuse")
    c.files = {"in/data.json": csv0}
    c.args = ["process", "in/data.json", "-o", "in/data.csv", *REF, *OFFSET]
    c.out = "in/data.csv"
    c = C.process(k, "process --config is the RESULT.json to be written", opts=["--config", "out/RESULT.json"],
                  expect="refuse")
    c.files["out/RESULT.json"] = b"[nearbit]\n"
    c = C.process(k, "process -o a symlink to the input", out="out/link.csv", expect="refuse")
    c.setup = lambda d: (d / "out").mkdir() or os.symlink("../in/sensors.csv", d / "out/link.csv")
    c = C.process(k, "process -o a hard link of the input", out="out/hard.csv", replaceable=("out/hard.csv",))
    c.setup = lambda d: (d / "out").mkdir() or os.link(d / "in/sensors.csv", d / "out/hard.csv")
    C.process(k, "process: output folder missing (out/a/b/)", out="out/a/b/RESULT.csv")
    c = C.process(k, "process -o an existing folder", out="out/RESULT.csv", expect="refuse")
    c.setup = lambda d: (d / "out/RESULT.csv").mkdir(parents=True)
    c = C.process(k, "process: RESULT.json is a folder", expect="refuse")
    c.setup = lambda d: (d / "out/RESULT.json").mkdir(parents=True)
    c = C.process(k, "process: a stale .RESULT.json.partial folder in the way")
    c.setup = lambda d: (d / "out/.RESULT.json.partial").mkdir(parents=True)
    C.process(k, "process -o under a file (in/sensors.csv/RESULT.csv)", out="in/sensors.csv/RESULT.csv",
              expect="refuse")
    C.process(k, "process -o on a read-only file system (/proc)", out="/proc/nearbit-bad-inputs/RESULT.csv",
              expect="refuse")
    C.process(k, "process -o RESULT.txt", out="out/RESULT.txt", expect="refuse")
    C.process(k, "process -o RESULT (no extension)", out="out/RESULT", expect="refuse")
    C.process(k, "process -o RESULT.parquet (valid)", out="out/RESULT.parquet", expect="accept")
    c = C.process(k, "process: the input is a folder", expect="refuse")
    c.files = {}
    c.setup = lambda d: (d / "in/sensors.csv").mkdir(parents=True)
    c = C.process(k, "process: the input is missing", expect="refuse")
    c.files = {}
    c = C.process(k, "process: the input is /dev/null", expect="refuse")
    c.args[1] = "/dev/null"
    C.survey(k, "survey -o the input itself", b["stations.csv"], "csv", out="in/input.csv", expect="refuse")
    C.survey(k, "survey --log-las the input itself", res, "csv", ["--md-step", "1", "--log-las", "in/input.csv",
                                                                  "--quiet"], expect="refuse")
    C.survey(k, "survey --log-las the same file as -o", res, "csv", ["--md-step", "1", "--log-las", "out/st.las",
                                                                     "--quiet"], out="out/st.las", expect="refuse")
    c = C.survey(k, "survey -o an existing folder", b["stations.csv"], "csv", out="out/st.csv", expect="refuse")
    c.setup = lambda d: (d / "out/st.csv").mkdir(parents=True)
    C.survey(k, "survey: output folder missing", b["stations.csv"], "csv", out="out/x/y/st.csv")
    C.survey(k, "survey -o on a read-only file system (/proc)", b["stations.csv"], "csv",
             out="/proc/nearbit-bad-inputs/st.csv", expect="refuse")
    C.qc(k, "qc -o the input itself", opts=["-o", "in/sensors.csv"], expect="refuse")
    c = C.qc(k, "qc -o an existing folder", opts=["-o", "out/qc.csv"], expect="refuse")
    c.setup = lambda d: (d / "out/qc.csv").mkdir(parents=True)
    C.axial(k, "axial -o the input itself", out="in/sensors.csv", expect="refuse")
    c = C.axial(k, "axial -o an existing folder", out="out/AX.csv", expect="refuse")
    c.setup = lambda d: (d / "out/AX.csv").mkdir(parents=True)
    C.axial(k, "axial -o AX.txt", out="out/AX.txt")
    c = C.simulate(k, "simulate --out an existing file", expect="refuse")
    c.files["out"] = b"not a folder\n"
    c = C.simulate(k, "simulate --out on a read-only file system (/proc)", expect="refuse")
    c.args[3] = c.out = "/proc/nearbit-bad-inputs"
    c = C.evaluate(k, "evaluate: RESULT is a folder", expect="refuse")
    c.files.pop("in/RESULT.csv")
    c.setup = lambda d: (d / "in/RESULT.csv").mkdir(parents=True)

    # ------------------------------------------------------------------ LAS
    k = "LAS"
    las = b.text("stations.las")
    head, data = las.split("~ASCII", 1)
    first, *rows_ = data.split("\n")
    rows_ = [r for r in rows_ if r.strip()]

    def las_rows(new_rows, h=head):
        return (h + "~ASCII" + first + "\n" + "\n".join(new_rows) + "\n").encode()

    def las_cell(i, j, v):
        r = [x.split() for x in rows_]
        r[i][j] = v
        return las_rows(["  ".join(x) for x in r])

    C.survey(k, "text cell 'abc' in INC", las_cell(1, 1, "abc"), "las", expect="refuse")
    C.survey(k, "empty ~ASCII section", las_rows([]), "las", expect="refuse")
    C.survey(k, "inclination 190", las_cell(1, 1, "190.0"), "las", expect="refuse")
    C.survey(k, "azimuth 400", las_cell(1, 2, "400.0"), "las", expect="refuse")
    C.survey(k, "azimuth -10", las_cell(2, 2, "-10.0"), "las", expect="refuse")
    C.survey(k, "inclination 180 (valid)", las_cell(3, 1, "180.0"), "las", expect="accept")

    def drop_curve(mn):
        curves = head.split("~Curve", 1)[1].split("~Params")[0].split("\n")[1:]
        curves = [ln for ln in curves if ln.strip()]
        j = [ln.split(".")[0].strip() for ln in curves].index(mn)
        new_head = head.replace(curves[j] + "\n", "")
        return las_rows(["  ".join(x for jj, x in enumerate(r.split()) if jj != j) for r in rows_], new_head)

    C.survey(k, "INC curve missing", drop_curve("INC"), "las", expect="refuse")
    C.survey(k, "AZI curve missing", drop_curve("AZI"), "las", expect="refuse")
    r2 = list(rows_)
    r2[1], r2[2] = r2[2], r2[1]
    C.survey(k, "depth not increasing (rows swapped)", las_rows(r2), "las", expect="refuse")
    r2 = list(rows_)
    r2[2] = r2[1]
    C.survey(k, "duplicate depth row", las_rows(r2), "las", expect="refuse")
    C.survey(k, "depth unit 'furlong'", sub_once(las, "DEPT.m ", "DEPT.furlong ").encode(), "las", expect="refuse")
    C.survey(k, "index curve TIME", sub_once(las, "DEPT.m ", "TIME.s ").encode(), "las", expect="refuse")
    C.survey(k, "depth unit ft (valid)", las.replace("DEPT.m ", "DEPT.ft ").replace("STRT.m", "STRT.ft")
             .replace("STOP.m", "STOP.ft").replace("STEP.m", "STEP.ft").encode(), "las", expect="accept")
    C.survey(k, "null -999.25 inclination on one row (skipped)", las_cell(2, 1, "-999.25"), "las")
    C.survey(k, "every inclination null", las_rows(["  ".join([x.split()[0], "-999.25"] + x.split()[2:]) for x in rows_]),
             "las", expect="refuse")
    C.survey(k, "truncated in the last row", las.encode()[:-40], "las")
    C.survey(k, "binary garbage .las", np.random.default_rng(9).integers(0, 256, 2048, dtype=np.uint8).tobytes(),
             "las", expect="refuse")
    C.survey(k, "latin-1 byte in ~Well", las.replace("COMPANY", "COMPA\xd1Y").encode("latin-1"), "las")
    C.survey(k, "no ~Curve section", re.sub(r"~Curve.*?(?=~Params)", "", las, flags=re.S).encode(), "las",
             expect="refuse")
    C.survey(k, "one more value than curves on a row", las_rows([rows_[0] + "  1.0"] + rows_[1:]), "las",
             expect="refuse")
    C.survey(k, "WRAP YES", sub_once(las, "WRAP.    NO", "WRAP.   YES").encode(), "las")
    C.survey(k, "VERS 3.0", sub_once(las, "VERS.   2.0", "VERS.   3.0").encode(), "las")
    C.survey(k, "header only (~Version)", las.split("~Well")[0].encode(), "las", expect="refuse")

    # ------------------------------------------------------------------ WITSML
    k = "WITSML"
    xml = b.text("stations.xml")
    C.survey(k, "inclination 190", nth_tag(xml, "incl", 1, "190").encode(), "xml", expect="refuse")
    C.survey(k, "inclination -36.5", nth_tag(xml, "incl", 1, "-36.5").encode(), "xml", expect="refuse")
    C.survey(k, "azimuth 400", nth_tag(xml, "azi", 2, "400").encode(), "xml", expect="refuse")
    C.survey(k, "azimuth -10", nth_tag(xml, "azi", 2, "-10").encode(), "xml", expect="refuse")
    C.survey(k, "inclination in rad (valid)", re.sub(r'<incl uom="dega">([^<]*)</incl>',
             lambda m: f'<incl uom="rad">{math.radians(float(m.group(1))):.9f}</incl>', xml).encode(), "xml",
             expect="accept")
    decl = "<?xml version='1.0' encoding='utf-8'?>"
    ents = '<!ENTITY a0 "lollollollollollollollollollol">' + "".join(
        f'<!ENTITY a{i} "{("&a%d;" % (i - 1)) * 10}">' for i in range(1, 10))
    bomb = sub_once(xml, decl, decl + f"\n<!DOCTYPE trajectorys [{ents}]>")
    bomb = sub_once(bomb, "<nameWell>well</nameWell>", "<nameWell>&a9;</nameWell>")
    C.survey(k, "entity bomb (billion laughs)", bomb.encode(), "xml", expect="refuse")
    c = C.survey(k, "external entity (file://)", b"", "xml", opts=["--well", "w"])
    c.setup = lambda d: _write_xxe(d, xml, decl, "in/input.xml")
    c = C.survey(k, "external DTD (file://)", b"", "xml", opts=["--well", "w"])
    c.setup = lambda d: _write_xxe(d, xml, decl, "in/input.xml", dtd=True)
    C.survey(k, "truncated XML", xml.encode()[: len(xml) // 2], "xml", expect="refuse")
    C.survey(k, "empty file", b"", "xml", expect="refuse")
    C.survey(k, "a CSV file named .xml", b["stations.csv"], "xml", expect="refuse")
    C.survey(k, "no <trajectoryStation>", re.sub(r"<trajectoryStation .*?</trajectoryStation>\s*", "", xml,
                                                 flags=re.S).encode(), "xml", expect="refuse")
    C.survey(k, "<md> 'abc'", nth_tag(xml, "md", 1, "abc").encode(), "xml", expect="refuse")
    C.survey(k, "<md uom=\"furlong\">", sub_once(xml, '<md uom="m">1003', '<md uom="furlong">1003').encode(), "xml",
             expect="refuse")
    C.survey(k, "md not increasing", nth_tag(xml, "md", 2, "1002.5").encode(), "xml", expect="refuse")
    C.survey(k, "a station without <md>", re.sub(r'<md uom="m">1004</md>\s*', "", xml, count=1).encode(), "xml",
             expect="refuse")
    C.survey(k, "UTF-16 with a matching declaration",
             xml.replace("encoding='utf-8'", "encoding='utf-16'").encode("utf-16"), "xml")
    C.survey(k, "latin-1 byte, declared UTF-8", xml.replace("nearbit survey", "nearbit s\xfcrvey").encode("latin-1"),
             "xml", expect="refuse")
    C.survey(k, "wrong root element", "<?xml version='1.0'?><log><x/></log>".encode(), "xml", expect="refuse")
    C.survey(k, "incl 'NaN'", nth_tag(xml, "incl", 2, "NaN").encode(), "xml")
    C.qc_stations(k, "qc: inclination 190", nth_tag(xml, "incl", 1, "190").encode(), "xml", expect="refuse")
    C.qc_stations(k, "qc: entity bomb", bomb.encode(), "xml", expect="refuse")

    # ------------------------------------------------------------------ stations CSV
    k = "stations CSV"
    sl = lines_of(b["stations.csv"])
    sh = [h.strip('"') for h in sl[0].split(",")]

    def st_cell(i, col, v):
        r = [x.split(",") for x in sl]
        r[i + 1][sh.index(col)] = v
        return join_lines([",".join(x) for x in r])

    C.survey(k, "survey's own stations CSV output (valid)", b["stations_own.csv"], "csv", expect="accept")
    C.survey(k, "inclination 190", st_cell(1, "inc_deg", "190"), "csv", expect="refuse")
    C.survey(k, "inclination -1", st_cell(1, "inc_deg", "-1"), "csv", expect="refuse")
    C.survey(k, "azimuth 400", st_cell(2, "azi_deg", "400"), "csv", expect="refuse")
    C.survey(k, "azimuth -10", st_cell(2, "azi_deg", "-10"), "csv", expect="refuse")
    C.survey(k, "azimuth 360", st_cell(2, "azi_deg", "360"), "csv")
    r = list(sl)
    r[2], r[3] = r[3], r[2]
    C.survey(k, "md not increasing (rows swapped)", join_lines(r), "csv")
    C.survey(k, "md duplicated", st_cell(2, "md_m", sl[2].split(",")[0]), "csv", expect="refuse")
    C.survey(k, "md empty", st_cell(1, "md_m", ""), "csv", expect="refuse")
    C.survey(k, "inclination empty (skipped, warning)", st_cell(1, "inc_deg", ""), "csv", expect="accept")
    C.survey(k, "inclination 'nan'", st_cell(1, "inc_deg", "nan"), "csv")
    C.survey(k, "inclination 'abc'", st_cell(1, "inc_deg", "abc"), "csv", expect="refuse")
    C.survey(k, "a single station", join_lines(sl[:2]), "csv")
    C.survey(k, "md 1e308", st_cell(3, "md_m", "1e308"), "csv")
    C.survey(k, "md negative (valid)", join_lines([sl[0]] + [",".join([str(-1000 + 10 * i)] + x.split(",")[1:])
                                                                for i, x in enumerate(sl[1:])]), "csv",
             expect="accept")
    C.survey(k, "header only", join_lines(sl[:1]), "csv", expect="refuse")
    C.survey(k, "--md-step 0.25 on stations (valid)", b["stations.csv"], "csv", ["--md-step", "0.25", "--quiet"],
             expect="accept")
    C.survey(k, "--at-stops on a stations file", b["stations.csv"], "csv", ["--at-stops", "--quiet"], expect="refuse")
    C.survey(k, "minimal columns md_m,inc_deg,azi_deg (valid)",
             join_lines([",".join(x.split(",")[:3]) for x in sl]), "csv", expect="accept")
    C.survey(k, "to LAS (valid)", b["stations.csv"], "csv", out="out/st.las", expect="accept")
    C.survey(k, "to WITSML (valid)", b["stations.csv"], "csv", out="out/st.xml", expect="accept")
    C.survey(k, "to .json", b["stations.csv"], "csv", out="out/st.json", expect="refuse")
    C.qc_stations(k, "qc: qc's own -o station report as input (valid)", b["qc_own.csv"], expect="accept")
    ql = lines_of(b["qc.csv"])
    qh = [h.strip('"') for h in ql[0].split(",")]
    qr = ql[1].split(",")
    qr[qh.index("btotal_ut")] = "1e308"
    C.qc_stations(k, "qc: btotal_ut 1e308", join_lines([ql[0], ",".join(qr)]), expect="any")
    qr = ql[1].split(",")
    qr[qh.index("gtotal_ms2")] = "heavy"
    C.qc_stations(k, "qc: gtotal_ms2 'heavy'", join_lines([ql[0], ",".join(qr)]), expect="refuse")
    C.qc_stations(k, "qc: a stations file without QC columns", b["stations.csv"], expect="refuse")

    # ------------------------------------------------------------------ Parquet
    k = "Parquet"
    import pyarrow as pa

    pc = copy_cols(b)
    t = pc["time_s"]

    def pq(override=None, cols=None, name="process", **kw):
        data = parquet_bytes(arrow_table(cols or pc, override))
        if name == "qc":
            return C.qc(k, kw.pop("label"), data, ext="parquet", **kw)
        if name == "axial":
            return C.axial(k, kw.pop("label"), data, ext="parquet", **kw)
        return C.process(k, kw.pop("label"), data, ext="parquet", **kw)

    ts = pa.array((t * 1e9).astype("int64"), type=pa.timestamp("ns"))
    pq({"time_s": ts}, label="time_s a timestamp column", expect="refuse")
    pq({"acc_x": pa.array(pc["acc_x"] > 0)}, label="acc_x a bool column", expect="refuse")
    pq({"mag_x": pa.array([repr(x) for x in pc["mag_x"]])}, label="mag_x a string column", expect="refuse")
    pq({c_: pa.array(np.round(pc[c_]).astype("int64")) for c_ in ("mag_x", "mag_y", "mag_z")},
       label="mag columns int64 (valid)", expect="accept")
    from decimal import Decimal

    pq({"time_s": pa.array([Decimal(f"{x:.6f}") for x in t.tolist()], type=pa.decimal128(12, 6))},
       label="time_s decimal128 (valid)", expect="accept")
    pq({"mag_y": pa.array([repr(x) for x in pc["mag_y"]]).dictionary_encode()}, label="mag_y dictionary of strings",
       expect="refuse")
    pq({"acc_x": pa.array([[x] for x in pc["acc_x"]])}, label="acc_x a list column", expect="refuse")
    pq({"acc_y": pa.array([{"v": x} for x in pc["acc_y"]])}, label="acc_y a struct column", expect="refuse")
    gx = pc["gyr_x"].copy()
    mask = np.zeros(n, bool)
    mask[900:905] = True
    c = pq({"gyr_x": pa.array(gx, mask=mask)}, label="nulls in gyr_x rows 900-904 (flagged)", expect="accept")
    c.flag = (tuple(range(900, 905)), ("nan_reading",))
    pq({c_: pa.array(pc[c_].astype("float32")) for c_ in pc if c_ != "time_s"}, label="float32 readings (valid)",
       expect="accept")
    pq(cols={c_: v for c_, v in pc.items() if c_ != "gyr_z"}, label="gyr_z missing", expect="refuse")
    dup = parquet_bytes(pa.Table.from_arrays([pa.array(v) for v in pc.values()] + [pa.array(pc["acc_x"])],
                                             names=list(pc) + ["acc_x"]))
    C.process(k, "duplicate column acc_x", dup, ext="parquet", expect="refuse")
    C.process(k, "zero rows", parquet_bytes(arrow_table({c_: v[:0] for c_, v in pc.items()})), ext="parquet",
              expect="refuse")
    C.process(k, "truncated file", b["sensors.parquet"][: len(b["sensors.parquet"]) // 2], ext="parquet",
              expect="refuse")
    C.process(k, "a CSV file named .parquet", csv0, ext="parquet", expect="refuse")
    C.process(k, "a Parquet file named .csv", b["sensors.parquet"], ext="csv", expect="refuse")
    pq({"time_s": pa.array((t * 1e9).astype("int64"), type=pa.duration("ns"))}, label="time_s a duration column",
       expect="refuse")
    pq({"time_s": pa.array((t * 1000).round().astype("int64"))}, label="time_s int64 milliseconds", expect="refuse")
    pq({"time_s": ts}, name="qc", label="qc: time_s a timestamp column", expect="refuse")
    pq({"acc_x": pa.array(pc["acc_x"] > 0)}, name="axial", label="axial: acc_x a bool column", expect="refuse")
    C.process(k, "parquet in, RESULT.parquet out (valid)", b["sensors.parquet"], ext="parquet",
              out="out/RESULT.parquet", expect="accept")

    # ------------------------------------------------------------------ RESULT / truth files
    k = "RESULT/truth"
    rl = lines_of(b["RESULT.csv"])
    rh = [h.strip('"') for h in rl[0].split(",")]

    def res_drop(col):
        i = rh.index(col)
        return join_lines([",".join(x for j, x in enumerate(r.split(",")) if j != i) for r in rl])

    def res_cell(i, col, v):
        r = [x.split(",") for x in rl]
        r[i + 1][rh.index(col)] = v
        return join_lines([",".join(x) for x in r])

    C.evaluate(k, "evaluate: RESULT without inc_deg", res_drop("inc_deg"), expect="refuse")
    C.evaluate(k, "evaluate: RESULT inc_deg 400", res_cell(1500, "inc_deg", "400"), expect="refuse")
    C.evaluate(k, "evaluate: RESULT half the rows", join_lines(rl[:1001]))
    C.evaluate(k, "evaluate: RESULT times shifted by 1000 s",
               join_lines([rl[0]] + [",".join([repr(float(x.split(",")[0]) + 1000.0)] + x.split(",")[1:])
                                     for x in rl[1:]]))
    C.evaluate(k, "evaluate: a sensors file as RESULT", csv0, expect="refuse")
    tl = lines_of(b["truth.csv"])
    th = [h.strip('"') for h in tl[0].split(",")]
    gi = th.index("gtf_deg")
    C.evaluate(k, "evaluate: TRUTH without gtf_deg",
               truth=join_lines([",".join(x for j, x in enumerate(r.split(",")) if j != gi) for r in tl]),
               expect="refuse")
    t2 = list(tl)
    t2[500], t2[501] = t2[501], t2[500]
    C.evaluate(k, "evaluate: TRUTH time not increasing", truth=join_lines(t2))
    C.evaluate(k, "evaluate: RESULT with every angle empty",
               join_lines([rl[0]] + [",".join(v if j not in (1, 2, 3, 4) else "" for j, v in enumerate(x.split(",")))
                                     for x in rl[1:]]))
    C.evaluate(k, "evaluate: RESULT without status (valid)", res_drop("status"), expect="accept")
    C.evaluate(k, "evaluate: TRUTH as RESULT", b["truth.csv"])
    C.evaluate(k, "evaluate: RESULT header only", join_lines(rl[:1]), expect="refuse")
    C.evaluate(k, "evaluate --json (valid)", opts=["--json"], expect="accept")
    C.survey(k, "survey: RESULT without --md-step/--at-stops", b["RESULT.csv"], "csv", expect="refuse")
    C.survey(k, "survey: RESULT md_m all empty", join_lines([rl[0]] + [",".join(v if j != 5 else "" for j, v in
                                                                       enumerate(x.split(","))) for x in rl[1:]]),
             "csv", ["--md-step", "1", "--quiet"], expect="refuse")
    C.survey(k, "survey: RESULT md_m decreasing", join_lines([rl[0]] + [
        ",".join(v if j != 5 else repr(3000.0 - float(v)) for j, v in enumerate(x.split(","))) for x in rl[1:]]),
        "csv", ["--md-step", "1", "--quiet"])
    C.survey(k, "survey: RESULT azi_deg 400", res_cell(1500, "azi_deg", "400"), "csv", ["--md-step", "1", "--quiet"],
             expect="refuse")
    C.survey(k, "survey: --log-las with a stations file", b["stations.csv"], "csv", ["--log-las", "out/log.las",
                                                                                    "--quiet"], expect="refuse")
    C.survey(k, "survey: RESULT --at-stops --log-las (valid)", b["RESULT.csv"], "csv",
             ["--at-stops", "--min-stop-s", "3", "--log-las", "out/log.las", "--quiet"], expect="accept")

    for i, c in enumerate(C.cases):
        c.id = i + 1
    return C.cases


def _write_xxe(d: Path, xml: str, decl: str, rel: str, dtd=False) -> None:
    """An XML external entity (or an external DTD) pointing at a local file with a marker."""
    secret = d / "in/secret.txt"
    secret.parent.mkdir(parents=True, exist_ok=True)
    secret.write_text(SECRET + "\n")
    if dtd:
        (d / "in/ext.dtd").write_text(f'<!ENTITY xxe "{SECRET}">\n')
        doctype = f'<!DOCTYPE trajectorys SYSTEM "file://{(d / "in/ext.dtd").resolve()}">'
    else:
        doctype = f'<!DOCTYPE trajectorys [<!ENTITY xxe SYSTEM "file://{secret.resolve()}">]>'
    text = sub_once(xml, decl, decl + "\n" + doctype)
    text = sub_once(text, "<name>nearbit survey</name>", "<name>&xxe;</name>")
    text = sub_once(text, "<typeTrajStation>magnetic MWD</typeTrajStation>",
                    "<typeTrajStation>&xxe;</typeTrajStation>")
    (d / rel).write_text(text)


# ---------------------------------------------------------------------------------------
# checks of an exit 0


def _float(s):
    try:
        return float(s)
    except (TypeError, ValueError):
        return math.nan


def read_columns(path: Path) -> dict:
    """name -> list of str (CSV) or of values (Parquet)."""
    if path.suffix.lower() in (".parquet", ".pq"):
        import pyarrow.parquet as pq

        t = pq.read_table(path)
        return {c: ["" if v is None else v for v in t.column(c).to_pylist()] for c in t.column_names}
    with open(path, newline="", encoding="utf-8") as fh:
        r = list(csv.reader(fh))
    if not r:
        return {}
    head, body = r[0], [x for x in r[1:] if x]
    return {h: [row[i] if i < len(row) else "" for row in body] for i, h in enumerate(head)}


ANGLES = (("inc_deg", 180.0), ("azi_deg", 360.0), ("gtf_deg", 360.0), ("mtf_deg", 360.0))


def check_result(case: Case, d: Path, stdout: str, with_json: bool) -> list:
    p = d / case.out
    if not p.is_file():
        return [f"exit 0 but no result {case.out}"]
    j = p.with_suffix(".json")
    problems = []
    if with_json and not j.is_file():
        problems.append(f"{case.out} written without its {j.name}")
    try:
        cols = read_columns(p)
    except Exception as exc:  # a result that cannot be read is damage
        return problems + [f"result unreadable: {type(exc).__name__}: {exc}"]
    need = ["time_s", "status"] + [a for a, _ in ANGLES]
    miss = [c for c in need if c not in cols]
    if miss:
        return problems + [f"result lacks column(s) {', '.join(miss)}"]
    rows = len(cols["time_s"])
    if case.rows is not None and rows != case.rows:
        problems.append(f"{rows} result rows for {case.rows} input rows")
    if case.times is not None and rows == len(case.times):
        t = np.array([_float(x) for x in cols["time_s"]])
        bad = ~np.isclose(t, case.times, rtol=1e-12, atol=1e-9)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            problems.append(f"result time {t[i]!r} at row {i} differs from the input's {case.times[i]!r}")
    ang = {a: np.array([_float(x) for x in cols[a]]) for a, _ in ANGLES}
    status = [str(s) for s in cols["status"]]
    no_status = [i for i, s in enumerate(status) if not s.strip()]
    if no_status:
        problems.append(f"{len(no_status)} row(s) without a status, first row {no_status[0]}")
    ok = np.array([s == "ok" for s in status])
    empty = ok & ~np.all([np.isfinite(ang[a]) for a, _ in ANGLES], axis=0)
    if empty.any():
        i = int(np.flatnonzero(empty)[0])
        problems.append(f"{int(empty.sum())} row(s) 'ok' with an empty angle, first row {i} (t = {cols['time_s'][i]})")
    for a, hi in ANGLES:
        x = ang[a]
        out = np.isfinite(x) & ((x < 0) | (x > hi) | ((x == hi) & (hi == 360.0)))
        if out.any():
            i = int(np.flatnonzero(out)[0])
            problems.append(f"{a} {x[i]!r} out of range at row {i}")
    if case.flag:
        idx, reasons = case.flag
        unflagged = [i for i in idx if i < rows and not any(r in status[i].split("+") for r in reasons)]
        if unflagged:
            i = unflagged[0]
            problems.append(f"{len(unflagged)} damaged row(s) not flagged {'/'.join(reasons)}: row {i} "
                            f"(line {i + 2}) says '{status[i]}'")
    if with_json and j.is_file():
        try:
            meta = json.loads(j.read_text())
            if meta.get("rows") != rows:
                problems.append(f"{j.name} says rows {meta.get('rows')}, the result has {rows}")
        except (ValueError, OSError) as exc:
            problems.append(f"{j.name} unreadable: {exc}")
    return problems


def check_survey(case: Case, d: Path, stdout: str) -> list:
    p = d / case.out
    if not p.is_file() or p.stat().st_size == 0:
        return [f"exit 0 but no output {case.out}"]
    problems = []
    ext = p.suffix.lower()
    if ext in (".las", ".xml"):
        try:
            if ext == ".las":
                from nearbit.survey.las import read_las_stations as reader
            else:
                from nearbit.survey.witsml import read_trajectory as reader
            st = reader(p)
            md = np.asarray(st.md, float)
            inc, azi = np.degrees(st.inc), np.degrees(st.azi)
        except Exception as exc:
            why = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            return [f"wrote {case.out}, which nearbit does not read back: {why}"]
    else:
        cols = read_columns(p)
        if not all(c in cols for c in ("md_m", "inc_deg", "azi_deg")):
            return [f"{case.out} lacks md_m/inc_deg/azi_deg"]
        for name, vals in cols.items():
            x = np.array([_float(v) for v in vals])
            nonnum = [v for v, f in zip(vals, x) if v != "" and not np.isfinite(f)]
            if nonnum:
                problems.append(f"column {name} holds '{nonnum[0]}'")
        md = np.array([_float(v) for v in cols["md_m"]])
        inc = np.array([_float(v) for v in cols["inc_deg"]])
        azi = np.array([_float(v) for v in cols["azi_deg"]])
    if md.size == 0:
        problems.append("no station written")
    if not np.isfinite(md).all():
        problems.append("a station without a finite md")
    elif np.any(np.diff(md) <= 0):
        problems.append("md not increasing in the output")
    if np.any(np.isfinite(inc) & ((inc < 0) | (inc > 180))) or np.any(np.isfinite(azi) & ((azi < 0) | (azi >= 360))):
        problems.append("an angle out of range in the output")
    if "--log-las" in case.args:
        log = d / case.args[case.args.index("--log-las") + 1]
        if not log.is_file():
            problems.append("--log-las not written")
    return problems


def check_axial(case, d, stdout):
    return check_result(case, d, stdout, with_json=False)


def check_process(case, d, stdout):
    return check_result(case, d, stdout, with_json=True)


def check_qc(case, d, stdout):
    problems = []
    if not stdout.strip():
        problems.append("exit 0 without any report")
    return problems


def check_evaluate(case, d, stdout):
    if not stdout.strip():
        return ["exit 0 without any statistics"]
    if "--json" in case.args:
        try:
            json.loads(stdout)
        except ValueError:
            return ["--json output is not JSON"]
    return []


def check_simulate(case, d, stdout):
    out = Path(case.out) if Path(case.out).is_absolute() else d / case.out
    fmt = "parquet" if "parquet" in case.args else "csv"
    files = [out / f"sensors.{fmt}", out / f"truth.{fmt}", out / "run.json"]
    miss = [f.name for f in files if not f.is_file()]
    if miss:
        return [f"exit 0 but {', '.join(miss)} missing"]
    problems = []
    try:
        n_s = len(read_columns(files[0])["time_s"])
        n_t = len(read_columns(files[1])["time_s"])
        if n_s != n_t or n_s == 0:
            problems.append(f"sensors has {n_s} rows, truth {n_t}")
        info = json.loads(files[2].read_text())
        if info.get("samples") != n_s:
            problems.append(f"run.json says {info.get('samples')} samples, sensors has {n_s}")
    except Exception as exc:
        return [f"simulated files unreadable: {exc}"]
    try:
        from nearbit.streams.io import read_stream

        stream, report = read_stream(files[0])
        if report.n_nan:
            problems.append(f"the simulated stream has {report.n_nan} NaN/inf row(s)")
    except Exception as exc:
        problems.append(f"simulate wrote a stream nearbit refuses: {str(exc).splitlines()[0]}")
    return problems


def check_settings(case, d, stdout):
    try:
        tomllib.loads(stdout)
    except tomllib.TOMLDecodeError as exc:
        return [f"printed settings are not TOML: {exc}"]
    return []


def check_field(case, d, stdout):
    if not stdout.strip():
        return ["exit 0 without output"]
    if re.search(r"\b(nan|inf)\b", stdout, re.I):
        return ["prints NaN/inf"]
    return []


CHECKS = {"result": check_process, "axial": check_axial, "survey": check_survey, "qc": check_qc,
          "evaluate": check_evaluate, "simulate": check_simulate, "settings": check_settings, "field": check_field}


# ---------------------------------------------------------------------------------------
# running and classifying


def snapshot(d: Path) -> dict:
    out = {}
    for root, dirs, files in os.walk(d):
        for f in files:
            p = Path(root) / f
            if p.is_symlink():
                continue
            try:
                out[str(p.relative_to(d))] = hashlib.sha1(p.read_bytes()).hexdigest()
            except OSError:
                out[str(p.relative_to(d))] = "?"
    return out


@dataclass
class Outcome:
    case: Case
    kind: str
    reasons: list
    rc: Optional[int]
    stdout: str
    stderr: str
    seconds: float
    notes: list


def run_case(case: Case, root: Path, base: Base, timeout: float, mem_gb: float) -> Outcome:
    d = root / f"{case.id:03d}"
    d.mkdir(parents=True)
    for rel, data in case.files.items():
        p = d / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_bytes(data)
    if case.setup:
        case.setup(d)
    before = snapshot(d)
    rc, out, err, secs = run_nearbit(case.args, d, timeout, mem_gb)
    kind, reasons, notes = classify(case, rc, out, err, d, before, timeout, base)
    return Outcome(case, kind, reasons, rc, out, err, secs, notes)


def classify(case, rc, out, err, d, before, timeout, base):
    lines = [ln for ln in err.splitlines() if ln.strip()]
    notes = []
    if rc is None:
        return TRACEBACK, [f"no answer within {timeout:g} s"], notes
    if "Traceback (most recent call last)" in err or rc not in (0, 2):
        last = next((ln for ln in reversed(lines) if ln.strip()), "")
        return TRACEBACK, [f"exit {rc}: {last[:160]}"], notes
    problems = []
    after = snapshot(d)
    for f, h in before.items():
        if f in case.replaceable:
            continue
        if f not in after:
            problems.append(f"input {f} destroyed")
        elif after[f] != h:
            problems.append(f"input {f} modified")
    new = [f for f in after if f not in before]
    temps = [f for f in new if any(part.startswith(".") for part in Path(f).parts) or f.endswith(".partial")]
    if temps:
        problems.append(f"temporary left: {', '.join(temps)}")
    everything = out + err + "".join((d / f).read_text("utf-8", "replace") for f in new if (d / f).is_file())
    if SECRET in everything and (d / "in/secret.txt").exists():
        problems.append("the content of an external entity reached the output")
    if rc == 2:
        if len(lines) != 1 or not lines[0].startswith("nearbit: ") or lines[0].startswith("nearbit: warning:"):
            problems.append(f"exit 2 with {len(lines)} stderr line(s)")
        outs = [f for f in new if f not in temps]
        if outs:
            problems.append(f"refused but wrote {', '.join(outs)}")
        if problems:
            return DAMAGE, problems, notes
        msg = lines[0][len("nearbit: "):]
        cands = [a for a in case.args if a.startswith("--")] + [a for a in case.args[1:] if not a.startswith("-")]
        cands += [Path(a).name for a in case.args[1:] if "/" in a]
        cands += [str(Path(a).with_suffix(".json")) for a in case.args[1:] if "/" in a]
        if not any(c in msg for c in cands if c):
            notes.append(f"refusal names neither a file nor an option: {lines[0][:160]}")
        if case.expect == "accept":
            notes.append(f"valid input refused: {lines[0][:160]}")
        return REFUSED, [], notes
    warns = [ln for ln in lines if ln.startswith("nearbit: warning: ")]
    other = [ln for ln in lines if not ln.startswith("nearbit: warning: ")]
    if other:
        problems.append(f"exit 0 with stderr that is not a warning: {other[0][:120]}")
    if len(warns) > 1:
        problems.append(f"{len(warns)} warning lines (at most one)")
    if case.expect == "refuse" and not [w for w in warns if warning_shape(w) not in base.warnings]:
        problems.append("clearly invalid input accepted without a word" + (" (only the warning the valid file gives too)"
                                                                           if warns else ""))
    if case.check:
        try:
            problems += CHECKS[case.check](case, d, out)
        except Exception as exc:  # a check that cannot run is a bug here, shown as such
            problems.append(f"(bad_inputs check failed: {type(exc).__name__}: {exc})")
    return (DAMAGE, problems, notes) if problems else (PROCESSED, [], notes)


# ---------------------------------------------------------------------------------------


def select(cases, args):
    if args.cls:
        want = {c.lower() for c in args.cls}
        cases = [c for c in cases if c.cls.lower() in want]
    if args.k:
        cases = [c for c in cases if args.k.lower() in (c.name + " " + c.command()).lower()]
    if args.quick:
        seen = {}
        out = []
        for c in cases:
            seen[c.cls] = seen.get(c.cls, 0) + 1
            if seen[c.cls] <= 3:
                out.append(c)
        cases = out
    return cases


def table(outcomes) -> str:
    classes = []
    for o in outcomes:
        if o.case.cls not in classes:
            classes.append(o.case.cls)
    head = ("| class | cases | refused cleanly (exit 2, one line) | processed with warning/flags (exit 0, valid) "
            "| tracebacks | silent damage |\n|---|---:|---:|---:|---:|---:|")
    rows = [head]
    tot = [0, 0, 0, 0, 0]
    for cls in classes:
        os_ = [o for o in outcomes if o.case.cls == cls]
        v = [len(os_)] + [sum(o.kind == k for o in os_) for k in (REFUSED, PROCESSED, TRACEBACK, DAMAGE)]
        tot = [a + b for a, b in zip(tot, v)]
        rows.append(f"| {cls} | " + " | ".join(map(str, v)) + " |")
    rows.append(f"| **total ({len(classes)} classes)** | " + " | ".join(f"**{x}**" for x in tot) + " |")
    return "\n".join(rows)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="the first three cases of every class")
    ap.add_argument("--list", action="store_true", help="list the cases and exit")
    ap.add_argument("--class", dest="cls", nargs="+", help="only these classes (e.g. 'time base' options)")
    ap.add_argument("-k", help="only cases whose name or command contains this text")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--timeout", type=float, default=120.0, help="seconds per case")
    ap.add_argument("--mem-gb", type=float, default=8.0, help="address-space limit per case (ulimit -v)")
    ap.add_argument("-v", "--verbose", action="store_true", help="one line per case with its outcome")
    ap.add_argument("--keep", type=Path, default=None, help="keep the case folders here (else a temporary folder)")
    args = ap.parse_args(argv)

    t0 = time.perf_counter()
    root = args.keep.resolve() if args.keep else Path(tempfile.mkdtemp(prefix="nearbit-bad-inputs-"))
    if args.keep and root.exists() and any(root.iterdir()):
        raise SystemExit(f"bad_inputs: --keep {root}: the folder is not empty")
    try:
        base = build_base(root / "base")
        cases = select(build_cases(base), args)
        if args.list:
            for c in cases:
                print(f"{c.id:3d}  [{c.cls}] {c.name}  (expect {c.expect})\n     {c.command()}")
            print(f"{len(cases)} cases")
            return 0
        print(f"{len(cases)} cases, {args.jobs} at a time, in {root}", flush=True)
        with ThreadPoolExecutor(max_workers=args.jobs) as ex:
            outcomes = list(ex.map(lambda c: run_case(c, root / "cases", base, args.timeout, args.mem_gb), cases))
        fails = [o for o in outcomes if o.kind in (TRACEBACK, DAMAGE)]
        if args.verbose:
            for o in outcomes:
                first = next((ln for ln in o.stderr.splitlines() if ln.strip()), "")
                print(f"{o.case.id:3d} {o.kind:<9} exit {o.rc}  [{o.case.cls}] {o.case.name}  | {first[:150]}")
        for o in fails:
            c = o.case
            print(f"\n{o.kind.upper()}  #{c.id} [{c.cls}] {c.name}")
            where = f", folder {root / 'cases' / f'{c.id:03d}'}" if args.keep else ""
            print(f"  $ {c.command()}   (exit {o.rc}, {o.seconds:.1f} s{where})")
            for r in o.reasons:
                print(f"  - {r}")
            err = [ln for ln in o.stderr.splitlines() if ln.strip()]
            if err:
                if o.kind == TRACEBACK and len(err) > 4:
                    err = err[:2] + ["..."] + err[-2:]
                for ln in err[:5]:
                    print(f"  | {ln[:200]}")
        notes = [(o, n) for o in outcomes for n in o.notes]
        if notes:
            print("\nnotes (not failures):")
            for o, n in notes:
                print(f"  #{o.case.id} [{o.case.cls}] {o.case.name}: {n}")
        print()
        print(table(outcomes))
        slow = max(outcomes, key=lambda o: o.seconds) if outcomes else None
        print(f"\n{len(outcomes)} cases in {time.perf_counter() - t0:.0f} s"
              + (f" (slowest #{slow.case.id}, {slow.seconds:.1f} s)" if slow else "")
              + f"; peak RSS of this script {peak_rss_mb():.0f} MiB")
        return 1 if fails else 0
    finally:
        if not args.keep:
            shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    raise SystemExit(main())

"""Sensor streams (docs/io-contract.md): CSV/Parquet reading and writing, validation, flags, units.

Every unreadable-file case is checked twice: through the API (``nearbit.streams.read_stream``
raises StreamError, one line naming the file and the line/column) and through the CLI
(``nearbit process`` exits 2 with exactly one stderr line, no traceback, no RESULT file).
Bad samples inside a readable stream are kept, flagged per row and counted in one warning.
"""
from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from nearbit.streams import (
    FLAG_GAP, FLAG_NAN, FLAG_SATURATED, G_STANDARD, SensorRanges, SensorStream, StreamError, Units,
    read_stream, stream_from_columns, write_stream,
)
from nearbit.streams.io import read_table

REF = ["--field-ut", "48.3", "--dip-deg", "63.5", "--method", "direct"]


def reader_status(status):
    """The reader's part of direct-method statuses: the base stream rotates, so every usable
    row also says 'not_at_rest' (no static survey), which these tests are not about."""
    out = []
    for s in status:
        parts = [r for r in str(s).split("+") if r not in ("not_at_rest", "qc_fail")]
        out.append("+".join(parts) or "ok")
    return np.array(out, dtype=object)
COLS = ["time_s", "acc_x", "acc_y", "acc_z", "mag_x", "mag_y", "mag_z", "gyr_x", "gyr_y", "gyr_z"]


@pytest.fixture(scope="module")
def base(clean_stream):
    """Header (unquoted names) and data rows (lists of cell strings) of the clean stream."""
    path = clean_stream[0]
    lines = path.read_text().splitlines()
    header = [c.strip('"') for c in lines[0].split(",")]
    assert header == COLS
    return header, [ln.split(",") for ln in lines[1:]]


def edited(base, fn):
    header, rows = base
    header, rows = list(header), [list(r) for r in rows]
    out = fn(header, rows)
    return out if out is not None else (header, rows)


def scaled(cols, factor):
    def fn(h, rows):
        for r in rows:
            for c in cols:
                k = h.index(c)
                r[k] = repr(float(r[k]) * factor)
    return fn


def set_cell(row, col, value):
    def fn(h, rows):
        rows[row][h.index(col)] = value
    return fn


def drop_cols(*names):
    def fn(h, rows):
        keep = [i for i, c in enumerate(h) if c not in names]
        return [h[i] for i in keep], [[r[i] for i in keep] for r in rows]
    return fn


def dup_col(name):
    def fn(h, rows):
        k = h.index(name)
        return h + [name], [r + [r[k]] for r in rows]
    return fn


def repeat_time(row):
    def fn(h, rows):
        rows[row][0] = rows[row - 1][0]
    return fn


def swap_rows(a, b):
    def fn(h, rows):
        rows[a], rows[b] = rows[b], rows[a]
    return fn


def extra_field(row):
    def fn(h, rows):
        rows[row].append("5")
    return fn


# (id, edit, raw text or None, substrings the one-line message must contain)
# data row r (0-based) sits on line r + 2
BAD_FILES = [
    ("missing-column", drop_cols("gyr_z"), None, ["missing column", "gyr_z"]),
    ("missing-columns", drop_cols("acc_x", "mag_y"), None, ["missing columns", "acc_x", "mag_y"]),
    ("duplicate-column", dup_col("acc_x"), None, ["duplicate column 'acc_x'", "column 11"]),
    ("non-numeric-cell", set_cell(10, "mag_x", "abc"), None, ["line 12", "column 'mag_x'", "abc"]),
    ("non-numeric-time", set_cell(5, "time_s", "t0"), None, ["line 7", "column 'time_s'", "t0"]),
    ("empty-time", set_cell(5, "time_s", ""), None, ["line 7", "column 'time_s'"]),
    ("time-repeated", repeat_time(40), None, ["line 42", "column 'time_s'", "not strictly increasing", "(0.39 after 0.39)"]),
    ("time-decreasing", swap_rows(60, 61), None, ["line 63", "column 'time_s'", "not strictly increasing"]),
    ("row-too-long", extra_field(20), None, ["line 22", "11 fields", "10 columns"]),
    ("empty-file", None, "", ["empty file"]),
    ("header-only", None, ",".join(COLS) + "\n", ["header only"]),
    ("header-only-no-newline", None, ",".join(COLS), ["header only"]),
    ("accel-in-g", scaled(["acc_x", "acc_y", "acc_z"], 1.0 / G_STANDARD), None,
     ["acc_x, acc_y, acc_z", "looks like g", "pass --accel-unit g"]),
    ("mag-in-nT", scaled(["mag_x", "mag_y", "mag_z"], 1000.0), None,
     ["mag_x, mag_y, mag_z", "looks like nT", "pass --mag-unit nT"]),
    ("mag-in-gauss", scaled(["mag_x", "mag_y", "mag_z"], 0.01), None, ["looks like gauss", "--mag-unit gauss"]),
]


def bad_file(base, write_csv, case):
    name, fn, raw, _ = case
    fname = f"{name}.csv"
    if raw is not None:
        path = write_csv(fname, raw, [], trailing_newline=False)
        path.write_text(raw)
        return path
    h, rows = edited(base, fn)
    return write_csv(fname, h, rows)


@pytest.mark.parametrize("case", BAD_FILES, ids=[c[0] for c in BAD_FILES])
def test_unreadable_file_api(base, write_csv, case):
    path = bad_file(base, write_csv, case)
    with pytest.raises(StreamError) as exc:
        read_stream(path)
    msg = str(exc.value)
    assert "\n" not in msg
    assert msg.startswith(str(path) + ":")
    for part in case[3]:
        assert part in msg, (part, msg)


@pytest.fixture(scope="module")
def bad_file_cli_runs(base, cli, tmp_path_factory):
    """`nearbit process` on every bad file, run concurrently once (each a subprocess):
    {case id: (file, RESULT path, CompletedProcess)}."""
    from concurrent.futures import ThreadPoolExecutor

    root = tmp_path_factory.mktemp("bad")
    jobs = {}
    for case in BAD_FILES:
        d = root / case[0]
        d.mkdir()

        def write(name, header, rows, trailing_newline=True, d=d):
            lines = [header if isinstance(header, str) else ",".join(header)]
            lines += [r if isinstance(r, str) else ",".join(r) for r in rows]
            p = d / name
            p.write_text("\n".join(lines) + ("\n" if trailing_newline else ""))
            return p

        path = bad_file(base, write, case)
        jobs[case[0]] = (path, d / "out" / "RESULT.csv")
    with ThreadPoolExecutor(max_workers=4) as pool:
        futures = {k: pool.submit(cli, "process", path, "-o", out, *REF) for k, (path, out) in jobs.items()}
        return {k: (*jobs[k], f.result()) for k, f in futures.items()}


@pytest.mark.parametrize("case", BAD_FILES, ids=[c[0] for c in BAD_FILES])
def test_unreadable_file_cli(bad_file_cli_runs, case):
    path, out, p = bad_file_cli_runs[case[0]]
    assert p.returncode == 2
    lines = p.stderr.splitlines()
    assert len(lines) == 1, p.stderr
    assert "Traceback" not in p.stderr
    assert lines[0].startswith(f"nearbit: {path}:")
    for part in case[3]:
        assert part in lines[0], (part, lines[0])
    assert not out.exists()
    assert not out.parent.exists() or list(out.parent.iterdir()) == []


def test_blank_lines_do_not_shift_line_numbers(base, write_csv):
    header, rows = base
    lines = [",".join(r) for r in rows]
    bad = [list(r) for r in rows]
    bad[30][0] = bad[29][0]
    text_rows = lines[:10] + [""] + [",".join(r) for r in bad[10:]]
    path = write_csv("blank.csv", header, text_rows)
    # data row 30 is on line 30 + 2 + 1 (the blank line)
    with pytest.raises(StreamError, match="line 33, column 'time_s'"):
        read_stream(path)
    nan_rows = [list(r) for r in rows]
    nan_rows[30][4] = "nan"
    path = write_csv("blank-nan.csv", header, lines[:10] + [""] + [",".join(r) for r in nan_rows[10:]])
    stream, report = read_stream(path)
    assert len(stream) == len(rows)
    assert "first at line 33" in report.warnings[0]


def test_header_variants_read_the_same(base, write_csv, clean_stream):
    """Spaces after the commas, a UTF-8 BOM, CRLF line ends, quoted names, any column order."""
    header, rows = base
    ref, _ = read_stream(clean_stream[0])
    order = [3, 0, 9, 1, 5, 2, 8, 4, 7, 6]
    variants = {
        "spaces.csv": dict(header=", ".join(header), rows=rows),
        "crlf.csv": dict(header=header, rows=rows, newline="\r\n"),
        "quoted.csv": dict(header=",".join(f'"{c}"' for c in header), rows=rows),
        "order.csv": dict(header=[header[i] for i in order], rows=[[r[i] for i in order] for r in rows]),
    }
    paths = {name: write_csv(name, v["header"], v["rows"], newline=v.get("newline", "\n"))
             for name, v in variants.items()}
    bom = paths["crlf.csv"].with_name("bom.csv")
    bom.write_bytes(b"\xef\xbb\xbf" + paths["quoted.csv"].read_bytes())
    paths["bom.csv"] = bom
    for name, path in paths.items():
        s, report = read_stream(path)
        assert report.warnings == [], name
        for k in ("time", "acc", "mag", "gyr"):
            assert np.array_equal(getattr(s, k), getattr(ref, k)), (name, k)


# --- bad samples: kept, flagged, counted -------------------------------------------------

def test_nan_and_inf_rows_kept_and_flagged(base, write_csv, cli, tmp_path):
    def fn(h, rows):
        rows[10][h.index("mag_x")] = "nan"
        rows[12][h.index("gyr_y")] = "inf"
        rows[30][h.index("acc_z")] = ""
        rows[31][h.index("acc_y")] = "-Inf"
    path = write_csv("nan.csv", *edited(base, fn))
    stream, report = read_stream(path)
    bad = [10, 12, 30, 31]
    assert len(stream) == len(base[1])
    assert np.flatnonzero(stream.flags & FLAG_NAN).tolist() == bad
    assert report.n_nan == 4 and report.n_saturated == 0 and report.n_gap == 0
    assert len(report.warnings) == 1
    assert "4 row(s)" in report.warnings[0] and "line 12" in report.warnings[0]

    out = tmp_path / "R.csv"
    p = cli("process", path, "-o", out, *REF)
    assert p.returncode == 0, p.stderr
    warn = p.stderr.splitlines()
    assert len(warn) == 1 and "warning" in warn[0] and "4 row(s)" in warn[0] and "line 12" in warn[0]
    res = read_table(out)
    assert len(res["time_s"]) == len(base[1])
    assert np.array_equal(res["time_s"], stream.time)
    res["status"] = reader_status(res["status"])
    for r in bad:
        assert res["status"][r] == "nan_reading"
        assert np.isnan(res["inc_deg"][r]) and np.isnan(res["gtf_deg"][r])
    good = np.setdiff1d(np.arange(len(stream)), bad)
    assert set(res["status"][good]) == {"ok"}
    assert np.isfinite(res["inc_deg"][good]).all()
    # the empty angle fields are empty in the file, not "nan"
    fields = out.read_text().splitlines()[11].split(",")
    assert fields[1:5] == ["", "", "", ""]


def test_saturated_rows_with_a_given_range(base, write_csv, cli, tmp_path):
    rng_g = 2.0
    full = rng_g * G_STANDARD

    def fn(h, rows):
        for r in (50, 51, 120):
            rows[r][h.index("acc_x")] = repr(full)
        rows[121][h.index("acc_y")] = repr(-full - 0.5)
    path = write_csv("sat.csv", *edited(base, fn))
    stream, report = read_stream(path, ranges=SensorRanges(accel=full))
    assert np.flatnonzero(stream.flags & FLAG_SATURATED).tolist() == [50, 51, 120, 121]
    assert report.n_saturated == 4 and len(report.warnings) == 1 and "line 52" in report.warnings[0]

    out = tmp_path / "R.csv"
    p = cli("process", path, "-o", out, *REF, "--accel-range-g", rng_g)
    assert p.returncode == 0
    warn = p.stderr.splitlines()
    assert len(warn) == 1 and "4 row(s) with saturated readings" in warn[0] and "line 52" in warn[0]
    res = read_table(out)
    assert len(res["time_s"]) == len(stream)
    res["status"] = reader_status(res["status"])
    assert [i for i, s in enumerate(res["status"]) if s != "ok"] == [50, 51, 120, 121]
    assert set(res["status"][[50, 51, 120, 121]]) == {"saturated"}
    assert np.isnan(res["inc_deg"][[50, 51, 120, 121]]).all()


def test_clipping_detected_without_a_range(base, write_csv):
    """With no range given, a run of >= 3 readings stuck at the channel's extreme is clipping;
    two equal extremes, or a run below the plausibility floor, are not."""
    def fn(h, rows):
        for r in range(70, 75):
            rows[r][h.index("acc_y")] = "39.2"
        for r in (150, 151):
            rows[r][h.index("gyr_z")] = "9.5"
    path = write_csv("clip.csv", *edited(base, fn))
    stream, report = read_stream(path)
    assert np.flatnonzero(stream.flags & FLAG_SATURATED).tolist() == list(range(70, 75))
    assert report.n_saturated == 5


def test_clipping_heuristic_on_vibration(clean_stream):
    """Heavy quantised vibration: unclipped, nothing is flagged; clipped at ±2 g (isolated
    samples at the rails, not in runs), the rail rows are flagged."""
    _, stream, _ = clean_stream
    n = 20000
    rng = np.random.default_rng(8)
    vib = np.round(rng.normal(0.0, 1.5 * G_STANDARD, (n, 3)) / 0.01) * 0.01
    vib[:, 2] += G_STANDARD
    cols = {"time_s": np.arange(n) / 100.0}
    for i, a in enumerate("xyz"):
        cols[f"acc_{a}"] = vib[:, i]
        cols[f"mag_{a}"] = np.full(n, stream.mag[0, i])
        cols[f"gyr_{a}"] = rng.normal(0.0, 0.01, n)
    s, report = stream_from_columns(cols)
    assert report.n_saturated == 0
    full = 2.0 * G_STANDARD
    clipped = {k: (np.clip(v, -full, full) if k.startswith("acc") else v) for k, v in cols.items()}
    s, report = stream_from_columns(clipped)
    rail = (np.abs(vib) >= full).any(axis=1)
    assert rail.sum() > 1000
    assert np.array_equal((s.flags & FLAG_SATURATED) != 0, rail)


def test_steady_readings_are_not_clipping(scenario, tmp_path):
    """A steady 120 rpm (12.6 rad/s, above the 10 rad/s plausibility floor) noise-free or
    coarsely quantised gyro stays at its extreme for most rows: that is not saturation."""
    from nearbit.sim import simulate

    for gyro in ({}, {"lsb_dps": 0.5, "noise_dps": 0.01}):
        sc = scenario(segments=[{"duration_s": 3.0, "rpm": 120.0, "rpm_ramp_s": 0.5}], gyro=gyro)
        stream, _ = simulate(sc)
        assert np.abs(stream.gyr[:, 2]).max() > 10.0
        path = tmp_path / "steady.csv"
        write_stream(stream, path)
        s, report = read_stream(path)
        assert report.n_saturated == 0 and report.warnings == [], (gyro, report.warnings)


def test_time_gap_rows_kept_and_flagged(base, write_csv, cli, tmp_path):
    header, rows = base
    kept = rows[:100] + rows[105:]  # 5 samples missing: a 0.06 s step at 100 Hz
    path = write_csv("gap.csv", header, kept)
    stream, report = read_stream(path)
    assert len(stream) == len(kept)
    assert np.flatnonzero(stream.flags & FLAG_GAP).tolist() == [100]
    assert report.n_gap == 1
    w = report.warnings[0]
    assert "1 time gap(s)" in w and "line 102" in w and "0.99 s to 1.05 s" in w and "0.06 s" in w

    out = tmp_path / "R.csv"
    p = cli("process", path, "-o", out, *REF)
    assert p.returncode == 0
    assert len(p.stderr.splitlines()) == 1 and "time gap" in p.stderr
    res = read_table(out)
    assert len(res["time_s"]) == len(kept)
    res["status"] = reader_status(res["status"])
    assert res["status"][100] == "time_gap"
    assert np.isfinite(res["inc_deg"][100])  # a gap does not make the reading unusable
    assert (res["status"][np.arange(len(kept)) != 100] == "ok").all()


def test_several_kinds_of_bad_samples_one_warning_line(base, write_csv):
    header, rows = base

    def fn(h, rs):
        rs[3][h.index("mag_z")] = "nan"
        for r in (7, 8, 9):
            rs[r][h.index("acc_x")] = "60.0"
    h2, r2 = edited(base, fn)
    r2 = r2[:150] + r2[160:]
    path = write_csv("mixed.csv", h2, r2)
    stream, report = read_stream(path)
    assert (report.n_nan, report.n_saturated, report.n_gap) == (1, 3, 1)
    # one line that counts every kind
    assert len(report.warnings) == 1
    w = report.warnings[0]
    assert "1 row(s) with NaN" in w and "3 row(s) with saturated" in w and "1 time gap(s)" in w
    from nearbit.streams import flag_reasons
    reasons = flag_reasons(stream.flags)
    assert reasons[3] == "nan_reading" and reasons[8] == "saturated" and reasons[150] == "time_gap"
    assert (reasons == "").sum() == len(r2) - 5


def test_extra_columns_ignored_with_one_warning(base, write_csv, clean_stream):
    header, rows = base
    path = write_csv("extra.csv", header[:4] + ["temp_c"] + header[4:] + ["comment"],
                     [r[:4] + ["81.5"] + r[4:] + ["free text"] for r in rows])
    stream, report = read_stream(path)
    assert len(report.warnings) == 1
    assert "temp_c" in report.warnings[0] and "comment" in report.warnings[0]
    ref, _ = read_stream(clean_stream[0])
    assert np.array_equal(stream.acc, ref.acc) and np.array_equal(stream.mag, ref.mag)


def test_extra_columns_cli(base, write_csv, cli, tmp_path, clean_stream):
    header, rows = base
    path = write_csv("extra.csv", header + ["temp_c"], [r + ["81.5"] for r in rows])
    out, ref_out = tmp_path / "R.csv", tmp_path / "ref.csv"
    p = cli("process", path, "-o", out, *REF)
    assert p.returncode == 0
    assert len(p.stderr.splitlines()) == 1 and "ignoring extra column temp_c" in p.stderr
    assert cli("process", clean_stream[0], "-o", ref_out, *REF).returncode == 0
    assert out.read_bytes() == ref_out.read_bytes()


# --- units ------------------------------------------------------------------------------

UNIT_CASES = [
    ("g", Units(accel="g"), {"acc": 1.0 / G_STANDARD}),
    ("nT", Units(mag="nT"), {"mag": 1000.0}),
    ("gauss", Units(mag="gauss"), {"mag": 0.01}),
    ("deg/s", Units(gyro="deg/s"), {"gyr": 180.0 / np.pi}),
    ("all", Units(accel="g", mag="nT", gyro="deg/s"), {"acc": 1.0 / G_STANDARD, "mag": 1000.0, "gyr": 180.0 / np.pi}),
]


@pytest.mark.parametrize("case", UNIT_CASES, ids=[c[0] for c in UNIT_CASES])
def test_unit_options_api(base, write_csv, clean_stream, case):
    _, units, factors = case
    h, rows = base
    for ch, f in factors.items():
        h, rows = edited((h, rows), scaled([f"{ch}_{a}" for a in "xyz"], f))
    path = write_csv("units.csv", h, rows)
    stream, report = read_stream(path, units=units)
    ref, _ = read_stream(clean_stream[0])
    assert report.warnings == []
    for k in ("acc", "mag", "gyr"):
        a, b = getattr(stream, k), getattr(ref, k)
        assert np.abs(a - b).max() <= 1e-14 * np.abs(b).max(), k


def test_unit_options_cli_same_result(base, write_csv, cli, clean_stream, tmp_path):
    """--accel-unit g, --mag-unit nT / gauss, --gyro-unit deg/s: the canonical result."""
    ref_out = tmp_path / "ref.csv"
    assert cli("process", clean_stream[0], "-o", ref_out, *REF).returncode == 0
    ref = read_table(ref_out)
    runs = {
        "g-nT": ({"acc": 1.0 / G_STANDARD, "mag": 1000.0}, ["--accel-unit", "g", "--mag-unit", "nT"]),
        "gauss-degs": ({"mag": 0.01, "gyr": 180.0 / np.pi}, ["--mag-unit", "gauss", "--gyro-unit", "deg/s"]),
    }
    for name, (factors, opts) in runs.items():
        h, rows = base
        for ch, f in factors.items():
            h, rows = edited((h, rows), scaled([f"{ch}_{a}" for a in "xyz"], f))
        path = write_csv(f"{name}.csv", h, rows)
        out = tmp_path / f"{name}-R.csv"
        p = cli("process", path, "-o", out, *REF, *opts)
        assert p.returncode == 0 and p.stderr == "", (name, p.stderr)
        res = read_table(out)
        assert np.array_equal(res["time_s"], ref["time_s"])
        for c in ("inc_deg", "azi_deg", "gtf_deg", "mtf_deg"):
            d = np.abs((res[c] - ref[c] + 180.0) % 360.0 - 180.0)
            assert d.max() < 1e-9, (name, c)
        assert list(res["status"]) == list(ref["status"])
    # and a wrong unit option on canonical data is refused, not silently converted
    p = cli("process", clean_stream[0], "-o", tmp_path / "x.csv", *REF, "--mag-unit", "gauss")
    assert p.returncode == 2 and len(p.stderr.splitlines()) == 1 and "--mag-unit" in p.stderr


def test_wrong_unit_option_names_the_option(clean_stream):
    with pytest.raises(StreamError, match="after --mag-unit nT.*check --mag-unit"):
        read_stream(clean_stream[0], units=Units(mag="nT"))
    with pytest.raises(StreamError, match="after --mag-unit gauss.*check --mag-unit"):
        read_stream(clean_stream[0], units=Units(mag="gauss"))
    with pytest.raises(StreamError, match="unknown mag unit 'mT'"):
        Units(mag="mT")


def test_depth_column_and_feet(base, write_csv):
    header, rows = base
    md = ["" if i % 3 else repr(1000.0 + 0.01 * i) for i in range(len(rows))]
    path = write_csv("md.csv", header + ["md_m"], [r + [m] for r, m in zip(rows, md)])
    s, report = read_stream(path)
    assert report.warnings == []
    assert np.isnan(s.md[1]) and s.md[3] == 1000.03
    s_ft, _ = read_stream(path, units=Units(depth="ft"))
    assert s_ft.md[3] == pytest.approx(1000.03 * 0.3048, rel=1e-15)


# --- writing and Parquet ----------------------------------------------------------------

@pytest.mark.parametrize("ext", ["csv", "parquet"])
def test_write_read_round_trip_exact(clean_stream, tmp_path, ext):
    _, stream, _ = clean_stream
    md = np.where(np.arange(len(stream)) % 4 == 0, 2500.0 + np.arange(len(stream)) * 1e-3, np.nan)
    s = SensorStream(stream.time, stream.acc, stream.mag, stream.gyr, md=md)
    path = tmp_path / f"s.{ext}"
    write_stream(s, path)
    back, report = read_stream(path)
    assert report.warnings == []
    for k in ("time", "acc", "mag", "gyr"):
        assert np.array_equal(getattr(back, k), getattr(s, k)), k
    assert np.array_equal(np.isnan(back.md), np.isnan(md))
    assert np.array_equal(back.md[~np.isnan(md)], md[~np.isnan(md)])
    assert not list(tmp_path.glob(".*partial"))
    if ext == "csv":
        assert path.read_text().splitlines()[2].endswith(",")  # unknown depth: an empty field


def test_parquet_validation(clean_stream, tmp_path):
    _, stream, _ = clean_stream
    df = pd.DataFrame({c: v for c, v in zip(COLS, [stream.time, *stream.acc.T, *stream.mag.T, *stream.gyr.T])})
    p = tmp_path / "missing.parquet"
    df.drop(columns=["mag_y"]).to_parquet(p)
    with pytest.raises(StreamError, match="missing column mag_y"):
        read_stream(p)
    p = tmp_path / "time.parquet"
    d2 = df.copy()
    d2.loc[20, "time_s"] = d2.loc[19, "time_s"]
    d2.to_parquet(p)
    with pytest.raises(StreamError, match="time not strictly increasing"):
        read_stream(p)
    p = tmp_path / "g.parquet"
    d3 = df.copy()
    d3[["acc_x", "acc_y", "acc_z"]] /= G_STANDARD
    d3.to_parquet(p)
    with pytest.raises(StreamError, match="looks like g"):
        read_stream(p)
    s, _ = read_stream(p, units=Units(accel="g"))
    assert np.abs(s.acc - stream.acc).max() < 1e-13
    p = tmp_path / "empty.parquet"
    df.iloc[:0].to_parquet(p)
    with pytest.raises(StreamError, match="header only"):
        read_stream(p)
    p = tmp_path / "junk.parquet"
    p.write_bytes(b"not parquet at all")
    with pytest.raises(StreamError, match="cannot read as Parquet"):
        read_stream(p)


def test_stream_from_columns_validates_like_files(clean_stream):
    _, stream, _ = clean_stream
    cols = {c: v for c, v in zip(COLS, [stream.time, *stream.acc.T, *stream.mag.T, *stream.gyr.T])}
    s, report = stream_from_columns(pd.DataFrame(cols))
    assert np.array_equal(s.acc, stream.acc) and report.warnings == []
    bad = dict(cols)
    bad["time_s"] = cols["time_s"][::-1].copy()
    with pytest.raises(StreamError, match="not strictly increasing"):
        stream_from_columns(bad)
    with pytest.raises(StreamError, match="missing column gyr_x"):
        stream_from_columns({k: v for k, v in cols.items() if k != "gyr_x"})


def test_missing_file_and_directory(tmp_path):
    with pytest.raises(StreamError, match="no such file"):
        read_stream(tmp_path / "nope.csv")
    with pytest.raises(StreamError, match="is a directory"):
        read_stream(tmp_path)

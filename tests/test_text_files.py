"""A file that is not UTF-8 text, given to any command: exit 2 and one line naming the file
(and the line, where there is one); no traceback (before: UnicodeDecodeError everywhere)."""
from __future__ import annotations

import gzip

import pytest

REF = ("--field-ut", "53.74", "--dip-deg", "55.8")


@pytest.fixture(scope="module")
def good(short_sensors_csv):
    return short_sensors_csv


def _damaged(good, tmp_path, kind):
    data = good.read_bytes()
    path = tmp_path / f"{kind}.csv"
    if kind == "gzip":
        path.write_bytes(gzip.compress(data))
    elif kind == "utf16":
        path.write_bytes(data.decode().encode("utf-16"))
    elif kind == "binary":
        path.write_bytes(bytes(range(256)) * 8)
    elif kind == "latin1_header":
        path.write_bytes(data.replace(b"acc_x", b"acc_x\xe9", 1))
    elif kind == "latin1_late":
        path.write_bytes(data + b"9.5,\xe9\n")
    return path, data.count(b"\n") + 1


COMMANDS = {
    "process": lambda p, tmp: ("process", p, "-o", tmp / "r.csv", *REF),
    "qc": lambda p, tmp: ("qc", p, *REF),
    "axial": lambda p, tmp: ("axial", p, "-o", tmp / "a.csv", *REF),
    "survey": lambda p, tmp: ("survey", p, "-o", tmp / "s.csv", "--md-step", "1"),
    "evaluate": lambda p, tmp: ("evaluate", p, p),
}


@pytest.mark.parametrize("kind", ["gzip", "utf16", "binary", "latin1_header", "latin1_late"])
@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_not_utf8_text_is_one_line(cli, good, tmp_path, kind, command):
    path, last_line = _damaged(good, tmp_path, kind)
    p = cli(*COMMANDS[command](path, tmp_path))
    assert p.returncode == 2, p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in p.stderr, p.stderr
    assert str(path.name) in lines[0]
    if kind == "latin1_late":
        assert f"line {last_line}" in lines[0]
    if kind == "gzip":
        assert "gzip" in lines[0]


@pytest.mark.parametrize("damage,extra,needle", [
    ("ms", (), "milliseconds"),
    ("dps", (), "--gyro-unit deg/s"),
    ("none", ("--gyro-unit", "deg/s"), "drop --gyro-unit deg/s"),
    ("sign", (), "opposite to the fluxgates"),
])
def test_time_and_gyro_units_recognised_from_the_rotation(cli, good, tmp_path, damage, extra, needle):
    # the fluxgates' phase turns back by ω_z·dt a sample: a time base in ms, a gyro in deg/s
    # (or the reverse), or a flipped gyr_z show in their ratio, not in any reading's size
    import numpy as np

    from nearbit.streams.io import read_table, write_table

    cols = read_table(good)
    if damage == "ms":
        cols["time_s"] = cols["time_s"] * 1000.0
    elif damage == "dps":
        for c in ("gyr_x", "gyr_y", "gyr_z"):
            cols[c] = np.degrees(cols[c])
    elif damage == "sign":
        cols["gyr_z"] = -cols["gyr_z"]
    path = tmp_path / "units.csv"
    write_table(cols, path)
    p = cli("process", path, "-o", tmp_path / "r.csv", *REF, *extra)
    assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1 and needle in p.stderr, p.stderr
    ok = cli("process", good, "-o", tmp_path / "r2.csv", *REF)
    assert ok.returncode == 0, ok.stderr


@pytest.mark.parametrize("sep,name", [(";", "semicolon"), ("\t", "tab")])
def test_other_separators_are_named(cli, good, tmp_path, sep, name):
    path = tmp_path / "sep.csv"
    path.write_text(good.read_text().replace(",", sep))
    p = cli("process", path, "-o", tmp_path / "r.csv", *REF)
    assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1 and f"{name}-separated" in p.stderr


@pytest.mark.parametrize("args,needle", [
    (("process", "FOLDER", "-o", "r.csv", *REF), "is a directory"),
    (("process", "GOOD", "-o", "r.csv", "--field-ut", "abc", "--dip-deg", "55"), "not a valid float"),
    (("process",), "Missing argument"),
    (("frobnicate",), "No such command"),
])
def test_command_line_mistakes_are_one_line(cli, good, tmp_path, args, needle):
    args = [str(tmp_path) if a == "FOLDER" else str(good) if a == "GOOD" else
            str(tmp_path / a) if a == "r.csv" else a for a in args]
    p = cli(*args)
    assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1 and needle in p.stderr, p.stderr
    assert p.stderr.startswith("nearbit: ")


@pytest.mark.parametrize("column,kind", [("time_s", "timestamp"), ("acc_x", "bool"), ("gyr_z", "string")])
def test_parquet_columns_that_are_not_numbers(cli, good, tmp_path, column, kind):
    import pyarrow as pa
    import pyarrow.parquet as pq

    from nearbit.streams.io import read_table

    cols = read_table(good)
    arrays = {k: pa.array(v) for k, v in cols.items()}
    n = len(cols["time_s"])
    if kind == "timestamp":
        arrays[column] = pa.array((cols["time_s"] * 1e6).astype("int64"), type=pa.timestamp("us"))
    elif kind == "bool":
        arrays[column] = pa.array(cols[column] > 0)
    else:
        arrays[column] = pa.array([f"{x:.4f}" for x in cols[column]])
    path = tmp_path / "s.parquet"
    pq.write_table(pa.table(arrays), path)
    assert n > 0
    p = cli("process", path, "-o", tmp_path / "r.csv", *REF)
    assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1 and f"column '{column}'" in p.stderr, p.stderr

"""Property-based: random damage to a valid sensors file (bytes flipped, cells replaced,
rows swapped or cut) is either read (a clean stream) or refused with a StreamError, never
another exception (a traceback for the user). Bounded to stay fast; a longer run:
``pytest tests/test_reader_fuzz.py --hypothesis-seed=N`` with NEARBIT_FUZZ_EXAMPLES."""
from __future__ import annotations

import os

import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from nearbit.streams.io import StreamError, read_stream  # noqa: E402

EXAMPLES = int(os.environ.get("NEARBIT_FUZZ_EXAMPLES", "60"))


@pytest.fixture(scope="module")
def valid_bytes(short_sensors_csv):
    lines = short_sensors_csv.read_bytes().split(b"\n")
    return b"\n".join(lines[:120]) + b"\n"  # header and 119 rows: enough to damage


CELLS = st.sampled_from([b"", b"nan", b"inf", b"-inf", b"1e400", b"abc", b"\xe9", b"1,2", b'"', b"0x10",
                         b"1e308", b"-0", b" ", b"\x00", b"\xff\xfe"])


@settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_damaged_csv_is_read_or_refused(valid_bytes, tmp_path_factory, data):
    rows = valid_bytes.split(b"\n")
    kind = data.draw(st.sampled_from(["flip", "cell", "swap", "cut", "dup_header", "drop_column"]))
    if kind == "flip":
        buf = bytearray(valid_bytes)
        for _ in range(data.draw(st.integers(1, 5))):
            i = data.draw(st.integers(0, len(buf) - 1))
            buf[i] = data.draw(st.integers(0, 255))
        out = bytes(buf)
    elif kind == "cell":
        r = data.draw(st.integers(0, len(rows) - 2))
        cells = rows[r].split(b",")
        c = data.draw(st.integers(0, len(cells) - 1))
        cells[c] = data.draw(CELLS)
        rows[r] = b",".join(cells)
        out = b"\n".join(rows)
    elif kind == "swap":
        i, j = data.draw(st.integers(1, len(rows) - 2)), data.draw(st.integers(1, len(rows) - 2))
        rows[i], rows[j] = rows[j], rows[i]
        out = b"\n".join(rows)
    elif kind == "cut":
        out = valid_bytes[: data.draw(st.integers(0, len(valid_bytes)))]
    elif kind == "dup_header":
        out = rows[0] + b"\n" + valid_bytes
    else:
        c = data.draw(st.integers(0, 9))
        out = b"\n".join(b",".join(x for k, x in enumerate(r.split(b",")) if k != c) for r in rows)
    path = tmp_path_factory.mktemp("fuzz") / "s.csv"
    path.write_bytes(out)
    try:
        stream, _ = read_stream(path)
    except StreamError as exc:
        assert str(exc).startswith(str(path)), str(exc)  # the one line names the file
        return
    assert len(stream.time) > 0


@settings(max_examples=max(10, EXAMPLES // 3), deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data(), command=st.sampled_from(["process", "axial"]))
def test_damaged_csv_through_the_cli_is_a_result_or_one_line(valid_bytes, tmp_path_factory, cli_in_process, data,
                                                             command):
    buf = bytearray(valid_bytes)
    for _ in range(data.draw(st.integers(1, 8))):
        i = data.draw(st.integers(0, len(buf) - 1))
        buf[i] = data.draw(st.sampled_from(list(b"0123456789.,-e\nn\xe9 ")))
    d = tmp_path_factory.mktemp("fuzzcli")
    src = d / "s.csv"
    src.write_bytes(bytes(buf))
    code, err = cli_in_process([command, src, "-o", d / "r.csv", "--field-ut", "53.74", "--dip-deg", "55.8"])
    assert code in (0, 2), (code, err)
    if code == 2:
        assert len(err.strip().splitlines()) == 1 and err.startswith("nearbit: "), err
        assert not (d / "r.csv").exists()
    else:
        assert (d / "r.csv").exists() and ((d / "r.json").exists() or command == "axial")
        assert all(line.startswith("nearbit: warning:") for line in err.strip().splitlines() if line), err

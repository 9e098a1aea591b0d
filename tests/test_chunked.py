"""Streams of any length: the reader hands a file block by block, the real-time methods run
block by block (``api.StreamProcessor``) and the result is written as it comes; all of it
equals the one-batch run, row for row, and nothing is lost at a block boundary.
"""
from __future__ import annotations

import copy

import numpy as np
import pytest

import nearbit
from nearbit import api
from nearbit.sim import scenario_from_dict, simulate
from nearbit.streams import io as nio
from nearbit.streams import write_stream
from nearbit.streams.io import StreamError, iter_stream, read_stream

from conftest import NOISE_FREE


@pytest.fixture(scope="module")
def run_files(tmp_path_factory):
    """A simulated run with vibration, a NaN row, a gross error, a gap that falls on a block
    boundary of 700 rows, and a known depth on some rows; as CSV and as Parquet."""
    sc = copy.deepcopy(NOISE_FREE)
    sc["sensors"] = {"accel": {"noise_ms2": 0.02, "offset_m": [0.02, -0.01]}}
    sc["segment"].insert(2, {"duration_s": 15.0, "rpm": 80.0, "vibration_g": [0.3, 0.3, 0.3],
                             "inclination_deg": 97.0, "azimuth_deg": 216.0})
    stream, _ = simulate(scenario_from_dict(sc))
    keep = np.ones(len(stream), bool)
    keep[700:703] = False  # a gap: the rows 700-702 lost, so row 700 of the file follows 699
    s = stream.slice(0, len(stream))
    s.time, s.acc, s.mag, s.gyr = s.time[keep], s.acc[keep], s.mag[keep], s.gyr[keep]
    s.flags = s.flags[keep]
    s.acc[123] = np.nan
    s.mag[1500] = [400.0, 0.0, 0.0]  # gross: 8 times the field
    md = np.full(len(s), np.nan)
    md[::50] = 1000.0 + 0.01 * np.arange(len(s))[::50]
    s.md = md
    d = tmp_path_factory.mktemp("chunked")
    write_stream(s, d / "sensors.csv")
    write_stream(s, d / "sensors.parquet")
    return d, s.reference


@pytest.mark.parametrize("name", ["sensors.csv", "sensors.parquet"])
def test_blocks_join_to_the_whole_read(run_files, name):
    d, _ = run_files
    whole, rep_whole = read_stream(d / name)
    blocks, rep = iter_stream(d / name, block_rows=700)
    parts = list(blocks)
    assert [len(p) for p in parts] == [700] * (len(whole) // 700) + ([len(whole) % 700] if len(whole) % 700 else [])
    for key in ("time", "acc", "mag", "gyr", "md", "flags"):
        joined = np.concatenate([getattr(p, key) for p in parts])
        np.testing.assert_array_equal(joined, getattr(whole, key), err_msg=key)
    # the gap on the block boundary is flagged, once, and the warning is the same line
    assert whole.flags[700] & nio.FLAG_GAP and parts[1].flags[0] & nio.FLAG_GAP
    assert rep.warnings == rep_whole.warnings and "1 time gap(s)" in rep.warnings[-1]
    assert (rep.n_nan, rep.n_gap) == (rep_whole.n_nan, rep_whole.n_gap) == (1, 1)


@pytest.mark.parametrize("method", ["nearbit", "paper", "direct"])
def test_processing_block_by_block_equals_one_batch(run_files, method):
    d, ref = run_files
    whole, _ = read_stream(d / "sensors.csv")
    one = api.process(whole, method=method, reference=ref, accel_offset_m=(0.02, -0.01))
    runner = api.StreamProcessor(method, ref, (0.02, -0.01))
    blocks, _ = iter_stream(d / "sensors.csv", block_rows=333)
    pieces = [runner.process(b) for b in blocks]
    assert len(pieces) > 5
    for col, ref_values in one.columns().items():
        got = np.concatenate([p.columns()[col] for p in pieces])
        if ref_values.dtype == object:
            assert list(got) == list(ref_values), col
        else:
            np.testing.assert_array_equal(got, ref_values, err_msg=col)
    assert "outlier" in one.status[1500]


def test_the_offline_method_is_not_a_stream_processor():
    ref = nearbit.ReferenceField(total_ut=50.0, dip_deg=60.0) if hasattr(nearbit, "ReferenceField") else None
    from nearbit.streams.stream import ReferenceField

    with pytest.raises(ValueError, match="whole stream"):
        api.StreamProcessor("nearbit-offline", ref or ReferenceField(total_ut=50.0, dip_deg=60.0))
    with pytest.raises(ValueError, match="unknown method"):
        api.StreamProcessor("kalman", ReferenceField(total_ut=50.0, dip_deg=60.0))


@pytest.mark.parametrize("method", ["nearbit", "nearbit-offline"])
def test_cli_result_is_the_same_file_whatever_the_block_size(run_files, tmp_path, monkeypatch, cli_in_process, method):
    d, ref = run_files
    args = ["process", d / "sensors.csv", "--field-ut", ref.total_ut, "--dip-deg", ref.dip_deg,
            "--declination-deg", ref.declination_deg, "--accel-offset-m", "0.02,-0.01", "--method", method]
    code, err = cli_in_process(args + ["-o", tmp_path / "whole.csv"])
    assert code == 0, err
    monkeypatch.setattr(nio, "BLOCK_ROWS", 256)
    monkeypatch.setattr(api, "PIECE_ROWS", 100)
    code, err2 = cli_in_process(args + ["-o", tmp_path / "blocks.csv"])
    assert code == 0, err2
    assert (tmp_path / "whole.csv").read_bytes() == (tmp_path / "blocks.csv").read_bytes()
    import json

    a, b = (json.loads((tmp_path / f"{n}.json").read_text()) for n in ("whole", "blocks"))
    assert a["rows"] == b["rows"] == len(read_stream(d / "sensors.csv")[0])
    assert a["status_counts"] == b["status_counts"] and sum(a["status_counts"].values()) == a["rows"]
    assert err.count("time gap") == err2.count("time gap") == 1


def test_a_bad_cell_far_into_the_file_fails_in_one_line_and_writes_nothing(run_files, tmp_path, monkeypatch,
                                                                              cli_in_process):
    d, ref = run_files
    lines = (d / "sensors.csv").read_text().splitlines()
    cells = lines[1801].split(",")
    cells[4] = "oops"
    lines[1801] = ",".join(cells)
    bad = tmp_path / "bad.csv"
    bad.write_text("\n".join(lines) + "\n")
    monkeypatch.setattr(nio, "BLOCK_ROWS", 256)
    code, err = cli_in_process(["process", bad, "--field-ut", ref.total_ut, "--dip-deg", ref.dip_deg,
                                "-o", tmp_path / "r.csv"])
    assert code == 2
    assert err.strip().splitlines()[-1].endswith("line 1802, column 'mag_x': non-numeric value 'oops'"), err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.csv"]


def test_time_going_back_across_a_block_boundary_names_its_line(run_files, tmp_path):
    d, _ = run_files
    lines = (d / "sensors.csv").read_text().splitlines()
    cells = lines[701].split(",")  # data row 700: the first of the second block of 700
    cells[0] = "0.5"
    lines[701] = ",".join(cells)
    bad = tmp_path / "back.csv"
    bad.write_text("\n".join(lines) + "\n")
    blocks, _ = iter_stream(bad, block_rows=700)
    with pytest.raises(StreamError, match=r"line 702, column 'time_s': time not strictly increasing \(0.5 after "):
        list(blocks)



def test_a_write_that_fails_in_the_writer_thread_stops_the_run_and_leaves_nothing(tmp_path):
    """Pieces are written by a thread of their own: a failure there reaches the caller as
    the one-line error, the producer stops (it is not left blocked on a full queue), and
    neither RESULT nor RESULT.json is left behind."""
    from nearbit.runs import WRITE_QUEUE, write_pieces

    class Piece:
        def __init__(self, i):
            self.i = i
            self.inc = np.zeros(10)
            self.status = np.array(["ok"] * 10, dtype=object)

        def __len__(self):
            return 10

        def write_to(self, out):
            if self.i == 2:
                raise StreamError(f"{out.path}: cannot write: No space left on device")
            out.write({"time_s": np.arange(10.0) + 10 * self.i})

    made = []

    def pieces():
        for i in range(50):
            made.append(i)
            yield Piece(i)

    out = tmp_path / "R.csv"
    with pytest.raises(StreamError, match="R.csv: cannot write: No space left"):
        write_pieces(pieces(), out, {})
    assert not out.exists() and not out.with_suffix(".json").exists()
    assert list(tmp_path.iterdir()) == []  # no temporary left either
    assert len(made) <= 3 + WRITE_QUEUE + 2  # stopped soon after the failure, not run to the end
    # and when nothing fails, every piece is in the file in order
    write_pieces((p for p in [Piece(0), Piece(1), Piece(3)]), out, {})
    from nearbit.streams.io import read_table

    assert np.array_equal(read_table(out)["time_s"], np.r_[np.arange(10.0), np.arange(10.0) + 10, np.arange(10.0) + 30])

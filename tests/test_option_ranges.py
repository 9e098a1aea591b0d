"""Every numeric option is range-checked where it is parsed: exit 2, one stderr line naming
the option and the range, no result written (the classes silently accepted before)."""
from __future__ import annotations

import pytest

from nearbit.cli.options import RANGES

REF = ("--field-ut", "53.74", "--dip-deg", "55.8")


@pytest.fixture(scope="module")
def sensors(short_sensors_csv):
    return short_sensors_csv


@pytest.mark.parametrize("args,option", [
    (("--field-ut", "95", "--dip-deg", "55"), "--field-ut"),
    (("--field-ut", "nan", "--dip-deg", "55"), "--field-ut"),
    (REF + ("--declination-deg", "nan"), "--declination-deg"),
    (REF + ("--declination-deg", "1000"), "--declination-deg"),
    (REF + ("--gravity", "-9.8"), "--gravity"),
    (REF + ("--gravity", "0"), "--gravity"),
    (REF + ("--gravity", "1e6"), "--gravity"),
    (REF + ("--accel-offset-m", "1e9,0"), "--accel-offset-m"),
    (REF + ("--accel-range-g", "0"), "--accel-range-g"),
    (REF + ("--accel-range-g", "-2"), "--accel-range-g"),
    (REF + ("--gyro-range-dps", "nan"), "--gyro-range-dps"),
    (REF + ("--dip-sigma-deg", "-1"), "--dip-sigma-deg"),
])
def test_process_refuses_out_of_range_options(cli, sensors, tmp_path, args, option):
    out = tmp_path / "r.csv"
    p = cli("process", sensors, "-o", out, *args)
    assert p.returncode == 2
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and option in lines[0] and "Traceback" not in p.stderr, p.stderr
    assert not out.exists()


def test_other_commands_refuse_out_of_range_options(cli, sensors, tmp_path):
    for args, option in ((("qc", sensors, *REF, "--window-s", "0"), "--window-s"),
                         (("qc", sensors, *REF, "--window-s", "nan"), "--window-s"),
                         (("qc", sensors, *REF, "--min-stop-s", "0"), "--min-stop-s")):
        p = cli(*args)
        assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1 and option in p.stderr, p.stderr


def test_every_range_is_finite_and_ordered():
    for name, (lo, hi, _, _) in RANGES.items():
        assert name.startswith("--") and lo < hi


@pytest.mark.parametrize("command", ["process", "survey", "qc", "axial"])
def test_output_equal_to_the_input_is_refused_and_the_input_kept(cli, sensors, tmp_path, command):
    import shutil

    src = tmp_path / "in.csv"
    shutil.copy(sensors, src)
    before = src.read_bytes()
    args = {"process": ("process", src, "-o", src, *REF), "survey": ("survey", src, "-o", src, "--md-step", "1"),
            "qc": ("qc", src, *REF, "-o", src), "axial": ("axial", src, "-o", src, *REF)}[command]
    p = cli(*args)
    assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1 and "overwrite the input" in p.stderr
    assert src.read_bytes() == before


@pytest.mark.parametrize("text,needle", [
    ('[nearbit]\nrest_rpm = "x"\n', "is not a number"),
    ("nearbit = 3\n", "must be a table"),
    ("[nearbit]\nrest_rpm = -5\n", ">= 0"),
    ("[nearbit]\nrest_rpm = nan\n", ">= 0"),
    ("[nearbit]\nrest_rpm = true\n", "is not a number"),
])
def test_bad_config_values_are_one_line(cli, sensors, tmp_path, text, needle):
    cfg = tmp_path / "c.toml"
    cfg.write_text(text)
    p = cli("process", sensors, "-o", tmp_path / "r.csv", *REF, "--config", cfg)
    assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1 and needle in p.stderr, p.stderr


def test_binary_config_is_one_line(cli, sensors, tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_bytes(bytes(range(128, 256)))
    p = cli("process", sensors, "-o", tmp_path / "r.csv", *REF, "--config", cfg)
    assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1 and "UTF-8" in p.stderr


def test_a_folder_in_the_way_of_the_json_is_refused_before_any_work(cli, sensors, tmp_path):
    (tmp_path / "r.json").mkdir()
    p = cli("process", sensors, "-o", tmp_path / "r.csv", *REF)
    assert p.returncode == 2 and "folder is in the way" in p.stderr and len(p.stderr.strip().splitlines()) == 1
    assert sorted(x.name for x in tmp_path.iterdir()) == ["r.json"]


def _pieces(n_pieces=2, rows=3):
    """A result in pieces, as the chunked `process` hands them to the writer."""
    import numpy as np

    from nearbit.streams.results import SurveyResult

    out = []
    for k in range(n_pieces):
        t = np.arange(rows, dtype=float) + k * rows
        out.append(SurveyResult(time=t, inc=np.full(rows, 10.0), azi=np.full(rows, np.nan), gtf=np.full(rows, 5.0),
                                mtf=np.full(rows, 6.0), status=np.array(["ok"] * rows, dtype=object)))
    return out


class _NoBar:
    def update(self, piece):
        pass

    def close(self):
        pass


def test_result_and_json_are_both_or_neither(tmp_path, monkeypatch):
    import json as _json
    import os

    from nearbit import runs as climain
    from nearbit.cli.errors import UserError

    out = tmp_path / "r.csv"
    rows, no_estimate = climain.write_pieces(iter(_pieces()), out, {"a": 1}, _NoBar())
    assert (rows, no_estimate) == (6, 0)
    assert _json.loads((tmp_path / "r.json").read_text()) == {"a": 1, "rows": 6, "status_counts": {"ok": 6}}
    lines = out.read_text().splitlines()
    assert len(lines) == 7 and lines[0].startswith('"time_s","inc_deg","azi_deg"') and lines[1].startswith("0,10,,5,6")

    real = os.replace

    def broken(src, dst):
        if str(dst).endswith(".json"):
            raise OSError(28, "No space left on device")
        return real(src, dst)

    out2 = tmp_path / "s.csv"
    monkeypatch.setattr(os, "replace", broken)
    monkeypatch.setattr("nearbit.streams.io.os.replace", broken)
    from nearbit.streams.io import StreamError

    with pytest.raises((UserError, StreamError), match="s.json: cannot write"):
        climain.write_pieces(iter(_pieces()), out2, {"a": 1}, _NoBar())
    left = sorted(x.name for x in tmp_path.iterdir())
    assert left == ["r.csv", "r.json"], left  # no s.csv without its JSON, no hidden temporary

    # a piece that fails half-way (a bad cell far into a long file) leaves nothing either
    def failing():
        yield _pieces()[0]
        raise StreamError("x.csv: line 99: non-numeric value")

    with pytest.raises(StreamError, match="line 99"):
        climain.write_pieces(failing(), tmp_path / "u.csv", {"a": 1}, _NoBar())
    assert sorted(x.name for x in tmp_path.iterdir()) == ["r.csv", "r.json"]


def test_a_stale_temporary_or_a_folder_in_its_place_is_not_in_the_way(tmp_path):
    # before: a folder named like the old fixed temporary (.RESULT.json.partial) ended in a
    # traceback; the temporaries' names are now unique
    from nearbit import runs as climain

    (tmp_path / ".r.json.partial").mkdir()
    (tmp_path / ".r.csv.partial").write_text("stale")
    climain.write_pieces(iter(_pieces()), tmp_path / "r.csv", {"a": 1}, _NoBar())
    assert (tmp_path / "r.csv").is_file() and (tmp_path / "r.json").is_file()
    assert sorted(x.name for x in tmp_path.iterdir()) == [".r.csv.partial", ".r.json.partial", "r.csv", "r.json"]


def test_results_get_the_mode_of_a_new_file(tmp_path):
    """An atomically written output is not left private (mkstemp's 0600): it gets 0666 less
    the umask, as any new file."""
    import os

    from nearbit.streams.io import atomic_path

    mask = os.umask(0o022)
    os.umask(mask)
    with atomic_path(tmp_path / "r.csv") as tmp:
        tmp.write_text("x\n")
    assert (tmp_path / "r.csv").stat().st_mode & 0o777 == 0o666 & ~mask


def test_arrow_columns_from_buffers_equal_pyarrows_own():
    """The buffer-built Arrow columns of the writers and readers are pyarrow's own arrays
    (values, nulls, types), for every dtype the results carry, sliced and chunked inputs."""
    import numpy as np
    import pyarrow as pa

    from nearbit.streams.io import _arrow_array, _arrow_strings, _float_column

    rng = np.random.default_rng(2)
    for dtype in (np.float64, np.float32, np.int64, np.int8, np.uint16):
        v = (rng.normal(size=1000) * 100).astype(dtype)
        mask = rng.random(1000) < 0.2
        assert _arrow_array(v).equals(pa.array(v))
        assert _arrow_array(v, mask).equals(pa.array(v, mask=mask))
        assert _arrow_array(v, np.zeros(1000, bool)).equals(pa.array(v))
    b = rng.random(50) < 0.5
    assert _arrow_array(b).equals(pa.array(b))
    words = ["ok", "mag_disturbed+outlier", "", "µ-unicode", "warm_up"] * 7
    assert _arrow_strings(words).equals(pa.array(words, type=pa.string()))
    assert _arrow_strings([]).equals(pa.array([], type=pa.string()))
    for arr in (pa.array([1.5, None, -2.0]), pa.array([1, None, 3]), pa.array([0.5, 1.5, 2.5]).slice(1),
                pa.chunked_array([[1.0, None], [2.0]]), pa.array([1, 2], type=pa.int8())):
        want = np.array([np.nan if x is None else float(x) for x in arr.to_pylist()])
        np.testing.assert_array_equal(_float_column(arr), want)

"""The memory method over a stream in blocks (bounded memory, the backward pass over spilled
state) equals the smoother over the whole stream, row for row, on the cases where the passes
hand something across a block: the first interference fit in a later block (the rows before
it take it), a fluxgate axis dead from the start or found dead later, gaps and corrections
that change on a block's first row, a known depth on a few rows only, blocks of one row.
"""
from __future__ import annotations

import copy

import numpy as np
import pytest

from nearbit import api
from nearbit.fusion.pipeline import PaperSettings
from nearbit.fusion.smoother import concat_results, process_offline, process_offline_blocks
from nearbit.sim import scenario_from_dict, simulate

from conftest import NOISE_FREE


def _stream(seed=3):
    sc = copy.deepcopy(NOISE_FREE)
    sc["seed"] = seed
    sc["sensors"] = {"accel": {"noise_ms2": 0.02, "offset_m": [0.01, 0.0]}, "mag": {"noise_ut": 0.05}}
    sc["segment"].insert(2, {"duration_s": 12.0, "rpm": 70.0, "vibration_g": [0.5, 0.5, 0.5]})
    stream, _ = simulate(scenario_from_dict(sc))
    return stream


def _blocks(stream, sizes):
    out, i, k = [], 0, 0
    while i < len(stream):
        n = sizes[k % len(sizes)]
        out.append(stream.slice(i, i + n))
        i += n
        k += 1
    return out


def _same(a, b):
    ca, cb = a.columns(), b.columns()
    assert list(ca) == list(cb)
    for k in ca:
        if ca[k].dtype == object:
            assert list(ca[k]) == list(cb[k]), k
        else:
            np.testing.assert_array_equal(ca[k], cb[k], err_msg=k)


@pytest.mark.parametrize("sizes", [[250], [1, 499, 37], [10_000]])
def test_blocks_equal_the_whole_stream(sizes):
    stream = _stream()
    md = np.full(len(stream), np.nan)
    md[400:1200:97] = 1500.0 + 0.002 * np.arange(400, 1200, 97)
    stream.md = md
    stream.flags[800] |= 4  # a gap flag on a row that starts a block of 250
    ref = stream.reference
    whole = process_offline(stream, ref, (0.01, 0.0))
    pieces = list(process_offline_blocks(_blocks(stream, sizes), ref, (0.01, 0.0), spill_memory_bytes=200_000))
    assert sum(len(p) for p in pieces) == len(stream)
    _same(whole, concat_results(pieces))
    # the depth exists only between its first and last known rows, interpolated across blocks
    known = np.flatnonzero(np.isfinite(md))
    got = concat_results(pieces).md
    assert np.isnan(got[: known[0]]).all() and np.isnan(got[known[-1] + 1:]).all()
    assert np.isfinite(got[known[0]: known[-1] + 1]).all()
    # the first interference fit is a few turns in: the rows before it carry it
    assert concat_results(pieces).extra["mag_corrected"].all()


@pytest.mark.parametrize("dead_from", [0, 900])
def test_a_dead_fluxgate_axis_is_carried_across_blocks(dead_from):
    stream = _stream(seed=4)
    stream.mag[dead_from:, 0] = 11.25
    ref = stream.reference
    whole = process_offline(stream, ref)
    pieces = list(process_offline_blocks(_blocks(stream, [300]), ref, spill_memory_bytes=100_000))
    joined = concat_results(pieces)
    _same(whole, joined)
    dead = np.array(["mag_dead_axis" in s for s in joined.status])
    assert dead[dead_from + 400:].all()
    if dead_from == 0:
        assert dead.all()  # no live fit before it: dead from the start, its first turns too


def test_the_api_streams_every_method_in_blocks():
    stream = _stream(seed=5)
    stream.mag[700] = [400.0, 0.0, 0.0]  # a gross error: screened once, flagged 'outlier' alone
    stream.acc[701, 0] = np.nan
    ref = stream.reference
    for method in ("nearbit-offline", "nearbit", "direct"):
        whole = api.process(stream, method=method, reference=ref)
        pieces = list(api.process_blocks(_blocks(stream, [333]), method=method, reference=ref))
        _same(whole, concat_results(pieces))
        assert whole.status[700] == "outlier" or whole.status[700].startswith("outlier+"), whole.status[700]
        assert "nan_reading" in whole.status[701]


def test_spill_goes_to_disk_and_is_removed(tmp_path, monkeypatch):
    import tempfile

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    stream = _stream(seed=6)
    gen = process_offline_blocks(_blocks(stream, [200]), stream.reference, spill_memory_bytes=10_000)
    first = next(gen)
    spilled = [p for p in tmp_path.iterdir() if p.name.startswith("nearbit-offline-")]
    assert len(spilled) == 1 and any(spilled[0].iterdir())
    rest = list(gen)
    assert len(first) + sum(len(p) for p in rest) == len(stream)
    assert not any(p.name.startswith("nearbit-offline-") for p in tmp_path.iterdir())


def test_settings_errors_come_before_any_row():
    stream = _stream(seed=7)
    from nearbit.config import ConfigError

    with pytest.raises(ConfigError):
        api.process_blocks([stream], method="nearbit-offline", reference=stream.reference,
                           config={"nearbit": {"kf1": {"no_such_setting": 1.0}}})
    assert isinstance(PaperSettings.nearbit(), PaperSettings)


@pytest.mark.parametrize("memory_bytes", [1 << 30, 0], ids=["memory", "disk"])
def test_spill_writes_symmetric_covariances_as_six_entries_exactly(memory_bytes):
    from nearbit.fusion.smoother import _Spill

    rng = np.random.default_rng(3)
    a = rng.normal(size=(50, 3, 3))
    sym = a @ a.transpose(0, 2, 1)
    sym[7] = np.nan
    asym = sym.copy()
    asym[3, 0, 1] = np.nextafter(asym[3, 1, 0], np.inf)
    spill = _Spill(memory_bytes)
    try:
        spill.put(0, "p_f", sym)
        spill.put(1, "p_f", asym)
        spill.put(0, "q_f", sym)  # not a covariance of the passes: kept as it is
        if spill.dir is None:  # in memory as given
            assert spill.mem[(0, "p_f")].shape == (50, 3, 3)
        else:  # on disk the symmetric block as its 6 entries, the other as it is
            assert np.load(spill._file((0, "p_f"))).shape == (50, 6)
            assert np.load(spill._file((1, "p_f"))).shape == (50, 3, 3)
            assert np.load(spill._file((0, "q_f"))).shape == (50, 3, 3)
        for k, want in ((0, sym), (1, asym)):
            got = spill.get(k, "p_f")
            assert got.shape == (50, 3, 3) and got.flags["C_CONTIGUOUS"]
            np.testing.assert_array_equal(got, want)
        np.testing.assert_array_equal(spill.get(0, "q_f"), sym)
    finally:
        spill.close()

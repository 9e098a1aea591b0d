"""Timestamp jitter and dropped samples: estimates go on, warm-up only at a real gap."""
from __future__ import annotations

import numpy as np
import pytest

import nearbit
from nearbit.sim import load_scenario, simulate
from nearbit.streams.io import read_stream, write_stream
from nearbit.streams.stream import FLAG_GAP


@pytest.fixture(scope="module")
def base():
    stream, _ = simulate(load_scenario("interference"), 40.0)
    return stream


def _warm(res):
    return int(sum("warm_up" in s for s in res.status))


@pytest.mark.parametrize("jitter", [0.3, 0.8, 0.99])
def test_jitter_up_to_a_full_period(base, tmp_path, jitter):
    # each timestamp moved by up to ±jitter/2 periods (0.99: steps from 0.01 to 1.99 periods)
    rng = np.random.default_rng(4)
    period = float(np.median(np.diff(base.time)))
    path = tmp_path / "in.csv"
    write_stream(base, path)
    clean, _ = read_stream(path)
    jit = base.time + rng.uniform(-jitter / 2, jitter / 2, len(base)) * period
    base_j = type(base)(time=jit, acc=base.acc, mag=base.mag, gyr=base.gyr, reference=base.reference)
    write_stream(base_j, tmp_path / "jit.csv")
    stream, report = read_stream(tmp_path / "jit.csv")
    assert report.n_gap == 0
    r0 = nearbit.process(clean, reference=base.reference)
    r1 = nearbit.process(stream, reference=base.reference)
    assert abs(_warm(r1) - _warm(r0)) <= 5
    assert np.isfinite(r1.inc[_warm(r0) + 10:]).all()


def test_one_dropped_sample_is_not_a_gap_two_are(base, tmp_path):
    keep = np.ones(len(base), bool)
    keep[[500, 1500, 2500]] = False  # single drops
    keep[[3000, 3001]] = False  # two in a row
    s = type(base)(time=base.time[keep], acc=base.acc[keep], mag=base.mag[keep], gyr=base.gyr[keep],
                   reference=base.reference)
    write_stream(s, tmp_path / "drop.csv")
    stream, report = read_stream(tmp_path / "drop.csv")
    gaps = np.flatnonzero(stream.flags & FLAG_GAP)
    assert report.n_gap == 1 and len(gaps) == 1
    assert abs(stream.time[gaps[0]] - base.time[3002]) < 1e-9

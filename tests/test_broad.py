"""benchmarks/broad.py's frame chain on BROAD's real trials (skipped without the data).

The benchmark module is imported by path so that these checks run the very functions the
benchmark scores with: the truth must survive q_ES → C_bn → (I, A, T) → q_ES exactly, the
stream built from the IMU must read the gravity the truth predicts, and nearbit's online
estimate on the initial rest of trial 03 (first 15 s only, to stay fast) must match the truth.
"""
import importlib.util
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
DATA = ROOT.parent / "shared" / "data" / "broad"
TRIAL = "03_undisturbed_slow_rotation_C.npz"
HEAD_S = 15.0  #: trial 03 rests for 45 s; its truth starts at 10.9 s


@pytest.fixture(scope="module")
def broad():
    if not (DATA / TRIAL).is_file() or not (DATA / "broad_utils.py").is_file():
        pytest.skip(f"BROAD data not found in {DATA}")
    spec = importlib.util.spec_from_file_location("broad_benchmark", ROOT / "benchmarks" / "broad.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def head(broad):
    """The first HEAD_S seconds of trial 03 with its C_Sb and reference field."""
    trial = broad.load_trial(DATA / TRIAL, max_s=HEAD_S)
    n_rest = broad.rest_rows(trial["movement"], trial["fs"])
    c_sb = broad.choose_c_sb(trial["acc"], n_rest)
    ref = broad.reference_from_rest(trial["acc"], trial["mag"], n_rest)
    return trial, c_sb, ref


def test_c_sb_is_a_rotation_with_a_horizontal_tool_axis(broad, head):
    trial, c_sb, ref = head
    assert np.allclose(c_sb @ c_sb.T, np.eye(3)) and np.isclose(np.linalg.det(c_sb), 1.0)
    f = trial["acc"][: broad.rest_rows(trial["movement"], trial["fs"])].mean(axis=0)
    assert abs(np.dot(c_sb[:, 2], f / np.linalg.norm(f))) < 0.1  # tool z about horizontal
    assert 40.0 < ref.total_ut < 48.0 and 60.0 < ref.dip_deg < 75.0


def test_truth_round_trip(broad):
    trial = broad.load_trial(DATA / TRIAL)
    c_sb = broad.choose_c_sb(trial["acc"], broad.rest_rows(trial["movement"], trial["fs"]))
    assert broad.truth_round_trip(trial, c_sb) < 1e-9
    # and for the other five C_Sb the rule could give (every axis, cyclic completion)
    for k in range(3):
        eye = np.eye(3)
        other = np.column_stack([eye[(k + 1) % 3], eye[(k + 2) % 3], eye[k]])
        assert broad.truth_round_trip(trial, other) < 1e-9


def test_stream_reads_the_gravity_the_truth_predicts(broad, head):
    """acc_tool = −C_Sbᵀ·f must be C_bnᵀ·(0, 0, g) of the truth's C_bn on the rest rows."""
    trial, c_sb, ref = head
    stream = broad.to_stream(trial, c_sb)
    ok = np.isfinite(trial["opt_quat"]).all(axis=1)
    c_bn = broad.c_bn_from_q_es(trial["opt_quat"][ok], c_sb)
    predicted = c_bn[:, 2, :]  # C_bnᵀ·(0, 0, 1): the bottom row of C_bn
    measured = stream.acc[ok] / np.linalg.norm(stream.acc[ok], axis=1, keepdims=True)
    angle = np.degrees(np.arccos(np.clip(np.sum(predicted * measured, axis=1), -1.0, 1.0)))
    assert np.median(angle) < 2.0


def test_nearbit_online_on_the_initial_rest(broad, head):
    trial, c_sb, ref = head
    utils = broad.load_broad_utils(DATA)
    q, counts, status = broad.run_method("nearbit", trial, c_sb, ref)
    assert q.shape == (len(trial["acc"]), 4) and np.isfinite(q).all()
    assert counts["blank"] == counts["kf1"] + counts["held"]
    rest = broad.rest_check(utils, q, trial)
    assert rest is not None
    assert rest["inclination_rmse_deg"] < 5.0
    assert rest["total_rmse_deg"] < 10.0  # a frame bug shows as 90° or 180°

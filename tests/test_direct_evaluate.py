"""The direct method (classic formulas per sample) and `evaluate`'s statistics.

Evaluate is checked on a hand-made result/truth pair whose errors are known, so every number
(max, min, mean |error|, variance of the signed error, n scored / missing) is worked out by
hand in the comments, not recomputed the way the code does it.
"""
from __future__ import annotations

import json

import numpy as np
import pytest

from nearbit.evaluation.metrics import evaluate, format_table, to_json
from nearbit.fusion.direct import DirectSurvey, process_direct
from nearbit.streams import FLAG_GAP, FLAG_NAN, FLAG_SATURATED, SensorStream
from nearbit.streams.io import StreamError, read_table
from nearbit.streams.results import read_result

# --- the direct method -------------------------------------------------------------------


def test_direct_gives_the_truth_on_noise_free_data(scenario):
    from nearbit.sim import simulate

    sc = scenario()
    stream, truth = simulate(sc)
    res = process_direct(stream, stream.reference)
    assert len(res) == len(stream) and res.method == "direct"
    tc = truth.columns()
    assert np.abs(res.inc - tc["inc_deg"]).max() < 1e-9
    # the ramp from (12°, 340°) to (35°, 15°) passes the field direction (I = 90° − 63.5°,
    # true A = 7.25°): there MTF is not defined, and the rows say so instead of a number
    axis = np.stack([np.sin(truth.inclination) * np.cos(truth.azimuth),
                     np.sin(truth.inclination) * np.sin(truth.azimuth), np.cos(truth.inclination)], -1)
    f = np.radians([63.5, 7.25])
    field = np.array([np.cos(f[0]) * np.cos(f[1]), np.cos(f[0]) * np.sin(f[1]), np.sin(f[0])])
    along = np.abs(axis @ field) > np.cos(np.radians(3.0))
    assert along.any() and not along.all()
    np.testing.assert_array_equal(np.char.find(res.status.astype(str), "along_field") >= 0, along)
    np.testing.assert_array_equal(np.isnan(res.mtf), along)
    # exact readings pass survey QC; where the tool turns they are no static survey (say so)
    moving = np.any(np.abs(stream.gyr) >= 0.03, axis=1)
    assert moving.any() and not moving.all()
    np.testing.assert_array_equal(np.char.find(res.status.astype(str), "not_at_rest") >= 0, moving)
    assert set(res.status) <= {"ok", "along_field", "not_at_rest", "along_field+not_at_rest"}
    assert "qc_fail" not in "".join(res.status)
    for a in ("azi", "gtf", "mtf"):
        d = np.abs((getattr(res, a) - tc[f"{a}_deg"] + 180.0) % 360.0 - 180.0)
        assert np.nanmax(d) < 1e-9, a  # azimuth: magnetic + the declination of 7.25°
    stats = evaluate(res.columns(), tc)
    assert max(stats[a].max for a in ("inc", "azi", "gtf", "mtf")) < 1e-9


def test_direct_update_equals_batch(clean_stream):
    _, stream, _ = clean_stream
    d = DirectSurvey(declination_deg=-6.5)
    batch = d.batch(stream.acc, stream.mag)
    for k in (0, 17, 199):
        one = d.update(stream.acc[k], stream.mag[k])
        assert one == tuple(float(b[k]) for b in batch)


def test_direct_flags_and_status(clean_stream):
    _, s, _ = clean_stream
    flags = np.zeros(len(s), np.uint8)
    flags[[3, 4]] |= FLAG_NAN
    flags[10] |= FLAG_SATURATED
    flags[20] |= FLAG_GAP
    flags[21] |= FLAG_GAP | FLAG_NAN
    acc = s.acc.copy()
    acc[[3, 4], 0] = np.nan
    res = process_direct(SensorStream(s.time, acc, s.mag, s.gyr, flags=flags), s.reference)
    assert len(res) == len(s)
    # the stream rotates: every usable row is also no static survey
    assert list(res.status[[3, 10, 20, 21]]) == ["nan_reading", "saturated", "time_gap+not_at_rest",
                                                 "nan_reading+time_gap"]
    for k in (3, 4, 10, 21):
        assert np.isnan([res.inc[k], res.azi[k], res.gtf[k], res.mtf[k]]).all()
    assert np.isfinite([res.inc[20], res.azi[20], res.gtf[20], res.mtf[20]]).all()
    # the spin-up starts from rest: its first rows are a static survey
    moving = np.any(np.abs(s.gyr) >= 0.03, axis=1)
    usable = np.ones(len(s), bool)
    usable[[3, 4, 10, 21]] = False
    np.testing.assert_array_equal(np.char.find(res.status.astype(str), "not_at_rest") >= 0, moving & usable)
    assert (res.status[~moving] == "ok").sum() >= 3
    ok = np.isin(res.status, ["ok", "not_at_rest"])
    assert (res.inc[ok] >= 0).all() and (res.inc[ok] <= 180).all()
    for a in (res.azi, res.gtf, res.mtf):
        assert (a[ok] >= 0).all() and (a[ok] < 360).all()


# --- evaluate on a hand-made pair --------------------------------------------------------

T = np.arange(10.0)
TRUE_INC = np.array([2.0, 4.0, 6.0, 10.0, 20.0, 30.0, 40.0, 50.0, 60.0, 70.0])
INC_ERR = np.array([1.0, -1.0, 2.0, -2.0, 0.5, -0.5, 3.0, -3.0, 0.0, 0.0])
# azimuth: rows 0-1 (true inc < 5°) carry huge errors that must not be scored; rows 2-5 cross 0/360
TRUE_AZI = np.array([10.0, 20.0, 359.5, 0.5, 359.0, 1.0, 100.0, 200.0, 300.0, 45.0])
EST_AZI = np.array([100.0, 190.0, 0.5, 359.5, 1.0, 359.0, 100.5, 199.5, 304.0, 45.0])
# gtf: row 0 (true inc 2° < 3°) is not scored; row 1 (4°) is; row 9 has no estimate
TRUE_GTF = np.array([50.0, 1.0, 10.0, 20.0, 30.0, 40.0, 50.0, 60.0, 359.5, 80.0])
EST_GTF = np.array([150.0, 358.0, 11.0, 21.0, 31.0, 41.0, 51.0, 61.0, 0.5, np.nan])
# mtf: every row, alternating ±1° about 0/360
TRUE_MTF = np.array([0.0, 359.5, 0.0, 359.5, 0.0, 359.5, 0.0, 359.5, 0.0, 359.5])
EST_MTF = np.array([359.0, 0.5, 359.0, 0.5, 359.0, 0.5, 359.0, 0.5, 359.0, 0.5])

EXPECTED = {
    # |e| = 1,1,2,2,.5,.5,3,3,0,0: mean 13/10; signed mean 0, so variance = Σe²/10 = 28.5/10
    "inc": dict(n_scored=10, n_missing=0, max=3.0, min=0.0, mean=1.3, variance=2.85, rms=np.sqrt(2.85)),
    # rows 2-9: e = 1,-1,2,-2,.5,-.5,4,0: mean |e| 11/8, signed mean .5, Σe²/8 = 26.5/8
    "azi": dict(n_scored=8, n_missing=0, max=4.0, min=0.0, mean=1.375, variance=26.5 / 8 - 0.25,
                rms=np.sqrt(26.5 / 8)),
    # rows 1-8: e = -3,1,1,1,1,1,1,1 (row 8: 0.5 − 359.5 = +1): mean |e| 10/8, signed .5,
    # Σe²/8 = 16/8; row 9 has no estimate
    "gtf": dict(n_scored=8, n_missing=1, max=3.0, min=1.0, mean=1.25, variance=2.0 - 0.25, rms=np.sqrt(2.0)),
    # e = -1,+1,... : |e| = 1 everywhere, signed mean 0, variance 1
    "mtf": dict(n_scored=10, n_missing=0, max=1.0, min=1.0, mean=1.0, variance=1.0, rms=1.0),
}


def truth_cols(with_steady=True):
    cols = {"time_s": T, "inc_deg": TRUE_INC, "azi_deg": TRUE_AZI, "gtf_deg": TRUE_GTF, "mtf_deg": TRUE_MTF,
            "md_m": np.full(10, np.nan)}
    if with_steady:
        cols["steady_s"] = T.copy()  # the attitude has been steady since t = 0
    return cols


def result_cols():
    return {"time_s": T, "inc_deg": TRUE_INC + INC_ERR, "azi_deg": EST_AZI, "gtf_deg": EST_GTF, "mtf_deg": EST_MTF}


def check(stats, expected):
    for a, exp in expected.items():
        got = stats[a] if isinstance(stats[a], dict) else stats[a].as_dict()
        for k, v in exp.items():
            assert got[k] == pytest.approx(v, abs=1e-12), (a, k, got[k], v)


def test_evaluate_known_errors():
    stats = evaluate(result_cols(), truth_cols())
    check(stats, EXPECTED)
    # p95 of |e| for inc, by linear interpolation: sorted |e| 0,0,.5,.5,1,1,2,2,3,3 → at 8.55: 3
    assert stats["inc"].p95 == pytest.approx(3.0)


def test_evaluate_settle_selects_rows():
    """settle_s = 5: rows 5-9 only (steady_s = t). inc e = -.5,3,-3,0,0: mean |e| 6.5/5,
    signed mean -.1, Σe²/5 = 18.25/5."""
    stats = evaluate(result_cols(), truth_cols(), settle_s=5.0)
    check(stats, {"inc": dict(n_scored=5, max=3.0, min=0.0, mean=1.3, variance=18.25 / 5 - 0.01),
                  "azi": dict(n_scored=5, max=4.0, min=0.0), "mtf": dict(n_scored=5)})
    # without a steady_s column, steadiness is read off the truth's inc/azi changes:
    # inc changes every row here, so nothing has been steady for 5 s
    assert evaluate(result_cols(), truth_cols(with_steady=False), settle_s=5.0)["inc"].n_scored == 0
    tru = truth_cols(with_steady=False)
    tru["inc_deg"] = np.where(T >= 3, 33.0, TRUE_INC)
    tru["azi_deg"] = np.where(T >= 3, 100.0, TRUE_AZI)
    res = result_cols()
    res["inc_deg"] = tru["inc_deg"] + INC_ERR
    # last change at t = 3: steady 0,1,...,6 s at t = 3..9; settle 4 → t = 7, 8, 9
    st = evaluate(res, tru, settle_s=4.0)
    assert st["inc"].n_scored == 3 and st["inc"].max == pytest.approx(3.0)


def test_evaluate_rejects_misaligned_times():
    res = result_cols()
    res["time_s"] = T + 0.5
    with pytest.raises(StreamError, match="no truth row"):
        evaluate(res, truth_cols())


def test_evaluate_json_is_strict_and_complete():
    text = to_json(evaluate(result_cols(), truth_cols()), result="r.csv", truth="t.csv", settle_s=0.0)
    d = json.loads(text)
    assert set(d) == {"result", "truth", "settle_s", "inc", "azi", "gtf", "mtf"}
    for a in ("inc", "azi", "gtf", "mtf"):
        assert set(d[a]) == {"n_scored", "n_missing", "max", "min", "mean", "variance", "rms", "p95"}
    check(d, EXPECTED)
    # nothing scored (all true inc < 5°): null, not the non-JSON token NaN
    tru = truth_cols()
    tru["inc_deg"] = np.full(10, 0.5)
    res = result_cols()
    res["inc_deg"] = np.full(10, 0.6)
    text = to_json(evaluate(res, tru))

    def refuse(token):
        raise ValueError(f"non-JSON constant {token}")

    d = json.loads(text, parse_constant=refuse)
    assert d["azi"]["n_scored"] == 0 and d["azi"]["max"] is None and d["gtf"]["mean"] is None
    assert d["inc"]["max"] == pytest.approx(0.1)
    assert "nan" in format_table(evaluate(res, tru)).lower()


def write_pair(tmp_path):
    lines = ["time_s,inc_deg,azi_deg,gtf_deg,mtf_deg,md_m,status"]
    r = result_cols()
    for k in range(10):
        vals = [r[c][k] for c in ("time_s", "inc_deg", "azi_deg", "gtf_deg", "mtf_deg")]
        cells = ["" if np.isnan(v) else repr(float(v)) for v in vals]
        lines.append(",".join(cells + ["", "ok"]))
    (tmp_path / "RESULT.csv").write_text("\n".join(lines) + "\n")
    tr = truth_cols()
    names = ["time_s", "inc_deg", "azi_deg", "gtf_deg", "mtf_deg", "md_m", "steady_s"]
    lines = [",".join(names)]
    for k in range(10):
        lines.append(",".join("" if np.isnan(tr[c][k]) else repr(float(tr[c][k])) for c in names))
    (tmp_path / "truth.csv").write_text("\n".join(lines) + "\n")
    return tmp_path / "RESULT.csv", tmp_path / "truth.csv"


def test_evaluate_cli(cli, tmp_path):
    res, tru = write_pair(tmp_path)
    assert len(read_result(res)) == 10
    p = cli("evaluate", res, tru, "--json")
    assert p.returncode == 0, p.stderr
    d = json.loads(p.stdout)
    check(d, EXPECTED)
    assert d["settle_s"] == 0.0 and d["result"] == str(res) and d["truth"] == str(tru)
    p = cli("evaluate", res, tru, "--json", "--settle-s", "5")
    d = json.loads(p.stdout)
    assert d["settle_s"] == 5.0 and d["inc"]["n_scored"] == 5 and d["inc"]["variance"] == pytest.approx(3.64)
    p = cli("evaluate", res, tru)
    assert p.returncode == 0
    rows = {ln.split()[0]: ln.split() for ln in p.stdout.splitlines() if ln.split() and ln.split()[0] in EXPECTED}
    assert set(rows) == {"inc", "azi", "gtf", "mtf"}
    # angle, n, missing, max, min, mean, variance, rms, p95
    assert rows["inc"][1:7] == ["10", "0", "3.000", "0.0000", "1.300", "2.8500"]
    assert rows["azi"][1:7] == ["8", "0", "4.000", "0.0000", "1.375", "3.0625"]
    assert rows["gtf"][1:7] == ["8", "1", "3.000", "1.0000", "1.250", "1.7500"]
    # a result with a time the truth does not have: one line, exit 2
    text = res.read_text().replace("\n9.0,", "\n9.5,")
    bad = tmp_path / "bad.csv"
    bad.write_text(text)
    p = cli("evaluate", bad, tru)
    assert p.returncode == 2 and len(p.stderr.splitlines()) == 1 and "no truth row" in p.stderr
    assert "Traceback" not in p.stderr


def test_result_file_round_trip(clean_stream, tmp_path):
    _, s, _ = clean_stream
    res = process_direct(s, s.reference)
    res.inc[5] = np.nan
    path = tmp_path / "R.csv"
    res.write(path)
    cols = read_table(path)
    assert list(cols)[:7] == ["time_s", "inc_deg", "azi_deg", "gtf_deg", "mtf_deg", "md_m", "status"]
    back = read_result(path)
    assert np.array_equal(back.time, res.time)
    assert np.isnan(back.inc[5]) and np.array_equal(back.inc[6:], res.inc[6:])
    assert np.array_equal(back.azi, res.azi)

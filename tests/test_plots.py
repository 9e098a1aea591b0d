"""Plots (nearbit.evaluation.plots): every function writes a PNG of the asked pixel size that
reads back, copes with NaN rows and a method with no rows, and is fast."""
from __future__ import annotations

import numpy as np
import pytest

from nearbit.evaluation import plots
from nearbit.streams.results import SurveyResult

PIL = pytest.importorskip("PIL.Image")


def _truth(n=3000, fs=100.0):
    t = np.arange(n) / fs
    inc = np.where(t < 10, 2.0, 40.0)  # below the azimuth/toolface limits at first
    inc[(t >= 10) & (t < 12)] = np.linspace(2.0, 40.0, int(((t >= 10) & (t < 12)).sum()))
    steady = np.where((t >= 10) & (t < 12), 0.0, 1.0)
    return {"time_s": t, "inc_deg": inc, "azi_deg": np.full(n, 359.0), "gtf_deg": (t * 180.0) % 360.0,
            "mtf_deg": (t * 180.0 + 20.0) % 360.0, "steady_s": steady}


def _result(truth, sigma, seed, nan_every=0):
    rng = np.random.default_rng(seed)
    n = len(truth["time_s"])
    cols = {k: truth[f"{k}_deg"] + rng.normal(0.0, sigma, n) for k in ("inc", "azi", "gtf", "mtf")}
    if nan_every:
        for v in cols.values():
            v[::nan_every] = np.nan
    cols["inc"] = np.clip(cols["inc"], 0.0, 180.0)
    return SurveyResult(time=truth["time_s"], status=np.full(n, "ok", dtype=object), **cols)


def _empty():
    z = np.zeros(0)
    return SurveyResult(time=z, inc=z, azi=z, gtf=z, mtf=z, status=np.zeros(0, dtype=object))


def _check_png(path, size, dpi=100):
    assert path.is_file() and path.stat().st_size > 1000
    with PIL.open(path) as im:
        assert im.format == "PNG"
        assert im.size == (round(size[0] * dpi), round(size[1] * dpi))
        im.load()


def test_error_vs_time_png(tmp_path):
    truth = _truth()
    results = {"direct": _result(truth, 60.0, 1), "nearbit": _result(truth, 0.3, 2, nan_every=7),
               "paper": _empty(), "vqf-tuned": None}
    out = plots.plot_error_vs_time(truth, results, tmp_path / "err.png", title="t",
                                   conditions={"sample_rate_hz": 100, "rpm": 30, "vibration_g": 1.0},
                                   size=(8, 6), dpi=80)
    assert out == tmp_path / "err.png"
    _check_png(out, (8, 6), 80)
    for scale in ("clip", "linear"):
        _check_png(plots.plot_error_vs_time(truth, results, tmp_path / f"{scale}.png", angles=("gtf",),
                                            scale=scale, size=(6, 3)), (6, 3))
    with pytest.raises(ValueError):
        plots.plot_error_vs_time(truth, results, tmp_path / "bad.png", scale="cubic")


def test_error_vs_time_long_series_is_reduced(tmp_path):
    truth = _truth(n=100_000, fs=1000.0)
    out = plots.plot_error_vs_time(truth, {"nearbit": _result(truth, 0.5, 3)}, tmp_path / "long.png",
                                   size=(6, 5))
    _check_png(out, (6, 5))
    t, e = plots._decimate(np.arange(100_000.0), np.r_[np.zeros(50_000), 90.0, np.zeros(49_999)])
    assert len(t) <= plots.MAX_POINTS + 2 and np.nanmax(e) == 90.0  # the spike survives


def test_angle_errors_wrap_and_limits():
    truth = _truth()
    res = _result(truth, 0.0, 0)
    res.azi[:] = 1.0  # truth 359: the wrapped error is +2
    t, e = plots.angle_errors(truth, res, "azi")
    assert np.all(np.isnan(e[truth["inc_deg"] < 5.0]))
    assert np.allclose(e[truth["inc_deg"] >= 5.0], 2.0)
    t, e = plots.angle_errors(truth, _empty(), "inc")
    assert len(t) == 0 and len(e) == 0


def test_toolface_error_png(tmp_path):
    truth = _truth()
    out = plots.plot_toolface_error(truth, _result(truth, 2.0, 4, nan_every=5), _result(truth, 50.0, 5),
                                    tmp_path / "sub" / "tf.png", conditions="100 Hz, 30 rpm")
    _check_png(out, (10.0, 4.5))
    _check_png(plots.plot_toolface_error(truth, _empty(), None, tmp_path / "tf2.png", scale="symlog",
                                         band_deg=None), (10.0, 4.5))


def test_dynamic_vs_static_png(tmp_path):
    rng = np.random.default_rng(7)
    n = 12
    md = np.linspace(3800.0, 4100.0, n)
    azi = (np.linspace(355.0, 365.0, n)) % 360.0  # crosses north
    st = {"md_m": md[::-1], "static_inc_deg": np.linspace(30, 35, n), "static_azi_deg": azi,
          "static_gtf_deg": rng.uniform(0, 360, n)}
    for a in ("inc", "azi", "gtf"):
        st[f"dynamic_{a}_deg"] = st[f"static_{a}_deg"] + rng.normal(0, 0.5, n)
    st["dynamic_azi_deg"] %= 360.0
    st["dynamic_gtf_deg"][2] = np.nan
    _check_png(plots.plot_dynamic_vs_static(st, tmp_path / "dvs.png", title="E3"), (11.0, 9.0))
    # no stations at all, and a missing column
    _check_png(plots.plot_dynamic_vs_static({"md_m": []}, tmp_path / "none.png", size=(6, 5)), (6, 5))
    with pytest.raises(ValueError):
        plots.plot_dynamic_vs_static({"md_m": md, "static_inc_deg": [1.0]}, tmp_path / "bad.png")


def _sweep_table():
    rows = []
    for m in ("direct", "nearbit", "vqf-tuned"):
        for rate in (100.0, 500.0):
            for s in (0.3, 1.0, 3.0):
                k = 100.0 if m == "direct" else 1.0
                rows.append({"method": m, "sigma_g": s, "rate_hz": rate, "inc_rms": k * s, "azi_rms": 2 * k * s,
                             "gtf_rms": np.nan if m == "vqf-tuned" else k * s, "inc_bound": 0.1 * s,
                             "azi_bound": 0.2 * s, "inc_ratio": 10 * k, "azi_ratio": 10 * k})
    return rows


def test_sweep_png(tmp_path):
    rows = _sweep_table()
    out = plots.plot_sweep(rows, tmp_path / "sweep.png", conditions="30 rpm", size=(9, 8))
    _check_png(out, (9, 8))
    cols = {k: [r[k] for r in rows] for k in rows[0]}  # a dict of columns works too
    _check_png(plots.plot_sweep(cols, tmp_path / "sweep2.png", ratio=False, size=(7, 6)), (7, 6))
    # one rate, no ratio columns, an empty table
    one = [{k: v for k, v in r.items() if "ratio" not in k} for r in rows if r["rate_hz"] == 100.0]
    _check_png(plots.plot_sweep(one, tmp_path / "one.png", size=(6, 6)), (6, 6))
    _check_png(plots.plot_sweep([], tmp_path / "empty.png", size=(6, 4)), (6, 4))


def test_format_conditions():
    assert plots.format_conditions(100, 30, (1.0, 1.0, 1.0)) == "100 Hz, 30 rpm, vibration σ 1 g per axis"
    assert plots.format_conditions(vibration_g=(1, 2, 3), seconds_per_hold=20) == \
        "vibration σ (1, 2, 3) g, seconds per hold 20"
    assert plots.format_conditions() == ""

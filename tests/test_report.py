"""`nearbit report`: one self-contained HTML file of a run."""
from __future__ import annotations

import json
import re

import numpy as np
import pytest

from conftest import run_cli

pytest.importorskip("plotly")


@pytest.fixture(scope="module")
def field_run(tmp_path_factory):
    """120 s of the shipped field scenario (drilling, a depth channel) and its result."""
    d = tmp_path_factory.mktemp("report")
    r = run_cli("simulate", "field", "--out", d, "--duration-s", "120")
    assert r.returncode == 0, r.stderr
    ref = json.loads((d / "run.json").read_text())
    rr = ref["reference"]
    r = run_cli("process", d / "sensors.csv", "-o", d / "RESULT.csv", "--field-ut", rr["total_ut"], "--dip-deg",
                rr["dip_deg"], "--declination-deg", rr["declination_deg"], "--dip-sigma-deg", 0,
                "--accel-offset-m", ",".join(map(str, ref["accel_offset_m"])))
    assert r.returncode == 0, r.stderr
    # the first 120 s have no depth reading; give the rows a depth (1000 m + 0.5 m/s) so the
    # depth plot and the trajectory views have something to show (their numbers are the
    # survey module's, tested there)
    import pandas as pd

    df = pd.read_csv(d / "RESULT.csv")
    df["md_m"] = 1000.0 + 0.5 * df["time_s"]
    df.to_csv(d / "RESULT.csv", index=False)
    return d


def _figures(text):
    """The plotly figures embedded in the page: (div id, data, layout) per Plotly.newPlot call."""
    out = []
    dec = json.JSONDecoder()
    for m in re.finditer(r'Plotly\.newPlot\(\s*"([^"]+)",\s*', text):
        data, end = dec.raw_decode(text, m.end())
        rest = text[end:].lstrip()
        assert rest.startswith(",")
        layout, _ = dec.raw_decode(text, end + (len(text[end:]) - len(rest)) + 1 + (len(rest[1:]) - len(rest[1:].lstrip())))
        out.append((m.group(1), data, layout))
    return out


def _plotly_values(v):
    """A plotly array as JSON: a list, or a typed array {'dtype', 'bdata'} (plotly >= 6)."""
    if isinstance(v, dict) and "bdata" in v:
        import base64

        return np.frombuffer(base64.b64decode(v["bdata"]), dtype=np.dtype(v["dtype"])).tolist()
    return v


def test_report_is_self_contained_and_shows_the_run(field_run, tmp_path):
    from nearbit.streams.results import read_result
    from nearbit.survey.report import MAX_POINTS

    d = field_run
    out = tmp_path / "report.html"
    r = run_cli("report", d / "RESULT.csv", "-o", out, "--sensors", d / "sensors.csv")
    assert r.returncode == 0, r.stderr
    text = out.read_text()
    # nothing to fetch: no external script, stylesheet or image
    assert not re.search(r'<(script|link|img)[^>]+(src|href)="(https?:)?//', text)
    assert "plotly.js" in text and text.count("Plotly.newPlot(") == 5  # time, depth, status, plan, section
    res = read_result(d / "RESULT.csv")
    meta = json.loads((d / "RESULT.json").read_text())
    figs = _figures(text)
    assert len(figs) == 5
    # the inclination trace of the time figure: the result's rows (every k-th)
    _, data, _ = figs[0]
    k = max(1, int(np.ceil(len(res) / MAX_POINTS)))
    inc = next(t for t in data if t.get("name") == "inc")
    y = np.array([np.nan if v is None else v for v in _plotly_values(inc["y"])], float)
    np.testing.assert_allclose(y, res.inc[::k], rtol=0, atol=1e-9, equal_nan=True)
    # the σ band around it: inc + inc_sigma_deg
    upper = next(t for t in data if t.get("name") == "inc + 1σ")
    up = np.array([np.nan if v is None else v for v in _plotly_values(upper["y"])], float)
    np.testing.assert_allclose(up, (res.inc + res.extra["inc_sigma_deg"])[::k], atol=1e-9, equal_nan=True)
    # the reference, method and settings
    for s in (f"{meta['reference']['total_ut']} µT", f"{meta['reference']['dip_deg']}°", meta["method"]):
        assert s in text
    # the QC table and the trajectory views
    assert re.search(r"QC: the dynamic stream, \d+ windows of 10 s: \d+ of \d+ pass", text)
    assert "plan view" in text and "section view" in text
    assert "report:" in r.stdout and "5 figures" in r.stdout and " 0 stations" not in r.stdout
    # the plan view's 2σ ellipses: the NE block of the stations' covariance (iscwsa-mwd+dynamic)
    from nearbit.streams.stream import ReferenceField
    from nearbit.survey.formats import read_stations
    from nearbit.survey.report import ellipse_points
    from nearbit.survey.trajectory import minimum_curvature
    from nearbit.survey.uncertainty import survey_uncertainty

    st = read_stations(d / "RESULT.csv", md_step=10.0).sorted_checked()
    tr = minimum_curvature(st.md, st.inc, st.azi)
    u = survey_uncertainty("iscwsa-mwd+dynamic", tr.md, tr.inc, tr.azi, tr.tvd, ReferenceField(**meta["reference"]),
                           extra=st.extra)
    _, plan, layout = figs[3]
    assert "2σ ellipses" in layout["title"]["text"]
    ell = next(t for t in plan if "ellipses" in t.get("name", ""))
    xs = [v for v in _plotly_values(ell["x"])]
    ys = [v for v in _plotly_values(ell["y"])]
    last = slice(len(xs) - 1 - 49, len(xs) - 1)  # the last station's ring (49 points, then a gap)
    want = ellipse_points((tr.east[-1], tr.north[-1]), u.cov[-1][np.ix_([1, 0], [1, 0])], 2.0)
    np.testing.assert_allclose(np.array(xs[last], float), want[:, 0], atol=1e-9)
    np.testing.assert_allclose(np.array(ys[last], float), want[:, 1], atol=1e-9)
    hs, lat, _ = u.borehole_sigmas()
    assert f"lateral {2 * lat[-1]:.2f} m" in text and "relative to the first station" in text


def test_ellipse_points_are_the_covariance_contour():
    from nearbit.survey.report import ellipse_points

    c = np.array([[4.0, 1.5], [1.5, 2.0]])
    p = ellipse_points((10.0, -5.0), c, 2.0) - (10.0, -5.0)
    # every point on the 2σ contour: pᵀ C⁻¹ p = 4
    np.testing.assert_allclose(np.einsum("ni,ij,nj->n", p, np.linalg.inv(c), p), 4.0, rtol=1e-12)
    assert np.allclose(p[0], p[-1])


def test_status_timeline_covers_every_flagged_row():
    from nearbit.survey.report import status_segments

    rng = np.random.default_rng(5)
    words = np.array(["ok", "warm_up", "mag_disturbed", "outlier", "mag_disturbed+outlier", "nan_reading"], object)
    status = words[rng.integers(0, len(words), 3000)]
    t = np.arange(3000) * 0.01
    segs = status_segments(t, status)
    for i in range(len(t)):
        for w in str(status[i]).split("+"):
            assert any(a < t[i] < b for a, b in segs[w]), (i, w)
    # and nothing outside them: a word's segments hold only rows with that word
    for w, spans in segs.items():
        for a, b in spans:
            inside = (t > a) & (t < b)
            assert all(w in str(s).split("+") for s in status[inside])
    assert list(segs)[:3] == ["ok", "warm_up", "mag_disturbed"]


def test_report_errors_are_one_line(field_run, tmp_path):
    d = field_run
    r = run_cli("report", d / "RESULT.csv", "-o", tmp_path / "r.pdf")
    assert r.returncode == 2 and ".html" in r.stderr
    r = run_cli("report", tmp_path / "none.csv", "-o", tmp_path / "r.html")
    assert r.returncode == 2 and "no such file" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    r = run_cli("report", d / "sensors.csv", "-o", tmp_path / "r.html")
    assert r.returncode == 2 and "inc_deg" in r.stderr


def test_report_without_the_runs_reference_draws_no_ellipse_and_says_why(field_run, tmp_path):
    import shutil

    d = field_run
    shutil.copy(d / "RESULT.csv", tmp_path / "RESULT.csv")  # no RESULT.json beside it
    out = tmp_path / "r.html"
    r = run_cli("report", tmp_path / "RESULT.csv", "-o", out)
    assert r.returncode == 0, r.stderr
    text = out.read_text()
    assert "the reference field is unknown, so no uncertainty" in text
    _, plan, layout = _figures(text)[3]
    assert not any("ellipses" in t.get("name", "") for t in plan) and "ellipses" not in layout["title"]["text"]
    r = run_cli("report", d / "RESULT.csv", "-o", out, "--sigma", "0")
    assert r.returncode == 2 and "--sigma 0" in r.stderr
    # a result without per-row σ (the direct method's, say): the static model, and the page says so
    import pandas as pd

    df = pd.read_csv(d / "RESULT.csv").drop(columns=["inc_sigma_deg", "azi_sigma_deg"])
    df.to_csv(tmp_path / "RESULT.csv", index=False)
    shutil.copy(d / "RESULT.json", tmp_path / "RESULT.json")
    r = run_cli("report", tmp_path / "RESULT.csv", "-o", out)
    assert r.returncode == 0, r.stderr
    text = out.read_text()
    assert "ISCWSA MWD Rev5, at" in text and "the result has no per-row σ, so the static model alone" in text

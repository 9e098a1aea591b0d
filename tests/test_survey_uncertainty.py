"""Position uncertainty: ISCWSA MWD Rev 5 against ISCWSA's own diagnostics of the three test
wells, closed forms of the propagation, the dynamic term, welleng, and the survey command."""
import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from nearbit.cli.main import cli
from nearbit.streams.io import write_table
from nearbit.streams.stream import ReferenceField
from nearbit.survey.trajectory import minimum_curvature
from nearbit.survey.uncertainty import (ErrorTerm, borehole_axes, dynamic_terms, geometry, iscwsa_mwd_rev5,
                                        position_uncertainty, survey_uncertainty, term_covariance)

WELLS = json.loads((Path(__file__).parent / "data" / "iscwsa_rev5_test_wells.json").read_text())["wells"]
NEV6 = ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))  # NN, EE, VV, NE, NV, EV as the diagnostics print


def _well(key):
    w = WELLS[key]
    md, inc, azi = np.array(w["md"]), np.radians(w["inc"]), np.radians(w["azi"])
    tr = minimum_curvature(md, inc, azi)
    g = geometry(md, inc, azi, tr.tvd, dip_deg=w["dip_deg"], total_nt=w["b_total_nt"],
                 declination_deg=w["declination_deg"])
    return w, md, position_uncertainty(iscwsa_mwd_rev5(), g)


def _six(c):
    return np.array([c[i, j] for i, j in NEV6])


@pytest.mark.parametrize("key", ["1", "2", "3"])
def test_every_term_matches_iscwsa_rev5_diagnostics(key):
    """Every one of the 35 terms and the total at the last station of each ISCWSA test well,
    against ISCWSA's Rev 5-1 diagnostics (printed to 4 decimals, m²)."""
    w, md, u = _well(key)
    i = int(np.flatnonzero(np.isclose(md, w["at_md"]))[0])
    assert i == len(md) - 1
    assert set(w["terms"]) == {t.name for t in iscwsa_mwd_rev5()} | {"TOTAL"}
    for name, ref in w["terms"].items():
        mine = _six(u.cov[i] if name == "TOTAL" else u.by_term[name][i])
        ref = np.array(ref)
        # 4 printed decimals, and the test wells' own inputs rounded to 0.01° (well 2: XYM3E/4E)
        assert np.abs(mine - ref).max() <= 6e-4 + 2e-5 * np.abs(ref).max(), (name, mine, ref)


@pytest.mark.parametrize("key", ["1", "2", "3"])
def test_totals_along_the_wells(key):
    w, md, u = _well(key)
    for at, ref in w["totals"].items():
        i = int(np.flatnonzero(np.isclose(md, float(at)))[0])
        ref = np.array(ref)
        assert np.abs(_six(u.cov[i]) - ref).max() <= 6e-4 + 2e-5 * np.abs(ref).max(), (at, _six(u.cov[i]), ref)


def test_the_derived_quantities_are_the_covariance_read_three_ways():
    _, _, u = _well("3")
    c = u.cov
    assert np.allclose(c, np.swapaxes(c, 1, 2), atol=0)
    assert (np.linalg.eigvalsh(c) > -1e-9).all()
    tr = np.einsum("nii->n", c)
    ax = u.semi_axes()
    assert np.allclose((ax ** 2).sum(axis=1), tr, rtol=1e-10, atol=1e-12)
    assert (np.diff(ax, axis=1) <= 1e-12).all()
    hs, lat, ah = u.borehole_sigmas()
    assert np.allclose(hs ** 2 + lat ** 2 + ah ** 2, tr, rtol=1e-10, atol=1e-12)
    major, minor, theta = u.horizontal_ellipse()
    assert np.allclose(major ** 2 + minor ** 2, c[:, 0, 0] + c[:, 1, 1], rtol=1e-10, atol=1e-12)
    # the semi-major axis' direction is an eigenvector of the NE block
    k = len(c) - 1
    v = np.array([np.cos(theta[k]), np.sin(theta[k])])
    assert np.allclose(c[k, :2, :2] @ v, major[k] ** 2 * v, rtol=1e-8)
    cols = u.columns(sigma=3.0)
    assert np.allclose(cols["unc_lateral_m"], 3.0 * lat) and np.allclose(cols["unc_vertical_m"], 3 * np.sqrt(c[:, 2, 2]))


def _straight(n=11, step=30.0, md0=1000.0, inc_deg=90.0, azi_deg=40.0, extra=None):
    md = md0 + step * np.arange(n)
    inc, azi = np.full(n, np.radians(inc_deg)), np.full(n, np.radians(azi_deg))
    tr = minimum_curvature(md, inc, azi)
    return geometry(md, inc, azi, tr.tvd, dip_deg=60.0, total_nt=50000.0, declination_deg=0.0, extra=extra), tr


def _azimuth_term(sigma, prop):
    return ErrorTerm("AZ", sigma, prop, lambda g: (0 * g.inc, 0 * g.inc, np.sin(g.inc)))


def test_a_systematic_azimuth_error_swings_a_straight_well_sideways():
    """One azimuth error σ shared by all stations but the (exact) tie-on turns the straight
    hole sideways: lateral error σ·(distance from the tie-on − half a course), since the first
    half-course keeps the tie-on's direction; nothing high side or along hole."""
    g, tr = _straight()
    c = term_covariance(_azimuth_term(0.01, "systematic"), g)
    t, h, lat = borehole_axes(g.inc, g.azi_true)
    dist = np.where(g.md > g.md[0], g.md - g.md[0] - 15.0, 0.0)
    assert np.allclose(np.sqrt(np.einsum("ni,nij,nj->n", lat, c, lat)), 0.01 * dist, rtol=1e-12)
    assert np.allclose(np.einsum("ni,nij,nj->n", h, c, h), 0, atol=1e-12)
    assert np.allclose(np.einsum("ni,nij,nj->n", t, c, t), 0, atol=1e-12)


def test_a_random_azimuth_error_grows_with_the_root_of_the_station_count():
    """Independent azimuth errors σ at every station below the tie-on, courses Δ: the lateral
    variance at station K is σ²Δ²(K − 3/4) (each inner station tilts its two half-courses,
    the last one only the half before it)."""
    g, _ = _straight(step=20.0)
    c = term_covariance(_azimuth_term(0.004, "random"), g)
    _, _, lat = borehole_axes(g.inc, g.azi_true)
    k = np.arange(len(g.md))
    want = np.where(k > 0, 0.004 ** 2 * 20.0 ** 2 * (k - 0.75), 0.0)
    assert np.allclose(np.einsum("ni,nij,nj->n", lat, c, lat), want, rtol=1e-12, atol=1e-20)


def test_depth_terms_along_a_straight_hole():
    """DRFR: 0.35 m along hole at every station below the tie-on (and at the slot, MD 0);
    DSFS: 0.056 % of the MD along hole from the slot."""
    terms = {t.name: t for t in iscwsa_mwd_rev5()}
    for md0 in (0.0, 500.0):
        g, _ = _straight(md0=md0, inc_deg=35.0)
        t, _, _ = borehole_axes(g.inc, g.azi_true)
        ah = np.sqrt(np.einsum("ni,nij,nj->n", t, term_covariance(terms["DRFR"], g), t))
        assert np.allclose(ah[1:], 0.35, rtol=1e-12) and ah[0] == pytest.approx(0.35 if md0 == 0 else 0.0)
    g, _ = _straight(md0=0.0, inc_deg=35.0)
    t, _, _ = borehole_axes(g.inc, g.azi_true)
    ah = np.sqrt(np.einsum("ni,nij,nj->n", t, term_covariance(terms["DSFS"], g), t))
    assert np.allclose(ah, 0.00056 * g.md, rtol=1e-12)


def test_the_correlated_dynamic_term_spans_independent_and_systematic():
    rng = np.random.default_rng(4)
    n = 30
    md = 2000 + np.cumsum(np.r_[0, rng.uniform(5, 30, n - 1)])
    inc = np.radians(np.clip(40 + np.cumsum(rng.normal(0, 2, n)), 5, 95))
    azi = np.radians(np.mod(120 + np.cumsum(rng.normal(0, 3, n)), 360))
    extra = {"inc_sigma_deg": rng.uniform(0.05, 0.5, n), "azi_sigma_deg": rng.uniform(0.1, 2.0, n),
             "time_s": np.cumsum(rng.uniform(30, 300, n))}
    tr = minimum_curvature(md, inc, azi)
    g = geometry(md, inc, azi, tr.tvd, dip_deg=60.0, total_nt=50000.0, declination_deg=3.0, extra=extra)

    def cov(corr):
        return position_uncertainty(dynamic_terms(corr), g).cov

    assert np.allclose(cov(1e-9), cov(0.0), rtol=1e-9, atol=1e-14)
    assert np.allclose(cov(1e15), cov(float("inf")), rtol=1e-9, atol=1e-14)
    # in between, and growing with the correlation (positive weights: more shared error)
    mid = np.einsum("nii->n", cov(200.0))
    assert (np.einsum("nii->n", cov(0.0)) <= mid + 1e-12).all() and (mid <= np.einsum("nii->n", cov(np.inf)) + 1e-12).all()
    # the brute-force double sum over stations with exp(−|Δt|/τ)
    tau, k = 200.0, n - 1
    from nearbit.survey.uncertainty import term_vectors

    total = np.zeros((3, 3))
    for term in dynamic_terms(tau):
        a, b = term_vectors(term, g)
        e = np.concatenate([(a + b)[:k], a[k:k + 1]])
        rho = np.exp(-np.abs(extra["time_s"][:k + 1, None] - extra["time_s"][None, :k + 1]) / tau)
        total += np.einsum("ij,ia,jb->ab", rho, e, e)
    assert np.allclose(cov(tau)[k], total, rtol=1e-10)


def test_the_dynamic_term_needs_the_stations_sigma():
    g, _ = _straight()
    with pytest.raises(ValueError, match="inc_sigma_deg"):
        position_uncertainty(dynamic_terms(), g)
    g, _ = _straight(extra={"inc_sigma_deg": np.full(11, 0.1), "azi_sigma_deg": np.r_[np.full(5, 0.2), np.nan,
                                                                                     np.full(5, 0.2)]})
    with pytest.raises(ValueError, match="station 6 .md 1150 m. has no 'azi_sigma_deg'"):
        position_uncertainty(dynamic_terms(), g)
    with pytest.raises(ValueError, match="time_s"):
        g, _ = _straight(extra={"inc_sigma_deg": np.full(11, 0.1), "azi_sigma_deg": np.full(11, 0.2)})
        position_uncertainty(dynamic_terms(60.0), g)


def test_cross_check_against_welleng():
    """welleng's ISCWSA MWD Rev 5 on the three test wells and on random wells tied on at depth
    (its tie-on has no uncertainty, as here): equal to rounding."""
    we = pytest.importorskip("welleng", reason="welleng (crosscheck extra) not installed")
    cases = []
    for key, w in WELLS.items():
        cases.append((np.array(w["md"]), np.array(w["inc"]), np.array(w["azi"]), w["dip_deg"], w["b_total_nt"],
                      w["declination_deg"], w["latitude"]))
    rng = np.random.default_rng(11)
    for _ in range(3):
        n = 50
        md = 1500 + np.cumsum(np.r_[0, rng.uniform(1, 40, n - 1)])
        inc = np.clip(30 + np.cumsum(rng.normal(0, 1.5, n)), 1, 120)
        azi = np.mod(118 + np.cumsum(rng.normal(0, 2, n)), 360)
        cases.append((md, inc, azi, 55.8, 53740.0, -6.5, 39.0))
    for md, inc, azi, dip, b, dec, lat in cases:
        h = we.survey.SurveyHeader(latitude=lat, longitude=0.0, b_total=b, dip=dip, declination=dec, G=9.80665,
                                   azi_reference="true")
        theirs = we.survey.Survey(md=md, inc=inc, azi=azi, header=h, error_model="ISCWSA MWD Rev5.11").cov_nev
        tr = minimum_curvature(md, np.radians(inc), np.radians(azi))
        ours = survey_uncertainty("iscwsa-mwd", md, np.radians(inc), np.radians(azi), tr.tvd,
                                  ReferenceField(b / 1000.0, dip, dec)).cov
        scale = np.einsum("nii->n", ours)[:, None, None] + 1e-9
        assert (np.abs(theirs - ours) / scale).max() < 1e-6


# ---------------------------------------------------------------- the survey command
def _stations_csv(tmp_path, n=12, with_sigma=True):
    md = 1000.0 + 30.0 * np.arange(n)
    cols = {"md_m": md, "inc_deg": np.linspace(10, 65, n), "azi_deg": np.linspace(80, 95, n)}
    if with_sigma:
        cols.update(inc_sigma_deg=np.full(n, 0.1), azi_sigma_deg=np.full(n, 0.4), time_s=60.0 * np.arange(n))
    p = tmp_path / "stations.csv"
    write_table(cols, p)
    return p, cols


REF = ["--field-ut", "50", "--dip-deg", "72", "--declination-deg", "-4"]


def test_survey_error_model_columns_las_and_witsml(tmp_path):
    import lasio

    from nearbit.streams.io import read_table
    from nearbit.survey.witsml import read_trajectory

    src, cols = _stations_csv(tmp_path)
    r = CliRunner().invoke(cli, ["survey", str(src), "-o", str(tmp_path / "out.csv"), "--error-model",
                                 "iscwsa-mwd", *REF, "--quiet"])
    assert r.exit_code == 0, r.output
    out = read_table(tmp_path / "out.csv")
    md, inc, azi = cols["md_m"], np.radians(cols["inc_deg"]), np.radians(cols["azi_deg"])
    tr = minimum_curvature(md, inc, azi)
    u = survey_uncertainty("iscwsa-mwd", md, inc, azi, tr.tvd, ReferenceField(50.0, 72.0, -4.0))
    for k, v in u.columns(2.0).items():
        assert np.allclose(out[k], v, rtol=1e-12, atol=1e-15), k
    assert "high side" in r.output and "at 2 sigma" in r.output
    r3 = CliRunner().invoke(cli, ["survey", str(src), "-o", str(tmp_path / "out3.csv"), "--error-model",
                                  "iscwsa-mwd", *REF, "--sigma", "3", "--quiet"])
    assert r3.exit_code == 0, r3.output
    out3 = read_table(tmp_path / "out3.csv")
    assert np.allclose(out3["unc_lateral_m"], 1.5 * out["unc_lateral_m"]) and np.allclose(out3["cov_nn_m2"], out["cov_nn_m2"])

    r = CliRunner().invoke(cli, ["survey", str(src), "-o", str(tmp_path / "out.las"), "--error-model",
                                 "iscwsa-mwd+dynamic", *REF, "--quiet"])
    assert r.exit_code == 0, r.output
    las = lasio.read(str(tmp_path / "out.las"))
    ud = survey_uncertainty("iscwsa-mwd+dynamic", md, inc, azi, tr.tvd, ReferenceField(50.0, 72.0, -4.0),
                            extra={k: cols[k] for k in ("inc_sigma_deg", "azi_sigma_deg", "time_s")})
    # LAS values are written to 6 decimals (m, m²)
    assert np.allclose(las["ULAT"], ud.columns(2.0)["unc_lateral_m"], rtol=0, atol=6e-7)
    assert np.allclose(las["CNN"], ud.cov[:, 0, 0], rtol=0, atol=6e-7)
    assert "nearbit dynamic" in las.params["EMOD"].value and float(las.params["ESIG"].value) == 2.0

    r = CliRunner().invoke(cli, ["survey", str(src), "-o", str(tmp_path / "out.xml"), "--error-model",
                                 "iscwsa-mwd", *REF, "--quiet"])
    assert r.exit_code == 0, r.output
    text = (tmp_path / "out.xml").read_text()
    assert "<modelToolError>ISCWSA MWD Rev5</modelToolError>" in text and '<varianceNN uom="m2">' in text
    # schema order: matrixCov is the last of a station's elements written here
    assert text.index("<matrixCov>") > text.index("<rateBuild") > text.index("<dispNs")
    back = read_trajectory(tmp_path / "out.xml")
    assert np.allclose(back.extra["cov_nn_m2"], u.cov[:, 0, 0], rtol=1e-10, atol=1e-15)
    assert np.allclose(back.extra["cov_ev_m2"], u.cov[:, 1, 2], rtol=1e-10, atol=1e-15)


@pytest.mark.parametrize("args,message", [
    (["--error-model", "iscwsa-mwd"], "--error-model needs the reference field"),
    (["--error-model", "iscwsa-mwd", *REF, "--sigma", "0"], "--sigma 0: must be a finite number in (0, 10]"),
    (["--error-model", "dynamic", *REF], "needs the stations' 'inc_sigma_deg'"),
    (["--error-model", "dynamic", *REF, "--dynamic-corr-s", "-1"], "--dynamic-corr-s -1: must be >= 0"),
])
def test_survey_error_model_refusals(tmp_path, cli, args, message):
    src, _ = _stations_csv(tmp_path, with_sigma=False)
    r = cli("survey", src, "-o", tmp_path / "o.csv", *args)
    assert r.returncode != 0
    assert message in r.stderr and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "o.csv").exists()


def test_survey_of_a_result_takes_the_reference_and_the_sigma_from_the_run(tmp_path, cli):
    """A RESULT with its RESULT.json: the reference is the run's, and the dynamic term reads
    the stations' σ (the RMS of their rows')."""
    from nearbit.streams.io import read_table

    n = 4000
    t = np.arange(n) * 0.1
    res = {"time_s": t, "inc_deg": 30 + 0.002 * np.arange(n), "azi_deg": np.full(n, 200.0),
           "gtf_deg": np.zeros(n), "mtf_deg": np.zeros(n), "md_m": 2000.0 + 0.05 * np.arange(n),
           "status": np.array(["ok"] * n, dtype=object), "inc_sigma_deg": np.full(n, 0.2),
           "azi_sigma_deg": np.where(np.arange(n) % 2 == 0, 0.3, 0.4)}
    write_table(res, tmp_path / "RESULT.csv")
    (tmp_path / "RESULT.json").write_text(json.dumps({"reference": {"total_ut": 48.0, "dip_deg": 58.0,
                                                                    "declination_deg": 2.0, "gravity": 9.80665}}))
    r = cli("survey", tmp_path / "RESULT.csv", "--md-step", "20", "-o", tmp_path / "s.csv",
            "--error-model", "dynamic", "--quiet")
    assert r.returncode == 0, r.stderr
    out = read_table(tmp_path / "s.csv")
    assert np.allclose(out["azi_sigma_deg"], np.sqrt((0.3 ** 2 + 0.4 ** 2) / 2), rtol=1e-3)
    tr = minimum_curvature(out["md_m"], np.radians(out["inc_deg"]), np.radians(out["azi_deg"]))
    u = survey_uncertainty("dynamic", out["md_m"], tr.inc, tr.azi, tr.tvd, ReferenceField(48.0, 58.0, 2.0),
                           extra={k: out[k] for k in ("inc_sigma_deg", "azi_sigma_deg", "time_s")})
    assert np.allclose(out["cov_ee_m2"], u.cov[:, 1, 1], rtol=1e-9)
    # constant azimuth, one shared error: lateral = Σ σ_A sin I over the courses below the
    # tie-on, each station tilting its half-courses
    w = np.radians(out["azi_sigma_deg"]) * np.sin(tr.inc) * 20.0
    want = np.array([0.0] + [w[1:k].sum() + 0.5 * w[k] for k in range(1, len(w))])
    assert np.allclose(out["unc_lateral_m"], 2 * want, rtol=1e-9)


def test_grid_output_turns_the_covariance_with_the_trajectory(tmp_path):
    """--convergence-deg writes grid azimuths and positions: the covariance is computed on the
    true azimuths and turned with them, so the along-hole, high-side and lateral uncertainty
    are the true-north run's, and the NE block is that run's turned by the convergence."""
    from nearbit.streams.io import read_table

    src, _ = _stations_csv(tmp_path)
    outs = {}
    for name, extra in (("true", []), ("grid", ["--convergence-deg", "2.5"])):
        r = CliRunner().invoke(cli, ["survey", str(src), "-o", str(tmp_path / f"{name}.csv"), "--error-model",
                                     "iscwsa-mwd", *REF, "--quiet", *extra])
        assert r.exit_code == 0, r.output
        outs[name] = read_table(tmp_path / f"{name}.csv")
    t, g = outs["true"], outs["grid"]
    for k in ("unc_highside_m", "unc_lateral_m", "unc_alonghole_m", "unc_vertical_m", "ellipsoid_major_m",
              "horiz_major_m", "horiz_minor_m"):
        assert np.allclose(g[k], t[k], rtol=1e-9, atol=1e-12), k
    d = t["horiz_major_azi_deg"][1:] - g["horiz_major_azi_deg"][1:] - 2.5  # the tie-on has no ellipse
    assert np.allclose(np.mod(d + 90, 180) - 90, 0, atol=1e-7)
    assert np.allclose(g["cov_nn_m2"] + g["cov_ee_m2"], t["cov_nn_m2"] + t["cov_ee_m2"], rtol=1e-12)
    assert not np.allclose(g["cov_ne_m2"], t["cov_ne_m2"])

"""Survey-product commands, ``nearbit field | survey | qc | axial``, defined here at module level;
:mod:`nearbit.cli.main` adds them to the group.

The library code is in :mod:`nearbit.survey`; these are thin click wrappers. A user's mistake
is one line ``nearbit: ...`` and exit 2 (``report_user_errors``).
"""
from __future__ import annotations

import json
from pathlib import Path

import click
import numpy as np

from ..survey.uncertainty import MODELS as ERROR_MODELS
from .errors import UserError, report_user_errors, warn
from .inputs import load_stream
from .options import (check_not_input, check_range, in_range, parse_numbers, reference_from_options, reference_options,
                      with_unit_options)


def _echo_table(cols: dict, keys, formats):
    widths = [max(len(k), len(format(0.0, f))) + 1 for k, f in zip(keys, formats)]
    click.echo("".join(f"{k:>{w}}" for k, w in zip(keys, widths)))
    for i in range(len(cols[keys[0]])):
        cells = []
        for k, f, w in zip(keys, formats, widths):
            v = cols[k][i]
            cells.append(f"{format(v, f):>{w}}" if np.isfinite(v) else "-".rjust(w))
        click.echo("".join(cells))


# ------------------------------------------------------------------ field
@click.command("field")
@click.option("--lat", type=float, required=True, help=f"geodetic latitude, degrees north, {in_range('--lat')}")
@click.option("--lon", type=float, required=True, help=f"longitude, degrees east, {in_range('--lon')}")
@click.option("--date", "date_text", required=True, help="date YYYY-MM-DD")
@click.option("--alt-m", type=float, default=0.0, show_default=True,
              help=f"altitude above the WGS84 ellipsoid, m (negative below it), {in_range('--alt-m')}")
@click.option("--model", type=click.Choice(["igrf", "wmm"]), default="igrf", show_default=True,
              help="igrf: IGRF-14 (1900-2029, ppigrf); wmm: WMM2020/WMM2025 (2020-2029, pygeomag)")
@click.option("--central-meridian-deg", type=float, default=None,
              help=f"central meridian for the grid convergence (default: the UTM zone's), "
                   f"{in_range('--central-meridian-deg')}")
@click.option("--json", "as_json", is_flag=True, help="print JSON (keys total_nt, total_ut, dip_deg, "
              "declination_deg, north_nt, east_nt, down_nt, horizontal_nt, grid_convergence_deg, ...)")
@report_user_errors
def field_cmd(lat, lon, date_text, alt_m, model, central_meridian_deg, as_json):
    """Reference geomagnetic field at a site and date: total field (nT and µT), dip and
    declination from IGRF-14 or WMM, and the Transverse Mercator grid convergence.

    True azimuth = magnetic + declination; grid azimuth = true − convergence.
    """
    from ..survey.geomag import GeomagError, field_at, grid_convergence_deg, utm_central_meridian

    check_range("--lat", lat)
    check_range("--lon", lon)
    check_range("--alt-m", alt_m)
    if central_meridian_deg is not None:
        check_range("--central-meridian-deg", central_meridian_deg)
    try:
        f = field_at(lat, lon, date_text, alt_m, model)
    except GeomagError as exc:
        raise UserError(str(exc)) from None
    cm = utm_central_meridian(lon) if central_meridian_deg is None else central_meridian_deg
    d = f.as_dict()
    d["grid_convergence_deg"] = grid_convergence_deg(lat, lon, cm)
    d["central_meridian_deg"] = cm
    if as_json:
        click.echo(json.dumps(d, indent=2))
        return
    click.echo(f"{f.model} at {lat:.6f}°N {lon:.6f}°E, {alt_m:g} m, {f.date.isoformat()}")
    click.echo(f"  total field   {f.total_nt:10.1f} nT  ({f.total_nt / 1000:.3f} µT)")
    click.echo(f"  dip           {f.dip_deg:10.3f}°")
    click.echo(f"  declination   {f.declination_deg:10.3f}° (east positive)")
    click.echo(f"  horizontal    {f.horizontal_nt:10.1f} nT   north {f.north_nt:.1f}  east {f.east_nt:.1f}  "
               f"down {f.down_nt:.1f} nT")
    click.echo(f"  grid convergence {d['grid_convergence_deg']:7.3f}° (TM, central meridian {cm:g}°)")

# ------------------------------------------------------------------ survey
@click.command("survey")
@click.argument("input_path", metavar="INPUT", type=click.Path(dir_okay=False))
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False),
              help="stations and trajectory: .csv, .las (LAS 2.0) or .xml (WITSML 1.4.1.1)")
@click.option("--md-step", type=float, default=None,
              help=f"a station every M metres of measured depth, {in_range('--md-step')}")
@click.option("--at-stops", is_flag=True, help="a station at each static stop of a RESULT file")
@click.option("--min-stop-s", type=float, default=10.0, show_default=True, help="shortest stop, s")
@click.option("--tie-in", "tie_in", default=None,
              help="MD,TVD,N,E of the station at MD (m), or MD,TVD,N,E,INC,AZI to add a tie-in station "
                   "above the first (default: the file's own tie-in, else the first station at 0,0,0)")
@click.option("--section-azimuth-deg", type=float, default=None,
              help=f"vertical section azimuth, degrees (default: the file's, else 0), "
                   f"{in_range('--section-azimuth-deg')}")
@click.option("--convergence-deg", type=float, default=None,
              help="grid convergence: output grid azimuths (true − convergence)")
@click.option("--well", default="well", show_default=True, help="well name for LAS/WITSML headers")
@click.option("--log-las", type=click.Path(dir_okay=False), default=None,
              help="also write the per-sample RESULT as a LAS 2.0 dynamic log (index TIME)")
@click.option("--error-model", type=click.Choice(sorted(ERROR_MODELS)), default=None,
              help="position uncertainty per station: iscwsa-mwd (ISCWSA MWD Rev 5), iscwsa-mwd+dynamic (plus "
                   "nearbit's own per-station σ), dynamic (that σ alone); needs the reference field")
@click.option("--sigma", type=float, default=2.0, show_default=True,
              help=f"confidence of the high-side, lateral, along-hole and vertical uncertainty, in σ, "
                   f"{in_range('--sigma')}")
@click.option("--dynamic-corr-s", type=float, default=float("inf"), show_default=True,
              help="how the dynamic term's station errors are related: inf, one error of the run scaled by each "
                   "station's σ; 0, independent; S, correlated by exp(-Δt/S)")
@reference_options
@click.option("--quiet", is_flag=True, help="do not print the table")
@report_user_errors
def survey_cmd(input_path, output, md_step, at_stops, min_stop_s, tie_in, section_azimuth_deg,
               convergence_deg, well, log_las, error_model, sigma, dynamic_corr_s, field_ut, dip_deg, declination_deg, lat, lon,
               date_text, alt_m, model, gravity_ms2, quiet):
    """Survey stations and minimum-curvature trajectory from INPUT.

    INPUT is a RESULT.csv of `nearbit process` (then give --md-step M or --at-stops), a
    stations CSV (md_m, inc_deg, azi_deg [, gtf_deg, mtf_deg, tvd_m, north_m, east_m]), a
    LAS file indexed by depth, or a WITSML 1.4.1.1 trajectory (.xml). OUTPUT's extension
    picks the format: CSV columns md_m, inc_deg, azi_deg, tvd_m, north_m, east_m,
    dls_deg_30m, build_deg_30m, turn_deg_30m, vsect_m, closure_m, closure_azi_deg,
    dogleg_deg (+ gtf_deg, mtf_deg, time_s where known); .las; .xml.

    Stops (--at-stops): rows where a `static` column is non-zero; else rows where md_m is
    known and unchanged (under 1 mm/s) and, where such columns exist, rpm < 1 or the gyro
    rate |gyr_z| < 1 rpm, lasting at least --min-stop-s. Each stop gives one station:
    median md, mean inclination, circular-mean azimuth and toolfaces.

    --md-step on a RESULT: where md_m is known only at some rows it is interpolated
    linearly in time between them; each station averages the rows within ±step/2.
    On a stations file: stations are resampled along the minimum-curvature arcs.

    --error-model adds the position uncertainty of each station: the 1σ NEV covariance, the
    ellipsoid's semi-axes, the plan-view ellipse and the high-side, lateral, along-hole and
    vertical uncertainty at --sigma. The reference field comes from --field-ut/--dip-deg
    (--declination-deg) or --lat/--lon/--date, else from the RESULT.json beside INPUT.
    """
    check_range("--min-stop-s", min_stop_s)
    check_range("--sigma", sigma)
    if not dynamic_corr_s >= 0:  # inf is allowed: the default
        raise UserError(f"--dynamic-corr-s {dynamic_corr_s:g}: must be >= 0 (inf: one error of the run)")
    if md_step is not None:
        check_range("--md-step", md_step)
    if section_azimuth_deg is not None:
        check_range("--section-azimuth-deg", section_azimuth_deg)
    if convergence_deg is not None:
        check_range("--convergence-deg", convergence_deg)
    check_not_input(output, input_path)
    if log_las:
        check_not_input(log_las, input_path)
        if Path(log_las).resolve() == Path(output).resolve():
            raise UserError(f"--log-las {log_las}: the same file as -o; give the dynamic log its own name")
        from ..streams.io import StreamError as _StreamError
        from ..streams.results import read_result

        try:  # before anything is written: the log needs a per-sample RESULT
            log_result = read_result(input_path)
        except _StreamError:
            raise UserError(f"--log-las: {input_path} is not a per-sample RESULT file") from None
    from ..survey.formats import read_stations
    from ..survey.stations import Stations
    from ..survey.trajectory import TieIn, minimum_curvature

    if md_step is not None and at_stops:
        raise UserError("give --md-step or --at-stops, not both")
    ext = Path(output).suffix.lower()
    if ext not in (".csv", ".las", ".xml", ".parquet"):
        raise UserError(f"{output}: unknown output format '{ext}' (use .csv, .las or .xml)")
    st = read_stations(input_path, md_step=md_step, at_stops=at_stops, min_stop_s=min_stop_s)
    if "stop_rule" in st.meta:
        warn(f"{input_path}: {len(st)} stop(s) found by rule: {st.meta['stop_rule']}")
    if st.meta.get("md_interpolated"):
        warn(f"{input_path}: md_m known at some rows only; interpolated linearly in time between them")
    st = st.sorted_checked()
    if st.meta.get("skipped"):
        where = (f"first at line {st.meta['first_incomplete_line']}" if "first_incomplete_line" in st.meta
                 else f"first: {st.meta['first_skipped']}")
        warn(f"{input_path}: {st.meta['skipped']} station(s) without inclination or azimuth left out ({where})")
    tie = st.tie_in
    if tie_in is not None:
        vals = parse_numbers(tie_in, "--tie-in", (4, 6))
        if len(vals) == 6:
            md0, tvd0, n0, e0, i0, a0 = vals
            if md0 > st.md[0]:
                raise UserError(f"--tie-in: an added tie-in station at MD {md0:g} m must be above the first "
                                f"station ({st.md[0]:g} m)")
            if not (0 <= i0 <= 180 and 0 <= a0 < 360):
                raise UserError("--tie-in: inclination must be 0..180°, azimuth 0..360°")
            if md0 < st.md[0]:
                extra = {k: np.concatenate([[np.nan], np.asarray(v, float)]) for k, v in st.extra.items()
                         if np.asarray(v).dtype != object}
                st = Stations(np.concatenate([[md0], st.md]), np.concatenate([[np.radians(i0)], st.inc]),
                              np.concatenate([[np.radians(a0)], st.azi]), extra, None, st.source,
                              st.azimuth_reference, st.meta)
        tie = TieIn(vals[0], vals[1], vals[2], vals[3])
    azi = st.azi
    input_azimuth_reference = st.azimuth_reference
    if convergence_deg is not None:
        ref = str(st.azimuth_reference or "").lower()
        if "grid" in ref:
            raise UserError(f"{input_path}: azimuths are already referenced to grid north; "
                            f"--convergence-deg would apply the convergence twice")
        if "magnetic" in ref:
            raise UserError(f"{input_path}: azimuths are referenced to magnetic north; grid azimuth needs "
                            f"the declination first (true = magnetic + declination)")
        azi = np.mod(st.azi - np.radians(convergence_deg), 2 * np.pi)
        st.azimuth_reference = "grid north"
    vsa = section_azimuth_deg if section_azimuth_deg is not None else st.meta.get("aziVertSect", 0.0)
    try:
        traj = minimum_curvature(st.md, st.inc, azi, tie or TieIn(), np.radians(vsa))
    except ValueError as exc:
        raise UserError(f"{input_path}: {exc}") from None
    unc = None
    if error_model is not None:
        ref = reference_from_options(field_ut, dip_deg, declination_deg, lat, lon, date_text, alt_m, model,
                                     gravity_ms2, required=False) or _reference_beside(input_path)
        unc = _uncertainty(error_model, st, traj, ref, input_path, dynamic_corr_s, input_azimuth_reference,
                           convergence_deg)
    elif field_ut is not None or dip_deg is not None or lat is not None:
        warn("the reference field is used only with --error-model; ignored")
    if ext == ".las":
        from ..survey.las import write_las_stations

        write_las_stations(traj, st, output, well=well,
                           meta={"tie_md": traj.md[0] if tie is None or tie.md is None else tie.md},
                           uncertainty=unc, sigma=sigma)
    elif ext == ".xml":
        from ..survey.witsml import write_trajectory

        write_trajectory(output, traj, st, well=well, wellbore=well, grid_convergence_deg=convergence_deg,
                         tie_in_md=None if tie is None else tie.md, uncertainty=unc)
    else:
        from ..streams.io import write_table

        cols = traj.columns()
        for k, v in st.extra.items():
            v = np.asarray(v)
            if v.dtype != object and k not in cols and k != "line" and not k.startswith("cov_"):
                cols[k] = v.astype(float)
        if unc is not None:
            cols.update(unc.columns(sigma))
        write_table(cols, output, empty_where_nan=[k for k in cols if k != "md_m"])
    if log_las:
        from ..survey.las import write_las_dynamic

        write_las_dynamic(log_result, log_las, well=well)
    if not quiet:
        cols = traj.columns()
        keys = ["md_m", "inc_deg", "azi_deg", "tvd_m", "north_m", "east_m", "dls_deg_30m", "vsect_m"]
        if "dls_deg_30m" not in cols:
            keys[6] = [k for k in cols if k.startswith("dls_")][0]
        formats = ["10.2f", "8.3f", "8.3f", "10.3f", "10.3f", "10.3f", "7.3f", "10.3f"]
        if unc is not None:
            cols.update(unc.columns(sigma))
            keys += ["unc_highside_m", "unc_lateral_m"]
            formats += ["14.3f", "13.3f"]
        _echo_table(cols, keys, formats)
    if unc is not None:
        hs, lat_, _ = unc.borehole_sigmas()
        click.echo(f"{unc.model}: at {traj.md[-1]:g} m, high side {sigma * hs[-1]:.2f} m, lateral "
                   f"{sigma * lat_[-1]:.2f} m at {sigma:g} sigma")
    click.echo(f"{len(traj.md)} stations -> {output}" + (f", dynamic log -> {log_las}" if log_las else ""))


def _reference_beside(input_path):
    """The reference field of the RESULT.json beside a RESULT, or a UserError."""
    from ..streams.stream import ReferenceField

    js = Path(input_path).with_suffix(".json")
    if js.is_file():
        try:
            return ReferenceField(**json.loads(js.read_text())["reference"])
        except (ValueError, KeyError, TypeError) as exc:
            raise UserError(f"{js}: no readable 'reference' for --error-model ({exc})") from None
    raise UserError("--error-model needs the reference field: give --field-ut and --dip-deg (and "
                    "--declination-deg), or --lat, --lon and --date; or keep the RESULT.json beside the RESULT")


def _uncertainty(error_model, st, traj, ref, input_path, dynamic_corr_s, azimuth_reference, convergence_deg):
    """The stations' position uncertainty under ``error_model``, computed on true azimuths
    (``azimuth_reference``: the input's), in the frame of the trajectory written: turned to
    grid north when --convergence-deg made the output grid."""
    from ..survey.uncertainty import survey_uncertainty

    azi_ref = str(azimuth_reference or "true north").lower()
    azi_true = st.azi
    if "magnetic" in azi_ref:
        azi_true = np.mod(st.azi + np.radians(ref.declination_deg or 0.0), 2 * np.pi)
    elif "grid" in azi_ref:
        conv = st.meta.get("gridCorUsed")
        if conv is None:
            raise UserError(f"{input_path}: azimuths are referenced to grid north and the file gives no grid "
                            f"convergence; --error-model needs true azimuths")
        azi_true = np.mod(st.azi + np.radians(conv), 2 * np.pi)
    try:
        unc = survey_uncertainty(error_model, traj.md, traj.inc, azi_true, traj.tvd, ref, extra=st.extra,
                                 dynamic_corr_s=dynamic_corr_s)
    except ValueError as exc:
        raise UserError(f"{input_path}: {exc}") from None
    return unc if convergence_deg is None else unc.to_grid(np.radians(convergence_deg))

# ------------------------------------------------------------------ qc
@click.command("qc")
@click.argument("input_path", metavar="INPUT", type=click.Path(dir_okay=False))
@reference_options
@click.option("--gravity-tol-mg", type=float, default=3.0, show_default=True,
              help=f"|Gtotal − g| limit, mg, {in_range('--gravity-tol-mg')}")
@click.option("--field-tol-nt", type=float, default=300.0, show_default=True,
              help=f"|Btotal − F| limit, nT, {in_range('--field-tol-nt')}")
@click.option("--dip-tol-deg", type=float, default=0.45, show_default=True,
              help=f"|dip − θ| limit, degrees, {in_range('--dip-tol-deg')}")
@click.option("--window-s", type=float, default=10.0, show_default=True,
              help="window of the dynamic-stream QC, s")
@click.option("--windows", "show_windows", is_flag=True, help="print the dynamic QC window by window")
@click.option("--min-stop-s", type=float, default=10.0, show_default=True, help="shortest static stop, s")
@click.option("--axial", is_flag=True, help="add the short-collar azimuth and axial field per station")
@click.option("-o", "--output", type=click.Path(dir_okay=False), default=None, help="write the station QC as CSV")
@click.option("--json", "as_json", is_flag=True, help="print JSON")
@click.option("--strict", is_flag=True, help="exit 1 when a station fails")
@with_unit_options
@report_user_errors
def qc_cmd(input_path, field_ut, dip_deg, declination_deg, lat, lon, date_text, alt_m, model, gravity_ms2,
           gravity_tol_mg, field_tol_nt, dip_tol_deg, window_s, show_windows, min_stop_s, axial, output,
           as_json, strict, **units):
    """Survey QC: Gtotal, Btotal and dip against the reference, pass/fail per station
    with the reason.

    INPUT is a sensor stream (time_s, acc_*, mag_*, gyr_* as for `nearbit process`):
    its static stops (gyro under 1°/s and no vibration, accelerometer std under 0.05
    m/s², for at least --min-stop-s) are checked as static surveys, and the whole stream
    window by window (medians over --window-s). Or INPUT is a stations file: a CSV with
    raw readings (raw_gx..raw_bz or acc_x..mag_z, m/s² and µT) or computed values
    (gtotal_ms2, btotal_ut, dip_deg), or a WITSML trajectory with rawData or valid.

    Reference: --field-ut and --dip-deg, or --lat, --lon and --date (IGRF-14/WMM).
    Defaults: 3 mg, 300 nT, 0.45°.
    """
    check_range("--window-s", window_s)
    check_range("--min-stop-s", min_stop_s)
    check_range("--gravity-tol-mg", gravity_tol_mg)
    check_range("--field-tol-nt", field_tol_nt)
    check_range("--dip-tol-deg", dip_tol_deg)
    if output:
        check_not_input(output, input_path)
    from ..streams.io import StreamError, read_table
    from ..survey.qc import QCTolerances, find_static_stops, qc_readings, qc_stops, qc_stream, qc_values

    ref = reference_from_options(field_ut, dip_deg, declination_deg, lat, lon, date_text, alt_m, model, gravity_ms2)
    try:
        tol = QCTolerances(gravity_tol_mg, field_tol_nt, dip_tol_deg)
    except ValueError as exc:
        raise UserError(str(exc)) from None
    path = Path(input_path)
    if not path.exists():
        raise UserError(f"{path}: no such file")
    dynamic = None
    if path.suffix.lower() == ".xml":
        from ..survey.witsml import read_trajectory

        st = read_trajectory(path)
        report = _qc_of_stations(path, st.extra, st.md, ref, tol, qc_readings, qc_values)
        title = f"{path}: {len(report)} station(s)"
    else:
        cols = read_table(path)
        if all(c in cols for c in ("acc_x", "acc_y", "acc_z", "mag_x", "mag_y", "mag_z", "gyr_x", "gyr_y", "gyr_z")):
            stream = load_stream(path, reference=ref, **units)
            stops = find_static_stops(stream, min_duration_s=min_stop_s)
            dynamic = qc_stream(stream, ref, tol, window_s)
            if not stops:
                warn(f"{path}: no static stop found (gyro < 1°/s, accelerometer std < 0.05 m/s², "
                     f">= {min_stop_s:g} s); only the dynamic QC is reported")
                report = None
            else:
                report = qc_stops(stops, ref, tol, axial=axial)
                if axial and np.any(report.extra["sc_geom"] > 0.94):
                    warn("short-collar geometry weak (sin I·|sin A| > 0.94) at stop(s) "
                         + ", ".join(str(i + 1) for i in np.flatnonzero(report.extra["sc_geom"] > 0.94)))
            title = f"{path}: static stops"
        else:
            if "md_m" not in cols:
                raise StreamError(f"{path}: neither a sensor stream (acc_x..gyr_z) nor a stations file (md_m)")
            report = _qc_of_stations(path, cols, cols["md_m"], ref, tol, qc_readings, qc_values)
            title = f"{path}: {len(report)} station(s)"
    if as_json:
        out = {"input": str(path)}
        if report is not None:
            out["stations"] = report.as_dict()
        if dynamic is not None:
            out["dynamic"] = _dynamic_summary(dynamic)
            if show_windows:
                out["dynamic"]["windows"] = dynamic.as_dict()["stations"]
        click.echo(json.dumps(out, indent=2))
    else:
        if report is not None:
            click.echo(report.format(title))
        if dynamic is not None:
            s = _dynamic_summary(dynamic)
            click.echo(f"dynamic stream: {s['windows']} windows of {window_s:g} s, {s['windows_pass']} pass; "
                       f"samples within tolerance: Gtotal {100 * s['samples_g_ok']:.1f} %, "
                       f"Btotal {100 * s['samples_b_ok']:.1f} %, dip {100 * s['samples_dip_ok']:.1f} %")
            if show_windows:
                click.echo(dynamic.format("dynamic stream, window by window"))
    if output and report is not None:
        from ..streams.io import write_table

        write_table(report.columns(), output)
    if strict and report is not None and report.n_failed:
        raise SystemExit(1)

def _dynamic_summary(dyn):
    w = np.isfinite(dyn.d_field_nt)
    return {
        "windows": int(w.sum()), "windows_pass": int(np.sum(dyn.passed & w)),
        "samples_g_ok": float(np.nanmean(dyn.extra["frac_g_ok"])),
        "samples_b_ok": float(np.nanmean(dyn.extra["frac_b_ok"])),
        "samples_dip_ok": float(np.nanmean(dyn.extra["frac_dip_ok"])),
        "median_d_gravity_mg": float(np.nanmedian(dyn.d_gravity_mg)),
        "median_d_field_nt": float(np.nanmedian(dyn.d_field_nt)),
        "median_d_dip_deg": float(np.nanmedian(dyn.d_dip_deg)),
    }

def _qc_of_stations(path, cols, md, ref, tol, qc_readings, qc_values):
    from ..streams.io import StreamError

    names = [("raw_gx", "raw_gy", "raw_gz", "raw_bx", "raw_by", "raw_bz"),
             ("acc_x", "acc_y", "acc_z", "mag_x", "mag_y", "mag_z")]
    md = np.asarray(md, float)
    labels = [f"{m:.2f} m" if np.isfinite(m) else f"{i + 1}" for i, m in enumerate(md)]
    for set_ in names:
        if all(c in cols for c in set_):
            g = np.column_stack([cols[c] for c in set_[:3]])
            b = np.column_stack([cols[c] for c in set_[3:]])
            return qc_readings(g, b, ref, tol, labels, md)
    vals = [("gtotal_ms2", "btotal_ut", "dip_deg"), ("valid_gtotal_ms2", "valid_btotal_ut", "valid_dip_deg")]
    for set_ in vals:
        if any(c in cols for c in set_):
            n = len(md)
            get = [np.asarray(cols[c], float) if c in cols else np.full(n, np.nan) for c in set_]
            return qc_values(*get, ref, tol, labels, md)
    raise StreamError(f"{path}: no QC data: need raw readings (raw_gx..raw_bz or acc_x..mag_z) or "
                      f"gtotal_ms2 / btotal_ut / dip_deg columns (WITSML: rawData or valid)")

# ------------------------------------------------------------------ axial
@click.command("axial")
@click.argument("sensors", type=click.Path(dir_okay=False))
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False), help="RESULT.csv (or .parquet)")
@reference_options
@click.option("--geometry-limit", type=float, default=0.94, show_default=True,
              help="flag samples where sin I·|sin A| exceeds this")
@with_unit_options
@report_user_errors
def axial_cmd(sensors, output, field_ut, dip_deg, declination_deg, lat, lon, date_text, alt_m, model,
              gravity_ms2, geometry_limit, **units):
    """Short-collar (axial-interference-corrected) survey of every sample of SENSORS.

    The azimuth is solved from the radial fluxgates and the reference field; Bz is not
    used (the axial field it implies is written as axial_ut). Fails near horizontal
    east-west: samples with sin I·|sin A| above --geometry-limit are flagged
    'short_collar_geometry' in status.
    """
    check_not_input(output, sensors)
    from ..survey.axial import correct_stream

    ref = reference_from_options(field_ut, dip_deg, declination_deg, lat, lon, date_text, alt_m, model, gravity_ms2)
    if not 0 < geometry_limit <= 1:
        raise UserError("--geometry-limit must be in (0, 1]")
    stream = load_stream(sensors, reference=ref, **units)
    res = correct_stream(stream, ref, geometry_limit)
    weak = np.flatnonzero(res.extra["sc_geometry"] > geometry_limit)
    if weak.size:
        warn(f"{sensors}: {weak.size} sample(s) with weak short-collar geometry (sin I·|sin A| > "
             f"{geometry_limit:g}), first at line {weak[0] + 2} (t = {stream.time[weak[0]]:.6g} s)")
    res.write(output)
    med = float(np.nanmedian(res.extra["axial_ut"]))
    click.echo(f"short_collar: {len(res)} rows -> {output} (median axial field {med:+.3f} µT)")


@click.command("report")
@click.argument("result", type=click.Path(dir_okay=False))
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False), help="report.html")
@click.option("--sensors", type=click.Path(dir_okay=False), default=None,
              help="the run's sensor stream, for the QC table (Gtotal, Btotal, dip against the reference)")
@click.option("--title", default=None, help="the report's title (default: from RESULT's name)")
@click.option("--error-model", type=click.Choice(sorted(ERROR_MODELS)), default="iscwsa-mwd+dynamic",
              show_default=True, help="the position uncertainty of the plan and section views' ellipses")
@click.option("--sigma", type=float, default=2.0, show_default=True,
              help=f"confidence of the ellipses, in σ, {in_range('--sigma')}")
@report_user_errors
def report_cmd(result, output, sensors, title, error_model, sigma):
    """One self-contained HTML report of RESULT (a client opens it with no network): the
    angles against time and depth with 1σ bands, the status timeline, the QC table (with
    --sensors), plan and section views with the uncertainty ellipses (stations every 10 m),
    the reference, method and settings (RESULT.json)."""
    check_range("--sigma", sigma)
    if Path(output).suffix.lower() not in (".html", ".htm"):
        raise UserError(f"{output}: the report is written as .html")
    check_not_input(output, result, sensors)
    try:
        import plotly  # noqa: F401
    except ImportError:
        raise UserError("report needs plotly: pip install 'nearbit[report]'") from None
    from ..survey.report import write_report

    info = write_report(result, output, sensors, title, error_model=error_model, sigma=sigma)
    click.echo(f"report: {info['rows']} rows, {len(info['figures'])} figures, {info['stations']} stations"
               f"{', QC' if info['qc'] else ''} -> {output} ({info['bytes'] / 1e6:.1f} MB, opens offline)")

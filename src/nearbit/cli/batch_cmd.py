"""``nearbit batch INPUT... --out DIR``: many runs at once on Dask (docs/io-contract.md).

Each run's RESULT.csv and RESULT.json (in ``DIR/NAME/``) are what ``nearbit process`` writes
for that file with those options (:func:`nearbit.runs.process_file` runs both). Runs come
from the INPUT files (with the command line's reference, offset, method and units) and from
a manifest CSV (``--manifest``: one row per run, its cells overriding those defaults). The
fleet runs on a local cluster of this machine's cores, or on an existing Dask scheduler
(``--scheduler ADDRESS``). A summary (``DIR/fleet_summary.csv`` and a table on stdout)
gives each run's rows, status counts, QC pass rate, time and error; a failing file is
reported there, and in one line on stderr, and does not stop the others (exit 2 when any
failed, as process exits on a bad input). A rerun skips the runs
whose result is complete for the same input and settings.
"""
from __future__ import annotations

from pathlib import Path

import click

from .errors import UserError, report_user_errors
from .inputs import units_and_ranges
from .options import in_range, parse_pair, reference_options, reference_with_dip_sigma, with_unit_options

BATCH_METHODS = ("nearbit", "nearbit-offline", "paper", "direct")


def _unique_name(stem: str, taken: set) -> str:
    name, k = stem, 2
    while name in taken:
        name, k = f"{stem}_{k}", k + 1
    taken.add(name)
    return name


@click.command("batch")
@click.argument("inputs", nargs=-1, type=click.Path(dir_okay=False))
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False),
              help="output folder: DIR/NAME/RESULT.csv and RESULT.json per run, DIR/fleet_summary.csv")
@click.option("--manifest", "manifest", type=click.Path(dir_okay=False), default=None,
              help="CSV, one row per run: file, and optionally field_ut, dip_deg, declination_deg, lat, lon, date, "
                   "alt_m, model, accel_offset_m ('RX,RY', quoted), method, name; an empty cell takes the option's value")
@click.option("--scheduler", default=None, metavar="ADDRESS",
              help="an existing Dask scheduler (tcp://HOST:PORT); default: a local cluster of this machine's cores")
@click.option("--workers", type=int, default=None, help="worker processes of the local cluster (default: the cores)")
@reference_options
@click.option("--accel-offset-m", default="0,0", show_default=True,
              help=f"radial offset RX,RY of the accelerometers, m, each {in_range('--accel-offset-m')}")
@click.option("--method", type=click.Choice(BATCH_METHODS), default="nearbit", show_default=True)
@click.option("--config", "config_path", type=click.Path(dir_okay=False), default=None,
              help="method settings, TOML with a [paper] or [nearbit] table (every run)")
@click.option("--dip-sigma-deg", type=float, default=None,
              help=f"how well the reference dip is known, 1σ degrees, {in_range('--dip-sigma-deg')}")
@click.option("--no-progress", is_flag=True, help="no progress bar")
@with_unit_options
@report_user_errors
def batch(inputs, out_dir, manifest, scheduler, workers, field_ut, dip_deg, declination_deg, lat, lon, date_text,
          alt_m, model, gravity_ms2, accel_offset_m, method, config_path, dip_sigma_deg, no_progress, **units):
    """Process many sensor files at once on Dask: INPUT files and/or a --manifest."""
    import sys

    try:
        import dask.distributed  # noqa: F401
    except ImportError:
        raise UserError("batch needs Dask: pip install 'nearbit[batch]'") from None
    from .. import fleet
    from ..config import ConfigError, load_config

    if not inputs and not manifest:
        raise UserError("batch: give INPUT files, a --manifest, or both")
    if workers is not None and workers < 1:
        raise UserError(f"--workers: {workers} is not a positive number")
    units_, ranges = units_and_ranges(**units)
    config = None
    if config_path:
        try:
            config = load_config(config_path)
        except ConfigError as exc:
            raise UserError(f"{config_path}: {exc}") from None
    default_offset = parse_pair(accel_offset_m, "--accel-offset-m")
    default_ref, default_ref_error = None, None
    try:
        default_ref = reference_with_dip_sigma(field_ut, dip_deg, declination_deg, lat, lon, date_text, alt_m, model,
                                               gravity_ms2, dip_sigma_deg)
    except UserError as exc:
        if not manifest or inputs:
            raise
        default_ref_error = str(exc)  # every manifest row must then give its own
    default_site = None if lat is None else {"lat": lat, "lon": lon, "date": date_text, "alt_m": alt_m, "model": model}

    rows = [{"file": str(f)} for f in inputs]
    if manifest:
        try:
            rows += fleet.read_manifest(manifest)
        except fleet.ManifestError as exc:
            raise UserError(str(exc)) from None
    out = Path(out_dir)
    specs, failed, taken = [], [], set()
    for r in rows:
        where = f"{manifest}: line {r['_line']}" if "_line" in r else r["file"]
        name = _unique_name(r.get("name") or Path(r["file"]).stem, taken)
        m = r.get("method", method)
        try:
            if m not in BATCH_METHODS:
                raise UserError(f"column 'method': unknown method '{m}' (choose from {', '.join(BATCH_METHODS)})")
            ref, site = default_ref, default_site
            keys = ("field_ut", "dip_deg", "declination_deg", "lat", "lon", "date", "alt_m", "model")
            if any(k in r for k in keys):
                num = {k: _number(r, k) for k in ("field_ut", "dip_deg", "declination_deg", "lat", "lon", "alt_m")}
                ref = reference_with_dip_sigma(num["field_ut"], num["dip_deg"], num["declination_deg"], num["lat"],
                                               num["lon"], r.get("date"),
                                               num["alt_m"] if num["alt_m"] is not None else 0.0,
                                               r.get("model", "igrf"), gravity_ms2, dip_sigma_deg)
                site = None if num["lat"] is None else {"lat": num["lat"], "lon": num["lon"], "date": r.get("date"),
                                                        "alt_m": num["alt_m"] or 0.0, "model": r.get("model", "igrf")}
            if ref is None:
                raise UserError("the reference field is needed: columns field_ut and dip_deg, or lat, lon and "
                                f"date, or the options (which say: {default_ref_error})")
            offset = parse_pair(r["accel_offset_m"], "column 'accel_offset_m'") if "accel_offset_m" in r \
                else default_offset
        except UserError as exc:
            failed.append(fleet.failed_row(name, r["file"], m, f"{where}: {exc}"))
            continue
        specs.append(fleet.run_spec(name, r["file"], out / name / "RESULT.csv", m, ref, offset, config, units_,
                                    ranges, site))
    out.mkdir(parents=True, exist_ok=True)
    summary_path = out / "fleet_summary.csv"
    results = fleet.run_fleet(specs, failed, scheduler, workers, progress=not no_progress) if specs else failed
    fleet.carry_qc(results, summary_path)
    fleet.write_summary(results, summary_path)
    click.echo(fleet.summary_table(results))
    n_fail = sum(r["state"] == "failed" for r in results)
    n_skip = sum(r["state"] == "skipped" for r in results)
    click.echo(f"batch: {len(results)} run(s): {len(results) - n_fail - n_skip} done, {n_skip} skipped (result "
               f"current), {n_fail} failed -> {summary_path}")
    for r in results:
        if r["state"] == "failed":
            click.echo(f"nearbit: {r['name']}: {r['error']}", err=True)
    if n_fail:
        sys.exit(2)


def _number(row, key):
    if key not in row:
        return None
    try:
        return float(row[key])
    except ValueError:
        raise UserError(f"column '{key}': {row[key]!r} is not a number") from None

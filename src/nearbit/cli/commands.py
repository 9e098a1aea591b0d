"""The method's commands, ``nearbit simulate | process | settings | evaluate | demo``, and
``process`` runs :func:`nearbit.runs.process_file` (the writer of the result and its
RESULT.json, both or neither), as ``nearbit batch`` does on each file of a fleet.

Thin click wrappers over the Python API; :mod:`nearbit.cli.main` adds them to the group. A
user's mistake is one line ``nearbit: ...`` and exit 2 (``report_user_errors``).
"""
from __future__ import annotations

import json
from pathlib import Path

import click

from ..config import ConfigError
from ..streams.io import StreamError
from .errors import UserError, report_user_errors, warn
from .inputs import progress_of, units_and_ranges
from .options import (check_not_input, check_range, in_range, parse_pair, reference_options,
                      reference_with_dip_sigma, with_unit_options)


@click.command()
@click.argument("scenario")
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False), help="output folder")
@click.option("--duration-s", type=float, default=None,
              help=f"simulate only the first S seconds, {in_range('--duration-s')}")
@click.option("--seed", type=int, default=None, help="override the scenario's random seed (a whole number >= 0)")
@click.option("--format", "fmt", type=click.Choice(["csv", "parquet"]), default="csv", show_default=True)
@report_user_errors
def simulate(scenario, out_dir, duration_s, seed, fmt):
    """Simulate SCENARIO (a TOML file or a shipped name: lab, interference, field,
    field-full, disturbance) into OUT/sensors.csv, OUT/truth.csv and OUT/run.json."""
    from ..sim import load_scenario
    from ..sim.simulate import simulate as run_sim
    from ..streams.io import write_stream, write_table

    if duration_s is not None:
        check_range("--duration-s", duration_s)
    sc = load_scenario(scenario)
    if seed is not None:
        if not 0 <= seed < 2**63:
            raise UserError(f"--seed: {seed} must be a whole number >= 0")
        sc.seed = seed
    stream, truth = run_sim(sc, duration_s)
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"{out}: cannot write: {exc.strerror}") from None
    ext = "csv" if fmt == "csv" else "parquet"
    write_stream(stream, out / f"sensors.{ext}")
    write_table(truth.columns(), out / f"truth.{ext}")
    info = {
        "scenario": sc.name, "description": sc.description, "seed": sc.seed,
        "sample_rate_hz": sc.sample_rate_hz, "samples": len(stream), "duration_s": len(stream) / sc.sample_rate_hz,
        "reference": stream.reference.as_dict(), "accel_offset_m": list(sc.accel.offset_m),
    }
    (out / "run.json").write_text(json.dumps(info, indent=2) + "\n")
    click.echo(f"{sc.name}: {len(stream)} samples at {sc.sample_rate_hz:g} Hz -> {out}/sensors.{ext}, truth.{ext}, run.json")


@click.command()
@click.argument("sensors", type=click.Path(dir_okay=False))
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False), help="RESULT.csv (or .parquet)")
@reference_options
@click.option("--accel-offset-m", default="0,0", show_default=True, help=f"radial offset RX,RY of the accelerometers, m, each {in_range('--accel-offset-m')}")
@click.option("--method", default=None,
              help="nearbit (default, the project's best, real time) | nearbit-offline (memory data) | paper | direct")
@click.option("--config", "config_path", type=click.Path(dir_okay=False), default=None,
              help="method settings, TOML with a [paper] or [nearbit] table")
@click.option("--dip-sigma-deg", type=float, default=None,
              help="how well the reference dip is known, 1σ degrees (default: the method's, 0.15; "
                   f"0 for a simulated run's exact reference), {in_range('--dip-sigma-deg')}")
@with_unit_options
@report_user_errors
def process(sensors, output, field_ut, dip_deg, declination_deg, lat, lon, date_text, alt_m, model, gravity_ms2,
            accel_offset_m, method, config_path, dip_sigma_deg, **units):
    """Survey angles for every sample of SENSORS (docs/io-contract.md).

    The reference field is --field-ut/--dip-deg [--declination-deg], or a site and date
    (--lat/--lon/--date, IGRF-14 or WMM). RESULT has one row per input sample; the run's
    reference, method and settings are written beside it as RESULT.json.
    """
    from .. import api

    method = method or api.DEFAULT_METHOD
    if method not in api.METHODS:
        raise UserError(f"--method: unknown method '{method}' (choose from {', '.join(api.METHODS)})")
    if Path(output).suffix.lower() not in (".csv", ".parquet", ".pq"):
        raise UserError(f"{output}: the result is written as .csv or .parquet (RESULT.json goes beside it)")
    check_not_input(output, sensors, config_path)
    json_path = Path(output).with_suffix(".json")
    if json_path.is_dir() or Path(output).is_dir():
        raise UserError(f"{json_path if json_path.is_dir() else output}: a folder is in the way of the result")
    reference = reference_with_dip_sigma(field_ut, dip_deg, declination_deg, lat, lon, date_text, alt_m, model,
                                         gravity_ms2, dip_sigma_deg)
    offset = parse_pair(accel_offset_m, "--accel-offset-m")
    config = None
    if config_path:
        from ..config import load_config

        config = load_config(config_path)
    from ..runs import process_file

    units_, ranges = units_and_ranges(**units)
    site = None if lat is None else {"lat": lat, "lon": lon, "date": date_text, "alt_m": alt_m, "model": model}
    try:
        meta, warnings, n_no = process_file(sensors, output, method, reference, offset, config, units_, ranges,
                                            site, progress_of(sensors))
    except ConfigError as exc:
        raise UserError(f"{config_path}: {exc}") from None
    for line in warnings:
        warn(line)
    n_rows = meta["rows"]
    click.echo(f"{method}: {n_rows} rows -> {output}" + (f" ({n_no} without an estimate, see status)" if n_no else ""))


@click.command()
@click.option("--method", type=click.Choice(["paper", "nearbit"]), default="nearbit", show_default=True)
def settings(method):
    """Print a method's default settings as a TOML file for --config, each key with its unit,
    allowed values and meaning as a comment (docs/settings.md lists them all)."""
    from ..fusion.pipeline import PaperSettings

    s = PaperSettings.nearbit() if method == "nearbit" else PaperSettings()
    # TOML is UTF-8 (the comments hold µT, σ, ...), whatever the terminal's encoding
    click.echo(s.to_toml(method).encode("utf-8"), nl=False)


@click.command()
@click.argument("result", type=click.Path(dir_okay=False))
@click.argument("truth", type=click.Path(dir_okay=False))
@click.option("--settle-s", type=float, default=0.0, show_default=True,
              help="score only samples whose true attitude has been steady this long (s)")
@click.option("--json", "as_json", is_flag=True, help="print JSON instead of a table")
@report_user_errors
def evaluate(result, truth, settle_s, as_json):
    """Error statistics of RESULT against TRUTH per angle (the seed's section 3)."""
    check_range("--settle-s", settle_s)
    from ..evaluation.metrics import evaluate as run_eval, format_table, to_json
    from ..streams.io import read_table
    from ..streams.results import read_result

    res = read_result(result).columns()
    tru = read_table(truth, required=("time_s", "inc_deg", "azi_deg", "gtf_deg", "mtf_deg"))
    try:
        stats = run_eval(res, tru, settle_s=settle_s)
    except StreamError as exc:
        raise UserError(f"{result} vs {truth}: {exc}") from None
    if as_json:
        click.echo(to_json(stats, result=str(result), truth=str(truth), settle_s=settle_s))
    else:
        click.echo(format_table(stats, f"{result} vs {truth}" + (f" (settled >= {settle_s:g} s)" if settle_s else "")))


@click.command()
@click.option("--out", "out_dir", default="nearbit-demo", show_default=True, type=click.Path(file_okay=False),
              help="folder for the simulated data, results and plots")
@click.option("--full", is_flag=True, help="use the full-length field scenario (slow)")
@click.option("--no-plots", is_flag=True, help="skip the PNG plots")
@click.option("--peers", is_flag=True, help="also run the general attitude filters (needs nearbit[peers])")
@report_user_errors
def demo(out_dir, full, no_plots, peers):
    """Reproduce the seed's experiments E1-E3 on the shipped scenarios: every method, the
    paper's figures beside ours, PNG plots in OUT."""
    from ..demo import run_demo

    run_demo(Path(out_dir), full=full, plots=not no_plots, echo=click.echo, peers=peers)

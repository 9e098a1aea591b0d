"""The ``nearbit`` command line (IO-CONTRACT.md): a thin layer over the Python API.

A user's mistake (a file that is not a stream, a bad option value) is one line on stderr,
``nearbit: <file>: <where>: <what>``, and exit status 2; no traceback.
"""
from __future__ import annotations

import dataclasses
import functools
import json
import os
import sys
from pathlib import Path

import click
import numpy as np

from ..config import ConfigError
from ..sim.scenario import ScenarioError
from ..streams.io import StreamError
from .errors import UserError
from .options import RANGES, check_not_input, check_range, in_range, reference_from_options, reference_options

EXIT_USAGE = 2




#: warnings of the running command, printed as one line when it ends: a run that is refused
#: says only its one line (a warning about a file that is then refused would be a second)
_PENDING_WARNINGS: list = []


def one_line(text: str) -> str:
    """A message as one line: a control character quoted from a damaged file (a newline in a
    cell) is shown escaped, as Python would write it, instead of breaking the line."""
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)


def _flush_warnings(keep: bool) -> None:
    lines = list(dict.fromkeys(_PENDING_WARNINGS)) if keep else []
    _PENDING_WARNINGS.clear()
    if lines:
        click.echo(f"nearbit: warning: {one_line('; '.join(lines))}", err=True)


def report_user_errors(fn):
    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        _PENDING_WARNINGS.clear()
        try:
            out = fn(*args, **kwargs)
        except (StreamError, ScenarioError, ConfigError, UserError) as exc:
            _flush_warnings(False)
            click.echo(f"nearbit: {one_line(str(exc))}", err=True)
            sys.exit(EXIT_USAGE)
        except SystemExit as exc:
            _flush_warnings(exc.code != EXIT_USAGE)
            raise
        except UnicodeDecodeError as exc:
            _flush_warnings(False)
            # a reader without its own check met a file that is not UTF-8 text
            click.echo(f"nearbit: an input file is not UTF-8 text (byte 0x{exc.object[exc.start]:02x} at "
                       f"offset {exc.start}); save it as UTF-8", err=True)
            sys.exit(EXIT_USAGE)
        except BrokenPipeError:  # pragma: no cover - `nearbit ... | head`
            sys.exit(0)
        _flush_warnings(True)
        return out
    return wrapper


def warn(line: str) -> None:
    """A warning line of the running command (printed when it ends, unless it is refused)."""
    _PENDING_WARNINGS.append(line)


def parse_pair(text, name):
    try:
        parts = [float(x) for x in str(text).split(",")]
    except ValueError:
        raise UserError(f"{name} takes two numbers separated by a comma, got '{text}'") from None
    if len(parts) != 2 or not all(np.isfinite(parts)):
        raise UserError(f"{name} takes two numbers separated by a comma, got '{text}'")
    if name in RANGES:
        for x in parts:
            check_range(name, x)
    return tuple(parts)


unit_options = [
    click.option("--accel-unit", type=click.Choice(["m/s2", "g"]), default="m/s2", show_default=True,
                 help="unit of acc_x/y/z in the input"),
    click.option("--mag-unit", type=click.Choice(["uT", "nT", "gauss"]), default="uT", show_default=True,
                 help="unit of mag_x/y/z in the input"),
    click.option("--gyro-unit", type=click.Choice(["rad/s", "deg/s"]), default="rad/s", show_default=True,
                 help="unit of gyr_x/y/z in the input"),
    click.option("--depth-unit", type=click.Choice(["m", "ft"]), default="m", show_default=True,
                 help="unit of md_m in the input"),
    click.option("--accel-range-g", type=float, default=None,
                 help="accelerometer full scale (g); readings at it are saturated (default: detect clipping), "
                      f"{in_range('--accel-range-g')}"),
    click.option("--mag-range-ut", type=float, default=None, help=f"fluxgate full scale (µT), {in_range('--mag-range-ut')}"),
    click.option("--gyro-range-dps", type=float, default=None, help=f"gyro full scale (deg/s), {in_range('--gyro-range-dps')}"),
]


def with_unit_options(fn):
    for opt in reversed(unit_options):
        fn = opt(fn)
    return fn


def load_stream(path, accel_unit, mag_unit, gyro_unit, depth_unit, accel_range_g, mag_range_ut,
                gyro_range_dps, reference=None):
    for name, v in (("--accel-range-g", accel_range_g), ("--mag-range-ut", mag_range_ut),
                    ("--gyro-range-dps", gyro_range_dps)):
        if v is not None:
            check_range(name, v)
    from ..streams.io import G_STANDARD, SensorRanges, Units, read_stream

    stream, report = read_stream(
        path, Units(accel_unit, mag_unit, gyro_unit, depth_unit),
        SensorRanges(None if accel_range_g is None else accel_range_g * G_STANDARD, mag_range_ut,
                     None if gyro_range_dps is None else np.radians(gyro_range_dps)),
        reference=reference,
    )
    for line in report.warnings:
        warn(line)
    return stream


def load_stream_blocks(path, accel_unit, mag_unit, gyro_unit, depth_unit, accel_range_g, mag_range_ut,
                       gyro_range_dps, reference=None):
    """The stream of ``path`` block by block (memory stays flat whatever its length); the
    reader's warnings are passed on once the last block is read. A file whose header or first
    block is wrong fails here, before anything is written."""
    for name, v in (("--accel-range-g", accel_range_g), ("--mag-range-ut", mag_range_ut),
                    ("--gyro-range-dps", gyro_range_dps)):
        if v is not None:
            check_range(name, v)
    from ..streams.io import G_STANDARD, SensorRanges, Units, iter_stream

    blocks, report = iter_stream(
        path, Units(accel_unit, mag_unit, gyro_unit, depth_unit),
        SensorRanges(None if accel_range_g is None else accel_range_g * G_STANDARD, mag_range_ut,
                     None if gyro_range_dps is None else np.radians(gyro_range_dps)),
        reference=reference,
    )

    def gen():
        yield from blocks
        for line in report.warnings:
            warn(line)

    return gen()


class _Progress:
    """A progress bar on the terminal (stderr) for a long input; silent otherwise, and when
    the output is not a terminal (a pipe, a log, CI)."""

    #: inputs shorter than this many rows finish too fast for a bar
    MIN_ROWS = 1_000_000

    def __init__(self, total_rows):
        self.bar = None
        if total_rows is None or total_rows < self.MIN_ROWS or not sys.stderr.isatty():
            return
        from tqdm import tqdm

        self.bar = tqdm(total=int(total_rows), unit=" rows", unit_scale=True, file=sys.stderr, leave=False,
                        desc="nearbit")

    def update(self, piece) -> None:
        if self.bar is not None:
            self.bar.update(len(piece))

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def progress_of(path) -> _Progress:
    """A progress bar sized to ``path``'s rows: exact for Parquet (its metadata), estimated
    from the file size and the first lines for CSV."""
    path = Path(path)
    try:
        if path.suffix.lower() in (".parquet", ".pq"):
            import pyarrow.parquet as pq

            return _Progress(pq.ParquetFile(path).metadata.num_rows)
        size = path.stat().st_size
        with open(path, "rb") as fh:
            head = fh.read(1 << 16)
        lines = max(head.count(b"\n") - 1, 1)
        return _Progress(size / (len(head) / lines) if len(head) < size else lines)
    except Exception:  # a bar is a courtesy: never fail on it
        return _Progress(None)


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="nearbit")
def cli():
    """nearbit: dynamic near-bit surveying (inclination, azimuth, toolface, depth).

    Frames and signs follow the industry/ISCWSA tool frame: z downhole along the axis, y at
    the high side at toolface 0; files in m/s², µT, rad/s, s, m; angles in degrees.
    """


@cli.command()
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


@cli.command()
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
    """Survey angles for every sample of SENSORS (IO-CONTRACT.md).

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
    reference = reference_from_options(field_ut, dip_deg, declination_deg, lat, lon, date_text, alt_m, model,
                                       gravity_ms2)
    if dip_sigma_deg is not None:
        reference = dataclasses.replace(reference, dip_sigma_deg=check_range("--dip-sigma-deg", dip_sigma_deg))
    offset = parse_pair(accel_offset_m, "--accel-offset-m")
    config = None
    if config_path:
        from ..config import load_config

        config = load_config(config_path)
    meta = {
        "method": method, "input": str(sensors), "rows": 0,
        "reference": reference.as_dict(), "accel_offset_m": list(offset),
        "site": None if lat is None else {"lat": lat, "lon": lon, "date": date_text, "alt_m": alt_m, "model": model},
        "status_counts": {},
        "settings_changed": config or {},  # the --config tables; everything else is the method's default
    }
    try:
        if method == "nearbit-offline":
            # the memory method needs the whole stream (a forward and a backward pass)
            stream = load_stream(sensors, reference=reference, **units)
            pieces = iter([api.process(stream, method=method, reference=reference, accel_offset_m=offset,
                                       config=config)])
        else:
            blocks = load_stream_blocks(sensors, reference=reference, **units)
            runner = api.StreamProcessor(method, reference, offset, config)
            pieces = (runner.process(b) for b in blocks)
        n_rows, n_no = _write_pieces(pieces, output, meta, progress_of(sensors))
    except ConfigError as exc:
        raise UserError(f"{config_path}: {exc}") from None
    click.echo(f"{method}: {n_rows} rows -> {output}" + (f" ({n_no} without an estimate, see status)" if n_no else ""))


def _write_pieces(pieces, output, meta, progress) -> tuple:
    """Write a result handed in pieces (blocks of a long file) to ``output`` as it comes, and
    RESULT.json beside it once all rows are in: both or neither (each goes to a hidden
    temporary renamed into place; if the second fails, or a signal stops the run, the first
    is removed again). Returns (rows, rows without an estimate)."""
    from ..streams.io import TableWriter, atomic_path

    json_path = Path(output).with_suffix(".json")
    counts = {}
    n_rows = n_no = 0
    done = False
    try:
        with TableWriter(output) as out:
            for piece in pieces:
                piece.write_to(out)
                n_rows += len(piece)
                n_no += int(np.sum(~np.isfinite(piece.inc)))
                for k, v in zip(*np.unique(piece.status.astype(str), return_counts=True)):
                    counts[str(k)] = counts.get(str(k), 0) + int(v)
                progress.update(piece)
        meta["rows"] = n_rows
        meta["status_counts"] = dict(sorted(counts.items()))
        with atomic_path(json_path) as tmp:
            tmp.write_text(json.dumps(meta, indent=2) + "\n")
        done = True
    finally:
        progress.close()
        if not done and Path(output).is_file():
            Path(output).unlink()
    return n_rows, n_no


@cli.command()
@click.option("--method", type=click.Choice(["paper", "nearbit"]), default="nearbit", show_default=True)
def settings(method):
    """Print a method's default settings as a TOML file for --config."""
    from ..fusion.pipeline import PaperSettings

    s = PaperSettings.nearbit() if method == "nearbit" else PaperSettings()
    click.echo(s.to_toml(method), nl=False)


@cli.command()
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


@cli.command()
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


from . import survey_cmds  # noqa: E402

survey_cmds.register(cli)


def main(argv=None):
    """The `nearbit` command. A mistake in the command line (an unknown option, a value of
    the wrong kind, a folder given as a file) is one line and exit 2, like every other user
    error, not click's usage screen (`nearbit COMMAND --help` shows that)."""
    import signal
    import warnings

    # a stopped run cleans up after itself: SIGTERM unwinds like an exit, so the writers'
    # finally blocks remove their hidden temporaries and no half result is left
    signal.signal(signal.SIGTERM, lambda signum, frame: sys.exit(128 + signum))
    # NaN rows are reported in the status column, not as numpy's warnings on stderr
    warnings.filterwarnings("ignore", category=RuntimeWarning, module=r"numpy(\..*)?")
    np.seterr(all="ignore")
    no_args = getattr(click.exceptions, "NoArgsIsHelpError", ())  # click >= 8.2
    try:
        cli.main(args=argv, prog_name="nearbit", standalone_mode=False)
    except no_args as exc:  # bare `nearbit`: the help
        click.echo(exc.ctx.get_help() if exc.ctx is not None else exc.format_message())
        sys.exit(0)
    except click.UsageError as exc:
        sub = exc.ctx.command_path.split(" ", 1)[1:] if exc.ctx is not None else []
        where = f"{sub[0]}: " if sub else ""
        click.echo(f"nearbit: {where}{one_line(exc.format_message())}", err=True)
        sys.exit(EXIT_USAGE)
    except click.exceptions.Abort:
        click.echo("nearbit: aborted", err=True)
        sys.exit(1)
    except click.exceptions.Exit as exc:
        sys.exit(exc.exit_code)


if __name__ == "__main__":  # pragma: no cover
    main()

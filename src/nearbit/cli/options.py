"""Options shared by several commands and the parsing of their values: the accepted range of
every numeric option (:data:`RANGES`, :func:`check_range`, :func:`in_range` for --help), lists
of numbers (:func:`parse_pair`, :func:`parse_numbers`), the geomagnetic reference of a run
(:func:`reference_options`, :func:`reference_from_options`), the input's units and sensor
ranges (:func:`with_unit_options`) and the output-is-not-an-input check
(:func:`check_not_input`)."""
from __future__ import annotations

import click
import numpy as np

from .errors import UserError

#: the range every numeric option must lie in: (low, high, low is allowed, high is allowed);
#: checked where the value is parsed, with one line naming the option
RANGES = {
    "--field-ut": (20.0, 70.0, True, True),  # the Earth's field, µT (an nT value is 1000 times)
    "--dip-deg": (-90.0, 90.0, True, True),
    "--declination-deg": (-180.0, 180.0, True, True),
    "--gravity": (9.7, 9.9, True, True),  # m/s², anywhere a tool can be
    "--dip-sigma-deg": (0.0, 10.0, True, True),
    "--alt-m": (-20000.0, 20000.0, True, True),
    "--accel-range-g": (0.0, 1000.0, False, True),
    "--mag-range-ut": (0.0, 10000.0, False, True),
    "--gyro-range-dps": (0.0, 100000.0, False, True),
    "--accel-offset-m": (-0.5, 0.5, True, True),  # radial offset of the block, within a collar
    "--settle-s": (0.0, 1e9, True, True),
    "--window-s": (0.0, 1e6, False, True),
    "--min-stop-s": (0.0, 1e6, False, True),
    "--convergence-deg": (-10.0, 10.0, True, True),  # grid convergence within a UTM zone is < 4°
    "--lat": (-90.0, 90.0, True, True),
    "--lon": (-180.0, 360.0, True, True),
    "--central-meridian-deg": (-180.0, 360.0, True, True),
    "--section-azimuth-deg": (-360.0, 360.0, True, True),
    "--gravity-tol-mg": (0.0, 1000.0, False, True),  # QC limits: above these a test tests nothing
    "--field-tol-nt": (0.0, 100000.0, False, True),
    "--dip-tol-deg": (0.0, 90.0, False, True),
    "--md-step": (0.0, 100000.0, False, True),
    "--sigma": (0.0, 10.0, False, True),  # confidence of the reported uncertainty, in σ
    "--duration-s": (0.0, float("inf"), False, False),  # the first S s (longer: the whole run)
}


def in_range(name) -> str:
    """The accepted range of an option, for its --help."""
    lo, hi, lo_in, hi_in = RANGES[name]
    return f"{'[' if lo_in else '('}{lo:g}, {hi:g}{']' if hi_in else ')'}"


def reference_options(fn):
    """The reference-field options shared by process, qc and axial."""
    opts = [
        click.option("--field-ut", type=float, default=None, help=f"reference total field F, µT, {in_range('--field-ut')}"),
        click.option("--dip-deg", type=float, default=None, help=f"reference dip, degrees, down positive, {in_range('--dip-deg')}"),
        click.option("--declination-deg", type=float, default=None,
                     help="declination, degrees east positive (default 0, or the model's with --lat/--lon/--date), "
                          f"{in_range('--declination-deg')}"),
        click.option("--lat", type=float, default=None,
                     help=f"site latitude, degrees north (with --lon, --date), {in_range('--lat')}"),
        click.option("--lon", type=float, default=None, help=f"site longitude, degrees east, {in_range('--lon')}"),
        click.option("--date", "date_text", default=None, help="survey date YYYY-MM-DD"),
        click.option("--alt-m", type=float, default=0.0, show_default=True,
                     help=f"altitude above the ellipsoid, m (negative below), with --lat/--lon, {in_range('--alt-m')}"),
        click.option("--model", type=click.Choice(["igrf", "wmm"]), default="igrf", show_default=True,
                     help="geomagnetic model for --lat/--lon/--date"),
        click.option("--gravity", "gravity_ms2", type=float, default=9.80665, show_default=True,
                     help=f"reference gravity, m/s², {in_range('--gravity')}"),
    ]
    for opt in reversed(opts):
        fn = opt(fn)
    return fn


def check_range(name, value):
    """value if it is finite and within RANGES[name], else a one-line UserError."""

    lo, hi, lo_in, hi_in = RANGES[name]
    v = float(value)
    ok = np.isfinite(v) and (v >= lo if lo_in else v > lo) and (v <= hi if hi_in else v < hi)
    if not ok:
        left = "[" if lo_in else "("
        right = "]" if hi_in else ")"
        raise UserError(f"{name} {value:g}: must be a finite number in {left}{lo:g}, {hi:g}{right}")
    return v


def reference_from_options(field_ut, dip_deg, declination_deg, lat, lon, date_text, alt_m, model, gravity_ms2, required=True):
    """ReferenceField from explicit values or a site; raises UserError when neither is given."""
    from ..streams.stream import ReferenceField
    from ..survey.geomag import GeomagError, reference_from_location

    check_range("--gravity", gravity_ms2)
    check_range("--alt-m", alt_m)
    if declination_deg is not None:
        check_range("--declination-deg", declination_deg)
    site = [lat is not None, lon is not None, date_text is not None]
    explicit = [field_ut is not None, dip_deg is not None]
    if any(site):
        if not all(site):
            raise UserError("a site needs all of --lat, --lon and --date")
        if any(explicit):
            raise UserError("give either --field-ut/--dip-deg or --lat/--lon/--date, not both")
        check_range("--lat", lat)
        check_range("--lon", lon)
        try:
            ref = reference_from_location(lat, lon, date_text, alt_m, model, gravity_ms2)
        except GeomagError as exc:
            raise UserError(str(exc)) from None
        if declination_deg is not None:
            ref = ReferenceField(ref.total_ut, ref.dip_deg, declination_deg, gravity_ms2)
        return ref
    if all(explicit):
        if not (np.isfinite(field_ut) and 20.0 <= field_ut <= 70.0):
            raise UserError(f"--field-ut {field_ut:g}: an Earth field is 20-70 µT (is it in nT?)")
        check_range("--dip-deg", dip_deg)
        return ReferenceField(field_ut, dip_deg, 0.0 if declination_deg is None else declination_deg, gravity_ms2)
    if any(explicit):
        raise UserError("give both --field-ut and --dip-deg")
    if required:
        raise UserError("the reference field is needed: give --field-ut and --dip-deg, or --lat, --lon and --date")
    return None


def reference_with_dip_sigma(field_ut, dip_deg, declination_deg, lat, lon, date_text, alt_m, model, gravity_ms2,
                             dip_sigma_deg):
    """:func:`reference_from_options` with --dip-sigma-deg (how well the dip is known) applied."""
    import dataclasses

    reference = reference_from_options(field_ut, dip_deg, declination_deg, lat, lon, date_text, alt_m, model,
                                       gravity_ms2)
    if dip_sigma_deg is not None:
        reference = dataclasses.replace(reference, dip_sigma_deg=check_range("--dip-sigma-deg", dip_sigma_deg))
    return reference


def parse_pair(text, name):
    """Two finite numbers ``"X,Y"`` (each within RANGES[name] when it has one), else a UserError."""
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


def parse_numbers(text, name, counts):
    """A list of finite numbers ``"A,B,..."``, as many as one of ``counts``, else a UserError."""
    try:
        parts = [float(x) for x in str(text).split(",")]
    except ValueError:
        raise UserError(f"{name} takes {' or '.join(map(str, counts))} numbers separated by commas, got '{text}'") from None
    if len(parts) not in counts or not all(np.isfinite(parts)):
        raise UserError(f"{name} takes {' or '.join(map(str, counts))} numbers separated by commas, got '{text}'")
    return parts


#: the input's units and sensor full scales, shared by process, qc and axial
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
    """Add :data:`unit_options` to a command (their values go to :func:`nearbit.cli.inputs.load_stream`)."""
    for opt in reversed(unit_options):
        fn = opt(fn)
    return fn


def check_not_input(output, *inputs) -> None:
    """The output must not be (or replace the JSON beside) one of the inputs: writing it
    would destroy the data it is computed from."""
    from pathlib import Path

    out = Path(output).resolve()
    outs = {out, out.with_suffix(".json")}
    for x in inputs:
        if x is not None and Path(x).resolve() in outs:
            raise UserError(f"{output}: the output would overwrite the input {x}; choose another name")

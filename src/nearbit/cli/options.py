"""Options shared by several commands: the geomagnetic reference of a run."""
from __future__ import annotations

import click



def reference_options(fn):
    """The reference-field options shared by process, qc and axial."""
    opts = [
        click.option("--field-ut", type=float, default=None, help="reference total field F, µT"),
        click.option("--dip-deg", type=float, default=None, help="reference dip, degrees, down positive"),
        click.option("--declination-deg", type=float, default=None,
                     help="declination, degrees east positive (default 0, or the model's with --lat/--lon/--date)"),
        click.option("--lat", type=float, default=None, help="site latitude, degrees north (with --lon, --date)"),
        click.option("--lon", type=float, default=None, help="site longitude, degrees east"),
        click.option("--date", "date_text", default=None, help="survey date YYYY-MM-DD"),
        click.option("--alt-m", type=float, default=0.0, show_default=True,
                     help="altitude above the ellipsoid, m (negative below), with --lat/--lon"),
        click.option("--model", type=click.Choice(["igrf", "wmm"]), default="igrf", show_default=True,
                     help="geomagnetic model for --lat/--lon/--date"),
        click.option("--gravity", "gravity_ms2", type=float, default=9.80665, show_default=True,
                     help="reference gravity, m/s²"),
    ]
    for opt in reversed(opts):
        fn = opt(fn)
    return fn


def reference_from_options(field_ut, dip_deg, declination_deg, lat, lon, date_text, alt_m, model, gravity_ms2, required=True):
    """ReferenceField from explicit values or a site; raises UserError when neither is given."""
    from ..streams.stream import ReferenceField
    from ..survey.geomag import GeomagError, reference_from_location
    from .main import UserError  # noqa: F811 (import at call time: main imports us)

    site = [lat is not None, lon is not None, date_text is not None]
    explicit = [field_ut is not None, dip_deg is not None]
    if any(site):
        if not all(site):
            raise UserError("a site needs all of --lat, --lon and --date")
        if any(explicit):
            raise UserError("give either --field-ut/--dip-deg or --lat/--lon/--date, not both")
        try:
            ref = reference_from_location(lat, lon, date_text, alt_m, model, gravity_ms2)
        except GeomagError as exc:
            raise UserError(str(exc)) from None
        if declination_deg is not None:
            ref = ReferenceField(ref.total_ut, ref.dip_deg, declination_deg, gravity_ms2)
        return ref
    if all(explicit):
        if not (1.0 <= field_ut <= 100.0):
            raise UserError(f"--field-ut {field_ut:g}: an Earth field is 20-70 µT (is it in nT?)")
        if not (-90.0 <= dip_deg <= 90.0):
            raise UserError(f"--dip-deg {dip_deg:g}: dip must be within ±90°")
        return ReferenceField(field_ut, dip_deg, 0.0 if declination_deg is None else declination_deg, gravity_ms2)
    if any(explicit):
        raise UserError("give both --field-ut and --dip-deg")
    if required:
        raise UserError("the reference field is needed: give --field-ut and --dip-deg, or --lat, --lon and --date")
    return None



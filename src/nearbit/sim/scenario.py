"""Scenario files: what the simulator is asked to drill.

A scenario is a TOML file (documented in ``scenarios/README.md``). Every key has a default
here, so a scenario states only what differs. Units are in the key names (``_deg``, ``_s``,
``_g``, ``_ut``, ``_dps``, ``_m``, ``_m_per_h``).
"""
from __future__ import annotations

import math
import sys
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Optional

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib


class ScenarioError(ValueError):
    """A scenario file that cannot be used; str() is the one line shown to the user."""


@dataclass
class Segment:
    """One interval of the run.

    The attitude ramps smoothly (½(1 − cos πu)) from the previous segment's targets to
    ``inclination_deg``/``azimuth_deg`` over ``ramp_s`` and then holds; rpm, wobble and rate of
    penetration ramp over ``rpm_ramp_s``. ``static = true`` is a survey stop: rpm, vibration,
    shocks, wobble and rate of penetration are zero.
    """

    duration_s: float
    inclination_deg: Optional[float] = None  # None: keep the previous target
    azimuth_deg: Optional[float] = None
    ramp_s: Optional[float] = None  # None: the whole segment
    rpm: float = 0.0
    rpm_ramp_s: float = 3.0
    stick_slip: float = 0.0  # fractional rpm amplitude, 0..1
    vibration_g: tuple = (0.0, 0.0, 0.0)  # white Gaussian σ per axis, g
    vibration_band_hz: Optional[tuple] = None  # band-limited vibration (low, high)
    shock_rate_hz: float = 0.0  # lateral shocks per second (Poisson)
    shock_g: float = 0.0  # peak lateral shock, g
    shock_ms: float = 5.0  # half-sine shock duration
    wobble_deg: float = 0.0  # coning of the tool axis while rotating, amplitude
    rop_m_per_h: float = 0.0
    static: bool = False
    label: str = ""


@dataclass
class Anomaly:
    """An external field anomaly fixed in space: ``field_ned_ut`` (NED, µT) is added to the
    Earth field over a span of the hole, defined either along hole (``md_m`` the centre,
    ``length_m`` the whole span, ``edge_m`` the raised-cosine edges inside that span) or in
    time (``start_s``, ``duration_s``, ``edge_s``). Outside the span it is exactly zero;
    inside it the weight is ½(1 − cos πu) over each edge and 1 between them."""

    field_ned_ut: tuple
    md_m: Optional[float] = None
    length_m: Optional[float] = None
    edge_m: float = 0.0
    start_s: Optional[float] = None
    duration_s: Optional[float] = None
    edge_s: float = 0.0
    label: str = ""


@dataclass
class MagnetisationStep:
    """A change of the drill string's magnetisation: ``hard_iron_ut`` (tool frame, µT; z is
    an axial field) is added to the hard iron from ``time_s`` on, reached over ``ramp_s``
    with ½(1 − cos πu) (0: a step at the first sample at or after ``time_s``)."""

    time_s: float
    hard_iron_ut: tuple
    ramp_s: float = 0.0
    label: str = ""


@dataclass
class AccelErrors:
    noise_ms2: float = 0.0  # white noise σ per axis
    bias_ms2: tuple = (0.0, 0.0, 0.0)
    scale: tuple = (0.0, 0.0, 0.0)  # fractional scale-factor errors
    misalignment_rad: tuple = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)  # xy, xz, yx, yz, zx, zy
    offset_m: tuple = (0.0, 0.0)  # radial offset (rx, ry) of the accelerometers
    range_g: Optional[float] = None  # saturation, ±
    lsb_ms2: Optional[float] = None  # quantisation step


@dataclass
class MagErrors:
    noise_ut: float = 0.0
    hard_iron_ut: tuple = (0.0, 0.0, 0.0)  # offsets in the tool frame (rotate with the tool)
    axial_ut: float = 0.0  # drill-string magnetisation along z, added to hard_iron z
    delay_s: float = 0.0  # the readings lag the true field by this (the electronics' group delay)
    soft_iron: tuple = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
    range_ut: Optional[float] = None
    lsb_ut: Optional[float] = None


@dataclass
class GyroErrors:
    noise_dps: float = 0.0
    bias_dps: tuple = (0.0, 0.0, 0.0)
    scale: tuple = (0.0, 0.0, 0.0)
    earth_rate: bool = False
    range_dps: Optional[float] = None
    lsb_dps: Optional[float] = None


@dataclass
class Scenario:
    name: str
    sample_rate_hz: float
    segments: list
    total_ut: float = 50.0
    dip_deg: float = 60.0
    declination_deg: float = 0.0
    latitude_deg: float = 45.0  # for the Earth rate
    gravity: float = 9.80665
    seed: int = 0
    start_md_m: float = 0.0
    initial_inclination_deg: float = 0.0
    initial_azimuth_deg: float = 0.0
    initial_toolface_deg: float = 0.0
    align_mtf: Optional[tuple] = None  # (time_s, mtf_deg): shift the toolface phase to hit it
    wobble_hz: float = 1.7
    stick_slip_period_s: float = 4.0
    md_channel: str = "none"  # none | all | stops: which rows of sensors.csv carry md_m
    accel: AccelErrors = field(default_factory=AccelErrors)
    mag: MagErrors = field(default_factory=MagErrors)
    gyro: GyroErrors = field(default_factory=GyroErrors)
    anomalies: list = field(default_factory=list)  # [[anomaly]] tables (Anomaly)
    magnetisation_steps: list = field(default_factory=list)  # [[magnetisation_step]] tables
    description: str = ""

    @property
    def has_disturbances(self) -> bool:
        """True when the scenario has [[anomaly]] or [[magnetisation_step]] tables (then
        truth.csv carries the mag_anomaly_ut, mag_disturbance_ut, mag_disturbed columns)."""
        return bool(self.anomalies or self.magnetisation_steps)

    @property
    def duration_s(self) -> float:
        return float(sum(s.duration_s for s in self.segments))


def _build(cls, data: dict, where: str):
    names = {f.name for f in fields(cls)}
    unknown = set(data) - names
    if unknown:
        raise ScenarioError(f"{where}: unknown key{'s' if len(unknown) > 1 else ''} {', '.join(sorted(unknown))}")
    kwargs = {}
    for k, v in data.items():
        kwargs[k] = tuple(tuple(x) if isinstance(x, list) else x for x in v) if isinstance(v, list) else v
    try:
        obj = cls(**kwargs)
    except TypeError as exc:
        raise ScenarioError(f"{where}: {exc}") from None
    _check_kinds(obj, cls, set(data), where)
    return obj


def _check_kinds(obj, cls, given: set, where: str) -> None:
    """Each given key has the kind of its default: a finite number where the default is a
    number (a None default: a number or absent), a vector or matrix of as many finite numbers
    as the default has, true/false, text; then the physical range its name implies
    (RANGES)."""
    from dataclasses import MISSING

    for f in fields(cls):
        if f.name not in given:
            continue
        v = getattr(obj, f.name)
        kind = _FIELD_KIND.get((cls.__name__, f.name), f.default)
        if kind is MISSING or kind is None or isinstance(kind, list):
            continue  # tables of their own, checked where they are built
        if isinstance(kind, bool):
            if not isinstance(v, bool):
                raise ScenarioError(f"{where}: {f.name} = {v!r}: must be true or false")
        elif isinstance(kind, str):
            if not isinstance(v, str):
                raise ScenarioError(f"{where}: {f.name} = {v!r}: must be text")
        elif isinstance(kind, tuple):
            for x in _flat_numbers(v, kind, where, f.name):
                _check_range(x, where, f.name)
        else:
            x = _number(v, where, f.name)
            if isinstance(kind, int) and not x.is_integer():
                raise ScenarioError(f"{where}: {f.name} = {v!r}: must be a whole number")
            _check_range(x, where, f.name)


def _flat_numbers(v, default: tuple, where: str, key: str) -> list:
    """v as a flat list of finite numbers, shaped as ``default`` (a vector or a matrix)."""
    shape = (len(default),) if not default or not isinstance(default[0], tuple) else (len(default), len(default[0]))
    rows = v if isinstance(v, tuple) else None
    if rows is None or len(rows) != shape[0]:
        raise ScenarioError(f"{where}: {key} needs {' x '.join(str(n) for n in shape)} numbers")
    out = []
    for r in rows:
        if len(shape) == 2:
            if not isinstance(r, tuple) or len(r) != shape[1]:
                raise ScenarioError(f"{where}: {key} needs {shape[0]} x {shape[1]} numbers")
            out.extend(_number(x, where, key) for x in r)
        else:
            out.append(_number(r, where, key))
    return out


#: the kind of a field whose default is None or which has no default
_FIELD_KIND = {
    ("Segment", "duration_s"): 1.0, ("Segment", "inclination_deg"): 0.0, ("Segment", "azimuth_deg"): 0.0,
    ("Segment", "ramp_s"): 0.0, ("Segment", "vibration_band_hz"): (0.0, 0.0),
    ("Anomaly", "field_ned_ut"): (0.0,) * 3, ("Anomaly", "md_m"): 0.0, ("Anomaly", "length_m"): 0.0,
    ("Anomaly", "start_s"): 0.0, ("Anomaly", "duration_s"): 0.0,
    ("MagnetisationStep", "hard_iron_ut"): (0.0,) * 3, ("MagnetisationStep", "time_s"): 0.0,
    ("Scenario", "name"): "", ("Scenario", "sample_rate_hz"): 1.0, ("Scenario", "align_mtf"): (0.0, 0.0),
    ("AccelErrors", "range_g"): 1.0, ("AccelErrors", "lsb_ms2"): 1.0, ("MagErrors", "range_ut"): 1.0,
    ("MagErrors", "lsb_ut"): 1.0, ("GyroErrors", "range_dps"): 1.0, ("GyroErrors", "lsb_dps"): 1.0,
}
#: (low, high, low inclusive) of numeric keys by name; others need only be finite
RANGES = {
    "sample_rate_hz": (0.0, 100_000.0, False), "duration_s": (0.0, 10_000_000.0, False),
    "inclination_deg": (0.0, 180.0, True), "initial_inclination_deg": (0.0, 180.0, True),
    "dip_deg": (-90.0, 90.0, True), "latitude_deg": (-90.0, 90.0, True), "declination_deg": (-180.0, 180.0, True),
    "total_ut": (0.0, 1000.0, False), "gravity": (0.0, 100.0, False), "seed": (0.0, 2.0**63, True),
    "ramp_s": (0.0, math.inf, True), "rpm_ramp_s": (0.0, math.inf, True), "stick_slip": (0.0, 1.0, True),
    "vibration_g": (0.0, 1000.0, True), "vibration_band_hz": (0.0, math.inf, True),
    "shock_rate_hz": (0.0, math.inf, True), "shock_g": (0.0, 10_000.0, True), "shock_ms": (0.0, math.inf, False),
    "wobble_deg": (0.0, 90.0, True), "rop_m_per_h": (0.0, 10_000.0, True), "wobble_hz": (0.0, math.inf, False),
    "stick_slip_period_s": (0.0, math.inf, False),
    "noise_ms2": (0.0, math.inf, True), "noise_ut": (0.0, math.inf, True), "noise_dps": (0.0, math.inf, True),
    "range_g": (0.0, math.inf, False), "range_ut": (0.0, math.inf, False), "range_dps": (0.0, math.inf, False),
    "lsb_ms2": (0.0, math.inf, False), "lsb_ut": (0.0, math.inf, False), "lsb_dps": (0.0, math.inf, False),
    "delay_s": (0.0, 1.0, True),
    "edge_m": (0.0, math.inf, True), "edge_s": (0.0, math.inf, True), "length_m": (0.0, math.inf, False),
}


def _check_range(x: float, where: str, key: str) -> None:
    r = RANGES.get(key)
    if r is None:
        return
    lo, hi, lo_incl = r
    if not ((x >= lo if lo_incl else x > lo) and x <= hi):
        low = f"{'>=' if lo_incl else '>'} {lo:g}"
        raise ScenarioError(f"{where}: {key} = {x:g}: must be {low}" + ("" if math.isinf(hi) else f" and <= {hi:g}"))


def scenario_from_dict(data: dict, source: str = "<dict>") -> Scenario:
    data = dict(data)
    try:
        segs = data.pop("segment")
    except KeyError:
        raise ScenarioError(f"{source}: no [[segment]] tables") from None
    segments = [_build(Segment, s, f"{source}: segment {i + 1}") for i, s in enumerate(segs)]
    for i, s in enumerate(segments):
        if not (s.duration_s > 0):
            raise ScenarioError(f"{source}: segment {i + 1}: duration_s must be > 0")
        if len(s.vibration_g) != 3:
            raise ScenarioError(f"{source}: segment {i + 1}: vibration_g needs 3 values (x, y, z)")
        if not 0.0 <= s.stick_slip <= 1.0:
            raise ScenarioError(f"{source}: segment {i + 1}: stick_slip must be in [0, 1]")
    anomalies = [_anomaly(a, f"{source}: anomaly {i + 1}") for i, a in enumerate(_tables(data, "anomaly", source))]
    steps = [_magnetisation_step(m, f"{source}: magnetisation_step {i + 1}")
             for i, m in enumerate(_tables(data, "magnetisation_step", source))]
    sensors = data.pop("sensors", {})
    fld = data.pop("field", {})
    init = data.pop("initial", {})
    kwargs = {}
    for key in ("total_ut", "dip_deg", "declination_deg", "latitude_deg"):
        if key in fld:
            kwargs[key] = float(fld.pop(key))
    if fld:
        raise ScenarioError(f"{source}: [field]: unknown keys {', '.join(sorted(fld))}")
    for key in ("inclination_deg", "azimuth_deg", "toolface_deg"):
        if key in init:
            kwargs["initial_" + key] = float(init.pop(key))
    if "align_mtf" in init:
        kwargs["align_mtf"] = tuple(init.pop("align_mtf"))
    if init:
        raise ScenarioError(f"{source}: [initial]: unknown keys {', '.join(sorted(init))}")
    kwargs["accel"] = _build(AccelErrors, sensors.pop("accel", {}), f"{source}: [sensors.accel]")
    kwargs["mag"] = _build(MagErrors, sensors.pop("mag", {}), f"{source}: [sensors.mag]")
    kwargs["gyro"] = _build(GyroErrors, sensors.pop("gyro", {}), f"{source}: [sensors.gyro]")
    if sensors:
        raise ScenarioError(f"{source}: [sensors]: unknown tables {', '.join(sorted(sensors))}")
    if "name" not in data:
        data["name"] = Path(source).stem
    if "sample_rate_hz" not in data:
        raise ScenarioError(f"{source}: sample_rate_hz is required")
    for key, table in (("anomalies", "anomaly"), ("magnetisation_steps", "magnetisation_step")):
        if key in data:  # set from their own tables only
            raise ScenarioError(f"{source}: unknown key {key} (use [[{table}]] tables)")
    sc = _build(Scenario, {**data, "segments": segments, **kwargs}, source)
    sc.segments = segments
    sc.anomalies = anomalies
    sc.magnetisation_steps = steps
    if sc.md_channel not in ("none", "all", "stops"):
        raise ScenarioError(f"{source}: md_channel must be none, all or stops")
    if not sc.sample_rate_hz > 0:
        raise ScenarioError(f"{source}: sample_rate_hz must be > 0")
    return sc


def _tables(data: dict, key: str, source: str) -> list:
    """Pop an array of tables ([[key]]) from data."""
    v = data.pop(key, [])
    if not isinstance(v, list) or not all(isinstance(x, dict) for x in v):
        raise ScenarioError(f"{source}: {key} must be [[{key}]] tables")
    return v


def _number(v, where: str, key: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ScenarioError(f"{where}: {key} must be a finite number")
    return float(v)


def _vector3(v, where: str, key: str) -> tuple:
    if not isinstance(v, (list, tuple)) or len(v) != 3:
        raise ScenarioError(f"{where}: {key} needs 3 numbers")
    return tuple(_number(x, where, key) for x in v)


def _anomaly(data: dict, where: str) -> Anomaly:
    if "field_ned_ut" not in data:
        raise ScenarioError(f"{where}: field_ned_ut = [dN, dE, dD] is required")
    a = _build(Anomaly, data, where)
    a.field_ned_ut = _vector3(a.field_ned_ut, where, "field_ned_ut")
    by_md = [k for k in ("md_m", "length_m", "edge_m") if k in data]
    by_time = [k for k in ("start_s", "duration_s", "edge_s") if k in data]
    if by_md and by_time:
        raise ScenarioError(f"{where}: either md_m/length_m/edge_m or start_s/duration_s/edge_s, not both")
    if by_time:
        centre, span, edge = ("start_s", "duration_s", "edge_s")
    else:
        centre, span, edge = ("md_m", "length_m", "edge_m")
    if getattr(a, centre) is None or getattr(a, span) is None:
        raise ScenarioError(f"{where}: md_m and length_m (with optional edge_m), "
                            "or start_s and duration_s (with optional edge_s), are required")
    for key in (centre, span, edge):
        setattr(a, key, _number(getattr(a, key), where, key))
    if not getattr(a, span) > 0:
        raise ScenarioError(f"{where}: {span} must be > 0")
    if not 0.0 <= getattr(a, edge) <= 0.5 * getattr(a, span):
        raise ScenarioError(f"{where}: {edge} must be in [0, {span}/2]")
    return a


def _magnetisation_step(data: dict, where: str) -> MagnetisationStep:
    for key in ("time_s", "hard_iron_ut"):
        if key not in data:
            raise ScenarioError(f"{where}: {key} is required")
    m = _build(MagnetisationStep, data, where)
    m.hard_iron_ut = _vector3(m.hard_iron_ut, where, "hard_iron_ut")
    m.time_s = _number(m.time_s, where, "time_s")
    m.ramp_s = _number(m.ramp_s, where, "ramp_s")
    if not m.ramp_s >= 0:
        raise ScenarioError(f"{where}: ramp_s must be >= 0")
    return m


def load_scenario(path_or_name) -> Scenario:
    """Load a scenario file, or a shipped scenario by name (``lab``, ``interference``,
    ``field``, ``field-full``, ``disturbance``)."""
    p = Path(path_or_name)
    if not p.is_file():
        # a shipped name wins over a folder of that name (e.g. the output of an earlier
        # `nearbit simulate lab --out lab`)
        shipped = Path(__file__).resolve().parent.parent / "scenarios" / f"{path_or_name}.toml"
        if shipped.is_file():
            p = shipped
        elif p.exists():
            raise ScenarioError(f"{path_or_name}: is a directory, not a scenario file")
        else:
            raise ScenarioError(f"{path_or_name}: no such scenario file (shipped: {', '.join(shipped_scenarios())})")
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{p}: not valid TOML: {exc}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"{p}: cannot read: {exc}") from None
    return scenario_from_dict(data, str(p))


def shipped_scenarios() -> list:
    d = Path(__file__).resolve().parent.parent / "scenarios"
    return sorted(f.stem for f in d.glob("*.toml"))

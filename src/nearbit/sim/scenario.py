"""Scenario files: what the simulator is asked to drill.

A scenario is a TOML file (documented in ``scenarios/README.md``). Every key has a default
here, so a scenario states only what differs. Units are in the key names (``_deg``, ``_s``,
``_g``, ``_ut``, ``_dps``, ``_m``, ``_m_per_h``).
"""
from __future__ import annotations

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
    description: str = ""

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
        return cls(**kwargs)
    except TypeError as exc:
        raise ScenarioError(f"{where}: {exc}") from None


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
    sc = _build(Scenario, {**data, "segments": segments, **kwargs}, source)
    sc.segments = segments
    if sc.md_channel not in ("none", "all", "stops"):
        raise ScenarioError(f"{source}: md_channel must be none, all or stops")
    if not sc.sample_rate_hz > 0:
        raise ScenarioError(f"{source}: sample_rate_hz must be > 0")
    return sc


def load_scenario(path_or_name) -> Scenario:
    """Load a scenario file, or a shipped scenario by name (``lab``, ``interference``,
    ``field``, ``field-full``)."""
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

"""The settings classes (nearbit.settings): frozen, validated from their fields' metadata, and the
one source of ``nearbit settings`` (TOML with a comment per key) and docs/settings.md."""
from __future__ import annotations

import dataclasses
import math
import sys
from pathlib import Path

import numpy as np
import pytest

from nearbit.config import ConfigError
from nearbit.fusion.accel_assist import AccelAssistSettings
from nearbit.fusion.kf1 import AttitudeFilterSettings
from nearbit.fusion.kf2 import DepthFilterSettings
from nearbit.fusion.kf3 import TrajectoryFilterSettings
from nearbit.fusion.magnetic import MagneticCorrectionSettings
from nearbit.fusion.pipeline import PaperPipeline, PaperSettings, settings_page
from nearbit.fusion.rotation import RotationCompensationSettings
from nearbit.fusion.toolface import ToolfaceSettings
from nearbit.settings import Settings, SettingError, setting
from nearbit.streams.stream import ReferenceField

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

DOCS = Path(__file__).resolve().parents[1] / "docs" / "settings.md"
STAGES = (MagneticCorrectionSettings, RotationCompensationSettings, AccelAssistSettings, AttitudeFilterSettings,
          DepthFilterSettings, TrajectoryFilterSettings, ToolfaceSettings)
CLASSES = STAGES + (PaperSettings,)


# ------------------------------------------------------------------ the rules before the metadata
_OLD_POSITIVE = ("revs_per_fit", "gate_sigma", "station_spacing_m", "max_rop_m_per_h", "smoothing_fits", "gain",
                 "jerk_sigma")


def _old_rule(name, value):
    """The name-pattern rules pipeline.py had (its _range_problem, and the gain check M2 made):
    why a number is refused, or None."""
    values = value if isinstance(value, tuple) else (value,)
    if name == "mag_delay_s":  # newer than the pattern rules: a delay of either sign, at most 0.5 s
        x = float(value)
        return None if np.isfinite(x) and -0.5 <= x <= 0.5 else "must be in [-0.5, 0.5]"
    if name == "offset_m":
        return None if all(np.isfinite(float(x)) for x in values) else "must be finite"
    for x in values:
        x = float(x)
        if not np.isfinite(x) or x < 0:
            return "must be a finite number >= 0"
        if (name.endswith("_s") and name != "align_wait_s" or name in _OLD_POSITIVE) and x <= 0:
            return "must be > 0"
    if name == "window_max" and not 16 <= float(value) <= 1_000_000:
        return "must be 16 to 1,000,000 samples"
    if name in ("window_max", "smoothing_fits") and not float(value).is_integer():
        return "must be a whole number"
    if name == "smoothing_fits" and float(value) > 1000:
        return "must be at most 1000"
    if name == "gain" and not 0.0 < float(value) <= 1.0:
        return "accelerometer assist gain must be in (0, 1]"
    if name == "gyro_step_weight" and float(value) > 1.0:  # newer than the pattern rules: [0, 1]
        return "must be at most 1"
    return None


PROBES = (-1.0, -1e-9, 0.0, 1e-9, 0.5, 1.0, 1.5, 2.5, 15.0, 16.0, 1000.0, 1000.5, 1001.0, 1e6, 1e6 + 1.0, 1e12,
          math.nan, math.inf, -math.inf)


def _numeric_fields(cls):
    return [f for f in dataclasses.fields(cls) if f.name not in cls.tables()
            and not isinstance(f.default, (bool, str))]


@pytest.mark.parametrize("cls", CLASSES, ids=lambda c: c.__name__)
def test_every_number_keeps_the_rule_it_had(cls):
    # every numeric field takes exactly the values the name-pattern rules took
    for f in _numeric_fields(cls):
        for x in PROBES:
            value = (x, 0.0) if isinstance(f.default, tuple) else x
            old = _old_rule(f.name, value)
            try:
                cls(**{f.name: value})
                new = None
            except SettingError as exc:
                new = exc.problem
            assert (old is None) == (new is None), (cls.__name__, f.name, value, old, new)


def test_the_rules_messages():
    cases = [
        (AttitudeFilterSettings, "gate_sigma", 0.0, "must be > 0"),
        (AttitudeFilterSettings, "mag_noise_ut", -1.0, "must be a finite number >= 0"),
        (AttitudeFilterSettings, "mag_noise_ut", math.nan, "must be a finite number >= 0"),
        (AttitudeFilterSettings, "align_s", 0.0, "must be > 0"),
        (MagneticCorrectionSettings, "window_max", 4, "must be 16 to 1,000,000 samples"),
        (MagneticCorrectionSettings, "window_max", 10**12, "must be 16 to 1,000,000 samples"),
        (MagneticCorrectionSettings, "window_max", 8192.5, "must be a whole number"),
        (MagneticCorrectionSettings, "smoothing_fits", 2.5, "must be a whole number"),
        (MagneticCorrectionSettings, "smoothing_fits", 1001, "must be at most 1000"),
        (MagneticCorrectionSettings, "method", "bogus", "must be lsq, minmax or off"),
        (MagneticCorrectionSettings, "radius", "huge", "must be field or mean"),
        (AccelAssistSettings, "form", "magic", "must be gyro, rotation, paper or off"),
        (AccelAssistSettings, "gain", 1.5, "must be at most 1"),
        (RotationCompensationSettings, "offset_m", (math.inf, 0.0), "must be finite"),
        (RotationCompensationSettings, "offset_m", (0.1,), "is not 2 numbers"),
        (DepthFilterSettings, "accel_sigma_ms2", "x", "is not a number (or unset)"),
        (AttitudeFilterSettings, "gyro_noise_dps", True, "is not a number"),
        (AttitudeFilterSettings, "mag_sharpens_inclination", 1, "is not true or false"),
        (PaperSettings, "kf1", DepthFilterSettings(), "is not a AttitudeFilterSettings"),
    ]
    for cls, name, value, problem in cases:
        with pytest.raises(SettingError) as info:
            cls(**{name: value})
        exc = info.value
        assert exc.problem == problem and exc.name == name, (name, value, str(exc))
        # one line naming the field, the value and the rule
        assert str(exc) == f"{cls.__name__}.{name}: {value!r} {problem}" and "\n" not in str(exc)
        assert isinstance(exc, ValueError)


def test_values_at_the_edges_are_taken():
    AttitudeFilterSettings(align_wait_s=0.0, axial_mag_bias_ut=0.0, mag_gate_sigma=0.0)
    MagneticCorrectionSettings(window_max=16, smoothing_fits=1000)
    MagneticCorrectionSettings(window_max=1_000_000, smoothing_fits=1)
    AccelAssistSettings(gain=1.0)
    RotationCompensationSettings(offset_m=(-0.02, 1e9))  # finite, any sign (the settings file refuses it)
    DepthFilterSettings(accel_sigma_ms2=None)
    DepthFilterSettings(accel_sigma_ms2=0.0)


def test_numbers_are_normalised():
    m = MagneticCorrectionSettings(window_max=4096.0, revs_per_fit=2, smoothing_fits=np.int64(4))
    assert type(m.window_max) is int and m.window_max == 4096
    assert type(m.revs_per_fit) is float and type(m.smoothing_fits) is int
    r = RotationCompensationSettings(offset_m=[0.01, np.float32(-0.5)])
    assert r.offset_m == (0.01, -0.5) and type(r.offset_m) is tuple
    assert AttitudeFilterSettings(mag_sharpens_inclination=np.bool_(False)).mag_sharpens_inclination is False
    assert MagneticCorrectionSettings(window_max=4096.0) == MagneticCorrectionSettings(window_max=4096)


@pytest.mark.parametrize("cls", CLASSES, ids=lambda c: c.__name__)
def test_frozen_and_replace(cls):
    s = cls()
    name = dataclasses.fields(cls)[0].name
    with pytest.raises(dataclasses.FrozenInstanceError):
        setattr(s, name, getattr(s, name))
    assert s.replace() == s and s.replace() is not s
    assert hash(s) == hash(cls())  # frozen: hashable, equal objects hash alike


def test_replace_validates_and_leaves_the_original():
    s = PaperSettings()
    t = s.replace(kf1=s.kf1.replace(align_s=3.0), use_kf3=False)
    assert t.kf1.align_s == 3.0 and not t.use_kf3
    assert s == PaperSettings() and s.kf1.align_s == 2.0
    with pytest.raises(SettingError, match=r"AttitudeFilterSettings\.align_s: -3\.0 must be a finite number >= 0"):
        s.kf1.replace(align_s=-3.0)
    with pytest.raises(TypeError):
        s.replace(no_such_key=1.0)


@pytest.mark.parametrize("cls", CLASSES, ids=lambda c: c.__name__)
def test_every_field_is_described(cls):
    described = cls.describe()
    assert [d.name for d in described] == [f.name for f in dataclasses.fields(cls)]
    for d in described:
        assert d.meaning and d.rule, (cls.__name__, d.name)
        assert "\n" not in d.meaning and "  " not in d.meaning
    assert [d.default for d in described] == [getattr(cls(), f.name) for f in dataclasses.fields(cls)]


def test_describe_gives_units_and_rules():
    d = {x.name: x for x in MagneticCorrectionSettings.describe()}
    assert d["window_max"].unit == "samples" and d["window_max"].rule == "whole number, 16 to 1,000,000"
    assert d["method"].rule == "lsq, minmax or off" and d["method"].default == "lsq"
    assert {x.name: x for x in AttitudeFilterSettings.describe()}["align_wait_s"].rule == ">= 0"
    assert {x.name: x for x in AttitudeFilterSettings.describe()}["align_s"].rule == "> 0"
    assert {x.name: x for x in RotationCompensationSettings.describe()}["offset_m"].rule == "2 numbers, each finite"
    assert {x.name: x for x in DepthFilterSettings.describe()}["accel_sigma_ms2"].rule == ">= 0, or unset"
    assert {x.name: x for x in AccelAssistSettings.describe()}["gain"].rule == "> 0 and <= 1"
    assert PaperSettings.tables() == ["magnetic", "rotation", "accel_assist", "kf1", "kf2", "kf3", "toolface"]


def test_a_settings_class_must_be_frozen():
    @dataclasses.dataclass
    class Loose(Settings):
        x: float = setting(1.0, meaning="a number")

    with pytest.raises(TypeError, match="frozen"):
        Loose()


def test_nearbit_is_the_paper_with_four_changes():
    p, n = PaperSettings(), PaperSettings.nearbit()
    assert n == p.replace(magnetic=p.magnetic.replace(radius="mean"), accel_assist=p.accel_assist.replace(form="gyro"),
                          kf1=p.kf1.replace(axial_mag_bias_ut=2.0), use_kf3=False)
    assert PaperSettings() == p  # nothing shared was changed


def test_the_pipeline_builds_its_own_settings():
    s = PaperSettings.nearbit()
    ref = ReferenceField(total_ut=50.0, dip_deg=60.0, declination_deg=0.0)
    pipe = PaperPipeline(ref, (0.01, -0.02), s)
    assert s == PaperSettings.nearbit()  # the caller's object is untouched (it cannot change)
    assert pipe._given == s.replace(rotation=s.rotation.replace(offset_m=(0.01, -0.02)))
    assert pipe.s.kf1.mag_dip_sigma_deg == pytest.approx(math.hypot(0.15, 0.1))
    assert pipe.s.replace(kf1=s.kf1) == pipe._given
    ref2 = dataclasses.replace(ref, dip_sigma_deg=0.3)
    assert PaperPipeline(ref2, settings=s).s.kf1.mag_dip_sigma_deg == pytest.approx(math.hypot(0.3, 0.1))


# ------------------------------------------------------------------ from_dict's messages
@pytest.mark.parametrize("table, message", [
    ({"kf1": {"gyro_noise_dps": "high"}},
     "[paper].kf1.gyro_noise_dps: 'high' is not a valid value (the default is 0.05)"),
    ({"kf1": {"mag_noise_ut": [1, 2]}}, "[paper].kf1.mag_noise_ut: (1, 2) is not a valid value (the default is 0.3)"),
    ({"use_kf3": "yes"}, "[paper].use_kf3: 'yes' is not true or false"),
    ({"rest_rpm": True}, "[paper].rest_rpm: True is not a number"),
    ({"rest_rpm": -5}, "[paper].rest_rpm: -5 must be a finite number >= 0"),
    ({"kf1": {"gate_sigma": 0}}, "[paper].kf1.gate_sigma: 0 must be > 0"),
    ({"magnetic": {"window_max": 4}}, "[paper].magnetic.window_max: 4 must be 16 to 1,000,000 samples"),
    ({"magnetic": {"smoothing_fits": 2.5}}, "[paper].magnetic.smoothing_fits: 2.5 must be a whole number"),
    ({"magnetic": {"method": "bogus"}}, "[paper].magnetic.method: 'bogus' must be lsq, minmax or off"),
    ({"accel_assist": {"gain": 0.0}}, "[paper].accel_assist.gain: 0.0 must be > 0"),
    ({"kf2": {"accel_sigma_ms2": "auto"}}, "[paper].kf2.accel_sigma_ms2: 'auto' is not a valid value "
                                           "(the default is None)"),
    ({"foo": 1}, "[paper]: unknown setting 'foo'"),
    ({"kf9": {"x": 1}}, "[paper]: unknown setting 'kf9'"),
])
def test_from_dict_names_the_key(table, message):
    with pytest.raises(ConfigError) as info:
        PaperSettings.from_dict(table)
    assert str(info.value) == message


def test_from_dict_takes_whole_floats_and_keeps_the_base():
    s = PaperSettings.from_dict({"magnetic": {"window_max": 4096.0}, "kf2": {"accel_sigma_ms2": 0.2}},
                                "[nearbit]", PaperSettings.nearbit())
    assert s.magnetic.window_max == 4096 and type(s.magnetic.window_max) is int
    assert s.magnetic.radius == "mean" and s.kf2.accel_sigma_ms2 == 0.2


# ------------------------------------------------------------------ the TOML and the docs page
@pytest.mark.parametrize("method", ["paper", "nearbit"])
def test_the_printed_toml_reads_back(cli, clean_stream, tmp_path, method):
    p = cli("settings", "--method", method)
    assert p.returncode == 0, p.stderr
    text = p.stdout
    base = PaperSettings() if method == "paper" else PaperSettings.nearbit()
    assert text == base.to_toml(method)
    data = tomllib.loads(text)
    assert list(data) == [method]
    where = f"[{method}]"
    assert PaperSettings.from_dict(data[method], where, PaperSettings() if method == "paper" else None) == base
    # ... and from the defaults of the other method it gives this method's settings
    other = PaperSettings.nearbit() if method == "paper" else PaperSettings()
    assert PaperSettings.from_dict(data[method], where, other) == base
    # through the command line: the printed file is a --config that changes nothing
    cfg = tmp_path / "settings.toml"
    cfg.write_bytes(text.encode("utf-8"))
    ref = ("--field-ut", "48.3", "--dip-deg", "63.5", "--method", method)
    a = cli("process", clean_stream[0], "-o", tmp_path / "a.csv", *ref, "--config", cfg)
    b = cli("process", clean_stream[0], "-o", tmp_path / "b.csv", *ref)
    assert a.returncode == 0 and b.returncode == 0, (a.stderr, b.stderr)
    assert (tmp_path / "a.csv").read_bytes() == (tmp_path / "b.csv").read_bytes()


@pytest.mark.parametrize("method", ["paper", "nearbit"])
def test_every_printed_key_has_its_unit_rule_and_meaning(method):
    base = PaperSettings() if method == "paper" else PaperSettings.nearbit()
    lines = base.to_toml(method).splitlines()
    keys = [i for i, ln in enumerate(lines) if ln and not ln.startswith(("#", "["))]
    assert len(keys) == sum(len(type(getattr(base, t)).describe()) for t in base.tables()) \
        + len(PaperSettings.describe()) - len(base.tables()) - 2  # offset_m (not read), accel_sigma_ms2 (unset)
    # a key's description is its own table's (the same name may be in two tables)
    info = {(t, d.name): d for t in base.tables() for d in type(getattr(base, t)).describe()}
    info.update({(method, d.name): d for d in PaperSettings.describe()})
    tables = {}
    table = None
    for i, ln in enumerate(lines):
        if ln.startswith("["):
            table = ln.strip("[]").split(".")[-1]
        tables[i] = table
    for i in keys:
        name = lines[i].split(" = ")[0]
        j = i - 1
        while lines[j].startswith("#   "):
            j -= 1
        d = info[(tables[i], name)]
        assert lines[j].startswith(f"# [{d.unit}; {d.rule}] " if d.unit else f"# [{d.rule}] "), (name, lines[j])
        comment = " ".join(ln[2:].strip() for ln in lines[j:i])
        assert comment.endswith(d.meaning), name


def test_the_docs_page_is_the_rendering():
    assert DOCS.read_text(encoding="utf-8") == settings_page(), (
        "docs/settings.md is stale: python -c \"from nearbit.fusion.pipeline import settings_page; "
        "print(settings_page(), end='')\" > docs/settings.md")


def test_the_docs_page_lists_every_key():
    page = settings_page()
    for d in PaperSettings.describe():
        if d.name in PaperSettings.tables():
            for e in type(d.default).describe():
                assert f"| `{d.name}.{e.name}` |" in page
        else:
            assert f"| `{d.name}` |" in page

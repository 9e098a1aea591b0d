"""The seed's data-fusion method as a chain of streaming stages (``--method paper``).

    fluxgates ──M8 interference correction──┐
    accelerometers ──M3 rotation compensation──M2 fluxgate assist──┤
    gyros ───────────────────────────────────────────────────────KF1 (attitude EKF)
                                                   KF1 inclination ─ KF2 (depth)
                                    KF1 angles + KF2 depth ─ KF3 (trajectory UKF)
                           KF3 (I, A) + KF1 MTF ─ M7 dynamic GTF = MTF + Δ(I, A, θ)

Each stage is a small object with explicit state, ``update`` per sample and ``batch`` over
arrays; every stage is causal and feeds only forward, so running the stages' batches one after
the other equals running the whole chain sample by sample (tested), and the chain runs in
real time. Settings come from :class:`PaperSettings` (TOML table ``[paper]`` with sub-tables
``magnetic``, ``rotation``, ``accel_assist``, ``kf1``, ``kf2``, ``kf3``, ``toolface``).

The stage interface (every stage class: M8 ``MagneticInterferenceCorrector``, M3
``RotationCompensator``, M2 ``FluxgateAssistedAccel``, KF1 ``AttitudeEKF``, KF2 ``DepthFilter``,
KF3 ``TrajectoryUKF`` with :class:`StationDriver`, M7 ``DynamicToolface``, ``DirectSurvey``, and
:class:`PaperPipeline` itself; tests/test_stage_interface.py holds them to it):

* ``update(...)`` takes one sample, ``batch(...)`` arrays of them; the two give the same
  numbers, and both return new arrays (no buffer of the stage's own: the caller may keep or
  change what it gets).
* ``state()`` returns a snapshot (:class:`nearbit.fusion.stage.StageState`: the class name and
  copies of the fields the class lists in ``STATE_FIELDS``; it pickles) and ``restore(snapshot)``
  sets it back, into the same stage or a fresh one of the same settings, which then continues
  bit for bit. Settings, and constants and work arrays derived from them, are not state.
* Each stage keeps its own clock, ``t_last``: the time of the last sample, from which a later
  ``batch`` takes its first step. ``batch`` sets it; a stage whose ``update`` is given a step
  ``dt`` rather than a time (M3, M2, KF2) records it when called with the keyword ``t=``, as
  this pipeline's per-sample path does (without ``t`` the clock is left alone: the positional
  calls the compiled types of nearbit._core mimic). M8 and KF1 take the time itself.
  KF1's vibration estimate is the read-only ``vibration``; :func:`usable_readings` is the
  screen of flagged rows both paths apply before the stages.

The compiled chain: when ``nearbit._core._chain`` was built and NEARBIT_PURE_PYTHON is not set
(the switch KF1 uses), ``PaperPipeline.batch`` and ``update`` run on one C ``Chain`` object
(nb_chain.h: every stage's core in one struct), so they mix and chunks equal one batch; the
Python stages below stay the reference and run otherwise (tests/test_core_chain.py holds the
two together). The chain also runs nearbit.api's screen (NaN rows flagged, gross errors set to
NaN and flagged 'outlier') inside each step, as a firmware must; on a stream the api has
already screened this changes nothing (a row flagged 'outlier' is taken as screened). The
chain follows the batch path's time steps (dt = t - t_prev, 0 on the first row): for repeated
or backward times the Python per-sample ``update`` (which takes 1e-3 s or 0 there) differs from
the Python ``batch``, and the chain gives the batch's rows for both. The Python stage objects
(``magnetic``, ``kf1``, ...) are kept for the offline smoother and for direct use; on the chain
they are not advanced by ``batch``/``update``. A pipeline decides at its first call which path
it runs and keeps it; it runs the Python path if a reference function of this module was
replaced (instrumented, e.g. by a test recording its inputs).
"""
from __future__ import annotations

import os
import textwrap
from dataclasses import dataclass, fields

import numpy as np

from .._core import HAVE_CHAIN, _chain, chain_status_strings
from ..config import ConfigError
from ..conventions.formulas import wrap_deg
from ..conventions.rotations import angles_from_quat, dcm_from_quat
from ..settings import SettingError, Settings, setting, table
from ..streams.results import SurveyResult, join_status
from ..streams.stream import FLAG_GAP, FLAG_NAN, FLAG_SATURATED, ReferenceField, SensorStream, flag_reasons
from .accel_assist import AccelAssistSettings, FluxgateAssistedAccel
from .kf1 import DEG, AttitudeEKF, AttitudeFilterSettings, angle_sigmas
from .kf2 import DepthFilter, DepthFilterSettings
from .kf3 import TrajectoryFilterSettings, TrajectoryUKF, angles_of, axis, extrapolate_arc
from .magnetic import MagneticCorrectionSettings, MagneticInterferenceCorrector
from .rotation import RotationCompensationSettings, RotationCompensator
from .stage import StageState, restore_fields, snapshot
from .toolface import ToolfaceSettings, dynamic_toolface

TWO_PI = 2.0 * np.pi


@dataclass(frozen=True)
class PaperSettings(Settings):
    """All settings of the paper pipeline; defaults work on the shipped scenarios. Frozen:
    ``replace`` (or ``from_dict``) gives a changed copy, validated."""

    magnetic: MagneticCorrectionSettings = table(MagneticCorrectionSettings,
                                                 meaning="M8, the fluxgates' x/y interference correction")
    rotation: RotationCompensationSettings = table(RotationCompensationSettings,
                                                   meaning="M3, the accelerometers' rotation compensation")
    accel_assist: AccelAssistSettings = table(AccelAssistSettings,
                                              meaning="M2, the fluxgate-assisted radial accelerometers")
    kf1: AttitudeFilterSettings = table(AttitudeFilterSettings, meaning="KF1, the attitude EKF")
    kf2: DepthFilterSettings = table(DepthFilterSettings, meaning="KF2, the along-hole motion and depth")
    kf3: TrajectoryFilterSettings = table(TrajectoryFilterSettings,
                                          meaning="KF3, the trajectory UKF on stations")
    toolface: ToolfaceSettings = table(ToolfaceSettings, meaning="M7, the dynamic gravity toolface")
    rest_rpm: float = setting(
        3.0, unit="rpm", meaning="slower than this, with vibration below rest_vibration_g, the tool is at rest "
        "(KF2 holds the depth)")
    rest_vibration_g: float = setting(
        0.05, unit="g", meaning="vibration (1σ per axis, KF1's estimate) below this, turning slower than "
        "rest_rpm, is rest")
    reopen_correction_ut: float = setting(
        1.0, unit="µT", meaning="a change of the interference correction worth this much field reopens KF1's "
        "attitude covariance")
    use_kf3: bool = setting(
        True, meaning="report KF3's inclination and azimuth (the paper's chain); false reports KF1's")
    accel_bias_ms2: float = setting(
        0.003, unit="m/s²", meaning="1σ of the accelerometer bias no stage estimates: the reported σ of "
        "inclination and, through the tilt, of azimuth and toolface include it (b/g of tilt, not averaged away); "
        "0.003 m/s² (0.3 mg) is a calibrated MWD accelerometer's")
    mag_misalignment_deg: float = setting(
        0.1, unit="°", meaning="1σ of the misalignment between the fluxgate and accelerometer triads that "
        "calibration leaves. A tool-fixed misalignment about the axis biases the dip the tool sees, and no "
        "rotation averages it: the fluxgates can pin inclination no better, so it adds to the reference dip's σ "
        "in KF1's dip state. Without it, against an exactly known dip (the simulator's), 0.1-0.2° of soft-iron "
        "cross-axis error held inclination 2-4σ off on 240 s holds at 0.3 g; with it the lab's inclination "
        "errors do not change (0.148 → 0.143° mean). It also turns the heading, by r_v − r_n·tan(dip) (the "
        "components about the vertical and magnetic north), so the reported σ of azimuth and MTF include "
        "(this/cos dip)² about the vertical (kf1._heading_floor): without it, with 0.1° drawn per axis, the "
        "field scenario's azimuth was within its 1σ on 32 % of the rows")

    def to_toml(self, table: str = "paper") -> str:
        """The settings as a TOML file that ``--config`` reads back: each key with its meaning,
        unit and allowed values in a comment (from the fields' metadata)."""
        method = "paper" if table == "paper" else "nearbit"
        lines = [f"# --method {method}: its default settings (nearbit settings --method {method}); pass an "
                 "edited copy", "# with --config FILE (keys left out keep their defaults). Each key's comment: "
                 "[unit; allowed values]", "# and its meaning; docs/settings.md lists them all.", "",
                 f"[{table}]"]
        lines += _toml_keys(self, skip=set(self.tables()))
        for name in self.tables():
            sub = getattr(self, name)
            lines += ["", f"[{table}.{name}]", f"# {_meaning(type(self), name)} ({type(sub).__name__})"]
            if name == "rotation":
                lines.append("# (offset_m is taken from --accel-offset-m)")
            lines += _toml_keys(sub, skip={"offset_m"} if name == "rotation" else set())
        return "\n".join(lines) + "\n"

    @classmethod
    def nearbit(cls) -> "PaperSettings":
        """The project's best settings of the same chain (``--method nearbit``), each change
        measured on the shipped scenarios (README): M8 rescales to the fitted circle's own
        radius, not √(F² − Bz²), which any axial interference corrupts; M2 carries its average by
        the gyros' rotation (the fluxgate phase alone lags every turn of the axis); KF1 estimates the axial
        fluxgate bias (observable from the known field and gravity); the angles are KF1's, not
        KF3's: the constant-curvature prior lags every change of attitude (a steering change,
        the lab's moves) and adds nothing while the attitude holds, where KF1 already averages
        all it has (field: inclination error 0.14° from KF1, 0.19° through KF3)."""
        d = cls()
        return d.replace(magnetic=d.magnetic.replace(radius="mean"), accel_assist=d.accel_assist.replace(form="gyro"),
                         kf1=d.kf1.replace(axial_mag_bias_ut=2.0), use_kf3=False)

    @classmethod
    def from_dict(cls, data: dict | None, where: str = "[paper]", base: "PaperSettings | None" = None) -> "PaperSettings":
        """``base`` (default: the paper's defaults) with the keys of one TOML table (``[paper]``
        or ``[nearbit]``, sub-tables as dicts) applied; ConfigError names the first bad key."""
        out = base or cls()
        if not data:
            return out
        tables = set(cls.tables())
        for key, value in data.items():
            if key not in tables:
                if key not in {f.name for f in fields(out)}:
                    raise ConfigError(f"{where}: unknown setting '{key}'")
                out = _changed(out, key, value, f"{where}.{key}",
                               "is not true or false" if isinstance(getattr(out, key), bool) else "is not a number")
                continue
            if not isinstance(value, dict):
                raise ConfigError(f"{where}: unknown setting '{key}'")
            sub = getattr(out, key)
            names = {f.name for f in fields(sub)}
            for k, v in value.items():
                if key == "rotation" and k == "offset_m":
                    # one place for it: a value here would be overwritten without a word
                    raise ConfigError(f"{where}.rotation.offset_m: the accelerometers' offset is given with "
                                      "--accel-offset-m (or accel_offset_m in the API), not in the settings")
                if k not in names:
                    raise ConfigError(f"{where}.{key}: unknown setting '{k}' (known: {', '.join(sorted(names))})")
                v = tuple(v) if isinstance(v, list) else v
                sub = _changed(sub, k, v, f"{where}.{key}.{k}",
                               f"is not a valid value (the default is {getattr(sub, k)!r})")
            out = out.replace(**{key: sub})
        return out


def _changed(settings: Settings, key, value, where, wrong_kind):
    """settings with key = value, or ConfigError "where: value problem" (wrong_kind: the
    problem when the value is not of the key's kind)."""
    try:
        return settings.replace(**{key: value})
    except SettingError as exc:
        raise ConfigError(f"{where}: {value!r} {wrong_kind if exc.wrong_kind else exc.problem}") from None


def _meaning(cls, name):
    return next(d.meaning for d in cls.describe() if d.name == name)


def _toml_value(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return f'"{v}"'
    if isinstance(v, (tuple, list)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return repr(float(v)) if isinstance(v, float) else repr(v)


def _toml_keys(settings: Settings, skip=()):
    """One settings object's keys as TOML lines, each after a comment from its metadata."""
    lines = []
    for d in type(settings).describe():
        if d.name in skip:
            continue
        head = f"[{d.unit}; {d.rule}]" if d.unit else f"[{d.rule}]"
        lines += textwrap.wrap(f"{head} {d.meaning}", 98, initial_indent="# ", subsequent_indent="#   ",
                               break_on_hyphens=False)
        v = getattr(settings, d.name)
        lines.append(f"{d.name} = {_toml_value(v)}" if v is not None else f"# {d.name} = (unset)")
    return lines


def settings_page() -> str:
    """docs/settings.md: every setting of --method paper and nearbit, from the fields' metadata
    (tests/test_settings.py holds the committed page to this)."""
    paper, nb = PaperSettings(), PaperSettings.nearbit()

    def cell(text):
        return str(text).replace("|", "\\|")

    def value(v):
        return "unset" if v is None else f"`{_toml_value(v)}`"

    def rows(cls, a, b, prefix):
        out = ["| key | paper | nearbit | unit | allowed | meaning |", "|---|---|---|---|---|---|"]
        for d in cls.describe():
            if d.name in cls.tables():
                continue
            va, vb = value(getattr(a, d.name)), value(getattr(b, d.name))
            out.append(f"| `{prefix}{d.name}` | {va} | {vb if vb != va else '='} | {cell(d.unit)} | {cell(d.rule)} "
                       f"| {cell(d.meaning)} |")
        return out

    lines = ["# Settings of `--method paper` and `--method nearbit`", "",
             "<!-- generated from the settings' metadata (nearbit.fusion.pipeline.settings_page); do not edit:",
             "     python -c \"from nearbit.fusion.pipeline import settings_page; print(settings_page(), end='')\" "
             "> docs/settings.md -->", "",
             "Both methods run the same chain with the same keys; `nearbit settings --method paper|nearbit` prints "
             "a method's", "defaults as a TOML file (each key with this page's unit, range and meaning as a comment) "
             "that `--config FILE`", "reads back, in a table `[paper]` or `[nearbit]` with the sub-tables below. "
             "A value outside its range, or of", "the wrong kind, is refused with one line naming the key. The "
             "column *nearbit* shows `=` where it is the paper's.", "",
             "`rotation.offset_m` is not read from the file: the accelerometers' offset is `--accel-offset-m` "
             "(`accel_offset_m`", "in the API).", "",
             "## Top level", ""]
    lines += rows(PaperSettings, paper, nb, "")
    for name in PaperSettings.tables():
        cls = type(getattr(paper, name))
        lines += ["", f"## `{name}`: {_meaning(PaperSettings, name)}", "",
                  f"`{cls.__module__}.{cls.__name__}`", ""]
        lines += rows(cls, getattr(paper, name), getattr(nb, name), f"{name}.")
    return "\n".join(lines) + "\n"


class StationDriver:
    """Feeds KF3 with stations from KF1's per-sample angles and carries KF3's estimate back
    to every sample (extrapolated along the arc from the last station). ``update`` per sample
    returns floats, ``batch`` new arrays; the clock is the time of the last station
    (``_t_station``, from the samples' t); ``state()`` / ``restore()`` snapshot and set the
    whole state, the two UKFs' and which of them is active included."""

    #: the mutable state besides the two UKFs and which one is active
    STATE_FIELDS = ("_sum", "_n", "_t_station", "_md_station", "_sig")

    def __init__(self, settings: TrajectoryFilterSettings):
        self.s = settings
        self.ukf_depth = TrajectoryUKF(settings, use_depth=True)
        self.ukf_time = TrajectoryUKF(settings, use_depth=False)
        self.ukf = None
        self._sum = np.zeros(3)
        self._n = 0
        self._t_station = np.nan
        self._md_station = np.nan
        self._sig = (np.nan, np.nan)

    def state(self) -> StageState:
        """A snapshot of the whole state (copies): ``restore`` sets it back."""
        active = None if self.ukf is None else ("depth" if self.ukf is self.ukf_depth else "time")
        return snapshot(self, self.STATE_FIELDS, ukf_depth=self.ukf_depth.state(), ukf_time=self.ukf_time.state(),
                        active=active)

    def restore(self, state: StageState) -> None:
        """Set the state from a snapshot of ``state()`` (of a driver with the same settings)."""
        restore_fields(self, state, self.STATE_FIELDS, nested=("ukf_depth", "ukf_time", "active"))
        self.ukf_depth.restore(state["ukf_depth"])
        self.ukf_time.restore(state["ukf_time"])
        active = state["active"]
        if active not in (None, "depth", "time"):
            raise ValueError(f"StationDriver.restore: unknown active filter {active!r}")
        self.ukf = None if active is None else (self.ukf_depth if active == "depth" else self.ukf_time)

    def _advance(self, t, md, inc, azi, sig_inc, sig_azi):
        """Station bookkeeping for one sample; returns the active UKF and the arc length
        since its last station (None before any station)."""
        if np.isfinite(inc) and np.isfinite(azi):
            self._sum += axis(inc, azi)
            self._n += 1
            self._sig = (sig_inc, sig_azi)
        have_md = np.isfinite(md)
        if self.ukf is None:
            if self._n == 0:
                return None, 0.0
            self._t_station = t
            self._md_station = md
            self.ukf = self.ukf_depth if have_md else self.ukf_time
        if self.ukf is self.ukf_time and have_md and self.ukf.n_stations >= 1:
            # the depth has become known: from here on stations are spaced in depth; the time
            # filter's state seeds the depth filter (its last interval has no depth length)
            d = self.ukf_depth
            d.x, d.P = self.ukf.x.copy(), self.ukf.P.copy()
            d.n_stations, d.last_ds = self.ukf.n_stations, np.nan
            self.ukf = d
            self._md_station = md
        use_depth = self.ukf is self.ukf_depth
        dt = t - self._t_station
        dmd = (md - self._md_station) if (use_depth and have_md and np.isfinite(self._md_station)) else 0.0
        due = dt >= self.s.station_spacing_s or (use_depth and dmd >= self.s.station_spacing_m)
        if self._n and (due or self.ukf.n_stations == 0):
            m = self._sum / self._n
            i, a = angles_of(m / np.linalg.norm(m))
            ds = max(dmd, 0.0) if use_depth else dt
            self.ukf.station(ds, dt, i, a, *self._sig)
            self._sum[:] = 0.0
            self._n = 0
            self._t_station = t
            if have_md:
                self._md_station = md
            dt = 0.0
            dmd = 0.0
        return self.ukf, (dmd if use_depth else dt)

    def update(self, t, md, inc, azi, sig_inc, sig_azi):
        """One sample: KF1 angles (rad) and 1σ, md (m, NaN when unknown). Returns KF3's
        (inc, azi) carried to this sample (NaN before any station)."""
        ukf, ds_since = self._advance(t, md, inc, azi, sig_inc, sig_azi)
        if ukf is None:
            return np.nan, np.nan
        return ukf.extrapolate(ds_since)

    def batch(self, time, md, inc, azi, sig_inc, sig_azi):
        n = len(time)
        x = np.full((n, 4), np.nan)
        last = np.zeros(n)
        since = np.zeros(n)
        mdv = np.full(n, np.nan) if md is None else md
        for k in range(n):
            ukf, ds_since = self._advance(time[k], mdv[k], inc[k], azi[k], sig_inc[k], sig_azi[k])
            if ukf is None or ukf.n_stations == 0:
                continue
            xs = ukf.x
            if ukf.n_stations > 1:
                x[k] = xs
            else:
                x[k] = (xs[0], xs[1], xs[0], xs[1])
            last[k] = ukf.last_ds
            since[k] = ds_since
        out_i = np.full(n, np.nan)
        out_a = np.full(n, np.nan)
        ok = np.isfinite(x).all(axis=1)
        if ok.any():
            out_i[ok], out_a[ok] = extrapolate_arc(x[ok], last[ok], since[ok])
        return out_i, out_a


class PaperPipeline:
    """The seed's method, M8 → M3 → M2 → KF1 → KF2 → KF3 → M7, on one stream. ``update`` per
    sample (a dict of the row's outputs), ``batch`` over a stream; ``state()`` / ``restore()``
    snapshot and set the whole state: the path (compiled chain or Python stages), the chain's
    raw state, every Python stage's and the pipeline's own (its clock ``_t_prev``, whether a
    depth was ever known, the last reopening correction)."""

    #: the pipeline's own mutable state (the stages' is theirs)
    STATE_FIELDS = ("_t_prev", "_md_known_ever", "_corr_prev")
    #: the Python stages, by attribute
    STAGES = ("magnetic", "rotation", "assist", "kf1", "kf2", "stations")

    def __init__(self, reference: ReferenceField, accel_offset_m=(0.0, 0.0),
                 settings: PaperSettings | None = None):
        self.ref = reference
        s = settings if settings is not None else PaperSettings()
        if s.accel_assist.gyro_step_weight != s.kf1.gyro_step_weight:
            raise ConfigError(f"accel_assist.gyro_step_weight ({s.accel_assist.gyro_step_weight:g}) differs from "
                              f"kf1.gyro_step_weight ({s.kf1.gyro_step_weight:g}): both say what a gyro sample is")
        # the settings as given with the offset (before the reference's dip σ is folded in):
        # the chain's input
        self._given = s.replace(rotation=s.rotation.replace(offset_m=tuple(accel_offset_m)))
        # how well the reference dip is known is the reference's to say; the dip the fluxgates
        # see is off by the triads' misalignment too
        dip_sigma = s.kf1.mag_dip_sigma_deg if reference.dip_sigma_deg is None else float(reference.dip_sigma_deg)
        self.s = self._given.replace(kf1=s.kf1.replace(
            mag_dip_sigma_deg=float(np.hypot(dip_sigma, s.mag_misalignment_deg))))
        self._path = None  # 'chain' or 'python', fixed at the first batch or update
        self._chain = None
        self.m_n = reference.ned_ut()
        self.magnetic = MagneticInterferenceCorrector(reference.total_ut, self.s.magnetic)
        self.rotation = RotationCompensator(self.s.rotation)
        self.assist = FluxgateAssistedAccel(self.s.accel_assist)
        self.kf1 = AttitudeEKF(self.m_n, reference.gravity, self.s.kf1)
        self.kf2 = DepthFilter(self.s.kf2)
        self.stations = StationDriver(self.s.kf3)
        self._t_prev = np.nan
        self._md_known_ever = False
        self._corr_prev = None

    def state(self) -> StageState:
        """A snapshot of the whole state (copies): ``restore`` sets it back."""
        return snapshot(self, self.STATE_FIELDS, path=self._path,
                        chain=None if self._chain is None else self._chain.state(),
                        **{name: getattr(self, name).state() for name in self.STAGES})

    def restore(self, state: StageState) -> None:
        """Set the state from a snapshot of ``state()`` (of a pipeline with the same reference,
        offset and settings). The path is the snapshot's: a snapshot taken on the compiled chain
        needs it built (and restores onto a Chain, made here if this pipeline has none yet)."""
        restore_fields(self, state, self.STATE_FIELDS, nested=("path", "chain") + self.STAGES)
        path = state["path"]
        if path == "chain":
            if self._chain is None:
                if not HAVE_CHAIN:
                    raise RuntimeError("PaperPipeline.restore: the snapshot was taken on the compiled chain, "
                                       "which is not built")
                self._chain = _chain.Chain(self._given, self.ref, self._given.rotation.offset_m)
            self._chain.restore(state["chain"])
        elif path in (None, "python"):
            self._chain = None
        else:
            raise ValueError(f"PaperPipeline.restore: unknown path {path!r}")
        self._path = path
        for name in self.STAGES:
            getattr(self, name).restore(state[name])

    # per-sample path -----------------------------------------------------------------
    def update(self, t, acc, mag, gyr, md=np.nan, flags=0):
        """One sample; returns a dict of the row's outputs (angles in degrees)."""
        chain = self._compiled()
        if chain is not None:
            r = chain.update(t, acc, mag, gyr, md, int(flags))
            out = {"time_s": r[0], "status": _status_text(r[-1])}
            out.update(zip(_chain.COLUMNS, r[1:-1]))
            return out
        acc, mag, gyr = usable_readings(np.asarray(acc, float), np.asarray(mag, float), np.asarray(gyr, float),
                                        flags)
        dt = 0.0 if not np.isfinite(self._t_prev) else t - self._t_prev
        self._t_prev = t
        # each stage records t as its clock (a later batch continues from it); an inactive M3
        # (no offset) passes the readings through and its batch reads no clock
        mag_c = self.magnetic.update(t, mag, gyr[2], dt if dt > 0 else 0.0, bool(flags & FLAG_GAP))
        acc_c = self.rotation.update(acc, gyr, dt if dt > 0 else 1e-3, t=t) if self.rotation.active else acc
        dead = bool(self.magnetic.dead_axes)
        mag_k1 = np.full(3, np.nan) if dead else mag_c
        acc_a = self.assist.update(acc_c, mag_k1, gyr - self.kf1.bias, dt, t=t)  # see assist_and_attitude
        c = self.magnetic.correction
        corr = np.array([c.offset_x, c.offset_y, c.scale_x, c.scale_y])
        trusted, reopen = self._mag_state(corr[None], np.array([c.valid]), gyr[None, 2])
        if reopen[0]:
            self.kf1.reopen()
        have = self.kf1.update(t, gyr, acc_a, mag_k1, acc_raw=acc_c, gap=bool(flags & FLAG_GAP),
                               mag_trusted=bool(trusted[0]))
        q = self.kf1.q.copy() if have else np.full(4, np.nan)
        p = self.kf1.attitude_covariance() if have else np.full((3, 3), np.nan)
        vib = self.kf1.vibration if have else np.full(3, np.nan)
        kf1_status = self.kf1.status
        rows = _Rows.single(t, md, acc_c, gyr, q, p, vib, kf1_status, flags, corr, c.valid, dead)
        return self._finish(rows, step=True).row(0)

    # batch path ----------------------------------------------------------------------
    def batch(self, stream: SensorStream) -> SurveyResult:
        chain = self._compiled()
        if chain is not None:
            cols, status = chain.batch(stream.time, stream.acc, stream.mag, stream.gyr, stream.md, stream.flags)
            return _chain_result(stream.time, dict(zip(_chain.COLUMNS, cols)), chain_status_strings(status), self.ref)
        t = stream.time
        acc, mag, gyr = usable_readings(stream.acc, stream.mag, stream.gyr, stream.flags)
        mag_c, corr, corr_valid = self.magnetic.batch(t, mag, gyr[:, 2], (stream.flags & FLAG_GAP) != 0)
        dead = self.magnetic.dead_rows
        # a dead radial fluxgate axis: no fluxgate measurement for M2 and KF1 (reported per row)
        mag_k1 = np.where(dead[:, None], np.nan, mag_c) if dead.any() else mag_c
        acc_c = self.rotation.batch(acc, gyr, t)
        gap = (stream.flags & FLAG_GAP) != 0
        trusted, reopen = self._mag_state(corr, corr_valid, gyr[:, 2])
        q, p, kf1_status, vib = assist_and_attitude(self.assist, self.kf1, t, acc_c, mag_k1, gyr, acc_raw=acc_c,
                                                    gap=gap, mag_trusted=trusted, reopen=reopen)
        md = stream.md if stream.md is not None else np.full(len(t), np.nan)
        rows = _Rows(t, md, acc_c, gyr, q, p, vib, kf1_status, stream.flags, corr, corr_valid, dead)
        out = self._finish(rows, step=False)
        if len(t):
            # the per-sample path continues from here (each stage's batch set its own clock)
            self._t_prev = float(t[-1])
        return out.result(self.ref)

    def _compiled(self):
        """The Chain this pipeline runs on, or None for the Python stages (decided once)."""
        if self._path is None:
            self._path = "chain" if _use_chain() else "python"
            if self._path == "chain":
                self._chain = _chain.Chain(self._given, self.ref, self._given.rotation.offset_m)
        return self._chain

    def _mag_state(self, corr, valid, omega_z):
        """Per row: may KF1 trust the fluxgates (a correction exists, or the tool is not
        rotating so none can be had, or M8 is off), and did the correction jump (reopen
        KF1's covariance)? Stateful across calls so step and batch agree."""
        n = len(valid)
        trusted = np.empty(n, bool)
        reopen = np.zeros(n, bool)
        off = self.s.magnetic.method == "off"
        thr = self.s.reopen_correction_ut
        for k in range(n):
            rotating = np.isfinite(omega_z[k]) and abs(omega_z[k]) * 60.0 / TWO_PI >= self.s.magnetic.min_rpm
            trusted[k] = off or bool(valid[k]) or not rotating
            if valid[k]:
                prev = self._corr_prev
                # a first fit, or a change of the correction worth thr µT over the field
                if prev is None or (abs(corr[k, 0] - prev[0]) + abs(corr[k, 1] - prev[1])
                                    + self.ref.total_ut * (abs(corr[k, 2] - prev[2]) + abs(corr[k, 3] - prev[3]))) > thr:
                    reopen[k] = True
                    self._corr_prev = corr[k].copy()
        return trusted, reopen

    def _finish(self, rows: "_Rows", step: bool) -> "_Rows":
        """KF2, KF3 and M7 over rows (vectorised where the stage allows)."""
        s = self.s
        inc1, azi1, gtf1 = angles_from_quat(rows.q)
        hm = np.einsum("nji,j->ni", dcm_from_quat(rows.q), self.m_n)
        mtf1 = np.mod(np.arctan2(hm[:, 0], hm[:, 1]), TWO_PI)
        sig = angle_sigmas(rows.q, rows.p, self.m_n, tilt_floor_rad=s.accel_bias_ms2 / self.ref.gravity,
                           heading_floor_rad=s.mag_misalignment_deg * DEG)
        # KF2: along-hole acceleration a = g cos I − acc_z (eq. 13 in our signs)
        a_ax = self.ref.gravity * np.cos(inc1) - rows.acc_c[:, 2]
        rest = (np.abs(rows.gyr[:, 2]) * 60.0 / TWO_PI < s.rest_rpm) & (
            np.sum(np.nan_to_num(rows.vib, nan=np.inf), axis=1) < 3 * (s.rest_vibration_g * self.ref.gravity) ** 2)
        if step:
            t_kf2 = self.kf2.t_last
            dt = 0.0 if not np.isfinite(t_kf2) else rows.t[0] - t_kf2
            m, r = self.kf2.update(dt, a_ax[0], rows.vib[0, 2] if np.isfinite(rows.vib[0, 2]) else 1.0,
                                   rows.md[0], bool(rest[0]), t=rows.t[0])
            md_est, rop = np.array([m]), np.array([r])
        else:
            md_est, rop = self.kf2.batch(rows.t, a_ax, np.where(np.isfinite(rows.vib[:, 2]), rows.vib[:, 2], 1.0),
                                         rows.md, rest)
        known = np.isfinite(rows.md)
        seen = np.logical_or.accumulate(known) | self._md_known_ever
        if known.any():
            self._md_known_ever = True
        md_out = np.where(seen, md_est, np.nan)
        # KF3 on stations, carried to every sample; a trajectory needs an azimuth, so rows
        # without a heading give it no station and keep KF1's inclination
        no_heading = rows.kf1_status == "no_heading"
        if not s.use_kf3:
            inc3, azi3 = inc1, azi1
        else:
            inc_k3 = np.where(no_heading, np.nan, inc1)
            if step:
                i3, a3 = self.stations.update(rows.t[0], md_out[0], inc_k3[0], azi1[0], sig[0, 0], sig[0, 1])
                inc3, azi3 = np.array([i3]), np.array([a3])
            else:
                inc3, azi3 = self.stations.batch(rows.t, md_out, inc_k3, azi1, sig[:, 0], sig[:, 1])
            inc3 = np.where(no_heading, inc1, inc3)
        # M7 (no heading: gravity toolface straight from KF1, no azimuth, no magnetic toolface)
        dec = np.radians(self.ref.declination_deg)
        azi3_mag = np.mod(azi3 - dec, TWO_PI)
        gtf, vertical, along = dynamic_toolface(inc3, azi3_mag, mtf1, np.radians(self.ref.dip_deg), gtf1, s.toolface,
                                                inc_sigma=sig[:, 0])
        along &= ~no_heading  # unknown there (its test reads the azimuth)
        gtf = np.where(no_heading & ~vertical, gtf1, gtf)
        mtf = np.where(along | no_heading, np.nan, mtf1)
        azi = np.where(vertical | no_heading, np.nan, azi3)
        # KF3's trajectory model cannot follow a fast change of attitude: where its estimate
        # leaves the attitude filter's by more than 3σ the row is not a survey ('trajectory_lag')
        with np.errstate(invalid="ignore"):
            lag = (np.abs(inc3 - inc1) > 3 * sig[:, 0]) | (
                ~vertical & ~no_heading & (np.abs(np.mod(azi3 - azi1 + np.pi, TWO_PI) - np.pi) > 3 * sig[:, 1]))
        rows.out = dict(inc=inc3, azi=azi, gtf=gtf, mtf=mtf, md=md_out, rop=rop, sig=sig,
                        inc1=inc1, azi1=azi1, gtf1=gtf1, vertical=vertical, along=along, lag=lag)
        return rows


def assist_and_attitude(assist, kf1, time, acc, mag, gyr, acc_raw=None, gap=None, mag_trusted=None, reopen=None):
    """M2 and KF1 over arrays, sample by sample: M2 carries its estimate by the gyro rate less
    the gyro bias KF1 has estimated up to the previous sample, then KF1 takes M2's output.
    Returns what ``AttitudeEKF.batch`` returns (q, P_att, status, vibration).

    Deviation (from the stages run one after the other over the whole array, as before): with
    the raw rate, a gyro bias b turns M2's carried gravity at b, and its constant-gain average
    (≈ (1 − κ)/κ samples) holds it b·t_s·(1 − κ)/κ behind: 0.06° of toolface for 0.3 °/s at
    20 Hz, a bias KF1 had estimated to 0.001 °/s but could not see past M2. On the field
    scenario with a −0.3 °/s axial gyro bias, the surveys at rest were 0.107° off in azimuth
    and 0.060° in GTF (σ 0.056 and 0.038); with the bias taken out, 0.066° and 0.025°, the
    error of the bias-free run. The rates KF1 itself reads are unchanged."""
    def assisted(k):
        return assist.batch(acc[k:k + 1], mag[k:k + 1], (gyr[k] - kf1.bias)[None], time[k:k + 1])[0]

    return kf1.batch(time, gyr, None, mag, acc_raw=acc_raw, gap=gap, mag_trusted=mag_trusted, reopen=reopen,
                     acc_of=assisted)


def usable_readings(acc, mag, gyr, flags):
    """The readings the stages may use, for one row (acc, mag, gyr (3,), flags an int) or
    many ((n, 3) each, flags (n,)): rows flagged NaN or saturated (FLAG_NAN, FLAG_SATURATED)
    give no accelerometer or fluxgate measurement (NaN); the gyro is kept where finite (its
    non-finite readings become NaN). Without a flagged row the arrays are returned as given
    (no copy); with one, new arrays."""
    flags = np.asarray(flags)
    bad = (flags & (FLAG_NAN | FLAG_SATURATED)) != 0
    if not np.any(bad):
        return acc, mag, gyr
    acc = np.where(np.expand_dims(bad, -1), np.nan, acc)
    mag = np.where(np.expand_dims(bad, -1), np.nan, mag)
    gyr = np.where(np.isfinite(gyr), gyr, np.nan)
    return acc, mag, gyr


#: the former private name (kept for callers that import it)
_usable = usable_readings


class _Rows:
    """Per-row intermediate results shared by the step and batch paths."""

    def __init__(self, t, md, acc_c, gyr, q, p, vib, kf1_status, flags, corr, corr_valid, mag_dead=None):
        self.t = np.atleast_1d(np.asarray(t, float))
        self.md = np.atleast_1d(np.asarray(md, float))
        self.acc_c = np.atleast_2d(acc_c)
        self.gyr = np.atleast_2d(gyr)
        self.q = np.atleast_2d(q)
        self.p = p if np.ndim(p) == 3 else p[None]
        self.vib = np.atleast_2d(vib)
        self.kf1_status = np.atleast_1d(np.asarray(kf1_status, dtype=object))
        self.flags = np.atleast_1d(np.asarray(flags, dtype=np.uint8))
        self.corr = np.atleast_2d(corr)
        self.corr_valid = np.atleast_1d(corr_valid)
        self.mag_dead = np.zeros(len(self.t), bool) if mag_dead is None else np.atleast_1d(np.asarray(mag_dead, bool))
        self.out = {}

    @classmethod
    def single(cls, t, md, acc_c, gyr, q, p, vib, kf1_status, flags, corr, valid, mag_dead=False):
        return cls([t], [md], acc_c[None], gyr[None], q[None], p[None], vib[None], [kf1_status], [flags],
                   np.array(corr)[None], [valid], [mag_dead])

    def status(self):
        k1 = self.kf1_status
        ok = k1 == "ok"
        return join_status(flag_reasons(self.flags), np.where(ok, "", k1),
                           np.where(self.out["vertical"] & ok, "near_vertical", ""),
                           np.where(self.out["along"] & ok, "along_field", ""),
                           np.where(self.out["lag"] & ok, "trajectory_lag", ""),
                           np.where(self.mag_dead, "mag_dead_axis", ""))

    def columns_deg(self):
        o = self.out
        sig = np.degrees(o["sig"])
        return {
            "inc_deg": np.degrees(o["inc"]), "azi_deg": np.degrees(o["azi"]),
            "gtf_deg": np.degrees(o["gtf"]), "mtf_deg": np.degrees(o["mtf"]),
            "md_m": o["md"],
            "inc_sigma_deg": sig[:, 0], "azi_sigma_deg": sig[:, 1], "gtf_sigma_deg": sig[:, 2],
            "mtf_sigma_deg": sig[:, 3],
            "inc_kf1_deg": np.degrees(o["inc1"]), "azi_kf1_deg": wrap_deg(np.degrees(o["azi1"])),
            "gtf_kf1_deg": wrap_deg(np.degrees(o["gtf1"])),
            "rop_m_per_h": o["rop"] * 3600.0,
            "mag_offset_x_ut": self.corr[:, 0], "mag_offset_y_ut": self.corr[:, 1],
            "mag_scale_x": self.corr[:, 2], "mag_scale_y": self.corr[:, 3],
            "mag_corrected": self.corr_valid.astype(np.int8),
        }

    def row(self, i):
        cols = self.columns_deg()
        out = {"time_s": float(self.t[i]), "status": str(self.status()[i])}
        out.update({k: float(v[i]) for k, v in cols.items()})
        return out

    def result(self, ref):
        cols = self.columns_deg()
        extra = {k: v for k, v in cols.items() if k not in ("inc_deg", "azi_deg", "gtf_deg", "mtf_deg", "md_m")}
        md = cols["md_m"]
        return SurveyResult(
            time=self.t, inc=cols["inc_deg"], azi=cols["azi_deg"], gtf=cols["gtf_deg"], mtf=cols["mtf_deg"],
            status=self.status(), md=None if not np.isfinite(md).any() else md, method="paper",
            reference=ref, extra=extra,
        )


def _chain_result(time, cols, status, ref) -> SurveyResult:
    """The chain's columns as the SurveyResult _Rows.result builds."""
    cols["mag_corrected"] = cols["mag_corrected"].astype(np.int8)
    extra = {k: v for k, v in cols.items() if k not in ("inc_deg", "azi_deg", "gtf_deg", "mtf_deg", "md_m")}
    md = cols["md_m"]
    return SurveyResult(
        time=np.atleast_1d(np.asarray(time, float)), inc=cols["inc_deg"], azi=cols["azi_deg"], gtf=cols["gtf_deg"],
        mtf=cols["mtf_deg"], status=status, md=None if not np.isfinite(md).any() else md, method="paper",
        reference=ref, extra=extra,
    )


_STATUS_TEXT: dict = {}


def _status_text(code: int) -> str:
    text = _STATUS_TEXT.get(code)
    if text is None:
        text = _STATUS_TEXT[code] = str(chain_status_strings(np.array([code]))[0])
    return text


def _use_chain() -> bool:
    """The compiled chain runs when it was built and NEARBIT_PURE_PYTHON is not set to a
    non-empty value (a test that instruments the Python stages sets it)."""
    return HAVE_CHAIN and not os.environ.get("NEARBIT_PURE_PYTHON")


def process_paper(stream: SensorStream, reference: ReferenceField, accel_offset_m=(0.0, 0.0),
                  settings: PaperSettings | None = None) -> SurveyResult:
    """Run the paper pipeline over a whole stream (batch path)."""
    return PaperPipeline(reference, accel_offset_m, settings).batch(stream)

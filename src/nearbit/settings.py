"""Settings of the fusion stages: frozen dataclasses validated from per-field metadata.

Every stage's settings class derives from :class:`Settings` and is a frozen dataclass whose
fields are declared with :func:`setting` (a value: its unit, meaning and allowed range) or
:func:`table` (a nested settings class)::

    @dataclass(frozen=True)
    class ToolfaceSettings(Settings):
        vertical_inc_deg: float = setting(1.0, unit="°", meaning="...")

Construction validates every field from that metadata (``__post_init__``): the kind of value
(from the default: a number, true/false, a string, a tuple of numbers of the default's
length, a nested table; a default of None also allows a number), finite, the range (``low``
inclusive, by default 0; ``low=None`` for any finite number; ``positive`` for > 0; ``high``
inclusive), ``integer`` (a whole number) and ``choices``. A bad value raises
:class:`SettingError` (a ValueError) with one line naming the field, the value and the rule.
Numbers are normalised (a whole float for an integer setting becomes an int, an int for a
float setting a float, a sequence for a tuple setting a tuple of floats), so two settings
that mean the same compare equal.

The objects are immutable: ``s.replace(name=value, ...)`` returns a validated copy
(``dataclasses.replace``). ``describe()`` lists (name, default, unit, meaning, rule) per
field: ``nearbit settings`` (its TOML comments) and ``docs/settings.md`` are written from it.
"""
from __future__ import annotations

import dataclasses
import math
import numbers
from dataclasses import dataclass, field, fields
from typing import Any, NamedTuple, Optional

import numpy as np

__all__ = ["Settings", "SettingError", "Described", "setting", "table", "rule_text"]

#: the key of this module's metadata in a dataclass field's metadata
META_KEY = "nearbit.setting"


@dataclass(frozen=True)
class Meta:
    """What a setting means and which values it takes (see :func:`setting`)."""

    unit: str = ""
    meaning: str = ""
    low: Optional[float] = 0.0
    high: Optional[float] = None
    positive: bool = False
    integer: bool = False
    choices: Optional[tuple] = None
    table: Optional[type] = None  # a nested settings class


def setting(default, *, meaning: str, unit: str = "", low: Optional[float] = 0.0, high: Optional[float] = None,
            positive: bool = False, integer: bool = False, choices=None):
    """A settings field: ``default`` (immutable: a number, bool, str, tuple or None), its
    ``unit`` and ``meaning`` (one sentence or more, shown by ``nearbit settings`` and the docs)
    and its rule. Numbers must be finite and at least ``low`` (0 unless given; None: any finite
    number), > 0 if ``positive``, at most ``high`` if given, whole if ``integer``; a string must
    be one of ``choices``."""
    if isinstance(default, (list, dict, set)):
        raise TypeError("a setting's default must be immutable (a tuple, not a list)")
    meta = Meta(unit=unit, meaning=" ".join(meaning.split()), low=low, high=high, positive=positive,
                integer=integer, choices=tuple(choices) if choices is not None else None)
    return field(default=default, metadata={META_KEY: meta})


def table(cls, *, meaning: str):
    """A field holding a nested settings object of class ``cls`` (default: ``cls()``)."""
    return field(default_factory=cls, metadata={META_KEY: Meta(meaning=" ".join(meaning.split()), low=None,
                                                                table=cls)})


class SettingError(ValueError):
    """A settings value out of its kind or range. ``str()`` is one line; ``owner``, ``name``,
    ``value`` and ``problem`` (e.g. "must be > 0") are kept for a caller that words it its
    own way; ``wrong_kind`` says whether the value is of the wrong kind (a string for a
    number, ...) rather than out of range."""

    def __init__(self, owner: str, name: str, value, problem: str, wrong_kind: bool = False):
        super().__init__(f"{owner}.{name}: {value!r} {problem}")
        self.owner, self.name, self.value, self.problem, self.wrong_kind = owner, name, value, problem, wrong_kind


class Described(NamedTuple):
    """One field of a settings class, as :meth:`Settings.describe` gives it."""

    name: str
    default: Any
    unit: str
    meaning: str
    rule: str


def _num(x) -> str:
    """A bound as text: whole numbers in full (from 10,000 with thousands separators), others as %g."""
    x = float(x)
    if x.is_integer() and abs(x) < 1e15:
        return f"{int(x):,}" if abs(x) >= 10_000 else str(int(x))
    return f"{x:g}"


def _choices(choices) -> str:
    c = [str(x) for x in choices]
    return c[0] if len(c) == 1 else ", ".join(c[:-1]) + " or " + c[-1]


def _meta(f) -> Meta:
    return f.metadata.get(META_KEY) or Meta(low=None)


def _kind(f, meta: Meta) -> str:
    """'table', 'bool', 'str', 'tuple', 'number' or 'optional' (a number or None), from the
    field's default; '' for a field this module does not check (no metadata, no default)."""
    if meta.table is not None:
        return "table"
    default = f.default
    if default is dataclasses.MISSING:
        return ""
    if default is None:
        return "optional"
    if isinstance(default, bool):
        return "bool"
    if isinstance(default, str):
        return "str"
    if isinstance(default, tuple):
        return "tuple"
    if isinstance(default, numbers.Real):
        return "number"
    return ""


def rule_text(f) -> str:
    """The allowed values of a field as a short phrase (for the TOML comments and the docs)."""
    meta = _meta(f)
    kind = _kind(f, meta)
    if kind == "table":
        return f"a table ({meta.table.__name__})"
    if kind == "bool":
        return "true or false"
    if kind == "str":
        return _choices(meta.choices) if meta.choices else "a string"
    if kind not in ("number", "optional", "tuple"):
        return ""
    if meta.low is None and meta.high is None:
        rng = "finite"
    elif meta.positive:
        rng = "> 0" + (f" and <= {_num(meta.high)}" if meta.high is not None else "")
    elif meta.high is not None:
        rng = f"{_num(meta.low)} to {_num(meta.high)}" if meta.low is not None else f"<= {_num(meta.high)}"
    else:
        rng = f">= {_num(meta.low)}"
    if meta.integer:
        rng = f"whole number, {rng}"
    if kind == "tuple":
        return f"{len(f.default)} numbers, each {rng}"
    if kind == "optional":
        return f"{rng}, or unset"
    return rng


def _range_problem(meta: Meta, x: float) -> Optional[str]:
    """Why the number x breaks the field's rule ("must be ..."), or None."""
    between = meta.low is not None and meta.high is not None and meta.low != 0
    unit = f" {meta.unit}" if meta.unit else ""
    if meta.low is None and not math.isfinite(x):
        return "must be finite"
    if meta.low is not None and (not math.isfinite(x) or x < meta.low):
        return f"must be {_num(meta.low)} to {_num(meta.high)}{unit}" if between else \
            f"must be a finite number >= {_num(meta.low)}"
    if meta.positive and x <= 0:
        return "must be > 0"
    if meta.high is not None and (not math.isfinite(x) or x > meta.high):
        return f"must be {_num(meta.low)} to {_num(meta.high)}{unit}" if between else \
            f"must be at most {_num(meta.high)}"
    if meta.integer and not float(x).is_integer():
        return "must be a whole number"
    return None


def _is_number(x) -> bool:
    return isinstance(x, numbers.Real) and not isinstance(x, (bool, np.bool_))


def _checked(owner: str, f, value):
    """value as the field stores it (normalised), or SettingError."""
    meta = _meta(f)
    kind = _kind(f, meta)

    def bad(problem, wrong_kind=False):
        return SettingError(owner, f.name, value, problem, wrong_kind)

    if kind == "table":
        if not isinstance(value, meta.table):
            raise bad(f"is not a {meta.table.__name__}", True)
        return value
    if kind == "bool":
        if isinstance(value, np.bool_):
            value = bool(value)
        if not isinstance(value, bool):
            raise bad("is not true or false", True)
        return value
    if kind == "str":
        if not isinstance(value, str):
            raise bad("is not a string", True)
        if meta.choices and value not in meta.choices:
            raise bad(f"must be {_choices(meta.choices)}")
        return value
    if kind == "tuple":
        n = len(f.default)
        try:
            items = tuple(value) if not isinstance(value, (str, bytes)) else None
        except TypeError:
            items = None
        if items is None or len(items) != n or not all(_is_number(x) for x in items):
            raise bad(f"is not {n} numbers", True)
        for x in items:
            problem = _range_problem(meta, float(x))
            if problem:
                raise bad(problem)
        return tuple(float(x) for x in items)
    if kind in ("number", "optional"):
        if value is None and kind == "optional":
            return None
        if not _is_number(value):
            raise bad("is not a number" + (" (or unset)" if kind == "optional" else ""), True)
        problem = _range_problem(meta, float(value))
        if problem:
            raise bad(problem)
        return int(value) if meta.integer else float(value)
    return value


class Settings:
    """Base of the settings classes: derive from it and decorate with
    ``@dataclass(frozen=True)``; declare every field with :func:`setting` or :func:`table`."""

    def __post_init__(self):
        cls = type(self)
        params = getattr(cls, "__dataclass_params__", None)
        if params is None or not params.frozen:
            raise TypeError(f"{cls.__name__}: a settings class must be a frozen dataclass")
        for f in fields(self):
            value = getattr(self, f.name)
            new = _checked(cls.__name__, f, value)
            if new is not value:
                object.__setattr__(self, f.name, new)

    def replace(self, **changes):
        """A copy with ``changes`` applied, validated (the object itself never changes)."""
        return dataclasses.replace(self, **changes)

    @classmethod
    def describe(cls) -> list:
        """(name, default, unit, meaning, rule) of every field, in declaration order; a nested
        table's default is its class's default object."""
        out = []
        for f in fields(cls):
            meta = _meta(f)
            default = f.default if f.default is not dataclasses.MISSING else (
                f.default_factory() if f.default_factory is not dataclasses.MISSING else None)
            out.append(Described(f.name, default, meta.unit, meta.meaning, rule_text(f)))
        return out

    @classmethod
    def tables(cls) -> list:
        """The names of the nested settings tables."""
        return [f.name for f in fields(cls) if _meta(f).table is not None]

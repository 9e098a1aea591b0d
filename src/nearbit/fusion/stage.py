"""The state snapshot every streaming stage of :mod:`nearbit.fusion` hands out and takes back.

A stage's ``state()`` returns a :class:`StageState`: the stage's class name and a copy of every
mutable field of its state (the fields the class lists in ``STATE_FIELDS``; settings and the
constants derived from them are not state: a snapshot is restored into a stage built with the
same settings). ``restore(snapshot)`` copies the fields back, so one snapshot can be restored
any number of times and a stage running on never changes it. Snapshots pickle (for
checkpoints); treat their values as read-only. See the stage interface in
:mod:`nearbit.fusion.pipeline`.
"""
from __future__ import annotations

import copy
from dataclasses import dataclass, field
from typing import Any


@dataclass(frozen=True)
class StageState:
    """A snapshot of one stage: ``stage`` its class name, ``values`` its state fields (copies)."""

    stage: str
    values: dict = field(default_factory=dict)

    def __getitem__(self, name) -> Any:
        return self.values[name]


def snapshot(obj, names, **nested) -> StageState:
    """The fields ``names`` of ``obj`` copied (deep: arrays, lists, sets, dataclasses), plus
    ``nested`` values given as they are (snapshots of sub-stages, already copies)."""
    values = {name: copy.deepcopy(getattr(obj, name)) for name in names}
    values.update(nested)
    return StageState(type(obj).__name__, values)


def restore_fields(obj, state: StageState, names, nested=()):
    """Copy the fields ``names`` of ``state`` back into ``obj`` (after checking that the
    snapshot is of this stage and holds exactly these fields plus ``nested``, which the caller
    restores itself)."""
    if not isinstance(state, StageState):
        raise TypeError(f"{type(obj).__name__}.restore: expected a StageState, got {type(state).__name__}")
    if state.stage != type(obj).__name__:
        raise ValueError(f"{type(obj).__name__}.restore: the snapshot is of a {state.stage}")
    want = set(names) | set(nested)
    if set(state.values) != want:
        raise ValueError(f"{type(obj).__name__}.restore: the snapshot's fields differ "
                         f"(missing {sorted(want - set(state.values))}, extra {sorted(set(state.values) - want)})")
    for name in names:
        setattr(obj, name, copy.deepcopy(state.values[name]))

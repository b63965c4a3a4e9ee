"""Scheduled events at run time: set an FMU variable, override or scale a connection's
value, release it (format and load-time checks: orchestrator/spec/hil.py; checks against
the FMUs and the step grid: orchestrator.bind.bind_events).

An event acts at exactly its communication point t_k = start + k h: a `set` is applied
before the step from t_k (so the FMU steps from t_k with the new value); an override or
scale changes what the target receives from step k on, after any link impairment (it is
what the receiver sees). A new override or scale of a target replaces the active one.
"""
from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

from orchestrator.bind import Event
from orchestrator.sim.hooks import Connection, Manipulator, System


@dataclass
class _Override:
    """An override (or a scale by `value`) of one target over steps [start_step, end_step)."""

    start_step: int
    end_step: float
    value: object
    freeze: bool
    scale: bool = False


class EventSchedule(Manipulator):
    """Manipulator applying bound Events (orchestrator.bind): `set` in before_step,
    overrides in transform.

    Overrides are windows of steps fixed when the schedule is built, so they do not depend
    on whether the master transfers values before or after calling before_step. `applied`
    lists (t, step_index, event) for the set events as they act, for the run's log.
    """

    def __init__(self, events: Iterable[Event]):
        self.events = sorted(events, key=lambda e: e.step_index)
        self.sets: dict[int, list[Event]] = {}
        self.overrides: dict[str, list[_Override]] = {}
        for e in self.events:
            if e.kind == "set":
                self.sets.setdefault(e.step_index, []).append(e)
            elif e.kind in ("override", "scale"):
                windows = self.overrides.setdefault(e.target, [])
                if windows and windows[-1].end_step == math.inf:
                    windows[-1].end_step = e.step_index  # a new override replaces the active one
                windows.append(_Override(e.step_index, math.inf, e.value,
                                         e.kind == "override" and e.value is None, e.kind == "scale"))
            else:
                self.overrides[e.target][-1].end_step = e.step_index
        self.applied: list[tuple[float, int, Event]] = []

    def before_step(self, t: float, step_index: int, system: System) -> None:
        for e in self.sets.get(step_index, []):
            system.set(e.instance, e.variable, e.value)
            self.applied.append((t, step_index, e))

    def transform(self, t: float, step_index: int, connection: Connection, value: object) -> object:
        for window in self.overrides.get(connection.target_input, []):
            if window.start_step <= step_index < window.end_step:
                if window.scale:
                    return window.value * value
                if window.freeze and step_index == window.start_step:
                    window.value = value  # the value received at the event step is held
                return window.value
        return value

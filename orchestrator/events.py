"""Scheduled events: set an FMU variable, override or scale a connection's value, release it.

A scenario lists them in `[[events]]` tables, each with a `time` (s) and one action:

    [[events]]
    time = 30.0
    set = "plant.dist_v_bias"      # a tunable parameter or an unconnected input of an FMU
    value = 3.0
    [[events]]
    time = 40.0
    override = "controller.psi"    # a connection's target input; without `value` it freezes
    [[events]]                     # at the value it receives at the event time
    time = 45.0
    release = "controller.psi"     # back to the connection's value
    [[events]]
    time = 60.0
    scale = "plant.tau_u"          # the target receives value * (source's value): a thruster
    value = 0.5                    # that delivers half the commanded force; `release` ends it

Events are validated when the scenario loads (unknown instance or variable: the error lists
the nearest names; a fixed parameter, an output or a connected input cannot be set; a time
outside [start, stop); a release without an override or scale) and sorted by time (ties keep file
order). A time off the communication grid is rounded to the nearest communication point and
a note says so. An event acts at exactly its communication point t_k = start + k h: a `set`
is applied before the step from t_k (so the FMU steps from t_k with the new value); an
override or scale changes what the target receives from step k on, after any link
impairment (it is what the receiver sees). A new override or scale of a target replaces the
active one.
"""
from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from types import SimpleNamespace

from orchestrator.links import nearest_names, target_name
from orchestrator.errors import ScenarioError, reject_unknown_keys
from orchestrator.master import Manipulator

ACTIONS = ("set", "override", "scale", "release")
EVENT_KEYS = ("time", "value", *ACTIONS)
_PY_TYPES = {"Real": (int, float), "Integer": (int,), "Boolean": (bool,), "String": (str,), "Enumeration": (int,)}


class EventError(ScenarioError):
    """An `[[events]]` entry of a scenario is invalid."""


@dataclass(frozen=True)
class Event:
    """One scheduled action at communication step `step_index` (time `time`, s).

    kind: "set", "override", "scale" or "release"; instance, variable: what it acts on;
    value: the value to set or force, or the scale factor (None: freeze an override at the
    value received at `time`).
    """

    time: float
    step_index: int
    kind: str
    instance: str
    variable: str
    value: object = None

    @property
    def target(self) -> str:
        """"instance.variable" the event acts on."""
        return f"{self.instance}.{self.variable}"


def _check_value(where: str, value: object, var: object) -> object:
    if var.type == "any":  # no model description at hand: checked later against the FMU
        return value
    allowed = _PY_TYPES.get(var.type, ())
    if var.type != "Boolean" and isinstance(value, bool) or not isinstance(value, allowed):
        raise EventError(f"{where}: {var.name} is {var.type}, got value {value!r}")
    if var.type == "Real":
        if not math.isfinite(value):
            raise EventError(f"{where}: value must be finite, got {value!r}")
        return float(value)
    return value


def _split(where: str, name: object) -> tuple[str, str]:
    if not isinstance(name, str) or "." not in name:
        raise EventError(f"{where}: name the variable as \"instance.variable\", got {name!r}")
    instance, variable = name.split(".", 1)
    return instance, variable


def _lookup(where: str, name: object, variables: Mapping[str, Mapping[str, object]]) -> tuple[str, str, object]:
    instance, variable = _split(where, name)
    if instance not in variables:
        raise EventError(f"{where}: no FMU instance '{instance}' ({nearest_names(instance, variables)})")
    if variable not in variables[instance]:
        raise EventError(f"{where}: {instance} has no variable '{variable}' ({nearest_names(variable, variables[instance])})")
    return instance, variable, variables[instance][variable]


def parse_events(
    table: object,
    *,
    start: float,
    stop: float,
    step_size: float,
    variables: Mapping[str, Mapping[str, object]] | None,
    connection_targets: Iterable[str],
) -> tuple[list[Event], list[str]]:
    """Validated, time-sorted Events from the scenario's `events` value, and notes on rounding.

    variables: instance -> variable name -> fmpy ScalarVariable (name, type, causality,
    variability), or None to check only what needs no FMU (structure, times, targets, order);
    connection_targets: the inputs fed by connections, "instance.variable".
    """
    targets = set(connection_targets)
    if not isinstance(table, list):
        raise EventError("'events' must be a list of tables: write each entry as [[events]]")
    events: list[Event] = []
    notes: list[str] = []
    for i, entry in enumerate(table):
        where = f"events[{i}]"
        if not isinstance(entry, dict):
            raise EventError(f"{where}: must be a table with 'time' and one of {', '.join(ACTIONS)}")
        reject_unknown_keys(entry, EVENT_KEYS, where, EventError)
        actions = [a for a in ACTIONS if a in entry]
        if len(actions) != 1:
            raise EventError(f"{where}: give exactly one of {', '.join(ACTIONS)} (got {', '.join(actions) or 'none'})")
        kind = actions[0]
        time = entry.get("time")
        if isinstance(time, bool) or not isinstance(time, (int, float)) or not math.isfinite(time):
            raise EventError(f"{where}: 'time' must be a number of seconds, got {time!r}")
        if not start <= time < stop:
            raise EventError(f"{where}: time {time} s is outside the run [{start}, {stop}) s (an event at the stop time would never act)")
        step = int(round((time - start) / step_size))
        on_grid = start + step * step_size
        if abs(on_grid - time) > 1e-9 * max(1.0, abs(time)):
            notes.append(f"{where}: time {time:g} s is not a communication point; rounded to {on_grid:g} s (step {step})")
        value = entry.get("value")
        if variables is None:
            instance, variable = _split(where, entry[kind])
            var = SimpleNamespace(name=variable, type="any", causality="parameter", variability="tunable")
        else:
            instance, variable, var = _lookup(where, entry[kind], variables)
        name = f"{instance}.{variable}"
        if kind == "set":
            if value is None:
                raise EventError(f"{where}: 'set' needs a 'value'")
            if var.causality == "parameter" and var.variability != "tunable":
                raise EventError(
                    f"{where}: {name} is a {var.variability} parameter: the FMU does not allow changing it "
                    "during the run (FMI variability must be 'tunable'); set it in the scenario's parameters instead"
                )
            if var.causality not in ("parameter", "input"):
                raise EventError(f"{where}: {name} has causality '{var.causality}'; only tunable parameters and inputs can be set")
            if name in targets:
                raise EventError(f"{where}: {name} is fed by a connection, which would overwrite it; use 'override = \"{name}\"'")
            value = _check_value(where, value, var)
        elif name not in targets:
            raise EventError(f"{where}: {name} is not the target of any connection ({nearest_names(name, targets)})")
        elif kind == "override" and value is not None:
            value = _check_value(where, value, var)
        elif kind == "scale":
            if var.type not in ("Real", "any") or value is None:
                raise EventError(f"{where}: 'scale' needs a Real target and a numeric 'value' (the factor)")
            value = _check_value(where, value, var)
        elif kind == "release" and value is not None:
            raise EventError(f"{where}: 'release' takes no 'value'")
        events.append(Event(float(on_grid), step, kind, instance, variable, value))
    events.sort(key=lambda e: e.step_index)
    active: set[str] = set()
    for e in events:
        if e.kind in ("override", "scale"):
            active.add(e.target)
        elif e.kind == "release":
            if e.target not in active:
                raise EventError(f"release of {e.target} at {e.time:g} s: no override or scale of it is active then")
            active.discard(e.target)
    return events, notes


@dataclass
class _Override:
    """An override (or a scale by `value`) of one target over steps [start_step, end_step)."""

    start_step: int
    end_step: float
    value: object
    freeze: bool
    scale: bool = False


class EventSchedule(Manipulator):
    """Manipulator applying Events: `set` in before_step, overrides in transform.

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

    def before_step(self, t: float, step_index: int, system: object) -> None:
        for e in self.sets.get(step_index, []):
            system.set(e.instance, e.variable, e.value)
            self.applied.append((t, step_index, e))

    def transform(self, t: float, step_index: int, connection: object, value: object) -> object:
        for window in self.overrides.get(target_name(connection), []):
            if window.start_step <= step_index < window.end_step:
                if window.scale:
                    return window.value * value
                if window.freeze and step_index == window.start_step:
                    window.value = value  # the value received at the event step is held
                return window.value
        return value


def events_from_scenario(scenario: object, resolved: Mapping[str, object]) -> tuple[EventSchedule | None, list[str]]:
    """The EventSchedule of a scenario's `events` (None without) and the notes on rounding.

    resolved: instance -> object with the FMU's fmpy model `description` (check_scenario's result).
    """
    table = scenario.extras.get("events")
    if table is None:
        return None, []
    exp = scenario.experiment
    variables = {name: {v.name: v for v in r.description.modelVariables} for name, r in resolved.items()}
    events, notes = parse_events(table, start=exp.start_time, stop=exp.stop_time, step_size=exp.step_size,
                                 variables=variables, connection_targets=[target_name(c) for c in scenario.connections])
    return EventSchedule(events), notes

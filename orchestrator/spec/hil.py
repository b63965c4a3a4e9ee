"""The hardware-in-the-loop tables of a scenario: `seed`, `[[links]]`, `[[events]]` and
`[realtime]`, parsed into frozen specs. Everything that needs no FMU is checked here, at
load; `orchestrator.bind` checks events against the FMUs' variables, and
`orchestrator.sim` builds the runtime objects (links, events, pacing) from these specs.

Links (signal path, random streams: orchestrator/sim/links.py)::

    seed = 7                                  # every random draw comes from this seed
    [[links]]
    to = ["controller.x", "controller.y"]     # target inputs "instance.variable", a string or a list
    delay = 0.2        # s, transport delay, rounded to whole communication steps (the notes say so)
    jitter = 0.1       # s, largest random extra delay: uniform whole steps in [0, round(jitter / h)]
    dropout = 0.05     # probability that a sample is lost; the receiver holds the last value
    noise_std = 0.05   # standard deviation of additive Gaussian sensor noise (unit of the signal)
    quantum = 0.01     # quantisation step (unit of the signal); 0 = none

Events, each with a `time` (s) and one action (semantics: orchestrator/sim/events.py)::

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
    scale = "plant.tau_u"          # the target receives value * (source's value)
    value = 0.5

An event time must lie in [start, stop); a time off the communication grid is rounded to
the nearest communication point (`on_grid`, with a note). Events are sorted by time (ties
keep file order); a release needs an active override or scale of its target.

Real-time pacing (orchestrator/sim/pacing.py)::

    [realtime]
    factor = 10          # pace every run, 10x faster than real time (CLI --realtime overrides)
    controller = "controller"   # instance whose compute time is reported (default: role controller)
    sample_period = 0.1  # s (default: the controller's sample_time, else the step size)
"""
from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

from orchestrator.errors import ScenarioError
from orchestrator.spec import checks

LINK_KEYS = ("to", "delay", "jitter", "dropout", "noise_std", "quantum")
ACTIONS = ("set", "override", "scale", "release")
EVENT_KEYS = ("time", "value", *ACTIONS)
REALTIME_KEYS = ("factor", "controller", "sample_period")


class LinkError(ScenarioError):
    """A `[[links]]` entry of a scenario is invalid."""


class EventError(ScenarioError):
    """An `[[events]]` entry of a scenario is invalid."""


@dataclass(frozen=True)
class LinkSpec:
    """Impairments of the connection into `target` ("instance.variable"); seconds, SI units."""

    target: str
    delay: float = 0.0
    jitter: float = 0.0
    dropout: float = 0.0
    noise_std: float = 0.0
    quantum: float = 0.0

    @property
    def is_random(self) -> bool:
        """True when the link draws random numbers (jitter, dropout or noise)."""
        return self.jitter > 0 or self.dropout > 0 or self.noise_std > 0


@dataclass(frozen=True)
class EventSpec:
    """One `[[events]]` entry: at `time` (s), `kind` ("set", "override", "scale", "release")
    acts on instance.variable with `value` (None: freeze an override; no value of a release).
    `index`: its position in the file, which names it in messages ("events[index]")."""

    index: int
    time: float
    kind: str
    instance: str
    variable: str
    value: checks.Value | None = None

    @property
    def target(self) -> str:
        """"instance.variable" the event acts on."""
        return f"{self.instance}.{self.variable}"

    @property
    def where(self) -> str:
        return f"events[{self.index}]"


@dataclass(frozen=True)
class RealtimeSpec:
    """`[realtime]`: pacing factor (None: as fast as possible), the controller instance whose
    compute time is reported (None: the instance with role controller), its sample period
    in s (None: its `sample_time`, else the step size)."""

    factor: float | None = None
    controller: str | None = None
    sample_period: float | None = None


@dataclass(frozen=True)
class HILSpec:
    """The scenario's `seed`, links, events and `[realtime]`."""

    seed: int | None = None
    links: tuple[LinkSpec, ...] = ()
    events: tuple[EventSpec, ...] = ()
    realtime: RealtimeSpec = RealtimeSpec()


def parse_links(table: object, targets: Iterable[str], seed: int | None) -> tuple[LinkSpec, ...]:
    """LinkSpecs from the scenario's `links` value (a list of tables), one per target input.

    targets: the connection targets "instance.variable"; seed: the scenario's `seed` (links
    that draw random numbers need one). Raises LinkError naming the entry and the problem.
    """
    known = set(targets)
    if not isinstance(table, list):
        raise LinkError("'links' must be a list of tables: write each entry as [[links]]")
    specs: dict[str, LinkSpec] = {}
    for i, entry in enumerate(table):
        where = f"links[{i}]"
        if not isinstance(entry, dict):
            raise LinkError(f"{where}: must be a table ([[links]] with keys {', '.join(LINK_KEYS)})")
        checks.reject_unknown_keys(entry, LINK_KEYS, where, LinkError)
        if "to" not in entry:
            raise LinkError(f"{where}: missing 'to', the target input(s) \"instance.variable\"")
        to = entry["to"]
        names = [to] if isinstance(to, str) else to
        if not isinstance(names, list) or not names or not all(isinstance(n, str) for n in names):
            raise LinkError(f"{where}: 'to' must be a string or a non-empty list of strings \"instance.variable\"")
        values = {}
        for key in LINK_KEYS[1:]:
            value = checks.finite(entry.get(key, 0.0), f"{where}: '{key}'", LinkError)
            if value < 0:
                raise LinkError(f"{where}: '{key}' must be >= 0, got {value}")
            values[key] = value
        if values["dropout"] > 1:
            raise LinkError(f"{where}: 'dropout' is a probability in [0, 1], got {values['dropout']}")
        for name in names:
            if name not in known:
                raise LinkError(f"{where}: '{name}' is not the target of any connection "
                                f"({checks.nearest_names(name, known)})")
            if name in specs:
                raise LinkError(f"{where}: '{name}' already has a link; give each input one [[links]] entry")
            specs[name] = LinkSpec(target=name, **values)
    if seed is None and any(s.is_random for s in specs.values()):
        raise LinkError("links with jitter, dropout or noise need a seed: add 'seed = <integer>' to the scenario")
    return tuple(specs.values())


def parse_events(table: object, instances: Iterable[str], targets: Iterable[str]) -> tuple[EventSpec, ...]:
    """EventSpecs from the scenario's `events` value, sorted by time (ties: file order).

    instances: the scenario's instance names; targets: the connection targets
    "instance.variable". Checks the structure, the action against the targets and the
    order of overrides and releases; the times against the run: `on_grid`; the variables
    and value types against the FMUs: `orchestrator.bind.bind_events`.
    """
    targets, instances = set(targets), set(instances)
    if not isinstance(table, list):
        raise EventError("'events' must be a list of tables: write each entry as [[events]]")
    events: list[EventSpec] = []
    for i, entry in enumerate(table):
        where = f"events[{i}]"
        if not isinstance(entry, dict):
            raise EventError(f"{where}: must be a table with 'time' and one of {', '.join(ACTIONS)}")
        checks.reject_unknown_keys(entry, EVENT_KEYS, where, EventError)
        actions = [a for a in ACTIONS if a in entry]
        if len(actions) != 1:
            raise EventError(f"{where}: give exactly one of {', '.join(ACTIONS)} (got {', '.join(actions) or 'none'})")
        kind = actions[0]
        time = entry.get("time")
        if not checks.is_number(time) or not math.isfinite(time):
            raise EventError(f"{where}: 'time' must be a number of seconds, got {time!r}")
        instance, variable = checks.split_name(entry[kind], where, EventError)
        if instance not in instances:
            raise EventError(f"{where}: no FMU instance '{instance}' ({checks.nearest_names(instance, instances)})")
        name, value = f"{instance}.{variable}", entry.get("value")
        if kind == "set":
            if value is None:
                raise EventError(f"{where}: 'set' needs a 'value'")
            if name in targets:
                raise EventError(f"{where}: {name} is fed by a connection, which would overwrite it; "
                                 f"use 'override = \"{name}\"'")
        elif name not in targets:
            raise EventError(f"{where}: {name} is not the target of any connection "
                             f"({checks.nearest_names(name, targets)})")
        elif kind == "scale" and not checks.is_number(value):
            raise EventError(f"{where}: 'scale' needs a Real target and a numeric 'value' (the factor)")
        elif kind == "release" and value is not None:
            raise EventError(f"{where}: 'release' takes no 'value'")
        if value is not None:
            checks.scalar(value, where, EventError)
        events.append(EventSpec(i, float(time), kind, instance, variable, value))
    events.sort(key=lambda e: e.time)
    active: set[str] = set()
    for e in events:
        if e.kind in ("override", "scale"):
            active.add(e.target)
        elif e.kind == "release":
            if e.target not in active:
                raise EventError(f"release of {e.target} at {e.time:g} s: no override or scale of it is active then")
            active.discard(e.target)
    return tuple(events)


def on_grid(events: Iterable[EventSpec], start: float, stop: float,
            step_size: float) -> tuple[list[tuple[int, EventSpec]], list[str]]:
    """(step index, event) of each event on the communication grid of the run, and the notes
    on times rounded to it. EventError for a time outside [start, stop)."""
    out, notes = [], []
    for e in events:
        if not start <= e.time < stop:
            raise EventError(f"{e.where}: time {e.time} s is outside the run [{start}, {stop}) s "
                             "(an event at the stop time would never act)")
        step = checks.steps(e.time - start, step_size)
        grid = start + step * step_size
        if abs(grid - e.time) > 1e-9 * max(1.0, abs(e.time)):
            notes.append(f"{e.where}: time {e.time:g} s is not a communication point; "
                         f"rounded to {grid:g} s (step {step})")
        out.append((step, e))
    out.sort(key=lambda pair: (pair[0], pair[1].index))  # ties keep file order
    return out, notes


def check_link_delays(links: Iterable[LinkSpec], start: float, stop: float) -> None:
    """LinkError for a link whose delay plus jitter is not shorter than the run [start, stop] s
    (its receiver would hold the first sample for the whole run)."""
    span = stop - start
    for s in links:
        if not s.delay + s.jitter < span:
            raise LinkError(f"link into {s.target}: delay {s.delay:g} s + jitter {s.jitter:g} s is not shorter "
                            f"than the run ({span:g} s), so no sample would ever arrive: give a shorter delay")


def parse_realtime(table: object, instances: Iterable[str]) -> RealtimeSpec:
    """The RealtimeSpec of the scenario's `[realtime]` table."""
    if not isinstance(table, dict):
        raise ScenarioError("'realtime' must be a table: write it as [realtime]")
    checks.reject_unknown_keys(table, REALTIME_KEYS, "[realtime]")
    names = list(instances)
    controller = table.get("controller")
    if controller is not None and controller not in names:
        raise ScenarioError(f"[realtime]: controller {controller!r} is not an FMU instance "
                            f"(instances: {', '.join(names)})")
    factor, period = table.get("factor"), table.get("sample_period")
    if factor is not None:
        factor = checks.positive(factor, "[realtime]: factor", "a number > 0 (1 = real time, 10 = ten times faster)")
    if period is not None:
        period = checks.positive(period, "[realtime]: sample_period", "a number of seconds > 0")
    return RealtimeSpec(factor, controller, period)


def parse_hil(data: dict, instances: Iterable[str], targets: Iterable[str]) -> HILSpec:
    """The HILSpec of a scenario's top-level table `data` (its `seed`, `links`, `events`,
    `realtime`); instances and targets as for parse_events."""
    instances, targets = list(instances), list(targets)
    seed = checks.seed(data["seed"]) if data.get("seed") is not None else None
    links = parse_links(data["links"], targets, seed) if "links" in data else ()
    events = parse_events(data["events"], instances, targets) if "events" in data else ()
    realtime = parse_realtime(data.get("realtime", {}), instances)
    return HILSpec(seed, links, events, realtime)

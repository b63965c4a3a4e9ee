"""Fixed-step Gauss-Seidel co-simulation master over fmpy FMI 2.0 co-simulation instances.

Modelled on libcosim: the master algorithm (`Master`) is kept apart from `Manipulator`s
(change what passes over a connection, or the instances before a step) and `Observer`s
(see every communication point: recorder, progress, pacing). One step from t to t + h,
in the scenario's order (DESIGN.md), for each instance: its connected inputs receive the
current outputs of their sources (so the controller samples the plant at t, the plant then
receives the controller's new command), then `doStep(t, h)`, then its outputs are read.
Observers see every value at t + h.
"""
from __future__ import annotations

import collections
import ctypes
import itertools
import time
from ctypes import byref
from typing import Any

from fmpy.fmi1 import FMICallException, calloc, free
from fmpy.fmi2 import (fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE, fmi2CallbackFunctions,
                       fmi2CallbackLoggerTYPE)
from fmpy.logging import addLoggerProxy

from orchestrator import fmu as fmu_files
from orchestrator.errors import FMUError, ScenarioError
from orchestrator.scenario import Connection, ResolvedFMU, Scenario

_STATUS = ["OK", "Warning", "Discard", "Error", "Fatal", "Pending"]
_NUMERIC = ("Real", "Integer", "Enumeration", "Boolean")


# fmpy's native logger proxy (which formats the FMU's printf-style messages) keeps one
# callback per process: the last one registered. So every instance registers the same
# module-level callback, which routes each message to its instance's log by the
# componentEnvironment (the logger's first argument, FMI 2.0 sec. 2.1.5): a key per instance.
_logs: dict[int, collections.deque] = {}
_keys = itertools.count(1)


def _route_message(environment, instance_name, status, category, message) -> None:
    log = _logs.get(environment)
    if log is not None:
        label = _STATUS[status] if 0 <= status < len(_STATUS) else str(status)
        log.append(f"[{label}] {message.decode('utf-8', 'replace')}")


_LOGGER = fmi2CallbackLoggerTYPE(_route_message)


class Manipulator:
    """Changes the co-simulation; the defaults change nothing."""

    def transform(self, t: float, step_index: int, connection: Connection, value: Any) -> Any:
        """The value the target of `connection` receives in the step from t (s)."""
        return value

    def before_step(self, t: float, step_index: int, system: System) -> None:
        """Called before the data exchange of the step from t; may `system.set(...)`."""


class Observer:
    """Sees the co-simulation; the defaults do nothing."""

    def start(self, t: float, system: System) -> None:
        """Called once after initialisation, with the initial values at t (s)."""

    def after_step(self, t: float, step_index: int, system: System,
                   step_wall_times: dict[str, float]) -> None:
        """Called after step `step_index`; values are at t (s); wall time (s) of each doStep."""

    def finish(self) -> None:
        """Called once when the run ends, also when it failed."""


class Instance:
    """One FMU instance: the fmpy slave, its variables and a cache of its outputs.

    Outputs are read once after each doStep into `outputs` (list of floats, order of
    `output_names`, numeric outputs only); connections and observers read that cache.
    """

    def __init__(self, resolved: ResolvedFMU):
        self.name = resolved.spec.name
        self.path = resolved.path
        self.md = resolved.description
        self.log: collections.deque[str] = collections.deque(maxlen=50)
        self.variables = fmu_files.variables(self.md)
        outs = [v for v in self.md.modelVariables if v.causality == "output" and v.type in _NUMERIC]
        self.output_names = [v.name for v in outs]
        self.output_index = {n: i for i, n in enumerate(self.output_names)}
        self.outputs: list[float] = [0.0] * len(outs)
        # Output reads use preallocated ctypes arrays and the raw fmi2GetReal/Integer/Boolean
        # calls (one per type and step): fmpy's getReal rebuilds its arrays on every call.
        self._reads = []
        for kind in ("Real", "Integer", "Boolean"):
            group = [(i, v) for i, v in enumerate(outs)
                     if v.type == kind or (kind == "Integer" and v.type == "Enumeration")]
            if group:
                vr = (ctypes.c_uint * len(group))(*[v.valueReference for _, v in group])
                ctype = ctypes.c_double if kind == "Real" else ctypes.c_int
                self._reads.append((kind, [i for i, _ in group], vr, (ctype * len(group))()))
        self._callbacks = fmi2CallbackFunctions()
        self._callbacks.logger = _LOGGER
        self._callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        self._callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        self._key = next(_keys)
        self._callbacks.componentEnvironment = self._key
        _logs[self._key] = self.log
        addLoggerProxy(byref(self._callbacks))
        self.fmu = fmu_files.FMU2GuardedSlave(guid=self.md.guid, unzipDirectory=fmu_files.extracted_dir(self.path),
                                              modelIdentifier=self.md.coSimulation.modelIdentifier,
                                              instanceName=self.name)
        try:
            self.fmu.instantiate(callbacks=self._callbacks, loggingOn=True)
        except Exception as exc:  # fmpy raises a bare Exception when fmi2Instantiate returns NULL
            _logs.pop(self._key, None)
            log = "\n  ".join(self.log) or "(the FMU logged nothing)"
            raise FMUError(f"FMU instance {self.name!r} ({self.path.name}) failed to "
                           f"instantiate ({exc}); FMU log:\n  {log}") from None
        self._alive = True

    def read_outputs(self) -> None:
        """Refresh `outputs` from the FMU."""
        fmu, c = self.fmu, self.fmu.component
        for kind, idx, vr, buf in self._reads:
            getattr(fmu, f"fmi2Get{kind}")(c, vr, len(idx), buf)
            for i, value in zip(idx, buf):
                self.outputs[i] = float(value)

    def get(self, name: str) -> Any:
        """Current value of a variable (outputs: the cached value connections deliver)."""
        if name in self.output_index:
            return self.outputs[self.output_index[name]]
        var = self._variable(name)
        vr = [var.valueReference]
        kind = "Integer" if var.type == "Enumeration" else var.type
        return getattr(self.fmu, f"get{kind}")(vr)[0]

    def set(self, name: str, value: Any) -> None:
        """Set a parameter or input; for an output, override the cached value (what the
        connections deliver) until this instance's next doStep refreshes it."""
        if name in self.output_index:
            self.outputs[self.output_index[name]] = float(value)
            return
        var = self._variable(name)
        value = fmu_files.check_value(var, value, f"{self.name}.{name}")
        kind = "Integer" if var.type == "Enumeration" else var.type
        getattr(self.fmu, f"set{kind}")([var.valueReference], [value])

    def _variable(self, name: str):
        return fmu_files.lookup(self.md, name, f"variable {self.name}.{name}", self.name)

    def error(self, call: str, exc: FMICallException, t: float) -> FMUError:
        """The FMUError for a failed FMI call at time t, with the FMU's log."""
        label = _STATUS[exc.status] if 0 <= exc.status < len(_STATUS) else str(exc.status)
        log = "\n  ".join(self.log) if self.log else "(the FMU logged nothing)"
        return FMUError(f"FMU instance {self.name!r} ({self.path.name}) returned {label} "
                        f"from {call} at t = {t:.6g} s; FMU log:\n  {log}")

    def free(self) -> None:
        """Terminate and free the instance (errors while freeing are ignored)."""
        if not self._alive:
            return
        self._alive = False
        _logs.pop(self._key, None)
        if self.fmu.fatal:  # FMI 2.0 sec. 2.1.3: no call after fmi2Fatal, not even fmi2FreeInstance
            return
        for call in (self.fmu.terminate, self.fmu.freeInstance):
            try:
                call()
            except Exception:  # a failed FMU may refuse terminate; the instance is freed anyway
                pass


class System:
    """What manipulators and observers see: `get`/`set` variables of the instances by name."""

    def __init__(self, instances: dict[str, Instance]):
        self.instances = instances
        self.time = 0.0
        self.step_index = -1

    def _instance(self, name: str) -> Instance:
        try:
            return self.instances[name]
        except KeyError:
            raise ScenarioError(f"no FMU instance {name!r}; instances: "
                                f"{', '.join(self.instances)}") from None

    def get(self, instance: str, variable: str) -> Any:
        """Current value of instance.variable."""
        return self._instance(instance).get(variable)

    def set(self, instance: str, variable: str, value: Any) -> None:
        """Set instance.variable (an output: overrides what its connections deliver until the
        instance steps again, so in before_step it reaches the instances stepping before it).
        An FMU that refuses the value raises FMUError naming it, the time and its log."""
        inst = self._instance(instance)
        try:
            inst.set(variable, value)
        except FMICallException as exc:
            raise inst.error(f"fmi2Set* ({variable})", exc, self.time) from None


class _Link:
    """A resolved connection: source output index to a target input of one type."""

    def __init__(self, con: Connection, source: Instance, target: Instance):
        self.connection = con
        self.source = source
        var = target.variables[con.target_variable]
        if con.source_variable not in source.output_index or var.type not in _NUMERIC:
            raise ScenarioError(f"connection {con}: only numeric (Real, Integer, Boolean) "
                                "variables can be connected")
        self.index = source.output_index[con.source_variable]
        self.kind = "Integer" if var.type == "Enumeration" else var.type
        self.vr = var.valueReference


class Master:
    """Runs a checked scenario: `Master(scenario, resolved, manipulators, observers).run()`.

    scenario: a Scenario with its variant and overrides applied; resolved: the result of
    `check_scenario(scenario)`. Raises FMUError when an FMU returns Discard, Error or Fatal
    (observers have seen every completed step and `finish` has been called).
    """

    def __init__(self, scenario: Scenario, resolved: dict[str, ResolvedFMU],
                 manipulators: list[Manipulator] = (), observers: list[Observer] = ()):
        self.scenario = scenario
        self.resolved = resolved
        self.manipulators = list(manipulators)
        self.observers = list(observers)
        self.instances: dict[str, Instance] = {}

    def run(self) -> None:
        """Initialise, step from start_time to stop_time, free the instances."""
        exp = self.scenario.experiment
        t0, h = exp.start_time, exp.step_size
        before = [m for m in self.manipulators if type(m).before_step is not Manipulator.before_step]
        transform = [m for m in self.manipulators if type(m).transform is not Manipulator.transform]
        try:
            for spec in self.scenario.fmus:
                self.instances[spec.name] = Instance(self.resolved[spec.name])
            system = System(self.instances)
            order = list(self.instances.values())
            links = {inst.name: [] for inst in order}
            for con in self.scenario.connections:
                links[con.target].append(_Link(con, self.instances[con.source], self.instances[con.target]))
            plan = [(inst, self._batches(links[inst.name])) for inst in order]
            self._initialize(plan, t0, t0 + exp.n_steps * h)
            system.time = t0
            for obs in self.observers:
                obs.start(t0, system)
            for k in range(exp.n_steps):
                t = t0 + k * h
                system.time, system.step_index = t, k
                for m in before:
                    m.before_step(t, k, system)
                walls = {}
                for inst, batches in plan:
                    call = "fmi2Set* (connected inputs)"
                    try:
                        self._transfer(inst, batches, transform, t, k)
                        call = "fmi2DoStep"
                        w0 = time.perf_counter()
                        inst.fmu.doStep(t, h)
                        walls[inst.name] = time.perf_counter() - w0
                        call = "fmi2Get* (outputs)"
                        inst.read_outputs()
                    except FMICallException as exc:
                        raise inst.error(call, exc, t) from None
                system.time = t0 + (k + 1) * h
                for obs in self.observers:
                    obs.after_step(system.time, k, system, walls)
        finally:
            for obs in self.observers:
                obs.finish()
            for inst in self.instances.values():
                inst.free()

    def _initialize(self, plan, t0: float, t_stop: float) -> None:
        """FMI 2.0 initialisation: setup, init mode, parameters, initial outputs, exit."""
        current = "fmi2SetupExperiment"
        inst = None
        try:
            for inst, _ in plan:
                current = "fmi2SetupExperiment"
                inst.fmu.setupExperiment(startTime=t0, stopTime=t_stop)
                current = "fmi2EnterInitializationMode"
                inst.fmu.enterInitializationMode()
                current = "fmi2Set* (parameters)"
                for name, value in self.scenario.instance(inst.name).parameters.items():
                    inst.set(name, value)
                inst.read_outputs()
            # propagate initial outputs through the connections in scenario order
            for inst, batches in plan:
                current = "fmi2Set* (initial inputs)"
                self._transfer(inst, batches, [], t0, -1)
                current = "fmi2Get* (initial outputs)"
                inst.read_outputs()
            for inst, _ in plan:
                current = "fmi2ExitInitializationMode"
                inst.fmu.exitInitializationMode()
                inst.read_outputs()
        except FMICallException as exc:
            raise inst.error(current, exc, t0) from None

    @staticmethod
    def _batches(links: list[_Link]):
        """Links of one target grouped by type, with preallocated ctypes arrays."""
        out = []
        for kind in ("Real", "Integer", "Boolean"):
            group = [ln for ln in links if ln.kind == kind]
            if group:
                vr = (ctypes.c_uint * len(group))(*[ln.vr for ln in group])
                ctype = ctypes.c_double if kind == "Real" else ctypes.c_int
                out.append((kind, group, vr, (ctype * len(group))()))
        return out

    @staticmethod
    def _transfer(inst: Instance, batches, transform: list[Manipulator], t: float, k: int) -> None:
        """Set the connected inputs of `inst` from the cached outputs of their sources."""
        fmu, c = inst.fmu, inst.fmu.component
        for kind, group, vr, buf in batches:
            for j, ln in enumerate(group):
                value = ln.source.outputs[ln.index]
                for m in transform:
                    value = m.transform(t, k, ln.connection, value)
                buf[j] = (value if kind == "Real" else
                          int(round(value)) if kind == "Integer" else int(bool(value)))
            getattr(fmu, f"fmi2Set{kind}")(c, vr, len(group), buf)

"""Fixed-step co-simulation master over FMI 2.0 and 3.0 instances (co-simulation, or model
exchange integrated between the communication points: orchestrator.fmi).

Modelled on libcosim's execution: the master instantiates, plans, initialises and runs the
steps; what one step does is the scenario's algorithm (`algorithm`: Gauss-Seidel or
Jacobi, orchestrator/sim/algorithms.py), kept apart from it as libcosim keeps its
`algorithm`, and so are the `Manipulator`s (change what passes over a connection, or the
instances before a step) and `Observer`s (see every communication point: recorder,
progress, pacing; orchestrator/sim/hooks.py). Each step from t to t + h (docs/design.md,
"One communication step"): the manipulators' `before_step`, the algorithm's step (the
connections' values pass through the manipulators' `transform`), then the observers see
every value at t + h.

`Master.run` = instantiate (one `fmi.Instance` per FMU), plan (the connections as
preallocated input arrays per target), initialise, step; every failed FMI call is an
FMUError naming the instance, the FMI function, the time and the FMU's log. A remote unit
(orchestrator.dcp.remote.RemoteInstance, a DCP slave) takes the same calls.
"""
from __future__ import annotations

from typing import Any

from orchestrator import fmi
from orchestrator.bind import ResolvedFMU
from orchestrator.dcp.remote import RemoteInstance
from orchestrator.errors import ScenarioError
from orchestrator.sim import algorithms
from orchestrator.sim.hooks import Manipulator, Observer
from orchestrator.spec.scenario import Connection, Scenario


class System:
    """What manipulators and observers see (hooks.System): the instances by name."""

    def __init__(self, instances: dict[str, fmi.Instance]):
        self.instances = instances
        self.time = 0.0
        self.step_index = -1

    def _instance(self, name: str) -> fmi.Instance:
        try:
            return self.instances[name]
        except KeyError:
            raise ScenarioError(f"no FMU instance {name!r}; instances: {', '.join(self.instances)}") from None

    def get(self, instance: str, variable: str) -> Any:
        """Current value of instance.variable (outputs: the cached value connections deliver)."""
        inst = self._instance(instance)
        if variable in inst.output_index:
            return inst.outputs[inst.output_index[variable]]
        fmi.lookup(inst.md, variable, f"variable {instance}.{variable}", instance)
        return inst.get(variable)[0]

    def set(self, instance: str, variable: str, value: Any) -> None:
        """Set instance.variable (an output: overrides what its connections deliver until the
        instance steps again, so in before_step it reaches the instances stepping before it).
        An FMU that refuses the value raises FMUError naming it, the time and its log."""
        inst = self._instance(instance)
        if variable in inst.output_index:
            inst.outputs[inst.output_index[variable]] = float(value)
            return
        fmi.lookup(inst.md, variable, f"variable {instance}.{variable}", instance)
        with inst.calls(self.time, variable):
            inst.set(**{variable: value})

    def wait_for_start(self) -> float | None:
        """Wait until the first step of the remote units is due (a time of the wall clock);
        that time (time.perf_counter), or None without a remote unit."""
        due = [inst.wait_for_start() for inst in self.instances.values() if isinstance(inst, RemoteInstance)]
        return min(due) if due else None

    def instance_outputs(self) -> list[tuple[str, list[str], list[float]]]:
        """(instance, output names, live list of cached output values), in step order."""
        return [(i.name, i.output_names, i.outputs) for i in self.instances.values()]


class _Inputs:
    """The connected inputs of one instance: their sources' cached outputs, set in one
    preallocated fmi2Set call per type."""

    def __init__(self, target: fmi.Instance, connections: list[Connection], instances: dict[str, fmi.Instance]):
        for con in connections:
            var = target.variables[con.target_variable]
            source = instances[con.source]
            if con.source_variable not in source.output_index or fmi.value_kind(var) not in fmi.NUMERIC:
                raise ScenarioError(f"connection {con}: only numeric (Real, Integer, Boolean) "
                                    "variables can be connected")
        self.instance = target
        self.batch = target.batch([c.target_variable for c in connections])
        ordered = [connections[j] for j in self.batch.order]
        self.connections = ordered
        self.sources = [(instances[c.source].outputs, instances[c.source].output_index[c.source_variable])
                        for c in ordered]

    def transfer(self, transform: list[Manipulator], t: float, k: int) -> None:
        """Set the inputs from their sources' cached outputs, through the manipulators."""
        values = []
        for con, (outputs, index) in zip(self.connections, self.sources):
            value = outputs[index]
            for m in transform:
                value = m.transform(t, k, con, value)
            values.append(value)
        self.batch.set(values)


class Master:
    """Runs a checked scenario: `Master(scenario, resolved, manipulators, observers).run()`.

    scenario: a Scenario with its variant and overrides applied; resolved: the result of
    `orchestrator.bind.check_scenario(scenario)`. Raises FMUError when an FMU returns
    Discard, Error or Fatal (observers have seen every completed step and `finish` has been
    called); ScenarioError, before any FMU is instantiated, for an algorithm that is none of
    orchestrator.sim.algorithms.BY_NAME.
    """

    def __init__(self, scenario: Scenario, resolved: dict[str, ResolvedFMU],
                 manipulators: list[Manipulator] = (), observers: list[Observer] = ()):
        self.scenario = scenario
        self.resolved = resolved
        self.manipulators = list(manipulators)
        self.observers = list(observers)
        self.algorithm = algorithms.algorithm(scenario.experiment.algorithm, scenario.name)
        self.instances: dict[str, fmi.Instance] = {}

    def run(self) -> None:
        """Instantiate, plan, initialise, step from start_time to stop_time, free."""
        try:
            self._instantiate()
            plan = self._plan()
            system = System(self.instances)
            self._initialize(plan)
            self._step(plan, system)
        finally:
            for obs in self.observers:
                obs.finish()
            for inst in self.instances.values():
                inst.free()

    def _instantiate(self) -> None:
        """One fmi.Instance per FMU of the scenario (a RemoteInstance per remote unit: its slave
        registered), in step order."""
        for spec in self.scenario.fmus:
            r = self.resolved[spec.name]
            if spec.remote is not None:
                self.instances[spec.name] = RemoteInstance(spec.name, spec.remote, r.description,
                                                           self.scenario.experiment.step_size,
                                                           lead=spec.send_lead, timeout=spec.answer_timeout,
                                                           probe_interval=spec.probe_interval)
                continue
            self.instances[spec.name] = fmi.Instance(r.path, spec.name, description=r.description, log_size=50,
                                                     interface=spec.interface,
                                                     relative_tolerance=spec.relative_tolerance)

    def _plan(self) -> list[_Inputs]:
        """The connected inputs of each instance, in step order."""
        into = {name: [] for name in self.instances}
        for con in self.scenario.connections:
            into[con.target].append(con)
        return [_Inputs(inst, into[name], self.instances) for name, inst in self.instances.items()]

    def _initialize(self, plan: list[_Inputs]) -> None:
        """Initialisation: setup, init mode, parameters, initial outputs propagated through
        the connections in step order, exit init mode."""
        exp = self.scenario.experiment
        t0 = exp.start_time
        for inputs in plan:
            inst = inputs.instance
            with inst.calls(t0, "parameters"):
                inst.enter_initialization(t0, t0 + exp.n_steps * exp.step_size)
                inst.set(**self.scenario.instance(inst.name).parameters)
                inst.read_outputs()
        for inputs in plan:
            with inputs.instance.calls(t0, "initial exchange"):
                inputs.transfer([], t0, -1)
                inputs.instance.read_outputs()
        for inputs in plan:
            with inputs.instance.calls(t0):
                inputs.instance.exit_initialization()
                inputs.instance.read_outputs()

    def _step(self, plan: list[_Inputs], system: System) -> None:
        """The steps from start_time to stop_time, observers after each."""
        exp = self.scenario.experiment
        t0, h = exp.start_time, exp.step_size
        before = [m for m in self.manipulators if type(m).before_step is not Manipulator.before_step]
        transform = [m for m in self.manipulators if type(m).transform is not Manipulator.transform]
        system.time = t0
        for obs in self.observers:
            obs.start(t0, system)
        for k in range(exp.n_steps):
            t = t0 + k * h
            system.time, system.step_index = t, k
            for m in before:
                m.before_step(t, k, system)
            walls = self.algorithm.step(plan, transform, t, h, k)
            system.time = t0 + (k + 1) * h
            for obs in self.observers:
                obs.after_step(system.time, k, system, walls)

"""What plugs into the master: `Manipulator`s change the co-simulation, `Observer`s see it,
both through the `System` (the instances' variables by name). A leaf module: the runtime
pieces (links, events, pacing, recorder) build on it without importing the master.
"""
from __future__ import annotations

from typing import Any, Protocol


class Connection(Protocol):
    """A connection as manipulators see it (orchestrator.spec.scenario.Connection)."""

    source: str
    source_variable: str
    target: str
    target_variable: str

    @property
    def target_input(self) -> str: ...


class System(Protocol):
    """The running instances, by name: what manipulators and observers act on."""

    time: float        # s, the current communication point
    step_index: int    # the step starting at `time` (-1 before the first)

    def get(self, instance: str, variable: str) -> Any:
        """Current value of instance.variable (outputs: the value connections deliver)."""

    def set(self, instance: str, variable: str, value: Any) -> None:
        """Set instance.variable (an output: override what its connections deliver until
        the instance steps again)."""

    def instance_outputs(self) -> list[tuple[str, list[str], list[float]]]:
        """(instance, output names, cached output values) of each instance, in step order."""

    def wait_for_start(self) -> float | None:
        """Wait until the first step is due on the wall clock where a remote unit sets it, and
        return that time (time.perf_counter; None: no such unit): the pacing's time zero."""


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

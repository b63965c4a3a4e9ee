"""The co-simulation algorithms: how one macro step exchanges data and steps the instances.

Modelled on libcosim's `algorithm`, which is kept apart from the `execution`: the master
(orchestrator/sim/master.py) instantiates, plans the connections, initialises, calls the
manipulators' `before_step` and the observers, and executes the scenario's algorithm for
each step; the algorithm only orders the exchanges over the connections and the doSteps
(docs/design.md, "One communication step"). A model-exchange unit steps like any other:
its instance integrates between the communication points (orchestrator.fmi.model_exchange).

- `GaussSeidel`: each instance in the scenario's order receives its sources' current
  outputs, steps, and its outputs are read: an instance sees the outputs at t + h of those
  before it.
- `Jacobi`: every instance first receives the outputs at t, then all step (libcosim's
  fixed-step algorithm, FMPy's SSP simulation): each sees the others' outputs at t.

The algorithms see the instances through `Coupling` and `Unit` (below), not fmpy.
"""
from __future__ import annotations

import time
from collections.abc import Sequence
from contextlib import AbstractContextManager
from typing import Protocol

from orchestrator.sim.hooks import Manipulator
from orchestrator.spec import checks
from orchestrator.spec.scenario import ALGORITHMS


class Unit(Protocol):
    """An instance as an algorithm steps it (orchestrator.fmi.Instance, a RemoteInstance)."""

    name: str

    def calls(self, t: float, detail: str = "") -> AbstractContextManager:
        """`with unit.calls(t):` turns a failed FMI call into the unit's FMUError."""

    def do_step(self, t: float, h: float) -> None:
        """doStep from t to t + h (s)."""

    def read_outputs(self) -> None:
        """Read the outputs into the cache the connections deliver from."""


class Coupling(Protocol):
    """A unit and its connected inputs, as the master plans them."""

    instance: Unit

    def transfer(self, transform: list[Manipulator], t: float, k: int) -> None:
        """Set the inputs from their sources' cached outputs, through the manipulators."""


class Algorithm:
    """One macro step of the coupled units: `step` exchanges over the connections and steps
    every unit from t to t + h, returning the wall time (s) of each unit's doStep."""

    name = ""  # the scenario's `algorithm` ([experiment])

    def step(self, couplings: Sequence[Coupling], transform: list[Manipulator], t: float, h: float,
             k: int) -> dict[str, float]:
        raise NotImplementedError


def _advance(unit: Unit, t: float, h: float, walls: dict[str, float]) -> None:
    """doStep of `unit` (its wall time into `walls`), then read its outputs."""
    w0 = time.perf_counter()
    unit.do_step(t, h)
    walls[unit.name] = time.perf_counter() - w0
    unit.read_outputs()


class GaussSeidel(Algorithm):
    """Each unit in turn: its inputs from the current outputs, doStep, its outputs read."""

    name = "gauss_seidel"

    def step(self, couplings, transform, t, h, k):
        walls: dict[str, float] = {}
        for c in couplings:
            with c.instance.calls(t):
                c.transfer(transform, t, k)
                _advance(c.instance, t, h, walls)
        return walls


class Jacobi(Algorithm):
    """Every unit's inputs from the outputs at t, then every unit steps."""

    name = "jacobi"

    def step(self, couplings, transform, t, h, k):
        walls: dict[str, float] = {}
        for c in couplings:
            with c.instance.calls(t):
                c.transfer(transform, t, k)
        for c in couplings:
            with c.instance.calls(t):
                _advance(c.instance, t, h, walls)
        return walls


#: {name: algorithm}: the scenario's `algorithm` (orchestrator.spec.scenario.ALGORITHMS)
BY_NAME: dict[str, type[Algorithm]] = {a.name: a for a in (GaussSeidel, Jacobi)}


def algorithm(name: str, where: str) -> Algorithm:
    """The algorithm named `name` (the scenario `where`'s experiment.algorithm); the
    ScenarioError of a scenario file for another name."""
    return BY_NAME[checks.choice(name, ALGORITHMS, f"{where} experiment.algorithm")]()

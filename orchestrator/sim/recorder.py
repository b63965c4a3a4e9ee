"""Observers the runner uses: the results recorder and the progress bar."""
from __future__ import annotations

import sys

import numpy as np
from tqdm import tqdm

import contract
from orchestrator.sim.hooks import Observer, System


class Recorder(Observer):
    """Records every numeric output of every instance at each communication point.

    After the run, `time` is an array of shape (n,) in s and `outputs` maps
    `<instance>.<variable>` to arrays of shape (n,), n the number of recorded points
    (fewer than planned if the run failed).
    """

    def __init__(self, n_steps: int):
        self.n_steps = n_steps
        self.time = np.empty(0)
        self.outputs: dict[str, np.ndarray] = {}
        self._rows = 0

    def start(self, t: float, system: System) -> None:
        self._instances = system.instance_outputs()
        self._names = [contract.column(name, n) for name, names, _ in self._instances for n in names]
        self._data = np.full((self.n_steps + 1, len(self._names)), np.nan)
        self._t = np.full(self.n_steps + 1, np.nan)
        self._record(t)

    def after_step(self, t, step_index, system, step_wall_times) -> None:
        self._record(t)

    def _record(self, t: float) -> None:
        row = self._data[self._rows]
        j = 0
        for _, _, outputs in self._instances:
            n = len(outputs)
            row[j:j + n] = outputs
            j += n
        self._t[self._rows] = t
        self._rows += 1

    def finish(self) -> None:
        if not hasattr(self, "_data"):
            return  # the run failed before initialisation ended: nothing recorded
        self.time = self._t[: self._rows].copy()
        data = self._data[: self._rows]
        self.outputs = {name: data[:, j].copy() for j, name in enumerate(self._names)}
        del self._data, self._t


class Progress(Observer):
    """A tqdm progress bar that appears after 2 s of wall time, only on a terminal."""

    def __init__(self, n_steps: int, label: str):
        self._bar = tqdm(total=n_steps, desc=label, unit="step", delay=2.0, leave=False,
                         disable=not sys.stderr.isatty(), mininterval=0.5)

    def after_step(self, t, step_index, system, step_wall_times) -> None:
        self._bar.update(1)

    def finish(self) -> None:
        self._bar.close()

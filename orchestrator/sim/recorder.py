"""Observers the runner uses: the results recorder and the progress bar."""
from __future__ import annotations

import contextlib
import sys
import tempfile
from collections.abc import Callable

import numpy as np
from tqdm import tqdm

import contract
from orchestrator.errors import OutputError
from orchestrator.sim.hooks import Observer, System
from orchestrator import scratch


class Recorder(Observer):
    """Records every numeric output of every instance at each communication point.

    The rows do not stay in memory: every BLOCK rows go to `sink` (if given; the runner
    streams results.csv so, `sink(names, time, data)` with time (b,) s and data (b, columns))
    and to a temporary binary file (unlinked at once, so nothing is left behind even if the
    process is killed). After the run, `time` is an array of shape (n,) in s and `outputs`
    maps `<instance>.<variable>` to arrays of shape (n,), read-only views of that file
    (memory-mapped: the OS pages them in as they are read), n the number of recorded points
    (fewer than planned if the run failed or was interrupted).
    """

    BLOCK = 256  # rows a block

    def __init__(self, n_steps: int, sink: Callable[[list[str], np.ndarray, np.ndarray], None] | None = None):
        self.n_steps = n_steps
        self.sink = sink
        self.time = np.empty(0)
        self.outputs: dict[str, np.ndarray] = {}
        self._rows = 0

    def start(self, t: float, system: System) -> None:
        self._instances = system.instance_outputs()
        self._names = [contract.column(name, n) for name, names, _ in self._instances for n in names]
        self._block = np.empty((min(self.BLOCK, self.n_steps + 1), 1 + len(self._names)))  # column 0: time
        self._filled = 0
        self._file = tempfile.TemporaryFile(prefix="usv-cosim-recording-")
        self._broken = False  # a write of the recording failed: it records no more
        self._record(t)

    def after_step(self, t, step_index, system, step_wall_times) -> None:
        self._record(t)

    def _record(self, t: float) -> None:
        row = self._block[self._filled]
        row[0] = t
        j = 1
        for _, _, outputs in self._instances:
            n = len(outputs)
            row[j:j + n] = outputs
            j += n
        self._filled += 1
        self._rows += 1
        if self._filled == len(self._block):
            self._flush()

    def _flush(self) -> None:
        if self._broken:
            return
        block = self._block[: self._filled]
        with self._writing():
            self._file.write(block.tobytes())
        self._filled = 0  # recorded, also if the sink fails (finish() then records no row twice)
        if self.sink is not None:
            self.sink(self._names, block[:, 0], block[:, 1:])

    def finish(self) -> None:
        if not hasattr(self, "_file"):
            return  # the run failed before initialisation ended: nothing recorded
        try:
            self._flush()
            if self._broken:  # raised already: the master frees the instances after finish()
                return
            with self._writing():
                self._file.flush()
            data = (np.asarray(np.memmap(self._file, dtype=float, mode="r", shape=(self._rows, 1 + len(self._names))))
                    if self._rows else np.empty((0, 1 + len(self._names))))
        finally:
            with contextlib.suppress(OSError):  # a failed write raised already; its rows are lost
                self._file.close()  # the mapping keeps the (unlinked) file until the arrays are freed
            del self._file, self._block
        self.time = data[:, 0]
        self.outputs = {name: data[:, j + 1] for j, name in enumerate(self._names)}

    @contextlib.contextmanager
    def _writing(self):
        """An OSError writing the recording (in TMPDIR) as an OutputError saying where and why."""
        try:
            yield
        except OSError as exc:
            self._broken = True
            raise OutputError(f"cannot write the run's recording into {tempfile.gettempdir()!r}: "
                              f"{scratch.tmpdir_problem(exc)}") from None


class Progress(Observer):
    """A tqdm progress bar that appears after 2 s of wall time, only on a terminal."""

    def __init__(self, n_steps: int, label: str):
        self._bar = tqdm(total=n_steps, desc=label, unit="step", delay=2.0, leave=False,
                         disable=not sys.stderr.isatty(), mininterval=0.5)

    def after_step(self, t, step_index, system, step_wall_times) -> None:
        self._bar.update(1)

    def finish(self) -> None:
        self._bar.close()

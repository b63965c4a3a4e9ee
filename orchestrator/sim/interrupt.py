"""Ctrl-C (SIGINT) as a stop between two steps: `StopOnInterrupt`.

A KeyboardInterrupt raised wherever the signal lands would hit the FMUs' own Python code
(pythonfmu reports it as fmi2Fatal, a failure of the FMU) or skip writing the results. So,
while a `StopOnInterrupt` is entered (in the main thread; elsewhere signals cannot be
handled and it does nothing), the first SIGINT only sets `requested`; the observer raises
Interrupted at the next communication point, after the recorder has seen it, and the
master frees the instances as after any error. A second SIGINT raises Interrupted at once.
A process that ignores SIGINT (started in the background) keeps ignoring it.
"""
from __future__ import annotations

import signal
import threading

from orchestrator.errors import Interrupted
from orchestrator.sim.hooks import Observer, System


class StopOnInterrupt(Observer):
    """Context manager and observer: `with StopOnInterrupt() as stop:` ... pass `stop` to the
    master among its observers (after the recorder); `stop.check(t)` raises at a safe point
    of other work."""

    def __init__(self):
        self.requested = False
        self._previous = None

    def __enter__(self) -> StopOnInterrupt:
        if threading.current_thread() is threading.main_thread():
            previous = signal.getsignal(signal.SIGINT)
            if previous is not signal.SIG_IGN:
                self._previous = previous
                signal.signal(signal.SIGINT, self._handle)
        return self

    def __exit__(self, *exc) -> None:
        if self._previous is not None:
            signal.signal(signal.SIGINT, self._previous)
            self._previous = None

    def _handle(self, signum, frame) -> None:
        if self.requested:
            raise Interrupted("interrupted twice: stopped at once")
        self.requested = True
        outer = getattr(self._previous, "__self__", None)
        if isinstance(outer, StopOnInterrupt):  # a nested guard (a run of a compare): both stop
            outer.requested = True

    def check(self, t: float) -> None:
        """Raise Interrupted if a SIGINT came, saying the time t (s) reached."""
        if self.requested:
            raise Interrupted(f"interrupted (SIGINT) at t = {t:g} s")

    def start(self, t: float, system: System) -> None:
        self.check(t)

    def after_step(self, t, step_index, system, step_wall_times) -> None:
        self.check(t)

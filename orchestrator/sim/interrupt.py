"""Ctrl-C (SIGINT) and SIGTERM (what `timeout`, CI cancellation, systemd and `docker stop`
send) as a stop between two steps: `StopOnInterrupt`.

A KeyboardInterrupt raised wherever the signal lands would hit the FMUs' own Python code
(pythonfmu reports it as fmi2Fatal, a failure of the FMU) or skip writing the results. So,
while a `StopOnInterrupt` is entered (in the main thread; elsewhere signals cannot be
handled and it does nothing), the first SIGINT or SIGTERM only sets `requested` (and
`reason`, the signal's name); the observer raises Interrupted at the next communication
point, after the recorder has seen it, and the master frees the instances as after any
error. A second one raises Interrupted at once. A process that ignores a signal (SIGINT:
started in the background) keeps ignoring it.
"""
from __future__ import annotations

import signal
import threading

SIGNALS = (signal.SIGINT, signal.SIGTERM)

from orchestrator.errors import Interrupted
from orchestrator.sim.hooks import Observer, System


class StopOnInterrupt(Observer):
    """Context manager and observer: `with StopOnInterrupt() as stop:` ... pass `stop` to the
    master among its observers (after the recorder); `stop.check(t)` raises at a safe point
    of other work."""

    def __init__(self):
        self.requested = False
        self.reason, self.signum = "SIGINT", signal.SIGINT  # the signal that came (the first of two)
        self._previous: dict[int, object] = {}

    def __enter__(self) -> StopOnInterrupt:
        if threading.current_thread() is threading.main_thread():
            for signum in SIGNALS:
                previous = signal.getsignal(signum)
                if previous is not signal.SIG_IGN:
                    self._previous[signum] = previous
                    signal.signal(signum, self._handle)
        return self

    def __exit__(self, *exc) -> None:
        for signum, previous in self._previous.items():
            signal.signal(signum, previous)
        self._previous = {}

    def _handle(self, signum, frame) -> None:
        if self.requested:
            raise Interrupted(f"interrupted twice ({self.reason}, then {signal.Signals(signum).name}): stopped at once",
                              signum=self.signum)
        self.requested, self.reason, self.signum = True, signal.Signals(signum).name, signum
        outer = getattr(self._previous.get(signum), "__self__", None)
        if isinstance(outer, StopOnInterrupt):  # a nested guard (a run of a compare): both stop
            outer.requested, outer.reason, outer.signum = True, self.reason, self.signum

    def check(self, t: float) -> None:
        """Raise Interrupted if a SIGINT or SIGTERM came, saying the time t (s) reached."""
        if self.requested:
            raise Interrupted(f"interrupted ({self.reason}) at t = {t:g} s", signum=self.signum)

    def start(self, t: float, system: System) -> None:
        self.check(t)

    def after_step(self, t, step_index, system, step_wall_times) -> None:
        self.check(t)

"""A minimal fmpy host for one built FMU instance: used by the FMU tests and benchmarks.

It is not the orchestrator (that lives in `orchestrator/`); it only instantiates, sets
variables by name, steps, and keeps the FMU's log messages.

Each instance has its own logger callback, which lives as long as the Instance, and no
fmpy logger proxy: the proxy keeps one callback per process (the last registered), so an
instance could log through the callback of another, already collected one, and it formats
the message as a printf format with arguments, which pythonfmu passes none of (a "%s" in
a message reads a missing argument: fmus/_fmi.py doubles every "%" for such hosts).
"""
from __future__ import annotations

from pathlib import Path

from fmpy import calloc, extract, free, read_model_description
from fmpy.fmi2 import (fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE, fmi2CallbackFunctions,
                       fmi2CallbackLoggerTYPE)

from orchestrator.fmu import FMU2GuardedSlave

STATUS = ["OK", "WARNING", "DISCARD", "ERROR", "FATAL", "PENDING"]


class Instance:
    """One FMU instance in this process.

    fmu: path of the .fmu; name: instance name; unzip_dir: an extracted copy to share
    between instances (extracted to a temporary folder if None). `messages` collects
    (status label, text) of every log message.
    """

    def __init__(self, fmu: str | Path, name: str, unzip_dir: str | None = None):
        self.md = read_model_description(str(fmu))
        self.unzip_dir = unzip_dir or extract(str(fmu))
        self.variables = {v.name: v for v in self.md.modelVariables}
        self.messages: list[tuple[str, str]] = []
        self._callbacks = fmi2CallbackFunctions()
        self._callbacks.logger = fmi2CallbackLoggerTYPE(self._log)
        self._callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        self._callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        self.slave = FMU2GuardedSlave(guid=self.md.guid, unzipDirectory=self.unzip_dir,
                                      modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName=name)
        self.slave.instantiate(callbacks=self._callbacks, loggingOn=True)

    def _log(self, env, instance, status, category, message):
        label = STATUS[status] if 0 <= status < len(STATUS) else str(status)
        # the message is a printf format; our FMUs double every "%" and pass no arguments
        self.messages.append((label, message.decode("utf-8", "replace").replace("%%", "%")))

    def vr(self, name: str) -> int:
        if name not in self.variables:
            raise KeyError(f"{self.md.modelName} has no variable {name!r}")
        return self.variables[name].valueReference

    def set(self, **values) -> None:
        """Set variables by name, each with the setter of its declared type."""
        for name, value in values.items():
            kind = self.variables[name].type if name in self.variables else None
            if kind == "Boolean":
                self.slave.setBoolean([self.vr(name)], [bool(value)])
            elif kind == "String":
                self.slave.setString([self.vr(name)], [str(value)])
            elif kind == "Integer":
                self.slave.setInteger([self.vr(name)], [int(value)])
            else:
                self.slave.setReal([self.vr(name)], [float(value)])

    def get(self, *names: str) -> list:
        """Values of the named variables, in order."""
        out = []
        for name in names:
            kind = self.variables[name].type if name in self.variables else None
            if kind == "Integer":
                out += self.slave.getInteger([self.vr(name)])
            elif kind == "Boolean":
                out += [bool(b) for b in self.slave.getBoolean([self.vr(name)])]
            elif kind == "String":
                out += [s.decode() for s in self.slave.getString([self.vr(name)])]
            else:
                out += self.slave.getReal([self.vr(name)])
        return out

    def initialize(self, start_time: float = 0.0, **parameters) -> None:
        """setupExperiment, set `parameters`, enter and exit initialisation mode."""
        self.slave.setupExperiment(startTime=start_time)
        self.slave.enterInitializationMode()
        self.set(**parameters)
        self.slave.exitInitializationMode()

    def step(self, t: float, h: float) -> None:
        self.slave.doStep(currentCommunicationPoint=t, communicationStepSize=h)

    def close(self) -> None:
        """terminate (if possible) and free the instance; nothing after an fmi2Fatal (FMI 2.0 sec. 2.1.3)."""
        if self.slave.fatal:
            return
        try:
            self.slave.terminate()
        finally:
            self.slave.freeInstance()

"""Test support: one instance of a native FMU (FMI 2.0 or 3.0, CS or ME) under fmpy, with its
log kept, and the Python plant run the tests compare it with."""
from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import numpy as np
from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Model, FMU2Slave, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE
from fmpy.fmi2 import fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE
from fmpy import calloc, free
from fmpy.fmi3 import FMU3Model, FMU3Slave

from fmus.build import ensure_built as ensure_python_built
from fmus.host import Instance
from fmus.native_build import ensure_built

ROOT = Path(__file__).resolve().parents[1]
BUILD = ROOT / "build" / "fmus"
STATE = ["x", "y", "psi", "u", "v", "r"]
CASE1_DISTURBANCE = dict(dist_u_bias=5.0, dist_u_amp=5.0, dist_u_omega=0.2, dist_v_bias=1.0, dist_v_amp=1.0,
                         dist_v_omega=0.2, dist_r_bias=5.0, dist_r_amp=5.0, dist_r_omega=0.2)
STATUS = ["OK", "WARNING", "DISCARD", "ERROR", "FATAL"]

__all__ = ["FMICallException", "NativeInstance", "native_fmus", "python_plant_run", "STATE", "CASE1_DISTURBANCE"]


def native_fmus() -> dict[int, Path]:
    """{FMI version: path} of the native USVPlant, built if not current."""
    built = ensure_built(BUILD / "native", ["USVPlant"])
    return {version: built["USVPlant", version] for version in (2, 3)}


@lru_cache(maxsize=None)
def _unzipped(fmu: str) -> str:
    return extract(fmu)


class NativeInstance:
    """One instance; `messages` collects (status label, text). interface: "cs" or "me"."""

    def __init__(self, fmu: Path, interface: str = "cs", name: str = "plant", logging_on: bool = True):
        self.md = read_model_description(str(fmu))
        self.version = int(self.md.fmiVersion[0])
        self.interface = interface
        self.variables = {v.name: v for v in self.md.modelVariables}
        self.messages: list[tuple[str, str]] = []
        kind = self.md.modelExchange if interface == "me" else self.md.coSimulation
        args = dict(unzipDirectory=_unzipped(str(fmu)), modelIdentifier=kind.modelIdentifier, instanceName=name)
        if self.version == 2:
            cls = FMU2Model if interface == "me" else FMU2Slave
            self.fmu = cls(guid=self.md.guid, **args)
            self._callbacks = fmi2CallbackFunctions()
            self._callbacks.logger = fmi2CallbackLoggerTYPE(self._log2)
            self._callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
            self._callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
            self.fmu.instantiate(callbacks=self._callbacks, loggingOn=logging_on)
        else:
            cls = FMU3Model if interface == "me" else FMU3Slave
            self.fmu = cls(guid=self.md.guid, **args)
            self.fmu.instantiate(loggingOn=logging_on, logMessage=self._log3)
        self.time = 0.0

    def _log2(self, env, instance, status, category, message):
        self.messages.append((STATUS[status], message.decode().replace("%%", "%")))

    def _log3(self, env, status, category, message):
        self.messages.append((STATUS[status], message.decode()))

    def errors(self) -> list[str]:
        return [m for s, m in self.messages if s == "ERROR"]

    def vr(self, name: str) -> int:
        return self.variables[name].valueReference

    # the fmpy accessor of each variable type, by FMI version
    SETTERS = {"Real": "setReal", "Integer": "setInteger", "Boolean": "setBoolean", "String": "setString",
               "Float64": "setFloat64", "Int32": "setInt32"}

    def set(self, **values) -> None:
        """Set variables by name; all Reals in one call (as hosts do), the others one by one."""
        reals = {n: float(v) for n, v in values.items() if self.variables[n].type in ("Real", "Float64")}
        if reals:
            getattr(self.fmu, "setReal" if self.version == 2 else "setFloat64")([self.vr(n) for n in reals],
                                                                                list(reals.values()))
        for name, value in values.items():
            kind = self.variables[name].type
            if name not in reals:
                getattr(self.fmu, self.SETTERS[kind])([self.vr(name)], [value])

    def get(self, *names) -> list:
        """Values by name: Reals as floats, Integers as ints, Booleans as bools, Strings as str."""
        if all(self.variables[n].type in ("Real", "Float64") for n in names):
            vrs = [self.vr(n) for n in names]
            return list(self.fmu.getReal(vrs) if self.version == 2 else self.fmu.getFloat64(vrs))
        out = []
        for name in names:
            kind = self.variables[name].type
            value = getattr(self.fmu, self.SETTERS[kind].replace("set", "get"))([self.vr(name)])[0]
            out.append(bool(value) if kind == "Boolean" else value.decode() if isinstance(value, bytes) else value)
        return out

    def initialize(self, **parameters) -> None:
        if self.version == 2:
            self.fmu.setupExperiment(startTime=0.0)
            self.fmu.enterInitializationMode()
        else:
            self.fmu.enterInitializationMode(startTime=0.0)
        self.set(**parameters)
        self.fmu.exitInitializationMode()
        if self.interface == "me":
            if self.version == 2:
                self.fmu.newDiscreteStates()
            else:
                self.fmu.updateDiscreteStates()
            self.fmu.enterContinuousTimeMode()

    def step(self, t: float, h: float) -> None:
        self.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=h)

    def close(self) -> None:
        try:
            self.fmu.terminate()
        except FMICallException:
            pass
        self.fmu.freeInstance()


def states_after(fmu: Path, h: float, T: float, tau=(10.0, 1.0), version_interface="cs", **params) -> np.ndarray:
    """The native CS plant's state after T with steps h."""
    p = NativeInstance(fmu, version_interface)
    try:
        p.initialize(**params)
        p.set(tau_u=tau[0], tau_r=tau[1])
        for k in range(int(round(T / h))):
            p.step(k * h, h)
        return np.array(p.get(*STATE))
    finally:
        p.close()


@lru_cache(maxsize=None)
def python_plant_run(h: float, T: float, tau=(10.0, 1.0), params: tuple = ()) -> np.ndarray:
    """The Python plant's state after T with steps h (params: tuple of (name, value))."""
    fmu = ensure_python_built(BUILD, ["USVPlant"])["USVPlant"]
    p = Instance(fmu, "python_plant", _unzipped(str(fmu)))
    try:
        p.initialize(**dict(params))
        p.set(tau_u=tau[0], tau_r=tau[1])
        for k in range(int(round(T / h))):
            p.step(k * h, h)
        return np.array(p.get(*STATE))
    finally:
        p.close()

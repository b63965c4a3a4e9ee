"""What both FMU classes share on top of pythonfmu 0.7's `Fmi2Slave`.

- Variables with units: pythonfmu's `Real` has no unit attribute, so `UnitReal` adds one
  and `FmuBase.to_xml` writes the matching `UnitDefinitions` (SI base-unit exponents).
- `ModelStructure/InitialUnknowns`: pythonfmu lists only `Outputs`; FMI 2.0 (section
  2.2.8) also wants every output with initial="calculated" in `InitialUnknowns`, which
  `fmpy validate` checks. `FmuBase.to_xml` adds them.
- Exception safety: in pythonfmu 0.7 a Python exception escaping a callback makes the C
  wrapper answer fmi2Fatal and release the instance twice; the entry module that
  fmus/build.py generates pins the instance first (see SAFE_PRELUDE there). `do_step`
  never raises (it logs and returns False, which the wrapper answers with fmi2Discard);
  initialisation errors and mistyped get/set calls raise (fmi2Fatal). The state
  (de)serialisers, called on the class where nothing can be pinned, never raise: a
  failure becomes a `_BadState` that `_set_fmu_state` refuses with its message.
- FMU state: `_get_fmu_state` returns a deep copy of everything the subclass lists in
  `_snapshot()`; serialisation is pickle (the controller state holds numpy arrays and
  OSQP warm starts, which JSON, pythonfmu's default, cannot carry).
"""
from __future__ import annotations

import copy
import math
import pickle
from xml.etree.ElementTree import Element, SubElement

from pythonfmu import Boolean, Fmi2Causality, Fmi2Initial, Fmi2Slave, Fmi2Variability, Integer, Real, String
from pythonfmu.enums import Fmi2Status

# Exponents of the SI base units (kg, m, s, rad) of every unit the FMUs use.
UNITS: dict[str, dict[str, int]] = {
    "N": {"kg": 1, "m": 1, "s": -2},
    "N.m": {"kg": 1, "m": 2, "s": -2},
    "m": {"m": 1},
    "rad": {"rad": 1},
    "m/s": {"m": 1, "s": -1},
    "m/s2": {"m": 1, "s": -2},
    "rad/s": {"rad": 1, "s": -1},
    "rad/m": {"rad": 1, "m": -1},
    "kg": {"kg": 1},
    "kg.m2": {"kg": 1, "m": 2},
    "kg/s": {"kg": 1, "s": -1},
    "kg.m2/s": {"kg": 1, "m": 2, "s": -1},
    "s": {"s": 1},
    "1/s": {"s": -1},
}


class UnitReal(Real):
    """A pythonfmu `Real` that writes `unit="..."` and a start value that round-trips.

    pythonfmu writes start values with 16 significant digits, which does not round-trip
    every double (pi/2 comes back one ulp off); repr() gives the shortest exact form.
    """

    def __init__(self, name: str, unit: str | None = None, **kwargs):
        if unit is not None and unit not in UNITS:
            raise ValueError(f"unit {unit!r} of {name!r} is not defined in fmus._fmi.UNITS; add it there")
        super().__init__(name, **kwargs)
        self.unit = unit

    def to_xml(self) -> Element:
        node = super().to_xml()
        real = node.find("Real")
        if self.start is not None:
            real.set("start", repr(float(self.start)))
        if self.unit is not None:
            real.set("unit", self.unit)
        return node


class FmuBase(Fmi2Slave):
    """Variable registration, XML fixes, input checks and state handling for our FMUs."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.time = 0.0

    # -- variables ------------------------------------------------------------------
    def _real(self, name, value, causality, description, unit=None, variability=None, setter=None):
        """Register a Real attribute `name` with its start value (unit: a key of UNITS).

        setter: called with the new value instead of plain attribute assignment.
        """
        setattr(self, name, float(value))
        if variability is None:
            variability = Fmi2Variability.fixed if causality == Fmi2Causality.parameter else Fmi2Variability.continuous
        initial = Fmi2Initial.calculated if causality == Fmi2Causality.output else None
        self.register_variable(UnitReal(name, unit=unit, causality=causality, variability=variability,
                                        initial=initial, description=description, setter=setter))

    def _integer(self, name, value, causality, description):
        setattr(self, name, int(value))
        variability = Fmi2Variability.fixed if causality == Fmi2Causality.parameter else Fmi2Variability.discrete
        initial = Fmi2Initial.calculated if causality == Fmi2Causality.output else None
        self.register_variable(Integer(name, causality=causality, variability=variability,
                                       initial=initial, description=description))

    def _string(self, name, value, description):
        setattr(self, name, str(value))
        self.register_variable(String(name, causality=Fmi2Causality.parameter,
                                      variability=Fmi2Variability.fixed, description=description))

    def _parameter_values(self) -> dict:
        """{name: value} of every parameter."""
        return {v.name: v.getter() for v in self.vars.values() if v.causality == Fmi2Causality.parameter}

    # -- modelDescription.xml -------------------------------------------------------
    def to_xml(self, model_options=dict()) -> Element:
        root = super().to_xml(model_options)
        used = sorted({v.unit for v in self.vars.values() if isinstance(v, UnitReal) and v.unit})
        if used:
            definitions = Element("UnitDefinitions")
            for name in used:
                unit = SubElement(definitions, "Unit", name=name)
                SubElement(unit, "BaseUnit", {k: str(e) for k, e in UNITS[name].items()})
            # FMI 2.0 order: CoSimulation, UnitDefinitions, TypeDefinitions, LogCategories, ...
            index = list(root).index(root.find("CoSimulation")) + 1
            root.insert(index, definitions)
        structure = root.find("ModelStructure")
        unknowns = [i + 1 for i, v in enumerate(self.vars.values())
                    if v.causality == Fmi2Causality.output and v.initial == Fmi2Initial.calculated]
        if unknowns:
            node = SubElement(structure, "InitialUnknowns")
            for index in unknowns:
                SubElement(node, "Unknown", index=str(index))
        return root

    # -- checks and logging ---------------------------------------------------------
    def log(self, msg: str, status: Fmi2Status = Fmi2Status.ok, category: str | None = None, debug=None) -> None:
        """pythonfmu's `log` with every "%" doubled: FMI 2.0 (sec. 2.1.5) makes the message a
        printf format, and a host that formats it (fmpy's logger proxy, libcosim) reads a
        missing argument for every "%s" in it (a crash)."""
        super().log(msg.replace("%", "%%"), status, category, debug)

    def _error(self, message: str) -> None:
        self.log(message, Fmi2Status.error)

    def _nonfinite_inputs(self, time: float) -> str | None:
        """A message naming the first input that is NaN or inf at `time`, or None."""
        inputs = self.__dict__.get("_input_names")
        if inputs is None:
            inputs = self._input_names = [v.name for v in self.vars.values() if v.causality == Fmi2Causality.input]
        for name in inputs:
            value = getattr(self, name)
            if not math.isfinite(value):
                return (f"{self.instance_name}: input {name} = {value} at t = {time:.6g} s is not finite; "
                        "check the connected output")
        return None

    def _fail_initialisation(self, message: str) -> None:
        """Log `message` as an error and raise so that the host gets a non-OK status."""
        self._error(message)
        raise ValueError(message.replace("%", "%%"))  # its text goes into pythonfmu's fmi2Fatal message

    # -- value access ---------------------------------------------------------------
    # pythonfmu's get_/set_real check every variable's type on every call; these look the
    # accessors up in tables built once (the FMI overhead per step is a benchmark figure).
    # A bad call (a value reference of another type) is logged and raised (fmi2Fatal).
    def _accessors(self, kind: type) -> tuple[dict, dict]:
        tables = self.__dict__.setdefault("_accessor_tables", {})
        if kind not in tables:
            chosen = {vr: v for vr, v in self.vars.items() if isinstance(v, kind)}
            tables[kind] = ({vr: v.getter for vr, v in chosen.items()},
                            {vr: v.setter for vr, v in chosen.items() if v.setter is not None})
        return tables[kind]

    def _bad_access(self, what: str, vrs, exc: Exception):
        self._error(f"{self.instance_name}: {what} of value references {list(vrs)} failed: {exc!r} "
                    "(not variables of that type, or not settable)")
        return exc

    def get_real(self, vrs):
        getters = self._accessors(Real)[0]
        try:
            return [float(getters[vr]()) for vr in vrs]
        except Exception as exc:
            raise self._bad_access("get_real", vrs, exc)

    def set_real(self, vrs, values):
        setters = self._accessors(Real)[1]
        try:
            for vr, value in zip(vrs, values):
                setters[vr](value)
        except Exception as exc:
            raise self._bad_access("set_real", vrs, exc)

    def get_integer(self, vrs):
        getters = self._accessors(Integer)[0]
        try:
            return [int(getters[vr]()) for vr in vrs]
        except Exception as exc:
            raise self._bad_access("get_integer", vrs, exc)

    def set_integer(self, vrs, values):
        setters = self._accessors(Integer)[1]
        try:
            for vr, value in zip(vrs, values):
                setters[vr](value)
        except Exception as exc:
            raise self._bad_access("set_integer", vrs, exc)

    def get_boolean(self, vrs):
        getters = self._accessors(Boolean)[0]
        try:
            return [bool(getters[vr]()) for vr in vrs]
        except Exception as exc:
            raise self._bad_access("get_boolean", vrs, exc)

    def set_boolean(self, vrs, values):
        setters = self._accessors(Boolean)[1]
        try:
            for vr, value in zip(vrs, values):
                setters[vr](bool(value))
        except Exception as exc:
            raise self._bad_access("set_boolean", vrs, exc)

    def get_string(self, vrs):
        getters = self._accessors(String)[0]
        try:
            return [str(getters[vr]()) for vr in vrs]
        except Exception as exc:
            raise self._bad_access("get_string", vrs, exc)

    def set_string(self, vrs, values):
        setters = self._accessors(String)[1]
        try:
            for vr, value in zip(vrs, values):
                setters[vr](value)
        except Exception as exc:
            raise self._bad_access("set_string", vrs, exc)

    # -- FMU state ------------------------------------------------------------------
    def _snapshot(self) -> dict:
        """Everything that determines the future outputs; subclasses extend it."""
        return {"vars": {v.name: v.getter() for v in self.vars.values()}, "time": self.time}

    def _restore(self, snapshot: dict) -> None:
        for v in self.vars.values():
            if v.setter is not None:
                v.setter(snapshot["vars"][v.name])
        self.time = snapshot["time"]

    def _get_fmu_state(self) -> dict:
        return copy.deepcopy(self._snapshot())

    def _set_fmu_state(self, state: dict) -> None:
        if isinstance(state, _BadState):
            self._error(f"{self.instance_name}: {state.problem}")
            raise ValueError(state.problem)
        # the host may restore the same state again: never hand out the stored objects
        self._restore(copy.deepcopy(state))

    @staticmethod
    def _fmu_state_to_bytes(state: dict) -> bytes:
        try:
            return pickle.dumps(state, protocol=pickle.HIGHEST_PROTOCOL)
        except Exception as exc:  # must not raise (module docstring)
            return pickle.dumps(_BadState(f"the FMU state could not be serialised ({exc!r})"))

    @staticmethod
    def _fmu_state_from_bytes(data: bytes) -> dict:
        try:
            return pickle.loads(data)
        except Exception as exc:  # must not raise (module docstring)
            return _BadState(f"the serialised FMU state ({len(data)} bytes) is not one of this FMU "
                             f"({exc!r}); pass bytes from fmi2SerializeFMUstate of the same FMU")


class _BadState:
    """Stands for an FMU state that failed to (de)serialise; `problem` says why."""

    def __init__(self, problem: str):
        self.problem = problem

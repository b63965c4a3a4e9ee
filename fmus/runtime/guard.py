"""The FMI 2.0 co-simulation layer both FMU classes share, on top of pythonfmu 0.7's `Fmi2Slave`.

- Variables with units: pythonfmu's `Real` has no unit attribute, so `UnitReal` adds one
  and `FmuBase.to_xml` writes the matching `UnitDefinitions` (SI base-unit exponents).
- Enumerations: pythonfmu has none, so `Enumeration` is an `Integer` at run time (FMI 2.0
  accesses an Enumeration with fmi2Get/SetInteger) that writes `<Enumeration declaredType>`,
  and `FmuBase.to_xml` writes its `SimpleType` in `TypeDefinitions`; a value that is not an
  item is refused when it is set.
- `ModelStructure/InitialUnknowns`: pythonfmu lists only `Outputs`; FMI 2.0 (section
  2.2.8) also wants every output with initial="calculated" in `InitialUnknowns`, which
  `fmpy validate` checks. `FmuBase.to_xml` adds them.
- No exception leaves a callback. pythonfmu 0.7 answers fmi2Fatal to one and releases the
  instance twice (fmus/build/python.py); short of that it answers fmi2OK to every call but doStep,
  whose False it answers with fmi2Discard. So every callback catches, logs at Error status
  and leaves the instance as it was; a refused call other than doStep is also reported by
  the next doStep, which answers fmi2Discard naming it (so a host that reads no log still
  stops), and a failed initialisation makes every doStep answer fmi2Discard with its reason.
- The FMI 2.0 state machine (sec. 4.2.4) is checked on every call: setupExperiment before
  enterInitializationMode, exitInitializationMode only in initialisation mode, doStep only
  after it, a fixed parameter set only before it ends, an output never set, and each doStep
  starting where the last one ended (t = t_prev + h_prev, t and h finite, h > 0).
- FMU state: `_get_fmu_state` returns a deep copy of `_snapshot()`; `_set_fmu_state` checks a
  state's structure against the instance's own and rolls back if restoring fails. Serialized
  states use the envelope of fmus/runtime/fmu_state.py (magic, version, GUID, model, lengths, CRC)
  around a data-only payload: no pickle, nothing in the bytes can run code.
- The GUID is derived from the class's module name, which carries the hash of the FMU's
  sources (fmus/build/python.py): it changes with the sources and the instance knows it.
"""
from __future__ import annotations

import copy
import functools
import math
import uuid
from xml.etree.ElementTree import Element, SubElement

from pythonfmu import Boolean, Fmi2Causality, Fmi2Initial, Fmi2Slave, Fmi2Variability, Integer, Real, String
from pythonfmu.enums import Fmi2Status

from . import fmu_state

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

# Phases of the FMI 2.0 co-simulation state machine (sec. 4.2.4) the FMUs track.
INSTANTIATED = "instantiated (not initialised)"
INITIALISATION = "in initialisation mode"
STEPPING = "in step mode"
TERMINATED = "terminated"
FAILED = "failed"
# Relative tolerance on "t = t_prev + h_prev": hosts compute t as k h or as a sum of steps,
# which differ by a few ulps from the FMU's t_prev + h_prev, never by 1e-9 of a step.
TIME_TOLERANCE = 1e-9
# The FMI types: (pythonfmu class, conversion of a value, the answer to a refused get).
KINDS = {"Real": (Real, float, math.nan), "Integer": (Integer, int, 0), "Boolean": (Boolean, bool, False),
         "String": (String, str, "")}
FMI_CALLS = {"setup_experiment": "fmi2SetupExperiment", "enter_initialization_mode": "fmi2EnterInitializationMode",
             "exit_initialization_mode": "fmi2ExitInitializationMode", "do_step": "fmi2DoStep",
             "terminate": "fmi2Terminate", "_get_fmu_state": "fmi2GetFMUstate",
             "_set_fmu_state": "fmi2SetFMUstate"}


class Refusal(Exception):
    """A call the FMU refuses; the message names the call, the variable and the rule."""


class UnitReal(Real):
    """A pythonfmu `Real` that writes `unit="..."` and a start value that round-trips.

    pythonfmu writes start values with 16 significant digits, which does not round-trip
    every double (pi/2 comes back one ulp off); repr() gives the shortest exact form.
    """

    def __init__(self, name: str, unit: str | None = None, **kwargs):
        if unit is not None and unit not in UNITS:
            raise ValueError(f"unit {unit!r} of {name!r} is not defined in fmus.runtime.guard.UNITS; add it there")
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


class Enumeration(Integer):
    """A pythonfmu `Integer` written as an FMI 2.0 Enumeration of the type `declared_type`,
    whose items are `items` ({name: value})."""

    def __init__(self, name: str, declared_type: str, items: dict[str, int], **kwargs):
        super().__init__(name, **kwargs)
        self.declared_type, self.items = declared_type, dict(items)

    def to_xml(self) -> Element:
        node = super().to_xml()
        typed = node.find("Integer")
        typed.tag = "Enumeration"
        typed.set("declaredType", self.declared_type)
        return node

    def problem(self, value: int) -> str | None:
        """Why `value` is not an item of the type (listing the items), or None."""
        if value in self.items.values():
            return None
        return f"{value} is not an item of {self.declared_type}; use one of {item_list(self.items)}"


def shown(value) -> str:
    """repr(value) for a message, a long one cut to its start and its length (the host's log
    line would cut it, and with it what the message says after it)."""
    text = repr(value)
    return text if len(text) <= 80 else f"{text[:60]}... ({len(value) if isinstance(value, str) else len(text)} characters)"


def item_list(items: dict[str, int]) -> str:
    """"1 (proposed), 2 (method_I), ...": the items of an Enumeration for messages."""
    return ", ".join(f"{value} ({name})" for name, value in items.items())


def _callback(default=None):
    """Decorator of an FMI callback: nothing it raises reaches pythonfmu's C wrapper.

    A `Refusal` is logged as it is, anything else with the call's name; both are kept for
    the next doStep to report (`FmuBase._unreported`, unless the call is doStep, whose
    `default` False reports it), and the callback returns `default`. That includes a
    KeyboardInterrupt (Ctrl-C while the FMU computes): handing it back to the host from here
    would let it escape (Python raises a pending signal at its next check, which may still
    be in this callback), so it stops the run as a refused step; a host that wants Ctrl-C
    to end a run cleanly handles SIGINT itself between its FMI calls.
    """
    def decorate(method):
        call = FMI_CALLS[method.__name__]

        @functools.wraps(method)
        def guarded(self, *args):
            try:
                return method(self, *args)
            except BaseException as exc:  # noqa: B902 -- the point: nothing escapes
                self._caught(call, exc, report_later=call != "fmi2DoStep")
                return default
        return guarded
    return decorate


class FmuBase(Fmi2Slave):
    """FMI 2.0 calls, checks, variable registration, XML fixes and state handling.

    Subclasses register their variables and implement the model through these hooks:
    `_on_setup(start_time)`, `_on_exit_initialisation()` (raise ValueError naming a bad
    parameter), `_on_set(name)` after a parameter changed, `_check_set(name, value)` (a
    problem or None), `_on_step(t, h)` (raise to refuse the step), `_snapshot`/`_restore`.
    """

    arrays_in_state = False  # True if the state holds numpy values (fmu_state.decode)

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.guid = self.model_guid()
        self.time = 0.0
        self._phase = INSTANTIATED
        self._experiment_set = False
        self._failure: str | None = None  # why the instance cannot step (phase FAILED), a sentence
        self._unreported: list[str] = []  # refused calls since the last doStep, which reports them
        self._tables: dict | None = None

    @classmethod
    def model_guid(cls) -> str:
        """The GUID of the model description: a name-based UUID of the class's module and name."""
        return str(uuid.uuid5(uuid.NAMESPACE_URL, f"usv-cosim:{cls.__module__}.{cls.__qualname__}"))

    # -- variables ------------------------------------------------------------------
    def _real(self, name, value, causality, description, unit=None, variability=None):
        """Register a Real attribute `name` with its start value (unit: a key of UNITS)."""
        setattr(self, name, float(value))
        if variability is None:
            variability = Fmi2Variability.fixed if causality == Fmi2Causality.parameter else Fmi2Variability.continuous
        initial = Fmi2Initial.calculated if causality == Fmi2Causality.output else None
        self.register_variable(UnitReal(name, unit=unit, causality=causality, variability=variability,
                                        initial=initial, description=description))

    def _integer(self, name, value, causality, description):
        setattr(self, name, int(value))
        variability = Fmi2Variability.fixed if causality == Fmi2Causality.parameter else Fmi2Variability.discrete
        initial = Fmi2Initial.calculated if causality == Fmi2Causality.output else None
        self.register_variable(Integer(name, causality=causality, variability=variability,
                                       initial=initial, description=description))

    def _enumeration(self, name, declared_type, items, value, description):
        """Register a fixed Enumeration parameter `name` of type `declared_type` ({item name:
        value}), starting at the item named `value`; the attribute holds the item's value."""
        setattr(self, name, items[value])
        self.register_variable(Enumeration(name, declared_type, items, causality=Fmi2Causality.parameter,
                                           variability=Fmi2Variability.fixed, description=description))

    def _boolean(self, name, value, description):
        setattr(self, name, bool(value))
        self.register_variable(Boolean(name, causality=Fmi2Causality.parameter,
                                       variability=Fmi2Variability.fixed, description=description))

    def _string(self, name, value, description):
        setattr(self, name, str(value))
        self.register_variable(String(name, causality=Fmi2Causality.parameter,
                                      variability=Fmi2Variability.fixed, description=description))

    def _parameter_values(self) -> dict:
        """{name: value} of every parameter."""
        return {v.name: getattr(self, v.name) for v in self.vars.values() if v.causality == Fmi2Causality.parameter}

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
        types = {v.declared_type: v.items for v in self.vars.values() if isinstance(v, Enumeration)}
        if types:
            definitions = Element("TypeDefinitions")
            for type_name, items in types.items():
                enumeration = SubElement(SubElement(definitions, "SimpleType", name=type_name), "Enumeration")
                for item, value in items.items():
                    SubElement(enumeration, "Item", name=item, value=str(value))
            anchor = root.find("UnitDefinitions")
            anchor = root.find("CoSimulation") if anchor is None else anchor
            root.insert(list(root).index(anchor) + 1, definitions)
        structure = root.find("ModelStructure")
        unknowns = [i + 1 for i, v in enumerate(self.vars.values())
                    if v.causality == Fmi2Causality.output and v.initial == Fmi2Initial.calculated]
        if unknowns:
            node = SubElement(structure, "InitialUnknowns")
            for index in unknowns:
                SubElement(node, "Unknown", index=str(index))
        return root

    # -- logging --------------------------------------------------------------------
    def log(self, msg: str, status: Fmi2Status = Fmi2Status.ok, category: str | None = None, debug=None) -> None:
        """pythonfmu's `log` with every "%" doubled: FMI 2.0 (sec. 2.1.5) makes the message a
        printf format, and a host that formats it (fmpy's logger proxy, libcosim) reads a
        missing argument for every "%s" in it (a crash)."""
        super().log(msg.replace("%", "%%"), status, category, debug)

    def _error(self, message: str) -> None:
        self.log(message, Fmi2Status.error)

    def _caught(self, call: str, exc: BaseException, report_later: bool = True) -> None:
        """Log what a callback raised and keep it for the next doStep to report (see `_callback`)."""
        message = str(exc) if isinstance(exc, Refusal) else f"{self.instance_name}: {call} failed: {exc!r}"
        try:
            self._error(message)
            if report_later:
                self._unreported.append(message)
        except BaseException:  # noqa: B902 -- e.g. MemoryError while logging: still nothing escapes
            pass

    # -- FMI calls ------------------------------------------------------------------
    def _require(self, call: str, *phases: str, rule: str) -> None:
        if self._phase not in phases:
            state = self._failure if self._phase == FAILED else f"the instance is {self._phase}"
            raise Refusal(f"{self.instance_name}: {call} refused: {rule} (FMI 2.0 sec. 4.2.4), and {state}")

    @_callback()
    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        self._require("fmi2SetupExperiment", INSTANTIATED, rule="it is allowed once, right after fmi2Instantiate")
        if not math.isfinite(start_time):
            raise Refusal(f"{self.instance_name}: fmi2SetupExperiment refused: startTime = {start_time} is not finite")
        self.time = float(start_time)
        self._experiment_set = True
        self._on_setup(self.time)

    @_callback()
    def enter_initialization_mode(self):
        self._require("fmi2EnterInitializationMode", INSTANTIATED, rule="it follows fmi2SetupExperiment")
        if not self._experiment_set:
            raise Refusal(f"{self.instance_name}: fmi2EnterInitializationMode refused: call fmi2SetupExperiment "
                          "first (FMI 2.0 sec. 4.2.4: it sets the start time)")
        self._enter(INITIALISATION)

    @_callback()
    def exit_initialization_mode(self):
        self._require("fmi2ExitInitializationMode", INITIALISATION, rule="it ends fmi2EnterInitializationMode")
        try:
            self._on_exit_initialisation()
        except Exception as exc:
            why = "invalid parameter" if isinstance(exc, (ValueError, TypeError, OSError)) else \
                f"initialisation failed ({type(exc).__name__})"
            self._failure = f"the initialisation failed: {why}: {exc}"
            self._enter(FAILED)
            self._error(f"{self.instance_name}: fmi2ExitInitializationMode: {why}: {exc}; every fmi2DoStep will "
                        "answer fmi2Discard")
            return
        self._enter(STEPPING)

    @_callback(default=False)
    def do_step(self, current_time, step_size):
        t, h = float(current_time), float(step_size)
        if self._phase == FAILED:
            self._unreported = []  # this refusal says more than any of them
            raise Refusal(f"{self.instance_name}: fmi2DoStep at t = {t:.6g} s refused: {self._failure}")
        self._require("fmi2DoStep", STEPPING, rule="doStep follows fmi2ExitInitializationMode")
        if self._unreported:
            earlier, self._unreported = self._unreported, []
            self._error(f"{self.instance_name}: fmi2DoStep at t = {t:.6g} s refused once for {len(earlier)} earlier "
                        f"refused call(s) since the last step; the first: {earlier[0]}")
            return False
        if not (math.isfinite(t) and math.isfinite(h) and h > 0):
            raise Refusal(f"{self.instance_name}: fmi2DoStep(currentCommunicationPoint = {t}, communicationStepSize = "
                          f"{h}) refused: both must be finite and the step size > 0")
        if abs(t - self.time) > TIME_TOLERANCE * max(abs(t), h):
            raise Refusal(f"{self.instance_name}: fmi2DoStep at currentCommunicationPoint = {t:.9g} s refused: the "
                          f"last step ended at {self.time:.9g} s and time must go on from there (t = t_prev + h_prev); "
                          "restore an FMU state to go back")
        problem = self._nonfinite_inputs(t)
        if problem:
            raise Refusal(problem)
        try:
            self._on_step(t, h)
        except Refusal:
            raise
        except Exception as exc:
            raise Refusal(f"{self.instance_name}: fmi2DoStep at t = {t:.6g} s failed: {type(exc).__name__}: {exc}") \
                from exc
        self.time = t + h
        return True

    @_callback()
    def terminate(self):
        self._enter(TERMINATED)

    def _enter(self, phase: str) -> None:
        self._phase = phase
        self._tables = None

    def _nonfinite_inputs(self, time: float) -> str | None:
        """A message naming the first input that is NaN or inf at `time`, or None."""
        inputs = self.__dict__.get("_input_names")
        if inputs is None:
            inputs = self._input_names = [v.name for v in self.vars.values() if v.causality == Fmi2Causality.input]
        for name in inputs:
            value = getattr(self, name)
            if not math.isfinite(value):
                return (f"{self.instance_name}: fmi2DoStep at t = {time:.6g} s refused: input {name} = {value} is not "
                        "finite; check the connected output")
        return None

    # -- hooks (defaults: nothing to do) --------------------------------------------
    def _on_setup(self, start_time: float) -> None:
        pass

    def _on_exit_initialisation(self) -> None:
        pass

    def _on_set(self, name: str) -> None:
        pass

    def _check_set(self, name: str, value) -> str | None:
        return None

    def _on_step(self, t: float, h: float) -> None:
        raise NotImplementedError

    # -- value access: one getter and one setter for the four types ----------------
    def _access_tables(self) -> dict:
        """{FMI type: ({vr: name} readable, {vr: name} settable now, {vr: why not settable now})}.

        Built once per phase (a dict lookup per value: the FMI overhead per step is a benchmark figure).
        """
        if self._tables is None:
            tables = {}
            for type_name, (kind, _, _) in KINDS.items():
                readable, settable, refused = {}, {}, {}
                for vr, var in self.vars.items():
                    if isinstance(var, kind):
                        readable[vr] = var.name
                        why = self._why_not_settable(var)
                        if why is None:
                            settable[vr] = var.name
                        else:
                            refused[vr] = why
                tables[type_name] = (readable, settable, refused)
            self._tables = tables
        return self._tables

    def _why_not_settable(self, var) -> str | None:
        """The FMI 2.0 rule (sec. 4.2.4, table of fmi2SetXXX) that forbids setting `var` now, or None."""
        if var.causality == Fmi2Causality.output:
            return "an output is set by the FMU only"
        if self._phase in (TERMINATED, FAILED):
            return f"the instance is {self._phase}"
        if var.causality == Fmi2Causality.parameter and self._phase == STEPPING \
                and var.variability != Fmi2Variability.tunable:
            return (f"{var.name} is a {var.variability.name} parameter: it can be set only before "
                    "fmi2ExitInitializationMode (only tunable parameters and inputs can change during the run)")
        return None

    def _describe(self, vr) -> str:
        var = self.vars.get(vr)
        if var is None:
            return f"value reference {vr} (no variable has it)"
        return f"{var.name} (value reference {vr}, {type(var).__name__})"

    def _get(self, type_name: str, vrs):
        """One value per value reference, always (pythonfmu reads exactly that many)."""
        convert, placeholder = KINDS[type_name][1:]
        try:
            readable = self._access_tables()[type_name][0]
            return [convert(getattr(self, readable[vr])) for vr in vrs]
        except BaseException:  # noqa: B902 -- e.g. a value reference of another type: refuse it, answer the rest
            out, bad = [], []
            try:
                for vr in vrs:
                    try:
                        out.append(convert(getattr(self, readable[vr])))
                    except Exception:
                        out.append(placeholder)
                        bad.append(self._describe(vr))
            except BaseException:  # noqa: B902 -- nothing escapes
                out = [placeholder] * len(vrs)
            self._caught(f"fmi2Get{type_name}", Refusal(
                f"{self.instance_name}: fmi2Get{type_name} of {', '.join(bad) or 'the values'} refused: not a "
                f"{type_name} variable (use the call of its type); answered {placeholder!r}"))
            return out

    def _set(self, type_name: str, vrs, values) -> None:
        try:
            _, settable, refused = self._access_tables()[type_name]
            convert = KINDS[type_name][1]
            changes = []
            for vr, value in zip(vrs, values):  # check every value first: a refused call changes nothing
                name = settable.get(vr)
                if name is None:
                    why = refused.get(vr, f"not a {type_name} variable (use the call of its type)")
                    raise Refusal(f"{self.instance_name}: fmi2Set{type_name} of {self._describe(vr)} = {shown(value)} "
                                  f"refused: {why}; the value stays {self._current(vr)}")
                value = convert(value)
                if self.vars[vr].causality == Fmi2Causality.parameter:
                    problem = self.vars[vr].problem(value) if isinstance(self.vars[vr], Enumeration) else None
                    problem = problem or self._check_set(name, value)
                    if problem:
                        raise Refusal(f"{self.instance_name}: fmi2Set{type_name} of {name} = {shown(value)} refused: "
                                      f"{problem}; the value stays {shown(getattr(self, name))}")
                changes.append((name, value, self.vars[vr].causality == Fmi2Causality.parameter))
            for name, value, is_parameter in changes:
                setattr(self, name, value)
                if is_parameter:
                    self._on_set(name)
        except BaseException as exc:  # noqa: B902 -- the point: nothing escapes
            self._caught(f"fmi2Set{type_name}", exc)

    def _current(self, vr) -> str:
        var = self.vars.get(vr)
        return shown(getattr(self, var.name)) if var is not None else "unset"

    # the names pythonfmu's C wrapper calls
    get_real, set_real = functools.partialmethod(_get, "Real"), functools.partialmethod(_set, "Real")
    get_integer, set_integer = functools.partialmethod(_get, "Integer"), functools.partialmethod(_set, "Integer")
    get_boolean, set_boolean = functools.partialmethod(_get, "Boolean"), functools.partialmethod(_set, "Boolean")
    get_string, set_string = functools.partialmethod(_get, "String"), functools.partialmethod(_set, "String")

    # -- FMU state ------------------------------------------------------------------
    def _snapshot(self) -> dict:
        """Everything that determines the future outputs; subclasses extend it."""
        return {"vars": {v.name: getattr(self, v.name) for v in self.vars.values()}, "time": self.time,
                "phase": self._phase, "experiment_set": self._experiment_set, "failure": self._failure}

    def _restore(self, snapshot: dict) -> None:
        """Set the instance to `snapshot` (checked by `_check_snapshot`); subclasses extend it."""
        for name, value in snapshot["vars"].items():
            setattr(self, name, value)
        self.time = snapshot["time"]
        self._experiment_set, self._failure = snapshot["experiment_set"], snapshot["failure"]
        self._enter(snapshot["phase"])

    def _check_snapshot(self, snapshot) -> None:
        """Raise ValueError unless `snapshot` has the structure of this instance's snapshots.

        Values that are None on either side match anything (e.g. before and after the first
        step); subclasses check what depends on the parameters in `_restore`.
        """
        check_like(snapshot, self._snapshot(), "state")
        if snapshot["phase"] not in (INSTANTIATED, INITIALISATION, STEPPING, TERMINATED, FAILED):
            raise ValueError(f"state.phase = {snapshot['phase']!r} is not a phase")
        if not math.isfinite(snapshot["time"]):
            raise ValueError(f"state.time = {snapshot['time']} is not finite")

    @_callback()
    def _get_fmu_state(self):
        return copy.deepcopy(self._snapshot())

    @_callback()
    def _set_fmu_state(self, state):
        problem = state.problem if isinstance(state, _BadState) else None
        if problem is None:
            backup = copy.deepcopy(self._snapshot())
            try:
                self._check_snapshot(state)
                self._restore(copy.deepcopy(state))  # the host may restore the same state again
                return
            except Exception as exc:
                problem = f"the state does not fit this instance ({exc}); nothing was changed"
                try:
                    self._restore(backup)
                except Exception as again:
                    self._failure = f"fmi2SetFMUstate failed and so did the rollback ({again!r})"
                    self._enter(FAILED)
                    problem = f"the state does not fit this instance ({exc}), and the instance is lost: {again!r}"
        raise Refusal(f"{self.instance_name}: fmi2SetFMUstate refused: {problem}")

    # Called on the class by pythonfmu (no instance to log to): they never raise, a failure
    # becomes a _BadState that fmi2SetFMUstate refuses with its message.
    @classmethod
    def _fmu_state_to_bytes(cls, state) -> bytes:
        try:
            if isinstance(state, _BadState):
                raise ValueError(state.problem)
            return fmu_state.pack(cls.model_guid(), cls.__name__, fmu_state.encode(state))
        except BaseException:  # noqa: B902 -- bytes that every deserialiser refuses
            return b""

    @classmethod
    def _fmu_state_from_bytes(cls, data: bytes):
        try:
            payload = fmu_state.unpack(data, cls.model_guid(), cls.__name__)
            return fmu_state.decode(payload, cls.arrays_in_state)
        except BaseException as exc:  # noqa: B902 -- must not raise (above)
            return _BadState(f"the serialized state ({len(data)} bytes) is not one of this FMU: {exc}; "
                             "pass bytes from fmi2SerializeFMUstate of the same FMU build")


class _BadState:
    """Stands for an FMU state that failed to (de)serialise; `problem` says why."""

    def __init__(self, problem: str):
        self.problem = problem


def check_like(value, template, where: str) -> None:
    """Raise ValueError unless `value` has the structure and types of `template`.

    dicts: the same keys; lists and tuples: the same type and length; numpy arrays: the
    same dtype and shape; other values: the same type. None on either side matches anything.
    """
    if value is None or template is None:
        return
    if type(value) is not type(template):
        raise ValueError(f"{where} is a {type(value).__name__}, expected a {type(template).__name__}")
    if isinstance(template, dict):
        if value.keys() != template.keys():
            raise ValueError(f"{where} has the keys {sorted(value)}, expected {sorted(template)}")
        for key in template:
            check_like(value[key], template[key], f"{where}.{key}")
    elif isinstance(template, (list, tuple)):
        if len(value) != len(template):
            raise ValueError(f"{where} has {len(value)} entries, expected {len(template)}")
        for i, (a, b) in enumerate(zip(value, template)):
            check_like(a, b, f"{where}[{i}]")
    elif hasattr(template, "dtype") and hasattr(template, "shape"):  # a numpy array or scalar
        if value.dtype != template.dtype or value.shape != template.shape:
            raise ValueError(f"{where} is {value.dtype}{list(value.shape)}, expected "
                             f"{template.dtype}{list(template.shape)}")

"""Instantiate/fail/free cycles of pythonfmu FMUs in one process must not corrupt memory.

pythonfmu 0.7 releases the instance, its class and its log queue twice after a Python
exception escapes a callback (fmi2Fatal), and the module namespace once per instantiation;
`fmus.build.entry_module_source` balances both. A refcount underflow crashes the process
only later (typically in the garbage collector), so the cycles run in a subprocess and the
test also checks that the reference counts of the slave classes and their module
namespaces never fall below their value after the first cycle.
"""
from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

from fmus.build.python import entry_module_source, ensure_built

REPO = Path(__file__).resolve().parents[1]
BUILD = REPO / "build" / "fmus"
CYCLES = 8

RAISER = '''
from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real


class Raiser(Fmi2Slave):
    """Raises in doStep from t >= fail_at; in setupExperiment if fail_at < 0."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.fail_at, self.y = 0.2, 0.0
        self.register_variable(Real("fail_at", causality=Fmi2Causality.parameter,
                                    variability=Fmi2Variability.tunable))
        self.register_variable(Real("y", causality=Fmi2Causality.output))

    def do_step(self, current_time, step_size):
        if current_time >= self.fail_at - 1e-9:
            raise RuntimeError(f"raised at t = {current_time:.2f}")
        self.y = current_time + step_size
        return True
'''
# An exception that passes two wrapped methods (Nested.do_step calls _Base.do_step).
NESTED = RAISER.replace("class Raiser(Fmi2Slave)", "class _Base(Fmi2Slave)") + '''

class Nested(_Base):
    """doStep through _Base.do_step."""

    def do_step(self, current_time, step_size):
        return super().do_step(current_time, step_size)
'''

# Run in a fresh interpreter: argv = fmu directory, number of cycles. Prints one line per
# cycle: the refcounts of every slave class loaded so far and of their module namespaces.
DRIVER = r'''
import gc, math, sys
import fmpy
from orchestrator.fmi import Instance

folder, cycles = sys.argv[1], int(sys.argv[2])
fmus = {name: f"{folder}/{name}.fmu" for name in ("Raiser", "Nested", "USVPlant", "USVController")}
dirs = {name: fmpy.extract(path) for name, path in fmus.items()}


def fatal(call):
    try:
        call()
    except Exception:
        return True
    return False


def cycle(i):
    for name in ("Raiser", "Nested"):
        inst = Instance(fmus[name], f"{name}{i}", dirs[name])
        inst.slave.check_calls = False  # this host reaches the FMU whatever the state
        inst.initialize()
        t, failed = 0.0, False
        while not failed:
            failed = fatal(lambda: inst.step(t, 0.1))
            t += 0.1
        assert t > 0.2 and inst.slave.fatal, "no fmi2Fatal, or before fail_at"
        # hosts that ignore FMI 2.0's "no call after fmi2Fatal" (inst.close() follows it)
        if i % 2:
            fatal(inst.slave.terminate)
        inst.slave.freeInstance()
    plant = Instance(fmus["USVPlant"], f"plant{i}", dirs["USVPlant"])
    plant.initialize(tau_u=1.0)
    plant.step(0.0, 0.1)
    state = plant.slave.getFMUstate()
    plant.step(0.1, 0.1)
    plant.slave.setFMUstate(state)
    data = plant.slave.serializeFMUstate(state)
    plant.slave.freeFMUstate(state)
    restored = plant.slave.deSerializeFMUstate(data)
    plant.slave.setFMUstate(restored)
    plant.slave.freeFMUstate(restored)
    garbage = plant.slave.deSerializeFMUstate(b"not a serialized state")
    plant.slave.setFMUstate(garbage)  # refused with an error log (our FMUs never answer Fatal)
    assert "fmi2SetFMUstate refused" in plant.messages[-1][1], "garbage state was accepted"
    plant.slave.freeFMUstate(garbage)
    assert fatal(lambda: plant.step(0.1, 0.1)), "the refusal was not reported by the next doStep"
    plant.slave.terminate()
    plant.slave.freeInstance()
    ctrl = Instance(fmus["USVController"], f"ctrl{i}", dirs["USVController"])
    ctrl.slave.check_calls = False
    file = ctrl.vr("trajectory_file")
    assert math.isnan(ctrl.slave.getReal([file])[0]), "getReal of a String was answered"
    ctrl.slave.terminate()
    ctrl.slave.freeInstance()
    gc.collect()


for i in range(cycles):
    cycle(i)
    counts = []
    for module in list(sys.modules.values()):
        for obj in list(vars(module).values()) if module else ():
            if isinstance(obj, type) and obj.__name__ in ("Raiser", "Nested", "USVPlant", "USVController") \
                    and obj.__module__ == module.__name__:
                counts.append((obj.__name__, sys.getrefcount(obj), sys.getrefcount(vars(module))))
    print(sorted(counts), flush=True)
print("ok")
'''


# Hosts that follow FMI 2.0 (no call after fmi2Fatal) survive a pythonfmu FMU built without
# the exception guard (a user's FMU): Unguarded.fmu, failed through both hosts.
HOSTS_DRIVER = r'''
import gc, math, sys
from orchestrator.fmi import Instance
from orchestrator.runner import run_scenario
from orchestrator.spec.scenario import parse_scenario

path, cycles = sys.argv[1], int(sys.argv[2])
scenario = {"name": "fatal", "experiment": {"stop_time": 1.0, "step_size": 0.1},
            "fmus": [{"name": "a", "fmu": path}], "connections": []}
for i in range(cycles):
    inst = Instance(path, f"u{i}")
    inst.initialize()
    try:
        inst.step(0.0, 0.1)
        inst.step(0.1, 0.1)
        inst.step(0.2, 0.1)
    except Exception:
        pass
    assert inst.slave.fatal, "no fmi2Fatal"
    inst.close()
    result = run_scenario(parse_scenario(scenario))
    assert result.status == "failed" and "raised at t = 0.20" in result.error, result.error
    gc.collect()
print("ok")
'''


@pytest.fixture(scope="module")
def fmu_dir(tmp_path_factory) -> Path:
    """A folder holding Raiser.fmu, Nested.fmu (built from entry_module_source) and the built-in FMUs."""
    from pythonfmu import FmuBuilder

    folder = tmp_path_factory.mktemp("lifecycle_fmus")
    for name, path in ensure_built(BUILD).items():
        (folder / f"{name}.fmu").write_bytes(path.read_bytes())
    for name in ("Raiser", "Nested"):
        script = folder / f"{name}.py"
        script.write_text(entry_module_source(RAISER if name == "Raiser" else NESTED))
        FmuBuilder.build_FMU(script, dest=folder)
    return folder


def test_fatal_cycles_neither_crash_nor_underflow_reference_counts(fmu_dir):
    run = subprocess.run([sys.executable, "-X", "faulthandler", "-c", DRIVER, str(fmu_dir), str(CYCLES)],
                         cwd=REPO, capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, f"exit {run.returncode}\n{run.stdout[-2000:]}\n{run.stderr[-4000:]}"
    lines = run.stdout.splitlines()
    assert lines[-1] == "ok" and len(lines) == CYCLES + 1
    counts = [ast.literal_eval(line) for line in lines[:-1]]
    assert {name for name, _, _ in counts[0]} == {"Raiser", "Nested", "USVPlant", "USVController"}
    # pythonfmu 0.7 leaks a few references per instantiation (the class's __mro__ list), so
    # counts may grow; a count that falls below its value after the first cycle is a release
    # of a reference never taken: the underflow that frees live objects.
    for later in counts[1:]:
        for (name, cls, namespace), (_, cls0, namespace0) in zip(later, counts[0]):
            assert cls >= cls0 and namespace >= namespace0, f"{name}: reference counts fell: {counts}"


def test_hosts_make_no_call_after_fatal(tmp_path):
    from pythonfmu import FmuBuilder

    script = tmp_path / "Unguarded.py"
    script.write_text("import ctypes\nctypes.pythonapi.Py_IncRef(ctypes.py_object(globals()))\n" + RAISER)
    fmu = FmuBuilder.build_FMU(script, dest=tmp_path)
    run = subprocess.run([sys.executable, "-X", "faulthandler", "-c", HOSTS_DRIVER, str(fmu), str(CYCLES)],
                         cwd=REPO, capture_output=True, text=True, timeout=600)
    assert run.returncode == 0 and run.stdout.strip() == "ok", \
        f"exit {run.returncode}\n{run.stdout[-2000:]}\n{run.stderr[-4000:]}"


# FMI 2.0 (sec. 2.1.5): a log message is a printf format. fmpy's logger proxy (the master's
# logger) formats it; an undoubled "%s" would read a missing argument and crash.
PERCENT_DRIVER = r'''
import sys
from orchestrator.runner import run_scenario
from orchestrator.spec.scenario import parse_scenario

name = "%s%s%s%s%s%s%s%s%n"
scenario = {"name": "percent", "experiment": {"stop_time": 0.2, "step_size": 0.1}, "connections": [],
            "fmus": [{"name": "c", "fmu": sys.argv[1], "parameters": {
                "trajectory_kind": "waypoints", "trajectory_file": name,
                **dict.fromkeys(("x", "y", "psi", "u", "v", "r"), 0.0)}}]}
result = run_scenario(parse_scenario(scenario))
assert result.status == "failed" and f"trajectory_file = {name!r} does not exist" in result.error, result.error
print("ok")
'''


def test_percent_signs_in_fmu_messages_reach_a_formatting_host_intact():
    controller = ensure_built(BUILD, ["USVController"])["USVController"]
    run = subprocess.run([sys.executable, "-X", "faulthandler", "-c", PERCENT_DRIVER, str(controller)],
                         cwd=REPO, capture_output=True, text=True, timeout=600)
    assert run.returncode == 0 and run.stdout.strip() == "ok", \
        f"exit {run.returncode}\n{run.stdout[-2000:]}\n{run.stderr[-4000:]}"


def _exec_entry(body: str) -> dict:
    """Execute an entry module like pythonfmu does on first import (globals is locals)."""
    namespace = {"__name__": "entry_under_test"}
    exec(compile(entry_module_source(body), "entry_under_test.py", "exec"), namespace)
    return namespace


def test_entry_module_pins_once_per_escaping_exception():
    namespace = _exec_entry(NESTED)
    nested = namespace["Nested"](instance_name="n", resources=".")
    nested.fail_at = 0.0
    before = [sys.getrefcount(o) for o in (nested, type(nested), nested.log_queue)]
    with pytest.raises(RuntimeError, match="raised at t = 0.00"):
        nested.do_step(0.0, 0.1)
    after = [sys.getrefcount(o) for o in (nested, type(nested), nested.log_queue)]
    assert [a - b for a, b in zip(after, before)] == [1, 1, 1]
    assert nested.do_step.__wrapped__ is not None  # the wrapper keeps the method findable
    assert nested.setup_experiment(0.0, None, None) is None  # no exception: nothing pinned
    assert [sys.getrefcount(o) for o in (nested, type(nested), nested.log_queue)] == after


def test_entry_module_pins_nothing_for_an_exception_caught_inside_a_callback():
    namespace = _exec_entry(NESTED + '''

class Catching(_Base):
    def do_step(self, current_time, step_size):
        try:
            return super().do_step(current_time, step_size)
        except RuntimeError:
            return False
''')
    catching = namespace["Catching"](instance_name="c", resources=".")
    catching.fail_at = 0.0
    before = [sys.getrefcount(o) for o in (catching, type(catching), catching.log_queue)]
    assert catching.do_step(0.0, 0.1) is False
    assert [sys.getrefcount(o) for o in (catching, type(catching), catching.log_queue)] == before


def test_entry_module_takes_one_namespace_reference_per_execution():
    namespace = _exec_entry("x = 1\n")
    count = sys.getrefcount(namespace)
    exec(compile(entry_module_source("x = 1\n"), "entry_under_test.py", "exec"), namespace, {})
    assert sys.getrefcount(namespace) == count + 1

"""Both USVPlants, the Python one and the native one (FMI 2.0 co-simulation), accept and refuse the
same parameter sets, naming the same parameter and the same rule: the limits of the one declaration
(fmus/models/usv_plant.py), checked by fmus/runtime/plant_fmu.py's loop and by the generated C validator.

Seeded random sets of one to three parameters, each value drawn in its range, at an edge of a
limit (the bound and the doubles next to it), out of range, or NaN/+-inf, set before
fmi2ExitInitializationMode; then, for the sets both accept, one tunable parameter set while
running. `-s` prints the counts.
"""
from __future__ import annotations

import json
import math
import random
import re
import shutil
import subprocess
import sys
import textwrap
from collections import Counter
from pathlib import Path

import pytest
from fmpy import extract
from fmpy.fmi1 import FMICallException

from fmu_support import BUILD, ROOT, native_fmus
from fmus.build.python import ensure_built
from fmus.models import usv_plant as declared
from orchestrator.fmi import Instance

SETS = 300
SEED = 20260
PARAMETERS = [v for v in declared.VARIABLES if v.causality == "parameter"]
TUNABLE = [v for v in PARAMETERS if v.variability == "tunable"]
NAMED = re.compile(r"parameter (\w+) = \S+(?: at t = \S+ s)? (must be [<>]=? \S+ \([^)]*\)|is not finite)")


@pytest.fixture(scope="module")
def plants() -> dict[str, str]:
    """{"python" | "native": the extracted FMU}."""
    python = ensure_built(BUILD, ["USVPlant"])["USVPlant"]
    return {"python": extract(str(python)), "native": extract(str(native_fmus()[2]))}


def draw_value(rng: random.Random, var) -> tuple[str, float]:
    """(category, value) for `var`: in range, edge, out of range or not finite."""
    kind = rng.choice(("in range", "edge", "out of range", "not finite"))
    bounds = [limit.bound for limit in var.limits]
    if kind == "not finite":
        return kind, rng.choice((math.nan, math.inf, -math.inf))
    if kind == "edge" and bounds:
        bound = rng.choice(bounds)
        return kind, rng.choice((bound, math.nextafter(bound, -math.inf), math.nextafter(bound, math.inf)))
    if kind == "out of range" and bounds:  # every plant limit is a lower bound
        return kind, min(bounds) - rng.choice((1e-300, 1e-9, 1.0, 1e6))
    if kind in ("edge", "out of range"):  # no limit: the extremes of the doubles are in range
        return kind, rng.choice((-1.0, 1.0)) * rng.choice((0.0, 5e-324, 1e308, math.ulp(1.0)))
    scale = var.start or 1.0
    return kind, abs(scale) * rng.uniform(0.01, 100.0) * (1.0 if bounds else rng.choice((-1.0, 1.0)))


def verdict(messages) -> tuple[str, str] | None:
    """(parameter, rule) of the first logged error naming a parameter, None if none was logged."""
    for label, text in messages:
        if label == "ERROR":
            found = NAMED.search(text)
            assert found, f"an error that names no parameter and rule: {text}"
            return found.group(1), found.group(2)
    return None


def initialise(unzipped: str, name: str, values: dict) -> tuple[Instance, tuple[str, str] | None]:
    """An instance given `values` (one fmi2SetReal, in the order of the declaration) before
    fmi2ExitInitializationMode, and the verdict of both calls."""
    p = Instance(unzipped, name, unzipped)
    p.slave.setupExperiment(startTime=0.0)
    p.slave.enterInitializationMode()
    vrs = [p.vr(v.name) for v in PARAMETERS if v.name in values]
    try:
        p.slave.setReal(vrs, [values[v.name] for v in PARAMETERS if v.name in values])
        p.slave.exitInitializationMode()
    except FMICallException:
        pass  # the native plant answers Error; the log says why
    return p, verdict(p.messages)


def running_set(p: Instance, name: str, value: float) -> tuple[str, str] | None:
    p.messages.clear()
    try:
        p.slave.setReal([p.vr(name)], [value])
    except FMICallException:
        pass
    return verdict(p.messages)


def test_both_plants_accept_and_refuse_the_same_parameter_sets_naming_the_same_parameter(plants):
    rng = random.Random(SEED)
    counts: Counter = Counter()
    for k in range(SETS):
        chosen = rng.sample(PARAMETERS, rng.randint(1, 3))
        drawn = {v.name: draw_value(rng, v) for v in chosen}
        values = {name: value for name, (_, value) in drawn.items()}
        tunable = rng.choice(TUNABLE)
        later = draw_value(rng, tunable)[1]
        outcomes = {}
        for side, unzipped in plants.items():
            p, initial = initialise(unzipped, f"{side}_{k}", values)
            try:
                outcomes[side] = (initial, None if initial else running_set(p, tunable.name, later))
            finally:
                p.close()
        assert outcomes["python"] == outcomes["native"], (values, tunable.name, later, outcomes)
        initial, running = outcomes["python"]
        counts["refused at initialisation" if initial else "accepted"] += 1
        if not initial:
            counts["then refused while running" if running else "then accepted while running"] += 1
        counts.update(f"value {kind}" for kind, _ in drawn.values())
    print(f"\n{SETS} parameter sets, both plants alike: {dict(sorted(counts.items()))}")
    assert counts["accepted"] > 30 and counts["refused at initialisation"] > 30
    assert counts["then refused while running"] > 5 and counts["then accepted while running"] > 5


def test_every_limited_parameter_is_refused_by_both_just_past_its_bound(plants):
    """Each declared limit at initialisation, one double past its bound: both name it and the rule."""
    for var in PARAMETERS:
        for limit in var.limits:
            if limit.phase == "running":
                continue
            past = math.nextafter(limit.bound, -math.inf if limit.op.startswith(">") else math.inf)
            if limit.op in ("<", ">"):
                past = limit.bound  # a strict bound is itself out of range
            rule = f"must be {limit.op} {limit.bound:g} ({limit.why})"
            for side, unzipped in plants.items():
                p, found = initialise(unzipped, side, {var.name: past})
                p.close()
                assert found == (var.name, rule), (side, var.name, past)


def test_a_state_with_an_actuator_lost_while_running_restores_in_both(plants):
    """Restoring checks the running limits (tau_u_max = 0 allowed), as setting it does."""
    for side, unzipped in plants.items():
        p, found = initialise(unzipped, side, {})
        try:
            assert found is None
            assert running_set(p, "tau_u_max", 0.0) is None
            state = p.slave.getFMUstate()
            p.slave.doStep(0.0, 0.1)
            p.slave.setFMUstate(state)
            assert verdict(p.messages) is None, (side, list(p.messages))
            assert p.get("tau_u_max") == [0.0]
            p.slave.freeFMUstate(state)
        finally:
            p.close()


NEW_PARAMETER = """
VARIABLES = VARIABLES + (
    Variable("lag", "parameter", "fixed", "s", 0.5, "a new parameter", (Limit(">", 0.0, "a lag"),)),)
"""
PROBE = """
import json, sys
from fmpy.fmi1 import FMICallException
from fmus.build.native import NativeModel, build_one
from fmus.runtime.plant_fmu import USVPlant
from orchestrator.fmi import Instance

python = USVPlant(instance_name="probe")
python.lag = -1.0
fmu = build_one(NativeModel("USVPlant"), 2, __import__("pathlib").Path(sys.argv[1]))
native = Instance(fmu, "native")
native.slave.setupExperiment(startTime=0.0)
native.slave.enterInitializationMode()
native_start = native.get("lag")
native.set(lag=-1.0)
try:
    native.slave.exitInitializationMode()
except FMICallException:
    pass
native.close()
print(json.dumps({"python": python._invalid_parameter(), "python_start": USVPlant(instance_name="p").lag,
                  "native": [m for s, m in native.messages if s == "ERROR"], "native_start": native_start}))
"""


def test_a_new_parameter_with_a_range_is_one_line_of_the_declaration(tmp_path):
    """In a copy of fmus/ with one line added to the declaration, both plants have the parameter
    and refuse a value out of its range with the same message."""
    shutil.copytree(ROOT / "fmus", tmp_path / "fmus", ignore=shutil.ignore_patterns("__pycache__"))
    with open(tmp_path / "fmus" / "models" / "usv_plant.py", "a") as declaration:
        declaration.write(NEW_PARAMETER)
    result = subprocess.run([sys.executable, "-c", textwrap.dedent(PROBE), str(tmp_path / "out")], cwd=tmp_path,
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    got = json.loads(result.stdout.splitlines()[-1])
    assert got["python_start"] == 0.5 and got["native_start"] == [0.5]
    assert got["python"] == "parameter lag = -1 must be > 0 (a lag)"  # the value as C's %g writes it
    assert any(got["python"] in m for m in got["native"]), got["native"]

"""Fixtures shared by the test modules: `test_fmus`, small pythonfmu FMUs built once per
test process in a temporary folder.

- Toy{Plant,Controller}: the contract's variable names (and the controller's required
  parameter sample_time) with trivial dynamics, to test the master and the scenario checks
  without the real FMUs.
- OtherUSV: the 3-DOF USV of eq. 1 (the Python plant's right-hand side, Table 1 coefficients)
  with its own variable names, to show a different plant runs through a scenario's mapping table.
- Counter / Echo / Faulty: to test stepping order, recording and failure reporting.
- IntegerEcho: an Integer input and output, to test the type checks of connections.

Also the marker `needs(tool, ...)` of tests/optional_tools.py: such a test is skipped with the
install command where the tool is missing (failed under .ci/run).
"""
from __future__ import annotations

import textwrap
from pathlib import Path

import pytest
from pythonfmu.builder import FmuBuilder

from fmus.build.python import entry_module_source
from optional_tools import missing_reason, require, required

HEADER = """
import math
from pythonfmu import Fmi2Slave, Fmi2Causality as C, Fmi2Variability as V, Real, Integer, String
"""

SOURCES = {
    "ToyPlant": """
class ToyPlant(Fmi2Slave):
    '''Point mass: x' = u cos psi, y' = u sin psi, u' = tau_u - u, r' = tau_r - r.'''
    def __init__(self, **kw):
        super().__init__(**kw)
        for n in ("x", "y", "psi", "u", "v", "r", "tau_du", "tau_dv", "tau_dr"):
            setattr(self, n, 0.0)
            self.register_variable(Real(n, causality=C.output))
        for n in ("tau_u", "tau_r", "x0"):
            setattr(self, n, 0.0)
            self.register_variable(Real(n, causality=C.input if n.startswith("tau") else C.parameter,
                                        variability=V.continuous if n.startswith("tau") else V.tunable))
    def exit_initialization_mode(self):
        self.x = self.x0
    def do_step(self, t, dt):
        self.x += dt * self.u * math.cos(self.psi)
        self.y += dt * self.u * math.sin(self.psi)
        self.psi += dt * self.r
        self.u += dt * (self.tau_u - self.u)
        self.r += dt * (self.tau_r - self.r)
        return True
""",
    "ToyController": """
class ToyController(Fmi2Slave):
    '''Drives x to x_target: tau_u = gain * (x_target - x); counts its steps in `steps`.'''
    def __init__(self, **kw):
        super().__init__(**kw)
        for n in ("x", "y", "psi", "u", "v", "r"):
            setattr(self, n, 0.0)
            self.register_variable(Real(n, causality=C.input))
        for n in ("tau_u", "tau_r", "x_ref", "y_ref", "seen_x"):
            setattr(self, n, 0.0)
            self.register_variable(Real(n, causality=C.output))
        self.gain, self.x_target, self.method, self.steps, self.sample_time = 1.0, 1.0, "proposed", 0, 0.1
        self.register_variable(Real("gain", causality=C.parameter, variability=V.tunable))
        self.register_variable(Real("x_target", causality=C.parameter, variability=V.tunable))
        self.register_variable(String("method", causality=C.parameter, variability=V.tunable))
        self.register_variable(Integer("steps", causality=C.output, variability=V.discrete))
        self.register_variable(Real("sample_time", causality=C.parameter, variability=V.fixed))
    def do_step(self, t, dt):
        self.seen_x = self.x
        self.x_ref, self.y_ref = self.x_target, 0.0
        self.tau_u = self.gain * (self.x_target - self.x)
        self.steps += 1
        return True
""",
    "Counter": """
class Counter(Fmi2Slave):
    '''count = number of doStep calls so far; time = t + dt of the last step.'''
    def __init__(self, **kw):
        super().__init__(**kw)
        self.count, self.time = 0.0, 0.0
        self.register_variable(Real("count", causality=C.output))
        self.register_variable(Real("time", causality=C.output))
    def do_step(self, t, dt):
        self.count += 1.0
        self.time = t + dt
        return True
""",
    "Echo": """
class Echo(Fmi2Slave):
    '''seen = the input `inp` as it was when doStep was called.'''
    def __init__(self, **kw):
        super().__init__(**kw)
        self.inp, self.seen = 0.0, -1.0
        self.register_variable(Real("inp", causality=C.input))
        self.register_variable(Real("seen", causality=C.output))
    def do_step(self, t, dt):
        self.seen = self.inp
        return True
""",
    "IntegerEcho": """
class IntegerEcho(Fmi2Slave):
    '''n_out = the Integer input n as it was when doStep was called.'''
    def __init__(self, **kw):
        super().__init__(**kw)
        self.n, self.n_out = 0, 0
        self.register_variable(Integer("n", causality=C.input, variability=V.discrete))
        self.register_variable(Integer("n_out", causality=C.output, variability=V.discrete))
    def do_step(self, t, dt):
        self.n_out = self.n
        return True
""",
    "Faulty": """
class Faulty(Fmi2Slave):
    '''Raises in doStep from t >= fail_at, in the getter of y once y >= fail_read_at, and in
    the setter of limit for a negative value (pythonfmu then returns an error status).'''
    def __init__(self, **kw):
        super().__init__(**kw)
        self.fail_at, self.fail_read_at, self.y, self._limit = 0.35, 1e9, 0.0, 0.0
        self.register_variable(Real("fail_at", causality=C.parameter, variability=V.tunable))
        self.register_variable(Real("fail_read_at", causality=C.parameter, variability=V.tunable))
        self.register_variable(Real("limit", causality=C.parameter, variability=V.tunable,
                                    getter=lambda: self._limit, setter=self._set_limit))
        self.register_variable(Real("y", causality=C.output, getter=self._get_y))
    def _get_y(self):
        if self.y >= self.fail_read_at - 1e-9:
            raise RuntimeError(f"y unreadable at y={self.y:.2f}")
        return self.y
    def _set_limit(self, value):
        if value < 0:
            raise ValueError(f"limit must be >= 0, got {value}")
        self._limit = value
    def do_step(self, t, dt):
        if t >= self.fail_at - 1e-9:
            raise RuntimeError(f"thruster controller exploded at t={t:.2f}")
        self.y = t + dt
        return True
""",
    "OtherUSV": """
import numpy as np
from scipy.integrate import solve_ivp
from fmus.runtime.plant_fmu import Coefficients, usv_rhs

class OtherUSV(Fmi2Slave):
    '''3-DOF USV of eq. 1 (the Python plant's usv_rhs) with Table 1 coefficients, named its own way:
    outputs north, east, heading, surge, sway, yaw_rate; inputs thrust, moment;
    disturbance current_{surge,sway,yaw} = bias + bias*sin(0.2 t) (the paper's Case I);
    thrust limits thrust_min <= thrust <= thrust_max, moment within +-48.'''
    def __init__(self, **kw):
        super().__init__(**kw)
        self.state = np.zeros(6)
        for n in ("north", "east", "heading", "surge", "sway", "yaw_rate"):
            self.register_variable(Real(n, causality=C.output, getter=self._getter(n)))
        self.thrust, self.moment, self.north0 = 0.0, 0.0, 0.0
        self.bias_surge, self.bias_sway, self.bias_yaw = 5.0, 1.0, 5.0
        self.thrust_min, self.thrust_max = -48.0, 48.0
        self.register_variable(Real("thrust", causality=C.input))
        self.register_variable(Real("moment", causality=C.input))
        for n in ("north0", "bias_surge", "bias_sway", "bias_yaw", "thrust_min", "thrust_max"):
            self.register_variable(Real(n, causality=C.parameter, variability=V.tunable))
    _names = ("north", "east", "heading", "surge", "sway", "yaw_rate")
    def _getter(self, n):
        i = self._names.index(n)
        return lambda: float(self.state[i])
    def exit_initialization_mode(self):
        self.state[0] = self.north0
    def do_step(self, t, dt):
        tu = max(self.thrust_min, min(self.thrust_max, self.thrust)); tr = max(-48.0, min(48.0, self.moment))
        bias = (self.bias_surge, self.bias_sway, self.bias_yaw)
        p = Coefficients(25.8, 33.8, 2.76, 12.0, 17.0, 0.5, *bias, *bias, 0.2, 0.2, 0.2)
        sol = solve_ivp(usv_rhs, (t, t + dt), self.state, args=(p, tu, tr), rtol=1e-8, atol=1e-10)
        self.state = sol.y[:, -1]
        return True
""",
}


def build_fmu(name: str, folder: Path) -> Path:
    """Build the test FMU `name` of SOURCES into folder; returns the .fmu path."""
    folder.mkdir(parents=True, exist_ok=True)
    script = folder / f"{name}.py"
    script.write_text(entry_module_source(HEADER + textwrap.dedent(SOURCES[name])))  # safe under pythonfmu 0.7
    return Path(FmuBuilder.build_FMU(script, dest=folder))


@pytest.fixture(scope="session")
def test_fmus(tmp_path_factory) -> dict[str, Path]:
    """All test FMUs built once per test process: {name: path}."""
    folder = tmp_path_factory.mktemp("test_fmus")
    return {name: build_fmu(name, folder) for name in SOURCES}


def pytest_configure(config):
    config.addinivalue_line("markers", "needs(*tools): the test needs these optional tools of "
                                       "tests/optional_tools.py (skipped with the install command where missing)")
    # pytest-xdist registers its own marker only when it is loaded: `-p no:xdist` runs too
    config.addinivalue_line("markers", "xdist_group(name): tests run in one worker under --dist loadgroup")


def pytest_collection_modifyitems(config, items):
    """A test whose optional tool is missing is skipped as a `skip` marker would (its own file and
    line in the summary); under REQUIRE_ENV, pytest_runtest_setup fails it instead."""
    if required():
        return
    for item in items:
        tools = [tool for mark in item.iter_markers("needs") for tool in mark.args]
        reasons = [f"{tool}: {missing_reason(tool)}" for tool in tools if missing_reason(tool) is not None]
        if reasons:
            item.add_marker(pytest.mark.skip(reason=f"needs {'; '.join(reasons)}"))


def pytest_runtest_setup(item):
    for mark in item.iter_markers("needs"):
        for tool in mark.args:
            require(tool, module_level=False)

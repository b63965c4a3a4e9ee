"""FMI 3.0 and model-exchange units in the master: the native plant (C, fmus/c) as
co-simulation and model exchange, FMI 2.0 and 3.0, next to the Python controller; the
scenario keys `interface` and `relative_tolerance`; FMU states; the event handling of the
model-exchange stepping (orchestrator.fmi.model_exchange.ContinuousTime) on a scripted model.
"""
from __future__ import annotations

import copy
import ctypes
import re
import tomllib
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from fmpy.fmi1 import FMICallException

from fmus.build.native import ensure_built as ensure_native_built
from orchestrator import cli, fmi
from orchestrator.bind import check_scenario
from orchestrator.errors import FMUError, ScenarioError
from orchestrator.fmi import model_exchange
from orchestrator.runner import run_scenario
from orchestrator.spec.scenario import INTERFACES, load_scenario, parse_scenario

REPO = Path(__file__).resolve().parents[1]
SCENARIOS = REPO / "scenarios"
SHORT = 3.0  # s of the closed-loop runs
# variant: bounds of the difference to the Python plant's run (plant columns, all columns)
NATIVE = {"native_fmi2": (1e-8, 1e-8), "native_fmi3": (1e-8, 1e-8),
          "native_me_fmi2": (1e-5, 1e-3), "native_me_fmi3": (1e-5, 1e-3)}
WALL_CLOCK = "controller.solve_time"


@pytest.fixture(scope="module", autouse=True)
def built_fmus():
    """The native plants (built if not current) and the Python FMUs (fail with the fix if absent)."""
    ensure_native_built(fmi.builtin_dir() / "native", ["USVPlant"])
    return [fmi.resolve_fmu(name) for name in ("USVPlant", "USVController", *fmi.NATIVE_FMUS)]


def deviation(run, reference, prefix: str = "") -> float:
    """Largest difference of any recorded value starting with `prefix` (but the wall-clock
    solve time)."""
    assert run.status == "ok", run.error
    assert run.outputs.keys() == reference.outputs.keys()
    return max(float(np.max(np.abs(run.outputs[k] - reference.outputs[k])))
               for k in reference.outputs if k != WALL_CLOCK and k.startswith(prefix))


@pytest.mark.parametrize("case", ["case1_line", "case2_sine"])
def test_the_native_plant_variants_give_the_python_plant_run(case):
    """CS: every value to 1e-8 (m, rad, m/s, N); ME (CVode at relative_tolerance 1e-8): the
    plant's to 1e-5, the controller's commands and estimates (N, N.m) to 1e-3."""
    path = SCENARIOS / f"{case}.toml"
    python = run_scenario(path, "proposed", {"stop_time": SHORT, "t_settle": 0.0})
    for variant, (plant_bound, bound) in NATIVE.items():
        run = run_scenario(path, variant, {"stop_time": SHORT, "t_settle": 0.0})
        assert deviation(run, python, "plant.") < plant_bound and deviation(run, python) < bound, variant


def test_the_model_exchange_tolerance_reaches_the_solver():
    path = SCENARIOS / "case1_line.toml"
    cs = run_scenario(path, "native_fmi3", {"stop_time": SHORT, "t_settle": 0.0})
    tight = deviation(run_scenario(path, "native_me_fmi3", {"stop_time": SHORT, "t_settle": 0.0}), cs, "plant.")
    loose = deviation(run_scenario(path, "native_me_fmi3", {"stop_time": SHORT, "t_settle": 0.0, "plant.relative_tolerance": 1e-3}),
                      cs, "plant.")
    assert tight < 1e-5 and 100 * tight < loose < 1e-1


def short_hil(interface: str):
    """Case II over the impaired link, 2 s, with the native FMI 3.0 plant: the thrust-loss
    event at 0.5 s and a tunable-parameter `set` at 1.0 s (event mode for model exchange)."""
    path = SCENARIOS / "case2_hil.toml"
    data = copy.deepcopy(tomllib.loads(path.read_text()))
    data["experiment"].update(stop_time=2.0, t_settle=0.0)
    data["events"][0]["time"] = 0.5
    data["events"].append({"time": 1.0, "set": "plant.dist_u_bias", "value": 9.0})
    plant = data["fmus"][1]
    plant.update(fmu="native/fmi3/USVPlant", interface=interface, relative_tolerance=1e-8)
    return run_scenario(parse_scenario(data, path=path))


def test_links_and_events_act_on_a_model_exchange_unit_as_on_a_co_simulation_unit():
    cs, me = short_hil("co_simulation"), short_hil("model_exchange")
    assert deviation(me, cs, "plant.") < 1e-5 and deviation(me, cs) < 1e-3
    t, du = me.time, me.outputs["plant.tau_du"]
    after = t > 1.0 + 1e-9
    np.testing.assert_allclose(du[after], 9.0 + 5.0 * np.sin(0.2 * t[after]), atol=1e-12)
    np.testing.assert_allclose(du[~after], 5.0 + 5.0 * np.sin(0.2 * t[~after]), atol=1e-12)


# ---- the scenario keys ---------------------------------------------------------------

def scenario(plant: dict | None = None, variants: dict | None = None) -> dict:
    return {"experiment": {"stop_time": 0.2, "step_size": 0.1},
            "fmus": [{"name": "controller", "fmu": "USVController"},
                     {"name": "plant", "fmu": "USVPlant", **(plant or {})}],
            **({"variants": variants} if variants else {})}


@pytest.mark.parametrize("plant, variants, message", [
    ({"interface": "model-exchange"}, None,
     "fmus[1] interface: 'model-exchange' is not an interface; give one of co_simulation, model_exchange"),
    ({"relative_tolerance": 0.0}, None,
     "fmus[1] relative_tolerance: 0.0 is out of range; give a number from 1e-12 to 0.1 (e.g. 1e-6)"),
    ({"relative_tolerance": 0.5}, None, "0.5 is out of range; give a number from 1e-12 to 0.1"),
    ({"relative_tolerance": "1e-6"}, None, "fmus[1] relative_tolerance: expected a number, got '1e-6'"),
    ({"interfaces": "model_exchange"}, None, "unknown key(s) interfaces; allowed: "),
    (None, {"me": {"plant": {"interface": "ME"}}}, "[variants.me] plant.interface: 'ME' is not an interface"),
    (None, {"me": {"plant": {"relative_tolerance": 1.0}}}, "[variants.me] plant.relative_tolerance: 1.0 is out"),
    (None, {"me": {"plant": {"fmu": 2}}}, "plant.fmu: give the FMU as a built-in name or a path (a string)"),
])
def test_bad_interface_and_tolerance_fail_at_load_with_the_fix(plant, variants, message):
    with pytest.raises(ScenarioError) as err:
        parse_scenario(scenario(plant, variants))
    assert message in str(err.value) and "\n" not in str(err.value)


def test_an_interface_the_fmu_does_not_offer_fails_before_any_instance():
    sc = parse_scenario(scenario({"interface": "model_exchange"}))
    with pytest.raises(ScenarioError, match=r"FMU instance 'plant': USVPlant.fmu has no model_exchange interface "
                                            r"\(it offers co_simulation\): set `interface` to that or use another FMU"):
        check_scenario(sc)


def test_overrides_pick_the_fmu_interface_and_tolerance():
    sc = parse_scenario(scenario()).with_overrides({"plant.fmu": "native/fmi2/USVPlant",
                                                    "plant.interface": "model_exchange",
                                                    "plant.relative_tolerance": 1e-9})
    plant = sc.instance("plant")
    assert (plant.fmu, plant.interface, plant.relative_tolerance, plant.parameters) == \
        ("native/fmi2/USVPlant", "model_exchange", 1e-9, {})
    assert check_scenario(sc)["plant"].path == fmi.builtin_dir() / "native" / "fmi2" / "USVPlant.fmu"
    with pytest.raises(ScenarioError, match="override 'plant.interface': 'cs' is not an interface"):
        sc.with_overrides({"plant.interface": "cs"})


def test_the_cli_runs_a_variant_list_and_names_a_bad_one(tmp_path, capsys):
    scenario_file = SCENARIOS / "case1_line.toml"
    assert cli.main(["compare", str(scenario_file), "--variants", "native_me_fmi2,nope",
                     "--out", str(tmp_path / "c")]) == 2
    err = capsys.readouterr().err
    assert "has no variant 'nope'; variants: proposed, method_I" in err and err.count("\n") == 1
    assert not (tmp_path / "c").exists()
    assert cli.main(["run", str(scenario_file), "--set", "stop_time=0.3", "--set", "t_settle=0", "--set", "plant.fmu=native/fmi3/USVPlant",
                     "--set", "plant.interface=model_exchange", "--out", str(tmp_path / "r")]) == 0
    assert (tmp_path / "r" / "results.csv").read_text().count("\n") == 1 + 4  # header, 0 to 0.3 s


# ---- one instance of each kind -------------------------------------------------------

KINDS = [(version, interface) for version in (2, 3) for interface in INTERFACES]


def native_instance(version: int, interface: str, **kw) -> fmi.Instance:
    return fmi.Instance(fmi.resolve_fmu(f"native/fmi{version}/USVPlant"), f"plant{version}", interface=interface,
                        **kw)


@pytest.mark.parametrize("version, interface", KINDS)
def test_an_fmu_state_restores_the_run_of_every_kind(version, interface):
    plant = native_instance(version, interface)
    try:
        plant.initialize(x0=-1.0, dist_u_bias=5.0, dist_u_amp=5.0)
        plant.set(tau_u=20.0, tau_r=3.0)
        plant.step(0.0, 0.5)
        state = plant.get_state()
        plant.step(0.5, 0.5)
        plant.read_outputs()
        first = list(plant.outputs)
        plant.set(tau_u=-20.0)
        plant.step(1.0, 0.5)
        plant.set_state(state)
        plant.set(tau_u=20.0)
        plant.step(0.5, 0.5)
        plant.read_outputs()
        assert plant.outputs == first  # bit for bit: the integration restarts from the same state
        assert plant.get("x")[0] != -1.0
        plant.free_state(state)
    finally:
        plant.close()


@pytest.mark.parametrize("version, interface", KINDS)
def test_a_failed_call_of_every_kind_names_the_call_and_carries_the_fmu_log(version, interface):
    plant = native_instance(version, interface)
    try:
        plant.initialize()
        with pytest.raises(FMUError) as err, plant.calls(0.0):
            plant.set(tau_u=float("nan"))
        function = "fmi2SetReal" if version == 2 else "fmi3SetFloat64"
        assert f"FMU instance 'plant{version}' (USVPlant.fmu) returned Error from {function} at t = 0 s" in str(err.value)
        assert "tau_u" in str(err.value).split("FMU log:")[1]
    finally:
        plant.close()


@pytest.mark.parametrize("version, interface, tolerance, passed",
                         [(2, "co_simulation", None, None), (2, "co_simulation", 1e-7, 1e-7),
                          (2, "model_exchange", None, model_exchange.DEFAULT_RELATIVE_TOLERANCE),
                          (3, "model_exchange", 1e-9, 1e-9), (3, "co_simulation", None, None)])
def test_the_tolerance_is_passed_to_the_fmu(version, interface, tolerance, passed):
    plant = native_instance(version, interface, relative_tolerance=tolerance)
    calls = []
    plant.slave.fmiCallLogger = calls.append
    try:
        plant.enter_initialization(0.0, 1.0)
        plant.exit_initialization()
    finally:
        plant.close()
    setup = next(c for c in calls if "SetupExperiment" in c or "EnterInitializationMode" in c)
    defined, value = re.search(r"toleranceDefined=(\w+), tolerance=([^,]+),", setup).groups()
    assert (defined in ("1", "True")) == (passed is not None)
    if passed is not None:
        assert float(value) == passed


# ---- events of the model-exchange stepping, on a scripted model ----------------------

class ScriptedModel:
    """The FMI 2.0 model-exchange calls ContinuousTime makes, in Python (fmpy's FMU2Model
    names): a ball, h' = v, v' = -g, that bounces (event indicator h; v -> -e v), and a
    counter k that steps at the time events 0.25, 0.5, ... (k' would be 0; here x3' = k)."""

    g, e = 9.81, 0.8

    def __init__(self, terminate_at: float | None = None, fail_after: float | None = None,
                 step_event_at: float | None = None):
        self.x = np.array([1.0, 0.0, 0.0])  # h, v, integral of k
        self.time, self.k = 0.0, 0
        self.events: list[float] = []
        self.completed_steps: list[float] = []
        self.terminate_at, self.fail_after, self.step_event_at = terminate_at, fail_after, step_event_at
        self.mode = "initialization"

    @staticmethod
    def _array(pointer, n):
        return np.ctypeslib.as_array(ctypes.cast(pointer, ctypes.POINTER(ctypes.c_double)), (n,))

    def getContinuousStates(self, p, n):
        self._array(p, n)[:] = self.x

    def setContinuousStates(self, p, n):
        self.x = self._array(p, n).copy()

    def getNominalsOfContinuousStates(self, p, n):
        self._array(p, n)[:] = 1.0

    def getDerivatives(self, p, n):
        if self.fail_after is not None and self.time > self.fail_after:
            raise FMICallException("fmi2GetDerivatives", 3)
        self._array(p, n)[:] = [self.x[1], -self.g, self.k]

    def getEventIndicators(self, p, n):
        self._array(p, n)[:] = [self.x[0]]

    def setTime(self, t):
        self.time = t

    def enterEventMode(self):
        assert self.mode == "continuous"
        self.mode = "event"

    def newDiscreteStates(self):
        assert self.mode in ("initialization", "event")
        t = self.time
        if self.mode == "event":
            self.events.append(t)
            if self.x[0] <= 1e-9 and self.x[1] < 0:  # as the Reference-FMUs' BouncingBall
                self.x[:2] = np.finfo(float).tiny, -self.e * self.x[1]
            if abs(t / 0.25 - round(t / 0.25)) < 1e-9 and t > 0:
                self.k += 1
        terminate = self.terminate_at is not None and t >= self.terminate_at - 1e-9
        return False, terminate, False, False, True, 0.25 * (np.floor(t / 0.25 + 1e-9) + 1)

    def enterContinuousTimeMode(self):
        self.mode = "continuous"

    def completedIntegratorStep(self):
        assert self.mode == "continuous"
        self.completed_steps.append(self.time)  # event mode at the first step ending after step_event_at
        after = [t >= self.step_event_at for t in self.completed_steps]
        return after[-1] and after.index(True) == len(after) - 1, False


def continuous_time(model: ScriptedModel) -> model_exchange.ContinuousTime:
    md = SimpleNamespace(numberOfContinuousStates=3, numberOfEventIndicators=1,
                         modelExchange=SimpleNamespace(needsCompletedIntegratorStep=model.step_event_at is not None))
    instance = SimpleNamespace(slave=model, md=md, fmi3=False, relative_tolerance=1e-10,
                               failure=lambda function, t, problem: FMUError(f"{problem} in {function} at t = {t:g}"))
    return model_exchange.ContinuousTime(instance, 0.0)


def test_time_and_state_events_stop_the_integration_at_their_time():
    model = ScriptedModel()
    stepper = continuous_time(model)
    heights = []
    for k in range(10):  # communication steps of 0.1 s to 1 s
        stepper.advance(0.1 * k, 0.1 * (k + 1))
        heights.append(model.x[0])
    impact = np.sqrt(2 / model.g)  # 0.4515 s
    bounce = model.e * model.g * impact
    ts = [0.25, 0.5, 0.75, 1.0]
    assert np.allclose(sorted(model.events), sorted(ts + [impact]), atol=1e-6)
    assert model.k == 4 and stepper.next_event == pytest.approx(1.25)
    # x3 integrates k: 0.25 * (0 + 1 + 2 + 3) = 1.5 at 1 s, exactly at the time events
    assert model.x[2] == pytest.approx(1.5, abs=1e-8)
    for t, h in zip(0.1 * np.arange(1, 11), heights):
        expected = 1 - model.g * t ** 2 / 2 if t < impact else bounce * (t - impact) - model.g * (t - impact) ** 2 / 2
        assert h == pytest.approx(expected, abs=1e-6)


def test_a_step_event_enters_event_mode_after_its_integrator_step():
    model = ScriptedModel(step_event_at=0.15)
    stepper = continuous_time(model)
    for k in range(3):
        stepper.advance(0.1 * k, 0.1 * (k + 1))
    # one completed step per integration: to 0.1, 0.2, the time event 0.25, 0.3
    assert model.completed_steps == pytest.approx([0.1, 0.2, 0.25, 0.3])
    assert model.events == pytest.approx([0.2, 0.25])  # the step event at 0.2, then the time event


def test_a_terminating_model_and_a_failing_derivative_stop_the_run():
    stepper = continuous_time(ScriptedModel(terminate_at=0.5))
    stepper.advance(0.0, 0.3)
    with pytest.raises(FMUError, match="the FMU asked to terminate the simulation in the event iteration at t = 0.5"):
        stepper.advance(0.3, 0.6)
    stepper = continuous_time(ScriptedModel(fail_after=0.15))
    with pytest.raises(FMICallException, match="fmi2GetDerivatives failed with status 3"):
        stepper.advance(0.0, 0.3)

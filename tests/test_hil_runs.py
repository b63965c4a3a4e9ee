"""Link impairments, events and real-time pacing through the co-simulation master.

Two small pythonfmu FMUs, built once into a temporary folder: `plant` outputs x = t + offset
(offset tunable), `controller` copies its input x to its output x_seen at each doStep and
sleeps `sleep` seconds there (the "deliberately slow controller").
"""
import re
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
from pythonfmu import FmuBuilder

from fmus.build.python import entry_module_source
from orchestrator.errors import ScenarioError
from orchestrator.sim.hooks import Observer
from orchestrator.sim.master import Master
from orchestrator import cli
from orchestrator.runner import hil_hooks, run_scenario
from orchestrator.bind import check_scenario, sample_period
from orchestrator.spec.scenario import load_scenario, parse_scenario

SCENARIOS = Path(__file__).resolve().parents[1] / "scenarios"
HEADER = '''
import time
from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real
'''
RAMP = HEADER + '''
class HilRamp(Fmi2Slave):
    """x = t + offset at every communication point."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.x = 0.0
        self.offset = 0.0
        self.register_variable(Real("x", causality=Fmi2Causality.output, variability=Fmi2Variability.continuous))
        self.register_variable(Real("offset", causality=Fmi2Causality.parameter, variability=Fmi2Variability.tunable))

    def exit_initialization_mode(self):
        self.x = self.offset

    def do_step(self, current_time, step_size):
        self.x = current_time + step_size + self.offset
        return True
'''
ECHO = HEADER + '''
class HilEcho(Fmi2Slave):
    """x_seen = the input x sampled at doStep; sleeps `sleep` s in every doStep."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.x = 0.0
        self.x_seen = 0.0
        self.sleep = 0.0
        self.sample_time = 0.1  # the controller contract's parameter: the master's step here
        self.register_variable(Real("x", causality=Fmi2Causality.input, variability=Fmi2Variability.continuous))
        self.register_variable(Real("x_seen", causality=Fmi2Causality.output, variability=Fmi2Variability.discrete))
        self.register_variable(Real("sleep", causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed))
        self.register_variable(Real("sample_time", causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed))

    def do_step(self, current_time, step_size):
        self.x_seen = self.x
        if self.sleep > 0:
            time.sleep(self.sleep)
        return True
'''


@pytest.fixture(scope="module")
def fmus(tmp_path_factory):
    folder = tmp_path_factory.mktemp("hil_fmus")
    out = {}
    sys.path.insert(0, str(folder))
    try:
        for name, source in (("hil_test_ramp", RAMP), ("hil_test_echo", ECHO)):
            script = folder / f"{name}.py"
            script.write_text(entry_module_source(textwrap.dedent(source)))  # safe under pythonfmu 0.7
            out[name] = FmuBuilder.build_FMU(script, dest=folder)
    finally:
        sys.path.remove(str(folder))
    return out


def scenario(fmus, stop=2.0, h=0.1, sleep=0.0, **extras):
    data = {
        "name": "hil_test",
        "connections": [{"from": "plant.x", "to": "controller.x"}],
        "experiment": {"start_time": 0.0, "stop_time": stop, "step_size": h},
        "fmus": [{"name": "controller", "fmu": str(fmus["hil_test_echo"]), "parameters": {"sleep": sleep}},
                 {"name": "plant", "fmu": str(fmus["hil_test_ramp"])}],
        **extras,
    }
    return parse_scenario(data)


class Values(Observer):
    """Records plant.x and controller.x_seen at every point after the first."""

    def __init__(self):
        self.rows = []

    def after_step(self, t, step_index, system, step_wall_times):
        self.rows.append((t, system.get("plant", "x"), system.get("controller", "x_seen")))


def run(sc, factor=None):
    resolved = check_scenario(sc)
    hooks = hil_hooks(sc, resolved, factor)
    values = Values()
    Master(sc, resolved, hooks.manipulators, [values, hooks.monitor]).run()
    return np.array(values.rows), hooks.monitor.report()


def test_delay_shifts_what_the_controller_receives_by_exactly_n_steps(fmus):
    plain, _ = run(scenario(fmus))
    assert np.allclose(plain[:, 2], plain[:, 0] - 0.1)  # Gauss-Seidel: controller samples x(t_k)
    for n in (1, 3):
        delayed, _ = run(scenario(fmus, links=[{"to": "controller.x", "delay": n * 0.1}]))
        assert np.array_equal(delayed[n:, 2], plain[:-n, 2])
        assert np.all(delayed[:n, 2] == plain[0, 2])


def test_zero_impairments_change_nothing_and_a_seeded_run_repeats(fmus):
    plain, _ = run(scenario(fmus))
    zeros = [{"to": "controller.x", "jitter": 0.0, "dropout": 0.0, "noise_std": 0.0}]
    assert np.array_equal(run(scenario(fmus, links=zeros, seed=1))[0], plain)
    noisy = [{"to": "controller.x", "delay": 0.1, "jitter": 0.2, "dropout": 0.3, "noise_std": 0.01}]
    a, _ = run(scenario(fmus, links=noisy, seed=5))
    b, _ = run(scenario(fmus, links=noisy, seed=5))
    c, _ = run(scenario(fmus, links=noisy, seed=6))
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)


def test_an_event_changes_the_plant_at_exactly_its_time(fmus):
    rows, _ = run(scenario(fmus, events=[{"time": 0.5, "set": "plant.offset", "value": 10.0}]))
    t, x = rows[:, 0], rows[:, 1]
    assert np.allclose(x[t < 0.55], t[t < 0.55])  # up to and including the point t = 0.5
    assert np.allclose(x[t > 0.55], t[t > 0.55] + 10.0)  # the step from 0.5 on has the new offset


def test_override_freezes_a_measurement_until_released(fmus):
    rows, _ = run(scenario(fmus, events=[{"time": 0.5, "override": "controller.x"},
                                         {"time": 1.0, "release": "controller.x"}]))
    seen = dict(zip(np.round(rows[:, 0], 6), rows[:, 2]))
    assert [seen[round(t, 6)] for t in (0.5, 0.6, 1.0, 1.1)] == pytest.approx([0.4, 0.5, 0.5, 1.0])


def test_real_time_at_factor_one_takes_the_simulated_time_without_misses(fmus):
    # 0.25 s steps: a point is only missed if this process stalls for 0.25 s (a loaded machine)
    start = time.perf_counter()
    _, report = run(scenario(fmus, stop=5.0, h=0.25), factor=1.0)
    wall = time.perf_counter() - start
    assert report["deadline_misses"] == 0 and report["points"] == 20, report["lateness"]
    assert abs(wall - 5.0) < 0.5 and abs(report["wall_time"] - 5.0) < 0.5, (wall, report)


def test_a_slow_controller_is_reported_missing_its_deadlines(fmus):
    _, paced = run(scenario(fmus, stop=0.5, sleep=0.15), factor=1.0)
    assert paced["deadline_misses"] == paced["points"] == 5
    assert paced["controller_compute_fraction"]["p50"] > 1.4
    _, unpaced = run(scenario(fmus, stop=0.5, sleep=0.15))
    assert unpaced["deadline_misses"] == 5 and not unpaced["paced"]
    _, fast = run(scenario(fmus, stop=1.0))
    assert fast["deadline_misses"] == 0 and fast["controller_compute_fraction"]["max"] < 0.5


def test_an_event_sets_an_input_of_the_usv_plant_at_exactly_its_time():
    plant = {"name": "plant", "fmu": "USVPlant", "parameters": {"tau_u": 0.0, "tau_r": 0.0}}
    sc = parse_scenario({"name": "plant_alone", "connections": [], "fmus": [plant],
                         "experiment": {"stop_time": 2.0, "step_size": 0.1},
                         "events": [{"time": 1.0, "set": "plant.tau_u", "value": 12.0}]})
    resolved = check_scenario(sc)
    events = hil_hooks(sc, resolved).manipulators

    class Surge(Observer):
        def __init__(self):
            self.rows = []

        def after_step(self, t, step_index, system, step_wall_times):
            self.rows.append((t, system.get("plant", "u")))

    surge = Surge()
    Master(sc, resolved, events, [surge]).run()
    t, u = np.array(surge.rows).T
    assert np.all(u[t < 1.05] == 0.0)  # at rest, no disturbance, until the event
    assert u[np.isclose(t, 1.1)] == pytest.approx(12.0 / 25.8 * 0.1, rel=0.05)  # accelerates from t = 1.0


@pytest.mark.parametrize("table, message", [({"factor": 1.0, "speed": 2}, "unknown key(s) speed"),
                                            ({"controller": "ctrl"}, "'ctrl' is not an FMU instance"),
                                            ({"sample_period": 0}, "sample_period must be"),
                                            ({"factor": "fast"}, "factor must be a number > 0"),
                                            ({"factor": 0}, "factor must be a number > 0")])
def test_bad_realtime_tables_fail_when_the_scenario_loads(fmus, table, message):
    with pytest.raises(ScenarioError, match=re.escape(message)):
        scenario(fmus, realtime=table)


def test_sample_period_comes_from_the_controller_parameter(fmus):
    sc = scenario(fmus, realtime={"sample_period": 0.5})
    assert hil_hooks(sc, check_scenario(sc)).monitor.sample_period == 0.5
    assert sample_period(scenario(fmus), {}) == ("controller", 0.1)  # no sample_time: the step


def write_scenario(folder, fmus, tail):
    path = folder / "hil.toml"
    path.write_text(textwrap.dedent(f'''
        name = "hil_cli"
        seed = 3
        connections = [{{from = "plant.x", to = "controller.x"}}]
        [experiment]
        stop_time = 1.0
        step_size = 0.1
        [[fmus]]
        name = "controller"
        fmu = "{fmus["hil_test_echo"].as_posix()}"
        [[fmus]]
        name = "plant"
        fmu = "{fmus["hil_test_ramp"].as_posix()}"
        ''') + textwrap.dedent(tail))
    return path


@pytest.mark.parametrize("tail, message", [
    ('[[links]]\nto = "controller.xx"\ndelay = 0.1\n', "links[0]: 'controller.xx' is not the target of any connection (nearest: controller.x)"),
    ('[[events]]\ntime = 1.5\nset = "plant.offset"\nvalue = 1.0\n', "events[0]: time 1.5 s is outside the run [0.0, 1.0)"),
    ('[[events]]\ntime = 0.5\nrelease = "controller.x"\n', "no override or scale of it is active"),
    ('seed_ = 1\n', "unknown key(s) seed_"),
])
def test_bad_links_and_events_fail_when_the_scenario_loads(fmus, tmp_path, tail, message):
    with pytest.raises(ScenarioError) as err:
        load_scenario(write_scenario(tmp_path, fmus, tail))
    assert message in str(err.value) and "hil.toml" in str(err.value)


def test_events_on_unknown_or_fixed_variables_fail_before_any_fmu_runs(fmus, tmp_path):
    sc = load_scenario(write_scenario(tmp_path, fmus, '[[events]]\ntime = 0.5\nset = "plant.ofset"\nvalue = 1.0\n'))
    with pytest.raises(ScenarioError, match="plant has no variable 'ofset' \\(nearest: offset"):
        check_scenario(sc)
    sc = load_scenario(write_scenario(tmp_path, fmus, '[[events]]\ntime = 0.5\nset = "controller.sleep"\nvalue = 1.0\n'))
    with pytest.raises(ScenarioError, match="controller.sleep is a fixed parameter"):
        run_scenario(sc)


def test_every_run_writes_and_prints_its_timing_report(fmus, tmp_path, capsys):
    path = write_scenario(tmp_path, fmus, '[[links]]\nto = "controller.x"\ndelay = 0.25\nnoise_std = 0.1\n')
    result = run_scenario(path, out_dir=tmp_path / "run")
    assert result.timing["points"] == 10 and not result.timing["paced"]
    assert result.timing["notes"] == ["link into controller.x: delay 0.25 s -> 2 step(s) = 0.2 s, noise std 0.1 (h = 0.1 s)"]
    assert {"timing.json", "timing.csv", "timing.png"} <= {p.name for p in (tmp_path / "run").iterdir()}
    assert cli.main(["run", str(path), "--out", str(tmp_path / "cli"), "--realtime", "5"]) == 0
    out = capsys.readouterr().out
    assert "note: link into controller.x: delay 0.25 s -> 2 step(s)" in out
    assert "paced at factor 5" in out and "deadline misses: " in out
    assert cli.main(["run", str(path), "--out", str(tmp_path / "cli"), "--set", "stop_time=0.3", "--realtime"]) == 0
    assert "paced at factor 1;" in capsys.readouterr().out


def test_shipped_case2_hil_stays_within_its_bound_through_the_thrust_loss():
    result = run_scenario(SCENARIOS / "case2_hil.toml", "proposed_slow_yaw", {"stop_time": 80.0})
    assert result.status == "ok"
    assert result.timing["notes"][0].startswith("link into controller.x: delay 0.2 s -> 2 step(s)")
    assert result.metrics["max_position_error"] < 0.5  # docs/hil.md: 0.40 m over [20 s, 150 s]
    # the observer's surge residual matches the missing half of the thrust from 60 s on, not before
    t, out = result.time, result.outputs
    residual = out["controller.tau_du_hat"] - out["plant.tau_du"]
    lost = residual + 0.5 * out["controller.tau_u"]
    before, after = (t >= 20.0) & (t < 60.0), t >= 62.0
    assert np.abs(residual[before]).mean() < np.abs(lost[before]).mean()
    assert np.abs(lost[after]).mean() < np.abs(residual[after]).mean()

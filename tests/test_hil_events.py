"""Scheduled events: validation at load time (orchestrator/spec/hil.py), against the FMUs'
variables (orchestrator/bind.py), and their application (orchestrator/sim/events.py)."""
from types import SimpleNamespace

import pytest

from orchestrator.bind import bind_events
from orchestrator.sim.events import EventSchedule
from orchestrator.spec.hil import EventError, on_grid, parse_events
from orchestrator.spec.scenario import Connection, Experiment


def var(name, causality, variability="continuous", type="Real"):
    return SimpleNamespace(name=name, causality=causality, variability=variability, type=type)


VARIABLES = {
    "plant": {v.name: v for v in [
        var("tau_u", "input"), var("x", "output"), var("tau_u_max", "parameter", "tunable"),
        var("dist_v_bias", "parameter", "tunable"), var("m11", "parameter", "fixed"),
        var("thruster_ok", "input", "discrete", "Boolean")]},
    "controller": {v.name: v for v in [var("x", "input"), var("psi", "input"), var("tau_u", "output")]},
}
TARGETS = ["controller.x", "controller.psi", "plant.tau_u"]


def parse(entries, start=0.0, stop=10.0, h=0.1, variables=VARIABLES):
    """Load-time checks, then the grid and the variables' checks, as a scenario's run does."""
    specs = parse_events(entries, instances=VARIABLES, targets=TARGETS)
    return bind_events(specs, Experiment(start, stop, h), variables)


def test_events_are_sorted_and_put_on_the_step_grid():
    events, notes = parse([
        {"time": 6.0, "set": "plant.tau_u_max", "value": 24.0},
        {"time": 3.0, "set": "plant.dist_v_bias", "value": 2},
        {"time": 4.04, "override": "controller.x"},
        {"time": 5.0, "release": "controller.x"},
    ])
    assert [(e.time, e.step_index, e.kind, e.target) for e in events] == [
        (3.0, 30, "set", "plant.dist_v_bias"), (4.0, 40, "override", "controller.x"),
        (5.0, 50, "release", "controller.x"), (6.0, 60, "set", "plant.tau_u_max")]
    assert events[0].value == 2.0 and isinstance(events[0].value, float)
    assert notes == ["events[2]: time 4.04 s is not a communication point; rounded to 4 s (step 40)"]


@pytest.mark.parametrize(
    "entry, message",
    [
        ({"time": 1.0, "set": "plant.tau_u_mx", "value": 1.0}, "plant has no variable 'tau_u_mx' (nearest: tau_u_max"),
        ({"time": 1.0, "set": "plnt.tau_u_max", "value": 1.0}, "no FMU instance 'plnt' (nearest: plant"),
        ({"time": 1.0, "set": "tau_u_max", "value": 1.0}, "\"instance.variable\""),
        ({"time": 10.0, "set": "plant.tau_u_max", "value": 1.0}, "outside the run [0.0, 10.0)"),
        ({"time": -0.5, "set": "plant.tau_u_max", "value": 1.0}, "outside the run"),
        ({"time": 1.0, "set": "plant.m11", "value": 1.0}, "fixed parameter"),
        ({"time": 1.0, "set": "plant.x", "value": 1.0}, "causality 'output'"),
        ({"time": 1.0, "set": "plant.tau_u", "value": 1.0}, "fed by a connection"),
        ({"time": 1.0, "set": "plant.tau_u_max"}, "needs a 'value'"),
        ({"time": 1.0, "set": "plant.tau_u_max", "value": "half"}, "is Real: give a number, not 'half'"),
        ({"time": 1.0, "set": "plant.thruster_ok", "value": 1}, "is Boolean"),
        ({"time": 1.0, "override": "controller.tau_u"}, "controller.tau_u is not the target of any connection"),
        ({"time": 1.0, "override": "controller.y"}, "controller.y is not the target of any connection"),
        ({"time": 1.0, "override": "controller.psi", "value": "north"}, "controller.psi is Real: give a number"),
        ({"time": 1.0, "release": "controller.x"}, "no override or scale of it is active"),
        ({"time": 1.0, "set": "plant.tau_u_max", "release": "controller.x", "value": 1.0}, "exactly one of"),
        ({"time": 1.0, "when": 2.0, "set": "plant.tau_u_max", "value": 1.0}, "unknown key(s) when"),
        ({"set": "plant.tau_u_max", "value": 1.0}, "'time' must be a number"),
    ],
)
def test_invalid_events_fail_at_load_naming_the_problem(entry, message):
    with pytest.raises(EventError) as err:
        parse([entry])
    assert message in str(err.value)


def test_events_table_must_be_a_list():
    with pytest.raises(EventError, match=r"\[\[events\]\]"):
        parse({"time": 1.0})


class FakeSystem:
    def __init__(self):
        self.calls = []

    def set(self, instance, variable, value):
        self.calls.append((instance, variable, value))


def test_set_events_act_before_the_step_at_exactly_their_time():
    events, _ = parse([{"time": 0.3, "set": "plant.tau_u_max", "value": 24.0},
                       {"time": 0.0, "set": "plant.dist_v_bias", "value": 1.0}])
    schedule, system = EventSchedule(events), FakeSystem()
    seen = []
    for k in range(6):
        schedule.before_step(k * 0.1, k, system)
        seen.append(list(system.calls))
    assert seen[0] == [("plant", "dist_v_bias", 1.0)]
    assert seen[2] == seen[0]
    assert seen[3] == seen[5] == [("plant", "dist_v_bias", 1.0), ("plant", "tau_u_max", 24.0)]
    assert [(t, k) for t, k, _ in schedule.applied] == [(0.0, 0), (0.30000000000000004, 3)]


def test_override_freezes_forces_and_releases_a_connection():
    events, _ = parse([{"time": 0.2, "override": "controller.x"}, {"time": 0.5, "release": "controller.x"},
                       {"time": 0.7, "override": "controller.x", "value": -1.0}])
    schedule = EventSchedule(events)
    x, psi = Connection("plant", "x", "controller", "x"), Connection("plant", "psi", "controller", "psi")
    got = [schedule.transform(k * 0.1, k, x, float(k)) for k in range(10)]
    assert got == [0.0, 1.0, 2.0, 2.0, 2.0, 5.0, 6.0, -1.0, -1.0, -1.0]
    assert [schedule.transform(k * 0.1, k, psi, float(k)) for k in range(10)] == [float(k) for k in range(10)]


def test_scale_multiplies_a_connection_until_released():
    events, _ = parse([{"time": 0.3, "scale": "plant.tau_u", "value": 0.5}, {"time": 0.6, "release": "plant.tau_u"}])
    schedule = EventSchedule(events)
    tau = Connection("controller", "tau_u", "plant", "tau_u")
    got = [schedule.transform(k * 0.1, k, tau, 8.0) for k in range(8)]
    assert got == [8.0, 8.0, 8.0, 4.0, 4.0, 4.0, 8.0, 8.0]


def test_scale_needs_a_factor():
    with pytest.raises(EventError, match="numeric 'value'"):
        parse([{"time": 0.3, "scale": "plant.tau_u"}])


def test_without_model_descriptions_only_fmu_free_checks_run():
    events = parse_events([{"time": 1.0, "set": "plant.anything", "value": 1.0}], instances=VARIABLES, targets=TARGETS)
    assert events[0].target == "plant.anything"
    for entry, message in [({"time": 1.0, "override": "controller.y"}, "not the target of any connection"),
                           ({"time": 1.0, "set": "plant.tau_u", "value": 1.0}, "fed by a connection")]:
        with pytest.raises(EventError, match=message):
            parse_events([entry], instances=VARIABLES, targets=TARGETS)
    with pytest.raises(EventError, match="outside the run"):  # the run's times: on the grid
        on_grid(parse_events([{"time": 11.0, "set": "plant.a", "value": 1.0}], instances=VARIABLES, targets=TARGETS),
                start=0.0, stop=10.0, step_size=0.1)

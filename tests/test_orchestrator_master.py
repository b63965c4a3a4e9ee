"""The master and its algorithms: order, initialisation, recording, hooks and failures (test FMUs)."""
from __future__ import annotations

import contextlib
import dataclasses
import pickle

import numpy as np
import pytest

from orchestrator.report import files as results
from orchestrator.sim import algorithms
from orchestrator.sim.hooks import Manipulator, Observer
from orchestrator.sim.master import Master
from orchestrator.runner import run_scenario
from orchestrator.bind import check_scenario
from orchestrator.errors import ScenarioError
from orchestrator.spec.scenario import ALGORITHMS, parse_scenario


def chain(fmus, first="Counter", second="Echo", stop=1.0, experiment_algorithm=None, **extra):
    """Scenario: `a` (first) then `b` (second), a.<out> -> b.inp."""
    out = {"Counter": "count", "Faulty": "y"}[first]
    algorithm = {} if experiment_algorithm is None else {"algorithm": experiment_algorithm}
    return parse_scenario({
        "name": "chain", "experiment": {"stop_time": stop, "step_size": 0.1, **algorithm},
        "fmus": [{"name": "a", "fmu": str(fmus[first])}, {"name": "b", "fmu": str(fmus[second])}],
        "connections": [{"from": f"a.{out}", "to": "b.inp"}], **extra,
    })


def test_gauss_seidel_target_sees_the_source_value_of_the_same_step(test_fmus):
    res = run_scenario(chain(test_fmus))
    assert res.status == "ok"
    np.testing.assert_allclose(res.time, np.arange(11) * 0.1, atol=1e-12)
    # a steps first: b samples a's count after a's k-th doStep, i.e. k (no delay)
    np.testing.assert_array_equal(res.outputs["b.seen"][1:], res.outputs["a.count"][1:])
    np.testing.assert_allclose(res.outputs["a.time"], res.time, atol=1e-12)


def test_reversed_order_delays_by_one_step(test_fmus):
    sc = chain(test_fmus)
    sc = dataclasses.replace(sc, fmus=sc.fmus[::-1])  # b (Echo) first: it sees a's count of the previous step
    res = run_scenario(sc)
    np.testing.assert_array_equal(res.outputs["b.seen"][1:], res.outputs["a.count"][:-1])


@pytest.mark.parametrize("reverse", [False, True])
def test_jacobi_steps_every_instance_on_the_previous_outputs_in_either_order(test_fmus, reverse):
    sc = chain(test_fmus, experiment_algorithm="jacobi")
    assert sc.experiment.algorithm == "jacobi"
    if reverse:
        sc = dataclasses.replace(sc, fmus=sc.fmus[::-1])
    res = run_scenario(sc)
    np.testing.assert_array_equal(res.outputs["b.seen"][1:], res.outputs["a.count"][:-1])


def test_algorithm_is_checked_and_can_be_overridden(test_fmus):
    with pytest.raises(ScenarioError, match=r"experiment.algorithm: expected one of 'gauss_seidel', 'jacobi', got 'newton'"):
        chain(test_fmus, experiment_algorithm="newton")
    assert chain(test_fmus).with_overrides({"algorithm": "jacobi"}).experiment.algorithm == "jacobi"
    with pytest.raises(ScenarioError, match="override 'algorithm'"):
        chain(test_fmus).with_overrides({"algorithm": 1.0})


class Logged:
    """A unit and its inputs for an algorithm alone: each call appended to `log`."""

    def __init__(self, name, log):
        self.name, self.log, self.instance = name, log, self

    def calls(self, t, detail=""):
        return contextlib.nullcontext()

    def transfer(self, transform, t, k):
        self.log.append(("transfer", self.name, t, k))

    def do_step(self, t, h):
        self.log.append(("do_step", self.name, t, h))

    def read_outputs(self):
        self.log.append(("read", self.name))


@pytest.mark.parametrize("name, order", [
    ("gauss_seidel", ["transfer a", "do_step a", "read a", "transfer b", "do_step b", "read b"]),
    ("jacobi", ["transfer a", "transfer b", "do_step a", "read a", "do_step b", "read b"])])
def test_each_algorithm_orders_the_exchanges_and_steps_of_one_macro_step(name, order):
    log = []
    walls = algorithms.algorithm(name, "chain").step([Logged("a", log), Logged("b", log)], [], 0.5, 0.1, 5)
    assert [f"{call[0]} {call[1]}" for call in log] == order
    assert all(call[2:] in ((0.5, 5), (0.5, 0.1), ()) for call in log)
    assert list(walls) == ["a", "b"] and all(w >= 0.0 for w in walls.values())


def test_the_master_executes_the_algorithm_the_scenario_names(test_fmus):
    assert set(algorithms.BY_NAME) == set(ALGORITHMS)
    for name in ALGORITHMS:
        sc = chain(test_fmus, experiment_algorithm=name)
        assert type(Master(sc, check_scenario(sc)).algorithm) is algorithms.BY_NAME[name]


def test_an_unknown_algorithm_fails_as_in_a_scenario_file_before_any_fmu_is_instantiated(test_fmus):
    sc = chain(test_fmus)
    sc = dataclasses.replace(sc, experiment=dataclasses.replace(sc.experiment, algorithm="newton"))
    with pytest.raises(ScenarioError, match=r"chain experiment.algorithm: expected one of 'gauss_seidel', "
                                            r"'jacobi', got 'newton'"):
        Master(sc, check_scenario(sc))


def test_initial_outputs_are_propagated_and_recorded(tmp_path, test_fmus):
    sc = parse_scenario({
        "experiment": {"stop_time": 0.3, "step_size": 0.1},
        "fmus": [{"name": "controller", "fmu": str(test_fmus["ToyController"])},
                 {"name": "plant", "fmu": str(test_fmus["ToyPlant"]), "parameters": {"x0": -2.0}}],
    })
    res = run_scenario(sc, out_dir=tmp_path / "run")
    # the plant applies x0 on leaving initialisation; the controller's first sample sees it
    assert res.outputs["plant.x"][0] == -2.0
    assert res.outputs["controller.seen_x"][1] == -2.0
    assert res.outputs["controller.steps"].tolist() == [0, 1, 2, 3]
    t, out = results.read_csv(tmp_path / "run" / "results.csv")
    header = (tmp_path / "run" / "results.csv").read_text().splitlines()[0].split(",")
    assert header[0] == "time" and set(header[1:]) == set(res.outputs)
    assert "controller.tau_u" in header and "plant.tau_du" in header
    np.testing.assert_allclose(t, res.time)
    np.testing.assert_allclose(out["plant.x"], res.outputs["plant.x"])


class Doubler(Manipulator):
    def __init__(self):
        self.seen = []

    def transform(self, t, step_index, connection, value):
        self.seen.append((step_index, str(connection)))
        return 2 * value


class Resetter(Manipulator):
    """Overrides a's count output to 100 at step 3 (what the connection delivers)."""

    def before_step(self, t, step_index, system):
        if step_index == 3:
            system.set("a", "count", 100.0)
            assert system.get("a", "count") == 100.0


class Watch(Observer):
    def __init__(self):
        self.calls, self.finished, self.walls = [], 0, []

    def start(self, t, system):
        self.calls.append(("start", t))

    def after_step(self, t, step_index, system, step_wall_times):
        self.calls.append((step_index, round(t, 9), system.get("b", "seen")))
        self.walls.append(step_wall_times)

    def finish(self):
        self.finished += 1


def test_manipulators_and_observers(test_fmus):
    doubler, watch = Doubler(), Watch()
    sc = chain(test_fmus, stop=0.5)
    sc = dataclasses.replace(sc, fmus=sc.fmus[::-1])  # b first: it reads a's output cache, which the Resetter overrides
    res = run_scenario(sc, manipulators=[doubler, Resetter()], observers=[watch])
    assert doubler.seen[0] == (0, "a.count -> b.inp") and len(doubler.seen) == 5
    # b sees 2 * a's count of the step before; at step 3 the override, doubled
    assert res.outputs["b.seen"][1:].tolist() == [0.0, 2.0, 4.0, 200.0, 8.0]
    assert watch.calls[0] == ("start", 0.0) and watch.calls[1] == (0, 0.1, 0.0)
    assert len(watch.calls) == 6 and watch.finished == 1
    assert all(set(w) == {"a", "b"} and min(w.values()) >= 0 for w in watch.walls)


def test_failing_fmu_stops_the_run_with_its_name_time_and_log(tmp_path, test_fmus):
    res = run_scenario(chain(test_fmus, first="Faulty"), out_dir=tmp_path / "failed")
    assert res.status == "failed"
    assert "FMU instance 'a' (Faulty.fmu)" in res.error and "at t = 0.4 s" in res.error
    assert "thruster controller exploded at t=0.40" in res.error  # the FMU's log
    # partial results: t = 0 .. 0.4 recorded and written
    np.testing.assert_allclose(res.time, [0.0, 0.1, 0.2, 0.3, 0.4], atol=1e-12)
    t, out = results.read_csv(tmp_path / "failed" / "results.csv")
    assert len(t) == 5 and out["b.seen"][-1] == pytest.approx(0.4)
    assert results.read_metrics(tmp_path / "failed" / "metrics.json")  # written too


def test_failing_output_read_stops_the_run_like_a_failing_step(tmp_path, test_fmus):
    sc = chain(test_fmus, first="Faulty").with_overrides({"a.fail_at": 1e9, "a.fail_read_at": 0.3})
    res = run_scenario(sc, out_dir=tmp_path / "failed")
    assert res.status == "failed"
    assert "FMU instance 'a' (Faulty.fmu)" in res.error and "from fmi2Get" in res.error
    assert "at t = 0.2 s" in res.error and "y unreadable at y=0.30" in res.error
    assert len(results.read_csv(tmp_path / "failed" / "results.csv")[0]) == 3  # t = 0, 0.1, 0.2


def test_failing_set_by_a_manipulator_stops_the_run_with_the_fmu_named(test_fmus):
    class Reject(Manipulator):
        def before_step(self, t, step_index, system):
            if step_index == 2:
                system.set("a", "limit", -1.0)
    res = run_scenario(chain(test_fmus, first="Faulty", stop=0.3), manipulators=[Reject()])
    assert res.status == "failed"
    assert "FMU instance 'a' (Faulty.fmu)" in res.error and "from fmi2SetReal (limit)" in res.error
    assert "at t = 0.2 s" in res.error and "limit must be >= 0" in res.error


def test_master_frees_instances_when_an_observer_raises(test_fmus):
    class Boom(Observer):
        def after_step(self, t, step_index, system, step_wall_times):
            raise RuntimeError("observer failed")
    sc = chain(test_fmus)
    master = Master(sc, check_scenario(sc), observers=[Boom()])
    with pytest.raises(RuntimeError, match="observer failed"):
        master.run()
    assert all(not inst._alive for inst in master.instances.values())


def test_result_pickles_and_repeated_runs_agree(test_fmus):
    sc = chain(test_fmus)
    first, second = run_scenario(sc), run_scenario(sc)
    back = pickle.loads(pickle.dumps(first))
    assert back.status == "ok" and back.outputs.keys() == first.outputs.keys()
    np.testing.assert_array_equal(second.outputs["b.seen"], first.outputs["b.seen"])

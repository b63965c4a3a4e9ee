"""The mission library (scenarios/missions/: the waypoint files, their generator, mission.toml) and
its sweep (scenarios/sweep_missions.toml): the files are what the generator writes, the sweep loads
as the matrix mission x plant x variant, and a short mission runs on every shipped plant with the
consistency monitors' outputs recorded. The full matrix: docs/missions.md."""
import importlib.util
from pathlib import Path

import numpy as np
import pytest

from controller import trajectory
from fmus.build.python import ensure_built as ensure_python_built
from fmus.build.native import ensure_built as ensure_native_built
from orchestrator.runner import run_scenario
from orchestrator.spec.sweep import expand, load_sweep

ROOT = Path(__file__).resolve().parents[1]
MISSIONS = ROOT / "scenarios" / "missions"
PLANTS = ("USVPlant", "native/fmi2/USVPlant", "native/fmi2/USVPlantHiFi")
BUILD = ROOT / "build" / "fmus"


def _generator():
    spec = importlib.util.spec_from_file_location("mission_generator", MISSIONS / "generate.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_waypoint_files_are_what_the_generator_writes(tmp_path):
    generate = _generator()
    assert sorted(p.stem for p in MISSIONS.glob("*.csv")) == sorted(generate.MISSIONS)
    for name in generate.MISSIONS:
        assert generate.write(name, tmp_path).read_text() == (MISSIONS / f"{name}.csv").read_text(), name


@pytest.mark.parametrize("name, radius", [("circle_3L", 3.0), ("circle_8L", 8.0), ("circle_15L", 15.0)])
def test_a_circle_mission_has_its_radius_in_ship_lengths_at_the_cruise_speed(name, radius):
    generate = _generator()
    path = trajectory.waypoints_from_csv(MISSIONS / f"{name}.csv")
    d = np.array([path.evaluate(t) for t in np.arange(20.0, 150.0, 0.5)])  # on the circle (entered at 6 s)
    speed = np.hypot(d[:, 1, 0], d[:, 1, 1])
    curvature = np.abs(d[:, 1, 0] * d[:, 2, 1] - d[:, 1, 1] * d[:, 2, 0]) / speed ** 3
    assert np.allclose(speed, generate.SPEED, rtol=2e-3)
    assert np.allclose(1.0 / curvature, radius * generate.SHIP_LENGTH, rtol=2e-2)


def test_the_mission_sweep_is_every_mission_on_every_plant_with_the_three_variants():
    sweep = load_sweep(ROOT / "scenarios" / "sweep_missions.toml")
    cases = expand(sweep, lambda parameter, variant: 0.0)
    assert len(cases) == 9 * 3 * 3
    files = {c.overrides["controller.trajectory_file"] for c in cases}
    assert {Path(f).stem for f in files} == set(_generator().MISSIONS)
    assert all((MISSIONS / f).is_file() for f in files)  # named relative to the base scenario's folder
    assert {c.overrides["plant.fmu"] for c in cases} == set(PLANTS)
    assert {c.variant for c in cases} == {"proposed", "proposed_sway", "best"}


@pytest.fixture(scope="module")
def built():
    ensure_python_built(BUILD, ["USVPlant", "USVController"])
    ensure_native_built(BUILD / "native", ["USVPlant", "USVPlantHiFi"], versions=(2,))


@pytest.mark.parametrize("plant", PLANTS, ids=["python", "native", "hifi"])
def test_a_short_mission_runs_on_every_plant_and_records_the_monitors(built, plant):
    """30 s of the lawnmower survey (its first leg and U-turn), `best`, the Python controller FMU."""
    res = run_scenario(MISSIONS / "mission.toml", variant="best", overrides={
        "controller.trajectory_file": "lawnmower.csv", "plant.fmu": plant, "stop_time": 30.0,
        "t_settle": 15.0})
    assert res.status == "ok", res.error
    assert res.metrics["rms_position_error"] < 0.3  # measured: 0.004 m on the paper's vessel, 0.12 m on CyberShip II
    for part in ("sway", "wave"):
        weight, ratio = res.outputs[f"controller.{part}_weight"], res.outputs[f"controller.{part}_ratio"]
        assert np.all((weight >= 0.0) & (weight <= 1.0)), part
        assert np.any(ratio > 0.0), part  # the monitor ran
        if not plant.endswith("HiFi"):  # the paper's vessel: the part's model describes it
            assert np.all(weight[ratio > 0.0] == 1.0), part

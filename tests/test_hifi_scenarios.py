"""The paper's cases on the higher-fidelity vessel (scenarios/case*_hifi.toml, the native
USVPlantHiFi with the Python controller on Table 1), and the sway-consistent reference against
the paper's on every shipped plant, through the orchestrator (short runs)."""
from pathlib import Path

import numpy as np
import pytest

from fmus.build.python import ensure_built as ensure_python_built
from fmus.build.native_models.usvplanthifi import CURRENT
from fmus.build.native import ensure_built as ensure_native_built
from orchestrator.runner import run_scenario
from orchestrator.spec.scenario import load_scenario
from orchestrator.spec.sweep import expand, load_sweep

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ROOT / "scenarios"
BUILD = ROOT / "build" / "fmus"
VARIANTS = ("proposed", "method_I", "method_II", "method_III", "proposed_sway")


@pytest.fixture(scope="module", autouse=True)
def built():
    ensure_python_built(BUILD, ["USVPlant", "USVController"])
    return ensure_native_built(BUILD / "native", ["USVPlant", "USVPlantHiFi"], versions=(2,))


def test_case_files_name_the_hifi_plant_and_every_method():
    for name in ("case1_hifi", "case2_hifi"):
        sc = load_scenario(SCENARIOS / f"{name}.toml")
        assert sc.instance("plant").fmu == "native/fmi2/USVPlantHiFi"  # a built-in name (orchestrator.fmi)
        assert set(VARIANTS) <= set(sc.variants)
        base = load_scenario(SCENARIOS / f"{name.replace('_hifi', '')}_{'line' if '1' in name else 'sine'}.toml")
        assert sc.instance("controller").parameters == base.instance("controller").parameters  # Table 1
        plant, paper = sc.instance("plant").parameters, base.instance("plant").parameters
        assert {k: v for k, v in paper.items() if k not in ("m11", "m22", "m33", "d11", "d22", "d33")} == plant


def test_current_sweep_is_every_method_and_best_x_8_directions_x_3_speeds_on_the_hifi_case():
    sweep = load_sweep(SCENARIOS / "sweep_current_hifi.toml")
    cases = expand(sweep, lambda parameter, variant: pytest.fail(f"no factor axis here: {parameter}"))
    assert len(cases) == (len(VARIANTS) + 1) * 8 * 3
    assert {c.variant for c in cases} == {*VARIANTS, "best"}
    directions = sorted({c.overrides["plant.current_direction"] for c in cases})
    assert np.allclose(np.diff(directions), np.pi / 4) and directions[0] == 0.0
    assert sorted({c.overrides["plant.current_speed"] for c in cases}) == [0.0, 0.1, 0.2]
    sc = load_scenario(sweep.scenario)
    assert sc.name == "case2_hifi" and {"current_speed", "current_direction"} <= set(CURRENT)


def test_case_I_on_the_hifi_vessel_every_method_ends_and_the_proposed_and_sway_modes_track():
    metrics = {}
    for variant in VARIANTS:
        res = run_scenario(SCENARIOS / "case1_hifi.toml", variant=variant, overrides={"stop_time": 50.0})
        assert res.status == "ok", (variant, res.error)
        metrics[variant] = res.metrics
    # measured over [20 s, 50 s]: proposed 0.31 m, proposed_sway 0.11 m (max 0.47, 0.26 m)
    for variant, rms, peak in (("proposed", 0.35, 0.6), ("proposed_sway", 0.18, 0.4)):
        assert metrics[variant]["rms_position_error"] < rms and metrics[variant]["max_position_error"] < peak, variant
    assert all(m["solver_failures"] == 0 for m in metrics.values())


SLOW_THRUSTERS = {"plant.tau_u_lag": 0.25, "plant.tau_r_lag": 0.25}  # CyberShip II, 0.25 s thruster lags


@pytest.mark.parametrize("plant, scenario, overrides", [
    ("USVPlant", "case1_line.toml", {}),                                   # the Python plant (Table 1)
    ("../build/fmus/native/fmi2/USVPlant.fmu", "case1_line.toml", {}),      # the native plant
    ("../build/fmus/native/fmi2/USVPlantHiFi.fmu", "case1_hifi.toml", {}),  # CyberShip II
    ("../build/fmus/native/fmi2/USVPlantHiFi.fmu", "case2_hifi.toml", {}),
    ("../build/fmus/native/fmi2/USVPlantHiFi.fmu", "case1_hifi.toml", SLOW_THRUSTERS),
], ids=["python", "native", "hifi", "hifi_case2", "hifi_slow_thrusters"])
def test_the_sway_mode_and_best_are_not_worse_than_the_papers_method_on_every_shipped_plant(plant, scenario,
                                                                                             overrides):
    """The limit cycles this guards against (best's oscillators started in the transient on CyberShip
    II: 0.32 m on Case I; the sway reference's unclipped lateral force with 0.3 s thruster lags:
    40 m) set in within 10 s."""
    sc = load_scenario(SCENARIOS / scenario).with_fmu("plant", plant)
    rms = {}
    for variant in ("proposed", "proposed_sway", "best"):
        res = run_scenario(sc, variant=variant, overrides={"stop_time": 40.0, **overrides})
        assert res.status == "ok", res.error
        rms[variant] = res.metrics["rms_position_error"]
    # measured over [20 s, 40 s] (m), proposed / proposed_sway / best: python and native 0.113 / 0.034 /
    # 0.0063; hifi 0.249 / 0.125 / 0.137, Case II 0.425 / 0.051 / 0.102, slow thrusters 0.234 / 0.122 / 0.154
    assert rms["proposed_sway"] <= rms["proposed"] and rms["best"] <= rms["proposed"], rms

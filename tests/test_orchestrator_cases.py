"""The shipped scenarios through the built FMUs (`make fmus`), and a swapped-in plant.

Closed-loop bounds (controller issue): position error below 0.5 m from 20 s on and RMS
over [20 s, end] below 0.25 m for the proposed method.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from orchestrator.fmi import resolve_fmu
from orchestrator.runner import run_scenario
from orchestrator.spec.scenario import load_scenario

SCENARIOS = Path(__file__).resolve().parents[1] / "scenarios"


@pytest.fixture(scope="module", autouse=True)
def built_fmus():
    """Fail (not skip) with the fix when the FMUs have not been built."""
    return [resolve_fmu(name) for name in ("USVPlant", "USVController")]


@pytest.mark.parametrize("case", ["case1_line", "case2_sine"])
def test_proposed_variant_meets_the_closed_loop_bounds(case):
    sc = load_scenario(SCENARIOS / f"{case}.toml")
    res = run_scenario(sc, variant="proposed")
    assert res.status == "ok", res.error
    assert res.time[-1] == pytest.approx(sc.experiment.stop_time)
    m = res.metrics
    assert m["max_position_error"] < 0.5
    assert m["rms_position_error"] < 0.25
    assert m["solver_failures"] < 0.05 * len(res.time)
    # the plant saturates at 48: the commands stay inside what the actuator sees
    assert m["peak_tau_u"] <= 48.0 + 1e-9 and m["peak_tau_r"] <= 48.0 + 1e-9
    # the observer follows the plant's true disturbance (5 + 5 sin(0.2 t) in surge)
    assert m["observer_rms_error_u"] < 0.5


@pytest.mark.parametrize("case", ["case1_line", "case2_sine", "case2_hil"])
def test_best_variant_of_every_case_file_beats_the_closed_loop_bounds_by_far(case):
    """61 s of each case with `best` (docs/beyond_the_paper.md; the HIL thrust loss acts at 60 s):
    within a tenth of the bounds of the proposed method."""
    res = run_scenario(SCENARIOS / f"{case}.toml", variant="best", overrides={"stop_time": 61.0})
    assert res.status == "ok", res.error
    m = res.metrics
    # measured (61 s): Case I/II 0.0051 / 0.014 m and 0.0055 / 0.014 m, case2_hil 0.013 / 0.036 m
    rms, peak = (0.025, 0.05)
    assert m["rms_position_error"] < rms and m["max_position_error"] < peak
    assert m["solver_failures"] == 0
    assert np.all(res.outputs["controller.wave_frequency_hat"][1:] > 0.0)  # the wave model runs (row 0: before it)


@pytest.mark.parametrize("variant", ["method_I", "method_II", "method_III"])
def test_other_variants_run_to_the_end(variant):
    res = run_scenario(SCENARIOS / "case2_sine.toml", variant=variant, overrides={"stop_time": 30.0})
    assert res.status == "ok", res.error
    assert res.time[-1] == pytest.approx(30.0)
    assert np.all(np.isfinite(res.outputs["plant.x"]))


def test_a_plant_with_other_names_runs_case1_through_a_mapping_table(tmp_path, test_fmus):
    text = (SCENARIOS / "case1_line.toml").read_text()
    head, _, _ = text.partition('[[fmus]]\nname = "plant"')
    mapping = {"x": "north", "y": "east", "psi": "heading", "u": "surge", "v": "sway",
               "r": "yaw_rate", "tau_u": "thrust", "tau_r": "moment"}
    plant = (f'[[fmus]]\nname = "plant"\nfmu = "{test_fmus["OtherUSV"].as_posix()}"\n'
             '[fmus.parameters]\nnorth0 = -1.0\n[fmus.mapping]\n'
             + "".join(f'{k} = "{v}"\n' for k, v in mapping.items()))
    path = tmp_path / "case1_other_plant.toml"
    path.write_text(head.replace("default_variant = \"proposed\"\n", "") + plant)
    sc = load_scenario(path)
    res = run_scenario(sc)
    assert res.status == "ok", res.error
    assert "plant.north" in res.outputs and "plant.x" not in res.outputs
    assert res.outputs["plant.north"][0] == -1.0
    assert res.metrics["max_position_error"] < 0.5
    assert res.metrics["rms_position_error"] < 0.25

"""`usv-cosim identify PLANT` (orchestrator/identify.py, docs/identify.md): the controller's model
fitted to a plant FMU from manoeuvres run on the plant alone, its errors, and the variant it writes."""
from __future__ import annotations

import tomllib

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from fmus.build.python import ensure_built as ensure_python_built
from fmus.build.native import ensure_built
from fmu_support import BUILD
from orchestrator import identify
from orchestrator.cli import main
from orchestrator.cli.run import parse_value
from orchestrator.runner import run_scenario

TABLE_1 = {"m11": 25.8, "m22": 33.8, "m33": 2.76, "d11": 12.0, "d22": 17.0, "d33": 0.5}
LIMITS_48 = {"tau_max_u": 48.0, "tau_min_u": -48.0, "tau_max_r": 48.0, "tau_min_r": -48.0}
SCALED = {"m11": 3 * 25.8, "m22": 3 * 33.8, "m33": 3 * 2.76, "d11": 4 * 12.0, "d22": 4 * 17.0, "d33": 4 * 0.5}
OTHER_NAMES = {"tau_u": "thrust", "tau_r": "moment", "u": "surge", "v": "sway", "r": "yaw_rate", "psi": "heading"}


@pytest.fixture(scope="module")
def native():
    built = ensure_built(BUILD / "native", ["USVPlant", "USVPlantHiFi", "USVController"], versions=(2,))
    return {name: built[name, 2] for name in ("USVPlant", "USVPlantHiFi", "USVController")}


def test_the_fits_integrator_agrees_with_scipys_solve_ivp():
    p = tuple(TABLE_1.values())
    nu0, step = np.array([0.3, -0.05, 0.1]), 0.1
    taus = np.array([[20.0 * np.sin(0.3 * k), 3.0 * np.cos(0.2 * k)] for k in range(100)])
    ours = identify.simulate(nu0, taus, p, step)
    nu = nu0
    for k, (tau_u, tau_r) in enumerate(taus):
        def rates(t, y):  # tau held over the step
            return identify.model_rates(*y, tau_u, tau_r, p)
        nu = solve_ivp(rates, (k * step, (k + 1) * step), nu, rtol=1e-11, atol=1e-12).y[:, -1]
        assert np.allclose(ours[k + 1], nu, rtol=0, atol=1e-6), k  # RK4 at 0.05 s: 8e-8 at most here
    assert np.max(np.abs(ours[-1])) > 0.1  # it moved


def assert_recovers(result: identify.Identified, truth: dict, tolerance: float) -> None:
    for name, value in truth.items():
        fitted = result.controller[name]
        assert abs(fitted - value) <= tolerance * abs(value), f"{name}: fitted {fitted:.6g}, true {value:.6g}"


def test_on_the_native_plant_it_recovers_table_1_and_the_limits_and_validates(native):
    result = identify.identify(identify.open_plant(str(native["USVPlant"])))
    assert_recovers(result, {**TABLE_1, **LIMITS_48}, 0.01)
    assert result.known == {**TABLE_1, **LIMITS_48}  # the plant's own values, from its parameters
    assert result.validation == "zig-zag 20/20" and max(result.nrmse.values()) < 1e-3
    assert any("disturbance off" in note for note in result.notes)
    assert not any("coupling" in note or "misses" in note for note in result.notes)


def test_on_the_python_plant_it_recovers_table_1():
    plant = ensure_python_built(BUILD, ["USVPlant"])["USVPlant"]
    result = identify.identify(identify.open_plant(str(plant)))
    assert_recovers(result, {**TABLE_1, **LIMITS_48}, 0.01)


def test_on_a_scaled_copy_it_recovers_masses_x3_and_damping_x4_and_other_limits(native):
    limits = {"tau_u_max": 30.0, "tau_r_max": 20.0}
    result = identify.identify(identify.open_plant(str(native["USVPlant"]), overrides={**SCALED, **limits}))
    assert_recovers(result, {**SCALED, "tau_max_u": 30.0, "tau_min_u": -30.0, "tau_max_r": 20.0,
                             "tau_min_r": -20.0}, 0.01)


def test_a_plant_with_its_own_names_and_asymmetric_thrust_is_identified_through_the_mapping(test_fmus):
    # OtherUSV (tests/conftest.py): eq. 1 with Table 1, its own names, disturbance and thrust limits
    plant = identify.open_plant(str(test_fmus["OtherUSV"]), OTHER_NAMES,
                                {"bias_surge": 0.0, "bias_sway": 0.0, "bias_yaw": 0.0, "thrust_min": -20.0})
    result = identify.identify(plant)
    assert_recovers(result, {**TABLE_1, **LIMITS_48, "tau_min_u": -20.0}, 0.01)
    assert result.known == {} and not any("disturbance" in note for note in result.notes)  # none of its names


def test_on_cybership_ii_proposed_tracks_no_worse_with_the_identified_model(native):
    """CyberShip II (coupled, nonlinear damping, thruster lag) is not eq. 1: the fit is the
    best diagonal model. The paper's method with it against the same with Table 1, the values
    case1_hifi.toml's controller uses for this vessel (Table 1 is its diagonal simplification)."""
    result = identify.identify(identify.open_plant(str(native["USVPlantHiFi"])))
    assert result.known.keys() == LIMITS_48.keys()  # it has no m11 .. d33 of its own
    assert_recovers(result, LIMITS_48, 0.01)  # observed without the model: its thrusters' own limits
    assert any(note.startswith("sway/yaw coupling present") for note in result.notes)
    table_1, identified = (
        run_scenario("case1_hifi", "proposed", {"stop_time": 60.0, "controller.fmu": str(native["USVController"]),
                                                **{f"controller.{k}": v for k, v in model.items()}})
        for model in ({}, result.controller))
    assert table_1.status == identified.status == "ok"
    assert identified.metrics["rms_position_error"] <= table_1.metrics["rms_position_error"]


@pytest.mark.parametrize("overrides, mapping, message", [
    ({"m11": 1e15}, {}, "did not respond to the surge steps manoeuvre: u stayed within"),
    ({"tau_u_max": 4.0}, {}, "saturates during the surge steps, zig-zag 10/10, turning circle manoeuvre"),
    ({"tau_r_max": 0.7}, {}, "saturates during the zig-zag 20/20 manoeuvre: at its yaw moment of 0.75"),
    ({"m33": 1e-5, "d33": 0.0}, {}, "diverged during the zig-zag 10/10 manoeuvre"),
    ({"m11": -1.0}, {}, "failed during the surge steps manoeuvre at t = 0 s"),
    ({}, {"tau_u": "tau_u_max"}, "contract input tau_u: FMU instance 'plant' (USVPlant) has 'tau_u_max' with "
                                 "causality 'parameter', not input"),
    ({}, {"u": "surge"}, "contract output u: FMU instance 'plant' (USVPlant) has no output 'surge'"),
    ({}, {"speed": "u"}, "'speed' is not a contract name identify uses"),
    ({"mass": 3.0}, {}, "--set mass: FMU instance 'plant' (USVPlant) has no parameter 'mass'"),
])
def test_a_plant_that_cannot_be_identified_gets_a_message_naming_the_problem(native, overrides, mapping, message):
    with pytest.raises(identify.UsvCosimError) as info:
        identify.identify(identify.open_plant(str(native["USVPlant"]), mapping, overrides))
    assert message in str(info.value)


def test_the_cli_prints_the_fit_writes_the_variant_and_the_run_takes_it(native, tmp_path, capsys):
    out = tmp_path / "identified.toml"
    args = ["identify", str(native["USVPlant"]), "--set", "m11=77.4", "--out", str(out)]
    assert main(args) == 0
    printed = capsys.readouterr().out
    assert "m11" in printed and "77.4" in printed and "validation (zig-zag 20/20, not used for the fit)" in printed
    variant = tomllib.loads(out.read_text())["variants"]["identified"]["controller"]
    assert variant["method"] == "proposed" and abs(variant["m11"] - 77.4) < 0.774
    # the printed command line's --set arguments are the variant's values, and a scenario takes them
    command = next(line for line in printed.splitlines() if "usv-cosim compare SCENARIO" in line)
    sets = dict(a.split("=", 1) for a in command.split("--set ")[1:])
    assert sets.pop("plant.m11").strip() == "77.4"
    controller = {k.strip().removeprefix("controller."): parse_value(v.strip()) for k, v in sets.items()}
    assert controller == pytest.approx({k: v for k, v in variant.items() if k != "method"}, rel=1e-5)
    scenario_text = (BUILD.parents[1] / "scenarios" / "case1_line.toml").read_text()
    (tmp_path / "case.toml").write_text(scenario_text + "\n" + out.read_text())
    from orchestrator.spec.scenario import load_scenario

    sc = load_scenario(tmp_path / "case.toml").with_variant("identified")
    assert sc.instance("controller").parameters["m11"] == variant["m11"]


def test_a_bad_option_is_an_error_of_the_cli(native, tmp_path, capsys):
    assert main(["identify", str(native["USVPlant"]), "--force", "-1"]) == 2
    assert "--force must be a positive number, got -1.0" in capsys.readouterr().err
    assert main(["identify", str(native["USVPlant"]), "--out", str(tmp_path)]) == 2
    assert f"--out {tmp_path} is a folder: give the path of the .toml file to write" in capsys.readouterr().err


def test_the_plant_starts_at_rest_without_disturbance_unless_set(native):
    plant = identify.open_plant(str(native["USVPlant"]), overrides={"plant.dist_u_bias": 2.0, "x0": 3})
    assert plant.parameters["dist_u_bias"] == 2.0 and plant.parameters["x0"] == 3.0
    assert plant.parameters["dist_r_amp"] == plant.parameters["u0"] == 0.0
    assert "dist_u_bias" not in plant.notes[0] and "dist_v_bias" in plant.notes[0]
    assert plant.notes[1] == "disturbance on by --set (dist_u_bias): it biases the fit"

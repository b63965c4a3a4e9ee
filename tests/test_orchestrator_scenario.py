"""Scenario loading and checking: every bad scenario fails with a message naming the problem."""
from __future__ import annotations

import dataclasses
import textwrap
from pathlib import Path

import pytest

from orchestrator.errors import ScenarioError
from orchestrator.runner import run_scenario
from orchestrator.bind import check_scenario
from orchestrator.spec.hil import HILSpec, LinkSpec, RealtimeSpec
from orchestrator.spec.scenario import load_scenario, parse_scenario

REPO = Path(__file__).resolve().parents[1]

TOY = """
name = "toy"
{top}
[experiment]
stop_time = {stop}
step_size = {step}
[[fmus]]
name = "controller"
fmu = "{controller}"
[fmus.parameters]
gain = 2.0
{ctrl_params}
[[fmus]]
name = "plant"
fmu = "{plant}"
[fmus.parameters]
x0 = -1.0
{plant_extra}
[variants.fast]
controller.gain = 4.0
"""


def write(tmp_path: Path, fmus: dict, **fields) -> Path:
    """A toy scenario file (ToyController + ToyPlant) with fields substituted."""
    values = dict(top="", stop=1.0, step=0.1, controller=fmus["ToyController"].as_posix(),
                  plant=fmus["ToyPlant"].as_posix(), ctrl_params="", plant_extra="")
    values.update(fields)
    path = tmp_path / "toy.toml"
    path.write_text(textwrap.dedent(TOY.format(**values)))
    return path


def test_shipped_scenarios_load_with_the_paper_values():
    c1 = load_scenario(REPO / "scenarios" / "case1_line.toml")
    c2 = load_scenario(REPO / "scenarios" / "case2_sine.toml")
    for sc in (c1, c2):
        assert list(sc.variants) == ["proposed", "method_I", "method_II", "method_III", "proposed_sway", "best",
                                     "native_fmi2", "native_fmi3", "native_me_fmi2", "native_me_fmi3", "native_best"]
        assert [s.name for s in sc.fmus] == ["controller", "plant"]
        plant = sc.instance("plant").parameters
        assert (plant["x0"], plant["dist_u_bias"], plant["dist_v_amp"], plant["dist_r_omega"]) == (-1.0, 5.0, 1.0, 0.2)
        assert sc.experiment.step_size == 0.1 and sc.experiment.t_settle == 20.0
    assert c1.experiment.stop_time == 100.0 and c2.experiment.stop_time == 150.0
    assert c1.instance("controller").parameters["trajectory_slope"] == 0.3
    assert c2.instance("controller").parameters["trajectory_amplitude"] == 10.0
    assert c1.with_variant("method_II").instance("controller").parameters["method"] == "method_II"
    me = c2.with_variant("native_me_fmi3").instance("plant")
    assert (me.fmu, me.interface, me.relative_tolerance) == ("native/fmi3/USVPlant", "model_exchange", 1e-8)
    assert me.parameters == c2.instance("plant").parameters


def test_default_connections_follow_the_contract_and_mapping():
    sc = parse_scenario({
        "fmus": [{"name": "controller", "fmu": "USVController"},
                 {"name": "plant", "fmu": "other.fmu", "mapping": {"x": "north", "tau_u": "thrust"}}],
    })
    cons = {str(c) for c in sc.connections}
    assert "plant.north -> controller.x" in cons
    assert "controller.tau_u -> plant.thrust" in cons
    assert "plant.y -> controller.y" in cons
    assert len(cons) == 8


@pytest.mark.parametrize("entry, message", [
    ({"name": "a", "fmu": "a.fmu", "mapping": {"x": "north"}},
     "fmus[0]: `mapping` renames the contract's variables of a role: set `role` (plant, controller)"),
    ({"name": "plant", "fmu": "a.fmu", "mapping": {"tau_x": "thrust"}},
     "fmus[0] mapping: 'tau_x' is not a variable of the plant contract (docs/interface.md); nearest: tau_u"),
])
def test_a_mapping_names_the_contract_variables_of_a_role(entry, message):
    with pytest.raises(ScenarioError) as caught:
        parse_scenario({"fmus": [entry], "connections": []})
    assert message in str(caught.value)


def test_hil_tables_are_parsed_into_typed_specs():
    sc = parse_scenario({"fmus": [{"name": "controller", "fmu": "a.fmu"}, {"name": "plant", "fmu": "b.fmu"}],
                         "links": [{"to": "controller.x", "delay": 0.2}], "seed": 7, "events": [], "realtime": {}})
    assert sc.hil == HILSpec(seed=7, links=(LinkSpec("controller.x", delay=0.2),), events=(), realtime=RealtimeSpec())
    with pytest.raises(dataclasses.FrozenInstanceError):
        sc.hil = HILSpec()  # specs are frozen: with_variant/with_overrides return new ones


def test_overrides_and_variants_apply_without_changing_the_original(tmp_path, test_fmus):
    sc = load_scenario(write(tmp_path, test_fmus))
    new = sc.with_variant("fast").with_overrides({"plant.x0": -3.0, "stop_time": 2.0})
    assert new.instance("controller").parameters["gain"] == 4.0
    assert new.instance("plant").parameters["x0"] == -3.0 and new.experiment.stop_time == 2.0
    assert sc.instance("plant").parameters["x0"] == -1.0 and sc.experiment.stop_time == 1.0


@pytest.mark.parametrize("fields, message", [
    (dict(step=0.0), "step_size must be positive"),
    (dict(step=-0.1), "step_size must be positive"),
    (dict(stop=0.0), "stop_time (0.0 s) must be after start_time"),
    (dict(stop=1.05), "is not a whole number of steps of 0.1 s"),
    (dict(top='colour = "red"'), "unknown key(s) colour"),
    (dict(top='default_variant = "slow"'), "default_variant 'slow' is not one of the variants (fast)"),
])
def test_structural_errors_are_named(tmp_path, test_fmus, fields, message):
    with pytest.raises(ScenarioError) as err:
        load_scenario(write(tmp_path, test_fmus, **fields))
    assert message in str(err.value)


def test_missing_variant_lists_the_variants(tmp_path, test_fmus):
    with pytest.raises(ScenarioError, match=r"no variant 'method_IV'; variants: fast"):
        run_scenario(write(tmp_path, test_fmus), variant="method_IV")


def test_missing_fmu_path_is_named(tmp_path, test_fmus):
    path = write(tmp_path, test_fmus, plant="does/not/exist.fmu")
    with pytest.raises(ScenarioError, match=r"FMU file '.*does/not/exist.fmu' does not exist"):
        run_scenario(path)


def test_missing_builtin_fmu_says_how_to_build_it(tmp_path, test_fmus, monkeypatch):
    monkeypatch.setenv("USV_COSIM_FMU_DIR", str(tmp_path / "empty"))
    with pytest.raises(ScenarioError, match=r"built-in FMU 'USVPlant' not found at .*empty.*usv-cosim fmus build"):
        check_scenario(load_scenario(write(tmp_path, test_fmus, plant="USVPlant")))


def test_an_installed_package_finds_its_builtin_fmus_in_the_user_cache(tmp_path, test_fmus, monkeypatch):
    from orchestrator.fmi import files
    monkeypatch.delenv("USV_COSIM_FMU_DIR", raising=False)
    assert files.builtin_dir() == files.REPO_ROOT / "build" / "fmus"  # a source checkout: `make fmus`
    monkeypatch.setattr(files, "in_source_checkout", lambda: False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    assert files.builtin_dir().is_relative_to(tmp_path / "cache" / "usv-cosim")
    with pytest.raises(ScenarioError, match=r"'USVPlant' not found at .*cache/usv-cosim/.*usv-cosim fmus build"):
        check_scenario(load_scenario(write(tmp_path, test_fmus, plant="USVPlant")))


def test_unknown_parameter_lists_nearest_names(tmp_path, test_fmus):
    path = write(tmp_path, test_fmus, ctrl_params="gian = 3.0")
    with pytest.raises(ScenarioError, match=r"parameter controller.gian: .*has no parameter/input 'gian'; "
                                            r"nearest: gain"):
        run_scenario(path)


def test_unknown_override_parameter_is_named(tmp_path, test_fmus):
    with pytest.raises(ScenarioError, match=r"plant.mass.*has no parameter/input 'mass'"):
        run_scenario(write(tmp_path, test_fmus), overrides={"plant.mass": 3.0})


def test_connection_to_missing_variable_lists_nearest_names(tmp_path, test_fmus):
    path = write(tmp_path, test_fmus, top='connections = [{from = "plant.xx", to = "controller.x"}]')
    with pytest.raises(ScenarioError, match=r"connection plant.xx -> controller.x: .*has no output 'xx'; "
                                            r"nearest: x"):
        check_scenario(load_scenario(path))


def test_unconnected_controller_input_is_named(tmp_path, test_fmus):
    cons = ", ".join(f'{{from = "plant.{n}", to = "controller.{n}"}}' for n in ("x", "y", "psi", "u", "v"))
    cons += ', {from = "controller.tau_u", to = "plant.tau_u"}, {from = "controller.tau_r", to = "plant.tau_r"}'
    path = write(tmp_path, test_fmus, top=f"connections = [{cons}]")
    with pytest.raises(ScenarioError, match=r"input controller.r is not connected"):
        check_scenario(load_scenario(path))


def test_wrong_parameter_type_is_named(tmp_path, test_fmus):
    path = write(tmp_path, test_fmus, ctrl_params='x_target = "far"')
    with pytest.raises(ScenarioError, match=r"controller.x_target is Real: give a number, not 'far'"):
        run_scenario(path)


def test_a_scenario_with_its_variant_applied_runs_that_variant_once(tmp_path, test_fmus):
    path = write(tmp_path, test_fmus, top='default_variant = "slow"')
    path.write_text(path.read_text() + "[variants.slow]\ncontroller.gain = 1.0\n")
    fast = load_scenario(path).with_variant("fast")
    assert fast.with_variant(None) is fast and fast.with_variant("fast") is fast
    result = run_scenario(fast)
    assert result.variant == "fast"
    # ToyController: tau_u = gain * (x_target - x) with x_target = 1, x0 = -1: 8 N at gain 4 (slow: 2 N)
    assert result.outputs["controller.tau_u"][1] == pytest.approx(4.0 * (1.0 - result.outputs["plant.x"][0]))
    with pytest.raises(ScenarioError, match="already has variant 'fast' applied: apply 'slow' to the scenario as loaded"):
        fast.with_variant("slow")


def test_a_waypoint_file_beside_the_scenario_is_found_from_any_working_directory(tmp_path, monkeypatch, test_fmus):
    """A relative trajectory_file (in the file, a variant or an override) that names a file in the
    scenario's folder becomes its absolute path; one not there is passed to the FMU as given."""
    folder = tmp_path / "mission"
    folder.mkdir()
    (folder / "track.csv").write_text("t,x,y\n")
    path = write(folder, test_fmus, ctrl_params='trajectory_file = "track.csv"')
    monkeypatch.chdir(tmp_path)
    sc = load_scenario(path)
    assert sc.instance("controller").parameters["trajectory_file"] == str((folder / "track.csv").resolve())
    other = sc.with_overrides({"controller.trajectory_file": "elsewhere/track.csv"})
    assert other.instance("controller").parameters["trajectory_file"] == "elsewhere/track.csv"
    back = other.with_overrides({"controller.trajectory_file": "track.csv"})
    assert back.instance("controller").parameters["trajectory_file"] == str((folder / "track.csv").resolve())

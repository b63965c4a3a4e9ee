"""SSP export and import: the SSP 1.0 schemas, FMPy running the exported Case I (libcosim,
ecos and the fmu-manipulation-toolbox: tests/test_engines.py), export-then-import bit for bit,
every shipped scenario, a scenario naming an SSP system, and the one-line errors of bad archives."""
from __future__ import annotations

import dataclasses
import io
import math
import re
import subprocess
import sys
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy.ssp.ssd import validate_tree
from lxml import etree

from orchestrator import fmi
from orchestrator.bind import check_scenario
from orchestrator.cli import main as cli_main
from orchestrator.errors import ScenarioError
from orchestrator.report import files
from orchestrator.runner import run_scenario
from orchestrator.spec.scenario import Connection, load_scenario
from orchestrator.ssp import reader
from orchestrator.ssp.format import tag
from orchestrator.ssp.writer import PARAMETER_SET_NAME, export_ssp

ROOT = Path(__file__).resolve().parents[1]
CASE1 = ROOT / "scenarios" / "case1_line.toml"
EXAMPLE = ROOT / "examples" / "case1_ssp_fmpy.py"
# wall-clock: differs from run to run
WALL_CLOCK = "controller.solve_time"


@pytest.fixture(scope="module")
def case1_ssp(tmp_path_factory) -> Path:
    """Case I exported for a Jacobi engine (the default)."""
    out = tmp_path_factory.mktemp("ssp") / "case1.ssp"
    assert cli_main(["export", str(CASE1), "--ssp", str(out)]) == 0
    return out


def ssd_root(path: Path) -> ET.Element:
    with zipfile.ZipFile(path) as z:
        return ET.fromstring(z.read("SystemStructure.ssd"))


def q(name: str) -> str:
    prefix, _, local = name.partition(":")
    return tag(prefix, local)


# ---- the archive ------------------------------------------------------------------

def test_export_is_valid_against_the_ssp_1_0_schemas_fmpy_ships(case1_ssp):
    with zipfile.ZipFile(case1_ssp) as z:
        names = set(z.namelist())
        ssd_text = z.read("SystemStructure.ssd")
        validate_tree(etree.fromstring(ssd_text), "SystemStructureDescription.xsd")
        ssvs = sorted(n for n in names if n.endswith(".ssv"))
        for name in ssvs:
            validate_tree(etree.fromstring(z.read(name)), "SystemStructureParameterValues.xsd")
    assert names == {"SystemStructure.ssd", "resources/USVController.fmu", "resources/USVPlant.fmu",
                     "resources/controller.ssv", "resources/plant.ssv"}
    assert ssvs == ["resources/controller.ssv", "resources/plant.ssv"]
    # libcosim reads the tags literally: the ssd:/ssc: prefixes, never a default namespace
    assert b"<ssd:SystemStructureDescription " in ssd_text and b"<ssc:Real " in ssd_text
    assert b'xmlns="' not in ssd_text
    with pytest.raises(Exception, match="Failed to validate"):  # the schema check can fail
        validate_tree(etree.fromstring(ssd_text.replace(b'kind="input"', b'kind="sideways"', 1)),
                      "SystemStructureDescription.xsd")


def test_export_holds_the_experiment_bindings_and_typed_connectors(case1_ssp):
    root = ssd_root(case1_ssp)
    exp = root.find(q("ssd:DefaultExperiment"))
    assert (exp.get("startTime"), exp.get("stopTime")) == ("0.0", "100.0")
    step = exp.find(f"{q('ssd:Annotations')}/{q('ssc:Annotation')}/{q('osp:Algorithm')}/{q('osp:FixedStepAlgorithm')}")
    assert step.get("baseStepSize") == "0.1"
    sc = load_scenario(CASE1).with_variant(None)
    resolved = check_scenario(sc)
    components = root.findall(f"{q('ssd:System')}/{q('ssd:Elements')}/{q('ssd:Component')}")
    assert [c.get("name") for c in components] == ["controller", "plant"]
    for c in components:
        assert len(c.findall(f"{q('ssd:ParameterBindings')}/{q('ssd:ParameterBinding')}")) == 1  # libcosim: the first only
        variables = fmi.variables(resolved[c.get("name")].description)
        connectors = {con.get("name"): con for con in c.iter(q("ssd:Connector"))}
        needed = {name for name, value in sc.instance(c.get("name")).parameters.items() if not isinstance(value, str)}
        needed |= {v for con in sc.connections for i, v in ((con.source, con.source_variable),
                                                              (con.target, con.target_variable)) if i == c.get("name")}
        assert needed <= set(connectors)
        for name, con in connectors.items():
            var = variables[name]
            assert con.get("kind") == var.causality
            (kind,) = list(con)
            assert kind.tag == q(f"ssc:{'Integer' if var.type == 'Enumeration' else var.type}")  # libcosim reads
            # no Enumeration connectors
            assert kind.get("unit") == var.unit
    units = {u.get("name") for u in root.iter(q("ssc:Unit"))}
    assert {"m", "rad/s", "N.m", "kg.m2"} <= units


def test_string_parameters_are_bound_but_never_connectors(case1_ssp):
    """OMSimulator refuses a String connector; the value stays in the ParameterSet."""
    with zipfile.ZipFile(case1_ssp) as z:
        ssd_text, ssv = z.read("SystemStructure.ssd"), z.read("resources/controller.ssv").decode()
    assert b"ssc:String" not in ssd_text
    assert '<ssv:Parameter name="method_name">\n      <ssv:String value="proposed" />' in ssv  # the companion,
    assert "method_name" not in load_scenario(case1_ssp).instance("controller").parameters  # dropped on reading


def test_an_enumeration_is_bound_as_the_integer_engines_apply_with_its_item_named(case1_ssp, tmp_path):
    with zipfile.ZipFile(case1_ssp) as z:
        ssv = z.read("resources/controller.ssv").decode()
    assert '<ssv:Parameter name="method" description="proposed">\n      <ssv:Integer value="1" />' in ssv
    assert '<ssv:Parameter name="trajectory_kind" description="line">\n      <ssv:Integer value="1" />' in ssv
    assert load_scenario(case1_ssp).instance("controller").parameters["method"] == 1  # read back: the value
    # the SSP standard's form, an ssv:Enumeration with the item's name, is read too
    named = edited(case1_ssp, tmp_path / "named.ssp", member=("resources/controller.ssv", sub(
        r'<ssv:Parameter name="method" description="proposed">\s*<ssv:Integer value="1" />',
        '<ssv:Parameter name="method"><ssv:Enumeration value="method_II" />')))
    sc = load_scenario(named)
    assert sc.instance("controller").parameters["method"] == "method_II"
    assert fmi.typed_value(fmi.variables(check_scenario(sc)["controller"].description)["method"], "method_II",
                           "method") == 3
    wrong = edited(case1_ssp, tmp_path / "wrong.ssp", member=("resources/controller.ssv", sub(
        r'<ssv:Parameter name="method" description="proposed">\s*<ssv:Integer value="1" />',
        '<ssv:Parameter name="method"><ssv:Enumeration value="method_IV" />')))
    with pytest.raises(ScenarioError, match=r"controller.method = 'method_IV' is not an item of the FMU's "
                                            r"Enumeration: give one of 'proposed' \(1\), 'method_I' \(2\)"):
        check_scenario(load_scenario(wrong))


LABELS = '''
class Labels(Fmi2Slave):
    """A String output `label` and a String input `label_in`."""
    def __init__(self, **kw):
        super().__init__(**kw)
        self.label, self.label_in = "a", ""
        self.register_variable(String("label", causality=C.output, variability=V.discrete))
        self.register_variable(String("label_in", causality=C.input, variability=V.discrete))
    def do_step(self, t, dt):
        return True
'''


def test_a_string_connection_is_refused_by_name(tmp_path, monkeypatch):
    import conftest

    monkeypatch.setitem(conftest.SOURCES, "Labels", LABELS)
    fmu = conftest.build_fmu("Labels", tmp_path / "fmu")
    sc = load_scenario(CASE1).with_variant(None)
    labels = (dataclasses.replace(sc.fmus[0], name=n, fmu=str(fmu), role=None, parameters=p, mapping={})
              for n, p in (("a", {"label_in": "x"}), ("b", {})))
    sc = dataclasses.replace(sc, fmus=(*sc.fmus, *labels),
                             explicit_connections=(*sc.connections, Connection("a", "label", "b", "label_in")))
    check_scenario(sc)  # a scenario may connect Strings
    with pytest.raises(ScenarioError, match=r"connection a.label -> b.label_in joins String variables: an exported "
                                            r"archive has no String connectors \(OMSimulator refuses them\); give "
                                            r"b.label_in a parameter value instead"):
        export_ssp(sc, tmp_path / "labels.ssp")
    assert not (tmp_path / "labels.ssp").exists()


def test_every_parameter_set_has_the_one_name_an_engine_initialises_with(case1_ssp):
    """ecos applies the sets of the name given to init(parameter_set=...), and none without."""
    with zipfile.ZipFile(case1_ssp) as z:
        names = {n: ET.fromstring(z.read(n)).get("name") for n in z.namelist() if n.endswith(".ssv")}
    assert names == {"resources/controller.ssv": PARAMETER_SET_NAME, "resources/plant.ssv": PARAMETER_SET_NAME}


def test_the_system_carries_omsimulators_fixed_step_master(case1_ssp):
    """OMSimulator imports no System without its annotation and steps at its own 1 ms
    otherwise; it reads the tags literally (pugixml), so the oms: prefix matters too."""
    root = ssd_root(case1_ssp)
    (annotation,) = root.findall(f"{q('ssd:System')}/{q('ssd:Annotations')}/{q('ssc:Annotation')}")
    assert annotation.get("type") == "org.openmodelica"
    (master,) = annotation.findall(f"{q('oms:Annotations')}/{q('oms:SimulationInformation')}/{q('oms:FixedStepMaster')}")
    assert master.get("description") == "oms-ma" and float(master.get("stepSize")) == 0.1
    exp = root.find(q("ssd:DefaultExperiment"))  # OMSimulator's start and stop times
    assert (float(exp.get("startTime")), float(exp.get("stopTime"))) == (0.0, 100.0)
    with zipfile.ZipFile(case1_ssp) as z:
        assert b'<oms:FixedStepMaster stepSize="0.1" description="oms-ma"' in z.read("SystemStructure.ssd")


def test_an_archive_with_only_the_openmodelica_step_size_runs_with_it(tmp_path, case1_ssp):
    """What OMSimulator writes: its annotation, no OSP one."""
    oms_only = edited(case1_ssp, tmp_path / "oms.ssp", ssd=lambda text: sub(
        r'(?s)<ssc:Annotation type="com.opensimulationplatform">.*?</ssc:Annotation>', "")(
        text.replace('stepSize="0.1"', 'stepSize="0.050000"')))
    assert load_scenario(oms_only).experiment.step_size == 0.05


def test_export_compensates_the_jacobi_step_and_says_so_in_one_line(tmp_path, capsys):
    out = tmp_path / "c1.ssp"
    assert cli_main(["export", str(CASE1), "--ssp", str(out), "--set", "controller.actuation_delay=0.2"]) == 0
    lines = capsys.readouterr().out.splitlines()
    ordering = [line for line in lines if line.startswith("ordering:")]
    assert len(ordering) == 1
    assert "controller.actuation_delay = 0.3 s (was 0.2 s)" in ordering[0]
    assert not any(line.startswith("left out") for line in lines)  # Case I has no links, events, [realtime]
    back = load_scenario(out)
    assert back.experiment.algorithm == "jacobi"
    assert back.instance("controller").parameters["actuation_delay"] == 0.3
    assert "measurement_delay" not in back.instance("controller").parameters  # a sensor delay is not added
    assert cli_main(["export", str(CASE1), "--ssp", str(out), "--as-is"]) == 0
    assert "Gauss-Seidel kept" in capsys.readouterr().out
    back = load_scenario(out)
    assert back.experiment.algorithm == "gauss_seidel"
    assert "actuation_delay" not in back.instance("controller").parameters


def test_the_jacobi_export_keeps_the_hifi_vessel_on_track_where_jacobi_as_is_loses_it(tmp_path):
    # CyberShip II (docs/hifi_vessel.md), 40 s: the export's actuation_delay (0.270 m) against
    # Gauss-Seidel and against the same scenario run Jacobi uncompensated (3.2 m, max 5.1 m)
    sc = load_scenario(ROOT / "scenarios" / "case1_hifi.toml").with_variant(None).with_overrides({"stop_time": 40.0})
    exported = export_ssp(sc, tmp_path / "hifi.ssp")
    assert exported.scenario.instance("controller").parameters["actuation_delay"] == 0.1
    rms = {name: run_scenario(s).metrics["rms_position_error"]
           for name, s in (("gauss_seidel", sc), ("jacobi", sc.with_overrides({"algorithm": "jacobi"})),
                           ("export", exported.path))}
    assert rms["export"] < 1.1 * rms["gauss_seidel"]
    assert rms["jacobi"] > 5.0 * rms["export"]


# (a scenario with a remote unit, a DCP slave, is refused by name: tests/test_remote.py)
@pytest.mark.parametrize("scenario", sorted(p.name for p in (ROOT / "scenarios").glob("case*.toml")
                                            if not any(f.remote for f in load_scenario(p).fmus)))
def test_every_shipped_scenario_exports_and_names_what_it_left_out(tmp_path, capsys, scenario):
    sc = load_scenario(ROOT / "scenarios" / scenario)
    result = export_ssp(sc.with_variant(None), tmp_path / "x.ssp")
    back = load_scenario(result.path)
    resolved = check_scenario(back)
    # the same values, an Enumeration's item name (the scenario's) as its value (the archive's)
    assert [{k: fmi.typed_value(fmi.variables(resolved[s.name].description)[k], v, k) for k, v in s.parameters.items()}
            for s in result.scenario.fmus] == [s.parameters for s in back.fmus]
    assert back.connections == result.scenario.connections
    left = [n for n in result.notes if n.startswith("left out")]
    assert len(left) == bool(sc.hil.links) + bool(sc.hil.events) + (sc.hil.realtime != type(sc.hil.realtime)())
    if sc.hil.links:
        assert left[0].startswith("left out: [[links]] on ") and "SSP has no delays, noise or dropouts" in left[0]
    if scenario == "case2_hil.toml":
        assert "[[links]] on controller.x, controller.y" in left[0] and "seed 2022" in left[0]
    if sc.hil.events:
        assert any(n.startswith("left out: [[events]] ") for n in left)
    if scenario == "case2_hil.toml":
        assert any("[[events]] scale plant.tau_u at 60 s" in n for n in left)


def test_export_works_for_any_fmu_of_the_contract(tmp_path, test_fmus):
    """Nothing of the export depends on which FMUs they are (the native ones included)."""
    sc = load_scenario(CASE1).with_variant(None)
    toy = sc.with_fmu("plant", str(test_fmus["ToyPlant"])).with_fmu("controller", str(test_fmus["ToyController"]))
    toy = dataclasses.replace(toy.with_overrides({"stop_time": 1.0, "t_settle": 0.0}),  # the toys have none of Case I's parameters
                              fmus=tuple(dataclasses.replace(s, parameters={}) for s in toy.fmus))
    result = export_ssp(toy, tmp_path / "toy.ssp")
    assert "not compensated: no controller with a Real parameter actuation_delay" in result.notes[0]
    assert fmi.validate_ssp(result.path) == []
    a, b = run_scenario(result.scenario), run_scenario(result.path)
    assert all(np.array_equal(a.outputs[k], b.outputs[k]) for k in a.outputs)


# ---- FMPy (the other engines: tests/test_engines.py) ----------------------------------

def test_fmpy_simulates_the_exported_case1_and_it_tracks(case1_ssp):
    out = subprocess.run([sys.executable, str(EXAMPLE), str(case1_ssp), "40"], cwd=ROOT,
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    words = out.stdout.split()
    rms, rows, finite = float(words[1]), int(words[3]), words[5]
    assert finite == "True" and rows in (400, 401)  # FMPy adds up the steps: a 401st may start at 39.999... s
    ours = run_scenario(case1_ssp, overrides={"stop_time": 40.0}).metrics["rms_position_error"]
    assert 0.05 < ours < 0.3
    assert rms == pytest.approx(ours, rel=0.1)


def run_fmpy(path: Path, stop_time: float, columns: list[str]) -> np.ndarray:
    """Rows of `columns` after each step of 0.1 s of FMPy's SSP simulation (fmpy.ssp), given the
    archive's parameters as examples/case1_ssp_fmpy.py does: every one but the Strings, which
    FMPy cannot set (Booleans as bool)."""
    from fmpy.ssp.simulation import simulate_ssp
    from fmpy.ssp.ssd import Parameter, ParameterSet, read_ssd

    ssd = read_ssd(str(path))
    parameters = [Parameter(name=f"{c.name}.{p.name}", type=p.type,
                            value=p.value == "true" if p.type == "Boolean" else p.value)
                  for c in ssd.system.elements for b in c.parameterBindings for s in b.parameterValues
                  for p in s.parameters if p.type != "String"]
    result = simulate_ssp(str(path), stop_time=stop_time, step_size=0.1, parameter_set=ParameterSet(parameters=parameters))
    steps = int(round(stop_time / 0.1))  # FMPy adds up the steps: a last one may start at stop_time - 1e-15 s
    return np.column_stack([result[c][:steps] for c in columns])


CASE2 = ROOT / "scenarios" / "case2_sine.toml"
FROM_THE_ORIGIN = {"plant.x0": 0.0}  # every plant output 0 at the start, as FMPy's connections start
TRACK = ["plant.x", "plant.y", "plant.psi", "controller.x_ref", "controller.y_ref", "controller.tau_u",
         "controller.tau_r", "controller.wave_frequency_hat"]


@pytest.mark.parametrize("variant", ["best", "native_best"])
def test_fmpy_which_drops_strings_runs_the_exported_case2_best_as_we_do(tmp_path, variant):
    """The choices reach FMPy as Enumerations: Case II (sine) with the wave model, not the
    controller's defaults (Case I's line, `proposed`). From rest at the origin: FMPy starts
    every connection at 0 (fmpy.ssp.simulation), not at the FMUs' initial outputs."""
    sc = load_scenario(CASE2).with_variant(variant).with_overrides(FROM_THE_ORIGIN | {"stop_time": 12.0,
                                                                                      "t_settle": 2.0})
    path = export_ssp(sc, tmp_path / "best.ssp").path
    ours = run_scenario(path)
    mine = np.column_stack([ours.outputs[c][1:] for c in TRACK])
    got = run_fmpy(path, 12.0, TRACK)
    assert got.shape == mine.shape and np.all(np.isfinite(got))
    assert np.max(np.abs(got[:, :2] - mine[:, :2])) < 1e-6  # m: the same track
    assert np.max(np.abs(got - mine)) < 1e-6
    assert got[-1, -1] > 0.0  # the wave model ran (its frequency estimate; 0 with disturbance_model constant)


ROUTE2 = "t,x,y\n" + "".join(f"{4.0 * i},{2.0 * i},{3.0 + 2.0 * math.sin(0.4 * i)!r}\n" for i in range(11))


@pytest.mark.parametrize("controller", ["USVController", "native/fmi2/USVController", "native/fmi3/USVController"])
def test_an_exported_waypoint_scenario_runs_from_another_folder_and_in_fmpy_as_we_run_it(tmp_path, monkeypatch,
                                                                                     controller):
    """The archive carries the waypoint file in the controller FMU's resources, where the FMU
    finds it (FMI 2.0 fmuResourceLocation, FMI 3.0 resourcePath): neither the file the scenario
    named nor the working directory is needed, nor the String trajectory_file (FMPy drops it)."""
    route = tmp_path / "here" / "route.csv"
    route.parent.mkdir()
    route.write_text(ROUTE2)
    sc = load_scenario(CASE1).with_variant(None).with_fmu("controller", controller).with_overrides(FROM_THE_ORIGIN | (
        {"stop_time": 6.0, "t_settle": 1.0, "controller.trajectory_kind": "waypoints",
         "controller.trajectory_file": str(route)}))
    exported = export_ssp(sc, tmp_path / "route.ssp")
    before = run_scenario(exported.scenario)  # the exported scenario, its file where the scenario says
    assert before.status == "ok", before.error
    route.unlink()
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    ours = run_scenario(exported.path)
    assert ours.status == "ok", ours.error
    assert all(np.array_equal(before.outputs[c], ours.outputs[c]) for c in TRACK)
    x_ref, y_ref = ours.outputs["controller.x_ref"][-1], ours.outputs["controller.y_ref"][-1]
    on_route = np.interp(x_ref, [2.0 * i for i in range(11)], [3.0 + 2.0 * math.sin(0.4 * i) for i in range(11)])
    assert abs(y_ref - on_route) < 0.1 < abs(y_ref - (0.3 * x_ref + 4.0))  # the route (a spline through the
    # waypoints) after the transition, not the controller's default line
    if "fmi3" not in controller:  # FMPy's SSP simulation instantiates FMI 1.0 and 2.0 FMUs only
        got = run_fmpy(exported.path, 6.0, TRACK)
        assert np.max(np.abs(got - np.column_stack([ours.outputs[c][1:] for c in TRACK]))) < 1e-6


def test_a_waypoint_file_the_fmu_cannot_find_is_an_error_naming_where_it_looked(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    sc = load_scenario(CASE1).with_variant(None).with_overrides(
        {"stop_time": 1.0, "t_settle": 0.0, "controller.trajectory_kind": "waypoints",
         "controller.trajectory_file": "nowhere.csv"})
    result = run_scenario(sc)
    assert result.status == "failed"
    assert re.search(r"trajectory_file = 'nowhere.csv' does not exist: looked for \S+/resources/nowhere.csv and "
                     + re.escape(str(tmp_path / "nowhere.csv")), result.error), result.error


# ---- round trip -------------------------------------------------------------------

def csv_without_wall_clock(path: Path) -> list[str]:
    lines = path.read_text().splitlines()
    drop = lines[0].split(",").index(WALL_CLOCK)
    return [",".join(v for i, v in enumerate(line.split(",")) if i != drop) for line in lines]


@pytest.mark.parametrize("as_is", [True, False])
def test_export_then_import_gives_the_same_results_csv_bit_for_bit(tmp_path, as_is):
    short = {"stop_time": 3.0, "t_settle": 1.0}
    sc = load_scenario(CASE1).with_variant("method_I").with_overrides(short)
    exported = export_ssp(sc, tmp_path / "m1.ssp", as_is=as_is).scenario
    assert exported.instance("controller").parameters["method"] == "method_I"
    assert exported.experiment.algorithm == ("gauss_seidel" if as_is else "jacobi")
    # as is: the TOML scenario's own run; else the run the export intends (Jacobi, compensated)
    a = run_scenario(CASE1, variant="method_I", overrides=short) if as_is else run_scenario(exported)
    b = run_scenario(tmp_path / "m1.ssp")
    assert a.status == b.status == "ok" and list(a.outputs) == list(b.outputs)
    assert all(np.array_equal(a.outputs[k], b.outputs[k]) for k in a.outputs if k != WALL_CLOCK)
    for run, name in ((a, "toml.csv"), (b, "ssp.csv")):  # what `usv-cosim run` writes (plots left out)
        files.write_csv(tmp_path / name, run.time, run.outputs)
    assert csv_without_wall_clock(tmp_path / "toml.csv") == csv_without_wall_clock(tmp_path / "ssp.csv")
    assert b.metrics["rms_position_error"] == a.metrics["rms_position_error"]  # roles and t_settle kept


def test_a_variant_with_fmi_3_fmus_exports_and_runs_as_its_toml_run(tmp_path, variant="native_fmi3"):
    short = {"stop_time": 3.0, "t_settle": 1.0}
    sc = load_scenario(CASE1).with_variant(variant).with_overrides(short)
    exported = export_ssp(sc, tmp_path / "n3.ssp", as_is=True)
    ssd = zipfile.ZipFile(tmp_path / "n3.ssp").read("SystemStructure.ssd").decode()
    assert 'name="m11"' in ssd and "<ssc:Real" in ssd  # Float64 parameters and connectors as SSP Reals
    a = run_scenario(CASE1, variant=variant, overrides=short)
    b = run_scenario(tmp_path / "n3.ssp")
    assert exported.scenario.experiment.algorithm == "gauss_seidel"
    assert a.status == b.status == "ok"
    assert all(np.array_equal(a.outputs[k], b.outputs[k]) for k in a.outputs if k != WALL_CLOCK)


@pytest.mark.parametrize("variant", ["native_me_fmi2", "native_me_fmi3"])
def test_a_model_exchange_variant_exports_as_model_exchange_and_runs_as_its_toml_run(tmp_path, variant):
    """The plant of `native_me_*` runs through model exchange with CVode at rtol 1e-8: the archive
    says ModelExchange (SSP's Component implementation) and keeps the tolerance (our annotation),
    so reading it back runs the same integration."""
    short = {"stop_time": 3.0, "t_settle": 1.0}
    sc = load_scenario(CASE1).with_variant(variant).with_overrides(short)
    assert sc.instance("plant").interface == "model_exchange"
    export_ssp(sc, tmp_path / "me.ssp", as_is=True)
    ssd = ssd_root(tmp_path / "me.ssp")
    implementation = {c.get("name"): c.get("implementation") for c in ssd.iter(tag("ssd", "Component"))}
    assert implementation == {"controller": "CoSimulation", "plant": "ModelExchange"}
    back = load_scenario(tmp_path / "me.ssp").instance("plant")
    assert (back.interface, back.relative_tolerance) == ("model_exchange", sc.instance("plant").relative_tolerance)
    a = run_scenario(CASE1, variant=variant, overrides=short)
    b = run_scenario(tmp_path / "me.ssp")
    assert a.status == b.status == "ok"
    assert all(np.array_equal(a.outputs[k], b.outputs[k]) for k in a.outputs if k != WALL_CLOCK)


def test_a_scenario_naming_an_ssp_system_runs_variants_and_sweeps(tmp_path, case1_ssp):
    toml = tmp_path / "on_ssp.toml"
    toml.write_text(f'''name = "on_ssp"
system = "{case1_ssp.as_posix()}"
default_variant = "no_observer"
[experiment]
stop_time = 2.0
t_settle = 1.0
[variants.no_observer]
controller.method = "method_I"
''')
    sc = load_scenario(toml)
    assert sc.name == "on_ssp" and sc.experiment.stop_time == 2.0 and sc.experiment.step_size == 0.1
    assert sc.with_variant(None).instance("controller").parameters["method"] == "method_I"
    base = run_scenario(sc, variant=None)
    direct = run_scenario(case1_ssp, overrides={"stop_time": 2.0, "t_settle": 1.0, "controller.method": "method_I"})
    assert np.array_equal(base.outputs["plant.x"], direct.outputs["plant.x"])
    sweep = tmp_path / "sweep.toml"
    sweep.write_text(f'scenario = "{toml.as_posix()}"\n[[axis]]\nname = "x0"\nparameters = ["plant.x0"]\n'
                     'values = [-1.0, -2.0]\n')
    assert cli_main(["sweep", str(sweep), "--workers", "1", "--out", str(tmp_path / "sweep")]) == 0
    rows = (tmp_path / "sweep" / "results.csv").read_text().splitlines()
    assert len(rows) == 3 and all(",ok," in row for row in rows[1:])


# ---- bad archives -----------------------------------------------------------------

def edited(src: Path, dst: Path, ssd=None, drop=(), extra=(), member=None) -> Path:
    """A copy of the archive `src` with SystemStructure.ssd passed through `ssd` (a function of
    its text), members `drop` left out, `extra` (name, bytes) added, `member` (name, function)
    applied to one member's text."""
    with zipfile.ZipFile(src) as z, zipfile.ZipFile(dst, "w") as out:
        for info in z.infolist():
            data = z.read(info)
            if info.filename in drop:
                continue
            if info.filename == "SystemStructure.ssd" and ssd is not None:
                data = ssd(data.decode()).encode()
            if member is not None and info.filename == member[0]:
                data = member[1](data.decode()).encode()
            out.writestr(info, data)
        for name, data in extra:
            out.writestr(name, data)
    return dst


def sub(pattern: str, repl: str, count: int = 1, flags: int = 0):
    def apply(text: str) -> str:
        new, n = re.subn(pattern, repl, text, count=count, flags=flags)
        assert n, pattern
        return new
    return apply


BAD = {
    "missing FMU": (dict(drop=("resources/USVPlant.fmu",)),
                    r"Component 'plant' source 'resources/USVPlant.fmu' is not in the archive"),
    "zip slip": (dict(ssd=sub(r'source="resources/USVPlant.fmu"', 'source="../../USVPlant.fmu"')),
                 r"Component 'plant' source '../../USVPlant.fmu' is not a relative path inside the archive"),
    "absolute source": (dict(ssd=sub(r'source="resources/USVPlant.fmu"', 'source="file:///models/USVPlant.fmu"')),
                        r"is not a relative path inside the archive"),
    "unknown connector": (dict(ssd=sub(r'endElement="plant" endConnector="tau_u"', 'endElement="plant" endConnector="tau_x"')),
                          r"Connection controller.tau_u -> plant.tau_x: Component 'plant' has no Connector 'tau_x'; "
                          r"nearest: tau_u"),
    "unknown component": (dict(ssd=sub(r'endElement="plant" endConnector="tau_u"', 'endElement="plnt" endConnector="tau_u"')),
                          r"no Component 'plnt'; nearest: plant"),
    "output to output": (dict(ssd=sub(r'endElement="plant" endConnector="tau_u"', 'endElement="plant" endConnector="x"')),
                         r"Connection controller.tau_u -> plant.x joins an output and an output connector: "
                         r"a connection joins an output and an input"),
    "types differ": (dict(ssd=sub(r'(<ssd:Connector name="tau_u" kind="input">\s*)<ssc:Real unit="N" />',
                                  r"\1<ssc:Integer />")),
                     r"Connection controller.tau_u -> plant.tau_u joins a Real and an Integer connector"),
    "connector not in the FMU": (dict(ssd=sub(r'<ssd:Connector name="tau_du" kind="output">', '<ssd:Connector name="tau_dx" kind="output">')),
                                 r"Connector 'tau_dx' of Component 'plant': FMU instance 'plant' \(USVPlant\) has no "
                                 r"output 'tau_dx'; nearest: .*tau_du"),
    "kind against causality": (dict(ssd=sub(r'<ssd:Connector name="x_ref" kind="output">', '<ssd:Connector name="x_ref" kind="input">')),
                               r"Connector 'x_ref' of Component 'controller': .* has 'x_ref' with causality 'output', not input"),
    "connector type against the FMU": (dict(ssd=sub(r'(<ssd:Connector name="tau_du" kind="output">\s*)<ssc:Real unit="N" />',
                                                    r"\1<ssc:Boolean />")),
                                       r"Connector 'tau_du' of Component 'plant' is Boolean, but plant.tau_du of the FMU "
                                       r"\(USVPlant\) is Real: declare it as Real"),
    "parameter type": (dict(member=("resources/plant.ssv", sub(r'<ssv:Real value="25.8" unit="kg" />', '<ssv:String value="heavy" />'))),
                       r"Parameter 'm11' in the ParameterBinding of Component 'plant' is String, but plant.m11 of the FMU "
                       r"\(USVPlant\) is Real: declare it as Real"),
    "parameter not a number": (dict(member=("resources/plant.ssv", sub(r'value="25.8"', 'value="heavy"'))),
                               r"Parameter 'm11' in the ParameterBinding of Component 'plant' is Real: 'heavy' is not a number"),
    "unknown parameter": (dict(member=("resources/plant.ssv", sub(r'name="m11"', 'name="m_11"'))),
                          r"Parameter 'm_11' in the ParameterBinding of Component 'plant': FMU instance 'plant' \(USVPlant\) "
                          r"has no parameter/input 'm_11'; nearest: m11"),
    "Real with an underscore": (dict(member=("resources/plant.ssv", sub(r'value="25.8"', 'value="2_5.8"'))),
                                r"Parameter 'm11' in the ParameterBinding of Component 'plant' is Real: '2_5.8' is not a "
                                r"number \(xs:double"),
    "Real in other digits": (dict(member=("resources/plant.ssv", sub(r'value="25.8"', 'value="\u0662\u0665.8"'))),
                             r"Parameter 'm11' .* is Real: '\u0662\u0665.8' is not a number"),
    "start time with an underscore": (dict(ssd=sub(r'startTime="0.0"', 'startTime="0_0"')),
                                      r"DefaultExperiment startTime is Real: '0_0' is not a number"),
    "two bindings": (dict(ssd=sub(r'(<ssd:ParameterBinding [^>]*/>)', r"\1\1")),
                     r"Component 'controller' has 2 ParameterBindings: libcosim applies only the first"),
    "no step size": (dict(ssd=sub(r'(?s)<ssc:Annotation type="(com.opensimulationplatform|org.openmodelica)">.*?'
                                  r'</ssc:Annotation>', "", count=2)),
                     r"gives no step size \(osp:FixedStepAlgorithm baseStepSize or oms:FixedStepMaster stepSize\)"),
    "two step sizes": (dict(ssd=sub(r'<oms:FixedStepMaster stepSize="0.1"', '<oms:FixedStepMaster stepSize="0.001"')),
                       r"osp:FixedStepAlgorithm baseStepSize 0.1 s and oms:FixedStepMaster stepSize 0.001 s differ"),
    "transformation": (dict(ssd=sub(r'(endConnector="tau_u") />', r'\1><ssc:LinearTransformation factor="2" /></ssd:Connection>')),
                       r"Connection controller.tau_u -> plant.tau_u has ssc:LinearTransformation: transformations on "
                       r"connections are not supported"),
    "no SSD": (dict(drop=("SystemStructure.ssd",)), r"has no SystemStructure.ssd"),
    "not XML": (dict(ssd=lambda text: text[:200]), r"SystemStructure.ssd is not well-formed XML"),
}


@pytest.mark.parametrize("case", list(BAD))
def test_a_bad_ssp_is_a_one_line_error_naming_the_element(tmp_path, capsys, case1_ssp, case):
    edits, message = BAD[case]
    bad = edited(case1_ssp, tmp_path / "bad.ssp", **edits)
    assert cli_main(["run", str(bad), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("usv-cosim run: error: ") and len(err.strip().splitlines()) == 1
    assert re.search(message, err), err
    assert not (tmp_path / "out").exists()  # refused before any FMU was instantiated


def test_oversized_members_and_non_archives_are_refused(tmp_path, case1_ssp, monkeypatch):
    (tmp_path / "text.ssp").write_text("not a zip")
    with pytest.raises(ScenarioError, match="is not a zip archive"):
        load_scenario(tmp_path / "text.ssp")
    copy = edited(case1_ssp, tmp_path / "copy.ssp")
    monkeypatch.setattr(reader, "MAX_XML_BYTES", 1000)
    with pytest.raises(ScenarioError, match=r"SystemStructure.ssd is \d+ bytes, more than the 1000"):
        load_scenario(copy)
    monkeypatch.setattr(reader, "MAX_XML_BYTES", 2**20)
    monkeypatch.setattr(reader, "MAX_FMU_BYTES", 1000)
    with pytest.raises(ScenarioError, match=r"source 'resources/USVController.fmu' is \d+ bytes, more than the 1000"):
        load_scenario(copy)


# ---- files, elements, members, numbers ----------------------------------------------

def with_route(src: Path, dst: Path, file_value: str, extra=()) -> Path:
    """The archive with the controller on waypoints, its trajectory_file bound to `file_value`."""
    binding = (f'<ssv:Parameter name="trajectory_file"><ssv:String value="{file_value}" /></ssv:Parameter>'
               '<ssv:Parameter name="use_transition"><ssv:Boolean value="false" /></ssv:Parameter>')
    return edited(src, dst, extra=extra, member=("resources/controller.ssv", lambda text: sub(
        r'description="line">\s*<ssv:Integer value="1" />\s*</ssv:Parameter>',
        f'description="waypoints"><ssv:Integer value="3" /></ssv:Parameter>{binding}')(sub(
            r'name="trajectory_kind_name">\s*<ssv:String value="line" />',
            'name="trajectory_kind_name"><ssv:String value="waypoints" />')(text))))


ROUTE = "t,x,y\n" + "".join(f"{t}.0,{0.5 * t},3.0\n" for t in range(0, 60, 5))


def test_a_file_parameter_names_a_member_of_the_archive_never_a_file_outside_it(tmp_path, case1_ssp):
    outside = tmp_path / "secret.csv"
    outside.write_text("root:x:0:0:root:/root:/bin/bash\n")
    for value in (str(outside), "../secret.csv", "file:///etc/passwd"):
        bad = with_route(case1_ssp, tmp_path / "outside.ssp", value)
        with pytest.raises(ScenarioError, match=r"Parameter 'trajectory_file' in the ParameterBinding of Component "
                                                r"'controller' names the file .* is not a relative path inside the archive"):
            load_scenario(bad)
    inside = with_route(case1_ssp, tmp_path / "inside.ssp", "resources/route.csv", extra=[("resources/route.csv", ROUTE)])
    bound = Path(load_scenario(inside).instance("controller").parameters["trajectory_file"])
    assert bound.read_text() == ROUTE and bound.is_relative_to(fmi.extraction_root())  # a copy of ours
    result = run_scenario(inside, overrides={"stop_time": 1.0, "t_settle": 0.0})
    assert result.status == "ok" and abs(result.outputs["controller.y_ref"][-1] - 3.0) < 1e-9
    # an export packs the file into the controller's FMU, under the name trajectory_file starts with
    back = export_ssp(load_scenario(inside), tmp_path / "again.ssp").path
    with zipfile.ZipFile(back) as z:
        with zipfile.ZipFile(io.BytesIO(z.read("resources/controller-USVController.fmu"))) as fmu:
            assert fmu.read("resources/waypoints.csv").decode() == ROUTE
        assert 'value="waypoints.csv"' in z.read("resources/controller.ssv").decode()
        assert "resources/USVController.fmu" not in z.namelist()  # the FMU only as the copy that carries it
    assert load_scenario(back).instance("controller").parameters["trajectory_file"] == "waypoints.csv"  # kept:
    # the FMU finds it; and a name the FMU's resources do not hold is refused like any other
    again = edited(back, tmp_path / "elsewhere.ssp", member=("resources/controller.ssv", sub(
        'value="waypoints.csv"', 'value="route.csv"')))
    with pytest.raises(ScenarioError, match=r"names the file 'route.csv' is not in the archive"):
        load_scenario(again)


def test_a_bad_waypoint_file_is_refused_without_echoing_its_content(tmp_path, case1_ssp):
    secret = "root:x:0:0:root:/root:/bin/bash\n"
    bad = with_route(case1_ssp, tmp_path / "bad.ssp", "resources/route.csv",
                     extra=[("resources/route.csv", secret + "1,2,3\n")])
    result = run_scenario(bad, overrides={"stop_time": 1.0, "t_settle": 0.0})
    assert result.status == "failed" and "the first line is not the header: expected exactly t,x,y" in result.error
    assert "root" not in result.error and "bash" not in result.error
    rows = with_route(case1_ssp, tmp_path / "rows.ssp", "resources/route.csv",
                      extra=[("resources/route.csv", "t,x,y\nsecret-word,2,3\n")])
    result = run_scenario(rows, overrides={"stop_time": 1.0, "t_settle": 0.0})
    assert result.status == "failed" and "does not hold three numbers" in result.error
    assert "secret-word" not in result.error


UNKNOWN = {
    "misspelled bindings": (dict(ssd=sub(r"<ssd:ParameterBindings>(.*?)</ssd:ParameterBindings>",
                                         r"<ssd:ParameterBinding_s>\1</ssd:ParameterBinding_s>", flags=re.S)),
                            r"SystemStructure.ssd: ssd:Component holds an unknown element 'ssd:ParameterBinding_s'; "
                            r"nearest: ssd:ParameterBindings"),
    "bindings in another namespace": (dict(ssd=sub(r"<ssd:ParameterBindings>(.*?)</ssd:ParameterBindings>",
                                                   r'<x:ParameterBindings xmlns:x="urn:other">\1</x:ParameterBindings>', flags=re.S)),
                                      r"holds an unknown element '\{urn:other\}ParameterBindings'"),
    "misspelled parameter": (dict(member=("resources/plant.ssv", sub(r'<ssv:Parameter name="m11">(.*?)</ssv:Parameter>',
                                                                     r'<ssv:Paramter name="m11">\1</ssv:Paramter>', flags=re.S))),
                             r"resources/plant.ssv: ssv:Parameters holds an unknown element 'ssv:Paramter'; nearest: "
                             r"ssv:Parameter"),
    "parameter in the SSD's namespace": (dict(member=("resources/plant.ssv", sub(
        r'<ssv:Parameter name="m11">(.*?)</ssv:Parameter>',
        r'<ssd:Parameter xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription" name="m11">\1</ssd:Parameter>',
        flags=re.S))),
        r"ssv:Parameters holds an unknown element 'ssd:Parameter'"),
}


@pytest.mark.parametrize("case", list(UNKNOWN))
def test_an_unknown_element_outside_annotations_is_refused(tmp_path, case1_ssp, case):
    edits, message = UNKNOWN[case]
    with pytest.raises(ScenarioError, match=message):
        load_scenario(edited(case1_ssp, tmp_path / "bad.ssp", **edits))


def test_an_archive_naming_a_member_twice_is_refused(tmp_path, case1_ssp):
    for name in ("SystemStructure.ssd", "resources/plant.ssv"):
        with zipfile.ZipFile(case1_ssp) as z:
            data = z.read(name)
        with pytest.warns(UserWarning, match="Duplicate name"):  # zipfile writes it, and says so
            twice = edited(case1_ssp, tmp_path / "twice.ssp", extra=[(name, data)])
        with pytest.raises(ScenarioError, match=rf"holds '{name}' more than once: tools differ in which copy"):
            load_scenario(twice)


def test_what_is_copied_out_of_an_archive_has_a_budget_in_all(tmp_path, case1_ssp, monkeypatch):
    with zipfile.ZipFile(case1_ssp) as z:
        sizes = {i.filename: i.file_size for i in z.infolist() if i.filename.endswith(".fmu")}
    monkeypatch.setattr(reader, "MAX_ARCHIVE_BYTES", max(sizes.values()) + 1)  # one FMU fits, not both
    copy = edited(case1_ssp, tmp_path / "copy.ssp")  # a new file: nothing of it copied yet
    before = {p for p in fmi.extraction_root().rglob("*") if p.is_file()}
    with pytest.raises(ScenarioError, match=r"source 'resources/USVPlant.fmu' \(\d+ bytes\) would take what is copied "
                                            r"out of the archive to \d+ bytes, more than the \d+ an SSP may hold in all"):
        load_scenario(copy)
    written = {p for p in fmi.extraction_root().rglob("*") if p.is_file()} - before
    assert sum(p.stat().st_size for p in written) == sizes["resources/USVController.fmu"]  # the plant never written


MAPPINGS = {
    "to a variable the FMU lacks": ('<usv:Map contract="x" variable="north" />',
                                    r"mapping plant.x = 'north': FMU instance 'plant' \(USVPlant\) has no output 'north'; "
                                    r"known: psi, r, "),
    "to a variable of another causality": ('<usv:Map contract="x" variable="tau_u" />',
                                           r"mapping plant.x = 'tau_u': .* has 'tau_u' with causality 'input', not output"),
    "from a name the contract lacks": ('<usv:Map contract="xx" variable="x" />',
                                       r"mapping: 'xx' is not a variable of the plant contract \(docs/interface.md\); "
                                       r"nearest: x"),
}


@pytest.mark.parametrize("case", list(MAPPINGS))
def test_a_bad_mapping_is_refused_with_explicit_connections(tmp_path, case1_ssp, capsys, case):
    entry, message = MAPPINGS[case]
    bad = edited(case1_ssp, tmp_path / "bad.ssp", ssd=sub(r'<usv:Instance role="plant" />',
                                                          f'<usv:Instance role="plant">{entry}</usv:Instance>'))
    assert cli_main(["run", str(bad), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert re.search(message, err) and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "out").exists()  # refused before any FMU was instantiated


def test_a_full_tmpdir_while_copying_an_fmu_out_says_so(tmp_path, case1_ssp, monkeypatch):
    from test_orchestrator_outputs import FullFile

    real = Path.open  # a full disk: what the reader writes fails
    monkeypatch.setattr(Path, "open", lambda self, mode="r", *args, **kwargs: (
        FullFile(real(self, mode, *args, **kwargs)) if mode == "wb" else real(self, mode, *args, **kwargs)))
    copy = edited(case1_ssp, tmp_path / "copy.ssp")
    before = set(fmi.extraction_root().glob("ssp-*"))
    with pytest.raises(ScenarioError) as caught:
        load_scenario(copy)
    assert (f"cannot copy Component 'controller' source 'resources/USVController.fmu' into "
            f"{str(fmi.extraction_root())!r}: the disk is full (No space left on device)") in str(caught.value)
    assert set(fmi.extraction_root().glob("ssp-*")) == before  # the partial copy removed

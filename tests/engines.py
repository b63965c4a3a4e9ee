"""The engine matrix: the exported archives of Case I and II run in the co-simulation engines
a user can install, each against our own run of the same archive (docs/engines.md).

An archive is one cell of CASES x VARIANTS x KINDS, exported by `export_ssp` (by default for a
Jacobi engine, with the controller's actuation-delay compensation). An engine runs it and
gives the rows after each step (`Rows`: libcosim's observer has no values before the first
step, so no engine's row 0 is used):

- libcosim (libcosimpy): `CosimExecution.from_ssp_file`, the step from the OSP annotation;
- ecos (ecospy): `EcosSimulation(ssp_path=...)`, `init(parameter_set=PARAMETER_SET_NAME)`;
- container: the fmu-manipulation-toolbox's FMU container of the archive's FMUs, links and
  parameter values (sequential for a Gauss-Seidel archive, parallel, i.e. Jacobi, otherwise),
  run in fmpy as one co-simulation FMU.

OMSimulator is not among them: no release on the package index has a binary wheel (its source
package downloads the binaries at build time), docs/engines.md. `check_fmu` is the toolbox's
checker (`fmutool -input X.fmu -check`).

`python -m tests.engines --table` runs the full-length matrix and prints the docs table.
"""
from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from orchestrator.bind import check_scenario
from orchestrator.report.metrics import compute_metrics, signal_columns
from orchestrator.runner import run_scenario
from orchestrator.spec.scenario import Scenario, load_scenario
from orchestrator.ssp.format import SSD_NAME, tag
from orchestrator.ssp.writer import PARAMETER_SET_NAME, export_ssp

ROOT = Path(__file__).resolve().parents[1]
CASES = {"I": ROOT / "scenarios" / "case1_line.toml", "II": ROOT / "scenarios" / "case2_sine.toml"}
VARIANTS = ("proposed", "best")  # the controller's `method`
# The FMUs of each kind, as `fmu` values of the scenario files (a name under build/fmus)
KINDS = {
    "python": {"controller": "USVController", "plant": "USVPlant"},
    "native": {"controller": "native/fmi2/USVController", "plant": "native/fmi2/USVPlant"},
    "native_fmi3": {"controller": "native/fmi3/USVController", "plant": "native/fmi3/USVPlant"},
}
POSITION = ("plant.x", "plant.y")
# Recorded but not compared: the wall clock, and an Integer (libcosim's runner reads Reals)
NOT_COMPARED = ("controller.solve_time", "controller.solver_status")


@dataclass(frozen=True)
class Rows:
    """What an engine gave: `values[k]` holds `columns` ("instance.variable") after step k + 1."""

    columns: tuple[str, ...]
    values: np.ndarray  # (steps, len(columns))

    def column(self, name: str) -> np.ndarray:
        return self.values[:, self.columns.index(name)]


def scenario(case: str, variant: str, kind: str, overrides: dict | None = None) -> Scenario:
    """Case `case` with the controller's method `variant` on the FMUs of `kind`."""
    sc = load_scenario(CASES[case]).with_variant(None)
    for instance, fmu in KINDS[kind].items():
        sc = sc.with_fmu(instance, fmu)
    return sc.with_overrides({"controller.method": variant, **(overrides or {})})


def export(case: str, variant: str, kind: str, out: Path, overrides: dict | None = None,
           as_is: bool = False) -> Path:
    """The archive of one cell of the matrix, written to `out`."""
    return export_ssp(scenario(case, variant, kind, overrides), out, as_is=as_is).path


def ours(archive: Path) -> Rows:
    """`usv-cosim run` of the archive, as an engine's rows: every recorded column but NOT_COMPARED."""
    run = run_scenario(archive)
    columns = tuple(c for c in run.outputs if c not in NOT_COMPARED)
    return Rows(columns, np.column_stack([run.outputs[c][1:] for c in columns]))


# ---- the engines ------------------------------------------------------------------------

def run_libcosim(archive: Path, columns: tuple[str, ...]) -> Rows:
    """libcosim: the archive as it is (the step size from the OSP annotation, the first
    ParameterBinding of each component), stepped to the DefaultExperiment's stop time."""
    from libcosimpy.CosimExecution import CosimExecution  # an optional tool (tests/optional_tools.py)
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver

    log_output_level(CosimLogLevel.ERROR)
    execution = CosimExecution.from_ssp_file(str(archive))
    observer = CosimObserver.create_last_value()
    assert execution.add_observer(observer)
    index = {s.name.decode(): s.index for s in execution.slave_infos()}
    refs = {name: {v.name.decode(): v.reference for v in execution.slave_variables(i)} for name, i in index.items()}
    wanted = [c.split(".") for c in columns]
    rows = []
    for _ in range(load_scenario(archive).experiment.n_steps):
        if not execution.step():
            raise RuntimeError(f"libcosim: step {len(rows) + 1} of {archive.name} failed")
        rows.append([observer.last_real_values(index[i], [refs[i][v]])[0] for i, v in wanted])
    del execution, observer
    return Rows(columns, np.array(rows))


def run_ecos(archive: Path, columns: tuple[str, ...]) -> Rows:
    """ecos: the archive initialised with its parameter set (ecos applies none unnamed); the
    step size is an argument (ecos reads no annotation): the archive's."""
    from ecospy import EcosSimulation  # an optional tool (tests/optional_tools.py)

    exp = load_scenario(archive).experiment
    with EcosSimulation(ssp_path=str(archive), step_size=exp.step_size) as sim:
        if not sim.init(parameter_set=PARAMETER_SET_NAME):
            raise RuntimeError(f"ecos: init of {archive.name} with parameter set {PARAMETER_SET_NAME} failed")
        rows = []
        for _ in range(exp.n_steps):
            sim.step(1)
            rows.append([sim.get_real(c.replace(".", "::", 1)) for c in columns])
        sim.terminate()
    return Rows(columns, np.array(rows))


def parameter_values(archive: Path) -> dict[str, dict[str, str]]:
    """{component: {parameter: value}}: the values of each Component's ParameterSet file as the
    archive writes them (the text of `value`), what an engine applies."""
    with zipfile.ZipFile(archive) as z:
        ssd = ET.fromstring(z.read(SSD_NAME))
        out = {}
        for component in ssd.iter(tag("ssd", "Component")):
            binding = component.find(f"{tag('ssd', 'ParameterBindings')}/{tag('ssd', 'ParameterBinding')}")
            values = {}
            if binding is not None:
                for parameter in ET.fromstring(z.read(binding.get("source"))).iter(tag("ssv", "Parameter")):
                    (typed,) = parameter  # ssv:Real, ssv:Integer, ssv:Boolean or ssv:String
                    values[parameter.get("name")] = typed.get("value")
            out[component.get("name")] = values
    return out


def make_container(archive: Path, out: Path) -> Path:
    """The fmu-manipulation-toolbox's container FMU `out` of the archive's FMUs: its links,
    its parameter values (`parameter_values`) as start values, every output exposed as
    "instance.variable"; sequential (each FMU on the outputs just computed: Gauss-Seidel) for a Gauss-Seidel
    archive, else parallel (every FMU on the outputs of the previous step: Jacobi); an FMI 3.0
    container of FMI 3.0 FMUs, else FMI 2.0.

    Built with the toolbox's Python API (its `fmucontainer` tool takes a JSON file of the same
    content); its own SSP reader applies no parameter set.
    """
    from fmu_manipulation_toolbox.assembly import AssemblyNode  # an optional tool

    sc = load_scenario(archive)
    resolved = check_scenario(sc)
    work = out.parent / f"{out.stem}.fmus"
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir(parents=True)
    node = AssemblyNode(out.name, step_size=sc.experiment.step_size, sequential=sc.experiment.algorithm == "gauss_seidel",
                        auto_link=False, auto_input=False, auto_output=False)
    fmu = {}
    for spec in sc.fmus:  # the scenario's order: the sequential order
        fmu[spec.name] = f"{spec.name}.fmu"
        shutil.copy(resolved[spec.name].path, work / fmu[spec.name])
        node.add_fmu(fmu[spec.name])
    for con in sc.connections:  # a linked output is exposed as "<fmu file stem>.<variable>" already
        node.add_link(fmu[con.source], con.source_variable, fmu[con.target], con.target_variable)
    linked = {(con.source, con.source_variable) for con in sc.connections}
    for spec in sc.fmus:
        for var in resolved[spec.name].description.modelVariables:
            if var.causality == "output" and (spec.name, var.name) not in linked:
                node.add_output(fmu[spec.name], var.name, f"{spec.name}.{var.name}")
    for instance, values in parameter_values(archive).items():
        for name, value in values.items():
            node.add_start_value(fmu[instance], name, value)
    versions = {resolved[spec.name].description.fmiVersion[0] for spec in sc.fmus}
    node.make_fmu(work, fmi_version=3 if versions == {"3"} else 2)
    shutil.move(work / out.name, out)
    shutil.rmtree(work)
    return out


def run_container(archive: Path, columns: tuple[str, ...]) -> Rows:
    """The container of the archive (`make_container`) run in fmpy at the archive's step."""
    import fmpy

    exp = load_scenario(archive).experiment
    container = make_container(archive, archive.with_name(f"{archive.stem}-container.fmu"))
    result = fmpy.simulate_fmu(str(container), start_time=exp.start_time, stop_time=exp.stop_time,
                               step_size=exp.step_size, output_interval=exp.step_size, output=list(columns))
    return Rows(columns, np.column_stack([result[c][1:] for c in columns]))


@dataclass(frozen=True)
class Engine:
    """An engine of the matrix: its optional tool (tests/optional_tools.py), whether it reads
    FMI 3.0 FMUs, and its runner."""

    tool: str
    fmi3: bool
    run: Callable[[Path, tuple[str, ...]], Rows]


ENGINES = {
    "libcosim": Engine("libcosim", False, run_libcosim),
    "ecos": Engine("ecos", True, run_ecos),
    "container": Engine("fmu-manipulation-toolbox", True, run_container),
}


def check_fmu(fmu: Path) -> subprocess.CompletedProcess:
    """The toolbox's checker on one FMU: `fmutool -input FMU -check` (the XSD of its FMI
    version and the standard's rules the schema cannot express); exit code 0 if it passes."""
    fmutool = Path(sys.executable).with_name("fmutool")
    return subprocess.run([str(fmutool), "-input", str(fmu), "-check"], capture_output=True, text=True, timeout=120)


# ---- figures ------------------------------------------------------------------------------

def rms_position_error(archive: Path, rows: Rows) -> float:
    """The run's RMS position error over [t_settle, end], as our metrics compute it (the
    controller's rows paired with the plant's, orchestrator/report/metrics.py), from an
    engine's rows: row 0 (not in the window: t_settle >= one step) is left NaN."""
    sc = load_scenario(archive)
    exp = sc.experiment
    time = exp.start_time + exp.step_size * np.arange(len(rows.values) + 1)
    outputs = {c: np.concatenate([[np.nan], rows.column(c)]) for c in rows.columns}
    return compute_metrics(time, outputs, signal_columns(sc), exp.t_settle)["rms_position_error"]


def max_position_difference(a: Rows, b: Rows) -> float:
    """The largest difference (m) of plant.x, plant.y between two runs, over every step."""
    return float(max(np.max(np.abs(a.column(c) - b.column(c))) for c in POSITION))


def table(out: Path) -> str:
    """The docs table (docs/engines.md): each full-length archive's RMS position error in our
    run and in every installed engine, with the engine's largest position difference from
    ours; the Gauss-Seidel figure of the same variant (`usv-cosim run` of the TOML); the default
    export of every cell, and `--as-is` on the native FMUs."""
    head = ["archive", "Gauss-Seidel", "ours", *ENGINES]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    cells = [(case, variant, kind, False) for case in CASES for variant in VARIANTS for kind in KINDS]
    cells += [(case, variant, "native", True) for case in CASES for variant in VARIANTS]
    for case, variant, kind, as_is in cells:
        archive = export(case, variant, kind, out / f"case{case}-{variant}-{kind}{'-as-is' if as_is else ''}.ssp",
                         as_is=as_is)
        mine = ours(archive)
        gs = run_scenario(scenario(case, variant, kind)).metrics["rms_position_error"]
        row = [f"Case {case} `{variant}`, {kind}{', `--as-is`' if as_is else ''}", f"{gs:.4f} m",
               f"{rms_position_error(archive, mine):.4f} m"]
        for engine in ENGINES.values():
            if kind == "native_fmi3" and not engine.fmi3:
                row.append("reads no FMI 3.0")
                continue
            try:
                theirs = engine.run(archive, mine.columns)
            except Exception as exc:  # not installed, or refused the archive: say which
                row.append(f"failed: {type(exc).__name__}: {str(exc).splitlines()[0][:60]}")
                continue
            row.append(f"{rms_position_error(archive, theirs):.4f} m, {max_position_difference(theirs, mine):.1e} m")
        lines.append("| " + " | ".join(row) + " |")
        print(lines[-1], file=sys.stderr, flush=True)
    return "\n".join(lines)


if __name__ == "__main__":
    parser = argparse.ArgumentParser(prog="python -m tests.engines", description=__doc__.splitlines()[0])
    parser.add_argument("--table", action="store_true", required=True,
                        help="run the full-length matrix and print the docs table (docs/engines.md)")
    parser.add_argument("--out", type=Path, default=ROOT / "build" / "engines", help="where the archives go")
    args = parser.parse_args()
    print(table(args.out))

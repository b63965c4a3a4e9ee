"""The engine matrix (tests/engines.py): the exported archives of Case I and II, `proposed`
and `best`, Python and native FMUs (FMI 2.0 and 3.0), run in libcosim, ecos and the
fmu-manipulation-toolbox's container, each against our run of the same archive; the headline
figures of the default (Jacobi) export against Gauss-Seidel; the toolbox's checker on every
FMU we build. Short runs where only the agreement is tested, full-length ones for the figures."""
from __future__ import annotations

import itertools
import re
import zipfile
from pathlib import Path

import fmpy
import numpy as np
import pytest

from engines import CASES, ENGINES, KINDS, VARIANTS, check_fmu, export, make_container, max_position_difference, \
    ours, rms_position_error, scenario
from orchestrator.fmi.files import builtin_dir
from orchestrator.runner import run_scenario

# Short runs: the engines' agreement is what is tested (the Python FMUs are the slow ones)
SHORT = {"python": {"stop_time": 3.0, "t_settle": 1.0}, "native": {"stop_time": 20.0, "t_settle": 10.0},
         "native_fmi3": {"stop_time": 20.0, "t_settle": 10.0}}
POSITION_TOL = 1e-6  # m, an engine's position from ours and its RMS figure from ours
# The targets for the default (Jacobi) export against the same variant's Gauss-Seidel run
# (full length, native FMUs): best within 1.5x, proposed within 2 %
BOUND = {"best": 1.5, "proposed": 1.02}


class Archives:
    """Each archive exported once, with our run of it, on first use."""

    def __init__(self, folder: Path):
        self.folder, self.cache = folder, {}

    def get(self, case: str, variant: str, kind: str, full: bool = False, as_is: bool = False) -> tuple[Path, Rows]:
        key = (case, variant, kind, full, as_is)
        if key not in self.cache:
            name = f"case{case}-{variant}-{kind}{'-full' if full else ''}{'-as-is' if as_is else ''}.ssp"
            path = export(case, variant, kind, self.folder / name, None if full else SHORT[kind], as_is=as_is)
            self.cache[key] = (path, ours(path))
        return self.cache[key]


@pytest.fixture(scope="module")
def archives(tmp_path_factory) -> Archives:
    return Archives(tmp_path_factory.mktemp("engines"))


def engine_param(name: str) -> pytest.param:
    return pytest.param(name, id=name, marks=pytest.mark.needs(ENGINES[name].tool))


MATRIX = [pytest.param(engine, case, variant, kind, id=f"{engine}-case{case}-{variant}-{kind}",
                       marks=pytest.mark.needs(ENGINES[engine].tool))
          for engine, case, variant, kind in itertools.product(ENGINES, CASES, VARIANTS, KINDS)
          if ENGINES[engine].fmi3 or kind != "native_fmi3"]


@pytest.mark.parametrize(("engine", "case", "variant", "kind"), MATRIX)
def test_an_engine_runs_the_exported_archive_as_our_run_of_it(archives, engine, case, variant, kind):
    archive, mine = archives.get(case, variant, kind)
    theirs = ENGINES[engine].run(archive, mine.columns)
    assert theirs.values.shape == mine.values.shape and np.all(np.isfinite(theirs.values))
    assert max_position_difference(theirs, mine) < POSITION_TOL
    assert np.max(np.abs(theirs.values - mine.values)) < 1e-6  # every Real output: commands, references
    rms = rms_position_error(archive, theirs)
    assert 0.0 < rms < 2.0 and rms == pytest.approx(rms_position_error(archive, mine), abs=POSITION_TOL)


def test_our_run_of_the_archive_is_the_toml_scenario_run_jacobi_with_the_exports_setting(archives):
    """What the engines are compared with: Case I stepped Jacobi, controller.actuation_delay = h."""
    _, mine = archives.get("I", "proposed", "python")
    toml = run_scenario(scenario("I", "proposed", "python", {**SHORT["python"], "algorithm": "jacobi",
                                                             "controller.actuation_delay": 0.1}))
    assert np.array_equal(mine.values, np.column_stack([toml.outputs[c][1:] for c in mine.columns]))


def test_the_engines_run_the_experiment_the_archive_names(archives):
    """The agreement is not that of two runs of the FMUs' defaults: the cells differ as their cases do."""
    case1, case2 = (archives.get(c, "best", "native")[1] for c in ("I", "II"))
    assert max_position_difference(case1, case2) > 1.0  # the line and the sine part within 20 s


@pytest.mark.needs("fmu-manipulation-toolbox")
@pytest.mark.parametrize("kind", ["python", "native"])
def test_a_sequential_container_of_an_as_is_archive_is_our_gauss_seidel_run(archives, kind):
    """`--as-is` keeps Gauss-Seidel: the container steps its FMUs in the archive's order, each
    on the outputs just computed, as our master does (and libcosim and ecos, Jacobi, do not)."""
    archive, mine = archives.get("I", "best", kind, as_is=True)
    theirs = ENGINES["container"].run(archive, mine.columns)
    assert max_position_difference(theirs, mine) < POSITION_TOL
    _, jacobi = archives.get("I", "best", kind)  # the default export: its Jacobi run is another run
    assert max_position_difference(mine, jacobi) > 1e-4


FULL = [pytest.param(engine, case, variant, id=f"{engine}-case{case}-{variant}", marks=pytest.mark.needs(ENGINES[engine].tool))
        for engine, case, variant in itertools.product(ENGINES, CASES, VARIANTS)]


@pytest.mark.parametrize(("engine", "case", "variant"), FULL)
def test_an_engine_gives_the_full_length_figure_of_our_run(archives, engine, case, variant):
    archive, mine = archives.get(case, variant, "native", full=True)
    theirs = ENGINES[engine].run(archive, mine.columns)
    assert max_position_difference(theirs, mine) < POSITION_TOL
    assert rms_position_error(archive, theirs) == pytest.approx(rms_position_error(archive, mine), abs=POSITION_TOL)


# the targets (`python -m tests.engines --table`): best 1.32x / 1.28x, proposed +0.04 % / -0.01 % (Case I / II)
@pytest.mark.parametrize(("case", "variant"), [pytest.param(case, variant, id=f"case{case}-{variant}")
                                               for case, variant in itertools.product(CASES, VARIANTS)])
def test_the_default_export_gives_the_gauss_seidel_figure_within_the_target(archives, case, variant):
    """Our run of the full-length archive (native FMUs): every engine gives it (the test above)."""
    archive, mine = archives.get(case, variant, "native", full=True)
    gauss_seidel = run_scenario(scenario(case, variant, "native")).metrics["rms_position_error"]
    assert rms_position_error(archive, mine) <= BOUND[variant] * gauss_seidel


# ---- the toolbox's checker --------------------------------------------------------------

def built_fmus() -> list[Path]:
    return sorted(builtin_dir().rglob("*.fmu"))


@pytest.mark.needs("fmu-manipulation-toolbox")
def test_the_checker_passes_every_fmu_we_build():
    """Python and native, FMI 2.0 and 3.0 (the native ones are co-simulation and model exchange)."""
    fmus = built_fmus()
    versions = {}
    for fmu in fmus:
        with zipfile.ZipFile(fmu) as z:
            versions[fmu] = re.search(rb'fmiVersion="([23])', z.read("modelDescription.xml")).group(1).decode()
    assert {"2", "3"} <= set(versions.values()) and len(fmus) >= 8, fmus  # make fmus: 2 Python, 6 native
    for fmu in fmus:
        out = check_fmu(fmu)
        assert out.returncode == 0, (fmu, out.stdout + out.stderr)
        log = out.stdout + out.stderr
        assert f"compliant with FMI-{versions[fmu]}.0" in log and f"No semantic error against the FMI-{versions[fmu]}" in log


@pytest.mark.needs("fmu-manipulation-toolbox")
@pytest.mark.parametrize(("kind", "version"), [("native", "2.0"), ("native_fmi3", "3.0")])
def test_the_container_of_an_archive_has_the_fmi_version_of_its_fmus_and_passes_the_checker(archives, kind, version):
    archive, _ = archives.get("I", "best", kind)
    container = make_container(archive, archive.with_name(f"{archive.stem}-checked.fmu"))
    assert fmpy.read_model_description(str(container)).fmiVersion == version
    out = check_fmu(container)
    assert out.returncode == 0 and f"compliant with FMI-{version}" in out.stdout + out.stderr, out.stdout + out.stderr


@pytest.mark.needs("fmu-manipulation-toolbox")
def test_the_checker_fails_an_fmu_that_breaks_the_standard(tmp_path):
    """A continuous Integer output (FMI 2.0: only Reals are continuous): the check can fail."""
    plant = builtin_dir() / "USVPlant.fmu"
    broken = tmp_path / "Broken.fmu"
    with zipfile.ZipFile(plant) as z, zipfile.ZipFile(broken, "w") as out:
        for info in z.infolist():
            data = z.read(info)
            if info.filename == "modelDescription.xml":
                data, n = re.subn(rb'(<ScalarVariable name="x"[^>]*?)variability="continuous"([^>]*>\s*)<Real[^/]*/>',
                                  rb'\1variability="continuous"\2<Integer />', data, count=1)
                assert n == 1
            out.writestr(info, data)
    out = check_fmu(broken)
    assert out.returncode != 0 and "error" in (out.stdout + out.stderr).lower()

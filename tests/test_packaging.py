"""Installable like a real tool: a wheel built from the repository, installed into a clean venv
outside it with the pinned versions of requirements.lock, gives a working `usv-cosim`: it builds
the built-in FMUs into a per-user cache (`usv-cosim fmus build`), lists and runs the shipped
scenarios by name, and copies one out to edit. Also: pyproject.toml lists every package."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("contract", "controller", "fmus", "orchestrator")
UV = Path(sys.executable).parent / "uv"  # of requirements-dev.lock
# one wheel and venv per run (make test: --dist loadgroup); building it, installing it and the
# FMUs take about a minute on a quiet machine, three on a loaded one: a longer timeout than 300 s
pytestmark = [pytest.mark.xdist_group("wheel"), pytest.mark.timeout(900)]


def test_pyproject_lists_every_package_and_every_folder_of_c_sources():
    setuptools = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]
    listed = set(setuptools["packages"])
    in_tree = {".".join(d.relative_to(REPO).parts) for top in PACKAGES for d in [REPO / top, *(REPO / top).rglob("*")]
               if d.is_dir() and d.name != "__pycache__" and any(f.suffix in (".py", ".c", ".h") for f in d.iterdir())}
    assert listed - {"orchestrator.scenarios"} == in_tree
    assert setuptools["package-dir"]["orchestrator.scenarios"] == "scenarios"


OUTPUT = ("build", "results")  # left out of the copy at the top only: fmus/build/ is source


def _ignore_output(patterns):
    """shutil.copytree's ignore: `patterns` anywhere, OUTPUT at the top of the repository."""
    def ignore(folder, names):
        return set(patterns(folder, names)) | ({n for n in names if n in OUTPUT} if Path(folder) == REPO else set())
    return ignore


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> tuple[Path, dict]:
    """(bin folder of a fresh venv holding only the wheel and requirements.lock, its environment)."""
    tmp = tmp_path_factory.mktemp("wheel")
    source = tmp / "source"  # a copy, so that the build leaves nothing in the work tree
    ignore = _ignore_output(shutil.ignore_patterns(".git", ".venv", "*.egg-info", "__pycache__", ".pytest_cache"))
    shutil.copytree(REPO, source, ignore=ignore)
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "--no-build-isolation",
                    "-w", str(tmp / "dist"), str(source)], check=True, capture_output=True)
    wheel, = (tmp / "dist").glob("usv_cosim-*.whl")
    subprocess.run([str(UV), "venv", "--quiet", "--python", sys.executable, str(tmp / "venv")], check=True)
    subprocess.run([str(UV), "pip", "install", "--quiet", "--python", str(tmp / "venv" / "bin" / "python"),
                    "-r", str(REPO / "requirements.lock"), str(wheel)], check=True, capture_output=True)
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "USV_COSIM_FMU_DIR", "VIRTUAL_ENV")}
    env["XDG_CACHE_HOME"] = str(tmp / "cache")
    (tmp / "work").mkdir()
    return tmp / "venv" / "bin", env


def usv_cosim(installed, *args: str, cwd: Path) -> subprocess.CompletedProcess:
    bin_dir, env = installed
    return subprocess.run([str(bin_dir / "usv-cosim"), *args], cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=240)


def test_the_installed_tool_is_the_wheel_not_the_work_tree(installed, tmp_path):
    bin_dir, env = installed
    where = subprocess.run([str(bin_dir / "python"), "-c", "import orchestrator; print(orchestrator.__file__)"],
                           cwd=tmp_path, env=env, capture_output=True, text=True, check=True).stdout
    assert "site-packages" in where and not where.startswith(str(REPO))


def test_a_fresh_install_builds_its_fmus_and_runs_case_I_by_name_from_another_folder(installed, tmp_path):
    cache = Path(installed[1]["XDG_CACHE_HOME"])
    before = usv_cosim(installed, "run", "case1_line", cwd=tmp_path)
    assert before.returncode == 2 and "usv-cosim fmus build" in before.stderr, before.stderr

    build = usv_cosim(installed, "fmus", "build", cwd=tmp_path)
    assert build.returncode == 0, build.stderr
    for name in ("USVController", "native/fmi2/USVPlant", "native/fmi3/USVController"):
        path = Path(usv_cosim(installed, "fmus", "path", name, cwd=tmp_path).stdout.strip())
        assert path.is_file() and path.is_relative_to(cache / "usv-cosim") and path.name == f"{Path(name).name}.fmu"

    listing = usv_cosim(installed, "scenarios", cwd=tmp_path).stdout
    assert {"case1_line", "case2_sine", "sweep_wave"} <= {line.split()[0] for line in listing.splitlines() if line}

    run = usv_cosim(installed, "run", "case1_line", "--set", "stop_time=30", "--out", "c1", cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    metrics = json.loads((tmp_path / "c1" / "metrics.json").read_text())
    assert metrics["status"] == "ok" and 0 < metrics["metrics"]["rms_position_error"] < 1.0

    native = usv_cosim(installed, "run", "case1_line", "--variant", "native_fmi3", "--set", "stop_time=30",
                       "--out", "c1_native", cwd=tmp_path)
    assert native.returncode == 0, native.stderr
    rms = json.loads((tmp_path / "c1_native" / "metrics.json").read_text())["metrics"]["rms_position_error"]
    assert rms == pytest.approx(metrics["metrics"]["rms_position_error"], rel=1e-3)  # the native plant's run


def test_a_shipped_scenario_copied_out_runs_as_edited(installed, tmp_path):
    copy = usv_cosim(installed, "scenarios", "copy", "case2_sine", "mine", cwd=tmp_path)
    assert copy.returncode == 0, copy.stderr
    edited = tmp_path / "mine" / "case2_sine.toml"
    text = edited.read_text()
    assert "stop_time = 150.0" in text and "t_settle = 20.0" in text
    edited.write_text(text.replace("stop_time = 150.0", "stop_time = 3.0").replace("t_settle = 20.0", "t_settle = 0.0"))
    again = usv_cosim(installed, "scenarios", "copy", "case2_sine", "mine", cwd=tmp_path)
    assert again.returncode == 2 and "--force" in again.stderr  # an edited copy is never overwritten silently
    if not (Path(installed[1]["XDG_CACHE_HOME"]) / "usv-cosim").is_dir():
        assert usv_cosim(installed, "fmus", "build", "--python-only", cwd=tmp_path).returncode == 0
    run = usv_cosim(installed, "run", "mine/case2_sine.toml", "--out", "c2", cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    rows = (tmp_path / "c2" / "results.csv").read_text().splitlines()
    assert len(rows) == 1 + 31  # header, t = 0 .. 3 s in steps of 0.1 s

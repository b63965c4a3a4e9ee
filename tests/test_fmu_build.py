"""What fmus/build/python.py puts into the FMUs besides the code: requirements and the GUID."""
from __future__ import annotations

import ast
import re
import sys
import uuid
import zipfile
from pathlib import Path

import pytest
from fmpy import read_model_description

from fmus.build.python import ensure_built

BUILD = Path(__file__).resolve().parents[1] / "build" / "fmus"
IMPORT_NAMES = {"numpy": "numpy", "scipy": "scipy", "osqp": "osqp"}  # import name -> distribution name


def third_party_imports(archive: zipfile.ZipFile) -> set[str]:
    """Top-level modules the FMU's Python modules import when they load (imports inside functions
    are left out: fmus/runtime/fmu_state.py imports numpy only for states that hold arrays, which the
    plant's never do) that are neither stdlib, pythonfmu nor the FMU's own."""
    own = {Path(n).parts[1].split(".")[0] for n in archive.namelist() if n.startswith("resources/")
           and len(Path(n).parts) > 2}
    found = set()
    for name in archive.namelist():
        if name.startswith("resources/") and name.endswith(".py"):
            for node in _module_level(ast.parse(archive.read(name))):
                if isinstance(node, ast.Import):
                    found |= {a.name.split(".")[0] for a in node.names}
                elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                    found.add(node.module.split(".")[0])
    return found - set(sys.stdlib_module_names) - {"pythonfmu", "__future__"} - own


def _module_level(tree: ast.Module):
    """The statements that run when a module loads (not those inside functions or classes)."""
    todo = list(tree.body)
    while todo:
        node = todo.pop()
        yield node
        if not isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef, ast.Lambda)):
            todo.extend(child for child in ast.iter_child_nodes(node) if isinstance(child, ast.stmt))


@pytest.mark.parametrize("name", ["USVPlant", "USVController"])
def test_requirements_list_exactly_what_the_fmu_imports(name):
    fmu = ensure_built(BUILD, [name])[name]
    with zipfile.ZipFile(fmu) as archive:
        imports = third_party_imports(archive)
        lines = archive.read("resources/requirements.txt").decode().splitlines()
    required = {re.split(r"[<>=!~ ]", line, maxsplit=1)[0] for line in lines if line.strip()}
    assert required == {IMPORT_NAMES[m] for m in imports}, (name, imports, lines)
    assert (name == "USVPlant") == (required == set())  # the plant needs nothing beyond pythonfmu


@pytest.mark.parametrize("name", ["USVPlant", "USVController"])
def test_the_guid_is_the_one_the_instance_derives_from_its_sources(name):
    fmu = ensure_built(BUILD, [name])[name]
    with zipfile.ZipFile(fmu) as archive:
        module = archive.read("resources/slavemodule.txt").decode().strip()
    package = module.removesuffix("_fmu")
    slave = {"USVPlant": "runtime.plant_fmu", "USVController": "runtime.controller_fmu"}[name]
    expected = uuid.uuid5(uuid.NAMESPACE_URL, f"usv-cosim:{package}.{slave}.{name}")  # package: <name>_<source hash>
    assert read_model_description(str(fmu)).guid == str(expected)


def test_an_fmu_built_without_its_binary_is_refused_and_not_installed(tmp_path, monkeypatch):
    """Seen once in a benchmark run: an FMU without binaries/ in build/fmus. fmpy's validation passes it."""
    import fmus.build.python as build

    real = build.FmuBuilder.build_FMU

    def without_binaries(*args, **kwargs):
        fmu = Path(real(*args, **kwargs))
        stripped = fmu.with_suffix(".stripped")
        with zipfile.ZipFile(fmu) as src, zipfile.ZipFile(stripped, "w") as dst:
            for item in src.infolist():
                if not item.filename.startswith("binaries/"):
                    dst.writestr(item, src.read(item))
        stripped.replace(fmu)
        return fmu

    monkeypatch.setattr(build.FmuBuilder, "build_FMU", staticmethod(without_binaries))
    with pytest.raises(RuntimeError, match=r"USVPlant.fmu was built without binaries/linux64/USVPlant.so"):
        build.build_one("USVPlant", tmp_path)
    assert not (tmp_path / "USVPlant.fmu").exists()

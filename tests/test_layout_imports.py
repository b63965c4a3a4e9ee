"""The imports run one way (docs/design.md, "The house"): read with ast from every module of
the packages, also the imports inside functions. A circle or a backwards import fails here.
"""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

import contract

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("contract", "controller", "fmus", "orchestrator")

# Layers of the orchestrator, in the direction of the data: a module imports only from
# lower layers and from its own package (a `spec.*` module from `spec.*`).
LAYERS = [
    ["contract"],
    ["orchestrator.errors", "orchestrator.scratch"],  # side by side: neither imports the other
    ["orchestrator.fmi", "orchestrator.dcp"],  # side by side: FMUs through FMI, remote units through DCP
    ["orchestrator.ssp.format"],  # what the SSP reader and writer share
    ["orchestrator.ssp.reader"],  # below spec: a scenario's `system` is an SSP
    ["orchestrator.spec"],
    ["orchestrator.bind"],
    ["orchestrator.sim", "orchestrator.report", "orchestrator.ssp.writer"],  # side by side: none imports another
    ["orchestrator.runner", "orchestrator.identify"],  # side by side: neither imports the other
    ["orchestrator.sweep_exec"],
    ["orchestrator.sweep"],
    ["orchestrator.cli"],
]


def module_name(path: Path) -> str:
    parts = list(path.relative_to(REPO).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def project_modules() -> dict[str, Path]:
    return {module_name(p): p for pkg in PACKAGES for p in (REPO / pkg).rglob("*.py")}


def imported(name: str, path: Path, modules: dict[str, Path]) -> set[str]:
    """The modules `name` imports: project modules by name, others by their top package."""
    out = set()
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                base = ".".join(package.split(".")[: len(package.split(".")) - node.level + 1] + ([base] if base else []))
            targets = [f"{base}.{alias.name}" if f"{base}.{alias.name}" in modules else base for alias in node.names]
        else:
            continue
        for target in targets:
            while target not in modules and "." in target:
                target = target.rpartition(".")[0]
            out.add(target)
    out.discard(name)
    return out


def graph() -> dict[str, set[str]]:
    modules = project_modules()
    return {name: imported(name, path, modules) for name, path in modules.items()}


def in_package(module: str, package: str) -> bool:
    return module == package or module.startswith(package + ".")


def layer(module: str) -> int | None:
    for i, packages in enumerate(LAYERS):
        if any(in_package(module, p) for p in packages):
            return i
    return None


def group(module: str) -> str | None:
    return next((p for packages in LAYERS for p in packages if in_package(module, p)), None)


def test_the_graph_sees_the_packages_and_their_imports():
    g = graph()
    assert {"contract", "orchestrator.fmi", "orchestrator.fmi.model_exchange", "orchestrator.sim.master",
            "fmus.build", "controller.mpc"} <= set(g)
    assert {"orchestrator.fmi", "orchestrator.sim.hooks", "orchestrator.spec.scenario"} <= g["orchestrator.sim.master"]
    assert {"orchestrator.fmi.files", "orchestrator.fmi.instance", "orchestrator.fmi.states"} <= g["orchestrator.fmi"]
    assert {"orchestrator.fmi.guarded", "orchestrator.fmi.logs", "orchestrator.fmi.model_exchange"} <= \
        g["orchestrator.fmi.instance"]
    assert "fmpy" in g["orchestrator.fmi.guarded"] and "fmpy" in g["orchestrator.fmi.model_exchange"]


def test_ssp_reading_and_writing_are_one_package_split_by_layer():
    """The reader sits below spec/ (which reads a scenario's `system` through it), the writer
    above bind; both share ssp.format, and the package's __init__ imports neither."""
    g = graph()
    assert {"orchestrator.ssp.format"} <= g["orchestrator.ssp.reader"] & g["orchestrator.ssp.writer"]
    assert "orchestrator.ssp.reader" in g["orchestrator.spec.scenario"]
    assert {"orchestrator.bind", "orchestrator.spec.scenario"} <= g["orchestrator.ssp.writer"]
    assert not {t for t in g["orchestrator.ssp"] if t.split(".")[0] in PACKAGES}
    assert not {"orchestrator.spec.ssp", "orchestrator.ssp_export"} & set(g)


def test_the_fmi_package_init_is_a_facade():
    """orchestrator/fmi/__init__.py defines nothing: it names the public names of its modules."""
    tree = ast.parse((REPO / "orchestrator" / "fmi" / "__init__.py").read_text())
    body = [node for node in tree.body if not (isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant))]
    assert body and all(isinstance(node, (ast.Import, ast.ImportFrom)) for node in body), \
        [type(node).__name__ for node in body]


def test_no_import_circle():
    g = graph()
    state: dict[str, int] = {}  # 1: on the current path, 2: done

    def visit(node, path):
        state[node] = 1
        for nxt in sorted(g.get(node, ())):
            if nxt not in g:
                continue
            if state.get(nxt) == 1:
                pytest.fail("import circle: " + " -> ".join(path[path.index(nxt):] + [nxt]))
            if nxt not in state:
                visit(nxt, path + [nxt])
        state[node] = 2

    for node in sorted(g):
        if node not in state:
            visit(node, [node])


def test_packages_import_one_way():
    allowed = {"contract": set(), "controller": {"controller", "contract"},
               "fmus": {"fmus", "controller", "contract"}}
    for name, targets in graph().items():
        top = name.split(".")[0]
        if top in allowed:
            project = {t.split(".")[0] for t in targets} & set(PACKAGES)
            assert project <= allowed[top], f"{name} imports {sorted(project - allowed[top])}"


def test_orchestrator_layers_import_downwards_and_only_the_fmi_package_touches_fmpy():
    for name, targets in graph().items():
        if not name.startswith("orchestrator") or name == "orchestrator":
            continue
        for target in targets:
            if target.split(".")[0] == "fmpy":
                assert in_package(name, "orchestrator.fmi"), f"{name} imports fmpy (only orchestrator/fmi/ may)"
            if layer(target) is None:
                continue
            same = group(name) == group(target)
            assert same or layer(target) < layer(name), f"{name} imports {target}: a backwards import"


def test_hooks_and_spec_stay_leaves():
    g = graph()
    assert not {t for t in g["orchestrator.sim.hooks"] if t.split(".")[0] in PACKAGES}
    for name, targets in g.items():
        if in_package(name, "orchestrator.spec"):
            project = {t for t in targets if t.split(".")[0] in PACKAGES}
            assert all(t in ("contract", "orchestrator.errors", "orchestrator.scratch", "orchestrator.ssp.reader")
                       or any(in_package(t, p) for p in ("orchestrator.fmi", "orchestrator.spec"))
                       for t in project), f"{name} imports {sorted(project)}"


def test_the_fmi_package_imports_no_layer_above_it():
    """orchestrator/fmi/ sees FMUs, not scenarios: nothing of spec/, bind, sim/, report/, cli/."""
    above = ("orchestrator.spec", "orchestrator.bind", "orchestrator.sim", "orchestrator.report", "orchestrator.cli")
    for name, targets in graph().items():
        if in_package(name, "orchestrator.fmi"):
            wrong = sorted(t for t in targets if any(in_package(t, p) for p in above))
            assert not wrong, f"{name} imports {wrong}: orchestrator/fmi/ sits below them"
    assert {"orchestrator.errors", "orchestrator.scratch"} <= graph()["orchestrator.fmi.files"]


def test_the_algorithms_see_units_not_fmpy_and_only_the_master_executes_them():
    """orchestrator/sim/algorithms.py steps units through its protocols (no fmpy, nothing of
    orchestrator/fmi/ or of the other sim/ modules but the hooks); the master is the one
    module that imports it."""
    g = graph()
    project = {t for t in g["orchestrator.sim.algorithms"] if t.split(".")[0] in PACKAGES}
    assert "fmpy" not in g["orchestrator.sim.algorithms"]
    assert project <= {"orchestrator.sim.hooks", "orchestrator.spec.checks", "orchestrator.spec.scenario"}, project
    assert sorted(name for name, targets in g.items() if "orchestrator.sim.algorithms" in targets) == \
        ["orchestrator.sim.master"]


def test_the_orchestrator_names_the_contract_parameters_only_through_the_contract():
    """A contract parameter's name (contract.ROLE_PARAMETERS) is no string literal of the
    orchestrator: it reads the name from the contract, the one place that declares it."""
    names = {p.name for parameters in contract.ROLE_PARAMETERS.values() for p in parameters}
    assert {"sample_time", "measurement_delay", "actuation_delay"} <= names
    found = [f"{name}:{node.lineno} {node.value!r}" for name, path in project_modules().items()
             if in_package(name, "orchestrator")
             for node in ast.walk(ast.parse(path.read_text())) if isinstance(node, ast.Constant) and node.value in names]
    assert not found


def test_fmus_is_split_by_when_its_code_runs():
    """fmus/runtime/ runs inside a pythonfmu FMU: it imports nothing of fmus/build/ (the builders,
    generators and the ctypes binding, run at build time or by the tests); fmus/build/ may import
    fmus/runtime/ and fmus/models/; the controller library imports nothing of fmus/."""
    g = graph()
    assert {"fmus.runtime.guard", "fmus.runtime.plant_fmu", "fmus.build", "fmus.build.native"} <= set(g)
    assert "fmus.runtime.guard" in g["fmus.runtime.plant_fmu"] and "fmus.build.spec" in g["fmus.build.native"]
    for name, targets in g.items():
        mine = sorted(t for t in targets if in_package(t, "fmus"))
        if in_package(name, "fmus.runtime"):
            assert not [t for t in mine if in_package(t, "fmus.build")], f"{name} imports {mine}"
        elif in_package(name, "fmus.build"):
            assert all(any(in_package(t, p) for p in ("fmus.build", "fmus.runtime", "fmus.models")) for t in mine), \
                f"{name} imports {mine}"
        elif in_package(name, "controller"):
            assert not mine, f"{name} imports {mine}"

"""A new controller parameter takes three files: the declaration (ControllerConfig), the Python
component and the C component (docs/design.md, "A new parameter").

In a temporary copy of controller/ and fmus/, a dummy parameter `r_weight_scale` (a factor on the
MPC's input weight R, 1 by default, > 0) is declared in ControllerConfig with its limit in the
metadata (controller/limits.py: both languages check it from there), added to `MPCSettings` and
used in controller/mpc.py and in mpc.c; then the Python controller FMU and the
native one (FMI 2.0) are built from the copy. Both declare it alike, both refuse it out of range
naming it, both take it in range with the same effect, and at its default both give the commands
of the FMUs built from this repository.
"""
from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy.fmi1 import FMICallException
from fmu_support import errors

from fmus.build.python import ensure_built as ensure_python_built
from fmus.build.native import ensure_built
from orchestrator.fmi import Instance

ROOT = Path(__file__).resolve().parents[1]
BUILD = ROOT / "build" / "fmus"
NAME = "r_weight_scale"
SINE = dict(trajectory_kind="sine", trajectory_speed=0.5, trajectory_amplitude=10.0, trajectory_wavenumber=0.1,
            trajectory_offset=2.0)
STATE = dict(x=-1.0, y=0.5, psi=0.2, u=0.3, v=0.0, r=0.0)


def _declaration(text: str) -> str:
    """controller/tracking.py: the field, with the metadata helper its first field uses and its limit."""
    helper = re.search(r"params: VesselParams = field\(default_factory=VesselParams, metadata=(\w+)\(", text)[1]
    field = (f'    {NAME}: float = field(default=1.0, metadata={helper}("a factor on R in the MPC\'s cost (1: none)", '
             'low=0, low_open=True))\n')
    anchor = "    def __post_init__(self):\n"
    return text.replace(anchor, f"{field}\n{anchor}", 1)


def _python_component(text: str) -> str:
    """controller/mpc.py: the settings field, and R scaled by it where MPC.__init__ takes its settings."""
    text = text.replace("    osqp_scaling: int\n", f"    osqp_scaling: int\n    {NAME}: float\n", 1)
    text = text.replace("from dataclasses import dataclass\n", "from dataclasses import dataclass, replace\n", 1)
    return text.replace("        s = settings\n",
                        f"        s = replace(settings, R=tuple(r * settings.{NAME} for r in settings.R))\n", 1)


def _c_component(text: str) -> str:
    """mpc.c: R scaled by it where usvc_mpc_init stores its settings."""
    return text.replace("    mpc->s = *s;\n", f"    mpc->s = *s;\n    for (int b = 0; b < NU; b++) mpc->s.R[b] *= s->{NAME};\n",
                        1)


EDITS = {"controller/tracking.py": _declaration, "controller/mpc.py": _python_component,
         "fmus/c/models/USVController/mpc.c": _c_component}

BUILD_SCRIPT = """\
import sys
from pathlib import Path
from fmus.build import native, python
native.cross_targets = dict  # this machine's binary only
out = Path(sys.argv[1])
python.build_one("USVController", out)
native.build_one(native.BY_NAME["USVController"], 2, out)
"""


def _sources(root: Path) -> dict[str, bytes]:
    return {p.relative_to(root).as_posix(): p.read_bytes() for d in ("controller", "fmus") for p in (root / d).rglob("*")
            if p.is_file() and "__pycache__" not in p.parts}


@pytest.fixture(scope="module")
def built(tmp_path_factory) -> dict[str, Path]:
    """The copy with the parameter added, its files changed, and its two controller FMUs."""
    copy, out = tmp_path_factory.mktemp("copy"), tmp_path_factory.mktemp("fmus")
    for directory in ("controller", "fmus"):
        shutil.copytree(ROOT / directory, copy / directory, ignore=shutil.ignore_patterns("__pycache__"))
    for path, edit in EDITS.items():
        before = (copy / path).read_text()
        (copy / path).write_text(edit(before))
        assert (copy / path).read_text() != before, f"the edit of {path} found no place"
    result = subprocess.run([sys.executable, "-c", BUILD_SCRIPT, str(out)], cwd=copy, capture_output=True, text=True,
                            env={**os.environ, "PYTHONPATH": str(copy)}, timeout=240)
    assert result.returncode == 0, result.stderr
    original = _sources(ROOT)
    changed = {name for name, content in _sources(copy).items() if original.get(name) != content}
    return {"changed": changed, "python": out / "USVController.fmu",
            "native": out / "fmi2" / "USVController.fmu"}


def test_only_the_declaration_and_the_component_are_edited(built):
    assert built["changed"] == set(EDITS)


def _declared(fmu: Path) -> dict:
    with zipfile.ZipFile(fmu) as archive:
        root = ET.fromstring(archive.read("modelDescription.xml"))
    [variable] = [v for v in root.iter("ScalarVariable") if v.get("name") == NAME]
    real = variable.find("Real")
    return {"causality": variable.get("causality"), "variability": variable.get("variability"),
            "description": variable.get("description"), "unit": real.get("unit"), "start": float(real.get("start"))}


def test_both_model_descriptions_declare_it_alike(built):
    python, native = _declared(built["python"]), _declared(built["native"])
    assert python == native
    assert python["causality"] == "parameter" and python["start"] == 1.0


def _commands(fmu: Path, steps: int = 5, **parameters) -> np.ndarray:
    c = Instance(fmu, "controller")
    try:
        c.initialize(**SINE, **parameters)
        c.set(**STATE)
        out = []
        for k in range(steps):
            c.step(k * 0.1, 0.1)
            out.append(c.get("tau_u", "tau_r"))
        return np.array(out)
    finally:
        c.close()


@pytest.mark.parametrize("value", [0.0, -1.0, float("nan"), float("inf")])
def test_both_refuse_it_out_of_range_naming_it(built, value):
    for kind in ("python", "native"):
        c = Instance(built[kind], "controller")
        try:
            # the native FMU refuses at initialisation; the Python one there too, and answers fmi2DoStep
            # with a discard (pythonfmu 0.7 answers fmi2ExitInitializationMode OK only: fmus/runtime/guard.py)
            with pytest.raises(FMICallException):
                c.initialize(**SINE, **{NAME: value})
                c.set(**STATE)
                c.step(0.0, 0.1)
            # a value that is not finite both FMUs' variable layers refuse first, when it is set, in their words
            said = f"invalid parameter: {NAME} = {value!r}: must be a finite number > 0" if np.isfinite(value) \
                else f"{NAME} = {value!r}"
            assert any(said in m for m in errors(c)), (kind, errors(c))
        finally:
            c.close()


def test_both_take_it_in_range_with_the_same_effect_and_none_at_its_default(built):
    original = {"python": ensure_python_built(BUILD, ["USVController"])["USVController"],
                "native": ensure_built(BUILD / "native", ["USVController"], (2,))["USVController", 2]}
    for kind in ("python", "native"):
        np.testing.assert_array_equal(_commands(built[kind]), _commands(original[kind]))
    python, native = _commands(built["python"], **{NAME: 4.0}), _commands(built["native"], **{NAME: 4.0})
    np.testing.assert_allclose(native, python, rtol=0, atol=1e-9)
    assert np.abs(python - _commands(original["python"])).max() > 1e-3  # a heavier R moves the command

"""examples/: the plain-fmpy script a user would write gives the orchestrator's result."""
from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

from orchestrator.runner import run_scenario

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "case1_fmpy.py"


def test_fmpy_example_imports_only_fmpy_and_numpy_and_is_short():
    tree = ast.parse(EXAMPLE.read_text())
    modules = {alias.name.split(".")[0] for node in ast.walk(tree) if isinstance(node, ast.Import)
               for alias in node.names}
    modules |= {node.module.split(".")[0] for node in ast.walk(tree) if isinstance(node, ast.ImportFrom)}
    assert modules == {"sys", "numpy", "fmpy"}
    assert len(EXAMPLE.read_text().splitlines()) < 40


def test_fmpy_example_reproduces_usv_cosim_run_of_case1():
    out = subprocess.run([sys.executable, str(EXAMPLE), str(ROOT / "build" / "fmus")], cwd=ROOT,
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    rms = float(out.stdout.split()[1])
    expected = run_scenario(ROOT / "scenarios" / "case1_line.toml", variant="proposed").metrics
    assert rms == pytest.approx(expected["rms_position_error"], rel=1e-10)

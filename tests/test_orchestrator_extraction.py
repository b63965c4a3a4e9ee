"""FMU extraction folders (orchestrator/fmi/files.py): a failed extraction leaves nothing, and the
folders of killed processes (sweep workers) are removed, those of live ones kept."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

import cloudpickle
import pytest

from orchestrator import fmi
from orchestrator.errors import ScenarioError
from orchestrator.spec.sweep import load_sweep
from orchestrator.sweep import run_sweep

cloudpickle.register_pickle_by_value(sys.modules[__name__])  # the workers cannot import this module

HOLD = ("import sys, time\nfrom orchestrator import fmi\n"
        "print(fmi.extracted_dir(fmi.resolve_fmu('USVPlant')), flush=True)\ntime.sleep(120)\n")


@pytest.fixture
def tmpdir_only(tmp_path, monkeypatch) -> Path:
    """TMPDIR is tmp_path, for this process and the processes it starts."""
    monkeypatch.setenv("TMPDIR", str(tmp_path))
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    return tmp_path


def roots(folder: Path) -> set[str]:
    return {p.name for p in folder.glob(f"{fmi.EXTRACTION_PREFIX}*")}


def test_a_failed_extraction_leaves_no_folder(tmp_path):
    bad = tmp_path / "bad.fmu"
    with zipfile.ZipFile(bad, "w") as archive:
        archive.writestr("modelDescription.xml", "<fmiModelDescription/>")
        archive.writestr("binaries\\linux64\\x.so", "")  # fmpy refuses backslashes
    before = set(os.listdir(fmi.extraction_root()))
    with pytest.raises(ScenarioError, match=r"cannot extract FMU '.*bad.fmu' \(Illegal path .*\): give a valid FMU"):
        fmi.extracted_dir(bad)
    assert set(os.listdir(fmi.extraction_root())) == before


def test_killed_processes_extractions_are_removed_and_live_ones_kept(tmpdir_only):
    procs = [subprocess.Popen([sys.executable, "-c", HOLD], stdout=subprocess.PIPE, text=True) for _ in range(3)]
    killed, terminated, alive = procs
    try:
        folders = [Path(p.stdout.readline().strip()) for p in procs]
        assert all((f / "modelDescription.xml").is_file() for f in folders)
        killed.send_signal(signal.SIGKILL)
        terminated.send_signal(signal.SIGTERM)  # no atexit either
        killed.wait(), terminated.wait()
        assert all(f.is_dir() for f in folders)  # what a killed worker leaves today
        (tmpdir_only / "usv-cosim-fmu-not-ours").mkdir()
        removed = fmi.remove_stale_extractions()
        assert sorted(removed) == sorted(f.parent for f in folders[:2])
        assert not folders[0].exists() and not folders[1].exists() and folders[2].is_dir()
        assert (tmpdir_only / "usv-cosim-fmu-not-ours").is_dir()  # other names are never touched
    finally:
        for p in procs:
            p.kill()
            p.wait()
    assert fmi.remove_stale_extractions() == [folders[2].parent]


def extract_then_die(scenario: str, variant, overrides: dict) -> dict:
    """A case that extracts the plant FMU, then kills its worker process when plant.y0 < 0."""
    from orchestrator import fmi as worker_fmi

    worker_fmi.extracted_dir(worker_fmi.resolve_fmu("USVPlant"))
    if overrides["plant.y0"] < 0:
        os._exit(3)
    return {"status": "ok", "error": "", "metrics": {"rms_position_error": 0.0}}


def test_a_sweep_leaves_no_extraction_of_its_workers(tmpdir_only, capsys):
    (tmpdir_only / "scenario.toml").write_text("name = 'dummy'\n")
    path = tmpdir_only / "sweep.toml"
    path.write_text('scenario = "scenario.toml"\n[[axis]]\nparameter = "plant.y0"\nvalues = [1.0, -1.0, 2.0]\n')
    result = run_sweep(load_sweep(path), tmpdir_only / "out", workers=2, case_fn=extract_then_die, progress=True)
    assert f"sweep: 3 cases into {tmpdir_only / 'out'}; starting 2 local Dask workers" in capsys.readouterr().err
    assert result.failed == 1 and "KilledWorker" in next(r["error"] for r in result.rows if r["status"] != "ok")
    assert roots(tmpdir_only) == set()

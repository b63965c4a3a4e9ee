"""FMU extraction folders (orchestrator/fmi/files.py, orchestrator/scratch.py): a failed
extraction leaves nothing, and the folders of killed processes (sweep workers, SSP runs) are
removed, those of live ones kept; an extraction has a budget, and a full TMPDIR is said as such."""
from __future__ import annotations

import errno
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

import cloudpickle
import pytest

from orchestrator import cli, fmi
from orchestrator.errors import ScenarioError
from orchestrator.report import files
from orchestrator.runner import run_scenario
from orchestrator.spec.scenario import load_scenario
from orchestrator.spec.sweep import load_sweep
from orchestrator.sweep import run_sweep

CASE1 = Path(__file__).resolve().parents[1] / "scenarios" / "case1_line.toml"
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


HOLD_SSP = ("import sys, time\nfrom orchestrator.spec.scenario import load_scenario\n"
            "print(load_scenario(sys.argv[1]).instance('plant').fmu, flush=True)\ntime.sleep(120)\n")


def test_a_killed_ssp_runs_copies_are_removed_with_its_extractions(tmpdir_only):
    ssp = tmpdir_only / "case1.ssp"
    assert cli.main(["export", str(CASE1), "--ssp", str(ssp)]) == 0
    proc = subprocess.Popen([sys.executable, "-c", HOLD_SSP, str(ssp)], stdout=subprocess.PIPE, text=True)
    try:
        copy = Path(proc.stdout.readline().strip())
        assert copy.is_file() and copy.parent.parent.name.startswith(fmi.EXTRACTION_PREFIX)  # in its scratch folder
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        assert copy.parent.parent in fmi.remove_stale_extractions()
        assert not copy.exists()
    finally:
        proc.kill()
        proc.wait()


def fresh_plant(folder: Path) -> Path:
    """A copy of the plant FMU this process has not extracted yet."""
    path = folder / "Plant.fmu"
    shutil.copy(fmi.resolve_fmu("USVPlant"), path)
    return path


def test_an_fmu_extracting_beyond_the_budget_is_refused_before_a_byte_is_written(tmp_path, monkeypatch):
    plant = fresh_plant(tmp_path)
    with zipfile.ZipFile(plant) as z:
        total = sum(i.file_size for i in z.infolist())
    monkeypatch.setattr(fmi.files, "MAX_EXTRACTED_BYTES", total - 1)
    before = set(os.listdir(fmi.extraction_root()))
    with pytest.raises(ScenarioError, match=rf"FMU '.*Plant.fmu' would extract to {total} bytes, more than the "
                                            rf"{total - 1} usv-cosim extracts of one FMU"):
        fmi.extracted_dir(plant)
    assert set(os.listdir(fmi.extraction_root())) == before
    monkeypatch.setattr(fmi.files, "MAX_EXTRACTED_BYTES", total)
    assert (Path(fmi.extracted_dir(plant)) / "modelDescription.xml").is_file()


def test_a_full_tmpdir_during_extraction_says_so_and_the_run_is_marked_failed(tmp_path, monkeypatch):
    plant = fresh_plant(tmp_path)
    copy = shutil.copyfileobj

    def fill_up(src, dst, length=0):  # what zipfile writes each member with
        dst.write(src.read(100))
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(shutil, "copyfileobj", fill_up)
    before = set(os.listdir(fmi.extraction_root()))
    out = tmp_path / "run"
    sc = load_scenario(CASE1).with_fmu("plant", str(plant)).with_overrides({"stop_time": 1.0, "t_settle": 0.0})
    with pytest.raises(ScenarioError) as caught:
        run_scenario(sc, out_dir=out)
    message = str(caught.value)
    assert f"into {str(fmi.extraction_root())!r}: the disk is full (No space left on device)" in message
    assert "set TMPDIR to a folder on a disk with room" in message and "valid FMU" not in message
    doc = json.loads((out / files.METRICS_JSON).read_text())
    assert doc["status"] == "failed" and doc["error"] == message
    assert set(os.listdir(fmi.extraction_root())) == before  # the partial extraction removed
    monkeypatch.setattr(shutil, "copyfileobj", copy)
    assert run_scenario(sc).status == "ok"

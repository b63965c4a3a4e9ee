"""Behaviour is kept bit for bit: short runs of the shipped scenarios give the results.csv
whose SHA-256 is committed in tests/data/short_run_digests.json.

The digest leaves out the wall-clock column `controller.solve_time` (the QP's solve time
differs from run to run); every other column enters byte for byte (`results_digest`).

The digests were recorded before the orchestrator's re-layout (issue 10); a change of the
master, the links, the events or the result writer shows here as a different digest. A
deliberate change of behaviour records new digests with
`python -m tests.test_layout_digests` (and says why in the commit).
"""
from __future__ import annotations

import copy
import hashlib
import json
import sys
import tempfile
import tomllib
from pathlib import Path

import pytest

from orchestrator.report import files
from orchestrator.runner import run_scenario
from orchestrator.spec.scenario import parse_scenario

SCENARIOS = Path(__file__).resolve().parents[1] / "scenarios"
DIGESTS = Path(__file__).resolve().parent / "data" / "short_run_digests.json"

# name: (scenario file, variant, stop time in s, event times moved to (s))
RUNS = {
    "case1_line-method_II": ("case1_line.toml", "method_II", 2.0, None),
    "case2_sine-proposed_sway": ("case2_sine.toml", "proposed_sway", 2.0, None),
    # links (delay, noise, quantisation) and the thrust-loss event, moved into the short run
    "case2_hil-proposed": ("case2_hil.toml", "proposed", 2.0, 0.5),
}


def short_run_digest(name: str, out_dir: Path) -> str:
    """SHA-256 of the results.csv of the short run `name` of RUNS, written into out_dir."""
    file, variant, stop, event_time = RUNS[name]
    path = SCENARIOS / file
    data = copy.deepcopy(tomllib.loads(path.read_text()))
    data["experiment"]["stop_time"] = stop
    data["experiment"]["t_settle"] = 0.0  # the metrics window must lie in the run; results.csv ignores it
    for event in data.get("events", []):
        event["time"] = event_time
    result = run_scenario(parse_scenario(data, path=path), variant)
    assert result.status == "ok", result.error
    out_dir.mkdir(parents=True, exist_ok=True)
    files.write_csv(out_dir / files.RESULTS_CSV, result.time, result.outputs)  # what `usv-cosim run` writes
    return results_digest(out_dir / files.RESULTS_CSV)


def results_digest(path: Path, wall_clock: tuple[str, ...] = ("controller.solve_time",)) -> str:
    """SHA-256 of a results.csv's text without its wall-clock columns."""
    rows = [line.split(",") for line in path.read_text().splitlines()]
    keep = [j for j, name in enumerate(rows[0]) if name not in wall_clock]
    text = "\n".join(",".join(row[j] for j in keep) for row in rows)
    return hashlib.sha256(text.encode()).hexdigest()


@pytest.mark.parametrize("name", list(RUNS))
def test_short_run_gives_the_committed_results_csv(name, tmp_path):
    expected = json.loads(DIGESTS.read_text())[name]
    assert short_run_digest(name, tmp_path) == expected, f"{name}: results.csv changed"


if __name__ == "__main__":  # record the digests of the current code (or of results.csv files given)
    if len(sys.argv) > 1:
        for arg in sys.argv[1:]:
            print(results_digest(Path(arg)), arg)
        sys.exit(0)
    with tempfile.TemporaryDirectory() as tmp:
        digests = {name: short_run_digest(name, Path(tmp) / name) for name in RUNS}
    DIGESTS.write_text(json.dumps(digests, indent=2) + "\n")
    print(json.dumps(digests, indent=2), file=sys.stderr)

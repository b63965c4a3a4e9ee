"""Result files: `results.csv` (INTERFACE.md format), `metrics.json`, and the metrics table."""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from orchestrator.errors import UsvCosimError

RESULTS_CSV = "results.csv"
METRICS_JSON = "metrics.json"


def write_csv(path: Path, time: np.ndarray, outputs: dict[str, np.ndarray]) -> None:
    """Header `time,<instance>.<variable>,...`, then one row per communication point."""
    names = list(outputs)
    data = np.column_stack([time] + [outputs[n] for n in names]) if len(time) else \
        np.empty((0, len(names) + 1))
    np.savetxt(path, data, delimiter=",", header=",".join(["time"] + names), comments="", fmt="%.10g")


def read_csv(path: Path) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """(time (n,), {column: (n,)}) from a results.csv written by `write_csv`."""
    path = Path(path)
    if not path.is_file():
        raise UsvCosimError(f"results file {str(path)!r} does not exist (write one with `usv-cosim run`)")
    with path.open() as fh:
        header = fh.readline().strip().split(",")
    if not header or header[0] != "time":
        raise UsvCosimError(f"{str(path)!r} is not a usv-cosim results.csv: first column must be `time`")
    data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    if data.size == 0:
        data = np.empty((0, len(header)))
    return data[:, 0], {name: data[:, j] for j, name in enumerate(header) if j > 0}


def write_metrics(path: Path, metrics: dict, **info) -> None:
    """metrics.json: {"metrics": {...}, plus info such as status, error, variant}; NaN -> null."""
    clean = {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in metrics.items()}
    path.write_text(json.dumps({**info, "metrics": clean}, indent=2) + "\n")


def read_metrics(path: Path) -> dict[str, float]:
    """The metrics of a metrics.json (null -> NaN)."""
    doc = json.loads(Path(path).read_text())
    return {k: (math.nan if v is None else v) for k, v in doc["metrics"].items()}


def _fmt(value: float | None) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    return f"{value:.4g}"


def metrics_table(runs: dict[str, dict[str, float]], metrics: list[str] | None = None) -> str:
    """A Markdown table: one row per metric, one column per run (variant)."""
    if not runs:
        return ""
    metrics = metrics or list(next(iter(runs.values())))
    lines = ["| metric | " + " | ".join(runs) + " |", "|---" * (len(runs) + 1) + "|"]
    for name in metrics:
        lines.append(f"| {name} | " + " | ".join(_fmt(m.get(name)) for m in runs.values()) + " |")
    return "\n".join(lines)

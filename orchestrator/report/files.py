"""Result files: `results.csv` (docs/interface.md, "Results"), `metrics.json`, the metrics table."""
from __future__ import annotations

import contextlib
import errno
import fcntl
import io
import json
import math
import os
import tempfile
import warnings
from collections.abc import Iterable, Iterator
from pathlib import Path

import numpy as np

from contract import METRICS_JSON, RESULTS_CSV, TIME_COLUMN  # noqa: F401 (the file names, for callers)
from orchestrator.errors import OutputError, UsvCosimError, require_file


def output_folder(path: str | Path) -> Path:
    """Create the folder `path` (and its parents) if needed and check that files can be
    written into it; UsvCosimError if a file is in the way or it is not writable."""
    path = Path(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError) as exc:
        blocker = next((p for p in (path, *path.parents) if p.exists() and not p.is_dir()), path)
        raise UsvCosimError(f"output folder {str(path)!r}: {str(blocker)!r} is a file, not a folder: "
                            "give another --out") from exc
    except OSError as exc:
        raise UsvCosimError(f"cannot create output folder {str(path)!r} ({exc.strerror}): give another --out") from exc
    try:  # a folder can exist and still refuse files (permissions, read-only file system)
        fd, probe = tempfile.mkstemp(prefix=".usv-cosim-write-test-", dir=path)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise UsvCosimError(f"output folder {str(path)!r} is not writable ({exc.strerror}): give another --out "
                            "or make it writable") from exc
    return path


@contextlib.contextmanager
def claimed(folder: Path) -> Iterator[Path]:
    """Hold an flock on the (existing) folder while a run, a compare or a sweep writes there; released
    when the process ends, also when it is killed. UsvCosimError if another process holds it."""
    fd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise UsvCosimError(f"output folder {str(folder)!r} is in use by another usv-cosim run, compare or "
                                "sweep (which holds its lock): wait for it to end, or give another --out") from None
        yield Path(folder)
    finally:
        os.close(fd)


@contextlib.contextmanager
def writing(path: Path) -> Iterator[None]:
    """Turn an OSError while writing `path` into an OutputError naming it, the problem and the fix."""
    try:
        yield
    except OSError as exc:
        problem = (f"the disk is full ({exc.strerror})" if exc.errno in (errno.ENOSPC, errno.EDQUOT)
                   else exc.strerror or str(exc))
        raise OutputError(f"cannot write {str(path)!r}: {problem}: free space there, or give another --out") from None


def clear_outputs(folder: Path, names: Iterable[str]) -> None:
    """Remove the files `names` (those a run or a compare writes) from `folder`; nothing else."""
    for name in names:
        path = Path(folder) / name
        if path.is_file() or path.is_symlink():
            path.unlink()


def run_scenario_name(folder: Path) -> str | None:
    """The scenario named in the folder's metrics.json (a run folder of usv-cosim), else None."""
    try:
        doc = json.loads((Path(folder) / METRICS_JSON).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return doc.get("scenario") if isinstance(doc, dict) and "metrics" in doc else None


METRICS_MD = "metrics.md"  # the table of a compare
CSV_FORMAT = "%.10g"  # results.csv values


def write_csv(path: Path, time: np.ndarray, outputs: dict[str, np.ndarray]) -> None:
    """Header `time,<instance>.<variable>,...`, then one row per communication point."""
    names = list(outputs)
    data = np.column_stack([time] + [outputs[n] for n in names]) if len(time) else \
        np.empty((0, len(names) + 1))
    with writing(path):
        np.savetxt(path, data, delimiter=",", header=",".join([TIME_COLUMN] + names), comments="", fmt=CSV_FORMAT)


class ResultsStream:
    """results.csv written while the run goes (the same text as `write_csv`): call it with
    each block of rows, (column names, time (b,) s, values (b, columns)); `close()` at the end.
    `written`: whether a block came (else nothing was created). A block is written whole,
    unbuffered (a killed run leaves the rows it computed), or not at all: a failed write
    (a full disk) cuts the file back to its last whole row and raises OutputError naming it."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self._fd: int | None = None
        self._size = 0  # bytes of whole rows in the file
        self.written = False

    def __call__(self, names: list[str], time: np.ndarray, values: np.ndarray) -> None:
        if self._fd is None:
            with writing(self.path):
                self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o666)
            self.written = True
            self._write((",".join([TIME_COLUMN] + names) + "\n").encode())
        rows = io.StringIO()
        np.savetxt(rows, np.column_stack([time, values]), delimiter=",", fmt=CSV_FORMAT)
        self._write(rows.getvalue().encode())

    def _write(self, data: bytes) -> None:
        with writing(self.path):
            try:
                view = memoryview(data)
                while view:
                    view = view[os.write(self._fd, view):]
            except OSError:
                os.ftruncate(self._fd, self._size)
                os.lseek(self._fd, self._size, os.SEEK_SET)
                raise
        self._size += len(data)

    def close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None


def read_csv(path: Path) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """(time (n,), {column: (n,)}) from a results.csv written by `write_csv`."""
    path = Path(path)
    require_file(path, f"results file {str(path)!r}", "write one with `usv-cosim run`")
    try:
        with path.open(encoding="utf-8") as fh:
            header = fh.readline().strip().split(",")
        if not header or header[0] != TIME_COLUMN:
            raise UsvCosimError(f"{str(path)!r} is not a usv-cosim results.csv: first column must be `{TIME_COLUMN}`")
        with warnings.catch_warnings():  # no rows: said by plot_problem, not as a warning
            warnings.filterwarnings("ignore", "loadtxt: input contained no data")
            data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2, encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise UsvCosimError(f"{str(path)!r} is not a usv-cosim results.csv: not UTF-8 text (byte "
                            f"0x{exc.object[exc.start]:02x} at position {exc.start}); write it again with "
                            "`usv-cosim run`") from None
    except ValueError as exc:
        raise UsvCosimError(f"{str(path)!r} is not a usv-cosim results.csv ({exc}): "
                            "write it again with `usv-cosim run`") from exc
    if data.size == 0:
        data = np.empty((0, len(header)))
    return data[:, 0], {name: data[:, j] for j, name in enumerate(header) if j > 0}


def plot_problem(time: np.ndarray, outputs: dict[str, np.ndarray]) -> str | None:
    """Why recorded results cannot be plotted ("has no rows", ...), None if they can: at least
    two rows and a column besides time with a finite value."""
    if len(time) < 2:
        return f"has {'no rows' if len(time) == 0 else 'only one row'}"
    if not outputs:
        return f"has only the `{TIME_COLUMN}` column"
    if not any(np.isfinite(v).any() for v in outputs.values()):
        return "holds no finite value (only NaN or inf)"
    return None


def run_folders(folder: Path) -> list[Path]:
    """The run folders of a results folder: itself if it holds results.csv, else its
    subfolders that do (a compare folder). UsvCosimError naming the folder and the fix."""
    folder = Path(folder)
    if not folder.is_dir():
        problem = "is a file, not a folder" if folder.exists() else "does not exist"
        raise UsvCosimError(f"results folder {str(folder)!r} {problem}: give the --out folder of "
                            "`usv-cosim run` or `usv-cosim compare`")
    if (folder / RESULTS_CSV).is_file():
        return [folder]
    found = sorted(p.parent for p in folder.glob(f"*/{RESULTS_CSV}"))
    if not found:
        raise UsvCosimError(f"no {RESULTS_CSV} in {str(folder)!r} or its subfolders "
                            "(write one with `usv-cosim run` or `usv-cosim compare`)")
    return found


def read_runs(folders: list[Path]) -> tuple[dict[str, tuple[np.ndarray, dict[str, np.ndarray]]], dict[str, str]]:
    """({folder name: (time, outputs)}, the signals' columns) of run folders: the signals of
    the first metrics.json, or the contract's names if there is none."""
    runs, signals = {}, {}
    for d in folders:
        t, outputs = read_csv(d / RESULTS_CSV)
        runs[d.name] = (t, outputs)
        signals = signals or _signals(d, outputs)
    return runs, signals


def _signals(folder: Path, columns) -> dict[str, str]:
    meta = folder / METRICS_JSON
    if meta.is_file():
        try:
            return json.loads(meta.read_text(encoding="utf-8")).get("signals", {})
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise UsvCosimError(f"{str(meta)!r} is not valid JSON ({exc}): delete it (the plots then "
                                "assume the contract's names) or write it again with `usv-cosim run`") from exc
    # without metrics.json, assume the contract's names on instances `plant` and `controller`
    return {c: c for c in columns}


def write_metrics(path: Path, metrics: dict, **info) -> None:
    """metrics.json: {"metrics": {...}, plus info such as status, error, variant}; NaN -> null."""
    clean = {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in metrics.items()}
    with writing(path):
        path.write_text(json.dumps({**info, "metrics": clean}, indent=2) + "\n")


def read_metrics(path: Path) -> dict[str, float]:
    """The metrics of a metrics.json (null -> NaN)."""
    doc = json.loads(Path(path).read_text())
    return {k: (math.nan if v is None else v) for k, v in doc["metrics"].items()}


def _fmt(value: float | str | None) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    return value if isinstance(value, str) else f"{value:.4g}"


def metrics_table(runs: dict[str, dict[str, float]], metrics: list[str] | None = None) -> str:
    """A Markdown table: one row per metric, one column per run (variant)."""
    if not runs:
        return ""
    metrics = metrics or list(next(iter(runs.values())))
    lines = ["| metric | " + " | ".join(runs) + " |", "|---" * (len(runs) + 1) + "|"]
    for name in metrics:
        lines.append(f"| {name} | " + " | ".join(_fmt(m.get(name)) for m in runs.values()) + " |")
    return "\n".join(lines)

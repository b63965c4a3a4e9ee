"""The exceptions the orchestrator raises for bad input and failed runs."""
from __future__ import annotations

import difflib
import signal
from collections.abc import Iterable
from pathlib import Path


class UsvCosimError(Exception):
    """Base class: an error the CLI prints as one message (exit code 2)."""


class ScenarioError(UsvCosimError, ValueError):
    """A scenario file, a variant, an override or an FMU reference is invalid."""


class OutputError(UsvCosimError):
    """A result file could not be written (the disk is full, ...); the message names it."""


class FMUError(UsvCosimError):
    """An FMU returned Discard, Error or Fatal; the message names it, the time and its log."""


def require_file(path: Path, what: str, hint: str, error: type[UsvCosimError] = UsvCosimError) -> Path:
    """`path` if it is a regular file; else `error`: "<what> does not exist: <hint>" (or "is a
    folder, not a file", or "is not a regular file" for a device, pipe or socket).

    what: how the message names the file, e.g. "scenario file 'a.toml'".
    """
    if path.is_file():
        return path
    problem = ("is a folder, not a file" if path.is_dir() else
               "is not a regular file (a device, pipe or socket)" if path.exists() else "does not exist")
    raise error(f"{what} {problem}: {hint}")


class Interrupted(KeyboardInterrupt):
    """The user interrupted the command (Ctrl-C: SIGINT; or SIGTERM); the CLI exits 128 + `signum`
    as a shell reports a process the signal stopped (130 SIGINT, 143 SIGTERM). `result`: what was
    done until then (a RunResult, or the runs of a compare), its partial results written."""

    def __init__(self, message: str = "interrupted", result: object = None, signum: int = signal.SIGINT):
        super().__init__(message)
        self.result, self.signum = result, int(signum)


def nearest_names(name: str, names: Iterable[str]) -> str:
    """"nearest: a, b" (or "known: ..." when none is close) for a message about `name`."""
    names = sorted(set(names))
    close = difflib.get_close_matches(name, names, n=5, cutoff=0.5)
    if close:
        return f"nearest: {', '.join(close)}"
    more = f", ... ({len(names)} in all)" if len(names) > 8 else ""
    return f"known: {', '.join(names[:8]) or 'none'}{more}"

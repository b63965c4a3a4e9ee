"""The exceptions the orchestrator raises for bad input and failed runs."""
from __future__ import annotations


class UsvCosimError(Exception):
    """Base class: an error the CLI prints as one message (exit code 2)."""


class ScenarioError(UsvCosimError, ValueError):
    """A scenario file, a variant, an override or an FMU reference is invalid."""


class FMUError(UsvCosimError):
    """An FMU returned Discard, Error or Fatal; the message names it, the time and its log."""

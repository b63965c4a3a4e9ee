"""`usv-cosim`: the command line (argparse only; the work is done by the modules it calls).
Each command module exposes `add_parser(subparsers)`
and sets `func(args) -> int` on its parser; COMMANDS lists the modules (add one line to
add a command). Errors print as one message with exit code 2 (`--debug`: traceback); Ctrl-C
and SIGTERM exit 130 and 143, 128 + the signal (`terminate_as_interrupt`).
"""
from __future__ import annotations

import argparse
import contextlib
import importlib
import os
import signal
import sys
import threading
import traceback

COMMANDS = [
    "orchestrator.cli.run",    # run, compare
    "orchestrator.cli.plot",   # plot
    "orchestrator.cli.fmu",    # validate, info, fmus
    "orchestrator.cli.scenarios",  # scenarios
    "orchestrator.cli.sweep",  # sweep
    "orchestrator.cli.export",  # export
    "orchestrator.cli.identify",  # identify
]


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every command of COMMANDS."""
    parser = argparse.ArgumentParser(
        prog="usv-cosim", description="Co-simulate the USV plant and its MPC controller FMUs.",
        epilog="example: usv-cosim run case1_line --variant method_I --out results/c1",
    )
    parser.add_argument("--debug", action="store_true", help="show the traceback of an error")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in COMMANDS:
        importlib.import_module(name).add_parser(sub)
    return parser


def _interrupt(signum, frame) -> None:
    from orchestrator.errors import Interrupted
    raise Interrupted(f"interrupted ({signal.Signals(signum).name})", signum=signum)


@contextlib.contextmanager
def terminate_as_interrupt():
    """While entered (in the main thread), SIGTERM raises KeyboardInterrupt as SIGINT does
    (unless the process ignores it), so the command stops as after Ctrl-C: partial results
    written, temporary folders removed (a run's steps handle both signals themselves:
    orchestrator/sim/interrupt.py)."""
    if threading.current_thread() is not threading.main_thread() or \
            signal.getsignal(signal.SIGTERM) is not signal.SIG_DFL:
        yield
        return
    signal.signal(signal.SIGTERM, _interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, signal.SIG_DFL)


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the exit code (0 ok, 1 a run failed or problems found, 2 error)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        with terminate_as_interrupt():
            code = int(args.func(args) or 0)
        sys.stdout.flush()  # here, where a reader that left is caught, not at exit
        return code
    except KeyboardInterrupt as exc:  # Ctrl-C or SIGTERM; Interrupted says what was written and which
        print(f"usv-cosim {args.command}: {str(exc) or 'interrupted'}", file=sys.stderr)
        return 128 + getattr(exc, "signum", signal.SIGINT)
    except BrokenPipeError:  # the reader of stdout left (`usv-cosim scenarios | head -3`): end quietly
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # no second error at exit's flush
        return 128 + signal.SIGPIPE
    except Exception as exc:  # one clear message, no traceback unless --debug
        if args.debug:
            traceback.print_exc()
        print(f"usv-cosim {args.command}: error: {exc}", file=sys.stderr)
        return 2

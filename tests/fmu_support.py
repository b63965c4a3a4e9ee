"""Test support for the FMU tests: the native USVPlant, a plant run through
`orchestrator.fmi.Instance` (any plant FMU with the contract's variables), and the errors an
instance's FMU logged."""
from __future__ import annotations

import multiprocessing
from functools import lru_cache
from pathlib import Path
from typing import Callable

import numpy as np

from fmus.build.python import ensure_built as ensure_python_built
from fmus.build.native import ensure_built
from orchestrator.fmi import Instance

ROOT = Path(__file__).resolve().parents[1]
BUILD = ROOT / "build" / "fmus"
STATE = ["x", "y", "psi", "u", "v", "r"]
CASE1_DISTURBANCE = dict(dist_u_bias=5.0, dist_u_amp=5.0, dist_u_omega=0.2, dist_v_bias=1.0, dist_v_amp=1.0,
                         dist_v_omega=0.2, dist_r_bias=5.0, dist_r_amp=5.0, dist_r_omega=0.2)


def native_fmus() -> dict[int, Path]:
    """{FMI version: path} of the native USVPlant, built if not current."""
    built = ensure_built(BUILD / "native", ["USVPlant"])
    return {version: built["USVPlant", version] for version in (2, 3)}


def errors(instance: Instance) -> list[str]:
    """The messages the instance's FMU logged with status Error, oldest first."""
    return [text for label, text in instance.messages if label == "ERROR"]


def run_plant(fmu: Path, h: float, T: float, tau=(10.0, 1.0), name: str = "plant", **params) -> np.ndarray:
    """The plant's state (STATE) after T s in co-simulation steps of h s, with the commands
    tau = (tau_u, tau_r) held and `params` set at initialisation."""
    p = Instance(fmu, name)
    try:
        p.initialize(**params)
        p.set(tau_u=tau[0], tau_r=tau[1])
        for k in range(int(round(T / h))):
            p.step(k * h, h)
        return np.array(p.get(*STATE))
    finally:
        p.close()


@lru_cache(maxsize=None)
def python_plant_run(h: float, T: float, tau=(10.0, 1.0), params: tuple = ()) -> np.ndarray:
    """`run_plant` of the Python USVPlant (params: tuple of (name, value)), cached."""
    return run_plant(ensure_python_built(BUILD, ["USVPlant"])["USVPlant"], h, T, tau, "python_plant", **dict(params))


def _send_result(pipe, function: Callable, args: tuple) -> None:
    pipe.send(function(*args))
    pipe.close()


def isolated(function: Callable, *args, hang: float = 120.0):
    """function(*args) in a forked child process, for a call that might crash or hang its process:
    its return value, or an AssertionError naming the child's exit code (-11: a segmentation
    fault) or saying that it had not returned after `hang` s (the child is then killed)."""
    context = multiprocessing.get_context("fork")
    receiver, sender = context.Pipe(duplex=False)
    child = context.Process(target=_send_result, args=(sender, function, args))
    child.start()
    sender.close()
    try:
        if not receiver.poll(hang):
            child.kill()
            child.join()
            raise AssertionError(f"{function.__name__} had not returned after {hang:g} s: it hangs")
        result = receiver.recv()
    except EOFError:
        result = None
    child.join()
    assert child.exitcode == 0, f"{function.__name__} ended its process with exit code {child.exitcode}"
    return result

"""`usv-cosim validate` and `usv-cosim info`: look at an FMU without running a scenario;
`usv-cosim fmus build|path|list`: the built-in FMUs (orchestrator/fmi/files.py, builtin_dir).

`fmus build` runs the FMU builders (`python -m fmus.build.python`, `python -m fmus.build.native`) as
programs: the orchestrator talks to FMUs only through FMI, it never imports their code.
"""
from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
from pathlib import Path

from contract import CONTRACTS
from orchestrator import fmi
from orchestrator.bind import contract_problems


def _path(ref: str):
    """The FMU file of a built-in name or path, checked to be a readable FMI 2.0 or 3.0 FMU."""
    path = fmi.resolve_fmu(ref, None)
    fmi.model_description(path)
    return path


def add_parser(subparsers) -> None:
    """Register `validate` and `info`."""
    p = subparsers.add_parser(
        "validate", help="check an FMU: model description, contract, one step",
        description="Validate the modelDescription.xml (fmpy), check the contract of docs/interface.md "
                    "(--contract, default from the model identifier) and simulate a few steps.",
        epilog="example: usv-cosim validate build/fmus/USVPlant.fmu\n"
               "         usv-cosim validate my_plant.fmu --contract none",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("fmu", metavar="FMU", help="FMU file or built-in name (USVPlant, USVController)")
    p.add_argument("--contract", choices=[*CONTRACTS, "auto", "none"], default="auto",
                   help="contract to check (auto: by model identifier)")
    p.set_defaults(func=cmd_validate)
    p = subparsers.add_parser(
        "info", help="print an FMU's model information and variables",
        description="Print the FMU's model information, default experiment and variables.",
        epilog="example: usv-cosim info USVController",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("fmu", metavar="FMU", help="FMU file or built-in name (USVPlant, USVController)")
    p.set_defaults(func=cmd_info)
    p = subparsers.add_parser(
        "fmus", help="build the built-in FMUs, or say where they are",
        description="The built-in FMUs (USVPlant, USVController, native/fmi2/USVPlant, ...): "
                    f"build them into {fmi.builtin_dir()}, print the path of one, or list them.",
        epilog="example: usv-cosim fmus build\n"
               "         usv-cosim fmus path native/fmi3/USVController   # for another FMI tool",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="action", required=True, metavar="ACTION")
    build = sub.add_parser("build", help="build every built-in FMU (the native ones need a C compiler)")
    build.add_argument("--out", type=Path, metavar="DIR", help=f"folder (default {fmi.builtin_dir()})")
    build.add_argument("--python-only", action="store_true", help="only the Python FMUs (no C compiler needed)")
    build.set_defaults(func=cmd_fmus_build)
    path = sub.add_parser("path", help="print the path of a built-in FMU")
    path.add_argument("name", metavar="NAME", choices=fmi.BUILTIN_FMUS + fmi.NATIVE_FMUS,
                      help=", ".join(fmi.BUILTIN_FMUS + fmi.NATIVE_FMUS))
    path.set_defaults(func=cmd_fmus_path)
    sub.add_parser("list", help="list the built-in FMUs and whether each is built").set_defaults(func=cmd_fmus_list)


def cmd_validate(args) -> int:
    path = _path(args.fmu)
    problems = fmi.validate(path)
    md = fmi.model_description(path)
    contract = (md.coSimulation or md.modelExchange).modelIdentifier if args.contract == "auto" else args.contract
    if contract in CONTRACTS:
        problems += contract_problems(md, contract)
    if not problems:
        failure = fmi.simulate_briefly(path, stop_time=0.3, step_size=0.1)
        if failure is not None:
            problems.append(f"simulating 0.3 s failed: {failure}")
    checked = f" and the {contract} contract" if contract in CONTRACTS else ""
    if problems:
        print(f"{path}: {len(problems)} problem(s)")
        for p in problems:
            print(f"  - {p}")
        return 1
    print(f"{path}: OK (model description{checked}; 3 steps of 0.1 s simulated through "
          f"{' and '.join(i.replace('co_', 'co-').replace('_', ' ') for i in fmi.interfaces(md))})")
    return 0


def cmd_info(args) -> int:
    print(fmi.info(_path(args.fmu)))
    return 0


def cmd_fmus_build(args) -> int:
    out = args.out or fmi.builtin_dir()
    builders = [("Python FMUs", "fmus.build.python", out)]
    if not args.python_only:
        compiler = os.environ.get("CC", "cc")
        if shutil.which(compiler) is None:
            raise RuntimeError(f"no C compiler ({compiler}) for the native FMUs: install one (apt-get install gcc) "
                               "or build only the Python FMUs with --python-only")
        builders.append(("native FMUs", "fmus.build.native", out / "native"))
    for what, module, folder in builders:
        print(f"building the {what} into {folder} ...", flush=True)
        result = subprocess.run([sys.executable, "-m", module, "--out", str(folder)], capture_output=True, text=True)
        if result.returncode != 0:
            raise RuntimeError(f"`python -m {module}` failed (exit {result.returncode}):\n"
                               f"{(result.stderr or result.stdout).strip()}")
    print(f"built {sum(1 for _ in out.rglob('*.fmu'))} FMUs in {out}")
    return 0


def cmd_fmus_path(args) -> int:
    print(fmi.resolve_fmu(args.name))
    return 0


def cmd_fmus_list(args) -> int:
    folder = fmi.builtin_dir()
    for name in fmi.BUILTIN_FMUS + fmi.NATIVE_FMUS:
        path = folder / f"{name}.fmu"
        print(f"{name:32s} {path if path.is_file() else 'not built (usv-cosim fmus build)'}")
    return 0

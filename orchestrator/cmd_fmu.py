"""`usv-cosim validate` and `usv-cosim info`: look at an FMU without running a scenario."""
from __future__ import annotations

import argparse

import fmpy
from fmpy.util import fmu_info
from fmpy.validation import validate_fmu

from orchestrator import fmu as fmu_files
from orchestrator.metrics import CONTROLLER_SIGNALS, PLANT_SIGNALS
from orchestrator.scenario import CONTROLLER_TO_PLANT, PLANT_TO_CONTROLLER

# INTERFACE.md: the variables a plant or controller must have, with their causality
CONTRACT = {
    "USVPlant": {**{n: "input" for n in CONTROLLER_TO_PLANT}, **{n: "output" for n in PLANT_SIGNALS}},
    "USVController": {**{n: "input" for n in PLANT_TO_CONTROLLER},
                      **{n: "output" for n in CONTROLLER_SIGNALS}},
}


def _path(ref: str):
    """The FMU file of a built-in name or path, checked to be a readable FMI 2.0 co-simulation FMU."""
    path = fmu_files.resolve_fmu(ref, None)
    fmu_files.model_description(path)
    return path


def contract_problems(md, contract: str) -> list[str]:
    """Variables of the INTERFACE.md contract `contract` missing or of the wrong causality."""
    have = fmu_files.variables(md)
    out = []
    for name, causality in CONTRACT[contract].items():
        if name not in have:
            out.append(f"{contract} contract: missing {causality} {name!r}")
        elif have[name].causality != causality:
            out.append(f"{contract} contract: {name!r} is {have[name].causality}, expected {causality}")
    return out


def add_parser(subparsers) -> None:
    """Register `validate` and `info`."""
    p = subparsers.add_parser(
        "validate", help="check an FMU: model description, contract, one step",
        description="Validate the modelDescription.xml (fmpy), check the INTERFACE.md contract "
                    "(--contract, default from the model identifier) and simulate a few steps.",
        epilog="example: usv-cosim validate build/fmus/USVPlant.fmu\n"
               "         usv-cosim validate my_plant.fmu --contract none",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("fmu", metavar="FMU", help="FMU file or built-in name (USVPlant, USVController)")
    p.add_argument("--contract", choices=[*CONTRACT, "auto", "none"], default="auto",
                   help="contract to check (auto: by model identifier)")
    p.set_defaults(func=cmd_validate)
    p = subparsers.add_parser(
        "info", help="print an FMU's model information and variables",
        description="Print the FMU's model information, default experiment and variables.",
        epilog="example: usv-cosim info USVController",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("fmu", metavar="FMU", help="FMU file or built-in name (USVPlant, USVController)")
    p.set_defaults(func=cmd_info)


def cmd_validate(args) -> int:
    path = _path(args.fmu)
    problems = list(validate_fmu(str(path)))
    md = fmu_files.model_description(path)
    contract = md.coSimulation.modelIdentifier if args.contract == "auto" else args.contract
    if contract in CONTRACT:
        problems += contract_problems(md, contract)
    if not problems:
        try:
            fmpy.simulate_fmu(str(path), stop_time=0.3, step_size=0.1, output_interval=0.1,
                              fmi_type="CoSimulation")
        except Exception as exc:  # report the failure as a problem of the FMU
            problems.append(f"simulating 0.3 s failed: {exc}")
    checked = f" and the {contract} contract" if contract in CONTRACT else ""
    if problems:
        print(f"{path}: {len(problems)} problem(s)")
        for p in problems:
            print(f"  - {p}")
        return 1
    print(f"{path}: OK (model description{checked}; 3 steps of 0.1 s simulated)")
    return 0


def cmd_info(args) -> int:
    print(fmu_info(str(_path(args.fmu))))
    return 0

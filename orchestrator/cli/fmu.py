"""`usv-cosim validate` and `usv-cosim info`: look at an FMU without running a scenario."""
from __future__ import annotations

import argparse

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

"""The contract module, docs/interface.md and the built FMUs agree (docs/interface.md)."""
from __future__ import annotations

import re
from pathlib import Path

import pytest

import contract
from orchestrator import fmi

INTERFACE = Path(__file__).resolve().parents[1] / "docs" / "interface.md"


def documented(model: str) -> dict[str, str]:
    """{variable: causality} of the rows of the model's table in docs/interface.md."""
    text = INTERFACE.read_text()
    section = text.split(f"Model identifier `{model}`", 1)[1].split("\n## ", 1)[0]
    out = {}
    for names, causality in re.findall(r"^\| ([^|]+) \| (input|output) \|", section, re.M):
        for name in re.split(r"[ ,]+", names.strip()):
            out[name] = causality
    return out


@pytest.mark.parametrize("model", list(contract.CONTRACTS))
def test_the_docs_table_lists_the_contract(model):
    assert documented(model) == contract.CONTRACTS[model]


@pytest.mark.parametrize("model, variables", [(contract.PLANT_MODEL, contract.PLANT_VARIABLES),
                                              (contract.CONTROLLER_MODEL, contract.CONTROLLER_VARIABLES)])
def test_the_built_fmus_declare_the_contract_with_its_units(model, variables):
    have = fmi.variables(fmi.model_description(fmi.resolve_fmu(model)))
    for v in variables:
        assert have[v.name].causality == v.causality, v.name
        assert (have[v.name].unit or "") == v.unit, v.name


def test_default_connections_and_signals_come_from_the_variables():
    assert set(contract.PLANT_TO_CONTROLLER) == {v.name for v in contract.CONTROLLER_VARIABLES if v.causality == "input"}
    assert set(contract.CONTROLLER_TO_PLANT) == {v.name for v in contract.PLANT_VARIABLES if v.causality == "input"}
    assert contract.column("plant", "x") == "plant.x"

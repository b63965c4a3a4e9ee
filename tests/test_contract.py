"""The contract module, docs/interface.md and the built FMUs agree (docs/interface.md)."""
from __future__ import annotations

import copy
import re
from pathlib import Path

import pytest

import contract
from orchestrator import fmi
from orchestrator.bind import check_contract_parameters, check_scenario, contract_problems
from orchestrator.errors import ScenarioError
from orchestrator.spec.scenario import parse_scenario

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


CONTROLLERS = [contract.CONTROLLER_MODEL, *(f"native/fmi{v}/{contract.CONTROLLER_MODEL}" for v in (2, 3))]
PLANTS = [contract.PLANT_MODEL, *(f"native/fmi{v}/{m}" for v in (2, 3)
                                  for m in (contract.PLANT_MODEL, contract.HIFI_PLANT_MODEL))]


@pytest.mark.parametrize("fmu, parameters", [*((f, contract.CONTROLLER_PARAMETERS) for f in CONTROLLERS),
                                             *((f, contract.PLANT_PARAMETERS) for f in PLANTS)])
def test_the_built_fmus_offer_every_contract_parameter_with_its_type_and_unit(fmu, parameters):
    have = fmi.variables(fmi.model_description(fmi.resolve_fmu(fmu)))
    for p in parameters:
        assert p.name in have, p.name
        assert (have[p.name].causality, fmi.value_kind(have[p.name])) == ("parameter", p.type), p.name
        assert have[p.name].unit == p.unit, p.name


def test_the_contract_parameters_have_one_name_each_and_the_controller_requires_its_sample_time():
    for parameters in contract.ROLE_PARAMETERS.values():
        names = [p.name for p in parameters]
        assert len(set(names)) == len(names)
        assert all(p.unit and p.meaning and p.type == "Real" for p in parameters)
    assert [p.name for p in contract.required("controller")] == [contract.SAMPLE_TIME]
    assert contract.required("plant") == () and contract.required(None) == ()
    assert {contract.MEASUREMENT_DELAY, contract.ACTUATION_DELAY} <= {p.name for p in contract.CONTROLLER_TIMING}


def test_the_docs_table_of_the_controller_parameters_is_the_contract():
    """The table after "The parameters the orchestrator itself sets" in docs/interface.md:
    {name: (type, unit)} of its rows (a row's units one a name, or one for all)."""
    table = INTERFACE.read_text().split("The parameters the orchestrator itself sets", 1)[1].split("\n\n")[1]
    rows = {}
    for names, kind, units in re.findall(r"^\| ([a-z0-9_, ]+) \| (\w+) \| ([^|]+) \|", table, re.M):
        names, units = names.split(", "), units.strip().split(", ")
        rows.update({n: (kind, units[i] if len(units) > 1 else units[0]) for i, n in enumerate(names)})
    assert rows.pop("name") == ("type", "unit")
    assert rows == {p.name: (p.type, p.unit) for p in contract.CONTROLLER_PARAMETERS}


def toy_scenario(test_fmus, controller):
    """The FMU `controller` of test_fmus as the controller: Echo fed by a Counter, or
    ToyController with ToyPlant by the contract's default connections."""
    fmus = [{"name": "controller", "fmu": str(test_fmus[controller])}]
    if controller == "Echo":
        return parse_scenario({"name": "toy", "fmus": fmus + [{"name": "counter", "fmu": str(test_fmus["Counter"])}],
                               "connections": [{"from": "counter.count", "to": "controller.inp"}]})
    return parse_scenario({"name": "toy", "fmus": fmus + [{"name": "plant", "fmu": str(test_fmus["ToyPlant"])}]})


def test_a_controller_without_sample_time_is_refused_naming_the_contract_parameter(test_fmus):
    with pytest.raises(ScenarioError, match=r"FMU instance 'controller' \(Echo\): the controller contract's "
                                            r"parameter sample_time \(Real, s: sample period.*is missing: .*give the "
                                            r"FMU a Real parameter sample_time in s"):
        check_scenario(toy_scenario(test_fmus, "Echo"))
    assert set(check_scenario(toy_scenario(test_fmus, "ToyController"))) == {"controller", "plant"}


def controller_description():
    return fmi.model_description(fmi.resolve_fmu(contract.CONTROLLER_MODEL))


@pytest.mark.parametrize("change, message", [
    ({"unit": "ms"}, "sample_time .* is in ms in the FMU: the contract's unit is s"),
    ({"type": "Integer"}, "sample_time .* has causality parameter and type Integer in the FMU: make it a Real "
                          "parameter"),
    ({"causality": "input"}, "sample_time .* has causality input and type Real in the FMU: make it a Real parameter")])
def test_a_contract_parameter_of_another_kind_or_unit_is_refused(test_fmus, change, message):
    md = copy.deepcopy(controller_description())
    var = fmi.variables(md)[contract.SAMPLE_TIME]
    for key, value in change.items():
        setattr(var, key, value)
    spec = toy_scenario(test_fmus, "ToyController").instance("controller")
    with pytest.raises(ScenarioError, match=message):
        check_contract_parameters(spec, md)


def test_validate_reports_a_missing_required_parameter():
    md = copy.deepcopy(controller_description())
    assert contract_problems(md, contract.CONTROLLER_MODEL) == []
    md.modelVariables = [v for v in md.modelVariables if v.name != contract.SAMPLE_TIME]
    assert contract_problems(md, contract.CONTROLLER_MODEL) == ["USVController contract: missing parameter 'sample_time'"]

"""The controller's declaration (fmus/models/usv_controller.py) is the one list of its variables:
the docs' parameter table, the native model description and the generated C come from it."""
import dataclasses
import re

import controller
from controller.tracking import ControllerConfig
from fmus.build import controller_table, parameter_tables
from fmus.models import usv_controller as declaration
from fmus.build.native_models.usvcontroller import MODEL


def test_the_docs_parameter_table_is_the_declarations():
    name = "usv_controller_parameters"
    text = (parameter_tables.DOCS / "other_tools.md").read_text()
    assert parameter_tables.render(name, text) == text, "docs/other_tools.md is stale: run python -m fmus.build.parameter_tables"
    table = text.split(f"<!-- generated: {name} -->")[1].split(f"<!-- end: {name} -->")[0]
    listed = set(re.findall(r"`(\w+)`", table))
    companions = {f"{choice}_name" for choice in declaration.choices(controller)}
    parameters = {v.name for v in declaration.variables(controller) if v.causality == "parameter"}
    assert parameters - companions == listed


def test_every_config_field_is_a_parameter_of_both_fmus():
    names = [v.name for v in MODEL.variables]
    declared = declaration.variables(controller)
    assert names == [v.name for v in declared]
    fields = {v.field for v in declared if v.field is not None}
    assert fields == {f.name for f in dataclasses.fields(ControllerConfig)}


def test_every_declared_limit_has_a_generated_c_check_with_the_python_message():
    source = controller_table.c_files()["usvc_parameters.c"]
    checks = controller_table.range_checks(controller_table.variables())
    limited = [v for v in controller_table.variables() if v.limits is not None]
    assert [v.name for v, _, _ in checks] == [v.name for v in limited]
    for v, first, message in checks:
        assert controller_table._c_string(message) in source
        assert message.count("%s") == (2 if first else 1), message
    print(f"{len(checks)} single-field checks generated from {len(limited)} declared limits")

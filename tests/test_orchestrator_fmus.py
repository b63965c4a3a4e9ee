"""The test FMUs of tests/conftest.py build with their variables."""
from __future__ import annotations

import fmpy


def test_test_fmus_build_with_their_variables(test_fmus):
    for name, path in test_fmus.items():
        md = fmpy.read_model_description(str(path))
        assert md.coSimulation.modelIdentifier == name
    names = {v.name for v in fmpy.read_model_description(str(test_fmus["OtherUSV"])).modelVariables}
    assert {"north", "east", "heading", "surge", "sway", "yaw_rate", "thrust", "moment"} <= names

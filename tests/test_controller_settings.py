"""The components' settings: picked from the config by name (controller/settings.py), and the C
structs generated from them (fmus/build/controller_settings.py)."""
from __future__ import annotations

import dataclasses
import re

import pytest

from controller.settings import settings_of
from controller.tracking import ControllerConfig, preset
from fmus.build import controller_settings, controller_table


@pytest.mark.parametrize("name", controller_settings.COMPONENTS)
def test_each_component_takes_its_config_fields_by_name(name):
    cls = controller_settings.settings_classes()[name]
    config = preset("best", Np=12, kappa=1.005, wave_lock_ratio=2.0, speed_floor=0.2)
    settings = settings_of(cls, config)
    assert dataclasses.is_dataclass(settings) and cls.__dataclass_params__.frozen
    config_fields = {f.name for f in dataclasses.fields(ControllerConfig)}
    for f in dataclasses.fields(cls):
        assert f.name in config_fields
        assert getattr(settings, f.name) == getattr(config, f.name)


@dataclasses.dataclass(frozen=True)
class _Settings:
    Np: int
    horizon_time: float


def test_a_settings_field_the_config_lacks_is_named():
    config = ControllerConfig(Np=7, Nc=7)
    with pytest.raises(TypeError, match="_Settings has horizon_time, which ControllerConfig does not hold"):
        settings_of(_Settings, config)


def test_the_c_structs_hold_the_python_fields_in_order_with_the_parameters_c_types():
    table = controller_table.variables()
    header = controller_table.c_files()["usvc_settings.h"]
    structs = {name: body for body, name in re.findall(r"typedef struct \{\n(.*?)\n\} (\w+);", header, re.S)}
    for name, cls in controller_settings.settings_classes().items():
        body = structs[f"usvc_{name}_settings"]
        members = [re.match(r"\s+(\w+) (\w+)(?:\[(\d+)\])?;", line).groups() for line in body.splitlines()]
        assert [m[1] for m in members] == [f.name for f in dataclasses.fields(cls)]
        for ctype, member, count in members:
            rows = [v for v in table if v.causality == "parameter" and v.member.split("[")[0] == member]
            if member == "params":
                assert ctype == "usvc_vessel"
            else:
                assert ctype == controller_table.C_TYPES[rows[0].type]
                assert int(count or 0) == (len(rows) if "[" in rows[0].member else 0)
        assert f"usvc_{name}_settings usvc_{name}_settings_from(const usvc_parameters *p);" in header


def test_a_settings_field_that_is_no_parameter_fails_the_generation_naming_it(monkeypatch):
    classes = {**controller_settings.settings_classes(), "odd": _Settings}
    monkeypatch.setattr(controller_settings, "settings_classes", lambda: classes)
    with pytest.raises(RuntimeError, match="_Settings.horizon_time is not a numeric parameter of the controller FMU"):
        controller_settings.c_files(controller_table.variables())

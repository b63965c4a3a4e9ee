"""The generic FMI layer with a model that has every variable type, no continuous states,
co-simulation only and its own data (tests/native_models/Counter): what the next native
models (hi-fi vessel, controller) rely on beyond the plant."""
from __future__ import annotations

from pathlib import Path

import pytest
from fmpy import read_model_description
from fmpy.fmi2 import FMU2Model
from fmpy.validation import validate_fmu

from fmus.build.native import NativeModel, build_one
from orchestrator.fmi import Instance, extracted_dir
from fmpy.fmi1 import FMICallException
from fmu_support import errors

COUNTER = NativeModel("Counter", Path(__file__).resolve().parent / "native_models" / "Counter")
VERSIONS = (2, 3)


@pytest.fixture(scope="module")
def fmus(tmp_path_factory):
    out = tmp_path_factory.mktemp("counter")
    return {version: build_one(COUNTER, version, out) for version in VERSIONS}


def start(fmus, version, name="counter", **params) -> Instance:
    c = Instance(fmus[version], name)
    c.initialize(**params)
    return c


def run(c: Instance, t0: float, n: int, h: float = 0.5) -> None:
    for k in range(n):
        c.step(t0 + k * h, h)


@pytest.mark.parametrize("version", VERSIONS)
def test_a_co_simulation_only_model_validates_and_offers_no_model_exchange(fmus, version):
    assert validate_fmu(str(fmus[version])) == []
    md = read_model_description(str(fmus[version]))
    assert md.modelExchange is None and md.coSimulation is not None
    if version == 2:
        fmu = FMU2Model(guid=md.guid, unzipDirectory=extracted_dir(fmus[2]), modelIdentifier="Counter",
                        instanceName="me")
        with pytest.raises(Exception, match="Failed to instantiate"):
            fmu.instantiate()


@pytest.mark.parametrize("version", VERSIONS)
def test_integer_boolean_and_string_variables(fmus, version):
    c = start(fmus, version, increment=3, label="boat", u=2.0)
    try:
        assert c.get("label", "increment", "enabled") == ["boat", 3, True]
        run(c, 0.0, 4)
        assert c.get("count", "total", "steps") == [12, 4.0, 4]
        c.set(enabled=False)  # a tunable Boolean while running
        run(c, 2.0, 2)
        assert c.get("count", "steps") == [12, 6]
        for change in (dict(increment=5), dict(label="other")):
            with pytest.raises(FMICallException):
                c.set(**change)
        assert any("increment is a fixed parameter" in m for m in errors(c))
        assert any("label is a fixed parameter" in m for m in errors(c))
        with pytest.raises(FMICallException):
            c.slave.getReal([c.vr("count")]) if version == 2 else c.slave.getFloat64([c.vr("count")])
        assert any(f"value reference {c.vr('count')} is count, a Integer (Int32), not a Real (Float64)" in m
                   for m in errors(c)), c.messages
    finally:
        c.close()


@pytest.mark.parametrize("version", VERSIONS)
def test_string_length_and_parameter_checks(fmus, version):
    c = Instance(fmus[version], "counter")
    try:
        c.slave.enterInitializationMode() if version == 3 else (c.slave.setupExperiment(), c.slave.enterInitializationMode())
        with pytest.raises(FMICallException):
            c.set(label="x" * 17)
        assert any("label: the value has 17 bytes, more than the 16 this variable holds" in m for m in errors(c))
        assert c.get("label") == ["counter"]
        c.set(label="x" * 16, increment=-1)
        with pytest.raises(FMICallException):
            c.slave.exitInitializationMode()
        assert any("parameter increment = -1 must be >= 0" in m for m in errors(c))
        c.set(increment=2)
        c.slave.exitInitializationMode()
        assert c.get("label") == ["x" * 16]
    finally:
        c.close()


@pytest.mark.parametrize("version", VERSIONS)
def test_fmu_states_carry_the_models_own_data_and_strings(fmus, version):
    c = start(fmus, version, increment=2, label="saved", u=1.0)
    fresh = Instance(fmus[version], "fresh")
    try:
        run(c, 0.0, 3)
        data = c.slave.serializeFMUState(c.slave.getFMUState())
        run(c, 1.5, 2)
        assert c.get("count", "steps") == [10, 5]
        deserialize = c.slave.deserializeFMUState if version == 3 else c.slave.deSerializeFMUstate
        c.slave.setFMUState(deserialize(data))
        assert c.get("count", "steps", "total") == [6, 3, 1.5]
        # into a fresh instance (still Instantiated): state machine, parameters, strings and data come along
        fresh.slave.setFMUState((fresh.slave.deserializeFMUState if version == 3 else fresh.slave.deSerializeFMUstate)(data))
        run(fresh, 1.5, 1)
        assert fresh.get("count", "steps", "label") == [8, 4, "saved"]
    finally:
        c.close()
        fresh.close()


@pytest.mark.parametrize("version", VERSIONS)
def test_reset_returns_to_the_start_values_and_the_models_reset(fmus, version):
    c = start(fmus, version, increment=4)
    try:
        run(c, 0.0, 2)
        c.slave.reset()
        c.initialize()
        assert c.get("count", "steps", "increment") == [0, 0, 1]
        run(c, 0.0, 1)
        assert c.get("count", "steps") == [1, 1]
    finally:
        c.close()

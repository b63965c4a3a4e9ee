"""Serialized FMU states (fmus/runtime/fmu_state.py, docs/fmu_state.md): the envelope and the
data-only payload, and both FMUs refusing anything else with an error log, unchanged."""
from __future__ import annotations

import json
import os
import pickle
import struct
import zlib
from pathlib import Path

import numpy as np
import pytest
from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException

from fmus.runtime import fmu_state
from fmus.build.python import ensure_built
from orchestrator.fmi import Instance

BUILD = Path(__file__).resolve().parents[1] / "build" / "fmus"
STATE = ["x", "y", "psi", "u", "v", "r"]
GUID, MODEL = "6a1f6b8e-2f0c-5d3e-9b1a-0c4d5e6f7a8b", "USVPlant"


@pytest.fixture(scope="module")
def fmus():
    built = ensure_built(BUILD)
    return {name: (path, extract(str(path))) for name, path in built.items()}


def reseal(body: bytes) -> bytes:
    """`body` (an envelope without its CRC) with a correct CRC: what an adversary can always do."""
    return body + struct.pack("<I", zlib.crc32(body))


def fields(guid=GUID, model=MODEL, payload=b"{}", version=1, magic=b"USVCOSIM") -> bytes:
    parts = [magic, struct.pack("<I", version)]
    for part in (guid, model, payload):
        part = part.encode() if isinstance(part, str) else part
        parts += [struct.pack("<I", len(part)), part]
    return b"".join(parts)


# -- envelope -------------------------------------------------------------------------------
def test_envelope_layout_is_the_documented_one():
    data = fmu_state.pack(GUID, MODEL, b"payload")
    assert data == reseal(fields(payload=b"payload"))
    assert fmu_state.unpack(data, GUID, MODEL) == b"payload"


@pytest.mark.parametrize("data, words", [
    (b"", "too short"),
    (reseal(fields(magic=b"PICKLE!!")), "do not start with 'USVCOSIM'"),
    (reseal(fields(version=2)), "format version 2 is not supported"),
    (reseal(fields(guid="0" * 36)), "not this build's GUID"),
    (reseal(fields(model="USVController")), "of model 'USVController', not 'USVPlant'"),
    (fields() + b"\0\0\0\0", "CRC-32 mismatch"),
    (fmu_state.pack(GUID, MODEL, b"{}")[:-5] + fmu_state.pack(GUID, MODEL, b"{}")[-4:], "CRC-32 mismatch"),
    (reseal(fields()[:-6] + struct.pack("<I", 1000) + b"{}"), "payload length 1000 runs past the end"),
    (reseal(fields() + b"extra"), "5 bytes follow the payload"),
    (reseal(fields(guid=b"\xff\xfe")), "GUID or model identifier is not UTF-8"),
])
def test_envelope_refuses_anything_else_naming_the_problem(data, words):
    with pytest.raises(fmu_state.StateError, match=words.replace("(", r"\(")):
        fmu_state.unpack(data, GUID, MODEL)


# -- payload --------------------------------------------------------------------------------
def test_payload_reads_back_bit_for_bit():
    tree = {"floats": [0.1, -0.0, 1e-308, 5e-324, np.pi, float("nan"), float("inf"), -float("inf")],
            "tuple": (np.nan, 1.0), "nested": {"none": None, "flag": True, "n": -3, "text": "a%s\u00e9"},
            "array": np.random.default_rng(1).standard_normal((2, 8)), "empty": np.zeros((0, 2)),
            "mask": np.array([True, False]), "scalar": np.float64(0.1) / 3}
    back = fmu_state.decode(fmu_state.encode(tree), arrays=True)
    assert json.loads(fmu_state.encode(tree))  # standard JSON: no NaN literals
    for a, b in zip(tree["floats"], back["floats"]):
        assert struct.pack("<d", a) == struct.pack("<d", b)
    assert type(back["tuple"]) is tuple and np.isnan(back["tuple"][0]) and back["nested"] == tree["nested"]
    for key in ("array", "empty", "mask"):
        assert back[key].dtype == tree[key].dtype and back[key].shape == tree[key].shape
        assert back[key].tobytes() == tree[key].tobytes() and back[key].flags.writeable
    assert type(back["scalar"]) is np.float64 and back["scalar"].tobytes() == tree["scalar"].tobytes()


@pytest.mark.parametrize("payload, words", [
    (b'{"x": NaN}', "literal NaN"),
    (b'{"$pickle": "gASV"}', "unknown tag '\\$pickle'"),
    (b'{"$tuple": [], "other": 1}', "must have no other key"),
    (b'{"$ndarray": {"dtype": "|O", "shape": [1], "data": ""}}', "dtype '|O' is not one of"),
    (b'{"$ndarray": {"dtype": "<f8", "shape": [2], "data": "AAAAAAAAAAA="}}', "needs 16 bytes, the data has 8"),
    (b'{"$ndarray": {"dtype": "<f8", "shape": [-1], "data": ""}}', "shape"),
    (b'{"$float": "1e400"}', "expected 'nan'"),
    (b"[" * 100000 + b"]" * 100000, "not a state tree"),
    (b"\xff\xfe", "not a state tree"),
])
def test_payload_refuses_what_is_not_data(payload, words):
    with pytest.raises(fmu_state.StateError, match=words):
        fmu_state.decode(payload, arrays=True)


def test_plant_payloads_hold_no_numpy_values():
    payload = fmu_state.encode({"a": np.zeros(2)})
    with pytest.raises(fmu_state.StateError, match="holds no numpy values"):
        fmu_state.decode(payload, arrays=False)
    with pytest.raises(TypeError, match="cannot go into a serialized state"):
        fmu_state.encode({"f": open})


# -- the FMUs -------------------------------------------------------------------------------
class Evil:
    """Unpickling this calls os.mkdir(path): what a crafted state did to the pickle-based FMUs."""

    def __init__(self, path):
        self.path = path

    def __reduce__(self):
        return os.mkdir, (self.path,)


def started(fmus, name, kind="USVPlant", **parameters):
    inst = Instance(fmus[kind][0], name, fmus[kind][1])
    inst.initialize(**parameters)
    if kind == "USVController":
        inst.set(x=-1.0)
    for k in range(3):
        inst.step(k * 0.1, 0.1)
    return inst


def outputs(inst):
    names = STATE if "x0" in inst.variables else ["tau_u", "tau_r", "x_ref", "tau_du_hat"]
    return inst.get(*names)


@pytest.mark.parametrize("kind", ["USVPlant", "USVController"])
def test_a_crafted_pickle_runs_no_code_and_is_refused(fmus, kind, tmp_path):
    inst = started(fmus, "victim", kind)
    try:
        md = read_model_description(str(fmus[kind][0]))
        marker = tmp_path / "pwned"
        raw = pickle.dumps(Evil(str(marker)))
        enveloped = fmu_state.pack(md.guid, md.coSimulation.modelIdentifier, raw)  # valid envelope, pickle inside
        before = outputs(inst)
        for blob in (raw, enveloped):
            state = inst.slave.deSerializeFMUstate(blob)
            inst.slave.setFMUstate(state)
            inst.slave.freeFMUstate(state)
            assert not marker.exists(), "the pickle in the state ran"
            assert inst.messages[-1][0] == "ERROR" and "fmi2SetFMUstate refused" in inst.messages[-1][1]
        assert "do not start with 'USVCOSIM'" in inst.messages[-2][1]
        assert "the payload is not a state tree" in inst.messages[-1][1]
        assert outputs(inst) == before
        with pytest.raises(FMICallException, match="discard"):  # the refusals are reported by the next doStep
            inst.step(0.3, 0.1)
        inst.step(0.3, 0.1)  # and the instance goes on from where it was
    finally:
        inst.close()
    assert not inst.slave.fatal


def test_the_state_carries_the_guid_of_the_model_description(fmus):
    inst = started(fmus, "guid")
    try:
        state = inst.slave.getFMUstate()
        blob = inst.slave.serializeFMUstate(state)
        inst.slave.freeFMUstate(state)
        md = read_model_description(str(fmus["USVPlant"][0]))
        assert blob[:8] == b"USVCOSIM" and md.guid.encode() in blob and b"USVPlant" in blob
        assert fmu_state.unpack(blob, md.guid, "USVPlant").startswith(b"{")
    finally:
        inst.close()


def test_garbage_states_are_refused_and_leave_the_instance_as_it_was(fmus):
    plant, ctrl = started(fmus, "plant"), started(fmus, "ctrl", "USVController")
    try:
        blobs = {}
        for name, inst in (("plant", plant), ("ctrl", ctrl)):
            state = inst.slave.getFMUstate()
            blobs[name] = inst.slave.serializeFMUstate(state)
            inst.slave.freeFMUstate(state)
        md = read_model_description(str(fmus["USVPlant"][0]))
        plant_payload = json.loads(fmu_state.unpack(blobs["plant"], md.guid, "USVPlant"))
        wrong_type = {**plant_payload, "time": "soon"}
        missing = {k: v for k, v in plant_payload.items() if k != "vars"}
        bad_mass = {**plant_payload, "vars": {**plant_payload["vars"], "m11": -1.0}}
        cases = [
            (plant, blobs["ctrl"], "of model 'USVController', not 'USVPlant'"),
            (ctrl, blobs["plant"], "of model 'USVPlant', not 'USVController'"),
            (plant, blobs["plant"][:len(blobs["plant"]) // 2], "CRC-32 mismatch"),
            (plant, os.urandom(300), "serialized state"),
            (plant, fmu_state.pack(md.guid, "USVPlant", json.dumps(wrong_type).encode()), "state.time is a str"),
            (plant, fmu_state.pack(md.guid, "USVPlant", json.dumps(missing).encode()), "has the keys"),
            (plant, fmu_state.pack(md.guid, "USVPlant", json.dumps(bad_mass).encode()), "m11 = -1 must be > 0"),
        ]
        for inst, blob, words in cases:
            before = outputs(inst)
            state = inst.slave.deSerializeFMUstate(blob)
            inst.slave.setFMUstate(state)
            inst.slave.freeFMUstate(state)
            message = inst.messages[-1]
            assert message[0] == "ERROR" and "fmi2SetFMUstate refused" in message[1] and words in message[1], message
            assert outputs(inst) == before and inst.get("m11") == [25.8]
        for inst in (plant, ctrl):
            with pytest.raises(FMICallException, match="discard"):
                inst.step(0.3, 0.1)
            inst.step(0.3, 0.1)
    finally:
        plant.close()
        ctrl.close()
    assert not plant.slave.fatal and not ctrl.slave.fatal


def test_a_controller_state_restores_into_a_fresh_instance_bit_for_bit(fmus):
    """Checkpoint and restart: the serialized state of a running controller (Np = 8) into a
    new instance initialised with the defaults (Np = 10) gives the same commands."""
    a = started(fmus, "a", "USVController", Np=8, Nc=8)
    b = Instance(fmus["USVController"][0], "b", fmus["USVController"][1])
    try:
        b.initialize()
        state = a.slave.getFMUstate()
        blob = a.slave.serializeFMUstate(state)
        a.slave.freeFMUstate(state)
        restored = b.slave.deSerializeFMUstate(blob)
        b.slave.setFMUstate(restored)
        b.slave.freeFMUstate(restored)
        assert b.get("Np") == [8]
        rows = []
        for inst in (a, b):
            out = []
            for k in range(3, 8):
                inst.set(x=-1.0 + 0.05 * k, u=0.02 * k)
                inst.step(k * 0.1, 0.1)
                out.append(inst.get("tau_u", "tau_r", "tau_du_hat"))
            rows.append(out)
        np.testing.assert_array_equal(rows[0], rows[1])
    finally:
        a.close()
        b.close()

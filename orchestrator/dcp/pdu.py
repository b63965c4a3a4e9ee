"""DCP 1.0 PDUs as bytes and back (DCP 1.0 sec. 5.3; on UDP one PDU a datagram, little endian).

`encode_*` return the datagram; `decode` reads any PDU a master receives (RSP_*, NTF_*,
DAT_input_output) into a `Pdu`, and raises PduError for a datagram that is short, of an
unknown type or of the wrong length for its type. Field names are the standard's.
"""
from __future__ import annotations

import struct
import uuid as _uuid
from dataclasses import dataclass

# PDU type ids (DCP 1.0 table 41)
STC_REGISTER, STC_DEREGISTER, STC_PREPARE, STC_CONFIGURE, STC_INITIALIZE = 0x01, 0x02, 0x03, 0x04, 0x05
STC_RUN, STC_DO_STEP, STC_SEND_OUTPUTS, STC_STOP, STC_RESET = 0x06, 0x07, 0x08, 0x09, 0x0A
CFG_TIME_RES, CFG_STEPS, CFG_INPUT, CFG_OUTPUT, CFG_CLEAR = 0x20, 0x21, 0x22, 0x23, 0x24
CFG_TARGET_NETWORK_INFORMATION, CFG_SOURCE_NETWORK_INFORMATION, CFG_PARAMETER = 0x25, 0x26, 0x27
CFG_SCOPE = 0x2B
INF_STATE, INF_ERROR = 0x80, 0x81
RSP_ACK, RSP_NACK, RSP_STATE_ACK, RSP_ERROR_ACK = 0xB0, 0xB1, 0xB2, 0xB3
NTF_STATE_CHANGED, NTF_LOG = 0xE0, 0xE1
DAT_INPUT_OUTPUT, DAT_PARAMETER = 0xF0, 0xF1

# slave states (DCP 1.0 table 3)
STATES = ("ALIVE", "CONFIGURATION", "PREPARING", "PREPARED", "CONFIGURING", "CONFIGURED", "INITIALIZING",
          "INITIALIZED", "SENDING_I", "SYNCHRONIZING", "SYNCHRONIZED", "RUNNING", "COMPUTING", "COMPUTED",
          "SENDING_D", "STOPPING", "STOPPED", "ERROR_HANDLING", "ERROR_RESOLVED")
STATE = {name: i for i, name in enumerate(STATES)}
OP_MODES = {"HRT": 0, "SRT": 1, "NRT": 2}
SCOPE_INITIALIZATION_RUN_NRT = 0x00
UDP_IPV4 = 0
ERRORS = {0x0000: "NONE", 0x1001: "PROTOCOL_ERROR_GENERIC", 0x1002: "PROTOCOL_ERROR_HEARTBEAT_MISSED",
          0x1003: "PROTOCOL_ERROR_PDU_NOT_ALLOWED_IN_THIS_STATE", 0x1004: "PROTOCOL_ERROR_PROPERTY_VIOLATED",
          0x1005: "PROTOCOL_ERROR_STATE_TRANSITION_IN_PROGRESS", 0x2001: "INVALID_LENGTH",
          0x2005: "INVALID_MAJOR_VERSION", 0x2006: "INVALID_MINOR_VERSION", 0x2007: "INVALID_NETWORK_INFORMATION",
          0x2008: "INVALID_OP_MODE", 0x2009: "INVALID_PAYLOAD", 0x200A: "INVALID_SCOPE",
          0x200B: "INVALID_SOURCE_DATA_TYPE", 0x200C: "INVALID_START_TIME", 0x200D: "INVALID_STATE_ID",
          0x200E: "INVALID_STEPS", 0x200F: "INVALID_TIME_RESOLUTION", 0x2010: "INVALID_TRANSPORT_PROTOCOL",
          0x2011: "INVALID_UUID", 0x2012: "INVALID_VALUE_REFERENCE", 0x2013: "INVALID_SEQUENCE_ID",
          0x3001: "INCOMPLETE_CONFIG_GAP_INPUT_POS", 0x3002: "INCOMPLETE_CONFIG_GAP_OUTPUT_POS",
          0x3004: "INCOMPLETE_CONFIG_NW_INFO_INPUT", 0x3005: "INCOMPLETE_CONFIG_NW_INFO_OUTPUT",
          0x3007: "INCOMPLETE_CONFIG_SCOPE", 0x3008: "INCOMPLETE_CONFIG_STEPS",
          0x3009: "INCOMPLETE_CONFIG_TIME_RESOLUTION"}
INVALID_SEQUENCE_ID = 0x2013

# data types (DCP 1.0 table 27): struct format of each numeric one
DATA_TYPES = {"UInt8": (0, "B"), "UInt16": (1, "H"), "UInt32": (2, "I"), "UInt64": (3, "Q"),
              "Int8": (4, "b"), "Int16": (5, "h"), "Int32": (6, "i"), "Int64": (7, "q"),
              "Float32": (8, "f"), "Float64": (9, "d"), "String": (10, None)}


class PduError(ValueError):
    """A datagram that is no PDU a master can receive."""


@dataclass(frozen=True)
class Pdu:
    """A received PDU: its type id and the fields of that type (0/None where it has none)."""

    type_id: int
    seq: int = 0              # RSP_*: resp_seq_id; DAT: pdu_seq_id
    sender: int = 0           # RSP_*, NTF_*
    state: int | None = None  # RSP_state_ack, NTF_state_changed: state_id
    error: int = 0            # RSP_nack, RSP_error_ack: error_code
    exp_seq: int = 0          # RSP_nack: exp_seq_id
    data_id: int = 0          # DAT_input_output
    payload: bytes = b""      # DAT_input_output


_FIXED = {RSP_ACK: 4, RSP_NACK: 8, RSP_STATE_ACK: 5, RSP_ERROR_ACK: 6, NTF_STATE_CHANGED: 3}


def decode(data: bytes) -> Pdu:
    """The PDU in datagram `data`; PduError if it is short, unknown or of the wrong length."""
    if not data:
        raise PduError("empty datagram")
    kind = data[0]
    if kind == DAT_INPUT_OUTPUT:
        if len(data) < 5:
            raise PduError(f"DAT_input_output of {len(data)} bytes (at least 5)")
        seq, data_id = struct.unpack_from("<HH", data, 1)
        return Pdu(kind, seq=seq, data_id=data_id, payload=bytes(data[5:]))
    if kind == NTF_LOG:
        if len(data) < 11:
            raise PduError(f"NTF_log of {len(data)} bytes (at least 11)")
        return Pdu(kind, sender=data[1], payload=bytes(data[2:]))
    size = _FIXED.get(kind)
    if size is None:
        raise PduError(f"type id 0x{kind:02X} is not a PDU a master receives")
    if len(data) != size:
        raise PduError(f"PDU 0x{kind:02X} of {len(data)} bytes ({size} expected)")
    if kind == NTF_STATE_CHANGED:
        return Pdu(kind, sender=data[1], state=data[2])
    seq, sender = struct.unpack_from("<HB", data, 1)
    if kind == RSP_STATE_ACK:
        return Pdu(kind, seq=seq, sender=sender, state=data[4])
    if kind == RSP_ERROR_ACK:
        return Pdu(kind, seq=seq, sender=sender, error=struct.unpack_from("<H", data, 4)[0])
    if kind == RSP_NACK:
        exp_seq, error = struct.unpack_from("<HH", data, 4)
        return Pdu(kind, seq=seq, sender=sender, exp_seq=exp_seq, error=error)
    return Pdu(kind, seq=seq, sender=sender)


def _head(kind: int, seq: int, receiver: int) -> bytes:
    return struct.pack("<BHB", kind, seq & 0xFFFF, receiver)


def basic(kind: int, seq: int, receiver: int) -> bytes:
    """INF_state, INF_error, CFG_clear: type, pdu_seq_id, receiver."""
    return _head(kind, seq, receiver)


def stc(kind: int, seq: int, receiver: int, state: str) -> bytes:
    """STC_prepare, _configure, _initialize, _send_outputs, _stop, _reset, _deregister: the state
    the slave is in (state_id)."""
    return _head(kind, seq, receiver) + bytes([STATE[state]])


def stc_register(seq: int, receiver: int, slave_uuid: str, op_mode: str, major: int = 1, minor: int = 0) -> bytes:
    """STC_register from ALIVE: the slave's uuid (its 16 bytes in the order written), op mode, version."""
    return (_head(STC_REGISTER, seq, receiver) + bytes([STATE["ALIVE"]]) + _uuid.UUID(slave_uuid).bytes
            + bytes([OP_MODES[op_mode], major, minor]))


def stc_run(seq: int, receiver: int, state: str, start_time: int) -> bytes:
    """STC_run: start_time in whole seconds of UNIX time (0: at once)."""
    return _head(STC_RUN, seq, receiver) + bytes([STATE[state]]) + struct.pack("<q", start_time)


def stc_do_step(seq: int, receiver: int, state: str, steps: int) -> bytes:
    return _head(STC_DO_STEP, seq, receiver) + bytes([STATE[state]]) + struct.pack("<I", steps)


def cfg_time_res(seq: int, receiver: int, numerator: int, denominator: int) -> bytes:
    return _head(CFG_TIME_RES, seq, receiver) + struct.pack("<II", numerator, denominator)


def cfg_steps(seq: int, receiver: int, data_id: int, steps: int) -> bytes:
    return _head(CFG_STEPS, seq, receiver) + struct.pack("<IH", steps, data_id)


def cfg_input(seq: int, receiver: int, data_id: int, pos: int, target_vr: int, source_type: str) -> bytes:
    return _head(CFG_INPUT, seq, receiver) + struct.pack("<HHQB", data_id, pos, target_vr, DATA_TYPES[source_type][0])


def cfg_output(seq: int, receiver: int, data_id: int, pos: int, source_vr: int) -> bytes:
    return _head(CFG_OUTPUT, seq, receiver) + struct.pack("<HHQ", data_id, pos, source_vr)


def cfg_network(kind: int, seq: int, receiver: int, data_id: int, host: str, port: int) -> bytes:
    """CFG_source_network_information (where the slave receives data_id) or
    CFG_target_network_information (where it sends data_id) for UDP_IPv4: port, then the
    address as the uint32 of its dotted quad."""
    address = int.from_bytes(bytes(int(part) for part in host.split(".")), "big")
    return _head(kind, seq, receiver) + struct.pack("<HBHI", data_id, UDP_IPV4, port, address)


def cfg_scope(seq: int, receiver: int, data_id: int, scope: int = SCOPE_INITIALIZATION_RUN_NRT) -> bytes:
    return _head(CFG_SCOPE, seq, receiver) + struct.pack("<HB", data_id, scope)


def cfg_parameter(seq: int, receiver: int, parameter_vr: int, data_type: str, value) -> bytes:
    """CFG_parameter: a parameter's value in its data type (a String: uint32 length, then UTF-8)."""
    return (_head(CFG_PARAMETER, seq, receiver) + struct.pack("<QB", parameter_vr, DATA_TYPES[data_type][0])
            + pack_value(data_type, value))


def pack_value(data_type: str, value) -> bytes:
    """One value in the DCP serialisation of its data type."""
    fmt = DATA_TYPES[data_type][1]
    if fmt is None:
        text = str(value).encode()
        return struct.pack("<I", len(text)) + text
    return struct.pack("<" + fmt, int(round(value)) if fmt not in "fd" else float(value))


def dat(seq: int, data_id: int, payload: bytes) -> bytes:
    """DAT_input_output: pdu_seq_id, data_id, the values in the configured order."""
    return struct.pack("<BHH", DAT_INPUT_OUTPUT, seq & 0xFFFF, data_id) + payload


def describe(p: Pdu) -> str:
    """A PDU for a log line."""
    names = {RSP_ACK: "RSP_ack", RSP_NACK: "RSP_nack", RSP_STATE_ACK: "RSP_state_ack", RSP_ERROR_ACK: "RSP_error_ack",
             NTF_STATE_CHANGED: "NTF_state_changed", NTF_LOG: "NTF_log", DAT_INPUT_OUTPUT: "DAT_input_output"}
    text = names.get(p.type_id, f"0x{p.type_id:02X}")
    if p.state is not None:
        text += f" {STATES[p.state] if p.state < len(STATES) else p.state}"
    if p.type_id in (RSP_NACK, RSP_ERROR_ACK):
        text += f" {ERRORS.get(p.error, hex(p.error))}"
    return text

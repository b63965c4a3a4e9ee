"""The serialized FMU state: a checked envelope around a data-only payload (docs/fmu_state.md).

Envelope (the same for the Python FMUs and the native C ones), integers little-endian:

    b"USVCOSIM"                     8 bytes, the magic
    uint32 format version           VERSION (1)
    uint32 n, n bytes               the FMU's GUID, UTF-8
    uint32 n, n bytes               the model identifier, UTF-8
    uint32 n, n bytes               the payload
    uint32 CRC-32                   zlib.crc32 of every byte before it

Payload of the Python FMUs: UTF-8 JSON (RFC 8259: no NaN or Infinity literals) of a tree of
dicts with string keys, lists, strings, booleans, integers and floats, where a JSON object
with a single key starting with "$" stands for a value JSON has no type for:

    {"$float": "nan" | "inf" | "-inf"}                      a non-finite float
    {"$tuple": [...]}                                       a tuple
    {"$ndarray": {"dtype": "<f8", "shape": [2, 8], "data": "<base64>"}}  a numpy array (C order)
    {"$npscalar": {"dtype": "<f8", "data": "<base64>"}}     a numpy scalar

Floats are written with repr() (the shortest text that reads back to the same double) and
arrays as their raw bytes, so a state reads back bit for bit. Decoding builds only these
types: nothing in a payload names code to run (unlike pickle). numpy is imported only when
a state holds arrays, so the plant FMU never loads it.
"""
from __future__ import annotations

import base64
import json
import math
import struct
import zlib

MAGIC = b"USVCOSIM"
VERSION = 1
ARRAY_DTYPES = ("<f8", "<f4", "<i8", "<i4", "|b1")  # dtypes a payload may hold (data only, fixed size)
_U32 = struct.Struct("<I")


class StateError(ValueError):
    """Bytes that are not a serialized state of this FMU; the message says what is wrong."""


# -- envelope -------------------------------------------------------------------------------
def pack(guid: str, model_identifier: str, payload: bytes) -> bytes:
    """The envelope holding `payload` for the FMU with `guid` and `model_identifier`."""
    body = bytearray(MAGIC)
    body += _U32.pack(VERSION)
    for part in (guid.encode(), model_identifier.encode(), payload):
        body += _U32.pack(len(part)) + part
    return bytes(body + _U32.pack(zlib.crc32(body)))


def unpack(data: bytes, guid: str, model_identifier: str) -> bytes:
    """The payload of an envelope made by `pack` for this FMU; StateError otherwise."""
    data = bytes(data)
    if len(data) < len(MAGIC) + 4 * 5:
        raise StateError(f"{len(data)} bytes are too short for a serialized FMU state "
                         f"(at least {len(MAGIC) + 20})")
    if data[:len(MAGIC)] != MAGIC:
        raise StateError(f"the bytes do not start with {MAGIC.decode()!r} (they start with {data[:8]!r}): "
                         "not a serialized usv-cosim FMU state")
    crc = _U32.unpack_from(data, len(data) - 4)[0]
    if crc != zlib.crc32(data[:-4]):
        raise StateError(f"CRC-32 mismatch (stored {crc:#010x}, computed {zlib.crc32(data[:-4]):#010x}): "
                         "the serialized state is damaged or truncated")
    version = _U32.unpack_from(data, len(MAGIC))[0]
    if version != VERSION:
        raise StateError(f"format version {version} is not supported (this FMU reads version {VERSION})")
    parts, offset, end = [], len(MAGIC) + 4, len(data) - 4
    for what in ("GUID", "model identifier", "payload"):
        if offset + 4 > end:
            raise StateError(f"the envelope ends before the length of its {what}")
        n = _U32.unpack_from(data, offset)[0]
        offset += 4
        if n > end - offset:
            raise StateError(f"the {what} length {n} runs past the end of the envelope ({end - offset} bytes left)")
        parts.append(data[offset:offset + n])
        offset += n
    if offset != end:
        raise StateError(f"{end - offset} bytes follow the payload before the CRC: not an envelope of "
                         f"version {VERSION}")
    try:
        found_guid, found_model = parts[0].decode(), parts[1].decode()
    except UnicodeDecodeError:
        raise StateError("the GUID or model identifier is not UTF-8") from None
    if found_model != model_identifier:
        raise StateError(f"the state is of model {found_model!r}, not {model_identifier!r}")
    if found_guid != guid:
        raise StateError(f"the state is of {found_model} with GUID {found_guid}, not this build's GUID {guid}: "
                         "restore states only into the FMU build that saved them")
    return parts[2]


# -- payload --------------------------------------------------------------------------------
def encode(value) -> bytes:
    """The payload (UTF-8 JSON) of a state tree; TypeError for a value it cannot hold."""
    return json.dumps(_to_json(value), allow_nan=False, separators=(",", ":")).encode()


def decode(payload: bytes, arrays: bool) -> object:
    """The state tree of a payload made by `encode`; StateError otherwise.

    arrays: whether numpy arrays and scalars may appear (False: refused, numpy not imported).
    """
    try:
        tree = json.loads(payload.decode("utf-8"), parse_constant=_no_constant)
        return _from_json(tree, arrays)
    except StateError:
        raise
    except (ValueError, TypeError, KeyError, RecursionError, MemoryError) as exc:
        raise StateError(f"the payload is not a state tree: {exc}") from None


def _to_json(value):
    if value is None or isinstance(value, (bool, str)):
        return value
    if isinstance(value, int) and type(value) is int:
        return value
    if type(value) is float:
        return value if math.isfinite(value) else {"$float": repr(value)}
    if type(value) is tuple:
        return {"$tuple": [_to_json(v) for v in value]}
    if type(value) is list:
        return [_to_json(v) for v in value]
    if type(value) is dict:
        out = {}
        for key, item in value.items():
            if not isinstance(key, str) or key.startswith("$"):
                raise TypeError(f"state key {key!r}: keys must be strings not starting with '$'")
            out[key] = _to_json(item)
        return out
    if type(value).__module__ == "numpy":
        import numpy as np

        array = np.asarray(value)
        dtype = array.dtype.newbyteorder("<") if array.dtype.byteorder == ">" else array.dtype
        if dtype.str not in ARRAY_DTYPES:
            raise TypeError(f"numpy dtype {array.dtype} is not one a state may hold ({', '.join(ARRAY_DTYPES)})")
        data = base64.b64encode(np.ascontiguousarray(array, dtype=dtype).tobytes()).decode()
        if isinstance(value, np.ndarray):
            return {"$ndarray": {"dtype": dtype.str, "shape": list(array.shape), "data": data}}
        return {"$npscalar": {"dtype": dtype.str, "data": data}}
    raise TypeError(f"a {type(value).__name__} cannot go into a serialized state")


def _no_constant(name: str):
    raise StateError(f"the payload holds the literal {name}, which JSON does not allow")


def _from_json(node, arrays: bool):
    if node is None or isinstance(node, (bool, int, float, str)):
        return node
    if isinstance(node, list):
        return [_from_json(v, arrays) for v in node]
    tags = [k for k in node if k.startswith("$")]
    if not tags:
        return {k: _from_json(v, arrays) for k, v in node.items()}
    if len(node) != 1:
        raise StateError(f"an object with the tag {tags[0]!r} must have no other key")
    tag, body = tags[0], node[tags[0]]
    if tag == "$float":
        if body not in ("nan", "inf", "-inf"):
            raise StateError(f"$float {body!r}: expected 'nan', 'inf' or '-inf'")
        return float(body)
    if tag == "$tuple":
        if not isinstance(body, list):
            raise StateError("$tuple must hold a list")
        return tuple(_from_json(v, arrays) for v in body)
    if tag in ("$ndarray", "$npscalar"):
        if not arrays:
            raise StateError(f"{tag}: this FMU's state holds no numpy values")
        return _array(tag, body)
    raise StateError(f"unknown tag {tag!r}")


def _array(tag: str, body):
    import numpy as np

    keys = {"dtype", "shape", "data"} if tag == "$ndarray" else {"dtype", "data"}
    if not isinstance(body, dict) or set(body) != keys:
        raise StateError(f"{tag} must hold exactly the keys {sorted(keys)}")
    if body["dtype"] not in ARRAY_DTYPES:
        raise StateError(f"{tag} dtype {body['dtype']!r} is not one of {', '.join(ARRAY_DTYPES)}")
    dtype = np.dtype(body["dtype"])
    shape = body.get("shape", [])
    if not (isinstance(shape, list) and all(type(n) is int and 0 <= n for n in shape)):
        raise StateError(f"{tag} shape {shape!r} must be a list of integers >= 0")
    if not isinstance(body["data"], str):
        raise StateError(f"{tag} data must be a base64 string")
    data = base64.b64decode(body["data"], validate=True)
    if len(data) != math.prod(shape) * dtype.itemsize:
        raise StateError(f"{tag} of shape {shape} and dtype {dtype.str} needs {math.prod(shape) * dtype.itemsize} "
                         f"bytes, the data has {len(data)}")
    array = np.frombuffer(data, dtype=dtype).reshape(shape).astype(dtype.newbyteorder("="))
    return array if tag == "$ndarray" else array[()]

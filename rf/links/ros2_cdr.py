"""ROS 2 messages as CDR bytes (what DDS, zenoh-bridge-ros2dds and rmw_zenoh carry) ↔ plain dicts.

The (de)serialisation is `rosbags`' typestore (the message definitions of ROS 2 Humble or Jazzy);
nothing here writes CDR by hand. Messages become the same nested dicts rosbridge delivers (numeric
arrays as numpy arrays, `uint8[]` as a uint8 array), so `rf.links.ros_messages` turns them into the
link's own types for both links. Bad bytes raise `RosMessageError`.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any, Literal, Mapping

import numpy as np
from rosbags.typesys import Stores, get_typestore
from rosbags.typesys.store import Nodetype

from rf.links.ros_messages import RosMessageError

RosDistro = Literal["humble", "jazzy"]

_STORES = {"humble": Stores.ROS2_HUMBLE, "jazzy": Stores.ROS2_JAZZY}

# Default values of the CDR base types, for fields a dict leaves out.
_NUMERIC = {"bool": False, "string": "", "float32": 0.0, "float64": 0.0}


@functools.cache
def typestore(distro: RosDistro) -> Any:
    return get_typestore(_STORES[distro])


def full_type(name: str) -> str:
    """`geometry_msgs/msg/Twist` from `geometry_msgs/Twist` or itself."""
    package, _, rest = name.partition("/")
    return name if rest.startswith("msg/") else f"{package}/msg/{rest}"


def type_hash(distro: RosDistro, name: str) -> str:
    """The message type's RIHS01 hash (REP-2011), as rmw_zenoh puts it in key expressions."""
    return typestore(distro).hash_rihs01(full_type(name))


def decode(distro: RosDistro, name: str, payload: bytes | bytearray | memoryview) -> dict:
    """CDR bytes (with their 4-byte encapsulation header) → the message as a dict."""
    try:
        msg = typestore(distro).deserialize_cdr(payload, full_type(name))
    except Exception as exc:  # rosbags raises struct/index/value errors for truncated or wrong bytes
        raise RosMessageError(f"{name}: {len(payload)} bytes are not CDR of this type ({type(exc).__name__}: {exc})") from exc
    return _to_dict(msg)


def encode(distro: RosDistro, name: str, msg: Mapping[str, Any]) -> bytes:
    """A message dict (fields left out take their default) → CDR bytes, little-endian."""
    store = typestore(distro)
    typename = full_type(name)
    return bytes(store.serialize_cdr(_build(store, typename, msg), typename))


def _to_dict(value: Any) -> Any:
    if dataclasses.is_dataclass(value):
        return {f.name: _to_dict(getattr(value, f.name)) for f in dataclasses.fields(value) if f.name != "__msgtype__"}
    if isinstance(value, list):
        return [_to_dict(v) for v in value]
    return value  # numbers, strings, numpy arrays


def _build(store: Any, typename: str, msg: Mapping[str, Any]) -> Any:
    _, fields = store.fielddefs[typename]
    unknown = set(msg) - {name for name, _ in fields}
    if unknown:
        raise RosMessageError(f"{typename} has no field(s) {sorted(unknown)}")
    values = {name: _value(store, kind, msg.get(name), f"{typename}.{name}") for name, kind in fields}
    return store.types[typename](**values)


def _value(store: Any, kind: tuple, value: Any, where: str) -> Any:
    nodetype, detail = kind
    if nodetype == Nodetype.NAME:
        return _build(store, detail, value or {})
    if nodetype == Nodetype.BASE:
        base = detail[0]
        if value is None:
            return _NUMERIC.get(base, 0)
        return value
    # ARRAY (fixed length) or SEQUENCE: numeric ones are numpy arrays in rosbags, others lists.
    (element_type, element_detail), length = detail
    if element_type == Nodetype.BASE and element_detail[0] != "string":
        dtype = np.dtype({"bool": "bool", "byte": "u1", "char": "u1"}.get(element_detail[0], element_detail[0]))
        array = np.zeros(length, dtype) if value is None and nodetype == Nodetype.ARRAY else np.asarray(
            np.frombuffer(value, np.uint8) if isinstance(value, (bytes, bytearray, memoryview)) else (value if value is not None else []),
            dtype=dtype)
        if nodetype == Nodetype.ARRAY and array.shape != (length,):
            raise RosMessageError(f"{where} must hold {length} values, not {array.size}")
        return array
    items = list(value or [])
    if nodetype == Nodetype.ARRAY and len(items) != length:
        raise RosMessageError(f"{where} must hold {length} values, not {len(items)}")
    return [_value(store, (element_type, element_detail), item, where) for item in items]

"""The generic ROS 2 CDR encoder: any message of a ``ros2msg`` definition, from nested
dicts, by `rosbags` (an independent, typed ROS 2 message library).

The record's own messages (joint states, poses, points, wrenches, images) go through
the struct packers of :mod:`jtservo.record.writer`, 50 times faster; this encoder takes
everything else (a user's definition, an incomplete message) and is the reference the
packers are tested against.

A message is nested mappings of its fields (``{"header": {"stamp": {"sec": 1, ...},
"frame_id": "world"}, ...}``); a field left out takes its definition's default value
(``float64 w 1`` in ``geometry_msgs/Quaternion``), or zero, the empty string, the empty
sequence. Numbers are checked as their field's type takes them: an integer field takes
integers only, a fixed-length array its length.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

#: A message's CDR bytes from its nested mappings.
Encoder = Callable[[Mapping[str, Any]], bytes]

_NUMPY = {
    "bool": np.bool_,
    "byte": np.uint8,
    "char": np.uint8,
    "int8": np.int8,
    "uint8": np.uint8,
    "int16": np.int16,
    "uint16": np.uint16,
    "int32": np.int32,
    "uint32": np.uint32,
    "int64": np.int64,
    "uint64": np.uint64,
    "float32": np.float32,
    "float64": np.float64,
}
_FLOATS = frozenset({"float32", "float64"})
_INT_RANGE = {
    t: (int(np.iinfo(d).min), int(np.iinfo(d).max))
    for t, d in _NUMPY.items()
    if t not in _FLOATS and t != "bool"
}
# `type name default` (not a constant: no '=' before the default).
_DEFAULT = re.compile(
    r"^\s*([A-Za-z][\w/]*(?:<=\d+)?(?:\[[^\]]*\])?)\s+([a-z]\w*)\s+([^=#\s].*?)\s*$"
)


def _full_name(name: str) -> str:
    """``pkg/Type`` as ``pkg/msg/Type`` (rosbags' and ROS 2's full name)."""
    parts = name.split("/")
    return f"{parts[0]}/msg/{parts[-1]}" if len(parts) == 2 else name


def _defaults(type_name: str, text: str) -> dict[tuple[str, str], Any]:
    """(type, field) → the default value a definition writes after the field."""
    out: dict[tuple[str, str], Any] = {}
    current = type_name
    for line in text.splitlines():
        if line.startswith("MSG: "):
            current = _full_name(line[5:].strip())
            continue
        m = _DEFAULT.match(line)
        if m is None:
            continue
        literal = m.group(3).strip()
        if literal[:1] not in "\"'":  # a comment after a number or a list
            literal = literal.split("#", 1)[0].strip()
        elif (end := literal.find(literal[0], 1)) > 0:  # a quoted string, then a comment
            literal = literal[: end + 1]
        value: Any
        if literal in ("true", "True"):
            value = True
        elif literal in ("false", "False"):
            value = False
        elif literal[:1] in "\"'":
            value = literal[1:-1]
        elif literal.startswith("["):
            value = [float(v) for v in literal[1:-1].split(",") if v.strip()]
        else:
            try:
                value = int(literal)
            except ValueError:
                value = float(literal)
        out[(current, m.group(2))] = value
    return out


def _scalar(kind: str, value: Any, field: str) -> Any:
    """One base-type value as rosbags takes it, checked."""
    if kind in ("string", "wstring"):
        if not isinstance(value, str):
            raise TypeError(f"{field}: a string, not {type(value).__name__}")
        return value
    if isinstance(value, np.generic):
        value = value.item()
    if kind == "bool":
        if not isinstance(value, bool | int):
            raise TypeError(f"{field}: a bool, not {type(value).__name__}")
        return bool(value)
    if kind in _FLOATS:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise TypeError(f"{field}: a number, not {type(value).__name__}")
        return float(value)
    if isinstance(value, bool) or not isinstance(value, int):
        raise TypeError(f"{field}: an integer ({kind}), not {value!r}")
    lo, hi = _INT_RANGE[kind]
    if not lo <= value <= hi:
        raise ValueError(f"{field}: {value} is out of {kind}'s range {lo} to {hi}")
    return value


#: The array dtypes each base type takes whole, as :func:`_scalar` takes their items:
#: floats take integers and floats (not bools), integers integers, bools bools and
#: integers.
_ARRAY_KINDS = {**dict.fromkeys(_FLOATS, "iuf"), "bool": "biu"}
#: The Python item types a list may hold for the same (exactly these: not bool for int).
_ITEM_TYPES = {**dict.fromkeys(_FLOATS, (int, float)), "bool": (bool, int)}


def _numbers(kind: str, value: Any, dtype: Any) -> np.ndarray | None:
    """A numeric sequence whole, when every item is what :func:`_scalar` takes as it
    is (an array of a fitting dtype, or a list of plain ints or floats), in range; None
    sends it item by item (which names the item that does not fit)."""
    kinds = _ARRAY_KINDS.get(kind, "iu")
    if isinstance(value, np.ndarray):
        if value.ndim != 1 or value.dtype.kind not in kinds:
            return None
        a = value
    elif isinstance(value, list | tuple):
        allowed = _ITEM_TYPES.get(kind, (int,))
        if not all(type(v) in allowed for v in value):
            return None
        try:
            a = np.asarray(value, dtype=np.float64 if kind in _FLOATS else None)
        except OverflowError:
            return None
        if a.ndim != 1 or (a.size and a.dtype.kind not in kinds):
            return None
    else:
        return None
    if kind in _INT_RANGE and a.size:
        lo, hi = _INT_RANGE[kind]
        if int(a.min()) < lo or int(a.max()) > hi:
            return None  # item by item: the error names the value
    return a.astype(dtype, copy=False)


def _base_default(kind: str) -> Any:
    return "" if kind in ("string", "wstring") else False if kind == "bool" else 0


class _Builder:
    """Nested mappings → rosbags message objects of one type store."""

    def __init__(self, store: Any, defaults: dict[tuple[str, str], Any]) -> None:
        self.store = store
        self.defaults = defaults
        from rosbags.typesys.base import Nodetype

        self.BASE, self.NAME, self.ARRAY = Nodetype.BASE, Nodetype.NAME, Nodetype.ARRAY

    def message(self, type_name: str, value: Any, field: str) -> Any:
        if value is None:
            value = {}
        if not isinstance(value, Mapping):
            raise TypeError(f"{field or type_name}: a mapping of fields, not {value!r}")
        _, fields = self.store.fielddefs[type_name]
        unknown = set(value) - {name for name, _ in fields}
        if unknown:
            raise ValueError(f"{field or type_name}: no field {sorted(unknown)[0]!r}")
        kw = {}
        for name, desc in fields:
            where = f"{field}.{name}" if field else name
            if name in value:
                v = value[name]
            else:
                v = self.defaults.get((type_name, name))
            kw[name] = self.field(desc, v, where)
        return self.store.types[type_name](**kw)

    def field(self, desc: tuple[Any, Any], value: Any, where: str) -> Any:
        kind, detail = desc
        if kind == self.BASE:
            base = detail[0]
            return _scalar(base, _base_default(base) if value is None else value, where)
        if kind == self.NAME:
            return self.message(detail, value, where)
        (sub_kind, sub_detail), length = detail
        if kind == self.ARRAY and value is None:
            value = [None] * length
        elif value is None:
            value = []
        if sub_kind == self.BASE and sub_detail[0] in _NUMPY:
            dtype = _NUMPY[sub_detail[0]]
            arr: np.ndarray
            if isinstance(value, bytes | bytearray | memoryview):
                arr = np.frombuffer(bytes(value), dtype=np.uint8).astype(dtype)
            elif (fast := _numbers(sub_detail[0], value, dtype)) is not None:
                arr = fast
            else:
                arr = np.asarray(
                    [_scalar(sub_detail[0], 0 if v is None else v, where) for v in value],
                    dtype=dtype,
                )
            if arr.ndim != 1:
                raise ValueError(f"{where}: a sequence of numbers")
            self._length(kind, length, len(arr), where)
            return arr
        items = list(value)
        self._length(kind, length, len(items), where)
        if sub_kind == self.BASE and sub_detail[0] in ("string", "wstring"):
            if all(type(v) is str for v in items):
                return items  # what _scalar would return, item by item
        return [self.field((sub_kind, sub_detail), v, f"{where}[{i}]") for i, v in enumerate(items)]

    def _length(self, kind: Any, length: int, n: int, where: str) -> None:
        if kind == self.ARRAY and n != length:
            raise ValueError(f"{where}: {n} values, not the array's {length}")
        if kind != self.ARRAY and length and n > length:
            raise ValueError(f"{where}: {n} values, more than its bound {length}")


def cdr_encoder(type_name: str, text: str) -> Encoder:
    """The encoder of ``type_name`` (``package/msg/Type``) from its ``ros2msg``
    definition ``text`` (its dependencies after it, as MCAP holds them).

    The encoder returns the message's CDR bytes (little-endian, with the encapsulation
    header) and raises TypeError or ValueError naming the field that does not encode.

    Raises:
        ValueError: ``text`` is not a definition of ``type_name``.
    """
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.EMPTY)  # one per definition: a user's may redefine a type
    try:
        store.register(get_types_from_msg(text, type_name))
    except Exception as exc:  # the grammar's own error types
        raise ValueError(f"not a definition of {type_name}: {exc}") from None
    if type_name not in store.fielddefs:
        raise ValueError(f"not a definition of {type_name}")
    builder = _Builder(store, _defaults(type_name, text))

    def encode(msg: Mapping[str, Any]) -> bytes:
        obj = builder.message(type_name, msg, "")
        return bytes(store.serialize_cdr(obj, type_name, little_endian=True))

    return encode

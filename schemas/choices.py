"""The values an enum-like field takes, to name them where msgspec's error does not.

msgspec says ``Invalid enum value 'cirlce' - at `$.robots[0].path``` for a ``Literal`` (or ``Enum``) field and
stops there; the CLI's options list their choices, so a file's error lists them too, found from the type the
file decodes to and the error's path.
"""

from __future__ import annotations

import re

import msgspec
import msgspec.inspect as mi

_PATH_STEP = re.compile(r"\.([\w-]+)|\[([^\]]*)\]")


def _unwrapped(info: mi.Type) -> list[mi.Type]:
    """The types a value of ``info`` may be: a union's members, a constrained type's own."""
    if isinstance(info, mi.Metadata):
        return _unwrapped(info.type)
    if isinstance(info, mi.UnionType):
        return [t for member in info.types for t in _unwrapped(member)]
    return [info]


def _inner(info: mi.Type, field: str | None) -> list[mi.Type]:
    """The types one step of an error path leads to: a struct's field (by its name in the file), or an item."""
    if isinstance(info, mi.StructType):
        return [f.type for f in info.fields if f.encode_name == field]
    if field is not None:
        return []
    if isinstance(info, (mi.ListType, mi.SetType, mi.FrozenSetType, mi.VarTupleType)):
        return [info.item_type]
    if isinstance(info, mi.TupleType):
        return list(info.item_types)
    if isinstance(info, mi.DictType):
        return [info.value_type]
    return []


def choices_at(kind: type, path: str) -> list[object]:
    """The values of the enum-like field at msgspec error path ``path`` (``$.robots[0].path``) of ``kind``;
    empty when the path does not end at one."""
    types = _unwrapped(mi.type_info(kind))
    for field, _index in _PATH_STEP.findall(path.removeprefix("$")):
        types = [u for t in types for inner in _inner(t, field or None) for u in _unwrapped(inner)]
    values: list[object] = []
    for t in types:
        values.extend(v for v in _values(t) if v not in values)
    return values


def _values(info: mi.Type) -> list[object]:
    if isinstance(info, mi.LiteralType):
        return list(info.values)
    if isinstance(info, mi.EnumType):
        return [member.value for member in info.cls]
    return []


def with_choices(error: msgspec.ValidationError, kind: type) -> str:
    """msgspec's message, with the valid values when it is about an enum-like field."""
    message = str(error)
    found = re.match(r"Invalid enum value .* - at `(\$[^`]*)`$", message)
    values = choices_at(kind, found.group(1)) if found else []
    if not values:
        return message
    return f"{message}: expected one of {', '.join(repr(v) for v in values)}"

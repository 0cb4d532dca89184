"""JSON for a whole fleet at once, from columns: msgspec's own bytes, put together without a message per robot.

A viewer's frame holds the same few structs for each of 1,000 robots
(transforms, errors, trails). Made and encoded robot by robot they were
most of a frame's time. Here the constant parts of each struct's encoding
are cut once from msgspec's encoding of a template (``split_template``),
the numbers of every robot are encoded in one call per column
(``numbers_json``: a list of floats encodes to the same bytes per float as
a struct's fields), and the records are interleaved into one list by slice
assignment and joined once (``records_json``). Tests check the bytes against
the structs encoded whole (``tests/test_viewer_logic.py``).
"""

from __future__ import annotations

from collections.abc import Sequence

import msgspec
import numpy as np

encode = msgspec.json.Encoder().encode


def split_template(encoded: bytes, *markers: bytes) -> tuple[bytes, ...]:
    """``encoded`` cut at each marker in turn (each must be there, in order), the markers left out."""
    parts = []
    for marker in markers:
        before, found, encoded = encoded.partition(marker)
        if not found:
            raise AssertionError(f"{marker!r} not in the encoding of a template")  # msgspec changed its layout
        parts.append(before)
    return (*parts, encoded)


def numbers_json(values: np.ndarray) -> list[bytes]:
    """Each of ``values`` encoded as msgspec encodes a float (or int) field: one call for the whole column."""
    if len(values) == 0:
        return []
    return encode(values.tolist())[1:-1].split(b",")


def records_json(count: int, parts: Sequence[bytes | list[bytes]]) -> bytes:
    """``count`` records separated by commas, record ``i`` being the ``i``-th of each list in ``parts`` and
    each constant ``bytes`` part as it is, in order."""
    if count == 0:
        return b""
    width = len(parts) + 1
    flat: list[bytes] = [b","] * (width * count)
    for k, part in enumerate(parts):
        if isinstance(part, bytes):
            flat[k::width] = [part] * count
        else:
            if len(part) != count:
                raise ValueError(f"part {k} has {len(part)} entries for {count} records")
            flat[k::width] = part
    flat[-1] = b""  # no comma after the last record
    return b"".join(flat)

"""Top-level fields of many JSON objects at once, without decoding the rest of them.

:func:`top_level_values` takes a block of concatenated JSON objects (one channel's
messages) and finds, with numpy over the block's bytes, where each asked-for key's value
lies: the quotes first (strings, and keys: a string followed by a colon), then the
braces and brackets outside strings and the depth they leave; a top-level value runs
from its key's colon to the comma before the next top-level key, or its object's end.
Only those values are decoded (one JSON call per key and block), not the messages'
other fields: a control output's gains and internals cost nothing, and
the decoded Python objects that dominate a full decode's time are never made.

It is a locator, not a validator: it checks that every object is one balanced ``{...}``
with its strings paired, and returns None for a block it cannot read so simply (a
backslash in a string, a non-object, unbalanced brackets, a key twice, whitespace
between a value and its comma); the caller then decodes that block whole, message by
message.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from typing import Any

import numpy as np

__all__ = ["loads", "top_level_values"]

try:  # orjson parses several times faster; the standard library's json does the same job
    from orjson import loads
except ImportError:  # pragma: no cover - without the optional speed-up

    def loads(data: bytes | bytearray | memoryview | str, /) -> Any:
        """JSON text to Python objects (``orjson.loads``'s signature)."""
        return json.loads(bytes(data) if isinstance(data, memoryview) else data)


_QUOTE, _COLON, _COMMA = 0x22, 0x3A, 0x2C
#: ``b & 0xD9 == 0x59`` for the four brackets (and Y, _, y, DEL: removed after): two
#: passes over the bytes, where a table lookup costs several times more.
_BRACKET_MASK, _BRACKET_BITS = 0xD9, 0x59
_DEPTH = np.zeros(256, np.int32)
_DEPTH[[ord("{"), ord("[")]] = 1
_DEPTH[[ord("}"), ord("]")]] = -1


def top_level_values(
    block: bytes, starts: np.ndarray, keys: Sequence[str]
) -> dict[str, list[Any]] | None:
    """Per key, each object's value for it (None where it has none).

    Parameters
    ----------
    block
        JSON objects one after the other (an object ends where the next starts).
    starts
        Offset of each object in ``block``, ascending, the first 0.
    keys
        Top-level keys to read.

    Returns
    -------
    dict or None
        ``{key: [value per object]}``; None when the block is not one this locator reads
        (the caller decodes it whole).
    """
    n = len(starts)
    # A backslash: an escaped quote would pair strings wrongly.
    if n == 0 or b"\\" in block or any(not _plain(k) for k in keys):
        return None
    u8 = np.frombuffer(block, np.uint8)
    ends = np.append(starts[1:], len(block))
    quotes = np.flatnonzero(u8 == _QUOTE)
    # Strings pair up inside each object.
    if np.any(np.diff(np.searchsorted(quotes, np.append(starts, len(block)))) % 2):
        return None
    br = np.flatnonzero((u8 & _BRACKET_MASK) == _BRACKET_BITS)
    delta = _DEPTH[u8[br]]
    real = delta != 0
    br, delta = br[real], delta[real]
    # Quotes and brackets in one sorted stream (a merge of two sorted runs: faster than
    # searching one in the other): a bracket after an odd number of quotes is in a string.
    nq = len(quotes)
    events = np.concatenate([quotes, br])
    order = np.argsort(events, kind="stable")
    is_quote = order < nq
    step = np.concatenate([np.zeros(nq, np.int32), delta])[order]
    in_string = (np.cumsum(is_quote, dtype=np.int32) & 1).astype(bool)  # a quote: odd if it opens
    bracket = ~(is_quote | in_string)
    step *= bracket
    depth_all = np.cumsum(step, dtype=np.int32)  # after each event: a quote's is its depth
    br = events[order[bracket]]
    depth = depth_all[bracket]
    before = depth - step[bracket]
    # Each object is one balanced {...}: depth 0 exactly at its first and last byte.
    if (
        np.any(u8[starts] != ord("{"))
        or np.any(u8[ends - 1] != ord("}"))
        or not np.array_equal(br[before == 0], starts)
        or not np.array_equal(br[depth == 0], ends - 1)
    ):
        return None
    # Keys: strings followed by a colon; top-level ones at depth 1.
    opens, closes = quotes[0::2], quotes[1::2]
    is_key = u8[closes + 1] == _COLON
    top = is_key & (depth_all[is_quote][0::2] == 1)
    opens, closes = opens[top], closes[top]
    owner = np.searchsorted(starts, opens, side="right") - 1
    # A value ends at the comma before its object's next key, else at the object's end.
    last = np.append(owner[1:] != owner[:-1], True)
    stops = np.where(last, ends[owner] - 1, np.append(opens[1:], 0) - 1)
    if np.any(u8[stops[~last]] != _COMMA):
        return None
    out: dict[str, list[Any]] = {}
    for key in keys:
        values = _values(block, u8, key.encode(), opens, closes, stops, owner, n)
        if values is None:
            return None
        out[key] = values
    return out


def _plain(key: str) -> bool:
    """A key JSON writes as it is (no escapes), ASCII."""
    return key.isascii() and key.isprintable() and '"' not in key and "\\" not in key


def _values(
    block: bytes,
    u8: np.ndarray,
    key: bytes,
    opens: np.ndarray,
    closes: np.ndarray,
    stops: np.ndarray,
    owner: np.ndarray,
    n: int,
) -> list[Any] | None:
    """Each object's value of top-level ``key`` (None where it has none)."""
    same = np.flatnonzero(closes - opens - 1 == len(key))
    if len(same) and len(key):
        chars = u8[opens[same, None] + 1 + np.arange(len(key))]
        same = same[np.all(chars == np.frombuffer(key, np.uint8), axis=1)]
    if len(same) == 0:
        return [None] * n
    who = owner[same]
    if np.any(who[1:] == who[:-1]):
        return None  # a key twice in one object: the whole decode says which one wins
    v0, v1 = (closes[same] + 2).tolist(), stops[same].tolist()
    spans = b",".join([block[a:b] for a, b in zip(v0, v1, strict=True)])
    try:
        decoded = loads(b"[" + spans + b"]")
    except ValueError:
        return None
    if len(decoded) != len(same):
        return None
    if len(same) == n:
        return list(decoded)
    values: list[Any] = [None] * n
    for i, v in zip(who.tolist(), decoded, strict=True):
        values[i] = v
    return values

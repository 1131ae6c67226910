"""The top-level field locator of the streaming replay: the values a whole decode gives."""

from __future__ import annotations

import json

import numpy as np
import pytest

from groundstation.flightlog.jsonscan import top_level_values


def _block(objs: list[bytes]) -> tuple[bytes, np.ndarray]:
    starts = np.cumsum([0] + [len(o) for o in objs[:-1]])
    return b"".join(objs), starts.astype(np.int64)


def _expected(objs: list[bytes], key: str) -> list[object]:
    return [json.loads(o).get(key) for o in objs]


def test_top_level_values_as_a_whole_decode():
    objs = [
        json.dumps(m, separators=(",", ":")).encode()
        for m in [
            {"t": 0.5, "position": [1.0, -2.5e-7, 3], "inner": {"position": [9, 9, 9]}},
            {"inner": {"position": [8]}, "label": "a [b] {c}, x:", "t": 1},
            {"position": None, "setpoints": [{"tilt_deg": 3.0}, {"tilt_deg": None}]},
            {"setpoints": [], "t": -1e300, "position": [[1, 2], [3, 4]]},
            {},
        ]
    ]
    block, starts = _block(objs)
    got = top_level_values(block, starts, ["position", "t", "setpoints", "missing"])
    assert got is not None
    for key in ("position", "t", "setpoints", "missing"):
        assert got[key] == _expected(objs, key), key  # never the nested "position"


@pytest.mark.parametrize(
    "objs",
    [
        [b'{"position":[1,2,3]}', b'{"label":"a\\"b","position":[1]}'],  # an escape
        [b'{"position":[1,2,3]}', b"[1,2,3]"],  # not an object
        [b'{"position":[1,2,3]', b'{"position":[1]}}'],  # unbalanced
        [b'{"position":[1],"position":[2]}'],  # a key twice: the whole decode says which
        [b'{"position": [1, 2] , "t": 1}'],  # whitespace before a comma
        [b'{"position":[1,2,3]}', b'{"position":"unterminated}'],  # unpaired quote
    ],
)
def test_blocks_it_cannot_read_simply_are_left_to_a_whole_decode(objs):
    block, starts = _block(objs)
    assert top_level_values(block, starts, ["position"]) is None


def test_an_invalid_value_is_left_to_a_whole_decode():
    block, starts = _block([b'{"position":[1,2,}'])
    assert top_level_values(block, starts, ["position"]) is None

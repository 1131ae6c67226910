"""The one TOML-table reader: every error names its file, dotted key and problem."""

from __future__ import annotations

import math

import pytest

from twinlift.errors import ConfigError, TwinLiftError
from twinlift.tables import REQUIRED, Table, dump_toml, parse_toml, read_toml


class MyError(ConfigError):
    """A package's own config error."""


def table(data, key="t"):
    return Table(data, key, "my.toml", error=MyError)


def raises(match):
    return pytest.raises(MyError, match=match)


def test_numbers_ranges_and_hints():
    t = table({"m": 1675, "x": "3", "n": math.nan, "p": -1.0, "ok": 2})
    with raises(r"^my\.toml: t\.m: 1675 is outside the allowed range \[0\.05, 50\] kg \(not g\)$"):
        t.number("m", lo=0.05, hi=50, hint=" kg (not g)")
    with raises(r"t\.x: must be a number, got '3'"):
        t.number("x")
    with raises(r"t\.n: must be finite"):
        t.number("n")
    with raises(r"t\.p: must be positive, got -1"):
        t.positive("p")
    assert t.positive("ok", hi=3) == 2.0 and isinstance(t.positive("ok"), float)
    with raises(r"t\.ok: 2 is outside the allowed range \(0, 1\] s$"):
        t.positive("ok", hi=1, hint=" s")
    assert sorted(t) == ["m", "n", "ok", "p", "x"] and dict(t.items())["ok"] == 2
    assert t.number("absent", 4.5) == 4.5 and t.number("absent2", None) is None
    with raises(r"t\.gone: missing$"):
        t.number("gone")


def test_types_of_other_values():
    t = table({"b": 1, "s": 3, "i": 2.5, "c": "hovr", "h": "10.0.0", "v": [1, "a", 3]})
    with raises(r"t\.b: must be true or false, got 1"):
        t.boolean("b")
    with raises(r"t\.s: must be a string, got 3"):
        t.string("s")
    with raises(r"t\.i: must be an integer, got 2\.5"):
        t.integer("i")
    with raises(
        r"t\.c: must be one of continue, hover, abort, got 'hovr' \(did you mean 'hover'\?\)"
    ):
        t.choice("c", "continue", ("continue", "hover", "abort"))
    with raises(r"t\.h: must be an IPv4 address"):
        t.host("h")
    with raises(r"t\.v\[1\]: must be a finite number, got 'a'"):
        t.vector("v", 3)
    with raises(r"t\.v: must be a list of 2 numbers"):
        t.vector("v", 2)


def test_unknown_keys_suggest_the_nearest_known_one():
    t = table({"takeof": "offboard", "land": True})
    t.boolean("land")
    t.string("takeoff", "autopilot")
    with raises(r"t\.takeof: unknown key \(did you mean 'takeoff'\?\)"):
        t.done()
    far = table({"zzz": 1})
    far.number("alpha", 1.0)
    with raises(r"t\.zzz: unknown key \(known: alpha\)"):
        far.done()


def test_nested_tables_and_arrays_of_tables_carry_the_dotted_path():
    top = Table({"a": {"b": {"c": "x"}}, "w": [{"p": 1}, {"p": "no"}]}, error=MyError)
    with raises(r"^a\.b\.c: must be a number"):
        top.table("a").table("b").number("c")
    with raises(r"^w\[1\]\.p: must be a number"):
        [w.number("p") for w in top.tables("w")]
    with raises(r"^missing_table: missing table"):
        top.table("missing_table", REQUIRED)
    with raises(r"^a: must be a table, got list"):
        Table({"a": [1]}, error=MyError).table("a")


def test_every_config_error_is_a_twinlift_error_and_a_value_error():
    with raises("x") as info:
        table({"x": "?"}).number("x")
    assert isinstance(info.value, TwinLiftError) and isinstance(info.value, ValueError)
    assert (info.value.key, info.value.source) == ("t.x", "my.toml")


def test_files_that_cannot_be_read_or_are_not_toml_or_not_utf8(tmp_path):
    with raises(r"--config: cannot read .*nope\.toml"):
        read_toml(tmp_path / "nope.toml", error=MyError, key="--config")
    bad = tmp_path / "bad.toml"
    bad.write_text("[a\nb = ")
    with raises(r"bad\.toml: not valid TOML"):
        read_toml(bad, error=MyError)
    latin = tmp_path / "latin.toml"
    latin.write_bytes(b'# ok\nname = "caf\xe9"\n')
    with raises(r"latin\.toml: not UTF-8 text \(byte 16, line 2\)"):
        read_toml(latin, error=MyError)


def test_dump_toml_round_trips_tables_and_lists_of_tables():
    data = {
        "mission": {"name": "m", "duration_s": 2.5},
        "target": {"xi1": [1.0, 2.0, 3.0], "waypoints": [{"xi1": [0.0, 0.0, 1.0]}]},
        "world": {"cargo": {"mass": 1.0}, "vehicles": [{}, {"mass": 2}]},
    }
    assert parse_toml(dump_toml(data)) == data
    with pytest.raises(ConfigError, match=r"world\.x: cannot write nan"):
        dump_toml({"world": {"x": math.nan}})

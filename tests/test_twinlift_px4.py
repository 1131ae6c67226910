"""PX4's mode encoding in ``twinlift.px4``: the one definition the stack shares."""

from __future__ import annotations

import pytest

from twinlift.px4 import (
    BASE_MODE_CUSTOM_ARMED,
    AutoSubMode,
    FlightMode,
    MainMode,
    OffboardLossAction,
    decode_custom_mode,
    describe_custom_mode,
    encode_custom_mode,
    is_offboard,
)


def test_the_numbers_are_px4s() -> None:
    # px4_custom_mode.h: main << 16 | sub << 24
    assert [(m.name, int(m)) for m in MainMode] == [
        ("MANUAL", 1),
        ("ALTCTL", 2),
        ("POSCTL", 3),
        ("AUTO", 4),
        ("ACRO", 5),
        ("OFFBOARD", 6),
        ("STABILIZED", 7),
        ("RATTITUDE", 8),
    ]
    assert [(s.name, int(s)) for s in AutoSubMode] == [
        ("READY", 1),
        ("TAKEOFF", 2),
        ("LOITER", 3),
        ("MISSION", 4),
        ("RTL", 5),
        ("LAND", 6),
        ("RTGS", 7),
        ("FOLLOW_TARGET", 8),
    ]
    assert FlightMode.OFFBOARD.custom_mode == 6 << 16 == 0x0006_0000
    assert FlightMode.HOLD.custom_mode == 4 << 16 | 3 << 24 == 0x0304_0000
    assert FlightMode.LAND.custom_mode == 0x0604_0000
    assert BASE_MODE_CUSTOM_ARMED == 1 | 128  # CUSTOM_MODE_ENABLED | SAFETY_ARMED
    assert int(OffboardLossAction.HOLD) == 5 and int(OffboardLossAction.LAND) == 4


@pytest.mark.parametrize("mode", [m for m in FlightMode if m is not FlightMode.UNKNOWN])
def test_every_mode_round_trips(mode: FlightMode) -> None:
    custom = mode.custom_mode
    assert decode_custom_mode(custom) == (mode.main, mode.sub)
    assert encode_custom_mode(*decode_custom_mode(custom)) == custom
    assert FlightMode.from_custom_mode(custom) is mode
    assert FlightMode.from_main_sub(mode.main, mode.sub) is mode
    assert FlightMode.from_name(mode.name) is mode
    assert FlightMode.from_name(mode.name.lower()) is mode
    assert is_offboard(custom) == (mode is FlightMode.OFFBOARD)


def test_every_main_and_sub_pair_round_trips_through_the_encoding() -> None:
    for main in range(256):
        for sub in (0, 1, 3, 6, 255):
            assert decode_custom_mode(encode_custom_mode(main, sub)) == (main, sub)


def test_auto_with_sub_mode_zero_is_hold() -> None:
    # MAVSDK's hold() and offboard.stop() send AUTO with sub-mode 0 or LOITER.
    assert FlightMode.from_main_sub(MainMode.AUTO, 0) is FlightMode.HOLD
    assert FlightMode.from_custom_mode(encode_custom_mode(MainMode.AUTO)) is FlightMode.HOLD
    assert describe_custom_mode(FlightMode.HOLD.custom_mode) == "AUTO.LOITER"


def test_the_sub_mode_counts_only_in_auto() -> None:
    assert FlightMode.from_main_sub(MainMode.OFFBOARD, 3) is FlightMode.OFFBOARD
    assert FlightMode.from_main_sub(MainMode.POSCTL, 6) is FlightMode.POSCTL


@pytest.mark.parametrize(
    ("main", "sub"),
    [(0, 0), (9, 0), (255, 0), (MainMode.AUTO, 7), (MainMode.AUTO, 200)],
)
def test_unknown_modes_are_unknown(main: int, sub: int) -> None:
    assert FlightMode.from_main_sub(main, sub) is FlightMode.UNKNOWN
    assert FlightMode.from_custom_mode(encode_custom_mode(main, sub)) is FlightMode.UNKNOWN


def test_unknown_names_are_unknown() -> None:
    assert FlightMode.from_name("LOITER") is FlightMode.UNKNOWN  # PX4's name; MAVSDK says HOLD
    assert FlightMode.from_name("") is FlightMode.UNKNOWN


def test_readable_names() -> None:
    assert describe_custom_mode(FlightMode.OFFBOARD.custom_mode) == "OFFBOARD"
    assert describe_custom_mode(FlightMode.LAND.custom_mode) == "AUTO.LAND"
    assert describe_custom_mode(encode_custom_mode(MainMode.AUTO, 9)) == "AUTO.SUB9"
    assert describe_custom_mode(encode_custom_mode(9)) == "MAIN9"


@pytest.mark.parametrize(("main", "sub"), [(-1, 0), (256, 0), (4, -1), (4, 256)])
def test_out_of_range_modes_are_refused(main: int, sub: int) -> None:
    with pytest.raises(ValueError, match="out of range"):
        encode_custom_mode(main, sub)


def test_the_names_are_mavsdks() -> None:
    telemetry = pytest.importorskip("mavsdk.plugins.telemetry.telemetry")
    mavsdk_names = {m.name for m in telemetry.FlightMode}
    assert {m.name for m in FlightMode} <= mavsdk_names

"""The versioned wire format: round trips, schema agreement, errors naming fields."""

from __future__ import annotations

import json
import math
import random

import jsonschema
import pytest

from swing_sensor import payload as pl
from swing_sensor import witmotion as wm


def sample(**kw):
    base = {"t": 1765621800.123456, "seq": 42, "swing_angle": 0.0123, "swing_rate": -0.0456}
    base.update(kw)
    return pl.SwingSample(quality=base.pop("quality", "ok"), **base)


def test_topics_and_prefix():
    assert pl.SAMPLE_TOPIC == "twinlift/swing/sample"
    assert pl.STATUS_TOPIC == "twinlift/swing/status"
    assert pl.topics("lab/cargo") == ("lab/cargo/sample", "lab/cargo/status")
    for bad in ("", "a/#", "a/+/b", "/abs", "trailing/"):
        with pytest.raises(pl.PayloadError, match="prefix"):
            pl.topics(bad)


@pytest.mark.parametrize("quality", pl.QUALITIES)
def test_sample_round_trip_is_exact(quality):
    # At the edge of the physical range: -90 degrees is still a swing angle.
    s = sample(quality=quality, swing_angle=-pl.MAX_SWING_ANGLE, swing_rate=1e-9, seq=0)
    data = pl.encode_sample(s)
    back = pl.decode_sample(data)
    assert back == s
    # The encoder's compact JSON is what the schema describes.
    jsonschema.validate(json.loads(data), pl.SAMPLE_SCHEMA)


@pytest.mark.parametrize(
    ("mutate", "field"),
    [
        (lambda d: d.pop("seq"), "'seq'"),
        (lambda d: d.update(seq=-1), "'seq'"),
        (lambda d: d.update(seq=1.5), "'seq'"),
        (lambda d: d.update(seq=True), "'seq'"),
        (lambda d: d.update(swing_angle="0.1"), "'swing_angle'"),
        (lambda d: d.update(swing_rate=None), "'swing_rate'"),
        (lambda d: d.update(t=[1]), "'t'"),
        (lambda d: d.update(quality="great"), "'quality'"),
        (lambda d: d.update(v=2), "'v'"),
        (lambda d: d.pop("v"), "'v'"),
        (lambda d: d.update(extra=1), "'extra'"),
    ],
)
def test_bad_samples_are_rejected_by_decoder_and_schema(mutate, field):
    d = json.loads(pl.encode_sample(sample()))
    mutate(d)
    with pytest.raises(pl.PayloadError, match=field):
        pl.decode_sample(json.dumps(d).encode())
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(d, pl.SAMPLE_SCHEMA)


@pytest.mark.parametrize(
    ("data", "message"),
    [
        (b"\xff\xfe", "not JSON"),
        (b"{", "not JSON"),
        (b"[1, 2]", "JSON object"),
        (b'{"v":1,"t":NaN,"seq":1,"swing_angle":0,"swing_rate":0,"quality":"ok"}', "finite"),
        (b'{"v":1,"t":1,"seq":1,"swing_angle":Infinity,"swing_rate":0,"quality":"ok"}', "finite"),
    ],
)
def test_malformed_payloads_get_clear_errors(data, message):
    with pytest.raises(pl.PayloadError, match=message):
        pl.decode_sample(data)


def test_sample_constructor_refuses_non_finite_values():
    with pytest.raises(pl.PayloadError, match="'swing_angle' must be finite"):
        sample(swing_angle=math.nan)


def test_status_round_trip_and_last_will():
    status = pl.SwingStatus(
        state="online",
        t=1.5,
        serial_connected=True,
        port="/dev/ttyUSB0",
        rate_hz=99.8,
        calibrated=True,
        offset_rad=0.01,
        calibration_date="2026-12-13T10:00:00Z",
        counters={"frames": 300, "checksum_failures": 2},
    )
    data = pl.encode_status(status)
    assert pl.decode_status(data) == status
    jsonschema.validate(json.loads(data), pl.STATUS_SCHEMA)
    will = pl.encode_status(pl.offline_status())
    assert json.loads(will) == {"v": 1, "state": "offline"}
    assert pl.decode_status(will).state == "offline"
    jsonschema.validate(json.loads(will), pl.STATUS_SCHEMA)


@pytest.mark.parametrize(
    ("d", "field"),
    [
        ({"v": 1, "state": "asleep"}, "'state'"),
        ({"v": 1, "state": "online", "calibrated": "yes"}, "'calibrated'"),
        ({"v": 1, "state": "online", "counters": {"frames": -1}}, "counters.frames"),
        ({"v": 1, "state": "online", "colour": "red"}, "'colour'"),
        ({"state": "online"}, "'v'"),
    ],
)
def test_bad_status_names_the_field(d, field):
    with pytest.raises(pl.PayloadError, match=field):
        pl.decode_status(json.dumps(d))


# -- hostile payloads: only PayloadError, naming the rule ------------------------------------

GOOD = pl.encode_sample(sample())


def nested(depth: int, inner: bytes = b"1") -> bytes:
    return b"[" * depth + inner + b"]" * depth


@pytest.mark.parametrize(
    ("data", "reason", "message"),
    [
        (b" " * pl.MAX_SAMPLE_BYTES + GOOD, "oversized", "larger than the 512 accepted"),
        (GOOD.replace(b'"seq":42', b'"seq":' + nested(200)), "too_deep", "nested deeper"),
        (nested(250), "too_deep", "nested deeper"),
        (GOOD.replace(b"42", b"9" * 400), "huge_number", "integer literal of 400 digits"),
        (GOOD.replace(b"42", b"-" + b"9" * 20), "huge_number", "integer literal of 20 digits"),
        (GOOD.replace(b"0.0123", b"0." + b"0" * 40 + b"1"), "huge_number", "number literal"),
        (GOOD.replace(b"0.0123", b"1" * 400 + b".0"), "huge_number", "number literal"),
        (GOOD[:-1] + b',"seq":43}', "invalid", "duplicate field 'seq'"),
        (GOOD.replace(b'"ok"', b'"o\xff"'), "not_json", "not UTF-8 at byte"),
        (b"", "not_json", "not JSON"),
        (GOOD.replace(b'"v":1', b'"v":2'), "version", "understands version 1"),
        (GOOD.replace(b"0.0123", b"1.5708"), "out_of_range", "'swing_angle' is 1.5708 rad"),
        (GOOD.replace(b"0.0123", b"-3.14159"), "out_of_range", "'swing_angle' is -3.14159"),
        (GOOD.replace(b"-0.0456", b"35.0"), "out_of_range", "'swing_rate' is 35.0 rad/s"),
        (GOOD.replace(b"1765621800.123456", b"-1.0"), "out_of_range", "'t' is -1.0"),
        (GOOD.replace(b"1765621800.123456", b"1765621800123"), "out_of_range", "milliseconds"),
    ],
)
def test_hostile_samples_are_refused_with_the_rule_named(data, reason, message):
    with pytest.raises(pl.PayloadError, match=message) as info:
        pl.decode_sample(data)
    assert info.value.reason == reason
    assert str(info.value).startswith("swing sample: ")


def test_the_integers_that_used_to_kill_a_reader_are_payload_errors():
    # Before: ValueError (beyond 4300 digits) and OverflowError (float() of ~400 digits)
    # escaped decode_sample and ended the ground station's reader.
    five_thousand = b'{"v":1,"t":' + b"1" * 5000 + b',"seq":1}'
    assert len(five_thousand) > pl.MAX_SAMPLE_BYTES  # refused before parsing
    for data in (five_thousand, GOOD.replace(b"1765621800.123456", b"9" * 400)):
        with pytest.raises(pl.PayloadError):
            pl.decode_sample(data)


def test_non_bytes_payloads_are_payload_errors():
    for payload in (5, 1.5, None, ["x"], "\ud800"):
        with pytest.raises(pl.PayloadError) as info:
            pl.decode_sample(payload)  # type: ignore[arg-type]
        assert info.value.reason == "not_json"
    assert pl.decode_sample(memoryview(GOOD)) == pl.decode_sample(GOOD.decode())


def test_brackets_inside_strings_do_not_count_as_nesting():
    status = {"v": 1, "state": "online", "port": "/dev/[[[[{{{{" * 5}
    assert pl.decode_status(json.dumps(status)).port == status["port"]


@pytest.mark.parametrize(
    ("bad", "field"),
    [
        ({"swing_angle": pl.MAX_SWING_ANGLE + 1e-9}, "swing_angle"),
        ({"swing_angle": -math.pi}, "swing_angle"),
        ({"swing_rate": -pl.MAX_SWING_RATE * 1.001}, "swing_rate"),
        ({"t": -0.5}, "t"),
        ({"t": pl.MAX_SENSOR_TIME}, "t"),
    ],
)
def test_out_of_range_samples_are_refused_by_decoder_and_schema(bad, field):
    d = json.loads(GOOD)
    d.update(bad)
    with pytest.raises(pl.PayloadError, match=f"'{field}'") as info:
        pl.decode_sample(json.dumps(d))
    assert info.value.reason == "out_of_range"
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(d, pl.SAMPLE_SCHEMA)


def test_the_ranges_are_the_sensors_own():
    assert pl.MAX_SWING_RATE == wm.RATE_FULL_SCALE  # the IMU cannot report faster
    # Full scale both ways, as the encoder saturates, decodes.
    for rate in (wm.RATE_FULL_SCALE, -wm.RATE_FULL_SCALE):
        assert pl.decode_sample(pl.encode_sample(sample(swing_rate=rate))).swing_rate == rate


def test_the_size_limits_leave_room_for_the_longest_real_messages():
    longest = sample(
        t=pl.MAX_SENSOR_TIME - 1e-6,
        seq=2**63 - 1,
        swing_angle=-1.2345678901234567e-05,
        swing_rate=-1.2345678901234567e-05,
        quality="uncalibrated",
    )
    data = pl.encode_sample(longest)
    assert len(data) < pl.MAX_SAMPLE_BYTES / 2
    assert pl.decode_sample(data) == longest
    counters = {f"counter_name_{i:02d}": 2**63 - 1 for i in range(20)}
    status = pl.SwingStatus(
        state="online",
        t=1765621800.123456,
        serial_connected=True,
        port="/dev/serial/by-id/usb-1a86_USB_Serial-if00-port0",
        rate_hz=99.99,
        calibrated=True,
        offset_rad=-0.012345678901234567,
        calibration_date="2026-12-13T10:00:00Z",
        counters=counters,
    )
    assert len(pl.encode_status(status)) < pl.MAX_STATUS_BYTES / 2
    assert pl.decode_status(pl.encode_status(status)) == status


@pytest.mark.parametrize(
    ("d", "reason", "message"),
    [
        ({"v": 1, "state": "online", "port": "x" * 300}, "out_of_range", "'port' is 300"),
        (
            {"v": 1, "state": "online", "counters": {f"c{i}": 1 for i in range(65)}},
            "out_of_range",
            "65 entries",
        ),
        ({"v": 1, "state": "online", "counters": {"a": [1]}}, "invalid", "counters.a"),
    ],
)
def test_bad_status_values_name_the_rule(d, reason, message):
    with pytest.raises(pl.PayloadError, match=message) as info:
        pl.decode_status(json.dumps(d))
    assert info.value.reason == reason


def test_deep_or_huge_status_is_refused_before_parsing():
    deep = b'{"v":1,"state":"online","counters":' + b'{"a":' * 600 + b"1" + b"}" * 601
    assert len(deep) <= pl.MAX_STATUS_BYTES
    for data, reason in ((deep, "too_deep"), (b" " * 5000, "oversized")):
        with pytest.raises(pl.PayloadError) as info:
            pl.decode_status(data)
        assert info.value.reason == reason


def _random_json(rng: random.Random, depth: int = 0) -> object:
    roll = rng.random()
    if depth > 4 or roll < 0.3:
        return rng.choice(
            [0, -1, 2**70, 1e308, -0.0, "ok", "", "\u00e9", True, None, math.pi, 10**30]
        )
    if roll < 0.6:
        return [_random_json(rng, depth + 1) for _ in range(rng.randrange(4))]
    keys = ["v", "t", "seq", "swing_angle", "swing_rate", "quality", "x"]
    return {rng.choice(keys): _random_json(rng, depth + 1) for _ in range(rng.randrange(7))}


def test_fuzzed_payloads_raise_nothing_but_payload_errors():
    rng = random.Random(12)
    valid = [pl.encode_sample(sample(seq=k, swing_angle=rng.uniform(-1, 1))) for k in range(20)]
    valid.append(pl.encode_status(pl.SwingStatus(state="online", counters={"frames": 3})))
    outcomes = {"ok": 0, "refused": 0}
    for _ in range(6000):
        roll = rng.random()
        if roll < 0.1:
            payload = rng.choice(valid)  # the accepting path must run too
        elif roll < 0.5:
            data = bytearray(rng.choice(valid))
            for _ in range(rng.randrange(1, 6)):
                i = rng.randrange(len(data))
                op = rng.random()
                if op < 0.4:
                    data[i] = rng.randrange(256)
                elif op < 0.7:
                    data[i:i] = rng.choice([b"[", b"{", b"9" * 30, b'"', b"\\", b",", b"e999"])
                else:
                    del data[i]
            payload = bytes(data)
        elif roll < 0.8:
            payload = json.dumps(_random_json(rng)).encode()
        else:
            payload = rng.randbytes(rng.randrange(0, 600))
        for decode in (pl.decode_sample, pl.decode_status):
            try:
                decode(payload)
                outcomes["ok"] += 1
            except pl.PayloadError as exc:
                assert exc.reason in (
                    "oversized", "not_json", "too_deep", "huge_number",
                    "version", "invalid", "out_of_range",
                )  # fmt: skip
                outcomes["refused"] += 1
    assert outcomes["ok"] > 500 and outcomes["refused"] > 5000  # both paths exercised

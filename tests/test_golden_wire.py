"""The Python side's codecs, pinned byte for byte to the golden vectors (golden_vectors.txt,
computed by the independent generator from the field values), not to their own decoders:
``_core.encode_frame`` / ``_core.FrameDecoder`` (serial) and ``_core.can_encode_message`` /
``_core.CanDecoder`` (CAN, node base 0x120). The slcan adapter's lines are pinned in
test_link_transport.py. The messages below are the field values of PROTOCOL.md section 7."""

from __future__ import annotations

import struct
from typing import Any

import pytest
from conftest import golden
from twmr import _core

BASE = 0x120  # the node base of the CAN vectors
SCHEMA_HASH = int.from_bytes(golden("schema_hash"), "big")  # the generator's FNV-1a


def f32(x: float) -> float:
    """``x`` rounded to the nearest f32, as the wire carries it."""
    return float(struct.unpack("<f", struct.pack("<f", x))[0])


# Command duty is a signed fraction of full scale, 1/32767 per count (PROTOCOL.md section 3).
DUTY = 8192 / 32767

HELLO = {"type": "hello", "protocol_version": 1, "schema_hash": SCHEMA_HASH, "nonce": 0xDEADBEEF}
HELLO_ACK = {
    "type": "hello_ack",
    "protocol_version": 1,
    "schema_hash": SCHEMA_HASH,
    "tick_rate_hz": 1000,
    "capabilities": 0x0F,
    "nonce": 0xDEADBEEF,
}
COMMAND = {"type": "command", "tick": 1234, "duty": [DUTY, -DUTY], "flags": 0x01}
SENSOR = {
    "type": "sensor",
    "tick": 100000,
    "timestamp_us": 123456789,
    "encoders": [-1500, 1520],
    "gyro": [0.015625, -0.25, 1.5],
    "accel": [0.125, -0.5, 9.8125],
    "battery_mv": 11850,
    "status": 0x0003,
    "faults": 0,
    "cmd_age": 2,
    "refused_cmds": 7,
}
FAULT = {"type": "fault", "code": 2, "tick": 100500}
PARAM_SET = {"type": "param_set", "id": 3, "value": 0x3F400000}

SERIAL: list[tuple[str, dict[str, Any], int]] = [
    ("frame.hello", HELLO, 0),
    ("frame.hello_ack", HELLO_ACK, 0),
    ("frame.command", COMMAND, 17),
    ("frame.sensor", SENSOR, 200),
    ("frame.fault", FAULT, 201),
    ("frame.heartbeat", {"type": "heartbeat", "tick": 0, "uptime_ms": 0}, 0),
    ("frame.param_set", PARAM_SET, 5),
    ("frame.param_value", {"type": "param_value", "id": 5, "status": 0, "value": 2}, 6),
    ("frame.param_get", {"type": "param_get", "id": 4}, 255),
]


def as_decoded(msg: dict[str, Any]) -> dict[str, Any]:
    """``msg`` as a decoder returns it: duty as the f32 of its count, a fault's sentence."""
    out = dict(msg)
    if msg["type"] == "command":
        out["duty"] = [f32(d) for d in msg["duty"]]
    return out


@pytest.mark.parametrize(("name", "msg", "seq"), SERIAL, ids=[s[0] for s in SERIAL])
def test_binding_serial_frames_are_the_golden_bytes(
    name: str, msg: dict[str, Any], seq: int
) -> None:
    assert _core.encode_frame(msg, seq) == golden(name)
    ((got_seq, got),) = _core.FrameDecoder().feed(golden(name))
    got.pop("description", None)  # a fault's sentence, checked in test_protocol_facts.py
    assert (got_seq, got) == (seq, as_decoded(msg))


CLASSIC = ("status", "motion", "gyro", "accel")
CAN: list[tuple[dict[str, Any], bool, list[tuple[int, str, bool]]]] = [
    (COMMAND, False, [(BASE + 0x0, "can.command", False)]),
    (SENSOR, False, [(BASE + 1 + k, f"can.sensor.{n}", False) for k, n in enumerate(CLASSIC)]),
    (SENSOR, True, [(BASE + 0x1, "can.sensor_fd", True)]),
    (FAULT, False, [(BASE + 0x8, "can.fault", False)]),
    (PARAM_SET, False, [(BASE + 0xA, "can.param_set", False)]),
    (HELLO | {"nonce": 0xBEEF}, False, [(BASE + 0xC, "can.hello", False)]),
    (
        HELLO_ACK | {"nonce": 0xBEEF},
        False,
        [(BASE + 0xD, "can.hello_ack.a", False), (BASE + 0xE, "can.hello_ack.b", False)],
    ),
]


@pytest.mark.parametrize(
    ("msg", "fd", "frames"), CAN, ids=[f[2][0][1] + (" fd" if f[1] else "") for f in CAN]
)
def test_binding_can_frames_are_the_golden_bytes(
    msg: dict[str, Any], fd: bool, frames: list[tuple[int, str, bool]]
) -> None:
    want = [(arb, golden(name), is_fd) for arb, name, is_fd in frames]
    assert [(a, bytes(d), f) for a, d, f in _core.can_encode_message(msg, BASE, fd)] == want
    dec = _core.CanDecoder(BASE)
    got = [dec.push(arb, data, is_fd) for arb, data, is_fd in want]
    assert got[:-1] == [None] * (len(want) - 1)  # a message only once its last part is in
    decoded = got[-1]
    assert decoded is not None
    decoded.pop("description", None)
    want_msg = as_decoded(msg)
    if msg["type"] == "sensor" and not fd:
        # the first classic sensor a receiver builds carries the counters modulo 2^16
        # (PROTOCOL.md 6); the golden IMU values are exact multiples of the LSBs
        want_msg |= {"timestamp_us": msg["timestamp_us"] % 65_536}
    assert decoded == want_msg
    assert dec.rejected == 0

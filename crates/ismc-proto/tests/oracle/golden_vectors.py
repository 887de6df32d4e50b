#!/usr/bin/env python3
"""Independent oracle for every golden vector of the wire protocol.

Recomputes, in plain Python from the field values and the layouts of
firmware-bridge/PROTOCOL.md, without the Rust crate and without importing twmr, all of
crates/ismc-proto/tests/golden_vectors.txt: the FNV-1a 32 of the SCHEMA string (read from
src/lib.rs), the serial frames (payload, seq, CRC-32C LE, COBS, 0x00) and the CAN frames
(CRC-8/AUTOSAR on the Command, the classic Sensor's cyclic frames with their stamps and
quantised IMU fields, the FD Sensor, the Describe's two frames, the
handshake). Each algorithm is written from its
specification and checked against its catalogue check value (or, for the quantisation, its
defining cases) before anything is printed. It prints the whole file; after a
SCHEMA or layout change, regenerate it (and PROTOCOL.md section 7) with

    cd crates/ismc-proto/tests && python3 oracle/golden_vectors.py > golden_vectors.txt

tests/test_golden_vectors.py holds the file equal to this output byte for byte.
"""

from __future__ import annotations

import math
import re
import struct
from pathlib import Path

# --------------------------------------------------------------------------- algorithms


def fnv1a32(data: bytes) -> int:
    """FNV-1a, 32 bits: offset basis 0x811C9DC5, prime 0x01000193, XOR then multiply."""
    h = 0x811C9DC5
    for b in data:
        h ^= b
        h = (h * 0x01000193) & 0xFFFFFFFF
    return h


def crc32c(data: bytes) -> int:
    """CRC-32C (CRC-32/ISCSI): poly 0x1EDC6F41 (reflected 0x82F63B78), init and xorout
    0xFFFFFFFF, reflected input and output."""
    crc = 0xFFFFFFFF
    for b in data:
        crc ^= b
        for _ in range(8):
            crc = (crc >> 1) ^ 0x82F63B78 if crc & 1 else crc >> 1
    return crc ^ 0xFFFFFFFF


def crc8_autosar(data: bytes) -> int:
    """CRC-8/AUTOSAR: poly 0x2F, init 0xFF, no reflection, xorout 0xFF."""
    crc = 0xFF
    for b in data:
        crc ^= b
        for _ in range(8):
            crc = ((crc << 1) ^ 0x2F) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


def cobs(data: bytes) -> bytes:
    """Consistent Overhead Byte Stuffing (Cheshire & Baker), sentinel 0x00, no delimiter."""
    out = bytearray()
    block = bytearray()
    for b in data:
        if b == 0:
            out += bytes([len(block) + 1]) + block
            block = bytearray()
        else:
            block.append(b)
            if len(block) == 254:
                out += bytes([255]) + block
                block = bytearray()
    out += bytes([len(block) + 1]) + block
    return bytes(out)


def self_check() -> None:
    """The catalogue check values (over ASCII "123456789") and PROTOCOL.md's COBS example."""
    check = b"123456789"
    assert crc32c(check) == 0xE3069283
    assert crc8_autosar(check) == 0xDF
    assert fnv1a32(b"") == 0x811C9DC5 and fnv1a32(b"a") == 0xE40C292C
    assert cobs(bytes.fromhex("11220033")) == bytes.fromhex("0311220233")
    lsb = GYRO_LSB
    assert [quantise(x * lsb, lsb) for x in (0.5, -0.5, 0.49, 1.5, 40000.0, -40000.0)] == [
        1,
        -1,
        0,
        2,
        32767,
        -32767,
    ]


# --------------------------------------------------------------------------- layouts


def frame(payload: bytes, seq: int) -> bytes:
    """A serial frame: COBS(payload || seq || crc32c_le) || 0x00."""
    raw = payload + bytes([seq])
    raw += struct.pack("<I", crc32c(raw))
    return cobs(raw) + b"\x00"


def f32_bits(x: float) -> int:
    return int(struct.unpack("<I", struct.pack("<f", x))[0])


def schema() -> str:
    src = (Path(__file__).resolve().parents[2] / "src" / "lib.rs").read_text()
    body = src.split("pub const SCHEMA: &str = concat!(", 1)[1].split(");", 1)[0]
    return "".join(re.findall(r'"((?:[^"\\]|\\.)*)"', body))


PROTOCOL_VERSION = 1
ARM = 0x01
CAPS = 0x0F  # ENCODERS | BATTERY_SENSE | BRAKE | FALLBACK_BALANCE
TILT_LIMIT_RAD, DUTY_MAX, FAILSAFE_MODE = 3, 4, 5  # ParamId
TILT_LIMIT = 2  # FaultCode
DESCRIBE_GET = 0x03  # type id of DescribeGet (PROTOCOL.md section 3)
DESCRIBE = 0x04  # type id of Describe
BALANCE = 2  # FailsafeMode
CAN_PARAM_SET = 1  # op of the CAN param request


def sensor_fields() -> bytes:
    """The 48 Sensor field bytes F (serial payload offsets 1..48)."""
    return struct.pack(
        "<IIii3f3fHHHBB",
        100000,
        123456789,
        -1500,
        1520,
        0.015625,
        -0.25,
        1.5,
        0.125,
        -0.5,
        9.8125,
        11850,
        0x0003,
        0x0000,
        2,
        7,
    )


GYRO_LSB = 2.0**-11  # rad/s per count of the classic-CAN gyro fields
ACCEL_LSB = 2.0**-9  # m/s^2 per count of the classic-CAN accel fields


def quantise(x: float, lsb: float) -> int:
    """round(x / lsb), halves away from zero, saturated to -32767..32767 (PROTOCOL.md 6)."""
    y = max(-32767.0, min(32767.0, x / lsb))
    return int(math.copysign(math.floor(abs(y) + 0.5), y))


def can_sensor_frames(
    tick: int,
    timestamp_us: int,
    enc: tuple[int, int],
    gyro: tuple[float, float, float],
    accel: tuple[float, float, float],
    battery_mv: int,
    status: int,
    faults: int,
    cmd_age: int,
    refused_cmds: int,
) -> list[tuple[str, bytes]]:
    """The classic cyclic frames of one tick, from PROTOCOL.md 6: status (base+1), motion
    (base+2), gyro (base+3), accel (base+4); byte 0 of each is the tick's low byte."""
    stamp = tick & 0xFF
    assert 0 <= status <= 0xFF
    return [
        ("status", struct.pack("<IHH", tick, battery_mv, faults)),
        (
            "motion",
            struct.pack(
                "<BHHHB",
                stamp,
                timestamp_us & 0xFFFF,
                enc[0] & 0xFFFF,
                enc[1] & 0xFFFF,
                status,
            ),
        ),
        (
            "gyro",
            struct.pack("<B3hB", stamp, *(quantise(g, GYRO_LSB) for g in gyro), cmd_age),
        ),
        (
            "accel",
            struct.pack("<B3hB", stamp, *(quantise(a, ACCEL_LSB) for a in accel), refused_cmds),
        ),
    ]


def vectors() -> list[tuple[str, str, bytes]]:
    """(comment, name, bytes) in file order."""
    h = fnv1a32(schema().encode())
    nonce = 0xDEADBEEF
    command = struct.pack("<HhhB", 1234, 8192, -8192, ARM)
    fields = sensor_fields()
    fault = struct.pack("<HI", TILT_LIMIT, 100500)
    tilt_bits = f32_bits(0.75)
    assert tilt_bits == 0x3F400000
    out = [
        (
            "# Hello{protocol_version=1, schema_hash=SCHEMA_HASH, host_nonce=0xDEADBEEF}, seq=0",
            "frame.hello",
            frame(struct.pack("<BHII", 0x01, PROTOCOL_VERSION, h, nonce), 0),
        ),
        (
            "# HelloAck{protocol_version=1, schema_hash=SCHEMA_HASH, tick_rate_hz=1000, "
            "capabilities=0x0000000F, nonce=0xDEADBEEF}, seq=0",
            "frame.hello_ack",
            frame(struct.pack("<BHIHII", 0x02, PROTOCOL_VERSION, h, 1000, CAPS, nonce), 0),
        ),
        (
            "# Command{tick=1234, duty_left=8192, duty_right=-8192, flags=ARM(0x01)}, seq=17",
            "frame.command",
            frame(b"\x11" + command, 17),
        ),
        (
            "# Sensor{tick=100000, timestamp_us=123456789, enc_left=-1500, enc_right=1520, "
            "gyro=[0.015625,-0.25,1.5], accel=[0.125,-0.5,9.8125], battery_mv=11850, "
            "status=0x0003, faults=0x0000, cmd_age=2, refused_cmds=7}, seq=200",
            "frame.sensor",
            frame(b"\x10" + fields, 200),
        ),
        (
            "# Fault{code=TiltLimit(2), tick=100500}, seq=201",
            "frame.fault",
            frame(b"\x30" + fault, 201),
        ),
        (
            "# Heartbeat{tick=0, uptime_ms=0}, seq=0",
            "frame.heartbeat",
            frame(struct.pack("<BII", 0x31, 0, 0), 0),
        ),
        (
            "# ParamSet{id=TiltLimitRad(3), value=0.75f32 (0x3F400000)}, seq=5",
            "frame.param_set",
            frame(struct.pack("<BBI", 0x21, TILT_LIMIT_RAD, tilt_bits), 5),
        ),
        (
            "# ParamValue{id=FailsafeMode(5), status=Ok(0), value=2 (Balance)}, seq=6",
            "frame.param_value",
            frame(struct.pack("<BBBI", 0x22, FAILSAFE_MODE, 0, BALANCE), 6),
        ),
        (
            "# ParamGet{id=DutyMax(4)}, seq=255",
            "frame.param_get",
            frame(struct.pack("<BB", 0x20, DUTY_MAX), 255),
        ),
        (
            "# DescribeGet{} (no fields), seq=3",
            "frame.describe_get",
            frame(bytes([DESCRIBE_GET]), 3),
        ),
        (
            "# Describe{counts_per_wheel_rev=[1920.0, 1920.0], gear_ratio=30.0, "
            "encoder_sign=[+1, -1], pitch_axis=1, pitch_sign=-1}, seq=4",
            "frame.describe",
            frame(struct.pack("<BfffbbBb", DESCRIBE, 1920.0, 1920.0, 30.0, 1, -1, 1, -1), 4),
        ),
        (
            "# id=0x120 classic; Command{tick=1234, duty_left=8192, duty_right=-8192, flags=ARM}",
            "can.command",
            command + bytes([crc8_autosar(command)]),
        ),
    ]
    classic = can_sensor_frames(
        100000,
        123456789,
        (-1500, 1520),
        (0.015625, -0.25, 1.5),
        (0.125, -0.5, 9.8125),
        11850,
        0x0003,
        0x0000,
        2,
        7,
    )
    for k, (name, data) in enumerate(classic):
        out.append(
            (
                f"# id=0x{0x121 + k:03X} classic; the {name} frame of the frame.sensor Sensor",
                f"can.sensor.{name}",
                data,
            )
        )
    rounded = can_sensor_frames(
        100001, 0, (0, 0), (0.1, -0.1, 20.0), (-0.001, 0.3, -70.0), 0, 0, 0, 255, 9
    )
    out += [
        (
            "# id=0x123 classic; gyro frame of tick 100001, gyro=[0.1,-0.1,20.0] rad/s (rounded "
            "to 205, -205 LSB, 20.0 saturates to 32767), cmd_age=255 (none applied)",
            "can.sensor.gyro_rounded",
            rounded[2][1],
        ),
        (
            "# id=0x124 classic; accel frame of tick 100001, accel=[-0.001,0.3,-70.0] m/s^2 "
            "(-1, 154 LSB, -70.0 saturates to -32767), refused_cmds=9",
            "can.sensor.accel_rounded",
            rounded[3][1],
        ),
    ]
    out += [
        ("# id=0x121 FD len 48; the frame.sensor Sensor", "can.sensor_fd", fields),
        ("# id=0x128 classic; Fault{code=TiltLimit(2), tick=100500}", "can.fault", fault),
        (
            "# id=0x12A classic; ParamSet{id=TiltLimitRad(3), value=0x3F400000}",
            "can.param_set",
            struct.pack("<BBI", CAN_PARAM_SET, TILT_LIMIT_RAD, tilt_bits),
        ),
        (
            "# id=0x126 classic; Describe part A {counts_per_wheel_rev=[1920.0, 2048.0]}",
            "can.describe.a",
            struct.pack("<ff", 1920.0, 2048.0),
        ),
        (
            "# id=0x127 classic; Describe part B {gear_ratio=30.0, encoder_sign=[+1, -1], "
            "pitch_axis=1, pitch_sign=-1}",
            "can.describe.b",
            struct.pack("<fbbBb", 30.0, 1, -1, 1, -1),
        ),
        (
            "# id=0x12C classic; Hello{protocol_version=1, schema_hash=SCHEMA_HASH, "
            "host_nonce=0xBEEF}",
            "can.hello",
            struct.pack("<HIH", PROTOCOL_VERSION, h, 0xBEEF),
        ),
        (
            "# id=0x12D classic; HelloAck part A {protocol_version=1, schema_hash=SCHEMA_HASH, "
            "tick_rate_hz=1000}",
            "can.hello_ack.a",
            struct.pack("<HIH", PROTOCOL_VERSION, h, 1000),
        ),
        (
            "# id=0x12E classic; HelloAck part B {capabilities=0x0000000F, nonce=0xBEEF}",
            "can.hello_ack.b",
            struct.pack("<II", CAPS, 0xBEEF),
        ),
    ]
    return out


HEADER = """\
# ismc-proto golden vectors, computed by an independent Python implementation of
# COBS, CRC-32C, CRC-8/AUTOSAR, FNV-1a and the CAN layouts (not by the Rust crate):
# tests/oracle/golden_vectors.py prints this whole file from the field values, and the
# pytest tests/test_golden_vectors.py (repository root) holds the file equal to its output.
# Format: name = hex  (a '#' line before each gives the field values)
# schema_hash is FNV-1a 32 of the SCHEMA string in src/lib.rs.
"""


def render() -> str:
    self_check()
    lines = [HEADER.rstrip("\n"), f"schema_hash = {fnv1a32(schema().encode()):08x}"]
    for comment, name, data in vectors():
        lines += [comment, f"{name} = {data.hex()}"]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    print(render(), end="")

"""twmr.protocol is the Rust protocol's view, not a copy: every fact agrees with what the
firmware does, checked against a real firmware (the virtual robot) over the serial codec."""

from __future__ import annotations

import math
import re
import struct
from typing import Any

import pytest
from twmr import _core, protocol, scenario


def f32_bits(x: float) -> int:
    return int(struct.unpack("<I", struct.pack("<f", x))[0])


def f32(raw: int) -> float:
    return float(struct.unpack("<f", struct.pack("<I", raw))[0])


def next_f32(x: float, up: bool) -> float:
    """The neighbouring f32 of the f32 nearest to ``x``."""
    raw = f32_bits(x)
    if x == 0.0:
        return f32(1) if up else -f32(1)
    step = 1 if (x > 0) == up else -1
    return f32(raw + step)


def schema_section(name: str) -> dict[str, str]:
    m = re.search(rf";{name}\{{([^}}]*)\}}", _core.SCHEMA)
    assert m, name
    return dict(kv.split("=", 1) for kv in m.group(1).split(","))


class Robot:
    """A virtual robot after the handshake, driven frame by frame as a host would."""

    def __init__(self) -> None:
        sc = scenario.robot_scenario(scenario.load("s1"))
        self.vr = _core.VirtualRobot(sc.to_json())
        self.dec = _core.FrameDecoder()
        self.seq = 0
        acks = self.send(
            {
                "type": "hello",
                "protocol_version": protocol.PROTOCOL_VERSION,
                "schema_hash": protocol.SCHEMA_HASH,
                "nonce": 7,
            }
        )
        assert [m["nonce"] for m in acks if m["type"] == "hello_ack"] == [7]
        self.last_frames: list[bytes] = []

    def send(self, msg: dict[str, Any]) -> list[dict[str, Any]]:
        frame = _core.encode_frame(msg, self.seq)
        self.seq = (self.seq + 1) % 256
        out = self.vr.tick(frame)
        self.last_frames = [f + b"\x00" for f in out.split(b"\x00")[:-1]]
        return [m for _, m in self.dec.feed(out)]

    def param(self, msg: dict[str, Any]) -> dict[str, Any]:
        (pv,) = [m for m in self.send(msg) if m["type"] == "param_value"]
        assert pv["id"] == msg["id"]
        return pv


@pytest.fixture(scope="module")
def robot() -> Robot:
    return Robot()


# ------------------------------------------------------------------ the view is _core's


def test_the_python_view_is_the_rust_one() -> None:
    assert protocol.STATUS == _core.STATUS_BITS
    assert protocol.FLAGS == _core.CMD_FLAG_BITS
    assert protocol.CAPS == _core.CAPABILITY_BITS
    assert protocol.FAILSAFE_MODES == _core.FAILSAFE_MODES
    assert protocol.PARAM_STATUS == _core.PARAM_STATUS
    assert protocol.FRAME_LEN == _core.FRAME_LEN
    assert set(protocol.PARAMS) == set(_core.PARAMS)
    for name, p in protocol.PARAMS.items():
        raw = _core.PARAMS[name]
        assert (p.id, p.kind, p.min, p.max, p.min_exclusive, p.unit, p.description) == (
            raw["id"],
            raw["kind"],
            raw["min"],
            raw["max"],
            raw["min_exclusive"],
            raw["unit"],
            raw["description"],
        )
        assert protocol.PARAM_NAMES[p.id] == name
    assert protocol.PARAM_STATUS[0] == "ok"
    assert protocol.PARAM_STATUS[3] == "busy (not while armed)"
    assert (protocol.ARMED, protocol.FLAG_ARM, protocol.FLAG_CALIBRATE) == (
        _core.STATUS_BITS["ARMED"],
        _core.CMD_FLAG_BITS["ARM"],
        _core.CMD_FLAG_BITS["CALIBRATE"],
    )


def test_names_and_bits_are_the_schema_strings() -> None:
    for section, table in [
        ("status", protocol.STATUS),
        ("cmd_flags", protocol.FLAGS),
        ("caps", protocol.CAPS),
    ]:
        assert {k: 1 << int(v) for k, v in schema_section(section).items()} == table
    faults = schema_section("FaultCode")
    assert {int(v): k for k, v in faults.items()} == {c: n for c, (n, _) in protocol.FAULTS.items()}
    assert all(protocol.FAULT_BITS[c] == 1 << (c - 1) for c in protocol.FAULTS)
    modes = schema_section("FailsafeMode")
    assert {k.lower(): int(v) for k, v in modes.items()} == protocol.FAILSAFE_MODES
    params = schema_section("ParamId")
    snake = {re.sub(r"(?<!^)([A-Z])", r"_\1", k).lower(): v for k, v in params.items()}
    assert {n: f"{p.id}:{p.kind}" for n, p in protocol.PARAMS.items()} == snake


def test_frame_lengths_are_what_the_codec_and_the_firmware_send(robot: Robot) -> None:
    msgs: dict[str, dict[str, Any]] = {
        "hello": {"type": "hello", "protocol_version": 1, "schema_hash": 2, "nonce": 3},
        "hello_ack": {
            "type": "hello_ack",
            "protocol_version": 1,
            "schema_hash": 2,
            "tick_rate_hz": 1000,
            "capabilities": 0,
            "nonce": 4,
        },
        "sensor": {
            "type": "sensor",
            "tick": 1,
            "timestamp_us": 2,
            "encoders": [3, 4],
            "gyro": [0.0, 0.1, 0.2],
            "accel": [0.0, 0.0, 9.81],
            "battery_mv": 12000,
            "status": 2,
            "faults": 0,
            "cmd_age": 5,
            "refused_cmds": 0,
        },
        "command": {"type": "command", "tick": 1, "duty": [0.1, -0.1], "flags": 0},
        "param_get": {"type": "param_get", "id": 1},
        "param_set": {"type": "param_set", "id": 1, "value": 1000},
        "param_value": {"type": "param_value", "id": 1, "status": 0, "value": 1000},
        "fault": {"type": "fault", "code": 1, "tick": 9},
        "heartbeat": {"type": "heartbeat", "tick": 1, "uptime_ms": 2},
        "describe_get": {"type": "describe_get"},
        "describe": {
            "type": "describe",
            "counts_per_wheel_rev": [1920.0, 1920.0],
            "gear_ratio": 30.0,
            "encoder_sign": [1, -1],
            "pitch_axis": 1,
            "pitch_sign": 1,
        },
    }
    assert set(msgs) == set(protocol.MESSAGE_TYPES) == set(protocol.FRAME_LEN)
    for name, msg in msgs.items():
        assert len(_core.encode_frame(msg, 0xAB)) == protocol.FRAME_LEN[name], name
    assert protocol.SENSOR_FRAME_LEN == protocol.FRAME_LEN["sensor"] == protocol.MAX_FRAME_LEN
    assert protocol.COMMAND_FRAME_LEN == protocol.FRAME_LEN["command"]
    # The firmware's own sensor frame.
    robot.send({"type": "command", "tick": 0, "duty": [0.0, 0.0], "flags": 0})
    assert protocol.SENSOR_FRAME_LEN in [len(f) for f in robot.last_frames]
    with pytest.raises(
        ValueError, match='unknown message type "sensr"; allowed: hello, hello_ack, '
    ):
        _core.encode_frame({"type": "sensr"}, 0)


# ------------------------------------------------------------------ parameters


def inside_values(p: protocol.ParamInfo) -> list[float]:
    if p.kind == "u32":
        return [p.min, p.max, math.floor((p.min + p.max) / 2)]
    lo = next_f32(p.min, up=True) if p.min_exclusive else f32(f32_bits(p.min))
    return [lo, p.max, f32(f32_bits((p.min + p.max) / 2))]


def outside_values(p: protocol.ParamInfo) -> list[float]:
    if p.kind == "u32":
        return [v for v in (p.min - 1, p.max + 1) if v >= 0]
    lo = f32(f32_bits(p.min)) if p.min_exclusive else next_f32(p.min, up=False)
    return [lo, next_f32(p.max, up=True), math.inf, math.nan]


@pytest.mark.parametrize("name", list(protocol.PARAMS))
def test_every_param_round_trips_through_the_firmware(robot: Robot, name: str) -> None:
    p = protocol.PARAMS[name]
    if p.read_only:
        # the firmware answers every set with ReadOnly and its value in force, and the host
        # side refuses to encode one
        now = robot.param({"type": "param_get", "id": p.id})
        for value in inside_values(p) + outside_values(p):
            raw = int(value) if p.kind == "u32" else f32_bits(value)
            pv = robot.param({"type": "param_set", "id": p.id, "value": raw})
            assert protocol.PARAM_STATUS[pv["status"]] == "read-only", (name, value)
            assert pv["value"] == now["value"]
            with pytest.raises(ValueError, match=f"{name} is read-only"):
                protocol.encode_param_value(name, value)
        return
    if name == "tick_rate_hz":
        # the virtual robot's world steps at its scenario's period (1 kHz): its firmware has a
        # fixed tick rate and refuses any other in range (PROTOCOL.md section 4), keeping its own
        for value in inside_values(p):
            pv = robot.param({"type": "param_set", "id": p.id, "value": int(value)})
            want = ("ok", int(value)) if int(value) == 1000 else ("out of range", 1000)
            assert (protocol.PARAM_STATUS[pv["status"]], pv["value"]) == want, value
        return
    for value in inside_values(p):
        v: float | int = int(value) if p.kind == "u32" else value
        raw = protocol.encode_param_value(name, v)
        set_ = robot.param({"type": "param_set", "id": p.id, "value": raw})
        assert (set_["status"], set_["value"]) == (0, raw), (name, v)
        got = robot.param({"type": "param_get", "id": p.id})
        assert got["value"] == raw
        decoded = protocol.decode_param_value(name, got["value"])
        if name == "failsafe_mode":
            assert decoded == {i: n for n, i in protocol.FAILSAFE_MODES.items()}[int(v)]
            assert protocol.encode_param_value(name, str(decoded)) == raw
        else:
            assert decoded == v


@pytest.mark.parametrize("name", list(protocol.PARAMS))
def test_just_outside_each_range_is_refused_by_the_firmware_and_by_encode(
    robot: Robot, name: str
) -> None:
    p = protocol.PARAMS[name]
    if p.read_only:
        return  # every set is refused as read-only (test_every_param_round_trips_...)
    for value in outside_values(p):
        raw = int(value) if p.kind == "u32" else f32_bits(value)
        before = robot.param({"type": "param_get", "id": p.id})["value"]
        pv = robot.param({"type": "param_set", "id": p.id, "value": raw})
        assert protocol.PARAM_STATUS[pv["status"]] == "out of range", (name, value)
        assert pv["value"] == before, "the firmware keeps its value"
        assert not _core.param_accepts(p.id, raw)
        v: float | int = int(value) if p.kind == "u32" else value
        with pytest.raises(ValueError) as info:
            protocol.encode_param_value(name, v)
        msg = str(info.value)
        assert msg.startswith(f"{name} = {v!r} is out of range: allowed "), msg
        assert p.allowed() in msg


def test_param_ranges_in_words() -> None:
    assert protocol.PARAMS["watchdog_ticks"].allowed() == "1 ..= 60000 ticks"
    assert protocol.PARAMS["tick_rate_hz"].allowed() == "10 ..= 5000 Hz"
    assert protocol.PARAMS["tilt_limit_rad"].allowed() == "0.05 ..= 1.5 rad"
    assert protocol.PARAMS["duty_max"].allowed() == "> 0 and <= 1"
    assert protocol.PARAMS["failsafe_mode"].allowed() == "coast, brake, balance (or 0 ..= 2)"


def test_encode_refuses_what_is_not_a_value_of_the_param() -> None:
    with pytest.raises(ValueError, match=r"unknown parameter 'gain'; allowed: tick_rate_hz, "):
        protocol.encode_param_value("gain", 1)
    with pytest.raises(ValueError, match="whole number"):
        protocol.encode_param_value("watchdog_ticks", 2.5)
    with pytest.raises(ValueError, match=r"watchdog_ticks = -5 is out of range: allowed 1 \.\.="):
        protocol.encode_param_value("watchdog_ticks", -5)
    with pytest.raises(ValueError, match="must be a number"):
        protocol.encode_param_value("watchdog_ticks", True)
    with pytest.raises(ValueError, match="must be a number"):
        protocol.encode_param_value("duty_max", "half")
    with pytest.raises(ValueError, match=r"failsafe_mode = 'pray': allowed coast, brake, balance"):
        protocol.encode_param_value("failsafe_mode", "pray")
    with pytest.raises(ValueError, match="out of range"):
        protocol.encode_param_value("duty_max", 1e40)  # beyond f32
    assert protocol.encode_param_value("watchdog_ticks", 120.0) == 120
    assert protocol.decode_param_value("failsafe_mode", 9) == 9
    with pytest.raises(ValueError, match="unknown parameter id 9"):
        _core.param_accepts(9, 0)


# ------------------------------------------------------------------ faults and status


def test_describe_faults_and_status() -> None:
    code = {name: c for c, (name, _) in protocol.FAULTS.items()}
    bits = protocol.FAULT_BITS[code["TiltLimit"]] | protocol.FAULT_BITS[code["WatchdogExpired"]]
    assert protocol.describe_faults(bits) == [
        protocol.FAULTS[code["WatchdogExpired"]][1],
        protocol.FAULTS[code["TiltLimit"]][1],
    ]
    assert protocol.describe_faults(bits)[1].startswith("Tilt limit exceeded")
    assert protocol.describe_faults(0) == []
    assert protocol.describe_faults(1 << 15) == ["Unknown fault bit 15 (0x8000)."]
    st = protocol.ARMED | protocol.HANDSHAKE_DONE | (1 << 12)
    assert protocol.describe_status(st) == ["ARMED", "HANDSHAKE_DONE", "bit 12"]
    assert protocol.describe_status(0) == []


def test_a_watchdog_fault_from_the_firmware_reads_as_the_protocol_says() -> None:
    sc = scenario.robot_scenario(scenario.load("s1"))
    vr = _core.VirtualRobot(sc.to_json(), failsafe="coast", watchdog_ticks=5)
    dec = _core.FrameDecoder()
    hello = {"type": "hello", "protocol_version": protocol.PROTOCOL_VERSION}
    hello |= {"schema_hash": protocol.SCHEMA_HASH, "nonce": 1}
    msgs = [m for _, m in dec.feed(vr.tick(_core.encode_frame(hello, 0)))]
    status = [m["status"] for m in msgs if m["type"] == "sensor"][-1]
    assert "HANDSHAKE_DONE" in protocol.describe_status(status)
    # Disarmed commands until the calibration window is over, then arm.
    for seq in range(1, 5000):
        flags = protocol.FLAG_ARM if not status & protocol.CALIBRATING else 0
        # frame `seq` is lock-step tick `seq`: it answers the sensor of tick seq - 1
        cmd = {"type": "command", "tick": seq - 1, "duty": [0.0, 0.0], "flags": flags}
        msgs = [m for _, m in dec.feed(vr.tick(_core.encode_frame(cmd, seq % 256)))]
        status = [m["status"] for m in msgs if m["type"] == "sensor"][-1]
        if status & protocol.ARMED:
            break
    assert protocol.describe_status(status)[:2] == ["ARMED", "HANDSHAKE_DONE"]
    # Heartbeats do not feed the watchdog: the coast failsafe latches WatchdogExpired.
    events: list[dict[str, Any]] = []
    for k in range(10):
        hb = {"type": "heartbeat", "tick": k, "uptime_ms": k}
        msgs = [m for _, m in dec.feed(vr.tick(_core.encode_frame(hb, k)))]
        events += [m for m in msgs if m["type"] == "fault"]
    ((fault,),) = [events]
    name, sentence = protocol.FAULTS[fault["code"]]
    assert name == "WatchdogExpired"
    assert fault["description"] == sentence
    sensor = [m for m in msgs if m["type"] == "sensor"][-1]
    assert protocol.describe_faults(sensor["faults"]) == [sentence]
    assert "FAILSAFE_ACTIVE" in protocol.describe_status(sensor["status"])
    assert "ARMED" not in protocol.describe_status(sensor["status"])


# ------------------------------------------------------------------ errors say what is allowed


def test_a_refused_firmware_config_names_the_param_and_its_range() -> None:
    sc = scenario.robot_scenario(scenario.load("s1"))
    with pytest.raises(_core.ConfigError) as info:
        _core.VirtualRobot(sc.to_json(), watchdog_ticks=0)
    key, message = info.value.args
    assert key == "firmware"
    assert message == (
        "configuration refused: initial watchdog_ticks out of range: allowed "
        + protocol.PARAMS["watchdog_ticks"].allowed()
    )
    with pytest.raises(ValueError, match=r'failsafe "pray": allowed are "coast", "brake"'):
        _core.VirtualRobot(sc.to_json(), failsafe="pray")
    with pytest.raises(ValueError, match="CAN base id: CAN id outside this node's id map: a base"):
        _core.VirtualRobot(sc.to_json(), can_base_id=0x105)


def test_can_decoder_counts_rejections_by_reason() -> None:
    dec = _core.CanDecoder(protocol.DEFAULT_CAN_BASE)
    assert dec.push(protocol.DEFAULT_CAN_BASE + protocol.CAN_IDS_PER_NODE, b"\x00" * 8) is None
    assert dec.push(protocol.DEFAULT_CAN_BASE + 0xE, b"\x00" * 8) is None  # ack part B alone
    hb = {"type": "heartbeat", "tick": 1, "uptime_ms": 2}
    ((arb, data, fd),) = _core.can_encode_message(hb, protocol.DEFAULT_CAN_BASE)
    got = dec.push(arb, bytes(data), fd)
    assert got is not None and got["type"] == "heartbeat"
    s = dec.stats()
    assert (s["frames"], s["messages"], s["foreign_id"], s["unpaired_ack"]) == (3, 1, 1, 1)
    assert dec.rejected == 2


def _crc8_autosar(data: bytes) -> int:
    """CRC-8/AUTOSAR of the independent golden-vector generator (written from its definition)."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).parents[1] / "crates/ismc-proto/tests/oracle/golden_vectors.py"
    spec = importlib.util.spec_from_file_location("golden_vectors", path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return int(mod.crc8_autosar(data))


def test_a_forbidden_command_over_can_is_reported_as_over_serial() -> None:
    """A CAN Command whose CRC-8 holds but whose duty is the forbidden -32768 is refused by the
    firmware with one Fault(NonFiniteCommand) frame, as over serial; a bad CRC-8 is dropped
    silently (it is a corrupted frame, not a bad command)."""
    assert _crc8_autosar(b"123456789") == 0xDF  # the check value PROTOCOL.md gives
    sc = scenario.robot_scenario(scenario.load("s1"))
    base = protocol.DEFAULT_CAN_BASE
    vr = _core.VirtualRobot(sc.to_json(), lockstep=True)
    hello = {
        "type": "hello",
        "protocol_version": protocol.PROTOCOL_VERSION,
        "schema_hash": protocol.SCHEMA_HASH,
        "nonce": 0x1234,
    }
    vr.tick_can(_core.can_encode_message(hello, base))
    body = bytes([0x01, 0x00, 0x00, 0x80, 0x00, 0x00, 0x01])  # seq 1, duty -32768, 0, ARM
    fault_code = next(c for c, (n, _b, _s) in _core.FAULT_CODES.items() if n == "NonFiniteCommand")

    def faults(frames: list) -> list[int]:
        return [int.from_bytes(bytes(d)[:2], "little") for a, d, _ in frames if a == base + 0x8]

    out = vr.tick_can([(base, body + bytes([_crc8_autosar(body)]), False)])
    assert faults(out) == [fault_code]
    out = vr.tick_can([(base, body + bytes([_crc8_autosar(body) ^ 1]), False)])
    assert faults(out) == []

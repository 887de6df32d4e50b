"""Run logs (docs/LOG_FORMAT.md): reading complete and cut MCAP files, the summary, the CSV
export, the figure, the ``twmr log`` commands and the virtual robot's MCAP record.

The host logs here are written by the test itself with the ``mcap`` package's Writer, channel
by channel as LOG_FORMAT.md specifies; every expected value comes from what was written.
"""

from __future__ import annotations

import csv
import json
import os
import re
import struct
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import twmr
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer
from twmr import _core, runlog, runtime, scenario, vrobot
from twmr.cli import main
from twmr.host import run_in_process
from twmr.link.messages import InProcessLink
from vr_helpers import read_mcap

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
T0_NS = 1_760_000_000_123_456_789  # host receive time of the first sensor message [ns]
PERIOD_NS = 1_000_000

# LOG_FORMAT.md: topic -> (schema name, fields)
CHANNELS = {
    "/sensor": (
        "twmr.Sensor",
        [
            "tick",
            "timestamp_us",
            "encoders",
            "gyro",
            "accel",
            "battery_mv",
            "status",
            "faults",
            "cmd_age",
            "refused_cmds",
        ],
    ),
    "/control": (
        "twmr.Control",
        [
            "tick",
            "t_s",
            "phase",
            "estimate",
            "x_ref",
            "gamma_c_nm",
            "u0_nm",
            "u1_nm",
            "u_nm",
            "sigma",
            "duty_cmd",
            "duty",
            "flags",
            "cmd_tick",
            "host_faults",
            "saturated",
        ],
    ),
    "/timing": ("twmr.Timing", ["tick", "rx_to_tx_us", "lateness_us", "answered"]),
    "/link": (
        "twmr.LinkStats",
        [
            "frames_ok",
            "crc_errors",
            "framing_errors",
            "payload_errors",
            "overruns",
            "can_rejected",
            "sensors",
            "missed_ticks",
            "late_ticks",
            "resent_commands",
            "rx_bytes",
            "tx_bytes",
        ],
    ),
    "/messages": ("twmr.Message", ["direction", "message"]),
    "/events": ("foxglove.Log", ["timestamp", "level", "message", "name", "file", "line"]),
}
TILT_SENTENCE = "Tilt limit exceeded: the robot leaned past the configured limit and was disarmed."
WATCHDOG_SENTENCE = (
    "Link watchdog expired: no valid command arrived in time; the failsafe action ran."
)


@dataclass
class Written:
    """What :func:`write_host_log` wrote, in the order it wrote it."""

    path: Path
    rows: dict[str, list[dict[str, Any]]] = field(default_factory=dict)
    times: dict[str, list[int]] = field(default_factory=dict)
    order: list[str] = field(default_factory=list)  # topic of every message, in file order
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    # (byte offset where a chunk ends, messages written up to and including that chunk)
    chunks: list[tuple[int, int, int]] = field(default_factory=list)  # (start, end, messages)
    stop_end: int = 0  # byte offset after the twmr.stop metadata record
    fault_tick: int = 0
    n: int = 0


def _schema(name: str, fields: list[str]) -> bytes:
    return json.dumps(
        {"title": name, "type": "object", "properties": {f: {} for f in fields}}
    ).encode()


def write_host_log(
    path: Path,
    n: int = 700,
    seed: int = 7,
    chunk_size: int = 16384,
    first_stamp_us: int = 7_000_000,
) -> Written:
    """A synthetic ``twmr run`` log of ``n`` ticks, written as LOG_FORMAT.md specifies; the
    MCU stamps tick ``k`` at ``first_stamp_us + 1000 k`` [us], wrapping as its u32 does."""
    rng = np.random.default_rng(seed)
    out = Written(path=path, n=n)
    out.rows = {t: [] for t in CHANNELS}
    out.times = {t: [] for t in CHANNELS}
    fault_tick_index = n // 2
    first_tick = 4000
    out.fault_tick = first_tick + fault_tick_index
    arm_at, stop_at = 220, n - 60
    fh = path.open("wb")
    w = Writer(fh, chunk_size=chunk_size, compression=CompressionType.NONE)
    w.start(profile="", library="test_runlog")
    meta = {
        "twmr_version": "0.1.0",
        "protocol_version": "3",
        "schema_hash": "9f436c41",
        "period_s": "0.001",
        "link": "serial",
        "device": "/dev/ttyACM0",
        "argv": json.dumps(["twmr", "run", "s1", "--serial", "/dev/ttyACM0"]),
        "started_utc": "2025-10-09T08:53:20.123456Z",
        "scenario_json": json.dumps({"name": "s1", "period_s": 0.001}),
        "robot_file": "robots/default.toml",
        "gains": json.dumps([-1.0, -2.5, -30.25, -4.0]),
    }
    w.add_metadata("twmr", meta)
    out.metadata["twmr"] = meta
    ids = {}
    for topic, (name, fields) in CHANNELS.items():
        sid = w.register_schema(name, "jsonschema", _schema(name, fields))
        ids[topic] = w.register_channel(topic, "json", sid)
    counted = [0]
    last_tell = [fh.tell()]

    def put(
        topic: str, row: dict[str, Any], log_time: int, publish_time: int | None = None
    ) -> None:
        w.add_message(
            ids[topic],
            log_time,
            json.dumps(row).encode(),
            log_time if publish_time is None else publish_time,
        )
        counted[0] += 1
        out.rows[topic].append(row)
        out.times[topic].append(log_time)
        out.order.append(topic)
        if fh.tell() != last_tell[0]:  # a chunk (and its message indexes) went to the file
            out.chunks.append((-1, fh.tell(), counted[0]))
            last_tell[0] = fh.tell()

    def event(t_ns: int, level: int, text: str) -> None:
        row = {
            "timestamp": {"sec": t_ns // 1_000_000_000, "nsec": t_ns % 1_000_000_000},
            "level": level,
            "message": text,
            "name": "twmr",
            "file": "",
            "line": 0,
        }
        put("/events", row, t_ns)

    put("/messages", {"direction": "tx", "message": {"type": "hello", "nonce": 4660}}, T0_NS - 5)
    ack = {
        "type": "hello_ack",
        "protocol_version": 3,
        "schema_hash": 0x9F436C41,
        "tick_rate_hz": 1000,
        "capabilities": 0x41,
        "nonce": 4660,
    }
    put("/messages", {"direction": "rx", "message": ack}, T0_NS - 2)
    event(T0_NS - 1, 2, "connected: protocol 3, MCU tick rate 1000 Hz, capabilities 0x41")
    link = dict.fromkeys(CHANNELS["/link"][1], 0)
    pending_timing: dict[str, Any] | None = None
    pending_time = 0
    for k in range(n):
        tick = first_tick + k
        rx = T0_NS + k * PERIOD_NS + int(rng.integers(0, 50_000))
        if k == 0:
            gyro = [0.1, -0.0, 1e-300]
            accel = [5e-324, 1.7976931348623157e308, 2.0 / 3.0]
        else:
            gyro = rng.normal(0.0, 0.05, 3).tolist()
            accel = (rng.normal(0.0, 0.3, 3) + [0.0, 0.0, 9.81]).tolist()
        faults = 0b10 if k >= fault_tick_index else 0
        status = 0b10 | (0b1 if arm_at <= k < fault_tick_index else 0)
        status |= 0b100000 if faults else 0
        put(
            "/sensor",
            {
                "tick": tick,
                "timestamp_us": (first_stamp_us + k * 1000) % (1 << 32),
                "encoders": [int(rng.integers(-5000, 5000)), int(rng.integers(-5000, 5000))],
                "gyro": gyro,
                "accel": accel,
                "battery_mv": int(rng.integers(11_500, 12_400)),
                "status": status,
                "faults": faults,
                "cmd_age": 0 if k else 255,
                "refused_cmds": k // 100 & 0xFF,
            },
            rx,
            publish_time=(7_000_000 + k * 1000) * 1000,
        )
        if pending_timing is not None:  # /timing of the previous tick, written with this one
            put("/timing", pending_timing, pending_time)
        if k < 20:
            phase = "handshake"
        elif k < 200:
            phase = "calibrating"
        elif k < 210:
            phase = "ready"
        elif k < arm_at:
            phase = "arming"
        elif k < stop_at:
            phase = "armed"
        elif k < n - 20:
            phase = "stopping"
        else:
            phase = "stopped"
        u0, u1 = float(rng.normal(0, 0.2)), float(rng.normal(0, 0.05))
        put(
            "/control",
            {
                "tick": tick,
                "t_s": (k - arm_at) * 0.001 if k >= arm_at else 0.0,
                "phase": phase,
                "estimate": rng.normal(0.0, 0.05, 4).tolist(),
                "x_ref": [0.0, 0.0, 0.0, 0.0] if k % 2 else rng.normal(0, 0.1, 4).tolist(),
                "gamma_c_nm": 0.015625,
                "u0_nm": u0,
                "u1_nm": u1,
                "u_nm": u0 + u1,
                "sigma": float(rng.normal(0, 0.01)),
                "duty_cmd": rng.uniform(-1, 1, 2).tolist(),
                "duty": [0.0, 0.0] if phase != "armed" else rng.uniform(-1, 1, 2).tolist(),
                "flags": 1 if phase == "armed" else 0,
                "cmd_tick": k & 0xFFFF,
                "host_faults": 0b10 if k >= fault_tick_index else 0,
                "saturated": bool(k % 97 == 0),
            },
            rx,
        )
        pending_timing = {
            "tick": tick,
            "rx_to_tx_us": float(rng.gamma(4.0, 20.0)),
            "lateness_us": float(rng.exponential(30.0)),
            "answered": k % 37 != 5,
        }
        pending_time = rx
        if k == 10:
            put("/messages", {"direction": "tx", "message": {"type": "param_set", "id": 2}}, rx)
            pv = {"type": "param_value", "id": 2, "status": 0, "value": 100}
            put("/messages", {"direction": "rx", "message": pv}, rx)
        if k == arm_at:
            event(rx, 2, "armed")
        if k % 100 == 50:
            hb = {"type": "heartbeat", "tick": tick, "uptime_ms": 7000 + k}
            put("/messages", {"direction": "rx", "message": hb}, rx)
        if k == fault_tick_index:
            fault = {"type": "fault", "code": 2, "tick": tick, "description": TILT_SENTENCE}
            put("/messages", {"direction": "rx", "message": fault}, rx)
            event(rx, 4, f"fault at tick {tick}: {TILT_SENTENCE}")
        link["frames_ok"] += 1
        link["sensors"] += 1
        link["rx_bytes"] += 56
        link["tx_bytes"] += 15
        if k % 61 == 3:
            link["crc_errors"] += 1
        if k % 150 == 7:
            link["missed_ticks"] += 1
            link["framing_errors"] += 1
        if k % 90 == 1:
            link["late_ticks"] += 1
        if k % 250 == 249:
            put("/link", dict(link), rx)
    link["overruns"], link["payload_errors"], link["can_rejected"] = 2, 3, 4
    link["resent_commands"] = 5
    put("/link", dict(link), rx)
    event(rx + 1, 2, "stop requested: fault")
    stop = {
        "reason": "fault",
        "exit_status": "1",
        "message": "stopped on a fault: " + TILT_SENTENCE,
        "ticks": str(n),
        "armed_ticks": str(stop_at - arm_at),
        "disarm_confirmed": "true",
        "left_held": "false",
    }
    w.add_metadata("twmr.stop", stop)
    out.stop_end = fh.tell()
    last_tell[0] = fh.tell()
    out.metadata["twmr.stop"] = stop
    w.finish()
    fh.close()
    # the last chunk was written by finish(); match the chunks with the file's chunk index
    with path.open("rb") as f:
        index = sorted(
            make_reader(f).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset
        )
    counts = [c for _, _, c in out.chunks] + [len(out.order)]
    assert len(index) == len(counts) > 4
    out.chunks = [
        (c.chunk_start_offset, c.chunk_start_offset + c.chunk_length, m)
        for c, m in zip(index, counts, strict=True)
    ]
    return out


@pytest.fixture(scope="module")
def host_log(tmp_path_factory: pytest.TempPathFactory) -> Written:
    return write_host_log(tmp_path_factory.mktemp("log") / "run.mcap")


def bits(a: Any) -> np.ndarray:
    """Float64 values as their bit patterns (so -0.0 != 0.0 and every ulp counts)."""
    return np.ascontiguousarray(np.asarray(a, dtype=np.float64)).view(np.int64)


def expected_column(rows: list[dict[str, Any]], name: str) -> list[Any]:
    return [r[name] for r in rows]


def assert_column_equal(got: np.ndarray, want: list[Any], what: str) -> None:
    first = want[0]
    if isinstance(first, bool):
        assert got.dtype == bool, what
        assert got.tolist() == want, what
    elif isinstance(first, int):
        assert got.dtype.kind == "i", what
        assert got.tolist() == want, what
    elif isinstance(first, str):
        assert got.tolist() == want, what
    elif isinstance(first, float):
        assert got.dtype == np.float64, what
        np.testing.assert_array_equal(bits(got), bits(want), err_msg=what)
    elif isinstance(first, list):
        assert got.shape == (len(want), len(first)), what
        if all(isinstance(e, int) for r in want for e in r):
            assert got.dtype.kind == "i", what
            assert got.tolist() == want, what
        else:
            np.testing.assert_array_equal(bits(got), bits(want), err_msg=what)
    else:
        raise AssertionError(f"{what}: unexpected type in the test data")


# ---------------------------------------------------------------- reading a complete log


def test_complete_log_reads_every_column_bit_for_bit(host_log: Written) -> None:
    log = runlog.read_log(host_log.path)
    assert not log.recovered and log.recovery_note == ""
    assert log.kind == "host"
    assert log.metadata == host_log.metadata
    assert log.topics == {t: name for t, (name, _) in CHANNELS.items()}
    for topic, attr in [
        ("/sensor", "sensor"),
        ("/control", "control"),
        ("/timing", "timing"),
        ("/link", "link"),
    ]:
        cols = getattr(log, attr)
        rows = host_log.rows[topic]
        assert set(cols) == set(rows[0]), topic
        for name in rows[0]:
            assert_column_equal(cols[name], expected_column(rows, name), f"{topic} {name}")
        assert log.log_time_ns[topic].tolist() == host_log.times[topic]
    assert log.sensor["gyro"].shape == (host_log.n, 3)
    assert log.control["estimate"].shape == (host_log.n, 4)
    assert log.control["phase"].dtype.kind == "U"
    # the awkward floats of the first tick, bit for bit
    assert np.signbit(log.sensor["gyro"][0, 1]) and log.sensor["gyro"][0, 2] == 1e-300
    assert log.sensor["accel"][0, 0] == 5e-324
    want_pub = [(7_000_000 + k * 1000) * 1000 for k in range(host_log.n)]
    assert log.publish_time_ns["/sensor"].tolist() == want_pub
    want_msgs = [
        {"log_time_ns": t, "direction": r["direction"], "message": r["message"]}
        for r, t in zip(host_log.rows["/messages"], host_log.times["/messages"], strict=True)
    ]
    assert log.messages == want_msgs
    want_events = [
        (r["timestamp"]["sec"] * 1_000_000_000 + r["timestamp"]["nsec"], r["level"], r["message"])
        for r in host_log.rows["/events"]
    ]
    assert log.events == want_events
    assert log.raw == {}


def test_info_spans_the_mcu_clock_across_its_u32_wrap(tmp_path: Path) -> None:
    """The MCU's microsecond stamp wraps at 2^32 (71.6 min): a log that crosses the wrap 300
    ticks in still spans one millisecond a tick, not minus 71 minutes."""
    n = 700
    written = write_host_log(tmp_path / "wrap.mcap", n=n, first_stamp_us=(1 << 32) - 300_000)
    stamps = [r["timestamp_us"] for r in written.rows["/sensor"]]
    assert stamps[299] > stamps[300], "the stamps wrap"
    info = runlog.read_log(written.path).info()
    assert info["mcu_duration_s"] == pytest.approx((n - 1) * 1e-3, abs=1e-12)


def test_info_counts_ticks_faults_stop_and_loop_percentiles(host_log: Written) -> None:
    info = runlog.read_log(host_log.path).info()
    sensor, control = host_log.rows["/sensor"], host_log.rows["/control"]
    timing = host_log.rows["/timing"]
    assert info["kind"] == "host"
    assert info["ticks"] == host_log.n == len(sensor)
    assert info["first_tick"] == sensor[0]["tick"] and info["last_tick"] == sensor[-1]["tick"]
    t = host_log.times["/sensor"]
    assert info["duration_s"] == (t[-1] - t[0]) / 1e9
    # the MCU's clock: one tick a millisecond
    assert info["mcu_duration_s"] == (sensor[-1]["timestamp_us"] - sensor[0]["timestamp_us"]) / 1e6
    assert info["mcu_duration_s"] == pytest.approx((host_log.n - 1) * 1e-3, abs=1e-12)
    assert info["armed_ticks"] == sum(r["phase"] == "armed" for r in control)
    assert info["armed_ticks"] == int(host_log.metadata["twmr.stop"]["armed_ticks"])
    assert info["scenario"] == "s1" and info["link"] == "serial"
    assert info["period_s"] == 0.001
    assert info["stop"] == {
        "reason": "fault",
        "exit_status": 1,
        "message": host_log.metadata["twmr.stop"]["message"],
        "disarm_confirmed": True,
        "left_held": False,
    }
    assert len(info["faults"]) == 1
    f = info["faults"][0]
    assert (f["tick"], f["code"], f["name"]) == (host_log.fault_tick, 2, "TiltLimit")
    assert f["description"] == TILT_SENTENCE
    or_faults = 0
    for r in sensor:
        or_faults |= r["faults"]
    assert info["mcu_fault_bits"] == or_faults == 0b10
    assert info["mcu_fault_names"] == ["TiltLimit"]
    assert info["host_fault_names"] == "TILT"
    last = host_log.rows["/link"][-1]
    assert info["missed_ticks"] == last["missed_ticks"] > 0
    assert info["late_ticks"] == last["late_ticks"] > 0
    errors = ("crc_errors", "framing_errors", "payload_errors", "overruns", "can_rejected")
    assert info["decoder_errors"] == sum(last[k] for k in errors)
    assert info["link_stats"] == last
    rx = np.asarray([r["rx_to_tx_us"] for r in timing if r["answered"]])
    assert len(rx) < len(timing)  # some ticks were not answered, and are left out
    assert info["rx_to_tx_us"] == {
        "p50": np.percentile(rx, 50),
        "p99": np.percentile(rx, 99),
        "max": rx.max(),
        "n": len(rx),
    }
    lat = np.asarray([r["lateness_us"] for r in timing])
    assert info["lateness_us"]["p50"] == np.percentile(lat, 50)
    assert info["lateness_us"]["p99"] == np.percentile(lat, 99)
    assert info["lateness_us"]["max"] == lat.max()
    assert info["events"] == {"info": 3, "error": 1}
    assert info["recovered"] is False
    json.dumps(info)  # plain values only


# ---------------------------------------------------------------- cut files


def _cut(src: Path, dst: Path, at: int) -> Path:
    dst.write_bytes(src.read_bytes()[:at])
    return dst


def _assert_prefix(log: runlog.RunLog, w: Written, lo: int, hi: int) -> int:
    """The messages read are, per topic, the first ones written; their number is in [lo, hi]."""
    total = 0
    for topic, attr in [("/sensor", "sensor"), ("/control", "control"), ("/timing", "timing")]:
        cols = getattr(log, attr)
        m = len(cols["tick"]) if cols else 0
        total += m
        if m:
            rows = w.rows[topic][:m]
            for name in rows[0]:
                assert_column_equal(cols[name], expected_column(rows, name), f"{topic} {name}")
    for topic, got in [("/messages", log.messages), ("/events", log.events)]:
        total += len(got)
        assert len(got) <= len(w.rows[topic])
    if log.link:
        m = len(log.link["frames_ok"])
        total += m
        assert log.link["frames_ok"].tolist() == [r["frames_ok"] for r in w.rows["/link"][:m]]
    # the same number of messages of each topic as in the first `total` messages written
    firsts: dict[str, int] = {}
    for topic in w.order[:total]:
        firsts[topic] = firsts.get(topic, 0) + 1
    got = {
        "/sensor": len(log.sensor.get("tick", [])),
        "/control": len(log.control.get("tick", [])),
        "/timing": len(log.timing.get("tick", [])),
        "/link": len(log.link.get("frames_ok", [])),
        "/messages": len(log.messages),
        "/events": len(log.events),
    }
    assert {k: v for k, v in got.items() if v} == firsts
    assert lo <= total <= hi, (lo, total, hi)
    return total


@pytest.mark.parametrize("where", ["last+1", "last+9", "last+40", "last+mid", "last-1"])
def test_a_cut_inside_the_last_chunk_keeps_every_complete_chunk(
    host_log: Written, tmp_path: Path, where: str
) -> None:
    start, end, _ = host_log.chunks[-1]
    before = host_log.chunks[-2][2]
    offset = {
        "last+1": start + 1,
        "last+9": start + 9,
        "last+40": start + 40,
        "last+mid": (start + end) // 2,
        "last-1": end - 1,
    }[where]
    log = runlog.read_log(_cut(host_log.path, tmp_path / "cut.mcap", offset))
    assert log.recovered
    assert "no footer" in log.recovery_note
    assert f"chunk record at byte {start}" in log.recovery_note.lower()
    n = _assert_prefix(log, host_log, before, len(host_log.order))
    if where == "last+mid":
        assert n > before  # the complete records of the cut chunk are read too
    # the python Writer wrote twmr.stop before its last chunk, so it is still there
    assert offset >= host_log.stop_end
    assert log.info()["stop"]["reason"] == "fault"


@pytest.mark.parametrize("k", [1, 2, 3])
def test_a_cut_in_the_middle_reads_up_to_the_cut(host_log: Written, tmp_path: Path, k: int) -> None:
    start, end, through = host_log.chunks[k]
    previous = host_log.chunks[k - 1][2]
    # exactly at the end of chunk k: every message of chunks 0..k, no more
    log = runlog.read_log(_cut(host_log.path, tmp_path / "end.mcap", end))
    assert log.recovered and "no footer" in log.recovery_note
    assert _assert_prefix(log, host_log, through, through) == through
    info = log.info()
    assert info["stop"]["reason"] == runlog.NO_STOP_RECORD
    assert info["ticks"] == len(log.sensor["tick"])
    # inside chunk k: chunks 0..k-1 and what is complete of chunk k
    log = runlog.read_log(_cut(host_log.path, tmp_path / "mid.mcap", (start + end) // 2))
    assert log.recovered
    _assert_prefix(log, host_log, previous, through)


def test_a_cut_in_the_first_bytes_reads_nothing_and_does_not_raise(
    host_log: Written, tmp_path: Path
) -> None:
    for at in (8, 9, 12):
        log = runlog.read_log(_cut(host_log.path, tmp_path / f"c{at}.mcap", at))
        assert log.recovered and not log.sensor and log.metadata == {}
        assert log.info()["ticks"] == 0


def test_an_open_chunk_left_by_a_rust_writer_is_read_to_its_last_complete_record(
    host_log: Written, tmp_path: Path
) -> None:
    data = host_log.path.read_bytes()
    start, end, through = host_log.chunks[3]
    previous = host_log.chunks[2][2]
    op, length = struct.unpack_from("<BQ", data, start)
    assert op == 0x06 and start + 9 + length == end
    (clen,) = struct.unpack_from("<I", data, start + 9 + 28)
    assert clen == 0  # uncompressed
    records = data[start + 9 + 28 + 4 + 8 : end]
    # count the complete Message records in the first 70 % of the chunk's records
    keep = int(len(records) * 0.7)
    i = n_messages = 0
    while i + 9 <= keep:
        rop, rlen = struct.unpack_from("<BQ", records, i)
        if i + 9 + rlen > keep:
            break
        n_messages += rop == 0x05
        i += 9 + rlen
    assert 0 < n_messages < through - previous
    # the placeholder header of mcap-rs (all-ones lengths, size and CRC), then the records
    ones = (1 << 64) - 1
    header = struct.pack("<BQQQQI", 0x06, ones, 0, 0, ones, 0xFFFFFFFF)
    header += struct.pack("<I", 0) + struct.pack("<Q", ones)
    path = tmp_path / "open.mcap"
    path.write_bytes(data[:start] + header + records[:keep])
    log = runlog.read_log(path)
    assert log.recovered
    assert "still open" in log.recovery_note
    assert f"{n_messages} complete messages" in log.recovery_note
    assert _assert_prefix(log, host_log, previous + n_messages, previous + n_messages)


def test_a_chunk_that_fails_its_crc_is_skipped_and_the_rest_read(
    host_log: Written, tmp_path: Path
) -> None:
    data = bytearray(host_log.path.read_bytes())
    start, end, through = host_log.chunks[2]
    previous = host_log.chunks[1][2]
    data[(start + end) // 2] ^= 0x01
    path = tmp_path / "crc.mcap"
    path.write_bytes(bytes(data))
    log = runlog.read_log(path)
    assert log.recovered
    assert f"the Chunk record at byte {start} fails its CRC" in log.recovery_note
    assert "no footer" not in log.recovery_note
    total = (
        sum(len(getattr(log, a).get("tick", [])) for a in ("sensor", "control", "timing"))
        + len(log.link.get("frames_ok", []))
        + len(log.messages)
        + len(log.events)
    )
    assert total == len(host_log.order) - (through - previous)
    assert log.info()["stop"]["reason"] == "fault"


def test_a_file_that_is_not_mcap_is_refused_with_its_name(tmp_path: Path) -> None:
    bad = tmp_path / "notes.txt"
    bad.write_text("hello, this is not a log\n")
    with pytest.raises(runlog.RunLogError, match=r"notes\.txt: not an MCAP file.*b'hello, t'"):
        runlog.read_log(bad)
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    with pytest.raises(runlog.RunLogError, match="empty"):
        runlog.read_log(empty)
    with pytest.raises(runlog.RunLogError, match="missing.mcap: cannot read"):
        runlog.read_log(tmp_path / "missing.mcap")
    assert issubclass(runlog.RunLogError, ValueError)


def test_other_topics_and_new_fields_are_kept(tmp_path: Path) -> None:
    path = tmp_path / "extra.mcap"
    with path.open("wb") as fh:
        w = Writer(fh, compression=CompressionType.NONE)
        w.start()
        sid = w.register_schema("twmr.Control", "jsonschema", _schema("twmr.Control", ["tick"]))
        control = w.register_channel("/control", "json", sid)
        other = w.register_channel("/custom", "json", 0)
        rows = [{"tick": k, "u_nm": k / 3, "wheel_temp_c": [20.5, 21.0 + k]} for k in range(5)]
        for k, r in enumerate(rows):
            w.add_message(control, 1000 + k, json.dumps(r).encode(), 1000 + k)
            w.add_message(other, 1000 + k, json.dumps({"k": k, "s": "x" * k}).encode(), 1000 + k)
        w.finish()
    log = runlog.read_log(path)
    assert not log.recovered
    assert log.raw == {"/custom": [{"k": k, "s": "x" * k} for k in range(5)]}
    assert log.control["wheel_temp_c"].tolist() == [r["wheel_temp_c"] for r in rows]
    out = log.to_csv(tmp_path / "extra.csv")
    with out.open(newline="") as f:
        table = list(csv.DictReader(f))
    assert [float(r["u_nm"]) for r in table] == [k / 3 for k in range(5)]
    assert [float(r["wheel_temp_c_1"]) for r in table] == [21.0 + k for k in range(5)]


# ---------------------------------------------------------------- CSV


CSV_HEADER = (
    "tick log_time_ns timestamp_us enc_left_counts enc_right_counts gyro_x_radps gyro_y_radps "
    "gyro_z_radps accel_x_mps2 accel_y_mps2 accel_z_mps2 battery_mv status faults cmd_age "
    "refused_cmds t_s phase x_m xdot_mps theta_rad thetadot_radps x_ref_m xdot_ref_mps "
    "theta_ref_rad thetadot_ref_radps gamma_c_nm u0_nm u1_nm u_nm sigma duty_cmd_left "
    "duty_cmd_right duty_left duty_right flags cmd_tick host_faults saturated rx_to_tx_us "
    "lateness_us answered"
).split()


def _flat(row: dict[str, Any], names: list[str]) -> dict[str, Any]:
    """A written row with its arrays spread over the documented column names."""
    spread = {
        "encoders": ["enc_left_counts", "enc_right_counts"],
        "gyro": ["gyro_x_radps", "gyro_y_radps", "gyro_z_radps"],
        "accel": ["accel_x_mps2", "accel_y_mps2", "accel_z_mps2"],
        "estimate": ["x_m", "xdot_mps", "theta_rad", "thetadot_radps"],
        "x_ref": ["x_ref_m", "xdot_ref_mps", "theta_ref_rad", "thetadot_ref_radps"],
        "duty_cmd": ["duty_cmd_left", "duty_cmd_right"],
        "duty": ["duty_left", "duty_right"],
    }
    out: dict[str, Any] = {}
    for k, v in row.items():
        if k in spread:
            out.update(zip(spread[k], v, strict=True))
        else:
            out[k] = v
    assert set(out) <= set(names)
    return out


def test_csv_export_holds_the_written_numbers_exactly(host_log: Written, tmp_path: Path) -> None:
    out = runlog.read_log(host_log.path).to_csv(tmp_path / "run.csv")
    with out.open(newline="") as f:
        reader = csv.reader(f)
        header = next(reader)
        table = [dict(zip(header, r, strict=True)) for r in reader]
    assert header == CSV_HEADER
    assert len(table) == host_log.n
    timing = {r["tick"]: r for r in host_log.rows["/timing"]}
    for i, (s, c) in enumerate(
        zip(host_log.rows["/sensor"], host_log.rows["/control"], strict=True)
    ):
        row = table[i]
        assert int(row["log_time_ns"]) == host_log.times["/sensor"][i]
        want = _flat(s, header) | _flat(c, header)
        if s["tick"] in timing:
            want |= timing[s["tick"]]
        else:  # the last tick's timing is written with the next tick, which never came
            assert i == host_log.n - 1
            assert row["rx_to_tx_us"] == row["lateness_us"] == row["answered"] == ""
        for name, v in want.items():
            cell = row[name]
            if isinstance(v, bool):
                assert cell == ("1" if v else "0"), name
            elif isinstance(v, int):
                assert int(cell) == v, name
            elif isinstance(v, float):
                assert float(cell).hex() == v.hex(), (name, cell, v)
            else:
                assert cell == v, name
    assert not list(tmp_path.glob("*.part*"))


# ---------------------------------------------------------------- the figure


def test_plot_writes_png_svg_pdf_and_refuses_other_extensions(
    host_log: Written, tmp_path: Path
) -> None:
    log = runlog.read_log(host_log.path)
    assert runlog.plot_log(log, tmp_path / "run.png").read_bytes().startswith(PNG_MAGIC)
    assert b"<svg" in runlog.plot_log(log, tmp_path / "run.svg").read_bytes()[:1000]
    assert runlog.plot_log(log, tmp_path / "run.pdf").read_bytes().startswith(b"%PDF")
    with pytest.raises(ValueError, match=r"\.png, \.svg, \.pdf"):
        runlog.plot_log(log, tmp_path / "run.jpg")
    assert not (tmp_path / "run.jpg").exists()
    assert not list(tmp_path.glob("*.part*"))


def test_the_loop_ran_on_armed_rows_and_on_rows_that_sent_arm() -> None:
    """LOG_FORMAT.md: a takeover's first ticks are in phase ``taking_over`` with ``ARM |
    TAKEOVER`` sent (the loop runs), its warm-up sends nothing, and an armed tick whose host
    fault zeroed the flags still ran the loop."""
    from twmr import protocol

    arm, takeover = protocol.FLAG_ARM, protocol.FLAGS["TAKEOVER"]
    control = {
        "phase": np.array(["connected", "taking_over", "taking_over", "armed", "stopping"]),
        "flags": np.array([0, 0, arm | takeover, 0, 0]),
        "u_nm": np.array([0.0, 0.0, 0.5, -0.25, 0.0]),
    }
    want = [False, False, True, True, False]
    np.testing.assert_array_equal(runlog.loop_ran(control), want)
    u = runlog.where_loop_ran(control, "u_nm")
    np.testing.assert_array_equal(np.isnan(u), np.logical_not(want))
    assert u[2] == 0.5 and u[3] == -0.25
    assert not np.isnan(control["u_nm"]).any()  # a copy: the log's column is left as it was


def test_the_figure_draws_the_loop_only_where_it_ran(host_log: Written) -> None:
    """Rows of ticks the loop did not run (connecting, calibrating, arming, stopping) carry
    zeros, which drawn would read as the robot snapping to x = 0 at the stop: they are gaps."""
    log = runlog.read_log(host_log.path)
    rows = host_log.rows["/control"]
    ran = np.array([r["phase"] == "armed" or bool(r["flags"] & 1) for r in rows])
    assert ran.any() and not ran.all()
    np.testing.assert_array_equal(runlog.loop_ran(log.control), ran)
    fig = runlog._host_figure(log)
    try:
        x_line, theta_line = fig.axes[0].lines[0], fig.axes[1].lines[0]
        u_line = fig.axes[2].lines[0]
        for line, want in (
            (x_line, [r["estimate"][0] for r in rows]),
            (theta_line, [r["estimate"][2] for r in rows]),
            (u_line, [r["u_nm"] for r in rows]),
        ):
            y = np.asarray(line.get_ydata(), dtype=float)
            assert np.isnan(y[~ran]).all()
            np.testing.assert_array_equal(y[ran], np.asarray(want)[ran])
    finally:
        import matplotlib.pyplot as plt

        plt.close(fig)


# ---------------------------------------------------------------- the command


def test_log_commands_info_plot_export(
    host_log: Written, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["log", "info", str(host_log.path)]) == 0
    out = capsys.readouterr().out
    armed = sum(r["phase"] == "armed" for r in host_log.rows["/control"])
    assert f"ticks      {host_log.n} sensor messages" in out
    mcu_s = (host_log.n - 1) * 1e-3
    assert f"over {mcu_s:.3f} s of the MCU's clock (" in out
    assert f"{armed} armed" in out
    assert "stop       fault, exit status 1: stopped on a fault" in out
    assert f"tick {host_log.fault_tick}" in out and TILT_SENTENCE in out
    rx = [r["rx_to_tx_us"] for r in host_log.rows["/timing"] if r["answered"]]
    assert f"rx_to_tx p50 {np.percentile(rx, 50):.1f} us, p99 {np.percentile(rx, 99):.1f} us" in out
    assert "recovered" not in out
    assert main(["log", "info", "--json", str(host_log.path)]) == 0
    assert json.loads(capsys.readouterr().out)["ticks"] == host_log.n

    png = tmp_path / "run.png"
    assert main(["log", "plot", str(host_log.path), "-o", str(png)]) == 0
    assert png.read_bytes().startswith(PNG_MAGIC)
    out_csv = tmp_path / "run.csv"
    assert main(["log", "export", str(host_log.path), "--csv", str(out_csv)]) == 0
    assert out_csv.read_text().splitlines()[0].split(",") == CSV_HEADER
    assert len(out_csv.read_text().splitlines()) == host_log.n + 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.csv", "run.png"]


def test_log_info_says_when_a_log_was_recovered(
    host_log: Written, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    _, end, through = host_log.chunks[2]
    cut = _cut(host_log.path, tmp_path / "cut.mcap", end + 5)
    assert main(["log", "info", str(cut)]) == 0
    out = capsys.readouterr().out
    assert "recovered: the log ends at " in out
    assert "(no footer: the host did not finish writing)" in out
    assert f"stop       {runlog.NO_STOP_RECORD}" in out
    ticks = host_log.order[:through].count("/sensor")
    assert f"ticks      {ticks} sensor messages" in out


def test_log_commands_refuse_bad_outputs_and_write_nothing(
    host_log: Written, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    src = str(host_log.path)
    (tmp_path / "adir").mkdir()
    cases = [
        (["log", "plot", src, "-o", str(tmp_path / "out.jpg")], r"\.png, \.svg, \.pdf"),
        (["log", "plot", src, "-o", str(tmp_path / "out")], r"\.png, \.svg, \.pdf"),
        (["log", "plot", src, "-o", str(tmp_path / "no" / "out.png")], "does not exist"),
        (["log", "export", src, "--csv", str(tmp_path / "no" / "out.csv")], "does not exist"),
        (["log", "export", src, "--csv", str(tmp_path / "adir")], "is a directory"),
    ]
    for argv, why in cases:
        assert main(argv) == 2, argv
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("twmr: error: "), err
        assert re.search(why, err[0]), err
    assert sorted(p.name for p in tmp_path.rglob("*")) == ["adir"]
    notlog = tmp_path / "adir" / "x.txt"
    notlog.write_text("plain text")
    assert main(["log", "info", str(notlog)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("twmr: error: ") and "not an MCAP file" in err
    assert main(["log", "export", str(notlog), "--csv", str(tmp_path / "x.csv")]) == 2
    assert not (tmp_path / "x.csv").exists()


def _env() -> dict[str, str]:
    """This checkout's package first on the path of a subprocess."""
    env = dict(os.environ)
    here = str(Path(twmr.__file__).resolve().parents[1])
    env["PYTHONPATH"] = os.pathsep.join([here, *filter(None, [env.get("PYTHONPATH")])])
    return env


def test_log_info_in_a_subprocess(host_log: Written, tmp_path: Path) -> None:
    out = subprocess.run(
        [sys.executable, "-m", "twmr.cli", "log", "info", str(host_log.path)],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=120,
        stdin=subprocess.DEVNULL,
        env=_env(),
    )
    assert out.returncode == 0, out.stderr
    assert f"ticks      {host_log.n} sensor messages" in out.stdout
    bad = subprocess.run(
        [sys.executable, "-m", "twmr.cli", "log", "plot", str(host_log.path), "-o", "x.gif"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=120,
        stdin=subprocess.DEVNULL,
        env=_env(),
    )
    assert bad.returncode == 2 and bad.stderr.startswith("twmr: error: ")
    assert not list(tmp_path.iterdir())


# ---------------------------------------------------------------- the virtual robot's record


@pytest.fixture(scope="module")
def robot() -> Any:
    """A virtual robot that ran S1 with a host for 300 ticks after arming, then 120 ticks with
    no host, so its watchdog expired (failsafe coast)."""
    sc = scenario.robot_scenario(scenario.load("s1", []))
    vr = _core.VirtualRobot(sc.to_json(), failsafe="coast")
    host = runtime.Host(sc, InProcessLink(vr), nonce=0x1234)
    host.run(300)
    for _ in range(120):
        vr.tick(b"")
    return vr


META = {
    "scenario": "s1",
    "link": "serial",
    "mode": "lockstep",
    "failsafe": "coast",
    "watchdog_ticks": 50,
    "stopped_by": "max_ticks",
}


def test_vrobot_mcap_record_equals_the_robots_truth(robot: Any, tmp_path: Path) -> None:
    truth, events = robot.truth(), robot.events()
    assert truth["released_at"] is not None and truth["faults"][-1] == 1  # the test's premise
    path = vrobot.write_record(robot, tmp_path / "vr.mcap", META)
    rec = vrobot.read_record(path)
    for k, name in [
        ("tick", "tick"),
        ("time_s", "time_s"),
        ("states", "states"),
        ("duty", "duty"),
        ("status", "status"),
        ("faults", "faults"),
    ]:
        assert rec[k].dtype == truth[name].dtype and rec[k].shape == truth[name].shape, k
        if truth[name].dtype == np.float64:
            np.testing.assert_array_equal(bits(rec[k]), bits(truth[name]), err_msg=k)
        else:
            np.testing.assert_array_equal(rec[k], truth[name], err_msg=k)
    assert rec["event_tick"].tolist() == [e["tick"] for e in events]
    assert rec["event_status"].tolist() == [e["status"] for e in events]
    assert rec["event_faults"].tolist() == [e["faults"] for e in events]
    assert rec["meta"] == META | {
        "released_at": truth["released_at"],
        "fallen_at": truth["fallen_at"],
        "period_s": robot.period_s,
    }
    npz = vrobot.read_record(vrobot.write_record(robot, tmp_path / "vr.npz", META))
    assert set(npz) == set(rec)
    for k in npz:
        if k == "meta":
            assert npz[k] == rec[k]
        else:
            assert npz[k].dtype == rec[k].dtype, k
            np.testing.assert_array_equal(npz[k], rec[k], err_msg=k)
    assert not list(tmp_path.glob("*.part*"))


def test_vrobot_mcap_record_follows_log_format(robot: Any, tmp_path: Path) -> None:
    path = vrobot.write_record(robot, tmp_path / "vr.mcap", META)
    truth, events = robot.truth(), robot.events()
    # read by the mcap package's own reader, through the summary
    with path.open("rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        assert summary is not None
        channels = {c.topic: c for c in summary.channels.values()}
        assert set(channels) == {"/truth", "/events"}
        for topic, schema in [("/truth", "twmr.Truth"), ("/events", "foxglove.Log")]:
            assert channels[topic].message_encoding == "json"
            s = summary.schemas[channels[topic].schema_id]
            assert (s.name, s.encoding) == (schema, "jsonschema")
            json.loads(s.data)
        stats = summary.statistics
        assert stats is not None
        assert stats.channel_message_counts[channels["/truth"].id] == len(truth["tick"])
        assert stats.channel_message_counts[channels["/events"].id] == len(events)
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        rows = [json.loads(m.data) for _, c, m in reader.iter_messages(topics=["/truth"])]
    assert set(meta) == {"twmr.vrobot"}
    assert set(meta["twmr.vrobot"]) == {
        "scenario",
        "link",
        "mode",
        "failsafe",
        "watchdog_ticks",
        "stopped_by",
        "released_at",
        "fallen_at",
        "period_s",
    }
    assert set(rows[0]) == {"tick", "time_s", "state", "duty", "status", "faults", "yaw"}
    assert rows[-1]["state"] == truth["states"][-1].tolist()
    assert rows[-1]["yaw"] == truth["yaw"][-1].tolist()  # [psi, psidot, X, Y]
    # the events carry the firmware's fault sentence (PROTOCOL.md, FaultCode 1)
    log = runlog.read_log(path)
    assert log.kind == "vrobot"
    assert len(log.events) == len(events)
    assert WATCHDOG_SENTENCE in log.events[-1][2] and log.events[-1][1] == 4
    info = log.info()
    assert info["ticks"] == robot.ticks == len(truth["tick"])
    assert info["released_at"] == robot.released_at and info["fallen_at"] is None
    assert info["faults"] == [
        {"code": 1, "name": "WatchdogExpired", "description": WATCHDOG_SENTENCE}
    ]
    assert [(c["tick"], c["status"], c["faults"]) for c in info["status_changes"]] == [
        (e["tick"], e["status"], e["faults"]) for e in events
    ]


def test_log_commands_on_a_vrobot_record(
    robot: Any, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = vrobot.write_record(robot, tmp_path / "vr.mcap", META)
    assert main(["log", "info", str(path)]) == 0
    out = capsys.readouterr().out
    assert f"ticks      {robot.ticks} " in out
    assert f"released   at tick {robot.released_at}" in out
    assert "fallen     never" in out
    assert "WatchdogExpired (code 1): " + WATCHDOG_SENTENCE in out
    for e in robot.events():
        assert f"tick {e['tick']}: status 0x{e['status']:04x}" in out
    assert main(["log", "plot", str(path), "-o", str(tmp_path / "vr.png")]) == 0
    assert (tmp_path / "vr.png").read_bytes().startswith(PNG_MAGIC)
    assert main(["log", "export", str(path), "--csv", str(tmp_path / "vr.csv")]) == 0
    with (tmp_path / "vr.csv").open(newline="") as f:
        table = list(csv.DictReader(f))
    truth = robot.truth()
    assert [int(r["tick"]) for r in table] == truth["tick"].tolist()
    got = np.asarray(
        [[float(r[c]) for c in ("x_m", "xdot_mps", "theta_rad", "thetadot_radps")] for r in table]
    )
    np.testing.assert_array_equal(bits(got), bits(truth["states"]))


def test_virtual_robot_command_writes_an_mcap_record(tmp_path: Path) -> None:
    """``twmr virtual-robot --record FILE.mcap`` end to end (stopped before any tick)."""
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "twmr.cli",
            "virtual-robot",
            "s1",
            "--idle-timeout-s",
            "0.1",
            "--record",
            "vr.mcap",
        ],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=120,
        stdin=subprocess.DEVNULL,
        env=_env(),
    )
    assert out.returncode == 0, out.stderr
    assert "record vr.mcap" in out.stdout
    rec = vrobot.read_record(tmp_path / "vr.mcap")
    assert rec["tick"].shape == (0,) and rec["states"].shape == (0, 4)
    assert rec["meta"]["stopped_by"] == "idle" and rec["meta"]["released_at"] is None
    assert runlog.read_log(tmp_path / "vr.mcap").info()["ticks"] == 0


def test_command_age_ticks_follows_the_mcus_cmd_age_through_ticks_without_a_command() -> None:
    """PROTOCOL.md section 9: on tick n a command naming tick t has age (n - 1) - t; a tick that
    applied none (cmd_age 255) keeps the last one in force, one tick older each tick. Worked by
    hand: tick 10 applies a command of age 0 (it named 9); 11 and 12 apply none, so that one is
    1 and 2 ticks old; 13 applies one of age 1 (it named 11); 14 applies one of age 0."""
    rows = [
        {"tick": 9, "cmd_age": 255},  # before any command: nothing in force, not reported
        {"tick": 10, "cmd_age": 0},
        {"tick": 11, "cmd_age": 255},
        {"tick": 12, "cmd_age": 255},
        {"tick": 13, "cmd_age": 1},
        {"tick": 14, "cmd_age": 0},
    ]
    assert runlog.command_age_ticks(rows, range(9, 15)) == [0.0, 1.0, 2.0, 1.0, 0.0]
    # only the armed ticks asked for are reported
    assert runlog.command_age_ticks(rows, [12, 14]) == [2.0, 0.0]


def test_a_run_logs_each_event_at_its_own_log_time_in_sequence(tmp_path: Path) -> None:
    """The Rust writer's ``/events`` rows (``foxglove.Log``): ``timestamp`` {sec, nsec} is the
    message's MCAP log time (docs/LOG_FORMAT.md), so Foxglove shows each event when it
    happened; and the writer numbers its messages in order. Read back with the ``mcap``
    package."""
    path = tmp_path / "s1.mcap"
    assert main(["run", "s1", "--duration-s", "0.1", "--log", str(path)]) == 0
    events: list[tuple[int, int]] = []
    sequences: list[int] = []
    with path.open("rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages(log_time_order=False):
            sequences.append(message.sequence)
            if channel.topic == "/events":
                ts = json.loads(message.data)["timestamp"]
                assert 0 <= ts["nsec"] < 1_000_000_000, ts
                events.append((ts["sec"] * 1_000_000_000 + ts["nsec"], message.log_time))
    assert len(events) >= 3, events  # connected, calibrated, armed at least
    assert [stamp for stamp, _ in events] == [log_time for _, log_time in events]
    assert events[0][1] > 1_000_000_000 * 1_600_000_000  # a wall-clock time, after 2020
    assert sequences == sorted(sequences) and len(set(sequences)) == len(sequences)


def test_each_run_says_hello_with_its_own_random_nonce_and_the_log_keeps_it(
    tmp_path: Path,
) -> None:
    # PROTOCOL.md section 5: "a fresh random nonce"; it is what tells this host's HelloAck from
    # another host's on a shared bus, and the log's host_options keep it for the replay
    sc = scenario.robot_scenario(scenario.load("s1"))
    nonces = []
    for k in range(4):
        path = tmp_path / f"run{k}.mcap"
        res, _ = run_in_process(sc, 0.02, log_path=path)
        assert res.exit_status == 0, res.message
        log = read_mcap(path)
        nonce = json.loads(log["metadata"]["twmr"]["host_options"])["nonce"]
        assert 1 <= nonce <= 0xFFFF
        rows = [r["message"] for r in log["topics"]["/messages"]]
        hellos = [m["nonce"] for m in rows if m["type"] == "hello"]
        acks = [m["nonce"] for m in rows if m["type"] == "hello_ack"]
        assert hellos and set(hellos) == {nonce} and acks == [nonce]
        nonces.append(nonce)
    # four draws from 65 535 values all equal: about 1 in 3e14
    assert len(set(nonces)) > 1, nonces

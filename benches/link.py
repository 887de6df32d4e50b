#!/usr/bin/env python3
"""twmr link benchmarks: protocol codec cost, pty round trips, lock-step rates, link budget.

    python benches/link.py [--quick] [--jobs N] [--no-rust] [--out-dir DIR]

1. Runs the Rust codec bench (``cargo run --release -p ismc-bench --bin proto``): ns per
   frame of ``ismc_proto::encode_frame``, ``FrameDecoder::push``, ``can_encode_sensor`` and
   ``CanSensorAssembler::push``.
2. Times the same codec through the bindings (``_core.encode_frame``, ``FrameDecoder.feed``,
   ``can_encode_message``, ``CanDecoder.push``) and the host's work per tick without a byte
   path (decode + ``Host.on_sensor`` + encode).
3. Round trips over a pseudo-terminal with a child process holding the pty master (as the
   virtual robot does) and this process on the follower through pyserial (``SerialLink``):

   * raw echo, host-driven: this process writes 56 B, the child answers 15 B;
   * raw echo, robot-driven: the child writes a real 56 B sensor frame and times until 15 B
     come back; this process reads 56 B and writes a fixed 15 B command frame;
   * host reaction: the same child and the same sensor frames, but this process answers with
     ``runtime.Host.on_sensor`` through ``runtime.SerialMessageLink`` (decode, estimator,
     controller, duty, encode). The robot-driven echo is its like-for-like baseline: the
     same processes, byte path, frames and timing point; only the answer differs.

4. Lock-step ticks per second: ``twmr.cli virtual-robot s1 --mode lockstep`` (serial and
   slcan) in a subprocess against a ``runtime.Host``; and ``runtime.lockstep_in_process``.
5. Protocol overhead per tick and the highest tick rate each link carries.

Timing never fails the run: figures with a target are marked PASS/FAIL for information only.
Writes ``benches/link_results.json`` and ``benches/LINK_RESULTS.md`` (or ``--out-dir``).
See ``benches/README.md``, "Link benchmarks".
"""

from __future__ import annotations

import argparse
import datetime as _dt
import gc
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from twmr import _core, runtime, scenario
from twmr.link import (
    CanLink,
    SerialLink,
    can_classic_frame_bits,
    can_fd_frame_bits,
    can_frame_time_s,
    max_tick_rate_hz,
    max_tick_rate_hz_can,
)

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _stats import stats  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
Stats = dict[str, float]
Message = dict[str, Any]

SENSOR_FRAME = 56  # bytes on the wire (PROTOCOL.md section 2)
COMMAND_FRAME = 15
HEARTBEAT_FRAME = 16
HEARTBEAT_EVERY = 100  # ticks (firmware-bridge Config::heartbeat_every_ticks)
CAN_BASE = 0x100
REACTION_TARGET_RATIO = 1.5

# ------------------------------------------------------------------------------------
# statistics and timing


def per_call_ns(fn: Callable[[int], object], samples: int, reps: int) -> list[float]:
    """ns per ``fn(i)`` call: ``samples`` samples of ``reps`` calls each, GC off."""
    for i in range(reps):
        fn(i)
    out: list[float] = []
    gc_was = gc.isenabled()
    gc.disable()
    try:
        for _ in range(samples):
            t0 = time.perf_counter_ns()
            for i in range(reps):
                fn(i)
            out.append((time.perf_counter_ns() - t0) / reps)
    finally:
        if gc_was:
            gc.enable()
    return out


# ------------------------------------------------------------------------------------
# inputs


def robot_scenario() -> scenario.Scenario:
    """S1 as a robot runs it (DC motors, modelled sensors)."""
    return runtime.robot_scenario(scenario.load("s1"))


def real_sensor(sc: scenario.Scenario) -> Message:
    """A sensor message from a real ``VirtualRobot`` tick, armed and balancing (after the
    start-up calibration and 300 ticks of an in-process host)."""
    robot = _core.VirtualRobot(sc.to_json())
    host = runtime.Host(sc, runtime.LoopbackLink(robot), nonce=0x1234)
    host.run(300)
    cmd = {"type": "command", "seq": 301, "duty": [0.01, 0.01], "flags": runtime.FLAG_ARM}
    out = robot.tick(_core.encode_frame(cmd, 0))
    sensors = [m for _, m in _core.FrameDecoder().feed(out) if m["type"] == "sensor"]
    if not sensors:
        raise RuntimeError("the virtual robot sent no sensor frame")
    msg = sensors[0]
    assert len(_core.encode_frame(msg, 0)) == SENSOR_FRAME
    return msg


def command_frame() -> bytes:
    """A real 15-byte command frame."""
    cmd = {"type": "command", "seq": 7, "duty": [0.0123, -0.0117], "flags": runtime.FLAG_ARM}
    frame = _core.encode_frame(cmd, 7)
    assert len(frame) == COMMAND_FRAME
    return frame


# ------------------------------------------------------------------------------------
# 1. Rust codec bench


def run_rust(quick: bool, jobs: int, tmp: Path) -> dict[str, Any] | None:
    """Build and run ``ismc-bench --bin proto``; its JSON, or ``None`` if it failed."""
    out = tmp / "proto.json"
    cmd = ["cargo", "run", "--release", "-q", "-j", str(jobs), "-p", "ismc-bench"]
    cmd += ["--bin", "proto", "--", "--out", str(out)] + (["--quick"] if quick else [])
    print("$", " ".join(cmd), flush=True)
    try:
        subprocess.run(cmd, cwd=ROOT, check=True)
        return dict(json.loads(out.read_text()))
    except (OSError, subprocess.CalledProcessError, ValueError) as e:
        print(f"link.py: the Rust bench failed ({e}); Rust figures are missing", flush=True)
        return None


# ------------------------------------------------------------------------------------
# 2. codec through the bindings, host work per tick


class _SinkTransport:
    """A transport that keeps only the last frame written (no byte path)."""

    def __init__(self) -> None:
        self.last = b""

    def write(self, data: bytes) -> None:
        self.last = data

    def read_available(self) -> bytes:
        return b""

    def read(self, n: int, timeout_s: float) -> bytes:
        return b""

    def close(self) -> None:
        pass


def bench_bindings(sensor: Message, quick: bool) -> dict[str, Stats]:
    """ns per frame through the pyo3 bindings, and the host's work per tick."""
    samples, reps = (20, 200) if quick else (60, 500)
    cmd = {"type": "command", "seq": 1, "duty": [0.0123, -0.0117], "flags": 1}
    frames = [_core.encode_frame(dict(sensor, tick=sensor["tick"] + k), k) for k in range(256)]
    cans = [_core.can_encode_message(dict(sensor, tick=sensor["tick"] + k)) for k in range(256)]
    dec = _core.FrameDecoder()
    cdec = _core.CanDecoder(CAN_BASE)

    def can_push(i: int) -> object:
        m = None
        for arb, data, fd in cans[i & 0xFF]:
            m = cdec.push(arb, data, fd)
        assert m is not None
        return m

    out = {
        "py_encode_sensor": per_call_ns(
            lambda i: _core.encode_frame(sensor, i & 0xFF), samples, reps
        ),
        "py_encode_command": per_call_ns(
            lambda i: _core.encode_frame(cmd, i & 0xFF), samples, reps
        ),
        "py_decode_sensor": per_call_ns(lambda i: dec.feed(frames[i & 0xFF]), samples, reps),
        "py_can_encode_sensor": per_call_ns(
            lambda i: _core.can_encode_message(sensor, CAN_BASE, False), samples, reps
        ),
        "py_can_decode_sensor": per_call_ns(can_push, samples, reps),
    }
    if dec.stats()["frames_ok"] == 0 or cdec.rejected:
        raise RuntimeError("binding decode bench rejected frames")

    # the host's work per tick, no byte path: decode the sensor frame, Host.on_sensor
    # (estimator, controller, duty, safety) and encode the command frame
    sc = robot_scenario()
    sink = _SinkTransport()
    host = runtime.Host(sc, runtime.SerialMessageLink(sink), nonce=0x1234)
    hdec = _core.FrameDecoder()
    n_frames = 1 + samples * reps + reps
    ticks = [
        _core.encode_frame(dict(sensor, tick=sensor["tick"] + k), k & 0xFF) for k in range(n_frames)
    ]

    # per_call_ns calls fn(0..reps) once to warm up, then `samples` times again: count calls
    # so that every call sees the next tick
    state = {"k": 0}

    def host_tick_fresh(_i: int) -> object:
        state["k"] += 1
        for _, m in hdec.feed(ticks[state["k"]]):
            host.on_sensor(m)
        return sink.last

    out["py_host_tick"] = per_call_ns(host_tick_fresh, samples, reps)
    if len(sink.last) != COMMAND_FRAME:
        raise RuntimeError("the host answered no command frame")
    return {k: stats(v) for k, v in out.items()}


# ------------------------------------------------------------------------------------
# 3. round trips over a pty

# The child process: holds the pty master like the virtual robot, prints the follower path,
# waits for the parent's start byte (pyserial flushes input on open, so nothing may be sent
# before), then either echoes ("echo": 15 B per 56 B received) or drives ("drive": writes
# sensor frames one at a time and times until 15 B came back; prints the times as JSON).
CHILD = r"""
import gc, json, os, select, sys, time
from twmr import _core
from twmr.link import open_pty

mode, total = sys.argv[1], int(sys.argv[2])
with open_pty() as pty:
    fd = pty.master_fd
    print(pty.device, flush=True)

    def read_some() -> bytes:
        r, _, _ = select.select([fd], [], [], 10.0)
        if not r:
            raise SystemExit("child: no bytes from the parent for 10 s")
        try:
            return os.read(fd, 4096)
        except BlockingIOError:
            return b""

    first = b""
    while not first:
        first = read_some()
    if mode == "echo":
        reply = bytes.fromhex(sys.argv[3])
        pending = len(first) - 1
        for _ in range(total):
            while pending < 56:
                pending += len(read_some())
            pending -= 56
            os.write(fd, reply)
        print("[]", flush=True)
    else:
        sensor = json.loads(sys.argv[3])
        frames = [
            _core.encode_frame(dict(sensor, tick=sensor["tick"] + k), k & 0xFF)
            for k in range(total)
        ]
        rtt = []
        gc.disable()
        for frame in frames:
            t0 = time.perf_counter_ns()
            os.write(fd, frame)
            got = 0
            while got < 15:
                got += len(read_some())
            rtt.append(time.perf_counter_ns() - t0)
        print(json.dumps(rtt), flush=True)
    # keep the master open until the parent has read the last reply
    sys.stdin.read()
"""


class PtyChild:
    """The child process of :data:`CHILD` and its pty follower opened with pyserial."""

    def __init__(self, mode: str, total: int, arg: str) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-c", CHILD, mode, str(total), arg],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )
        assert self.proc.stdout is not None
        device = self.proc.stdout.readline().strip()
        if not device:
            self.proc.kill()
            raise RuntimeError("the pty child announced no device")
        # the port timeout of `twmr run --serial`
        self.port = SerialLink(device, timeout_s=0.001)
        self.port.write(b"\x00")  # start byte (an empty frame to a protocol decoder)

    def result_ns(self) -> list[float]:
        """The child's timings; closes the port and reaps the child."""
        assert self.proc.stdout is not None and self.proc.stdin is not None
        line = self.proc.stdout.readline()
        self.proc.stdin.close()
        self.port.close()
        self.proc.wait(10)
        return [float(v) for v in json.loads(line)]


def echo_host_driven(total: int, warmup: int) -> list[float]:
    """Round trip [ns] timed here: write 56 B with pyserial, read 15 B back."""
    child = PtyChild("echo", total + warmup, command_frame().hex())
    payload = bytes(range(1, SENSOR_FRAME + 1))
    rtt: list[float] = []
    gc.disable()
    try:
        for _ in range(total + warmup):
            t0 = time.perf_counter_ns()
            child.port.write(payload)
            got = child.port.read(COMMAND_FRAME, 5.0)
            rtt.append(float(time.perf_counter_ns() - t0))
            if len(got) != COMMAND_FRAME:
                raise RuntimeError("raw echo: the child did not answer 15 bytes")
    finally:
        gc.enable()
    child.result_ns()
    return rtt[warmup:]


MODES = ("echo", "host", "host_direct")
BLOCK = 50


def robot_driven(sensor: Message, total: int, warmup: int) -> dict[str, list[float]]:
    """Round trips [ns] timed in the child, which writes a real 56 B sensor frame and waits
    for 15 B back. This process answers blocks of :data:`BLOCK` frames in turn (so the three
    share one child, one pty and the same scheduling conditions) with:

    * ``echo``: one pyserial ``read(56)``, then a fixed 15 B command frame (the baseline);
    * ``host``: ``SerialMessageLink.receive`` + ``Host.on_sensor``, which sends the command
      through ``SerialMessageLink`` (the real host path);
    * ``host_direct``: diagnostic, one pyserial ``read(56)`` fed to a ``FrameDecoder``, then
      ``Host.on_sensor``: the difference to ``host`` is ``SerialMessageLink.receive``'s read
      pattern, the difference to ``echo`` is decode + control step + encode.
    """
    sc = robot_scenario()
    n = len(MODES) * (total + warmup)
    child = PtyChild("drive", n, json.dumps(sensor))
    link = runtime.SerialMessageLink(child.port)
    host = runtime.Host(sc, link, nonce=0x1234)
    decoder = _core.FrameDecoder()
    reply = command_frame()
    order: list[str] = []
    gc.disable()
    try:
        for i in range(n):
            mode = MODES[(i // BLOCK) % len(MODES)]
            order.append(mode)
            if mode == "echo":
                if len(child.port.read(SENSOR_FRAME, 5.0)) != SENSOR_FRAME:
                    raise RuntimeError("raw echo: the child sent no 56-byte frame")
                child.port.write(reply)
                continue
            if mode == "host":
                msgs = link.receive(5.0)
            else:
                msgs = [m for _, m in decoder.feed(child.port.read(SENSOR_FRAME, 5.0))]
            if len(msgs) != 1 or msgs[0]["type"] != "sensor":
                raise RuntimeError(f"host reaction: expected one sensor message, got {msgs}")
            host.on_sensor(msgs[0])
    finally:
        gc.enable()
    if len(host.record.tick) != order.count("host") + order.count("host_direct"):
        raise RuntimeError("host reaction: the host did not run its control step every tick")
    rtt = child.result_ns()
    out: dict[str, list[float]] = {}
    for mode in MODES:
        got = [t for t, m in zip(rtt, order, strict=True) if m == mode]
        out[mode] = got[warmup:]
    return out


# ------------------------------------------------------------------------------------
# 4. lock-step rates


class CountingLink(runtime.MessageLink):
    """Counts the sensor messages received through another link."""

    def __init__(self, inner: runtime.MessageLink) -> None:
        self.inner = inner
        self.sensors = 0

    def send(self, msg: Message) -> None:
        self.inner.send(msg)

    def receive(self, timeout_s: float) -> list[Message]:
        out = self.inner.receive(timeout_s)
        self.sensors += sum(1 for m in out if m["type"] == "sensor")
        return out

    def close(self) -> None:
        self.inner.close()


def lockstep_subprocess(link_kind: str, ticks: int) -> dict[str, float]:
    """Ticks per second of ``twmr.cli virtual-robot s1 --mode lockstep`` against a Host."""
    sc = robot_scenario()
    proc = subprocess.Popen(
        [sys.executable, "-m", "twmr.cli", "virtual-robot", "s1", "--link", link_kind]
        + ["--mode", "lockstep", "--idle-timeout-s", "5"],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stdout is not None
        kind, device = proc.stdout.readline().split()
        assert kind == link_kind
        inner: runtime.MessageLink
        if link_kind == "serial":
            inner = runtime.SerialMessageLink(SerialLink(device, timeout_s=0.001))
        else:
            bus = CanLink(device, interface="slcan", bitrate=1_000_000, sleep_after_open=0)
            inner = runtime.CanMessageLink(bus, base_id=CAN_BASE)
        link = CountingLink(inner)
        host = runtime.Host(sc, link, nonce=0x1234)
        with link:
            host.handshake()
            link.sensors = 0
            t0 = time.perf_counter()
            host.run(ticks)
            wall = time.perf_counter() - t0
    finally:
        proc.terminate()
        proc.wait(10)
    return {"ticks": float(link.sensors), "wall_s": wall, "ticks_per_s": link.sensors / wall}


def lockstep_local(ticks: int, via_can: bool) -> dict[str, float]:
    """Ticks per second of ``runtime.lockstep_in_process`` (no byte path)."""
    sc = robot_scenario()
    t0 = time.perf_counter()
    truth, _ = runtime.lockstep_in_process(sc, ticks * sc.period_s, via_can=via_can)
    wall = time.perf_counter() - t0
    n = len(truth["tick"])
    return {"ticks": float(n), "wall_s": wall, "ticks_per_s": n / wall}


# ------------------------------------------------------------------------------------
# 5. protocol overhead and link budget


def link_budget() -> dict[str, Any]:
    """Bytes (or bus bits) per tick and the highest tick rate of each link."""
    up = SENSOR_FRAME + HEARTBEAT_FRAME / HEARTBEAT_EVERY  # MCU -> host
    down = float(COMMAND_FRAME)  # host -> MCU
    serial: dict[str, Any] = {
        "bytes_per_tick_mcu_to_host": up,
        "bytes_per_tick_host_to_mcu": down,
        "bytes_per_tick_total": up + down,
        "payload_bytes_per_tick": 49 + 8 + 9 / HEARTBEAT_EVERY,
        "rates": {},
    }
    for baud in (115_200, 921_600, 2_000_000):
        serial["rates"][str(baud)] = {
            # full duplex: the busiest direction (sensor + heartbeats) bounds the rate
            "full_duplex_hz": baud / (10 * up),
            "full_duplex_hz_sensor_only": max_tick_rate_hz(baud, SENSOR_FRAME),
            # half duplex or strict request/response: both directions share the line
            "half_duplex_hz": baud / (10 * (up + down)),
        }
    classic = can_classic_frame_bits(8)
    fd_nom, fd_data = can_fd_frame_bits(48)
    t_classic = can_frame_time_s(8, 1_000_000)
    t_fd = can_frame_time_s(48, 1_000_000, fd=True, data_bitrate=5_000_000)
    can: dict[str, Any] = {
        "classic_frame_bits_worst": classic,
        "classic_frames_per_tick": 8,
        "classic_bits_per_tick": 8 * classic,
        "classic_1M_hz": max_tick_rate_hz_can(8, 1_000_000),
        "classic_1M_hz_with_heartbeat": 1.0 / ((8 + 1 / HEARTBEAT_EVERY) * t_classic),
        "fd_sensor_frame_bits_worst": [fd_nom, fd_data],
        "fd_frames_per_tick": 2,
        # command stays a classic 8-byte frame in the FD layout, the sensor is one FD frame
        "fd_1M_5M_tick_time_us": (t_classic + t_fd) * 1e6,
        "fd_1M_5M_hz": 1.0 / (t_classic + t_fd),
        "fd_1M_5M_hz_both_fd48": max_tick_rate_hz_can(
            2, 1_000_000, fd=True, data_bitrate=5_000_000, payload_bytes=48
        ),
    }
    return {"serial": serial, "can": can}


# ------------------------------------------------------------------------------------
# report


def verdict(ok: bool | None) -> str:
    return "-" if ok is None else ("PASS" if ok else "FAIL")


def build_rows(res: dict[str, Any]) -> list[tuple[str, str, str, str, str, str]]:
    """(figure, median, p99, unit, target, verdict) rows."""
    rows: list[tuple[str, str, str, str, str, str]] = []
    rust = res.get("rust")
    if rust:
        for key, fig in rust["figures"].items():
            st = fig["stats"]
            rows.append(
                (f"Rust {key} ({fig['what']})", f"{st['median']:.1f}", f"{st['p99']:.1f}")
                + ("ns/frame", "reported", "-")
            )
    names = {
        "py_encode_sensor": "bindings encode_frame(sensor)",
        "py_encode_command": "bindings encode_frame(command)",
        "py_decode_sensor": "bindings FrameDecoder.feed(56 B)",
        "py_can_encode_sensor": "bindings can_encode_message(sensor), 7 frames",
        "py_can_decode_sensor": "bindings CanDecoder.push x 7",
        "py_host_tick": "host tick, no pty (feed + on_sensor + encode)",
    }
    for key, label in names.items():
        st = res["bindings"][key]
        rows.append((label, f"{st['median']:.0f}", f"{st['p99']:.0f}", "ns/frame", "reported", "-"))
    pty = res["pty"]
    for key, label in (
        ("echo_host_driven", "raw pty echo 56->15 B, host-driven (pyserial)"),
        ("echo_robot_driven", "raw pty echo 56->15 B, robot-driven (baseline)"),
        ("host_reaction", "host reaction over pty, sensor in -> command out"),
        ("host_reaction_direct_read", "  diagnostic: host, one pyserial read(56) per frame"),
    ):
        st = pty[key]
        target = "reported"
        ok: bool | None = None
        if key == "host_reaction":
            target = f"<= {REACTION_TARGET_RATIO}x baseline"
            ok = pty["ratio_p50"] <= REACTION_TARGET_RATIO
        rows.append(
            (label, f"{st['median'] / 1e3:.1f}", f"{st['p99'] / 1e3:.1f}", "us", target)
            + (verdict(ok),)
        )
    for key in ("ratio_p50", "ratio_p99"):
        r = pty[key]
        label = f"ratio host reaction / baseline echo, {key[6:]}"
        ok = r <= REACTION_TARGET_RATIO
        rows.append((label, f"{r:.2f}", "", "x", f"<= {REACTION_TARGET_RATIO}x", verdict(ok)))
    for key in ("ratio_p50_vs_host_driven", "ratio_p99_vs_host_driven"):
        r = pty[key]
        label = f"ratio host reaction / host-driven echo, {key[6:9]}"
        ok = r <= REACTION_TARGET_RATIO
        rows.append((label, f"{r:.2f}", "", "x", f"<= {REACTION_TARGET_RATIO}x", verdict(ok)))
    for key, label in (
        ("serial", "lock-step over pty (virtual-robot subprocess)"),
        ("slcan", "lock-step over slcan (python-can, ptys)"),
        ("in_process", "lock-step in process (lockstep_in_process)"),
        ("in_process_can", "lock-step in process, CAN frames"),
    ):
        ls = res["lockstep"][key]
        rows.append(
            (label, f"{ls['ticks_per_s']:.0f}", "", f"ticks/s ({ls['ticks']:.0f})")
            + ("reported", "-")
        )
    b = res["budget"]
    s = b["serial"]
    rows.append(
        (
            "serial bytes per tick (56 + 15 + 16/100)",
            f"{s['bytes_per_tick_total']:.2f}",
            "",
            "B/tick",
            "reported",
            "-",
        )
    )
    for baud, r in s["rates"].items():
        rows.append(
            (
                f"max tick rate at {int(baud):,} Bd, full duplex (half duplex)",
                f"{r['full_duplex_hz']:.0f}",
                f"({r['half_duplex_hz']:.0f})",
                "Hz",
                "reported",
                "-",
            )
        )
    c = b["can"]
    rows.append(
        (
            "CAN 1 Mbit/s classic, 8 frames/tick worst-case stuffing",
            f"{c['classic_1M_hz']:.1f}",
            f"{c['classic_bits_per_tick']} bit",
            "Hz",
            "reported",
            "-",
        )
    )
    rows.append(
        (
            "CAN FD 1/5 Mbit/s, 2 frames/tick (classic cmd + FD48 sensor)",
            f"{c['fd_1M_5M_hz']:.0f}",
            f"{c['fd_1M_5M_tick_time_us']:.1f} us",
            "Hz",
            "reported",
            "-",
        )
    )
    return rows


def render(rows: list[tuple[str, str, str, str, str, str]]) -> str:
    head = ("figure", "median", "p99", "unit", "target", "")
    widths = [max(len(r[i]) for r in [head, *rows]) for i in range(6)]
    lines = []
    for r in [head, *rows]:
        cells = [r[0].ljust(widths[0])] + [r[i].rjust(widths[i]) for i in (1, 2)]
        cells += [r[i].ljust(widths[i]) for i in (3, 4, 5)]
        lines.append("  ".join(cells).rstrip())
    return "\n".join(lines)


def markdown(res: dict[str, Any], rows: list[tuple[str, str, str, str, str, str]]) -> str:
    m = res["machine"]
    out = [
        "# twmr link benchmark results",
        "",
        f"Run {res['started']} on {m['platform']} ({m['cpus']} CPUs), Python {m['python']}, "
        f"{'quick' if res['quick'] else 'full'} mode, {res['wall_s']:.0f} s. Load average "
        f"{m['loadavg_start']} at start, {m['loadavg_end']} at end. Timing never fails the run; "
        'tails describe this VM. See `benches/README.md`, "Link benchmarks".',
        "",
        "| figure | median | p99 | unit | target | |",
        "|---|---:|---:|---|---|---|",
    ]
    out += [f"| {' | '.join(r)} |" for r in rows]
    return "\n".join(out) + "\n"


def loadavg() -> str:
    try:
        return " ".join(Path("/proc/loadavg").read_text().split()[:3])
    except OSError:
        return "n/a"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--quick", action="store_true", help="fewer samples (< 40 s)")
    p.add_argument("-j", "--jobs", type=int, default=1, help="cargo -j (default 1)")
    p.add_argument("--no-rust", action="store_true", help="skip the Rust codec bench")
    p.add_argument("--out-dir", type=Path, default=ROOT / "benches")
    args = p.parse_args(argv)
    quick: bool = args.quick
    t_start = time.perf_counter()
    res: dict[str, Any] = {
        "started": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "quick": quick,
        "machine": {
            "platform": platform.platform(),
            "python": platform.python_version(),
            "cpus": os.cpu_count(),
            "loadavg_start": loadavg(),
        },
    }
    with tempfile.TemporaryDirectory() as tmp:
        res["rust"] = None if args.no_rust else run_rust(quick, args.jobs, Path(tmp))

    sc = robot_scenario()
    sensor = real_sensor(sc)
    res["sensor_message"] = sensor
    print("bindings ...", flush=True)
    res["bindings"] = bench_bindings(sensor, quick)

    n, warm = (1000, 100) if quick else (5000, 300)
    print(f"pty round trips, {n} each ...", flush=True)
    host_driven = echo_host_driven(n, warm)
    rd = robot_driven(sensor, n, warm)
    pty: dict[str, Any] = {
        "n": n,
        "warmup": warm,
        "echo_host_driven": stats(host_driven),
        "block": BLOCK,
        "echo_robot_driven": stats(rd["echo"]),
        "host_reaction": stats(rd["host"]),
        "host_reaction_direct_read": stats(rd["host_direct"]),
    }
    base, react = pty["echo_robot_driven"], pty["host_reaction"]
    pty["ratio_p50"] = react["median"] / base["median"]
    pty["ratio_p99"] = react["p99"] / base["p99"]
    hd = pty["echo_host_driven"]
    pty["ratio_p50_vs_host_driven"] = react["median"] / hd["median"]
    pty["ratio_p99_vs_host_driven"] = react["p99"] / hd["p99"]
    res["pty"] = pty

    ticks, can_ticks = (1000, 300) if quick else (5000, 1000)
    print(f"lock-step, {ticks} ticks ({can_ticks} over slcan) ...", flush=True)
    res["lockstep"] = {
        "serial": lockstep_subprocess("serial", ticks),
        "slcan": lockstep_subprocess("slcan", can_ticks),
        "in_process": lockstep_local(ticks, via_can=False),
        "in_process_can": lockstep_local(ticks, via_can=True),
    }
    res["budget"] = link_budget()
    res["machine"]["loadavg_end"] = loadavg()
    res["wall_s"] = time.perf_counter() - t_start

    rows = build_rows(res)
    res["table"] = [list(r) for r in rows]
    print()
    print(render(rows))
    args.out_dir.mkdir(parents=True, exist_ok=True)
    (args.out_dir / "link_results.json").write_text(json.dumps(res, indent=2) + "\n")
    (args.out_dir / "LINK_RESULTS.md").write_text(markdown(res, rows))
    print(
        f"\nwrote {args.out_dir / 'link_results.json'} and LINK_RESULTS.md ({res['wall_s']:.0f} s)"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

#!/usr/bin/env python3
"""twmr link benchmarks: codec cost, host CPU per tick, pty round trips, the real-time run,
memory over a long run, lock-step rates, link budget.

    python benches/link.py [--quick | --smoke] [--jobs N] [--no-rust] [--out-dir DIR]

1. Runs the Rust benches: ``ismc-bench --bin proto`` (ns per frame of ``encode_frame``,
   ``FrameDecoder::push``, ``can_encode_sensor``, ``CanSensorAssembler::push``) and
   ``ismc-bench --bin host`` (ns per tick of ``ismc_host::HostSession::feed_serial`` on an
   armed session, with and without the MCAP log, and the log rows alone).
2. Times the codec through the bindings (``_core.encode_frame``, ``FrameDecoder.feed``,
   ``can_encode_message``, ``CanDecoder.push``).
3. Host CPU per tick, before and after, in one run: the old dict host (``FrameDecoder.feed`` +
   ``runtime.Host.on_sensor`` + encode) against ``_core.HostSession.feed`` with the MCAP log on
   and with no log, on the same recorded sensor frames of a balancing robot. The sessions are
   armed first (handshake, calibration window, arming) by an in-process lock-step
   ``_core.VirtualRobot``.
4. Round trips over a pseudo-terminal with a child process holding the pty master (as the
   virtual robot does) and this process on the follower through pyserial (``SerialLink``):

   * raw echo, host-driven: this process writes 56 B, the child answers 15 B;
   * robot-driven, back to back and paced at 200, 500 and 1000 Hz (absolute deadlines): the
     child writes a recorded 56 B sensor frame and times until 15 B came back. This process
     answers, in alternating blocks, with a raw echo (``host.SerialPort`` reads, a fixed 15 B
     command frame), with an armed ``HostSession.feed`` through ``host.SerialPort`` (read,
     feed, write: the field host's step) and with the old ``runtime.Host``.

5. The real-time run: ``twmr virtual-robot s1 --mode realtime`` against
   ``twmr run s1 --serial DEV --duration-s 60 --log L`` (3 s in quick mode); missed ticks
   (``/link``), lateness and receive-to-send times (``/timing``) from the log, the robot's
   ticker counters from its output. Then the virtual robot's own tick lateness and missed
   deadlines at 1 kHz with no host, 60 000 ticks (5 000 quick): the Rust ticker, the old
   Python loop (``--ticker python``) as the reference, and the Rust ticker with
   ``--rt-priority 10``, back to back, and the ratio Python / Rust.
6. Memory over a long lock-step run with the log on: the process RSS sampled every few
   seconds, with the robot in this process (as ``host.run_in_process``) and in a subprocess
   over a pty (the host alone).
7. Lock-step ticks per second: ``twmr.cli virtual-robot s1 --mode lockstep`` (serial and
   slcan) in a subprocess against a ``runtime.Host``; and ``runtime.lockstep_in_process``.
8. Protocol overhead per tick and the highest tick rate each link carries.

Timing never fails the run: figures with a target are marked PASS/FAIL for information only.
Writes ``benches/link_results.json`` and ``benches/LINK_RESULTS.md`` (or ``--out-dir``).
See ``benches/README.md``, "Link benchmarks".
"""

from __future__ import annotations

import argparse
import datetime as _dt
import gc
import itertools
import json
import os
import platform
import re
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from twmr import _core, host, protocol, runlog, runtime, scenario
from twmr.link import (
    CanFrame,
    CanLink,
    SerialLink,
    SlcanServer,
    can_bits_per_tick,
    can_bus_load,
    can_classic_frame_bits,
    can_tick_time_s,
    max_tick_rate_hz,
    max_tick_rate_hz_can,
    max_tick_rate_hz_can_layout,
    open_pty,
)
from twmr.link.messages import CanMessageLink, MessageLink, SerialMessageLink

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
HOST_CPU_TARGET_NS = 1500.0  # HostSession.feed with the log on, median
RATES_HZ = (200, 500, 1000)
PERIOD_NS = 1_000_000  # the synthetic 1 kHz clock of the CPU figures
TX_AFTER_NS = 20_000  # ... on which each command is written 20 us after its sensor
WARM_ARMED = 300  # armed ticks before any timing
NOTES = host.NOTE_EVENTS | host.NOTE_MESSAGES
# ground truth the in-process virtual robot keeps per tick (ismc_vrobot::Truth: tick u64,
# time_s f64, state 4 x f64, duty 2 x f64, status u16, faults u16)
ROBOT_TRUTH_BYTES_PER_TICK = 68
PAGE = os.sysconf("SC_PAGE_SIZE")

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


def loadavg() -> str:
    try:
        return " ".join(Path("/proc/loadavg").read_text().split()[:3])
    except OSError:
        return "n/a"


def rss_bytes() -> int:
    """This process's resident set size [bytes] (``/proc/self/statm``)."""
    return int(Path("/proc/self/statm").read_text().split()[1]) * PAGE


# ------------------------------------------------------------------------------------
# inputs: armed sessions and recorded frames


def robot_scenario() -> scenario.Scenario:
    """S1 as a robot runs it (DC motors, modelled sensors)."""
    return scenario.robot_scenario(scenario.load("s1"))


class ArmedSession:
    """A ``_core.HostSession`` driven through the handshake, the calibration window and arming
    by an in-process lock-step ``_core.VirtualRobot``, then :data:`WARM_ARMED` armed ticks.

    ``real_clock=False`` runs it on a synthetic 1 kHz clock (one robot tick per 1 ms, each
    command written :data:`TX_AFTER_NS` after its sensor); ``True`` on ``time.monotonic_ns``
    (for a session that goes on over a real byte path). Both are deterministic in what the
    robot sends: a twin armed the same way is in the same state.
    """

    def __init__(
        self, sc: scenario.Scenario, log_path: Path | None = None, real_clock: bool = False
    ) -> None:
        self.robot = _core.VirtualRobot(sc.to_json())
        self.real_clock = real_clock
        now = time.monotonic_ns()
        opts = json.dumps({"epoch_offset_ns": time.time_ns() - now})
        log = None if log_path is None else str(log_path)
        meta = {"bench": "benches/link.py"}
        self.session = _core.HostSession(sc.to_json(), opts, log, meta, now)
        s = self.session
        self.now = now
        self.last_tx = now
        tx = s.start(now)
        began = False
        for _ in range(100_000):
            out = self.robot.tick(tx)
            self.now = time.monotonic_ns() if real_clock else self.now + PERIOD_NS
            tx, _ = s.feed(out, self.now, self.last_tx) if out else s.poll(self.now)
            if tx:
                self.last_tx = time.monotonic_ns() if real_clock else self.now + TX_AFTER_NS
            s.take_events()
            s.take_messages()
            if s.phase == "connected" and not began:
                s.begin(self.now)
                began = True
            if s.phase == "armed" and s.armed_ticks >= WARM_ARMED:
                break
            if s.done:
                raise RuntimeError(f"the session stopped before arming: {s.stop_info()}")
        else:
            raise RuntimeError("the session did not arm within 100 000 ticks")
        self.tx = tx


def record_ticks(sc: scenario.Scenario, n: int) -> list[bytes]:
    """The robot's bytes of each of the next ``n`` ticks of an armed twin pair: real sensor
    frames of a balancing robot, ticks advancing, the MCU heartbeat every 100 ticks."""
    a = ArmedSession(sc)
    s, tx = a.session, a.tx
    ticks = []
    for _ in range(n):
        out = a.robot.tick(tx)
        a.now += PERIOD_NS
        tx, notes = s.feed(out, a.now, a.last_tx)
        a.last_tx = a.now + TX_AFTER_NS
        if notes & NOTES:
            s.take_events()
            s.take_messages()
        ticks.append(out)
    if s.phase != "armed" or s.stats()["missed_ticks"]:
        raise RuntimeError(f"the recording twin stopped balancing: {s.stop_info()}")
    return ticks


def sensor_frames(ticks: Sequence[bytes]) -> list[bytes]:
    """The 56-byte sensor frames of recorded ticks (heartbeats left out)."""
    out = []
    for t in ticks:
        for part in t.split(b"\x00")[:-1]:
            if len(part) + 1 == SENSOR_FRAME:
                out.append(part + b"\x00")
    return out


def command_frame() -> bytes:
    """A real 15-byte command frame."""
    cmd = {"type": "command", "tick": 7, "duty": [0.0123, -0.0117], "flags": runtime.FLAG_ARM}
    frame = _core.encode_frame(cmd, 7)
    assert len(frame) == COMMAND_FRAME
    return frame


# ------------------------------------------------------------------------------------
# 1. Rust benches


def run_rust(bin_name: str, extra: list[str], quick: bool, jobs: int, tmp: Path) -> Any:
    """Build and run ``ismc-bench --bin BIN``; its JSON, or ``None`` if it failed."""
    out = tmp / f"{bin_name}.json"
    cmd = ["cargo", "run", "--release", "-q", "-j", str(jobs), "-p", "ismc-bench"]
    cmd += ["--bin", bin_name, "--", "--out", str(out), *extra]
    cmd += ["--quick"] if quick else []
    print("$", " ".join(cmd), flush=True)
    try:
        subprocess.run(cmd, cwd=ROOT, check=True)
        return dict(json.loads(out.read_text()))
    except (OSError, subprocess.CalledProcessError, ValueError) as e:
        print(f"link.py: the Rust bench {bin_name} failed ({e}); its figures are missing")
        return None


# ------------------------------------------------------------------------------------
# 2. codec through the bindings


def bench_bindings(sensor: Message, quick: bool) -> dict[str, Stats]:
    """ns per frame through the pyo3 bindings."""
    samples, reps = (20, 200) if quick else (60, 500)
    cmd = {"type": "command", "tick": 1, "duty": [0.0123, -0.0117], "flags": 1}
    frames = [_core.encode_frame(dict(sensor, tick=sensor["tick"] + k), k) for k in range(256)]
    # the classic cyclic frames of consecutive ticks, as a receiver takes them (it refuses a
    # tick that is not newer than the last): a fresh decoder each time the ticks start over
    n_sets = 4096
    cans = [_core.can_encode_message(dict(sensor, tick=sensor["tick"] + k)) for k in range(n_sets)]
    dec = _core.FrameDecoder()
    cdecs = [_core.CanDecoder(CAN_BASE)]
    calls = itertools.count()

    def can_push(i: int) -> object:
        n = next(calls) % n_sets
        if n == 0:
            cdecs[0] = _core.CanDecoder(CAN_BASE)
        m = None
        for arb, data, fd in cans[n]:
            m = cdecs[0].push(arb, data, fd)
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
    if dec.stats()["frames_ok"] == 0 or cdecs[0].rejected:
        raise RuntimeError("binding decode bench rejected frames")
    return {k: stats(v) for k, v in out.items()}


# ------------------------------------------------------------------------------------
# 3. host CPU per tick, before and after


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


Chunk = list[tuple[bytes, int, int]]


def bench_host_cpu(
    sc: scenario.Scenario, ticks: list[bytes], quick: bool, tmp: Path
) -> dict[str, Any]:
    """ns per tick of the host's own work, no byte path, the variants interleaved sample by
    sample (so they share the machine's conditions):

    * ``before``: ``FrameDecoder.feed`` of the tick's bytes + ``runtime.Host.on_sensor`` of
      the sensor (estimator, controller, duty, safety, the whole-run record, ``encode_frame``
      of the command into a sink): the old dict host, as ``py_host_tick`` measured it;
    * ``after_log``: ``HostSession.feed(bytes, rx_ns, prev_tx_ns)`` of an armed session with
      the MCAP log on a temporary file (decode, step, encode, the log rows, a chunk closed
      every 250 ticks of its 1 kHz clock);
    * ``after_nolog``: the same with no log;
    * ``loop``: the bare ``for f, t, p in chunk`` loop, included in all three.
    """
    samples, reps = (20, 200) if quick else (60, 500)
    n = (samples + 1) * reps
    if len(ticks) < n:
        raise RuntimeError("too few recorded ticks")

    def chunks(t0: int) -> list[Chunk]:
        out, t = [], t0
        for k in range(samples + 1):
            c = []
            for f in ticks[k * reps : (k + 1) * reps]:
                t += PERIOD_NS
                c.append((f, t, t - PERIOD_NS + TX_AFTER_NS))
            out.append(c)
        return out

    sink = _SinkTransport()
    legacy = runtime.Host(sc, SerialMessageLink(sink), nonce=0x1234)
    hdec = _core.FrameDecoder()

    def run_before(chunk: Chunk) -> object:
        on_sensor = legacy.on_sensor
        for f, _t, _p in chunk:
            for _, m in hdec.feed(f):
                if m["type"] == "sensor":
                    on_sensor(m)
        return sink.last

    log_path = tmp / "host-cpu.mcap"
    with_log = ArmedSession(sc, log_path)
    no_log = ArmedSession(sc, None)

    def session_run(s: Any) -> Callable[[Chunk], object]:
        feed = s.feed

        def run(chunk: Chunk) -> object:
            r = None
            for f, t, p in chunk:
                r = feed(f, t, p)
            return r

        return run

    def run_loop(chunk: Chunk) -> object:
        for _f, _t, _p in chunk:
            pass
        return None

    variants: dict[str, tuple[Callable[[Chunk], object], list[Chunk], Any]] = {
        "before": (run_before, chunks(0), None),
        "after_log": (session_run(with_log.session), chunks(with_log.now), with_log.session),
        "after_nolog": (session_run(no_log.session), chunks(no_log.now), no_log.session),
        "loop": (run_loop, chunks(0), None),
    }
    times: dict[str, list[float]] = {k: [] for k in variants}
    last: dict[str, object] = {}
    gc_was = gc.isenabled()
    gc.disable()
    try:
        for k in range(samples + 1):
            for name, (run, cs, sess) in variants.items():
                chunk = cs[k]
                t0 = time.perf_counter_ns()
                last[name] = run(chunk)
                dt = time.perf_counter_ns() - t0
                if k:  # the first chunk warms up
                    times[name].append(dt / len(chunk))
                if sess is not None:  # what the field host drains, outside the timing
                    sess.take_events()
                    sess.take_messages()
    finally:
        if gc_was:
            gc.enable()
    if len(sink.last) != COMMAND_FRAME:
        raise RuntimeError("the old host answered no command frame")
    for name, (_run, _cs, sess) in variants.items():
        if sess is None:
            continue
        got = last[name]
        if not isinstance(got, tuple) or len(got[0]) != COMMAND_FRAME or sess.phase != "armed":
            raise RuntimeError(f"host CPU bench: the {name} session stopped answering")
        if sess.stats()["missed_ticks"]:
            raise RuntimeError(f"host CPU bench: the {name} session saw missed ticks")
    logged = int(with_log.session.stats()["sensors"])
    with_log.session.finish_log()
    log_bytes = log_path.stat().st_size
    log_path.unlink()
    res: dict[str, Any] = {k: stats(v) for k, v in times.items()}
    before, after = res["before"], res["after_log"]
    res.update(
        samples=samples,
        reps_per_sample=reps,
        ratio_before_after_p50=before["median"] / after["median"],
        ratio_before_after_p99=before["p99"] / after["p99"],
        ratio_before_after_nolog_p50=before["median"] / res["after_nolog"]["median"],
        target_ns=HOST_CPU_TARGET_NS,
        met=after["median"] <= HOST_CPU_TARGET_NS,
        log_bytes=log_bytes,
        log_ticks=logged,
        log_bytes_per_tick=log_bytes / logged,
    )
    return res


# ------------------------------------------------------------------------------------
# 4. round trips over a pty

# The child process: holds the pty master like the virtual robot, prints the follower path,
# waits for the parent's start byte (pyserial flushes input on open, so nothing may be sent
# before), then either echoes ("echo": 15 B per 56 B received) or drives ("drive": writes the
# 56-byte frames of a file one at a time, back to back or at absolute deadlines of a rate,
# and times each until 15 B came back; prints the times as JSON).
CHILD = r"""
import gc, json, os, select, sys, time
from twmr.link import Ticker, open_pty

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
        print("{}", flush=True)
    else:
        with open(sys.argv[3], "rb") as fh:
            blob = fh.read()
        frames = [blob[i : i + 56] for i in range(0, len(blob), 56)]
        assert len(frames) == total, (len(frames), total)
        rate = float(sys.argv[4])
        ticker = Ticker(1.0 / rate) if rate > 0 else None
        rtt, surplus, got = [], 0, 0
        gc.disable()
        for frame in frames:
            if ticker is not None:
                ticker.wait()
            t0 = time.perf_counter_ns()
            os.write(fd, frame)
            while got < 15:
                got += len(read_some())
            rtt.append(time.perf_counter_ns() - t0)
            surplus += got - 15
            got = 0
        out = {"rtt": rtt, "surplus_bytes": surplus}
        if ticker is not None:
            st = ticker.stats()
            out["ticker"] = {"count": st.count, "missed": st.missed,
                "lateness_p50_us": st.lateness_p50_s * 1e6,
                "lateness_p99_us": st.lateness_p99_s * 1e6,
                "lateness_max_us": st.lateness_max_s * 1e6}
        print(json.dumps(out), flush=True)
    # keep the master open until the parent has read the last reply
    sys.stdin.read()
"""


class PtyChild:
    """The child process of :data:`CHILD` and its pty follower opened with pyserial."""

    def __init__(self, mode: str, total: int, args: Sequence[str]) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-c", CHILD, mode, str(total), *args],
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
        self.port = SerialLink(device, timeout_s=0.0005)
        self.port.write(b"\x00")  # start byte (an empty frame to a protocol decoder)

    def result(self) -> dict[str, Any]:
        """The child's JSON; closes the port and reaps the child."""
        assert self.proc.stdout is not None and self.proc.stdin is not None
        line = self.proc.stdout.readline()
        self.proc.stdin.close()
        self.port.close()
        self.proc.wait(10)
        if not line:
            raise RuntimeError("the pty child printed no result")
        return dict(json.loads(line))


def echo_host_driven(total: int, warmup: int) -> list[float]:
    """Round trip [ns] timed here: write 56 B with pyserial, read 15 B back."""
    child = PtyChild("echo", total + warmup, [command_frame().hex()])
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
    child.result()
    return rtt[warmup:]


MODES = ("echo", "session", "legacy")
BLOCK = 50


class FrameCursor:
    """Hands out recorded sensor frames in order; ``wrap=False`` refuses to reuse any."""

    def __init__(self, frames: list[bytes], wrap: bool) -> None:
        self.frames = frames
        self.wrap = wrap
        self.i = 0

    def take(self) -> bytes:
        if not self.wrap and self.i >= len(self.frames):
            raise RuntimeError("out of recorded frames for the session")
        f = self.frames[self.i % len(self.frames)]
        self.i += 1
        return f


def robot_driven(
    sc: scenario.Scenario,
    armed: ArmedSession,
    cursors: dict[str, FrameCursor],
    n: int,
    warmup: int,
    rate_hz: float,
    tmp: Path,
) -> dict[str, Any]:
    """Round trips [ns] timed in the child, which writes a recorded 56 B sensor frame (at
    absolute deadlines of ``rate_hz``, or back to back for 0) and waits for 15 B back. This
    process answers blocks of :data:`BLOCK` frames in turn (so the modes share one child, one
    pty and the same scheduling conditions) with:

    * ``echo``: ``host.SerialPort.recv`` until 56 B are in, then a fixed 15 B command frame
      (the baseline: the same reads and write as the field host, no host work);
    * ``session``: the field host's step: ``host.SerialPort.recv``, ``HostSession.feed`` of
      what came (an armed session, MCAP log on), ``SerialPort.send`` of its answer; the
      session's frames continue its own tick sequence;
    * ``legacy``: ``SerialMessageLink.receive`` + ``runtime.Host.on_sensor`` (which
      sends the command through ``SerialMessageLink``): the old host.
    """
    total = len(MODES) * (n + warmup)
    order = [MODES[(i // BLOCK) % len(MODES)] for i in range(total)]
    plan = [cursors[m].take() for m in order]
    path = tmp / f"frames-{int(rate_hz)}.bin"
    path.write_bytes(b"".join(plan))
    child = PtyChild("drive", total, [str(path), repr(float(rate_hz))])
    port = host.SerialPort(child.port)
    link = SerialMessageLink(child.port)
    legacy = runtime.Host(sc, link, nonce=0x1234)
    s = armed.session
    missed0 = s.stats()["missed_ticks"]
    feed = s.feed
    recv = port.recv
    send = port.send
    now_ns = time.monotonic_ns
    last_tx = armed.last_tx
    reply = command_frame()
    gc.disable()
    try:
        for mode in order:
            if mode == "echo":
                got = 0
                while got < SENSOR_FRAME:
                    data = recv(5.0)
                    if not data:
                        raise RuntimeError("raw echo: the child sent no frame for 5 s")
                    got += len(data)
                send(reply)
            elif mode == "session":
                while True:
                    rx = recv(5.0)
                    if not rx:
                        raise RuntimeError("session: the child sent no frame for 5 s")
                    tx, notes = feed(rx, now_ns(), last_tx)
                    if tx:
                        send(tx)
                        last_tx = now_ns()
                    if notes & NOTES:
                        s.take_events()
                        s.take_messages()
                    if tx:
                        break
                    if s.done:
                        raise RuntimeError(f"session stopped: {s.stop_info()}")
            else:
                msgs = link.receive(5.0)
                if len(msgs) != 1 or msgs[0]["type"] != "sensor":
                    raise RuntimeError(f"old host: expected one sensor message, got {msgs}")
                legacy.on_sensor(msgs[0])
    finally:
        gc.enable()
    armed.last_tx = last_tx
    if s.phase != "armed":
        raise RuntimeError(f"the session stopped over the pty: {s.stop_info()}")
    if len(legacy.record.tick) != order.count("legacy"):
        raise RuntimeError("the old host did not run its control step every tick")
    res = child.result()
    rtt = res["rtt"]
    out: dict[str, Any] = {"rate_hz": rate_hz, "n": n, "warmup": warmup, "block": BLOCK}
    for mode in MODES:
        got = [float(t) for t, m in zip(rtt, order, strict=True) if m == mode]
        out[mode] = stats(got[warmup:])
    e, h, old = out["echo"], out["session"], out["legacy"]
    out["ratio_p50"] = h["median"] / e["median"]
    out["ratio_p99"] = h["p99"] / e["p99"]
    out["ratio_legacy_p50"] = old["median"] / e["median"]
    out["ratio_legacy_p99"] = old["p99"] / e["p99"]
    out["surplus_bytes"] = res["surplus_bytes"]
    out["session_missed_ticks"] = s.stats()["missed_ticks"] - missed0
    if "ticker" in res:
        out["child_ticker"] = res["ticker"]
    return out


# ------------------------------------------------------------------------------------
# 5. the real-time run

# the line ``twmr virtual-robot --mode realtime`` prints on stderr when it stops
# (twmr.vrobot.ticker_line)
TICKER_RE = re.compile(
    r"ticker: (\w+), (\d+) deadlines served, (\d+) missed \([\d.]+ per 1e5\); lateness p50 "
    r"([\d.]+) us, p99 ([\d.]+) us, max ([\d.]+) us"
)


def _pcts(v: Any) -> dict[str, float] | None:
    import numpy as np

    a = np.asarray(v, dtype=float)
    if not a.size:
        return None
    p50, p99 = np.percentile(a, [50.0, 99.0])
    return {"p50": float(p50), "p99": float(p99), "max": float(a.max()), "n": float(a.size)}


def _realtime_robot(duration_s: float) -> tuple[subprocess.Popen[str], str]:
    """``twmr virtual-robot s1 --mode realtime`` in a subprocess, and its device."""
    robot = subprocess.Popen(
        [sys.executable, "-m", "twmr.cli", "virtual-robot", "s1", "--mode", "realtime"]
        + ["--duration-s", str(duration_s + 60)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert robot.stdout is not None
    _kind, device = robot.stdout.readline().split()
    return robot, device


def _robot_ticker(robot: subprocess.Popen[str]) -> dict[str, float] | None:
    """Stop the robot (SIGTERM) and parse the ticker line it prints."""
    robot.send_signal(signal.SIGTERM)
    _, err = robot.communicate(timeout=20)
    m = TICKER_RE.search(err)
    if not m:
        return None
    count, missed = int(m.group(2)), int(m.group(3))
    return {
        "ticker": m.group(1),
        "count": count,
        "missed": missed,
        "missed_per_1e5": missed / max(1, count + missed) * 1e5,
        "lateness_p50_us": float(m.group(4)),
        "lateness_p99_us": float(m.group(5)),
        "lateness_max_us": float(m.group(6)),
    }


def realtime_figures(log_path: Path) -> dict[str, Any]:
    """Missed ticks (``/link``), lateness and receive-to-send (``/timing``) of a run log, the
    armed ticks apart; and the lateness against a baseline that follows the MCU clock's
    steps (see the README)."""
    import numpy as np

    lg = runlog.read_log(log_path)
    out: dict[str, Any] = {"log_bytes": lg.size_bytes, "stop": lg.metadata.get("twmr.stop", {})}
    lk = {k: int(v[-1]) for k, v in lg.link.items()} if lg.link else {}
    out["link"] = lk
    sensors, missed = lk.get("sensors", 0), lk.get("missed_ticks", 0)
    out["missed_per_1e5"] = missed / max(1, sensors + missed) * 1e5
    out["late_per_1e5"] = lk.get("late_ticks", 0) / max(1, sensors) * 1e5
    ctl = lg.control
    armed = (
        set(np.asarray(ctl["tick"])[np.asarray(ctl["phase"]) == "armed"].tolist()) if ctl else set()
    )
    out["armed_ticks_logged"] = len(armed)
    tm = lg.timing
    if tm:
        sel = np.asarray([t in armed for t in np.asarray(tm["tick"]).tolist()], dtype=bool)
        answered = np.asarray(tm["answered"], dtype=bool)
        lat = np.asarray(tm["lateness_us"], dtype=float)
        r2t = np.asarray(tm["rx_to_tx_us"], dtype=float)
        out["lateness_us_armed"] = _pcts(lat[sel])
        out["lateness_us_all"] = _pcts(lat)
        out["rx_to_tx_us_armed"] = _pcts(r2t[sel & answered])
        out["unanswered_armed"] = int((sel & ~answered).sum())
    st = np.asarray(lg.sensor.get("tick", []), dtype=np.int64)
    sel_s = np.asarray([t in armed for t in st.tolist()], dtype=bool)
    if sel_s.sum() > 1:
        ts = st[sel_s]
        gaps = np.diff(ts) - 1
        out["missed_armed"] = int(gaps[gaps > 0].sum())
        out["missed_armed_per_1e5"] = out["missed_armed"] / (int(ts[-1] - ts[0]) + 1) * 1e5
        # arrival minus MCU time; the virtual robot's clock stops while its process misses
        # deadlines, which steps this offset up for good. Against the minimum of the offsets
        # from here on (a baseline that steps with the clock) what is left is the arrival
        # lateness of the byte path and the host.
        off = (lg.log_time_ns["/sensor"] - lg.publish_time_ns["/sensor"])[sel_s].astype(float)
        base = np.minimum.accumulate(off[::-1])[::-1]
        out["lateness_us_armed_stepped_baseline"] = _pcts((off - base) / 1e3)
        out["mcu_clock_lag_ms"] = float(base[-1] - base[0]) / 1e6
        out["armed_s_logged"] = (int(ts[-1] - ts[0]) + 1) * (lg.period_s or 0.001)
    return out


def realtime_cli(duration_s: float, tmp: Path) -> dict[str, Any]:
    """``twmr run s1 --serial DEV --duration-s D --log L`` (the field defaults) against the
    real-time virtual robot."""
    log = tmp / "realtime-cli.mcap"
    robot, device = _realtime_robot(duration_s)
    try:
        cmd = [sys.executable, "-m", "twmr.cli", "run", "s1", "--serial", device]
        cmd += ["--duration-s", str(duration_s), "--log", str(log)]
        print("$ twmr " + " ".join(cmd[3:]), flush=True)
        t0 = time.perf_counter()
        hp = subprocess.run(cmd, capture_output=True, text=True, timeout=duration_s + 120)
        wall = time.perf_counter() - t0
    finally:
        ticker = _robot_ticker(robot)
    out: dict[str, Any] = {
        "how": "cli",
        "duration_s": duration_s,
        "host_exit_status": hp.returncode,
        "host_wall_s": wall,
        "host_output_tail": (hp.stdout + hp.stderr)[-1500:],
        "robot_ticker": ticker,
    }
    out.update(realtime_figures(log))
    return out


def realtime_tolerant(duration_s: float, tmp: Path) -> dict[str, Any]:
    """The same run with ``host.FieldHost`` in this process over ``host.SerialPort`` (what
    ``twmr run --serial`` builds), with the two checks that the virtual robot's own missed
    deadlines trip relaxed: ``stale_after_ticks`` (the robot's stopped clock makes every
    later sensor look stale) and ``link_timeout_ticks`` (its stalls look like link loss), so
    that the run lasts its duration and measures the host."""
    sc = robot_scenario()
    log = tmp / "realtime-tolerant.mcap"
    robot, device = _realtime_robot(duration_s)
    opts = {
        "run_ticks": int(round(duration_s / sc.period_s)),
        "stale_after_ticks": 1_000_000,
        "link_timeout_ticks": 100,
    }
    try:
        port = host.SerialPort(SerialLink(device, baudrate=921600, timeout_s=0.0005))
        fh = host.FieldHost(sc, port, opts, log_path=log, on_event=lambda lv, text: None)
        t0 = time.perf_counter()
        try:
            if fh.connect() is not None:
                res = fh.run()
            else:
                res = fh.result()
        finally:
            port.close()
        wall = time.perf_counter() - t0
    finally:
        ticker = _robot_ticker(robot)
    out: dict[str, Any] = {
        "how": "FieldHost in process, stale_after_ticks 1e6, link_timeout_ticks 100",
        "duration_s": duration_s,
        "options": opts,
        "host_exit_status": res.exit_status,
        "host_reason": res.reason,
        "host_message": res.message,
        "host_wall_s": wall,
        "robot_ticker": ticker,
    }
    out.update(realtime_figures(log))
    return out


def vrobot_ticker_run(ticker: str, ticks: int, tmp: Path, rt_priority: int | None = None) -> Any:
    """``twmr virtual-robot s1 --mode realtime --ticker T --max-ticks N`` in a subprocess with
    no host: the ticker alone at 1 kHz (the robot held, a tick's work about 2 us). Its figures
    from the record's metadata (:func:`twmr.vrobot.ticker_meta`)."""
    from twmr import vrobot

    rec = tmp / f"ticker-{ticker}-{rt_priority}.npz"
    cmd = [sys.executable, "-m", "twmr.cli", "virtual-robot", "s1", "--mode", "realtime"]
    cmd += ["--ticker", ticker, "--max-ticks", str(ticks), "--record", str(rec)]
    cmd += [] if rt_priority is None else ["--rt-priority", str(rt_priority)]
    load = loadavg()
    t0 = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=ticks / 1000 * 3 + 120)
    wall = time.perf_counter() - t0
    if p.returncode != 0:
        return {"error": p.stderr[-1500:], "ticker": ticker}
    meta = vrobot.read_record(rec)["meta"]
    keys = ("ticker", "ticker_sched", "ticks_served", "ticks_missed", "missed_per_1e5")
    out: dict[str, Any] = {k: meta[k] for k in keys}
    for k in ("lateness_p50_us", "lateness_p99_us", "lateness_max_us"):
        out[k] = meta[k]
    out.update({"wall_s": wall, "loadavg_before": load, "loadavg_after": loadavg()})
    return out


def vrobot_tickers(ticks: int, tmp: Path) -> dict[str, Any]:
    """The virtual robot's tick lateness and missed deadlines at 1 kHz: the Rust ticker, the
    old Python loop (``--ticker python``) as the reference, back to back in this run; then the
    Rust ticker with ``--rt-priority 10`` (SCHED_FIFO + mlockall where permitted)."""
    out: dict[str, Any] = {"ticks": ticks}
    for key, ticker, prio in (("rust", "rust", None), ("python", "python", None)):
        print(f"  {key} ticker, {ticks} ticks ...", flush=True)
        out[key] = vrobot_ticker_run(ticker, ticks, tmp, prio)
    print(f"  rust ticker --rt-priority 10, {ticks} ticks ...", flush=True)
    out["rust_fifo"] = vrobot_ticker_run("rust", ticks, tmp, 10)
    r, py = out["rust"], out["python"]
    if "error" not in r and "error" not in py:

        def ratio(a: float, b: float) -> float | None:
            return a / b if b > 0 else None

        out["ratio_python_rust"] = {
            k: ratio(py[k], r[k])
            for k in ("lateness_p50_us", "lateness_p99_us", "lateness_max_us", "missed_per_1e5")
        }
    return out


# ------------------------------------------------------------------------------------
# 6. memory over a long lock-step run


class SamplingPort:
    """A :class:`twmr.host.Port` that samples this process's RSS every ``every_s`` [s] or
    ``every_ticks`` sends (checked every 256 sends, about one per tick), whichever comes
    first, and otherwise passes everything through."""

    def __init__(self, inner: Any, every_s: float, every_ticks: int) -> None:
        self.inner = inner
        self.can = bool(inner.can)
        self.every_ns = int(every_s * 1e9)
        self.every_ticks = every_ticks
        self.sampled_at = 0
        self.session: Any = None
        self.sends = 0
        self.next_ns = 0
        self.t0 = time.monotonic_ns()
        self.samples: list[tuple[float, int, int]] = []  # (wall s, armed ticks, RSS bytes)

    def sample(self) -> None:
        now = time.monotonic_ns()
        armed = int(self.session.armed_ticks) if self.session is not None else 0
        self.samples.append(((now - self.t0) / 1e9, armed, rss_bytes()))
        self.next_ns = now + self.every_ns
        self.sampled_at = self.sends

    def send(self, tx: Any) -> None:
        self.inner.send(tx)
        self.sends += 1
        if self.sends & 0xFF == 0 and (
            self.sends - self.sampled_at >= self.every_ticks or time.monotonic_ns() >= self.next_ns
        ):
            self.sample()

    def recv(self, timeout_s: float) -> Any:
        return self.inner.recv(timeout_s)

    def close(self) -> None:
        self.inner.close()


def _growth(samples: list[tuple[float, int, int]], skip_ticks: int) -> dict[str, Any]:
    """RSS at start (the first sample past ``skip_ticks`` armed ticks) and end, and the growth
    per 1e5 ticks (end - start, and the least-squares slope)."""
    import numpy as np

    use = [s for s in samples if s[1] >= skip_ticks]
    if len(use) < 2:
        use = samples[-2:]
    t = np.asarray([s[1] for s in use], dtype=float)
    r = np.asarray([s[2] for s in use], dtype=float)
    slope = float(np.polyfit(t, r, 1)[0]) if len(use) > 2 and np.ptp(t) > 0 else float("nan")
    span = max(1.0, float(t[-1] - t[0]))
    return {
        "start_ticks": int(t[0]),
        "end_ticks": int(t[-1]),
        "rss_start_bytes": int(r[0]),
        "rss_end_bytes": int(r[-1]),
        "growth_bytes": int(r[-1] - r[0]),
        "growth_per_1e5_ticks_bytes": float(r[-1] - r[0]) / span * 1e5,
        "slope_per_1e5_ticks_bytes": slope * 1e5,
        "rss_max_bytes": int(r.max()),
    }


def rss_child(which: str, robot_s: float, every_s: float, tmp: Path) -> dict[str, Any]:
    """:func:`rss_run` in a fresh Python process (``link.py --rss-child``), so that its RSS is
    the run's alone: in this process, memory the earlier sections freed would be reused and
    hide growth."""
    cmd = [sys.executable, str(Path(__file__).resolve()), "--rss-child", which]
    cmd += ["--rss-s", str(robot_s), "--rss-every-s", str(every_s), "--out-dir", str(tmp)]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=robot_s * 10 + 300)
    if p.returncode != 0:
        raise RuntimeError(f"RSS run {which} failed: {p.stderr[-2000:]}")
    return dict(json.loads(p.stdout.strip().splitlines()[-1]))


def rss_run(
    sc: scenario.Scenario, robot_s: float, in_process: bool, every_s: float, tmp: Path
) -> dict[str, Any]:
    """A whole field-host run of ``robot_s`` armed seconds against a lock-step virtual robot,
    log on, sampling RSS: the robot in this process (``host.InProcessPort``, as
    ``host.run_in_process``) or in a ``twmr virtual-robot --mode lockstep`` subprocess over a
    pty (``host.SerialPort``: this process is the host alone)."""
    log = tmp / ("rss-inproc.mcap" if in_process else "rss-pty.mcap")
    run_ticks = int(round(robot_s / sc.period_s))
    proc = None
    robot = None
    gc.collect()
    rss0 = rss_bytes()
    if in_process:
        robot = _core.VirtualRobot(sc.to_json())
        inner: Any = host.InProcessPort(robot)
    else:
        proc = subprocess.Popen(
            [sys.executable, "-m", "twmr.cli", "virtual-robot", "s1", "--mode", "lockstep"]
            + ["--idle-timeout-s", "5"],
            stdout=subprocess.PIPE,
            text=True,
        )
        assert proc.stdout is not None
        _kind, device = proc.stdout.readline().split()
        inner = host.SerialPort(SerialLink(device, timeout_s=0.0005))
    port = SamplingPort(inner, every_s, max(256, run_ticks // 50))
    try:
        fh = host.FieldHost(
            sc, port, {"run_ticks": run_ticks}, log_path=log, on_event=lambda lv, text: None
        )
        port.session = fh.session
        port.sample()
        t0 = time.perf_counter()
        if fh.connect() is None:
            raise RuntimeError("RSS run: no handshake")
        res = fh.run()
        wall = time.perf_counter() - t0
        port.sample()
    finally:
        port.close()
        if proc is not None:
            proc.terminate()
            proc.wait(10)
    g = _growth(port.samples, skip_ticks=min(5000, run_ticks // 10))
    out: dict[str, Any] = {
        "robot_in_process": in_process,
        "robot_s": robot_s,
        "run_ticks": run_ticks,
        "exit_status": res.exit_status,
        "reason": res.reason,
        "armed_ticks": res.armed_ticks,
        "wall_s": wall,
        "ticks_per_s": res.stats["sensors"] / wall,
        "rss_before_bytes": rss0,
        "log_bytes": log.stat().st_size,
        "log_bytes_per_tick": log.stat().st_size / max(1, res.stats["sensors"]),
        "host_messages_kept": len(fh.messages),
        "host_events_kept": len(fh.events),
        "samples": port.samples,
        **g,
    }
    if robot is not None:
        out["robot_truth_bytes_per_tick"] = ROBOT_TRUTH_BYTES_PER_TICK
        out["robot_truth_growth_per_1e5_ticks_bytes"] = ROBOT_TRUTH_BYTES_PER_TICK * 1e5
        out["growth_net_of_robot_per_1e5_ticks_bytes"] = (
            g["growth_per_1e5_ticks_bytes"] - ROBOT_TRUTH_BYTES_PER_TICK * 1e5
        )
    log.unlink()
    return out


# ------------------------------------------------------------------------------------
# 7. lock-step rates


class CountingLink(MessageLink):
    """Counts the sensor messages received through another link."""

    def __init__(self, inner: MessageLink) -> None:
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
        inner: MessageLink
        if link_kind == "serial":
            inner = SerialMessageLink(SerialLink(device, timeout_s=0.001))
        else:
            bus = CanLink(device, interface="slcan", bitrate=1_000_000, sleep_after_open=0)
            inner = CanMessageLink(bus, base_id=CAN_BASE)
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
# 7b. slcan: host reader throughput, and real time at 1 kHz


def slcan_feed_child(n: int) -> int:
    """``link.py --slcan-feed N``: serve an slcan adapter on a new pty (its path on stdout),
    wait for the host to open the channel, send N frames (the classic cyclic sensor frames of
    consecutive ticks) as fast as the pty takes them, then wait for stdin to close."""
    sensor = {
        "type": "sensor",
        "tick": 0,
        "timestamp_us": 0,
        "encoders": [0, 0],
        "gyro": [0.001, -0.04, 0.0007],
        "accel": [0.21, -0.02, 9.79],
        "battery_mv": 12150,
        "status": 3,
        "faults": 0,
        "cmd_age": 0,
        "refused_cmds": 0,
    }
    frames: list[CanFrame] = []
    tick = 0
    while len(frames) < n:
        msg = dict(sensor, tick=tick, timestamp_us=1000 * tick)
        out = _core.can_encode_message(msg, CAN_BASE, False)
        frames += [CanFrame(a, bytes(d)) for a, d, _ in (out if tick % 10 == 0 else out[1:])]
        tick += 1
    with open_pty() as pty:
        server = SlcanServer(pty.master_fd)
        print(pty.device, flush=True)
        while not server.is_open:
            server.poll(0.01)
        for f in frames[:n]:
            server.send(f)
        sys.stdin.read()
    return 0


def slcan_throughput(n: int, reader: str) -> dict[str, float]:
    """Frames per second the host's slcan reader (``CanLink(..., slcan_reader=reader)``)
    takes from an adapter in another process that sends ``n`` frames back to back: from the
    first frame received to the last."""
    child = subprocess.Popen(
        [sys.executable, __file__, "--slcan-feed", str(n)],
        stdout=subprocess.PIPE,
        stdin=subprocess.PIPE,
        text=True,
    )
    try:
        assert child.stdout is not None
        device = child.stdout.readline().strip()
        link = CanLink(device, "slcan", 1_000_000, sleep_after_open=0, slcan_reader=reader)
        got = 0
        t0 = t1 = 0.0
        try:
            while got < n:
                f = link.recv(5.0)
                if f is None:
                    break
                t1 = time.perf_counter()
                if got == 0:
                    t0 = t1
                got += 1
        finally:
            link.close()
    finally:
        if child.stdin is not None:
            child.stdin.close()
        child.wait(10)
    span = max(t1 - t0, 1e-9)
    return {"frames": got, "wall_s": span, "frames_per_s": (got - 1) / span}


def command_lateness_ticks(log: dict[str, Any]) -> list[float]:
    """For each armed tick of a run log, how old the command in force at the MCU was, from the
    MCU's ``/sensor.cmd_age`` (:func:`twmr.runlog.command_age_ticks`; 0 = the answer to the
    previous tick, as in lock step)."""
    armed = [r["tick"] for r in log["topics"].get("/control", []) if r["phase"] == "armed"]
    return runlog.command_age_ticks(log["topics"].get("/sensor", []), armed)


def slcan_realtime_run(seconds: float, tmp: Path, k: int) -> dict[str, Any]:
    """One ``twmr run s4b --slcan DEV --duration-s S --link-timeout-ticks 50`` against ``twmr
    virtual-robot s4b --link slcan --mode realtime`` (python-can's slcan across processes):
    the exit, the robot's failsafe ticks, missed ticks and command lateness from the log. The
    host's link timeout is the robot's watchdog (50 ticks) rather than the default 3 ticks:
    on this shared 2-core VM the two Python processes stall for more than 3 ms now and then,
    which is a property of the machine, not of the CAN link (the serial real-time figures
    above show the same)."""
    import numpy as np
    from twmr import vrobot

    record = tmp / f"slcan-rt-{k}.npz"
    log_path = tmp / f"slcan-rt-{k}.mcap"
    robot = subprocess.Popen(
        [sys.executable, "-m", "twmr.cli", "virtual-robot", "s4b", "--link", "slcan"]
        + ["--mode", "realtime", "--duration-s", str(seconds + 30), "--record", str(record)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert robot.stdout is not None
        _, device = robot.stdout.readline().split()
        run = subprocess.run(
            [sys.executable, "-m", "twmr.cli", "run", "s4b", "--slcan", device]
            + ["--duration-s", str(seconds), "--link-timeout-ticks", "50"]
            + ["--log", str(log_path)],
            capture_output=True,
            text=True,
            timeout=seconds + 120,
        )
    finally:
        robot.send_signal(signal.SIGTERM)
        robot.wait(60)
    rec = vrobot.read_record(record)
    log = _read_mcap_rows(log_path)
    late = command_lateness_ticks(log)
    link = log["topics"].get("/link", [{}])[-1]
    fs = int(np.count_nonzero(np.asarray(rec["status"]) & protocol.FAILSAFE_ACTIVE))
    return {
        "exit_status": run.returncode,
        "reason": log["metadata"].get("twmr.stop", {}).get("reason", "?"),
        "failsafe_ticks": fs,
        "armed_ticks": sum(1 for r in log["topics"].get("/control", []) if r["phase"] == "armed"),
        "missed_ticks": int(link.get("missed_ticks", 0)),
        "can_rejected": int(link.get("can_rejected", 0)),
        "command_late_ticks": _pcts(late) or {"p50": float("nan"), "p99": float("nan")},
    }


def _read_mcap_rows(path: Path) -> dict[str, Any]:
    """The topics' rows (decoded JSON) and the metadata of a run log, record by record (as
    ``tests/vr_helpers.read_mcap``)."""
    from mcap.records import Channel, Message, Metadata
    from mcap.stream_reader import StreamReader

    out: dict[str, Any] = {"topics": {}, "metadata": {}}
    channels: dict[int, str] = {}
    with path.open("rb") as fh:
        for rec in StreamReader(fh, skip_magic=False).records:
            if isinstance(rec, Channel):
                channels[rec.id] = rec.topic
            elif isinstance(rec, Message):
                out["topics"].setdefault(channels[rec.channel_id], []).append(json.loads(rec.data))
            elif isinstance(rec, Metadata):
                out["metadata"][rec.name] = dict(rec.metadata)
    return out


def slcan_realtime(runs: int, seconds: float, tmp: Path) -> dict[str, Any]:
    """``runs`` real-time runs of :func:`slcan_realtime_run`."""
    out = []
    for k in range(runs):
        print(f"  run {k + 1} of {runs}, {seconds:.0f} s ...", flush=True)
        out.append(slcan_realtime_run(seconds, tmp, k))
    return {"runs": out, "seconds": seconds}


# ------------------------------------------------------------------------------------
# 8. protocol overhead and link budget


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
    # the protocol's frames of a tick (ismc_proto's frame tables, through twmr._core)
    classic_bits, _ = can_bits_per_tick(False)
    fd_nom, fd_data = can_bits_per_tick(True)
    hb = can_classic_frame_bits(8) / HEARTBEAT_EVERY
    can: dict[str, Any] = {
        "classic_frames": protocol.CAN_CYCLE["classic"],
        "classic_frame_bits_worst": can_classic_frame_bits(8),
        "classic_bits_per_tick": classic_bits,
        "classic_bits_per_tick_busiest": sum(
            can_classic_frame_bits(int(f["len"])) for f in protocol.CAN_CYCLE["classic"]
        ),
        "classic_1M_load_at_1kHz": can_bus_load(1000, False, 1_000_000),
        "classic_1M_load_at_1kHz_with_heartbeat": (classic_bits + hb) * 1000 / 1e6,
        "classic_1M_hz_at_60pct": max_tick_rate_hz_can_layout(False, 1_000_000),
        "classic_1M_hz_at_100pct": max_tick_rate_hz_can_layout(False, 1_000_000, max_load=1.0),
        "fd_frames": protocol.CAN_CYCLE["fd"],
        "fd_bits_per_tick": [fd_nom, fd_data],
        "fd_1M_5M_tick_time_us": can_tick_time_s(True, 1_000_000, 5_000_000) * 1e6,
        "fd_1M_5M_load_at_1kHz": can_bus_load(1000, True, 1_000_000, 5_000_000),
        "fd_1M_5M_hz_at_60pct": max_tick_rate_hz_can_layout(True, 1_000_000, 5_000_000),
        "max_bus_load": protocol.CAN_MAX_BUS_LOAD,
        "old_split_layout_1M_hz": max_tick_rate_hz_can(8, 1_000_000),
    }
    return {"serial": serial, "can": can}


# ------------------------------------------------------------------------------------
# report

Row = tuple[str, str, str, str, str, str]


def verdict(ok: bool | None) -> str:
    return "-" if ok is None else ("PASS" if ok else "FAIL")


def _mb(b: float) -> str:
    return f"{b / 1e6:.1f} MB"


def build_rows(res: dict[str, Any]) -> list[Row]:
    """(figure, median, p99, unit, target, verdict) rows."""
    rows: list[Row] = []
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
        "py_can_encode_sensor": "bindings can_encode_message(sensor), 4 frames",
        "py_can_decode_sensor": "bindings CanDecoder.push x 4",
    }
    for key, label in names.items():
        st = res["bindings"][key]
        rows.append((label, f"{st['median']:.0f}", f"{st['p99']:.0f}", "ns/frame", "reported", "-"))

    # host CPU per tick
    cpu = res["host_cpu"]
    target = f"<= {HOST_CPU_TARGET_NS:.0f} ns"
    for key, label, tgt, ok in (
        ("before", "host CPU/tick before: FrameDecoder.feed + Host.on_sensor + encode", "", None),
        ("after_log", "host CPU/tick after: HostSession.feed, MCAP log on", target, cpu["met"]),
        ("after_nolog", "host CPU/tick: HostSession.feed, no log", "", None),
        ("loop", "  the bare Python for-loop (included in the three above)", "", None),
    ):
        st = cpu[key]
        rows.append(
            (label, f"{st['median']:.0f}", f"{st['p99']:.0f}", "ns/tick")
            + (tgt or "reported", verdict(ok))
        )
    rows.append(
        (
            "ratio host CPU/tick before / after (log on), p50 and p99",
            f"{cpu['ratio_before_after_p50']:.2f}",
            f"{cpu['ratio_before_after_p99']:.2f}",
            "x",
            "reported",
            "-",
        )
    )
    rh = res.get("rust_host")
    if rh:
        for key, label in (
            ("feed_serial_log", "Rust HostSession::feed_serial, MCAP log on"),
            ("feed_serial_nolog", "Rust HostSession::feed_serial, no log"),
            ("log_rows_json", "  Rust: serde_json of the 3 log rows of a tick"),
            ("log_rows_mcap", "  Rust: RunLog sensor + control + timing (JSON + MCAP)"),
        ):
            st = rh["figures"][key]["stats"]
            ok = st["median"] <= HOST_CPU_TARGET_NS if key == "feed_serial_log" else None
            rows.append(
                (label, f"{st['median']:.0f}", f"{st['p99']:.0f}", "ns/tick")
                + (target if ok is not None else "reported", verdict(ok))
            )
    rows.append(
        (
            "MCAP log size per tick (HostSession, armed)",
            f"{cpu['log_bytes_per_tick']:.0f}",
            "",
            "B/tick",
            "reported",
            "-",
        )
    )

    # pty round trips
    pty = res["pty"]
    st = pty["echo_host_driven"]
    rows.append(
        ("raw pty echo 56->15 B, host-driven (pyserial)", f"{st['median'] / 1e3:.1f}")
        + (f"{st['p99'] / 1e3:.1f}", f"us (max {st['max'] / 1e3:.0f})", "reported", "-")
    )
    for run in pty["robot_driven"]:
        rate = run["rate_hz"]
        tag = f"{rate:.0f} Hz" if rate else "back to back"
        for key, label in (
            ("echo", "raw echo (SerialPort reads + 15 B)"),
            ("session", "HostSession.feed via SerialPort"),
            ("legacy", "old runtime.Host via SerialMessageLink"),
        ):
            st = run[key]
            rows.append(
                (f"pty {tag}: {label}", f"{st['median'] / 1e3:.1f}", f"{st['p99'] / 1e3:.1f}")
                + (f"us (max {st['max'] / 1e3:.0f})", "reported", "-")
            )
        ok = run["ratio_p50"] <= REACTION_TARGET_RATIO and run["ratio_p99"] <= REACTION_TARGET_RATIO
        rows.append(
            (
                f"pty {tag}: ratio HostSession / echo, p50 and p99",
                f"{run['ratio_p50']:.2f}",
                f"{run['ratio_p99']:.2f}",
                "x",
                f"<= {REACTION_TARGET_RATIO}x both",
                verdict(ok),
            )
        )
        rows.append(
            (
                f"pty {tag}: ratio old Host / echo, p50 and p99",
                f"{run['ratio_legacy_p50']:.2f}",
                f"{run['ratio_legacy_p99']:.2f}",
                "x",
                "reported",
                "-",
            )
        )

    # the real-time run
    for key, tag in (("cli", "twmr run, field defaults"), ("tolerant", "FieldHost, tolerant")):
        rt = res["realtime"][key]
        lk = rt["link"]
        armed_s = rt.get("armed_s_logged", 0.0)
        ended = rt["stop"].get("reason", "?")
        rows.append(
            (
                f"real-time 1 kHz ({tag}): host missed ticks (/link)",
                f"{rt['missed_per_1e5']:.1f}",
                "",
                f"per 1e5 ticks ({lk.get('missed_ticks', 0)} of "
                f"{lk.get('sensors', 0) + lk.get('missed_ticks', 0)}); armed "
                f"{armed_s:.1f} of {rt['duration_s']:.0f} s, {ended}, "
                f"exit {rt['host_exit_status']}",
                "reported",
                "-",
            )
        )
        for k, label in (
            ("lateness_us_armed", "lateness, armed (/timing)"),
            ("lateness_us_armed_stepped_baseline", "  lateness vs the stepping MCU clock"),
            ("rx_to_tx_us_armed", "sensor read -> command written, armed"),
        ):
            pc = rt.get(k)
            if pc:
                rows.append(
                    (f"real-time ({key}): {label}", f"{pc['p50']:.1f}", f"{pc['p99']:.1f}")
                    + (f"us (max {pc['max']:.0f})", "reported", "-")
                )
        tk = rt.get("robot_ticker")
        if tk:
            rows.append(
                (
                    f"real-time ({key}): the robot's own missed deadlines",
                    f"{tk['missed_per_1e5']:.1f}",
                    "",
                    f"per 1e5 ticks ({tk['missed']}; clock lag "
                    f"{rt.get('mcu_clock_lag_ms', 0.0):.0f} ms); its lateness p50 "
                    f"{tk['lateness_p50_us']:.1f}, p99 {tk['lateness_p99_us']:.0f} us",
                    "reported",
                    "-",
                )
            )

    # the virtual robot's own ticker
    vt = res.get("vrobot_ticker")
    if vt:
        for key, label in (
            ("rust", "Rust ticker"),
            ("python", "old Python loop (--ticker python)"),
            ("rust_fifo", "Rust ticker, --rt-priority 10"),
        ):
            t = vt[key]
            if "error" in t:
                rows.append((f"vrobot tick lateness 1 kHz, {label}", "error", "", "", "", "-"))
                continue
            sched = "" if key != "rust_fifo" else f"; {t['ticker_sched']}"
            rows.append(
                (
                    f"vrobot tick lateness 1 kHz, {label}, no host",
                    f"{t['lateness_p50_us']:.2f}",
                    f"{t['lateness_p99_us']:.2f}",
                    f"us (max {t['lateness_max_us']:.0f}); missed {t['missed_per_1e5']:.1f} "
                    f"per 1e5 ({t['ticks_missed']} of {t['ticks_served'] + t['ticks_missed']})"
                    + sched,
                    "reported",
                    "-",
                )
            )
        rt = vt.get("ratio_python_rust")
        if rt:

            def fx(v: float | None) -> str:
                return "n/a" if v is None else f"{v:.2f}"

            rows.append(
                (
                    "vrobot tick lateness: ratio Python loop / Rust ticker, p50 and p99",
                    fx(rt["lateness_p50_us"]),
                    fx(rt["lateness_p99_us"]),
                    f"x (max {fx(rt['lateness_max_us'])}x, missed per 1e5 "
                    f"{fx(rt['missed_per_1e5'])}x)",
                    "reported",
                    "-",
                )
            )

    # memory
    for key, label in (
        ("in_process", "RSS growth, lock-step, robot in process (run_in_process)"),
        ("pty", "RSS growth, lock-step, host alone (robot subprocess, pty)"),
    ):
        m = res["rss"][key]
        rows.append(
            (
                f"{label}, {m['robot_s']:.0f} s",
                f"{m['growth_per_1e5_ticks_bytes'] / 1e3:.0f}",
                f"{m['slope_per_1e5_ticks_bytes'] / 1e3:.0f}",
                f"kB per 1e5 ticks ({_mb(m['rss_start_bytes'])} -> {_mb(m['rss_end_bytes'])}, "
                f"{m['host_messages_kept']} messages kept); p99 col: fitted slope",
                "~0",
                "-",
            )
        )
        if key == "in_process":
            rows.append(
                (
                    "  of which the robot's ground truth (68 B/tick, expected)",
                    f"{m['robot_truth_growth_per_1e5_ticks_bytes'] / 1e3:.0f}",
                    "",
                    "kB per 1e5 ticks",
                    "reported",
                    "-",
                )
            )
        rows.append(
            (
                f"  log file of that run ({m['armed_ticks']} armed ticks)",
                f"{m['log_bytes'] / 1e6:.1f}",
                f"{m['log_bytes_per_tick']:.0f} B/tick",
                "MB",
                "reported",
                "-",
            )
        )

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
    return rows + can_rows(res)


def can_rows(res: dict[str, Any]) -> list[Row]:
    """The CAN rows: the budget of the protocol's frames, slcan throughput and real time."""
    rows: list[Row] = []
    c = res["budget"]["can"]
    rows.append(
        (
            "CAN 1 Mbit/s classic: bus load at 1 kHz (cmd + 3 sensor frames + status/10)",
            f"{c['classic_1M_load_at_1kHz']:.1%}",
            f"{c['classic_bits_per_tick']:.1f} bit",
            "load",
            "<= 60 %",
            verdict(c["classic_1M_load_at_1kHz"] <= 0.6),
        )
    )
    rows.append(
        (
            "CAN 1 Mbit/s classic: highest tick rate at 60 % load (at 100 %)",
            f"{c['classic_1M_hz_at_60pct']:.0f}",
            f"({c['classic_1M_hz_at_100pct']:.0f})",
            "Hz",
            ">= 1000 Hz",
            verdict(c["classic_1M_hz_at_60pct"] >= 1000),
        )
    )
    rows.append(
        (
            "CAN FD 1/5 Mbit/s: bus load at 1 kHz (classic cmd + FD48 sensor)",
            f"{c['fd_1M_5M_load_at_1kHz']:.1%}",
            f"{c['fd_1M_5M_tick_time_us']:.1f} us",
            "load",
            "reported",
            "-",
        )
    )
    thr = res.get("slcan_throughput")
    if thr:
        for key in ("stock", "fast"):
            t = thr[key]
            rows.append(
                (
                    f"slcan host reader throughput, {key} (pty, another process sends)",
                    f"{t['frames_per_s']:.0f}",
                    f"({t['frames']} frames)",
                    "frames/s",
                    ">= 4000" if key == "fast" else "reported",
                    verdict(t["frames_per_s"] >= 4000) if key == "fast" else "-",
                )
            )
    srt = res.get("slcan_realtime")
    if srt:
        runs = srt["runs"]
        ok = [r for r in runs if r["exit_status"] == 0 and r["failsafe_ticks"] == 0]
        p99 = max((r["command_late_ticks"]["p99"] for r in runs), default=float("nan"))
        rows.append(
            (
                f"slcan real time 1 kHz S4b: runs without failsafe of {len(runs)} x "
                f"{srt['seconds']:.0f} s",
                f"{len(ok)}",
                f"(of {len(runs)})",
                "runs",
                "all",
                verdict(len(ok) == len(runs)),
            )
        )
        rows.append(
            (
                "slcan real time 1 kHz S4b: commands late, worst run's p99",
                f"{p99:.0f}",
                "",
                "ticks",
                "<= 2",
                verdict(p99 <= 2),
            )
        )
    return rows


def render(rows: list[Row]) -> str:
    head = ("figure", "median", "p99", "unit", "target", "")
    widths = [max(len(r[i]) for r in [head, *rows]) for i in range(6)]
    lines = []
    for r in [head, *rows]:
        cells = [r[0].ljust(widths[0])] + [r[i].rjust(widths[i]) for i in (1, 2)]
        cells += [r[i].ljust(widths[i]) for i in (3, 4, 5)]
        lines.append("  ".join(cells).rstrip())
    return "\n".join(lines)


def markdown(res: dict[str, Any], rows: list[Row]) -> str:
    m = res["machine"]
    loads = ", ".join(f"{k} {v}" for k, v in m["loadavg"].items())
    out = [
        "# twmr link benchmark results",
        "",
        f"Run {res['started']} on {m['platform']} ({m['cpus']} CPUs), Python {m['python']}, "
        f"{'quick' if res['quick'] else 'full'} mode, {res['wall_s']:.0f} s. Load average "
        f"(1, 5, 15 min) by section: {loads}. Timing never fails the run; tails describe "
        'this VM. See `benches/README.md`, "Link benchmarks".',
        "",
        "| figure | median | p99 | unit | target | |",
        "|---|---:|---:|---|---|---|",
    ]
    out += [f"| {' | '.join(r)} |" for r in rows]
    return "\n".join(out) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--quick", action="store_true", help="fewer samples, shorter runs (< 1 min)")
    p.add_argument(
        "--smoke",
        action="store_true",
        help="--quick with the shortest runs that still take every path (the test suite's "
        "check that the command works; its figures mean little)",
    )
    p.add_argument("-j", "--jobs", type=int, default=1, help="cargo -j (default 1)")
    p.add_argument("--no-rust", action="store_true", help="skip the Rust benches")
    p.add_argument("--out-dir", type=Path, default=ROOT / "benches")
    p.add_argument("--rss-child", choices=["in_process", "pty"], help=argparse.SUPPRESS)
    p.add_argument("--rss-s", type=float, default=20.0, help=argparse.SUPPRESS)
    p.add_argument("--rss-every-s", type=float, default=0.5, help=argparse.SUPPRESS)
    p.add_argument("--slcan-feed", type=int, help=argparse.SUPPRESS)
    p.add_argument(
        "--slcan-runs",
        type=int,
        help="real-time runs of S4b over slcan at 1 kHz (default 10, quick 2)",
    )
    p.add_argument(
        "--slcan-s", type=float, help="seconds of each slcan real-time run (default 30, quick 4)"
    )
    p.add_argument(
        "--only-can",
        action="store_true",
        help="only the CAN figures: budget, slcan throughput, slcan real time",
    )
    args = p.parse_args(argv)
    if args.slcan_feed:
        return slcan_feed_child(args.slcan_feed)
    if args.rss_child:
        # one RSS run in this fresh process (see rss_child); its JSON on the last line
        out = rss_run(
            robot_scenario(),
            args.rss_s,
            args.rss_child == "in_process",
            args.rss_every_s,
            args.out_dir,
        )
        print(json.dumps(out), flush=True)
        return 0
    smoke: bool = args.smoke
    quick: bool = args.quick or smoke
    runs = args.slcan_runs if args.slcan_runs is not None else (2 if quick else 10)
    run_s = args.slcan_s if args.slcan_s is not None else (4.0 if quick else 30.0)
    t_start = time.perf_counter()
    loads: dict[str, str] = {"start": loadavg()}
    res: dict[str, Any] = {
        "started": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "quick": quick,
        "machine": {
            "platform": platform.platform(),
            "python": platform.python_version(),
            "cpus": os.cpu_count(),
            "loadavg": loads,
        },
    }
    n_thr = 3000 if quick else 20000
    print(f"slcan reader throughput, {n_thr} frames, stock and fast ...", flush=True)
    res["slcan_throughput"] = {r: slcan_throughput(n_thr, r) for r in ("stock", "fast")}
    with tempfile.TemporaryDirectory() as tmp_name:
        print(f"slcan real time at 1 kHz, {runs} runs of {run_s:.0f} s ...", flush=True)
        res["slcan_realtime"] = slcan_realtime(runs, run_s, Path(tmp_name))
    loads["after_slcan"] = loadavg()
    if args.only_can:
        res["budget"] = link_budget()
        rows = can_rows(res)
        res["table"] = [list(r) for r in rows]
        print()
        print(render(rows))
        args.out_dir.mkdir(parents=True, exist_ok=True)
        (args.out_dir / "link_can_results.json").write_text(json.dumps(res, indent=2) + "\n")
        print(f"\nwrote {args.out_dir / 'link_can_results.json'}")
        return 0
    sc = robot_scenario()
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        if args.no_rust:
            res["rust"] = res["rust_host"] = None
        else:
            res["rust"] = run_rust("proto", [], quick, args.jobs, tmp)
            robot_json = tmp / "robot-s1.json"
            robot_json.write_text(sc.to_json())
            res["rust_host"] = run_rust(
                "host", ["--scenario", str(robot_json)], quick, args.jobs, tmp
            )
        loads["after_rust"] = loadavg()

        # recorded robot bytes (one twin run, used by every host figure below)
        cpu_ticks = (21 * 200) if quick else (61 * 500)
        n_b2b, warm_b2b = (1000, 100) if quick else (5000, 300)
        paced = {200: (100, 20), 500: (200, 20), 1000: (300, 30)}
        if not quick:
            paced = {200: (1500, 100), 500: (3000, 100), 1000: (5000, 100)}
        need = (n_b2b + warm_b2b) + sum(n + w for n, w in paced.values())
        ticks = record_ticks(sc, max(cpu_ticks, need) + 1000)
        frames = sensor_frames(ticks)
        sensor = next(m for _, m in _core.FrameDecoder().feed(frames[0]))
        assert sensor["type"] == "sensor"
        res["sensor_message"] = sensor

        print("bindings ...", flush=True)
        res["bindings"] = bench_bindings(sensor, quick)
        print("host CPU per tick ...", flush=True)
        res["host_cpu"] = bench_host_cpu(sc, ticks, quick, tmp)
        loads["after_host_cpu"] = loadavg()

        print("pty round trips ...", flush=True)
        pty: dict[str, Any] = {"echo_host_driven": stats(echo_host_driven(n_b2b, warm_b2b))}
        armed = ArmedSession(sc, tmp / "pty-session.mcap", real_clock=True)
        cursors = {
            "session": FrameCursor(frames, wrap=False),
            "echo": FrameCursor(frames, wrap=True),
            "legacy": FrameCursor(frames, wrap=True),
        }
        runs = [robot_driven(sc, armed, cursors, n_b2b, warm_b2b, 0.0, tmp)]
        for rate, (n, w) in paced.items():
            print(f"  at {rate} Hz, {n} per mode ...", flush=True)
            runs.append(robot_driven(sc, armed, cursors, n, w, float(rate), tmp))
        armed.session.finish_log()
        pty["robot_driven"] = runs
        res["pty"] = pty
        loads["after_pty"] = loadavg()

        rt_s = 1.5 if smoke else 3.0 if quick else 60.0
        print(f"real-time runs, {rt_s:.0f} s each ...", flush=True)
        res["realtime"] = {
            "cli": realtime_cli(rt_s, tmp),
            "tolerant": realtime_tolerant(rt_s, tmp),
        }
        loads["after_realtime"] = loadavg()

        tk_n = 1_000 if smoke else 5_000 if quick else 60_000
        print(f"virtual-robot tick lateness at 1 kHz, {tk_n} ticks a ticker ...", flush=True)
        res["vrobot_ticker"] = vrobot_tickers(tk_n, tmp)
        loads["after_vrobot_ticker"] = loadavg()

        rss_s, every = (4.0, 0.5) if smoke else (20.0, 0.5) if quick else (300.0, 2.0)
        print(f"RSS over {rss_s:.0f} s of lock-step robot time, twice ...", flush=True)
        res["rss"] = {
            "in_process": rss_child("in_process", rss_s, every, tmp),
            "pty": rss_child("pty", rss_s, every, tmp),
        }
        loads["after_rss"] = loadavg()

    ticks_ls, can_ticks = (1000, 300) if quick else (5000, 1000)
    print(f"lock-step, {ticks_ls} ticks ({can_ticks} over slcan) ...", flush=True)
    res["lockstep"] = {
        "serial": lockstep_subprocess("serial", ticks_ls),
        "slcan": lockstep_subprocess("slcan", can_ticks),
        "in_process": lockstep_local(ticks_ls, via_can=False),
        "in_process_can": lockstep_local(ticks_ls, via_can=True),
    }
    res["budget"] = link_budget()
    loads["end"] = loadavg()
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

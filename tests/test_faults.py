"""Tests of twmr.link.faults: the seeded fault injector for byte transports and CAN buses.

Rates are checked against the spec with a binomial 5-sigma band over 20 000 frames, measured
from what came out (not from the injector's own counters, which are checked against the same
measurement). Delays are checked on a simulated clock; the one real-clock test only asserts
lower bounds on elapsed time, which a slow machine cannot break.
"""

from __future__ import annotations

import dataclasses
import math
import random
import struct
import threading
import time
from collections import Counter, deque
from typing import Any

import pytest
from twmr import _core
from twmr.link import (
    CanFrame,
    FaultSpec,
    FaultyCanBus,
    FaultyTransport,
    SerialFaultStats,
    SerialLink,
    open_pty,
)

WAIT_S = 5.0  # generous upper bound for anything to arrive; never asserted as a duration
N_FRAMES = 20_000
FRAME_LEN = 56  # a Sensor frame on the wire, delimiter included


# --------------------------------------------------------------------------- helpers
class FakeClock:
    """A simulated monotonic clock [s]."""

    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t

    def advance(self, dt: float) -> None:
        self.t += dt


class MemoryTransport:
    """An in-memory byte transport: ``write`` appends to :attr:`sent`, reads take from
    :attr:`incoming`; a read that waits advances the simulated clock by its timeout."""

    def __init__(self, clock: FakeClock | None = None) -> None:
        self.sent = bytearray()
        self.incoming = bytearray()
        self.clock = clock
        self.is_open = True

    def write(self, data: bytes) -> None:
        self.sent += data

    def read_available(self, max_bytes: int = 4096) -> bytes:
        out = bytes(self.incoming[:max_bytes])
        del self.incoming[:max_bytes]
        return out

    def read(self, n: int, timeout_s: float | None = None) -> bytes:
        out = self.read_available(n)
        if len(out) < n and self.clock is not None and timeout_s:
            self.clock.advance(timeout_s)
        return out

    def close(self) -> None:
        self.is_open = False


class MemoryBus:
    """An in-memory CAN bus: ``send_frame`` appends to :attr:`sent`, ``recv`` pops
    :attr:`incoming`; a recv that waits advances the simulated clock by its timeout."""

    def __init__(self, clock: FakeClock | None = None) -> None:
        self.sent: list[CanFrame] = []
        self.incoming: deque[CanFrame] = deque()
        self.clock = clock
        self.closed = False

    def send_frame(self, frame: CanFrame) -> None:
        self.sent.append(frame)

    def recv(self, timeout_s: float | None = 0.0) -> CanFrame | None:
        if self.incoming:
            return self.incoming.popleft()
        if self.clock is not None and timeout_s:
            self.clock.advance(timeout_s)
        return None

    def close(self) -> None:
        self.closed = True


def numbered_frames(n: int, length: int = FRAME_LEN) -> list[bytes]:
    """``n`` frames of ``length`` bytes, delimiter included; frame ``i`` is ASCII ``i`` padded
    with ``x`` (no 0x00 inside)."""
    return [f"{i:08d}".encode().ljust(length - 1, b"x") + b"\x00" for i in range(n)]


def random_frames(n: int, seed: int, length: int = FRAME_LEN) -> list[bytes]:
    rng = random.Random(seed)
    return [bytes(rng.randrange(1, 256) for _ in range(length - 1)) + b"\x00" for _ in range(n)]


def split_frames(stream: bytes) -> list[bytes]:
    """The 0x00-terminated frames of ``stream`` (a trailing partial frame is an error)."""
    parts = stream.split(b"\x00")
    assert parts[-1] == b"", "stream ends inside a frame"
    return [p + b"\x00" for p in parts[:-1]]


def assert_binomial(observed: int, n: int, p: float, what: str) -> None:
    """``observed`` successes out of ``n`` are within 5 sigma of ``n p``."""
    mean = n * p
    band = 5.0 * math.sqrt(n * p * (1.0 - p))
    assert abs(observed - mean) <= band, (
        f"{what}: {observed} of {n}, expected {mean:.1f} +- {band:.1f} (5 sigma)"
    )


def tx_run(
    frames: list[bytes], spec: FaultSpec, chunks: list[int] | None = None
) -> tuple[bytes, SerialFaultStats]:
    """Write ``frames`` through a tx-faulted transport (in ``chunks`` of these sizes, cycled,
    or one write per frame) on a simulated clock stepping 1 ms per write; then drain.
    Returns what came out and the injector's counts."""
    clock = FakeClock()
    inner = MemoryTransport(clock)
    ft = FaultyTransport(inner, spec, ("tx",), clock=clock)
    data = b"".join(frames)
    if chunks is None:
        pieces = frames
    else:
        pieces, pos, k = [], 0, 0
        while pos < len(data):
            pieces.append(data[pos : pos + chunks[k % len(chunks)]])
            pos += chunks[k % len(chunks)]
            k += 1
    for piece in pieces:
        ft.write(piece)
        clock.advance(0.001)
    clock.advance(10.0)
    ft.poll()
    return bytes(inner.sent), ft.stats["tx"]


def through_tx(frames: list[bytes], spec: FaultSpec, chunks: list[int] | None = None) -> bytes:
    return tx_run(frames, spec, chunks)[0]


def through_rx(frames: list[bytes], spec: FaultSpec, chunks: list[int]) -> bytes:
    """Receive ``frames`` through an rx-faulted transport, arriving in ``chunks`` of these
    sizes (cycled), on a simulated clock stepping 1 ms per chunk; then drain."""
    clock = FakeClock()
    inner = MemoryTransport(clock)
    ft = FaultyTransport(inner, spec, ("rx",), clock=clock)
    data = b"".join(frames)
    got = bytearray()
    pos, k = 0, 0
    while pos < len(data):
        size = chunks[k % len(chunks)]
        inner.incoming += data[pos : pos + size]
        pos, k = pos + size, k + 1
        got += ft.read_available(7)  # small reads: the caller's chunking varies too
        clock.advance(0.001)
    clock.advance(10.0)
    while out := ft.read_available():
        got += out
    return bytes(got)


# --------------------------------------------------------------------------- FaultSpec
def test_fault_spec_parse_any_subset_in_any_order() -> None:
    full = FaultSpec.parse("ber=1e-2,drop=0.05,dup=0.01,delay_ms=2,jitter_ms=1,seed=7")
    assert full == FaultSpec(
        byte_error_rate=0.01,
        frame_drop_rate=0.05,
        duplicate_rate=0.01,
        delay_s=0.002,
        jitter_s=0.001,
        seed=7,
    )
    assert FaultSpec.parse(" seed = 3 , drop=0.5 ") == FaultSpec(frame_drop_rate=0.5, seed=3)
    assert FaultSpec.parse("jitter_ms=0.5") == FaultSpec(jitter_s=0.0005)
    assert FaultSpec.parse("") == FaultSpec()
    assert FaultSpec.parse("").is_null
    assert not FaultSpec.parse("delay_ms=1").is_null


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("ber", r"'ber' is not key=value"),
        ("ber=0.1,,drop=0.1", r"'' is not key=value"),
        (
            "loss=0.1",
            r"unknown key 'loss'; allowed keys: ber, drop, dup, delay_ms, jitter_ms, seed",
        ),
        ("drop=0.1,drop=0.2", r"key 'drop' given twice"),
        ("drop=abc", r"drop='abc' is not a number"),
        ("seed=1.5", r"seed='1.5' is not an integer"),
        ("ber=2", r"byte_error_rate must be a probability in \[0, 1\], got 2.0"),
        ("dup=-0.1", r"duplicate_rate must be a probability in \[0, 1\], got -0.1"),
        ("drop=nan", r"frame_drop_rate must be a probability in \[0, 1\], got nan"),
        ("delay_ms=-1", r"delay_s must be a finite time >= 0 s, got -0.001"),
        ("jitter_ms=inf", r"jitter_s must be a finite time >= 0 s, got inf"),
    ],
)
def test_fault_spec_parse_refuses_bad_text(text: str, match: str) -> None:
    with pytest.raises(ValueError, match=match) as e:
        FaultSpec.parse(text)
    assert repr(text) in str(e.value)  # the whole spec is named too


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"byte_error_rate": 1.5}, r"byte_error_rate .* \[0, 1\], got 1.5"),
        ({"frame_drop_rate": -1e-9}, r"frame_drop_rate .* \[0, 1\], got -1e-09"),
        ({"duplicate_rate": float("nan")}, r"duplicate_rate .* \[0, 1\], got nan"),
        ({"delay_s": -0.5}, r"delay_s must be a finite time >= 0 s, got -0.5"),
        ({"jitter_s": float("inf")}, r"jitter_s must be a finite time >= 0 s, got inf"),
        ({"delay_s": "1"}, r"delay_s must be a number, got '1'"),
        ({"seed": 1.0}, r"seed must be an integer, got 1.0"),
    ],
)
def test_fault_spec_validation_names_field_value_and_range(
    kwargs: dict[str, Any], match: str
) -> None:
    with pytest.raises(ValueError, match=match):
        FaultSpec(**kwargs)
    assert FaultSpec(byte_error_rate=1.0, frame_drop_rate=0.0).byte_error_rate == 1.0


# --------------------------------------------------------------------------- byte transport
def test_drop_and_duplicate_rates_within_5_sigma() -> None:
    spec = FaultSpec(frame_drop_rate=0.05, duplicate_rate=0.02, seed=11)
    frames = numbered_frames(N_FRAMES)
    clock = FakeClock()
    inner = MemoryTransport(clock)
    ft = FaultyTransport(inner, spec, ("tx",), clock=clock)
    for f in frames:
        ft.write(f)
    out = split_frames(bytes(inner.sent))
    assert all(f == frames[int(f[:8])] for f in out)  # whole frames only, none altered
    idx = [int(f[:8]) for f in out]
    assert idx == sorted(idx)  # order kept; a duplicate follows its original
    counts = Counter(idx)
    assert max(counts.values()) == 2
    dropped = N_FRAMES - len(counts)
    duplicated = sum(1 for c in counts.values() if c == 2)
    assert_binomial(dropped, N_FRAMES, spec.frame_drop_rate, "dropped")
    assert_binomial(duplicated, N_FRAMES - dropped, spec.duplicate_rate, "duplicated")
    st = ft.stats["tx"]
    assert (st.frames, st.dropped, st.duplicated) == (N_FRAMES, dropped, duplicated)
    assert (st.corrupted, st.bytes_corrupted, st.delayed) == (0, 0, 0)
    assert st.delivered == len(out)


def test_byte_corruption_rates_within_5_sigma_and_hits_delimiters() -> None:
    ber = 1e-2
    spec = FaultSpec(byte_error_rate=ber, seed=5)
    frames = random_frames(N_FRAMES, seed=1)
    sent = b"".join(frames)
    got, st = tx_run(frames, spec)
    assert len(got) == len(sent)  # corruption keeps lengths; nothing dropped or added
    masks = [a ^ b for a, b in zip(sent, got, strict=True) if a != b]
    frame_hits = sum(
        got[i : i + FRAME_LEN] != sent[i : i + FRAME_LEN] for i in range(0, len(sent), FRAME_LEN)
    )
    delim_hit = sum(1 for a, b in zip(sent, got, strict=True) if a == 0 and b != 0)
    delim_made = sum(1 for a, b in zip(sent, got, strict=True) if a != 0 and b == 0)
    assert_binomial(len(masks), len(sent), ber, "bytes corrupted")
    assert_binomial(frame_hits, N_FRAMES, 1.0 - (1.0 - ber) ** FRAME_LEN, "frames corrupted")
    assert_binomial(delim_hit, N_FRAMES, ber, "delimiters corrupted")
    assert delim_hit > 0 and delim_made > 0  # corruption acts after framing
    assert set(masks) == set(range(1, 256))  # ~44 draws per mask expected: all non-zero masks
    assert st.bytes_corrupted == len(masks)
    assert st.corrupted == frame_hits
    assert st.delimiters_corrupted == delim_hit
    assert st.delimiters_created == delim_made


FULL = FaultSpec(
    byte_error_rate=3e-3, frame_drop_rate=0.05, duplicate_rate=0.03, delay_s=0.004, jitter_s=0.01
)


@pytest.mark.parametrize("direction", ["rx", "tx"])
def test_same_seed_same_bytes_whatever_the_chunking_other_seed_differs(direction: str) -> None:
    frames = numbered_frames(3000)
    spec = dataclasses.replace(FULL, seed=42)
    run: Any = through_rx if direction == "rx" else through_tx
    a = run(frames, spec, [56])
    b = run(frames, spec, [1, 7, 300, 13, 56, 2])
    assert a == b
    assert a != b"".join(frames)
    c = run(frames, dataclasses.replace(FULL, seed=43), [56])
    assert c != a


def test_rx_and_tx_draw_from_different_generators() -> None:
    frames = numbered_frames(2000)
    spec = FaultSpec(byte_error_rate=1e-2, frame_drop_rate=0.1, seed=9)
    assert through_rx(frames, spec, [56]) != through_tx(frames, spec, [56])


@pytest.mark.parametrize("directions", [("rx", "tx"), ("rx",), ("tx",), ()])
def test_zero_spec_is_a_byte_identical_pass_through(directions: tuple[str, ...]) -> None:
    rng = random.Random(3)
    # many 0x00 (empty and short frames too), ending on a delimiter
    data = bytes(rng.choice((0, 0, rng.randrange(256))) for _ in range(20_000)) + b"\x00"
    inner = MemoryTransport()
    ft = FaultyTransport(inner, FaultSpec(seed=1), directions)
    inner.incoming += data
    got = bytearray()
    pos = 0
    while pos < len(data):
        n = rng.randint(1, 500)
        ft.write(data[pos : pos + n])
        got += ft.read_available(rng.randint(1, 500))
        pos += n
    while out := ft.read_available():
        got += out
    assert bytes(inner.sent) == data
    assert bytes(got) == data
    assert set(ft.stats) == set(directions)
    for st in ft.stats.values():
        assert st.frames == data.count(0)
        assert (st.dropped, st.duplicated, st.corrupted, st.bytes_corrupted, st.delayed) == (
            0,
            0,
            0,
            0,
            0,
        )


def test_partial_frames_wait_for_their_delimiter_and_long_runs_pass_as_units() -> None:
    inner = MemoryTransport()
    ft = FaultyTransport(inner, FaultSpec(), ("tx",), max_frame_bytes=100)
    ft.write(b"\x01\x02")
    assert inner.sent == b""  # not a frame yet
    ft.write(b"\x03\x00\x04")
    assert inner.sent == b"\x01\x02\x03\x00"
    ft.write(b"\x05" * 250)  # no delimiter: passed on 100 bytes at a time
    assert inner.sent == b"\x01\x02\x03\x00\x04" + b"\x05" * 199
    assert ft.stats["tx"].frames == 3
    ft.write(b"\x00")
    assert inner.sent == b"\x01\x02\x03\x00\x04" + b"\x05" * 250 + b"\x00"


def test_a_direction_not_selected_is_untouched_and_unframed() -> None:
    inner = MemoryTransport()
    ft = FaultyTransport(inner, FaultSpec(byte_error_rate=1.0, frame_drop_rate=0.5), "tx")
    inner.incoming += b"\x11\x22\x00\x33"  # a frame and a partial one
    assert ft.read_available() == b"\x11\x22\x00\x33"
    inner.incoming += b"\x44\x55"
    assert ft.read(5, timeout_s=0.0) == b"\x44\x55"
    assert list(ft.stats) == ["tx"]
    with pytest.raises(ValueError, match="unknown direction 'both'"):
        FaultyTransport(inner, FaultSpec(), ("rx", "both"))


def test_is_open_and_context_manager_follow_the_inner_transport() -> None:
    inner = MemoryTransport()
    with FaultyTransport(inner, FaultSpec()) as ft:
        assert ft.is_open
    assert not inner.is_open
    assert not ft.is_open

    class Bare:
        def write(self, data: bytes) -> None: ...
        def read_available(self, max_bytes: int = 4096) -> bytes:
            return b""

        def read(self, n: int, timeout_s: float | None = None) -> bytes:
            return b""

        def close(self) -> None: ...

    assert not hasattr(FaultyTransport(Bare(), FaultSpec()), "is_open")


# --------------------------------------------------------------------------- delays
@pytest.mark.parametrize("release", ["write", "poll", "read_available", "read"])
def test_delayed_tx_frame_leaves_at_its_time_on_any_call(release: str) -> None:
    clock = FakeClock()
    inner = MemoryTransport()  # reads do not move the clock here
    ft = FaultyTransport(inner, FaultSpec(delay_s=0.02), ("tx",), clock=clock)
    ft.write(b"\x01\x02\x00")
    calls = {
        "write": lambda: ft.write(b""),
        "poll": ft.poll,
        "read_available": ft.read_available,
        "read": lambda: ft.read(1, 0.0),
    }
    clock.advance(0.0199)
    calls[release]()
    assert inner.sent == b""
    clock.advance(0.0001)
    calls[release]()
    assert inner.sent == b"\x01\x02\x00"
    assert ft.stats["tx"].delayed == 1


def test_delayed_rx_frame_is_readable_at_its_time_and_read_waits_just_that_long() -> None:
    clock = FakeClock()
    inner = MemoryTransport(clock)
    ft = FaultyTransport(inner, FaultSpec(delay_s=0.02), ("rx",), clock=clock)
    frame = numbered_frames(1)[0]
    inner.incoming += frame
    assert ft.read_available() == b""
    clock.advance(0.0199)
    assert ft.read_available() == b""
    got = ft.read(FRAME_LEN, timeout_s=1.0)  # waits in the inner read until it is due
    assert got == frame
    assert clock.t == pytest.approx(0.02)


def test_jitter_keeps_order_and_holds_each_frame_within_delay_plus_jitter() -> None:
    delay, jitter, step = 0.01, 0.005, 1e-4
    clock = FakeClock()
    inner = MemoryTransport()
    ft = FaultyTransport(inner, FaultSpec(delay_s=delay, jitter_s=jitter, seed=2), clock=clock)
    frames = numbered_frames(200)
    written: dict[int, float] = {}
    arrived: dict[int, float] = {}
    for k in range(int(0.3 / step)):
        if k % 10 == 0 and k // 10 < len(frames):  # one frame per ms
            written[k // 10] = clock.t
            ft.write(frames[k // 10])
        ft.poll()
        for f in split_frames(bytes(inner.sent)):
            arrived.setdefault(int(f[:8]), clock.t)
        clock.advance(step)
    assert bytes(inner.sent) == b"".join(frames)  # all out, in order
    held = [arrived[i] - written[i] for i in range(len(frames))]
    assert min(held) >= delay - 1e-9
    assert max(held) <= delay + jitter + step + 1e-9
    assert max(held) - min(held) > jitter / 2  # the jitter is there
    assert ft.stats["tx"].delayed == len(frames)


@pytest.mark.parametrize("direction", ["rx", "tx"])
def test_delay_on_a_real_pty_is_never_shorter_than_delay_s(direction: str) -> None:
    delay = 0.02
    frames = numbered_frames(5)
    with open_pty() as pty, SerialLink(pty.device, timeout_s=0.001) as link:
        ft = FaultyTransport(link, FaultSpec(delay_s=delay), (direction,))
        for frame in frames:
            t0 = time.monotonic()
            got = bytearray()
            if direction == "rx":
                pty.write(frame)
            else:
                ft.write(frame)
            deadline = t0 + WAIT_S
            while len(got) < len(frame) and time.monotonic() < deadline:
                if direction == "rx":
                    chunk = ft.read(len(frame) - len(got), 0.005)
                else:
                    ft.poll()
                    chunk = pty.read()
                if chunk and not got:
                    assert time.monotonic() - t0 >= delay  # a load spike only adds time
                got += chunk
            assert bytes(got) == frame


# --------------------------------------------------------------------------- real decoder
def _sensor(i: int) -> dict[str, Any]:
    return {
        "type": "sensor",
        "tick": i,
        "timestamp_us": 1000 * i,
        "encoders": [i, -3 * i],
        "gyro": [0.001 * i, -0.5, 0.25],
        "accel": [0.1, 0.0, 9.81],
        "battery_mv": 12_000 + i % 100,
        "status": 3,
        "faults": 0,
        "cmd_age": i % 7,
        "refused_cmds": i & 0xFF,
    }


@pytest.mark.parametrize("direction", ["rx", "tx"])
def test_real_decoder_over_a_pty_accepts_no_corrupted_frame(direction: str) -> None:
    """5 000 Sensor frames at ber=1e-2, drop=0.05 through a real pty.

    Bounds on the decoder's counters (PROTOCOL.md receiver rules), with D copies delivered,
    C of them corrupted, M delimiters corrupted and Z zeros created by corruption:

    * each copy is one 0x00-terminated segment; a created zero splits a copy (+1 segment), a
      corrupted delimiter merges a copy with the next (-1 segment; the last copy's stays
      unterminated and is never judged);
    * the decoder counts exactly one error per non-empty bad segment (crc, framing, payload or
      overrun), and a clean segment is accepted;
    * so errors E: C - M <= E <= C + Z; and frames_ok K: D - C - M <= K <= D - C (a corrupted
      copy is never accepted; a corrupted delimiter can take the clean copy after it along).
    """
    n = 5000
    spec = FaultSpec(byte_error_rate=1e-2, frame_drop_rate=0.05, seed=3)
    wire = [_core.encode_frame(_sensor(i), i & 0xFF) for i in range(n)]
    assert all(len(f) == FRAME_LEN for f in wire)
    clean = _core.FrameDecoder().feed(b"".join(wire))
    originals = {m["tick"]: (seq, m) for seq, m in clean}  # as f32 round-trips them
    assert len(originals) == n

    dec = _core.FrameDecoder()
    decoded: list[tuple[int, dict[str, Any]]] = []
    with open_pty() as pty, SerialLink(pty.device, timeout_s=0.001) as link:
        ft = FaultyTransport(link, spec, (direction,))
        deadline = time.monotonic() + 60.0
        if direction == "rx":
            writer = threading.Thread(target=pty.write, args=(b"".join(wire), 60.0))
            writer.start()
            while time.monotonic() < deadline:
                data = ft.read_available()
                if data:
                    decoded += dec.feed(data)
                elif ft.stats["rx"].frames == n:
                    break
                else:
                    decoded += dec.feed(ft.read(1, 0.01))
            writer.join(WAIT_S)
        else:
            writer = threading.Thread(target=lambda: [ft.write(f) for f in wire])
            writer.start()
            received = 0
            while time.monotonic() < deadline:
                if not writer.is_alive() and received == FRAME_LEN * ft.stats["tx"].delivered:
                    break
                if pty.wait_readable(0.01):
                    data = pty.read(65536)
                    received += len(data)
                    decoded += dec.feed(data)
            writer.join(WAIT_S)
        st = ft.stats[direction]

    assert st.frames == n
    for seq, msg in decoded:
        assert originals.get(msg["tick"]) == (seq, msg)  # only intact originals come out
    assert max(Counter(m["tick"] for _, m in decoded).values()) == 1  # no duplicates asked

    ds = dec.stats()
    errors = ds["crc_errors"] + ds["framing_errors"] + ds["payload_errors"] + ds["overruns"]
    d, c = st.delivered, st.corrupted
    m, z = st.delimiters_corrupted, st.delimiters_created
    assert ds["frames_ok"] == len(decoded)
    assert errors > 0 and ds["crc_errors"] > 0 and ds["framing_errors"] + ds["overruns"] > 0
    assert c - m <= errors <= c + z
    assert d - c - m <= ds["frames_ok"] <= d - c
    assert_binomial(st.dropped, n, spec.frame_drop_rate, "dropped")


# --------------------------------------------------------------------------- CAN
def _can_frames(n: int) -> list[CanFrame]:
    return [CanFrame(0x100 + i % 0x600, struct.pack("<Q", i)) for i in range(n)]


def test_can_drop_and_duplicate_rates_within_5_sigma() -> None:
    spec = FaultSpec(frame_drop_rate=0.05, duplicate_rate=0.02, seed=21)
    frames = _can_frames(N_FRAMES)
    bus = MemoryBus()
    fb = FaultyCanBus(bus, spec, ("tx",))
    for f in frames:
        fb.send_frame(f)
    assert all(f == frames[struct.unpack("<Q", f.data)[0]] for f in bus.sent)
    idx = [struct.unpack("<Q", f.data)[0] for f in bus.sent]
    assert idx == sorted(idx)
    counts = Counter(idx)
    assert max(counts.values()) == 2
    dropped = N_FRAMES - len(counts)
    duplicated = sum(1 for c in counts.values() if c == 2)
    assert_binomial(dropped, N_FRAMES, spec.frame_drop_rate, "dropped")
    assert_binomial(duplicated, N_FRAMES - dropped, spec.duplicate_rate, "duplicated")
    st = fb.stats["tx"]
    assert (st.frames, st.dropped, st.duplicated, st.corrupted) == (
        N_FRAMES,
        dropped,
        duplicated,
        0,
    )


def test_can_corruption_rates_within_5_sigma_on_data_and_id() -> None:
    ber = 2e-2
    spec = FaultSpec(byte_error_rate=ber, seed=4)
    frames = _can_frames(N_FRAMES)
    bus = MemoryBus()
    fb = FaultyCanBus(bus, spec, ("rx",))
    bus.incoming.extend(frames)
    got = []
    while (f := fb.recv(0.0)) is not None:
        got.append(f)
    assert len(got) == N_FRAMES
    data_hits = id_lo = id_hi = frame_hits = 0
    for a, b in zip(frames, got, strict=True):
        assert not b.is_extended and len(b.data) == 8  # id kind and length are kept
        x = a.arbitration_id ^ b.arbitration_id
        id_lo += (x & 0xFF) != 0
        id_hi += (x >> 8) != 0
        data_hits += sum(p != q for p, q in zip(a.data, b.data, strict=True))
        frame_hits += a != b
    assert_binomial(id_lo, N_FRAMES, ber, "id low bytes corrupted")
    assert_binomial(id_hi, N_FRAMES, ber, "id high bytes (bits 8-10) corrupted")
    assert_binomial(data_hits, 8 * N_FRAMES, ber, "data bytes corrupted")
    assert_binomial(frame_hits, N_FRAMES, 1.0 - (1.0 - ber) ** 10, "frames corrupted")
    st = fb.stats["rx"]
    assert st.bytes_corrupted == id_lo + id_hi + data_hits
    assert st.corrupted == frame_hits


@pytest.mark.parametrize("extended", [False, True])
def test_can_corruption_at_ber_1_changes_every_byte_and_keeps_ids_valid(extended: bool) -> None:
    arb = 0x1ABCDEF0 if extended else 0x5A5
    frame = CanFrame(arb, bytes(range(8)), is_extended=extended)
    bus = MemoryBus()
    fb = FaultyCanBus(bus, FaultSpec(byte_error_rate=1.0, seed=6), "tx")
    for _ in range(500):
        fb.send_frame(frame)
    nbytes = 4 if extended else 2
    for out in bus.sent:  # CanFrame itself refuses an id outside its 11 or 29 bits
        x = out.arbitration_id ^ arb
        assert all((x >> (8 * k)) & 0xFF for k in range(nbytes))
        assert all(p != q for p, q in zip(out.data, frame.data, strict=True))
        assert out.is_extended == extended
    assert fb.stats["tx"].bytes_corrupted == 500 * (8 + nbytes)


def _can_run(spec: FaultSpec, n: int = 3000) -> list[CanFrame]:
    clock = FakeClock()
    bus = MemoryBus(clock)
    fb = FaultyCanBus(bus, spec, ("rx", "tx"), clock=clock)
    out = []
    for f in _can_frames(n):
        bus.incoming.append(f)
        while (g := fb.recv(0.0)) is not None:
            out.append(g)
        clock.advance(0.001)
    clock.advance(10.0)
    while (g := fb.recv(0.0)) is not None:
        out.append(g)
    return out


def test_can_same_seed_same_frames_other_seed_differs() -> None:
    a = _can_run(dataclasses.replace(FULL, byte_error_rate=0.02, seed=8))
    b = _can_run(dataclasses.replace(FULL, byte_error_rate=0.02, seed=8))
    c = _can_run(dataclasses.replace(FULL, byte_error_rate=0.02, seed=9))
    assert a == b
    assert a != c
    assert a != _can_frames(3000)


def test_can_delay_recv_waits_until_due_and_tx_leaves_on_recv() -> None:
    clock = FakeClock()
    bus = MemoryBus(clock)
    fb = FaultyCanBus(bus, FaultSpec(delay_s=0.02), clock=clock)
    frame = CanFrame(0x123, b"\x01\x02")
    bus.incoming.append(frame)
    assert fb.recv(0.0) is None
    assert fb.recv(0.01) is None
    assert clock.t == pytest.approx(0.01)
    assert fb.recv(1.0) == frame  # waits in the inner recv until it is due
    assert clock.t == pytest.approx(0.02)
    fb.send_frame(frame)
    assert bus.sent == []
    clock.advance(0.0199)
    assert fb.recv(0.0) is None and bus.sent == []
    clock.advance(0.0001)
    assert fb.recv(0.0) is None and bus.sent == [frame]
    assert (fb.stats["rx"].delayed, fb.stats["tx"].delayed) == (1, 1)
    with fb:
        pass
    assert bus.closed

"""The bulk slcan reader (``twmr.link.slcan_fast.FastSlcanBus``) against the project's slcan
adapter on a pty (``SlcanServer``) and against python-can's own ``slcan`` interface: the same
opening commands, the same frames received, the same lines sent."""

from __future__ import annotations

import os
import select
import threading
import time

import can
import pytest
from twmr.link import CanFrame, CanLink, SlcanServer, encode_slcan_line, open_pty
from twmr.link.slcan_fast import FastSlcanBus, parse_slcan_line, slcan_line

#: runs a robot against a real-time clock, or waits on one (the `realtime` marker, conftest.py)
pytestmark = pytest.mark.realtime

WAIT_S = 5.0  # generous upper bound for anything to arrive; never asserted as a duration

#: Frames of every kind the adapter sends to a host: classic 11- and 29-bit ids, empty and
#: full, CAN FD with and without bit-rate switch, FD lengths above 8.
FRAMES = [
    CanFrame(0x123, bytes.fromhex("abcd")),
    CanFrame(0x7FF, bytes(range(8))),
    CanFrame(0x000, b""),
    CanFrame(0x1ABCDEF0, bytes.fromhex("0102030405"), is_extended=True),
    CanFrame(0x121, bytes(range(48)), is_fd=True, bitrate_switch=True),
    CanFrame(0x122, bytes(range(12)), is_fd=True),
    CanFrame(0x1FFFFFFF, bytes(64), is_extended=True, is_fd=True, bitrate_switch=True),
]


def _key(m: can.Message) -> tuple[int, bytes, bool, bool, bool, bool]:
    return (
        m.arbitration_id,
        bytes(m.data),
        bool(m.is_extended_id),
        bool(m.is_fd),
        bool(m.bitrate_switch),
        bool(m.is_remote_frame),
    )


def _want(f: CanFrame) -> tuple[int, bytes, bool, bool, bool, bool]:
    return (f.arbitration_id, f.data, f.is_extended, f.is_fd, f.bitrate_switch, False)


def _serve_open(server: SlcanServer) -> None:
    deadline = time.monotonic() + WAIT_S
    while not server.is_open and time.monotonic() < deadline:
        server.poll(0.01)
    assert server.is_open


def _receive(bus: can.BusABC, n: int) -> list[can.Message]:
    got: list[can.Message] = []
    deadline = time.monotonic() + WAIT_S
    while len(got) < n and time.monotonic() < deadline:
        m = bus.recv(0.1)
        if m is not None:
            got.append(m)
    return got


def _send_all(server: SlcanServer, frames: list[CanFrame]) -> None:
    for f in frames:
        server.send(f)


def _open(reader: str, device: str, **kw: object) -> can.BusABC:
    if reader == "fast":
        return FastSlcanBus(device, bitrate=1_000_000, sleep_after_open=0, **kw)
    return can.Bus(interface="slcan", channel=device, bitrate=1_000_000, sleep_after_open=0, **kw)


@pytest.mark.parametrize("reader", ["fast", "stock"])
def test_both_readers_receive_the_same_frames_from_the_adapter(reader: str) -> None:
    with open_pty() as pty:
        server = SlcanServer(pty.master_fd)
        bus = _open(reader, pty.device)
        try:
            _serve_open(server)
            assert server.bitrate == 1_000_000
            # the host sends too: the adapter's z/Z acknowledgements are not frames
            bus.send(can.Message(arbitration_id=0x120, data=bytes(8), is_extended_id=False))
            bus.send(can.Message(arbitration_id=0x12345, data=b"\x01", is_extended_id=True))
            for f in FRAMES:
                assert server.send(f)
            got = _receive(bus, len(FRAMES))
            assert [_key(m) for m in got] == [_want(f) for f in FRAMES]
            deadline = time.monotonic() + WAIT_S
            sent: list[CanFrame] = []
            while len(sent) < 2 and time.monotonic() < deadline:
                sent += server.poll(0.05)
            assert sent == [
                CanFrame(0x120, bytes(8)),
                CanFrame(0x12345, b"\x01", is_extended=True),
            ]
            assert bus.recv(0.05) is None
        finally:
            bus.shutdown()


def test_the_fast_reader_counts_acks_bells_and_bad_lines_and_resynchronises() -> None:
    with open_pty() as pty:
        bus = FastSlcanBus(pty.device, bitrate=500_000, data_bitrate=5_000_000, sleep_after_open=0)
        try:
            # what it sent on opening, as python-can does: close, bit rates, open
            opening = b""
            deadline = time.monotonic() + WAIT_S
            while not opening.endswith(b"O\r") and time.monotonic() < deadline:
                if select.select([pty.master_fd], [], [], 0.05)[0]:
                    opening += os.read(pty.master_fd, 256)
            assert opening == b"C\rS6\rY5\rO\r"
            # a line split over two writes, an ack, a BELL, bad lines, a timestamped frame,
            # a remote frame, then a good frame: every good line comes through, in order
            chunks = [
                b"z\rt12",
                b"32ABCD\r\a",
                b"tXYZ1\rt1239" + b"00" * 9 + b"\r",
                b"t12320102\rT0000000A0\rZ\r\r",
                b"t1231FF1A2B\r",  # with a 4-digit timestamp
                b"r7FF8\r",
                b"d1229" + b"11" * 12 + b"\r",
            ]
            for c in chunks:
                os.write(pty.master_fd, c)
                time.sleep(0.01)
            got = _receive(bus, 6)
            assert [_key(m) for m in got] == [
                (0x123, b"\xab\xcd", False, False, False, False),
                (0x123, b"\x01\x02", False, False, False, False),
                (0xA, b"", True, False, False, False),
                (0x123, b"\xff", False, False, False, False),
                (0x7FF, b"", False, False, False, True),
                (0x122, b"\x11" * 12, False, True, False, False),
            ]
            assert got[4].dlc == 8  # a remote frame's DLC is kept
            st = bus.stats
            assert (st.frames, st.acks, st.bells, st.bad_lines) == (6, 2, 1, 2)
            assert st.other_lines == 1
        finally:
            bus.shutdown()


def test_parse_slcan_line_follows_the_lawicel_format() -> None:
    m = parse_slcan_line(b"t1232ABCD")
    assert m is not None and _key(m) == (0x123, b"\xab\xcd", False, False, False, False)
    m = parse_slcan_line(b"B1FFFFFFFF" + b"00" * 64)
    assert m is not None and _key(m) == (0x1FFFFFFF, bytes(64), True, True, True, False)
    for bad in [b"", b"t", b"t12", b"t1239", b"t1232ABC", b"t1232ABCDE", b"tG232ABCD", b"t8001"]:
        assert parse_slcan_line(bad) is None, bad
    assert parse_slcan_line(b"x1232ABCD") is None


@pytest.mark.parametrize("reader", ["fast", "stock"])
def test_both_readers_send_the_same_lines(reader: str) -> None:
    msgs = [
        can.Message(
            arbitration_id=0x120, data=bytes.fromhex("d204002000e00139"), is_extended_id=False
        ),
        can.Message(arbitration_id=0x1ABCDEF0, data=b"\x05", is_extended_id=True),
        can.Message(
            arbitration_id=0x121,
            data=bytes(48),
            is_fd=True,
            bitrate_switch=True,
            is_extended_id=False,
        ),
        can.Message(arbitration_id=0x122, data=bytes(12), is_fd=True, is_extended_id=False),
        can.Message(arbitration_id=0x7FF, is_remote_frame=True, dlc=3, is_extended_id=False),
    ]
    want = (
        b"t1208D204002000E00139\r"
        b"T1ABCDEF0105\r"
        b"b121E" + b"00" * 48 + b"\r"
        b"d1229" + b"00" * 12 + b"\r"
        b"r7FF3\r"
    )
    # the project's own line encoder (from the LAWICEL spec) agrees for data frames
    assert (
        encode_slcan_line(CanFrame(0x120, bytes.fromhex("d204002000e00139")))
        == "t1208D204002000E00139"
    )
    assert slcan_line(msgs[0]) == b"t1208D204002000E00139\r"
    with open_pty() as pty:
        bus = _open(reader, pty.device)
        try:
            seen = b""
            deadline = time.monotonic() + WAIT_S
            while not seen.endswith(b"O\r") and time.monotonic() < deadline:
                if select.select([pty.master_fd], [], [], 0.05)[0]:
                    seen += os.read(pty.master_fd, 256)
            for m in msgs:
                bus.send(m)
            out = b""
            while len(out) < len(want) and time.monotonic() < deadline:
                if select.select([pty.master_fd], [], [], 0.05)[0]:
                    out += os.read(pty.master_fd, 4096)
            assert out == want
        finally:
            bus.shutdown()


def test_canlink_chooses_the_reader_and_both_carry_a_stream_the_same() -> None:
    """A burst of frames (the classic sensor layout's ids) through ``CanLink`` with either
    reader: the same frames, in order."""
    frames = [CanFrame(0x100 + 1 + k % 4, bytes([k & 0xFF] * 8)) for k in range(2000)]
    for reader in ("fast", "stock"):
        with open_pty() as pty:
            server = SlcanServer(pty.master_fd)
            link = CanLink(pty.device, "slcan", sleep_after_open=0, slcan_reader=reader)
            assert reader in repr(link)
            kind = FastSlcanBus if reader == "fast" else can.interfaces.slcan.slcanBus
            assert isinstance(link.bus, kind)
            try:
                _serve_open(server)
                feeder = threading.Thread(target=_send_all, args=(server, frames))
                feeder.start()
                got = []
                deadline = time.monotonic() + 4 * WAIT_S
                while len(got) < len(frames) and time.monotonic() < deadline:
                    f = link.recv(0.1)
                    if f is not None:
                        got.append(f)
                feeder.join()
                assert got == frames, reader
            finally:
                link.close()
    with pytest.raises(ValueError, match="slcan_reader"):
        CanLink("/dev/null", "slcan", slcan_reader="turbo")

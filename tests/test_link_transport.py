"""Tests of twmr.link: ptys, pyserial, the slcan adapter served to python-can's real slcan
interface (in-process and across two processes), link budgets and the absolute-deadline
ticker. No assertion depends on real elapsed time."""

from __future__ import annotations

import os
import queue
import random
import select
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import can
import pytest
from conftest import golden
from twmr.link import (
    CanFrame,
    CanLink,
    LinkBudgetError,
    LinkError,
    PtyPair,
    SerialLink,
    SlcanServer,
    Ticker,
    can_bits_per_tick,
    can_bus_load,
    can_classic_frame_bits,
    can_fd_frame_bits,
    can_frame_time_s,
    can_tick_time_s,
    check_latency_timer,
    check_rate,
    check_rate_can,
    encode_slcan_line,
    max_tick_rate_hz,
    max_tick_rate_hz_can,
    max_tick_rate_hz_can_layout,
    open_pty,
)

#: runs a robot against a real-time clock, or waits on one (the `realtime` marker, conftest.py)
pytestmark = pytest.mark.realtime

PYTHON_DIR = Path(__file__).resolve().parents[1] / "python"
WAIT_S = 5.0  # generous upper bound for anything to arrive; never asserted as a duration


def read_into(pty: PtyPair, got: bytearray, want: bytes) -> Callable[[], bool]:
    """A predicate that reads the pty master into ``got`` and is true once it equals ``want``."""

    def pred() -> bool:
        got.extend(pty.read())
        return bytes(got) == want

    return pred


def wait_until(pred: Callable[[], bool], timeout_s: float = WAIT_S) -> bool:
    """Poll ``pred`` until it is true or ``timeout_s`` passed."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.001)
    return pred()


# --------------------------------------------------------------------------- pty + pyserial
def _echo_server(pty: PtyPair, stop: threading.Event) -> None:
    while not stop.is_set():
        if pty.wait_readable(0.01):
            data = pty.read()
            if data:
                pty.write(data, timeout_s=WAIT_S)


def test_pty_serial_roundtrip_10000_random_bytes() -> None:
    rng = random.Random(20240601)
    payload = bytes(rng.randrange(256) for _ in range(10_000))
    with open_pty() as pty:
        stop = threading.Event()
        th = threading.Thread(target=_echo_server, args=(pty, stop), daemon=True)
        th.start()
        try:
            with SerialLink(pty.device) as link:
                assert link.latency_warning is None  # a pty has no latency timer
                assert link.read_available() == b""
                got = bytearray()
                pos = 0
                while pos < len(payload):
                    n = rng.randint(1, 700)
                    chunk = payload[pos : pos + n]
                    link.write(chunk)
                    got += link.read(len(chunk), timeout_s=WAIT_S)
                    pos += n
                assert bytes(got) == payload  # every byte, incl. 0x00, 0x0d, 0x11, 0x13, 0x7f
                assert link.read_available() == b""
        finally:
            stop.set()
            th.join(WAIT_S)


def test_pty_survives_client_leaving_and_coming_back() -> None:
    with open_pty() as pty:
        for msg in (b"first\x00\r\n", b"second\xff"):
            with SerialLink(pty.device) as link:
                link.write(msg)
                got = bytearray()
                assert wait_until(read_into(pty, got, msg))
                assert bytes(got) == msg
            assert pty.read() == b""  # no EIO: the follower fd is kept open


def test_pty_without_follower_reads_eio_as_no_data() -> None:
    with open_pty(keep_follower_open=False) as pty:
        assert pty.read() == b""
        assert not pty.client_attached
        with SerialLink(pty.device) as link:
            link.write(b"hello")
            got = bytearray()
            assert wait_until(read_into(pty, got, b"hello"))
            assert pty.client_attached
        assert pty.read() == b""


def test_serial_link_open_error_is_link_error() -> None:
    with pytest.raises(LinkError, match="/dev/does-not-exist"):
        SerialLink("/dev/does-not-exist")


def test_latency_timer_warning(tmp_path: Path) -> None:
    dev = tmp_path / "bus" / "usb-serial" / "devices"
    (dev / "ttyUSB0").mkdir(parents=True)
    (dev / "ttyUSB0" / "latency_timer").write_text("16\n")
    (dev / "ttyUSB1").mkdir()
    (dev / "ttyUSB1" / "latency_timer").write_text("1\n")
    warning = check_latency_timer("/dev/ttyUSB0", sysfs_root=tmp_path)
    assert warning is not None
    assert "16 ms" in warning and "62 Hz" in warning and "latency_timer" in warning
    assert check_latency_timer("/dev/ttyUSB1", sysfs_root=tmp_path) is None
    assert check_latency_timer("/dev/ttyUSB7", sysfs_root=tmp_path) is None  # unreadable
    assert check_latency_timer("/dev/pts/3", sysfs_root=tmp_path) is None
    assert check_latency_timer("/dev/ttyACM0", sysfs_root=tmp_path) is None


# --------------------------------------------------------------------------- link budget
def test_serial_budget_refuses_115200_at_1khz_and_accepts_921600() -> None:
    with pytest.raises(LinkBudgetError) as err:
        check_rate(115_200, 48, 1000)
    msg = str(err.value)
    for number in ("115200 Bd", "48 bytes per tick", "1000 Hz", "48000 B/s", "11520 B/s"):
        assert number in msg
    assert isinstance(err.value, ValueError)
    util = check_rate(921_600, 48, 1000)
    assert util == pytest.approx(48_000 / 92_160)
    # PROTOCOL.md: 56-byte sensor frame -> 205 Hz at 115200 Bd, 1645 Hz at 921600 Bd.
    assert int(max_tick_rate_hz(115_200, 56)) == 205
    assert int(max_tick_rate_hz(921_600, 56)) == 1645
    # field notes: 48 bytes take 4.17 ms at 115200 Bd and 521 us at 921600 Bd.
    assert 1 / max_tick_rate_hz(115_200, 48) == pytest.approx(4.17e-3, abs=5e-6)
    assert 1 / max_tick_rate_hz(921_600, 48) == pytest.approx(521e-6, abs=1e-6)
    # 20 % headroom: 1645 Hz fits without it but 1500 Hz does not fit with it.
    with pytest.raises(LinkBudgetError):
        check_rate(921_600, 56, 1500)
    assert check_rate(921_600, 56, 1500, headroom=0.0) < 1.0


def test_can_classic_worst_case_reproduces_810us_for_6_frames() -> None:
    # 11-bit id, 8 bytes: 34 + 64 = 98 stuffable bits, floor(97 / 4) = 24 stuff bits,
    # 13 unstuffed bits (CRC delimiter, ACK, EOF, 3-bit interframe space): 135 bits.
    assert can_classic_frame_bits(8) == 98 + 24 + 13 == 135
    assert 6 * can_frame_time_s(8, 1_000_000) == pytest.approx(810e-6, rel=1e-12)
    assert can_classic_frame_bits(0) == 34 + 8 + 13
    assert can_classic_frame_bits(8, extended=True) == 118 + 29 + 13 == 160
    # the closed form of the brief: 47 + 8n + floor((34 + 8n - 1) / 4), n = 0..8
    for n in range(9):
        assert can_classic_frame_bits(n) == 47 + 8 * n + (34 + 8 * n - 1) // 4
    # 8 equal frames per tick (the old split layout) top out at 925 Hz
    assert int(max_tick_rate_hz_can(8, 1_000_000)) == 925


def test_classic_can_carries_1khz_within_60_percent() -> None:
    """The protocol's classic layout (PROTOCOL.md 6): per tick the Command and the motion,
    gyro and accel frames, 8 bytes each, and a status frame every 10 ticks. Computed here from
    the closed form, independently of the frame table the budget reads."""
    per_tick = 4 * (47 + 64 + (34 + 64 - 1) // 4) + (47 + 64 + (34 + 64 - 1) // 4) / 10
    assert per_tick == 553.5
    assert can_bits_per_tick() == (per_tick, 0.0)
    load = per_tick * 1000 / 1_000_000
    assert load <= 0.6
    assert can_bus_load(1000) == pytest.approx(load, rel=1e-12)
    assert check_rate_can(1000, 1_000_000) == pytest.approx(load, rel=1e-12)
    assert max_tick_rate_hz_can_layout() == pytest.approx(0.6e6 / per_tick, rel=1e-12)
    assert int(max_tick_rate_hz_can_layout()) == 1084 >= 1000
    # above 60 % it is refused, naming the highest rate that fits
    with pytest.raises(LinkBudgetError, match=r"highest tick rate that fits is 1084 Hz"):
        check_rate_can(1100, 1_000_000)
    with pytest.raises(LinkBudgetError, match=r"classic CAN 500000 bit/s .* 542 Hz"):
        check_rate_can(1000, 500_000)


def test_can_fd_worst_case_reproduces_178us() -> None:
    # field notes: 16 B + 32 B frames at 1/5 Mbit/s: 178 us.
    assert can_fd_frame_bits(16) == (17 + 4 + 13, 133 + 33 + 21 + 6)
    assert can_fd_frame_bits(32) == (34, 261 + 65 + 25 + 7)
    t = can_frame_time_s(16, 1_000_000, True, 5_000_000) + can_frame_time_s(
        32, 1_000_000, True, 5_000_000
    )
    assert t == pytest.approx(178.2e-6, rel=1e-12)
    assert can_fd_frame_bits(40) == can_fd_frame_bits(48)  # padded to the next FD length
    # the FD layout: a classic 8-byte Command (135 bits) and one 48-byte FD sensor frame
    # (34 nominal bits, 389 + 97 + 25 + 7 = 518 data bits) per tick
    assert can_bits_per_tick(fd=True) == (135 + 34, 518)
    t_tick = (135 + 34) / 1e6 + 518 / 5e6
    assert can_tick_time_s(True, 1_000_000, 5_000_000) == pytest.approx(t_tick, rel=1e-12)
    assert check_rate_can(1000, 1_000_000, fd=True, data_bitrate=5_000_000) == pytest.approx(
        t_tick * 1000, rel=1e-12
    )


# --------------------------------------------------------------------------- slcan
def _read_reply(link: SerialLink, server: SlcanServer, n: int) -> bytes:
    got = bytearray()

    def step() -> bool:
        server.poll()
        got.extend(link.read_available())
        return len(got) >= n

    wait_until(step)
    return bytes(got)


def test_slcan_server_raw_lines() -> None:
    """Line-level behaviour, without python-can."""
    with open_pty() as pty, SerialLink(pty.device) as link:
        server = SlcanServer(pty.master_fd)
        link.write(b"V\r")
        assert _read_reply(link, server, 6) == b"V0101\r"
        link.write(b"N\r")
        assert _read_reply(link, server, 6) == b"NTWMR\r"
        link.write(b"t1230\r")  # closed: refused
        assert _read_reply(link, server, 1) == b"\a"
        assert server.stats.refused_from_host == 1
        link.write(b"S8\rY5\rO\r")
        assert _read_reply(link, server, 3) == b"\r\r\r"
        assert server.is_open and server.bitrate == 1_000_000 and server.data_bitrate == 5_000_000
        link.write(b"S6\r")  # bit rate change while open: refused
        assert _read_reply(link, server, 1) == b"\a"
        frames: list[CanFrame] = []
        link.write(b"t1232ABCD\rT1ABCDEF00\r0123456789abcdef\r")
        link.write(b"b7FFC" + b"11" * 24 + b"\r")
        got = bytearray()

        def step() -> bool:
            frames.extend(server.poll())
            got.extend(link.read_available())
            return len(frames) >= 3

        assert wait_until(step)
        assert frames == [
            CanFrame(0x123, b"\xab\xcd"),
            CanFrame(0x1ABCDEF0, b"", is_extended=True),
            CanFrame(0x7FF, b"\x11" * 24, is_fd=True, bitrate_switch=True),
        ]

        def more() -> bool:
            got.extend(link.read_available())
            return len(got) >= 7

        assert wait_until(more)
        assert bytes(got) == b"z\rZ\r\az\r"  # the bare hex line is garbage: one BELL
        assert encode_slcan_line(CanFrame(0x1ABCDEF0, b"\x01", is_extended=True)) == "T1ABCDEF0101"
        assert encode_slcan_line(CanFrame(0x10, b"\x00" * 12, is_fd=True)) == "d0109" + "00" * 12


def test_slcan_lines_carry_the_golden_can_frames() -> None:
    """Both directions of the adapter, pinned to golden CAN vectors (golden_vectors.txt, from
    the independent generator) with the LAWICEL line built here from its spec: a letter
    (``t`` classic, ``b`` CAN FD with bit-rate switch), three hex digits of id, one hex DLC
    code (a classic frame's length; 48 bytes is code 14 in the CAN FD DLC table of ISO
    11898-1), the data in hex, ``\\r``."""
    command, accel, sensor_fd = (
        golden(n) for n in ("can.command", "can.sensor.accel", "can.sensor_fd")
    )
    command_line = b"t1208" + command.hex().encode()  # lower-case hex is accepted too
    accel_line = b"t1248" + accel.hex().upper().encode()
    fd_line = b"b121E" + sensor_fd.hex().upper().encode()
    assert len(command) == len(accel) == 8 and len(sensor_fd) == 48
    fd_frame = CanFrame(0x121, sensor_fd, is_fd=True, bitrate_switch=True)
    assert encode_slcan_line(CanFrame(0x124, accel)).encode() == accel_line
    assert encode_slcan_line(fd_frame).encode() == fd_line
    with open_pty() as pty, SerialLink(pty.device) as link:
        server = SlcanServer(pty.master_fd)
        link.write(b"S8\rY5\rO\r")
        assert _read_reply(link, server, 3) == b"\r\r\r"
        link.write(command_line + b"\r" + fd_line + b"\r")
        frames: list[CanFrame] = []

        def step() -> bool:
            frames.extend(server.poll())
            return len(frames) >= 2

        assert wait_until(step)
        assert frames == [CanFrame(0x120, command), fd_frame]
        assert _read_reply(link, server, 4) == b"z\rz\r"
        assert server.send(CanFrame(0x124, accel)) and server.send(fd_frame)
        want = accel_line + b"\r" + fd_line + b"\r"
        assert _read_reply(link, server, len(want)) == want


BAD_LINES = [
    b"garbage!",
    b"\xff\xfe\x00",
    b"t12",  # too short
    b"t1234AB",  # DLC 4 but one byte
    b"t1239" + b"00" * 9,  # DLC 9 on a classic frame
    b"t8000",  # 11-bit id out of range
    b"T200000000",  # 29-bit id out of range
    b"tXYZ0",  # not hex
    b"r1230",  # remote frames are not supported
    b"S",  # no argument
    b"x" * 300,  # overlong line
]


def test_slcan_server_rejects_each_bad_line_with_one_bell_and_resyncs() -> None:
    with open_pty() as pty, SerialLink(pty.device) as link:
        server = SlcanServer(pty.master_fd)
        link.write(b"S8\rO\r")
        assert _read_reply(link, server, 2) == b"\r\r"
        for i, bad in enumerate(BAD_LINES):
            good = b"t%03X1%02X" % (i, i)
            link.write(bad + b"\r" + good + b"\r")
            frames: list[CanFrame] = []
            got = bytearray()

            def step(frames: list[CanFrame] = frames, got: bytearray = got) -> bool:
                frames.extend(server.poll())
                got.extend(link.read_available())
                return len(frames) >= 1 and len(got) >= 3

            assert wait_until(step), bad
            assert frames == [CanFrame(i, bytes([i]))], bad
            assert bytes(got) == b"\az\r", bad
        assert server.stats.bad_lines == len(BAD_LINES)


FRAMES = [
    CanFrame(0x000, b""),
    CanFrame(0x123, b"\x01"),
    CanFrame(0x7FF, bytes(range(8))),
    CanFrame(0x120, bytes.fromhex("d204002000e00139")),
    CanFrame(0x1FFFFFFF, b"\xff" * 8, is_extended=True),
    CanFrame(0x00000001, b"", is_extended=True),
    CanFrame(0x12345678, b"\x00\x0d\x0a\x07", is_extended=True),
] + [CanFrame(0x100 + n, bytes(range(0xA0, 0xA0 + n))) for n in range(9)]


def _as_frame(msg) -> CanFrame:
    return CanFrame(
        msg.arbitration_id,
        bytes(msg.data),
        msg.is_extended_id,
        msg.is_fd,
        msg.bitrate_switch and msg.is_fd,
    )


def _recv_msg(bus, timeout_s: float = WAIT_S):
    msg = bus.recv(timeout_s)
    assert msg is not None, "no frame arrived"
    return msg


@pytest.fixture
def served_pty() -> Iterator[tuple[PtyPair, SlcanServer, queue.Queue[CanFrame]]]:
    """An slcan server serving a pty in a thread; host frames land in the queue."""
    with open_pty() as pty:
        server = SlcanServer(pty.master_fd)
        received: queue.Queue[CanFrame] = queue.Queue()
        stop = threading.Event()

        def on_frame(frame: CanFrame) -> None:
            received.put(frame)

        th = threading.Thread(target=server.serve, args=(stop, on_frame, 0.005), daemon=True)
        th.start()
        try:
            yield pty, server, received
        finally:
            stop.set()
            th.join(WAIT_S)


def test_python_can_slcan_against_server_thread(served_pty) -> None:
    pty, server, received = served_pty
    bus = can.Bus(interface="slcan", channel=pty.device, bitrate=1_000_000, sleep_after_open=0)
    try:
        assert wait_until(lambda: server.is_open)
        assert server.bitrate == 1_000_000 and server.data_bitrate is None
        # host -> adapter
        for f in FRAMES:
            bus.send(
                can.Message(
                    arbitration_id=f.arbitration_id, data=f.data, is_extended_id=f.is_extended
                )
            )
        assert [received.get(timeout=WAIT_S) for _ in FRAMES] == FRAMES
        # adapter -> host
        for f in FRAMES:
            assert server.send(f)
        assert [_as_frame(_recv_msg(bus)) for _ in FRAMES] == FRAMES
        # garbage on the host -> adapter line is rejected; the next frame still arrives
        bad_before = server.stats.bad_lines
        bus.serialPortOrig.write(b"\xffgarbage\x00\rt12\r" + b"q" * 500 + b"\r")
        bus.send(can.Message(arbitration_id=0x321, data=b"ok", is_extended_id=False))
        assert received.get(timeout=WAIT_S) == CanFrame(0x321, b"ok")
        assert server.stats.bad_lines == bad_before + 3
        # closed channel: host frames refused, adapter frames not delivered
        bus.close()  # python-can's slcanBus.close() sends "C"
        assert wait_until(lambda: not server.is_open)
        bus.send(can.Message(arbitration_id=0x111, data=b"\x01", is_extended_id=False))
        assert wait_until(lambda: server.stats.refused_from_host == 1)
        assert not server.send(CanFrame(0x222, b"\x02"))
        assert server.stats.refused_to_host == 1
        bus.open()
        assert wait_until(lambda: server.is_open)
        bus.send(can.Message(arbitration_id=0x112, data=b"\x03", is_extended_id=False))
        assert received.get(timeout=WAIT_S) == CanFrame(0x112, b"\x03")  # not 0x111
        assert server.send(CanFrame(0x223, b"\x04"))
        assert _as_frame(_recv_msg(bus)) == CanFrame(0x223, b"\x04")  # not 0x222
        assert received.empty()
        assert bus.get_version(WAIT_S) == (1, 1)
        assert bus.get_serial_number(WAIT_S) == "TWMR"
    finally:
        bus.shutdown()
    assert wait_until(lambda: not server.is_open)  # shutdown sends "C"


def test_can_link_over_slcan_classic_and_fd(served_pty) -> None:
    pty, server, received = served_pty
    with CanLink(pty.device, data_bitrate=5_000_000, sleep_after_open=0) as link:
        assert wait_until(lambda: server.is_open and server.data_bitrate == 5_000_000)
        fd_frames = [
            CanFrame(0x121, bytes(range(48)), is_fd=True, bitrate_switch=True),
            CanFrame(0x1234567, bytes(range(64)), is_extended=True, is_fd=True),
            CanFrame(0x7F0, b"\x55" * 12, is_fd=True, bitrate_switch=True),
        ]
        for f in FRAMES:
            link.send(f.arbitration_id, f.data, is_extended=f.is_extended)
        for f in fd_frames:
            link.send_frame(f)
        assert [received.get(timeout=WAIT_S) for _ in FRAMES + fd_frames] == FRAMES + fd_frames
        for f in FRAMES + fd_frames:
            assert server.send(f)
        assert [link.recv(WAIT_S) for _ in FRAMES + fd_frames] == FRAMES + fd_frames
        assert link.recv(0.0) is None
        link.send(0x1ABCDE, b"\x01")  # id > 0x7FF: extended by default
        assert received.get(timeout=WAIT_S) == CanFrame(0x1ABCDE, b"\x01", is_extended=True)
        link.send(0x10, b"\x00" * 8, is_fd=True)  # FD with BRS when a data bit rate is set
        assert received.get(timeout=WAIT_S) == CanFrame(
            0x10, b"\x00" * 8, is_fd=True, bitrate_switch=True
        )
        with pytest.raises(LinkError, match="at most 8 bytes"):
            link.send(0x10, b"\x00" * 9)
        with pytest.raises(LinkError, match="CAN FD payload length"):
            link.send(0x10, b"\x00" * 9, is_fd=True)


def test_can_link_open_errors_are_link_errors() -> None:
    with pytest.raises(LinkError, match="/dev/does-not-exist"):
        CanLink("/dev/does-not-exist", sleep_after_open=0)
    with open_pty() as pty:
        with pytest.raises(LinkError, match="123"):
            CanLink(pty.device, bitrate=123, sleep_after_open=0)


def _readline_with_timeout(stream, timeout_s: float) -> str:
    r, _, _ = select.select([stream], [], [], timeout_s)
    assert r, "the server process printed no device path"
    return stream.readline().decode().strip()


def test_python_can_slcan_across_two_processes() -> None:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(PYTHON_DIR), env.get("PYTHONPATH")]))
    proc = subprocess.Popen(
        [sys.executable, "-m", "twmr.link.slcan_server", "--echo"],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        env=env,
    )
    try:
        device = _readline_with_timeout(proc.stdout, 20.0)
        assert device.startswith("/dev/")
        # Exactly the call a user makes (python-can then sleeps its default 2 s after open).
        bus = can.Bus(interface="slcan", channel=device, bitrate=1000000)
        try:
            for f in FRAMES:
                bus.send(
                    can.Message(
                        arbitration_id=f.arbitration_id, data=f.data, is_extended_id=f.is_extended
                    )
                )
            assert [_as_frame(_recv_msg(bus)) for _ in FRAMES] == FRAMES  # echoed back
            bus.serialPortOrig.write(b"\x07\x1b[2Jnot slcan at all\rT1\r")
            bus.send(can.Message(arbitration_id=0x0AB, data=b"after", is_extended_id=False))
            assert _as_frame(_recv_msg(bus)) == CanFrame(0x0AB, b"after")
            bus.close()
            bus.send(can.Message(arbitration_id=0x0CD, data=b"refused", is_extended_id=False))
            bus.open()
            bus.send(can.Message(arbitration_id=0x0EF, data=b"open", is_extended_id=False))
            assert _as_frame(_recv_msg(bus)) == CanFrame(0x0EF, b"open")
        finally:
            bus.shutdown()
    finally:
        assert proc.stdin is not None
        proc.stdin.close()  # the server stops at EOF on stdin
        try:
            assert proc.wait(WAIT_S) == 0
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
            raise


# --------------------------------------------------------------------------- ticker
class FakeClock:
    """Integer-nanosecond fake time: each read advances ``read_cost_ns`` (so spinning ends);
    ``sleep`` advances by the requested time plus ``overshoot_ns``."""

    def __init__(self, start_ns: int = 10**12, read_cost_ns: int = 1_000) -> None:
        self.t = start_ns
        self.read_cost_ns = read_cost_ns
        self.overshoot_ns = 0
        self.sleeps = 0

    def now_ns(self) -> int:
        self.t += self.read_cost_ns
        return self.t

    def sleep(self, s: float) -> None:
        assert s >= 0
        self.sleeps += 1
        self.t += round(s * 1e9) + self.overshoot_ns

    def advance(self, ns: int) -> None:
        self.t += ns


def test_ticker_absolute_deadlines_do_not_drift() -> None:
    clock = FakeClock()
    period = 1_000_000
    start = clock.t
    ticker = Ticker(1e-3, now_ns=clock.now_ns, sleep=clock.sleep, start_ns=start)
    clock.overshoot_ns = 60_000  # an OS sleep overshoots 60 us: absorbed by the spin margin
    for k in range(10_000):
        info = ticker.wait()
        assert info.tick == k and info.missed == 0
        assert info.deadline_ns == start + (k + 1) * period
        assert 0.0 <= info.lateness_s <= 2e-6  # within two fake clock reads
        clock.advance(100_000)  # 100 us of "processing"
    # After 10 000 ticks the loop is still within one clock read of deadline 10 000.
    end = start + 10_000 * period
    assert end + 100_000 <= clock.t <= end + 100_000 + 3_000
    s = ticker.stats()
    assert (s.count, s.missed) == (10_000, 0)
    assert s.lateness_p99_s <= 2e-6
    assert clock.sleeps == 10_000  # it slept every tick rather than spinning the whole period


def test_ticker_does_not_drift_where_a_relative_sleep_does() -> None:
    """The same loop (100 us of work a tick) and the same bad clock, whose every sleep
    overshoots by 300 us, more than the ticker's 200 us spin margin: a relative
    ``sleep(period - elapsed)`` runs 30 % slow, while the ticker is late on every tick by the
    overshoot the margin does not absorb (100 us) but serves each deadline
    ``start + (k + 1) * period`` and keeps the rate."""
    period, overshoot, work, n = 1_000_000, 300_000, 100_000, 1000
    margin = 200_000

    relative = FakeClock()
    relative.overshoot_ns = overshoot
    start = relative.t
    for _ in range(n):
        t0 = relative.now_ns()
        relative.advance(work)
        relative.sleep(max(0.0, period / 1e9 - (relative.now_ns() - t0) / 1e9))
    assert relative.t - start > n * (period + overshoot) * 0.99  # the oracle: it drifts

    clock = FakeClock()
    clock.overshoot_ns = overshoot
    start = clock.t
    ticker = Ticker(
        period / 1e9,
        spin_margin_s=margin / 1e9,
        now_ns=clock.now_ns,
        sleep=clock.sleep,
        start_ns=start,
    )
    for k in range(n):
        info = ticker.wait()
        assert (info.tick, info.missed) == (k, 0)
        assert info.deadline_ns == start + (k + 1) * period
        # each return is late by the overshoot the margin does not absorb, plus clock reads
        late_ns = round(info.lateness_s * 1e9)
        assert overshoot - margin <= late_ns <= overshoot - margin + 3_000
        clock.advance(work)
    # n ticks took n periods (plus the last tick's lateness and work), not n * 1.3 periods
    assert clock.t - start <= n * period + (overshoot - margin) + work + 3_000
    assert ticker.stats().missed == 0


def test_ticker_counts_missed_ticks_and_skips_ahead() -> None:
    clock = FakeClock(read_cost_ns=0)  # time stands still unless slept or advanced...
    period = 1_000_000
    start = clock.t
    ticker = Ticker(  # ...so sleep right up to the deadline (no spin)
        1e-3, spin_margin_s=0.0, now_ns=clock.now_ns, sleep=clock.sleep, start_ns=start
    )
    first = ticker.wait()
    assert (first.tick, first.missed, first.lateness_s) == (0, 0, 0.0)
    clock.advance(3 * period + period // 2)  # a step that takes 3.5 periods
    late = ticker.wait()
    # Deadlines 1, 2 and 3 have passed: 1 and 2 are skipped, 3 is served 0.5 period late.
    assert (late.tick, late.missed) == (3, 2)
    assert late.lateness_s == pytest.approx(0.5e-3)
    assert late.deadline_ns == start + 4 * period
    nxt = ticker.wait()  # no burst: the next one waits for its own deadline
    assert (nxt.tick, nxt.missed, nxt.lateness_s) == (4, 0, 0.0)
    assert clock.t == start + 5 * period
    clock.overshoot_ns = 2 * period + 1  # a sleep that overshoots (a VM stall)
    stalled = ticker.wait()
    assert (stalled.tick, stalled.missed) == (7, 2)
    s = ticker.stats()
    assert (s.count, s.missed) == (4, 4)
    assert s.lateness_max_s == pytest.approx(0.5e-3)


def test_ticker_real_clock_smoke() -> None:
    ticker = Ticker(1e-3)
    ticks = [ticker.wait().tick for _ in range(20)]
    assert ticks == sorted(set(ticks))  # strictly increasing; missed ticks allowed (VM stalls)
    assert ticker.stats().count == 20
    with pytest.raises(ValueError):
        Ticker(0.0)

"""A faster slcan (LAWICEL) reader: a ``can.BusABC`` that reads the adapter's port in bulk.

Why
---
python-can's ``slcan`` interface (``can/interfaces/slcan.py``, 4.x) reads its serial port one
byte per ``serial.read(1)`` call, each a system call and a Python round trip: on this project's
2-core VM it delivers about 1 900 frames/s from a pty (``benches/link.py``), while the classic
CAN layout at 1 kHz brings about 3 100 sensor frames/s plus an ``z`` acknowledgement for every
frame the host sends. :class:`FastSlcanBus` speaks the same protocol on the same port but reads
whatever has arrived in one ``read(in_waiting)`` call and splits it into lines itself.

What it does
------------
* Opening, like python-can: ``C``, then the bit rate (``S0``..``S8``, ``S9`` for 83.3 kbit/s)
  and the data bit rate (``Y2``/``Y5``, or an empty line for none) when a bit rate is given,
  then ``O`` (``L`` when ``listen_only``); ``C`` again at shutdown. Replies are not awaited.
* Receiving: every complete ``\\r``-terminated line is parsed. ``t``/``T`` (classic, 11/29-bit
  id), ``r``/``R`` (remote), ``d``/``D`` (CAN FD) and ``b``/``B`` (CAN FD with bit-rate
  switch) lines become :class:`can.Message` objects, in arrival order; a 4-hex-digit timestamp
  after the data (``Z1``) is accepted and ignored, as python-can does. ``z``/``Z`` (a frame the
  host sent was accepted) and other replies (``\\r`` alone, ``V...``, ``N...``) are counted and
  dropped; a BELL (``\\a``, the adapter refused a line) ends the line it is in and is counted.
  A line that does not parse (bad hex, wrong length, a DLC over 8 on a classic frame) is counted
  in :attr:`SlcanReaderStats.bad_lines` and dropped: it never costs the next line.
* Sending, like python-can: one line per frame (upper-case hex), ``\\r``-terminated, written
  and flushed.

python-can's stock reader stays available: ``twmr run --slcan DEV --slcan-reader stock`` (and
``CanLink(..., slcan_reader="stock")``); ``tests/test_slcan_fast.py`` holds the two to the same
frames from the same adapter.
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass
from typing import Any

import can
import serial

from .can_frame import fd_dlc_to_len, fd_len_to_dlc

__all__ = ["FastSlcanBus", "SlcanReaderStats"]

#: The ``S`` command of each nominal bit rate [bit/s] (python-can's table).
_BITRATES = {
    10_000: "S0",
    20_000: "S1",
    50_000: "S2",
    100_000: "S3",
    125_000: "S4",
    250_000: "S5",
    500_000: "S6",
    750_000: "S7",
    1_000_000: "S8",
    83_300: "S9",
}
#: The ``Y`` command of each CAN FD data bit rate [bit/s] (python-can's table; 0 = none).
_DATA_BITRATES = {0: "", 2_000_000: "Y2", 5_000_000: "Y5"}

_CR = 0x0D
_BELL = 0x07
# letter: (id hex digits, extended, remote, fd, brs)
_KINDS: dict[int, tuple[int, bool, bool, bool, bool]] = {
    ord("t"): (3, False, False, False, False),
    ord("T"): (8, True, False, False, False),
    ord("r"): (3, False, True, False, False),
    ord("R"): (8, True, True, False, False),
    ord("d"): (3, False, False, True, False),
    ord("D"): (8, True, False, True, False),
    ord("b"): (3, False, False, True, True),
    ord("B"): (8, True, False, True, True),
}
_ACKS = (ord("z"), ord("Z"))


@dataclass
class SlcanReaderStats:
    """Counters kept by :class:`FastSlcanBus`.

    Attributes
    ----------
    frames : int
        Frame lines parsed into messages.
    acks : int
        ``z``/``Z`` lines: frames the host sent that the adapter accepted.
    bells : int
        BELL bytes: lines the adapter refused.
    other_lines : int
        Other replies (``\\r`` alone, ``V...``, ``N...``, ...).
    bad_lines : int
        Frame lines that did not parse.
    reads : int
        Reads from the port that returned data.
    """

    frames: int = 0
    acks: int = 0
    bells: int = 0
    other_lines: int = 0
    bad_lines: int = 0
    reads: int = 0


def parse_slcan_line(line: bytes) -> can.Message | None:
    """The message of one slcan frame line (without its ``\\r``), or ``None`` if it is not a
    well-formed frame line.

    Parameters
    ----------
    line : bytes
        E.g. ``b"t1232ABCD"``.
    """
    kind = _KINDS.get(line[0]) if line else None
    if kind is None:
        return None
    id_len, extended, remote, fd, brs = kind
    try:
        head = line[1 : 2 + id_len]
        if len(head) != id_len + 1:
            return None
        can_id = int(head[:id_len], 16)
        code = int(head[id_len : id_len + 1], 16)
        if fd:
            n = fd_dlc_to_len(code)
        elif code > 8:
            return None
        else:
            n = code
        if can_id > (0x1FFFFFFF if extended else 0x7FF):
            return None
        body = line[2 + id_len :]
        if remote:
            data = b""
            if len(body) not in (0, 4):
                return None
        else:
            if len(body) not in (2 * n, 2 * n + 4):
                return None
            data = bytes.fromhex(body[: 2 * n].decode("ascii"))
    except ValueError:  # bad hex, non-ASCII
        return None
    return can.Message(
        timestamp=time.time(),
        arbitration_id=can_id,
        is_extended_id=extended,
        is_remote_frame=remote,
        is_fd=fd,
        bitrate_switch=brs,
        dlc=n,
        data=data,
        check=False,
    )


def slcan_line(msg: can.Message) -> bytes:
    """The slcan line of ``msg`` with its ``\\r``, as python-can's ``slcan`` writes it."""
    if msg.is_remote_frame:
        head = f"R{msg.arbitration_id:08X}" if msg.is_extended_id else f"r{msg.arbitration_id:03X}"
        return f"{head}{msg.dlc:d}\r".encode("ascii")
    if msg.is_fd:
        letter = "b" if msg.bitrate_switch else "d"
        dlc = f"{fd_len_to_dlc(msg.dlc):X}"
    else:
        letter = "t"
        dlc = f"{msg.dlc:d}"
    if msg.is_extended_id:
        head = f"{letter.upper()}{msg.arbitration_id:08X}"
    else:
        head = f"{letter}{msg.arbitration_id:03X}"
    return f"{head}{dlc}{bytes(msg.data).hex().upper()}\r".encode("ascii")


class FastSlcanBus(can.BusABC):
    """An slcan adapter on a serial port (or pty), read in bulk (see the module docs).

    Parameters
    ----------
    channel : str
        The adapter's device (``/dev/ttyACM0``, a pty ``/dev/pts/N``); ``DEV@BAUD`` sets the
        serial rate, as in python-can.
    bitrate : int or None
        Nominal CAN bit rate [bit/s]; ``None`` keeps the adapter's.
    data_bitrate : int or None
        CAN FD data bit rate [bit/s]: 2 or 5 Mbit/s (``Y2``/``Y5``).
    tty_baudrate : int
        Serial line rate [Bd] (ignored by USB CDC adapters and ptys).
    sleep_after_open : float
        Wait [s] after opening the port, for adapters that reset on open (python-can's default
        is 2 s; 0 for a pty).
    rtscts : bool
        Hardware flow control.
    listen_only : bool
        Open with ``L`` instead of ``O``.
    **kwargs
        Passed to :class:`can.BusABC` (``can_filters``, ...).

    Raises
    ------
    can.CanInitializationError
        If the port cannot be opened.
    ValueError
        For a bit rate the slcan protocol has no command for.
    """

    def __init__(
        self,
        channel: str,
        bitrate: int | None = None,
        data_bitrate: int | None = None,
        tty_baudrate: int = 115_200,
        sleep_after_open: float = 2.0,
        rtscts: bool = False,
        listen_only: bool = False,
        **kwargs: Any,
    ) -> None:
        if not channel:
            raise ValueError("Must specify a serial port.")
        if "@" in channel:
            channel, baud = channel.split("@")
            tty_baudrate = int(baud)
        self._listen_only = listen_only
        self.stats = SlcanReaderStats()
        self._buf = bytearray()
        self._queue: deque[can.Message] = deque()
        try:
            self._port = serial.serial_for_url(
                channel, baudrate=tty_baudrate, rtscts=rtscts, timeout=0
            )
        except (serial.SerialException, ValueError, OSError) as e:
            raise can.CanInitializationError(f"cannot open {channel!r}: {e}") from e
        time.sleep(sleep_after_open)
        try:
            if bitrate is not None:
                self.set_bitrate(bitrate, data_bitrate)
            else:
                self._open()
        except BaseException:
            self._port.close()
            raise
        self._can_protocol = can.CanProtocol.CAN_FD if data_bitrate else can.CanProtocol.CAN_20
        super().__init__(channel, **kwargs)

    # ---------------------------------------------------------------- commands

    def _write(self, text: str) -> None:
        try:
            self._port.write(text.encode("ascii") + b"\r")
            self._port.flush()
        except (serial.SerialException, OSError) as e:
            raise can.CanOperationError(f"could not write to the slcan port: {e}") from e

    def _open(self) -> None:
        self._write("L" if self._listen_only else "O")

    def set_bitrate(self, bitrate: int, data_bitrate: int | None = None) -> None:
        """Close the channel, set the nominal (and CAN FD data) bit rate [bit/s], reopen it.

        Raises
        ------
        ValueError
            For a rate with no slcan command (python-can's tables).
        """
        if bitrate not in _BITRATES:
            rates = ", ".join(str(k) for k in _BITRATES)
            raise ValueError(f"Invalid bitrate, choose one of {rates}.")
        if (data_bitrate or 0) not in _DATA_BITRATES:
            rates = ", ".join(str(k) for k in _DATA_BITRATES)
            raise ValueError(f"Invalid data bitrate, choose one of {rates}.")
        self._write("C")
        self._write(_BITRATES[bitrate])
        self._write(_DATA_BITRATES[data_bitrate or 0])
        self._open()

    # ---------------------------------------------------------------- receive

    def _parse(self) -> None:
        """Move every complete line of the buffer into the queue (or the counters)."""
        buf = self._buf
        start = 0
        n = len(buf)
        st = self.stats
        while start < n:
            cr = buf.find(b"\r", start)
            bell = buf.find(b"\a", start)
            if bell != -1 and (cr == -1 or bell < cr):
                st.bells += 1
                start = bell + 1
                continue
            if cr == -1:
                break
            line = bytes(buf[start:cr])
            start = cr + 1
            if not line:
                st.other_lines += 1
                continue
            first = line[0]
            if first in _KINDS:
                msg = parse_slcan_line(line)
                if msg is None:
                    st.bad_lines += 1
                else:
                    msg.channel = self.channel_info
                    self._queue.append(msg)
                    st.frames += 1
            elif first in _ACKS and len(line) == 1:
                st.acks += 1
            else:
                st.other_lines += 1
        if start:
            del buf[:start]

    def _fill(self, timeout: float | None) -> None:
        """Read what has arrived (waiting up to ``timeout`` [s] for the first byte; ``None``
        blocks) and parse it."""
        port = self._port
        deadline = None if timeout is None else time.monotonic() + timeout
        try:
            while True:
                waiting = port.in_waiting
                if waiting:
                    port.timeout = 0
                    chunk = port.read(waiting)
                else:
                    left = None if deadline is None else max(0.0, deadline - time.monotonic())
                    port.timeout = left
                    chunk = port.read(1)
                    if chunk:
                        more = port.in_waiting
                        if more:
                            port.timeout = 0
                            chunk += port.read(more)
                if chunk:
                    self.stats.reads += 1
                    self._buf += chunk
                    self._parse()
                    if self._queue:
                        return
                if deadline is not None and time.monotonic() >= deadline:
                    return
        except (serial.SerialException, OSError) as e:
            raise can.CanOperationError(f"could not read from the slcan port: {e}") from e

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if not self._queue:
            self._fill(timeout)
        if self._queue:
            return self._queue.popleft(), False
        return None, False

    # ---------------------------------------------------------------- send

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Transmit one frame (see the module docs).

        Raises
        ------
        can.CanOperationError
            If the port fails.
        """
        if timeout != self._port.write_timeout:
            self._port.write_timeout = timeout
        try:
            self._port.write(slcan_line(msg))
            self._port.flush()
        except serial.SerialTimeoutException as e:
            raise can.CanOperationError(f"slcan write timed out: {e}") from e
        except (serial.SerialException, OSError) as e:
            raise can.CanOperationError(f"could not write to the slcan port: {e}") from e

    def flush(self) -> None:
        """Drop everything received and not yet returned."""
        self._buf.clear()
        self._queue.clear()
        try:
            self._port.reset_input_buffer()
        except (serial.SerialException, OSError) as e:
            raise can.CanOperationError(f"could not flush the slcan port: {e}") from e

    def fileno(self) -> int:
        """The port's file descriptor."""
        return int(self._port.fileno())

    def shutdown(self) -> None:
        """Close the channel (``C``) and the port."""
        super().shutdown()
        try:
            self._write("C")
        except can.CanOperationError:
            pass
        self._port.close()

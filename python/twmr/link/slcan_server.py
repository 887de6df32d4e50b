"""The *adapter* side of the LAWICEL / slcan ASCII protocol, served on a pty master.

A process that owns a pty master can pose as a USB-CAN adapter (CANable, CANUSB), so that a
host opens the follower with python-can's real ``slcan`` interface::

    bus = can.Bus(interface="slcan", channel="/dev/pts/N", bitrate=1_000_000,
                  sleep_after_open=0)

What python-can 4.x (``can/interfaces/slcan.py``) sends and expects, and what this server does:

* At start-up: ``C``, ``C``, ``S8`` (bit rate), an empty line (its "no data bit rate" code,
  or ``Y2``/``Y5`` for CAN FD), ``O``, ``O`` (it calls ``open`` twice) -- without reading any
  replies. ``C`` and ``O`` are therefore idempotent here, like the CANable firmware (a strict
  LAWICEL adapter would ring BELL on the second ``O``). An empty line is ignored.
* ``S``/``s``/``Y`` are accepted only while the channel is closed (BELL otherwise).
* Frames: ``tiiiL<data>``, ``TiiiiiiiiL<data>``, FD ``d``/``D`` and with bit-rate switch
  ``b``/``B`` (``L`` is a hex DLC code). Accepted frames are acknowledged ``z\\r``
  (standard id) or ``Z\\r`` (extended id) as LAWICEL does; python-can reads replies and
  ignores everything that is not a frame line. Frames while closed or listen-only (``L``) are
  refused with BELL (``\\a``) and counted, as a real adapter refuses to transmit.
  Remote frames ``r``/``R`` are refused (the twmr protocol uses none).
* Queries: ``V`` -> ``V0101``, ``v`` -> ``v0101``, ``N`` -> ``NTWMR``, ``F`` -> ``F00``.
  ``Z0``/``Z1`` turn 4-hex-digit millisecond timestamps on frames to the host off/on
  (python-can does not ask for them and ignores trailing characters). ``M``/``m``
  (acceptance code and mask) are acknowledged and ignored.
* Anything else -- an unknown command, bad hex, a wrong length, an id out of range, a
  non-ASCII byte, a line over 200 bytes -- is answered with exactly one BELL and dropped. The
  parser always resynchronises at the next ``\\r``: one bad line never costs the next.
* Frames to the host are written as ``t``/``T``/``d``/``D``/``b``/``B`` lines, upper-case
  hex, ending in ``\\r``, and only while the channel is open.
"""

from __future__ import annotations

import argparse
import errno
import os
import select
import sys
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Protocol

from .can_frame import CanFrame, fd_dlc_to_len

__all__ = [
    "SLCAN_BITRATES",
    "SLCAN_DATA_BITRATES",
    "SlcanServer",
    "SlcanStats",
    "encode_slcan_line",
    "main",
]

#: Nominal bit rates [bit/s] of the ``S0``..``S8`` commands (and python-can's ``S9``).
SLCAN_BITRATES: dict[str, int] = {
    "0": 10_000,
    "1": 20_000,
    "2": 50_000,
    "3": 100_000,
    "4": 125_000,
    "5": 250_000,
    "6": 500_000,
    "7": 750_000,
    "8": 1_000_000,
    "9": 83_300,
}
#: CAN FD data bit rates [bit/s] of the ``Yn`` commands (CANable 2.0 convention).
SLCAN_DATA_BITRATES: dict[str, int] = {
    "1": 1_000_000,
    "2": 2_000_000,
    "4": 4_000_000,
    "5": 5_000_000,
    "8": 8_000_000,
}

_OK = b"\r"
_BELL = b"\a"
_MAX_LINE = 200
_HEX = frozenset("0123456789abcdefABCDEF")
_FRAME_KINDS = {
    # letter: (extended, fd, brs)
    "t": (False, False, False),
    "T": (True, False, False),
    "d": (False, True, False),
    "D": (True, True, False),
    "b": (False, True, True),
    "B": (True, True, True),
}


class _HasFileno(Protocol):
    def fileno(self) -> int: ...


@dataclass
class SlcanStats:
    """Counters kept by :class:`SlcanServer`.

    Attributes
    ----------
    frames_from_host : int
        Frames the host transmitted and the server accepted.
    frames_to_host : int
        Frames written to the host.
    refused_from_host : int
        Frames from the host refused because the channel was closed or listen-only.
    refused_to_host : int
        :meth:`SlcanServer.send` calls dropped because the channel was closed.
    bad_lines : int
        Lines answered with BELL because they could not be parsed or were not allowed
        (refused frames are counted in ``refused_from_host`` only).
    """

    frames_from_host: int = 0
    frames_to_host: int = 0
    refused_from_host: int = 0
    refused_to_host: int = 0
    bad_lines: int = 0


class SlcanServer:
    """An slcan (LAWICEL) adapter served on a pty master fd.

    Parameters
    ----------
    pty_master_fd : int or object with ``fileno()``
        The master fd (e.g. ``open_pty().master_fd``). It is made non-blocking. The server
        does not close it.
    fd_capable : bool
        Accept and send CAN FD frames (``d``/``D``/``b``/``B``), like a CANable 2.0.
    version : str
        Four digits answered to ``V`` (hardware, software).
    serial_number : str
        Answered to ``N``.

    Notes
    -----
    :meth:`poll` must be called from one thread only; :meth:`send` may be called from any
    thread (writes are serialised line by line).
    """

    def __init__(
        self,
        pty_master_fd: int | _HasFileno,
        *,
        fd_capable: bool = True,
        version: str = "0101",
        serial_number: str = "TWMR",
    ) -> None:
        self._fd = pty_master_fd if isinstance(pty_master_fd, int) else pty_master_fd.fileno()
        os.set_blocking(self._fd, False)
        self.fd_capable = fd_capable
        self.version = version
        self.serial_number = serial_number
        self.is_open = False
        self.listen_only = False
        self.bitrate: int | None = None
        self.data_bitrate: int | None = None
        self.timestamps = False
        self.stats = SlcanStats()
        self._buf = bytearray()
        self._discarding = False
        self._write_lock = threading.Lock()
        self._t0 = time.monotonic()

    # ---------------------------------------------------------------- host -> adapter
    def poll(self, timeout_s: float = 0.0) -> list[CanFrame]:
        """Read and answer what the host sent; return the frames it transmitted.

        Parameters
        ----------
        timeout_s : float
            Wait up to this long [s] for the first bytes (0 = do not wait).

        Returns
        -------
        list of CanFrame
            Frames accepted for transmission, in order. Commands are answered on the line;
            bad lines get a BELL.
        """
        if timeout_s > 0:
            r, _, _ = select.select([self._fd], [], [], timeout_s)
            if not r:
                return []
        frames: list[CanFrame] = []
        while True:
            try:
                chunk = os.read(self._fd, 4096)
            except BlockingIOError:
                break
            except OSError as e:
                if e.errno == errno.EIO:  # no client attached to the follower
                    if timeout_s > 0:
                        time.sleep(timeout_s)
                    break
                raise
            if not chunk:
                break
            self._feed(chunk, frames)
        return frames

    def _feed(self, chunk: bytes, frames: list[CanFrame]) -> None:
        for b in chunk:
            if b == 0x0D:  # '\r' ends a command
                if self._discarding:
                    self._discarding = False  # the BELL was sent when the line overran
                else:
                    frame = self._handle_line(bytes(self._buf))
                    if frame is not None:
                        frames.append(frame)
                self._buf.clear()
            elif b == 0x0A and not self._buf:
                continue  # tolerate "\r\n" line ends
            elif not self._discarding:
                self._buf.append(b)
                if len(self._buf) > _MAX_LINE:
                    self._discarding = True
                    self._buf.clear()
                    self._bell()

    def _bell(self) -> None:
        self.stats.bad_lines += 1
        self._write(_BELL)

    def _handle_line(self, raw: bytes) -> CanFrame | None:
        if not raw:
            return None  # python-can sends an empty line as its "no data bit rate" code
        try:
            line = raw.decode("ascii")
        except UnicodeDecodeError:
            self._bell()
            return None
        if not line.isprintable():
            self._bell()
            return None
        cmd, arg = line[0], line[1:]
        if cmd in _FRAME_KINDS:
            return self._handle_frame(cmd, arg)
        reply = self._handle_command(cmd, arg)
        if reply is None:
            self._bell()
        else:
            self._write(reply.encode("ascii") + _OK)
        return None

    def _handle_command(self, cmd: str, arg: str) -> str | None:
        """Apply one non-frame command; return the reply text (without ``\\r``) or ``None``
        for BELL."""
        if cmd == "O" and arg == "":
            self.is_open, self.listen_only = True, False
            return ""
        if cmd == "L" and arg == "":
            self.is_open, self.listen_only = True, True
            return ""
        if cmd == "C" and arg == "":
            self.is_open, self.listen_only = False, False
            return ""
        if cmd == "S" and arg in SLCAN_BITRATES and not self.is_open:
            self.bitrate = SLCAN_BITRATES[arg]
            return ""
        if cmd == "s" and len(arg) == 4 and set(arg) <= _HEX and not self.is_open:
            self.bitrate = None  # custom BTR0/BTR1 timing: rate unknown here
            return ""
        if cmd == "Y" and arg in SLCAN_DATA_BITRATES and not self.is_open and self.fd_capable:
            self.data_bitrate = SLCAN_DATA_BITRATES[arg]
            return ""
        if cmd == "Z" and arg in ("0", "1"):
            self.timestamps = arg == "1"
            return ""
        if cmd in ("M", "m") and len(arg) == 8 and set(arg) <= _HEX:
            return ""
        if cmd == "V" and arg == "":
            return "V" + self.version
        if cmd == "v" and arg == "":
            return "v" + self.version
        if cmd == "N" and arg == "":
            return "N" + self.serial_number
        if cmd == "F" and arg == "":
            return "F00"
        return None

    def _handle_frame(self, cmd: str, arg: str) -> CanFrame | None:
        extended, fd, brs = _FRAME_KINDS[cmd]
        frame = _decode_slcan_frame(arg, extended, fd, brs) if (self.fd_capable or not fd) else None
        if frame is None:
            self._bell()
            return None
        if not self.is_open or self.listen_only:
            self.stats.refused_from_host += 1
            self._write(_BELL)
            return None
        self.stats.frames_from_host += 1
        self._write(b"Z\r" if extended else b"z\r")
        return frame

    # ---------------------------------------------------------------- adapter -> host
    def send(self, frame: CanFrame) -> bool:
        """Deliver a frame "received from the bus" to the host.

        Parameters
        ----------
        frame : CanFrame
            The frame. CAN FD frames need ``fd_capable``.

        Returns
        -------
        bool
            ``False`` if the channel is closed (the frame is dropped, as an adapter does).

        Raises
        ------
        ValueError
            For a CAN FD frame on a server that is not ``fd_capable``.
        """
        if frame.is_fd and not self.fd_capable:
            raise ValueError("this slcan server is not CAN FD capable")
        if not self.is_open:
            self.stats.refused_to_host += 1
            return False
        line = encode_slcan_line(frame)
        if self.timestamps:
            ms = int((time.monotonic() - self._t0) * 1000) % 60_000
            line += f"{ms:04X}"
        self._write(line.encode("ascii") + _OK)
        self.stats.frames_to_host += 1
        return True

    def _write(self, data: bytes, timeout_s: float = 1.0) -> None:
        with self._write_lock:
            view = memoryview(data)
            done = 0
            deadline = time.monotonic() + timeout_s
            while done < len(view):
                try:
                    done += os.write(self._fd, view[done:])
                except BlockingIOError:
                    left = deadline - time.monotonic()
                    if left <= 0:
                        return  # the host stopped reading; drop the rest of the line
                    select.select([], [self._fd], [], min(left, 0.05))
                except OSError as e:
                    if e.errno == errno.EIO:
                        return
                    raise

    # ---------------------------------------------------------------- loop
    def serve(
        self,
        stop: threading.Event,
        on_frame: Callable[[CanFrame], Iterable[CanFrame] | None] | None = None,
        poll_interval_s: float = 0.01,
    ) -> None:
        """Serve until ``stop`` is set: poll, and pass each host frame to ``on_frame``; the
        frames it returns are sent back to the host.

        Parameters
        ----------
        stop : threading.Event
            Set it to return.
        on_frame : callable, optional
            ``on_frame(frame) -> iterable of CanFrame or None``.
        poll_interval_s : float
            Longest wait [s] per poll, i.e. the reaction time to ``stop``.
        """
        while not stop.is_set():
            for frame in self.poll(poll_interval_s):
                if on_frame is not None:
                    for reply in on_frame(frame) or ():
                        self.send(reply)


def _decode_slcan_frame(arg: str, extended: bool, fd: bool, brs: bool) -> CanFrame | None:
    """The frame of an slcan frame line, from the part after its command letter (which gave
    ``extended``, ``fd`` and ``brs``); ``None`` if malformed. The inverse of
    :func:`encode_slcan_line`."""
    id_len = 8 if extended else 3
    if len(arg) < id_len + 1 or not set(arg) <= _HEX:
        return None
    can_id = int(arg[:id_len], 16)
    dlc = int(arg[id_len], 16)
    if fd:
        n = fd_dlc_to_len(dlc)
    elif dlc > 8:
        return None
    else:
        n = dlc
    data_hex = arg[id_len + 1 :]
    if len(data_hex) != 2 * n:
        return None
    try:
        return CanFrame(can_id, bytes.fromhex(data_hex), extended, fd, brs)
    except ValueError:
        return None  # id out of range


def encode_slcan_line(frame: CanFrame) -> str:
    """The slcan line (without ``\\r``) of a frame, e.g. ``t1232ABCD``: ASCII for an slcan
    adapter, not the protocol's COBS frame (that is :func:`twmr._core.encode_frame`)."""
    if frame.is_fd:
        letter = "b" if frame.bitrate_switch else "d"
    else:
        letter = "t"
    if frame.is_extended:
        letter = letter.upper()
        head = f"{letter}{frame.arbitration_id:08X}"
    else:
        head = f"{letter}{frame.arbitration_id:03X}"
    return f"{head}{frame.dlc:X}{frame.data.hex().upper()}"


def main(argv: Sequence[str] | None = None) -> int:
    """Serve an slcan adapter on a new pty; print its device path on stdout.

    ``python -m twmr.link.slcan_server [--echo]``. With ``--echo`` every frame the host sends
    is sent back unchanged. Stops on SIGINT/SIGTERM or when stdin reaches EOF (so a parent
    process can stop it by closing the pipe).
    """
    from .pty import open_pty

    parser = argparse.ArgumentParser(description=main.__doc__)
    parser.add_argument("--echo", action="store_true", help="send every host frame back")
    parser.add_argument(
        "--no-stdin-eof", action="store_true", help="do not stop when stdin reaches EOF"
    )
    args = parser.parse_args(argv)
    with open_pty() as pty:
        server = SlcanServer(pty.master_fd)
        print(pty.device, flush=True)
        watch_stdin = not args.no_stdin_eof and sys.stdin is not None
        stdin_fd = sys.stdin.fileno() if watch_stdin else None
        try:
            while True:
                fds = [pty.master_fd] + ([stdin_fd] if stdin_fd is not None else [])
                r, _, _ = select.select(fds, [], [], 0.5)
                if stdin_fd is not None and stdin_fd in r and not os.read(stdin_fd, 1024):
                    break
                for frame in server.poll():
                    if args.echo:
                        server.send(frame)
        except KeyboardInterrupt:
            pass
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

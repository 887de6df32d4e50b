"""A byte link over a serial port (UART, USB CDC, USB-serial bridge, or a pty), with the
link-budget checks that bound the control rate.

Only raw bytes move here; framing (COBS, CRC-32C) and messages are the protocol codec's job.
"""

from __future__ import annotations

import math
import os
import re
import time
from pathlib import Path
from typing import Any

from .closing import Closing
from .errors import LinkBudgetError, LinkError

__all__ = [
    "BITS_PER_BYTE_8N1",
    "DEFAULT_HEADROOM",
    "SerialLink",
    "check_latency_timer",
    "check_rate",
    "max_tick_rate_hz",
]

#: Bits on the wire per byte with 8N1 framing: start bit, 8 data bits, stop bit.
BITS_PER_BYTE_8N1 = 10

#: Fraction of a link's byte rate kept free by :func:`check_rate` (0.2 = use at most 80 %).
#: It covers inter-byte gaps of real UARTs and USB bridges, an occasional retransmission or
#: parameter exchange sharing the link, and clock tolerance between the two ends.
DEFAULT_HEADROOM = 0.2

_TTYUSB = re.compile(r"^ttyUSB\d+$")


def max_tick_rate_hz(baudrate: int, bytes_per_tick: int) -> float:
    """Highest tick rate [Hz] a serial link can carry, with no headroom.

    Parameters
    ----------
    baudrate : int
        Line rate [Bd = bit/s], 8N1 framing (10 bits per byte).
    bytes_per_tick : int
        Bytes per control tick on the busiest direction of a full-duplex link, or in both
        directions together on a half-duplex one (RS-485) or a strictly request/response loop.

    Returns
    -------
    float
        ``baudrate / (10 * bytes_per_tick)`` [Hz].
    """
    if baudrate <= 0 or bytes_per_tick <= 0:
        raise ValueError(
            f"baudrate and bytes_per_tick must be positive, got {baudrate}, {bytes_per_tick}"
        )
    return baudrate / (BITS_PER_BYTE_8N1 * bytes_per_tick)


def check_rate(
    baudrate: int,
    bytes_per_tick: int,
    tick_rate_hz: float,
    headroom: float = DEFAULT_HEADROOM,
) -> float:
    """Refuse a tick rate the serial link cannot carry with ``headroom`` to spare.

    Parameters
    ----------
    baudrate : int
        Line rate [Bd], 8N1.
    bytes_per_tick : int
        Bytes per tick (see :func:`max_tick_rate_hz`).
    tick_rate_hz : float
        Requested control rate [Hz].
    headroom : float
        Fraction of the byte rate kept free, 0 <= headroom < 1 (default 0.2: at most 80 % of
        the link is used).

    Returns
    -------
    float
        The link utilisation the rate needs (needed / available byte rate, 0..1).

    Raises
    ------
    LinkBudgetError
        If ``bytes_per_tick * tick_rate_hz`` exceeds ``(1 - headroom) * baudrate / 10``.
        The message names the baud rate, the bytes per tick, the needed and the available
        byte rates, and the highest rate that fits.
    """
    if not 0.0 <= headroom < 1.0:
        raise ValueError(f"headroom must be in [0, 1), got {headroom}")
    if tick_rate_hz <= 0:
        raise ValueError(f"tick_rate_hz must be positive, got {tick_rate_hz}")
    available = baudrate / BITS_PER_BYTE_8N1
    needed = bytes_per_tick * tick_rate_hz
    usable = (1.0 - headroom) * available
    if needed > usable:
        best = max_tick_rate_hz(baudrate, bytes_per_tick) * (1.0 - headroom)
        raise LinkBudgetError(
            f"serial link at {baudrate} Bd (8N1) cannot carry {bytes_per_tick} bytes per tick at "
            f"{tick_rate_hz:g} Hz: needs {needed:.0f} B/s, the link has {available:.0f} B/s "
            f"({usable:.0f} B/s usable with {headroom:.0%} headroom); the highest tick rate "
            f"that fits is {math.floor(best)} Hz. Use a higher baud rate, fewer bytes per tick "
            f"or a lower tick rate."
        )
    return needed / available


def check_latency_timer(port: str, sysfs_root: str | os.PathLike[str] = "/sys") -> str | None:
    """Warn when a USB-serial bridge buffers bytes for longer than 1 ms.

    FTDI bridges hold received bytes for up to their latency timer (16 ms by default) before
    sending a USB packet, which caps a request/response loop at about 1 / latency (62 Hz).

    Parameters
    ----------
    port : str
        Serial device, e.g. ``/dev/ttyUSB0`` or a ``/dev/serial/by-id/...`` symlink to one.
    sysfs_root : str or path-like
        Root of sysfs (for tests).

    Returns
    -------
    str or None
        A warning with the fix if ``/sys/bus/usb-serial/devices/ttyUSBn/latency_timer`` is
        above 1 ms; ``None`` for ptys, native UARTs, CDC-ACM devices, or when the value cannot
        be read.
    """
    name = os.path.basename(os.path.realpath(port)) if port.startswith("/") else port
    if not _TTYUSB.match(name):
        return None
    path = Path(sysfs_root) / "bus" / "usb-serial" / "devices" / name / "latency_timer"
    try:
        latency_ms = int(path.read_text().strip())
    except (OSError, ValueError):
        return None
    if latency_ms <= 1:
        return None
    return (
        f"{port}: USB-serial latency timer is {latency_ms} ms ({path}); the bridge holds "
        f"received bytes up to that long, capping a request/response loop at about "
        f"{1000 / latency_ms:.0f} Hz. Set it to 1 ms: `echo 1 | sudo tee {path}` "
        f'(or a udev rule with ATTR{{latency_timer}}="1").'
    )


class SerialLink(Closing):
    """Raw bytes over a serial port with pyserial.

    Parameters
    ----------
    port : str
        Device path (``/dev/ttyUSB0``, ``/dev/ttyACM0``, a pty follower ``/dev/pts/N``) or a
        pyserial URL (``loop://``, ``socket://host:port``).
    baudrate : int
        Line rate [Bd]; ignored by ptys and USB CDC devices.
    timeout_s : float
        Read timeout [s] of the underlying port: the granularity of :meth:`read`.
    **kwargs
        Passed to ``serial.serial_for_url`` (``rtscts``, ``exclusive``, ...).

    Raises
    ------
    LinkError
        If the port cannot be opened.
    """

    def __init__(
        self,
        port: str,
        baudrate: int = 921600,
        timeout_s: float = 0.01,
        **kwargs: Any,
    ) -> None:
        import serial

        self.port = port
        self.baudrate = baudrate
        self._serial_exc: type[Exception] = serial.SerialException
        try:
            self._ser = serial.serial_for_url(port, baudrate=baudrate, timeout=timeout_s, **kwargs)
        except (serial.SerialException, OSError, ValueError) as e:
            raise LinkError(f"cannot open serial port {port!r} at {baudrate} Bd: {e}") from e
        self.latency_warning = check_latency_timer(port)

    @property
    def is_open(self) -> bool:
        """Whether the port is open."""
        return bool(self._ser.is_open)

    def write(self, data: bytes) -> None:
        """Write all of ``data`` (blocks until the OS has taken it).

        Raises
        ------
        LinkError
            If the port fails (unplugged, closed).
        """
        try:
            self._ser.write(data)
        except (self._serial_exc, OSError) as e:
            raise LinkError(f"write to {self.port!r} failed: {e}") from e

    def read_available(self, max_bytes: int = 4096) -> bytes:
        """Return the bytes received so far (at most ``max_bytes``) without waiting.

        Returns
        -------
        bytes
            Possibly empty.
        """
        try:
            n = self._ser.in_waiting
            if n <= 0:
                return b""
            return bytes(self._ser.read(min(n, max_bytes)))
        except (self._serial_exc, OSError) as e:
            raise LinkError(f"read from {self.port!r} failed: {e}") from e

    def read(self, n: int, timeout_s: float | None = None) -> bytes:
        """Read up to ``n`` bytes, waiting at most about ``timeout_s``.

        Parameters
        ----------
        n : int
            Bytes wanted.
        timeout_s : float or None
            Overall timeout [s]; ``None`` uses the port's ``timeout_s``. Resolution is the
            port's ``timeout_s``.

        Returns
        -------
        bytes
            ``n`` bytes, or fewer if the timeout expired.
        """
        if timeout_s is None:
            timeout_s = self._ser.timeout or 0.0
        deadline = time.monotonic() + timeout_s
        buf = bytearray()
        try:
            while len(buf) < n:
                buf += self._ser.read(n - len(buf))
                if time.monotonic() >= deadline:
                    break
        except (self._serial_exc, OSError) as e:
            raise LinkError(f"read from {self.port!r} failed: {e}") from e
        return bytes(buf)

    def reset_input(self) -> None:
        """Drop received bytes not read yet."""
        self._ser.reset_input_buffer()

    def close(self) -> None:
        """Close the port (idempotent)."""
        self._ser.close()

    def __repr__(self) -> str:
        return f"SerialLink(port={self.port!r}, baudrate={self.baudrate})"

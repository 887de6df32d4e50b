"""Raw CAN frames through python-can, and the CAN bus budget that bounds the control rate.

Worst-case frame length
-----------------------
Classic frame, 11-bit id, ``n`` data bytes. The bits subject to bit stuffing are SOF (1),
id (11), RTR (1), IDE (1), r0 (1), DLC (4), data (8n) and CRC (15): ``34 + 8n``. The worst
case inserts a stuff bit after the first 5 equal bits and then after every 4 (each stuff bit
starts the next run), i.e. ``floor((34 + 8n - 1) / 4)`` stuff bits. Then come, unstuffed, the
CRC delimiter (1), ACK slot and delimiter (2), EOF (7) and the interframe space (3): 13 bits.
For ``n = 8``: 98 + 24 + 13 = **135 bits**, so 6 frames take 810 bits = 810 us at 1 Mbit/s,
the field notes' figure (and ``ismc_proto::can_classic_frame_bits(8)``). With a 29-bit id the
stuffed part is ``54 + 8n`` bits (SRR, IDE, 18 more id bits, r1): 160 bits for ``n = 8``.

CAN FD frame (ISO 11898-1:2015) with ``n`` data bytes, counted in two phases:

* nominal (arbitration) bit rate: SOF, id (11), RRS, IDE, FDF, res, BRS = 17 bits (36 with a
  29-bit id: SRR, IDE, 18 id bits in between), plus worst-case stuffing ``floor((17 - 1) / 4)``;
  and at the end CRC delimiter, ACK, ACK delimiter, EOF and interframe space = 13 bits
  (counting the CRC delimiter at the nominal rate is slightly pessimistic);
* data bit rate: ESI, DLC (4), data (8n) with worst-case dynamic stuffing
  ``floor((5 + 8n - 1) / 4)``; the stuff count (4) and CRC (17 bits up to 16 data bytes, 21
  above) with their fixed stuff bits (one per 4 bits: 6, or 7 with CRC-21).

With 1 / 5 Mbit/s a 16-byte and a 32-byte FD frame take 72.6 + 105.6 = 178.2 us, the field
notes' "178 us"; a classic 8-byte Command plus a 48-byte FD Sensor take 135 + 137.6 us.

A control tick's frames
-----------------------
Which frames a tick puts on the bus, how long and how often, is a protocol fact with one home,
``ismc_proto::CAN_CLASSIC_CYCLE`` / ``CAN_FD_CYCLE``, read here through
:data:`twmr.protocol.CAN_CYCLE`; this module only adds up their worst-case bits
(:func:`can_bits_per_tick`, :func:`can_tick_time_s`). On classic CAN a tick is the host's
Command and the MCU's motion, gyro and accel frames (4 x 135 bits) and a status frame every 10
ticks (13.5 bits on average): 553.5 bits, so 1 kHz loads a 1 Mbit/s bus to 55.4 %, within the
60 % the host allows (:data:`twmr.protocol.CAN_MAX_BUS_LOAD`), whose ceiling is 1 084 Hz.
"""

from __future__ import annotations

import math
import time
from typing import Any, cast

from .. import protocol
from .can_frame import CAN_FD_LENGTHS, CanFrame
from .closing import Closing
from .errors import LinkBudgetError, LinkError

__all__ = [
    "CanLink",
    "can_bits_per_tick",
    "can_bus_load",
    "can_classic_frame_bits",
    "can_fd_frame_bits",
    "can_frame_time_s",
    "can_tick_time_s",
    "check_rate_can",
    "max_tick_rate_hz_can",
    "max_tick_rate_hz_can_layout",
]

_TAIL_BITS = 13  # CRC delimiter 1 + ACK slot 1 + ACK delimiter 1 + EOF 7 + interframe space 3


def _worst_stuff_bits(stuffed_bits: int) -> int:
    """Worst-case dynamic stuff bits in a region of ``stuffed_bits`` bits."""
    return (stuffed_bits - 1) // 4 if stuffed_bits > 0 else 0


def can_classic_frame_bits(payload_bytes: int = 8, extended: bool = False) -> int:
    """Worst-case bits on the bus of one classic data frame, incl. stuffing and the 3-bit
    interframe space (see the module docs).

    Parameters
    ----------
    payload_bytes : int
        Data bytes, 0..8.
    extended : bool
        29-bit id.

    Returns
    -------
    int
        Bits; 135 for 8 bytes and an 11-bit id.
    """
    if not 0 <= payload_bytes <= 8:
        raise ValueError(f"a classic CAN frame carries 0..8 bytes, got {payload_bytes}")
    stuffed = (54 if extended else 34) + 8 * payload_bytes
    return stuffed + _worst_stuff_bits(stuffed) + _TAIL_BITS


def _fd_padded_len(payload_bytes: int) -> int:
    for n in CAN_FD_LENGTHS:
        if n >= payload_bytes:
            return n
    raise ValueError(f"a CAN FD frame carries at most 64 bytes, got {payload_bytes}")


def can_fd_frame_bits(payload_bytes: int, extended: bool = False) -> tuple[int, int]:
    """Worst-case bits of one CAN FD data frame, split by bit rate (see the module docs).

    Parameters
    ----------
    payload_bytes : int
        Data bytes, 0..64; rounded up to the next FD length (padding), e.g. 40 -> 48.
    extended : bool
        29-bit id.

    Returns
    -------
    tuple of int
        ``(nominal_bits, data_bits)``: bits sent at the nominal (arbitration) bit rate and at
        the data bit rate.
    """
    if payload_bytes < 0:
        raise ValueError(f"payload_bytes must be >= 0, got {payload_bytes}")
    n = _fd_padded_len(payload_bytes)
    header = 36 if extended else 17
    nominal = header + _worst_stuff_bits(header) + _TAIL_BITS
    dynamic = 5 + 8 * n  # ESI, DLC, data
    crc_field, fixed_stuff = (4 + 17, 6) if n <= 16 else (4 + 21, 7)
    data = dynamic + _worst_stuff_bits(dynamic) + crc_field + fixed_stuff
    return nominal, data


def can_frame_time_s(
    payload_bytes: int = 8,
    bitrate: int = 1_000_000,
    fd: bool = False,
    data_bitrate: int | None = None,
    extended: bool = False,
) -> float:
    """Worst-case time [s] one data frame occupies the bus, incl. interframe space.

    Parameters
    ----------
    payload_bytes : int
        Data bytes.
    bitrate : int
        Nominal (arbitration) bit rate [bit/s].
    fd : bool
        CAN FD frame.
    data_bitrate : int or None
        CAN FD data-phase bit rate [bit/s] (bit-rate switch); ``None`` = no switch.
    extended : bool
        29-bit id.
    """
    if bitrate <= 0:
        raise ValueError(f"bitrate must be positive, got {bitrate}")
    if not fd:
        return can_classic_frame_bits(payload_bytes, extended) / bitrate
    nominal, data = can_fd_frame_bits(payload_bytes, extended)
    return nominal / bitrate + data / (data_bitrate or bitrate)


def max_tick_rate_hz_can(
    frames_per_tick: int,
    bitrate: int = 1_000_000,
    fd: bool = False,
    data_bitrate: int | None = None,
    payload_bytes: int = 8,
    extended: bool = False,
) -> float:
    """Highest tick rate [Hz] a CAN bus carries with ``frames_per_tick`` worst-case frames per
    tick and nothing else on the bus (no headroom).

    Parameters
    ----------
    frames_per_tick : int
        Frames per control tick, both directions together (CAN is one shared medium).
    bitrate, fd, data_bitrate, payload_bytes, extended
        As in :func:`can_frame_time_s`; all frames are assumed to be this size.

    Returns
    -------
    float
        ``1 / (frames_per_tick * frame_time)`` [Hz]; about 925.9 Hz for 8 classic 8-byte
        frames at 1 Mbit/s.
    """
    if frames_per_tick <= 0:
        raise ValueError(f"frames_per_tick must be positive, got {frames_per_tick}")
    t = can_frame_time_s(payload_bytes, bitrate, fd, data_bitrate, extended)
    return 1.0 / (frames_per_tick * t)


def _cycle(fd: bool) -> list[dict[str, Any]]:
    return list(protocol.CAN_CYCLE["fd" if fd else "classic"])


def can_bits_per_tick(fd: bool = False) -> tuple[float, float]:
    """Worst-case bits one control tick puts on the bus, averaged over the frames sent every
    few ticks, from the protocol's frame table (:data:`twmr.protocol.CAN_CYCLE`).

    Parameters
    ----------
    fd : bool
        The CAN FD layout (classic Command, one 48-byte FD sensor frame) instead of the classic
        one.

    Returns
    -------
    tuple of float
        ``(nominal_bits, data_bits)``: bits at the nominal rate and at the FD data rate (0 for
        the classic layout). Classic: 553.5 bits.
    """
    nominal = data = 0.0
    for f in _cycle(fd):
        if f["fd"]:
            n, d = can_fd_frame_bits(int(f["len"]))
        else:
            n, d = can_classic_frame_bits(int(f["len"])), 0
        nominal += n / int(f["every_ticks"])
        data += d / int(f["every_ticks"])
    return nominal, data


def can_tick_time_s(
    fd: bool = False, bitrate: int = 1_000_000, data_bitrate: int | None = None
) -> float:
    """Worst-case bus time [s] of one control tick (see :func:`can_bits_per_tick`).

    Parameters
    ----------
    fd : bool
        The CAN FD layout.
    bitrate : int
        Nominal (arbitration) bit rate [bit/s].
    data_bitrate : int or None
        CAN FD data-phase bit rate [bit/s]; ``None`` = the nominal rate.
    """
    if bitrate <= 0:
        raise ValueError(f"bitrate must be positive, got {bitrate}")
    nominal, data = can_bits_per_tick(fd)
    return nominal / bitrate + data / (data_bitrate or bitrate)


def can_bus_load(
    tick_rate_hz: float,
    fd: bool = False,
    bitrate: int = 1_000_000,
    data_bitrate: int | None = None,
) -> float:
    """Bus load (0..1, worst case) of the protocol's frames at ``tick_rate_hz`` [Hz]; 0.5535
    for 1 kHz on classic CAN at 1 Mbit/s."""
    return tick_rate_hz * can_tick_time_s(fd, bitrate, data_bitrate)


def max_tick_rate_hz_can_layout(
    fd: bool = False,
    bitrate: int = 1_000_000,
    data_bitrate: int | None = None,
    max_load: float | None = None,
) -> float:
    """Highest tick rate [Hz] at which the protocol's frames load the bus to at most
    ``max_load`` (default :data:`twmr.protocol.CAN_MAX_BUS_LOAD`, 60 %): 1 084 Hz on classic
    CAN at 1 Mbit/s."""
    load = protocol.CAN_MAX_BUS_LOAD if max_load is None else max_load
    return load / can_tick_time_s(fd, bitrate, data_bitrate)


def check_rate_can(
    tick_rate_hz: float,
    bitrate: int = 1_000_000,
    fd: bool = False,
    data_bitrate: int | None = None,
    max_load: float | None = None,
) -> float:
    """Refuse a tick rate whose frames (the protocol's, :func:`can_bits_per_tick`) would load
    the CAN bus above ``max_load`` (default :data:`twmr.protocol.CAN_MAX_BUS_LOAD`, 60 %).

    Parameters
    ----------
    tick_rate_hz : float
        Control tick rate [Hz].
    bitrate : int
        Nominal (arbitration) bit rate [bit/s].
    fd : bool
        The CAN FD layout.
    data_bitrate : int or None
        CAN FD data-phase bit rate [bit/s].
    max_load : float or None
        Highest bus load allowed (0..1].

    Returns
    -------
    float
        Bus load the rate needs (0..1).

    Raises
    ------
    LinkBudgetError
        Naming the layout, the bit rates, the bus time per tick needed and available, and the
        highest tick rate that fits.
    """
    limit = protocol.CAN_MAX_BUS_LOAD if max_load is None else max_load
    if not 0.0 < limit <= 1.0:
        raise ValueError(f"max_load must be in (0, 1], got {limit}")
    if tick_rate_hz <= 0:
        raise ValueError(f"tick_rate_hz must be positive, got {tick_rate_hz}")
    t_tick = can_tick_time_s(fd, bitrate, data_bitrate)
    period = 1.0 / tick_rate_hz
    load = t_tick / period
    if load > limit:
        kind = (
            f"CAN FD {bitrate}/{data_bitrate or bitrate} bit/s"
            if fd
            else f"classic CAN {bitrate} bit/s"
        )
        frames = ", ".join(
            f"{f['name']}{'' if f['every_ticks'] == 1 else ' every ' + str(f['every_ticks'])}"
            for f in _cycle(fd)
        )
        best = max_tick_rate_hz_can_layout(fd, bitrate, data_bitrate, limit)
        raise LinkBudgetError(
            f"{kind} cannot carry the protocol's frames ({frames}) at {tick_rate_hz:g} Hz: "
            f"they need {t_tick * 1e6:.1f} us of bus time (worst case) per {period * 1e6:.1f} "
            f"us period, {load:.0%} of the bus, over the {limit:.0%} allowed; the highest tick "
            f"rate that fits is {math.floor(best)} Hz."
        )
    return load


class CanLink(Closing):
    """Send and receive raw CAN frames through a python-can bus.

    Parameters
    ----------
    channel : str
        Channel: the serial device for ``slcan`` (``/dev/ttyACM0``, a pty ``/dev/pts/N``),
        ``can0`` for ``socketcan``, ...
    interface : str
        python-can interface name (``slcan``, ``socketcan``, ``virtual``, ...).
    bitrate : int
        Nominal bit rate [bit/s].
    slcan_reader : {"fast", "stock"}
        With ``interface="slcan"`` (keyword only): ``"fast"`` opens the adapter with
        :class:`twmr.link.slcan_fast.FastSlcanBus`, which reads the port in bulk; ``"stock"``
        with python-can's own ``slcan`` interface, which reads it one byte per call (too slow
        for the classic layout at 1 kHz on a slow machine).
    data_bitrate : int or None
        CAN FD data bit rate [bit/s] (keyword only). For ``slcan`` it must be 2 or 5 Mbit/s
        (python-can sends ``Y2``/``Y5``); for other interfaces it is passed on with ``fd=True``.
    **kwargs
        Passed to ``can.Bus``. For ``slcan`` note ``sleep_after_open`` (python-can waits 2 s
        after opening the port by default, for adapters that reset on open; pass 0 for a pty).

    Raises
    ------
    LinkError
        If the bus cannot be opened (bad channel, unknown interface, invalid bit rate).
    """

    def __init__(
        self,
        channel: str,
        interface: str = "slcan",
        bitrate: int = 1_000_000,
        *,
        data_bitrate: int | None = None,
        slcan_reader: str = "fast",
        **kwargs: Any,
    ) -> None:
        import can

        if slcan_reader not in ("fast", "stock"):
            raise ValueError(f"slcan_reader {slcan_reader!r}: allowed are 'fast', 'stock'")
        self.channel = channel
        self.slcan_reader = slcan_reader
        self.interface = interface
        self.bitrate = bitrate
        self.data_bitrate = data_bitrate
        self.error_frames = 0
        self.remote_frames = 0
        self._can = can
        self._closed = False
        if data_bitrate is not None and interface != "slcan":
            kwargs.setdefault("fd", True)
            kwargs.setdefault("data_bitrate", data_bitrate)
        try:
            if interface == "slcan" and slcan_reader == "fast":
                from .slcan_fast import FastSlcanBus

                self._bus: Any = FastSlcanBus(channel, bitrate=bitrate, **kwargs)
            else:
                self._bus = cast(
                    Any, can.Bus(interface=interface, channel=channel, bitrate=bitrate, **kwargs)
                )
        except (can.CanError, ValueError, OSError, ImportError) as e:
            raise LinkError(
                f"cannot open CAN interface {interface!r} channel {channel!r} at {bitrate} "
                f"bit/s: {e}"
            ) from e
        if data_bitrate is not None and interface == "slcan":
            try:
                self._bus.set_bitrate(bitrate, data_bitrate)
            except (can.CanError, ValueError, OSError) as e:
                self._bus.shutdown()
                raise LinkError(
                    f"slcan channel {channel!r}: cannot set data bit rate {data_bitrate}: {e}"
                ) from e

    @property
    def bus(self) -> Any:
        """The underlying ``can.BusABC`` (for what this wrapper does not cover)."""
        return self._bus

    def send(
        self,
        arbitration_id: int,
        data: bytes,
        is_fd: bool = False,
        *,
        is_extended: bool | None = None,
        bitrate_switch: bool | None = None,
        timeout_s: float | None = None,
    ) -> None:
        """Transmit one data frame.

        Parameters
        ----------
        arbitration_id : int
            CAN id.
        data : bytes
            Payload (0..8 bytes classic; an FD length for CAN FD).
        is_fd : bool
            CAN FD frame.
        is_extended : bool or None
            29-bit id; ``None`` = only if the id does not fit 11 bits.
        bitrate_switch : bool or None
            FD bit-rate switch; ``None`` = when ``is_fd`` and a ``data_bitrate`` was given.
        timeout_s : float or None
            Write timeout [s] (``None`` blocks).

        Raises
        ------
        LinkError
            If the frame is invalid or the bus fails.
        """
        if is_extended is None:
            is_extended = arbitration_id > 0x7FF
        if bitrate_switch is None:
            bitrate_switch = is_fd and self.data_bitrate is not None
        try:
            frame = CanFrame(arbitration_id, bytes(data), is_extended, is_fd, bitrate_switch)
        except ValueError as e:
            raise LinkError(f"invalid CAN frame for {self.channel!r}: {e}") from e
        self.send_frame(frame, timeout_s)

    def send_frame(self, frame: CanFrame, timeout_s: float | None = None) -> None:
        """Transmit a :class:`CanFrame` (see :meth:`send`)."""
        can = self._can
        try:
            msg = can.Message(
                arbitration_id=frame.arbitration_id,
                data=frame.data,
                is_extended_id=frame.is_extended,
                is_fd=frame.is_fd,
                bitrate_switch=frame.bitrate_switch,
                check=True,
            )
            self._bus.send(msg, timeout=timeout_s)
        except (can.CanError, ValueError, OSError) as e:
            raise LinkError(
                f"CAN send of id 0x{frame.arbitration_id:X} on {self.channel!r} failed: {e}"
            ) from e

    def recv(self, timeout_s: float | None = 0.0) -> CanFrame | None:
        """Receive one data frame.

        Error frames (counted in :attr:`error_frames`) and remote frames (counted in
        :attr:`remote_frames`) are skipped.

        Parameters
        ----------
        timeout_s : float or None
            Longest wait [s]; ``None`` waits forever, 0 polls.

        Returns
        -------
        CanFrame or None
            ``None`` when nothing arrived in time.

        Raises
        ------
        LinkError
            If the bus fails, or the adapter sent a line python-can could not parse.
        """
        can = self._can
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        while True:
            left = None if deadline is None else max(0.0, deadline - time.monotonic())
            try:
                msg = self._bus.recv(left)
            except (can.CanError, ValueError, OSError, IndexError) as e:
                raise LinkError(f"CAN receive on {self.channel!r} failed: {e}") from e
            if msg is None:
                return None
            if msg.is_error_frame:
                self.error_frames += 1
            elif msg.is_remote_frame:
                self.remote_frames += 1
            else:
                break
            if deadline is not None and time.monotonic() >= deadline:
                return None
        try:
            return CanFrame(
                msg.arbitration_id,
                bytes(msg.data),
                bool(msg.is_extended_id),
                bool(msg.is_fd),
                bool(msg.bitrate_switch) and bool(msg.is_fd),
            )
        except ValueError as e:
            raise LinkError(f"CAN receive on {self.channel!r}: invalid frame: {e}") from e

    def close(self) -> None:
        """Shut the bus down (idempotent)."""
        if self._closed:
            return
        self._closed = True
        try:
            self._bus.shutdown()
        except (self._can.CanError, OSError):
            pass

    def __repr__(self) -> str:
        reader = f", slcan_reader={self.slcan_reader!r}" if self.interface == "slcan" else ""
        return f"CanLink(channel={self.channel!r}, interface={self.interface!r}{reader})"

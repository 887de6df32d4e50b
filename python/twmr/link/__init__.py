"""Transport layer: raw bytes and raw CAN frames between processes and devices.

No protocol codec lives here (framing and messages are done in Rust); this package moves
bytes over serial ports and pseudo-terminals, CAN frames through python-can (including an
slcan adapter served on a pty, so host and virtual robot talk over real byte paths), checks
link budgets, times fixed-rate loops, and opens the link to a robot.

Modules
-------
pty
    :func:`open_pty`: pseudo-terminal pairs.
serial_link
    :class:`SerialLink` (pyserial), :func:`check_latency_timer`, serial link budget.
slcan_server
    :class:`SlcanServer`: the adapter side of the slcan protocol on a pty master.
can_link
    :class:`CanLink` (python-can), CAN bus budget with worst-case bit stuffing.
ticker
    :class:`Ticker`: absolute-deadline loop timing.
faults
    :class:`FaultSpec`, :class:`FaultyTransport`, :class:`FaultyCanBus`: seeded fault
    injection (drop, duplicate, corrupt, delay frames) for tests.
messages
    The message links (:class:`~twmr.link.messages.SerialMessageLink`,
    :class:`~twmr.link.messages.CanMessageLink`, the in-process one) through the Rust codec,
    and the one place that decides which back end a command opens:
    :class:`~twmr.link.messages.LinkArgs`, :func:`~twmr.link.messages.open_link` (message
    links) and :func:`~twmr.link.messages.open_port` (field-host ports). Not imported by
    ``import twmr.link``: ``from twmr.link.messages import open_link``.

pyserial and python-can are imported only when a :class:`SerialLink` or :class:`CanLink`
is created.
"""

from __future__ import annotations

from .can_frame import CAN_FD_LENGTHS, CanFrame
from .can_link import (
    CanLink,
    can_bits_per_tick,
    can_bus_load,
    can_classic_frame_bits,
    can_fd_frame_bits,
    can_frame_time_s,
    can_tick_time_s,
    check_rate_can,
    max_tick_rate_hz_can,
    max_tick_rate_hz_can_layout,
)
from .errors import LinkBudgetError, LinkError
from .faults import FaultSpec, FaultStats, FaultyCanBus, FaultyTransport, SerialFaultStats
from .pty import PtyPair, open_pty
from .serial_link import (
    SerialLink,
    check_latency_timer,
    check_rate,
    max_tick_rate_hz,
)
from .slcan_server import SlcanServer, SlcanStats, encode_slcan_line
from .ticker import Ticker, TickInfo, TickStats

__all__ = [
    "CAN_FD_LENGTHS",
    "CanFrame",
    "CanLink",
    "FaultSpec",
    "FaultStats",
    "FaultyCanBus",
    "FaultyTransport",
    "LinkBudgetError",
    "LinkError",
    "PtyPair",
    "SerialFaultStats",
    "SerialLink",
    "SlcanServer",
    "SlcanStats",
    "TickInfo",
    "TickStats",
    "Ticker",
    "can_bits_per_tick",
    "can_bus_load",
    "can_classic_frame_bits",
    "can_fd_frame_bits",
    "can_frame_time_s",
    "can_tick_time_s",
    "check_latency_timer",
    "check_rate",
    "check_rate_can",
    "encode_slcan_line",
    "max_tick_rate_hz",
    "max_tick_rate_hz_can",
    "max_tick_rate_hz_can_layout",
    "open_pty",
]

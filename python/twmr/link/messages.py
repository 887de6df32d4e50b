"""Where the robot is: the message links, and the one place that opens a link or a port.

Two kinds of link reach a robot's MCU:

- a *message link* (:class:`MessageLink`) carries protocol messages as dicts, encoded and
  decoded by the Rust protocol crate through the bindings (:func:`twmr._core.encode_frame`,
  :class:`twmr._core.FrameDecoder`, :func:`twmr._core.can_encode_message`,
  :class:`twmr._core.CanDecoder`), for the dict-message host :class:`twmr.runtime.Host` and the
  tools built on it (``twmr calibrate``);
- a *port* (:class:`twmr.host.Port`) carries the raw bytes or CAN frames of the field host
  :class:`twmr.host.FieldHost` (``twmr run``, ``twmr robot params``), which codes them in Rust.

Both are opened from the same command-line arguments, :class:`LinkArgs` (``--serial``,
``--slcan``, ``--baud``, ``--can-bitrate``, ``--can-base-id``, ``--fd``,
``--can-data-bitrate``, ``--slcan-reader``): a serial port, a CAN bus through an slcan
adapter, or, with neither, an in-process virtual robot. :func:`open_link` and
:func:`open_port` make that choice, and :meth:`LinkArgs.check` checks the arguments against
the link budget; nothing else does.
"""

from __future__ import annotations

import argparse
import time
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, fields
from typing import TYPE_CHECKING, Any, Generic, Protocol, TypeVar

from .. import _core, protocol
from .can_frame import CanFrame
from .can_link import CanLink, check_rate_can
from .closing import Closing
from .serial_link import SerialLink, check_rate

if TYPE_CHECKING:
    from ..host import Port, PortLock
    from ..scenario import Scenario
    from .faults import FaultSpec

__all__ = [
    "CanMessageLink",
    "InProcessLink",
    "LinkArgs",
    "Message",
    "MessageLink",
    "Opened",
    "SerialMessageLink",
    "open_link",
    "open_port",
]

#: The slcan readers ``--slcan-reader`` chooses from: the project's bulk reader, python-can's.
SLCAN_READERS = ("fast", "stock")

Message = dict[str, Any]
"""A protocol message as a dict (``{"type": "sensor", ...}``, see PROTOCOL.md)."""


class MessageLink(Closing, ABC):
    """A bidirectional link that carries protocol messages (``with link:`` closes it)."""

    @abstractmethod
    def send(self, msg: Message) -> None:
        """Send one message."""

    @abstractmethod
    def receive(self, timeout_s: float) -> list[Message]:
        """Messages that arrived, waiting at most ``timeout_s`` [s] for the first."""

    def describe_forbidden(self) -> bool:
        """True once a ``describe`` arrived intact with a value the protocol forbids (dropped
        by the decoder: this says why none came). False for a link that cannot tell."""
        return False


class SerialMessageLink(MessageLink):
    """Messages over a byte stream (COBS + CRC-32C frames, see firmware-bridge/PROTOCOL.md).

    Parameters
    ----------
    transport : object
        Anything with ``write(bytes)``, ``read_available() -> bytes`` and
        ``read(n, timeout_s) -> bytes``, e.g. :class:`twmr.link.SerialLink`.
    """

    def __init__(self, transport: Any) -> None:
        self.transport = transport
        self.decoder = _core.FrameDecoder()
        self._seq = 0

    def send(self, msg: Message) -> None:
        self.transport.write(_core.encode_frame(msg, self._seq))
        self._seq = (self._seq + 1) & 0xFF

    def receive(self, timeout_s: float) -> list[Message]:
        deadline = time.monotonic() + timeout_s
        while True:
            data = self.transport.read_available()
            if not data:
                data = self.transport.read(1, max(0.0, deadline - time.monotonic()))
                if data:
                    data += self.transport.read_available()
            out = [m for _, m in self.decoder.feed(data)] if data else []
            # a part of a frame is not a message: keep reading until one completes
            if out or time.monotonic() >= deadline:
                return out

    def describe_forbidden(self) -> bool:
        return self.decoder.describe_forbidden

    def close(self) -> None:
        self.transport.close()


class CanMessageLink(MessageLink):
    """Messages over CAN frames of one node (the ID map of firmware-bridge/PROTOCOL.md).

    Parameters
    ----------
    bus : object
        Anything with ``send_frame(CanFrame)`` and ``recv(timeout_s) -> CanFrame | None``,
        e.g. :class:`twmr.link.CanLink`.
    base_id : int
        The node's base identifier (a multiple of 16).
    fd : bool
        Use the CAN FD layout (the sensor in one 48-byte frame).
    """

    def __init__(
        self, bus: Any, base_id: int = protocol.DEFAULT_CAN_BASE, fd: bool = False
    ) -> None:
        self.bus = bus
        self.base_id = base_id
        self.fd = fd
        self.decoder = _core.CanDecoder(base_id)

    def send(self, msg: Message) -> None:
        for arb, data, is_fd in _core.can_encode_message(msg, self.base_id, self.fd):
            self.bus.send_frame(CanFrame(arb, bytes(data), is_fd=is_fd))

    def receive(self, timeout_s: float) -> list[Message]:
        deadline = time.monotonic() + timeout_s
        out: list[Message] = []
        while True:
            frame = self.bus.recv(max(0.0, deadline - time.monotonic()))
            while frame is not None:
                m = self.decoder.push(frame.arbitration_id, bytes(frame.data), frame.is_fd)
                if m is not None:
                    out.append(m)
                frame = self.bus.recv(0.0)
            # a sensor's frames arrive one by one: wait for a whole message
            if out or time.monotonic() >= deadline:
                return out

    def describe_forbidden(self) -> bool:
        return self.decoder.describe_forbidden

    def close(self) -> None:
        self.bus.close()


class InProcessLink(MessageLink):
    """In-process lock-step link to a :class:`twmr._core.VirtualRobot`: every command sent
    makes the robot run one tick with it (other messages are answered without a tick); what the
    robot sends back is received next.

    This is the in-process simulation the pty and slcan paths are compared against: the same
    firmware, plant and host code, with no byte path in between.

    Parameters
    ----------
    robot : twmr._core.VirtualRobot
        The robot.
    via_can : bool
        Carry the messages as CAN frames (classic layout) instead of serial frames.
    base_id : int
        The robot's CAN node base identifier, with ``via_can``.
    """

    def __init__(
        self, robot: Any, via_can: bool = False, base_id: int = protocol.DEFAULT_CAN_BASE
    ) -> None:
        self.robot = robot
        self.via_can = via_can
        self.base_id = base_id
        self.decoder = _core.FrameDecoder()
        self.can_decoder = _core.CanDecoder(base_id)
        self._pending: list[Message] = []
        self._seq = 0

    def send(self, msg: Message) -> None:
        if self.via_can:
            frames = _core.can_encode_message(msg, self.base_id, False)
            for arb, data, fd in self.robot.lockstep_can(frames):
                m = self.can_decoder.push(arb, bytes(data), fd)
                if m is not None:
                    self._pending.append(m)
        else:
            out = self.robot.lockstep(_core.encode_frame(msg, self._seq))
            self._seq = (self._seq + 1) & 0xFF
            self._pending.extend(m for _, m in self.decoder.feed(out))

    def receive(self, timeout_s: float) -> list[Message]:
        out, self._pending = self._pending, []
        return out

    def describe_forbidden(self) -> bool:
        return self.decoder.describe_forbidden or self.can_decoder.describe_forbidden


# ---------------------------------------------------------------- opening one


@dataclass(frozen=True)
class LinkArgs:
    """Where the robot is and how fast its link runs, as the command line gives it.

    Attributes
    ----------
    serial : str or None
        Serial device (``--serial``: ``/dev/ttyACM0``, ``/dev/pts/N``).
    slcan : str or None
        slcan adapter device (``--slcan``), for a CAN bus through python-can. With neither
        ``serial`` nor ``slcan`` the robot is an in-process virtual robot.
    baud : int
        Serial line rate [Bd] (``--baud``).
    can_bitrate : int
        CAN (arbitration) bit rate [bit/s] (``--can-bitrate``).
    can_base_id : int
        The CAN node's base id (``--can-base-id``).
    fd : bool
        CAN FD layout, the sensor in one frame (``--fd``).
    can_data_bitrate : int
        CAN FD data-phase bit rate [bit/s] (``--can-data-bitrate``).
    slcan_reader : str
        ``"fast"`` (:class:`twmr.link.slcan_fast.FastSlcanBus`) or ``"stock"`` (python-can's
        own ``slcan`` interface) (``--slcan-reader``).
    """

    serial: str | None = None
    slcan: str | None = None
    baud: int = 921_600
    can_bitrate: int = 1_000_000
    can_base_id: int = protocol.DEFAULT_CAN_BASE
    fd: bool = False
    can_data_bitrate: int = 5_000_000
    slcan_reader: str = "fast"

    def __post_init__(self) -> None:
        if self.serial and self.slcan:
            raise ValueError("give --serial or --slcan, not both")
        if self.slcan_reader not in SLCAN_READERS:
            raise ValueError(
                f"--slcan-reader {self.slcan_reader!r}: allowed are {', '.join(SLCAN_READERS)}"
            )

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> LinkArgs:
        """The link arguments of a parsed command line; an option the command does not have,
        or that was not given (``None``), keeps its default."""
        given = {f.name: getattr(args, f.name, None) for f in fields(cls)}
        return cls(**{k: v for k, v in given.items() if v is not None})

    @property
    def kind(self) -> str:
        """``"serial"``, ``"slcan"`` or ``"in-process"``."""
        return "serial" if self.serial else "slcan" if self.slcan else "in-process"

    @property
    def device(self) -> str:
        """The device path, or ``"in-process"``."""
        return self.serial or self.slcan or "in-process"

    def host_can_options(self) -> dict[str, Any]:
        """The CAN keyword arguments of :class:`twmr.host.FieldHost` for this link:
        ``can_base_id`` (``None`` unless over slcan) and ``can_fd``."""
        return {"can_base_id": self.can_base_id if self.slcan else None, "can_fd": self.fd}

    def check(self, period_s: float) -> None:
        """Refuse, before connecting, a CAN base id the ID map does not have and a control
        period the link cannot carry: serial by baud rate with 20 % headroom; classic CAN or
        CAN FD by bit rate, the protocol's frames of a tick (``ismc_proto``'s frame tables,
        :data:`twmr.protocol.CAN_CYCLE`) with worst-case bit stuffing within
        :data:`twmr.protocol.CAN_MAX_BUS_LOAD` (60 %) of the bus. An in-process robot has no
        budget.

        Parameters
        ----------
        period_s : float
            The control period [s]; the MCU sends one sensor message and receives one
            command per period.

        Raises
        ------
        ValueError
            For a CAN base id that is not a multiple of the ids a node owns, or is out of range.
        twmr.link.LinkBudgetError
            Naming the rate that fits.
        """
        rate_hz = 1.0 / period_s
        if self.serial:
            check_rate(self.baud, protocol.SENSOR_FRAME_LEN + protocol.COMMAND_FRAME_LEN, rate_hz)
        elif self.slcan:
            per, top = protocol.CAN_IDS_PER_NODE, protocol.CAN_BASE_MAX
            if self.can_base_id % per or not 0 <= self.can_base_id <= top:
                raise ValueError(
                    f"--can-base-id 0x{self.can_base_id:x}: must be a multiple of 0x{per:x} from "
                    f"0x000 to 0x{top:x} (a node uses {per} ids from its base)"
                )
            check_rate_can(rate_hz, self.can_bitrate, self.fd, self.can_data_bitrate)


class _Closable(Protocol):
    def close(self) -> None: ...


L = TypeVar("L", bound=_Closable)


@dataclass
class Opened(Closing, Generic[L]):
    """A link or port made by :func:`open_link` or :func:`open_port`, with what the caller
    reports about it. ``with opened:`` (or :meth:`close`) closes the link, then releases the
    port's lock.

    Attributes
    ----------
    link : MessageLink or twmr.host.Port
        What to talk to the robot through.
    kind : str
        ``"serial"``, ``"slcan"`` or ``"in-process"``.
    device : str
        The device path, or ``"in-process"``.
    lock : twmr.host.PortLock or None
        The exclusive lock on the device, held until :meth:`close`.
    warning : str or None
        A serial port's latency-timer warning, for the caller to show.
    injector : twmr.link.FaultyTransport or twmr.link.FaultyCanBus or None
        The fault injector between the link and the device, when one was asked for (its
        ``stats``).
    robot : twmr._core.VirtualRobot or None
        The in-process virtual robot (its ground truth), when there is one.
    """

    link: L
    kind: str
    device: str
    lock: PortLock | None = None
    warning: str | None = None
    injector: Any = None
    robot: Any = None

    def close(self) -> None:
        """Close the link, then release the lock (both at most once)."""
        try:
            self.link.close()
        finally:
            if self.lock is not None:
                self.lock.release()


def _open(
    args: LinkArgs,
    scenario: Scenario,
    inject: FaultSpec | None,
    on_stand: bool,
    serial: Callable[[Any], L],
    can: Callable[[Any], L],
    in_process: Callable[[Any], L],
) -> Opened[L]:
    """Lock the device, open it and wrap it with ``serial(transport)``, ``can(bus)`` or
    ``in_process(robot)``; the lock is released again if anything fails."""
    from ..host import PortLock

    if not (args.serial or args.slcan):
        robot = _core.VirtualRobot(scenario.to_json(), on_stand=on_stand)
        return Opened(in_process(robot), args.kind, args.device, robot=robot)
    lock = PortLock(args.device, "serial port" if args.serial else "slcan adapter")
    try:
        if args.serial:
            sl = SerialLink(args.serial, baudrate=args.baud, timeout_s=0.0005)
            transport: Any = sl
            if inject is not None:
                from .faults import FaultyTransport

                transport = FaultyTransport(sl, inject)
            return Opened(
                serial(transport),
                args.kind,
                args.device,
                lock,
                warning=sl.latency_warning,
                injector=transport if inject is not None else None,
            )
        kw = {"data_bitrate": args.can_data_bitrate} if args.fd else {}
        bus: Any = CanLink(
            args.device,
            interface="slcan",
            bitrate=args.can_bitrate,
            sleep_after_open=0,
            slcan_reader=args.slcan_reader,
            **kw,
        )
        if inject is not None:
            from .faults import FaultyCanBus

            bus = FaultyCanBus(bus, inject)
        injector = bus if inject is not None else None
        return Opened(can(bus), args.kind, args.device, lock, injector=injector)
    except BaseException:
        lock.release()
        raise


def open_link(args: LinkArgs, scenario: Scenario, on_stand: bool = False) -> Opened[MessageLink]:
    """Open a message link to the robot ``args`` names: a :class:`SerialMessageLink` over
    ``args.serial``, a :class:`CanMessageLink` over an slcan adapter at ``args.slcan``, or an
    :class:`InProcessLink` to a new in-process virtual robot of ``scenario``.

    Parameters
    ----------
    args : LinkArgs
        Where the robot is (checked with :meth:`LinkArgs.check` beforehand, if at all).
    scenario : Scenario
        The scenario the in-process virtual robot runs (unused for a real robot).
    on_stand : bool
        The in-process robot sits on a stand (body held upright, wheels free).

    Returns
    -------
    Opened
        The link, its lock and what to report; close it (``with``) when done.

    Raises
    ------
    twmr.link.LinkError
        A busy device (:class:`twmr.host.PortBusyError`) or one that cannot be opened.
    """
    return _open(
        args,
        scenario,
        None,
        on_stand,
        SerialMessageLink,
        lambda bus: CanMessageLink(bus, base_id=args.can_base_id, fd=args.fd),
        InProcessLink,
    )


def open_port(
    args: LinkArgs,
    scenario: Scenario,
    inject: FaultSpec | None = None,
    on_stand: bool = False,
    realtime: bool = False,
) -> Opened[Port]:
    """Open a field-host port to the robot ``args`` names: a :class:`twmr.host.SerialPort`
    over ``args.serial``, a :class:`twmr.host.CanPort` over an slcan adapter at
    ``args.slcan``, or a :class:`twmr.host.InProcessPort` to a new in-process virtual robot of
    ``scenario``.

    Parameters
    ----------
    args, scenario, on_stand
        As for :func:`open_link`.
    inject : FaultSpec or None
        Put a seeded fault injector (:class:`twmr.link.FaultyTransport` or
        :class:`twmr.link.FaultyCanBus`) between the port and the device (a test aid).
    realtime : bool
        Pace an in-process virtual robot to the wall clock (a person drives it); a real robot
        has its own clock, so this changes nothing for one.

    Returns
    -------
    Opened
        The port, its lock and what to report; close it (``with``) when done.

    Raises
    ------
    twmr.link.LinkError
        As for :func:`open_link`.
    """
    from ..host import CanPort, InProcessPort, SerialPort

    return _open(
        args,
        scenario,
        inject,
        on_stand,
        SerialPort,
        CanPort,
        lambda robot: InProcessPort(robot, realtime=realtime),
    )

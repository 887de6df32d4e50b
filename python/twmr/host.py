"""The field host: ``twmr run`` against a robot, safe on every way out.

The per-tick work is one call into Rust (:class:`twmr._core.HostSession`, crate
``ismc-host``): bytes in, bytes out, the MCAP log row written on the Rust side. This module
moves the bytes, handles signals, prints events and the live status line, and guarantees the
stop: every exit path (the end, SIGINT, SIGTERM, an exception in the loop, link loss, a failsafe
or fault the MCU reports) sends an explicit disarm and waits, bounded, for the MCU's status to
show it. A second SIGINT forces the exit (after one best-effort disarm).

Exit statuses (:attr:`RunResult.exit_status`):

- 0: ran to the end, armed throughout;
- 1: the robot faulted or went to failsafe (or the host's safety checks or code did);
- 2: bad input, found before connecting (raised by the CLI, not here);
- 3: link or connection;
- 4: refused before arming (a start check failed; the reason is printed);
- 130: interrupted (SIGINT or SIGTERM), after the safe stop.
"""

from __future__ import annotations

import fcntl
import json
import math
import os
import random
import shutil
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING, Any, Final, Protocol

from . import _core
from .errors import TwmrError
from .link import LinkError
from .scenario import Scenario

if TYPE_CHECKING:
    from .control_socket import ControlServer
    from .tune import LiveGains

#: Notes bits returned by the session (ismc_host::notes, a host-side fact, not the protocol's).
NOTE_EVENTS = 1 << 0
NOTE_MESSAGES = 1 << 1
NOTE_DONE = 1 << 2
NOTE_GAINS = 1 << 3

#: How often the loop serves its control socket at most [ns]: every tick at 1 kHz, and not
#: more than that when a lock-step robot runs faster than real time.
CONTROL_POLL_NS = 1_000_000
#: How long the status line shows "gains updated at tick N" [ns].
GAINS_NOTE_NS = 3_000_000_000

LEVEL_NAMES = {1: "debug", 2: "info", 3: "warning", 4: "error", 5: "fatal"}

#: The exit status of each stop reason, from the Rust host (``StopReason::exit_status``).
EXIT_STATUS: Final[dict[str, int]] = dict(_core.EXIT_STATUS)
#: Exit statuses: the host's (named after a stop reason), and 2 for bad input, which the
#: command line refuses before any session exists.
EXIT_OK = EXIT_STATUS["end"]
EXIT_FAULT = EXIT_STATUS["fault"]
EXIT_BAD_INPUT = 2
EXIT_LINK = EXIT_STATUS["link_lost"]
EXIT_REFUSED = EXIT_STATUS["refused"]
EXIT_INTERRUPTED = EXIT_STATUS["sigint"]


class SetpointError(TwmrError, ValueError):
    """A live velocity setpoint that is not a pair of finite numbers."""


class Driver(Protocol):
    """What gives live setpoints from inside the host loop (:mod:`twmr.teleop`'s keyboard,
    :mod:`twmr.gamepad`'s joystick, a timed setpoint script).

    The loop calls :meth:`poll` between ticks, at most every ``poll_every_s`` of wall time
    (0: every round, which in lock-step is every tick), and the driver calls
    :meth:`FieldHost.set_velocity` or :meth:`FieldHost.request_stop`. :meth:`close` is called
    on every way out of the run, the forced exit of a second Ctrl-C included.
    """

    #: Least wall time between two polls [s] (0: every loop round).
    poll_every_s: float

    def poll(self, host: FieldHost, now_ns: int) -> None:
        """Read the input device; give setpoints to ``host``."""

    def status(self) -> str:
        """Text for the end of the live status line ('' for none)."""

    def close(self) -> None:
        """Give back what the driver took (the terminal's mode); idempotent, never raises."""


class StopRequested(TwmrError):
    """A signal asked for the stop while the host waited for an answer; :meth:`FieldHost.run`
    then carries out the safe stop."""


class PortBusyError(LinkError):
    """Another process holds the port."""


class PortLock:
    """An exclusive, non-blocking ``flock`` on a device file, held for the run.

    A second host that opens the same port is refused before it sends a byte, so the first
    host's run is undisturbed.

    Raises
    ------
    PortBusyError
        Naming the process that holds the port, when it can be found.
    """

    def __init__(self, device: str, kind: str = "serial port") -> None:
        self.device = device
        try:
            self._fd: int | None = os.open(device, os.O_RDONLY | os.O_NOCTTY | os.O_NONBLOCK)
        except OSError as e:
            raise LinkError(f"cannot open {kind} {device!r}: {e.strerror}") from e
        try:
            fcntl.flock(self._fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = _lock_holder(self._fd)
            os.close(self._fd)
            self._fd = None
            who = f" by process {holder}" if holder else ""
            raise PortBusyError(
                f"port {device} is in use{who}: another twmr host is connected; stop it first"
            ) from None

    def release(self) -> None:
        """Release the lock (idempotent)."""
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None


def _lock_holder(fd: int) -> int | None:
    """The pid holding an flock on the file behind ``fd``.

    ``/proc/locks`` is read first. A CI run once found the port refused and no line for it
    there, so when it names nobody, each process's open files are searched as well: the one
    whose ``/proc/PID/fdinfo`` shows an FLOCK on the same file holds it (that view comes from the
    file's own lock list, not the global one ``/proc/locks`` prints).
    """
    try:
        st = os.fstat(fd)
    except OSError:
        return None
    dev = f"{os.major(st.st_dev):02x}:{os.minor(st.st_dev):02x}:{st.st_ino}"
    try:
        for line in Path("/proc/locks").read_text().splitlines():
            parts = line.split()
            if len(parts) > 5 and parts[1] == "FLOCK" and parts[5] == dev and int(parts[4]) > 0:
                return int(parts[4])
    except (OSError, ValueError):
        pass
    return _flock_holder_by_fdinfo(st.st_dev, st.st_ino)


def _flock_holder_by_fdinfo(dev: int, ino: int) -> int | None:
    """The pid of a process with the file ``(dev, ino)`` open through a descriptor that holds
    an flock on it, from ``/proc/PID/fd`` and ``/proc/PID/fdinfo``; None if none is visible.
    A process that has the file open without the lock (the robot's side of a pty) is not
    named."""
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit():
            continue
        try:
            links = list((proc / "fd").iterdir())
        except OSError:
            continue  # gone, or not ours to read
        for link in links:
            try:
                st = os.stat(link)
                if st.st_dev != dev or st.st_ino != ino:
                    continue
                info = (proc / "fdinfo" / link.name).read_text()
            except OSError:
                continue
            if any(ln.startswith("lock:") and " FLOCK " in ln for ln in info.splitlines()):
                return int(proc.name)
    return None


class Port(Protocol):
    """What the run loop needs of a link: bytes (serial) or frames (CAN) both ways."""

    can: bool

    def send(self, tx: Any) -> None:
        """Send what the session produced (bytes, or a list of CAN frame tuples)."""

    def recv(self, timeout_s: float) -> Any:
        """What arrived, waiting at most ``timeout_s`` [s] for the first of it; empty if none.
        ``timeout_s = 0`` looks without waiting.

        Raises
        ------
        LinkError
            If the port failed.
        """

    def close(self) -> None:
        """Close the link."""


class SerialPort:
    """A :class:`twmr.link.SerialLink` (or any byte transport) as a :class:`Port`."""

    can = False

    def __init__(self, transport: Any) -> None:
        self.transport = transport

    def send(self, tx: bytes) -> None:
        self.transport.write(tx)

    def recv(self, timeout_s: float) -> bytes:
        t = self.transport
        data: bytes = t.read_available()
        if not data and timeout_s > 0.0:
            data = t.read(1, timeout_s)
        if data:
            # drain everything queued, so that after a stall the newest sensor is answered
            while True:
                more = t.read_available(65536)
                if not more:
                    break
                data += more
        return data

    def close(self) -> None:
        self.transport.close()


class CanPort:
    """A :class:`twmr.link.CanLink` as a :class:`Port` (frames as ``(id, data, is_fd)``)."""

    can = True

    def __init__(self, bus: Any) -> None:
        from .link import CanFrame

        self._frame = CanFrame
        self.bus = bus

    def send(self, tx: list[tuple[int, bytes, bool]]) -> None:
        for arb, data, fd in tx:
            self.bus.send_frame(self._frame(arb, bytes(data), is_fd=fd))

    def recv(self, timeout_s: float) -> list[tuple[int, bytes, bool]]:
        out = []
        f = self.bus.recv(timeout_s)
        while f is not None:
            out.append((f.arbitration_id, bytes(f.data), f.is_fd))
            f = self.bus.recv(0.0)
        return out

    def close(self) -> None:
        self.bus.close()


class InProcessPort:
    """An in-process lock-step :class:`twmr._core.VirtualRobot`: each send is one robot tick,
    whose output is what the next recv returns.

    Parameters
    ----------
    robot : twmr._core.VirtualRobot
        The robot.
    can : bool
        Speak the CAN layout instead of serial frames.
    realtime : bool
        Pace the robot to the wall clock: a tick's output is handed over no sooner than one
        period [s] (``robot.period_s``) after the previous one, so robot time runs as wall time
        (for a person driving it: ``twmr run --teleop`` or ``--gamepad`` in process). A host
        that falls behind gets the output at once; the robot never bursts to catch up, so its
        clock then falls behind the wall's. False (the default): as fast as the host answers.
    """

    def __init__(self, robot: Any, can: bool = False, realtime: bool = False) -> None:
        self.robot = robot
        self.can = can
        self._pending: Any = [] if can else b""
        self.realtime = realtime
        self._period_ns = int(round(float(robot.period_s) * 1e9)) if realtime else 0
        self._due_ns = 0

    def send(self, tx: Any) -> None:
        if self.can:
            out: Any = self.robot.tick_can(list(tx))
            self._pending = list(self._pending) + out
        else:
            out = self.robot.tick(bytes(tx))
            self._pending = bytes(self._pending) + out
        if self.realtime and len(out):
            now = time.monotonic_ns()
            # the next output is due a period after the previous one; behind by more than a
            # period, the schedule restarts from now (no burst to catch up)
            due = self._due_ns + self._period_ns
            self._due_ns = now if due < now - self._period_ns else due

    def recv(self, timeout_s: float) -> Any:
        if self.realtime and len(self._pending):
            wait_ns = self._due_ns - time.monotonic_ns()
            if wait_ns > 0:
                time.sleep(min(wait_ns / 1e9, max(timeout_s, 0.0)))
                if time.monotonic_ns() < self._due_ns:
                    return [] if self.can else b""
        out, self._pending = self._pending, ([] if self.can else b"")
        return out

    def close(self) -> None:
        pass


@dataclass
class RunResult:
    """How a run ended.

    Attributes
    ----------
    exit_status : int
        See the module docs.
    reason : str
        ``end``, ``sigint``, ``sigterm``, ``exception``, ``link_lost``, ``failsafe``,
        ``fault``, ``host_fault``, ``refused``.
    message : str
        The sentence printed.
    disarm_confirmed : bool
        The MCU's status showed it disarmed after the host's disarm.
    left_held : bool
        No disarm was sent: the host stopped (a refusal, or the end of a session that only
        connected) before it ever had the motors, while the MCU's balance failsafe held the
        robot up; a disarm would have dropped it.
    log_path : Path or None
        The MCAP log.
    armed_ticks : int
        Ticks run armed.
    stats : dict
        Link counters.
    gyro_bias_rad_s : float or None
        The calibrated gyro bias [rad/s].
    events : list of (int, str)
        Every event, in order.
    """

    exit_status: int
    reason: str
    message: str
    disarm_confirmed: bool
    log_path: Path | None
    armed_ticks: int
    stats: dict[str, int]
    gyro_bias_rad_s: float | None
    events: list[tuple[int, str]] = field(default_factory=list)
    left_held: bool = False


class StatusLine:
    """The live status line (a TTY only, at most ``rate_hz``), cut to the terminal's width so
    that it never wraps.

    Parameters
    ----------
    stream : file or None
        Where to draw (default stdout).
    rate_hz : float
        Most redraws a second [Hz].
    drive : bool
        The driving view (``--teleop``, ``--gamepad``, ``--setpoints``): the setpoint in force
        (``set`` v [m/s], omega [rad/s]), the measured speed and yaw rate (``meas``), the
        heading [deg], the lean [rad] and the battery; the link figures are dropped.
    """

    def __init__(self, stream: Any = None, rate_hz: float = 10.0, drive: bool = False) -> None:
        self.stream = stream if stream is not None else sys.stdout
        self.enabled = bool(getattr(self.stream, "isatty", lambda: False)())
        self.every_ns = int(1e9 / rate_hz)
        self.next_ns = 0
        self.shown = False
        self.drive = drive

    def clear(self) -> None:
        """Erase the line before an event is printed."""
        if self.shown:
            self.shown = False
            try:
                self.stream.write("\r\x1b[K")
            except OSError:  # the terminal has gone: no more status line
                self.enabled = False

    @staticmethod
    def text(snapshot: dict[str, Any], drive: bool = False, extra: str = "") -> str:
        """The line for a :meth:`twmr._core.HostSession.snapshot`."""
        s = snapshot
        d = s["duty"]
        if drive:
            sp = s["setpoint"]
            return (
                f"{s['phase']:<7}{s['armed_s']:6.1f} s  set {sp[0]:+.2f} m/s {sp[1]:+.2f} rad/s  "
                f"meas {s['v_mps']:+.2f} {s['yaw_rate_radps']:+.2f}  "
                f"hdg {math.degrees(s['heading_rad']):+4.0f} deg  "
                f"lean {s['theta_rad']:+.3f}  {s['battery_v']:4.1f} V{extra}"
            )
        return (
            f"{s['phase']:<11} t {s['armed_s']:7.2f} s  {s['rate_hz']:6.0f} Hz  "
            f"lean {s['theta_rad']:+.3f} rad  x {s['x_m']:+.3f} m  "
            f"duty {d[0]:+.2f}/{d[1]:+.2f}  batt {s['battery_v']:5.2f} V  "
            f"link err {s['link_errors']}  late p99 {s['lateness_p99_us']:.0f} us{extra}"
        )

    def update(self, session: Any, now_ns: int, extra: str | Callable[[], str] = "") -> None:
        """Redraw when due; ``extra`` (text, or a callable giving it) ends the line."""
        if not self.enabled or now_ns < self.next_ns:
            return
        self.next_ns = now_ns + self.every_ns
        more = extra() if callable(extra) else extra
        text = self.text(session.snapshot(), self.drive, more)
        width = shutil.get_terminal_size((200, 24)).columns
        try:
            self.stream.write("\r\x1b[K" + text[: max(width - 1, 20)])
            self.stream.flush()
        except OSError:  # the terminal has gone (hung up): no more status line
            self.enabled = False
            return
        self.shown = True


def default_printer(level: int, text: str) -> None:
    """Print an event: info to stdout, warnings and errors to stderr. A terminal that has gone
    (hung up: ``EIO``) is not a reason to stop a run the safe way less: the event is in the log
    anyway, so a failed print is dropped."""
    try:
        if level >= 3:
            print(f"twmr: {LEVEL_NAMES.get(level, 'error')}: {text}", file=sys.stderr, flush=True)
        else:
            print(f"twmr: {text}", flush=True)
    except OSError:
        pass


class FieldHost:
    """One ``twmr run``: the session, the port and the safe stop around them.

    Parameters
    ----------
    scenario : Scenario
        The controller, the designer's model, the reference, the drive mapping and limits.
    port : Port
        Where the robot is.
    options : dict
        :class:`ismc_host::HostOptions` fields (``arm_limit_rad``, ``clear_faults``,
        ``run_ticks``, ``link_timeout_ticks``, ...); unknown keys are refused.
    log_path : path or None
        The MCAP log (created now; None for no log).
    metadata : dict
        Extra keys for the log's ``twmr`` metadata record.
    on_event : callable
        ``(level, sentence)`` for every event as it happens.
    status : StatusLine or None
        The live view.
    can_base_id : int or None
        CAN node base id, for a CAN port.
    can_fd : bool
        Use the CAN FD layout.
    live : twmr.live.FoxgloveStream or None
        Stream the log's channels live.
    drivers : sequence of Driver
        Live setpoint sources polled by the loop (keyboard, gamepad, script); each is closed
        on every way out of :meth:`run`.
    test_raise_at_tick : int or None
        Test aid: raise an exception inside the loop at this armed tick, to exercise the
        exception exit path.
    control : twmr.control_socket.ControlServer or None
        The run's control socket: the loop serves it between two ticks, and registers the
        live-gain operations ``get``, ``set`` and ``save`` on it (:class:`twmr.tune.LiveGains`).
        The caller owns it (and closes it, which removes the socket file).
    """

    def __init__(
        self,
        scenario: Scenario,
        port: Port,
        options: dict[str, Any] | None = None,
        log_path: str | Path | None = None,
        metadata: dict[str, str] | None = None,
        on_event: Callable[[int, str], None] = default_printer,
        status: StatusLine | None = None,
        can_base_id: int | None = None,
        can_fd: bool = False,
        live: Any = None,
        drivers: Sequence[Driver] = (),
        test_raise_at_tick: int | None = None,
        control: ControlServer | None = None,
    ) -> None:
        from . import __version__

        opts = dict(options or {})
        now = time.monotonic_ns()
        opts.setdefault("epoch_offset_ns", time.time_ns() - now)
        # a fresh random nonce per session (PROTOCOL.md section 5): it tells this host's
        # HelloAck from another host's on a shared bus (the log's host_options keep it, so a
        # replay answers the recorded HelloAck)
        opts.setdefault("nonce", random.randrange(1, 1 << 16))
        meta = {
            "twmr_version": __version__,
            "protocol_version": str(_core.PROTOCOL_VERSION),
            "schema_hash": f"0x{_core.SCHEMA_HASH:08x}",
            "period_s": repr(scenario.period_s),
            "argv": json.dumps(sys.argv),
            "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "scenario_json": scenario.to_json(),
            "scenario": scenario.name,
            "gains": json.dumps(list(scenario.design["gains"])),
            "robot_file": str(scenario.config.get("robot_file", "")),
            # what `twmr replay` needs to rebuild the session bit for bit (docs/LOG_FORMAT.md)
            "host_options": json.dumps(opts),
            "scenario_raw": json.dumps(scenario.raw, default=str),
            "scenario_source": scenario.source,
        }
        meta.update(metadata or {})
        self.scenario = scenario
        self.port = port
        self.log_path = Path(log_path) if log_path is not None else None
        self.on_event = on_event
        self.status = status
        self.events: list[tuple[int, str]] = []
        self.messages: list[dict[str, Any]] = []
        if port.can and can_base_id is None:
            can_base_id = 0x100
        self.session = _core.HostSession(
            scenario.to_json(),
            json.dumps(opts),
            str(self.log_path) if self.log_path is not None else None,
            meta,
            now,
            can_base_id if port.can else None,
            can_fd,
        )
        self.live = live
        if live is not None:
            self.session.set_live(True)
        self._live_next_ns = 0
        self._last_tx_ns = now
        self._stop: tuple[str, str] | None = None
        self._signals = 0
        self._old_handlers: dict[int, Any] | None = None
        self._raise_at_tick = test_raise_at_tick
        #: Called at the stop for extra keys of the log's ``twmr.stop`` record.
        self.stop_metadata: Callable[[], dict[str, str]] | None = None
        self.control = control
        self.live_gains: LiveGains | None = None
        self._control_next_ns = 0
        self._gains_note: tuple[str, int] | None = None
        if control is not None:
            from .tune import LiveGains

            self.live_gains = LiveGains(self)
            self.live_gains.register(control)
        self.drivers: list[Driver] = list(drivers)
        self._driver_next_ns = [0] * len(self.drivers)
        self._setpoint_lock = threading.Lock()
        self._setpoint: tuple[float, float] | None = None
        self._yaw_enabled = bool(scenario.config.get("yaw", {}).get("enabled", False))
        if control is not None:
            control.register("set_velocity", self._op_set_velocity)
        #: The session's phase as of the loop's last round (``"armed"`` while balancing): a
        #: plain string, safe to read from any thread (the session itself is the loop's).
        self.phase = self.session.phase
        self._caller_stop: tuple[str, str] | None = None

    # ---------------------------------------------------------------- live setpoints

    def set_velocity(self, v_mps: float, omega_radps: float) -> None:
        """Give a live velocity setpoint: forward speed ``v_mps`` [m/s] and yaw rate
        ``omega_radps`` [rad/s], positive turning left (counter-clockwise seen from above).

        Safe to call from any thread while :meth:`run` runs: the newest value is handed to
        the Rust session at the next round of the loop and applied at the next armed tick,
        with that tick's time. The core's reference generator shapes it with the robot's
        acceleration and jerk limits and clamps it to its speed limits; when no setpoint comes
        for its deadman time (0.5 s by default) it ramps to zero, so a program that drives the
        robot must repeat its setpoint (every 0.1 s is plenty). Setpoints given while the robot
        is not armed are dropped (one warning event); every setpoint given is logged
        (``/setpoint``), and ``twmr replay`` feeds them back.

        Raises
        ------
        SetpointError
            When either value is not a finite number.
        """
        try:
            v, w = float(v_mps), float(omega_radps)
        except (TypeError, ValueError):
            raise SetpointError(
                f"set_velocity({v_mps!r}, {omega_radps!r}): v_mps [m/s] and omega_radps "
                "[rad/s] must be numbers"
            ) from None
        if not (math.isfinite(v) and math.isfinite(w)):
            raise SetpointError(
                f"set_velocity({v}, {w}): v_mps [m/s] and omega_radps [rad/s] must be finite"
            )
        if w != 0.0 and not self._yaw_enabled:
            raise SetpointError(
                f"set_velocity({v}, {w}): omega_radps must be 0 while the scenario's yaw loop "
                "is off (nothing would turn the robot); turn it on with "
                "controller.yaw.enabled = true"
            )
        with self._setpoint_lock:
            self._setpoint = (v, w)

    def _op_set_velocity(self, req: dict[str, Any], _client: Any) -> dict[str, Any]:
        """The control socket's ``set_velocity``: ``{"op": "set_velocity", "v_mps": V,
        "omega_radps": W}``, handed on as :meth:`set_velocity` (the same checks, the same
        deadman: a program repeats it). Replies with the values and the phase; a value that
        is not a finite number, a turn with the yaw loop off, or a robot that is not armed is
        refused with the reason."""
        missing = [k for k in ("v_mps", "omega_radps") if k not in req]
        if missing:
            raise SetpointError(
                f"set_velocity needs {' and '.join(missing)}: v_mps [m/s] and omega_radps "
                "[rad/s], finite numbers"
            )
        v, w = req["v_mps"], req["omega_radps"]
        if isinstance(v, bool) or isinstance(w, bool):
            raise SetpointError("set_velocity: v_mps and omega_radps must be numbers")
        if self.phase != "armed":
            raise SetpointError(
                f"set_velocity: the robot is not armed (phase {self.phase}); a setpoint is "
                "taken only while it balances"
            )
        self.set_velocity(v, w)
        return {"ok": True, "v_mps": float(v), "omega_radps": float(w), "phase": self.phase}

    def request_stop(self, message: str = "stop requested by the caller") -> None:
        """Ask for the normal safe stop of the run (exit status 0, reason ``end``), as the
        end of the run would; safe to call from any thread or a driver."""
        if self._caller_stop is None:
            self._caller_stop = ("end", message)

    def note(self, level: int, text: str) -> None:
        """An event of the caller's or a driver's (2 info, 3 warning, 4 error): printed like
        the session's events and logged on ``/events``. Call it from the loop's thread (a
        driver's :meth:`Driver.poll`)."""
        self.session.note(level, text, time.monotonic_ns())
        self._drain(NOTE_EVENTS)

    def _give_setpoint(self) -> None:
        with self._setpoint_lock:
            sp, self._setpoint = self._setpoint, None
        if sp is not None:
            self.session.set_velocity(sp[0], sp[1], time.monotonic_ns())
            self._drain(NOTE_EVENTS)

    def _poll_drivers(self) -> None:
        now = time.monotonic_ns()
        for k, d in enumerate(self.drivers):
            if now >= self._driver_next_ns[k]:
                self._driver_next_ns[k] = now + int(d.poll_every_s * 1e9)
                d.poll(self, now)

    def _status_extra(self) -> str:
        """The end of the status line: the drivers' setpoints and a recent live gain change."""
        note = self._gains_note
        gains = note[0] if note is not None and time.monotonic_ns() < note[1] else ""
        return self._drivers_status() + gains

    def _drivers_status(self) -> str:
        return "".join(d.status() for d in self.drivers)

    def _close_drivers(self) -> None:
        for d in self.drivers:
            try:
                d.close()
            except Exception:  # noqa: BLE001 - the stop path cannot raise
                pass

    # ---------------------------------------------------------------- plumbing

    def _send(self, tx: Any) -> None:
        if len(tx):
            self.port.send(tx)
            self._last_tx_ns = time.monotonic_ns()

    def _drain(self, notes: int) -> None:
        s = self.session
        if notes & NOTE_MESSAGES:
            # kept for parameter replies; heartbeats are in the log only, and the list is
            # bounded so a long run's memory stays flat
            for text in s.take_messages():
                m = json.loads(text)
                if m["type"] != "heartbeat":
                    self.messages.append(m)
            del self.messages[:-1000]
        if notes & NOTE_EVENTS:
            for level, text in s.take_events():
                self.events.append((level, text))
                if self.status is not None:
                    self.status.clear()
                self.on_event(level, text)
                if self.live is not None:
                    self.live.event(level, text)

    def _step(self, wait_s: float) -> int:
        """One receive-and-answer round; returns the notes."""
        s = self.session
        rx = self.port.recv(wait_s)
        now = time.monotonic_ns()
        if not rx:
            # Silence counts only up to a moment after which the port was looked at: a host
            # stalled (the OS, a GC pause) between the read above and the clock would
            # otherwise count the stall as link silence, and call the link lost, while the
            # robot's frames (perhaps reporting its failsafe) wait unread in the port.
            rx = self.port.recv(0.0)
        tx: Any
        if self.port.can:
            tx, notes = s.feed_can(rx, now, self._last_tx_ns) if rx else s.poll_can(now)
        else:
            tx, notes = s.feed(rx, now, self._last_tx_ns) if rx else s.poll(now)
        self._send(tx)
        if notes & (NOTE_EVENTS | NOTE_MESSAGES):
            self._drain(notes)
        if notes & NOTE_GAINS:
            self._gain_results(now)
        if self.control is not None and now >= self._control_next_ns:
            self._serve_control(now)
        return int(notes)

    # ---------------------------------------------------------------- the control socket

    def _serve_control(self, now: int) -> None:
        """Serve the control socket at a tick boundary; never raises into the loop."""
        self._control_next_ns = now + CONTROL_POLL_NS
        ctl = self.control
        if ctl is None:
            return
        try:
            ctl.poll()
        except Exception as e:  # noqa: BLE001 - the control socket must not stop the loop
            self.control = None
            self.on_event(4, f"control socket: {type(e).__name__}: {e}; it is closed")
            ctl.close()

    def _gain_results(self, now: int) -> None:
        results = json.loads(self.session.take_gain_results())
        if self.live_gains is None:
            return
        self.live_gains.on_results(results)
        for r in results:
            if r["applied"]:
                self._gains_note = (f"  gains updated at tick {r['tick']}", now + GAINS_NOTE_NS)
        if self.control is not None:
            self._serve_control(now)  # the waiting client's reply goes out now

    def _close_control(self) -> None:
        """Answer what is still waiting on the control socket (the run ended); never raises.
        The socket itself is the caller's to close."""
        ctl = self.control
        if ctl is None:
            return
        try:
            if self.live_gains is not None:
                self.live_gains.on_results(json.loads(self.session.take_gain_results()))
                self.live_gains.shutdown("the run ended before the update took effect")
            ctl.poll()
        except Exception:  # noqa: BLE001 - the stop path cannot raise
            pass

    def _request_stop(self, reason: str, message: str) -> None:
        s = self.session
        now = time.monotonic_ns()
        tx = (
            s.request_stop_can(reason, message, now)
            if self.port.can
            else s.request_stop(reason, message, now)
        )
        try:
            self._send(tx)
        except LinkError:
            pass
        self._drain(NOTE_EVENTS | NOTE_MESSAGES)

    # ---------------------------------------------------------------- signals

    def _install_signals(self) -> None:
        """SIGINT, SIGTERM and SIGHUP (the terminal hung up: an SSH session lost) request the
        safe stop from now until the run ends."""
        if self._old_handlers is None:
            self._old_handlers = {
                sig: signal.signal(sig, self._on_signal)
                for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
            }

    def _restore_signals(self) -> None:
        if self._old_handlers is not None:
            for sig, h in self._old_handlers.items():
                signal.signal(sig, h)
            self._old_handlers = None

    def _on_signal(self, signum: int, _frame: FrameType | None) -> None:
        self._signals += 1
        name = "sigint" if signum == signal.SIGINT else "sigterm"  # SIGHUP stops as SIGTERM
        if self._signals >= 2 and signum == signal.SIGINT:
            # a second Ctrl-C forces the exit: one disarm, best effort, then out
            try:
                if not self.port.can:
                    self.port.send(self.session.disarm_frame())
            except Exception:  # noqa: BLE001 - the forced exit must not raise
                pass
            self._close_drivers()  # the terminal's mode back, even on the forced exit
            os.write(2, b"\ntwmr: forced exit (second Ctrl-C); the log is recoverable\n")
            if self.control is not None:
                self.control.unlink_now()
            os._exit(EXIT_INTERRUPTED)
        if self._stop is None:
            self._stop = (name, f"stop requested by {signal.Signals(signum).name}")

    # ---------------------------------------------------------------- phases

    def connect(self, timeout_s: float = 2.0) -> dict[str, Any] | None:
        """Handshake; returns the hello_ack, or None when the session stopped (no answer,
        or another protocol)."""
        s = self.session
        self._install_signals()
        now = time.monotonic_ns()
        self._send(s.start_can(now) if self.port.can else s.start(now))
        while s.phase == "handshake" and self._stop is None:
            self._step(0.01)
        # A lock-step robot ticks on commands only: the session answers its HelloAck with one
        # disarm, and the robot answers that with its first sensor frame. Wait for it, so that
        # it is answered in the connected phase whatever the link's timing, and a lock-step run
        # does not depend on where the link cut the bytes.
        deadline = time.monotonic() + timeout_s
        while (
            s.lockstep
            and not s.done
            and s.stats()["sensors"] == 0
            and self._stop is None
            and time.monotonic() < deadline
        ):
            self._step(0.01)
        # An MCU that describes itself is asked at once (the session sends the DescribeGet with
        # its answer to the HelloAck); the start checks wait for the reply themselves.
        return s.hello_ack() if not s.done else None

    def description(self) -> dict[str, Any] | None:
        """The MCU's description of itself (a ``describe`` message: ``counts_per_wheel_rev``
        [counts/rev, left and right], ``gear_ratio`` [1], ``encoder_sign``, ``pitch_axis``,
        ``pitch_sign``), once received (the session asks right after the handshake, and the
        start checks of :meth:`run` wait for it); None before, from an MCU that does not
        announce the ``DESCRIBE`` capability."""
        d = self.session.description()
        return None if d is None else dict(d)

    def request(self, msg: dict[str, Any], timeout_s: float = 1.0) -> dict[str, Any]:
        """Send a message of the caller's (``param_get``, ``param_set``) and wait for its
        ``param_value``.

        Raises
        ------
        LinkError
            When no answer comes within ``timeout_s`` [s].
        """
        s = self.session
        now = time.monotonic_ns()
        self._send(s.send_can(msg, now) if self.port.can else s.send(msg, now))
        deadline = time.monotonic() + timeout_s
        self.messages.clear()
        while time.monotonic() < deadline and not s.done and self._stop is None:
            self._step(0.01)
            for m in self.messages:
                if m["type"] == "param_value" and m["id"] == msg["id"]:
                    return m
        if self._stop is not None:
            raise StopRequested(self._stop[1])
        raise LinkError(f"no answer to {msg['type']} {msg['id']} within {timeout_s} s")

    def set_param(self, name: str, value: float | int | str) -> float | int | str:
        """Set one MCU parameter before arming; returns the value in force.

        Raises
        ------
        ValueError
            When the MCU refuses it, naming the reason and the value it keeps.
        """
        from .runtime import param_reply_value, param_request

        _pid, _is_float, msg = param_request(name, value)
        return param_reply_value(name, value, self.request(msg))

    def get_param(self, name: str) -> float | int | str:
        """Read one MCU parameter."""
        from . import protocol

        reply = self.request({"type": "param_get", "id": protocol.param_info(name).id})
        return protocol.decode_param_value(name, int(reply["value"]))

    def run(self) -> RunResult:
        """Start checks, calibration, arming and the loop, until the session stops.

        The loop runs until the scenario's ticks (``options['run_ticks']``) are done, a stop is
        requested, or the MCU or the link ends it. Signals SIGINT and SIGTERM request the stop.
        """
        s = self.session
        self._install_signals()
        try:
            try:
                if not s.done:
                    s.begin(time.monotonic_ns())
                self._drain(NOTE_EVENTS)
                self._loop()
            except LinkError as e:
                self._request_stop("link_lost", f"link lost: {e}")
            except BaseException as e:  # noqa: BLE001 - every exception gets the safe stop
                self._request_stop("exception", f"host error: {type(e).__name__}: {e}")
                self._finish_stop()
                self._close_log(extra={"exception": repr(e)})
                raise
            self._finish_stop()
        finally:
            self._close_control()
            self._close_drivers()
            self._restore_signals()
            if self.status is not None:
                self.status.clear()
        self._close_log()
        return self.result()

    def close(self, message: str = "done") -> RunResult:
        """End a session that was only connected (to read or set parameters): the safe stop
        (disarm, confirmed), then the log is finished. Never raises."""
        try:
            self._request_stop("end", message)
        except Exception:  # noqa: BLE001 - the stop path cannot raise
            pass
        self._finish_stop()
        self._close_drivers()
        self._restore_signals()
        self._close_log()
        return self.result()

    def _loop(self) -> None:
        s = self.session
        wait = s.wait_s()
        status = self.status
        drivers = bool(self.drivers)
        while not s.done:
            if drivers:
                self._poll_drivers()
            if self._caller_stop is not None and self._stop is None:
                self._stop = self._caller_stop
            if self._stop is not None:
                self._request_stop(*self._stop)
                return
            if self._setpoint is not None:
                self._give_setpoint()
            notes = self._step(wait)
            self.phase = s.phase
            if status is not None and status.enabled:
                status.update(s, time.monotonic_ns(), self._status_extra)
            if self.live is not None:
                now = time.monotonic_ns()
                if now >= self._live_next_ns:
                    self._live_next_ns = now + 20_000_000
                    self.live.publish(s)
            if self._raise_at_tick is not None and s.armed_ticks >= self._raise_at_tick:
                raise RuntimeError(f"injected test exception at armed tick {s.armed_ticks}")
            if notes & NOTE_DONE:
                return

    def _finish_stop(self) -> None:
        """Keep answering until the MCU confirms the disarm or the stop times out; never
        raises."""
        s = self.session
        deadline = time.monotonic() + 2.0
        while not s.done and time.monotonic() < deadline:
            try:
                self._step(0.005)
            except LinkError:
                self._request_stop("link_lost", "link lost while stopping")
                now = time.monotonic_ns()
                # let the session's stop timeout run out without a port
                while not s.done and time.monotonic() < deadline:
                    s.poll(now) if not self.port.can else s.poll_can(now)
                    time.sleep(0.005)
                    now = time.monotonic_ns()
            except Exception:  # noqa: BLE001 - the stop path cannot raise
                break
        self._drain(NOTE_EVENTS | NOTE_MESSAGES)
        self.phase = s.phase
        if self.live is not None:
            try:
                self.live.publish(s)
            except Exception:  # noqa: BLE001 - the stop path cannot raise
                pass

    def _close_log(self, extra: dict[str, str] | None = None) -> None:
        try:
            more = dict(extra or {})
            if self.stop_metadata is not None:
                more.update(self.stop_metadata())
            self.session.finish_log(more)
        except Exception as e:  # noqa: BLE001 - reported, never raised from the stop path
            self.on_event(4, f"the log could not be finished: {e}")

    def result(self) -> RunResult:
        """The result so far (complete once the run has stopped)."""
        s = self.session
        info = s.stop_info() or {
            "exit_status": EXIT_LINK,
            "reason": "unknown",
            "message": "the session did not stop",
            "disarm_confirmed": False,
        }
        return RunResult(
            exit_status=int(info["exit_status"]),
            reason=str(info["reason"]),
            message=str(info["message"]),
            disarm_confirmed=bool(info["disarm_confirmed"]),
            log_path=self.log_path,
            armed_ticks=int(s.armed_ticks),
            stats=dict(s.stats()),
            gyro_bias_rad_s=s.gyro_bias,
            events=list(self.events),
            left_held=bool(info.get("left_held", False)),
        )


def run_in_process(
    scenario: Scenario,
    duration_s: float,
    options: dict[str, Any] | None = None,
    log_path: str | Path | None = None,
    failsafe: str = "balance",
    robot_kwargs: dict[str, Any] | None = None,
    on_event: Callable[[int, str], None] | None = None,
    params: Sequence[tuple[str, Any]] = (),
) -> tuple[RunResult, Any]:
    """A whole ``twmr run`` against an in-process lock-step virtual robot.

    Returns
    -------
    result : RunResult
    robot : twmr._core.VirtualRobot
        For its ground truth and events.
    """
    robot = _core.VirtualRobot(scenario.to_json(), failsafe=failsafe, **(robot_kwargs or {}))
    opts = {"run_ticks": int(round(duration_s / scenario.period_s))}
    opts.update(options or {})
    host = FieldHost(
        scenario,
        InProcessPort(robot),
        opts,
        log_path=log_path,
        on_event=on_event or (lambda level, text: None),
    )
    if host.connect() is not None:
        for name, value in params:
            host.set_param(name, value)
    return host.run(), robot

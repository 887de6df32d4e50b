"""The compiled core of twmr (Rust, via pyo3).

Configuration crosses as JSON in the Rust schema (``crates/ismc-sim/src/config.rs``); the
Python package builds it (see :mod:`twmr.scenario`). Errors raise :class:`ConfigError` with
``args == (key, message)``.
"""

from collections.abc import Callable, Sequence
from typing import Any, final

import numpy as np
import numpy.typing as npt

from twmr.errors import TwmrError

__version__: str
__all__ = [
    "Controller",
    "Plant",
    "simulate",
    "simulate_batch",
    "simulate_batch_overrides",
    "normalize_scenario",
    "core_defaults",
    "host_option_defaults",
    "host_replay",
    "describe_refusal",
    "DESCRIBE_UNCHECKED",
    "DESCRIBE_UNANSWERED",
    "DESCRIBE_FORBIDDEN",
    "DESCRIBE_RESEND_S",
    "DESCRIBE_TIMEOUT_S",
    "EXIT_STATUS",
    "CORE_FAULT_BITS",
    "linearize",
    "discretize",
    "torque_to_duty",
    "ConfigError",
    "__version__",
    "encode_frame",
    "frame_is_command",
    "can_encode_message",
    "FrameDecoder",
    "CanDecoder",
    "VirtualRobot",
    "PilPlant",
    "RealtimeRunner",
    "HostLoop",
    "HostSession",
    "log_channel_schemas",
    "param_accepts",
    "PROTOCOL_VERSION",
    "SCHEMA_HASH",
    "SCHEMA",
    "STATUS_BITS",
    "CMD_FLAG_BITS",
    "CAPABILITY_BITS",
    "MESSAGE_TYPES",
    "FRAME_LEN",
    "SENSOR_FRAME_LEN",
    "COMMAND_FRAME_LEN",
    "MAX_FRAME_LEN",
    "NO_COMMAND",
    "PARAMS",
    "FAILSAFE_MODES",
    "PARAM_STATUS",
    "FAULT_CODES",
    "DEFAULT_CAN_BASE",
    "CAN_BASE_MAX",
    "CAN_IDS_PER_NODE",
    "CAN_CYCLE",
    "CAN_MAX_BUS_LOAD",
    "CAN_STATUS_EVERY_TICKS",
    "CAN_GYRO_LSB_RAD_S",
    "CAN_ACCEL_LSB_MPS2",
]

# Protocol facts, from their one home in ``ismc_proto`` (read them through :mod:`twmr.protocol`).
PROTOCOL_VERSION: int
SCHEMA_HASH: int
SCHEMA: str
"""The canonical schema string hashed into ``SCHEMA_HASH``."""
STATUS_BITS: dict[str, int]
"""``Sensor.status`` bit name -> mask, in bit order."""
CMD_FLAG_BITS: dict[str, int]
"""``Command.flags`` bit name -> mask, in bit order."""
CAPABILITY_BITS: dict[str, int]
"""``HelloAck.capabilities`` bit name -> mask, in bit order."""
MESSAGE_TYPES: dict[str, int]
"""Message type name (a message dict's ``"type"``) -> type id."""
FRAME_LEN: dict[str, int]
"""Message type name -> bytes of its serial frame on the wire, delimiter included."""
SENSOR_FRAME_LEN: int
COMMAND_FRAME_LEN: int
MAX_FRAME_LEN: int
NO_COMMAND: int
PARAMS: dict[str, dict[str, Any]]
"""Parameter name -> ``id``, ``kind`` ("u32" or "f32"), ``min``, ``max``, ``min_exclusive``,
``unit``, ``description``."""
FAILSAFE_MODES: dict[str, int]
"""Failsafe mode name -> value of the ``failsafe_mode`` parameter."""
PARAM_STATUS: dict[int, str]
"""``ParamValue.status`` value -> description."""
FAULT_CODES: dict[int, tuple[str, int, str]]
"""Fault code -> ``(name, bit in Sensor.faults, sentence)``."""
DEFAULT_CAN_BASE: int
CAN_BASE_MAX: int
CAN_IDS_PER_NODE: int
CAN_CYCLE: dict[str, list[dict[str, Any]]]
"""The frames one control tick puts on the bus, by layout (``"classic"``, ``"fd"``): dicts
with ``name``, ``offset`` (id offset from the base), ``len`` (data bytes), ``fd``,
``every_ticks`` (1 = every tick) and ``sender`` (``"host"`` or ``"mcu"``)."""
CAN_MAX_BUS_LOAD: float
"""The bus load a tick rate may use at most (0.6)."""
CAN_STATUS_EVERY_TICKS: int
"""A classic-CAN sensor status frame goes out at least every this many ticks."""
CAN_GYRO_LSB_RAD_S: float
"""LSB of the classic-CAN gyro fields [rad/s]."""
CAN_ACCEL_LSB_MPS2: float
"""LSB of the classic-CAN accel fields [m/s^2]."""

_Message = dict[str, Any]
_CanFrame = tuple[int, list[int] | bytes, bool]

_Vec4 = tuple[float, float, float, float]

class ConfigError(TwmrError, ValueError):
    """A configuration was refused; ``args`` are ``(key, message)``. A :class:`twmr.TwmrError`
    and a ``ValueError``."""

@final
class Controller:
    """The ISMC/LQR controller of ``ismc-core``.

    Parameters
    ----------
    config_json : str
        ``ControllerConfig`` as JSON: ``mode``, ``gains``, ``s``, ``rho``, ``switching``, ``eps``.
    model_json : str
        The designer's ``PhysicalParams`` as JSON (SI).
    period_s : float
        Control period [s].
    """

    def __new__(cls, config_json: str, model_json: str, period_s: float) -> Controller: ...
    def step(self, x: _Vec4, x_ref: _Vec4 | None = None, gamma_c: float = 0.0) -> _Vec4:
        """One control step: state [m, m/s, rad, rad/s] -> ``(u, u0, u1, sigma)`` [N m]."""
    def reset(self) -> None:
        """Re-zero the sliding integral at the next step (on (re-)enable)."""
    def set_gains(self, gains: _Vec4) -> None:
        """Replace the gains ``k`` in place (live tuning)."""
    @property
    def zoh_terms(self) -> tuple[_Vec4, float]:
        """``(s^T (Phi - I), s^T Gamma)`` of the exact ZOH discretisation."""

@final
class Plant:
    """The SIL plant of ``ismc-sim`` with an ideal torque input.

    Parameters
    ----------
    config_json : str
        ``PlantConfig`` as JSON: ``params``, ``slope_rad``, ``friction``, ``backlash``,
        ``initial_state``, ``pushes``, ``fall_angle_rad``.
    """

    def __new__(cls, config_json: str) -> Plant: ...
    def step(
        self,
        u_nm: float,
        period_s: float,
        substeps: int = 1,
        yaw_nm: float = 0.0,
        emf_damping_nms_per_rad: float = 0.0,
        emf_damping_diff_nms_per_rad: float = 0.0,
    ) -> _Vec4:
        """Advance one period [s] with the input held: torque ``u_nm`` (both wheels) and
        ``yaw_nm`` (right minus left) [N m] at zero speed, back-EMF damping (both wheels) and
        its right-minus-left difference [N m s/rad]; returns ``[x, xdot, theta, thetadot]``."""
    @property
    def state(self) -> _Vec4:
        """``[x, xdot, theta, thetadot]`` [m, m/s, rad, rad/s]."""
    @property
    def full_state(self) -> list[float]:
        """All 10 states ``[x, xdot, theta, thetadot, beta, betadot, psi, psidot, X, Y]``
        [m, m/s, rad, rad/s, rad, rad/s, rad, rad/s, m, m]."""
    @property
    def wheel_angles(self) -> tuple[float, float]:
        """Each wheel's angle relative to the body ``(left, right)`` [rad]."""
    @property
    def time_s(self) -> float:
        """Simulated time [s]."""
    def derivative(self, u_nm: float) -> _Vec4:
        """``d/dt [x, xdot, theta, thetadot]`` at the current state under torque ``u_nm``."""

def simulate(
    scenario_json: str,
    every: int = 1,
    progress: Callable[[int, int], object] | None = None,
) -> dict[str, Any]:
    """Run a whole scenario in Rust; a dict of numpy arrays of every ``every``-th tick:
    ``time`` (n,), ``states``, ``estimates``, ``x_ref`` (n, 4), ``u``, ``u0``, ``u1``,
    ``sigma``, ``gamma_c``, ``wheel_torque`` (n,), ``duty`` (n, 2), ``faults`` (n,) uint16,
    ``heading`` (n, 2: true heading [rad], yaw rate [rad/s]), ``world_xy`` (n, 2) [m],
    ``heading_estimate`` (n, 2), ``heading_ref`` (n, 2: heading [rad], yaw rate [rad/s]),
    ``v_ref`` (n,) [m/s], ``yaw_nm`` (n, 2: applied, demanded [N m]), ``yaw_limited`` (n,) bool;
    and over every tick ``fallen_at_s``, ``ticks``, ``every`` and ``metrics`` (a dict: see
    ``twmr.sim.Trace.metrics``).

    Every 4096 ticks the run looks at Python: a pending signal (KeyboardInterrupt) or an
    exception from ``progress(ticks_done, ticks_total)`` stops it and is raised, before any
    array is built. ``progress`` is also called once at the end."""

def simulate_batch(
    scenario_jsons: list[str], threads: int = 1, vectorise: bool = True
) -> dict[str, npt.NDArray[Any]]:
    """Run many scenarios over ``threads`` threads (0: one per CPU); each row bit for bit the
    summary of that scenario run alone. Per run: ``final_state``, ``final_x_ref`` (N, 4),
    ``max_abs_theta`` [rad], ``max_abs_u`` [N m], ``mse_position`` [m^2], ``ticks``,
    ``u_total_variation`` [N m], ``switching_frequency_hz``, ``fallen_at_s`` (NaN: never),
    ``faults`` (uint16), ``fallen``, ``vectorised`` (ran in the SIMD lanes)."""

def simulate_batch_overrides(
    base_json: str,
    keys: list[str],
    values: npt.NDArray[np.float64],
    threads: int = 1,
    vectorise: bool = True,
) -> dict[str, npt.NDArray[Any]]:
    """``simulate_batch`` of copies of one scenario, robot ``i`` with ``keys[j]`` set to
    ``values[i, j]`` (``values`` of shape (robots, len(keys)), finite): the same rows, bit for
    bit, as ``simulate_batch`` of the JSON texts with those numbers, without a text to copy
    and parse per robot. ``keys`` name numbers as the scenario's errors do
    (``plant.initial_state[2]``); others are refused with the list of those allowed."""

def normalize_scenario(scenario_json: str) -> str:
    """Validate a scenario and return it with every default filled in."""

def host_option_defaults() -> str:
    """``ismc_host::HostOptions::default()`` as JSON (the field host's defaults, SI units)."""

def host_replay(
    scenario_json: str,
    options_json: str,
    start_ns: int,
    inputs: list[tuple[int, dict[str, Any], str | None]],
) -> dict[str, Any]:
    """Replay a run log's recorded inputs through a new host session (``ismc_host::replay``).

    ``inputs`` are ``(log_time_ns, message dict, recorded phase or None)`` in the log's record
    order: every ``/sensor`` row as a ``sensor`` message (with its ``/control`` row's phase),
    every received ``/messages`` row, every applied ``/gains`` record as ``{"type": "gains",
    "set": {...}}``, and every ``/setpoint`` row as ``{"type": "setpoint", "v_mps": ...,
    "omega_radps": ...}``. ``start_ns`` is the log time of the hello [ns].
    Returns ``{"rows": JSON array of /control rows, "begin_tick", "stop_tick", "events"}``.
    """

def describe_refusal(scenario_json: str, describe: dict[str, Any]) -> str | None:
    """The start check of the MCU's self-description (``ismc_host::describe_refusal``), the one
    ``twmr run``'s session runs: the scenario's robot file against a ``describe`` message dict.
    Returns the refusal (each disagreeing field with both values and the fix, without a
    leading "refused: "), or None when they agree. A dict of another type, or a description
    with a forbidden value, raises ValueError."""

DESCRIBE_UNCHECKED: str
"""The warning for an MCU that leaves the ``DESCRIBE`` capability clear (nothing checked)."""

DESCRIBE_UNANSWERED: str
"""The refusal when an MCU announces ``DESCRIBE`` but does not answer the ``describe_get``
within :data:`DESCRIBE_TIMEOUT_S` (without a leading "refused: ")."""

DESCRIBE_FORBIDDEN: str
"""The refusal when the MCU's ``describe`` arrives intact but with a value the protocol forbids
(without a leading "refused: ")."""

DESCRIBE_TIMEOUT_S: float
"""How long the start check waits for the ``describe`` of an MCU that announces it [s]."""

DESCRIBE_RESEND_S: float
"""How often a ``describe_get`` that got no answer is sent again [s]."""

CORE_FAULT_BITS: dict[int, tuple[str, str]]
"""The core safety monitor's fault bits: ``{bit index: (name, sentence)}``."""

EXIT_STATUS: dict[str, int]
"""The process exit status of each stop reason (``end`` 0, ``link_lost`` 3, ``sigint`` 130,
...)."""

def core_defaults() -> str:
    """The core's defaults as JSON: ``model``, ``controller``, ``drive``, ``estimator``,
    ``safety`` and ``reference``, each the ``Default`` of its ``ismc-core`` type."""

def linearize(model_json: str) -> tuple[list[list[float]], list[float]]:
    """``(A0, g0)`` of the core's linearisation at the upright."""

def discretize(model_json: str, period_s: float) -> tuple[list[list[float]], list[float]]:
    """``(Phi, Gamma)`` of the core's exact zero-order-hold discretisation."""

def torque_to_duty(
    drive_json: str,
    u_nm: float,
    yaw_nm: float = 0.0,
    wheel_speed_rad_s: tuple[float, float] = ...,
    battery_v: float = 12.0,
) -> dict[str, Any]:
    """Map a torque [N m] to PWM duty: ``wheel_torque_nm``, ``voltage_v``, ``duty``,
    ``counts``, ``saturated``."""

def encode_frame(msg: _Message, seq: int) -> bytes:
    """Encode one protocol message (dict with ``"type"``) as a serial frame: COBS of
    ``payload, seq, CRC-32C``, then 0x00 (firmware-bridge/PROTOCOL.md)."""

def frame_is_command(frame: bytes) -> bool:
    """True when ``frame`` (one serial frame's wire bytes) is a command whose CRC holds: what
    ticks a lock-step robot."""

def can_encode_message(msg: _Message, base_id: int = 0x100, fd: bool = False) -> list[_CanFrame]:
    """Encode one message as CAN frames ``(id, data, is_fd)`` of node ``base_id``."""

def param_accepts(param_id: int, raw: int) -> bool:
    """Is the raw wire value ``raw`` allowed for parameter ``param_id`` (the firmware's own
    range check)? ``ValueError`` for an unknown id."""

@final
class FrameDecoder:
    """Streaming serial-frame decoder; resyncs on the next 0x00 after any bad byte."""

    def __new__(cls) -> FrameDecoder: ...
    def feed(self, data: bytes) -> list[tuple[int, _Message]]:
        """Feed received bytes; returns the ``(seq, message)`` pairs they completed."""
    def stats(self) -> dict[str, int]:
        """``frames_ok``, ``crc_errors``, ``framing_errors``, ``payload_errors``, ``overruns``."""
    @property
    def describe_forbidden(self) -> bool:
        """True once a ``describe`` arrived intact with a value the protocol forbids (the
        frame is dropped; this says why no ``describe`` came)."""

@final
class CanDecoder:
    """CAN receiver for one node: builds each tick's sensor from the classic cyclic frames (or
    takes the FD one), pairs two-part hello acks."""

    def __new__(cls, base_id: int = 0x100) -> CanDecoder: ...
    def push(
        self, arbitration_id: int, data: bytes | list[int], fd: bool = False
    ) -> _Message | None:
        """Push one received frame; a message when one is complete."""
    @property
    def rejected(self) -> int:
        """Frames rejected so far (foreign ids, wrong lengths, bad CRCs, forbidden values,
        unpaired hello-ack parts, illegal frames)."""
    @property
    def describe_forbidden(self) -> bool:
        """True once a ``describe`` arrived whole with a value the protocol forbids (the
        message is dropped; this says why no ``describe`` came)."""
    def stats(self) -> dict[str, int]:
        """``frames``, ``messages``, ``foreign_id``, ``bad_length``, ``bad_crc``, ``bad_value``,
        ``unsupported``, ``unpaired_ack``, ``incomplete_dropped``, ``stale_frames``,
        ``no_status``, ``illegal_frames``."""

@final
class VirtualRobot:
    """The firmware-bridge logic on simulated peripherals over the SIL plant.

    Parameters
    ----------
    scenario_json : str
        A resolved scenario with ``actuator = dc_motor`` and ``sensors = modelled``.
    failsafe : {"coast", "brake", "balance"}
        What the firmware does when the host goes silent.
    watchdog_ticks : int
        Ticks without a valid command before the failsafe acts.
    hold_until_armed : bool
        Hold the robot still at its initial pose until the first arming.
    can_base_id : int
        CAN node base id for :meth:`tick_can`.
    can_fd : bool
        Send the sensor as one CAN FD frame.
    lockstep : bool
        Advertise ``caps::LOCKSTEP`` (one tick per host frame) in the hello_ack.
    on_stand : bool
        The robot sits on a stand: the body is held upright and fixed, each wheel turns on its
        own under its motor (for ``twmr calibrate``).
    describe : bool
        Announce ``caps::DESCRIBE`` and answer a ``describe_get`` from the scenario's robot
        file; False behaves as firmware older than the Describe message.
    """

    def __new__(
        cls,
        scenario_json: str,
        failsafe: str = "balance",
        watchdog_ticks: int = 50,
        hold_until_armed: bool = True,
        can_base_id: int = 0x100,
        can_fd: bool = False,
        lockstep: bool = True,
        on_stand: bool = False,
        describe: bool = True,
    ) -> VirtualRobot: ...
    def tick(self, rx: bytes) -> bytes:
        """One MCU tick over the serial protocol: host bytes in, MCU bytes out."""
    def tick_can(self, rx: Sequence[_CanFrame]) -> list[_CanFrame]:
        """One MCU tick over CAN: host frames in, MCU frames out."""
    def lockstep(self, rx: bytes) -> bytes:
        """Lock-step: host bytes in (any split); each complete Command frame is one tick, every
        other frame is answered without one; MCU bytes out."""
    def lockstep_can(self, rx: Sequence[_CanFrame]) -> list[_CanFrame]:
        """Lock-step over CAN: a Command frame is one tick, every other frame is answered
        without one; MCU frames out."""
    @property
    def period_s(self) -> float:
        """Control period [s]."""
    @property
    def ticks(self) -> int:
        """Ticks run so far."""
    @property
    def wheel_angles(self) -> tuple[float, float]:
        """Each wheel's true angle relative to the body ``(left, right)`` [rad], positive
        forward."""
    @property
    def released_at(self) -> int | None:
        """Tick at which the robot held until armed was first armed and released (None while
        it was not, and for a robot never held: ``hold_until_armed=False``)."""
    @property
    def fallen_at(self) -> int | None:
        """Tick at which the body hit the ground."""
    @property
    def status(self) -> int:
        """Firmware status bits now."""
    @property
    def faults(self) -> int:
        """Latched fault bits now."""
    def inject(
        self,
        kind: str,
        at_tick: int,
        duration_ticks: int | None = None,
        *,
        volts: float | None = None,
        delay_s: float | None = None,
        wheel: str | None = None,
        counts: int | None = None,
    ) -> None:
        """Schedule a fault on the robot's peripherals or clock, as the world would cause it
        (the firmware's state is not touched, except by a reset, which starts it again).

        Parameters
        ----------
        kind : {"battery_voltage", "tick_late", "encoder_jump", "encoder_unplugged", \
"imu_failure", "mcu_reset"}
            ``battery_voltage``: the battery is at ``volts`` [V] (motors and monitor);
            ``tick_late``: tick ``at_tick`` comes ``delay_s`` [s] late (the MCU clock and the
            plant step; later ticks keep their period from it); ``encoder_jump``: the
            ``wheel``'s counter jumps by ``counts`` and keeps the offset;
            ``encoder_unplugged``: the ``wheel``'s counter stops; ``imu_failure``: every IMU
            read fails; ``mcu_reset``: the MCU resets at ``at_tick`` (its firmware as at
            power-on: tick and clock from 0, no handshake, motors coasting, a boot calibration
            window) while the robot keeps its motion.
        at_tick : int
            The robot tick it starts on (:attr:`ticks` or later).
        duration_ticks : int or None
            How long it lasts [ticks] (None: to the end); not for ``tick_late``,
            ``encoder_jump`` and ``mcu_reset``, which happen once.
        volts, delay_s, wheel, counts
            The kind's own parameters (``wheel``: "left" or "right"); the others must be None.

        Raises
        ------
        ConfigError
            Key ``inject.<parameter>``, naming what was wrong and what is allowed.
        """
    def truth(self) -> dict[str, Any]:
        """Ground truth: ``tick``, ``time_s``, ``states`` (n, 4), ``yaw`` (n, 4: heading [rad],
        yaw rate [rad/s], world X, Y [m]), ``duty`` (n, 2), ``status``, ``faults``,
        ``released_at``, ``fallen_at``."""
    def events(self) -> list[dict[str, int]]:
        """Status and fault changes: ``tick``, ``status``, ``faults``."""

@final
class RealtimeRunner:
    """A Rust thread (``ismc_vrobot::realtime``) that ticks a :class:`VirtualRobot` on the wall
    clock and serves it on a pty master, with no Python in its loop.

    Deadline ``k`` is ``start + (k + 1) * period`` on ``CLOCK_MONOTONIC`` (the robot's
    period, the first one period after the start). Each tick: ``clock_nanosleep`` with
    ``TIMER_ABSTIME`` until ``spin_margin_s`` before the deadline, a spin to it, a non-blocking
    read of what the host wrote, one robot tick, a non-blocking write (output the host does not
    read is dropped: the follower's input is flushed and the tick's output written again). More
    than a period behind, it skips to the latest deadline passed and counts the others as
    missed. The policy of :class:`twmr.link.Ticker`.

    While it runs the robot is lent to it: the robot's methods raise ``RuntimeError`` until
    :meth:`stop` hands it back. The runner works on its own duplicates of the fds.

    Parameters
    ----------
    robot : VirtualRobot
        The robot (made with ``lockstep=False`` for a real-time robot).
    master_fd : int
        The pty master (made non-blocking).
    follower_fd : int, optional
        The pty's follower fd kept open by the server; without it, output nobody reads is
        dropped as it comes rather than by flushing the queue.
    link : {"serial", "slcan"}
        The serial protocol, or an slcan adapter (the rules of
        :class:`twmr.link.SlcanServer`) in front of the robot's CAN transceiver.
    max_ticks : int, optional
        Stop when the robot has run this many ticks.
    spin_margin_s : float
        Sleep until this long [s] before each deadline, then spin (0..1; 0 = sleep only).
    window : int
        Ticks kept for the lateness percentiles (>= 1).
    rt_priority : int, optional
        Try ``SCHED_FIFO`` at this priority (1..99) for the thread; falls back silently to
        normal scheduling when refused.
    lock_memory : bool
        Try ``mlockall`` for the run (the whole process's memory; undone when the run ends);
        falls back silently. A killed process then exits more slowly: its locked pages are
        released before its fds close.
    fd_capable : bool
        slcan: the adapter accepts and sends CAN FD frames.

    Raises
    ------
    ValueError
        A bad argument.
    OSError
        A bad fd.
    RuntimeError
        The robot is already lent to a runner.
    """

    def __new__(
        cls,
        robot: VirtualRobot,
        master_fd: int,
        follower_fd: int | None = None,
        link: str = "serial",
        max_ticks: int | None = None,
        spin_margin_s: float = 200e-6,
        window: int = 100_000,
        rt_priority: int | None = None,
        lock_memory: bool = False,
        fd_capable: bool = True,
    ) -> RealtimeRunner: ...
    def wait(self, timeout_s: float) -> bool:
        """Wait up to ``timeout_s`` [s], GIL released, for the loop to end by itself
        (``max_ticks``, or an I/O error); True if it has ended."""
    @property
    def finished(self) -> bool:
        """Whether the loop has ended."""
    def stop(self) -> dict[str, Any]:
        """Stop the thread, hand the robot back, and return the counters (the same dict on
        every call): ``reason`` ("stopped", "max_ticks" or "error"), ``error`` (message or
        None), ``count``, ``missed``, ``missed_per_1e5``, ``lateness_p50_s``,
        ``lateness_p99_s``, ``lateness_max_s`` [s] (over the last ``window`` ticks), ``sched``
        ("SCHED_OTHER", "SCHED_FIFO 10", "... + mlockall", or what was refused), ``bytes_in``,
        ``bytes_out``, ``dropped_bytes``, ``flushes``, and ``slcan`` (the adapter's counters
        ``frames_from_host``, ``frames_to_host``, ``refused_from_host``, ``refused_to_host``,
        ``bad_lines``; None on a serial link)."""

@final
class PilPlant:
    """The plant side of a processor-in-the-loop robot: the virtual robot's plant, sensors and
    motors without its firmware, served to the firmware on an emulated MCU over the PIL link
    (``firmware_bridge::pil``). Lock-step: each ``Drive`` from the MCU advances one period and
    is answered with the next tick's sample.

    Parameters
    ----------
    scenario_json : str
        A resolved scenario with ``actuator = dc_motor`` and ``sensors = modelled``.
    failsafe : {"coast", "brake", "balance"}
        What the firmware does when the host goes silent (sent in its configuration).
    watchdog_ticks : int
        Ticks without a valid command before the failsafe acts.
    hold_until_armed : bool
        Hold the robot still at its initial pose until the first arming.
    """

    def __new__(
        cls,
        scenario_json: str,
        failsafe: str = "balance",
        watchdog_ticks: int = 50,
        hold_until_armed: bool = True,
    ) -> PilPlant: ...
    def feed(self, rx: bytes) -> bytes:
        """Bytes from the MCU's PIL link in, the plant's answers out. Raises RuntimeError when
        the MCU refused its configuration, panicked, sent a bad frame or runs another link
        version."""
    def probe(self) -> bytes:
        """A probe for the MCU (answered with one 0x00 on its protocol UART, then ``Ready``);
        empty unless the phase is ``"ready"``."""
    def go(self) -> bytes:
        """Start the ticks: the bytes to send (Go and tick 0's sample). RuntimeError unless the
        phase is ``"ready"``."""
    @property
    def probes_answered(self) -> int:
        """Probes the MCU has answered."""
    @property
    def phase(self) -> str:
        """``"boot"``, ``"configuring"``, ``"ready"`` or ``"running"``."""
    @property
    def period_s(self) -> float:
        """Control period [s]."""
    @property
    def ticks(self) -> int:
        """Ticks run so far."""
    @property
    def released_at(self) -> int | None:
        """Tick at which the robot held until armed was first armed and released (None while
        it was not, and for a robot never held: ``hold_until_armed=False``)."""
    @property
    def fallen_at(self) -> int | None:
        """Tick at which the body hit the ground."""
    @property
    def status(self) -> int:
        """The firmware's status bits after its last tick."""
    @property
    def faults(self) -> int:
        """The firmware's latched fault bits after its last tick."""
    def truth(self) -> dict[str, Any]:
        """Ground truth, as :meth:`VirtualRobot.truth`."""
    def events(self) -> list[dict[str, int]]:
        """Status and fault changes, as :meth:`VirtualRobot.events`."""

@final
class HostLoop:
    """The host side of the balance loop (estimator, reference, controller, duty, safety)."""

    def __new__(cls, scenario_json: str) -> HostLoop: ...
    def calibrate(self, gyro_pitch_rad_s: float) -> None:
        """Add one still gyro pitch sample [rad/s] to the start-up calibration."""
    def finish_calibration(self) -> float | None:
        """Use the calibrated gyro bias; returns it [rad/s]."""
    def reset(self) -> None:
        """Start again (new sliding integral, estimator origin)."""
    def step(
        self, t_s: float, sensor: _Message
    ) -> tuple[float, float, float, float, float, float, int, _Vec4]:
        """One tick from a sensor message: ``(duty_left, duty_right, u, u0, u1, sigma, faults,
        estimate)``."""

def log_channel_schemas() -> list[tuple[str, str, str]]:
    """``[(topic, schema name, JSON Schema)]`` of the run log's channels."""

@final
class HostSession:
    """The host side of the balance loop (crate ``ismc-host``): handshake, start checks, the
    shared calibration window, arming, the per-tick step, the safe stop and the MCAP log.

    Parameters
    ----------
    scenario_json : str
        The resolved scenario.
    options_json : str
        ``HostOptions`` fields as JSON (unknown keys are refused).
    log_path : str or None
        The MCAP log, created now.
    metadata : dict or None
        The ``twmr`` metadata record.
    now_ns : int
        The caller's monotonic clock [ns].
    can_base_id : int or None
        Open for CAN with this node base id (else serial).
    can_fd : bool
        CAN FD layout.
    """

    def __new__(
        cls,
        scenario_json: str,
        options_json: str = "{}",
        log_path: str | None = None,
        metadata: dict[str, str] | None = None,
        now_ns: int = 0,
        can_base_id: int | None = None,
        can_fd: bool = False,
    ) -> HostSession: ...
    def start(self, now_ns: int) -> bytes:
        """The Hello as a serial frame."""
    def start_can(self, now_ns: int) -> list[_CanFrame]:
        """The Hello as CAN frames."""
    def feed(self, data: bytes, rx_ns: int, prev_tx_ns: int) -> tuple[bytes, int]:
        """One tick over serial: ``(bytes to write, notes)``."""
    def feed_can(
        self, frames: Sequence[_CanFrame], rx_ns: int, prev_tx_ns: int
    ) -> tuple[list[_CanFrame], int]:
        """One tick over CAN: ``(frames to send, notes)``."""
    def poll(self, now_ns: int) -> tuple[bytes, int]:
        """Time-driven work with nothing received (serial)."""
    def poll_can(self, now_ns: int) -> tuple[list[_CanFrame], int]:
        """Time-driven work with nothing received (CAN)."""
    def send(self, msg: _Message, now_ns: int) -> bytes:
        """Encode a message of the caller's as a serial frame (logged)."""
    def send_can(self, msg: _Message, now_ns: int) -> list[_CanFrame]:
        """Encode a message of the caller's as CAN frames (logged)."""
    def set_velocity(self, v_mps: float, omega_radps: float, now_ns: int) -> None:
        """A live velocity setpoint [m/s, rad/s, positive turning left] given at ``now_ns``:
        logged (``/setpoint``), applied at the next armed tick, dropped while not armed;
        ValueError for a non-finite value."""
    def begin(self, now_ns: int) -> None:
        """Start the checks, the calibration window and arming."""
    def request_stop(self, reason: str, message: str, now_ns: int) -> bytes:
        """Ask for the safe stop; returns the disarm to write now."""
    def request_stop_can(self, reason: str, message: str, now_ns: int) -> list[_CanFrame]:
        """Ask for the safe stop over CAN; returns the disarm frames."""
    def disarm_frame(self) -> bytes:
        """A disarm command as a serial frame."""
    def note(self, level: int, text: str, now_ns: int) -> None:
        """An event of the caller's: logged on ``/events``, returned by ``take_events``."""
    def take_events(self) -> list[tuple[int, str]]:
        """Host events since the last call: ``(level, sentence)``."""
    def take_messages(self) -> list[str]:
        """Non-sensor messages received since the last call, as JSON text."""
    def set_live(self, on: bool) -> None:
        """Keep every ``/sensor``, ``/control``, ``/setpoint`` and ``/gains`` row for a live
        stream."""
    def take_live(self) -> list[tuple[int, int, str]]:
        """Rows kept for the live stream: ``(channel, log_time_ns, json)``; channel 0
        ``/sensor``, 1 ``/control``, 2 ``/setpoint``, 3 ``/gains``."""
    def wait_s(self) -> float:
        """Seconds to wait for input at most before calling ``poll``."""
    @property
    def phase(self) -> str:
        """The phase name."""
    @property
    def done(self) -> bool:
        """True once stopped."""
    @property
    def lockstep(self) -> bool:
        """True when the robot ticks per frame."""
    @property
    def tick_rate_hz(self) -> int:
        """The MCU's tick rate as last reported [Hz]."""
    @property
    def gyro_bias(self) -> float | None:
        """The calibrated gyro bias [rad/s]."""
    @property
    def armed_ticks(self) -> int:
        """Armed ticks so far."""
    @property
    def loop_time_s(self) -> float:
        """The loop time of the newest tick [s] (0 before arming)."""
    @property
    def period_s(self) -> float:
        """The control period [s]."""
    def hello_ack(self) -> dict[str, int] | None:
        """The HelloAck, once connected."""
    def description(self) -> dict[str, Any] | None:
        """The MCU's description of itself (a ``describe`` message dict), once received."""
    def stop_info(self) -> dict[str, Any] | None:
        """How the session ended: ``reason``, ``message``, ``exit_status``,
        ``disarm_confirmed``, ``left_held`` (no disarm sent: the robot was left to the MCU's
        balance hold)."""
    def stats(self) -> dict[str, int]:
        """Link counters."""
    def snapshot(self) -> dict[str, Any]:
        """The live-view figures."""
    def finish_log(self, extra: dict[str, str] | None = None) -> None:
        """Write the ``twmr.stop`` record and close the log."""
    def stage_gains(
        self, update_json: str, request: str, client: str, now_ns: int
    ) -> tuple[int, str | None]:
        """Stage a live gain update (JSON of ``k``, ``s``, ``rho0``, ``rho_x2``, ``rho_x4``,
        ``eps``) for the next armed tick: ``(id, None)``, or ``(id, reason)`` when refused
        (logged; nothing changed)."""
    def refuse_gains(self, request: str, client: str, reason: str, now_ns: int) -> int:
        """Log the refusal of a live gain update the caller refused; returns its id."""
    def controller_state(self) -> str:
        """JSON ``{"mode", "switching", "gains": {k, s, rho0, rho_x2, rho_x4, eps},
        "rho0_max_nm", "pending"}``."""
    def take_gain_results(self) -> str:
        """JSON array of the outcomes since the last call: ``{"id", "applied", "tick",
        "staged_tick", "reason", "gains"}``."""

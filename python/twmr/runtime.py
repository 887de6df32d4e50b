"""The host runtime: the balance loop on the host side of the robot link.

The MCU (or the virtual robot) owns the clock. Each tick it sends a ``sensor`` message; the host
estimates the state, runs the reference, the ISMC/LQR law, the torque-to-duty mapping and its
safety checks (all in the Rust core, :class:`twmr._core.HostLoop`), and answers with one
``command`` message. The same :class:`Host` runs over any :class:`twmr.link.messages.MessageLink`:
a serial port (pyserial), CAN (python-can, e.g. ``slcan``), or an in-process
:class:`twmr._core.VirtualRobot`; :func:`twmr.link.messages.open_link` picks the back end, the
only difference.

Protocol messages are dicts, encoded and decoded by the Rust protocol crate through the bindings
(see :mod:`twmr.link.messages`).
"""

from __future__ import annotations

import random
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from . import _core, protocol
from .link import LinkError
from .link.messages import InProcessLink, Message, MessageLink
from .scenario import Scenario

# protocol facts, from their one home in ismc-proto (see twmr.protocol)
ARMED = protocol.ARMED
HANDSHAKE_DONE = protocol.HANDSHAKE_DONE
FAILSAFE_ACTIVE = protocol.FAILSAFE_ACTIVE
FALLBACK_BALANCING = protocol.FALLBACK_BALANCING
CALIBRATING = protocol.CALIBRATING
FAULT_LATCHED = protocol.FAULT_LATCHED
FLAG_ARM = protocol.FLAG_ARM
FLAG_CLEAR_FAULTS = protocol.FLAG_CLEAR_FAULTS
FAILSAFE_MODES = protocol.FAILSAFE_MODES
PARAM_STATUS = protocol.PARAM_STATUS


def param_request(name: str, value: float | int | str) -> tuple[int, bool, Message]:
    """The ``param_set`` message for ``name = value``: ``(id, is_float, message)``.

    Raises
    ------
    ValueError
        For an unknown name, or a value of the wrong kind or out of the parameter's range (the
        firmware's own range, from ``ismc_proto::ParamId::range``).
    """
    info = protocol.param_info(name)
    raw = protocol.encode_param_value(name, value)
    return info.id, info.kind == "f32", {"type": "param_set", "id": info.id, "value": raw}


def param_reply_value(name: str, value: float | int | str, reply: Message) -> float | int | str:
    """The value in force from the MCU's ``param_value`` answer to setting ``name = value``.

    Raises
    ------
    ValueError
        When the MCU refused it, naming the reason and the value it keeps.
    """
    got = protocol.decode_param_value(name, int(reply["value"]))
    if reply["status"] != 0:
        kept = f"{got:.6g}" if isinstance(got, float) else repr(got)
        raise ValueError(
            f"the MCU refused {name} = {value!r}: "
            f"{PARAM_STATUS.get(reply['status'], '?')}; it keeps {kept}"
        )
    return got


class HandshakeError(LinkError):
    """The MCU did not answer the handshake, or answered with another protocol."""


@dataclass
class HostRecord:
    """What the host saw and did, one row per answered sensor message.

    Attributes
    ----------
    tick : list of int
        MCU tick of the sensor message.
    time_s : list of float
        Controller time since arming [s] (0 before).
    estimate : list of tuple
        The host's state estimate ``[x, xdot, theta, thetadot]``.
    u : list of float
        Torque command [N m].
    sigma : list of float
        Sliding variable.
    duty : list of tuple
        Duty sent ``(left, right)``.
    status : list of int
        MCU status bits in the sensor message.
    faults : list of int
        Host-side latched faults.
    messages : list of dict
        Every non-sensor message received (hello_ack, fault, param_value, heartbeat).
    """

    tick: list[int] = field(default_factory=list)
    time_s: list[float] = field(default_factory=list)
    estimate: list[tuple[float, float, float, float]] = field(default_factory=list)
    u: list[float] = field(default_factory=list)
    sigma: list[float] = field(default_factory=list)
    duty: list[tuple[float, float]] = field(default_factory=list)
    status: list[int] = field(default_factory=list)
    faults: list[int] = field(default_factory=list)
    messages: list[Message] = field(default_factory=list)

    def arrays(self) -> dict[str, np.ndarray]:
        """The record as numpy arrays."""
        return {
            "tick": np.asarray(self.tick, dtype=np.int64),
            "time_s": np.asarray(self.time_s),
            "estimate": np.asarray(self.estimate).reshape(-1, 4),
            "u": np.asarray(self.u),
            "sigma": np.asarray(self.sigma),
            "duty": np.asarray(self.duty).reshape(-1, 2),
            "status": np.asarray(self.status, dtype=np.int64),
            "faults": np.asarray(self.faults, dtype=np.int64),
        }


class Host:
    """The host side of the balance loop.

    Parameters
    ----------
    scenario : Scenario
        Designer's model, controller, reference, drive mapping, estimator and limits.
    link : MessageLink
        Where the MCU is.
    nonce : int, optional
        Handshake nonce (16 bits, so it also fits the CAN layout); random by default.
    """

    def __init__(self, scenario: Scenario, link: MessageLink, nonce: int | None = None) -> None:
        self.scenario = scenario
        self.link = link
        self.loop = _core.HostLoop(scenario.to_json())
        self.period_s = scenario.period_s
        self.nonce = random.randrange(1, 1 << 16) if nonce is None else nonce
        self.record = HostRecord()
        self.hello_ack: Message | None = None
        self._sensor_tick = 0  # the newest sensor tick seen: every command names it
        self._calibrated = False
        self._armed_tick: int | None = None
        self._inbox: list[Message] = []

    def _receive(self, timeout_s: float) -> list[Message]:
        if self._inbox:
            out, self._inbox = self._inbox, []
            return out
        out = self.link.receive(timeout_s)
        for m in out:
            if m["type"] == "sensor":
                # the freshness every command names: the newest sensor seen
                self._sensor_tick = int(m["tick"]) & 0xFFFF
        return out

    def handshake(self, timeout_s: float = 2.0, retries: int = 5) -> Message:
        """Send ``hello`` until a matching ``hello_ack`` arrives.

        Raises
        ------
        HandshakeError
            With both protocol versions and schema hashes when the MCU speaks another
            protocol, or when nothing answers.
        """
        hello = {
            "type": "hello",
            "protocol_version": _core.PROTOCOL_VERSION,
            "schema_hash": _core.SCHEMA_HASH,
            "nonce": self.nonce,
        }
        for _ in range(retries):
            self.link.send(hello)
            msgs = self._receive(timeout_s / retries)
            for i, msg in enumerate(msgs):
                if msg["type"] == "hello_ack" and msg["nonce"] == self.nonce:
                    if (msg["protocol_version"], msg["schema_hash"]) != (
                        _core.PROTOCOL_VERSION,
                        _core.SCHEMA_HASH,
                    ):
                        raise HandshakeError(
                            "the MCU speaks protocol "
                            f"{msg['protocol_version']} (schema 0x{msg['schema_hash']:08x}); "
                            f"this host speaks {_core.PROTOCOL_VERSION} "
                            f"(schema 0x{_core.SCHEMA_HASH:08x}): flash matching firmware"
                        )
                    self.hello_ack = msg
                    self._inbox = msgs[i + 1 :]
                    return msg
                self._on_other(msg)
        raise HandshakeError(f"no hello_ack within {timeout_s} s: is the MCU connected and on?")

    def _param(self, request: Message, pid: int, timeout_s: float) -> Message:
        self.link.send(request)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            msgs = self._receive(max(0.0, deadline - time.monotonic()))
            for i, msg in enumerate(msgs):
                if msg["type"] == "param_value" and msg["id"] == pid:
                    self._inbox = msgs[i + 1 :] + self._inbox
                    return msg
                self._on_other(msg)
        raise LinkError(f"no answer to the parameter request within {timeout_s} s")

    @staticmethod
    def _param_id(name: str) -> tuple[int, bool]:
        info = protocol.param_info(name)
        return info.id, info.kind == "f32"

    @staticmethod
    def _decode_param(name: str, is_float: bool, msg: Message) -> float | int | str:
        return protocol.decode_param_value(name, int(msg["value"]))

    def get_param(self, name: str, timeout_s: float = 1.0) -> float | int | str:
        """Read one MCU parameter (``tick_rate_hz``, ``watchdog_ticks``, ``tilt_limit_rad``,
        ``duty_max``, ``failsafe_mode``)."""
        pid, is_float = self._param_id(name)
        msg = self._param({"type": "param_get", "id": pid}, pid, timeout_s)
        return self._decode_param(name, is_float, msg)

    def set_param(
        self, name: str, value: float | int | str, timeout_s: float = 1.0
    ) -> float | int | str:
        """Set one MCU parameter; returns the value in force.

        Raises
        ------
        ValueError
            When the MCU refuses it (out of range, unknown, busy while armed); the MCU keeps
            its old value.
        """
        pid, _is_float, request = param_request(name, value)
        return param_reply_value(name, value, self._param(request, pid, timeout_s))

    def _on_other(self, msg: Message) -> None:
        if msg["type"] != "sensor":
            self.record.messages.append(msg)

    def _command(self, duty: tuple[float, float], flags: int) -> None:
        self.link.send(
            {"type": "command", "tick": self._sensor_tick, "duty": list(duty), "flags": flags}
        )

    def on_sensor(self, msg: Message, answer: bool = True) -> None:
        """Step the loop with one sensor message and (if ``answer``) send its command."""
        status = int(msg["status"])
        tick = int(msg["tick"])
        if status & CALIBRATING or not status & HANDSHAKE_DONE:
            # the robot is held still while the MCU calibrates: calibrate the host gyro too
            self.loop.calibrate(float(msg["gyro"][1]))
            if answer:
                self._command((0.0, 0.0), 0)
            return
        if not self._calibrated:
            self.loop.finish_calibration()
            self.loop.reset()
            self._calibrated = True
        if self._armed_tick is None:
            self._armed_tick = tick
        t = (tick - self._armed_tick) * self.period_s
        dl, dr, u, _u0, _u1, sigma, faults, est = self.loop.step(t, msg)
        flags = 0 if faults or status & (FAILSAFE_ACTIVE | FAULT_LATCHED) else FLAG_ARM
        if answer:
            self._command((dl, dr), flags)
        r = self.record
        r.tick.append(tick)
        r.time_s.append(t)
        r.estimate.append(est)
        r.u.append(u)
        r.sigma.append(sigma)
        r.duty.append((dl, dr))
        r.status.append(status)
        r.faults.append(faults)

    def run(
        self,
        max_ticks: int,
        timeout_s: float = 1.0,
        stop: Callable[[Host], bool] | None = None,
    ) -> HostRecord:
        """Answer sensor messages until ``max_ticks`` have been answered after arming.

        Parameters
        ----------
        max_ticks : int
            Ticks to run after the robot was armed.
        timeout_s : float
            Longest wait for a message [s] before giving up with :class:`LinkError`.
        stop : callable, optional
            Called after each tick; returning True ends the run.
        """
        if self.hello_ack is None:
            self.handshake()
        answered = 0
        while answered < max_ticks:
            msgs = self._receive(timeout_s)
            if not msgs:
                raise LinkError(f"no message from the MCU for {timeout_s} s")
            sensors = [m for m in msgs if m["type"] == "sensor"]
            for msg in msgs:
                if msg["type"] == "sensor":
                    # every sample feeds the estimator; only the newest is answered (when the
                    # host fell behind, older commands would be stale on arrival)
                    self.on_sensor(msg, answer=msg is sensors[-1])
                    if self._armed_tick is not None:
                        answered += 1
                else:
                    self._on_other(msg)
            if stop is not None and stop(self):
                break
        return self.record


def lockstep_in_process(
    scenario: Scenario,
    seconds: float,
    via_can: bool = False,
    failsafe: str = "balance",
    nonce: int = 0x1234,
) -> tuple[dict[str, Any], HostRecord]:
    """Run the virtual robot and the host in one process, lock-step, with no byte path.

    Returns
    -------
    truth : dict
        The virtual robot's ground truth (see :meth:`twmr._core.VirtualRobot.truth`) plus
        ``events``.
    record : HostRecord
        What the host did.
    """
    robot = _core.VirtualRobot(scenario.to_json(), failsafe=failsafe)
    host = Host(scenario, InProcessLink(robot, via_can=via_can), nonce=nonce)
    host.run(int(round(seconds / scenario.period_s)))
    truth = robot.truth()
    truth["events"] = robot.events()
    return truth, host.record

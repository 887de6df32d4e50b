"""Calibrating a robot over its link: what ``twmr calibrate`` does.

Three steps, each with what it needs:

``imu``
    The robot held still with its body level (upright), e.g. on a stand. The host asks the MCU
    for a calibration window (command flag ``CALIBRATE``) and averages the samples the MCU
    marks ``CALIBRATING``: the gyro's pitch-rate bias and the accelerometer's pitch, which with
    the body level is the IMU's mounting offset. It refuses when the robot moved (pitch-rate
    spread or encoder travel over a limit) or is not level.
``direction``
    The wheels lifted (the robot on a stand). Each wheel in turn is spun for a moment at a
    small positive duty, then braked to rest. Its encoder says which way it counted; which way
    the wheel really turned comes from an observer (the operator, asked; ``--wheels-turned``;
    or, for the in-process virtual robot, its ground truth), since no sensor on a lifted robot
    tells a reversed motor from a reversed encoder. From both follow the motor and encoder
    signs.
``deadband``
    The wheels lifted. For each wheel and direction the duty is raised in steps, each held for
    a while, until the encoder has moved a few counts; the deadband is the mean of the four
    duties found (each an upper estimate by at most one step).

The robot is disarmed at the end of every run, on any error and on Ctrl-C (a command with no
flags, until the status shows it is not armed).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from . import _core, protocol, runtime
from .errors import TwmrError
from .link import LinkError
from .link.messages import Message, MessageLink
from .runtime import ARMED, CALIBRATING, FAILSAFE_ACTIVE, FAULT_LATCHED
from .scenario import Scenario

STEPS = ("imu", "direction", "deadband")
WHEELS = ("left", "right")
TURNS = ("forward", "backward", "still")
FLAG_BRAKE = 1 << 2
FLAG_CALIBRATE = 1 << 3
GRAVITY_MPS2 = 9.81


class CalibrationRefused(TwmrError):
    """A check failed: the robot moved, was not level, or a wheel did not turn as it should.
    The message says what was measured and what is allowed."""


class RobotFault(TwmrError):
    """The MCU latched a fault, went to failsafe, or refused to arm or to calibrate."""


@dataclass
class Settings:
    """Limits and timings of a calibration (SI units).

    Attributes
    ----------
    steps : tuple of str
        Which of :data:`STEPS` to run, in that order.
    still_rate_std_rad_s : float
        Largest pitch-rate standard deviation of a still robot [rad/s].
    still_counts : int
        Largest encoder travel of a still robot [counts].
    min_samples : int
        Fewest samples in the calibration window.
    level_limit_rad : float
        Largest accelerometer pitch accepted as level [rad].
    spin_duty : float
        Duty of the direction spin.
    spin_s : float
        Length of the direction spin [s].
    move_counts : int
        Encoder counts that count as "the wheel moved".
    ramp_step : float
        Duty step of the deadband ramp.
    ramp_dwell_s : float
        How long each step is held [s].
    ramp_max : float
        Highest duty the ramp tries.
    settle_s : float
        Encoders unchanged this long count as "at rest" [s].
    settle_max_s : float
        Longest wait for the wheels to come to rest [s].
    timeout_s : float
        Longest silence of the link [s].
    clear_faults : bool
        Clear faults the MCU latched before (``CLEAR_FAULTS``) instead of refusing.
    """

    steps: tuple[str, ...] = STEPS
    still_rate_std_rad_s: float = 0.01
    still_counts: int = 20
    min_samples: int = 50
    level_limit_rad: float = 0.2
    spin_duty: float = 0.2
    spin_s: float = 0.3
    move_counts: int = 3
    ramp_step: float = 0.005
    ramp_dwell_s: float = 0.2
    ramp_max: float = 0.5
    settle_s: float = 0.1
    settle_max_s: float = 5.0
    timeout_s: float = 1.0
    clear_faults: bool = False

    def check(self) -> None:
        """Refuse settings that cannot work (``ValueError`` naming the setting)."""
        for s in self.steps:
            if s not in STEPS:
                raise ValueError(f"--steps {s!r}: allowed {', '.join(STEPS)}")
        if not self.steps:
            raise ValueError("--steps: give at least one step")
        positive = {
            "still_rate_std_rad_s": self.still_rate_std_rad_s,
            "spin_s": self.spin_s,
            "ramp_step": self.ramp_step,
            "ramp_dwell_s": self.ramp_dwell_s,
            "settle_s": self.settle_s,
            "settle_max_s": self.settle_max_s,
            "timeout_s": self.timeout_s,
            "level_limit_rad": self.level_limit_rad,
        }
        for name, v in positive.items():
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} = {v}: must be a finite number > 0")
        for name, v in (("spin_duty", self.spin_duty), ("ramp_max", self.ramp_max)):
            if not 0 < v <= 1:
                raise ValueError(f"{name} = {v}: must be a duty in (0, 1]")
        if self.ramp_step >= self.ramp_max:
            raise ValueError(f"ramp_step {self.ramp_step} must be below ramp_max {self.ramp_max}")
        for name, n in (
            ("still_counts", self.still_counts),
            ("min_samples", self.min_samples),
            ("move_counts", self.move_counts),
        ):
            if n < 1:
                raise ValueError(f"{name} = {n}: must be >= 1")


@dataclass
class ImuResult:
    """The still step.

    Attributes
    ----------
    samples : int
        Samples in the window.
    gyro_bias_rad_s : float
        Mean pitch rate (times the estimator's gyro sign) [rad/s].
    gyro_std_rad_s : float
        Its standard deviation over the window [rad/s].
    accel_pitch_rad : float
        Pitch of the mean accelerometer vector, ``atan2(-ax, az)`` [rad].
    accel_pitch_sigma_rad : float
        Its standard error [rad].
    accel_norm_mps2 : float
        Length of the mean accelerometer vector [m/s^2].
    encoder_travel_counts : tuple of int
        Spread of each encoder over the window [counts].
    """

    samples: int
    gyro_bias_rad_s: float
    gyro_std_rad_s: float
    accel_pitch_rad: float
    accel_pitch_sigma_rad: float
    accel_norm_mps2: float
    encoder_travel_counts: tuple[int, int]

    @property
    def gyro_bias_sigma_rad_s(self) -> float:
        """Standard error of the bias [rad/s]."""
        return self.gyro_std_rad_s / math.sqrt(self.samples)


@dataclass
class DirectionResult:
    """One wheel's spin.

    Attributes
    ----------
    wheel : str
        ``"left"`` or ``"right"``.
    duty : float
        Duty commanded.
    counts : int
        The wheel's encoder change over the spin and the stop [counts].
    other_counts : int
        The other encoder's change [counts].
    turned : str
        What the observer saw: ``"forward"``, ``"backward"`` or ``"still"``.
    """

    wheel: str
    duty: float
    counts: int
    other_counts: int
    turned: str

    @property
    def motor_sign(self) -> int:
        """+1 when the positive duty turned the wheel forward."""
        return 1 if self.turned == "forward" else -1

    @property
    def encoder_sign(self) -> int:
        """+1 when the encoder counts up as the wheel turns forward."""
        return (1 if self.counts > 0 else -1) * self.motor_sign


@dataclass
class DeadbandResult:
    """One ramp.

    Attributes
    ----------
    wheel : str
        ``"left"`` or ``"right"``.
    direction : int
        +1 (positive duty) or -1.
    duty : float
        The first duty of the ramp at which the encoder had moved ``move_counts``.
    """

    wheel: str
    direction: int
    duty: float


@dataclass
class Calibration:
    """What a calibration measured (the steps that ran)."""

    imu: ImuResult | None = None
    direction: list[DirectionResult] = field(default_factory=list)
    deadband: list[DeadbandResult] = field(default_factory=list)

    @property
    def deadband_duty(self) -> float | None:
        """The deadband: the mean over the ramps (each wheel, both directions)."""
        if not self.deadband:
            return None
        return float(np.mean([r.duty for r in self.deadband]))

    def values(self) -> dict[tuple[str, str], int | float]:
        """The robot-file keys measured, ``(table, key) -> value``, rounded to what the
        measurement resolves."""
        out: dict[tuple[str, str], int | float] = {}
        if self.imu is not None:
            out[("imu", "gyro_bias_rad_s")] = round(self.imu.gyro_bias_rad_s, 6)
            out[("imu", "accel_pitch_offset_rad")] = round(self.imu.accel_pitch_rad, 5)
        for r in self.direction:
            out[("motor", f"sign_{r.wheel}")] = r.motor_sign
            out[("encoder", f"sign_{r.wheel}")] = r.encoder_sign
        db = self.deadband_duty
        if db is not None:
            out[("driver", "deadband_duty")] = round(db, 4)
        return out


class Observer(Protocol):
    """Says which way a wheel really turned during the direction step."""

    def before(self, wheel: int) -> None:
        """Called before wheel ``wheel`` (0 left, 1 right) is spun."""

    def after(self, wheel: int, duty: float) -> str:
        """After the spin at ``duty``, the wheel at rest: one of :data:`TURNS`."""


class TruthObserver:
    """The in-process virtual robot's ground truth as the observer (a simulated operator who
    watches the wheels).

    Parameters
    ----------
    robot : twmr._core.VirtualRobot
        The robot behind the link.
    min_rad : float
        Smallest turn that counts as a turn [rad].
    """

    def __init__(self, robot: Any, min_rad: float = 1e-3) -> None:
        self.robot = robot
        self.min_rad = min_rad
        self._start = (0.0, 0.0)

    def before(self, wheel: int) -> None:
        self._start = tuple(self.robot.wheel_angles)  # type: ignore[assignment]

    def after(self, wheel: int, duty: float) -> str:
        d = self.robot.wheel_angles[wheel] - self._start[wheel]
        if abs(d) < self.min_rad:
            return "still"
        return "forward" if d > 0 else "backward"


class FixedObserver:
    """What the operator said beforehand (``--wheels-turned LEFT,RIGHT``)."""

    def __init__(self, turned: Sequence[str]) -> None:
        if len(turned) != 2 or any(t not in TURNS for t in turned):
            raise ValueError(
                f"--wheels-turned {','.join(turned)!r}: give two of {'|'.join(TURNS)}, "
                "left then right, e.g. forward,backward"
            )
        self.turned = list(turned)

    def before(self, wheel: int) -> None:
        pass

    def after(self, wheel: int, duty: float) -> str:
        return self.turned[wheel]


class PromptObserver:
    """Asks the operator on the terminal after each spin."""

    def __init__(self, ask: Callable[[str], str] = input) -> None:
        self.ask = ask

    def before(self, wheel: int) -> None:
        self.ask(f"Watch the {WHEELS[wheel]} wheel: press Enter to turn it for a moment ")

    def after(self, wheel: int, duty: float) -> str:
        while True:
            a = self.ask(
                f"Which way did the {WHEELS[wheel]} wheel turn at duty {duty:+.2f}: "
                "forward (the top of the tyre towards the front), backward, or still? [f/b/s] "
            )
            for t in TURNS:
                if a.strip().lower() in (t, t[0]):
                    return t


def _wrap32(d: int) -> int:
    return ((d + (1 << 31)) % (1 << 32)) - (1 << 31)


def _enc(msg: Message) -> tuple[int, int]:
    e = msg["encoders"]
    return int(e[0]), int(e[1])


class CalibrationHost(runtime.Host):
    """The host side of a calibration: answers every sensor message with one command, as
    :class:`twmr.runtime.Host` does, and runs the steps.

    Parameters
    ----------
    scenario : Scenario
        The robot's configuration (the estimator's gyro sign; the handshake).
    link : twmr.link.messages.MessageLink
        Where the MCU is.
    settings : Settings
        Limits and timings.
    nonce : int, optional
        Handshake nonce.
    log : callable
        Receives progress lines.
    """

    def __init__(
        self,
        scenario: Scenario,
        link: MessageLink,
        settings: Settings | None = None,
        nonce: int | None = None,
        log: Callable[[str], None] = lambda line: None,
    ) -> None:
        super().__init__(scenario, link, nonce=nonce)
        self.settings = settings or Settings()
        self.log = log
        self.tick_rate_hz = round(1.0 / scenario.period_s)
        self.last: Message | None = None
        self.fault_messages: list[Message] = []
        self.stop_problem: Exception | None = None
        self.result = Calibration()
        self._allow_faults = False

    # ---------------------------------------------------------------- the link

    def connect(self) -> Message:
        """Handshake; the MCU's tick rate times the steps from then on. Then the start check
        of the MCU's self-description (:meth:`check_description`).

        Raises
        ------
        CalibrationRefused
            When the robot file disagrees with the MCU's description of itself.
        """
        ack = self.handshake()
        if int(ack.get("tick_rate_hz", 0)) > 0:
            self.tick_rate_hz = int(ack["tick_rate_hz"])
        self.check_description()
        return ack

    def check_description(self) -> Message | None:
        """The start check ``twmr run`` makes (PROTOCOL.md section 5, item 4), before anything
        is calibrated: an MCU announcing ``DESCRIBE`` is sent a ``describe_get`` and its
        ``describe`` compared with the robot file by the same comparison as ``twmr run``'s
        (:func:`twmr._core.describe_refusal`), the MCU answered with disarmed commands while
        waiting (at most :data:`twmr._core.DESCRIBE_TIMEOUT_S` [s]). An MCU that leaves the bit
        clear is logged a warning (:data:`twmr._core.DESCRIBE_UNCHECKED`) and not checked.

        Returns
        -------
        dict or None
            The MCU's ``describe`` message, or None without the capability.

        Raises
        ------
        CalibrationRefused
            With the same sentences as ``twmr run`` (each field with both values and the fix)
            when they disagree, when the MCU announces the bit but does not answer, or when
            its answer carries a value the protocol forbids.
        """
        assert self.hello_ack is not None
        if not int(self.hello_ack["capabilities"]) & protocol.CAPS["DESCRIBE"]:
            self.log(f"warning: {_core.DESCRIBE_UNCHECKED}")
            return None
        seen = len(self.record.messages)
        self.link.send({"type": "describe_get"})
        asked = time.monotonic()
        deadline = asked + float(_core.DESCRIBE_TIMEOUT_S)
        self._allow_faults = True  # faults from before are prepare()'s to refuse or clear
        try:
            while True:
                got = [m for m in self.record.messages[seen:] if m["type"] == "describe"]
                if got:
                    break
                if self.link.describe_forbidden():
                    raise CalibrationRefused(_core.DESCRIBE_FORBIDDEN)
                now = time.monotonic()
                if now >= deadline:
                    raise CalibrationRefused(_core.DESCRIBE_UNANSWERED)
                if now - asked > float(_core.DESCRIBE_RESEND_S):  # a lost frame: ask again
                    self.link.send({"type": "describe_get"})
                    asked = now
                self.tick()
        finally:
            self._allow_faults = False
        why = _core.describe_refusal(self.scenario.to_json(), got[0])
        if why is not None:
            raise CalibrationRefused(why)
        self.log("the robot file matches the MCU's description of itself")
        return got[0]

    def ticks(self, seconds: float) -> int:
        """Whole MCU ticks in ``seconds`` [s] (at least 1)."""
        return max(1, int(round(seconds * self.tick_rate_hz)))

    @property
    def status(self) -> int:
        """Status bits of the newest sensor message."""
        return int(self.last["status"]) if self.last is not None else 0

    def tick(self, duty: tuple[float, float] = (0.0, 0.0), flags: int = 0) -> list[Message]:
        """Send one command, then wait for the next sensor messages (every one that arrived).

        Raises
        ------
        RobotFault
            When a sensor message shows a latched fault or a failsafe.
        LinkError
            When no sensor message arrives within ``settings.timeout_s``.
        """
        self._command(duty, flags)
        timeout = self.settings.timeout_s
        deadline = time.monotonic() + timeout
        while True:
            out = []
            for m in self._receive(max(0.0, deadline - time.monotonic())):
                if m["type"] == "sensor":
                    out.append(m)
                else:
                    self._on_other(m)
                    if m["type"] == "fault":
                        self.fault_messages.append(m)
            if out:
                self.last = out[-1]
                if not self._allow_faults:
                    self._check_faults()
                return out
            if time.monotonic() >= deadline:
                raise LinkError(f"no sensor message from the MCU for {timeout} s")

    def _fault_text(self) -> str:
        assert self.last is not None
        said = "; ".join(dict.fromkeys(str(m.get("description", "")) for m in self.fault_messages))
        return f"faults 0x{int(self.last['faults']):04x}, status 0x{self.status:04x}" + (
            f": {said}" if said else ""
        )

    def _check_faults(self) -> None:
        if self.status & (FAULT_LATCHED | FAILSAFE_ACTIVE):
            raise RobotFault(f"the MCU stopped: {self._fault_text()}")

    def prepare(self) -> None:
        """After the handshake: refuse, or clear (``settings.clear_faults``), faults the MCU
        latched before."""
        self._allow_faults = True
        try:
            self.tick()
            if self.status & (FAULT_LATCHED | FAILSAFE_ACTIVE):
                if not self.settings.clear_faults:
                    raise RobotFault(
                        f"the MCU has faults latched from before ({self._fault_text()}): check "
                        "the robot, then run again with --clear-faults"
                    )
                for _ in range(self.ticks(0.5)):
                    self.tick(flags=runtime.FLAG_CLEAR_FAULTS)
                    if not self.status & (FAULT_LATCHED | FAILSAFE_ACTIVE):
                        break
                else:
                    raise RobotFault(f"the MCU kept its faults: {self._fault_text()}")
                self.fault_messages.clear()
        finally:
            self._allow_faults = False
        self.wait_window_closed()

    def wait_window_closed(self, seconds: float = 60.0) -> None:
        """Wait while a calibration window is open (the MCU's boot window, say): the MCU
        refuses to arm until it closes."""
        waited = 0
        while self.status & CALIBRATING:
            self.tick()
            waited += 1
            if waited > self.ticks(seconds):
                raise RobotFault(f"the MCU's calibration window did not close within {seconds} s")

    def disarm(self, seconds: float = 0.5) -> None:
        """Send commands with no flags until the status shows the robot disarmed.

        Raises
        ------
        RobotFault
            When the MCU still reports ARMED after ``seconds`` [s] of them.
        """
        self._allow_faults = True
        try:
            for _ in range(self.ticks(seconds)):
                self.tick()
                if not self.status & ARMED:
                    return
        finally:
            self._allow_faults = False
        raise RobotFault(f"the MCU did not confirm the disarm: status 0x{self.status:04x}")

    def _drive(self, duty: tuple[float, float], flags: int) -> list[Message]:
        """One armed tick; refuses when the MCU does not arm within half a second."""
        s = self.tick(duty, runtime.FLAG_ARM | flags)
        waited = 0
        while not self.status & ARMED:
            waited += 1
            if waited > self.ticks(0.5):
                raise RobotFault(
                    f"the MCU did not arm (status 0x{self.status:04x}, faults "
                    f"0x{int(self.last['faults'] if self.last else 0):04x})"
                )
            s = self.tick(duty, runtime.FLAG_ARM | flags)
        return s

    def stop_wheels(self) -> tuple[int, int]:
        """Brake until both encoders have stood still for ``settings.settle_s``, then disarm;
        returns the encoders at rest.

        Raises
        ------
        CalibrationRefused
            When the wheels are still turning after ``settings.settle_max_s``.
        """
        st = self.settings
        need = self.ticks(st.settle_s)
        s = self._drive((0.0, 0.0), FLAG_BRAKE)
        ref, since = _enc(s[-1]), int(s[-1]["tick"])
        start = since
        while True:
            s = self._drive((0.0, 0.0), FLAG_BRAKE)
            now = int(s[-1]["tick"])
            enc = _enc(s[-1])
            if enc != ref:
                ref, since = enc, now
            elif now - since >= need:
                break
            if now - start > self.ticks(st.settle_max_s):
                raise CalibrationRefused(
                    f"the wheels did not come to rest within {st.settle_max_s} s of braking"
                )
        self.disarm()
        return ref

    # ---------------------------------------------------------------- the steps

    def imu_step(self) -> ImuResult:
        """Gyro bias and accelerometer pitch over one MCU calibration window (robot still and
        level).

        Raises
        ------
        CalibrationRefused
            When the robot moved, is not level, or the window was too short.
        """
        st = self.settings
        self.log("imu: the robot must be still and level; measuring")
        self.wait_window_closed()
        rows: list[Message] = []
        s: list[Message] = []
        waited = 0
        while not self.status & CALIBRATING:
            s = self.tick(flags=FLAG_CALIBRATE)
            waited += 1
            if waited > self.ticks(1.0):
                raise RobotFault(
                    f"the MCU did not open a calibration window (status 0x{self.status:04x}): "
                    "does its firmware know the CALIBRATE flag?"
                )
        rows.extend(m for m in s if int(m["status"]) & CALIBRATING)
        while self.status & CALIBRATING:
            s = self.tick()
            rows.extend(m for m in s if int(m["status"]) & CALIBRATING)
            if len(rows) > self.ticks(120.0):
                raise RobotFault("the MCU's calibration window did not close within 120 s")
        n = len(rows)
        if n < st.min_samples:
            raise CalibrationRefused(
                f"the MCU's calibration window gave {n} samples (at least {st.min_samples} "
                "needed): raise imu.calibration_s on the MCU"
            )
        sign = float(self.scenario.config["estimator"]["gyro_sign"])
        gyro = sign * np.array([float(m["gyro"][1]) for m in rows])
        accel = np.array([[float(v) for v in m["accel"]] for m in rows])
        enc = np.array([_enc(m) for m in rows], dtype=np.int64)
        rel = np.array([[_wrap32(int(v)) for v in row] for row in enc - enc[0]])
        travel = (int(np.ptp(rel[:, 0])), int(np.ptp(rel[:, 1])))
        a = accel.mean(axis=0)
        norm = float(np.linalg.norm(a))
        pitch = math.atan2(-a[0], a[2])
        # standard error of the pitch of the mean vector, to first order
        spread = accel.std(axis=0, ddof=1)
        sigma = math.hypot(spread[0] * math.cos(pitch), spread[2] * math.sin(pitch))
        res = ImuResult(
            samples=n,
            gyro_bias_rad_s=float(gyro.mean()),
            gyro_std_rad_s=float(gyro.std(ddof=1)),
            accel_pitch_rad=pitch,
            accel_pitch_sigma_rad=sigma / max(norm, 1e-9) / math.sqrt(n),
            accel_norm_mps2=norm,
            encoder_travel_counts=travel,
        )
        if res.gyro_std_rad_s > st.still_rate_std_rad_s:
            raise CalibrationRefused(
                f"the robot moved during the still step: pitch-rate std "
                f"{res.gyro_std_rad_s:.4f} rad/s over {n} samples (allowed "
                f"{st.still_rate_std_rad_s:.4f} rad/s); hold it still and run again"
            )
        for w, t in zip(WHEELS, travel, strict=True):
            if t > st.still_counts:
                raise CalibrationRefused(
                    f"the robot moved during the still step: the {w} encoder travelled {t} "
                    f"counts (allowed {st.still_counts}); hold it still and run again"
                )
        if not 0.8 * GRAVITY_MPS2 < norm < 1.2 * GRAVITY_MPS2:
            raise CalibrationRefused(
                f"the accelerometer reads {norm:.2f} m/s^2 at rest, not gravity: check the IMU"
            )
        if abs(pitch) > st.level_limit_rad:
            raise CalibrationRefused(
                f"the body is not level: the accelerometer reads a pitch of {pitch:+.3f} rad "
                f"(allowed +-{st.level_limit_rad:.3f} rad); stand it upright and run again"
            )
        self.log(
            f"imu: {n} samples, gyro bias {res.gyro_bias_rad_s:+.6f} rad/s, "
            f"accelerometer pitch {pitch:+.5f} rad"
        )
        return res

    def direction_step(self, observer: Observer) -> list[DirectionResult]:
        """Spin each wheel at ``settings.spin_duty`` for ``settings.spin_s`` (wheels lifted).

        Raises
        ------
        CalibrationRefused
            When a wheel did not turn, its encoder did not count, the other encoder moved
            instead, or the observer contradicts the encoder.
        """
        st = self.settings
        out: list[DirectionResult] = []
        for i, wheel in enumerate(WHEELS):
            c0 = self.stop_wheels()
            observer.before(i)
            duty = (st.spin_duty, 0.0) if i == 0 else (0.0, st.spin_duty)
            s = self._drive(duty, 0)
            t0 = int(s[-1]["tick"])
            while int(s[-1]["tick"]) - t0 < self.ticks(st.spin_s):
                s = self._drive(duty, 0)
            c1 = self.stop_wheels()
            d = [_wrap32(c1[k] - c0[k]) for k in range(2)]
            turned = observer.after(i, st.spin_duty)
            r = DirectionResult(wheel, st.spin_duty, d[i], d[1 - i], turned)
            self.log(f"direction: {wheel} wheel turned {turned}, its encoder counted {d[i]:+d}")
            out.append(r)
        for r in out:
            other = WHEELS[1 - WHEELS.index(r.wheel)]
            moved = abs(r.counts) >= st.move_counts
            if abs(r.other_counts) >= st.move_counts and not moved:
                raise CalibrationRefused(
                    f"the {other} encoder counted {r.other_counts:+d} while only the {r.wheel} "
                    "motor ran: are the encoder channels swapped?"
                )
            if r.turned == "still" and not moved:
                raise CalibrationRefused(
                    f"the {r.wheel} wheel did not turn at duty {r.duty:.2f}: check its motor, "
                    "driver and wiring, or raise --spin-duty"
                )
            if r.turned == "still":
                raise CalibrationRefused(
                    f"the {r.wheel} encoder counted {r.counts:+d} but the wheel was seen still"
                )
            if not moved:
                raise CalibrationRefused(
                    f"the {r.wheel} wheel turned {r.turned} but its encoder counted only "
                    f"{r.counts:+d} (at least {st.move_counts} expected): check the encoder"
                )
        return out

    def deadband_step(self) -> list[DeadbandResult]:
        """Ramp the duty of each wheel, both directions, until its encoder moves (wheels
        lifted).

        Raises
        ------
        CalibrationRefused
            When a wheel did not move up to ``settings.ramp_max``.
        """
        st = self.settings
        dwell = self.ticks(st.ramp_dwell_s)
        out: list[DeadbandResult] = []
        for i, wheel in enumerate(WHEELS):
            for direction in (1, -1):
                c0 = self.stop_wheels()
                found: float | None = None
                level = 0
                while found is None:
                    level += 1
                    d = round(level * st.ramp_step, 9)
                    if d > st.ramp_max + 1e-12:
                        break
                    duty = (direction * d, 0.0) if i == 0 else (0.0, direction * d)
                    s = self._drive(duty, 0)
                    t0 = int(s[0]["tick"])
                    while True:
                        if any(abs(_wrap32(_enc(m)[i] - c0[i])) >= st.move_counts for m in s):
                            found = d
                            break
                        if int(s[-1]["tick"]) - t0 >= dwell:
                            break
                        s = self._drive(duty, 0)
                self.stop_wheels()
                if found is None:
                    raise CalibrationRefused(
                        f"the {wheel} wheel did not move {'forward' if direction > 0 else 'back'}"
                        f"wards up to duty {st.ramp_max}: check the motor, or raise --ramp-max"
                    )
                self.log(f"deadband: {wheel} {'+' if direction > 0 else '-'}: moved at {found}")
                out.append(DeadbandResult(wheel, direction, found))
        return out

    def run_steps(self, observer: Observer | None = None) -> Calibration:
        """Connect, then run ``settings.steps``. The robot is disarmed at the end and on any
        error or interrupt (the error is raised after the disarm).

        Raises
        ------
        LinkError
            Also when everything else went well but the disarm could not be confirmed over the
            link (the MCU's watchdog then stops the motors).
        RobotFault, CalibrationRefused
            See the steps.
        """
        if "direction" in self.settings.steps and observer is None:
            raise ValueError("the direction step needs an observer")
        cal = Calibration()
        self.result = cal
        try:
            self.connect()
            self.prepare()
            if "imu" in self.settings.steps:
                cal.imu = self.imu_step()
            if "direction" in self.settings.steps:
                assert observer is not None
                cal.direction = self.direction_step(observer)
            if "deadband" in self.settings.steps:
                cal.deadband = self.deadband_step()
        except BaseException:
            self.stop_problem = self.safe_stop()
            raise
        self.stop_problem = self.safe_stop()
        if self.stop_problem is not None:
            raise self.stop_problem
        return cal

    def safe_stop(self) -> Exception | None:
        """Disarm if the link allows it; returns what went wrong (a :class:`LinkError` or
        :class:`RobotFault`), or None."""
        if self.hello_ack is None:
            return None
        try:
            self.disarm()
        except LinkError as e:
            return LinkError(
                f"could not confirm the disarm ({e}); the MCU's watchdog stops the motors"
            )
        except RobotFault as e:
            return e
        return None


def format_table(cal: Calibration, robot: dict[str, Any]) -> str:
    """The results as a table: key, measured value (with its spread), robot file value."""
    rows: list[tuple[str, str, str]] = []

    def had(section: str, key: str) -> str:
        v = robot.get(section, {}).get(key)
        return "" if v is None else f"{v}"

    if cal.imu is not None:
        m = cal.imu
        rows.append(
            (
                "imu.gyro_bias_rad_s",
                f"{m.gyro_bias_rad_s:+.6f} +- {m.gyro_bias_sigma_rad_s:.6f} "
                f"(std {m.gyro_std_rad_s:.5f}, {m.samples} samples)",
                had("imu", "gyro_bias_rad_s"),
            )
        )
        rows.append(
            (
                "imu.accel_pitch_offset_rad",
                f"{m.accel_pitch_rad:+.5f} +- {m.accel_pitch_sigma_rad:.5f}",
                had("imu", "accel_pitch_offset_rad"),
            )
        )
    for r in cal.direction:
        rows.append(
            (
                f"motor.sign_{r.wheel}",
                f"{r.motor_sign:+d} (the wheel turned {r.turned} at duty {r.duty:+.2f})",
                had("motor", f"sign_{r.wheel}"),
            )
        )
        rows.append(
            (
                f"encoder.sign_{r.wheel}",
                f"{r.encoder_sign:+d} (its encoder counted {r.counts:+d})",
                had("encoder", f"sign_{r.wheel}"),
            )
        )
    if cal.deadband:
        each = ", ".join(
            f"{r.wheel} {'+' if r.direction > 0 else '-'} {r.duty:.4f}" for r in cal.deadband
        )
        db = cal.deadband_duty
        rows.append(
            (
                "driver.deadband_duty",
                f"{db:.4f} (mean of {each}; max {max(r.duty for r in cal.deadband):.4f})",
                had("driver", "deadband_duty"),
            )
        )
    w0 = max(len(r[0]) for r in rows + [("quantity", "", "")])
    w1 = max(len(r[1]) for r in rows + [("", "measured", "")])
    lines = [f"{'quantity':<{w0}}  {'measured':<{w1}}  robot file"]
    lines += [f"{a:<{w0}}  {b:<{w1}}  {c}" for a, b, c in rows]
    return "\n".join(lines)

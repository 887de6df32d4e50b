"""Every fault code of the firmware raised on the virtual robot by its physical or injected
cause (``VirtualRobot.inject``), and reported as PROTOCOL.md says: over serial by a Fault frame
and the Sensor's ``faults`` bits, over classic CAN by a Fault frame (base + 0x8) and the status
frame's ``faults`` (base + 0x1), over CAN FD by the Fault frame and the 48-byte sensor.

The robot is armed through the real protocol (Hello, the calibration window with disarmed
Commands, then ARM), frame by frame as a host would. The thresholds are the documented ones
(``FirmwareConfig`` in firmware-bridge/src/config.rs, PROTOCOL.md section 9), not read back from
the firmware. The CAN frames are decoded here from the byte layouts of PROTOCOL.md section 6,
not with twmr's CAN decoder.

Causes: LowBattery (a low pack, a sag), LoopOverrun (a late tick), EncoderError (a glitch, an
unplugged encoder), ImuReadError (a dead IMU), WheelSpeedLimit (a 6S pack on the stand),
DutySaturation (duty held at duty_max), TiltLimit (a lean past the limit), WatchdogExpired (a
silent host), HandshakeMismatch (a Hello of another schema), NonFiniteCommand (duty -32768),
HoldExpired (a balance hold no host takes over).
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pytest
from twmr import _core, protocol, scenario
from vr_helpers import command_message

# The documented limits (FirmwareConfig defaults, PROTOCOL.md section 9).
LOW_BATTERY_V = 9.0  # low_battery_v
LOW_BATTERY_TICKS = 100  # low_battery_ticks
OVERRUN_FACTOR = 1.5  # overrun_factor [periods]
MAX_ENCODER_STEP_COUNTS = 1000  # max_encoder_step_counts
ENCODER_STALL_TICKS = 500  # encoder_stall_ticks
ENCODER_STALL_DUTY = 0.5  # encoder_stall_duty
WHEEL_SPEED_LIMIT_RAD_S = 50.0  # wheel_speed_limit_rad_s
IMU_ERROR_LIMIT = 5  # imu_error_limit
WATCHDOG_TICKS = 50  # given to the robot: the failsafe acts on the 50th tick without a Command
# the scenario's [safety] limits, which the virtual robot's firmware takes
# (ismc_vrobot::firmware_config)
TILT_LIMIT_RAD = 0.8  # s1's safety.tilt_limit_rad
SATURATION_LIMIT_TICKS = 200  # set below with safety.saturation_limit_ticks

CODE = {name: code for code, (name, _) in protocol.FAULTS.items()}
LINKS = ("serial", "can", "can_fd")
BASE = protocol.DEFAULT_CAN_BASE
ARM = protocol.FLAG_ARM
# a short start-up calibration keeps the runs short
SHORT_CALIBRATION = "robot.imu.calibration_s=0.05"


@dataclass
class TickOut:
    """What the robot sent on one tick, decoded from the wire."""

    faults_sent: list[tuple[int, int]] = field(default_factory=list)  # (code, tick)
    sensor_faults: int | None = None  # None: no frame carried the faults bits this tick
    status: int | None = None  # low 8 bits over classic CAN
    battery_mv: int | None = None
    timestamp_us: int | None = None
    enc_left: int | None = None
    cmd_age: int | None = None
    refused_cmds: int | None = None
    sensor_tick: int | None = None  # the MCU's own tick (classic CAN: every 10 ticks)


class Rig:
    """A virtual robot (S1 on DC motors and modelled sensors) behind one link, ticked frame
    by frame; ``out[k]`` is what tick ``k`` sent."""

    def __init__(
        self,
        link: str,
        overrides: tuple[str, ...] = (),
        on_stand: bool = True,
        failsafe: str = "balance",
    ) -> None:
        self.sc = scenario.robot_scenario(scenario.load("s1", [SHORT_CALIBRATION, *overrides]))
        self.link = link
        self.vr = _core.VirtualRobot(
            self.sc.to_json(),
            can_fd=link == "can_fd",
            on_stand=on_stand,
            failsafe=failsafe,
            watchdog_ticks=WATCHDOG_TICKS,
        )
        self.dec = _core.FrameDecoder()
        self.out: list[TickOut] = []
        self.seq = 0

    # ------------------------------------------------------------ the wire
    def _send(self, msg: dict[str, Any] | None) -> TickOut:
        """One tick with ``msg`` from the host (None: the host is silent)."""
        t = TickOut()
        if self.link == "serial":
            rx = b"" if msg is None else _core.encode_frame(msg, self.seq & 0xFF)
            raw = self.vr.tick(rx)
            for _, m in self.dec.feed(raw):
                if m["type"] == "fault":
                    t.faults_sent.append((m["code"], m["tick"]))
                elif m["type"] == "sensor":
                    t.sensor_faults, t.status = m["faults"], m["status"]
                    t.cmd_age, t.refused_cmds = m["cmd_age"], m["refused_cmds"]
                    t.battery_mv, t.timestamp_us = m["battery_mv"], m["timestamp_us"]
                    t.sensor_tick = m["tick"]
                    t.enc_left = m["encoders"][0]
        else:
            frames = [] if msg is None else _core.can_encode_message(msg, BASE, False)
            for arb, data, fd in self.vr.tick_can(frames):
                data = bytes(data)
                if arb == BASE + 0x8:
                    assert len(data) == 6 and not fd
                    t.faults_sent.append(struct.unpack("<HI", data))
                elif arb == BASE + 0x1 and fd:
                    assert self.link == "can_fd" and len(data) == 48
                    t.sensor_tick, t.timestamp_us, t.enc_left = struct.unpack_from("<IIi", data)
                    t.battery_mv, t.status, t.sensor_faults = struct.unpack_from("<HHH", data, 40)
                    t.cmd_age, t.refused_cmds = data[46], data[47]
                elif arb == BASE + 0x1:
                    assert len(data) == 8
                    t.sensor_tick, t.battery_mv, t.sensor_faults = struct.unpack("<IHH", data)
                elif arb == BASE + 0x2:
                    t.status = data[7]
                elif arb == BASE + 0x3:
                    t.cmd_age = data[7]  # the gyro frame's last byte (PROTOCOL.md 6.1)
                elif arb == BASE + 0x4:
                    t.refused_cmds = data[7]  # the accel frame's last byte
        self.seq += 1
        self.out.append(t)
        return t

    def command(self, duty: tuple[float, float], flags: int) -> TickOut:
        """One tick with a Command answering the newest Sensor (the previous tick's)."""
        return self._send(command_message(self.tick - 1, duty, flags))

    @property
    def tick(self) -> int:
        """The index of the next tick."""
        return int(self.vr.ticks)

    def hello(self, schema_hash: int = protocol.SCHEMA_HASH) -> TickOut:
        hello = {"type": "hello", "protocol_version": protocol.PROTOCOL_VERSION}
        return self._send(hello | {"schema_hash": schema_hash, "nonce": 0x2345})

    def arm(self, duty: tuple[float, float] = (0.0, 0.0)) -> int:
        """Hello, disarmed Commands through the calibration window, then ARM; the tick at which
        the robot armed."""
        t = self.hello()
        for _ in range(1000):
            st = t.status if t.status is not None else protocol.CALIBRATING
            flags = 0 if st & protocol.CALIBRATING or not st & protocol.HANDSHAKE_DONE else ARM
            t = self.command(duty if flags else (0.0, 0.0), flags)
            assert t.status is not None
            # armed, or armed and at once disarmed by a fault
            if t.status & protocol.ARMED or (flags and t.faults_sent):
                return len(self.out) - 1
        raise AssertionError("the robot never armed")

    def run(self, n: int, duty: tuple[float, float] = (0.0, 0.0), flags: int = ARM) -> None:
        for _ in range(n):
            self.command(duty, flags)

    def run_through(self, tick: int, duty: tuple[float, float] = (0.0, 0.0)) -> None:
        """Armed Commands at ``duty`` up to and including tick ``tick``."""
        self.run(tick + 1 - self.tick, duty)

    # ------------------------------------------------------------ what was reported
    def faults_sent(self) -> list[tuple[int, int, int]]:
        """``(code, tick in the frame, tick it was sent on)`` of every Fault frame."""
        return [(c, t, k) for k, o in enumerate(self.out) for c, t in o.faults_sent]

    def true_duty(self) -> np.ndarray:
        return np.asarray(self.vr.truth()["duty"])


def assert_reported(rig: Rig, name: str, at_tick: int, armed_before: bool = True) -> None:
    """Fault ``name`` raised on tick ``at_tick``, once, and nothing else; the faults bit in
    the sensor from that tick on; the robot disarmed and its motors off; ARM refused after.
    ``armed_before``: the robot was armed on the tick before (else it was arming)."""
    after = 20
    code, bit = CODE[name], protocol.FAULT_BITS[CODE[name]]
    rig.run(after)  # keep asking to be armed
    assert rig.faults_sent() == [(code, at_tick, at_tick)], name
    before, at = rig.out[at_tick - 1], rig.out[at_tick]
    assert before.status is not None and bool(before.status & protocol.ARMED) == armed_before
    assert before.sensor_faults in (0, None)
    # over classic CAN the status frame goes out on the tick the faults change
    assert at.sensor_faults == bit
    assert at.status is not None and not at.status & protocol.ARMED
    assert at.status & protocol.FAULT_LATCHED
    for o in rig.out[at_tick:]:
        assert o.status is not None and not o.status & protocol.ARMED
        assert o.sensor_faults in (bit, None)
    # every status frame after it says so (classic CAN: every 10 ticks)
    assert sum(o.sensor_faults == bit for o in rig.out[at_tick:]) >= after // 10
    # the motors coast from the fault on
    assert np.all(rig.true_duty()[at_tick:] == 0.0)
    assert rig.vr.faults == bit


def assert_no_fault(rig: Rig) -> None:
    assert rig.faults_sent() == []
    last = rig.out[-1]
    assert last.status is not None and last.status & protocol.ARMED
    assert rig.vr.faults == 0


# ---------------------------------------------------------------- LowBattery


@pytest.mark.parametrize("link", LINKS)
def test_low_battery_pack_latches_after_the_debounce(link: str) -> None:
    """A pack at 8.9 V (the scenario's battery): low from boot, so LowBattery latches on the
    100th low sample (tick 99) once armed."""
    rig = Rig(link, ("robot.battery.voltage_v=8.9",))
    armed = rig.arm()
    assert armed < LOW_BATTERY_TICKS - 1
    rig.run_through(LOW_BATTERY_TICKS - 1)
    assert_reported(rig, "LowBattery", LOW_BATTERY_TICKS - 1)
    mv = [o.battery_mv for o in rig.out if o.battery_mv]
    assert abs(np.mean(mv) - 8900) < 20


@pytest.mark.parametrize("link", LINKS)
def test_battery_sag_latches_low_battery_100_ticks_later(link: str) -> None:
    rig = Rig(link)
    armed = rig.arm()
    sag = armed + 20
    rig.vr.inject("battery_voltage", sag, volts=8.9)
    rig.run_through(sag + LOW_BATTERY_TICKS - 1)
    assert_reported(rig, "LowBattery", sag + LOW_BATTERY_TICKS - 1)
    # the monitor reads the robot file's 11.1 V pack, then the sag
    mv = [o.battery_mv for o in rig.out]
    assert abs(np.mean([v for v in mv[armed:sag] if v]) - 11100) < 20
    assert abs(np.mean([v for v in mv[sag:] if v]) - 8900) < 20


@pytest.mark.parametrize("link", LINKS)
def test_battery_just_above_the_threshold_does_not_latch(link: str) -> None:
    """9.05 V with 0.02 V of monitor noise: a few samples dip under 9.0 V, never 100 in a row."""
    rig = Rig(link, ("robot.battery.voltage_v=9.05",))
    rig.arm()
    rig.run(400)
    assert_no_fault(rig)
    # and a short sag, shorter than the debounce
    rig.vr.inject("battery_voltage", rig.tick, LOW_BATTERY_TICKS - 1, volts=8.5)
    rig.run(300)
    assert_no_fault(rig)


# ---------------------------------------------------------------- LoopOverrun


@pytest.mark.parametrize("link", LINKS)
def test_a_late_tick_latches_loop_overrun(link: str) -> None:
    rig = Rig(link)
    period_us = rig.sc.period_s * 1e6
    armed = rig.arm()
    late = armed + 10
    delay_s = 0.51 * (OVERRUN_FACTOR - 1.0) * 2 * rig.sc.period_s  # 1.51 periods in all
    rig.vr.inject("tick_late", late, delay_s=delay_s)
    rig.run_through(late)
    assert_reported(rig, "LoopOverrun", late)
    if link != "can":  # classic CAN carries the timestamp's low 16 bits only
        ts = [o.timestamp_us for o in rig.out]
        assert ts[late] - ts[late - 1] == round(period_us + delay_s * 1e6)
        assert ts[late + 1] - ts[late] == round(period_us)


@pytest.mark.parametrize("link", LINKS)
def test_a_tick_late_by_exactly_the_limit_does_not_latch(link: str) -> None:
    """Late by half a period: the tick came 1.5 periods after the previous, not more."""
    rig = Rig(link)
    rig.arm()
    rig.vr.inject("tick_late", rig.tick + 5, delay_s=(OVERRUN_FACTOR - 1.0) * rig.sc.period_s)
    rig.run(50)
    assert_no_fault(rig)


# ---------------------------------------------------------------- EncoderError


@pytest.mark.parametrize("link", LINKS)
@pytest.mark.parametrize("counts", [MAX_ENCODER_STEP_COUNTS + 1, -(MAX_ENCODER_STEP_COUNTS + 1)])
def test_an_encoder_jump_latches_encoder_error(link: str, counts: int) -> None:
    """On the stand at rest the wheel does not move: the step is the glitch alone."""
    rig = Rig(link)
    armed = rig.arm()
    at = armed + 10
    rig.vr.inject("encoder_jump", at, wheel="right", counts=counts)
    rig.run_through(at)
    assert_reported(rig, "EncoderError", at)


@pytest.mark.parametrize("link", LINKS)
def test_an_encoder_jump_at_the_limit_is_no_encoder_error(link: str) -> None:
    """A step of exactly 1000 counts is not an EncoderError; it is still 3.3 rad in 1 ms, so
    the wheel-speed estimate (50 rad/s is 16 counts a tick) latches WheelSpeedLimit. A small
    glitch of 10 counts trips neither."""
    rig = Rig(link)
    armed = rig.arm()
    rig.vr.inject("encoder_jump", armed + 5, wheel="left", counts=10)
    rig.run(30)
    assert_no_fault(rig)
    at = rig.tick + 5
    rig.vr.inject("encoder_jump", at, wheel="left", counts=MAX_ENCODER_STEP_COUNTS)
    rig.run_through(at)
    assert_reported(rig, "WheelSpeedLimit", at)
    if link != "can":
        enc = [o.enc_left for o in rig.out]
        assert enc[armed + 5] - enc[armed + 4] == 10
        assert enc[at] - enc[at - 1] == MAX_ENCODER_STEP_COUNTS


@pytest.mark.parametrize("link", LINKS)
def test_an_unplugged_encoder_of_a_driven_wheel_latches_after_the_stall_time(link: str) -> None:
    rig = Rig(link)
    duty = (0.6, 0.6)
    armed = rig.arm(duty)
    at = armed + 100  # the wheel is turning
    rig.vr.inject("encoder_unplugged", at, wheel="left")
    rig.run_through(at + ENCODER_STALL_TICKS - 1, duty)
    # 500 ticks without a count: ticks at .. at + 499
    assert_reported(rig, "EncoderError", at + ENCODER_STALL_TICKS - 1)
    if link != "can":
        enc = [o.enc_left for o in rig.out]
        assert enc[at - 1] - enc[at - 100] > 100  # it counted while plugged
        assert len(set(enc[at - 1 : at + ENCODER_STALL_TICKS])) == 1


@pytest.mark.parametrize("link", LINKS)
def test_an_unplugged_encoder_below_the_stall_duty_does_not_latch(link: str) -> None:
    rig = Rig(link)
    duty = (ENCODER_STALL_DUTY - 0.05, ENCODER_STALL_DUTY - 0.05)
    armed = rig.arm(duty)
    rig.vr.inject("encoder_unplugged", armed + 100, wheel="left")
    rig.run(100 + ENCODER_STALL_TICKS + 50, duty)
    assert_no_fault(rig)


# ---------------------------------------------------------------- ImuReadError


@pytest.mark.parametrize("link", LINKS)
def test_a_dead_imu_latches_imu_read_error_on_the_fifth_failed_read(link: str) -> None:
    rig = Rig(link)
    armed = rig.arm()
    at = armed + 10
    rig.vr.inject("imu_failure", at)
    rig.run_through(at + IMU_ERROR_LIMIT - 1)
    assert_reported(rig, "ImuReadError", at + IMU_ERROR_LIMIT - 1)


@pytest.mark.parametrize("link", LINKS)
def test_four_failed_imu_reads_do_not_latch(link: str) -> None:
    rig = Rig(link)
    armed = rig.arm()
    rig.vr.inject("imu_failure", armed + 10, IMU_ERROR_LIMIT - 1)
    rig.vr.inject("imu_failure", armed + 20, IMU_ERROR_LIMIT - 1)
    rig.run(40)
    assert_no_fault(rig)


# ---------------------------------------------------------------- WheelSpeedLimit


def stand_speed_rad_s(sc: scenario.Scenario, duty: float) -> float:
    """The steady speed of a wheel on the stand at ``duty`` (closed form): the motor's torque
    at stall ``k (d - d0) V`` against the back-EMF damping ``k K_e N`` and the joint friction
    (viscous ``b``, Coulomb ``c``, half the plant's each), ``k = N eta K_t / R``."""
    act, fr = sc.config["actuator"], sc.config["plant"]["friction"]
    m = act["motor"]
    k = m["gear_ratio"] * m["gear_efficiency"] * m["torque_constant_nm_per_a"] / m["resistance_ohm"]
    drive = k * (duty - act["deadband_duty"]) * act["battery_v"]
    damping = k * m["back_emf_v_s_per_rad"] * m["gear_ratio"]
    b, c = 0.5 * fr["joint_viscous_nms_per_rad"], 0.5 * fr["joint_coulomb_nm"]
    return (drive - c) / (damping + b)


def duty_for_speed(sc: scenario.Scenario, speed_rad_s: float) -> float:
    lo, hi = 0.0, 1.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if stand_speed_rad_s(sc, mid) < speed_rad_s else (lo, mid)
    return lo


SIX_CELLS = "robot.battery.voltage_v=22.2"  # a 6S pack on the 12 V motors


def _true_speeds(rig: Rig, n: int, duty: tuple[float, float]) -> list[float]:
    speeds, prev = [], rig.vr.wheel_angles[0]
    for _ in range(n):
        rig.command(duty, ARM)
        now = rig.vr.wheel_angles[0]
        speeds.append((now - prev) / rig.sc.period_s)
        prev = now
    return speeds


@pytest.mark.parametrize("link", LINKS)
def test_a_wheel_spun_past_the_limit_on_the_stand_latches_wheel_speed_limit(link: str) -> None:
    """On a 6S pack the free wheel runs up to 55 rad/s; the fault comes as it passes 50."""
    rig = Rig(link, (SIX_CELLS,))
    d = duty_for_speed(rig.sc, 1.1 * WHEEL_SPEED_LIMIT_RAD_S)
    assert d < rig.sc.config["drive"]["duty_max"]
    duty = (d, d)
    armed = rig.arm(duty)
    speeds = _true_speeds(rig, 1000, duty)
    faulted = [k for k, o in enumerate(rig.out) if o.faults_sent]
    assert faulted, "no fault"
    at = faulted[0]
    # the true speed over the tick before the fault (the last driven one) is near the limit
    # (the estimate filters the 3.3 mrad encoder steps; within 3 rad/s)
    v = speeds[at - 1 - armed]
    assert WHEEL_SPEED_LIMIT_RAD_S - 3.0 < v < WHEEL_SPEED_LIMIT_RAD_S + 3.0
    assert_reported(rig, "WheelSpeedLimit", at)


@pytest.mark.parametrize("link", LINKS)
def test_a_wheel_settled_under_the_limit_does_not_latch(link: str) -> None:
    rig = Rig(link, (SIX_CELLS,))
    d = duty_for_speed(rig.sc, 0.95 * WHEEL_SPEED_LIMIT_RAD_S)
    rig.arm((d, d))
    speeds = _true_speeds(rig, 1000, (d, d))
    assert_no_fault(rig)
    # the wheel did settle at the closed-form speed, just under the limit
    assert np.mean(speeds[-200:]) == pytest.approx(0.95 * WHEEL_SPEED_LIMIT_RAD_S, rel=0.01)


# ---------------------------------------------------------------- DutySaturation


@pytest.mark.parametrize("link", LINKS)
def test_duty_held_at_duty_max_latches_duty_saturation(link: str) -> None:
    rig = Rig(link, (f"safety.saturation_limit_ticks={SATURATION_LIMIT_TICKS}",))
    duty_max = rig.sc.config["drive"]["duty_max"]
    armed = rig.arm((duty_max, 0.0))
    rig.run_through(armed + SATURATION_LIMIT_TICKS - 1, (duty_max, 0.0))
    assert_reported(rig, "DutySaturation", armed + SATURATION_LIMIT_TICKS - 1)


@pytest.mark.parametrize("link", LINKS)
def test_duty_just_under_duty_max_does_not_saturate(link: str) -> None:
    rig = Rig(link, (f"safety.saturation_limit_ticks={SATURATION_LIMIT_TICKS}",))
    d = rig.sc.config["drive"]["duty_max"] - 0.01
    rig.arm((d, -d))
    rig.run(2 * SATURATION_LIMIT_TICKS, (d, -d))
    assert_no_fault(rig)


# ---------------------------------------------------------------- TiltLimit


@pytest.mark.parametrize("link", LINKS)
def test_a_robot_leaning_past_the_limit_latches_tilt_limit_at_arming(link: str) -> None:
    lean = TILT_LIMIT_RAD + 0.05
    rig = Rig(link, (f"plant.initial_state=[0, 0, {lean}, 0]",), on_stand=False)
    armed = rig.arm()
    assert_reported(rig, "TiltLimit", armed, armed_before=False)


@pytest.mark.parametrize("link", LINKS)
def test_a_robot_released_just_inside_the_limit_falls_and_latches_tilt_limit(link: str) -> None:
    """Released at 0.75 rad with the motors idle, gravity pushes it over: no fault at arming,
    TiltLimit when the body passes 0.8 rad."""
    lean = TILT_LIMIT_RAD - 0.05
    rig = Rig(link, (f"plant.initial_state=[0, 0, {lean}, 0]",), on_stand=False)
    armed = rig.arm()
    for _ in range(1000):
        t = rig.command((0.0, 0.0), ARM)
        if t.faults_sent:
            break
    at = len(rig.out) - 1
    assert at > armed + 10
    theta = np.asarray(rig.vr.truth()["states"])[:, 2]
    assert abs(theta[at] - TILT_LIMIT_RAD) < 0.03
    assert np.all(np.abs(theta[armed:at]) < TILT_LIMIT_RAD + 0.03)
    assert_reported(rig, "TiltLimit", at)


# ---------------------------------------------------------------- the injection API


def test_inject_refuses_what_it_cannot_do() -> None:
    sc = scenario.robot_scenario(scenario.load("s1"))
    vr = _core.VirtualRobot(sc.to_json())
    vr.tick(b"")
    vr.tick(b"")

    def refused(match: str, *args: Any, **kw: Any) -> None:
        with pytest.raises(_core.ConfigError, match=match) as info:
            vr.inject(*args, **kw)
        assert info.value.args[0].startswith("inject.")

    refused(
        'allowed are "battery_voltage", "tick_late", "encoder_jump", "encoder_unplugged", '
        '"imu_failure", "mcu_reset"',
        "brownout",
        5,
    )
    refused("mcu_reset happens once and takes no duration", "mcu_reset", 5, 3)
    refused("mcu_reset does not take volts", "mcu_reset", 5, volts=3.0)
    refused("battery_voltage needs volts", "battery_voltage", 5)
    refused("tick_late does not take volts", "tick_late", 5, volts=3.0, delay_s=1e-3)
    refused(
        "imu_failure does not take wheel; it takes no parameter", "imu_failure", 5, wheel="left"
    )
    refused(r'"middle": allowed are "left", "right"', "encoder_unplugged", 5, wheel="middle")
    refused("in the past: the robot has run 2 ticks; allowed: at_tick >= 2", "imu_failure", 1)
    refused("tick_late happens once and takes no duration", "tick_late", 5, 3, delay_s=1e-3)
    refused("must be at least 1 tick", "imu_failure", 5, 0)
    refused("finite number > 0 V", "battery_voltage", 5, volts=math.nan)
    refused("finite number > 0 s", "tick_late", 5, delay_s=-1e-3)
    refused("non-zero", "encoder_jump", 5, wheel="left", counts=0)


# ---------------------------------------------------------------- a reset MCU


@pytest.mark.parametrize("link", LINKS)
def test_a_reset_mcu_starts_again_as_at_power_on_and_honours_no_command(link: str) -> None:
    # PROTOCOL.md section 5 (6): after a reset the MCU sends a Sensor every tick, its tick
    # from 0 and HANDSHAKE_DONE clear, and honours no Command until a new Hello
    rig = Rig(link)
    rig.arm()
    duty = (0.3, -0.3)
    rig.run(20, duty)
    # driven (the wire's duty is a 16-bit count: PROTOCOL.md section 3)
    assert np.allclose(rig.true_duty()[-5:], duty, atol=1e-4)
    at = rig.tick + 7
    rig.vr.inject("mcu_reset", at)
    rig.run_through(at + 60, duty)  # the host keeps commanding ARM at a duty
    before = rig.out[at - 1]
    assert before.status is not None and before.status & protocol.ARMED
    assert before.status & protocol.HANDSHAKE_DONE
    for k, o in enumerate(rig.out[at:]):
        assert o.status is not None
        assert not o.status & (protocol.ARMED | protocol.HANDSHAKE_DONE), (k, o.status)
        if o.sensor_tick is not None:
            assert o.sensor_tick == k, "the tick counts again from 0"
    # the boot calibration window runs again (robot.imu.calibration_s = 0.05 s: 50 ticks)
    assert rig.out[at].status is not None and rig.out[at].status & protocol.CALIBRATING
    assert rig.out[at + 60].status is not None
    assert not rig.out[at + 60].status & protocol.CALIBRATING
    if link != "can":  # the classic layout carries the clock's low 16 bits only
        assert rig.out[at].timestamp_us == 0 and before.timestamp_us is not None
        assert before.timestamp_us > 0
    # no Command reaches the motors; nothing latches
    assert np.all(rig.true_duty()[at:] == 0.0)
    assert rig.faults_sent() == [] and rig.vr.faults == 0
    # a new Hello makes a new session
    t = rig.hello()
    assert t.status is not None and t.status & protocol.HANDSHAKE_DONE


# ------------------------------------------------ WatchdogExpired, HandshakeMismatch


@pytest.mark.parametrize("link", LINKS)
def test_a_silent_host_latches_watchdog_expired_under_the_coast_failsafe(link: str) -> None:
    rig = Rig(link, failsafe="coast")
    rig.arm()
    rig.run(10)
    last = rig.tick - 1
    for _ in range(WATCHDOG_TICKS - 1):
        assert rig._send(None).faults_sent == []
    t = rig._send(None)  # the 50th tick without a Command
    assert t.status is not None and t.status & protocol.FAILSAFE_ACTIVE
    assert_reported(rig, "WatchdogExpired", last + WATCHDOG_TICKS)


@pytest.mark.parametrize("link", LINKS)
def test_a_hello_of_another_schema_is_a_handshake_mismatch_until_a_good_hello(link: str) -> None:
    rig = Rig(link)
    bit = protocol.FAULT_BITS[CODE["HandshakeMismatch"]]
    t = rig.hello(protocol.SCHEMA_HASH ^ 1)
    assert t.faults_sent == [(CODE["HandshakeMismatch"], 0)]
    assert t.sensor_faults == bit  # classic CAN: the first sensor sent has its status frame
    assert t.status is not None and not t.status & protocol.HANDSHAKE_DONE
    rig.run(60)  # ARM before a good handshake: ignored
    assert all(o.status is not None and not o.status & protocol.ARMED for o in rig.out)
    t = rig.hello()
    assert t.sensor_faults == 0 and t.faults_sent == []
    assert t.status is not None and t.status & protocol.HANDSHAKE_DONE


def _golden() -> Any:
    """The independent golden-vector generator (framing, CRCs written from their definitions)."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).parents[1] / "crates/ismc-proto/tests/oracle/golden_vectors.py"
    spec = importlib.util.spec_from_file_location("golden_vectors", path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.parametrize("link", LINKS)
def test_a_command_with_the_forbidden_duty_is_reported_not_latched(link: str) -> None:
    """Duty -32768 (PROTOCOL.md: forbidden) in a frame with a good CRC: one
    Fault(NonFiniteCommand), the frame dropped, no bit latched, the robot still armed."""
    gv = _golden()
    rig = Rig(link)
    rig.arm()
    body = struct.pack("<HhhB", (rig.tick - 1) & 0xFFFF, -32768, 0, ARM)
    if link == "serial":
        raw = rig.vr.tick(gv.frame(bytes([0x11]) + body, rig.seq & 0xFF))
        msgs = [m for _, m in rig.dec.feed(raw)]
        faults = [m["code"] for m in msgs if m["type"] == "fault"]
        (sensor,) = [m for m in msgs if m["type"] == "sensor"]
        assert sensor["faults"] == 0 and sensor["status"] & protocol.ARMED
    else:
        frame = (BASE, body + bytes([gv.crc8_autosar(body)]), False)
        out = rig.vr.tick_can([frame])
        faults = [struct.unpack("<HI", bytes(d))[0] for a, d, _ in out if a == BASE + 0x8]
        assert rig.vr.status & protocol.ARMED
    assert faults == [CODE["NonFiniteCommand"]]
    assert rig.vr.faults == 0


@pytest.mark.parametrize("link", LINKS)
def test_a_balance_hold_no_host_takes_over_ends_in_hold_expired(link: str) -> None:
    """HoldMaxS set to 0.1 s: 100 ticks after the watchdog expired (the expiry tick counted),
    HoldExpired then WatchdogExpired, disarmed."""
    rig = Rig(link)
    hold_s = 0.1
    rig.arm()
    raw = protocol.encode_param_value("hold_max_s", hold_s)
    t = rig._send({"type": "param_set", "id": protocol.PARAMS["hold_max_s"].id, "value": raw})
    rig.run(5)
    last = rig.tick - 1
    for _ in range(WATCHDOG_TICKS):
        t = rig._send(None)
    assert t.status is not None and t.status & protocol.FALLBACK_BALANCING
    expired = last + WATCHDOG_TICKS
    hold_ticks = round(hold_s / rig.sc.period_s)
    for _ in range(hold_ticks + 20):
        rig._send(None)
    at = expired + hold_ticks - 1
    codes = [CODE["HoldExpired"], CODE["WatchdogExpired"]]
    assert rig.faults_sent() == [(c, at, at) for c in codes]
    bits = sum(protocol.FAULT_BITS[c] for c in codes)
    assert rig.out[at].sensor_faults == bits
    assert rig.out[at - 1].status is not None and rig.out[at - 1].status & protocol.ARMED
    assert all(o.status is not None and not o.status & protocol.ARMED for o in rig.out[at:])
    assert np.all(rig.true_duty()[at:] == 0.0)


# ---------------------------------------------------------------- freshness (PROTOCOL.md 9)


@pytest.mark.parametrize("link", LINKS)
def test_a_replayed_arm_and_a_late_command_are_refused_and_counted(link: str) -> None:
    """Issue 7's acceptance: a replayed ARM frame and a command older than the freshness window
    (CommandMaxAgeTicks, 5 by default) are rejected and counted, over serial and CAN: the
    sensor's ``refused_cmds`` goes up by one for each and ``cmd_age`` says none was applied."""
    window = 5
    rig = Rig(link)
    rig.arm()
    rig.run(20)
    recorded = command_message(rig.tick - 1, (0.0, 0.0), ARM)  # a fresh ARM, kept
    t = rig._send(recorded)
    assert t.cmd_age == 0 and t.status is not None and t.status & protocol.ARMED
    refused = t.refused_cmds
    assert refused is not None
    t = rig.command((0.0, 0.0), 0)  # the host disarms
    assert t.status is not None and not t.status & protocol.ARMED
    assert t.refused_cmds == refused
    # the recorded ARM replayed, at once (a duplicate) and later (older than the window)
    for wait in (0, 30):
        for _ in range(wait):
            rig.command((0.0, 0.0), 0)
        t = rig._send(recorded)
        assert t.status is not None and not t.status & protocol.ARMED, f"re-armed after {wait}"
        assert t.cmd_age == protocol.NO_COMMAND
        refused += 1
        assert t.refused_cmds == refused
    # a fresh ARM arms; after a few silent ticks (the watchdog allows 50), a command one tick
    # past the window is refused, then one exactly at its edge is applied (both name later
    # ticks than the last command applied, so only their age decides)
    t = rig.command((0.0, 0.0), ARM)
    assert t.status is not None and t.status & protocol.ARMED
    for _ in range(window + 2):
        rig._send(None)
    t = rig._send(command_message(rig.tick - 2 - window, (0.0, 0.0), ARM))
    refused += 1
    assert (t.cmd_age, t.refused_cmds) == (protocol.NO_COMMAND, refused)
    t = rig._send(command_message(rig.tick - 1 - window, (0.0, 0.0), ARM))
    assert (t.cmd_age, t.refused_cmds) == (window, refused)
    assert rig.faults_sent() == []

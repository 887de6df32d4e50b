"""Robot files as input (``twmr init-robot``, ``--robot``) and ``twmr calibrate``: against the
in-process virtual robot on its stand and over a pty, calibration recovers the faults the test
injected into the simulated robot (its sensor and motor models), within what the noise and the
ramp resolve."""

from __future__ import annotations

import math
import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from twmr import _core, calibrate, cli, robotfile, runtime, scenario
from twmr._tomllib import tomllib
from twmr.link.messages import InProcessLink
from vr_helpers import Server

DEFAULT_ROBOT = tomllib.loads(robotfile.DEFAULT_ROBOT.read_text())
G = 9.81


def robot(*overrides: str) -> scenario.Scenario:
    return scenario.robot_scenario(scenario.load("s1", list(overrides)))


def calibrate_in_process(
    sc: scenario.Scenario, steps: tuple[str, ...], **settings: Any
) -> tuple[calibrate.Calibration, Any]:
    vr = _core.VirtualRobot(sc.to_json(), on_stand=True)
    host = calibrate.CalibrationHost(
        sc, InProcessLink(vr), calibrate.Settings(steps=steps, **settings)
    )
    return host.run_steps(calibrate.TruthObserver(vr)), vr


# ---------------------------------------------------------------- robot files


def test_init_robot_template_round_trips_to_the_default_robot(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "bot.toml"
    assert cli.main(["init-robot", str(path)]) == 0
    text = path.read_text()
    assert tomllib.loads(text) == DEFAULT_ROBOT
    # every key of the schema is there, after a comment with what it is and its unit
    lines = text.splitlines()
    for section, keys in robotfile.SCHEMA.items():
        if section in robotfile.OPTIONAL_SECTIONS:
            # [mcu] is written by `twmr robot params --save`; the template says so
            assert f"[{section}]" not in lines and f"[{section}]" in text
            continue
        assert f"[{section}]" in lines
        for key, spec in keys.items():
            i = next(i for i, line in enumerate(lines) if line.startswith(f"{key} ="))
            above = []
            j = i - 1
            while lines[j].startswith("#"):
                above.insert(0, lines[j])
                j -= 1
            note = " ".join(line[2:] for line in above)
            assert f"[{spec.unit}]" in note and spec.allowed in note, (key, note)

    # each value carries its source from the default robot's file, [assumed] marks included
    def sources(t: str) -> list[tuple[str, str]]:
        return re.findall(r"^(\w+) = \S+ +(#.*)$", t, flags=re.M)

    assert sources(text) == sources(robotfile.DEFAULT_ROBOT.read_text())
    assert sum("[assumed]" in c for _, c in sources(text)) >= 10
    # it does not overwrite without --force, and leaves the file as it was
    path.write_text(text + "# mine\n")
    assert cli.main(["init-robot", str(path)]) == 2
    assert "--force" in capsys.readouterr().err
    assert path.read_text().endswith("# mine\n")
    assert cli.main(["init-robot", str(path), "--force"]) == 0
    assert path.read_text() == text


def _template_with(tmp_path: Path, old: str, new: str) -> Path:
    text = robotfile.template_text()
    assert re.search(old, text, flags=re.M), old
    path = tmp_path / "bot.toml"
    path.write_text(re.sub(old, new, text, count=1, flags=re.M))
    return path


BAD_FILES = [
    # (line pattern, replacement, key named, allowed named)
    (r"^\[battery\]", "[battery]\ncapacity_mah = 2200", "battery.capacity_mah", "voltage_v"),
    (r"^resistance_ohm = \S+", "resistance_ohm = -2.0", "motor.resistance_ohm", "> 0"),
    (r"^counts_per_rev = \S+", "counts_per_rev = 0", "encoder.counts_per_rev", "> 0"),
    (r"^voltage_v = \S+", 'voltage_v = "11.1"', "battery.voltage_v", "> 0"),
    (r"^duty_max = \S+", "duty_max = 1.5", "driver.duty_max", "(0, 1]"),
    (r"^deadband_duty = \S+", "deadband_duty = 0.96", "driver.deadband_duty", "duty_max"),
    (r"^pwm_resolution_counts = \S+", "pwm_resolution_counts = 1000.5", "pwm_resolution", ">= 1"),
    (r"^sign_left = 1", "sign_left = 0", "motor.sign_left", "1 or -1"),
    (r"^accel_pitch_offset_rad = \S+", "accel_pitch_offset_rad = 0.7", "imu.accel_pitch", "0.5"),
    (r"^gear_efficiency = \S+", "gear_efficiency = true", "motor.gear_efficiency", "(0, 1]"),
    (r"^height_m = \S+", "", "imu.height_m", "missing"),
]


@pytest.mark.parametrize("command", ["sim", "run"])
@pytest.mark.parametrize("old,new,key,allowed", BAD_FILES, ids=[b[2] for b in BAD_FILES])
def test_a_bad_robot_file_exits_2_naming_the_file_and_key(
    command: str,
    old: str,
    new: str,
    key: str,
    allowed: str,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    path = _template_with(tmp_path, old, new)
    extra = ["--no-log"] if command == "run" else []
    assert cli.main([command, "s1", "--robot", str(path), *extra]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert str(path) in err[0] and key in err[0] and allowed in err[0], err[0]


@pytest.mark.parametrize("given", ["missing.toml", "no_such_preset"])
def test_a_robot_file_that_is_not_there_is_named_as_given(
    given: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.chdir(tmp_path)
    assert cli.main(["sim", "s1", "--robot", given]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"twmr: error: --robot {given}: "), err
    assert "not found" in err and "presets: default" in err, err


def test_an_override_of_a_robot_key_is_checked_too(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["sim", "s1", "--set", "robot.encoder.sign_right=-2"]) == 2
    err = capsys.readouterr().err
    assert "robot.encoder.sign_right" in err and "1 or -1" in err


def test_robot_file_keys_reach_the_estimator_the_drive_and_the_simulated_robot(
    tmp_path: Path,
) -> None:
    path = tmp_path / "bot.toml"
    robotfile.write_template(path)
    updates = {
        ("encoder", "sign_left"): -1,
        ("motor", "sign_right"): -1,
        ("imu", "accel_pitch_offset_rad"): 0.021,
        ("imu", "gyro_bias_rad_s"): -0.013,
        ("driver", "deadband_duty"): 0.061,
    }
    robotfile.write_values(path, updates)
    sc = scenario.robot_scenario(scenario.load("s1", [scenario.robot_override(path)]))
    c = sc.config
    assert c["estimator"]["encoder_sign"] == [-1.0, 1.0]
    assert c["estimator"]["accel_pitch_offset_rad"] == 0.021
    assert c["estimator"]["gyro_bias_rad_s"] == -0.013
    assert c["drive"]["motor_sign"] == [1.0, -1.0]
    assert c["drive"]["deadband_duty"] == 0.061
    # simulated, the robot is the one the file describes: wired and mounted so
    assert c["plant"]["encoder_reversed"] == [True, False]
    assert c["plant"]["motor_reversed"] == [False, True]
    assert c["sensors"]["accel_pitch_offset_rad"] == 0.021
    assert c["sensors"]["gyro_bias_rad_s"] == -0.013
    assert c["actuator"]["deadband_duty"] == 0.061
    # and, corrected by its own file, it balances
    truth, _ = runtime.lockstep_in_process(sc, 4.0)
    st = truth["states"][truth["released_at"] :]
    assert truth["fallen_at"] is None and np.max(np.abs(st[-500:, 2])) < 0.02


def test_write_values_keeps_comments_and_adds_missing_keys(tmp_path: Path) -> None:
    text = (
        "# my robot\n[motor]\nresistance_ohm = 2.0   # measured\nsign_left = 1\n\n"
        "[imu]\ngyro_bias_rad_s = 0.0  # zero offset\n# trailing note\n\n[driver]\nduty_max = 0.9\n"
    )
    new, changes = robotfile.set_values(
        text,
        {
            ("motor", "sign_left"): -1,
            ("motor", "resistance_ohm"): 2.0,  # unchanged: left alone
            ("imu", "gyro_bias_rad_s"): 0.0421,
            ("imu", "accel_pitch_offset_rad"): -0.01,
            ("encoder", "sign_right"): -1,
        },
        note="n",
    )
    assert tomllib.loads(new) == {
        "motor": {"resistance_ohm": 2.0, "sign_left": -1},
        "imu": {"gyro_bias_rad_s": 0.0421, "accel_pitch_offset_rad": -0.01},
        "driver": {"duty_max": 0.9},
        "encoder": {"sign_right": -1},
    }
    assert "resistance_ohm = 2.0   # measured\n" in new
    # a longer value pushes the comment along by one space
    assert "gyro_bias_rad_s = 0.0421 # zero offset; n\n" in new
    assert "# my robot\n" in new and "# trailing note\n" in new
    # a missing key goes under its table, before what follows it
    assert new.index("accel_pitch_offset_rad") < new.index("[driver]")
    assert [c.key for c in changes] == [
        "motor.sign_left",
        "imu.gyro_bias_rad_s",
        "imu.accel_pitch_offset_rad",
        "encoder.sign_right",
    ]
    # layouts it cannot edit line by line are refused, not mangled
    with pytest.raises(ValueError, match="by hand"):
        robotfile.set_values("motor.sign_left = 1\n[imu]\nx = 1\n", {("motor", "sign_left"): -1})


# ---------------------------------------------------------------- the still step


def test_gyro_bias_and_accelerometer_offset_are_recovered() -> None:
    bias, offset = 0.05, 0.03
    sc = robot(f"robot.imu.gyro_bias_rad_s={bias}", f"robot.imu.accel_pitch_offset_rad={offset}")
    cal, vr = calibrate_in_process(sc, ("imu",))
    m = cal.imu
    assert m is not None
    n = round(DEFAULT_ROBOT["imu"]["calibration_s"] / sc.period_s)
    assert m.samples == n
    gyro_noise = DEFAULT_ROBOT["imu"]["gyro_noise_rad_s"]
    assert abs(m.gyro_bias_rad_s - bias) < 3 * gyro_noise / math.sqrt(n)
    # the pitch of the mean of n samples with noise sigma_a per axis, at |a| = g
    accel_noise = DEFAULT_ROBOT["imu"]["accel_noise_mps2"]
    assert abs(m.accel_pitch_rad - offset) < 3 * accel_noise / (G * math.sqrt(n))
    assert abs(m.gyro_std_rad_s - gyro_noise) < 0.1 * gyro_noise
    assert not vr.status & runtime.ARMED


def test_a_moving_robot_is_refused_naming_the_rate() -> None:
    # gyro noise far above a still robot's: the spread the calibration measures is this one
    sc = robot("robot.imu.gyro_noise_rad_s=0.05")
    with pytest.raises(calibrate.CalibrationRefused, match="moved") as info:
        calibrate_in_process(sc, ("imu",))
    got = float(re.search(r"std ([0-9.]+) rad/s", str(info.value)).group(1))  # type: ignore[union-attr]
    assert abs(got - 0.05) < 0.005


def test_a_turning_wheel_is_refused_naming_the_encoder() -> None:
    sc = robot()
    vr = _core.VirtualRobot(sc.to_json(), on_stand=True)
    host = calibrate.CalibrationHost(sc, InProcessLink(vr))
    host.connect()
    host.prepare()
    host.imu_step()  # still: passes
    for _ in range(300):  # spin the left wheel, then let it coast (no friction in S1)
        host._drive((0.3, 0.0), 0)
    host.disarm()
    with pytest.raises(calibrate.CalibrationRefused, match="the left encoder travelled"):
        host.imu_step()
    assert host.safe_stop() is None and not vr.status & runtime.ARMED


def test_a_body_off_level_is_refused() -> None:
    with pytest.raises(calibrate.CalibrationRefused, match=r"not level.*\+0\.400 rad"):
        calibrate_in_process(robot("robot.imu.accel_pitch_offset_rad=0.4"), ("imu",))


# ---------------------------------------------------------------- the wheel steps


@pytest.mark.parametrize(
    "fault,motor,encoder",
    [
        ("plant.encoder_reversed=[false, true]", [1, 1], [1, -1]),
        ("plant.motor_reversed=[true, false]", [-1, 1], [1, 1]),
        ("plant.motor_reversed=[true, true]", [-1, -1], [1, 1]),
        ("plant.encoder_reversed=[true, false]", [1, 1], [-1, 1]),
    ],
    ids=["right-encoder", "left-motor", "both-motors", "left-encoder"],
)
def test_reversed_encoders_and_motors_are_told_apart(
    fault: str, motor: list[int], encoder: list[int]
) -> None:
    cal, vr = calibrate_in_process(robot(fault), ("direction",))
    assert [r.motor_sign for r in cal.direction] == motor
    assert [r.encoder_sign for r in cal.direction] == encoder
    for r in cal.direction:
        assert abs(r.counts) > 100 and r.other_counts == 0
    assert not vr.status & runtime.ARMED


def test_a_wheel_that_does_not_turn_is_reported() -> None:
    # a deadband above the spin duty: the motor gives no torque
    sc = robot("robot.driver.deadband_duty=0.3")
    with pytest.raises(calibrate.CalibrationRefused, match="left wheel did not turn at duty 0.20"):
        calibrate_in_process(sc, ("direction",))


def _excess_duty_to_move(sc: scenario.Scenario, counts: int, seconds: float) -> float:
    """The duty above the deadband that turns a free wheel of the stand by ``counts`` encoder
    counts within ``seconds`` from rest: J w' = k V e - D w, the closed form of the angle, solved
    for e by bisection (S1 has no friction)."""
    m = sc.config["actuator"]["motor"]
    k = m["gear_ratio"] * m["gear_efficiency"] * m["torque_constant_nm_per_a"] / m["resistance_ohm"]
    d = k * m["back_emf_v_s_per_rad"] * m["gear_ratio"]
    j = 0.5 * (
        sc.config["plant"]["params"]["wheel_inertia_kgm2"]
        + sc.config["plant"]["backlash"]["motor_inertia_kgm2"]
    )
    target = counts * 2 * math.pi / (DEFAULT_ROBOT["encoder"]["counts_per_rev"] * m["gear_ratio"])
    v = sc.config["actuator"]["battery_v"]

    def angle(e: float) -> float:
        tau = k * v * e
        return tau / d * (seconds - j / d * (1 - math.exp(-seconds * d / j)))

    lo, hi = 0.0, 1.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if angle(mid) < target else (lo, mid)
    return hi


@pytest.mark.parametrize("deadband", [0.08, 0.0812])
def test_the_motor_deadband_is_recovered(deadband: float) -> None:
    sc = robot(f"robot.driver.deadband_duty={deadband}")
    st = calibrate.Settings()
    cal, vr = calibrate_in_process(sc, ("deadband",))
    assert len(cal.deadband) == 4
    # no level at or below the deadband moves the wheel; the first level above it whose excess
    # moves the wheel move_counts counts within one dwell (less the command's two ticks on the
    # way) does; and the PWM timer quantises the duty to one count
    reach = _excess_duty_to_move(sc, st.move_counts, st.ramp_dwell_s - 0.003)
    assert reach < st.ramp_step
    quantum = 1.0 / DEFAULT_ROBOT["driver"]["pwm_resolution_counts"]
    for r in cal.deadband:
        assert deadband < r.duty <= deadband + st.ramp_step + reach + quantum, r
    assert cal.deadband_duty is not None
    assert deadband < cal.deadband_duty <= deadband + st.ramp_step + reach + quantum
    assert not vr.status & runtime.ARMED


# ---------------------------------------------------------------- disarming


class _InterruptWhileArmed(InProcessLink):
    """A lock-step link whose operator presses Ctrl-C a while after the robot first armed."""

    def __init__(self, robot: Any, after: int) -> None:
        super().__init__(robot)
        self.after = after
        self.armed_sends = 0
        self.sent: list[dict] = []

    def send(self, msg: dict) -> None:
        self.sent.append(msg)
        super().send(msg)
        if self.robot.status & runtime.ARMED:
            self.armed_sends += 1
            if self.armed_sends == self.after:
                raise KeyboardInterrupt


def test_ctrl_c_disarms_the_robot_first() -> None:
    sc = robot()
    vr = _core.VirtualRobot(sc.to_json(), on_stand=True)
    link = _InterruptWhileArmed(vr, after=150)  # in the middle of the first spin
    host = calibrate.CalibrationHost(sc, link, calibrate.Settings(steps=("direction",)))
    with pytest.raises(KeyboardInterrupt):
        host.run_steps(calibrate.TruthObserver(vr))
    assert host.stop_problem is None
    assert not vr.status & runtime.ARMED
    assert link.sent[-1]["flags"] == 0 and link.sent[-1]["duty"] == [0.0, 0.0]
    assert vr.truth()["duty"][-1].tolist() == [0.0, 0.0]


# ---------------------------------------------------------------- the command


FAULTS = [
    "robot.imu.gyro_bias_rad_s=0.05",
    "robot.imu.accel_pitch_offset_rad=0.03",
    "robot.driver.deadband_duty=0.08",
    "plant.encoder_reversed=[false, true]",
    "plant.motor_reversed=[true, false]",
]


def _check_written(path: Path, before: str) -> None:
    """The calibrated file: the injected faults' corrections, everything else as it was."""
    sc = scenario.robot_scenario(scenario.load("s1", [scenario.robot_override(path)]))
    e, d = sc.config["estimator"], sc.config["drive"]
    n = 1000
    assert abs(e["gyro_bias_rad_s"] - 0.05) < 3 * 0.0012 / math.sqrt(n) + 5e-7
    assert abs(e["accel_pitch_offset_rad"] - 0.03) < 3 * 0.054 / (G * math.sqrt(n)) + 5e-6
    assert e["encoder_sign"] == [1.0, -1.0]
    assert d["motor_sign"] == [-1.0, 1.0]
    assert 0.08 < d["deadband_duty"] <= 0.08 + 0.005 + 0.001
    # the other keys and every comment line are as they were
    old, new = tomllib.loads(before), tomllib.loads(path.read_text())
    for section, values in old.items():
        for key, value in values.items():
            if (section, key) not in {
                ("imu", "gyro_bias_rad_s"),
                ("imu", "accel_pitch_offset_rad"),
                ("driver", "deadband_duty"),
                ("motor", "sign_left"),
                ("encoder", "sign_right"),
            }:
                assert new[section][key] == value, (section, key)
    comments = [line for line in before.splitlines() if line.startswith("#")]
    assert [line for line in path.read_text().splitlines() if line.startswith("#")] == comments


def test_calibrate_in_process_writes_the_robot_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "bot.toml"
    robotfile.write_template(path)
    before = path.read_text()
    sets = [a for f in FAULTS for a in ("--set", f)]
    status = cli.main(["calibrate", "s1", "--robot", str(path), "--write", str(path), *sets])
    out = capsys.readouterr()
    assert status == 0, out.err
    assert "motor.sign_left 1 -> -1" in out.out and "encoder.sign_right 1 -> -1" in out.out
    assert "disarmed" in out.out
    _check_written(path, before)
    # the same robot, simulated with the same faults and corrected by the file, balances
    sc = scenario.robot_scenario(scenario.load("s1", [scenario.robot_override(path), *FAULTS[3:]]))
    truth, _ = runtime.lockstep_in_process(sc, 4.0)
    st = truth["states"][truth["released_at"] :]
    assert truth["fallen_at"] is None and np.max(np.abs(st[-500:, 2])) < 0.02


def test_calibrate_refusal_exits_4_and_writes_nothing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "bot.toml"
    robotfile.write_template(path)
    before = path.read_text()
    status = cli.main(
        ["calibrate", "s1", "--write", str(path), "--set", "robot.imu.gyro_noise_rad_s=0.05"]
    )
    err = capsys.readouterr().err
    assert status == 4 and "moved" in err and "nothing written" in err
    assert path.read_text() == before


def test_calibrate_over_a_serial_link_needs_an_observer_for_directions(
    capsys: pytest.CaptureFixture[str],
) -> None:
    # stdin is not a terminal under pytest: refused before the port is opened
    assert cli.main(["calibrate", "s1", "--serial", "/nonexistent/tty"]) == 2
    assert "--wheels-turned" in capsys.readouterr().err


def test_calibrate_with_a_missing_port_is_a_link_error(capsys: pytest.CaptureFixture[str]) -> None:
    args = ["calibrate", "s1", "--serial", "/nonexistent/tty", "--wheels-turned", "forward,forward"]
    assert cli.main(args) == 3
    assert "/nonexistent/tty" in capsys.readouterr().err


def _Server(tmp: Path, *args: str) -> Server:  # noqa: N802 - reads as the class it makes
    """``twmr virtual-robot --on-stand`` in a subprocess, in lock-step on a pty."""
    return Server(tmp, "s1", "--on-stand", *args, "--link", "serial", "--mode", "lockstep")


def test_calibrate_over_a_pty_against_the_virtual_robot_on_its_stand(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # the faults are the robot's (the server's scenario); the host knows only the default robot
    server = _Server(tmp_path, *[a for f in FAULTS for a in ("--set", f)])
    path = tmp_path / "bot.toml"
    try:
        status = cli.main(
            [
                "calibrate",
                "s1",
                "--serial",
                server.device,
                "--write",
                str(path),
                # what the operator saw: the left motor is the reversed one
                "--wheels-turned",
                "backward,forward",
            ]
        )
    finally:
        rec = server.stop()
    out = capsys.readouterr()
    assert status == 0, out.err
    assert f"created from {robotfile.DEFAULT_ROBOT}" in out.out
    _check_written(path, robotfile.DEFAULT_ROBOT.read_text())
    # the robot ended disarmed, with the motors off
    assert not rec["status"][-1] & runtime.ARMED
    assert rec["duty"][-1].tolist() == [0.0, 0.0]
    assert rec["meta"]["on_stand"]

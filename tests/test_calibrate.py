"""Robot files as input (``twmr init-robot``, ``--robot``)."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
import tomllib
from twmr import cli, robotfile, runtime, scenario

REFERENCE = tomllib.loads(robotfile.REFERENCE.read_text())
G = 9.81


def robot(*overrides: str) -> scenario.Scenario:
    return runtime.robot_scenario(scenario.load("s1", list(overrides)))


# ---------------------------------------------------------------- robot files


def test_init_robot_template_round_trips_to_the_reference_robot(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "bot.toml"
    assert cli.main(["init-robot", str(path)]) == 0
    text = path.read_text()
    assert tomllib.loads(text) == REFERENCE
    # every key of the schema is there, after a comment with what it is and its unit
    lines = text.splitlines()
    for section, keys in robotfile.SCHEMA.items():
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

    # each value carries its source from the reference file, [assumed] marks included
    def sources(t: str) -> list[tuple[str, str]]:
        return re.findall(r"^(\w+) = \S+ +(#.*)$", t, flags=re.M)

    assert sources(text) == sources(robotfile.REFERENCE.read_text())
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
    sc = runtime.robot_scenario(scenario.load("s1", [scenario.robot_override(path)]))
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

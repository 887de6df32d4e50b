"""The MCU describes itself and the host checks its robot file against it (PROTOCOL.md section
3, "Describe"; README, "The MCU describes itself").

The oracle is the robot files' own numbers, read here with ``tomllib`` (not through twmr):
counts per wheel turn = ``encoder.counts_per_rev * motor.gear_ratio``, and the signs as written.
A virtual robot is built from one robot file and the host from another; the robot's own record
(its ``status`` bits, tick by tick) says whether it was ever armed.
"""

from __future__ import annotations

import importlib.util
import struct
from pathlib import Path
from typing import Any

import numpy as np
import pytest

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10: its backport, a twmr dependency there
    import tomli as tomllib  # type: ignore[no-redef]
from twmr import _core, calibrate, cli, host, protocol, robotfile, scenario
from twmr.link.messages import InProcessLink
from vr_helpers import Server, read_mcap, twmr_run

DEFAULT_ROBOT = Path(robotfile.DEFAULT_ROBOT)
DESCRIBE = protocol.CAPS["DESCRIBE"]
RUN_S = 0.3


def robot_numbers(path: Path) -> dict[str, Any]:
    """The numbers a Describe carries, straight from the robot file's TOML (defaults of the
    optional keys as the README states them: signs 1)."""
    with path.open("rb") as fh:
        t = tomllib.load(fh)
    per_wheel = float(t["encoder"]["counts_per_rev"]) * float(t["motor"]["gear_ratio"])
    return {
        "counts_per_wheel_rev": [per_wheel, per_wheel],
        "gear_ratio": float(t["motor"]["gear_ratio"]),
        "encoder_sign": [t["encoder"].get("sign_left", 1), t["encoder"].get("sign_right", 1)],
        "pitch_axis": 1,
        "pitch_sign": t["imu"].get("gyro_pitch_sign", 1),
    }


def variant(tmp: Path, name: str, updates: dict[tuple[str, str], float | int]) -> Path:
    path = tmp / f"{name}.toml"
    robotfile.write_template(path)
    robotfile.write_values(path, updates)
    return path


def load(robot: Path | None) -> scenario.Scenario:
    over = [] if robot is None else [scenario.robot_override(robot)]
    return scenario.robot_scenario(scenario.load("s1", over))


def session(
    host_robot: Path | None,
    mcu_robot: Path | None,
    log_path: Path | None = None,
    describe: bool = True,
    can: bool = False,
    fd: bool = False,
) -> tuple[host.RunResult, Any, host.FieldHost]:
    """A host of ``host_robot`` against an in-process lock-step virtual robot of
    ``mcu_robot`` (None: the default robot), over serial frames or CAN frames (classic, or
    the FD layout with ``fd``)."""
    robot = _core.VirtualRobot(load(mcu_robot).to_json(), describe=describe, can_fd=fd)
    sc = load(host_robot)
    fh = host.FieldHost(
        sc,
        host.InProcessPort(robot, can=can),
        {"run_ticks": int(round(RUN_S / sc.period_s))},
        log_path=log_path,
        on_event=lambda level, text: None,
        can_fd=fd,
    )
    assert fh.connect() is not None
    return fh.run(), robot, fh


def never_armed(robot: Any) -> bool:
    status = np.asarray(robot.truth()["status"], dtype=np.int64)
    return bool(np.all(status & protocol.ARMED == 0))


def assert_described_and_armed(fh: Any, res: Any, robot: Any, path: Path) -> None:
    """The MCU described the robot file at ``path`` (its own numbers, read with tomllib), the
    check said so, and the run armed."""
    d = fh.description()
    assert d is not None
    want = robot_numbers(path)
    assert d["counts_per_wheel_rev"] == want["counts_per_wheel_rev"]
    assert d["gear_ratio"] == want["gear_ratio"]
    assert list(d["encoder_sign"]) == want["encoder_sign"]
    assert (d["pitch_axis"], d["pitch_sign"]) == (want["pitch_axis"], want["pitch_sign"])
    assert res.exit_status == 0, res.message
    assert any("matches the MCU's description" in t for _, t in res.events)
    assert not never_armed(robot)


def test_a_matching_robot_describes_the_robot_files_numbers_and_arms(tmp_path: Path) -> None:
    odd = variant(
        tmp_path, "odd", {("encoder", "counts_per_rev"): 48.0, ("motor", "gear_ratio"): 19.0}
    )
    for path in (DEFAULT_ROBOT, odd):
        res, robot, fh = session(path, path)
        assert_described_and_armed(fh, res, robot, path)


def test_a_different_encoder_count_is_refused_before_arming_with_exit_4(tmp_path: Path) -> None:
    mcu = variant(tmp_path, "mcu128", {("encoder", "counts_per_rev"): 128.0})
    log = tmp_path / "run.mcap"
    res, robot, _ = session(None, mcu, log_path=log)
    assert res.exit_status == 4 and res.reason == "refused", res.message
    host_n = robot_numbers(DEFAULT_ROBOT)["counts_per_wheel_rev"][0]
    mcu_n = robot_numbers(mcu)["counts_per_wheel_rev"][0]
    assert host_n != mcu_n
    msg = res.message
    assert "encoder.counts_per_rev" in msg and f"{host_n:g}" in msg and f"{mcu_n:g}" in msg
    assert "--robot FILE" in msg and "  " not in msg
    # the fix names the count that makes them agree: the MCU's per-wheel count / gear ratio
    mcu_gear = robot_numbers(mcu)["gear_ratio"]
    assert f"encoder.counts_per_rev to {mcu_n / mcu_gear:g}" in msg
    # only the wrong field is named
    assert "gear_ratio is" not in msg and "pitch-rate sign" not in msg
    assert never_armed(robot) and res.armed_ticks == 0
    # the log has the MCU's description on the message channel and the refusal as an event
    logged = read_mcap(log)
    rx = [m["message"] for m in logged["topics"]["/messages"] if m["direction"] == "rx"]
    described = [m for m in rx if m["type"] == "describe"]
    assert len(described) == 1 and described[0]["counts_per_wheel_rev"] == [mcu_n, mcu_n]
    events = [e["message"] for e in logged["topics"]["/events"]]
    assert any("refused" in t and "encoder.counts_per_rev" in t for t in events)


def test_a_flipped_imu_sign_is_refused_and_the_matching_file_balances(tmp_path: Path) -> None:
    flipped = variant(tmp_path, "flipped", {("imu", "gyro_pitch_sign"): -1})
    res, robot, _ = session(None, flipped)
    assert res.exit_status == 4, res.message
    assert "imu.gyro_pitch_sign is +1, the MCU's -1" in res.message
    assert "imu.gyro_pitch_sign = -1" in res.message
    assert "encoder.counts_per_rev" not in res.message
    assert never_armed(robot)
    # the robot is really mounted so: with its own file the host balances it
    res, robot, _ = session(flipped, flipped)
    assert res.exit_status == 0, res.message
    truth = robot.truth()
    lean = np.abs(np.asarray(truth["states"])[truth["released_at"] :, 2])
    # s1 starts leaning 0.1 rad: the loop brings it up instead of letting it fall
    assert truth["fallen_at"] is None and lean[-1] < 0.5 * lean[0]


def test_older_firmware_is_accepted_with_one_warning(tmp_path: Path) -> None:
    mcu = variant(tmp_path, "mcu128", {("encoder", "counts_per_rev"): 128.0})
    res, robot, fh = session(None, mcu, describe=False)
    assert fh.session.hello_ack()["capabilities"] & DESCRIBE == 0
    assert fh.description() is None
    # not checkable, so it runs (the wrong count is then the user's to find)
    assert res.exit_status == 0, res.message
    warnings = [t for lvl, t in res.events if "could not be checked" in t]
    assert len(warnings) == 1 and "nothing to describe" in warnings[0] and "  " not in warnings[0]
    assert not never_armed(robot)


def test_twmr_run_exits_4_against_a_virtual_robot_of_another_robot_file(tmp_path: Path) -> None:
    mcu = variant(tmp_path, "mcu128", {("encoder", "counts_per_rev"): 128.0})
    server = Server(tmp_path, "s1", "--robot", str(mcu))
    h = twmr_run("s1", "--serial", server.device, "--duration-s", "0.5")
    _, err = h.communicate(timeout=60)
    rec = server.stop()
    assert h.returncode == 4, err
    assert "encoder.counts_per_rev" in err and "3840" in err and "1920" in err
    assert np.all(np.asarray(rec["status"]) & protocol.ARMED == 0)


@pytest.mark.parametrize("fd", [False, True], ids=["classic", "fd"])
def test_over_can_a_matching_robot_arms_and_a_mismatch_is_refused(tmp_path: Path, fd: bool) -> None:
    # PROTOCOL.md section 6: DescribeGet at base + 0x5, the Describe as two classic frames at
    # base + 0x6 and 0x7 (on an FD link too); the check is the one of the serial link
    res, robot, fh = session(None, None, can=True, fd=fd)
    assert fh.session.hello_ack()["capabilities"] & DESCRIBE
    assert_described_and_armed(fh, res, robot, DEFAULT_ROBOT)
    assert not any("could not be checked" in t for _, t in res.events)

    mcu = variant(tmp_path, "mcu128", {("encoder", "counts_per_rev"): 128.0})
    res, robot, fh = session(None, mcu, can=True, fd=fd)
    mcu_n = robot_numbers(mcu)["counts_per_wheel_rev"][0]
    assert fh.description()["counts_per_wheel_rev"] == [mcu_n, mcu_n]  # type: ignore[index]
    assert res.exit_status == 4 and res.reason == "refused", res.message
    assert "encoder.counts_per_rev" in res.message and f"{mcu_n:g}" in res.message
    assert never_armed(robot) and res.armed_ticks == 0

    # an MCU that leaves the bit clear still runs, with the one warning
    res, robot, fh = session(None, mcu, describe=False, can=True, fd=fd)
    assert fh.description() is None and res.exit_status == 0, res.message
    warnings = [t for _, t in res.events if "could not be checked" in t]
    assert len(warnings) == 1 and "nothing to describe" in warnings[0]


class ForbiddenPitchAxis:
    """A CAN port in front of the robot that sets the pitch-axis byte of its Describe part B
    (base + 0x7, byte 6: PROTOCOL.md section 6) to 3, which the protocol forbids: firmware
    built with a broken robot configuration."""

    can = True

    def __init__(self, inner: host.InProcessPort, base_id: int = protocol.DEFAULT_CAN_BASE) -> None:
        self.inner = inner
        self.part_b = base_id + 0x7
        self.rewritten = 0

    def send(self, tx: Any) -> None:
        self.inner.send(tx)

    def recv(self, timeout_s: float) -> list[tuple[int, bytes, bool]]:
        out = []
        for arb, data, fd in self.inner.recv(timeout_s):
            if arb == self.part_b:
                data = bytes(data[:6]) + b"\x03" + bytes(data[7:])
                self.rewritten += 1
            out.append((arb, data, fd))
        return out

    def close(self) -> None:
        self.inner.close()


def test_over_can_a_describe_with_a_forbidden_value_is_refused_for_it(tmp_path: Path) -> None:
    robot = _core.VirtualRobot(load(None).to_json(), describe=True)
    port = ForbiddenPitchAxis(host.InProcessPort(robot, can=True))
    sc = load(None)
    fh = host.FieldHost(sc, port, {"run_ticks": 300}, on_event=lambda level, text: None)
    assert fh.connect() is not None
    res = fh.run()
    assert port.rewritten >= 1
    assert res.exit_status == 4 and res.reason == "refused", res.message
    # what the MCU said is named, not "did not answer"
    assert "forbids" in res.message and "pitch axis 0, 1 or 2" in res.message, res.message
    assert "did not answer" not in res.message
    assert fh.description() is None
    assert never_armed(robot) and res.armed_ticks == 0


@pytest.mark.parametrize("fd", [False, True], ids=["classic", "fd"])
def test_twmr_run_over_slcan_exits_4_against_another_robot_file(tmp_path: Path, fd: bool) -> None:
    mcu = variant(tmp_path, "mcu128", {("encoder", "counts_per_rev"): 128.0})
    link = ["--link", "slcan", *(["--fd"] if fd else [])]
    server = Server(tmp_path, "s1", "--robot", str(mcu), *link)
    assert server.link == "slcan"
    h = twmr_run("s1", "--slcan", server.device, "--duration-s", "0.5", *(["--fd"] if fd else []))
    _, err = h.communicate(timeout=60)
    rec = server.stop()
    assert h.returncode == 4, err
    assert "encoder.counts_per_rev" in err and "3840" in err and "1920" in err
    assert "could not be checked" not in err
    assert np.all(np.asarray(rec["status"]) & protocol.ARMED == 0)


def test_a_lock_step_robot_answers_describe_get_without_a_tick() -> None:
    # PROTOCOL.md section 10: only Command frames tick a lock-step MCU; the DescribeGet is
    # answered at once, with the robot file's numbers, and no Sensor goes with it
    robot = _core.VirtualRobot(load(None).to_json(), lockstep=True)
    dec = _core.FrameDecoder()
    hello = {
        "type": "hello",
        "protocol_version": _core.PROTOCOL_VERSION,
        "schema_hash": _core.SCHEMA_HASH,
        "nonce": 7,
    }
    got = [m for _, m in dec.feed(robot.lockstep(_core.encode_frame(hello, 0)))]
    assert [m["type"] for m in got] == ["hello_ack"]
    assert got[0]["capabilities"] & DESCRIBE
    got = [m for _, m in dec.feed(robot.lockstep(_core.encode_frame({"type": "describe_get"}, 1)))]
    assert [m["type"] for m in got] == ["describe"]
    want = robot_numbers(DEFAULT_ROBOT)
    assert got[0]["counts_per_wheel_rev"] == want["counts_per_wheel_rev"]
    assert robot.truth()["tick"].size == 0


# ---------------------------------------------------------------- twmr calibrate


@pytest.mark.parametrize("link", ["serial", "slcan"])
def test_twmr_calibrate_refuses_another_robot_file_with_run_s_sentences(
    tmp_path: Path, link: str, capsys: pytest.CaptureFixture[str]
) -> None:
    # the robot (a virtual robot on its stand, in a subprocess) was built from a robot file of
    # 128 counts per motor turn; the host calibrates with the default robot's 64
    mcu = variant(tmp_path, "mcu128", {("encoder", "counts_per_rev"): 128.0})
    server = Server(
        tmp_path, "s1", "--on-stand", "--robot", str(mcu), "--link", link, "--mode", "lockstep"
    )
    try:
        status = cli.main(["calibrate", "s1", f"--{link}", server.device, "--steps", "imu"])
    finally:
        rec = server.stop()
    err = capsys.readouterr().err
    assert status == 4, err
    host_n = robot_numbers(DEFAULT_ROBOT)["counts_per_wheel_rev"][0]
    mcu_n = robot_numbers(mcu)["counts_per_wheel_rev"][0]
    assert "encoder.counts_per_rev" in err and f"{host_n:g}" in err and f"{mcu_n:g}" in err
    assert "nothing written" in err
    # the very sentences twmr run's session refuses with, for the same two robot files
    res, _, _ = session(None, mcu)
    assert res.exit_status == 4 and res.message.startswith("refused: ")
    assert f"twmr: refused: {res.message.removeprefix('refused: ')}; nothing written" in err
    # refused before anything was calibrated: never armed, and the lock-step robot ran only
    # the few ticks of the handshake and the wait for the Describe (one per command), not the
    # calibration window the imu step waits through (the next test's run has hundreds)
    status_bits = np.asarray(rec["status"], dtype=np.int64)
    assert np.all(status_bits & protocol.ARMED == 0)
    assert 0 < status_bits.size < 20


def test_twmr_calibrate_runs_with_a_warning_against_firmware_without_describe(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    mcu = variant(tmp_path, "mcu128", {("encoder", "counts_per_rev"): 128.0})
    server = Server(
        tmp_path, "s1", "--on-stand", "--robot", str(mcu), "--no-describe", "--mode", "lockstep"
    )
    try:
        status = cli.main(["calibrate", "s1", "--serial", server.device, "--steps", "imu"])
    finally:
        rec = server.stop()
    out = capsys.readouterr()
    assert status == 0, out.err
    warned = [ln for ln in out.out.splitlines() if "could not be checked" in ln]
    assert len(warned) == 1 and "nothing to describe" in warned[0]
    # it did calibrate: the robot ran through a calibration window
    status_bits = np.asarray(rec["status"], dtype=np.int64)
    assert status_bits.size > 100 and np.any(status_bits & protocol.CALIBRATING)


def test_calibrate_check_matches_and_the_bindings_refuse_bad_input(tmp_path: Path) -> None:
    # the binding twmr calibrate calls: the robot file's own numbers (from its TOML) agree,
    # one changed count is refused naming it, and a malformed description is an error
    sc = load(None)
    want = {"type": "describe", **robot_numbers(DEFAULT_ROBOT)}
    assert _core.describe_refusal(sc.to_json(), want) is None
    other = {**want, "counts_per_wheel_rev": [want["counts_per_wheel_rev"][0], 1000.0]}
    why = _core.describe_refusal(sc.to_json(), other)
    assert why is not None and "(right)" in why and "1000" in why and "(left" not in why
    with pytest.raises(ValueError, match="describe"):
        _core.describe_refusal(sc.to_json(), {"type": "describe_get"})
    with pytest.raises(ValueError, match="forbidden value"):
        _core.describe_refusal(sc.to_json(), {**want, "pitch_sign": 0})


# ---------------------------------------------------------------- a forbidden Describe


def _oracle() -> Any:
    """The independent standard-library encoder of the golden vectors (COBS and CRC-32C
    written from their specs)."""
    path = Path(__file__).resolve().parents[1] / "crates/ismc-proto/tests/oracle/golden_vectors.py"
    spec = importlib.util.spec_from_file_location("golden_vectors_oracle", path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_the_decoders_tell_a_forbidden_describe_from_a_missing_one() -> None:
    # PROTOCOL.md section 3: Describe 0x04 = counts f32[2], gear f32, encoder signs i8[2],
    # pitch axis u8 (0..2), pitch sign i8; section 6: parts A (counts) and B (the rest)
    frame = _oracle().frame
    fields = struct.pack("<fff", 1920.0, 1920.0, 30.0)

    def serial(axis: int) -> bytes:
        return frame(bytes([0x04]) + fields + struct.pack("<bbBb", 1, 1, axis, 1), 5)

    dec = _core.FrameDecoder()
    assert [m["type"] for _, m in dec.feed(serial(1))] == ["describe"]
    assert not dec.describe_forbidden
    assert dec.feed(serial(3)) == [] and dec.describe_forbidden
    # a damaged frame is not a forbidden value
    dec = _core.FrameDecoder()
    bad = bytearray(serial(3))
    bad[2] ^= 0x10
    assert dec.feed(bytes(bad)) == [] and not dec.describe_forbidden

    base = protocol.DEFAULT_CAN_BASE
    can = _core.CanDecoder(base)
    part_a = struct.pack("<ff", 1920.0, 1920.0)
    assert can.push(base + 0x6, part_a) is None
    got = can.push(base + 0x7, struct.pack("<fbbBb", 30.0, 1, 1, 1, 1))
    assert got is not None and got["type"] == "describe" and not can.describe_forbidden
    assert can.push(base + 0x6, part_a) is None
    assert can.push(base + 0x7, struct.pack("<fbbBb", 30.0, 1, 1, 3, 1)) is None
    assert can.describe_forbidden


class _ForbiddenAxisRobot:
    """A lock-step virtual robot whose CAN Describe part B says pitch axis 3 (forbidden)."""

    def __init__(self, robot: Any, base_id: int = protocol.DEFAULT_CAN_BASE) -> None:
        self.robot = robot
        self.part_b = base_id + 0x7

    def lockstep_can(self, frames: Any) -> list[tuple[int, bytes, bool]]:
        out = []
        for arb, data, fd in self.robot.lockstep_can(frames):
            if arb == self.part_b:
                data = bytes(data[:6]) + b"\x03" + bytes(data[7:])
            out.append((arb, bytes(data), fd))
        return out

    def __getattr__(self, name: str) -> Any:
        return getattr(self.robot, name)


def test_twmr_calibrate_refuses_a_forbidden_describe_for_what_it_says() -> None:
    sc = load(None)
    robot = _core.VirtualRobot(sc.to_json(), lockstep=True, describe=True, on_stand=True)
    cal = calibrate.CalibrationHost(sc, InProcessLink(_ForbiddenAxisRobot(robot), via_can=True))
    with pytest.raises(calibrate.CalibrationRefused) as e:
        cal.connect()
    assert str(e.value) == _core.DESCRIBE_FORBIDDEN
    assert "pitch axis 0, 1 or 2" in str(e.value) and "did not answer" not in str(e.value)

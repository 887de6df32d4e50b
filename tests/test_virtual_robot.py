"""The virtual robot: the firmware-bridge logic over the SIL plant, behind real byte paths (a pty
with pyserial; slcan on a pty with python-can), in lock-step and in real time."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from twmr import runtime, scenario, sim
from twmr.link import CanLink, SerialLink
from twmr.link.messages import CanMessageLink, InProcessLink, MessageLink, SerialMessageLink
from vr_helpers import Server, read_mcap, twmr_run

FAILSAFE_ACTIVE = runtime.FAILSAFE_ACTIVE
FALLBACK_BALANCING = runtime.FALLBACK_BALANCING
ARMED = runtime.ARMED


def robot(name: str, *overrides: str) -> scenario.Scenario:
    return scenario.robot_scenario(scenario.load(name, list(overrides)))


# ---------------------------------------------------------------- in process


def test_in_process_lockstep_balances_s1_and_rejects_the_s7_push() -> None:
    truth, rec = runtime.lockstep_in_process(robot("s1"), 10.0)
    r = truth["released_at"]
    assert r is not None and truth["fallen_at"] is None
    st = truth["states"][r:]
    assert np.max(np.abs(st[-1000:, 2])) < 0.01
    assert np.max(np.abs(st[-1000:, 0])) < 0.02
    truth, rec = runtime.lockstep_in_process(robot("s7"), 30.0)
    st = truth["states"][truth["released_at"] :]
    t = np.arange(len(st)) * 0.001
    assert truth["fallen_at"] is None
    assert np.max(np.abs(st[(t > 18) & (t < 22), 0])) > 0.05  # the push moves it
    assert np.max(np.abs(st[t > 28, 0])) < 0.02  # and it comes back


# Tolerance of the virtual robot against the SIL runner (sim.run) for the same scenario with
# one tick of delay. They share the plant, sensors, motors and controller, not the firmware, the
# wire quantisation (f32 sensors, 1/32767 duty) or the noise realisation (the robot samples its
# sensors during the handshake too), so they agree only to transient-level differences.
SIL_TOLERANCE_X_M = 0.04
SIL_TOLERANCE_THETA_RAD = 0.04


def test_virtual_robot_follows_the_sil_runner() -> None:
    sc = robot("s1")
    truth, _ = runtime.lockstep_in_process(sc, 10.0)
    st = truth["states"][truth["released_at"] :]
    tr = sim.run(sc.with_overrides(["delay_ticks=1"]))
    n = min(len(st), len(tr.time))
    assert n >= 9990
    assert np.max(np.abs(st[:n, 0] - tr.states[:n, 0])) < SIL_TOLERANCE_X_M
    assert np.max(np.abs(st[:n, 2] - tr.states[:n, 2])) < SIL_TOLERANCE_THETA_RAD
    # and both settle to the same place
    assert abs(st[n - 1, 0] - tr.states[n - 1, 0]) < 0.01


def test_no_arming_before_the_handshake() -> None:
    from twmr import _core

    vr = _core.VirtualRobot(robot("s1").to_json())
    for i in range(1200):  # past the gyro calibration
        # each a fresh command (it answers the previous tick's sensor): refused only because
        # no handshake came first
        tick = (i - 1) & 0xFFFF
        cmd = {"type": "command", "tick": tick, "duty": [0.5, 0.5], "flags": runtime.FLAG_ARM}
        vr.tick(_core.encode_frame(cmd, 0))
    assert not vr.status & ARMED
    assert vr.released_at is None
    assert np.all(vr.truth()["duty"] == 0.0)


class _OtherFirmware(MessageLink):
    """Answers every hello with a hello_ack of another schema."""

    def __init__(self) -> None:
        self.nonce = 0

    def send(self, msg: dict) -> None:
        self.nonce = msg.get("nonce", self.nonce)

    def receive(self, timeout_s: float) -> list[dict]:
        from twmr import _core

        return [
            {
                "type": "hello_ack",
                "protocol_version": _core.PROTOCOL_VERSION,
                "schema_hash": _core.SCHEMA_HASH ^ 0xFF,
                "tick_rate_hz": 1000,
                "capabilities": 0,
                "nonce": self.nonce,
            }
        ]


def test_host_refuses_firmware_with_another_schema() -> None:
    from twmr import _core

    host = runtime.Host(robot("s1"), _OtherFirmware())
    with pytest.raises(runtime.HandshakeError) as info:
        host.handshake()
    msg = str(info.value)
    assert f"0x{_core.SCHEMA_HASH ^ 0xFF:08x}" in msg and f"0x{_core.SCHEMA_HASH:08x}" in msg


# ---------------------------------------------------------------- over real byte paths

# S7 with its push moved to t = 2 s, to keep byte-path runs short (slcan is ASCII: ~9 lines a
# tick); the push still moves the robot several centimetres and it comes back
SHORT_S7 = 'plant.pushes=[{kind="force", time_s=2.0, force_n=3.0, duration_s=0.2}]'


def _check_balanced(rec: dict, period_s: float, pushed_at_s: float | None) -> None:
    st = rec["states"][rec["meta"]["released_at"] :]
    t = np.arange(len(st)) * period_s
    assert rec["meta"]["fallen_at"] is None
    if pushed_at_s is not None:
        during = (t > pushed_at_s) & (t < pushed_at_s + 3.0)
        assert np.max(np.abs(st[during, 0])) > 0.05
    assert np.max(np.abs(st[t > t[-1] - 1.0, 0])) < 0.02
    assert np.max(np.abs(st[t > t[-1] - 1.0, 2])) < 0.02


@pytest.mark.parametrize(
    "name,overrides,seconds", [("s1", [], 6.0), ("s7", [], 30.0)], ids=["s1", "s7"]
)
def test_lockstep_over_a_pty_matches_the_in_process_run_exactly(
    name: str, overrides: list[str], seconds: float, tmp_path: Path
) -> None:
    """Same firmware, plant and host over pyserial and a pty: bit for bit the in-process run."""
    sets = [a for o in overrides for a in ("--set", o)]
    server = Server(tmp_path, name, *sets, "--link", "serial", "--mode", "lockstep")
    sc = robot(name, *overrides)
    port = SerialLink(server.device, timeout_s=0.001)
    host = runtime.Host(sc, SerialMessageLink(port), nonce=0x1234)
    with host.link:
        host.run(int(seconds / sc.period_s))
    rec = server.stop()
    truth, _ = runtime.lockstep_in_process(sc, seconds, nonce=0x1234)
    n = len(truth["states"])
    assert rec["meta"]["released_at"] == truth["released_at"]
    np.testing.assert_array_equal(rec["states"][:n], truth["states"])
    pushed = 18.0 if name == "s7" else None
    _check_balanced({**rec, "states": rec["states"][:n]}, sc.period_s, pushed)


@pytest.mark.parametrize(
    "name,overrides,seconds", [("s1", [], 4.0), ("s7", [SHORT_S7], 9.0)], ids=["s1", "s7"]
)
def test_lockstep_over_slcan_matches_the_in_process_run_exactly(
    name: str, overrides: list[str], seconds: float, tmp_path: Path
) -> None:
    """The same over python-can's real slcan interface, across processes."""
    sets = [a for o in overrides for a in ("--set", o)]
    server = Server(tmp_path, name, *sets, "--link", "slcan", "--mode", "lockstep")
    assert server.link == "slcan"
    sc = robot(name, *overrides)
    bus = CanLink(server.device, interface="slcan", bitrate=1_000_000, sleep_after_open=0)
    host = runtime.Host(sc, CanMessageLink(bus), nonce=0x4321)
    with host.link:
        host.run(int(seconds / sc.period_s))
    rec = server.stop()
    truth, _ = runtime.lockstep_in_process(sc, seconds, via_can=True, nonce=0x4321)
    n = len(truth["states"])
    np.testing.assert_array_equal(rec["states"][:n], truth["states"])
    pushed = 2.0 if name == "s7" else None
    _check_balanced({**rec, "states": rec["states"][:n]}, sc.period_s, pushed)


def _kill_host_in_realtime(
    tmp_path: Path, failsafe: str, *extra: str, restart_after_s: float | None = None
) -> tuple[dict, Path | None]:
    """Real time at 1 kHz: a host subprocess drives S4b on the robot (ISMC, travelling at
    0.1 m/s from t = 1 s), then is SIGKILLed while the robot moves. With ``restart_after_s``,
    a ``twmr run`` with the wrong control period is refused 1 s after the kill (it must leave
    the hold as it is), and a new ``twmr run`` (logging to ``host2.mcap``) starts
    ``restart_after_s`` after the kill and runs 3 s. Returns the robot's record and the new
    host's log."""
    overrides = ["--set", "reference.profile.start_s=1.0", *extra]
    serve_s = 9.0 if restart_after_s is None else 4.5 + restart_after_s + 5.0
    server = Server(
        tmp_path,
        "s4b",
        *overrides,
        "--mode",
        "realtime",
        "--failsafe",
        failsafe,
        "--watchdog-ticks",
        "50",
        "--duration-s",
        str(serve_s),
    )
    # this test is about the MCU's failsafe, not the host's link timing: a generous link
    # timeout keeps the shared machine's scheduling from ending a run early
    slack = ["--link-timeout-ticks", "200"]
    host = twmr_run(
        "s4b", *overrides, "--serial", server.device, "--duration-s", "60", *slack, "--no-log"
    )
    time.sleep(4.5)  # ~1 s handshake and calibration, then balancing
    assert host.poll() is None, host.stderr.read() if host.stderr else ""
    os.kill(host.pid, signal.SIGKILL)
    host.wait(timeout=10)
    log = None
    if restart_after_s is not None:
        killed = time.monotonic()
        time.sleep(1.0)
        # a host that refuses to start (its control period disagrees with the MCU's rate)
        # must leave the held robot as it is: a disarm would end the hold and drop it
        refused = twmr_run(
            "s4b",
            *overrides,
            "--set",
            "period_s=0.002",
            "--serial",
            server.device,
            "--duration-s",
            "3",
            "--no-log",
        )
        _, err = refused.communicate(timeout=30)
        assert refused.returncode == 4, err
        assert "left as it is, held by the MCU's balance failsafe" in err, err
        time.sleep(max(0.0, restart_after_s - (time.monotonic() - killed)))
        log = tmp_path / "host2.mcap"
        second = twmr_run(
            "s4b",
            *overrides,
            "--serial",
            server.device,
            "--duration-s",
            "3",
            *slack,
            "--log",
            str(log),
        )
        out, err = second.communicate(timeout=30)
        assert second.returncode == 0, err
    server.proc.wait(timeout=60)
    return server.stop(), log


def _failsafe_window(rec: dict) -> tuple[int, int | None]:
    status = rec["status"]
    active = np.flatnonzero(status & FAILSAFE_ACTIVE)
    assert len(active), "the failsafe never acted"
    start = int(active[0])
    # balanced under the host for a while before the kill
    armed = np.flatnonzero(status & ARMED)
    assert start - int(armed[0]) > 1000, "failsafe before the host was killed"
    after = np.flatnonzero((status[start:] & ARMED) == 0)
    end = start + int(after[0]) if len(after) else None
    return start, end


@pytest.mark.realtime  # a real-time virtual robot (the marker: conftest.py)
def test_realtime_sigkill_then_a_new_host_takes_over_the_hold_bumplessly(tmp_path: Path) -> None:
    """Issue 7's ride-through acceptance: SIGKILL the host during S4b travel at 0.1 m/s and
    start a new ``twmr run`` 5 s later. The MCU's balance failsafe holds the robot where the link
    was lost (it does not disarm at rest), a host refused in between leaves the hold alone (the
    hold is one stretch, armed throughout), the new host takes over without a disarm
    (PROTOCOL.md section 9), and the robot never falls."""
    rec, log = _kill_host_in_realtime(tmp_path, "balance", restart_after_s=5.0)
    assert log is not None
    st, status = rec["states"], rec["status"]
    hold = np.flatnonzero(status & FALLBACK_BALANCING)
    assert len(hold), "the failsafe never held"
    start, took = int(hold[0]), int(hold[-1]) + 1
    # the host was killed while the robot travelled
    assert np.mean(st[start - 200 : start, 1]) > 0.05
    # the hold: one stretch, over 5 s, armed throughout, nothing latched
    assert took - start == len(hold) and len(hold) > 5000
    armed = np.flatnonzero(status & ARMED)
    assert np.all(status[armed[0] : took + 2000] & ARMED), "disarmed between arming and takeover"
    assert not np.any(rec["faults"][armed[0] : took + 2000])
    # at rest near where the link was lost, just before the takeover
    assert abs(st[took, 0] - st[start, 0]) < 0.3
    assert np.max(np.abs(st[took - 1000 : took, 1])) < 0.05
    # the takeover: the MCU's status shows the host in control (no failsafe bits) on the next
    # tick, and the lean does not jump: within 50 ms of it (the first half of the pendulum's
    # open-loop time constant, 1/sqrt(g/l) = 0.1 s) it moves by under 0.02 rad
    assert status[took] & (FAILSAFE_ACTIVE | FALLBACK_BALANCING) == 0
    jump = float(np.max(np.abs(st[took : took + 50, 2] - st[took, 2])))
    assert jump < 0.02, f"lean jump {jump:.4f} rad"
    # the robot never falls, and stays well inside the tilt limit
    assert rec["meta"]["fallen_at"] is None
    assert np.max(np.abs(st[start:, 2])) < 0.3
    # the new host's log shows the takeover
    events = [e["message"] for e in read_mcap(log)["topics"]["/events"]]
    assert any("held by the MCU's balance failsafe" in m for m in events), events
    assert any("took over from the MCU's balance failsafe" in m for m in events), events
    phases = [r["phase"] for r in read_mcap(log)["topics"]["/control"]]
    assert "taking_over" in phases and "calibrating" not in phases


@pytest.mark.realtime  # a real-time virtual robot (the marker: conftest.py)
def test_realtime_sigkill_coast_failsafe_falls(tmp_path: Path) -> None:
    # without Coulomb friction: the paper's joint stiction (0.3 N m on the pitch rate) can hold
    # a coasting body upright once it stops, which would hide the fall
    no_stiction = [
        "--set",
        "plant.friction.joint_coulomb_nm=0",
        "--set",
        "plant.friction.ground_coulomb_n=0",
    ]
    rec, _ = _kill_host_in_realtime(tmp_path, "coast", *no_stiction)
    start, end = _failsafe_window(rec)
    assert end is not None and end - start <= 2  # coast disarms at once
    fallen = rec["meta"]["fallen_at"]
    assert fallen is not None and fallen > start
    assert np.max(np.abs(rec["states"][start:, 2])) > 1.0


@pytest.mark.parametrize("bad", [["--link", "usb"], ["--mode", "fast"], ["--failsafe", "pray"]])
def test_bad_virtual_robot_arguments(bad: list[str], tmp_path: Path) -> None:
    out = subprocess.run(
        [sys.executable, "-m", "twmr.cli", "virtual-robot", "s1", *bad],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=tmp_path,
    )
    assert out.returncode == 2
    assert "invalid choice" in out.stderr


def test_host_reads_and_sets_mcu_parameters_with_range_checks() -> None:
    from twmr import _core

    robot_ = _core.VirtualRobot(robot("s1").to_json())
    host = runtime.Host(robot("s1"), InProcessLink(robot_))
    host.handshake()
    assert host.get_param("watchdog_ticks") == 50
    assert host.set_param("watchdog_ticks", 120) == 120
    assert host.get_param("watchdog_ticks") == 120
    assert host.set_param("tilt_limit_rad", 0.6) == pytest.approx(0.6)
    assert host.set_param("failsafe_mode", "coast") == "coast"
    # TiltLimitRad in [0.05, 1.5] (ismc_proto::ParamId::range): the host refuses before
    # sending; the MCU's own refusal of the same value is tested in test_protocol_facts.py
    with pytest.raises(ValueError, match="out of range") as info:
        host.set_param("tilt_limit_rad", 3.0)
    assert "0.05 ..= 1.5 rad" in str(info.value)
    assert host.get_param("tilt_limit_rad") == pytest.approx(0.6)
    with pytest.raises(ValueError, match="allowed"):
        host.set_param("gain", 1)

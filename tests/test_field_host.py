"""``twmr run`` as a field tool, against the real-time virtual robot over a pty: every exit path
disarms explicitly, the exit status says what happened, start checks refuse before arming, and
the MCAP log is complete (or, after SIGKILL, complete to within its flush interval).

The real-time runs use a 200 Hz robot (``period_s = 0.005``): the virtual robot (its ticker a
Rust thread, under normal scheduling) and the host, a Python process, share this 2-core machine
with the test, and at 1 kHz their scheduling jitter alone can exceed the 3-period link timeout.
The tick-rate figures at 1 kHz are measured in ``benches/link.py``, not asserted here.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from twmr import cli, host, scenario
from twmr.link import SerialLink
from vr_helpers import (
    ARMED,
    CALIBRATING,
    FAILSAFE_ACTIVE,
    FLAG_ARM,
    WATCHDOG_BIT,
    Server,
    first_not_armed_after,
    last_arm_command_tick,
    read_mcap,
    twmr_run,
)

#: runs a robot against a real-time clock, or waits on one (the `realtime` marker, conftest.py)
pytestmark = pytest.mark.realtime

RATE = ["--set", "period_s=0.005"]
# Hosts in the tests that are not about link timing allow 20 silent periods (100 ms) before
# the link counts as lost, so the shared machine's scheduling cannot end their runs early;
# test_link_loss_disarms_and_exits_3 runs with 6 (30 ms).
LT = ["--link-timeout-ticks", "20"]
PERIOD_S = 0.005
GYRO_NOISE_RAD_S = 0.0012  # robots/default.toml
GYRO_BIAS_RAD_S = 0.02  # robots/default.toml


def realtime_robot(tmp: Path, *extra: str, failsafe: str = "coast") -> Server:
    return Server(
        tmp,
        "s1",
        *RATE,
        "--mode",
        "realtime",
        "--failsafe",
        failsafe,
        "--duration-s",
        "120",
        *extra,
    )


def wait_armed(log_path: Path, proc: object, timeout_s: float = 15.0) -> None:
    """Wait until the host's log shows it armed (the log is flushed every 0.25 s)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if log_path.exists():
            rows = read_mcap(log_path)["topics"].get("/control", [])
            if any(r["phase"] == "armed" for r in rows):
                return
        assert proc.poll() is None, proc.communicate()  # type: ignore[attr-defined]
        time.sleep(0.1)
    raise AssertionError("the host did not arm in time")


def check_host_disarmed(rec: dict, log: dict) -> None:
    """The robot's own record: disarmed by the host within 3 ticks of the host's last ARM
    command, never by its watchdog; and the host's log reaches the stop."""
    last_arm = last_arm_command_tick(log)
    released = rec["meta"]["released_at"]
    assert released is not None
    disarm = first_not_armed_after(rec, released)
    assert disarm is not None, "the robot was never disarmed"
    assert 0 < disarm - last_arm <= 3, (last_arm, disarm)
    assert not np.any(rec["status"] & FAILSAFE_ACTIVE), "the watchdog failsafe acted"
    assert not np.any(rec["faults"] & WATCHDOG_BIT)
    # the log is complete to the stop: its stop record, and control rows past the disarm
    stop = log["metadata"]["twmr.stop"]
    assert stop["disarm_confirmed"] == "true" and stop["left_held"] == "false"
    assert max(r["tick"] for r in log["topics"]["/control"]) >= disarm - 1
    assert not log.get("truncated")


@pytest.mark.parametrize(
    "how,status,reason",
    [
        ("end", 0, "end"),
        ("sigint", 130, "sigint"),
        ("sigterm", 130, "sigterm"),
        ("exception", 1, "exception"),
    ],
)
def test_every_exit_path_disarms_explicitly(
    how: str, status: int, reason: str, tmp_path: Path
) -> None:
    server = realtime_robot(tmp_path)
    log_path = tmp_path / "run.mcap"
    args = ["s1", *RATE, *LT, "--serial", server.device, "--log", str(log_path)]
    args += ["--duration-s", "2" if how == "end" else "60"]
    if how == "exception":
        args += ["--test-raise-at-tick", "300"]
    h = twmr_run(*args)
    if how in ("sigint", "sigterm"):
        wait_armed(log_path, h)
        time.sleep(1.0)
        h.send_signal(signal.SIGINT if how == "sigint" else signal.SIGTERM)
    out, err = h.communicate(timeout=60)
    assert h.returncode == status, err
    rec = server.stop()
    log = read_mcap(log_path)
    assert log["metadata"]["twmr.stop"]["reason"] == reason
    assert log["metadata"]["twmr.stop"]["exit_status"] == str(status)
    check_host_disarmed(rec, log)
    if how == "exception":
        assert "injected test exception" in err


class CutRx:
    """A byte transport whose receive direction goes dead after ``after_s`` seconds (a cable
    with a broken RX wire): the host's commands still reach the robot."""

    def __init__(self, inner: SerialLink, after_s: float) -> None:
        self.inner = inner
        self.cut_at = time.monotonic() + after_s

    def write(self, data: bytes) -> None:
        self.inner.write(data)

    def _dead(self) -> bool:
        return time.monotonic() > self.cut_at

    def read_available(self, max_bytes: int = 4096) -> bytes:
        data = self.inner.read_available(max_bytes)
        return b"" if self._dead() else data

    def read(self, n: int, timeout_s: float | None = None) -> bytes:
        data = self.inner.read(n, timeout_s)
        return b"" if self._dead() else data

    def close(self) -> None:
        self.inner.close()


def test_link_loss_disarms_and_exits_3(tmp_path: Path) -> None:
    server = realtime_robot(tmp_path)
    sc = scenario.robot_scenario(scenario.load("s1", ["period_s=0.005"]))
    log_path = tmp_path / "run.mcap"
    port = host.SerialPort(CutRx(SerialLink(server.device, timeout_s=0.0005), after_s=4.0))
    fh = host.FieldHost(sc, port, {"run_ticks": 10_000, "link_timeout_ticks": 6}, log_path=log_path)
    assert fh.connect() is not None
    res = fh.run()
    port.close()
    rec = server.stop()
    assert res.exit_status == 3 and res.reason == "link_lost", res
    log = read_mcap(log_path)
    assert rec["meta"]["released_at"] is not None, "lost before arming: a scheduling stall?"
    # the robot heard the disarm: disarmed within the link timeout plus 3 ticks of the last
    # sensor the host saw, by the host and not by its watchdog
    seen = max(r["tick"] for r in log["topics"]["/sensor"])
    released = rec["meta"]["released_at"]
    disarm = first_not_armed_after(rec, released)
    assert disarm is not None
    assert 0 < disarm - seen <= 6 + 3 + 2, (seen, disarm)
    assert not np.any(rec["status"] & FAILSAFE_ACTIVE)
    assert log["metadata"]["twmr.stop"]["reason"] == "link_lost"


def test_robot_killed_host_notices_the_port_fail_at_once_and_exits_3(tmp_path: Path) -> None:
    server = realtime_robot(tmp_path)
    log_path = tmp_path / "run.mcap"
    h = twmr_run("s1", *RATE, *LT, "--serial", server.device, "--log", str(log_path))
    wait_armed(log_path, h)
    time.sleep(0.5)
    killed_ns = time.time_ns()
    server.kill()
    out, err = h.communicate(timeout=30)
    assert h.returncode == 3, err
    assert "link lost" in err
    log = read_mcap(log_path)
    last_sensor_ns = log["topics"]["/sensor"][-1]["_log_time"]
    lost = [e for e in log["topics"]["/events"] if "link lost" in e["message"]]
    assert lost
    noticed_ns = lost[0]["_log_time"]
    # from the cable pull (the robot process killed) to the host noticing: the port failing
    # (the pty hung up), not the silence timeout of LT's 20 periods, which would say "no
    # sensor message for ..."
    assert last_sensor_ns < noticed_ns
    assert "no sensor message" not in lost[0]["message"], lost[0]["message"]
    since = noticed_ns - killed_ns
    # well within 3 periods (15 ms) on a quiet machine; the bound allows the shared VM's
    # scheduling stalls (15.06 ms seen under load) and stays far below the 100 ms timeout
    assert since <= 10 * PERIOD_S * 1e9, since / 1e6
    assert log["metadata"]["twmr.stop"]["reason"] == "link_lost"


def test_host_sigkill_log_reads_to_the_kill_and_the_watchdog_acts(tmp_path: Path) -> None:
    server = realtime_robot(tmp_path, "--watchdog-ticks", "50")
    log_path = tmp_path / "run.mcap"
    h = twmr_run("s1", *RATE, *LT, "--serial", server.device, "--log", str(log_path))
    wait_armed(log_path, h)
    time.sleep(1.3)
    killed_ns = time.time_ns()
    os.kill(h.pid, signal.SIGKILL)
    h.wait(timeout=10)
    time.sleep(1.0)
    rec = server.stop()
    log = read_mcap(log_path)
    assert "twmr.stop" not in log["metadata"]
    last = log["topics"]["/sensor"][-1]["_log_time"]
    assert killed_ns - last < 0.5e9, (killed_ns - last) / 1e9
    # the product's reader recovers it and says so
    from twmr.runlog import read_log

    recovered = read_log(log_path)
    assert recovered.recovered
    assert len(recovered.sensor["tick"]) >= len(log["topics"]["/sensor"])
    # the robot's failsafe engaged within its watchdog window of the last command it got
    active = np.flatnonzero(rec["status"] & FAILSAFE_ACTIVE)
    assert len(active)
    start = int(rec["tick"][active[0]])
    last_cmd_tick = last_arm_command_tick(log)
    flushed_window = int(0.5 / PERIOD_S)
    assert 50 <= start - last_cmd_tick <= 50 + flushed_window + 3


def test_host_stalled_reports_the_failsafe_exits_1_and_commands_nothing_after(
    tmp_path: Path,
) -> None:
    server = realtime_robot(tmp_path, "--watchdog-ticks", "50")
    log_path = tmp_path / "run.mcap"
    h = twmr_run("s1", *RATE, *LT, "--serial", server.device, "--log", str(log_path))
    wait_armed(log_path, h)
    time.sleep(1.0)
    os.kill(h.pid, signal.SIGSTOP)
    time.sleep(0.3 + 0.1)
    os.kill(h.pid, signal.SIGCONT)
    out, err = h.communicate(timeout=30)
    rec = server.stop()
    assert h.returncode == 1, err
    assert "failsafe" in err
    log = read_mcap(log_path)
    assert log["metadata"]["twmr.stop"]["reason"] == "failsafe"
    sensors = log["topics"]["/sensor"]
    fs = [s["tick"] for s in sensors if s["status"] & FAILSAFE_ACTIVE]
    assert fs, "the host never saw the failsafe"
    seen = fs[0]
    ctrl = log["topics"]["/control"]
    # nothing with ARM answers a sensor at or after the failsafe the host saw
    assert not [r for r in ctrl if r["tick"] >= seen and r["flags"] & FLAG_ARM]
    # and the robot applied nothing once its failsafe started (coast)
    active = np.flatnonzero(rec["status"] & FAILSAFE_ACTIVE)
    assert np.all(rec["duty"][active[0] :] == 0.0)


class StallAfterAnEmptyRead:
    """A :class:`twmr.host.SerialPort` whose one read, once the host has been armed for
    ``after_ticks``, finds nothing, after which the host stalls ``stall_s`` before it looks at
    the clock (the OS or a GC pause between the read and the clock): the robot's frames pile up
    unread in the pty meanwhile. Deterministic, where a SIGSTOP lands wherever it lands."""

    can = False

    def __init__(self, inner: host.SerialPort, after_ticks: int, stall_s: float) -> None:
        self.inner = inner
        self.after_ticks = after_ticks
        self.stall_s = stall_s
        self.session: object = None
        self.stalled = False

    def send(self, tx: bytes) -> None:
        self.inner.send(tx)

    def recv(self, timeout_s: float) -> bytes:
        s = self.session
        if not self.stalled and s is not None and s.armed_ticks >= self.after_ticks:  # type: ignore[attr-defined]
            self.stalled = True
            time.sleep(self.stall_s)
            return b""
        return self.inner.recv(timeout_s)

    def close(self) -> None:
        self.inner.close()


def test_a_stall_between_read_and_clock_is_not_link_silence(tmp_path: Path) -> None:
    """After a stall, the host reads what waits in the port before it counts the silence: the
    robot's frames say its watchdog tripped (failsafe, exit 1), not that the link was lost."""
    server = realtime_robot(tmp_path, "--watchdog-ticks", "50")
    sc = scenario.robot_scenario(scenario.load("s1", ["period_s=0.005"]))
    log_path = tmp_path / "run.mcap"
    port = StallAfterAnEmptyRead(
        host.SerialPort(SerialLink(server.device, timeout_s=0.0005)), after_ticks=200, stall_s=0.4
    )
    fh = host.FieldHost(
        sc,
        port,
        {"run_ticks": 10_000, "link_timeout_ticks": 20},
        log_path=log_path,
        on_event=lambda level, text: None,
    )
    port.session = fh.session
    assert fh.connect() is not None
    res = fh.run()
    port.close()
    rec = server.stop()
    assert port.stalled, "the run ended before the stall"
    # 0.4 s is 80 periods: over the link timeout (20) and the robot's watchdog (50)
    assert (res.exit_status, res.reason) == (1, "failsafe"), res
    assert "failsafe" in res.message
    assert np.any(rec["status"] & FAILSAFE_ACTIVE)


def test_an_mcu_that_resets_mid_run_ends_the_run_as_a_restart_with_exit_1(tmp_path: Path) -> None:
    # a brown-out: the MCU starts again as at power-on (PROTOCOL.md section 5 (6)); the host
    # must say so, not wait for an arm or call it a disarm of the MCU's own
    reset_s = 6.0
    server = realtime_robot(tmp_path, "--reset-at-s", str(reset_s))
    log_path = tmp_path / "run.mcap"
    h = twmr_run("s1", *RATE, *LT, "--serial", server.device, "--log", str(log_path))
    out, err = h.communicate(timeout=90)
    rec = server.stop()
    assert h.returncode == 1, err
    assert "the MCU restarted" in err and "no longer has this host's handshake" in err, err
    log = read_mcap(log_path)
    stop = log["metadata"]["twmr.stop"]
    assert stop["reason"] == "fault" and stop["exit_status"] == "1"
    assert not log.get("truncated")
    released = rec["meta"]["released_at"]
    reset_tick = int(round(reset_s / PERIOD_S))
    assert released is not None and released < reset_tick, "not armed before the reset"
    # the robot ran on the host's commands up to the reset, and no Command moved it after
    assert rec["status"][reset_tick - 1] & ARMED and not rec["status"][reset_tick] & ARMED
    assert np.all(rec["duty"][reset_tick:] == 0.0)
    # the host's last sensor rows show the MCU's tick starting again
    ticks = [r["tick"] for r in log["topics"]["/sensor"]]
    assert min(ticks[-3:]) < 10 < max(ticks)


def test_refused_start_lean_beyond_the_arm_limit(tmp_path: Path) -> None:
    lean = ["--set", "plant.initial_state=[0.0, 0.0, 0.5, 0.0]"]
    server = realtime_robot(tmp_path, *lean)
    log_path = tmp_path / "run.mcap"
    h = twmr_run("s1", *RATE, *LT, *lean, "--serial", server.device, "--log", str(log_path))
    out, err = h.communicate(timeout=60)
    rec = server.stop()
    assert h.returncode == 4, err
    assert "start lean +0.5" in err and "arm limit 0.350" in err
    assert not np.any(rec["status"] & ARMED)


def test_refused_period_mismatch(tmp_path: Path) -> None:
    server = realtime_robot(tmp_path)
    log_path = tmp_path / "run.mcap"
    h = twmr_run(
        "s1", "--set", "period_s=0.0025", *LT, "--serial", server.device, "--log", str(log_path)
    )
    out, err = h.communicate(timeout=60)
    rec = server.stop()
    assert h.returncode == 4, err
    assert "200 Hz" in err and "period" in err
    assert not np.any(rec["status"] & ARMED)


def test_busy_port_is_refused_and_the_first_run_is_undisturbed(tmp_path: Path) -> None:
    server = realtime_robot(tmp_path)
    log_a = tmp_path / "a.mcap"
    # the first run lasts until it is stopped below: however long the second host takes to
    # start on a loaded machine, the port is still the first one's when it tries
    a = twmr_run(
        "s1", *RATE, *LT, "--serial", server.device, "--log", str(log_a), "--duration-s", "120"
    )
    wait_armed(log_a, a)
    b = twmr_run("s1", *RATE, *LT, "--serial", server.device, "--log", str(tmp_path / "b.mcap"))
    out_b, err_b = b.communicate(timeout=60)
    assert b.returncode == 3, err_b
    assert "in use" in err_b and str(a.pid) in err_b
    assert a.poll() is None, "the first run ended while the second was refused"
    a.send_signal(signal.SIGINT)
    out_a, err_a = a.communicate(timeout=60)
    assert a.returncode == 130, err_a
    rec = server.stop()
    armed = (rec["status"] & ARMED) != 0
    # one armed stretch only: never disarmed and re-armed under the first host
    assert np.count_nonzero(np.diff(armed.astype(int)) == 1) == 1
    assert not (tmp_path / "b.mcap").exists()


def test_latched_fault_refused_then_cleared_with_clear_faults(tmp_path: Path) -> None:
    server = realtime_robot(tmp_path, "--watchdog-ticks", "20")
    log1 = tmp_path / "1.mcap"
    first = twmr_run("s1", *RATE, *LT, "--serial", server.device, "--log", str(log1))
    wait_armed(log1, first)
    os.kill(first.pid, signal.SIGKILL)  # the watchdog latches WatchdogExpired
    first.wait(timeout=10)
    time.sleep(0.5)
    second = twmr_run(
        "s1", *RATE, *LT, "--serial", server.device, "--log", str(tmp_path / "2.mcap")
    )
    out, err = second.communicate(timeout=60)
    assert second.returncode == 4, err
    assert "latched fault" in err and "Link watchdog expired" in err and "--clear-faults" in err
    third = twmr_run(
        "s1",
        *RATE,
        *LT,
        "--serial",
        server.device,
        "--log",
        str(tmp_path / "3.mcap"),
        "--clear-faults",
        "--duration-s",
        "1",
    )
    out, err = third.communicate(timeout=60)
    rec = server.stop()
    assert "clearing latched MCU faults" in err
    # the fault is gone: the robot's own record shows it cleared during the third run, and the
    # third host went on to its next check (the coasting robot lies on the ground now, so it is
    # refused for its lean, not for the fault)
    assert rec["faults"][-1] == 0 and np.any(rec["faults"] & WATCHDOG_BIT)
    assert third.returncode == 4 and "start lean" in err and "latched fault" not in err, err


def test_late_host_calibrates_on_a_window_it_opens(tmp_path: Path) -> None:
    server = realtime_robot(tmp_path)
    time.sleep(3.0)  # the robot's boot calibration (1 s) is long over
    log_path = tmp_path / "run.mcap"
    h = twmr_run(
        "s1", *RATE, *LT, "--serial", server.device, "--log", str(log_path), "--duration-s", "1"
    )
    out, err = h.communicate(timeout=60)
    server.stop()
    assert h.returncode == 0, err
    log = read_mcap(log_path)
    sensors = log["topics"]["/sensor"]
    calib = [s for s in sensors if s["status"] & CALIBRATING]
    assert len(calib) >= 150  # a fresh window of 1 s at 200 Hz, not the boot one
    bias = next(
        float(e["message"].split("gyro bias ")[1].split()[0])
        for e in log["topics"]["/events"]
        if "gyro bias" in e["message"]
    )
    assert abs(bias - GYRO_BIAS_RAD_S) < GYRO_NOISE_RAD_S


# ---------------------------------------------------------------- bad input: exit 2, nothing


@pytest.mark.parametrize(
    "args,expect",
    [
        (["--log", "FILE/run.mcap"], "--log"),
        (["--record", "FILE/host.npz"], "--record"),
        (["--log", "."], "is a directory"),
        (["--duration-s", "-1"], "--duration-s"),
        (["--duration-s", "nan"], "--duration-s"),
        (["--param", "watchdog_ticks"], "NAME=VALUE"),
        (["--param", "bogus=1"], "unknown parameter"),
        (["--slcan", "/dev/null", "--can-base-id", "0x105"], "--can-base-id"),
        (["--slcan", "/dev/null", "--can-bitrate", "125000"], "cannot carry"),
        (["--serial", "/dev/null", "--baud", "115200"], "115200"),
        (["--inject", "ber=2"], "ber"),
        (["--hello-retry-ms", "0"], "--hello-retry-ms 0.0: must be in (0, 2000)"),
        (["--hello-retry-ms", "2000"], "below the handshake's timeout"),
    ],
)
def test_bad_input_exits_2_before_connecting(
    args: list[str], expect: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / "FILE").write_text("a file, not a directory")
    before = sorted(p.name for p in tmp_path.iterdir())
    cwd = os.getcwd()
    os.chdir(tmp_path)
    try:
        rc = cli.main(["run", "s1", *args])
    finally:
        os.chdir(cwd)
    err = capsys.readouterr().err
    assert rc == 2
    assert expect in err
    assert len(err.strip().splitlines()) == 1, err
    assert sorted(p.name for p in tmp_path.iterdir()) == before  # nothing written


# ---------------------------------------------------------------- the log of a run


def test_log_has_one_sensor_and_one_control_row_per_tick(tmp_path: Path) -> None:
    from mcap.reader import make_reader

    sc = scenario.robot_scenario(scenario.load("s1"))
    log_path = tmp_path / "run.mcap"
    res, robot = host.run_in_process(sc, 2.0, log_path=log_path)
    assert res.exit_status == 0
    with log_path.open("rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        assert summary is not None
        counts = {
            summary.channels[cid].topic: n
            for cid, n in summary.statistics.channel_message_counts.items()
        }
    truth = robot.truth()
    ticks = len(truth["tick"])
    # the robot ticked once per frame the host sent; the host saw one sensor per robot tick
    assert counts["/sensor"] == counts["/control"] == res.stats["sensors"]
    assert abs(counts["/sensor"] - ticks) <= 1
    log = read_mcap(log_path)
    sensor_ticks = [r["tick"] for r in log["topics"]["/sensor"]]
    assert sensor_ticks == [r["tick"] for r in log["topics"]["/control"]]
    assert sensor_ticks == list(range(sensor_ticks[0], sensor_ticks[0] + len(sensor_ticks)))
    # what the robot applied is what the log says the host sent, tick for tick
    sent = {r["tick"] + 1: r["duty"] for r in log["topics"]["/control"] if r["flags"] & FLAG_ARM}
    applied = dict(zip(truth["tick"].tolist(), truth["duty"].tolist(), strict=True))
    common = sorted(set(sent) & set(applied))
    assert len(common) >= 1990
    dmax = sc.config["drive"]["duty_max"]
    for t in common:
        want = np.clip(np.float32(sent[t]), -np.float32(dmax), np.float32(dmax))
        np.testing.assert_array_equal(np.float32(applied[t]), want)


# ---------------------------------------------------------------- fault injection, lock-step


def test_s7_through_the_fault_injector_applies_no_corrupted_command(tmp_path: Path) -> None:
    """20 s of S7 (push at 18 s) in lock-step over a pty, with the host's side of the link
    corrupting 1 % of bytes and dropping 5 % of frames both ways."""
    import json

    server = Server(tmp_path, "s7", "--mode", "lockstep", "--idle-timeout-s", "5")
    log_path = tmp_path / "run.mcap"
    # 11.5 s of answered armed ticks is about 21 s of robot time at these loss rates (a lost
    # exchange costs a robot tick that the host never sees)
    h = twmr_run(
        "s7",
        "--serial",
        server.device,
        "--log",
        str(log_path),
        "--duration-s",
        "11.5",
        "--inject",
        "ber=1e-2,drop=0.05,seed=11",
        "--lockstep-resend-ms",
        "2",
    )
    out, err = h.communicate(timeout=300)
    assert h.returncode == 0, err
    rec = server.stop()
    released = rec["meta"]["released_at"]
    assert rec["meta"]["fallen_at"] is None
    assert len(rec["tick"]) - released >= int(20.0 / 0.001)
    st = rec["states"][released:]
    assert np.max(np.abs(st[:, 2])) < 0.3
    t = np.arange(len(st)) * 0.001
    assert np.max(np.abs(st[(t > 18) & (t < 21), 0])) > 0.05  # the push happened
    log = read_mcap(log_path)
    sc = scenario.robot_scenario(scenario.load("s7"))
    dmax = np.float32(sc.config["drive"]["duty_max"])
    sent = {
        tuple(np.clip(np.float32(r["duty"]), -dmax, dmax).tolist())
        for r in log["topics"]["/control"]
        if r["flags"] & FLAG_ARM
    }
    applied = {tuple(np.float32(d).tolist()) for d in rec["duty"][released:]}
    applied.discard((0.0, 0.0))
    assert len(applied) > 1000
    assert applied <= sent, f"{len(applied - sent)} applied duties were never sent"
    link = log["topics"]["/link"][-1]
    assert link["crc_errors"] + link["framing_errors"] > 100
    assert link["missed_ticks"] > 100 and link["resent_commands"] > 100
    injected = json.loads(log["metadata"]["twmr.stop"]["inject_stats"])
    assert injected["rx"]["corrupted"] > 0 and injected["tx"]["dropped"] > 0


def test_log_export_csv_gives_the_numbers_the_robot_applied(tmp_path: Path) -> None:
    """``twmr log export --csv`` of a run: the duty column is what the robot's own record says
    it applied a tick later, and the sensor columns are the robot's encoder counts."""
    import csv

    sc = scenario.robot_scenario(scenario.load("s1"))
    log_path = tmp_path / "run.mcap"
    res, robot = host.run_in_process(sc, 1.5, log_path=log_path)
    assert res.exit_status == 0
    out = tmp_path / "run.csv"
    assert cli.main(["log", "export", str(log_path), "--csv", str(out)]) == 0
    with out.open() as fh:
        rows = list(csv.DictReader(fh))
    truth = robot.truth()
    applied = dict(zip(truth["tick"].tolist(), truth["duty"].tolist(), strict=True))
    dmax = np.float32(sc.config["drive"]["duty_max"])
    armed = [r for r in rows if int(r["flags"]) & FLAG_ARM]
    assert len(armed) == res.armed_ticks
    for r in armed:
        sent = np.float32([float(r["duty_left"]), float(r["duty_right"])])
        got = np.float32(applied[int(r["tick"]) + 1])
        np.testing.assert_array_equal(got, np.clip(sent, -dmax, dmax))


# ---------------------------------------------------------------- live view


def test_foxglove_stream_carries_the_control_and_gains_channels_on_localhost(
    tmp_path: Path,
) -> None:
    """A Foxglove client (the foxglove.sdk.v1 WebSocket protocol, spoken here with ``websockets``)
    connects to ``twmr run --foxglove``, sees the log's channels advertised and receives
    ``/control`` rows of the running loop, then the ``/gains`` record of a live gain update
    made over the control socket (applied, at the tick ``set`` returned, with the new k),
    and that of a refused one (with its reason)."""
    import json
    import struct

    from twmr import tune
    from websockets.sync.client import connect

    sock = tmp_path / "fg.sock"
    server = realtime_robot(tmp_path)
    h = twmr_run(
        "s1",
        *RATE,
        *LT,
        "--serial",
        server.device,
        "--no-log",
        "--duration-s",
        "8",
        "--foxglove",
        "0",
        "--control-socket",
        str(sock),
    )
    assert h.stdout is not None
    line = h.stdout.readline()
    assert line.startswith("twmr: foxglove ws://127.0.0.1:"), line
    url = line.split()[-1]
    rows: list[dict] = []
    gains: list[dict] = []
    with connect(
        url, subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"], open_timeout=10
    ) as ws:
        channels: dict[str, int] = {}
        while not {"/control", "/gains"} <= set(channels):
            msg = json.loads(ws.recv(timeout=10))
            if msg["op"] == "advertise":
                channels.update({c["topic"]: c["id"] for c in msg["channels"]})
        assert {"/sensor", "/control", "/events", "/setpoint", "/gains"} <= set(channels)
        subs = [{"id": 7, "channelId": channels["/control"]}]
        subs.append({"id": 8, "channelId": channels["/gains"]})
        ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

        def take() -> None:
            data = ws.recv(timeout=10)
            if isinstance(data, bytes) and data[0] == 1:
                sub, _t = struct.unpack_from("<IQ", data, 1)
                assert sub in (7, 8)
                (rows if sub == 7 else gains).append(json.loads(data[13:]))

        deadline = time.monotonic() + 15
        while (len(rows) < 50 or rows[-1]["phase"] != "armed") and time.monotonic() < deadline:
            take()
        with tune.connect(path=sock) as c:
            k1 = [1.05 * v for v in c.get()["gains"]["k"]]  # S1's LQR, a little stiffer
            tick = c.set(k=k1)
            with pytest.raises(tune.TuneRefused):
                c.set(rho=0.5)  # S1 runs LQR, which has no rho
        while len(gains) < 2 and time.monotonic() < deadline:
            take()
    h.communicate(timeout=60)
    server.stop()
    assert h.returncode == 0
    assert len(rows) >= 50
    assert {"tick", "phase", "estimate", "u_nm", "duty"} <= set(rows[0])
    ticks = [r["tick"] for r in rows]
    assert ticks == sorted(ticks)
    assert [g["status"] for g in gains] == ["applied", "refused"], gains
    assert gains[0]["tick"] == tick and gains[0]["new"]["k"] == k1
    assert gains[1]["tick"] is None and "uses only k" in gains[1]["reason"], gains[1]
    assert gains[1]["new"] is None and gains[1]["old"]["k"] == k1


def test_a_second_ctrl_c_forces_the_exit_after_a_disarm(tmp_path: Path) -> None:
    """The robot stops answering (SIGSTOP), so the host's safe stop waits for a confirmation
    that cannot come; a second SIGINT ends the host at once. The disarms it sent reach the
    robot when it resumes: it is disarmed by the host, not by its watchdog."""
    server = realtime_robot(tmp_path, "--watchdog-ticks", "200")
    log_path = tmp_path / "run.mcap"
    h = twmr_run("s1", *RATE, *LT, "--serial", server.device, "--log", str(log_path))
    wait_armed(log_path, h)
    time.sleep(0.5)
    os.kill(server.proc.pid, signal.SIGSTOP)
    try:
        h.send_signal(signal.SIGINT)
        time.sleep(0.05)
        h.send_signal(signal.SIGINT)
        out, err = h.communicate(timeout=10)
    finally:
        os.kill(server.proc.pid, signal.SIGCONT)
    assert h.returncode == 130, err
    assert "forced exit" in err
    assert "Traceback" not in err
    time.sleep(0.5)
    rec = server.stop()
    released = rec["meta"]["released_at"]
    assert first_not_armed_after(rec, released) is not None
    assert not np.any(rec["status"] & FAILSAFE_ACTIVE)


def robot_params(device: str, *extra: str) -> subprocess.CompletedProcess[str]:
    """``twmr robot params s1`` at the test rate against ``device``, in a subprocess."""
    cmd = [sys.executable, "-m", "twmr.cli", "robot", "params", "s1", *RATE, "--serial", device]
    return subprocess.run([*cmd, *extra], capture_output=True, text=True, timeout=60)


def test_robot_params_lists_what_the_mcu_holds(tmp_path: Path) -> None:
    """``twmr robot params`` reads every parameter from the robot: values it was started with,
    not the defaults, each with its range."""

    server = realtime_robot(tmp_path, "--watchdog-ticks", "77", failsafe="brake")
    out = robot_params(server.device)
    rec = server.stop()
    assert out.returncode == 0, out.stderr
    rows = {line.split()[0]: line.split()[1] for line in out.stdout.splitlines()[1:] if line}
    assert rows["watchdog_ticks"] == "77"
    assert rows["failsafe_mode"] == "brake"
    assert rows["tick_rate_hz"] == "200"
    assert "1 ..= 60000 ticks" in out.stdout
    assert not np.any(rec["status"] & ARMED)


def test_robot_params_over_slcan_on_a_node_at_another_base_id(tmp_path: Path) -> None:
    """Over slcan the parameters are read from the node at ``--can-base-id`` (it used to ask
    the default node 0x100 whatever the flag said, and got no answer)."""
    server = Server(
        tmp_path,
        "s1",
        *RATE,
        "--mode",
        "realtime",
        "--link",
        "slcan",
        "--can-base-id",
        "0x230",
        "--watchdog-ticks",
        "66",
        "--duration-s",
        "120",
    )
    cmd = [sys.executable, "-m", "twmr.cli", "robot", "params", "s1", *RATE]
    out = subprocess.run(
        [*cmd, "--slcan", server.device, "--can-base-id", "0x230"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    server.stop()
    assert out.returncode == 0, out.stderr
    rows = {line.split()[0]: line.split()[1] for line in out.stdout.splitlines()[1:] if line}
    assert rows["watchdog_ticks"] == "66"


def test_robot_params_save_then_run_applies_the_robot_files_mcu_table(tmp_path: Path) -> None:
    """``--save`` writes the MCU's values into the robot file's ``[mcu]`` table (the file still
    loads); ``twmr run --robot FILE`` sets them on the next robot before arming."""

    from twmr import protocol, robotfile

    robot_file = tmp_path / "robot.toml"
    assert cli.main(["init-robot", str(robot_file)]) == 0
    server = realtime_robot(tmp_path, "--watchdog-ticks", "77", failsafe="brake")
    out = robot_params(server.device, "--save", str(robot_file))
    server.stop()
    assert out.returncode == 0, out.stderr
    mcu = robotfile.read(robot_file)["mcu"]
    assert mcu["watchdog_ticks"] == 77
    assert mcu["failsafe_mode"] == protocol.FAILSAFE_MODES["brake"]
    assert mcu["tick_rate_hz"] == 200
    # a fresh robot with the default watchdog (50) gets the file's 77 before arming
    fresh = realtime_robot(tmp_path)
    log_path = tmp_path / "run.mcap"
    h = twmr_run(
        "s1",
        *RATE,
        *LT,
        "--robot",
        str(robot_file),
        "--serial",
        fresh.device,
        "--log",
        str(log_path),
        "--duration-s",
        "0.5",
    )
    _, err = h.communicate(timeout=60)
    fresh.stop()
    assert h.returncode == 0, err
    replies = [
        m["message"]
        for m in read_mcap(log_path)["topics"]["/messages"]
        if m["direction"] == "rx" and m["message"]["type"] == "param_value"
    ]
    wd = protocol.PARAMS["watchdog_ticks"].id
    assert any(r["id"] == wd and r["value"] == 77 and r["status"] == 0 for r in replies)

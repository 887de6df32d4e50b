"""``twmr run --teleop`` on a real pseudo-terminal, its controlling terminal: on every way
out (the end, ``q``, Ctrl-C typed, SIGTERM, an exception in the loop, link loss, SIGHUP) the
run stops safely and the terminal's mode is given back exactly as it was; and what is refused
before anything is connected (no terminal, a missing gamepad, no evdev).

The runs are short: a 200 Hz robot (``period_s = 0.005``) with a 0.3 s calibration window,
paced in real time because a person drives it."""

from __future__ import annotations

import fcntl
import os
import signal
import struct
import subprocess
import sys
import termios
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from twmr import cli, host
from vr_helpers import Server, read_mcap

#: runs a robot against a real-time clock, or waits on one (the `realtime` marker, conftest.py)
pytestmark = pytest.mark.realtime

FAST = ["--set", "period_s=0.005", "--set", "robot.imu.calibration_s=0.3"]


def _controlling_tty() -> None:  # in the child, before exec
    os.setsid()
    fcntl.ioctl(0, termios.TIOCSCTTY, 0)


class PtyRun:
    """``twmr run ARGS`` with a new pty as its stdin, stdout, stderr and controlling
    terminal; the output is read by a thread so the child never blocks on it."""

    def __init__(self, *args: str) -> None:
        self.master, self.slave = os.openpty()
        fcntl.ioctl(self.slave, termios.TIOCSWINSZ, struct.pack("HHHH", 30, 120, 0, 0))
        self.before = termios.tcgetattr(self.slave)
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "twmr.cli", "run", *args],
            stdin=self.slave,
            stdout=self.slave,
            stderr=self.slave,
            preexec_fn=_controlling_tty,
        )
        self.out = b""
        self._lock = threading.Lock()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        while True:
            try:
                data = os.read(self.master, 4096)
            except OSError:
                return
            if not data:
                return
            with self._lock:
                self.out += data

    def text(self) -> str:
        with self._lock:
            return self.out.decode(errors="replace")

    def wait_for(self, what: str, timeout_s: float = 20.0) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if what in self.text():
                return
            assert self.proc.poll() is None, self.text()
            time.sleep(0.02)
        raise AssertionError(f"no {what!r} within {timeout_s} s:\n{self.text()}")

    def type(self, data: bytes) -> None:
        os.write(self.master, data)

    def finish(self, timeout_s: float = 30.0) -> int:
        rc = self.proc.wait(timeout=timeout_s)
        time.sleep(0.05)
        return rc

    def after(self) -> list:
        return termios.tcgetattr(self.slave)

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
        for fd in (self.master, self.slave):
            try:
                os.close(fd)
            except OSError:
                pass


def _stop(log: Path) -> dict:
    return read_mcap(log)["metadata"]["twmr.stop"]


@pytest.mark.parametrize(
    "how,status,reason",
    [
        ("end", 0, "end"),
        ("q", 0, "end"),
        ("ctrl-c", 130, "sigint"),
        ("sigterm", 130, "sigterm"),
        ("exception", 1, "exception"),
    ],
)
def test_every_way_out_stops_safely_and_gives_the_terminal_back(
    how: str, status: int, reason: str, tmp_path: Path
) -> None:
    log = tmp_path / "run.mcap"
    extra = {"end": ["--duration-s", "0.4"], "exception": ["--test-raise-at-tick", "40"]}
    run = PtyRun("s1", *FAST, "--teleop", "--log", str(log), *extra.get(how, []))
    try:
        run.wait_for("armed at tick")
        if how in ("q", "ctrl-c", "sigterm"):
            time.sleep(0.2)
            assert not run.after()[3] & termios.ECHO  # the teleop holds the terminal
        if how == "q":
            run.type(b"q")
        elif how == "ctrl-c":
            run.type(b"\x03")  # the line discipline turns it into SIGINT (ISIG is kept)
        elif how == "sigterm":
            run.proc.send_signal(signal.SIGTERM)
        assert run.finish() == status, run.text()
        assert run.after() == run.before, "the terminal's mode was not given back"
        stop = _stop(log)
        assert stop["reason"] == reason and stop["disarm_confirmed"] == "true", stop
        if how == "q":
            assert stop["message"] == "stopped by the operator (q)"
    finally:
        run.close()


def test_link_loss_gives_the_terminal_back(tmp_path: Path) -> None:
    server = Server(
        tmp_path, "s1", *FAST[:2], "--mode", "realtime", "--failsafe", "coast", "--duration-s", "60"
    )
    log = tmp_path / "run.mcap"
    run = PtyRun(
        "s1", *FAST, "--serial", server.device, "--link-timeout-ticks", "20", "--teleop",
        "--log", str(log),
    )  # fmt: skip
    try:
        run.wait_for("armed at tick")
        time.sleep(0.2)
        server.kill()
        assert run.finish() == 3, run.text()
        assert run.after() == run.before
        assert _stop(log)["reason"] == "link_lost"
    finally:
        run.close()
        server.kill()


def test_hangup_stops_the_run_safely(tmp_path: Path) -> None:
    log = tmp_path / "run.mcap"
    run = PtyRun("s1", *FAST, "--teleop", "--log", str(log))
    try:
        run.wait_for("armed at tick")
        os.close(run.master)  # the terminal goes away: SIGHUP to its session
        run.master = -1
        # printing to the hung-up terminal fails (EIO): that must not turn the safe stop into
        # the exception path or leave the log unfinished
        assert run.finish() == 130
        stop = _stop(log)
        assert stop["reason"] == "sigterm", stop
        assert "SIGHUP" in stop["message"] and stop["disarm_confirmed"] == "true"
    finally:
        run.close()


def test_the_forced_exit_gives_the_terminal_back_too(monkeypatch: pytest.MonkeyPatch) -> None:
    """A second Ctrl-C leaves through ``os._exit``, past every ``finally``: the drivers are
    closed on that path too."""
    from twmr import scenario
    from twmr._core import VirtualRobot

    sc = scenario.robot_scenario(scenario.load("s1"))
    closed: list[bool] = []

    class Driver:
        poll_every_s = 0.0

        def poll(self, h: object, now_ns: int) -> None: ...

        def status(self) -> str:
            return ""

        def close(self) -> None:
            closed.append(True)

    fh = host.FieldHost(sc, host.InProcessPort(VirtualRobot(sc.to_json())), drivers=[Driver()])

    class Exited(Exception):
        pass

    def fake_exit(code: int) -> None:
        raise Exited(code)

    monkeypatch.setattr(os, "_exit", fake_exit)
    fh._on_signal(signal.SIGINT, None)
    assert not closed
    with pytest.raises(Exited):
        fh._on_signal(signal.SIGINT, None)
    assert closed == [True]


# ---------------------------------------------------------------- refused before connecting


def _refused(capsys: pytest.CaptureFixture[str], tmp_path: Path, *args: str) -> str:
    log = tmp_path / "never.mcap"
    rc = cli.main(["run", "s1", "--log", str(log), *args])
    err = capsys.readouterr().err
    assert rc == 2, err
    assert not log.exists(), "a refused run wrote its log"
    return err


def test_teleop_without_a_terminal_is_refused(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    r, w = os.pipe()
    with os.fdopen(r, "rb") as pipe:
        monkeypatch.setattr(sys, "stdin", pipe)
        err = _refused(capsys, tmp_path, "--teleop")
    os.close(w)
    assert "--teleop reads keys from the terminal, but stdin is not a terminal" in err


def test_a_missing_gamepad_is_refused(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    err = _refused(capsys, tmp_path, "--gamepad", str(tmp_path / "event99"))
    assert "no such device" in err and "event99" in err


def test_gamepad_without_evdev_names_the_extra(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setitem(sys.modules, "evdev", None)
    err = _refused(capsys, tmp_path, "--gamepad")
    assert 'pip install "twmr[gamepad]"' in err


def test_teleop_idle_must_be_a_time(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    err = _refused(capsys, tmp_path, "--teleop-idle-s", "-1")
    assert "--teleop-idle-s -1" in err


def test_vrobot_record_needs_the_in_process_robot(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    err = _refused(capsys, tmp_path, "--serial", "/dev/null", "--vrobot-record", "x.mcap")
    assert "--vrobot-record: only the in-process virtual robot" in err


def test_a_setpoint_before_arming_is_logged_and_dropped(tmp_path: Path) -> None:
    """A setpoint given before the robot is armed lands on ``/setpoint`` (with the newest tick
    seen) and is dropped, with one warning; the robot arms at rest."""
    from twmr import runlog, scenario
    from twmr._core import VirtualRobot

    sc = scenario.robot_scenario(
        scenario.load("s1", ["period_s=0.005", "robot.imu.calibration_s=0.3"])
    )
    log = tmp_path / "sp.mcap"
    fh = host.FieldHost(
        sc, host.InProcessPort(VirtualRobot(sc.to_json())), {"run_ticks": 200}, log_path=log
    )
    assert fh.connect() is not None
    fh.set_velocity(0.25, 0.0)
    with pytest.raises(host.SetpointError, match="finite"):
        fh.set_velocity(float("nan"), 0.0)
    with pytest.raises(host.SetpointError, match="yaw loop is off"):
        fh.set_velocity(0.1, 0.5)
    res = fh.run()
    assert res.exit_status == 0
    lg = runlog.read_log(log)
    assert list(lg.setpoint["v_mps"]) == [0.25] and list(lg.setpoint["omega_radps"]) == [0.0]
    first_sensor_tick = int(lg.sensor["tick"][0])
    assert int(lg.setpoint["tick"][0]) == first_sensor_tick  # after connect's first sensor
    dropped = [(lv, t) for lv, t in res.events if "dropped" in t]
    # held until the first step of the loop, at the calibration's end, then dropped there
    assert len(dropped) == 1 and dropped[0][0] == 3, dropped
    assert "not armed (phase arming)" in dropped[0][1]
    assert np.all(lg.control["x_ref"][:, 1] == 0.0)  # no speed reference: it never applied

"""Teleoperation as a person would do it: ``twmr run square --teleop`` against the in-process
virtual robot (the firmware on the SIL plant, which turns), in a terminal that tmux draws.
The keys go in with ``tmux send-keys``, the screen comes back with ``tmux capture-pane``, and
the run's own record says what the robot did.

The robot is the square preset's (the heading loop on, DC motors, modelled sensors) at 200 Hz
with a 0.3 s calibration window, paced in real time. tmux is installed by ``scripts/test.sh``
under CI; its absence is a failure, not a skip.
"""

from __future__ import annotations

import os
import shlex
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from twmr import runlog, vrobot

#: runs a robot against a real-time clock, or waits on one (the `realtime` marker, conftest.py)
pytestmark = pytest.mark.realtime

PERIOD_S = 0.005


class Tmux:
    """One detached tmux session on a private server (its own socket)."""

    def __init__(self, tmp: Path, command: str) -> None:
        assert shutil.which("tmux"), "tmux is needed (scripts/test.sh installs it under CI)"
        self.sock = str(tmp / "tmux.sock")
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(p for p in sys.path if p)
        env.pop("TMUX", None)
        subprocess.run(
            ["tmux", "-S", self.sock, "-f", "/dev/null", "new-session", "-d", "-x", "120",
             "-y", "30", "-s", "teleop", command],
            check=True, env=env, cwd=tmp,
        )  # fmt: skip

    def keys(self, *keys: str) -> None:
        subprocess.run(["tmux", "-S", self.sock, "send-keys", "-t", "teleop", *keys], check=True)

    def screen(self) -> str:
        out = subprocess.run(
            ["tmux", "-S", self.sock, "capture-pane", "-p", "-t", "teleop"],
            check=True,
            capture_output=True,
            text=True,
        )
        return out.stdout

    def wait_for(self, text: str, timeout_s: float = 30.0) -> str:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            screen = self.screen()
            if text in screen:
                return screen
            time.sleep(0.05)
        raise AssertionError(f"{text!r} not on the screen within {timeout_s} s:\n{self.screen()}")

    def kill(self) -> None:
        subprocess.run(["tmux", "-S", self.sock, "kill-server"], capture_output=True)


def _phase_ticks(lg: runlog.RunLog) -> list[tuple[tuple[float, float], int]]:
    """Each change of the setpoint given: ``((v, w), robot tick it was given after)``."""
    out: list[tuple[tuple[float, float], int]] = []
    sp = lg.setpoint
    for v, w, tick in zip(sp["v_mps"], sp["omega_radps"], sp["tick"], strict=True):
        val = (round(float(v), 9), round(float(w), 9))
        if not out or out[-1][0] != val:
            out.append((val, int(tick)))
    return out


def test_keys_drive_the_robot_space_stops_it_and_the_terminal_comes_back(tmp_path: Path) -> None:
    log, rec = tmp_path / "teleop.mcap", tmp_path / "truth.mcap"
    run = [
        sys.executable, "-m", "twmr.cli", "run", "square", "--teleop",
        "--set", f"period_s={PERIOD_S}", "--set", "robot.imu.calibration_s=0.3",
        "--log", str(log), "--vrobot-record", str(rec),
    ]  # fmt: skip
    # after the run, in the same terminal: the exit status, the terminal's echo and canonical
    # flags as stty reports them, then cat, which shows whether what is typed is echoed
    after = "echo EXIT=$?; stty -a | tr ' ;' '\\n\\n' | grep -E '^-?(echo|icanon)$' | tr '\\n' ' '"
    command = f"{shlex.join(run)}; {after}; echo; echo TTY-CHECK; exec cat"
    tm = Tmux(tmp_path, f"sh -c {shlex.quote(command)}")
    try:
        tm.wait_for("armed at tick")
        tm.wait_for("keys +0.00 +0.00")  # the status line, in the driving view
        tm.keys("Up", "Up", "w", "Up")  # 4 x 0.05 m/s
        time.sleep(3.0)
        screen = tm.screen()
        assert "set +0.20 m/s +0.00 rad/s" in screen and "keys +0.20 +0.00" in screen, screen
        tm.keys("Left", "a")  # 2 x 0.25 rad/s, to the left
        time.sleep(2.0)
        tm.wait_for("set +0.20 m/s +0.50 rad/s")
        tm.keys("Right", "Right", "d", "Right")  # 4 x -0.25 rad/s: now to the right
        time.sleep(2.0)
        tm.wait_for("set +0.20 m/s -0.50 rad/s")
        tm.keys("Space")  # stop at once
        time.sleep(3.5)
        screen = tm.wait_for("set +0.00 m/s +0.00 rad/s")
        tm.keys("q")  # the normal end of the run
        screen = tm.wait_for("TTY-CHECK")
        assert "EXIT=0" in screen, screen
        assert "stopped by the operator (q)" in screen
        # the terminal was given back: echo and canonical mode on again, and typing echoes
        flags = next(line for line in screen.splitlines() if "icanon" in line).split()
        assert "echo" in flags and "icanon" in flags and "-echo" not in flags, flags
        tm.keys("typed-back", "Enter")
        lines = tm.wait_for("typed-back").splitlines()
        deadline = time.monotonic() + 5
        while sum("typed-back" in ln for ln in lines) < 2 and time.monotonic() < deadline:
            time.sleep(0.05)
            lines = tm.screen().splitlines()
        assert sum("typed-back" in ln for ln in lines) == 2, lines  # echoed, then cat's copy
    finally:
        tm.kill()

    # ---- the record: the setpoints followed the keys, and the robot followed them
    lg = runlog.read_log(log)
    changes = _phase_ticks(lg)
    values = [v for v, _ in changes]
    allowed = {(round(0.05 * i, 9), round(0.25 * j, 9)) for i in range(5) for j in range(-2, 3)}
    assert set(values) <= allowed, values
    marks = [(0.2, 0.0), (0.2, 0.5), (0.2, -0.5), (0.0, 0.0)]
    at = []
    for m in marks:  # in this order, each after the one before
        k = values.index(m, at[-1][0] + 1 if at else 0)
        at.append((k, changes[k][1]))
    t_up, t_left, t_right, t_stop = (tick for _, tick in at)
    truth = vrobot.read_record(rec)
    assert truth["meta"]["fallen_at"] is None
    tick = truth["tick"].astype(np.int64)
    psi, x_w, y_w = truth["yaw"][:, 0], truth["yaw"][:, 2], truth["yaw"][:, 3]
    v, theta = truth["states"][:, 1], truth["states"][:, 2]

    def at_tick(a: np.ndarray, t: int) -> float:
        return float(a[np.searchsorted(tick, t)])

    armed = tick >= truth["meta"]["released_at"]
    assert np.max(np.abs(theta[armed])) < 0.2  # balanced throughout
    # forward after Up: about 0.2 m/s x 3 s, straight ahead (the heading held)
    travel = np.hypot(at_tick(x_w, t_left) - at_tick(x_w, t_up), at_tick(y_w, t_left))
    assert 0.25 < travel < 0.7, travel
    assert abs(at_tick(psi, t_left)) < 0.05
    # Left turns the robot counter-clockwise, Right clockwise
    assert at_tick(psi, t_right) - at_tick(psi, t_left) > 0.4
    half = int(round(0.5 / PERIOD_S))  # after the yaw rate has reversed
    assert at_tick(psi, t_stop) - at_tick(psi, t_right + half) < -0.4
    # space: the robot comes to rest (and stays up) before q
    last = tick > tick[-1] - int(round(0.7 / PERIOD_S))
    assert np.max(np.abs(v[last])) < 0.05, np.max(np.abs(v[last]))
    stop = lg.metadata["twmr.stop"]
    assert stop["reason"] == "end" and stop["disarm_confirmed"] == "true"

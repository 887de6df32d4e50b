"""The virtual robot's real-time ticker in Rust (``twmr._core.RealtimeRunner``, behind
``twmr virtual-robot --mode realtime``): it keeps the rate in the sense of counts, counts the
deadlines it misses when starved, stops on SIGTERM/SIGINT with its record written, drops
output nobody reads instead of stalling, and lends the robot while it runs.

No timing is asserted (this VM is noisy): the rate checks compare deadlines served + missed
with the wall time the test itself measured, within 20 %.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from twmr import _core, scenario, vrobot
from twmr.link import open_pty

#: runs a robot against a real-time clock, or waits on one (the `realtime` marker, conftest.py)
pytestmark = pytest.mark.realtime

RATE_HZ = 1000.0  # S1 runs at 1 kHz
TOLERANCE = 0.2


def robot_json() -> str:
    return scenario.robot_scenario(scenario.load("s1")).to_json()


def hello_frame(nonce: int = 0x1234) -> bytes:
    hello = {
        "type": "hello",
        "protocol_version": _core.PROTOCOL_VERSION,
        "schema_hash": _core.SCHEMA_HASH,
        "nonce": nonce,
    }
    return _core.encode_frame(hello, 0)


def check_rate(served: int, missed: int, wall_s: float) -> None:
    """Deadlines served + missed against the wall time they spanned, within 20 %."""
    expected = wall_s * RATE_HZ
    assert abs(served + missed - expected) <= TOLERANCE * expected, (served, missed, wall_s)


@pytest.mark.parametrize("ticker", ["rust", "python"])
def test_deadlines_served_and_missed_follow_the_wall_clock(ticker: str, tmp_path: Path) -> None:
    """In process: serve in real time until a SIGTERM 1.5 s after the pty is announced; the
    deadlines served and missed add up to the wall time at 1 kHz, and the robot ran one tick
    per deadline served."""
    started: list[float] = []

    def announce(line: str) -> None:
        started.append(time.monotonic())

    timer = threading.Timer(1.5, os.kill, (os.getpid(), signal.SIGTERM))
    timer.start()
    try:
        res = vrobot.serve(
            scenario.load("s1"),
            mode="realtime",
            ticker=ticker,
            announce=announce,
            record_path=tmp_path / "vr.npz",
        )
    finally:
        timer.cancel()
    wall = time.monotonic() - started[0]
    assert res.reason == "SIGTERM"
    assert res.ticker_kind == ticker
    st = res.ticker
    assert st is not None
    assert st.count == res.ticks
    check_rate(st.count, st.missed, wall)
    assert 0.0 <= st.lateness_p50_s <= st.lateness_p99_s <= st.lateness_max_s
    meta = vrobot.read_record(tmp_path / "vr.npz")["meta"]
    assert (meta["ticker"], meta["ticks_served"], meta["ticks_missed"]) == (
        ticker,
        st.count,
        st.missed,
    )
    every = st.count + st.missed
    assert meta["missed_per_1e5"] == pytest.approx(st.missed / every * 1e5)
    assert meta["lateness_p99_us"] == pytest.approx(st.lateness_p99_s * 1e6)
    if ticker == "rust":
        assert res.runner is not None and res.runner["sched"] == "SCHED_OTHER"
        assert meta["ticker_sched"] == "SCHED_OTHER"


def _server(tmp: Path, *args: str) -> tuple[subprocess.Popen[str], float]:
    """``twmr virtual-robot s1 --mode realtime ...`` in a subprocess; returns it and the time
    its pty was announced."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "twmr.cli", "virtual-robot", "s1", "--mode", "realtime", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        stdin=subprocess.DEVNULL,
        text=True,
        cwd=tmp,
    )
    assert proc.stdout is not None
    line = proc.stdout.readline().split()
    assert len(line) == 2, proc.communicate()
    return proc, time.monotonic()


def test_a_starved_runner_counts_the_deadlines_it_missed(tmp_path: Path) -> None:
    """SIGSTOP the server for 0.4 s (a VM stall, or a host process hogging the CPU): no tick
    can run meanwhile, so at least the deadlines of most of that time are counted missed, and
    served + missed still follow the wall clock (the runner skipped ahead rather than
    bursting)."""
    rec = tmp_path / "vr.mcap"
    proc, t0 = _server(tmp_path, "--record", str(rec))
    time.sleep(0.4)
    proc.send_signal(signal.SIGSTOP)
    time.sleep(0.4)
    proc.send_signal(signal.SIGCONT)
    time.sleep(0.4)
    proc.send_signal(signal.SIGTERM)
    wall = time.monotonic() - t0
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    meta = vrobot.read_record(rec)["meta"]
    assert meta["stopped_by"] == "SIGTERM"
    served, missed = meta["ticks_served"], meta["ticks_missed"]
    # 400 deadlines passed while stopped; all but the one served on resuming were missed (the
    # stop itself takes effect within a scheduling quantum: half of them is a safe bound)
    assert missed >= 200, (served, missed)
    check_rate(served, missed, wall)
    # the lateness of the tick served on resuming is under a period: it skipped, not queued
    assert meta["lateness_max_us"] < 1000.0
    assert "ticker: rust, " in err and "missed" in err


@pytest.mark.parametrize(
    "link,sig", [("serial", signal.SIGINT), ("slcan", signal.SIGTERM)], ids=["serial", "slcan"]
)
def test_a_signal_stops_the_runner_and_the_record_is_written(
    link: str, sig: signal.Signals, tmp_path: Path
) -> None:
    rec = tmp_path / "vr.npz"
    proc, _ = _server(tmp_path, "--link", link, "--record", str(rec))
    time.sleep(0.5)
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err
    r = vrobot.read_record(rec)
    n = len(r["tick"])
    assert n > 0 and np.array_equal(r["tick"], np.arange(n))
    assert r["meta"]["stopped_by"] == sig.name
    assert r["meta"]["link"] == link
    # the robot ran one tick per deadline the runner served
    assert r["meta"]["ticks_served"] == n
    assert f"stopped after {n} ticks ({sig.name})" in out
    assert err.startswith("ticker: rust, ")


def test_max_ticks_ends_the_run_with_exactly_that_many_ticks(tmp_path: Path) -> None:
    res = vrobot.serve(scenario.load("s1"), mode="realtime", max_ticks=300, announce=lambda _: None)
    assert (res.reason, res.ticks) == ("max_ticks", 300)
    assert res.ticker is not None and res.ticker.count == 300


def test_output_nobody_reads_is_dropped_and_the_robot_does_not_stall() -> None:
    """A host says hello and never reads: the robot's sensor stream fills the pty, the runner
    flushes the follower's queue and keeps ticking."""
    robot = _core.VirtualRobot(robot_json(), lockstep=False)
    with open_pty() as pty:
        os.write(pty.follower_fd, hello_frame())  # what a client writes arrives at the master
        runner = _core.RealtimeRunner(robot, pty.master_fd, pty.follower_fd, max_ticks=1000)
        while not runner.wait(0.05):
            pass
        st = runner.stop()
    assert (st["reason"], st["count"], robot.ticks) == ("max_ticks", 1000, 1000)
    assert st["bytes_in"] == len(hello_frame())
    # a 56 B sensor a tick for 1000 ticks does not fit a pty's buffer (about 20 kB here)
    assert st["flushes"] >= 1, st


def test_the_robot_is_lent_while_the_runner_runs_and_handed_back() -> None:
    robot = _core.VirtualRobot(robot_json(), lockstep=False)
    with open_pty() as pty:
        runner = _core.RealtimeRunner(robot, pty.master_fd, pty.follower_fd)
        with pytest.raises(RuntimeError, match="RealtimeRunner"):
            robot.tick(b"")
        with pytest.raises(RuntimeError, match="RealtimeRunner"):
            robot.truth()
        with pytest.raises(RuntimeError, match="RealtimeRunner"):
            _core.RealtimeRunner(robot, pty.master_fd)  # it is lent already
        assert not runner.finished
        assert not runner.wait(0.02)
        st = runner.stop()
        assert runner.finished and runner.wait(0.0)
        assert runner.stop() is st  # idempotent: the same dict
    assert st["reason"] == "stopped" and st["error"] is None
    assert robot.ticks == st["count"] == len(robot.truth()["tick"])
    robot.tick(b"")  # the robot is usable again
    assert robot.ticks == st["count"] + 1


def test_an_io_error_stops_the_runner_and_says_so() -> None:
    robot = _core.VirtualRobot(robot_json(), lockstep=False)
    r, w = os.pipe()
    try:
        runner = _core.RealtimeRunner(robot, w)  # a pipe's write end cannot be read
        assert runner.wait(20.0)
        st = runner.stop()
    finally:
        os.close(r)
        os.close(w)
    assert st["reason"] == "error" and "I/O error on the pty" in st["error"]
    assert robot.ticks == 0


def test_bad_runner_arguments_are_refused_and_the_robot_kept() -> None:
    robot = _core.VirtualRobot(robot_json(), lockstep=False)
    with open_pty() as pty:
        for kwargs, err in [
            ({"link": "usb"}, ValueError),
            ({"spin_margin_s": -1.0}, ValueError),
            ({"spin_margin_s": float("nan")}, ValueError),
            ({"window": 0}, ValueError),
            ({"rt_priority": 0}, ValueError),
            ({"rt_priority": 100}, ValueError),
            ({"follower_fd": 10_000}, OSError),
        ]:
            with pytest.raises(err):
                _core.RealtimeRunner(robot, pty.master_fd, **kwargs)
        with pytest.raises(OSError):
            _core.RealtimeRunner(robot, 10_000)
    assert robot.ticks == 0  # still the caller's
    sc = scenario.load("s1")
    with pytest.raises(ValueError, match="ticker 'c'"):
        vrobot.serve(sc, mode="realtime", ticker="c")
    with pytest.raises(ValueError, match="Rust real-time ticker only"):
        vrobot.serve(sc, mode="realtime", ticker="python", rt_priority=10)
    with pytest.raises(ValueError, match=r"lock_memory \(--lock-memory\): applies to the Rust"):
        vrobot.serve(sc, mode="lockstep", lock_memory=True)
    with pytest.raises(ValueError, match=r"rt_priority \(--rt-priority\) = 0"):
        vrobot.serve(sc, mode="realtime", rt_priority=0)


def test_real_time_scheduling_is_tried_and_what_ran_is_reported(tmp_path: Path) -> None:
    """``--rt-priority``, ``--lock-memory``: SCHED_FIFO and mlockall when permitted, else normal
    scheduling; the line on stderr and the record say which, and the run is the same either
    way. (In a subprocess: mlockall is the whole process's.)"""
    rec = tmp_path / "vr.npz"
    args = ["--max-ticks", "200", "--rt-priority", "5", "--lock-memory", "--record", str(rec)]
    proc, _ = _server(tmp_path, *args)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    meta = vrobot.read_record(rec)["meta"]
    sched = meta["ticker_sched"]
    assert sched.startswith(("SCHED_FIFO 5", "SCHED_OTHER (SCHED_FIFO 5 refused")), sched
    assert "mlockall" in sched
    assert err.rstrip().endswith(sched)
    assert (meta["stopped_by"], meta["ticks_served"]) == ("max_ticks", 200)

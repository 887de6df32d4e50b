"""Live velocity setpoints through the field host, against the in-process virtual robot (the
real firmware on the SIL plant, DC motors and modelled sensors):

- ``FieldHost.set_velocity`` called from another thread moves the robot at the commanded
  speed, within the shaping of the robot's limits;
- the setpoint applies at the tick after it was given, with that tick's time: the speed
  reference the host logs equals an independent pure-Python reproduction of the documented
  shaper (``Shaper::step`` in ``ismc_core::reference``: rate limit, jerk limit, the
  ``sqrt(2 j |e|)`` braking rate, the deadman) fed with the logged setpoints;
- the deadman: setpoints stop mid-drive, the robot ramps to rest and keeps balancing;
- ``twmr replay`` is bit-exact on a log with setpoints, and not without them;
- ``twmr run --setpoints FILE``: a script drives the robot; a bad file is refused before
  anything is connected.
"""

from __future__ import annotations

import math
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from twmr import cli, host, replay, runlog, scenario
from twmr._core import VirtualRobot

#: runs a robot against a real-time clock, or waits on one (the `realtime` marker, conftest.py)
pytestmark = pytest.mark.realtime

FAST = ["period_s=0.005", "robot.imu.calibration_s=0.3", "plant.initial_state=[0.0, 0.0, 0.0, 0.0]"]
PERIOD_S = 0.005


def _scenario(*extra: str) -> scenario.Scenario:
    return scenario.robot_scenario(scenario.load("s1", [*FAST, *extra]))


class Timed:
    """A driver giving ``v`` [m/s] on every tick whose loop time is within ``[t0, t1]``."""

    poll_every_s = 0.0

    def __init__(self, v: float, t0: float, t1: float) -> None:
        self.v, self.t0, self.t1 = v, t0, t1

    def poll(self, h: host.FieldHost, now_ns: int) -> None:
        s = h.session
        t_next = s.loop_time_s + s.period_s
        if s.phase == "armed" and self.t0 <= t_next <= self.t1 + 1e-9:
            h.set_velocity(self.v, 0.0)

    def status(self) -> str:
        return ""

    def close(self) -> None:
        pass


def _run(sc: scenario.Scenario, seconds: float, log: Path, drivers: list, realtime: bool = False):
    robot = VirtualRobot(sc.to_json())
    fh = host.FieldHost(
        sc,
        host.InProcessPort(robot, realtime=realtime),
        {"run_ticks": int(round(seconds / sc.period_s))},
        log_path=log,
        on_event=lambda level, text: None,
        drivers=drivers,
    )
    assert fh.connect() is not None
    return fh, fh.run(), robot


# ---------------------------------------------------------------- the oracle


def shaper_step(s: list[float], target: float, rate_max: float, jerk_max: float, dt: float):
    """One tick of the documented shaper (``value``, ``rate``, ``integral``)."""
    value, rate, integral = s
    e = target - value
    dj = jerk_max * dt
    djt = dj * dt
    if abs(e) <= djt and abs(e - rate * dt) <= djt and abs(rate) <= dj:
        value, rate = target, 0.0
    else:
        want = math.sqrt(2.0 * jerk_max * abs(e))
        want = math.copysign(min(want, rate_max), e) if e != 0 else 0.0
        rate += max(-dj, min(dj, want - rate))
        value += rate * dt
    integral += value * dt
    s[:] = [value, rate, integral]


def oracle_speed_ref(lg: runlog.RunLog, limits: dict) -> tuple[np.ndarray, np.ndarray]:
    """The speed reference of every armed-phase tick, from the logged setpoints: each applies
    at the tick after the one it was given after, at that tick's loop time."""
    c = lg.control
    ticks = c["tick"].astype(np.int64)
    t_s = c["t_s"]
    given = {}
    for tick, v in zip(lg.setpoint["tick"], lg.setpoint["v_mps"], strict=True):
        given[int(tick) + 1] = float(v)  # a later one given before the same tick replaces it
    rows = np.flatnonzero(c["phase"] == "armed")
    s = [0.0, 0.0, 0.0]
    target, last, active = 0.0, 0.0, False
    out = []
    for k in rows:
        t = float(t_s[k])
        v = given.get(int(ticks[k]))
        if v is not None:
            target = max(-limits["max_speed_mps"], min(limits["max_speed_mps"], v))
            last, active = t, True
        if active:
            if t - last >= limits["deadman_s"]:
                target = 0.0
            shaper_step(s, target, limits["max_accel_mps2"], limits["max_jerk_mps3"], PERIOD_S)
        out.append(s[0] if active else 0.0)
    return rows, np.asarray(out)


def _truth_at(robot: VirtualRobot, lg: runlog.RunLog) -> dict:
    """The plant's truth, with the time since arming of each robot tick."""
    tr = robot.truth()
    c = lg.control
    armed0 = int(c["tick"][np.flatnonzero(c["t_s"] > 0)[0]]) - 1  # the tick of t_s = 0
    tr["t_arm"] = (tr["tick"].astype(np.int64) - armed0) * PERIOD_S
    return tr


# ---------------------------------------------------------------- tests


def test_the_speed_reference_is_the_documented_shaper_of_the_setpoints_given(
    tmp_path: Path,
) -> None:
    sc = _scenario()
    log = tmp_path / "drive.mcap"
    fh, res, robot = _run(sc, 5.0, log, [Timed(0.3, 0.0, 2.0)])
    assert res.exit_status == 0, res.message
    lg = runlog.read_log(log)
    rows, want = oracle_speed_ref(lg, sc.config["reference"]["limits"])
    got = lg.control["x_ref"][rows, 1]
    assert np.max(np.abs(got - want)) < 1e-12
    # the shaped speed reaches 0.3 m/s (the discrete shaper overshoots it by 0.4 %: its
    # braking rate sqrt(2 j |e|) is the continuous one), then the deadman brings it back to 0
    assert 0.3 <= want.max() < 0.3 * 1.01 and want[-1] == 0.0


def test_deadman_setpoints_stop_the_robot_ramps_to_rest_and_keeps_balancing(
    tmp_path: Path,
) -> None:
    sc = _scenario()
    limits = sc.config["reference"]["limits"]
    log = tmp_path / "deadman.mcap"
    fh, res, robot = _run(sc, 9.5, log, [Timed(0.3, 0.0, 4.0)])
    assert res.exit_status == 0 and res.reason == "end", res.message  # armed throughout
    lg = runlog.read_log(log)
    tr = _truth_at(robot, lg)
    t, v, theta = tr["t_arm"], tr["states"][:, 1], tr["states"][:, 2]
    assert tr["fallen_at"] is None
    armed = t >= 0
    assert np.max(np.abs(theta[armed])) < 0.15  # balanced throughout (tilt limit 0.8 rad)
    cruise = (t > 3.0) & (t < 4.5)
    assert np.mean(v[cruise]) == pytest.approx(0.3, abs=0.02)
    # the last setpoint applies at t = 4.0; the deadman takes over at 4.5 s and the shaped
    # speed reaches 0 about 0.3/0.5 + 0.5/2 s later (rate and jerk limits); the robot, which
    # lags its reference, comes to rest within 3 s of that
    assert np.all(lg.control["x_ref"][lg.control["t_s"] > 5.5, 1] == 0.0)
    rest = t > 8.0
    assert np.max(np.abs(v[rest])) < 0.02
    x_ref = lg.control["x_ref"][lg.control["phase"] == "armed", 0]
    assert np.max(np.abs(np.diff(x_ref[-200:]))) < 1e-12  # the reference stands still
    stop_x = tr["states"][rest, 0]
    assert np.ptp(stop_x) < 0.02  # and so does the robot
    # the speed it travelled with is the reference the logs show
    rows, want = oracle_speed_ref(lg, limits)
    assert np.max(np.abs(lg.control["x_ref"][rows, 1] - want)) < 1e-12
    # twmr replay feeds the setpoints back: bit for bit; without them it is not
    rr = replay.replay_log(log)
    assert rr.bit_exact, rr.differences[:3]
    bare = runlog.read_log(log)
    bare.setpoint = {}
    assert not replay.replay_log(bare).bit_exact


def test_set_velocity_from_another_thread_moves_the_robot_at_the_commanded_speed(
    tmp_path: Path,
) -> None:
    """In real time (the paced in-process robot), a thread that is not the host loop's gives
    0.2 m/s every 0.1 s, as a program driving the robot would."""
    sc = _scenario()
    robot = VirtualRobot(sc.to_json())
    log = tmp_path / "thread.mcap"
    fh = host.FieldHost(
        sc,
        host.InProcessPort(robot, realtime=True),
        {"run_ticks": int(round(3.6 / PERIOD_S))},
        log_path=log,
        on_event=lambda level, text: None,
    )
    assert fh.connect() is not None
    stop = threading.Event()

    def program() -> None:
        while not stop.is_set():
            if fh.phase == "armed":  # a plain attribute: the session is the loop's own
                fh.set_velocity(0.2, 0.0)
            time.sleep(0.1)

    th = threading.Thread(target=program)
    th.start()
    try:
        res = fh.run()
    finally:
        stop.set()
        th.join()
    assert res.exit_status == 0, res.message
    lg = runlog.read_log(log)
    tr = _truth_at(robot, lg)
    t, v = tr["t_arm"], tr["states"][:, 1]
    cruise = (t > 2.5) & (t < 3.5)
    assert np.mean(v[cruise]) == pytest.approx(0.2, abs=0.02)
    # 0.2 m/s: about 0.3 m over the cruise, against the plant's own position
    x = tr["states"][:, 0]
    travelled = x[cruise][-1] - x[cruise][0]
    assert travelled == pytest.approx(0.2 * (t[cruise][-1] - t[cruise][0]), rel=0.15)
    assert len(lg.setpoint["v_mps"]) >= 20 and np.all(lg.setpoint["v_mps"] == 0.2)


def test_run_with_a_setpoint_script_drives_the_robot(tmp_path: Path) -> None:
    script = tmp_path / "go.csv"
    script.write_text("t_s,v_mps,omega_radps\n0.5,0.25,0\n2.5,0,0\n")
    log = tmp_path / "script.mcap"
    vr = tmp_path / "vr.mcap"
    argv = ["run", "s1", *(f"--set={o}" for o in FAST), "--duration-s", "5"]
    argv += ["--setpoints", str(script), "--log", str(log), "--vrobot-record", str(vr)]
    rc = cli.main(argv)
    assert rc == 0
    lg = runlog.read_log(log)
    v_ref = lg.control["x_ref"][:, 1]
    t_s = lg.control["t_s"]
    assert v_ref[t_s < 0.5].max() == 0.0  # nothing before the script's first row
    assert 0.25 <= v_ref.max() < 0.25 * 1.01
    # the last row (0 at 2.5 s) is given once; then rest
    assert lg.setpoint["v_mps"][-1] == 0.0 and v_ref[lg.control["phase"] == "armed"][-1] == 0.0
    from twmr import vrobot

    rec = vrobot.read_record(vr)
    x = rec["states"][:, 0]
    # 0.25 m/s for 2 s, with the ramps: the reference's own travel, which the robot follows
    x_ref_end = lg.control["x_ref"][lg.control["phase"] == "armed", 0][-1]
    assert x_ref_end == pytest.approx(0.5, abs=0.08)
    assert x[-1] == pytest.approx(x_ref_end, abs=0.03)


@pytest.mark.parametrize(
    "text,match",
    [
        ("t_s,v_mps\n0,0.1\n", "omega_radps"),  # a column missing
        ("t_s,v_mps,omega_radps\n0,0.1,0\n0,0.2,0\n", "increase"),  # times not increasing
        ("t_s,v_mps,omega_radps\n0,9.0,0\n", "max_speed_mps"),  # beyond the robot's limit
        ("t_s,v_mps,omega_radps\n0,0.1,0.5\n", "yaw loop is off"),  # a turn, no yaw loop
    ],
)
def test_a_bad_setpoint_script_is_refused_before_anything_is_sent(
    text: str, match: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    script = tmp_path / "bad.csv"
    script.write_text(text)
    log = tmp_path / "never.mcap"
    rc = cli.main(["run", "s1", "--setpoints", str(script), "--log", str(log)])
    err = capsys.readouterr().err
    assert rc == 2, err
    assert match in err and "bad.csv" in err
    assert not log.exists()


def test_the_square_on_the_virtual_robot_closes_within_5_cm(tmp_path: Path) -> None:
    """The square preset's script (4 x 1 m sides, four 90-degree left turns) played by
    ``twmr run`` against the in-process virtual robot, through the firmware, lock-step at
    200 Hz: the plant's own world position returns to within 5 cm of where it started, after one
    full turn, balanced all the way; and the run replays bit for bit."""
    log, rec = tmp_path / "square.mcap", tmp_path / "square-truth.mcap"
    argv = ["run", "square", "--set", "period_s=0.005", "--set", "robot.imu.calibration_s=0.3"]
    assert cli.main([*argv, "--log", str(log), "--vrobot-record", str(rec)]) == 0
    from twmr import vrobot

    truth = vrobot.read_record(rec)
    start = truth["meta"]["released_at"]
    assert truth["meta"]["fallen_at"] is None
    pose = truth["yaw"]
    closing = float(np.hypot(*(pose[-1, 2:] - pose[start, 2:])))
    assert closing < 0.05, closing
    assert pose[-1, 0] - pose[start, 0] == pytest.approx(2 * math.pi, abs=math.radians(3))
    # it did drive the square: the far corner is about (1, 1) m from the start
    far = np.max(np.hypot(pose[start:, 2], pose[start:, 3]))
    assert far == pytest.approx(math.sqrt(2), abs=0.1)
    assert np.max(np.abs(truth["states"][start:, 2])) < 0.2
    lg = runlog.read_log(log)
    assert len(lg.setpoint["v_mps"]) > 17  # the script's rows, re-given within the deadman
    assert replay.replay_log(lg).bit_exact


def test_set_velocity_over_the_control_socket_drives_the_robot_and_refusals_say_why(
    tmp_path: Path,
) -> None:
    """The same setpoint from another process's point of view: a client of the run's control
    socket (``twmr.tune.connect(...).set_velocity``) gives 0.2 m/s every 0.1 s while the robot
    balances, in real time; a turn with the yaw loop off, a value that is not a number, and a
    setpoint before arming are refused with the reason and give nothing."""
    from twmr import tune
    from twmr.control_socket import ControlServer

    sc = _scenario()
    robot = VirtualRobot(sc.to_json())
    log = tmp_path / "socket.mcap"
    server = ControlServer(tmp_path / "run.sock")
    fh = host.FieldHost(
        sc,
        host.InProcessPort(robot, realtime=True),
        {"run_ticks": int(round(3.6 / PERIOD_S))},
        log_path=log,
        on_event=lambda level, text: None,
        control=server,
    )
    refused: dict[str, str] = {}
    stop = threading.Event()

    def client() -> None:
        with tune.connect(path=tmp_path / "run.sock") as c:
            try:
                c.set_velocity(0.2, 0.0)  # not armed yet (the handshake, the calibration)
            except tune.TuneRefused as e:
                refused["early"] = str(e)
            while fh.phase != "armed" and not stop.is_set():
                time.sleep(0.01)
            for name, (v, w) in {"turn": (0.2, 0.5), "nan": (math.nan, 0.0)}.items():
                try:
                    c.set_velocity(v, w)
                except tune.TuneRefused as e:
                    refused[name] = str(e)
            while not stop.is_set():
                try:
                    c.set_velocity(0.2, 0.0)
                except tune.TuneRefused:
                    break  # the run is stopping
                time.sleep(0.1)

    assert fh.connect() is not None
    th = threading.Thread(target=client)
    th.start()
    try:
        res = fh.run()
    finally:
        stop.set()
        th.join(timeout=10)
        server.close()
    assert res.exit_status == 0, res.message
    assert "not armed" in refused["early"], refused
    assert "omega_radps must be 0" in refused["turn"], refused
    assert "finite" in refused["nan"], refused
    lg = runlog.read_log(log)
    # only the accepted ones reached the log, every one the 0.2 m/s the client gave
    assert len(lg.setpoint["v_mps"]) >= 20
    assert np.all(lg.setpoint["v_mps"] == 0.2) and np.all(lg.setpoint["omega_radps"] == 0.0)
    tr = _truth_at(robot, lg)
    t, v = tr["t_arm"], tr["states"][:, 1]
    cruise = (t > 2.5) & (t < 3.5)
    assert np.mean(v[cruise]) == pytest.approx(0.2, abs=0.02)

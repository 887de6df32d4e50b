"""Live gains through the control socket, as a user changes them (issue 8 item 4): ``twmr run``
against the real-time virtual robot over a pty, and ``twmr.tune.connect`` and ``twmr tune
set`` against its socket.

One session script (the module fixture) does what a user does: waits for the run to arm, sets
new gains, tries four invalid updates, changes ``s`` from the command line, saves to robot
files, and stops the run with SIGTERM. The tests then hold what the run did to independent
oracles:

- the logged ``/control`` rows against ``u0 = -k^T (x - x_ref) + gamma_c`` and the boundary
  layer ``u1 = -rho(x) sat(sgn(s^T g0) sigma / eps)`` (docs/ALGORITHMS.md section 3),
  evaluated here on the row's own estimate and reference;
- the refusals against numpy's eigenvalues of ``A0 - g0 k^T`` and of a sampled, delayed loop
  built here from ``scipy.linalg.expm``;
- the socket file against ``stat``; the saved robot file against ``tomllib`` and a new
  scenario resolution; the replay against the recording, bit for bit.

The robot runs at 200 Hz (``period_s = 0.005``), as in ``tests/test_field_host.py``: at 1 kHz
the scheduling jitter of the shared 2-core machine alone can end a real-time run.
"""

from __future__ import annotations

import json
import math
import os
import signal
import socket
import stat
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import scipy.linalg
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer
from twmr import design, replay, robotfile, runlog, scenario, tune
from twmr._tomllib import tomllib
from vr_helpers import Server, twmr_run

#: runs a robot against a real-time clock, or waits on one (the `realtime` marker, conftest.py)
pytestmark = pytest.mark.realtime

PERIOD_S = 0.005
SCENARIO = ["s4b", "--set", f"period_s={PERIOD_S}", "--set", 'controller.switching="sat"']
SCENARIO += ["--set", "controller.eps=0.05"]
MODEL = design.RobotModel()  # s4b's designer's model: the paper's robot


def _tune_cli(*args: str) -> subprocess.CompletedProcess[str]:
    """``twmr tune ...`` in a subprocess, at the lowest CPU priority: its start-up (imports)
    must not take the shared machine's CPU from the real-time run it talks to."""
    return subprocess.run(
        [sys.executable, "-m", "twmr.cli", "tune", *args],
        capture_output=True,
        text=True,
        timeout=30,
        preexec_fn=lambda: os.nice(19),
    )


def _wait_for(pred: Any, what: str, timeout_s: float = 20.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not pred():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.02)


def _attempt(work: Any) -> tuple[str, Any]:
    """``("ok", result)``, ``("refused", reason)`` or ``("error", text)`` of one request."""
    try:
        return "ok", work()
    except tune.TuneRefused as e:
        return "refused", e.reason
    except tune.ControlSocketError as e:
        return "error", str(e)


def _unstable_k() -> list[float]:
    """The LQR row with the lean gain's sign flipped: the lean feeds back positively."""
    k = design.lqr(MODEL, [50, 0.1, 500, 1], 1.0).gains
    return [float(k[0]), float(k[1]), -float(k[2]), float(k[3])]


@pytest.fixture(scope="module")
def session(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """A user's live-tuning session on a real-time SIL run; what happened, for the tests."""
    tmp = tmp_path_factory.mktemp("live")
    out: dict[str, Any] = {"tmp": tmp}
    sock = tmp / "run.sock"
    log = tmp / "run.mcap"
    server = Server(tmp, *SCENARIO, "--mode", "realtime", "--duration-s", "120")
    h = twmr_run(
        *SCENARIO,
        "--serial",
        server.device,
        "--duration-s",
        "60",
        "--link-timeout-ticks",
        "100",  # (the test is not about link timing: a stall of the loaded VM must not end it)
        "--log",
        str(log),
        "--control-socket",
        str(sock),
    )
    try:
        _wait_for(lambda: os.path.lexists(sock) or h.poll() is not None, "the socket")
        assert h.poll() is None, h.communicate()
        st = os.lstat(sock)  # as soon as it exists
        out["mode"], out["uid"] = stat.S_IMODE(st.st_mode), st.st_uid
        out["is_socket"] = stat.S_ISSOCK(st.st_mode)
        with tune.connect(path=sock) as c:
            _wait_for(lambda: c.get()["armed_ticks"] > 100, "arming")
            out["before"] = c.get()
            # 1. a valid update, from Python: a stiffer position weight, more rho, wider eps
            k1 = [float(v) for v in design.lqr(MODEL, [120, 0.1, 500, 1], 1.0).gains]
            out["k1"], out["rho1"], out["eps1"] = k1, 0.55, 0.08
            out["tick1"] = c.set(k=k1, rho=0.55, eps=0.08)
            out["after1"] = c.get()
            # 2. four invalid updates: each refused with its reason
            refused = {}
            bad = {
                "unstable": {"k": _unstable_k()},
                "nan": {"rho": math.nan},
                "rho_limit": {"rho": 10.0},
                "sampled": {"k": [20.0 * v for v in k1]},
            }
            for name, fields in bad.items():
                refused[name] = _attempt(lambda f=fields: c.set(**f))
            out["refused"], out["bad"] = refused, bad
            out["after_refused"] = c.get()
            time.sleep(0.3)  # ticks run on under the unchanged gains
            # 3. the sliding projection, from the command line
            out["cli_set"] = _tune_cli("set", "s=0,0,0,0.5", "--socket", str(sock))
            # 4. save: into a new robot file, into an existing one, and to bad paths
            saved = tmp / "my_robot.toml"
            out["saved"] = c.save(saved)
            existing = tmp / "existing.toml"
            existing.write_text(robotfile.DEFAULT_ROBOT.read_text())
            out["existing_before"] = existing.read_text()
            out["existing"] = c.save(existing)
            inline = tmp / "dotted.toml"  # a layout the line editor does not handle
            inline.write_text("controller.eps = 0.1\n" + robotfile.DEFAULT_ROBOT.read_text())
            out["inline_before"] = inline.read_bytes()
            bad_saves = {}
            for name, path in [
                ("no_dir", tmp / "no" / "such" / "robot.toml"),
                ("a_dir", tmp),
                ("dotted", inline),
                ("shipped", None),  # the run's robot file is the shipped default
                ("shipped_path", robotfile.DEFAULT_ROBOT),
            ]:
                bad_saves[name] = _attempt(lambda p=path: c.save(p))
            out["bad_saves"] = bad_saves
            out["final"] = c.get()
            # 5. a refusal and a look, from the command line
            out["cli_refused"] = _tune_cli("set", "rho=100", "--socket", str(sock))
            out["cli_get"] = _tune_cli("get", "--socket", str(sock))
        # 6. the user stops the run
        h.send_signal(signal.SIGTERM)
        stdout, stderr = h.communicate(timeout=30)
        out["exit"], out["stdout"], out["stderr"] = h.returncode, stdout, stderr
        out["sock_after"] = os.path.lexists(sock)
    except BaseException:
        if h.poll() is None:
            h.kill()
        print("twmr run said:", *h.communicate(timeout=10), sep="\n", file=sys.stderr)
        raise
    finally:
        if h.poll() is None:
            h.kill()
            h.wait()
        server.kill()
    out["log"] = log
    out["run"] = runlog.read_log(log)
    return out


def _rows(run: runlog.RunLog) -> dict[str, np.ndarray]:
    c = run.control
    armed = c["phase"] == "armed"
    return {k: np.asarray(v)[armed] for k, v in c.items()}


def _u0(k: list[float], c: dict[str, np.ndarray]) -> np.ndarray:
    e = np.asarray(c["estimate"], float) - np.asarray(c["x_ref"], float)
    return -(k[0] * e[:, 0] + k[1] * e[:, 1] + k[2] * e[:, 2] + k[3] * e[:, 3]) + c["gamma_c_nm"]


def _u1(rho: tuple[float, float, float], s: list[float], eps: float, c: Any) -> np.ndarray:
    _, g0 = design.linearize(MODEL)
    z = np.sign(float(np.dot(s, g0))) * np.asarray(c["sigma"], float)
    x = np.asarray(c["estimate"], float)
    r = rho[0] + rho[1] * np.abs(x[:, 1]) + rho[2] * np.abs(x[:, 3])
    return -r * np.clip(z / eps, -1.0, 1.0)


def _close(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.abs(a - b) <= 1e-12 * (1.0 + np.abs(b))


def _records(run: runlog.RunLog, status: str) -> list[dict[str, Any]]:
    return [g for g in run.gains if g["status"] == status]


def test_the_socket_is_the_users_only_and_gone_after_sigterm(session: dict[str, Any]) -> None:
    assert session["is_socket"]
    assert session["mode"] == 0o600
    assert session["uid"] == os.getuid()
    assert session["exit"] == 130, session["stderr"]
    assert "stop requested by SIGTERM" in session["stderr"]
    assert not session["sock_after"]
    assert f"twmr: control socket {session['tmp'] / 'run.sock'}" in session["stdout"]


def test_a_valid_update_is_in_force_from_the_next_tick(session: dict[str, Any]) -> None:
    run = session["run"]
    applied = _records(run, "applied")
    first = applied[0]
    n1 = session["tick1"]
    # the /gains record: the tick the reply gave, one tick after the request was accepted
    assert first["tick"] == n1 and first["staged_tick"] == n1 - 1
    assert first["new"]["k"] == session["k1"]
    assert (first["new"]["rho0"], first["new"]["eps"]) == (0.55, 0.08)
    assert first["old"]["k"] == session["before"]["gains"]["k"]
    assert json.loads(first["request"])["k"] == session["k1"]
    assert session["after1"]["gains"]["k"] == session["k1"]
    # the /control channel: the old law up to tick n1 - 1, the new one from n1 on (until the
    # s change), by the closed forms evaluated here
    c = _rows(run)
    ticks = c["tick"]
    g0 = session["before"]["gains"]
    n2 = applied[1]["tick"]
    old = (ticks < n1) & (ticks > n1 - 200)
    new = (ticks >= n1) & (ticks < n2)
    assert old.sum() > 50 and new.sum() > 50
    u0_old, u0_new = _u0(g0["k"], c), _u0(session["k1"], c)
    assert _close(c["u0_nm"][old], u0_old[old]).all()
    assert _close(c["u0_nm"][new], u0_new[new]).all()
    assert not _close(c["u0_nm"][ticks == n1], u0_old[ticks == n1]).any()
    rho_old = (g0["rho0"], g0["rho_x2"], g0["rho_x4"])
    rho_new = (0.55, g0["rho_x2"], g0["rho_x4"])
    u1_old = _u1(rho_old, g0["s"], g0["eps"], c)
    u1_new = _u1(rho_new, g0["s"], 0.08, c)
    assert _close(c["u1_nm"][old], u1_old[old]).all()
    assert _close(c["u1_nm"][new], u1_new[new]).all()
    assert np.mean(np.abs(u1_new[new] - u1_old[new]) > 1e-9) > 0.5


def test_invalid_updates_are_refused_with_the_reason_and_change_nothing(
    session: dict[str, Any],
) -> None:
    outcomes, bad = session["refused"], session["bad"]
    assert {n: o[0] for n, o in outcomes.items()} == dict.fromkeys(bad, "refused"), outcomes
    r = {n: o[1] for n, o in outcomes.items()}
    # the oracle: numpy's eigenvalues of the continuous closed loop
    a0, g0 = design.linearize(MODEL)
    k = np.asarray(bad["unstable"]["k"])
    assert np.max(np.linalg.eigvals(a0 - np.outer(g0, k)).real) > 0
    assert "the nominal loop would be unstable" in r["unstable"]
    assert "include Re >= 0" in r["unstable"]
    # stable in continuous time, unstable sampled at 200 Hz with one tick of delay: the
    # augmented loop [x[k+1]; x[k]] = [[Phi, -Gamma k^T], [I, 0]] [x[k]; x[k-1]], built here
    ks = np.asarray(bad["sampled"]["k"])
    assert np.max(np.linalg.eigvals(a0 - np.outer(g0, ks)).real) < 0
    m = np.zeros((5, 5))
    m[:4, :4], m[:4, 4] = a0 * PERIOD_S, g0 * PERIOD_S
    e = scipy.linalg.expm(m)
    phi, gamma = e[:4, :4], e[:4, 4]
    loop = np.block([[phi, -np.outer(gamma, ks)], [np.eye(4), np.zeros((4, 4))]])
    radius = float(np.max(np.abs(np.linalg.eigvals(loop))))
    assert radius > 1.0
    assert "spectral radius" in r["sampled"] and f"{radius:.6f}" in r["sampled"]
    assert r["nan"] == "rho0 must be a finite number, got nan"
    assert "not below the drive's stall torque" in r["rho_limit"]
    # the stall torque of the default robot, from its file: 2 (duty_max - deadband) V / (R /
    # (K_t N eta)), at rest
    robot = robotfile.read(robotfile.DEFAULT_ROBOT)
    m_, drv = robot["motor"], robot["driver"]
    stall = (
        2.0
        * (drv["duty_max"] - drv["deadband_duty"])
        * robot["battery"]["voltage_v"]
        * m_["torque_constant_nm_per_a"]
        * m_["gear_ratio"]
        * m_["gear_efficiency"]
        / m_["resistance_ohm"]
    )
    assert f"{stall:.4f} N m" in r["rho_limit"]
    assert session["after_refused"]["gains"] == session["after1"]["gains"]
    # logged: four refusals with the same reasons, none applied in between
    run = session["run"]
    refusals = _records(run, "refused")
    assert [g["reason"] for g in refusals[:4]] == [r[n] for n in bad]
    assert all(g["new"] is None and g["tick"] is None for g in refusals)
    applied_ids = [g["id"] for g in _records(run, "applied")]
    assert applied_ids[0] < refusals[0]["id"] and applied_ids[1] > refusals[3]["id"]
    # the controller ran on with the first update's gains from the refusals to the s change
    c = _rows(run)
    t_refused = refusals[3]["log_time_ns"]
    n2 = _records(run, "applied")[1]["tick"]
    lt = run.log_time_ns["/control"][run.control["phase"] == "armed"]
    after = (lt > t_refused) & (c["tick"] < n2)
    assert after.sum() > 30  # 0.3 s at 200 Hz, less the scheduler's share
    assert _close(c["u0_nm"][after], _u0(session["k1"], c)[after]).all()


def test_a_new_sliding_projection_restarts_sigma_from_the_cli(session: dict[str, Any]) -> None:
    cli = session["cli_set"]
    assert cli.returncode == 0, cli.stderr
    n2 = int(cli.stdout.split("applied at tick ")[1].split()[0])
    run = session["run"]
    rec = _records(run, "applied")[1]
    assert rec["tick"] == n2 and rec["staged_tick"] == n2 - 1
    assert rec["set"] == {"s": [0.0, 0.0, 0.0, 0.5]}
    c = _rows(run)
    at = np.flatnonzero(c["tick"] == n2)[0]
    # the documented bumpless choice: a new s starts the sliding integral again, sigma = 0 at
    # the first tick of the new s (and no switching torque there), as at arming
    assert c["sigma"][at] == 0.0 and c["u1_nm"][at] == 0.0
    assert c["sigma"][at - 1] != 0.0 and c["sigma"][at + 1] != 0.0
    assert session["final"]["gains"]["s"] == [0.0, 0.0, 0.0, 0.5]
    # the refusal on the command line: exit 1 and the reason
    bad = session["cli_refused"]
    assert bad.returncode == 1
    assert "twmr: refused: rho0 = 100 N m is not below the drive's stall torque" in bad.stderr
    get = session["cli_get"]
    assert get.returncode == 0 and "s          [0, 0, 0, 0.5]" in get.stdout


def test_save_writes_the_robot_file_and_it_loads_back(session: dict[str, Any]) -> None:
    final = session["final"]["gains"]
    saved = session["saved"]
    data = tomllib.loads(saved.read_text())
    want = {
        "gains": final["k"],
        "s": final["s"],
        "rho0": final["rho0"],
        "eps": final["eps"],
    }
    assert data["controller"] == want
    # the rest is the run's robot file, table for table
    default = tomllib.loads(robotfile.DEFAULT_ROBOT.read_text())
    assert {k: v for k, v in data.items() if k != "controller"} == default
    # a scenario run on the saved robot gets the tuned gains
    # (the run's --set controller.eps would now be refused: the robot file's eps replaces it)
    over = [f"period_s={PERIOD_S}", 'controller.switching="sat"']
    sc = scenario.load("s4b", [*over, f"robot_file={json.dumps(str(saved))}"])
    ctl = sc.config["controller"]
    assert ctl["gains"] == final["k"] and ctl["s"] == final["s"]
    assert (ctl["rho"]["rho0"], ctl["eps"]) == (final["rho0"], final["eps"])
    assert sc.design["gains_from"] == f"robot file {saved} [controller]"
    # an existing robot file: only the [controller] table is new, every other line kept
    existing = session["existing"].read_text().splitlines()
    before = session["existing_before"].splitlines()
    assert existing[: len(before)] == before
    assert tomllib.loads("\n".join(existing))["controller"] == want


def test_a_save_to_a_bad_path_refuses_and_writes_nothing(session: dict[str, Any]) -> None:
    outcomes, tmp = session["bad_saves"], session["tmp"]
    assert {n: o[0] for n, o in outcomes.items()} == dict.fromkeys(outcomes, "refused"), outcomes
    bad = {n: o[1] for n, o in outcomes.items()}
    assert "cannot save to" in bad["no_dir"] and "nothing was written" in bad["no_dir"]
    assert not (tmp / "no").exists()
    assert "cannot save to" in bad["a_dir"]
    assert "edit it by hand" in bad["dotted"]
    assert (tmp / "dotted.toml").read_bytes() == session["inline_before"]
    assert not list(tmp.glob("*.part*"))
    assert "shipped with twmr" in bad["shipped"] and "shipped with twmr" in bad["shipped_path"]
    assert robotfile.read(robotfile.DEFAULT_ROBOT)  # untouched, still valid


def test_the_log_records_every_update_and_log_info_prints_them(
    session: dict[str, Any], capsys: pytest.CaptureFixture[str]
) -> None:
    from twmr.cli import main

    run = session["run"]
    statuses = [g["status"] for g in run.gains]
    # 1 applied, 4 refused, the s change, the CLI refusal
    assert statuses == ["applied"] + ["refused"] * 4 + ["applied", "refused"]
    assert run.topics["/gains"] == "twmr.Gains"
    assert main(["log", "info", str(session["log"])]) == 0
    text = capsys.readouterr().out
    assert "gains      7 live updates: 2 applied, 5 refused" in text
    assert f"applied at tick {session['tick1']}" in text
    assert "rho0 = 10 N m is not below" in text


def _without_gains(src: Path, dst: Path) -> Path:
    """The log copied with the ``mcap`` writer, its ``/gains`` channel left out."""
    with src.open("rb") as f:
        r = make_reader(f)
        items = list(r.iter_messages(log_time_order=False))
        meta = [(m.name, dict(m.metadata)) for m in r.iter_metadata()]
    with dst.open("wb") as f:
        w = Writer(f, compression=CompressionType.NONE)
        w.start()
        for name, m in meta:
            w.add_metadata(name, m)
        ids: dict[int, int] = {}
        for _s, ch, m in items:
            if ch.topic == "/gains":
                continue
            if ch.id not in ids:
                sid = w.register_schema(ch.topic, "jsonschema", b"{}")
                ids[ch.id] = w.register_channel(ch.topic, "json", sid)
            w.add_message(ids[ch.id], m.log_time, m.data, m.publish_time, m.sequence)
        w.finish()
    return dst


def test_the_replay_of_a_run_with_live_changes_is_bit_exact(session: dict[str, Any]) -> None:
    r = replay.replay_log(session["run"])
    assert r.bit_exact, r.differences[:3]
    # the run went on after the updates: the replay covers armed ticks on both sides of the
    # first (how many depends on how fast the session's requests went, not on the code)
    armed_ticks = np.asarray(r.replayed["tick"])[np.asarray(r.replayed["phase"]) == "armed"]
    assert armed_ticks.min() < session["tick1"] < armed_ticks.max()
    assert np.count_nonzero(armed_ticks > session["tick1"]) > 50
    # the replay applies the recorded updates at their ticks: without the /gains records it
    # departs from the recording exactly at the first update's tick
    bare = replay.replay_log(_without_gains(session["log"], session["tmp"] / "bare.mcap"))
    assert not bare.bit_exact
    assert bare.differences[0].tick == session["tick1"]
    assert "u0_nm" in bare.differences[0].fields


def test_the_log_plot_marks_each_applied_update_at_its_tick(session: dict[str, Any]) -> None:
    """``twmr log plot``: a dashed line on every panel at the robot time of each update that
    took effect, at the ticks the socket and the CLI answered (the refusals unmarked)."""
    from matplotlib import pyplot as plt

    run = session["run"]
    n2 = int(session["cli_set"].stdout.split("applied at tick ")[1].split()[0])
    tick0 = int(run.control["tick"][0])
    want = sorted((t - tick0) * PERIOD_S for t in (session["tick1"], n2))
    fig = runlog._host_figure(run)
    try:
        for ax in fig.axes:
            marks = sorted(
                float(line.get_xdata()[0])
                for line in ax.get_lines()
                if line.get_color() == runlog.GAINS_MARK_COLOR and line.get_linestyle() == "--"
            )
            assert marks == pytest.approx(want, abs=1e-12)
        labels = [t.get_text() for t in fig.axes[0].texts]
        assert labels.count("gains #1") == 1 and len([x for x in labels if "gains #" in x]) == 2
    finally:
        plt.close(fig)
    out = runlog.plot_log(run, session["tmp"] / "run.png")
    assert out.read_bytes().startswith(b"\x89PNG")


# -------------------------------------------------------------------- without the robot


def _oracle_stable(k: np.ndarray, period_s: float, delay: int) -> bool:
    """Continuous poles by numpy, and the sampled loop with ``delay`` ticks built here: the
    state ``[x[n], ..., x[n-d]]``, ``x[n+1] = Phi x[n] - Gamma k^T x[n-d]``."""
    a0, g0 = design.linearize(MODEL)
    if np.max(np.linalg.eigvals(a0 - np.outer(g0, k)).real) >= 0:
        return False
    m = np.zeros((5, 5))
    m[:4, :4], m[:4, 4] = a0 * period_s, g0 * period_s
    e = scipy.linalg.expm(m)
    n = 4 * (delay + 1)
    big = np.zeros((n, n))
    big[:4, :4] = e[:4, :4]
    big[:4, 4 * delay :] += -np.outer(e[:4, 4], k)
    big[4:, :-4] = np.eye(n - 4)
    return bool(np.max(np.abs(np.linalg.eigvals(big))) < 1.0)


def test_the_stability_check_agrees_with_numpy_and_scipy_eigenvalues() -> None:
    rng = np.random.default_rng(8)
    base = np.asarray(design.lqr(MODEL, [50, 0.1, 500, 1], 1.0).gains)
    for period_s, delay in [(0.005, 0), (0.001, 2)]:
        check = tune.StabilityCheck(MODEL, period_s, delay)
        assert check.delay_ticks == max(1, delay)  # the field host's command is a tick late
        verdicts = []
        for _ in range(60):
            # the LQR row scaled (log-uniformly, 0.3x to 40x), each gain perturbed, and one
            # sign flipped in a quarter of the draws
            k = base * np.exp(rng.uniform(np.log(0.3), np.log(40.0))) * rng.uniform(0.6, 1.4, 4)
            if rng.random() < 0.25:
                k[rng.integers(4)] *= -1.0
            want = _oracle_stable(k, period_s, check.delay_ticks)
            verdicts.append(want)
            assert (check.refusal(list(k)) is None) == want, (k, period_s)
        assert 10 < sum(verdicts) < 50  # both answers were exercised


def test_a_robot_files_controller_table_replaces_the_scenarios_gains(tmp_path: Path) -> None:
    robot = tmp_path / "r.toml"
    k = [-8.0, -10.0, -30.0, -3.0]
    text = robotfile.DEFAULT_ROBOT.read_text()
    robot.write_text(text + f"\n[controller]\ngains = {k}\nrho0 = 0.6\n")
    over = [f"robot_file={json.dumps(str(robot))}"]
    sc = scenario.load("s4b", over)
    c = sc.config["controller"]
    assert c["gains"] == k and c["rho"]["rho0"] == 0.6
    plain = scenario.load("s4b")
    assert c["rho"]["rho_x4"] == plain.config["controller"]["rho"]["rho_x4"]
    assert (
        c["s"] == plain.config["controller"]["s"] and c["eps"] == plain.config["controller"]["eps"]
    )
    # a --set the table would shadow is refused with the override that works
    with pytest.raises(scenario.ScenarioError, match=r"--set robot\.controller\.gains=\.\.\."):
        scenario.load("s4b", [*over, "controller.q=[50.0, 0.1, 400.0, 1.0]"])
    with pytest.raises(scenario.ScenarioError, match=r"sets rho0 in its \[controller\]"):
        scenario.load("s7", [*over, "controller.rho_bound.margin_nm=0.2"])
    # what the table does not set stays overridable
    assert scenario.load("s4b", [*over, "controller.eps=0.03"]).config["controller"]["eps"] == 0.03
    sc2 = scenario.load("s4b", [*over, "robot.controller.gains=[-9.0, -11.0, -31.0, -3.1]"])
    assert sc2.config["controller"]["gains"] == [-9.0, -11.0, -31.0, -3.1]
    # the optimiser's candidate wins over the table (it would otherwise search nothing)
    from twmr import optimize

    table = {"gains": [-6.0, -9.0, -26.0, -2.7], "rho": {"rho0": 0.3}, "eps": 0.02}
    cand = optimize._apply_table(sc, table)
    assert cand.config["controller"]["gains"] == table["gains"]
    assert cand.config["controller"]["rho"]["rho0"] == 0.3
    # a bad row in the table is refused naming it
    robot.write_text(text + "\n[controller]\ngains = [1.0, 2.0]\n")
    with pytest.raises(scenario.ScenarioError, match="controller.gains: must be an array of 4"):
        scenario.load("s4b", over)


def test_a_live_socket_refuses_a_second_run_and_every_exit_removes_it(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from twmr.cli import main
    from twmr.control_socket import ControlServer

    runtime = tmp_path / "xdg"
    runtime.mkdir(mode=0o700)
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(runtime))
    # a socket a SIGKILLed run left under its pid's name: the next run on the default path
    # sweeps it (a process that has exited gives the dead pid)
    dead_pid = int(
        subprocess.run(
            [sys.executable, "-c", "import os; print(os.getpid())"],
            capture_output=True,
            text=True,
            check=True,
        ).stdout
    )
    (runtime / "twmr").mkdir(mode=0o700)
    stale = runtime / "twmr" / f"S4b-{dead_pid}.sock"
    left = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    left.bind(str(stale))
    left.close()
    busy = tmp_path / "busy.sock"
    other = ControlServer(busy)
    args = ["run", "s1", "--duration-s", "0.2", "--no-log"]
    assert main([*args, "--control-socket", str(busy)]) == 2
    assert "is live: another twmr run is using it" in capsys.readouterr().err
    assert os.path.lexists(busy)  # the other run's socket is left alone
    assert os.path.lexists(stale)  # a run given --control-socket sweeps nothing
    other.close()
    # the default path, in the runtime directory; gone after the end and after an exception
    assert main(args) == 0
    out = capsys.readouterr().out
    path = Path(out.split("twmr: control socket ")[1].split()[0])
    assert path.parent == runtime / "twmr" and path.name.startswith("S1-")
    assert not os.path.lexists(path)
    assert not os.path.lexists(stale)
    with pytest.raises(RuntimeError, match="injected test exception"):
        main([*args, "--control-socket", str(tmp_path / "x.sock"), "--test-raise-at-tick", "50"])
    assert not os.path.lexists(tmp_path / "x.sock")
    assert list((runtime / "twmr").iterdir()) == []
    # Ctrl-C twice (the second one may force the exit): the socket is gone either way
    sock = tmp_path / "c.sock"
    h = twmr_run("s1", "--duration-s", "300", "--no-log", "--control-socket", str(sock))
    try:
        _wait_for(lambda: os.path.lexists(sock), "the socket")
        with tune.connect(path=sock) as c:
            _wait_for(lambda: c.get()["phase"] == "armed", "arming")
        h.send_signal(signal.SIGINT)
        h.send_signal(signal.SIGINT)
        h.wait(timeout=30)
    finally:
        if h.poll() is None:
            h.kill()
            h.wait()
    assert h.returncode == 130
    assert not os.path.lexists(sock)


def test_two_runs_logging_under_one_name_get_two_default_sockets(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from twmr.cli import main
    from twmr.control_socket import ControlServer, default_socket_path

    runtime = tmp_path / "xdg"
    runtime.mkdir(mode=0o700)
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(runtime))
    first = ControlServer(default_socket_path("run"))  # another run logging to .../run.mcap
    (tmp_path / "b").mkdir()
    log = tmp_path / "b" / "run.mcap"
    assert main(["run", "s1", "--duration-s", "0.2", "--log", str(log)]) == 0
    out = capsys.readouterr().out
    assert f"twmr: control socket {runtime / 'twmr' / f'run-{os.getpid()}.sock'}" in out
    assert os.path.lexists(first.path)
    first.close()

"""``twmr replay``: a recorded ``twmr run`` back through the host loop, bit for bit (issue 8,
item 4), and open-loop what-ifs.

Logs are made as a user makes them (``twmr run s7 --log X.mcap`` against the in-process
virtual robot, one against a real-time virtual robot over a pty, and one killed with SIGKILL);
planted changes are written with the ``mcap`` package's own writer, and the expectations come
from causality (a sensor change cannot alter an earlier tick), from counting (one edited row is
one differing tick) and from the ``mcap`` package's reading of the file.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer
from twmr import replay, runlog
from twmr.cli import main
from vr_helpers import Server, twmr_run


def _records(path: Path) -> tuple[list[Any], list[Any], list[tuple[str, dict[str, str]]]]:
    """``(channels by message, messages, metadata)`` of a complete log, via ``mcap``."""
    with path.open("rb") as f:
        r = make_reader(f)
        msgs = [(ch, m) for _s, ch, m in r.iter_messages(log_time_order=False)]
        meta = [(m.name, dict(m.metadata)) for m in r.iter_metadata()]
    return [c for c, _ in msgs], [m for _, m in msgs], meta


def _rewrite(
    src: Path,
    dst: Path,
    edit: Callable[[str, int, dict[str, Any]], dict[str, Any]] | None = None,
    meta_edit: Callable[[str, dict[str, str]], dict[str, str]] | None = None,
) -> Path:
    """Copy a log with the ``mcap`` writer, passing each message (``topic``, index on its
    topic, JSON) through ``edit`` and each metadata record through ``meta_edit``."""
    channels, msgs, meta = _records(src)
    with dst.open("wb") as f:
        w = Writer(f, compression=CompressionType.NONE)
        w.start()
        ids: dict[int, int] = {}
        seen: dict[str, int] = {}
        for name, m in meta:
            if name == "twmr":
                w.add_metadata(name, meta_edit(name, m) if meta_edit else m)
        for ch, m in zip(channels, msgs, strict=True):
            if ch.id not in ids:
                sid = w.register_schema(ch.topic, "jsonschema", b"{}")
                ids[ch.id] = w.register_channel(ch.topic, "json", sid)
            k = seen.get(ch.topic, 0)
            seen[ch.topic] = k + 1
            data = m.data
            if edit is not None:
                data = json.dumps(edit(ch.topic, k, json.loads(data))).encode()
            w.add_message(ids[ch.id], m.log_time, data, m.publish_time, m.sequence)
        for name, m in meta:
            if name != "twmr":
                w.add_metadata(name, m)
        w.finish()
    return dst


@pytest.fixture(scope="module")
def s7_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``twmr run s7 --duration-s 5 --log X.mcap`` (no port: the in-process virtual robot)."""
    path = tmp_path_factory.mktemp("replay") / "s7.mcap"
    assert main(["run", "s7", "--duration-s", "5", "--log", str(path)]) == 0
    return path


def _control_count(path: Path) -> tuple[int, int]:
    """``(/control rows, armed rows)`` as the ``mcap`` package reads them."""
    channels, msgs, _ = _records(path)
    rows = [
        json.loads(m.data) for c, m in zip(channels, msgs, strict=True) if c.topic == "/control"
    ]
    return len(rows), sum(r["phase"] == "armed" for r in rows)


def test_replay_of_a_recorded_s7_run_is_bit_exact(
    s7_log: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    n, armed = _control_count(s7_log)
    assert armed == 5000  # 5 s at the preset's 1 kHz
    assert main(["replay", str(s7_log)]) == 0
    out = capsys.readouterr().out
    assert f"bit-exact: {n} ticks" in out
    r = replay.replay_log(s7_log)
    assert r.bit_exact and r.ticks == n
    # the compared columns hold the armed loop's numbers, not zeros
    assert np.count_nonzero(np.asarray(r.replayed["u_nm"])) > 4000
    assert np.any(np.asarray(r.replayed["flags"]) != 0)
    # the run log records what the replay needs
    meta = runlog.read_log(s7_log).metadata["twmr"]
    assert json.loads(meta["host_options"])["run_ticks"] == 5000


def _first_armed(path: Path) -> tuple[int, int]:
    """``(index, tick)`` of the 100th armed /control row."""
    log = runlog.read_log(path)
    k = int(np.flatnonzero(log.control["phase"] == "armed")[100])
    return k, int(log.control["tick"][k])


def test_a_planted_sensor_change_is_reported_from_its_tick_on(
    s7_log: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    k, tick = _first_armed(s7_log)

    def bump(topic: str, i: int, row: dict[str, Any]) -> dict[str, Any]:
        if topic == "/sensor" and i == k:
            assert row["tick"] == tick
            row["gyro"][1] += 0.05  # the pitch rate the estimator integrates
        return row

    bad = _rewrite(s7_log, tmp_path / "bumped.mcap", bump)
    assert main(["replay", str(bad), "--show", "3"]) == 1
    err = capsys.readouterr().err
    r = replay.replay_log(bad)
    assert not r.bit_exact
    # causality: nothing before the planted tick differs; the planted tick does
    assert r.differences[0].tick == tick and r.differences[0].row == k
    assert "estimate" in r.differences[0].fields and "u_nm" in r.differences[0].fields
    assert f"first at tick {tick}" in err
    assert f"{len(r.differences)} of {r.ticks} ticks differ" in err
    assert err.count("  tick ") == 3


def test_a_planted_command_change_is_exactly_one_differing_tick(
    s7_log: Path, tmp_path: Path
) -> None:
    k, tick = _first_armed(s7_log)
    planted: dict[str, Any] = {}

    def edit(topic: str, i: int, row: dict[str, Any]) -> dict[str, Any]:
        if topic == "/control" and i == k:
            planted["u"] = row["u_nm"]
            row["u_nm"] = row["u_nm"] + 1e-12
            row["flags"] = 0
        return row

    r = replay.replay_log(_rewrite(s7_log, tmp_path / "edited.mcap", edit))
    assert len(r.differences) == 1
    d = r.differences[0]
    assert (d.row, d.tick) == (k, tick)
    assert set(d.fields) == {"u_nm", "flags"}
    assert d.fields["u_nm"] == (planted["u"] + 1e-12, planted["u"])
    assert d.fields["flags"][0] == 0 and d.fields["flags"][1] != 0


def test_a_log_without_the_host_options_is_refused_naming_it(
    s7_log: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    def drop(_name: str, m: dict[str, str]) -> dict[str, str]:
        return {k: v for k, v in m.items() if k != "host_options"}

    old = _rewrite(s7_log, tmp_path / "old.mcap", meta_edit=drop)
    assert main(["replay", str(old)]) == 2
    err = capsys.readouterr().err
    assert "lacks host_options" in err and "record the run again" in err
    with pytest.raises(replay.ReplayError, match="no such log file"):
        replay.cmd_replay(type("A", (), {"file": str(tmp_path / "nope.mcap"), "show": 1})())


def test_what_if_with_another_controller_differs_and_writes_the_plot(
    s7_log: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "whatif.png"
    assert main(["replay", str(s7_log), "--controller", "lqr", "-o", str(out)]) == 0
    text = capsys.readouterr().out
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # --plot names it as in twmr sim and twmr compare
    svg = tmp_path / "whatif.svg"
    assert main(["replay", str(s7_log), "--controller", "lqr", "--plot", str(svg)]) == 0
    capsys.readouterr()
    assert svg.read_text().lstrip().startswith("<?xml")
    w = replay.what_if(s7_log, controller="lqr")
    f = w.figures
    assert f["max_abs_delta_u_nm"] > 0.01 and f"max |du|   {f['max_abs_delta_u_nm']:.6g}" in text
    # open loop: the same recorded sensors, so the estimate is the recorded one, bit for bit
    assert np.array_equal(w.what_if["estimate"], w.recorded["estimate"])
    # LQR alone has no switching term: its u is its nominal u0 on every tick (the recorded
    # ISMC's is not)
    armed = w.what_if["phase"] == "armed"
    assert np.array_equal(w.what_if["u_nm"][armed], w.what_if["u0_nm"][armed])
    assert not np.array_equal(w.recorded["u_nm"][armed], w.recorded["u0_nm"][armed])
    # the figure draws u only where each loop ran (the other rows hold zeros)
    fig = replay._what_if_figure(w)
    try:
        for line, rows in zip(fig.axes[0].lines, (w.recorded, w.what_if), strict=True):
            y = np.asarray(line.get_ydata(), dtype=float)
            ran = runlog.loop_ran(rows)
            assert ran.any() and not ran.all()
            assert np.isnan(y[~ran]).all()
            np.testing.assert_array_equal(y[ran], rows["u_nm"][ran])
    finally:
        import matplotlib.pyplot as plt

        plt.close(fig)
    # a what-if that changes nothing reproduces the recording
    same = replay.what_if(s7_log, ["controller.mode=ismc"])
    assert same.figures["max_abs_delta_u_nm"] == 0.0
    assert replay.compare_rows(same.recorded, same.what_if) == []
    # gains: a softer attitude gain changes the command
    soft = replay.what_if(s7_log, ["controller.gains=[-10.0, -0.5, -30.0, -3.0]"])
    assert soft.figures["max_abs_delta_u_nm"] > 0.0
    with pytest.raises(replay.ReplayError, match="period_s"):
        replay.what_if(s7_log, ["period_s=0.002"])


def test_a_host_killed_mid_run_replays_bit_exact_up_to_the_cut(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "killed.mcap"
    h = twmr_run("s7", "--duration-s", "60", "--log", str(path))
    # Calibration is 1 000 ticks of about 0.9 kB of log each (every channel, the yaw records
    # included); wait for well past it so the cut falls inside the armed phase, whatever the
    # machine's speed (the 60 s run writes about 50 MB).
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and (not path.exists() or path.stat().st_size < 4_000_000):
        assert h.poll() is None, h.communicate()
        time.sleep(0.05)
    os.kill(h.pid, signal.SIGKILL)
    h.wait(timeout=10)
    log = runlog.read_log(path)
    assert log.recovered and "twmr.stop" not in log.metadata
    n = len(log.control["tick"])
    assert np.count_nonzero(log.control["phase"] == "armed") > 100
    assert main(["replay", str(path)]) == 0
    out = capsys.readouterr().out
    assert "the log was cut" in out and f"bit-exact: {n} ticks" in out


@pytest.mark.realtime  # a real-time virtual robot (the marker: conftest.py)
def test_a_real_time_run_over_a_pty_replays_bit_exact(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rate = ["--set", "period_s=0.005"]
    server = Server(tmp_path, "s7", *rate, "--mode", "realtime", "--duration-s", "60")
    path = tmp_path / "rt.mcap"
    try:
        res = subprocess.run(
            [sys.executable, "-m", "twmr.cli", "run", "s7", *rate, "--duration-s", "1.5"]
            + ["--link-timeout-ticks", "20", "--serial", server.device, "--log", str(path)],
            capture_output=True,
            text=True,
            timeout=60,
        )
    finally:
        server.kill()
    assert res.returncode == 0, res.stderr
    n, armed = _control_count(path)
    assert armed == 300
    assert main(["replay", str(path)]) == 0
    assert f"bit-exact: {n} ticks" in capsys.readouterr().out


@pytest.mark.realtime  # a real-time virtual robot (the marker: conftest.py)
def test_a_run_stopped_by_ctrl_c_replays_bit_exact_through_the_stop(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rate = ["--set", "period_s=0.005"]
    server = Server(tmp_path, "s7", *rate, "--mode", "realtime", "--duration-s", "60")
    path = tmp_path / "sigint.mcap"
    args = ["--duration-s", "30", "--link-timeout-ticks", "20", "--serial", server.device]
    h = twmr_run("s7", *rate, *args, "--log", str(path))
    try:
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline:
            if path.exists():
                c = runlog.read_log(path).control
                if "phase" in c and np.count_nonzero(c["phase"] == "armed") > 60:
                    break
            assert h.poll() is None, h.communicate()
            time.sleep(0.1)
        h.send_signal(signal.SIGINT)  # the caller's stop: the log holds only its effect
        _out, err = h.communicate(timeout=20)
    finally:
        if h.poll() is None:
            h.kill()
        server.kill()
    assert h.returncode == 130, err
    log = runlog.read_log(path)
    assert log.metadata["twmr.stop"]["reason"] == "sigint"
    stopping = np.flatnonzero(log.control["phase"] == "stopping")
    assert len(stopping)
    r = replay.replay_log(log)
    assert r.bit_exact, r.differences[:3]
    # the stop request was placed before the first row the recording answered while stopping
    assert r.stop_tick == int(log.control["tick"][stopping[0]])
    assert main(["replay", str(path)]) == 0
    assert f"bit-exact: {r.ticks} ticks" in capsys.readouterr().out


def test_a_log_cut_before_its_first_message_says_so(s7_log: Path, tmp_path: Path) -> None:
    """A log cut inside its metadata has no message at all: the replay says it was cut
    there, not that it is some other kind of file."""
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(s7_log.read_bytes()[:5000])
    log = runlog.read_log(cut)
    assert log.recovered and log.kind == "unknown"
    with pytest.raises(replay.ReplayError, match="cut before its first message"):
        replay.replay_log(cut)

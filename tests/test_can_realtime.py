"""CAN end to end: ``twmr run --slcan`` against ``twmr virtual-robot --link slcan --mode
realtime`` at 1 kHz (python-can's interface across processes), the classic and the FD
layout; and socketcan where a CAN interface exists.

The real-time runs are short and judged by what the robot and the host's log record (no
watchdog failsafe, every armed tick answered, commands applied within a generous number of
ticks), never by wall-clock timing: this 2-core VM's scheduler alone stalls processes for tens
of ms. The strict acceptance (10 runs of 30 s of S4b, commands at most 2 ticks late at p99) is
a benchmark: ``python benches/link.py`` (section "slcan real time").
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from twmr import _core
from twmr.runlog import command_age_ticks
from vr_helpers import (
    ARMED,
    FAILSAFE_ACTIVE,
    WATCHDOG_BIT,
    Server,
    read_mcap,
    twmr_run,
)

#: runs a robot against a real-time clock, or waits on one (the `realtime` marker, conftest.py)
pytestmark = pytest.mark.realtime

# generous for the shared machine: 200 ms without a command before the robot's failsafe,
# 100 ms without a sensor before the host calls the link lost
ROBOT_SLACK = ["--watchdog-ticks", "200"]
HOST_SLACK = ["--link-timeout-ticks", "100"]


def command_lateness_ticks(log: dict) -> np.ndarray:
    """For each armed tick, how old the command in force at the MCU was, from the MCU's own
    ``cmd_age`` (:func:`twmr.runlog.command_age_ticks`). 0 = the answer to the previous
    tick, as in lock step."""
    armed = [r["tick"] for r in log["topics"]["/control"] if r["phase"] == "armed"]
    return np.asarray(command_age_ticks(log["topics"]["/sensor"], armed), dtype=float)


@pytest.mark.parametrize("fd", [False, True], ids=["classic", "fd"])
def test_twmr_run_over_slcan_at_1khz_in_real_time(fd: bool, tmp_path: Path) -> None:
    layout = ["--fd"] if fd else []
    server = Server(
        tmp_path,
        "s4b",
        "--link",
        "slcan",
        "--mode",
        "realtime",
        "--duration-s",
        "60",
        *ROBOT_SLACK,
        *layout,
    )
    log_path = tmp_path / "run.mcap"
    h = twmr_run(
        "s4b",
        "--slcan",
        server.device,
        "--duration-s",
        "3",
        *HOST_SLACK,
        *layout,
        "--log",
        str(log_path),
    )
    out, err = h.communicate(timeout=120)
    rec = server.stop()
    assert h.returncode == 0, err
    log = read_mcap(log_path)
    assert log["metadata"]["twmr.stop"]["reason"] == "end"
    # the robot ran at 1 kHz, armed, and its watchdog never acted
    assert rec["meta"]["period_s"] == 0.001
    assert np.any(rec["status"] & ARMED)
    assert not np.any(rec["status"] & FAILSAFE_ACTIVE), "the watchdog failsafe acted"
    assert not np.any(rec["faults"] & WATCHDOG_BIT)
    # the host's log: 3 s armed, every frame accepted; sensors came as the layout sends them
    link = log["topics"]["/link"][-1]
    assert link["can_rejected"] == 0
    armed = [r for r in log["topics"]["/control"] if r["phase"] == "armed"]
    assert len(armed) >= 2900
    # commands were applied, within a generous bound here (the benchmark holds 2 ticks p99)
    late = command_lateness_ticks(log)
    assert len(late) >= 2900
    assert np.percentile(late, 99) <= 50, np.percentile(late, [50, 99, 100])
    # on classic CAN the sensor's narrow counters came back continuous: the encoder counts
    # the log recorded move by the robot's own small steps, never by a 16-bit wrap
    enc = np.array([r["encoders"] for r in log["topics"]["/sensor"]], dtype=np.int64)
    assert np.max(np.abs(np.diff(enc, axis=0))) < 1000


def test_socketcan_carries_the_protocol_frames_where_a_can_interface_exists() -> None:
    """python-can's socketcan interface on ``vcan0``: the classic sensor frames of one tick
    from one socket to another, built into the sensor by the protocol's decoder."""
    if not Path("/sys/class/net/vcan0").exists():
        pytest.skip(
            "no vcan0 CAN interface on this machine (CI has none; create one with "
            "`ip link add dev vcan0 type vcan && ip link set up vcan0`)"
        )
    from twmr.link import CanFrame, CanLink

    sensor = {
        "type": "sensor",
        "tick": 100000,
        "timestamp_us": 1000,
        "encoders": [-1500, 1520],
        "gyro": [0.015625, -0.25, 1.5],
        "accel": [0.125, -0.5, 9.8125],
        "battery_mv": 11850,
        "status": 3,
        "faults": 0,
        "cmd_age": 1,
        "refused_cmds": 3,
    }
    tx = CanLink("vcan0", interface="socketcan")
    rx = CanLink("vcan0", interface="socketcan")
    try:
        frames = _core.can_encode_message(sensor, 0x100, False)
        for arb, data, fd in frames:
            tx.send_frame(CanFrame(arb, bytes(data), is_fd=fd))
        dec = _core.CanDecoder(0x100)
        got = None
        for _ in frames:
            f = rx.recv(2.0)
            assert f is not None
            got = dec.push(f.arbitration_id, f.data, f.is_fd) or got
        assert got == sensor
    finally:
        tx.close()
        rx.close()

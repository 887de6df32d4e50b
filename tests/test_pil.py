"""Processor in the loop: the firmware compiled for thumbv6m-none-eabi runs on QEMU's emulated
Cortex-M0 (``twmr pil``, board port ``firmware-bridge/boards/qemu-m0``), ``twmr run`` drives it
over the UART's pty in lock-step, and the plant process keeps the ground truth.

The oracle is the in-process virtual robot of the same scenario (``host.run_in_process``: the
same firmware source, plant and host, compiled for this machine, with no byte path). The
firmware's f64 arithmetic is m0-float's soft float on the emulated M0 and the host's SSE2
here; both round every + - * / and sqrt correctly (IEEE 754, round to nearest even), the
code forms no fused multiply-adds, and the transcendental functions are the same Rust ``libm``
source on both, built from those same operations. So the runs must agree bit for bit, not to a
tolerance, and the tests assert exact equality (in the balance failsafe too, where the MCU's
own estimator and LQR drive the motors). The duties and states compared here do not show a
last-bit error of one operation; ``tests/test_pil_softfloat.py`` holds the emulated core's
soft float itself to this machine's FPU.

Needs QEMU and the ELF: under CI ``firmware-bridge/boards/build.sh`` installs and builds both
before pytest; elsewhere the tests skip saying how to get them.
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
from twmr import _core, host, pil, protocol, scenario
from vr_helpers import Server, read_mcap, require_pil, twmr_run

#: needs the MCU firmware build: runs after the other tests (conftest.py)
pytestmark = pytest.mark.firmware


@pytest.fixture
def need_pil() -> None:
    require_pil()


def robot(name: str, *overrides: str) -> scenario.Scenario:
    return scenario.robot_scenario(scenario.load(name, list(overrides)))


# A lock-step resend (after this much silence) is a recovery for a lossy link: it ticks the
# robot once more than the lossless in-process run. The emulated UART loses nothing, so the
# resend is set far above any tick's wall time, and the run cannot depend on how fast QEMU is.
RESEND = ["--lockstep-resend-ms", "1000"]
# Each hello the host resends while the emulated MCU is still slow to answer (a cold QEMU
# translates the firmware on first use) is one more frame, so one more lock-step tick than the
# in-process run, which answers the first hello at once: wait for the answer far longer.
HELLO = ["--hello-retry-ms", "1900"]


def _pil_run(
    tmp_path: Path, name: str, overrides: list[str], seconds: float
) -> tuple[dict, dict, dict]:
    """``twmr pil`` and ``twmr run`` against it to the end of the scenario; returns the plant's
    record, the in-process robot's truth of the same run and the host's log."""
    sets = [a for o in overrides for a in ("--set", o)]
    server = Server(tmp_path, name, *sets, command="pil")
    log_path = tmp_path / "run.mcap"
    h = twmr_run(name, *sets, "--serial", server.device, "--log", str(log_path), *RESEND, *HELLO)
    out, err = h.communicate(timeout=240)
    rec = server.stop()
    assert h.returncode == 0, err
    link = read_mcap(log_path)["topics"]["/link"][-1]
    assert link["resent_commands"] == 0 and link["missed_ticks"] == 0, link
    res, vr = host.run_in_process(robot(name, *overrides), seconds)
    assert res.exit_status == 0
    return rec, vr.truth(), link


def _assert_same_run(rec: dict, truth: dict) -> None:
    """The PIL run is the in-process run, tick for tick and bit for bit (the PIL record may
    run on by the few ticks of the host's stop)."""
    n = len(truth["states"])
    assert len(rec["states"]) >= n
    assert rec["meta"]["released_at"] == truth["released_at"] is not None
    assert rec["meta"]["fallen_at"] is None and truth["fallen_at"] is None
    for key in ("states", "duty", "status", "faults", "time_s"):
        np.testing.assert_array_equal(rec[key][:n], truth[key], err_msg=key)


def test_s1_over_the_qemu_pty_is_the_in_process_run_bit_for_bit(
    need_pil: None, tmp_path: Path
) -> None:
    rec, truth, _ = _pil_run(tmp_path, "s1", [], 10.0)
    _assert_same_run(rec, truth)
    # and the robot balanced: S1 starts leaning 0.1 rad and settles (ground truth from the plant)
    st = rec["states"][rec["meta"]["released_at"] :]
    assert abs(st[0, 2] - 0.1) < 1e-12
    assert np.max(np.abs(st[:, 2])) < 0.15
    assert np.max(np.abs(st[-1000:, 2])) < 0.01
    assert np.max(np.abs(st[-1000:, 0])) < 0.02


# S7 is 30 s of robot time: at 1 kHz, 31 000 lock-step ticks through QEMU (about 0.85 ms each)
# would take half a minute, so it runs at 200 Hz. In process at 200 Hz it is pushed 0.16 m and
# comes back within 1.4 cm over the last 2 s (0.3 mm at 1 kHz): inside the S7 tests' 2 cm.
S7_RATE = ["period_s=0.005"]


def test_s7_over_the_qemu_pty_rejects_the_push_as_the_in_process_run_does(
    need_pil: None, tmp_path: Path
) -> None:
    rec, truth, _ = _pil_run(tmp_path, "s7", S7_RATE, 30.0)
    _assert_same_run(rec, truth)
    st = rec["states"][rec["meta"]["released_at"] :]
    t = np.arange(len(st)) * 0.005
    assert np.max(np.abs(st[:, 2])) < 0.3
    assert np.max(np.abs(st[(t > 18) & (t < 22), 0])) > 0.05  # the push moves it
    assert np.max(np.abs(st[(t > 28) & (t <= 30), 0])) < 0.02  # and it comes back


def test_the_balance_failsafe_in_soft_float_is_the_hosts_hardware_float_bit_for_bit(
    need_pil: None, tmp_path: Path
) -> None:
    """The host arms the robot (upright), then sends only heartbeats: after the watchdog the
    MCU runs the core's BalanceLoop itself (estimator, LQR, drive mapping, in f64 soft float
    on the emulated M0) and holds the robot (the hold outlasts the run: HoldMaxS is 30 s).
    Every duty it applied equals the duty the same firmware computes in process with the
    host's hardware floats."""
    upright = ["plant.initial_state=[0.0, 0.0, 0.0, 0.0]"]
    sc = robot("s1", *upright)
    frames = pil.silent_host_frames(sc, armed_ticks=200, silent_ticks=1500)
    server = Server(tmp_path, "s1", "--set", upright[0], command="pil")
    pil.send_lockstep(server.device, frames)
    rec = server.stop()
    vr = _core.VirtualRobot(sc.to_json())
    for f in frames:
        vr.lockstep(f)
    truth = vr.truth()
    n = len(truth["states"])
    # one tick per command: the hello is answered without one (PROTOCOL.md section 10)
    assert len(rec["states"]) == n == len(frames) - 1
    for key in ("states", "duty", "status", "faults"):
        np.testing.assert_array_equal(rec[key], truth[key], err_msg=key)
    balancing = (rec["status"] & protocol.FALLBACK_BALANCING) != 0
    assert balancing.sum() > 300, "the failsafe balanced for a while"
    assert np.count_nonzero(rec["duty"][balancing, 0]) > 300, "with the MCU's own duty"
    assert np.max(np.abs(rec["states"][balancing, 2])) < 0.05
    # and it still holds at the end, armed, nothing latched
    assert rec["status"][-1] & protocol.FALLBACK_BALANCING and rec["status"][-1] & protocol.ARMED
    assert rec["faults"][-1] == 0


def test_a_missing_elf_is_refused_naming_the_build_command(tmp_path: Path) -> None:
    missing = tmp_path / "no-such.elf"
    p = subprocess.run(
        [sys.executable, "-m", "twmr.cli", "pil", "s1", "--elf", str(missing)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert p.returncode == 3
    assert str(missing) in p.stderr and pil.BUILD_COMMAND in p.stderr, p.stderr
    assert p.stdout == ""


def test_a_missing_qemu_is_refused_naming_the_package(tmp_path: Path) -> None:
    elf = tmp_path / "fw.elf"
    elf.write_bytes(b"\x7fELF")
    env = dict(os.environ, PATH=str(tmp_path))
    p = subprocess.run(
        [sys.executable, "-m", "twmr.cli", "pil", "s1", "--elf", str(elf)],
        capture_output=True,
        text=True,
        timeout=60,
        env=env,
    )
    assert p.returncode == 3
    assert "apt-get install qemu-system-arm" in p.stderr, p.stderr


def _children(pid: int) -> list[int]:
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                fields = (d / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == pid:
                out.append(int(d.name))
    return out


def test_sigterm_stops_qemu_and_writes_the_record(need_pil: None, tmp_path: Path) -> None:
    server = Server(tmp_path, "s1", command="pil")
    (qemu,) = _children(server.proc.pid)
    assert "qemu-system-arm" in Path(f"/proc/{qemu}/cmdline").read_text()
    server.proc.send_signal(signal.SIGTERM)
    rec = server.stop()
    assert rec["meta"]["stopped_by"] == "SIGTERM"
    assert not _alive(qemu)
    assert rec["meta"]["pil"].startswith("microbit ")


def _alive(pid: int) -> bool:
    """Running (not gone, and not a zombie waiting for a parent that does not reap)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def test_a_killed_pil_takes_qemu_with_it(need_pil: None, tmp_path: Path) -> None:
    server = Server(tmp_path, "s1", command="pil")
    (qemu,) = _children(server.proc.pid)
    assert _alive(qemu)
    server.kill()
    deadline = time.monotonic() + 10
    while _alive(qemu) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not _alive(qemu)

"""Shared test helpers: a ``twmr virtual-robot`` server in a subprocess, ``twmr run`` hosts in
subprocesses, and readers for the robot's record and the host's MCAP log."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from twmr import pil, protocol, vrobot

ARMED = protocol.ARMED
FAILSAFE_ACTIVE = protocol.FAILSAFE_ACTIVE
FALLBACK_BALANCING = protocol.FALLBACK_BALANCING
CALIBRATING = protocol.CALIBRATING
FAULT_LATCHED = protocol.FAULT_LATCHED
WATCHDOG_BIT = protocol.FAULT_BITS[1]  # FaultCode::WatchdogExpired
FLAG_ARM = protocol.FLAG_ARM


class Server:
    """``twmr virtual-robot`` (or, with ``command="pil"``, the processor-in-the-loop robot) in a
    subprocess; ``.device`` is the pty it serves."""

    def __init__(
        self, tmp: Path, *args: str, record: str = "vr.npz", command: str = "virtual-robot"
    ) -> None:
        self.record = tmp / record
        self.proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "twmr.cli",
                command,
                *args,
                "--record",
                str(self.record),
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            stdin=subprocess.DEVNULL,
            text=True,
        )
        assert self.proc.stdout is not None
        line = self.proc.stdout.readline().split()
        assert len(line) == 2, self.proc.stderr.read() if self.proc.stderr else line
        self.link, self.device = line
        self.started = time.monotonic()

    def stop(self) -> dict:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        self.proc.wait(timeout=60)
        assert self.proc.returncode == 0, self.proc.stderr.read() if self.proc.stderr else ""
        return vrobot.read_record(self.record)

    def kill(self) -> None:
        self.proc.kill()
        self.proc.wait(timeout=10)


def twmr_run(*args: str, cwd: Path | None = None) -> subprocess.Popen[str]:
    """Start ``twmr run ...`` in a subprocess."""
    return subprocess.Popen(
        [sys.executable, "-m", "twmr.cli", "run", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        stdin=subprocess.DEVNULL,
        text=True,
        cwd=cwd,
    )


def read_mcap(path: Path) -> dict[str, Any]:
    """Messages by topic (decoded JSON, with ``_log_time`` added) and metadata by name. Reads
    record by record, so a file cut by a kill reads up to the cut."""
    from mcap.exceptions import McapError
    from mcap.records import Channel, Message, Metadata
    from mcap.stream_reader import StreamReader

    out: dict[str, Any] = {"topics": {}, "metadata": {}}
    channels: dict[int, str] = {}
    with path.open("rb") as fh:
        try:
            for rec in StreamReader(fh, skip_magic=False).records:
                if isinstance(rec, Channel):
                    channels[rec.id] = rec.topic
                elif isinstance(rec, Message):
                    row = json.loads(rec.data)
                    row["_log_time"] = rec.log_time
                    out["topics"].setdefault(channels[rec.channel_id], []).append(row)
                elif isinstance(rec, Metadata):
                    out["metadata"][rec.name] = dict(rec.metadata)
        except (McapError, EOFError, ValueError, AssertionError):
            out["truncated"] = True
    return out


def first_not_armed_after(rec: dict, start: int) -> int | None:
    """The first robot tick at or after ``start`` whose status has ARMED clear."""
    st = rec["status"]
    idx = np.flatnonzero((st[start:] & ARMED) == 0)
    return int(rec["tick"][start + idx[0]]) if len(idx) else None


def last_arm_command_tick(log: dict) -> int:
    """The sensor tick answered by the host's last command with ARM."""
    rows = [r for r in log["topics"]["/control"] if r["flags"] & FLAG_ARM]
    assert rows, "the host never sent ARM"
    return int(rows[-1]["tick"])


#: Set by scripts/test.sh: the file where its background firmware build writes its exit
#: status when it ends (absent until then).
FIRMWARE_BUILD_STATUS = "TWMR_FIRMWARE_BUILD_STATUS"


def wait_for_firmware_build(timeout_s: float = 1800.0) -> None:
    """Under scripts/test.sh, wait for its background firmware build (QEMU and the PIL ELF)
    to end, and fail if it failed (its log is printed after pytest); elsewhere return at once.
    The tests that need the firmware run last (``conftest.py``), so this rarely waits."""
    status_file = os.environ.get(FIRMWARE_BUILD_STATUS)
    if not status_file:
        return
    path = Path(status_file)
    deadline = time.monotonic() + timeout_s
    while not path.exists():
        if time.monotonic() > deadline:
            pytest.fail(f"the background firmware build did not end within {timeout_s:.0f} s")
        time.sleep(0.5)
    status = path.read_text().strip()
    if status != "0":
        pytest.fail(
            f"the background firmware build failed (exit {status}); scripts/test.sh prints "
            "its log after pytest"
        )


def require_pil() -> None:
    """QEMU and the PIL firmware ELF (``twmr pil``), or: under CI a failure (build.sh installs
    and builds both, so their absence is a bug); elsewhere a skip that says how to get them.
    Waits for scripts/test.sh's background firmware build first."""
    wait_for_firmware_build()
    try:
        pil.check_elf(None)
        pil.find_qemu()
    except pil.PilError as e:
        why = f"processor-in-the-loop test needs QEMU and the PIL firmware: {e}"
        if os.environ.get("CI"):
            pytest.fail(f"{why} (under CI, firmware-bridge/boards/build.sh provides both)")
        print(why, file=sys.stderr)
        pytest.skip(why)


def command_message(tick: int, duty: tuple[float, float], flags: int) -> dict[str, Any]:
    """The Command message a test host sends in answer to the Sensor of tick ``tick`` (its low
    16 bits are sent): duty ``(left, right)`` as fractions of full PWM, ``flags``
    (``protocol.FLAG_*``). The one place tests build it."""
    d = [float(duty[0]), float(duty[1])]
    return {"type": "command", "tick": tick & 0xFFFF, "duty": d, "flags": flags}

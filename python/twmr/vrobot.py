"""The virtual robot server: the firmware-bridge logic on simulated peripherals over the SIL plant
(:class:`twmr._core.VirtualRobot`), behind a real byte path.

- ``serial``: the wire protocol on a pseudo-terminal; a host opens the printed device with
  pyserial exactly as it would open ``/dev/ttyACM0``.
- ``slcan``: a LAWICEL/slcan adapter on a pseudo-terminal, so python-can's real ``slcan``
  interface connects to it from another process.

Modes:

- ``lockstep``: one MCU tick per frame received from the host, so a run is deterministic and as
  fast as the host answers.
- ``realtime``: ticks on the wall clock with absolute deadlines; the firmware watchdog is live.

The server keeps its own record of ground truth and of the firmware's status and fault changes,
written (atomically) to ``record_path`` when it stops: MCAP for a ``.mcap`` path (the run-log
format of ``docs/LOG_FORMAT.md``, read by :func:`twmr.runlog.read_log`), numpy ``.npz``
otherwise.
"""

from __future__ import annotations

import json
import signal
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from . import _core
from ._files import atomic_output
from .link import CanFrame, SlcanServer, Ticker, TickStats, open_pty
from .runtime import robot_scenario
from .scenario import Scenario

LINKS = ("serial", "slcan")
MODES = ("lockstep", "realtime")
FAILSAFES = ("coast", "brake", "balance")


@dataclass
class ServeResult:
    """How a serve ended."""

    ticks: int
    reason: str
    record_path: Path | None
    #: The real-time ticker's counters (deadlines missed, lateness); None in lock step.
    ticker: TickStats | None = None


def write_record(robot: Any, path: Path, meta: dict[str, Any]) -> Path:
    """Write the robot's ground truth, events and ``meta`` to ``path``, atomically (a temporary
    file and a rename, so a reader never sees half a record).

    Parameters
    ----------
    robot : twmr._core.VirtualRobot
        The robot.
    path : Path
        Output file: ``.mcap`` writes the run-log format (``docs/LOG_FORMAT.md``: channels
        ``/truth`` and ``/events``, metadata ``twmr.vrobot``, see
        :func:`twmr.runlog.write_vrobot_log`); any other name writes the numpy ``.npz`` record.
    meta : dict
        ``scenario``, ``link``, ``mode``, ``failsafe``, ``watchdog_ticks``, ``stopped_by``;
        ``released_at``, ``fallen_at`` and ``period_s`` [s] are added from the robot.

    Returns
    -------
    Path
        The file written.
    """
    truth = robot.truth()
    events = robot.events()
    meta = dict(meta)
    meta["released_at"] = truth["released_at"]
    meta["fallen_at"] = truth["fallen_at"]
    meta["period_s"] = robot.period_s
    path = Path(path)
    if path.suffix.lower() == ".mcap":
        from .runlog import write_vrobot_log

        return write_vrobot_log(path, truth, events, meta)
    arrays = {
        "tick": truth["tick"],
        "time_s": truth["time_s"],
        "states": truth["states"],
        "duty": truth["duty"],
        "status": truth["status"],
        "faults": truth["faults"],
        "event_tick": np.asarray([e["tick"] for e in events], dtype=np.int64),
        "event_status": np.asarray([e["status"] for e in events], dtype=np.int64),
        "event_faults": np.asarray([e["faults"] for e in events], dtype=np.int64),
    }
    arrays["meta_json"] = np.asarray(json.dumps(meta))
    with atomic_output(path) as tmp, tmp.open("wb") as fh:
        np.savez(fh, **arrays)
    return path


def read_record(path: str | Path) -> dict[str, Any]:
    """Load a record written by :func:`write_record`, MCAP or ``.npz`` (told apart by the
    file's first bytes).

    Returns
    -------
    dict
        ``tick``, ``time_s``, ``states`` (n, 4), ``duty`` (n, 2), ``status``, ``faults``,
        ``event_tick``, ``event_status``, ``event_faults`` (numpy arrays) and ``meta`` (the
        metadata, with ``released_at``, ``fallen_at`` and ``period_s``): the same for either
        format.
    """
    from . import runlog

    with open(path, "rb") as fh:
        is_mcap = fh.read(len(runlog.MAGIC)) == runlog.MAGIC
    if is_mcap:
        return runlog.vrobot_record(runlog.read_log(path))
    with np.load(path) as z:
        out = {k: z[k] for k in z.files if k != "meta_json"}
        out["meta"] = json.loads(str(z["meta_json"]))
    return out


def _split_frames(buf: bytearray) -> list[bytes]:
    """Cut complete serial frames (ending in 0x00) off the front of ``buf``."""
    out: list[bytes] = []
    while True:
        i = buf.find(0)
        if i < 0:
            return out
        out.append(bytes(buf[: i + 1]))
        del buf[: i + 1]


def serve(
    scenario: Scenario,
    link: str = "serial",
    mode: str = "lockstep",
    failsafe: str = "balance",
    watchdog_ticks: int = 50,
    can_base_id: int = 0x100,
    max_ticks: int | None = None,
    duration_s: float | None = None,
    idle_timeout_s: float = 10.0,
    record_path: str | Path | None = None,
    announce: Callable[[str], None] = print,
) -> ServeResult:
    """Serve a virtual robot until a limit is reached or SIGTERM/SIGINT arrives.

    Parameters
    ----------
    scenario : Scenario
        The robot and its world (run with DC motors and modelled sensors).
    link : {"serial", "slcan"}
        Byte path served on a new pseudo-terminal; the first line announced is
        ``"<link> <device>"``.
    mode : {"lockstep", "realtime"}
        See the module docs.
    failsafe : {"coast", "brake", "balance"}
        What the firmware does when the host goes silent.
    watchdog_ticks : int
        Ticks without a valid command before the failsafe acts.
    can_base_id : int
        CAN node base id (slcan).
    max_ticks, duration_s : optional
        Stop after this many ticks / this much robot time [s].
    idle_timeout_s : float
        Lockstep only: stop when the host has sent nothing for this long [s].
    record_path : path, optional
        Where to write the record when the server stops.
    announce : callable
        Receives the ``"<link> <device>"`` line (printed and flushed by default).
    """
    if link not in LINKS:
        raise ValueError(f"link {link!r}: allowed are {', '.join(LINKS)}")
    if mode not in MODES:
        raise ValueError(f"mode {mode!r}: allowed are {', '.join(MODES)}")
    if failsafe not in FAILSAFES:
        raise ValueError(f"failsafe {failsafe!r}: allowed are {', '.join(FAILSAFES)}")
    sc = robot_scenario(scenario)
    robot = _core.VirtualRobot(
        sc.to_json(),
        failsafe=failsafe,
        watchdog_ticks=watchdog_ticks,
        can_base_id=can_base_id,
        lockstep=mode == "lockstep",
    )
    if duration_s is not None:
        limit = int(round(duration_s / sc.period_s))
        max_ticks = limit if max_ticks is None else min(max_ticks, limit)
    pty = open_pty()
    slcan = SlcanServer(pty.master_fd, fd_capable=True) if link == "slcan" else None
    stop = {"reason": ""}

    def on_signal(signum: int, _frame: object) -> None:
        stop["reason"] = signal.Signals(signum).name

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGTERM, signal.SIGINT)}
    announce(f"{link} {pty.device}")
    buf = bytearray()

    realtime = mode == "realtime"
    ticker: Ticker | None = None

    def tick_serial(data: bytes) -> None:
        out = robot.tick(data)
        if not out:
            return
        if not realtime:
            pty.write(out)
        elif pty.write(out, timeout_s=0.0) < len(out):
            # nobody is reading (the host died): a UART would just send into the void, so
            # drop what is queued rather than stall the robot's clock
            pty.flush_follower_input()
            pty.write(out, timeout_s=0.0)

    def tick_can(frames: list[CanFrame]) -> None:
        assert slcan is not None
        rx = [(f.arbitration_id, bytes(f.data), f.is_fd) for f in frames]
        for arb, data, fd in robot.tick_can(rx):
            slcan.send(CanFrame(arb, bytes(data), is_fd=fd))

    def lockstep_round() -> int:
        """One tick per frame the host sent since the last round; returns the tick count."""
        if slcan is not None:
            frames_can = slcan.poll(0.05)
            for f in frames_can:
                tick_can([f])
            return len(frames_can)
        if not pty.wait_readable(0.05):
            return 0
        buf.extend(pty.read())
        frames = _split_frames(buf)
        for frame in frames:
            tick_serial(frame)
        return len(frames)

    try:
        if mode == "lockstep":
            last = time.monotonic()
            while not stop["reason"]:
                if max_ticks is not None and robot.ticks >= max_ticks:
                    stop["reason"] = "max_ticks"
                    break
                if time.monotonic() - last > idle_timeout_s:
                    stop["reason"] = "idle"
                    break
                if lockstep_round():
                    last = time.monotonic()
        else:
            ticker = Ticker(sc.period_s)
            while not stop["reason"]:
                if max_ticks is not None and robot.ticks >= max_ticks:
                    stop["reason"] = "max_ticks"
                    break
                ticker.wait()
                if slcan is None:
                    tick_serial(pty.read())
                else:
                    tick_can(slcan.poll(0.0))
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        path = None
        if record_path is not None:
            meta = {
                "scenario": sc.name,
                "link": link,
                "mode": mode,
                "failsafe": failsafe,
                "watchdog_ticks": watchdog_ticks,
                "stopped_by": stop["reason"] or "error",
            }
            path = write_record(robot, Path(record_path), meta)
        pty.close()
    return ServeResult(
        ticks=int(robot.ticks),
        reason=stop["reason"],
        record_path=path,
        ticker=ticker.stats() if ticker is not None else None,
    )

"""The virtual robot server: the firmware-bridge logic on simulated peripherals over the SIL plant
(:class:`twmr._core.VirtualRobot`), behind a real byte path.

- ``serial``: the wire protocol on a pseudo-terminal; a host opens the printed device with
  pyserial exactly as it would open ``/dev/ttyACM0``.
- ``slcan``: a LAWICEL/slcan adapter on a pseudo-terminal, so python-can's real ``slcan``
  interface connects to it from another process.

Modes:

- ``lockstep``: one MCU tick per Command frame received from the host (a Hello, a parameter
  request or a heartbeat is answered without a tick), so a run is deterministic and as fast as
  the host answers.
- ``realtime``: ticks on the wall clock with absolute deadlines; the firmware watchdog is live.
  The ticker is a Rust thread (:class:`twmr._core.RealtimeRunner`, ``ismc_vrobot::realtime``)
  that owns the robot and the pty while it runs: ``clock_nanosleep`` to an absolute deadline on
  ``CLOCK_MONOTONIC`` less a spin margin, then a spin, then a non-blocking read, one tick and a
  non-blocking write, for the serial protocol and for slcan alike, with no Python and no GIL
  in the loop. ``ticker="python"`` keeps the older Python loop (:class:`twmr.link.Ticker`), as
  a fallback and as the benchmarks' reference.

The server keeps its own record of ground truth and of the firmware's status and fault changes,
written (atomically) to ``record_path`` when it stops: MCAP for a ``.mcap`` path (the run-log
format of ``docs/LOG_FORMAT.md``, read by :func:`twmr.runlog.read_log`), numpy ``.npz``
otherwise.
"""

from __future__ import annotations

import json
import math
import signal
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from . import _core, protocol
from ._files import atomic_output
from .link import CanFrame, SlcanServer, Ticker, TickStats, open_pty
from .scenario import Scenario, robot_scenario

LINKS = ("serial", "slcan")
MODES = ("lockstep", "realtime")
#: Real-time tickers: the Rust thread, or the older Python loop.
TICKERS = ("rust", "python")
FAILSAFES = tuple(protocol.FAILSAFE_MODES)


def _flag(name: str) -> str:
    return f"{name} (--{name.replace('_', '-')})"


def _whole(name: str, value: object, lo: int, hi: int | None, allowed: str) -> int:
    """``value`` as an int if it is a whole number in ``lo..=hi``; else ValueError naming the
    argument (and its command-line flag), the value and ``allowed``."""
    n: int | None = None
    if isinstance(value, int) and not isinstance(value, bool):
        n = value
    elif isinstance(value, float) and value.is_integer():
        n = int(value)
    if n is None or n < lo or (hi is not None and n > hi):
        raise ValueError(f"{_flag(name)} = {value!r}: must be a whole number {allowed}")
    return n


def _positive(name: str, value: object) -> float:
    """``value`` as a float if it is a finite number > 0; else ValueError as :func:`_whole`."""
    x: float | None = None
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        x = float(value)
    if x is None or not (math.isfinite(x) and x > 0):
        raise ValueError(f"{_flag(name)} = {value!r}: must be a finite number > 0")
    return x


def check_serve_args(
    watchdog_ticks: object,
    can_base_id: object,
    max_ticks: object,
    duration_s: object,
    idle_timeout_s: object,
) -> tuple[int, int, int | None, float | None, float]:
    """Check :func:`serve`'s numeric arguments against the protocol (``watchdog_ticks`` within
    the WatchdogTicks parameter's range, ``can_base_id`` a node base of the 11-bit CAN id map)
    and the server's own limits; returns them normalised.

    Raises
    ------
    ValueError
        Naming the argument, its command-line flag, the value and what is allowed.
    """
    wd = protocol.PARAMS["watchdog_ticks"]
    wd_ticks = _whole(
        "watchdog_ticks",
        watchdog_ticks,
        int(wd.min),
        int(wd.max),
        f"within {wd.allowed()} (the protocol's watchdog_ticks range)",
    )
    step, top = protocol.CAN_IDS_PER_NODE, protocol.CAN_BASE_MAX
    allowed = (
        f"a multiple of 0x{step:x} from 0x0 to 0x{top:x} (each CAN node owns {step} ids of "
        "the 11-bit id map, from its base)"
    )
    base = _whole("can_base_id", can_base_id, 0, None, f"that is {allowed}")
    if base % step or base > top:
        raise ValueError(f"{_flag('can_base_id')} = 0x{base:x}: must be {allowed}")
    ticks = None if max_ticks is None else _whole("max_ticks", max_ticks, 1, None, ">= 1")
    duration = None if duration_s is None else _positive("duration_s", duration_s)
    return wd_ticks, base, ticks, duration, _positive("idle_timeout_s", idle_timeout_s)


@dataclass
class ServeResult:
    """How a serve ended."""

    ticks: int
    reason: str
    record_path: Path | None
    #: The real-time ticker's counters (deadlines missed, lateness); None in lock step.
    ticker: TickStats | None = None
    #: Which real-time ticker ran: ``"rust"`` or ``"python"``; None in lock step.
    ticker_kind: str | None = None
    #: The Rust runner's own counters (:meth:`twmr._core.RealtimeRunner.stop`: scheduling,
    #: bytes in, out and dropped, the slcan adapter's counters); None otherwise.
    runner: dict[str, Any] | None = None


def ticker_meta(kind: str, stats: TickStats, sched: str | None = None) -> dict[str, Any]:
    """The real-time ticker's figures as flat record metadata.

    Parameters
    ----------
    kind : {"rust", "python"}
        Which ticker ran.
    stats : TickStats
        Its counters.
    sched : str, optional
        The scheduling it ran under (the Rust runner's ``sched``).

    Returns
    -------
    dict
        ``ticker``, ``ticker_sched``, ``ticks_served``, ``ticks_missed``, ``missed_per_1e5``
        (missed over served + missed deadlines, x 1e5), ``lateness_p50_us``,
        ``lateness_p99_us``, ``lateness_max_us`` [us].
    """
    every = stats.count + stats.missed
    return {
        "ticker": kind,
        "ticker_sched": sched,
        "ticks_served": stats.count,
        "ticks_missed": stats.missed,
        "missed_per_1e5": stats.missed / every * 1e5 if every else 0.0,
        "lateness_p50_us": stats.lateness_p50_s * 1e6,
        "lateness_p99_us": stats.lateness_p99_s * 1e6,
        "lateness_max_us": stats.lateness_max_s * 1e6,
    }


def ticker_line(meta: dict[str, Any]) -> str:
    """One line for a person from :func:`ticker_meta`'s dict: ``"ticker: rust, 60001
    deadlines served, 2 missed (3.3 per 1e5); lateness p50 1.2 us, p99 48.0 us, max 812.4 us;
    SCHED_OTHER"``."""
    line = (
        f"ticker: {meta['ticker']}, {meta['ticks_served']} deadlines served, "
        f"{meta['ticks_missed']} missed ({meta['missed_per_1e5']:.1f} per 1e5); lateness p50 "
        f"{meta['lateness_p50_us']:.1f} us, p99 {meta['lateness_p99_us']:.1f} us, max "
        f"{meta['lateness_max_us']:.1f} us"
    )
    return line + (f"; {meta['ticker_sched']}" if meta.get("ticker_sched") else "")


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
        "yaw": truth["yaw"],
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
        ``yaw`` (n, 4: the true heading [rad], yaw rate [rad/s] and world position X, Y [m];
        zeros in an MCAP record written before the plant turned, absent from such an .npz),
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
    can_base_id: int = protocol.DEFAULT_CAN_BASE,
    max_ticks: int | None = None,
    duration_s: float | None = None,
    idle_timeout_s: float = 10.0,
    record_path: str | Path | None = None,
    announce: Callable[[str], None] = print,
    on_stand: bool = False,
    can_fd: bool = False,
    ticker: str = "rust",
    rt_priority: int | None = None,
    lock_memory: bool = False,
    describe: bool = True,
    reset_at_s: float | None = None,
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
        Ticks without a valid command before the failsafe acts (the protocol's
        ``watchdog_ticks`` range, :data:`twmr.protocol.PARAMS`).
    can_base_id : int
        CAN node base id (slcan): a multiple of 16 up to 0x7F0.
    max_ticks, duration_s : optional
        Stop after this many ticks (>= 1) / this much robot time [s] (finite, > 0).
    idle_timeout_s : float
        Lockstep only: stop when the host has sent nothing for this long [s] (finite, > 0).
    record_path : path, optional
        Where to write the record when the server stops.
    announce : callable
        Receives the ``"<link> <device>"`` line (printed and flushed by default).
    on_stand : bool
        Put the robot on a stand: the body held upright and fixed, each wheel free to turn
        under its motor (for ``twmr calibrate``).
    can_fd : bool
        slcan: send the sensor as one CAN FD frame (the ``--fd`` layout) instead of the
        classic cyclic frames.
    ticker : {"rust", "python"}
        Real time only: the Rust runner thread (default), or the older Python loop.
    rt_priority : int, optional
        Rust ticker only: try ``SCHED_FIFO`` at this priority (1..99) for its thread; falls
        back silently to normal scheduling when refused (the result's ``runner["sched"]`` and
        the record say what ran).
    lock_memory : bool
        Rust ticker only: try ``mlockall`` for the run (falls back silently). It locks the
        whole process, and a killed server then exits more slowly (its locked pages are
        released before the pty closes: 80 ms on the shared VM, which a host that watches for
        the cable pull sees).
    describe : bool
        The firmware describes itself (``caps::DESCRIBE``: its encoder counts, gear ratio,
        encoder signs and IMU pitch sign, from the scenario's robot file). False serves
        firmware older than the Describe message (``twmr virtual-robot --no-describe``).
    reset_at_s : float, optional
        A test aid: the MCU resets at this robot time [s] (finite, > 0; rounded to a tick),
        as after a brown-out (``VirtualRobot.inject("mcu_reset", ...)``).

    Returns
    -------
    ServeResult
        Ticks run, why it stopped, the record's path, and in real time the ticker's counters.

    Raises
    ------
    ValueError
        A bad argument (see :func:`check_serve_args`), before anything is opened.
    OSError
        The Rust runner stopped on an I/O error on the pty (after the record was written).
    """
    watchdog_ticks, can_base_id, max_ticks, duration_s, idle_timeout_s = check_serve_args(
        watchdog_ticks, can_base_id, max_ticks, duration_s, idle_timeout_s
    )
    if link not in LINKS:
        raise ValueError(f"link {link!r}: allowed are {', '.join(LINKS)}")
    if mode not in MODES:
        raise ValueError(f"mode {mode!r}: allowed are {', '.join(MODES)}")
    if failsafe not in FAILSAFES:
        raise ValueError(f"failsafe {failsafe!r}: allowed are {', '.join(FAILSAFES)}")
    if ticker not in TICKERS:
        raise ValueError(f"ticker {ticker!r}: allowed are {', '.join(TICKERS)}")
    if rt_priority is not None:
        rt_priority = _whole("rt_priority", rt_priority, 1, 99, "within 1 ..= 99")
    for name, given in (("rt_priority", rt_priority is not None), ("lock_memory", lock_memory)):
        if given and (mode != "realtime" or ticker != "rust"):
            raise ValueError(f"{_flag(name)}: applies to the Rust real-time ticker only")
    reset_at = None if reset_at_s is None else _positive("reset_at_s", reset_at_s)
    sc = robot_scenario(scenario)
    robot = _core.VirtualRobot(
        sc.to_json(),
        failsafe=failsafe,
        watchdog_ticks=watchdog_ticks,
        can_base_id=can_base_id,
        can_fd=can_fd,
        lockstep=mode == "lockstep",
        on_stand=on_stand,
        describe=describe,
    )
    if reset_at is not None:
        robot.inject("mcu_reset", int(round(reset_at / sc.period_s)))
    if duration_s is not None:
        limit = int(round(duration_s / sc.period_s))
        max_ticks = limit if max_ticks is None else min(max_ticks, limit)
    pty = open_pty()
    rust_ticker = mode == "realtime" and ticker == "rust"
    # the Rust runner has its own slcan adapter (a port of SlcanServer's rules)
    slcan = (
        SlcanServer(pty.master_fd, fd_capable=True) if link == "slcan" and not rust_ticker else None
    )
    stop = {"reason": ""}

    def on_signal(signum: int, _frame: object) -> None:
        stop["reason"] = signal.Signals(signum).name

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGTERM, signal.SIGINT)}
    announce(f"{link} {pty.device}")
    buf = bytearray()

    realtime = mode == "realtime"
    py_ticker: Ticker | None = None
    runner: _core.RealtimeRunner | None = None
    runner_stats: dict[str, Any] | None = None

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
        """One tick per Command frame the host sent since the last round (other frames are
        answered without one); returns the frames handled."""
        if slcan is not None:
            frames_can = slcan.poll(0.05)
            if frames_can:
                rx = [(f.arbitration_id, bytes(f.data), f.is_fd) for f in frames_can]
                for arb, data, fd in robot.lockstep_can(rx):
                    slcan.send(CanFrame(arb, bytes(data), is_fd=fd))
            return len(frames_can)
        if not pty.wait_readable(0.05):
            return 0
        buf.extend(pty.read())
        frames = _split_frames(buf)
        for frame in frames:
            out = robot.lockstep(frame)
            if out:
                pty.write(out)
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
        elif not rust_ticker:
            py_ticker = Ticker(sc.period_s)
            while not stop["reason"]:
                if max_ticks is not None and robot.ticks >= max_ticks:
                    stop["reason"] = "max_ticks"
                    break
                py_ticker.wait()
                if slcan is None:
                    tick_serial(pty.read())
                else:
                    tick_can(slcan.poll(0.0))
        else:
            runner = _core.RealtimeRunner(
                robot,
                pty.master_fd,
                follower_fd=pty.follower_fd,
                link=link,
                max_ticks=max_ticks,
                rt_priority=rt_priority,
                lock_memory=lock_memory,
            )
            # the Python thread only waits, with the GIL released; a signal's handler runs
            # between two waits
            while not stop["reason"] and not runner.wait(0.05):
                pass
            runner_stats = runner.stop()
            if not stop["reason"]:
                stop["reason"] = runner_stats["reason"]
    finally:
        if runner is not None:
            # hands the robot back (idempotent), whatever ended the serve
            runner_stats = runner.stop()
        for s, h in old.items():
            signal.signal(s, h)
        stats: TickStats | None = None
        if py_ticker is not None:
            stats = py_ticker.stats()
        elif runner_stats is not None:
            stats = TickStats(
                runner_stats["count"],
                runner_stats["missed"],
                runner_stats["lateness_p50_s"],
                runner_stats["lateness_p99_s"],
                runner_stats["lateness_max_s"],
            )
        path = None
        if record_path is not None:
            meta = {
                "scenario": sc.name,
                "link": link,
                "mode": mode,
                "failsafe": failsafe,
                "watchdog_ticks": watchdog_ticks,
                "on_stand": on_stand,
                "can_fd": can_fd,
                "stopped_by": stop["reason"] or "error",
            }
            if stats is not None:
                sched = None if runner_stats is None else runner_stats["sched"]
                meta.update(ticker_meta(ticker, stats, sched))
            path = write_record(robot, Path(record_path), meta)
        pty.close()
    if runner_stats is not None and runner_stats["error"]:
        raise OSError(f"the virtual robot's real-time runner stopped: {runner_stats['error']}")
    return ServeResult(
        ticks=int(robot.ticks),
        reason=stop["reason"],
        record_path=path,
        ticker=stats,
        ticker_kind=ticker if realtime else None,
        runner=runner_stats,
    )

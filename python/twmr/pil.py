"""Processor in the loop (PIL): the firmware, compiled for the MCU, runs on an emulated
Cortex-M0 under QEMU, and this process serves its peripherals from the SIL plant.

``twmr pil SCENARIO`` starts ``qemu-system-arm -M microbit`` with the board port
``firmware-bridge/boards/qemu-m0`` (built by ``firmware-bridge/boards/build.sh``; this module
builds nothing):

- the firmware's **UART0** is a pty that QEMU makes; its path is announced as
  ``serial /dev/pts/N``, the line ``twmr virtual-robot`` announces, and ``twmr run --serial``
  opens it like a robot's port;
- its **peripherals** (encoders, IMU, battery in; motor outputs out) come over semihosting,
  which QEMU connects to a unix socket of this process: :class:`twmr._core.PilPlant` (the
  virtual robot's plant, sensors and motors without its firmware) answers every tick.

The robot runs in lock-step, one tick per host frame, so QEMU's speed never shows in the
result. This process keeps the ground truth (the true state at every tick) and writes it
when it stops, in the virtual robot's record format (:func:`twmr.vrobot.write_record`).
QEMU is stopped on every way out: the end, SIGTERM, Ctrl-C, an error.
"""

from __future__ import annotations

import os
import select
import shutil
import signal
import socket
import subprocess
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .errors import TwmrError
from .scenario import Scenario

#: The board port's package (and ELF) name.
ELF_NAME = "twmr-qemu-m0"
#: The command that builds it.
BUILD_COMMAND = "bash firmware-bridge/boards/build.sh"
#: Where build.sh leaves it, from the repository root.
ELF_IN_REPO = Path("target/mcu/thumbv6m-none-eabi/release") / ELF_NAME
#: QEMU's machine: the BBC micro:bit, an nRF51822 with a Cortex-M0 (ARMv6-M only).
MACHINE = "microbit"
QEMU = "qemu-system-arm"


class PilError(TwmrError):
    """The PIL robot could not be set up or stopped early: a missing ELF or QEMU (the message
    says how to get them), QEMU failing to start, or the emulated MCU refusing its
    configuration or panicking."""


def default_elf() -> Path:
    """The firmware ELF: ``$TWMR_PIL_ELF`` if set, else where build.sh puts it in this
    source tree."""
    env = os.environ.get("TWMR_PIL_ELF")
    if env:
        return Path(env)
    return Path(__file__).resolve().parents[2] / ELF_IN_REPO


def check_elf(elf: str | Path | None) -> Path:
    """The ELF to run, or PilError naming the build command when it is missing."""
    path = Path(elf) if elf is not None else default_elf()
    if not path.is_file():
        raise PilError(
            f"the PIL firmware {path} is missing: build it with `{BUILD_COMMAND}` from the "
            "repository root (it needs Debian's rustc-web, rust-web-src and lld, or rustup's "
            "thumbv6m-none-eabi target), or give its path with --elf or TWMR_PIL_ELF"
        )
    return path


def find_qemu() -> str:
    """The path of ``qemu-system-arm``, or PilError saying how to install it."""
    exe = shutil.which(QEMU)
    if exe is None:
        raise PilError(
            f"{QEMU} is not installed: `apt-get install qemu-system-arm` (Debian's QEMU 7.2 "
            "runs the micro:bit machine); build.sh installs it under CI"
        )
    return exe


def qemu_command(qemu: str, elf: Path, plant_socket: Path, extra: Sequence[str] = ()) -> list[str]:
    """QEMU's command line: the micro:bit with the ELF, UART0 on a new pty, the semihosting
    console on a client socket to ``plant_socket``, nothing else (no monitor, no display)."""
    return [
        qemu,
        "-M",
        MACHINE,
        "-nodefaults",
        "-display",
        "none",
        "-serial",
        "pty",
        "-chardev",
        f"socket,id=plant,path={plant_socket}",
        "-semihosting-config",
        "enable=on,target=native,chardev=plant",
        *extra,
        "-kernel",
        str(elf),
    ]


@dataclass
class ServeResult:
    """How a PIL serve ended."""

    ticks: int
    reason: str
    record_path: Path | None
    #: The pty of the firmware's UART0.
    device: str
    #: The error that ended it, if one did (the MCU panicked, QEMU exited, ...).
    error: str = ""


def _die_with_parent() -> None:
    """In the QEMU child before exec: be killed when this process dies, however it dies (a
    SIGKILLed ``twmr pil`` must not leave an emulator behind). Linux only; elsewhere a no-op."""
    import ctypes
    import ctypes.util

    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c"), use_errno=True)
        libc.prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


class _Qemu:
    """QEMU in a child process, its output in a file, stopped by :meth:`stop` (idempotent)."""

    def __init__(self, cmd: list[str], log_path: Path) -> None:
        self.log_path = log_path
        self._log = log_path.open("wb")
        self.proc = subprocess.Popen(
            cmd,
            stdin=subprocess.DEVNULL,
            stdout=self._log,
            stderr=subprocess.STDOUT,
            preexec_fn=_die_with_parent,
        )

    def output(self) -> str:
        return self.log_path.read_text(errors="replace")

    def pty(self, timeout_s: float) -> str:
        """The pty QEMU announces for UART0 (``char device redirected to /dev/pts/N``)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for line in self.output().splitlines():
                if line.startswith("char device redirected to ") and "serial0" in line:
                    return line.split()[4]
            if self.proc.poll() is not None:
                break
            time.sleep(0.01)
        raise PilError(f"QEMU did not start its UART pty: {self.output().strip() or 'no output'}")

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=3)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=3)
        self._log.close()


def _exchange(conn: socket.socket, plant: Any, timeout_s: float) -> bool:
    """One round: what the MCU sent (waiting up to ``timeout_s``) into the plant, the
    answers back. False when nothing came; PilError when QEMU closed the link."""
    ready, _, _ = select.select([conn], [], [], timeout_s)
    if not ready:
        return False
    data = conn.recv(65536)
    if not data:
        raise PilError("QEMU closed the PIL link (the emulator exited)")
    try:
        out = plant.feed(data)
    except RuntimeError as e:
        raise PilError(str(e)) from None
    if out:
        conn.sendall(out)
    return True


def _boot(
    conn: socket.socket,
    plant: Any,
    follower: int,
    timeout_s: float,
    stopped: Callable[[], str] = lambda: "",
) -> None:
    """Configure the MCU, then probe until its 0x00 comes out of the pty: QEMU connects a pty
    only once it sees it opened, polling once a second, and drops what the guest writes
    before that. After this, the UART and the pty are connected for good (``follower`` stays
    open), and nothing is left to read on the pty."""
    deadline = time.monotonic() + timeout_s

    def check() -> None:
        if stopped():
            raise PilError(f"stopped by {stopped()} while the emulated MCU booted")

    while plant.phase != "ready":
        check()
        if time.monotonic() > deadline:
            raise PilError(f"the emulated MCU did not take its configuration in {timeout_s} s")
        _exchange(conn, plant, 0.05)
    while True:
        answered = plant.probes_answered
        conn.sendall(plant.probe())
        while plant.probes_answered == answered:
            check()
            if time.monotonic() > deadline:
                raise PilError(f"the emulated MCU did not answer a probe in {timeout_s} s")
            _exchange(conn, plant, 0.05)
        # the byte was written before the answer: it is in the pty now, or QEMU dropped it
        try:
            got = os.read(follower, 4096)
        except BlockingIOError:
            got = b""
        if got:
            return
        if time.monotonic() > deadline:
            raise PilError(f"QEMU did not connect the UART pty in {timeout_s} s")
        time.sleep(0.05)


def serve(
    scenario: Scenario,
    elf: str | Path | None = None,
    failsafe: str = "balance",
    watchdog_ticks: int = 50,
    max_ticks: int | None = None,
    duration_s: float | None = None,
    idle_timeout_s: float = 10.0,
    record_path: str | Path | None = None,
    announce: Callable[[str], None] = print,
    boot_timeout_s: float = 10.0,
    qemu_args: Sequence[str] = (),
) -> ServeResult:
    """Serve a PIL robot until a limit is reached, SIGTERM/SIGINT arrives or the emulator
    stops.

    Parameters
    ----------
    scenario : Scenario
        The robot and its world, run with DC motors and modelled sensors.
    elf : path, optional
        The firmware (default :func:`default_elf`).
    failsafe, watchdog_ticks, max_ticks, duration_s, idle_timeout_s, record_path, announce
        As :func:`twmr.vrobot.serve` in lock-step; ``announce`` gets ``"serial <pty>"``.
    boot_timeout_s : float
        Longest wait for QEMU and the firmware to come up [s].
    qemu_args : sequence of str
        Extra QEMU arguments (the benchmark adds its instruction-count plugin).

    Raises
    ------
    ValueError
        A bad argument, before anything starts.
    PilError
        The ELF or QEMU is missing, or the emulator did not come up.
    """
    from . import _core, protocol
    from .scenario import robot_scenario
    from .vrobot import FAILSAFES, check_serve_args, write_record

    watchdog_ticks, _, max_ticks, duration_s, idle_timeout_s = check_serve_args(
        watchdog_ticks, protocol.DEFAULT_CAN_BASE, max_ticks, duration_s, idle_timeout_s
    )
    if failsafe not in FAILSAFES:
        raise ValueError(f"failsafe {failsafe!r}: allowed are {', '.join(FAILSAFES)}")
    sc = robot_scenario(scenario)
    plant = _core.PilPlant(sc.to_json(), failsafe=failsafe, watchdog_ticks=watchdog_ticks)
    if duration_s is not None:
        limit = int(round(duration_s / sc.period_s))
        max_ticks = limit if max_ticks is None else min(max_ticks, limit)
    elf_path = check_elf(elf)
    qemu_exe = find_qemu()

    stop = {"reason": ""}

    def on_signal(signum: int, _frame: object) -> None:
        stop["reason"] = signal.Signals(signum).name

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGTERM, signal.SIGINT)}
    tmp = tempfile.TemporaryDirectory(prefix="twmr-pil-")
    sock_path = Path(tmp.name) / "plant.sock"
    listener = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    qemu: _Qemu | None = None
    conn: socket.socket | None = None
    follower: int | None = None
    device = ""
    announced = False
    error = ""
    try:
        listener.bind(str(sock_path))
        listener.listen(1)
        listener.settimeout(boot_timeout_s)
        qemu = _Qemu(
            qemu_command(qemu_exe, elf_path, sock_path, qemu_args), Path(tmp.name) / "qemu.log"
        )
        try:
            conn, _ = listener.accept()
        except TimeoutError:
            raise PilError(
                f"QEMU did not connect to the plant in {boot_timeout_s} s: {qemu.output()}"
            ) from None
        device = qemu.pty(boot_timeout_s)
        # held open for the whole serve, never read after the boot: QEMU then sees the pty
        # connected throughout and reads a host's first frame at once, host or no host
        follower = os.open(device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        _boot(conn, plant, follower, boot_timeout_s, lambda: stop["reason"])
        conn.sendall(plant.go())
        announce(f"serial {device}")
        announced = True
        last = time.monotonic()
        while not stop["reason"]:
            if max_ticks is not None and plant.ticks >= max_ticks:
                stop["reason"] = "max_ticks"
                break
            if time.monotonic() - last > idle_timeout_s:
                stop["reason"] = "idle"
                break
            if _exchange(conn, plant, 0.05):
                last = time.monotonic()
    except PilError as e:
        if not announced:
            raise
        error = str(e)
        stop["reason"] = "error"
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        if qemu is not None:
            qemu.stop()
        for c in (conn, listener):
            if c is not None:
                c.close()
        if follower is not None:
            os.close(follower)
        tmp.cleanup()
    path = None
    if record_path is not None:
        meta = {
            "scenario": sc.name,
            "link": "serial",
            "mode": "lockstep",
            "failsafe": failsafe,
            "watchdog_ticks": watchdog_ticks,
            "on_stand": False,
            "stopped_by": stop["reason"] or "error",
            "pil": f"{MACHINE} {elf_path}",
        }
        path = write_record(plant, Path(record_path), meta)
    return ServeResult(
        ticks=int(plant.ticks),
        reason=stop["reason"],
        record_path=path,
        device=device,
        error=error,
    )


def silent_host_frames(scenario: Scenario, armed_ticks: int, silent_ticks: int) -> list[bytes]:
    """A scripted lock-step host that arms and then goes silent, one frame per robot tick:
    hello, disarmed commands past the robot's boot calibration, ``armed_ticks`` armed
    commands at zero duty, then ``silent_ticks`` heartbeats (which do not feed the watchdog),
    so the MCU's balance failsafe takes over. The same frames drive the PIL robot
    (:func:`send_lockstep`) and the in-process virtual robot (``VirtualRobot.tick``), which is
    how the tests compare the MCU's own balance loop on both, and how ``benches/pil.py``
    measures its cost.

    ``scenario`` must be the robot's (:func:`twmr.scenario.robot_scenario`)."""
    from . import _core, protocol

    hello = {
        "type": "hello",
        "protocol_version": _core.PROTOCOL_VERSION,
        "schema_hash": _core.SCHEMA_HASH,
        "nonce": 0x5EED,
    }
    frames = [_core.encode_frame(hello, 0)]
    calibration = round(float(scenario.config["sensors"]["calibration_s"]) / scenario.period_s)
    for i in range(calibration + 10 + armed_ticks):
        flags = protocol.FLAG_ARM if i >= calibration + 10 else 0
        # frame i + 1 is tick i + 1: its command answers the sensor of tick i
        cmd = {"type": "command", "tick": i & 0xFFFF, "duty": [0.0, 0.0], "flags": flags}
        frames.append(_core.encode_frame(cmd, (i + 1) & 0xFF))
    for i in range(silent_ticks):
        hb = {"type": "heartbeat", "tick": i, "uptime_ms": i}
        frames.append(_core.encode_frame(hb, i & 0xFF))
    return frames


def send_lockstep(device: str, frames: Sequence[bytes], timeout_s: float = 10.0) -> None:
    """Send ``frames`` to the lock-step robot on ``device``, each after the robot's sensor
    frame answering the one before (so: one tick each).

    Raises
    ------
    PilError
        When the robot sends no sensor frame for ``timeout_s``.
    """
    from . import _core
    from .link import SerialLink

    decoder = _core.FrameDecoder()
    with SerialLink(device, timeout_s=0.001) as port:
        for f in frames:
            port.write(f)
            deadline = time.monotonic() + timeout_s
            while not any(m["type"] == "sensor" for _, m in decoder.feed(port.read(1, 0.5))):
                if time.monotonic() > deadline:
                    raise PilError(f"the robot on {device} sent no sensor frame in {timeout_s} s")


__all__ = [
    "send_lockstep",
    "silent_host_frames",
    "PilError",
    "ServeResult",
    "check_elf",
    "default_elf",
    "find_qemu",
    "qemu_command",
    "serve",
]

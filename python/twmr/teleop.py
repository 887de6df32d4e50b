"""Driving the robot from the terminal's keys: ``twmr run ... --teleop``.

The keys set a *latched* velocity setpoint, as a cruise control does; the robot keeps the last
one until a key changes it:

=====================  ===============================================================
key                    what it does
=====================  ===============================================================
Up, ``w``              forward speed setpoint + ``v_step_mps`` (0.05 m/s), at most ``v_max_mps``
Down, ``s``            forward speed setpoint - ``v_step_mps`` (slower, then backwards)
Left, ``a``            yaw-rate setpoint + ``omega_step_radps`` (0.25 rad/s): turn left
Right, ``d``           yaw-rate setpoint - ``omega_step_radps``: turn right
space                  both setpoints to zero at once (the robot decelerates within the
                       robot's acceleration and jerk limits and balances on the spot)
``q``                  the normal safe stop of the run (exit status 0), as its end would be
Ctrl-C                 the same safe stop, as a signal (exit status 130)
any other key          nothing but "the operator is here" (it restarts the idle timer)
=====================  ===============================================================

Why latched, and re-sent: a terminal reports key presses, never releases, and a held key
repeats only after a delay (250-660 ms on common terminals) that is as long as the core's
0.5 s deadman, so "drive while the key is held" cannot be done reliably from a terminal. The
teleop therefore re-sends its latched setpoint every ``resend_s`` (0.1 s): the core's deadman
stays a guard against a setpoint source that dies, not against the operator. Against an
operator who stops paying attention there is the **idle stop**: when no key has been pressed
for ``idle_s`` (5 s by default, ``--teleop-idle-s``; 0 turns it off) while the setpoint is not
zero, the teleop sets it to zero and says so; the robot keeps balancing. Keys pressed before the
robot is armed are ignored (the robot starts at rest), and the terminal's line discipline is
flushed when the teleop takes the terminal, so nothing typed earlier drives it.

The terminal is put in cbreak mode (no echo, no line buffering, reads that never block; Ctrl-C
still raises SIGINT) with Ctrl-Z and Ctrl-\\ disabled (a suspended or core-dumped host would
leave the robot to the MCU's watchdog), and is restored on every way out: the end, ``q``,
Ctrl-C, SIGTERM, SIGHUP, an exception, link loss, the forced exit of a second Ctrl-C, and at
interpreter exit as a last resort. A terminal that goes away (end of input) sets the setpoint
to zero with a warning; the run goes on balancing until its end or a signal (a hung-up
terminal also sends SIGHUP, which stops the run safely).
"""

from __future__ import annotations

import atexit
import math
import os
import select
import sys
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from .errors import TwmrError

if TYPE_CHECKING:
    from .host import FieldHost

__all__ = [
    "KeyDecoder",
    "KeyboardTeleop",
    "RawTerminal",
    "TeleopError",
    "TeleopSettings",
    "TeleopState",
    "require_tty",
]


class TeleopError(TwmrError, ValueError):
    """``--teleop`` cannot run here (stdin is not a terminal), or a teleop setting is out of
    range."""


@dataclass(frozen=True)
class TeleopSettings:
    """The keyboard teleop's steps and limits (SI units).

    Attributes
    ----------
    v_step_mps : float
        Forward speed change per Up/Down press [m/s].
    omega_step_radps : float
        Yaw-rate change per Left/Right press [rad/s].
    v_max_mps : float
        Largest forward speed setpoint, either way [m/s].
    omega_max_radps : float
        Largest yaw-rate setpoint, either way [rad/s]; 0 when the robot has no yaw loop
        (Left and Right then do nothing).
    idle_s : float
        No key for this long with a non-zero setpoint: the setpoint goes to zero [s]; 0 off.
    resend_s : float
        The latched setpoint is re-sent this often [s] (well inside the core's deadman).
    """

    v_step_mps: float = 0.05
    omega_step_radps: float = 0.25
    v_max_mps: float = 0.5
    omega_max_radps: float = 1.5
    idle_s: float = 5.0
    resend_s: float = 0.1

    def __post_init__(self) -> None:
        for name in ("v_step_mps", "omega_step_radps", "v_max_mps"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise TeleopError(f"teleop {name} = {v!r}: must be a finite number > 0")
        w = self.omega_max_radps
        if not (isinstance(w, (int, float)) and math.isfinite(w) and w >= 0):
            raise TeleopError(f"teleop omega_max_radps = {w!r}: must be a finite number >= 0")
        if self.v_step_mps > self.v_max_mps or (0 < w < self.omega_step_radps):
            raise TeleopError(
                f"teleop steps ({self.v_step_mps} m/s, {self.omega_step_radps} rad/s) must not "
                f"exceed the limits ({self.v_max_mps} m/s, {self.omega_max_radps} rad/s)"
            )
        if not (math.isfinite(self.idle_s) and self.idle_s >= 0):
            raise TeleopError(
                f"--teleop-idle-s {self.idle_s}: must be a finite number of seconds >= 0 (0: off)"
            )
        if not (math.isfinite(self.resend_s) and 0 < self.resend_s <= 0.25):
            raise TeleopError(f"teleop resend_s = {self.resend_s}: must be in (0, 0.25] s")


# ---------------------------------------------------------------- keys

#: The key names :class:`KeyDecoder` gives.
KEYS = ("up", "down", "left", "right", "space", "quit", "other")

_ARROWS = {b"A": "up", b"B": "down", b"C": "right", b"D": "left"}
_LETTERS = {
    ord("w"): "up",
    ord("W"): "up",
    ord("s"): "down",
    ord("S"): "down",
    ord("a"): "left",
    ord("A"): "left",
    ord("d"): "right",
    ord("D"): "right",
    ord(" "): "space",
    ord("q"): "quit",
    ord("Q"): "quit",
}
_ESC = 0x1B


class KeyDecoder:
    """Terminal input bytes to key names (:data:`KEYS`).

    Arrows come as ``ESC [ A`` (normal cursor mode), ``ESC O A`` (application mode) or with a
    modifier, ``ESC [ 1 ; 5 A``; a sequence cut between two reads is kept for the next one.
    An ESC that nothing follows within ``esc_timeout_s`` is the Escape key (``other``).
    """

    def __init__(self, esc_timeout_s: float = 0.05) -> None:
        self._buf = b""
        self._since = 0.0
        self.esc_timeout_s = esc_timeout_s

    @property
    def pending(self) -> bool:
        """Bytes of an unfinished sequence are kept."""
        return bool(self._buf)

    def feed(self, data: bytes, now_s: float | None = None) -> list[str]:
        """The keys in ``data`` (and in what was kept from the previous call)."""
        now = time.monotonic() if now_s is None else now_s
        buf = self._buf + data
        keys: list[str] = []
        i = 0
        while i < len(buf):
            b = buf[i]
            if b != _ESC:
                keys.append(_LETTERS.get(b, "other"))
                i += 1
                continue
            # an escape sequence: ESC [ params final, or ESC O final
            if i + 1 >= len(buf):
                break  # cut: wait for the rest
            intro = buf[i + 1 : i + 2]
            if intro not in (b"[", b"O"):
                keys.append("other")  # Alt+key, or a lone Escape before another key
                i += 1
                continue
            j = i + 2
            while j < len(buf) and (0x30 <= buf[j] <= 0x3F):  # parameter bytes
                j += 1
            if j >= len(buf):
                break  # cut
            final = buf[j : j + 1]
            keys.append(_ARROWS.get(final, "other"))
            i = j + 1
        rest = buf[i:]
        if rest and data:
            self._since = now
        self._buf = rest
        if self._buf and now - self._since >= self.esc_timeout_s:
            # nothing completed the sequence: it was the Escape key (and whatever followed)
            keys.append("other")
            self._buf = b""
        return keys


class TeleopState:
    """The latched setpoint and what each key does to it (no I/O, so it is tested alone).

    The setpoint is held as whole steps, so pressing Up then Down gives exactly zero.
    """

    def __init__(self, settings: TeleopSettings) -> None:
        self.settings = settings
        self.v_steps = 0
        self.w_steps = 0
        self._v_top = int(math.floor(settings.v_max_mps / settings.v_step_mps + 1e-9))
        self._w_top = int(math.floor(settings.omega_max_radps / settings.omega_step_radps + 1e-9))

    @property
    def setpoint(self) -> tuple[float, float]:
        """``(v_mps, omega_radps)``."""
        st = self.settings
        return (self.v_steps * st.v_step_mps, self.w_steps * st.omega_step_radps)

    def zero(self) -> None:
        """Both setpoints to zero."""
        self.v_steps = self.w_steps = 0

    def press(self, key: str) -> bool:
        """Apply one key; returns True when the run should stop (``quit``)."""
        if key == "up":
            self.v_steps = min(self.v_steps + 1, self._v_top)
        elif key == "down":
            self.v_steps = max(self.v_steps - 1, -self._v_top)
        elif key == "left":
            self.w_steps = min(self.w_steps + 1, self._w_top)
        elif key == "right":
            self.w_steps = max(self.w_steps - 1, -self._w_top)
        elif key == "space":
            self.zero()
        elif key == "quit":
            return True
        return False


# ---------------------------------------------------------------- the terminal


def require_tty(stream: Any = None, flag: str = "--teleop") -> int:
    """The file descriptor of ``stream`` (default stdin) if it is a terminal.

    Raises
    ------
    TeleopError
        When it is not (a pipe, a file, /dev/null), before anything is connected.
    """
    stream = sys.stdin if stream is None else stream
    try:
        fd = stream.fileno()
    except (AttributeError, OSError, ValueError):
        fd = -1
    if fd < 0 or not os.isatty(fd):
        raise TeleopError(
            f"{flag} reads keys from the terminal, but stdin is not a terminal (a pipe, a file "
            "or /dev/null); run it in a terminal, or drive from a program with --setpoints FILE "
            "or FieldHost.set_velocity"
        )
    return fd


class RawTerminal:
    """A terminal in cbreak mode for the teleop, restored on :meth:`restore` (idempotent,
    never raises; also registered with :mod:`atexit`).

    Cbreak: no echo, no line buffering, reads return at once (``VMIN = VTIME = 0``); signals
    stay on (Ctrl-C is SIGINT) but Ctrl-Z (``VSUSP``) and Ctrl-\\\\ (``VQUIT``) are disabled.
    Pending input is flushed on entry.
    """

    def __init__(self, fd: int) -> None:
        import termios

        self.fd = fd
        self._termios = termios
        self._saved: list[Any] | None = termios.tcgetattr(fd)

    def enter(self) -> None:
        """Switch to cbreak mode."""
        t = self._termios
        assert self._saved is not None
        mode = [list(x) if isinstance(x, list) else x for x in self._saved]
        mode[3] &= ~(t.ICANON | t.ECHO | t.ECHONL | t.IEXTEN)  # lflag; ISIG stays on
        cc = mode[6]
        cc[t.VMIN] = 0
        cc[t.VTIME] = 0
        disabled = 0  # _POSIX_VDISABLE on Linux
        try:
            disabled = int(os.fpathconf(self.fd, "PC_VDISABLE"))
        except (OSError, ValueError):
            pass
        cc[t.VSUSP] = bytes([disabled]) if isinstance(cc[t.VSUSP], bytes) else disabled
        cc[t.VQUIT] = bytes([disabled]) if isinstance(cc[t.VQUIT], bytes) else disabled
        atexit.register(self.restore)
        t.tcsetattr(self.fd, t.TCSANOW, mode)
        t.tcflush(self.fd, t.TCIFLUSH)

    def restore(self) -> None:
        """Put the saved mode back (once); never raises (the terminal may be gone)."""
        saved, self._saved = self._saved, None
        if saved is None:
            return
        try:
            self._termios.tcsetattr(self.fd, self._termios.TCSANOW, saved)
        except Exception:  # noqa: BLE001 - a hung-up terminal; nothing to give back
            pass
        try:
            atexit.unregister(self.restore)
        except Exception:  # noqa: BLE001
            pass


class KeyboardTeleop:
    """The ``--teleop`` driver (a :class:`twmr.host.Driver`): reads the terminal's keys between
    ticks, without blocking, and gives the latched setpoint to the host.

    Parameters
    ----------
    settings : TeleopSettings
        Steps, limits, the idle stop and the resend interval.
    fd : int
        The terminal's file descriptor (from :func:`require_tty`).
    raw : bool
        Put the terminal in cbreak mode (:meth:`start`); False for a test that feeds a pipe.
    """

    poll_every_s = 0.01

    def __init__(self, settings: TeleopSettings, fd: int, raw: bool = True) -> None:
        self.settings = settings
        self.state = TeleopState(settings)
        self.decoder = KeyDecoder()
        self.fd = fd
        self.terminal = RawTerminal(fd) if raw else None
        self._last_key_s = time.monotonic()
        self._last_sent_s = -math.inf
        self._sent: tuple[float, float] | None = None
        self._eof = False
        self._eof_reported = False
        self._armed = False
        self._idle_stopped = False
        self.keys_seen = 0

    def start(self) -> None:
        """Take the terminal (cbreak mode, pending input flushed)."""
        if self.terminal is not None:
            self.terminal.enter()

    def close(self) -> None:
        """Give the terminal back (idempotent, never raises)."""
        if self.terminal is not None:
            self.terminal.restore()

    def _read(self) -> bytes:
        if self._eof:
            return b""
        try:
            ready, _, _ = select.select([self.fd], [], [], 0)
            if not ready:
                return b""
            data = os.read(self.fd, 1024)
        except OSError:
            data = b""
        if not data:
            self._eof = True
        return data

    def poll(self, host: FieldHost, now_ns: int) -> None:
        """Read the keys, update the latched setpoint, give it to the host when it changed or
        ``resend_s`` has passed."""
        now = now_ns / 1e9
        data = self._read()
        keys = self.decoder.feed(data, now) if data or self.decoder.pending else []
        armed = host.session.phase == "armed"
        if armed and not self._armed:
            self._armed = True
            self._last_key_s = now  # the idle timer starts at arming
        for key in keys:
            if key == "quit":
                host.request_stop("stopped by the operator (q)")
                continue
            if not armed:
                continue  # the robot starts at rest: keys before arming do nothing
            self.keys_seen += 1
            self._last_key_s = now
            self._idle_stopped = False
            self.state.press(key)
        if self._eof and not self._eof_reported:
            self._eof_reported = True
            self.state.zero()
            host.note(
                3,
                "teleop: the terminal closed its input: setpoint to zero, no more keys (the "
                "robot keeps balancing; stop the run with a signal)",
            )
        idle = self.settings.idle_s
        if (
            armed
            and idle > 0
            and not self._idle_stopped
            and now - self._last_key_s >= idle
            and self.state.setpoint != (0.0, 0.0)
        ):
            self._idle_stopped = True
            self.state.zero()
            host.note(
                3,
                f"teleop: no key for {idle:g} s: setpoint to zero (the robot stops and keeps "
                "balancing); press a key to drive on",
            )
        if not armed:
            return
        sp = self.state.setpoint
        if sp != self._sent or now - self._last_sent_s >= self.settings.resend_s:
            host.set_velocity(*sp)
            self._sent = sp
            self._last_sent_s = now

    def status(self) -> str:
        """The teleop's part of the status line: the keys' setpoint and the idle countdown."""
        v, w = self.state.setpoint
        if not self._armed:
            return "  keys: waiting to arm"
        left = self.settings.idle_s - (time.monotonic() - self._last_key_s)
        idle = (
            f" idle {max(left, 0.0):.0f} s"
            if self.settings.idle_s > 0 and (v, w) != (0.0, 0.0) and left < 3
            else ""
        )
        return f"  keys {v:+.2f} {w:+.2f}{idle}"

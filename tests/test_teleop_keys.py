"""The keyboard teleop's parts, each alone: the key decoder against the terminal's escape
sequences (xterm's control sequences: CSI ``ESC [`` and SS3 ``ESC O`` cursor keys), the
latched setpoint against hand-worked steps, the terminal mode on a real pty, and the driver's
timing (idle stop, resend, keys before arming) against a recording stand-in for the host."""

from __future__ import annotations

import os
import termios

import pytest
from twmr import teleop
from twmr.teleop import KeyboardTeleop, KeyDecoder, RawTerminal, TeleopSettings, TeleopState

# ---------------------------------------------------------------- decoder


@pytest.mark.parametrize(
    "data,keys",
    [
        (b"\x1b[A\x1b[B\x1b[C\x1b[D", ["up", "down", "right", "left"]),  # CSI, normal mode
        (b"\x1bOA\x1bOB\x1bOC\x1bOD", ["up", "down", "right", "left"]),  # SS3, application
        (b"\x1b[1;5A\x1b[1;2D", ["up", "left"]),  # with a modifier (Ctrl, Shift)
        (b"wasdWASD q", ["up", "left", "down", "right"] * 2 + ["space", "quit"]),
        (b"x\r\x1b[H\x1b[5~", ["other", "other", "other", "other"]),  # Home, PageUp: not ours
    ],
)
def test_decoder_reads_the_terminal_sequences(data: bytes, keys: list[str]) -> None:
    assert KeyDecoder().feed(data, 0.0) == keys


def test_decoder_keeps_a_sequence_cut_between_reads_and_times_out_a_lone_escape() -> None:
    d = KeyDecoder(esc_timeout_s=0.05)
    assert d.feed(b"w\x1b", 0.0) == ["up"]
    assert d.pending
    assert d.feed(b"[", 0.01) == []
    assert d.feed(b"1;5", 0.02) == []
    assert d.feed(b"D", 0.03) == ["left"]
    assert not d.pending
    # the Escape key alone: nothing completes it within the timeout
    assert d.feed(b"\x1b", 1.0) == []
    assert d.feed(b"", 1.04) == []
    assert d.feed(b"", 1.06) == ["other"]
    assert not d.pending


# ---------------------------------------------------------------- latched setpoint


def test_state_steps_clamps_and_stops() -> None:
    st = TeleopSettings(v_step_mps=0.05, omega_step_radps=0.25, v_max_mps=0.2, omega_max_radps=0.5)
    s = TeleopState(st)
    for _ in range(3):
        s.press("up")
    assert s.setpoint == pytest.approx((0.15, 0.0), abs=1e-15)
    for _ in range(5):  # clamps at v_max = 4 steps
        s.press("up")
    assert s.setpoint[0] == pytest.approx(0.2, abs=1e-15)
    s.press("left")
    assert s.setpoint[1] == pytest.approx(0.25, abs=1e-15)  # left is positive yaw rate
    for _ in range(4):
        s.press("right")
    assert s.setpoint[1] == pytest.approx(-0.5, abs=1e-15)  # clamped at -omega_max
    for _ in range(12):
        s.press("down")
    assert s.setpoint[0] == pytest.approx(-0.2, abs=1e-15)  # backwards, clamped too
    assert s.press("other") is False
    s.press("space")
    assert s.setpoint == (0.0, 0.0)
    s.press("up")
    s.press("down")
    assert s.setpoint == (0.0, 0.0)  # whole steps: exactly zero again
    assert s.press("quit") is True


@pytest.mark.parametrize(
    "kw",
    [
        {"v_step_mps": 0.0},
        {"v_max_mps": float("nan")},
        {"v_step_mps": 1.0, "v_max_mps": 0.5},
        {"idle_s": -1.0},
        {"resend_s": 0.6},  # longer than the core's 0.5 s deadman allows for
    ],
)
def test_settings_refuse_what_cannot_work(kw: dict) -> None:
    with pytest.raises(teleop.TeleopError):
        TeleopSettings(**kw)


# ---------------------------------------------------------------- the terminal


def test_raw_terminal_on_a_pty_then_restored_exactly() -> None:
    master, slave = os.openpty()
    try:
        before = termios.tcgetattr(slave)
        t = RawTerminal(slave)
        t.enter()
        mode = termios.tcgetattr(slave)
        lflag, cc = mode[3], mode[6]
        assert not lflag & termios.ICANON and not lflag & termios.ECHO
        assert lflag & termios.ISIG  # Ctrl-C still raises SIGINT
        vd = os.fpathconf(slave, "PC_VDISABLE")
        assert cc[termios.VSUSP] in (vd, bytes([vd]))  # no Ctrl-Z
        assert cc[termios.VQUIT] in (vd, bytes([vd]))  # no Ctrl-\
        assert cc[termios.VMIN] in (0, b"\x00") and cc[termios.VTIME] in (0, b"\x00")
        t.restore()
        assert termios.tcgetattr(slave) == before
        t.restore()  # idempotent
    finally:
        os.close(master)
        os.close(slave)


def test_require_tty_refuses_a_pipe_and_takes_a_pty() -> None:
    r, w = os.pipe()
    try:
        with open(r, "rb", closefd=False) as f, pytest.raises(teleop.TeleopError, match="not a"):
            teleop.require_tty(f)
    finally:
        os.close(r)
        os.close(w)
    master, slave = os.openpty()
    try:
        with open(slave, "rb", closefd=False) as f:
            assert teleop.require_tty(f) == slave
    finally:
        os.close(master)
        os.close(slave)


# ---------------------------------------------------------------- the driver


class _Session:
    phase = "calibrating"


class _Host:
    """Records what the driver asks of the host."""

    def __init__(self) -> None:
        self.session = _Session()
        self.setpoints: list[tuple[float, tuple[float, float]]] = []
        self.notes: list[str] = []
        self.stops: list[str] = []
        self.now = 0.0

    def set_velocity(self, v: float, w: float) -> None:
        self.setpoints.append((self.now, (v, w)))

    def note(self, level: int, text: str) -> None:
        self.notes.append(text)

    def request_stop(self, message: str) -> None:
        self.stops.append(message)


def _drive(k: KeyboardTeleop, host: _Host, master: int, t: float, keys: bytes = b"") -> None:
    if keys:
        os.write(master, keys)
    host.now = t
    k.poll(host, int(t * 1e9))  # type: ignore[arg-type]


def test_driver_ignores_keys_before_arming_resends_and_stops_when_idle() -> None:
    master, slave = os.openpty()
    try:
        st = TeleopSettings(idle_s=2.0, resend_s=0.1)
        k = KeyboardTeleop(st, slave)
        host = _Host()
        k.start()
        _drive(k, host, master, 0.0, b"\x1b[A\x1b[A")  # pressed while calibrating
        assert host.setpoints == [] and k.state.setpoint == (0.0, 0.0)
        host.session.phase = "armed"
        _drive(k, host, master, 1.0)
        assert host.setpoints == [(1.0, (0.0, 0.0))]  # at rest, whatever was pressed before
        _drive(k, host, master, 1.05, b"\x1b[A")
        assert host.setpoints[-1] == (1.05, (0.05, 0.0))  # a change goes out at once
        _drive(k, host, master, 1.10)
        assert len(host.setpoints) == 2  # unchanged and not due
        _drive(k, host, master, 1.16)
        assert host.setpoints[-1] == (1.16, (0.05, 0.0))  # re-sent after resend_s
        # no key for idle_s (2 s from the last key at 1.05): zero, said once
        _drive(k, host, master, 3.00)
        assert k.state.setpoint == (0.05, 0.0)
        _drive(k, host, master, 3.06)
        assert host.setpoints[-1] == (3.06, (0.0, 0.0))
        assert len(host.notes) == 1 and "no key for 2 s" in host.notes[0]
        _drive(k, host, master, 5.5)
        assert len(host.notes) == 1
        _drive(k, host, master, 5.6, b"q")
        assert host.stops == ["stopped by the operator (q)"]
        before_close = termios.tcgetattr(slave)
        assert not before_close[3] & termios.ECHO
        k.close()
        assert termios.tcgetattr(slave)[3] & termios.ECHO
    finally:
        os.close(master)
        os.close(slave)


def test_driver_sets_zero_when_the_terminal_goes_away() -> None:
    r, w = os.pipe()
    try:
        k = KeyboardTeleop(TeleopSettings(), r, raw=False)
        host = _Host()
        host.session.phase = "armed"
        os.write(w, b"ww")
        _drive(k, host, w, 0.0)
        assert k.state.setpoint[0] == pytest.approx(0.1)
        os.close(w)
        w = -1
        _drive(k, host, -1, 0.02)
        assert host.setpoints[-1] == (0.02, (0.0, 0.0))
        assert len(host.notes) == 1 and "closed its input" in host.notes[0]
    finally:
        os.close(r)
        if w >= 0:
            os.close(w)

"""The gamepad mapping with python-evdev's own event and axis types (``evdev.InputEvent``,
``evdev.AbsInfo``, ``evdev.ecodes``), and the driver over a stand-in device that replays
them and then fails as an unplugged one does (``OSError(ENODEV)`` from ``read_one``).

This machine has no ``/dev/uinput`` (the kernel has no uinput device here), so no virtual
``evdev.UInput`` device can be made; the device itself is the one thing stood in for."""

from __future__ import annotations

import errno
import sys

import pytest
from evdev import AbsInfo, InputEvent, ecodes  # a test dependency (pyproject's test extra)
from twmr import gamepad
from twmr.gamepad import AxisScale, GamepadDriver, GamepadMapping, GamepadSettings

# an Xbox-style pad: sticks -32768..32767 with a flat of 128, buttons
XBOX = AbsInfo(value=0, min=-32768, max=32767, fuzz=16, flat=128, resolution=0)
# a HID pad: 0..255, centre 127.5, no flat
HID = AbsInfo(value=128, min=0, max=255, fuzz=0, flat=0, resolution=0)


def _ev(code: int, value: int, kind: int = ecodes.EV_ABS) -> InputEvent:
    return InputEvent(0, 0, kind, code, value)


def _mapping(info: AbsInfo = XBOX, **kw: float) -> GamepadMapping:
    st = GamepadSettings(**kw)  # type: ignore[arg-type]
    return GamepadMapping(st, {ecodes.ABS_X: info, ecodes.ABS_Y: info}, ecodes)


def test_axis_scale_closed_form() -> None:
    # n = (raw - c) / h, c = -0.5, h = 32767.5; out = sign(n) (|n| - dz) / (1 - dz)
    a = AxisScale(-32768, 32767, 0.1, flat=128)
    c, h, dz = -0.5, 32767.5, 0.1
    for raw in (-32768, -20000, -3277, -3276, 0, 3276, 3277, 16384, 32767):
        n = (raw - c) / h
        want = 0.0 if abs(n) <= dz else (abs(n) - dz) / (1 - dz) * (1 if n > 0 else -1)
        assert a(raw) == pytest.approx(want, abs=1e-12), raw
    assert a(-32768) == -1.0 and a(32767) == 1.0
    # the device's flat wins when it is larger than the dead zone asked for
    assert AxisScale(0, 255, 0.0, flat=26).deadzone == pytest.approx(26 / 127.5)


def test_stick_forward_and_left_give_forward_and_a_left_turn() -> None:
    m = _mapping(v_max_mps=0.4, omega_max_radps=1.2)
    assert m.setpoint == (0.0, 0.0) and not m.latched  # opened centred: free
    m.apply(_ev(ecodes.ABS_Y, -32768))  # stick pushed fully forward (Linux: negative Y)
    assert m.setpoint == pytest.approx((0.4, 0.0))
    m.apply(_ev(ecodes.ABS_X, -32768))  # fully left: positive yaw rate (counter-clockwise)
    assert m.setpoint == pytest.approx((0.4, 1.2))
    m.apply(_ev(ecodes.ABS_Y, 16384))  # half back
    n = (16384 + 0.5) / 32767.5
    assert m.setpoint[0] == pytest.approx(-0.4 * (n - 0.1) / 0.9)
    m.apply(_ev(ecodes.ABS_X, 1000))  # inside the dead zone
    assert m.setpoint[1] == 0.0


def test_hid_range_and_a_sync_event_change_nothing_else() -> None:
    m = _mapping(HID, v_max_mps=0.5, omega_max_radps=1.0, deadzone=0.01)
    assert not m.latched  # 128 is within 1 % of the centre, 127.5
    m.apply(_ev(ecodes.ABS_Y, 0))
    m.apply(_ev(ecodes.ABS_X, 200))
    m.apply(InputEvent(0, 0, ecodes.EV_SYN, ecodes.SYN_REPORT, 0))
    m.apply(_ev(ecodes.ABS_RZ, 255))  # another axis: ignored
    n = (200 - 127.5) / 127.5
    assert m.setpoint == pytest.approx((0.5, -(n - 0.01) / 0.99 * 1.0))


def test_a_stick_held_when_the_pad_is_opened_is_latched() -> None:
    held = AbsInfo(value=-30000, min=-32768, max=32767, fuzz=16, flat=128, resolution=0)
    m = GamepadMapping(GamepadSettings(), {ecodes.ABS_X: XBOX, ecodes.ABS_Y: held}, ecodes)
    assert m.latched and m.setpoint == (0.0, 0.0)


def test_stop_button_latches_zero_until_the_sticks_are_centred() -> None:
    m = _mapping()
    m.apply(_ev(ecodes.ABS_Y, -32768))
    assert m.setpoint[0] > 0
    m.apply(_ev(ecodes.BTN_SOUTH, 1, ecodes.EV_KEY))
    assert m.setpoint == (0.0, 0.0)
    m.apply(_ev(ecodes.BTN_SOUTH, 0, ecodes.EV_KEY))  # released: still held at zero
    m.apply(_ev(ecodes.ABS_Y, -30000))
    assert m.setpoint == (0.0, 0.0)
    m.apply(_ev(ecodes.ABS_Y, 0))  # centred: free again
    m.apply(_ev(ecodes.ABS_Y, -32768))
    assert m.setpoint[0] > 0


class Pad:
    """A stand-in ``evdev.InputDevice``: real AbsInfo capabilities, queued real InputEvents,
    then the OSError an unplugged device's read gives."""

    def __init__(self, info: AbsInfo = XBOX) -> None:
        self.info = info
        self.queue: list[InputEvent] = []
        self.gone = False
        self.closed = False

    def capabilities(self, absinfo: bool = False) -> dict:
        axes = [(ecodes.ABS_X, self.info), (ecodes.ABS_Y, self.info)]
        return {
            ecodes.EV_ABS: axes if absinfo else [c for c, _ in axes],
            ecodes.EV_KEY: [ecodes.BTN_SOUTH, ecodes.BTN_EAST],
        }

    def read_one(self) -> InputEvent | None:
        if self.gone:
            raise OSError(errno.ENODEV, "No such device")
        return self.queue.pop(0) if self.queue else None

    def close(self) -> None:
        self.closed = True


class _Session:
    phase = "calibrating"


class _Host:
    def __init__(self) -> None:
        self.session = _Session()
        self.setpoints: list[tuple[float, tuple[float, float]]] = []
        self.notes: list[tuple[int, str]] = []
        self.now = 0.0

    def set_velocity(self, v: float, w: float) -> None:
        self.setpoints.append((self.now, (v, w)))

    def note(self, level: int, text: str) -> None:
        self.notes.append((level, text))


def _poll(d: GamepadDriver, host: _Host, t: float) -> None:
    host.now = t
    d.poll(host, int(t * 1e9))  # type: ignore[arg-type]


def test_driver_holds_at_arming_resends_and_zeroes_when_the_pad_is_unplugged() -> None:
    pad = Pad()
    d = GamepadDriver(pad, GamepadSettings(v_max_mps=0.5, resend_s=0.1), ecodes)
    host = _Host()
    pad.queue += [_ev(ecodes.ABS_Y, -32768)]  # stick held forward while calibrating
    _poll(d, host, 0.0)
    assert host.setpoints == []
    host.session.phase = "armed"
    _poll(d, host, 1.0)
    assert host.setpoints == [(1.0, (0.0, 0.0))]  # held at arming: nothing until centred
    pad.queue += [_ev(ecodes.ABS_Y, 0), _ev(ecodes.ABS_Y, -32768)]
    _poll(d, host, 1.01)
    assert host.setpoints[-1] == (1.01, (0.5, 0.0))
    _poll(d, host, 1.05)
    assert len(host.setpoints) == 2
    _poll(d, host, 1.12)  # the stick held still: re-sent
    assert host.setpoints[-1] == (1.12, (0.5, 0.0))
    pad.gone = True
    _poll(d, host, 1.2)
    assert host.setpoints[-1] == (1.2, (0.0, 0.0))
    assert host.notes and host.notes[0][0] == 3 and "gamepad lost" in host.notes[0][1]
    assert pad.closed and d.lost
    _poll(d, host, 2.0)  # nothing more from a lost pad
    assert host.setpoints[-1] == (1.2, (0.0, 0.0)) and len(host.notes) == 1
    assert "LOST" in d.status()


def test_no_evdev_or_not_linux_is_a_clear_error(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "evdev", None)  # as if not installed
    with pytest.raises(gamepad.GamepadError, match=r'pip install "twmr\[gamepad\]"'):
        gamepad.import_evdev()
    monkeypatch.setattr(sys, "platform", "darwin")
    with pytest.raises(gamepad.GamepadError, match="Linux"):
        gamepad.import_evdev()


def test_a_missing_device_or_one_without_a_stick_is_refused() -> None:
    with pytest.raises(gamepad.GamepadError, match="no such device"):
        gamepad.open_gamepad("/dev/input/event-none", GamepadSettings())
    with pytest.raises(gamepad.GamepadError, match="has no ABS_Y"):
        GamepadMapping(GamepadSettings(), {ecodes.ABS_X: XBOX}, ecodes)

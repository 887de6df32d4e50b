"""Driving the robot from a joystick or gamepad: ``twmr run ... --gamepad [DEVICE]``.

Through Linux's input layer with python-evdev (``pip install "twmr[gamepad]"``; Linux only).

- **The left stick.** Its vertical axis (``ABS_Y``) sets the forward speed, its horizontal axis
  (``ABS_X``) the yaw rate: stick forward drives forward, stick left turns left. Each axis is
  scaled from the range the device reports (``absinfo``) to [-1, 1] around its centre, with a
  dead zone (``deadzone``, 0.1 of the half range, or the device's own ``flat`` if larger) in
  which it reads 0, rescaled so the output is continuous at its edge. Full deflection is the
  robot's limit (``v_max_mps``, ``omega_max_radps``).
- **The stop button** (``BTN_SOUTH``: A on an Xbox pad, cross on a PlayStation pad) sets the
  setpoint to zero at once and *latches* the stop until both axes are back in their dead zone,
  so a stick that is held or stuck cannot drive the robot again by itself. The latch is also set
  at arming: a stick held while the robot arms does nothing until it is centred.
- **The deadman.** A stick held still sends no events, so the driver re-sends the setpoint every
  ``resend_s`` (0.1 s). When the device goes away (unplugged, out of radio range, its battery
  flat: a read fails), the setpoint goes to zero at once, a warning is printed and logged, and
  the run goes on balancing; nothing more is read from the device. Should the whole host stall
  instead, the core's own deadman ramps the setpoint to zero.
"""

from __future__ import annotations

import math
import os
import sys
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from .errors import TwmrError

if TYPE_CHECKING:
    from .host import FieldHost

__all__ = [
    "AxisScale",
    "GamepadDriver",
    "GamepadError",
    "GamepadMapping",
    "GamepadSettings",
    "import_evdev",
    "open_gamepad",
]

EXTRA_HINT = 'pip install "twmr[gamepad]"'


class GamepadError(TwmrError, ValueError):
    """``--gamepad`` cannot run: not Linux, python-evdev missing, no such device, or a device
    without the axes or the button it needs."""


def import_evdev() -> Any:
    """The ``evdev`` module.

    Raises
    ------
    GamepadError
        On a system other than Linux, or when python-evdev is not installed (naming the extra
        that installs it).
    """
    if not sys.platform.startswith("linux"):
        raise GamepadError(
            f"--gamepad reads joysticks through Linux's evdev input layer; this system is "
            f"{sys.platform!r}. Drive with --teleop (keys) or --setpoints FILE instead"
        )
    try:
        import evdev
    except ImportError:
        raise GamepadError(
            f"--gamepad needs the python-evdev package, which is not installed: {EXTRA_HINT}"
        ) from None
    return evdev


@dataclass(frozen=True)
class GamepadSettings:
    """The gamepad mapping's scale, dead zone and codes (SI units).

    Attributes
    ----------
    v_max_mps : float
        Forward speed at full deflection [m/s].
    omega_max_radps : float
        Yaw rate at full deflection [rad/s]; 0 when the robot has no yaw loop.
    deadzone : float
        Fraction of the half range around the centre that reads 0 (0 <= deadzone < 1).
    resend_s : float
        The setpoint is re-sent this often while the stick is held still [s].
    axis_v, axis_omega, stop_button : str
        evdev code names of the speed axis, the turn axis and the stop button.
    """

    v_max_mps: float = 0.5
    omega_max_radps: float = 1.5
    deadzone: float = 0.1
    resend_s: float = 0.1
    axis_v: str = "ABS_Y"
    axis_omega: str = "ABS_X"
    stop_button: str = "BTN_SOUTH"

    def __post_init__(self) -> None:
        v, w = self.v_max_mps, self.omega_max_radps
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise GamepadError(f"gamepad v_max_mps = {v!r}: must be a finite number > 0")
        if not (isinstance(w, (int, float)) and math.isfinite(w) and w >= 0):
            raise GamepadError(
                f"gamepad omega_max_radps = {w!r}: must be a finite number >= 0 (0: no yaw "
                "loop, the robot drives straight)"
            )
        if not (0 <= self.deadzone < 1):
            raise GamepadError(f"gamepad deadzone = {self.deadzone!r}: must be in [0, 1)")
        if not (0 < self.resend_s <= 0.25):
            raise GamepadError(f"gamepad resend_s = {self.resend_s!r}: must be in (0, 0.25] s")


class AxisScale:
    """One axis: raw values in ``[minimum, maximum]`` to [-1, 1] around the centre, with a dead
    zone.

    Parameters
    ----------
    minimum, maximum : int
        The range the device reports (``AbsInfo.min``, ``AbsInfo.max``).
    deadzone : float
        Fraction of the half range that reads 0.
    flat : int
        The device's own flat zone [raw units]; the larger of the two is used.
    """

    def __init__(self, minimum: int, maximum: int, deadzone: float, flat: int = 0) -> None:
        if maximum <= minimum:
            raise GamepadError(f"an axis with range [{minimum}, {maximum}] cannot be scaled")
        self.centre = (minimum + maximum) / 2.0
        self.half = (maximum - minimum) / 2.0
        self.deadzone = max(deadzone, min(abs(flat) / self.half, 0.99))

    def __call__(self, raw: int) -> float:
        """The scaled value, in [-1, 1]."""
        n = max(-1.0, min(1.0, (raw - self.centre) / self.half))
        a = abs(n)
        if a <= self.deadzone:
            return 0.0
        return math.copysign((a - self.deadzone) / (1.0 - self.deadzone), n)


class GamepadMapping:
    """Input events to a setpoint (no I/O, so it is tested alone with real ``InputEvent``s).

    Parameters
    ----------
    settings : GamepadSettings
    absinfo : dict
        ``{axis code: AbsInfo}`` of the device (``device.capabilities(absinfo=True)``).
    ecodes : module
        ``evdev.ecodes``.
    """

    def __init__(self, settings: GamepadSettings, absinfo: dict[int, Any], ecodes: Any) -> None:
        self.settings = settings
        self.ev_abs = ecodes.EV_ABS
        self.ev_key = ecodes.EV_KEY
        self.code_v = ecodes.ecodes[settings.axis_v]
        self.code_w = ecodes.ecodes[settings.axis_omega]
        self.code_stop = ecodes.ecodes[settings.stop_button]
        for name, code in ((settings.axis_v, self.code_v), (settings.axis_omega, self.code_w)):
            if code not in absinfo:
                raise GamepadError(f"the gamepad has no {name} axis: it cannot set the setpoint")
        self.scale = {
            code: AxisScale(int(ai.min), int(ai.max), settings.deadzone, int(ai.flat))
            for code, ai in absinfo.items()
            if code in (self.code_v, self.code_w)
        }
        self.axis = {code: 0.0 for code in self.scale}
        for code, ai in absinfo.items():
            if code in self.scale:
                self.axis[code] = self.scale[code](int(ai.value))
        #: Stop latched: the setpoint is zero until both axes are back in their dead zone
        #: (latched from the start when a stick is held as the device is opened).
        self.latched = not self.centred

    def apply(self, event: Any) -> None:
        """One ``InputEvent``: an axis moves, or the stop button is pressed."""
        if event.type == self.ev_abs and event.code in self.scale:
            self.axis[event.code] = self.scale[event.code](int(event.value))
        elif event.type == self.ev_key and event.code == self.code_stop and event.value == 1:
            self.latched = True
        if self.latched and self.centred:
            self.latched = False

    @property
    def centred(self) -> bool:
        """Both axes are in their dead zone."""
        return self.axis[self.code_v] == 0.0 and self.axis[self.code_w] == 0.0

    def latch(self) -> None:
        """Latch the stop (until the axes are centred)."""
        self.latched = not self.centred

    @property
    def setpoint(self) -> tuple[float, float]:
        """``(v_mps, omega_radps)``: stick forward (raw value below centre) is forward, stick
        left (below centre) is a left turn (positive yaw rate)."""
        if self.latched:
            return (0.0, 0.0)
        st = self.settings
        return (
            -self.axis[self.code_v] * st.v_max_mps,
            -self.axis[self.code_w] * st.omega_max_radps,
        )


def _absinfo(device: Any, ecodes: Any) -> dict[int, Any]:
    caps = device.capabilities(absinfo=True)
    return {int(code): ai for code, ai in caps.get(ecodes.EV_ABS, [])}


def _is_gamepad(device: Any, ecodes: Any, settings: GamepadSettings) -> bool:
    axes = _absinfo(device, ecodes)
    keys = device.capabilities().get(ecodes.EV_KEY, [])
    need = (ecodes.ecodes[settings.axis_v], ecodes.ecodes[settings.axis_omega])
    return all(c in axes for c in need) and ecodes.ecodes[settings.stop_button] in keys


def open_gamepad(device: str | None, settings: GamepadSettings) -> Any:
    """Open the gamepad at ``device`` (``/dev/input/eventN``), or the first one found.

    Raises
    ------
    GamepadError
        Not Linux, python-evdev missing, no such device, one that cannot be opened, or one
        without the axes and the stop button of ``settings``; the message lists the devices
        found.
    """
    evdev = import_evdev()
    ecodes = evdev.ecodes

    def found() -> str:
        names = []
        for p in evdev.list_devices():
            try:
                d = evdev.InputDevice(p)
            except OSError:
                continue
            names.append(f"{p} ({d.name})")
            d.close()
        return ", ".join(names) if names else "none (is /dev/input readable by you?)"

    if device is not None:
        if not os.path.exists(device):
            raise GamepadError(f"--gamepad {device}: no such device; input devices: {found()}")
        try:
            dev = evdev.InputDevice(device)
        except OSError as e:
            raise GamepadError(
                f"--gamepad {device}: cannot open it ({e.strerror or e}); a user in the "
                "'input' group can read /dev/input/event*"
            ) from None
        if not _is_gamepad(dev, ecodes, settings):
            dev.close()
            raise GamepadError(
                f"--gamepad {device} ({dev.name}) has no {settings.axis_v}/{settings.axis_omega}"
                f" stick with a {settings.stop_button} button; input devices: {found()}"
            )
        return dev
    for p in evdev.list_devices():
        try:
            dev = evdev.InputDevice(p)
        except OSError:
            continue
        if _is_gamepad(dev, ecodes, settings):
            return dev
        dev.close()
    raise GamepadError(
        f"--gamepad: no joystick with a {settings.axis_v}/{settings.axis_omega} stick and a "
        f"{settings.stop_button} button found; input devices: {found()}; name one with "
        "--gamepad /dev/input/eventN"
    )


class GamepadDriver:
    """The ``--gamepad`` driver (a :class:`twmr.host.Driver`): reads the device's events
    between ticks without blocking and gives the stick's setpoint to the host.

    Parameters
    ----------
    device : evdev.InputDevice (or anything with ``capabilities``, ``read_one``, ``close``)
        The opened gamepad.
    settings : GamepadSettings
    ecodes : module or None
        ``evdev.ecodes`` (default: imported).
    """

    poll_every_s = 0.01

    def __init__(self, device: Any, settings: GamepadSettings, ecodes: Any = None) -> None:
        if ecodes is None:
            ecodes = import_evdev().ecodes
        self.device = device
        self.settings = settings
        self.mapping = GamepadMapping(settings, _absinfo(device, ecodes), ecodes)
        self.lost = False
        self._armed = False
        self._sent: tuple[float, float] | None = None
        self._last_sent_s = -math.inf
        self.events_read = 0

    def poll(self, host: FieldHost, now_ns: int) -> None:
        """Read the pending events; give the setpoint when it changed or ``resend_s`` passed."""
        now = now_ns / 1e9
        if not self.lost and self.device is not None:
            try:
                while (ev := self.device.read_one()) is not None:
                    self.mapping.apply(ev)
                    self.events_read += 1
            except OSError as e:
                self.lost = True
                self.mapping.latched = True
                host.set_velocity(0.0, 0.0)
                self._sent = (0.0, 0.0)
                self._last_sent_s = now
                host.note(
                    3,
                    f"gamepad lost ({e.strerror or e}): setpoint to zero; the robot keeps "
                    "balancing (stop the run with Ctrl-C or a signal)",
                )
                self.close()
                return
        armed = host.session.phase == "armed"
        if armed and not self._armed:
            self._armed = True
            self.mapping.latch()  # a stick held at arming does nothing until centred
        if not armed or self.lost:
            return
        sp = self.mapping.setpoint
        if sp != self._sent or now - self._last_sent_s >= self.settings.resend_s:
            host.set_velocity(*sp)
            self._sent = sp
            self._last_sent_s = now

    def status(self) -> str:
        """The gamepad's part of the status line."""
        if self.lost:
            return "  gamepad LOST"
        if not self._armed:
            return "  gamepad: waiting to arm"
        v, w = self.mapping.setpoint
        return f"  pad {v:+.2f} {w:+.2f}{' STOP' if self.mapping.latched else ''}"

    def close(self) -> None:
        """Close the device (idempotent, never raises)."""
        dev, self.device = self.device, None
        if dev is not None:
            try:
                dev.close()
            except Exception:  # noqa: BLE001 - a device already gone
                pass

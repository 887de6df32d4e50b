"""Live setpoints on a robot from a script: ``twmr run ... --setpoints FILE`` (or a scenario's
own ``[[setpoints]]``), and the robot's limits every driver scales to.

The script (:mod:`twmr.setpoints`: CSV or TOML rows ``t_s, v_mps, omega_radps``) is timed from
arming, on the loop's own clock: row times are compared with the time of the tick the setpoint
will apply at (the ``t_s`` of its ``/control`` row), so a lock-step run is deterministic and
its ``twmr replay`` bit-exact. It is played as the SIL runner plays it
(``ismc_sim::SetpointPlayer``): the row in force is given until the next row's time, and the
last row is given once, so the deadman ends a script that does not end at rest. The row in force
is given when it changes and re-given every ``resend_s`` (0.1 s of loop time), well inside the
deadman: the shaped references are then the same as with a setpoint every tick.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

from .setpoints import Setpoints

if TYPE_CHECKING:
    from .host import FieldHost

__all__ = ["DriveLimits", "ScriptDriver", "drive_limits"]


class DriveLimits:
    """The robot's setpoint limits (``[drive_limits]`` of the robot file, resolved into the
    scenario's ``reference.limits``) and whether its yaw loop runs.

    Attributes
    ----------
    max_speed_mps : float
        Largest forward speed setpoint [m/s].
    max_yaw_rate_radps : float
        Largest yaw-rate setpoint [rad/s]; 0 when the yaw loop is off (nothing would turn the
        robot, and the loop refuses a non-zero yaw rate).
    deadman_s : float
        The loop's deadman time [s].
    yaw_enabled : bool
        The heading loop runs.
    """

    def __init__(self, config: Mapping[str, Any]) -> None:
        limits = config["reference"]["limits"]
        self.yaw_enabled = bool(config.get("yaw", {}).get("enabled", False))
        self.max_speed_mps = float(limits["max_speed_mps"])
        self.max_yaw_rate_radps = float(limits["max_yaw_rate_radps"]) if self.yaw_enabled else 0.0
        self.deadman_s = float(limits["deadman_s"])


def drive_limits(config: Mapping[str, Any]) -> DriveLimits:
    """:class:`DriveLimits` of a resolved scenario configuration (``Scenario.config``)."""
    return DriveLimits(config)


class ScriptDriver:
    """Plays a :class:`twmr.setpoints.Setpoints` script through :meth:`FieldHost.set_velocity`
    (a :class:`twmr.host.Driver`, polled every loop round).

    Parameters
    ----------
    script : Setpoints
        The rows, checked against the robot's limits beforehand
        (:meth:`Setpoints.check_for`).
    resend_s : float
        Re-give the row in force this often [s of loop time].
    """

    poll_every_s = 0.0

    def __init__(self, script: Setpoints, resend_s: float = 0.1) -> None:
        self.script = script
        self.resend_s = resend_s
        self._t = [float(t) for t in script.t_s]
        self._rows = [
            (float(v), float(w)) for v, w in zip(script.v_mps, script.omega_radps, strict=True)
        ]
        self._next = 0
        self._last_given = False
        self._given: tuple[int, float] | None = None  # (row, loop time it was given at)
        self.done = not self._rows

    def _row_at(self, t: float) -> int | None:
        while self._next < len(self._t) and self._t[self._next] <= t + 1e-12:
            self._next += 1
        return None if self._next == 0 else self._next - 1

    def poll(self, host: FieldHost, now_ns: int) -> None:
        """Give the row in force at the next tick's loop time, when due."""
        s = host.session
        if self.done or s.phase != "armed":
            return
        t_next = s.loop_time_s + s.period_s
        i = self._row_at(t_next)
        if i is None:
            return
        last = i == len(self._rows) - 1
        if self._given is not None and self._given[0] == i:
            if last or t_next - self._given[1] < self.resend_s - 1e-12:
                return
        host.set_velocity(*self._rows[i])
        self._given = (i, t_next)
        if last:
            self.done = True

    def status(self) -> str:
        """The script's part of the status line."""
        n = len(self._rows)
        row = "-" if self._given is None else str(self._given[0] + 1)
        return f"  script row {row}/{n}{' (ended)' if self.done and n else ''}"

    def close(self) -> None:
        """Nothing to give back."""

"""The compiled core of twmr (Rust, via pyo3).

Configuration crosses as JSON in the Rust schema (``crates/ismc-sim/src/config.rs``); the
Python package builds it (see :mod:`twmr.scenario`). Errors raise :class:`ConfigError` with
``args == (key, message)``.
"""

from typing import Any, final

import numpy.typing as npt

__version__: str
__all__ = [
    "Controller",
    "Plant",
    "simulate",
    "simulate_batch",
    "normalize_scenario",
    "linearize",
    "discretize",
    "torque_to_duty",
    "ConfigError",
    "__version__",
]

_Vec4 = tuple[float, float, float, float]

class ConfigError(ValueError):
    """A configuration was refused; ``args`` are ``(key, message)``."""

@final
class Controller:
    """The ISMC/LQR controller of ``ismc-core``.

    Parameters
    ----------
    config_json : str
        ``ControllerConfig`` as JSON: ``mode``, ``gains``, ``s``, ``rho``, ``switching``, ``eps``.
    model_json : str
        The designer's ``PhysicalParams`` as JSON (SI).
    period_s : float
        Control period [s].
    """

    def __new__(cls, config_json: str, model_json: str, period_s: float) -> Controller: ...
    def step(self, x: _Vec4, x_ref: _Vec4 | None = None, gamma_c: float = 0.0) -> _Vec4:
        """One control step: state [m, m/s, rad, rad/s] -> ``(u, u0, u1, sigma)`` [N m]."""
    def reset(self) -> None:
        """Re-zero the sliding integral at the next step (on (re-)enable)."""
    def set_gains(self, gains: _Vec4) -> None:
        """Replace the gains ``k`` in place (live tuning)."""
    @property
    def zoh_terms(self) -> tuple[_Vec4, float]:
        """``(s^T (Phi - I), s^T Gamma)`` of the exact ZOH discretisation."""

@final
class Plant:
    """The SIL plant of ``ismc-sim`` with an ideal torque input.

    Parameters
    ----------
    config_json : str
        ``PlantConfig`` as JSON: ``params``, ``slope_rad``, ``friction``, ``backlash``,
        ``initial_state``, ``pushes``, ``fall_angle_rad``.
    """

    def __new__(cls, config_json: str) -> Plant: ...
    def step(self, u_nm: float, period_s: float, substeps: int = 1) -> _Vec4:
        """Advance one period [s] with torque ``u_nm`` [N m] held; returns the new state."""
    @property
    def state(self) -> _Vec4:
        """``[x, xdot, theta, thetadot]`` [m, m/s, rad, rad/s]."""
    @property
    def time_s(self) -> float:
        """Simulated time [s]."""
    def derivative(self, u_nm: float) -> _Vec4:
        """``d/dt [x, xdot, theta, thetadot]`` at the current state under torque ``u_nm``."""

def simulate(scenario_json: str) -> dict[str, Any]:
    """Run a whole scenario in Rust; a dict of numpy arrays: ``time`` (n,), ``states``,
    ``estimates``, ``x_ref`` (n, 4), ``u``, ``u0``, ``u1``, ``sigma``, ``gamma_c``,
    ``wheel_torque`` (n,), ``duty`` (n, 2), ``faults`` (n,) uint16, ``fallen_at_s``."""

def simulate_batch(scenario_jsons: list[str]) -> dict[str, npt.NDArray[Any]]:
    """Run many scenarios; per-run ``final_state`` (N, 4), ``max_abs_theta``, ``max_abs_u``,
    ``mse_position``, ``ticks``, ``faults``, ``fallen``."""

def normalize_scenario(scenario_json: str) -> str:
    """Validate a scenario and return it with every default filled in."""

def linearize(model_json: str) -> tuple[list[list[float]], list[float]]:
    """``(A0, g0)`` of the core's linearisation at the upright."""

def discretize(model_json: str, period_s: float) -> tuple[list[list[float]], list[float]]:
    """``(Phi, Gamma)`` of the core's exact zero-order-hold discretisation."""

def torque_to_duty(
    drive_json: str,
    u_nm: float,
    yaw_nm: float = 0.0,
    wheel_speed_rad_s: tuple[float, float] = ...,
    battery_v: float = 12.0,
) -> dict[str, Any]:
    """Map a torque [N m] to PWM duty: ``wheel_torque_nm``, ``voltage_v``, ``duty``,
    ``counts``, ``saturated``."""

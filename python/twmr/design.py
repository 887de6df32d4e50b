"""Offline design for the two-wheeled robot: model, linearisation, LQR, ISMC gains.

Everything here follows ``docs/MODEL.md`` (the spec) and
``docs/ALGORITHMS.md`` sections 1-2. All quantities are SI: metres, seconds,
kilograms, radians, newtons, newton-metres.

State ``x = [x, xdot, theta, thetadot]`` in [m, m/s, rad, rad/s]; input ``u`` is the
total wheel torque [N m]; the nominal law is ``u0 = -k^T (x - x_r) + gamma_c``.

Only numpy and scipy are used; nothing from the compiled ``twmr._core``.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields
from typing import Any

import numpy as np
import scipy.linalg

from . import defaults
from .errors import TwmrError

_MODEL = defaults.section("model")

__all__ = [
    "DesignError",
    "LqrDesign",
    "RobotModel",
    "SwitchingGain",
    "UnstableGainsError",
    "a43_over_b4",
    "check_hurwitz",
    "closed_loop_poles",
    "discretize",
    "gamma_c_equilibrium",
    "gamma_c_travel",
    "DlqrDesign",
    "LoopMargins",
    "SMC_SURFACE_POLES",
    "dlqr",
    "margins",
    "sampled_loop_matrix",
    "sampled_loop_radius",
    "place",
    "linearize",
    "lqr",
    "poles_from_spec",
    "smc_linear_gains",
    "smc_surface",
    "position_error_per_lean",
    "switching_gain",
    "theta_r_travel",
    "unmatched_factor",
    "YawLqrDesign",
    "YawModel",
    "yaw_closed_loop_poles",
    "yaw_linearize",
    "yaw_lqr",
]

STATE_DIM = 4
"""Length of the state vector ``[x, xdot, theta, thetadot]``."""


class DesignError(TwmrError, ValueError):
    """A design input is invalid; the message names the input and what is allowed."""


class UnstableGainsError(DesignError):
    """The gains do not make ``A0 - g0 k^T`` Hurwitz.

    Attributes
    ----------
    poles : numpy.ndarray
        Closed-loop poles [1/s] (complex, shape ``(4,)``) that were found.
    """

    def __init__(self, message: str, poles: np.ndarray) -> None:
        super().__init__(message)
        self.poles: np.ndarray = np.asarray(poles, dtype=complex)


# ----------------------------------------------------------------------------------------
# validation helpers


def _finite_float(value: Any, name: str) -> float:
    """Return ``value`` as a float, or raise DesignError if it is not a finite real number."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise DesignError(f"{name} must be a finite real number, got {value!r}")
    result = float(value)
    if not math.isfinite(result):
        raise DesignError(f"{name} must be a finite real number, got {value!r}")
    return result


def _positive_float(value: Any, name: str) -> float:
    """Return ``value`` as a float, or raise DesignError unless it is finite and > 0."""
    try:
        result = _finite_float(value, name)
    except DesignError:
        raise DesignError(f"{name} must be a finite number > 0, got {value!r}") from None
    if result <= 0.0:
        raise DesignError(f"{name} must be a finite number > 0, got {value!r}")
    return result


def _nonnegative_float(value: Any, name: str) -> float:
    """Return ``value`` as a float, or raise DesignError unless it is finite and >= 0."""
    try:
        result = _finite_float(value, name)
    except DesignError:
        raise DesignError(f"{name} must be a finite number >= 0, got {value!r}") from None
    if result < 0.0:
        raise DesignError(f"{name} must be a finite number >= 0, got {value!r}")
    return result


def _finite_array(value: Any, name: str, shape: tuple[int, ...]) -> np.ndarray:
    """Return ``value`` as a float array of ``shape``; raise DesignError otherwise."""
    try:
        array = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise DesignError(f"{name} must be a real array of shape {shape}, got {value!r}") from None
    if array.shape != shape:
        raise DesignError(f"{name} must have shape {shape}, got shape {array.shape}")
    if not np.all(np.isfinite(array)):
        raise DesignError(f"{name} must contain only finite numbers, got {array.tolist()}")
    return array


def _gain_vector(gains: Any) -> np.ndarray:
    """Validate a state-feedback gain vector ``k`` (shape ``(4,)``, finite)."""
    return _finite_array(gains, "gains", (STATE_DIM,))


# ----------------------------------------------------------------------------------------
# model


@dataclass(frozen=True)
class RobotModel:
    """The designer's model of the robot (spec section 3 defaults).

    Parameters
    ----------
    body_mass_kg : float
        Body (pendulum) mass ``m_p`` [kg]. Default 1.6 [paper].
    com_height_m : float
        Height of the body's centre of mass above the wheel axle ``l`` [m].
        Default 0.13 [paper].
    wheel_radius_m : float
        Wheel radius ``r`` [m]. Default 0.08 [fit].
    body_inertia_kgm2 : float
        Body inertia about its centre of mass ``I_p`` [kg m^2]. Default 0.027 [fit].
    wheel_mass_kg : float
        Mass of both wheels together ``m_w`` [kg]. Default 2.0 [assumed].
    wheel_inertia_kgm2 : float
        Inertia of both wheels together about the axle ``I_w`` [kg m^2].
        Default ``(3.9322 - 3.6) * 0.08**2 = 0.00212608`` [fit given m_w], so that
        ``a = 3.9322 kg``.
    gravity_mps2 : float
        Gravitational acceleration ``g`` [m/s^2]. Default 9.81.

    Raises
    ------
    DesignError
        If any field is not a finite number > 0.
    """

    # the defaults are the core's (PhysicalParams::default), their one home
    body_mass_kg: float = _MODEL["body_mass_kg"]
    com_height_m: float = _MODEL["com_height_m"]
    wheel_radius_m: float = _MODEL["wheel_radius_m"]
    body_inertia_kgm2: float = _MODEL["body_inertia_kgm2"]
    wheel_mass_kg: float = _MODEL["wheel_mass_kg"]
    wheel_inertia_kgm2: float = _MODEL["wheel_inertia_kgm2"]
    gravity_mps2: float = _MODEL["gravity_mps2"]

    def __post_init__(self) -> None:
        for field in fields(self):
            value = _positive_float(getattr(self, field.name), field.name)
            object.__setattr__(self, field.name, value)

    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        """Names of the model's parameters, in declaration order."""
        return tuple(field.name for field in fields(cls))

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any]) -> RobotModel:
        """Build a model from a mapping of field name to value; missing fields keep defaults.

        Parameters
        ----------
        values : Mapping[str, Any]
            Parameter values in SI units, keyed by field name (e.g. ``"body_mass_kg"``).

        Returns
        -------
        RobotModel

        Raises
        ------
        DesignError
            If a key is not a field name (the message lists the allowed keys), or a
            value is not a finite number > 0.
        """
        allowed = cls.field_names()
        unknown = sorted(str(key) for key in values if key not in allowed)
        if unknown:
            raise DesignError(
                f"unknown RobotModel parameter(s) {unknown}; allowed keys are {list(allowed)}"
            )
        return cls(**dict(values))

    @property
    def a(self) -> float:
        """``a = m_w + m_p + I_w / r^2`` [kg]: translational inertia of the robot."""
        return (
            self.wheel_mass_kg
            + self.body_mass_kg
            + self.wheel_inertia_kgm2 / self.wheel_radius_m**2
        )

    @property
    def b(self) -> float:
        """``b = m_p l`` [kg m]: the body's first mass moment about the axle."""
        return self.body_mass_kg * self.com_height_m

    @property
    def c(self) -> float:
        """``c = I_p + m_p l^2`` [kg m^2]: the body's inertia about the axle."""
        return self.body_inertia_kgm2 + self.body_mass_kg * self.com_height_m**2

    @property
    def d(self) -> float:
        """``D = a c - b^2`` [kg^2 m^2]: determinant of the upright mass matrix."""
        return self.a * self.c - self.b**2


# ----------------------------------------------------------------------------------------
# linear model


def linearize(model: RobotModel) -> tuple[np.ndarray, np.ndarray]:
    """Linearise equations (1), (2) at the upright on flat ground, without friction.

    Parameters
    ----------
    model : RobotModel
        Designer's model.

    Returns
    -------
    a0 : numpy.ndarray
        State matrix ``A0``, shape ``(4, 4)``, acting on ``[x, xdot, theta, thetadot]``
        [m, m/s, rad, rad/s]; entries in 1/s and 1/s^2 (e.g. ``A0[3, 2]`` [1/s^2]).
    g0 : numpy.ndarray
        Input vector ``g0``, shape ``(4,)``: accelerations per unit wheel torque,
        ``g0[1]`` [m/s^2 per N m], ``g0[3]`` [rad/s^2 per N m].
    """
    a, b, c, d = model.a, model.b, model.c, model.d
    g, r = model.gravity_mps2, model.wheel_radius_m
    a0 = np.array(
        [
            [0.0, 1.0, 0.0, 0.0],
            [0.0, 0.0, -(b**2) * g / d, 0.0],
            [0.0, 0.0, 0.0, 1.0],
            [0.0, 0.0, a * b * g / d, 0.0],
        ]
    )
    g0 = np.array([0.0, (c / r + b) / d, 0.0, -(a + b / r) / d])
    return a0, g0


def discretize(a0: np.ndarray, g0: np.ndarray, period_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation of ``xdot = A0 x + g0 u``.

    Both results are read off ``expm([[A0 T, g0 T], [0, 0]])`` (ALGORITHMS.md section 2).

    Parameters
    ----------
    a0 : numpy.ndarray
        Continuous state matrix, shape ``(n, n)`` [1/s, 1/s^2].
    g0 : numpy.ndarray
        Continuous input vector, shape ``(n,)`` [state units per second per N m].
    period_s : float
        Control period ``T`` [s], finite and > 0.

    Returns
    -------
    phi : numpy.ndarray
        ``Phi = expm(A0 T)``, shape ``(n, n)`` [dimensionless map over one period].
    gamma : numpy.ndarray
        ``Gamma = (integral_0^T expm(A0 t) dt) g0``, shape ``(n,)`` [state units per N m].

    Raises
    ------
    DesignError
        If the shapes disagree, an entry is not finite, or ``period_s`` is not > 0.
    """
    period = _positive_float(period_s, "period_s")
    a0_array = np.asarray(a0, dtype=float)
    if a0_array.ndim != 2 or a0_array.shape[0] != a0_array.shape[1]:
        raise DesignError(f"a0 must be a square matrix, got shape {a0_array.shape}")
    n = a0_array.shape[0]
    a0_array = _finite_array(a0_array, "a0", (n, n))
    g0_array = _finite_array(g0, "g0", (n,))
    augmented = np.zeros((n + 1, n + 1))
    augmented[:n, :n] = a0_array * period
    augmented[:n, n] = g0_array * period
    exponential = scipy.linalg.expm(augmented)
    return exponential[:n, :n].copy(), exponential[:n, n].copy()


def closed_loop_poles(model: RobotModel, gains: Sequence[float] | np.ndarray) -> np.ndarray:
    """Eigenvalues of ``A0 - g0 k^T`` for ``u = -k^T x``.

    Parameters
    ----------
    model : RobotModel
        Designer's model.
    gains : sequence of 4 floats
        ``k = [k1, k2, k3, k4]`` in [N m/m, N m s/m, N m/rad, N m s/rad].

    Returns
    -------
    numpy.ndarray
        Complex poles [1/s], shape ``(4,)``, sorted by real part then imaginary part.
    """
    k = _gain_vector(gains)
    a0, g0 = linearize(model)
    return np.sort_complex(np.linalg.eigvals(a0 - np.outer(g0, k)).astype(complex))


def _format_poles(poles: np.ndarray) -> str:
    """Human-readable list of complex poles [1/s]."""
    return "[" + ", ".join(f"{p.real:+.6g}{p.imag:+.6g}j" for p in poles) + "]"


def check_hurwitz(model: RobotModel, gains: Sequence[float] | np.ndarray) -> np.ndarray:
    """Return the closed-loop poles, refusing gains that leave a pole with ``Re >= 0``.

    A pole within rounding of the imaginary axis (``Re >= -1e-9 max(1, max |p|)``) counts as
    on it: a double integrator left undamped by the design (a zero weight on ``x``) gives poles
    at +-1e-16 whose sign is the solver's rounding, not a stable mode.

    Parameters
    ----------
    model : RobotModel
        Designer's model.
    gains : sequence of 4 floats
        ``k`` for ``u = -k^T x`` [N m/m, N m s/m, N m/rad, N m s/rad].

    Returns
    -------
    numpy.ndarray
        Complex poles [1/s], as :func:`closed_loop_poles`.

    Raises
    ------
    UnstableGainsError
        If any pole has a real part >= 0 (to rounding, see above); the message lists all
        poles.
    """
    poles = closed_loop_poles(model, gains)
    margin = 1e-9 * max(1.0, float(np.max(np.abs(poles))))
    if np.any(poles.real >= -margin):
        raise UnstableGainsError(
            f"gains {np.asarray(gains, dtype=float).tolist()} do not stabilise the nominal "
            f"model: closed-loop poles {_format_poles(poles)} [1/s] include Re >= 0",
            poles,
        )
    return poles


# ----------------------------------------------------------------------------------------
# LQR


@dataclass(frozen=True, eq=False)
class LqrDesign:
    """Result of :func:`lqr`. Arrays are read-only.

    Attributes
    ----------
    gains : numpy.ndarray
        ``k``, shape ``(4,)`` [N m/m, N m s/m, N m/rad, N m s/rad], for ``u = -k^T x``.
    poles : numpy.ndarray
        Closed-loop poles [1/s], complex, shape ``(4,)``.
    riccati : numpy.ndarray
        Stabilising solution ``P`` of the continuous algebraic Riccati equation,
        shape ``(4, 4)`` [cost units: (N m)^2 s per unit state product].
    q : numpy.ndarray
        State weight ``Q`` used, shape ``(4, 4)`` [(N m)^2 per unit state product].
    r : float
        Input weight ``R`` used [dimensionless; cost is ``x^T Q x + R u^2``].
    """

    gains: np.ndarray
    poles: np.ndarray
    riccati: np.ndarray
    q: np.ndarray
    r: float


def _state_weight(q: Any) -> np.ndarray:
    """Validate the LQR state weight: a length-4 diagonal or a 4x4 symmetric PSD matrix."""
    try:
        array = np.asarray(q, dtype=float)
    except (TypeError, ValueError):
        raise DesignError(
            f"q must be a length-4 diagonal or a 4x4 symmetric PSD matrix, got {q!r}"
        ) from None
    if array.shape == (STATE_DIM,):
        weight = np.diag(array)
    elif array.shape == (STATE_DIM, STATE_DIM):
        weight = array.copy()
    else:
        raise DesignError(
            f"q must be a length-4 diagonal or a 4x4 symmetric PSD matrix, got shape {array.shape}"
        )
    if not np.all(np.isfinite(weight)):
        raise DesignError(f"q must contain only finite numbers, got {array.tolist()}")
    scale = max(float(np.max(np.abs(weight))), 1.0)
    if not np.allclose(weight, weight.T, rtol=0.0, atol=1e-12 * scale):
        raise DesignError(f"q must be symmetric, got {weight.tolist()}")
    weight = 0.5 * (weight + weight.T)
    min_eigenvalue = float(np.min(np.linalg.eigvalsh(weight)))
    if min_eigenvalue < -1e-12 * scale:
        raise DesignError(
            "q must be positive semi-definite (all eigenvalues >= 0), "
            f"smallest eigenvalue is {min_eigenvalue:.6g}"
        )
    return weight


def solve_care(a: np.ndarray, b: np.ndarray, q: np.ndarray, r: float) -> np.ndarray:
    """``scipy.linalg.solve_continuous_are(a, b, q, [[r]])``, remembered: the same inputs (the
    same float64 bytes) give the same read-only solution without solving again. A scenario is
    resolved with two of these solves (pitch and yaw), and re-running one, or comparing
    controllers on it, asks the same ones again.

    Parameters
    ----------
    a : ndarray, (n, n)
        State matrix.
    b : ndarray, (n, 1)
        Input column.
    q : ndarray, (n, n)
        State weight.
    r : float
        Input weight (> 0).

    Returns
    -------
    ndarray, (n, n)
        The stabilising solution ``P`` (read-only; shared between equal calls).

    Raises
    ------
    numpy.linalg.LinAlgError, ValueError
        As scipy raises them (failures are not remembered).
    """
    a = np.ascontiguousarray(a, dtype=np.float64)
    b = np.ascontiguousarray(b, dtype=np.float64)
    q = np.ascontiguousarray(q, dtype=np.float64)
    return _care(a.tobytes(), b.tobytes(), q.tobytes(), float(r), a.shape[0], b.shape[1])


@functools.lru_cache(maxsize=256)
def _care(a: bytes, b: bytes, q: bytes, r: float, n: int, m: int) -> np.ndarray:
    def arr(raw: bytes, cols: int) -> np.ndarray:
        return np.frombuffer(raw, dtype=np.float64).reshape(n, cols).copy()

    p = scipy.linalg.solve_continuous_are(arr(a, n), arr(b, m), arr(q, n), np.array([[r]]))
    p.setflags(write=False)
    return p


def lqr(model: RobotModel, q: Any, r: float) -> LqrDesign:
    """Continuous-time LQR for the nominal model: minimise ``int x^T Q x + R u^2 dt``.

    ``P`` solves ``A0^T P + P A0 - P g0 R^-1 g0^T P + Q = 0``; ``k = R^-1 g0^T P``;
    the law is ``u = -k^T x``.

    Parameters
    ----------
    model : RobotModel
        Designer's model.
    q : array_like
        State weight: a length-4 diagonal or a 4x4 symmetric positive semi-definite
        matrix [(N m)^2 per unit state product].
    r : float
        Input weight, finite and > 0 [dimensionless].

    Returns
    -------
    LqrDesign

    Raises
    ------
    DesignError
        If ``q`` or ``r`` is invalid, or the Riccati equation has no stabilising solution.
    UnstableGainsError
        If the resulting gains are not stabilising (should not happen for a valid design).
    """
    weight_q = _state_weight(q)
    weight_r = _positive_float(r, "r")
    a0, g0 = linearize(model)
    g0_column = g0[:, None]
    try:
        riccati = solve_care(a0, g0_column, weight_q, weight_r)
    except (np.linalg.LinAlgError, ValueError) as error:
        raise DesignError(
            f"the Riccati equation for q={weight_q.tolist()}, r={weight_r} has no "
            f"stabilising solution ((A0, sqrt(q)) must be detectable): {error}"
        ) from error
    gains = (g0_column.T @ riccati).ravel() / weight_r
    poles = check_hurwitz(model, gains)
    for array in (gains, poles, riccati, weight_q):
        array.setflags(write=False)
    return LqrDesign(gains=gains, poles=poles, riccati=riccati, q=weight_q, r=weight_r)


# ----------------------------------------------------------------------------------------
# ISMC switching gain


@dataclass(frozen=True)
class SwitchingGain:
    """State-dependent switching gain ``rho = rho0 + rho_x2 |xdot| + rho_x4 |thetadot|``.

    The switching law is ``u1 = -rho sgn(s g0 sigma)`` [N m].

    Attributes
    ----------
    rho0 : float
        Constant part [N m].
    rho_x2 : float
        Coefficient of ``|xdot|`` [N s] (N m per m/s).
    rho_x4 : float
        Coefficient of ``|thetadot|`` [N m s/rad].
    """

    rho0: float
    rho_x2: float
    rho_x4: float

    def __post_init__(self) -> None:
        for name in ("rho0", "rho_x2", "rho_x4"):
            object.__setattr__(self, name, _nonnegative_float(getattr(self, name), name))

    def value(self, xdot_mps: float, thetadot_radps: float) -> float:
        """Evaluate ``rho`` [N m] at wheel speed ``xdot_mps`` [m/s] and pitch rate
        ``thetadot_radps`` [rad/s]."""
        return self.rho0 + self.rho_x2 * abs(xdot_mps) + self.rho_x4 * abs(thetadot_radps)


def unmatched_factor(model: RobotModel) -> float:
    """Factor ``b r / (b + a r)`` that maps ground friction into the switching gain.

    Parameters
    ----------
    model : RobotModel
        Designer's model.

    Returns
    -------
    float
        Factor [m]: N of ground force to N m of equivalent matched torque
        (0.0318 m with the defaults).
    """
    a, b, r = model.a, model.b, model.wheel_radius_m
    return b * r / (b + a * r)


def switching_gain(
    model: RobotModel,
    joint_viscous_nms_per_rad: float,
    joint_coulomb_nm: float,
    margin_nm: float = 0.1,
    ground_viscous_ns_per_m: float = 0.0,
    ground_coulomb_n: float = 0.0,
) -> SwitchingGain:
    """Switching gain that dominates the friction bounds (spec section 6).

    ``rho = margin + cj_v |x4| + cj_c + f (cg_v |x2| + cg_c)``, with ``f`` from
    :func:`unmatched_factor`; so ``rho0 = margin + cj_c + f cg_c``,
    ``rho_x2 = f cg_v``, ``rho_x4 = cj_v``.

    Parameters
    ----------
    model : RobotModel
        Designer's model.
    joint_viscous_nms_per_rad : float
        Bound on the joint viscous coefficient ``cj_v`` [N m s/rad], >= 0.
    joint_coulomb_nm : float
        Bound on the joint Coulomb torque ``cj_c`` [N m], >= 0.
    margin_nm : float
        Margin added on top of the bounds [N m], >= 0. Default 0.1 [paper].
    ground_viscous_ns_per_m : float
        Bound on the ground viscous coefficient ``cg_v`` [N s/m], >= 0. Default 0.
    ground_coulomb_n : float
        Bound on the ground Coulomb force ``cg_c`` [N], >= 0. Default 0.

    Returns
    -------
    SwitchingGain

    Raises
    ------
    DesignError
        If an input is negative or not finite.
    """
    cj_v = _nonnegative_float(joint_viscous_nms_per_rad, "joint_viscous_nms_per_rad")
    cj_c = _nonnegative_float(joint_coulomb_nm, "joint_coulomb_nm")
    margin = _nonnegative_float(margin_nm, "margin_nm")
    cg_v = _nonnegative_float(ground_viscous_ns_per_m, "ground_viscous_ns_per_m")
    cg_c = _nonnegative_float(ground_coulomb_n, "ground_coulomb_n")
    factor = unmatched_factor(model)
    return SwitchingGain(
        rho0=margin + cj_c + factor * cg_c,
        rho_x2=factor * cg_v,
        rho_x4=cj_v,
    )


# ----------------------------------------------------------------------------------------
# lean reference and compensation (spec section 7)


def a43_over_b4(model: RobotModel) -> float:
    """``A0[3, 2] / g0[3] = -a b g r / (a r + b)`` [N m/rad] (-1.2283 with the defaults).

    At a steady state on ``sigma = 0`` the torque that holds a lean ``theta_ss`` is
    ``u0 = -(A43/B4) theta_ss``.
    """
    a, b = model.a, model.b
    g, r = model.gravity_mps2, model.wheel_radius_m
    return -a * b * g * r / (a * r + b)


def theta_r_travel(
    model: RobotModel,
    speed_mps: float,
    ground_viscous_ns_per_m: float,
    ground_coulomb_n: float,
) -> float:
    """Lean that balances the ground friction while travelling at constant speed.

    ``theta_r = asin(r f_r(v) / (m_p g l))`` with ``f_r(v) = cg_v v + cg_c sgn(v)``.

    Parameters
    ----------
    model : RobotModel
        Designer's model.
    speed_mps : float
        Travel speed ``v`` [m/s] (sign gives the direction; ``sgn(0) = 0``).
    ground_viscous_ns_per_m : float
        Ground viscous coefficient ``cg_v`` [N s/m], >= 0.
    ground_coulomb_n : float
        Ground Coulomb force ``cg_c`` [N], >= 0.

    Returns
    -------
    float
        ``theta_r`` [rad] (0.0412 rad at 0.1 m/s with ``cg_v = 0.5``, ``cg_c = 1``).

    Raises
    ------
    DesignError
        If an input is invalid or ``|r f_r / (m_p g l)| >= 1`` (no lean can balance it).
    """
    speed = _finite_float(speed_mps, "speed_mps")
    cg_v = _nonnegative_float(ground_viscous_ns_per_m, "ground_viscous_ns_per_m")
    cg_c = _nonnegative_float(ground_coulomb_n, "ground_coulomb_n")
    sign = (speed > 0.0) - (speed < 0.0)
    friction_n = cg_v * speed + cg_c * sign
    argument = (
        model.wheel_radius_m
        * friction_n
        / (model.body_mass_kg * model.gravity_mps2 * model.com_height_m)
    )
    if abs(argument) >= 1.0:
        raise DesignError(
            f"ground friction {friction_n:.6g} N at speed_mps={speed} needs "
            f"|r f_r / (m_p g l)| = {abs(argument):.6g}, which must be < 1"
        )
    return math.asin(argument)


def gamma_c_travel(model: RobotModel, theta_r_rad: float) -> float:
    """Feedforward torque that holds the travel lean: ``gamma_c = -(A43/B4) theta_r``.

    Parameters
    ----------
    model : RobotModel
        Designer's model.
    theta_r_rad : float
        Lean reference ``theta_r`` [rad].

    Returns
    -------
    float
        ``gamma_c`` [N m].
    """
    theta_r = _finite_float(theta_r_rad, "theta_r_rad")
    return -a43_over_b4(model) * theta_r


def gamma_c_equilibrium(
    model: RobotModel, gains: Sequence[float] | np.ndarray, theta_e_rad: float
) -> float:
    """Compensation that removes the position error at a measured lean ``theta_e``.

    ``gamma_c = (k3 - A43/B4) theta_e`` with ``k3 = gains[2]`` (spec section 7, slope or
    wrong parameters, ``theta_r = 0``).

    Parameters
    ----------
    model : RobotModel
        Designer's model.
    gains : sequence of 4 floats
        ``k`` [N m/m, N m s/m, N m/rad, N m s/rad].
    theta_e_rad : float
        Measured equilibrium lean ``theta_e`` [rad].

    Returns
    -------
    float
        ``gamma_c`` [N m].
    """
    k = _gain_vector(gains)
    theta_e = _finite_float(theta_e_rad, "theta_e_rad")
    return (float(k[2]) - a43_over_b4(model)) * theta_e


def position_error_per_lean(model: RobotModel, gains: Sequence[float] | np.ndarray) -> float:
    """Plant-independent ratio ``e1 / theta_e = (A43/B4 - k3) / k1`` [m/rad].

    ``k1 = gains[0]``, ``k3 = gains[2]``; -3.648 m/rad for the paper's LQR gains.

    Parameters
    ----------
    model : RobotModel
        Designer's model.
    gains : sequence of 4 floats
        ``k`` [N m/m, N m s/m, N m/rad, N m s/rad]; ``k1`` must be non-zero.

    Returns
    -------
    float
        Position error per unit equilibrium lean [m/rad].

    Raises
    ------
    DesignError
        If ``gains[0]`` is zero.
    """
    k = _gain_vector(gains)
    if k[0] == 0.0:
        raise DesignError("gains[0] (k1, position gain) must be non-zero for this ratio")
    return (a43_over_b4(model) - float(k[2])) / float(k[0])


# ----------------------------------------------------------------------------------------
# conventional sliding-mode control (ALGORITHMS.md section 3.1)

SMC_SURFACE_POLES: tuple[complex, ...] = (-0.8 + 0.77j, -0.8 - 0.77j, -28.8 + 0j)
"""Default poles of the SMC's sliding motion [1/s]: the paper LQR design's slow pair and the
real part of its fast pair (its closed loop is -28.80 +- 5.98j, -0.80 +- 0.77j)."""


def poles_from_spec(spec: Any, count: int, name: str = "poles") -> list[complex]:
    """Read a list of poles as a scenario file writes them.

    Each entry is a real pole (a number) or a complex pair ``[re, im]`` standing for
    ``re +- im j``; complex numbers are taken as they are (their conjugates must be listed too).

    Parameters
    ----------
    spec : sequence
        The entries [1/s].
    count : int
        How many poles the result must have (a pair counts 2).
    name : str
        The input's name, for errors.

    Returns
    -------
    list of complex
        The poles [1/s].

    Raises
    ------
    DesignError
        For a malformed entry, a pole that is not finite, a wrong count, or complex poles
        without their conjugates.
    """
    if isinstance(spec, (str, bytes)) or not isinstance(spec, Sequence | np.ndarray):
        raise DesignError(f"{name} must be a list of numbers or [re, im] pairs, got {spec!r}")
    out: list[complex] = []
    for i, item in enumerate(spec):
        if isinstance(item, (complex, np.complexfloating)):
            out.append(complex(item))
        elif isinstance(item, Sequence) and not isinstance(item, str):
            if len(item) != 2:
                raise DesignError(f"{name}[{i}] must be a number or a pair [re, im], got {item!r}")
            re = _finite_float(item[0], f"{name}[{i}][0]")
            im = abs(_finite_float(item[1], f"{name}[{i}][1]"))
            out.extend([complex(re, im), complex(re, -im)] if im else [complex(re, 0.0)])
        else:
            out.append(complex(_finite_float(item, f"{name}[{i}]"), 0.0))
    if not all(math.isfinite(p.real) and math.isfinite(p.imag) for p in out):
        raise DesignError(f"{name} must be finite, got {out}")
    if len(out) != count:
        raise DesignError(f"{name} must give {count} poles (a pair [re, im] counts 2), got {out}")
    if not np.allclose(
        np.sort_complex(np.conj(np.array(out))), np.sort_complex(np.array(out)), rtol=0, atol=1e-12
    ):
        raise DesignError(f"{name}: complex poles must come with their conjugates, got {out}")
    return out


def smc_surface(model: RobotModel, poles: Any = SMC_SURFACE_POLES) -> np.ndarray:
    """Sliding surface ``c`` of the conventional SMC whose sliding motion has the given poles.

    On ``s = c^T x = 0`` under the equivalent control, the linear model moves in the invariant
    subspace spanned by the eigenvectors ``(p_i I - A0)^-1 g0`` of the poles ``p_i`` (for
    single-input state feedback the eigenvector of ``p`` does not depend on the other poles),
    so ``c`` solves ``c^T (p_i I - A0)^-1 g0 = 0`` for the three poles (a complex pair gives
    its real and imaginary parts), normalised to ``c^T g0 = g0[3]``: ``s`` is then in rad/s,
    like the ISMC sigma of ``s = [0, 0, 0, 1]``.

    Parameters
    ----------
    model : RobotModel
        Designer's model.
    poles : sequence
        Three sliding-motion poles [1/s] with negative real parts, in the form
        :func:`poles_from_spec` reads; none may be an eigenvalue of ``A0``.

    Returns
    -------
    numpy.ndarray
        ``c``, shape ``(4,)`` [rad/s per m, per m/s, per rad, per rad/s].

    Raises
    ------
    DesignError
        For poles that are not three, not stable, or that make the system singular.
    """
    p = poles_from_spec(poles, STATE_DIM - 1, "surface_poles")
    if any(v.real >= 0.0 for v in p):
        raise DesignError(f"surface_poles must all have negative real parts, got {p}")
    a0, g0 = linearize(model)
    rows: list[np.ndarray] = []
    done: list[complex] = []
    for v in p:
        if any(abs(v - w) < 1e-12 for w in done):
            continue
        try:
            w = np.linalg.solve(v * np.eye(STATE_DIM) - a0, g0.astype(complex))
        except np.linalg.LinAlgError:
            raise DesignError(f"surface pole {v} is an eigenvalue of A0") from None
        if v.imag != 0.0:
            rows.extend([w.real, w.imag])
            done.extend([v, v.conjugate()])
        else:
            rows.append(w.real)
            done.append(v)
    if len(rows) != STATE_DIM - 1:
        raise DesignError(f"surface_poles must be three distinct poles, got {p}")
    rows.append(g0)
    rhs = np.array([0.0, 0.0, 0.0, g0[3]])
    matrix = np.array(rows)
    if np.linalg.cond(matrix) > 1e12:
        raise DesignError(f"surface_poles {p} give a singular surface design")
    return np.linalg.solve(matrix, rhs)


def smc_linear_gains(
    model: RobotModel, surface: Any, eta: float, kappa: float, boundary_layer: float
) -> np.ndarray:
    """The conventional SMC inside its boundary layer, as a state feedback ``u = -K^T e``.

    With ``|s| < phi`` the law of ALGORITHMS.md section 3.1 is linear:
    ``K = (c^T A0 + (kappa + eta / phi) c^T) / (c^T g0)``, whose closed loop on the linear
    model has the surface's three sliding poles and the reaching pole ``-(kappa + eta/phi)``.

    Parameters
    ----------
    model : RobotModel
        Designer's model.
    surface : sequence of 4 floats
        ``c``.
    eta : float
        Constant reaching rate [sigma units/s], >= 0.
    kappa : float
        Proportional reaching rate [1/s], >= 0.
    boundary_layer : float
        ``phi`` [sigma units], > 0.

    Returns
    -------
    numpy.ndarray
        ``K``, shape ``(4,)`` [N m/m, N m s/m, N m/rad, N m s/rad].
    """
    c = _finite_array(surface, "surface", (STATE_DIM,))
    rate = _nonnegative_float(kappa, "kappa") + _nonnegative_float(eta, "eta") / _positive_float(
        boundary_layer, "boundary_layer"
    )
    a0, g0 = linearize(model)
    cg = float(c @ g0)
    if cg == 0.0:
        raise DesignError("surface: c^T g0 = 0, the surface does not see the input")
    return (c @ a0 + rate * c) / cg


# ----------------------------------------------------------------------------------------
# discrete LQR, pole placement, loop margins


@dataclass(frozen=True)
class DlqrDesign:
    """Result of :func:`dlqr`.

    Attributes
    ----------
    gains : numpy.ndarray
        ``k`` [N m/m, N m s/m, N m/rad, N m s/rad] for ``u_k = -k^T x_k``.
    poles : numpy.ndarray
        Discrete closed-loop poles, eigenvalues of ``Phi - Gamma k^T`` (inside the unit circle).
    riccati : numpy.ndarray
        ``P`` of the discrete algebraic Riccati equation, shape ``(4, 4)``.
    period_s : float
        Loop period ``T`` [s].
    """

    gains: np.ndarray
    poles: np.ndarray
    riccati: np.ndarray
    period_s: float


def dlqr(model: RobotModel, q: Any, r: float, period_s: float) -> DlqrDesign:
    """Discrete-time LQR at the loop rate: minimise ``sum x_k^T Q x_k + R u_k^2`` for the exact
    zero-order-hold model ``x_{k+1} = Phi x_k + Gamma u_k`` (ALGORITHMS.md section 2).

    ``P`` solves ``P = Phi^T P Phi - Phi^T P Gamma (R + Gamma^T P Gamma)^-1 Gamma^T P Phi + Q``;
    ``k = (R + Gamma^T P Gamma)^-1 Gamma^T P Phi``.

    Parameters
    ----------
    model : RobotModel
        Designer's model.
    q : array_like
        State weight: a length-4 diagonal or a 4x4 symmetric positive semi-definite matrix.
    r : float
        Input weight, > 0.
    period_s : float
        Loop period ``T`` [s], > 0.

    Returns
    -------
    DlqrDesign

    Raises
    ------
    DesignError
        For invalid weights or period, or when the Riccati equation has no stabilising solution.
    """
    weight_q = _state_weight(q)
    weight_r = _positive_float(r, "r")
    period = _positive_float(period_s, "period_s")
    a0, g0 = linearize(model)
    phi, gamma = discretize(a0, g0, period)
    b = gamma[:, None]
    try:
        riccati = scipy.linalg.solve_discrete_are(phi, b, weight_q, np.array([[weight_r]]))
    except (np.linalg.LinAlgError, ValueError) as error:
        raise DesignError(
            f"the discrete Riccati equation for q={weight_q.tolist()}, r={weight_r}, "
            f"period_s={period} has no stabilising solution: {error}"
        ) from error
    gains = np.linalg.solve(weight_r + b.T @ riccati @ b, b.T @ riccati @ phi).ravel()
    poles = np.sort_complex(np.linalg.eigvals(phi - np.outer(gamma, gains)).astype(complex))
    if np.any(np.abs(poles) >= 1.0):
        raise DesignError(f"dlqr gave poles outside the unit circle: {_format_poles(poles)}")
    for array in (gains, poles, riccati):
        array.setflags(write=False)
    return DlqrDesign(gains=gains, poles=poles, riccati=riccati, period_s=period)


def place(model: RobotModel, poles: Any) -> np.ndarray:
    """State-feedback gains placing the continuous closed-loop poles of ``A0 - g0 k^T``.

    Ackermann's formula for the single input: ``k^T = e_4^T C^-1 p(A0)``, with ``C`` the
    controllability matrix ``[g0, A0 g0, A0^2 g0, A0^3 g0]`` and ``p`` the desired
    characteristic polynomial.

    Parameters
    ----------
    model : RobotModel
        Designer's model.
    poles : sequence
        Four poles [1/s] (numbers, complex values, or ``[re, im]`` pairs for ``re +- im j``),
        conjugates included.

    Returns
    -------
    numpy.ndarray
        ``k``, shape ``(4,)`` [N m/m, N m s/m, N m/rad, N m s/rad], for ``u = -k^T x``.

    Raises
    ------
    DesignError
        For a malformed pole list.
    """
    p = poles_from_spec(poles, STATE_DIM, "poles")
    a0, g0 = linearize(model)
    ctrb = np.column_stack([np.linalg.matrix_power(a0, i) @ g0 for i in range(STATE_DIM)])
    coeffs = np.real(np.poly(p))  # s^4 + c1 s^3 + ... + c4
    p_of_a = sum(c * np.linalg.matrix_power(a0, STATE_DIM - i) for i, c in enumerate(coeffs))
    last = np.zeros(STATE_DIM)
    last[-1] = 1.0
    return np.asarray(np.linalg.solve(ctrb.T, last) @ p_of_a, dtype=float)


@dataclass(frozen=True)
class LoopMargins:
    """Stability margins of the nominal sampled loop, broken at the plant input.

    Attributes
    ----------
    gain_margin : float
        The gain margin closest to 1 in log scale (python-control's choice): a factor on the
        loop gain [1]; < 1 means the loop goes unstable when the gain is reduced by it (the
        open loop is unstable, so the pendulum has a lower gain margin). ``inf`` if no phase
        crossover.
    gain_margins : tuple of float
        Every gain margin, one per phase crossover, in order of frequency.
    phase_crossovers_radps : tuple of float
        Their frequencies [rad/s].
    phase_margin_deg : float
        The phase margin of smallest magnitude [deg]; ``inf`` if ``|L| = 1`` nowhere.
    gain_crossover_radps : float
        Its frequency [rad/s].
    delay_margin_s : float
        Extra delay at the plant input the loop tolerates: ``min PM_i / w_i`` over the gain
        crossovers with positive phase margin [s].
    delay_margin_ticks : int
        Whole ticks of extra delay it tolerates: the largest ``d`` with ``d T < delay_margin_s``
        (``-1`` when unbounded: no gain crossover).
    period_s : float
        Loop period [s].
    closed_loop_poles : tuple of complex
        The eigenvalues of the closed loop ``Phi - Gamma k^T`` at the designed gains (z-plane).
        Margins describe a loop that is stable to begin with: when one of them is on or outside
        the unit circle (:attr:`stable` false) the margins above mean nothing.
    """

    gain_margin: float
    gain_margins: tuple[float, ...]
    phase_crossovers_radps: tuple[float, ...]
    phase_margin_deg: float
    gain_crossover_radps: float
    delay_margin_s: float
    delay_margin_ticks: int
    period_s: float
    closed_loop_poles: tuple[complex, ...] = ()

    @property
    def closed_loop_radius(self) -> float:
        """The largest ``|z|`` of :attr:`closed_loop_poles` [1] (``nan`` if none were given)."""
        return max((abs(z) for z in self.closed_loop_poles), default=math.nan)

    @property
    def stable(self) -> bool:
        """Whether the closed loop at the designed gains is stable: every pole inside the unit
        circle."""
        return self.closed_loop_radius < 1.0

    @property
    def unstable_poles_s(self) -> tuple[complex, ...]:
        """The closed-loop poles on or outside the unit circle, as continuous-time rates
        ``s = ln(z) / T`` [1/s] (a real part > 0 grows as ``exp(Re s t)``)."""
        return tuple(
            complex(np.log(complex(z))) / self.period_s
            for z in self.closed_loop_poles
            if abs(z) >= 1.0
        )

    @property
    def stable_gain_range(self) -> tuple[float, float]:
        """The factors on the loop gain between which the loop stays stable [1]: the largest
        gain margin below 1 and the smallest above it (``0`` and ``inf`` where there is none).
        Scaling the gains from 1 towards either end, a closed-loop pole first reaches the unit
        circle there, at that margin's phase crossover. ``(nan, nan)`` when the loop is not
        :attr:`stable` at the designed gains (factor 1)."""
        if not self.stable:
            return math.nan, math.nan
        lower = max((g for g in self.gain_margins if g < 1.0), default=0.0)
        upper = min((g for g in self.gain_margins if g > 1.0), default=math.inf)
        return lower, upper


def loop_gain(model: RobotModel, gains: Any, period_s: float, omega_radps: Any) -> np.ndarray:
    """The sampled loop ``L(z) = k^T (z I - Phi)^-1 Gamma`` at ``z = exp(j w T)``.

    The loop is broken at the plant input: ``u = -k^T x`` computed from the state sampled at a
    tick is held over that tick (the SIL's timing, no extra delay).
    """
    k = _gain_vector(gains)
    period = _positive_float(period_s, "period_s")
    a0, g0 = linearize(model)
    phi, gamma = discretize(a0, g0, period)
    w = np.atleast_1d(np.asarray(omega_radps, dtype=float))
    eye = np.eye(STATE_DIM)
    return np.array([k @ np.linalg.solve(np.exp(1j * v * period) * eye - phi, gamma) for v in w])


def sampled_loop_radius(
    model: RobotModel, gains: Sequence[float], period_s: float, delay_ticks: int
) -> float:
    """Spectral radius of the nominal sampled loop ``u[k] = -k^T x[k - d]``.

    The model is discretised exactly with a zero-order hold over ``period_s``
    (:func:`discretize`); ``d = delay_ticks`` ticks of sensor-to-actuator delay are
    kept as ``d`` past states. The loop is stable when the radius is < 1.

    Parameters
    ----------
    model : RobotModel
        Designer's model.
    gains : sequence of 4 float
        ``k`` [N m/m, N m s/m, N m/rad, N m s/rad].
    period_s : float
        Control period [s].
    delay_ticks : int
        Delay [whole ticks], >= 0.

    Returns
    -------
    float
        ``max |eig|`` of the closed loop [dimensionless].
    """
    a0, g0 = linearize(model)
    phi, gamma = discretize(a0, g0, period_s)
    big = sampled_loop_matrix(phi, gamma, gains, delay_ticks)
    return float(np.max(np.abs(np.linalg.eigvals(big))))


def sampled_loop_matrix(
    phi: np.ndarray, gamma: np.ndarray, gains: Sequence[float] | np.ndarray, delay_ticks: int
) -> np.ndarray:
    """The state matrix of the nominal sampled loop ``u[k] = -k^T x[k - d]`` (see
    :func:`sampled_loop_radius`), for a discretisation ``phi``, ``gamma`` computed once
    (:func:`discretize`): the state ``[x[k], x[k-1], ..., x[k-d]]``.

    Parameters
    ----------
    phi : numpy.ndarray
        ``Phi``, shape ``(n, n)``.
    gamma : numpy.ndarray
        ``Gamma``, shape ``(n,)`` [state units per N m].
    gains : sequence of n float
        ``k``.
    delay_ticks : int
        ``d`` [whole ticks], >= 0.

    Returns
    -------
    numpy.ndarray
        Shape ``(n (d + 1), n (d + 1))``; the loop is stable when every eigenvalue has
        ``|z| < 1``.
    """
    n = len(gamma)
    d = int(delay_ticks)
    k = np.asarray(gains, dtype=float)
    big = np.zeros((n * (d + 1), n * (d + 1)))
    big[:n, :n] = phi
    big[:n, n * d : n * (d + 1)] -= np.outer(gamma, k)
    for i in range(1, d + 1):
        big[n * i : n * (i + 1), n * (i - 1) : n * i] = np.eye(n)
    return big


def margins(
    model: RobotModel, gains: Any, period_s: float, grid_points: int = 20000
) -> LoopMargins:
    """Gain, phase and delay margins of the nominal sampled loop (see :class:`LoopMargins`).

    Crossings are found on a logarithmic grid of ``grid_points`` frequencies from ``1e-4``
    rad/s to the Nyquist frequency ``pi / T`` and refined with Brent's method: phase
    crossovers where ``Im L = 0`` with ``Re L < 0``, gain crossovers where ``|L| = 1``. The
    Nyquist frequency itself is a phase crossover when ``L(z = -1) < 0``: that is where a
    sampled loop's upper gain margin usually lies.

    Parameters
    ----------
    model : RobotModel
        Designer's model.
    gains : sequence of 4 floats
        ``k`` for ``u = -k^T x``.
    period_s : float
        Loop period ``T`` [s].
    grid_points : int
        Size of the search grid.

    Returns
    -------
    LoopMargins
        With the closed-loop poles at the designed gains: check :attr:`LoopMargins.stable`
        first, since the margins of a loop that is unstable to begin with mean nothing.
    """
    import scipy.optimize

    period = _positive_float(period_s, "period_s")
    k = _gain_vector(gains)
    if isinstance(grid_points, bool) or not isinstance(grid_points, int) or grid_points < 100:
        raise DesignError(f"grid_points must be an integer >= 100, got {grid_points!r}")
    nyquist = math.pi / period
    w = np.geomspace(1e-4, nyquist * (1.0 - 1e-9), grid_points)
    loop = loop_gain(model, k, period, w)

    def at(v: float) -> complex:
        return complex(loop_gain(model, k, period, [v])[0])

    phase_w: list[float] = []
    for i in np.nonzero(np.diff(np.sign(loop.imag)))[0]:
        if loop.real[i] < 0.0 or loop.real[i + 1] < 0.0:
            v = scipy.optimize.brentq(lambda x: at(x).imag, w[i], w[i + 1], xtol=1e-14)
            if at(v).real < 0.0:
                phase_w.append(float(v))
    # at the Nyquist frequency z = -1 and L is real: a phase crossover when it is negative
    # (the sampled loop's upper gain margin; the grid stops short of it, and Im L reaches 0
    # there without changing sign)
    if at(nyquist).real < 0.0:
        phase_w.append(nyquist)
    gms = tuple(1.0 / abs(at(v)) for v in phase_w)
    gain_w = [
        float(scipy.optimize.brentq(lambda x: abs(at(x)) - 1.0, w[i], w[i + 1], xtol=1e-14))
        for i in np.nonzero(np.diff(np.sign(np.abs(loop) - 1.0)))[0]
    ]
    pms = [float(np.remainder(np.angle(at(v), deg=True), 360.0) - 180.0) for v in gain_w]
    if gms:
        gm = min(gms, key=lambda g: abs(math.log(g)))
    else:
        gm = math.inf
    if pms:
        i_pm = min(range(len(pms)), key=lambda i: abs(pms[i]))
        pm, wc = pms[i_pm], gain_w[i_pm]
    else:
        pm, wc = math.inf, math.nan
    delays = [math.radians(p) / v for p, v in zip(pms, gain_w, strict=True) if p > 0.0]
    dm = min(delays) if delays else (math.inf if not pms else 0.0)
    # the largest whole d with d T < dm; -1 when the margin is unbounded (no gain crossover)
    ticks = max(0, math.ceil(dm / period) - 1) if math.isfinite(dm) else -1
    a0, g0 = linearize(model)
    phi, gamma = discretize(a0, g0, period)
    poles = tuple(complex(z) for z in np.linalg.eigvals(sampled_loop_matrix(phi, gamma, k, 0)))
    return LoopMargins(
        gain_margin=gm,
        gain_margins=gms,
        phase_crossovers_radps=tuple(phase_w),
        phase_margin_deg=pm,
        gain_crossover_radps=wc,
        delay_margin_s=dm,
        delay_margin_ticks=ticks,
        period_s=period,
        closed_loop_poles=poles,
    )


# ----------------------------------------------------------------------------------------
# yaw (heading) loop: docs/ALGORITHMS.md section 6, docs/MODEL.md section 12

_YAW = defaults.section("yaw")


@dataclass(frozen=True)
class YawModel:
    """The designer's yaw model: ``J psidd = (W / (2 r)) yaw_nm - c psid`` (decoupled from the
    pitch, the standard two-wheeled inverted pendulum linearisation), ``yaw_nm`` the wheel
    torque difference right minus left.

    Parameters
    ----------
    wheel_base_m : float
        Distance between the wheels' contact points ``W`` [m] (robot file ``[chassis]``).
    yaw_inertia_kgm2 : float
        Yaw inertia ``J`` about the vertical axis through the axle centre [kg m^2].
    yaw_friction_nms_per_rad : float
        Viscous yaw friction ``c`` [N m s/rad], >= 0.
    wheel_radius_m : float
        Wheel radius ``r`` [m].

    Raises
    ------
    DesignError
        For a value that is not finite, or not > 0 (``c``: not >= 0).
    """

    wheel_base_m: float = _YAW["wheel_base_m"]
    yaw_inertia_kgm2: float = _YAW["yaw_inertia_kgm2"]
    yaw_friction_nms_per_rad: float = _YAW["yaw_friction_nms_per_rad"]
    wheel_radius_m: float = _MODEL["wheel_radius_m"]

    def __post_init__(self) -> None:
        for name in ("wheel_base_m", "yaw_inertia_kgm2", "wheel_radius_m"):
            object.__setattr__(self, name, _positive_float(getattr(self, name), name))
        object.__setattr__(
            self,
            "yaw_friction_nms_per_rad",
            _nonnegative_float(self.yaw_friction_nms_per_rad, "yaw_friction_nms_per_rad"),
        )

    @property
    def input_gain(self) -> float:
        """``W / (2 r J)`` [1/(N m s^2)]: the yaw acceleration per N m of ``yaw_nm``."""
        return self.wheel_base_m / (2.0 * self.wheel_radius_m * self.yaw_inertia_kgm2)


def yaw_linearize(model: YawModel) -> tuple[np.ndarray, np.ndarray]:
    """The yaw model as ``d/dt [e_psi, psid] = A [e_psi, psid] + B yaw_nm``.

    Returns
    -------
    A : numpy.ndarray
        ``[[0, 1], [0, -c/J]]``, shape ``(2, 2)`` [1/s].
    B : numpy.ndarray
        ``[0, W/(2 r J)]``, shape ``(2,)``.
    """
    a = np.array([[0.0, 1.0], [0.0, -model.yaw_friction_nms_per_rad / model.yaw_inertia_kgm2]])
    return a, np.array([0.0, model.input_gain])


def yaw_closed_loop_poles(model: YawModel, gains: Sequence[float] | np.ndarray) -> np.ndarray:
    """Poles [1/s] of ``A - B k^T`` for the yaw law ``yaw_nm = -k^T [e_psi, e_r]``."""
    k = _finite_array(gains, "gains", (2,))
    a, b = yaw_linearize(model)
    return np.sort_complex(np.linalg.eigvals(a - np.outer(b, k)).astype(complex))


@dataclass(frozen=True, eq=False)
class YawLqrDesign:
    """Result of :func:`yaw_lqr`. Arrays are read-only.

    Attributes
    ----------
    gains : numpy.ndarray
        ``[k_psi, k_r]`` [N m/rad, N m s/rad] of ``yaw_nm = -(k_psi e_psi + k_r e_r)``.
    poles : numpy.ndarray
        Closed-loop poles [1/s], complex, shape ``(2,)``.
    riccati : numpy.ndarray
        ``P``, shape ``(2, 2)``.
    """

    gains: np.ndarray
    poles: np.ndarray
    riccati: np.ndarray


def yaw_lqr(model: YawModel, q: Any = (1.0, 0.02), r: float = 1.0) -> YawLqrDesign:
    """Continuous-time LQR of the yaw model: minimise ``int x^T Q x + R yaw_nm^2 dt`` with
    ``x = [e_psi, psid - omega_d]``.

    Parameters
    ----------
    model : YawModel
        Designer's yaw model.
    q : array_like
        Diagonal of ``Q`` (2 numbers >= 0) [(N m)^2/rad^2, (N m)^2 s^2/rad^2], or a 2x2
        symmetric PSD matrix. Default ``(1, 0.02)``: the core's default gains.
    r : float
        Input weight, > 0.

    Returns
    -------
    YawLqrDesign

    Raises
    ------
    DesignError
        For bad weights, or a Riccati equation without a stabilising solution (``q[0] = 0``).
    """
    try:
        weight = np.asarray(q, dtype=float)
    except (TypeError, ValueError):
        raise DesignError(f"q must be 2 numbers or a 2x2 matrix, got {q!r}") from None
    if weight.shape == (2,):
        weight = np.diag(weight)
    if weight.shape != (2, 2) or not np.all(np.isfinite(weight)):
        raise DesignError(f"q must be 2 finite numbers or a 2x2 matrix, got {q!r}")
    if not np.allclose(weight, weight.T) or np.min(np.linalg.eigvalsh(weight)) < 0.0:
        raise DesignError(f"q must be symmetric positive semi-definite, got {weight.tolist()}")
    weight_r = _positive_float(r, "r")
    if weight[0, 0] <= 0.0:
        raise DesignError(
            "q[0] (the heading-error weight) must be > 0: without it nothing holds the heading"
        )
    a, b = yaw_linearize(model)
    col = b[:, None]
    try:
        riccati = solve_care(a, col, weight, weight_r)
    except (np.linalg.LinAlgError, ValueError) as error:
        raise DesignError(
            f"the yaw Riccati equation has no stabilising solution: {error}"
        ) from error
    gains = (col.T @ riccati).ravel() / weight_r
    poles = yaw_closed_loop_poles(model, gains)
    for array in (gains, poles, riccati):
        array.setflags(write=False)
    return YawLqrDesign(gains=gains, poles=poles, riccati=riccati)

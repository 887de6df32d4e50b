"""The SIL oracle: a pure-Python re-implementation of the controller step and the SIL plant
(docs/ALGORITHMS.md), written independently of the Rust code.

The Rust core (``crates/ismc-core``) and SIL plant (``crates/ismc-sim``) are tested against
this module: 1e-12 for a controller step, 1e-9 for the plant over 10 s. It therefore follows
ALGORITHMS.md sections 3-5 to the order of operations, and its hot functions use only the
standard library ``math`` module (no numpy), which also makes it a fair speed baseline.

It is test code, not part of the ``twmr`` package (the wheel ships no oracle; see
``tests/test_sil_oracle.py``), and it never imports the compiled ``twmr._core`` it checks.
Tests import it as ``from oracle import sil_oracle`` (pytest puts ``tests/`` on
``sys.path``); the benchmarks put ``tests/`` on ``sys.path`` themselves.

Units are SI throughout. State ``[x, xd, th, thd]`` is ``[m, m/s, rad, rad/s]``;
torques are N m, forces N, times s.

Nothing here imports ``twmr``: a model is any object with the physical fields (a
``twmr.design.RobotModel`` or the oracle's own :class:`PlantParams`), or a mapping of them.
:meth:`OracleController.from_model` linearises and discretises it itself (ALGORITHMS.md
section 2, with ``scipy.linalg.expm``, imported lazily), so importing this module needs nothing
but the standard library.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, fields
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from twmr.design import RobotModel

__all__ = [
    "YawParams",
    "WheelInput",
    "rhs_yaw",
    "rk4_tick_yaw",
    "simulate_closed_loop_yaw",
    "FuzzyParams",
    "SmcParams",
    "PlantParams",
    "PushSpec",
    "OracleController",
    "coulomb_parts",
    "rhs",
    "rk4_tick",
    "simulate_closed_loop",
]

MODES = ("lqr", "ismc", "smc", "fuzzy")
SWITCHING_FUNCTIONS = ("sign", "sat", "tanh", "super_twisting")

PushSpec = Callable[[float], float] | tuple[float, float, float] | None
"""A push on the body [N]: ``None`` (no push), a callable ``t_s -> force_n``, or a
pulse ``(t_start_s, duration_s, force_n)`` active on ``t_start_s <= t < t_start_s +
duration_s``. The force is horizontal, applied at the body's centre of mass."""


def _sgn(value: float) -> float:
    """Sign with ``sgn(0) = 0`` (and ``sgn(nan) = 0``)."""
    if value > 0.0:
        return 1.0
    if value < 0.0:
        return -1.0
    return 0.0


def _four_floats(values: Sequence[float], name: str) -> tuple[float, float, float, float]:
    """Return ``values`` as a 4-tuple of finite floats, or raise ValueError."""
    items = tuple(float(v) for v in values)
    if len(items) != 4:
        raise ValueError(f"{name} must have 4 entries, got {len(items)}")
    if not all(math.isfinite(v) for v in items):
        raise ValueError(f"{name} must contain only finite numbers, got {list(items)}")
    return items[0], items[1], items[2], items[3]


def _finite(value: float, name: str) -> float:
    result = float(value)
    if not math.isfinite(result):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    return result


# ----------------------------------------------------------------------------------------
# controller (ALGORITHMS.md section 3)


@dataclass(frozen=True)
class SmcParams:
    """The conventional SMC's parameters (ALGORITHMS.md section 3.1).

    ``surface`` is ``c`` [sigma units per state unit]; ``eta`` [sigma units/s] and ``kappa``
    [1/s] are the constant and proportional reaching rates; ``boundary_layer`` is ``phi``
    [sigma units] of ``sat(s / phi)``."""

    surface: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)
    eta: float = 0.0
    kappa: float = 0.0
    boundary_layer: float = 1.0


@dataclass(frozen=True)
class FuzzyParams:
    """The fuzzy PD stand-in's parameters (ALGORITHMS.md section 3.2): normalising scales of
    the tilt [rad] and tilt rate [rad/s], the output singleton scale [N m] and the outer
    position [N m/m] and velocity [N m s/m] gains."""

    theta_scale_rad: float = 1.0
    rate_scale_radps: float = 1.0
    torque_scale_nm: float = 0.0
    position_gain: float = 0.0
    velocity_gain: float = 0.0


#: The fuzzy rule table, written out from ALGORITHMS.md section 3.2: rows E = NB..PB, columns
#: DE = NB..PB, each entry the rule's output singleton in units of ``torque_scale_nm``.
_FUZZY_TABLE = (
    (-1.0, -1.0, -1.0, -0.5, 0.0),
    (-1.0, -1.0, -0.5, 0.0, 0.5),
    (-1.0, -0.5, 0.0, 0.5, 1.0),
    (-0.5, 0.0, 0.5, 1.0, 1.0),
    (0.0, 0.5, 1.0, 1.0, 1.0),
)


def _triangle(v: float, centre: float, half_width: float) -> float:
    """Grade of ``v`` in the triangle of apex ``centre`` and base ``2 half_width``."""
    if v <= centre - half_width or v >= centre + half_width:
        return 0.0
    if v <= centre:
        return (v - (centre - half_width)) / half_width
    return ((centre + half_width) - v) / half_width


def _clamp(v: float, lo: float, hi: float) -> float:
    return lo if v < lo else hi if v > hi else v


def fuzzy_pd(e: float, de: float) -> float:
    """The fuzzy PD surface on the normalised universe: product inference over the 5x5 rule
    table, weighted-average (singleton centroid) defuzzification; inputs clamped to [-1, 1].
    Returns the output in units of ``torque_scale_nm``."""
    e = _clamp(e, -1.0, 1.0)
    de = _clamp(de, -1.0, 1.0)
    centres = (-1.0, -0.5, 0.0, 0.5, 1.0)
    weight_sum = 0.0
    weighted = 0.0
    for i, ce in enumerate(centres):
        mu_e = _triangle(e, ce, 0.5)
        if mu_e == 0.0:
            continue
        for j, cd in enumerate(centres):
            w = mu_e * _triangle(de, cd, 0.5)
            weight_sum += w
            weighted += w * _FUZZY_TABLE[i][j]
    return weighted / weight_sum


class OracleController:
    """LQR / ISMC controller step, exactly as ALGORITHMS.md section 3.

    Parameters
    ----------
    gains : sequence of 4 floats
        ``k`` [N m/m, N m s/m, N m/rad, N m s/rad]; ``u0 = -k^T (x - x_ref) + gamma_c``.
    s : sequence of 4 floats
        Sliding projection row ``s`` [1/m, s/m, 1/rad, s/rad] (sigma units per state unit).
    mode : {"lqr", "ismc"}
        ``"lqr"``: ``u1 = 0``; ``"ismc"``: ``u1 = -rho f(sgn(sg) sigma)``.
    rho0 : float
        Constant part of the switching gain [N m], >= 0.
    rho_x2 : float
        Coefficient of ``|xdot|`` in the switching gain [N s], >= 0.
    rho_x4 : float
        Coefficient of ``|thetadot|`` in the switching gain [N m s/rad], >= 0.
    switching : {"sign", "sat", "tanh"}
        Switching function ``f``: ``sgn(z)`` (``sgn(0) = 0``), ``clamp(z/eps, -1, 1)`` or
        ``tanh(z/eps)``; or ``"super_twisting"``: ``u1 = -(st_lambda sqrt|z| sgn(z) + v)``
        with ``v += period_s st_alpha sgn(z)`` after each step.
    eps : float
        Boundary-layer width [sigma units], > 0 (unused by ``"sign"``).
    p : sequence of 4 floats
        ``s^T (Phi - I)`` [sigma units per state unit].
    q : float
        ``s^T Gamma`` [sigma units per N m].
    sg : float
        ``s^T g0`` [sigma units per second per N m]; only its sign is used.

    Notes
    -----
    The internal state (``initialised``, ``x_init``, ``integral``) is cleared by
    :meth:`reset`, so ``sigma`` is re-zeroed at the first step after each (re-)enable.
    """

    def __init__(
        self,
        gains: Sequence[float],
        s: Sequence[float],
        mode: str,
        rho0: float,
        rho_x2: float,
        rho_x4: float,
        switching: str,
        eps: float,
        p: Sequence[float],
        q: float,
        sg: float,
        st_lambda: float = 0.0,
        st_alpha: float = 0.0,
        period_s: float = 0.0,
        smc: SmcParams | None = None,
        smc_ca: Sequence[float] = (0.0, 0.0, 0.0, 0.0),
        smc_cg: float = 0.0,
        fuzzy: FuzzyParams | None = None,
    ) -> None:
        if mode not in MODES:
            raise ValueError(f"mode must be one of {list(MODES)}, got {mode!r}")
        if switching not in SWITCHING_FUNCTIONS:
            raise ValueError(
                f"switching must be one of {list(SWITCHING_FUNCTIONS)}, got {switching!r}"
            )
        self.gains = _four_floats(gains, "gains")
        self.s = _four_floats(s, "s")
        self.mode = mode
        self.rho0 = _finite(rho0, "rho0")
        self.rho_x2 = _finite(rho_x2, "rho_x2")
        self.rho_x4 = _finite(rho_x4, "rho_x4")
        for name, value in (("rho0", rho0), ("rho_x2", rho_x2), ("rho_x4", rho_x4)):
            if value < 0.0:
                raise ValueError(f"{name} must be >= 0, got {value!r}")
        self.switching = switching
        self.st_lambda = _finite(st_lambda, "st_lambda")
        self.st_alpha = _finite(st_alpha, "st_alpha")
        self.period_s = _finite(period_s, "period_s")
        self._st_v = 0.0
        self.eps = _finite(eps, "eps")
        if self.eps <= 0.0:
            raise ValueError(f"eps must be a finite number > 0, got {eps!r}")
        self.p = _four_floats(p, "p")
        self.q = _finite(q, "q")
        self.sg = _finite(sg, "sg")
        self._initialised = False
        self._x_init = (0.0, 0.0, 0.0, 0.0)
        self._integral = 0.0
        self.smc = smc or SmcParams()
        self.smc_ca = _four_floats(smc_ca, "smc_ca")
        self.smc_cg = _finite(smc_cg, "smc_cg")
        if mode == "smc" and self.smc_cg == 0.0:
            raise ValueError("smc_cg (c^T g0) must be non-zero for mode smc")
        if not self.smc.boundary_layer > 0.0:
            raise ValueError(f"boundary_layer must be > 0, got {self.smc.boundary_layer!r}")
        self.fuzzy = fuzzy or FuzzyParams()
        if not (self.fuzzy.theta_scale_rad > 0.0 and self.fuzzy.rate_scale_radps > 0.0):
            raise ValueError("fuzzy theta_scale_rad and rate_scale_radps must be > 0")

    @classmethod
    def from_model(
        cls,
        model: RobotModel,
        period_s: float,
        gains: Sequence[float],
        s: Sequence[float],
        mode: str = "ismc",
        rho0: float = 0.0,
        rho_x2: float = 0.0,
        rho_x4: float = 0.0,
        switching: str = "sign",
        eps: float = 1.0,
        st_lambda: float = 0.0,
        st_alpha: float = 0.0,
        smc: SmcParams | None = None,
        fuzzy: FuzzyParams | None = None,
    ) -> OracleController:
        """Build a controller, computing ``p``, ``q``, ``sg`` from the nominal model.

        Parameters
        ----------
        model : object or mapping
            Designer's model: the seven physical fields (e.g. a ``twmr.design.RobotModel``);
            ``A0, g0`` are the closed forms of ALGORITHMS.md section 2.
        period_s : float
            Control period ``T`` [s]; ``Phi, Gamma`` from the exponential of the augmented
            matrix ``[[A0 T, g0 T], [0, 0]]`` (ALGORITHMS.md section 2).
        gains, s, mode, rho0, rho_x2, rho_x4, switching, eps
            As for the constructor.

        Returns
        -------
        OracleController
        """
        a0, g0 = linearize(PlantParams.from_model(model))
        phi, gamma = discretize(a0, g0, period_s)
        s_row = _four_floats(s, "s")
        p = [
            float(sum(s_row[i] * (phi[i][j] - (1.0 if i == j else 0.0)) for i in range(4)))
            for j in range(4)
        ]
        q = float(sum(s_row[i] * gamma[i] for i in range(4)))
        sg = float(sum(s_row[i] * g0[i] for i in range(4)))
        smc = smc or SmcParams()
        c_row = _four_floats(smc.surface, "surface")
        smc_ca = [float(sum(c_row[i] * a0[i][j] for i in range(4))) for j in range(4)]
        smc_cg = float(sum(c_row[i] * g0[i] for i in range(4)))
        return cls(
            gains,
            s_row,
            mode,
            rho0,
            rho_x2,
            rho_x4,
            switching,
            eps,
            p,
            q,
            sg,
            st_lambda=st_lambda,
            st_alpha=st_alpha,
            period_s=period_s,
            smc=smc,
            smc_ca=smc_ca,
            smc_cg=smc_cg,
            fuzzy=fuzzy,
        )

    @classmethod
    def from_config(cls, config: Mapping[str, Any]) -> OracleController:
        """The controller of a resolved scenario (``twmr.scenario.Scenario.config``): its
        designer's model, period and controller block, super-twisting gains included."""
        c = config["controller"]
        st = c.get("super_twisting", {"lambda": 0.0, "alpha": 0.0})
        return cls.from_model(
            config["model"],
            config["period_s"],
            c["gains"],
            c["s"],
            mode=c["mode"],
            rho0=c["rho"]["rho0"],
            rho_x2=c["rho"]["rho_x2"],
            rho_x4=c["rho"]["rho_x4"],
            switching=c["switching"],
            eps=c["eps"],
            st_lambda=st["lambda"],
            st_alpha=st["alpha"],
            smc=SmcParams(
                surface=tuple(c["smc"]["surface"]),
                eta=c["smc"]["eta"],
                kappa=c["smc"]["kappa"],
                boundary_layer=c["smc"]["boundary_layer"],
            )
            if "smc" in c
            else None,
            fuzzy=FuzzyParams(**c["fuzzy"]) if "fuzzy" in c else None,
        )

    @property
    def integral(self) -> float:
        """Accumulated nominal-model integral ``sum s[(Phi - I) x_k + Gamma u0_k]``
        [sigma units]."""
        return self._integral

    @property
    def initialised(self) -> bool:
        """Whether ``x_init`` has been latched since the last :meth:`reset`."""
        return self._initialised

    def reset(self) -> None:
        """Clear ``initialised``; the next :meth:`step` re-latches ``x_init`` and zeroes
        the integral, so ``sigma`` restarts at 0."""
        self._initialised = False
        self._st_v = 0.0

    def step(
        self, x: Sequence[float], x_ref: Sequence[float], gamma_c: float
    ) -> tuple[float, float, float, float]:
        """One control tick.

        Parameters
        ----------
        x : sequence of 4 floats
            Measured state ``[x, xdot, theta, thetadot]`` [m, m/s, rad, rad/s].
        x_ref : sequence of 4 floats
            Reference state, same units.
        gamma_c : float
            Compensation torque [N m].

        Returns
        -------
        u : float
            Total torque command ``u0 + u1`` [N m].
        u0 : float
            Nominal LQR part [N m].
        u1 : float
            Switching part [N m] (0 in ``"lqr"`` mode).
        sigma : float
            Sliding variable before this tick's integral update [sigma units].
        """
        x0, x1, x2, x3 = x[0], x[1], x[2], x[3]
        if self.mode == "smc":
            return self._step_smc(x, x_ref, gamma_c)
        if self.mode == "fuzzy":
            return self._step_fuzzy(x, x_ref, gamma_c)
        if not self._initialised:
            self._x_init = (x0, x1, x2, x3)
            self._integral = 0.0
            self._st_v = 0.0
            self._initialised = True
        k0, k1, k2, k3 = self.gains
        s0, s1, s2, s3 = self.s
        p0, p1, p2, p3 = self.p
        xi0, xi1, xi2, xi3 = self._x_init
        u0 = (
            -(
                k0 * (x0 - x_ref[0])
                + k1 * (x1 - x_ref[1])
                + k2 * (x2 - x_ref[2])
                + k3 * (x3 - x_ref[3])
            )
            + gamma_c
        )
        sigma = (
            s0 * (x0 - xi0) + s1 * (x1 - xi1) + s2 * (x2 - xi2) + s3 * (x3 - xi3)
        ) - self._integral
        if self.mode == "ismc" and self.switching == "super_twisting":
            z = _sgn(self.sg) * sigma
            sz = _sgn(z)
            u1 = -(self.st_lambda * math.sqrt(abs(z)) * sz + self._st_v)
            self._st_v = self._st_v + self.period_s * self.st_alpha * sz
        elif self.mode == "ismc":
            rho = self.rho0 + self.rho_x2 * abs(x1) + self.rho_x4 * abs(x3)
            z = _sgn(self.sg) * sigma
            if self.switching == "sign":
                f = _sgn(z)
            elif self.switching == "sat":
                f = min(max(z / self.eps, -1.0), 1.0)
            else:
                f = math.tanh(z / self.eps)
            u1 = -rho * f
        else:
            u1 = 0.0
        self._integral = self._integral + (p0 * x0 + p1 * x1 + p2 * x2 + p3 * x3) + self.q * u0
        u = u0 + u1
        return u, u0, u1, sigma

    def _step_smc(
        self, x: Sequence[float], x_ref: Sequence[float], gamma_c: float
    ) -> tuple[float, float, float, float]:
        """ALGORITHMS.md section 3.1: ``s = c^T e``; ``u0 = -(c^T A0 e) / (c^T g0) +
        gamma_c``; ``u1 = -(eta sat(s / phi) + kappa s) / (c^T g0)``."""
        e = [x[i] - x_ref[i] for i in range(4)]
        p = self.smc
        s = sum(p.surface[i] * e[i] for i in range(4))
        u0 = -sum(self.smc_ca[i] * e[i] for i in range(4)) / self.smc_cg + gamma_c
        u1 = -(p.eta * _clamp(s / p.boundary_layer, -1.0, 1.0) + p.kappa * s) / self.smc_cg
        return u0 + u1, u0, u1, s

    def _step_fuzzy(
        self, x: Sequence[float], x_ref: Sequence[float], gamma_c: float
    ) -> tuple[float, float, float, float]:
        """ALGORITHMS.md section 3.2: ``u1 = U F(E, DE)``, ``u0 = -(k_x e_x + k_v e_v) +
        gamma_c``, ``sigma = 0``."""
        f = self.fuzzy
        out = fuzzy_pd(
            (x[2] - x_ref[2]) / f.theta_scale_rad, (x[3] - x_ref[3]) / f.rate_scale_radps
        )
        u1 = f.torque_scale_nm * out
        u0 = -(f.position_gain * (x[0] - x_ref[0]) + f.velocity_gain * (x[1] - x_ref[1])) + gamma_c
        return u0 + u1, u0, u1, 0.0


# ----------------------------------------------------------------------------------------
# plant (ALGORITHMS.md section 4)


@dataclass
class PlantParams:
    """The true plant, as the oracle models it.

    Parameters
    ----------
    body_mass_kg : float
        ``m_p`` [kg].
    com_height_m : float
        ``l``, COM height above the axle [m].
    wheel_radius_m : float
        ``r`` [m].
    body_inertia_kgm2 : float
        ``I_p`` about the COM [kg m^2].
    wheel_mass_kg : float
        ``m_w``, both wheels [kg].
    wheel_inertia_kgm2 : float
        ``I_w``, both wheels [kg m^2].
    gravity_mps2 : float
        ``g`` [m/s^2].
    slope_rad : float
        Ground slope ``phi`` [rad]; ``x`` is measured along the slope.
    joint_viscous_nms_per_rad : float
        Joint viscous coefficient ``cj_v`` [N m s/rad] (multiplies ``thd``).
    joint_coulomb_nm : float
        Joint Coulomb level ``cj_c`` [N m], >= 0.
    ground_viscous_ns_per_m : float
        Ground viscous coefficient ``cg_v`` [N s/m] (multiplies ``xd``).
    ground_coulomb_n : float
        Ground Coulomb level ``cg_c`` [N], >= 0.
    stick_band : float
        Karnopp velocity band ``v_stick`` [m/s for ``xd``, rad/s for ``thd``], >= 0;
        an element with ``|v| < v_stick`` is a stick candidate (0 disables sticking).
    stick_relax_s : float
        Relaxation time ``t_stick`` [s], > 0: a stuck velocity decays as ``-v/t_stick``.

    The defaults are the spec's nominal robot (section 3) without friction.
    """

    # The physical defaults are the oracle's own, independent statement of the spec's numbers
    # (paper-model.md section 3): written here from the spec, not imported from twmr.design or
    # the Rust core, so that a wrong value there shows up as a disagreement. Test data, not a
    # copy for production use. (The stick band and relaxation time are the scenario schema's
    # defaults; the cross-checks take them from the scenario.)
    body_mass_kg: float = 1.6
    com_height_m: float = 0.13
    wheel_radius_m: float = 0.08
    body_inertia_kgm2: float = 0.027
    wheel_mass_kg: float = 2.0
    wheel_inertia_kgm2: float = 0.00212608
    gravity_mps2: float = 9.81
    slope_rad: float = 0.0
    joint_viscous_nms_per_rad: float = 0.0
    joint_coulomb_nm: float = 0.0
    ground_viscous_ns_per_m: float = 0.0
    ground_coulomb_n: float = 0.0
    stick_band: float = 1e-3
    stick_relax_s: float = 0.01

    def __post_init__(self) -> None:
        for field in fields(self):
            value = float(getattr(self, field.name))
            if not math.isfinite(value):
                raise ValueError(f"{field.name} must be a finite number, got {value!r}")
            setattr(self, field.name, value)
        positive = (
            "body_mass_kg",
            "com_height_m",
            "wheel_radius_m",
            "body_inertia_kgm2",
            "wheel_mass_kg",
            "wheel_inertia_kgm2",
            "gravity_mps2",
            "stick_relax_s",
        )
        for name in positive:
            if getattr(self, name) <= 0.0:
                raise ValueError(f"{name} must be a finite number > 0")
        for name in ("joint_coulomb_nm", "ground_coulomb_n", "stick_band"):
            if getattr(self, name) < 0.0:
                raise ValueError(f"{name} must be a finite number >= 0")

    @classmethod
    def from_config(cls, config: Mapping[str, Any]) -> PlantParams:
        """The true plant of a resolved scenario (``twmr.scenario.Scenario.config``):
        physical parameters, slope and friction (backlash and actuators are not modelled
        here)."""
        p = config["plant"]
        return cls(**p["params"], slope_rad=p["slope_rad"], **p["friction"])

    @classmethod
    def from_model(cls, model: Any, **others: float) -> PlantParams:
        """Plant with ``model``'s 7 physical parameters; ``others`` sets the rest
        (slope, frictions, stick band/relaxation) by field name, SI units."""
        get = model.get if isinstance(model, Mapping) else lambda k: getattr(model, k)
        physical = {name: float(get(name)) for name in _PHYSICAL}
        return cls(**physical, **others)


#: The physical fields of a model (ALGORITHMS.md section 1).
_PHYSICAL = (
    "body_mass_kg",
    "com_height_m",
    "wheel_radius_m",
    "body_inertia_kgm2",
    "wheel_mass_kg",
    "wheel_inertia_kgm2",
    "gravity_mps2",
)


def linearize(p: PlantParams) -> tuple[list[list[float]], list[float]]:
    """``(A0, g0)`` at the upright on flat ground, ALGORITHMS.md section 2 [SI]."""
    a, b, c, _ = _mass_terms(p)
    g, r = p.gravity_mps2, p.wheel_radius_m
    d = a * c - b * b
    a0 = [
        [0.0, 1.0, 0.0, 0.0],
        [0.0, 0.0, -b * b * g / d, 0.0],
        [0.0, 0.0, 0.0, 1.0],
        [0.0, 0.0, a * b * g / d, 0.0],
    ]
    return a0, [0.0, (c / r + b) / d, 0.0, -(a + b / r) / d]


def discretize(
    a0: Sequence[Sequence[float]], g0: Sequence[float], period_s: float
) -> tuple[list[list[float]], list[float]]:
    """``(Phi, Gamma)`` of the zero-order hold at ``period_s`` [s]: the top blocks of
    ``expm([[A0 T, g0 T], [0, 0]])`` (ALGORITHMS.md section 2)."""
    import numpy as np
    import scipy.linalg

    m = np.zeros((5, 5))
    m[:4, :4] = np.asarray(a0, dtype=float) * period_s
    m[:4, 4] = np.asarray(g0, dtype=float) * period_s
    e = scipy.linalg.expm(m)
    return e[:4, :4].tolist(), e[:4, 4].tolist()


def _mass_terms(p: PlantParams) -> tuple[float, float, float, float]:
    """``(a, b, c, M_s)`` [kg, kg m, kg m^2, kg] of ALGORITHMS.md section 1."""
    r = p.wheel_radius_m
    a = p.wheel_mass_kg + p.body_mass_kg + p.wheel_inertia_kgm2 / (r * r)
    b = p.body_mass_kg * p.com_height_m
    c = p.body_inertia_kgm2 + p.body_mass_kg * p.com_height_m * p.com_height_m
    m_s = p.wheel_mass_kg + p.body_mass_kg
    return a, b, c, m_s


def _coulomb(
    state: Sequence[float],
    u_nm: float,
    push_force_n: float,
    p: PlantParams,
    extra_force_n: float = 0.0,
) -> tuple[float, float, float, float, float, float, float]:
    """Karnopp Coulomb parts and the smooth forcing; ``extra_force_n`` [N] is added to the
    ``x`` forcing ``h1`` (the wheels' force beyond ``u / r`` when their radii differ,
    ALGORITHMS.md section 4.1).

    Returns ``(Tc, Fc, a, b cos(th+phi), c, h1, h2)``.
    """
    _, xd, th, thd = state[0], state[1], state[2], state[3]
    a, b, c, m_s = _mass_terms(p)
    r = p.wheel_radius_m
    g = p.gravity_mps2
    phi = p.slope_rad
    l_com = p.com_height_m
    cj_v, cj_c = p.joint_viscous_nms_per_rad, p.joint_coulomb_nm
    cg_v, cg_c = p.ground_viscous_ns_per_m, p.ground_coulomb_n
    force = push_force_n

    b_cos = b * math.cos(th + phi)
    h1 = (
        b * math.sin(th + phi) * thd * thd
        - m_s * g * math.sin(phi)
        + (u_nm + cj_v * thd) / r
        - cg_v * xd
        + force * math.cos(phi)
        + extra_force_n
    )
    h2 = b * g * math.sin(th) - (u_nm + cj_v * thd) + force * l_com * math.cos(th)

    band = p.stick_band
    relax = p.stick_relax_s
    ground_candidate = abs(xd) < band
    joint_candidate = abs(thd) < band

    # Required Coulomb parts for a stuck element (its acceleration = -v / t_stick):
    #   ground stuck (xdd given, Tc fixed): thdd = (h2 - Tc - bc xdd)/c,
    #                                       Fc = h1 + Tc/r - a xdd - bc thdd
    #   joint stuck (thdd given, Fc fixed): xdd = (h1 + h2/r - Fc - (c/r + bc) thdd)
    #                                             / (a + bc/r),
    #                                       Tc = h2 - bc xdd - c thdd
    def ground_required(tc: float) -> float:
        xdd = -xd / relax
        thdd = (h2 - tc - b_cos * xdd) / c
        return h1 + tc / r - a * xdd - b_cos * thdd

    def joint_required(fc: float) -> float:
        thdd = -thd / relax
        xdd = (h1 + h2 / r - fc - (c / r + b_cos) * thdd) / (a + b_cos / r)
        return h2 - b_cos * xdd - c * thdd

    if not ground_candidate and not joint_candidate:
        tc = cj_c * _sgn(thd)
        fc = cg_c * _sgn(xd)
    elif ground_candidate and not joint_candidate:
        tc = cj_c * _sgn(thd)
        fc = ground_required(tc)
        if abs(fc) > cg_c:
            fc = cg_c * _sgn(fc)
    elif joint_candidate and not ground_candidate:
        fc = cg_c * _sgn(xd)
        tc = joint_required(fc)
        if abs(tc) > cj_c:
            tc = cj_c * _sgn(tc)
    else:
        # both stuck: xdd = -xd/t, thdd = -thd/t
        xdd = -xd / relax
        thdd = -thd / relax
        tc = h2 - b_cos * xdd - c * thdd
        fc = h1 + tc / r - a * xdd - b_cos * thdd
        tc_over = abs(tc) > cj_c
        fc_over = abs(fc) > cg_c
        if tc_over and fc_over:
            tc = cj_c * _sgn(tc)
            fc = cg_c * _sgn(fc)
        elif tc_over:
            tc = cj_c * _sgn(tc)
            fc = ground_required(tc)
            if abs(fc) > cg_c:
                fc = cg_c * _sgn(fc)
        elif fc_over:
            fc = cg_c * _sgn(fc)
            tc = joint_required(fc)
            if abs(tc) > cj_c:
                tc = cj_c * _sgn(tc)
    return tc, fc, a, b_cos, c, h1, h2


def coulomb_parts(
    state: Sequence[float], u_nm: float, push_force_n: float, p: PlantParams
) -> tuple[float, float]:
    """Coulomb parts chosen by the Karnopp logic of ALGORITHMS.md section 4.

    Parameters
    ----------
    state : sequence of 4 floats
        ``[x, xd, th, thd]`` [m, m/s, rad, rad/s].
    u_nm : float
        Wheel torque ``u`` [N m].
    push_force_n : float
        Horizontal push ``F`` at the COM [N].
    p : PlantParams
        Plant.

    Returns
    -------
    joint_coulomb_nm : float
        ``Tc`` [N m], ``|Tc| <= cj_c``.
    ground_coulomb_n : float
        ``Fc`` [N], ``|Fc| <= cg_c``.

    Notes
    -----
    Slipping element (``|v| >= v_stick``): ``Tc = cj_c sgn(thd)``, ``Fc = cg_c sgn(xd)``.
    Candidate (``|v| < v_stick``): the force that makes its acceleration ``-v/t_stick``,
    with the other element's force fixed (other slipping) or solved jointly (both
    candidates). A required force over its bound is replaced by the bound with the
    required force's sign. Both candidates: if both joint-solve forces are over, both are
    clamped; if one is over, it is clamped and the other is re-solved with that value
    and clamped in turn if over. Coulomb levels of 0 give exactly 0.
    """
    tc, fc, *_ = _coulomb(state, u_nm, push_force_n, p)
    return tc, fc


def rhs(state: Sequence[float], u_nm: float, push_force_n: float, p: PlantParams) -> list[float]:
    """Time derivative of the plant state, equations (1), (2) with Karnopp friction.

    Parameters
    ----------
    state : sequence of 4 floats
        ``[x, xd, th, thd]`` [m, m/s, rad, rad/s].
    u_nm : float
        Wheel torque ``u`` [N m].
    push_force_n : float
        Horizontal push ``F`` at the COM [N].
    p : PlantParams
        Plant.

    Returns
    -------
    list of 4 floats
        ``[xd, xdd, thd, thdd]`` [m/s, m/s^2, rad/s, rad/s^2]. The accelerations always
        come from Cramer's rule on ``M [xdd, thdd]^T = [h1 + Tc/r - Fc, h2 - Tc]``:
        ``xdd = (c R1 - bc R2)/det``, ``thdd = (a R2 - bc R1)/det``,
        ``det = a c - bc^2``, ``bc = b cos(th + phi)``.
    """
    tc, fc, a, b_cos, c, h1, h2 = _coulomb(state, u_nm, push_force_n, p)
    r1 = h1 + tc / p.wheel_radius_m - fc
    r2 = h2 - tc
    det = a * c - b_cos * b_cos
    xdd = (c * r1 - b_cos * r2) / det
    thdd = (a * r2 - b_cos * r1) / det
    return [float(state[1]), xdd, float(state[3]), thdd]


def _push_force(push: PushSpec, t_s: float) -> float:
    """Evaluate a :data:`PushSpec` at time ``t_s`` [s]; returns force [N]."""
    if push is None:
        return 0.0
    if callable(push):
        return float(push(t_s))
    t_start, duration, force = push
    if t_start <= t_s < t_start + duration:
        return float(force)
    return 0.0


def rk4_tick(
    state: Sequence[float],
    u_nm: float,
    period_s: float,
    substeps: int,
    p: PlantParams,
    push: PushSpec = None,
    t_start_s: float = 0.0,
) -> list[float]:
    """Advance the plant by one control period with classical RK4 (ALGORITHMS.md sec. 5).

    Parameters
    ----------
    state : sequence of 4 floats
        ``[x, xd, th, thd]`` at ``t_start_s`` [m, m/s, rad, rad/s].
    u_nm : float
        Wheel torque, held over the period (ZOH) [N m].
    period_s : float
        Period ``T`` [s], > 0.
    substeps : int
        Number of RK4 steps of length ``h = T / substeps``, >= 1.
    p : PlantParams
        Plant.
    push : PushSpec
        Push force [N], evaluated at each RK4 stage time (``t_i``, ``t_i + h/2``,
        ``t_i + h/2``, ``t_i + h`` with ``t_i = t_start_s + i h``).
    t_start_s : float
        Absolute time at the start of the period [s], used only to evaluate ``push``.

    Returns
    -------
    list of 4 floats
        State at ``t_start_s + T``.

    Notes
    -----
    One substep is ``y + (h/6) (k1 + 2 k2 + 2 k3 + k4)``, with the stage states
    ``y + (h/2) k1``, ``y + (h/2) k2``, ``y + h k3``, component by component.
    """
    if substeps < 1:
        raise ValueError(f"substeps must be >= 1, got {substeps}")
    if not period_s > 0.0:
        raise ValueError(f"period_s must be > 0, got {period_s}")
    h = period_s / substeps
    half = 0.5 * h
    sixth = h / 6.0
    y = [float(v) for v in state]
    for i in range(substeps):
        t = t_start_s + i * h
        f_mid = _push_force(push, t + half)
        k1 = rhs(y, u_nm, _push_force(push, t), p)
        k2 = rhs([y[j] + half * k1[j] for j in range(4)], u_nm, f_mid, p)
        k3 = rhs([y[j] + half * k2[j] for j in range(4)], u_nm, f_mid, p)
        k4 = rhs([y[j] + h * k3[j] for j in range(4)], u_nm, _push_force(push, t + h), p)
        y = [y[j] + sixth * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j]) for j in range(4)]
    return y


def simulate_closed_loop(
    controller: OracleController,
    plant_params: PlantParams,
    x0: Sequence[float],
    period_s: float,
    substeps: int,
    n_ticks: int,
    x_ref: Sequence[float] = (0.0, 0.0, 0.0, 0.0),
    gamma_c: float = 0.0,
    push: PushSpec = None,
) -> dict[str, list]:
    """Closed-loop SIL with ideal sensors and an ideal torque actuator.

    Per tick ``k``: ``t = k T``; ``(u, u0, u1, sigma) = controller.step(state, x_ref,
    gamma_c)``; record ``t``, ``state`` (before integrating) and the outputs; then
    ``state = rk4_tick(state, u, T, substeps, plant_params, push, t)``.

    Parameters
    ----------
    controller : OracleController
        Controller; it is used as given (call ``reset()`` first for a fresh run).
    plant_params : PlantParams
        Plant.
    x0 : sequence of 4 floats
        Initial state [m, m/s, rad, rad/s].
    period_s : float
        Control period ``T`` [s].
    substeps : int
        RK4 substeps per period.
    n_ticks : int
        Number of control ticks.
    x_ref : sequence of 4 floats
        Constant reference state [m, m/s, rad, rad/s].
    gamma_c : float
        Constant compensation torque [N m].
    push : PushSpec
        Optional push force [N] on the body (see :data:`PushSpec`).

    Returns
    -------
    dict
        ``"time"`` [s] (n_ticks), ``"states"`` (n_ticks lists of 4), ``"u"``, ``"u0"``,
        ``"u1"`` [N m] and ``"sigma"`` [sigma units], plus ``"final_state"`` (the state
        after the last tick).
    """
    state = [float(v) for v in x0]
    reference = [float(v) for v in x_ref]
    record: dict[str, list] = {
        "time": [],
        "states": [],
        "u": [],
        "u0": [],
        "u1": [],
        "sigma": [],
    }
    for k in range(n_ticks):
        t = k * period_s
        u, u0, u1, sigma = controller.step(state, reference, gamma_c)
        record["time"].append(t)
        record["states"].append(list(state))
        record["u"].append(u)
        record["u0"].append(u0)
        record["u1"].append(u1)
        record["sigma"].append(sigma)
        state = rk4_tick(state, u, period_s, substeps, plant_params, push, t)
    record["final_state"] = state
    return record


# ----------------------------------------------------------------------------------------
# yaw and the two wheels (ALGORITHMS.md section 4.1), written per wheel from the equations


@dataclass(frozen=True)
class YawParams:
    """The yaw side of the true plant.

    Parameters
    ----------
    wheel_base_m : float
        ``W``, the distance between the wheels' contact points [m].
    yaw_inertia_kgm2 : float
        ``J`` about the vertical axis through the axle centre [kg m^2].
    yaw_friction_nms_per_rad : float
        ``c_psi`` [N m s/rad].
    radius_scale : tuple of 2 floats
        ``(k_L, k_R)``: each wheel's radius is ``r k_i``.
    """

    # the spec's default robot, written here from docs/MODEL.md section 12 (not imported)
    wheel_base_m: float = 0.2
    yaw_inertia_kgm2: float = 0.03
    yaw_friction_nms_per_rad: float = 0.02
    radius_scale: tuple[float, float] = (1.0, 1.0)

    @classmethod
    def from_config(cls, config: Mapping[str, Any]) -> YawParams:
        """The yaw side of a resolved scenario's true plant."""
        p = config["plant"]
        return cls(
            float(p["wheel_base_m"]),
            float(p["yaw_inertia_kgm2"]),
            float(p["yaw_friction_nms_per_rad"]),
            (float(p["wheel_radius_scale"][0]), float(p["wheel_radius_scale"][1])),
        )


@dataclass(frozen=True)
class WheelInput:
    """What the two drives give over a tick, wheel by wheel: torque at zero speed [N m] and
    back-EMF damping [N m s/rad] of the left and the right wheel."""

    torque_left_nm: float = 0.0
    torque_right_nm: float = 0.0
    damping_left_nms_per_rad: float = 0.0
    damping_right_nms_per_rad: float = 0.0


def rhs_yaw(
    state: Sequence[float], wheels: WheelInput, push_force_n: float, p: PlantParams, y: YawParams
) -> list[float]:
    """Time derivative of ``[x, xd, th, thd, psi, psid, X, Y]`` (ALGORITHMS.md sections 4,
    4.1): each wheel's speed relative to the body, the torque it delivers, the generalised
    forces of the two wheels on ``x``, ``theta`` and ``psi``, equations (1), (2) with them, the
    yaw equation and the world kinematics.

    Units: [m, m/s, rad, rad/s, rad, rad/s, m, m] in, their rates out.
    """
    x, xd, th, thd, psi, psid = (float(v) for v in state[:6])
    r = p.wheel_radius_m
    r_left = r * y.radius_scale[0]
    r_right = r * y.radius_scale[1]
    half_base = 0.5 * y.wheel_base_m
    # the left wheel's contact point runs at xd - (W/2) psid, the right one's at xd + (W/2) psid
    rel_left = (xd - half_base * psid) / r_left - thd
    rel_right = (xd + half_base * psid) / r_right - thd
    tau_left = wheels.torque_left_nm - wheels.damping_left_nms_per_rad * rel_left
    tau_right = wheels.torque_right_nm - wheels.damping_right_nms_per_rad * rel_right
    total = tau_left + tau_right
    force_x = tau_left / r_left + tau_right / r_right
    yaw_torque = half_base * (tau_right / r_right - tau_left / r_left)
    # equations (1), (2) take force_x for u / r and total for u
    tc, fc, a, b_cos, c, h1, h2 = _coulomb(
        [x, xd, th, thd], total, push_force_n, p, extra_force_n=force_x - total / r
    )
    r1 = h1 + tc / r - fc
    r2 = h2 - tc
    det = a * c - b_cos * b_cos
    xdd = (c * r1 - b_cos * r2) / det
    thdd = (a * r2 - b_cos * r1) / det
    psidd = (yaw_torque - y.yaw_friction_nms_per_rad * psid) / y.yaw_inertia_kgm2
    return [xd, xdd, thd, thdd, psid, psidd, xd * math.cos(psi), xd * math.sin(psi)]


def rk4_tick_yaw(
    state: Sequence[float],
    wheels: WheelInput,
    period_s: float,
    substeps: int,
    p: PlantParams,
    y: YawParams,
) -> list[float]:
    """One control period of :func:`rhs_yaw` with classical RK4 (ALGORITHMS.md section 5),
    the input held; ``state`` is ``[x, xd, th, thd, psi, psid, X, Y]``."""
    if substeps < 1 or not period_s > 0.0:
        raise ValueError("substeps must be >= 1 and period_s > 0")
    h = period_s / substeps
    n = len(state)
    s = [float(v) for v in state]
    for _ in range(substeps):
        k1 = rhs_yaw(s, wheels, 0.0, p, y)
        k2 = rhs_yaw([s[j] + 0.5 * h * k1[j] for j in range(n)], wheels, 0.0, p, y)
        k3 = rhs_yaw([s[j] + 0.5 * h * k2[j] for j in range(n)], wheels, 0.0, p, y)
        k4 = rhs_yaw([s[j] + h * k3[j] for j in range(n)], wheels, 0.0, p, y)
        s = [s[j] + (h / 6.0) * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j]) for j in range(n)]
    return s


def simulate_closed_loop_yaw(
    controller: OracleController,
    yaw_gains: Sequence[float],
    plant_params: PlantParams,
    yaw_params: YawParams,
    x0: Sequence[float],
    heading0: Sequence[float],
    period_s: float,
    substeps: int,
    n_ticks: int,
    heading_ref: Callable[[float], float],
    torque_scale: tuple[float, float] = (1.0, 1.0),
) -> dict[str, list]:
    """Closed loop with ideal sensors and the ideal torque actuator, pitch and yaw.

    Per tick ``k`` (``t = k T``): ``u`` from ``controller.step(state, 0, 0)``; the yaw law
    ``yaw = -(k_psi (psi - heading_ref(t)) + k_r psid)`` (ALGORITHMS.md section 6 without a live
    setpoint, so without feedforward); each wheel's torque ``k_i (u -+ yaw) / 2``
    (``torque_scale``); then one :func:`rk4_tick_yaw`.

    Returns
    -------
    dict
        ``"states"`` (n_ticks lists of 8: ``[x, xd, th, thd, psi, psid, X, Y]`` before each
        tick), ``"u"``, ``"yaw"`` [N m].
    """
    state = [float(v) for v in x0] + [float(heading0[0]), float(heading0[1]), 0.0, 0.0]
    out: dict[str, list] = {"states": [], "u": [], "yaw": []}
    k_psi, k_r = float(yaw_gains[0]), float(yaw_gains[1])
    for k in range(n_ticks):
        t = k * period_s
        u = controller.step(state[:4], (0.0, 0.0, 0.0, 0.0), 0.0)[0]
        yaw = -(k_psi * (state[4] - heading_ref(t)) + k_r * state[5])
        out["states"].append(list(state))
        out["u"].append(u)
        out["yaw"].append(yaw)
        wheels = WheelInput(
            torque_left_nm=torque_scale[0] * (0.5 * (u - yaw)),
            torque_right_nm=torque_scale[1] * (0.5 * (u + yaw)),
        )
        state = rk4_tick_yaw(state, wheels, period_s, substeps, plant_params, yaw_params)
    return out

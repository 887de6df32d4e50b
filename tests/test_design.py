"""Tests for twmr.design against independent oracles.

Oracles: the numbers printed in the paper / spec (docs/MODEL.md),
python-control, scipy.signal, a Taylor series, closed forms computed by hand here
from the printed numbers, and a numerical Jacobian of the SIL oracle's plant (tests/oracle).
"""

from __future__ import annotations

import math

import control
import numpy as np
import pytest
import scipy.signal
from oracle.sil_oracle import PlantParams, rhs
from twmr import design
from twmr.design import DesignError, RobotModel, UnstableGainsError

PAPER_Q_DIAGONAL = (50.0, 0.1, 500.0, 1.0)
PAPER_R = 1.0
PAPER_LQR_GAINS = (-7.0711, -9.6708, -27.0228, -2.8418)
EXPERIMENT_GAINS = (-10.0, -0.5, -35.0, -3.0)
PRINTED_A43_OVER_B4 = -1.2283


@pytest.fixture(scope="module")
def model() -> RobotModel:
    return RobotModel()


# ----------------------------------------------------------------------------------------
# model and linearisation


def test_default_model_gives_the_fitted_a(model: RobotModel) -> None:
    # spec section 3: a = 3.9322 kg [fit]
    assert model.a == pytest.approx(3.9322, abs=1e-12)
    assert model.b == pytest.approx(1.6 * 0.13, abs=1e-15)
    assert model.c == pytest.approx(0.027 + 1.6 * 0.13**2, abs=1e-15)


def test_linearization_matches_printed_numbers(model: RobotModel) -> None:
    a0, g0 = design.linearize(model)
    assert a0[1, 2] == pytest.approx(-2.5079, abs=5e-5)
    # the spec prints 47.4116 but the model gives 47.41167 (47.4117 rounded): the printed
    # value is truncated, so it is checked to within one unit of its last decimal
    assert a0[3, 2] == pytest.approx(47.4116, abs=1e-4)
    assert g0[1] == pytest.approx(5.2206, abs=5e-5)
    assert g0[3] == pytest.approx(-38.599, abs=5e-4)
    assert g0[0] == 0.0 and g0[2] == 0.0
    structure = np.array([[0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1], [0, 0, 1, 0]], dtype=bool)
    assert np.all(a0[~structure] == 0.0)
    assert a0[0, 1] == 1.0 and a0[2, 3] == 1.0


def _numerical_jacobian(params: PlantParams, step: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
    """Central-difference Jacobian of the oracle's rhs at the upright, u = 0."""
    upright = [0.0, 0.0, 0.0, 0.0]
    jac_state = np.zeros((4, 4))
    for j in range(4):
        plus = list(upright)
        minus = list(upright)
        plus[j] += step
        minus[j] -= step
        jac_state[:, j] = (
            np.array(rhs(plus, 0.0, 0.0, params)) - np.array(rhs(minus, 0.0, 0.0, params))
        ) / (2.0 * step)
    jac_input = (
        np.array(rhs(upright, step, 0.0, params)) - np.array(rhs(upright, -step, 0.0, params))
    ) / (2.0 * step)
    return jac_state, jac_input


@pytest.mark.parametrize(
    "overrides",
    [
        {},
        {"body_mass_kg": 2.0, "com_height_m": 0.18},
        {"wheel_radius_m": 0.05, "body_inertia_kgm2": 0.05, "wheel_inertia_kgm2": 0.01},
    ],
)
def test_linearization_equals_numerical_jacobian_of_plant(overrides: dict[str, float]) -> None:
    model = RobotModel.from_mapping(overrides)
    # no friction, flat ground, and no stick band so the rhs is the smooth (1), (2)
    params = PlantParams.from_model(model, stick_band=0.0)
    a0, g0 = design.linearize(model)
    jac_state, jac_input = _numerical_jacobian(params)
    np.testing.assert_allclose(jac_state, a0, rtol=0.0, atol=1e-6)
    np.testing.assert_allclose(jac_input, g0, rtol=0.0, atol=1e-6)


# ----------------------------------------------------------------------------------------
# discretisation


@pytest.mark.parametrize("period_s", [0.001, 0.005, 0.02])
def test_discretize_matches_scipy_zoh(model: RobotModel, period_s: float) -> None:
    a0, g0 = design.linearize(model)
    phi, gamma = design.discretize(a0, g0, period_s)
    phi_oracle, gamma_oracle, *_ = scipy.signal.cont2discrete(
        (a0, g0[:, None], np.eye(4), np.zeros((4, 1))), period_s, method="zoh"
    )
    np.testing.assert_allclose(phi, phi_oracle, rtol=0.0, atol=1e-12)
    np.testing.assert_allclose(gamma, gamma_oracle.ravel(), rtol=0.0, atol=1e-12)


def _taylor_phi_gamma(a0: np.ndarray, g0: np.ndarray, period_s: float, terms: int = 40):
    """Phi = sum (A T)^n / n!, Gamma = sum A^n T^(n+1) / (n+1)! g0."""
    phi = np.zeros_like(a0)
    integral = np.zeros_like(a0)
    power = np.eye(4)
    for n in range(terms):
        phi += power * period_s**n / math.factorial(n)
        integral += power * period_s ** (n + 1) / math.factorial(n + 1)
        power = power @ a0
    return phi, integral @ g0


@pytest.mark.parametrize("period_s", [0.001, 0.01, 0.02])
def test_discretize_matches_taylor_series(model: RobotModel, period_s: float) -> None:
    a0, g0 = design.linearize(model)
    phi, gamma = design.discretize(a0, g0, period_s)
    phi_series, gamma_series = _taylor_phi_gamma(a0, g0, period_s)
    np.testing.assert_allclose(phi, phi_series, rtol=0.0, atol=1e-12)
    np.testing.assert_allclose(gamma, gamma_series, rtol=0.0, atol=1e-12)


@pytest.mark.parametrize("period_s", [0.0, -0.01, math.nan, math.inf])
def test_discretize_refuses_bad_period(model: RobotModel, period_s: float) -> None:
    a0, g0 = design.linearize(model)
    with pytest.raises(DesignError, match="period_s"):
        design.discretize(a0, g0, period_s)


def test_discretize_refuses_mismatched_shapes(model: RobotModel) -> None:
    a0, g0 = design.linearize(model)
    with pytest.raises(DesignError, match="g0"):
        design.discretize(a0, g0[:3], 0.01)
    with pytest.raises(DesignError, match="a0"):
        design.discretize(a0[:3], g0, 0.01)


# ----------------------------------------------------------------------------------------
# LQR and poles


def test_lqr_reproduces_paper_gains(model: RobotModel) -> None:
    result = design.lqr(model, PAPER_Q_DIAGONAL, PAPER_R)
    np.testing.assert_allclose(result.gains, PAPER_LQR_GAINS, rtol=0.0, atol=5e-5)


def test_lqr_matches_python_control(model: RobotModel) -> None:
    a0, g0 = design.linearize(model)
    q_matrix = np.diag(PAPER_Q_DIAGONAL)
    gains_oracle, riccati_oracle, poles_oracle = control.lqr(a0, g0[:, None], q_matrix, PAPER_R)
    result = design.lqr(model, q_matrix, PAPER_R)
    np.testing.assert_allclose(result.gains, np.ravel(gains_oracle), rtol=0.0, atol=1e-9)
    np.testing.assert_allclose(result.riccati, riccati_oracle, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(
        np.sort_complex(result.poles), np.sort_complex(poles_oracle), rtol=0.0, atol=1e-8
    )
    np.testing.assert_array_equal(result.q, q_matrix)
    assert result.r == PAPER_R


def test_lqr_diagonal_and_matrix_weights_agree(model: RobotModel) -> None:
    from_diagonal = design.lqr(model, PAPER_Q_DIAGONAL, PAPER_R)
    from_matrix = design.lqr(model, np.diag(PAPER_Q_DIAGONAL), PAPER_R)
    np.testing.assert_array_equal(from_diagonal.gains, from_matrix.gains)


def test_lqr_result_is_read_only(model: RobotModel) -> None:
    result = design.lqr(model, PAPER_Q_DIAGONAL, PAPER_R)
    with pytest.raises(ValueError):
        result.gains[0] = 0.0


def test_closed_loop_poles_match_spec(model: RobotModel) -> None:
    poles = design.closed_loop_poles(model, PAPER_LQR_GAINS)
    expected = np.array([-28.80 - 5.98j, -28.80 + 5.98j, -0.80 - 0.77j, -0.80 + 0.77j])
    np.testing.assert_allclose(np.sort_complex(poles), np.sort_complex(expected), atol=0.01)
    lqr_poles = design.lqr(model, PAPER_Q_DIAGONAL, PAPER_R).poles
    np.testing.assert_allclose(np.sort_complex(lqr_poles), np.sort_complex(expected), atol=0.01)


def test_check_hurwitz_returns_poles_for_stable_gains(model: RobotModel) -> None:
    poles = design.check_hurwitz(model, PAPER_LQR_GAINS)
    assert np.all(poles.real < 0.0)


def test_check_hurwitz_refuses_experimental_gains(model: RobotModel) -> None:
    # spec section 10: the experimental gains leave poles at +0.024 +- 1.095j
    with pytest.raises(UnstableGainsError) as caught:
        design.check_hurwitz(model, EXPERIMENT_GAINS)
    error = caught.value
    assert isinstance(error, DesignError)
    unstable = error.poles[error.poles.real >= 0.0]
    np.testing.assert_allclose(
        np.sort_complex(unstable), [0.024 - 1.095j, 0.024 + 1.095j], atol=1e-3
    )
    message = str(error)
    assert "0.024" in message and "+1.095" in message and "-1.095" in message
    for pole in error.poles:
        assert f"{pole.real:+.6g}" in message


# ----------------------------------------------------------------------------------------
# bad inputs


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("body_mass_kg", -1.6),
        ("com_height_m", 0.0),
        ("wheel_radius_m", math.nan),
        ("body_inertia_kgm2", math.inf),
        ("wheel_mass_kg", "2.0"),
        ("wheel_inertia_kgm2", None),
        ("gravity_mps2", True),
    ],
)
def test_model_refuses_bad_parameter(field: str, value: object) -> None:
    with pytest.raises(DesignError, match=f"{field} must be a finite number > 0"):
        RobotModel(**{field: value})


def test_from_mapping_rejects_unknown_keys_and_lists_allowed() -> None:
    with pytest.raises(DesignError) as caught:
        RobotModel.from_mapping({"body_mass_kg": 2.0, "mass": 1.0})
    message = str(caught.value)
    assert "mass" in message
    for name in RobotModel.field_names():
        assert name in message


def test_from_mapping_overrides_and_keeps_defaults() -> None:
    model = RobotModel.from_mapping({"body_mass_kg": 2.0, "com_height_m": 0.18})
    assert model.body_mass_kg == 2.0 and model.com_height_m == 0.18
    assert model.wheel_radius_m == RobotModel().wheel_radius_m


@pytest.mark.parametrize(
    "q",
    [
        np.ones(3),
        np.ones((3, 3)),
        np.ones((4, 4, 1)),
        [50.0, 0.1, math.nan, 1.0],
        [50.0, 0.1, -500.0, 1.0],
        np.array([[1.0, 2.0, 0, 0], [0, 1.0, 0, 0], [0, 0, 1.0, 0], [0, 0, 0, 1.0]]),
        "diag",
    ],
    ids=["len3", "3x3", "3d", "nan", "indefinite", "asymmetric", "string"],
)
def test_lqr_refuses_bad_q(model: RobotModel, q: object) -> None:
    with pytest.raises(DesignError, match="q must"):
        design.lqr(model, q, 1.0)


@pytest.mark.parametrize("r", [0.0, -1.0, math.nan, math.inf])
def test_lqr_refuses_bad_r(model: RobotModel, r: float) -> None:
    with pytest.raises(DesignError, match="r must be a finite number > 0"):
        design.lqr(model, PAPER_Q_DIAGONAL, r)


def test_check_hurwitz_refuses_a_pole_at_the_origin(model: RobotModel) -> None:
    # det(A0 - g0 k^T) is proportional to k1 (the position gain): with k1 = 0 one pole sits
    # exactly at the origin, whichever sign rounding gives it
    with pytest.raises(UnstableGainsError):
        design.check_hurwitz(model, (0.0, *PAPER_LQR_GAINS[1:]))


def test_lqr_refuses_undetectable_weight(model: RobotModel) -> None:
    # Q = 0: the double integrator in x is invisible in the cost, so the Riccati
    # solution cannot stabilise it; either the solver or check_hurwitz must refuse
    with pytest.raises(DesignError):
        design.lqr(model, np.zeros(4), 1.0)


@pytest.mark.parametrize("gains", [[1.0, 2.0, 3.0], [1.0, 2.0, math.nan, 4.0]])
def test_poles_refuse_bad_gains(model: RobotModel, gains: list[float]) -> None:
    with pytest.raises(DesignError, match="gains"):
        design.closed_loop_poles(model, gains)


# ----------------------------------------------------------------------------------------
# switching gain and lean compensation


def test_unmatched_factor(model: RobotModel) -> None:
    assert round(design.unmatched_factor(model), 4) == 0.0318
    b, a, r = 1.6 * 0.13, 3.9322, 0.08
    assert design.unmatched_factor(model) == pytest.approx(b * r / (b + a * r), rel=1e-12)


def test_a43_over_b4_matches_linear_model_and_print(model: RobotModel) -> None:
    a0, g0 = design.linearize(model)
    assert round(design.a43_over_b4(model), 4) == PRINTED_A43_OVER_B4
    assert design.a43_over_b4(model) == pytest.approx(a0[3, 2] / g0[3], rel=1e-12)


def test_switching_gain_matched_case(model: RobotModel) -> None:
    # spec section 6: rho = 0.1 + 0.2 |x4| + 0.3
    gain = design.switching_gain(model, 0.2, 0.3)
    assert gain.rho0 == pytest.approx(0.4, abs=1e-15)
    assert gain.rho_x2 == 0.0
    assert gain.rho_x4 == 0.2
    assert gain.value(xdot_mps=-0.7, thetadot_radps=-2.0) == pytest.approx(0.1 + 0.4 + 0.3)


def test_switching_gain_with_ground_friction(model: RobotModel) -> None:
    # spec section 6: rho = 0.1 + 0.2|x4| + 0.3 + 0.0318 (0.5|x2| + 1)
    gain = design.switching_gain(
        model, 0.2, 0.3, margin_nm=0.1, ground_viscous_ns_per_m=0.5, ground_coulomb_n=1.0
    )
    factor = design.unmatched_factor(model)
    assert gain.rho0 == pytest.approx(0.1 + 0.3 + factor * 1.0, abs=1e-15)
    assert gain.rho_x2 == pytest.approx(factor * 0.5, abs=1e-15)
    assert gain.rho_x4 == 0.2
    xdot, thetadot = 0.3, -1.5
    printed = 0.1 + 0.2 * abs(thetadot) + 0.3 + 0.0318 * (0.5 * abs(xdot) + 1.0)
    # the printed factor 0.0318 is rounded to 4 decimals: allow 0.5e-4 per unit multiplier
    assert gain.value(xdot, thetadot) == pytest.approx(
        printed, abs=0.5e-4 * (0.5 * abs(xdot) + 1.0)
    )


@pytest.mark.parametrize(
    "kwargs",
    [
        {"joint_viscous_nms_per_rad": -0.2},
        {"joint_coulomb_nm": -0.3},
        {"margin_nm": -0.1},
        {"ground_viscous_ns_per_m": -0.5},
        {"ground_coulomb_n": math.nan},
    ],
)
def test_switching_gain_refuses_negative_inputs(
    model: RobotModel, kwargs: dict[str, float]
) -> None:
    arguments = {"joint_viscous_nms_per_rad": 0.2, "joint_coulomb_nm": 0.3, **kwargs}
    (name,) = kwargs
    with pytest.raises(DesignError, match=name):
        design.switching_gain(model, **arguments)


def test_theta_r_travel(model: RobotModel) -> None:
    theta_r = design.theta_r_travel(model, 0.1, 0.5, 1.0)
    # paper: theta = 0.041 rad while travelling at 0.1 m/s
    assert round(theta_r, 3) == 0.041
    assert round(theta_r, 4) == 0.0412
    by_hand = math.asin(0.08 * (0.5 * 0.1 + 1.0) / (1.6 * 9.81 * 0.13))
    assert theta_r == pytest.approx(by_hand, rel=1e-12)
    assert design.theta_r_travel(model, -0.1, 0.5, 1.0) == pytest.approx(-theta_r)
    assert design.theta_r_travel(model, 0.0, 0.5, 1.0) == 0.0


def test_theta_r_travel_refuses_unbalanceable_friction(model: RobotModel) -> None:
    # r f / (m_p g l) >= 1 once f >= 1.6 * 9.81 * 0.13 / 0.08 = 25.5 N
    with pytest.raises(DesignError, match="< 1"):
        design.theta_r_travel(model, 0.1, 0.0, 26.0)


def test_gamma_c_travel(model: RobotModel) -> None:
    theta_r = 0.0412
    assert design.gamma_c_travel(model, theta_r) == pytest.approx(
        -PRINTED_A43_OVER_B4 * theta_r, abs=1e-6
    )


def test_gamma_c_equilibrium_for_s8(model: RobotModel) -> None:
    # paper S8: theta_e = 0.1 rad with k = [-10, -0.5, -35, -3]; spec: gamma_c = -3.38
    by_hand = (EXPERIMENT_GAINS[2] - PRINTED_A43_OVER_B4) * 0.1
    gamma_c = design.gamma_c_equilibrium(model, EXPERIMENT_GAINS, 0.1)
    assert gamma_c == pytest.approx(by_hand, abs=1e-5)
    assert round(gamma_c, 2) == -3.38


def test_position_error_per_lean(model: RobotModel) -> None:
    ratio = design.position_error_per_lean(model, PAPER_LQR_GAINS)
    assert round(ratio, 3) == -3.648
    by_hand = (PRINTED_A43_OVER_B4 - PAPER_LQR_GAINS[2]) / PAPER_LQR_GAINS[0]
    assert ratio == pytest.approx(by_hand, abs=1e-4)


def test_gamma_c_removes_position_error_consistently(model: RobotModel) -> None:
    # spec section 7: gamma_c = -k1 e1, with e1 = ratio * theta_e
    gains = design.lqr(model, PAPER_Q_DIAGONAL, PAPER_R).gains
    theta_e = 0.1
    e1 = design.position_error_per_lean(model, gains) * theta_e
    gamma_c = design.gamma_c_equilibrium(model, gains, theta_e)
    assert gamma_c == pytest.approx(-gains[0] * e1, rel=1e-12)


def test_the_remembered_riccati_solution_is_scipys_and_follows_its_inputs() -> None:
    """``design.solve_care`` answers equal inputs from memory: the answer is scipy's own, read
    only, and any change to the inputs (here the weight) gives scipy's answer for those."""
    import scipy.linalg

    a0, g0 = design.linearize(RobotModel())
    q = np.diag([1.0, 2.0, 30.0, 4.0])
    want = scipy.linalg.solve_continuous_are(a0, g0[:, None], q, np.array([[0.5]]))
    first = design.solve_care(a0, g0[:, None], q, 0.5)
    again = design.solve_care(a0.copy(), g0[:, None].copy(), q.copy(), 0.5)
    assert np.array_equal(first, want) and again is first
    assert not first.flags.writeable
    q2 = q.copy()
    q2[2, 2] = 31.0
    other = design.solve_care(a0, g0[:, None], q2, 0.5)
    want2 = scipy.linalg.solve_continuous_are(a0, g0[:, None], q2, np.array([[0.5]]))
    assert np.array_equal(other, want2) and not np.array_equal(other, first)
    # and the designs built on it are python-control's
    k, _, _ = control.lqr(a0, g0[:, None], q2, np.array([[0.5]]))
    assert np.allclose(design.lqr(RobotModel(), q2, 0.5).gains, np.ravel(k), rtol=1e-9)

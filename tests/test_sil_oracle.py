"""Tests of the SIL oracle (tests/oracle/sil_oracle.py): the pure-Python controller and plant.

Oracles: the formulas of docs/ALGORITHMS.md evaluated independently here (numpy),
scipy's matrix exponential of the linear model, hand derivations from equations (1),
(2), and RK4's known convergence order.
"""

from __future__ import annotations

import ast
import importlib.util
import itertools
import math
import os
import pkgutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg
from hypothesis import given, settings
from hypothesis import strategies as st
from oracle.sil_oracle import (
    OracleController,
    PlantParams,
    coulomb_parts,
    rhs,
    rk4_tick,
    simulate_closed_loop,
)
from twmr import design

PAPER_GAINS = (-7.0711, -9.6708, -27.0228, -2.8418)
PITCH_RATE_PROJECTION = (0.0, 0.0, 0.0, 1.0)
PERIOD_S = 0.005
MODEL = design.RobotModel()
A0, G0 = design.linearize(MODEL)
PHI, GAMMA = design.discretize(A0, G0, PERIOD_S)

finite = st.floats(min_value=-2.0, max_value=2.0, allow_nan=False)
state_strategy = st.lists(finite, min_size=4, max_size=4)


def _ismc(
    switching: str = "sign", eps: float = 1.0, s: tuple[float, ...] = PITCH_RATE_PROJECTION
) -> OracleController:
    return OracleController.from_model(
        MODEL,
        PERIOD_S,
        PAPER_GAINS,
        s,
        mode="ismc",
        rho0=0.4,
        rho_x2=0.05,
        rho_x4=0.2,
        switching=switching,
        eps=eps,
    )


# ----------------------------------------------------------------------------------------
# controller


def test_from_model_precomputes_p_q_sg() -> None:
    s = np.array([0.3, -0.2, 1.5, 0.05])
    controller = _ismc(s=tuple(s))
    np.testing.assert_allclose(controller.p, s @ (PHI - np.eye(4)), rtol=0.0, atol=1e-15)
    assert controller.q == pytest.approx(float(s @ GAMMA), abs=1e-15)
    assert controller.sg == pytest.approx(float(s @ G0), abs=1e-14)
    assert all(type(v) is float for v in (*controller.p, controller.q, controller.sg))


@settings(max_examples=50, deadline=None)
@given(x=state_strategy, x_ref=state_strategy, gamma_c=finite)
def test_lqr_mode_is_exactly_the_nominal_law(
    x: list[float], x_ref: list[float], gamma_c: float
) -> None:
    controller = OracleController.from_model(
        MODEL, PERIOD_S, PAPER_GAINS, PITCH_RATE_PROJECTION, mode="lqr"
    )
    for _ in range(3):  # the integral advances, but must not leak into u in LQR mode
        u, u0, u1, _sigma = controller.step(x, x_ref, gamma_c)
        k = PAPER_GAINS
        expected = (
            -(
                k[0] * (x[0] - x_ref[0])
                + k[1] * (x[1] - x_ref[1])
                + k[2] * (x[2] - x_ref[2])
                + k[3] * (x[3] - x_ref[3])
            )
            + gamma_c
        )
        assert u0 == expected
        assert u1 == 0.0
        assert u == u0
        assert u0 == pytest.approx(
            -np.dot(k, np.subtract(x, x_ref)) + gamma_c, rel=1e-12, abs=1e-12
        )


@settings(max_examples=50, deadline=None)
@given(x=state_strategy, switching=st.sampled_from(["sign", "sat", "tanh"]))
def test_ismc_sigma_is_zero_at_first_step(x: list[float], switching: str) -> None:
    controller = _ismc(switching=switching, eps=0.01)
    u, u0, u1, sigma = controller.step(x, [0.0] * 4, 0.0)
    assert sigma == 0.0
    assert u1 == 0.0  # sgn(0) = sat(0) = tanh(0) = 0
    assert u == u0


def test_sigma_follows_zoh_integral_over_many_steps() -> None:
    """sigma_k = s (x_k - x_0) - sum_{j<k} s[(Phi - I) x_j + Gamma u0_j] (spec section 6)."""
    s = np.array([0.1, 0.2, 0.5, 1.0])
    controller = _ismc(s=tuple(s))
    rng = np.random.default_rng(7)
    states = rng.normal(scale=0.2, size=(25, 4))
    integral = 0.0
    for x in states:
        _u, u0, _u1, sigma = controller.step(list(x), [0.0] * 4, 0.1)
        assert sigma == pytest.approx(float(s @ (x - states[0])) - integral, abs=1e-12)
        integral += float(s @ ((PHI - np.eye(4)) @ x) + (s @ GAMMA) * u0)


def _second_step_with_pitch_rate_jump(
    controller: OracleController, jump_radps: float
) -> tuple[float, float, float, float]:
    """Step at rest, then at a state whose pitch rate jumped by ``jump_radps``."""
    controller.step([0.0, 0.0, 0.0, 0.0], [0.0] * 4, 0.0)
    # at rest u0 = 0 and (Phi - I) 0 = 0: the integral stays 0, so sigma = jump
    return controller.step([0.0, 0.3, 0.0, jump_radps], [0.0] * 4, 0.0)


def test_sign_switching_direction_for_pitch_rate_projection() -> None:
    # s = [0,0,0,1]: sg = g0[3] = -(a + b/r)/D < 0, so z = sgn(sg) sigma = -sigma and
    # u1 = -rho sgn(z) = +rho whenever sigma > 0 (a positive torque pitches the body back).
    assert G0[3] < 0.0
    for jump, expected_sign in ((0.5, 1.0), (-0.5, -1.0)):
        u, u0, u1, sigma = _second_step_with_pitch_rate_jump(_ismc(), jump)
        assert sigma == jump
        rho = 0.4 + 0.05 * 0.3 + 0.2 * abs(jump)
        assert u1 == expected_sign * rho
        assert u == u0 + u1


def test_sat_switching_is_linear_inside_and_saturates_outside() -> None:
    eps = 0.2
    rho = 0.4 + 0.05 * 0.3 + 0.2 * 0.1
    _u, _u0, u1_inside, sigma = _second_step_with_pitch_rate_jump(_ismc("sat", eps), 0.1)
    assert u1_inside == pytest.approx(-rho * (-sigma / eps), rel=1e-15)
    for jump in (0.5, 50.0):
        _u, _u0, u1, _sigma = _second_step_with_pitch_rate_jump(_ismc("sat", eps), jump)
        assert u1 == 0.4 + 0.05 * 0.3 + 0.2 * jump


def test_tanh_switching_limits() -> None:
    eps = 0.2
    _u, _u0, u1, sigma = _second_step_with_pitch_rate_jump(_ismc("tanh", eps), 0.1)
    rho = 0.4 + 0.05 * 0.3 + 0.2 * 0.1
    assert u1 == pytest.approx(rho * math.tanh(sigma / eps), rel=1e-15)
    _u, _u0, u1_far, _sigma = _second_step_with_pitch_rate_jump(_ismc("tanh", 1e-3), 5.0)
    assert u1_far == pytest.approx(0.4 + 0.05 * 0.3 + 0.2 * 5.0, rel=1e-12)
    # small sigma: tanh(z/eps) ~ z/eps, the same as sat
    _u, _u0, u1_small, sigma = _second_step_with_pitch_rate_jump(_ismc("tanh", 10.0), 1e-4)
    rho_small = 0.4 + 0.05 * 0.3 + 0.2 * 1e-4
    assert u1_small == pytest.approx(rho_small * sigma / 10.0, rel=1e-8)


def test_reset_rezeroes_sigma_and_integral() -> None:
    rng = np.random.default_rng(3)
    states = [list(v) for v in rng.normal(scale=0.1, size=(10, 4))]
    used = _ismc()
    for x in states:
        used.step(x, [0.0] * 4, 0.0)
    assert used.integral != 0.0
    used.reset()
    fresh = _ismc()
    for x in reversed(states):
        assert used.step(x, [0.0] * 4, 0.2) == fresh.step(x, [0.0] * 4, 0.2)
    used.reset()
    assert used.step(states[4], [0.0] * 4, 0.0)[3] == 0.0


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"mode": "pid"}, "mode"),
        ({"switching": "sigmoid"}, "switching"),
        ({"eps": 0.0}, "eps"),
        ({"rho0": -0.1}, "rho0"),
        ({"gains": (1.0, 2.0, 3.0)}, "gains"),
        ({"p": (0.0, 0.0, math.nan, 0.0)}, "p"),
    ],
)
def test_controller_refuses_bad_configuration(overrides: dict, message: str) -> None:
    arguments = {
        "gains": PAPER_GAINS,
        "s": PITCH_RATE_PROJECTION,
        "mode": "ismc",
        "rho0": 0.4,
        "rho_x2": 0.0,
        "rho_x4": 0.2,
        "switching": "sign",
        "eps": 0.1,
        "p": (0.0, 0.0, 0.2, 0.0),
        "q": -0.2,
        "sg": -38.6,
        **overrides,
    }
    with pytest.raises(ValueError, match=message):
        OracleController(**arguments)


# ----------------------------------------------------------------------------------------
# plant


def _frictionless(**others: float) -> PlantParams:
    return PlantParams.from_model(MODEL, stick_band=0.0, **others)


def _mass_matrix(params: PlantParams, theta: float) -> np.ndarray:
    a = (
        params.wheel_mass_kg
        + params.body_mass_kg
        + params.wheel_inertia_kgm2 / (params.wheel_radius_m**2)
    )
    b = params.body_mass_kg * params.com_height_m
    c = params.body_inertia_kgm2 + params.body_mass_kg * params.com_height_m**2
    b_cos = b * math.cos(theta + params.slope_rad)
    return np.array([[a, b_cos], [b_cos, c]])


def test_upright_at_rest_stays_at_equilibrium() -> None:
    rough = PlantParams.from_model(
        MODEL,
        joint_viscous_nms_per_rad=0.2,
        joint_coulomb_nm=0.3,
        ground_viscous_ns_per_m=0.5,
        ground_coulomb_n=1.0,
    )
    for params in (_frictionless(), rough):
        state = [0.0, 0.0, 0.0, 0.0]
        for tick in range(50):
            state = rk4_tick(state, 0.0, PERIOD_S, 4, params, t_start_s=tick * PERIOD_S)
        assert state == [0.0, 0.0, 0.0, 0.0]


def _linear_minus_nonlinear(theta0_rad: float, duration_s: float = 0.05) -> float:
    x0 = np.array([0.0, 0.0, theta0_rad, 0.0])
    state = rk4_tick(list(x0), 0.0, duration_s, 200, _frictionless())
    linear = scipy.linalg.expm(A0 * duration_s) @ x0
    return float(np.max(np.abs(np.array(state) - linear)))


def test_small_angle_free_response_matches_linear_model() -> None:
    theta0 = 1e-3
    error = _linear_minus_nonlinear(theta0)
    # the model is odd in (th, thd): linearisation error is third order, ~ theta0^3
    assert error < 10.0 * theta0**3
    # and it really scales as theta0^3 (RK4 error at h = 2.5e-4 s is far below this)
    ratio = _linear_minus_nonlinear(2.0 * theta0) / error
    assert 7.0 < ratio < 9.0
    # not vacuous: over 0.05 s the response moves by much more than the error
    assert np.max(np.abs(scipy.linalg.expm(A0 * 0.05) @ [0, 0, theta0, 0] - [0, 0, theta0, 0])) > (
        1e3 * error
    )


def test_rk4_is_fourth_order() -> None:
    params = PlantParams.from_model(
        MODEL,
        slope_rad=0.05,
        joint_viscous_nms_per_rad=0.2,
        ground_viscous_ns_per_m=0.5,
        stick_band=0.0,
    )
    x0 = [0.1, -0.2, 0.3, 0.5]
    duration = 0.4
    fine = np.array(rk4_tick(x0, 0.5, duration, 1280, params))
    errors = [
        float(np.max(np.abs(np.array(rk4_tick(x0, 0.5, duration, n, params)) - fine)))
        for n in (20, 40, 80)
    ]
    for coarse, finer in itertools.pairwise(errors):
        assert 12.0 < coarse / finer < 20.0


def test_push_pulse_equals_callable_and_is_off_outside_window() -> None:
    params = _frictionless()
    x0 = [0.0, 0.0, 0.01, 0.0]
    pulse = (0.0123, 0.01, 3.0)

    def as_callable(t_s: float) -> float:
        return 3.0 if 0.0123 <= t_s < 0.0223 else 0.0

    state_pulse = list(x0)
    state_callable = list(x0)
    state_free = list(x0)
    for tick in range(10):
        t = tick * PERIOD_S
        state_pulse = rk4_tick(state_pulse, 0.0, PERIOD_S, 5, params, pulse, t)
        state_callable = rk4_tick(state_callable, 0.0, PERIOD_S, 5, params, as_callable, t)
        state_free = rk4_tick(state_free, 0.0, PERIOD_S, 5, params, None, t)
        if t + PERIOD_S <= pulse[0]:
            assert state_pulse == state_free
    assert state_pulse == state_callable
    assert state_pulse[1] > state_free[1]  # a +x push speeds the wheels towards +x


def test_push_enters_as_a_force_at_the_com() -> None:
    # equations (1), (2): F cos(phi) on the x equation, F l cos(th) on the theta equation
    params = _frictionless(slope_rad=0.1)
    state = [0.0, 0.3, 0.2, -0.4]
    force = 2.5
    with_push = np.array(rhs(state, 0.7, force, params))
    without = np.array(rhs(state, 0.7, 0.0, params))
    generalized = np.array(
        [force * math.cos(0.1), force * params.com_height_m * math.cos(state[2])]
    )
    delta = np.linalg.solve(_mass_matrix(params, state[2]), generalized)
    np.testing.assert_allclose(with_push[[1, 3]] - without[[1, 3]], delta, atol=1e-12)


def test_ground_coulomb_holds_wheels_under_small_torque() -> None:
    # Upright at rest, no joint friction, ground Coulomb level 1 N. Holding the wheels
    # (xdd = 0) under a torque u needs, from (2): thdd = -u / c, and from (1):
    # Fc = u / r - b thdd = u (1/r + b/c) = 0.33 N at u = 0.02 N m: below 1 N, so it sticks.
    torque = 0.02
    sticky = PlantParams.from_model(MODEL, ground_coulomb_n=1.0, stick_band=1e-3)
    b, c, r = MODEL.b, MODEL.c, MODEL.wheel_radius_m
    _tc, fc = coulomb_parts([0.0] * 4, torque, 0.0, sticky)
    assert fc == pytest.approx(torque * (1.0 / r + b / c), rel=1e-12)
    derivative = rhs([0.0] * 4, torque, 0.0, sticky)
    assert derivative[1] == pytest.approx(0.0, abs=1e-15)
    assert derivative[3] == pytest.approx(-torque / c, rel=1e-12)

    state = [0.0] * 4
    for tick in range(20):  # 0.1 s; the body tips back by only ~1.9e-3 rad
        state = rk4_tick(state, torque, PERIOD_S, 5, sticky, t_start_s=tick * PERIOD_S)
    assert abs(state[0]) < 1e-12 and abs(state[1]) < 1e-12
    # wheels held: (2) reduces to c thdd = b g sin(th) - u, i.e. for small th
    # th(t) = -(u / (b g)) (cosh(w t) - 1), w^2 = b g / c
    g = MODEL.gravity_mps2
    omega = math.sqrt(b * g / c)
    assert state[2] == pytest.approx(-(torque / (b * g)) * (math.cosh(omega * 0.1) - 1.0), rel=1e-4)

    # contrast: without ground Coulomb the same torque rolls the wheels measurably
    free = [0.0] * 4
    for tick in range(20):
        free = rk4_tick(free, torque, PERIOD_S, 5, _frictionless(), t_start_s=tick * PERIOD_S)
    assert free[0] > 1e-4


def test_ground_coulomb_slips_at_its_bound_under_large_torque() -> None:
    torque = 0.2  # needs u (1/r + b/c) = 3.27 N > 1 N
    params = PlantParams.from_model(MODEL, ground_coulomb_n=1.0, stick_band=1e-3)
    _tc, fc = coulomb_parts([0.0] * 4, torque, 0.0, params)
    assert fc == 1.0  # at the bound, with the sign of the required force
    acceleration = np.linalg.solve(
        _mass_matrix(params, 0.0), [torque / MODEL.wheel_radius_m - 1.0, -torque]
    )
    derivative = rhs([0.0] * 4, torque, 0.0, params)
    np.testing.assert_allclose([derivative[1], derivative[3]], acceleration, atol=1e-13)


def test_joint_coulomb_absorbs_small_motor_torque() -> None:
    # With the joint stuck the motor torque only loads the joint: Tc = -u, nothing moves.
    params = PlantParams.from_model(MODEL, joint_coulomb_nm=0.3, stick_band=1e-3)
    tc, fc = coulomb_parts([0.0] * 4, 0.1, 0.0, params)
    assert tc == pytest.approx(-0.1, rel=1e-12) and fc == 0.0
    derivative = rhs([0.0] * 4, 0.1, 0.0, params)
    assert derivative == pytest.approx([0.0, 0.0, 0.0, 0.0], abs=1e-14)


def test_slipping_elements_use_coulomb_level_times_sign() -> None:
    params = PlantParams.from_model(
        MODEL, joint_coulomb_nm=0.3, ground_coulomb_n=1.0, stick_band=1e-3
    )
    tc, fc = coulomb_parts([0.0, -0.2, 0.1, 0.5], 0.4, 0.0, params)
    assert (tc, fc) == (0.3, -1.0)


coulomb_case = st.fixed_dictionaries(
    {
        "xd": st.one_of(st.floats(-2e-3, 2e-3), st.floats(-1.0, 1.0)),
        "thd": st.one_of(st.floats(-2e-3, 2e-3), st.floats(-1.0, 1.0)),
        "th": st.floats(-0.5, 0.5),
        "u": st.floats(-1.0, 1.0),
        "push": st.floats(-2.0, 2.0),
        "cj_c": st.floats(0.0, 0.5),
        "cg_c": st.floats(0.0, 3.0),
        "slope": st.floats(-0.2, 0.2),
    }
)


@settings(max_examples=300, deadline=None)
@given(case=coulomb_case)
def test_karnopp_forces_are_consistent(case: dict[str, float]) -> None:
    band, relax = 1e-3, 0.01
    params = PlantParams.from_model(
        MODEL,
        slope_rad=case["slope"],
        joint_viscous_nms_per_rad=0.2,
        joint_coulomb_nm=case["cj_c"],
        ground_viscous_ns_per_m=0.5,
        ground_coulomb_n=case["cg_c"],
        stick_band=band,
        stick_relax_s=relax,
    )
    state = [0.0, case["xd"], case["th"], case["thd"]]
    tc, fc = coulomb_parts(state, case["u"], case["push"], params)
    derivative = rhs(state, case["u"], case["push"], params)
    xdd, thdd = derivative[1], derivative[3]

    # the accelerations solve equations (1), (2) with these Coulomb parts
    th, xd, thd, phi = case["th"], case["xd"], case["thd"], case["slope"]
    b, r, g = MODEL.b, MODEL.wheel_radius_m, MODEL.gravity_mps2
    total_mass = MODEL.wheel_mass_kg + MODEL.body_mass_kg
    joint_torque = case["u"] + 0.2 * thd + tc
    forcing = [
        b * math.sin(th + phi) * thd**2
        - total_mass * g * math.sin(phi)
        + joint_torque / r
        - 0.5 * xd
        - fc
        + case["push"] * math.cos(phi),
        b * g * math.sin(th) - joint_torque + case["push"] * MODEL.com_height_m * math.cos(th),
    ]
    expected = np.linalg.solve(_mass_matrix(params, th), forcing)
    np.testing.assert_allclose([xdd, thdd], expected, rtol=1e-10, atol=1e-10)

    # bounds, slip law outside the band, stick law inside unless at the bound
    assert abs(tc) <= case["cj_c"] and abs(fc) <= case["cg_c"]
    for velocity, acceleration, force, level in (
        (xd, xdd, fc, case["cg_c"]),
        (thd, thdd, tc, case["cj_c"]),
    ):
        if abs(velocity) >= band:
            assert force == level * np.sign(velocity)
        elif abs(force) < level:
            assert acceleration == pytest.approx(-velocity / relax, abs=1e-9)
        else:
            assert abs(force) == level


def test_plant_params_refuse_bad_values() -> None:
    with pytest.raises(ValueError, match="stick_relax_s"):
        PlantParams(stick_relax_s=0.0)
    with pytest.raises(ValueError, match="ground_coulomb_n"):
        PlantParams(ground_coulomb_n=-1.0)
    with pytest.raises(ValueError, match="body_mass_kg"):
        PlantParams(body_mass_kg=math.nan)


# ----------------------------------------------------------------------------------------
# closed loop


def test_simulate_closed_loop_order_of_operations() -> None:
    params = PlantParams.from_model(MODEL, joint_viscous_nms_per_rad=0.2, joint_coulomb_nm=0.3)
    x0 = [0.0, 0.0, 0.1, 0.0]
    result = simulate_closed_loop(_ismc(), params, x0, PERIOD_S, 4, 30, gamma_c=0.05)
    assert result["time"] == [k * PERIOD_S for k in range(30)]
    assert result["states"][0] == x0
    replay = _ismc()
    state = list(x0)
    for k in range(30):
        assert result["states"][k] == state
        outputs = replay.step(state, [0.0] * 4, 0.05)
        assert outputs == (result["u"][k], result["u0"][k], result["u1"][k], result["sigma"][k])
        state = rk4_tick(state, outputs[0], PERIOD_S, 4, params, None, k * PERIOD_S)
    assert result["final_state"] == state


def test_nominal_lqr_regulates_initial_lean() -> None:
    # spec S1: nominal plant, LQR, x(0) = [0, 0, 0.1, 0]: converges, max |u| = 2.70 N m
    lqr_gains = design.lqr(MODEL, (50.0, 0.1, 500.0, 1.0), 1.0).gains
    controller = OracleController.from_model(
        MODEL, PERIOD_S, lqr_gains, PITCH_RATE_PROJECTION, mode="lqr"
    )
    result = simulate_closed_loop(
        controller, _frictionless(), [0.0, 0.0, 0.1, 0.0], PERIOD_S, 2, 2000
    )
    assert max(abs(u) for u in result["u"]) == pytest.approx(2.70, abs=5e-3)
    assert np.max(np.abs(result["final_state"])) < 1e-3


def test_ismc_cancels_joint_friction() -> None:
    # spec S3: joint friction only; on sigma = 0 the pitch-rate channel follows the
    # nominal model, so ISMC with the paper's rho tracks the friction-free LQR response.
    lqr_gains = design.lqr(MODEL, (50.0, 0.1, 500.0, 1.0), 1.0).gains
    rho = design.switching_gain(MODEL, 0.2, 0.3)
    rough = PlantParams.from_model(MODEL, joint_viscous_nms_per_rad=0.2, joint_coulomb_nm=0.3)
    x0 = [0.0, 0.0, 0.1, 0.0]
    period, ticks = 0.001, 3000

    def run(mode: str, params: PlantParams) -> np.ndarray:
        controller = OracleController.from_model(
            MODEL,
            period,
            lqr_gains,
            PITCH_RATE_PROJECTION,
            mode,
            rho.rho0,
            rho.rho_x2,
            rho.rho_x4,
            "sign",
            1.0,
        )
        return np.array(simulate_closed_loop(controller, params, x0, period, 1, ticks)["states"])

    ideal = run("lqr", _frictionless())
    with_ismc = run("ismc", rough)
    lqr_alone = run("lqr", rough)
    ismc_deviation = np.max(np.abs(with_ismc[:, 0] - ideal[:, 0]))
    lqr_deviation = np.max(np.abs(lqr_alone[:, 0] - ideal[:, 0]))
    # friction makes LQR alone miss the ideal position by centimetres; ISMC stays within
    # a millimetre of it (spec S3: |x1| < 1e-3 m)
    assert lqr_deviation > 1e-2
    assert ismc_deviation < 1e-3


# ---- the oracle is test code: outside the package, and independent of what it checks ------


def _imported_modules(path: Path, package: str) -> set[str]:
    """Every module an ``import`` in ``path`` (a module of ``package``) can name, resolved to
    absolute dotted names (``from . import x`` gives ``package.x`` and ``package``)."""
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            parts = package.split(".")
            base = ".".join(parts[: len(parts) - node.level + 1]) if node.level else ""
            base = ".".join(p for p in (base, node.module or "") if p)
            out.add(base)
            out.update(f"{base}.{a.name}" for a in node.names)
    return out


def test_the_twmr_package_ships_no_oracle() -> None:
    """No module of the installed ``twmr`` is the oracle, and none imports it."""
    import twmr

    assert importlib.util.find_spec("twmr.reference") is None
    names = [m.name for m in pkgutil.walk_packages(twmr.__path__, "twmr.")]
    assert {"twmr.sim", "twmr.link.faults"} <= set(names)  # the walk sees the whole package
    assert [n for n in names if "oracle" in n or n.endswith(".reference")] == []
    root = Path(twmr.__file__).parent
    sources = sorted(root.rglob("*.py"))
    modules = {
        ".".join(["twmr", *p.relative_to(root).with_suffix("").parts]).removesuffix(".__init__")
        for p in sources
    }
    assert modules == {"twmr", *names} - {"twmr._core"}  # every Python module is read
    imports = {
        str(p.relative_to(root)): _imported_modules(
            p, ".".join(["twmr", *p.relative_to(root).parent.parts])
        )
        for p in sources
    }
    assert "twmr.design" in imports["scenario.py"]  # relative imports are resolved
    bad = {
        f: sorted(m for m in mods if m == "twmr.reference" or "oracle" in m.split("."))
        for f, mods in imports.items()
    }
    assert {f: m for f, m in bad.items() if m} == {}
    assert _imported_modules(Path(__file__), "tests") >= {"oracle.sil_oracle"}  # it would see one


def test_the_oracle_never_imports_the_compiled_core() -> None:
    """Building the oracle's controller and plant from a model and running a closed loop, in a
    fresh interpreter, loads nothing of ``twmr`` (neither the compiled ``twmr._core`` it checks
    nor the Python design code)."""
    import twmr

    code = (
        "import sys\n"
        "from oracle import sil_oracle\n"
        "m = {'body_mass_kg': 1.6, 'com_height_m': 0.13, 'wheel_radius_m': 0.08,"
        " 'body_inertia_kgm2': 0.027, 'wheel_mass_kg': 2.0, 'wheel_inertia_kgm2': 0.00212608,"
        " 'gravity_mps2': 9.81}\n"
        "c = sil_oracle.OracleController.from_model(m, 0.005, [-7.0, -9.7, -27.0, -2.8],"
        " [0, 0, 0, 1], rho0=0.4)\n"
        "p = sil_oracle.PlantParams.from_model(m, joint_coulomb_nm=0.3)\n"
        "r = sil_oracle.simulate_closed_loop(c, p, [0, 0, 0.1, 0], 0.005, 2, 100)\n"
        "assert abs(r['final_state'][2]) < 0.1\n"
        "print(' '.join(sorted(n for n in sys.modules if n.startswith('twmr'))))\n"
    )
    path = os.pathsep.join([str(Path(__file__).parent), str(Path(twmr.__file__).parent.parent)])
    out = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        env={**os.environ, "PYTHONPATH": path},
        timeout=120,
    )
    assert out.returncode == 0, out.stderr
    loaded = out.stdout.split()
    assert loaded == [], loaded


def test_the_oracles_linearisation_is_the_design_modules() -> None:
    """The oracle writes ALGORITHMS.md section 2 itself; so does ``twmr.design``. Two
    independent writings agree (and both are held to the Rust core elsewhere)."""
    import numpy as np
    from oracle import sil_oracle
    from twmr import design

    m = design.RobotModel(body_mass_kg=2.0, com_height_m=0.18)
    a0, g0 = sil_oracle.linearize(sil_oracle.PlantParams.from_model(m))
    da0, dg0 = design.linearize(m)
    np.testing.assert_allclose(a0, da0, rtol=1e-15, atol=0)
    np.testing.assert_allclose(g0, dg0, rtol=1e-15, atol=0)
    phi, gamma = sil_oracle.discretize(a0, g0, 0.001)
    dphi, dgamma = design.discretize(da0, dg0, 0.001)
    np.testing.assert_allclose(phi, dphi, rtol=1e-13, atol=1e-16)
    np.testing.assert_allclose(gamma, dgamma, rtol=1e-13, atol=1e-19)

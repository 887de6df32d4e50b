"""The Rust core and plant against independent oracles: the pure-Python SIL oracle written from
docs/ALGORITHMS.md (tests/oracle/sil_oracle.py), scipy, and closed forms."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import scipy.integrate
import scipy.linalg
from hypothesis import given, settings
from hypothesis import strategies as st
from oracle import sil_oracle
from twmr import _core, design, scenario


def _model_json(model: design.RobotModel) -> str:
    return json.dumps({k: getattr(model, k) for k in model.field_names()})


MODELS = [
    design.RobotModel(),
    design.RobotModel(body_mass_kg=2.0, com_height_m=0.18),
    design.RobotModel(wheel_radius_m=0.05, body_inertia_kgm2=0.01, wheel_mass_kg=0.4),
]


@pytest.mark.parametrize("model", MODELS)
def test_rust_linearisation_equals_python(model: design.RobotModel) -> None:
    a0, g0 = _core.linearize(_model_json(model))
    pa0, pg0 = design.linearize(model)
    np.testing.assert_allclose(np.array(a0), pa0, rtol=1e-14, atol=1e-14)
    np.testing.assert_allclose(np.array(g0), pg0, rtol=1e-14, atol=1e-14)


@pytest.mark.parametrize("model", MODELS)
@pytest.mark.parametrize("period_s", [0.001, 0.005, 0.02])
def test_rust_zoh_equals_scipy_expm(model: design.RobotModel, period_s: float) -> None:
    phi, gamma = _core.discretize(_model_json(model), period_s)
    a0, g0 = design.linearize(model)
    aug = np.zeros((5, 5))
    aug[:4, :4] = a0 * period_s
    aug[:4, 4] = g0 * period_s
    e = scipy.linalg.expm(aug)
    np.testing.assert_allclose(np.array(phi), e[:4, :4], rtol=0, atol=1e-13)
    np.testing.assert_allclose(np.array(gamma), e[:4, 4], rtol=0, atol=1e-13)


finite = st.floats(-2.0, 2.0, allow_nan=False)
vec4 = st.tuples(finite, finite, finite, finite)


@settings(max_examples=300, deadline=None)
@given(
    mode=st.sampled_from(["lqr", "ismc"]),
    switching=st.sampled_from(["sign", "sat", "tanh", "super_twisting"]),
    st_gains=st.tuples(st.floats(0, 3), st.floats(0, 50)),
    eps=st.floats(1e-3, 1.0),
    rho=st.tuples(st.floats(0, 2), st.floats(0, 1), st.floats(0, 1)),
    s=st.sampled_from([[0, 0, 0, 1.0], [0, 0, 0, 0.05], [0.3, 0.1, 2.0, 1.0]]),
    gains=st.sampled_from(
        [[-7.0711, -9.6708, -27.0228, -2.8418], [-10.0, -0.5, -35.0, -3.0], [-3.0, -4.0, -20, -2]]
    ),
    period_s=st.sampled_from([0.001, 0.005, 0.01]),
    xs=st.lists(st.tuples(vec4, vec4, st.floats(-1, 1)), min_size=1, max_size=12),
)
def test_rust_step_equals_oracle_step(mode, switching, st_gains, eps, rho, s, gains, period_s, xs):
    """The ISMC step, over a random sequence of inputs, to 1e-12 (acceptance item)."""
    model = design.RobotModel()
    cfg = {
        "mode": mode,
        "gains": gains,
        "s": s,
        "rho": {"rho0": rho[0], "rho_x2": rho[1], "rho_x4": rho[2]},
        "switching": switching,
        "eps": eps,
        "super_twisting": {"lambda": st_gains[0], "alpha": st_gains[1]},
    }
    rust = _core.Controller(json.dumps(cfg), _model_json(model), period_s)
    py = sil_oracle.OracleController.from_model(
        model,
        period_s,
        gains,
        s,
        mode,
        rho[0],
        rho[1],
        rho[2],
        switching,
        eps,
        st_lambda=st_gains[0],
        st_alpha=st_gains[1],
    )
    for x, r, gamma_c in xs:
        a = rust.step(x, r, gamma_c)
        b = py.step(x, r, gamma_c)
        for va, vb in zip(a, b, strict=True):
            assert abs(va - vb) <= 1e-12, (a, b)


def _closed_loop_pair(name: str, overrides: list[str], seconds: float):
    sc = scenario.load(name, overrides + [f"duration_s={seconds}"])
    cfg = sc.config
    rust = _core.simulate(sc.to_json())
    n = len(rust["time"])
    py = sil_oracle.simulate_closed_loop(
        sil_oracle.OracleController.from_config(cfg),
        sil_oracle.PlantParams.from_config(cfg),
        cfg["plant"]["initial_state"],
        cfg["period_s"],
        cfg["substeps"],
        n,
    )
    return rust, py


@pytest.mark.parametrize(
    "name,overrides",
    [
        ("s1", []),
        # ISMC with a smooth switching function, viscous friction, a slope and wrong parameters:
        # every smooth term of the plant is exercised, Coulomb terms are off
        (
            "s5",
            [
                "controller.switching=tanh",
                "controller.eps=0.05",
                "plant.friction.joint_coulomb_nm=0.0",
                "plant.friction.ground_coulomb_n=0.0",
                "plant.initial_state=[0.0, 0.1, 0.05, -0.2]",
            ],
        ),
    ],
)
def test_rust_plant_follows_oracle_plant(name: str, overrides: list[str]) -> None:
    """Coulomb terms off: the Rust SIL follows the pure-Python oracle to 1e-9 over 10 s."""
    rust, py = _closed_loop_pair(name, overrides, 10.0)
    states = np.array(py["states"])
    assert states.shape == rust["states"].shape
    err = np.max(np.abs(rust["states"] - states))
    assert err < 1e-9, err
    assert np.max(np.abs(rust["u"] - np.array(py["u"]))) < 1e-9
    # the run is not trivial: it moves
    assert np.ptp(states[:, 2]) > 0.04


# The documented bound for the Coulomb (stick-slip) case: fixed-step RK4 at 1 kHz against
# solve_ivp (RK45, rtol 1e-10) on the same closed loop. The Karnopp forces switch inside a step,
# where RK4 is only first-order accurate, so the bound is looser than the smooth case
# (measured: 1.7e-8 m and 5.5e-8 rad; the bound keeps a margin of about 20).
COULOMB_BOUND_X_M = 1e-6
COULOMB_BOUND_THETA_RAD = 1e-6


def test_rust_coulomb_plant_agrees_with_solve_ivp() -> None:
    """S2 (LQR with both frictions, sticking within the first second) for 2 s."""
    sc = scenario.load("s2", ["duration_s=2.0"])
    cfg = sc.config
    rust = _core.simulate(sc.to_json())
    ctrl = sil_oracle.OracleController.from_config(cfg)
    p = sil_oracle.PlantParams.from_config(cfg)
    period = cfg["period_s"]
    y = list(cfg["plant"]["initial_state"])
    states = []
    for k in range(len(rust["time"])):
        states.append(y)
        u = ctrl.step(y, (0.0, 0.0, 0.0, 0.0), 0.0)[0]
        sol = scipy.integrate.solve_ivp(
            lambda _t, s, u=u: sil_oracle.rhs(s, u, 0.0, p),
            (k * period, (k + 1) * period),
            y,
            method="RK45",
            rtol=1e-10,
            atol=1e-12,
        )
        y = list(sol.y[:, -1])
    states_a = np.array(states)
    dx = np.max(np.abs(rust["states"][:, 0] - states_a[:, 0]))
    dth = np.max(np.abs(rust["states"][:, 2] - states_a[:, 2]))
    print(f"Coulomb case: max |dx| = {dx:.3e} m, max |dtheta| = {dth:.3e} rad")
    assert dx < COULOMB_BOUND_X_M
    assert dth < COULOMB_BOUND_THETA_RAD
    # and both stick: the last 0.5 s has zero velocity in both
    tail = rust["time"] > 1.5
    assert np.max(np.abs(rust["states"][tail, 1])) < 1e-6
    assert np.max(np.abs(states_a[tail, 1])) < 1e-6


def test_rust_plant_single_step_matches_oracle_rhs() -> None:
    """One RK4 tick of the bound ``Plant`` against the oracle's ``rk4_tick``, with
    friction and slope but no Coulomb terms."""
    plant_cfg = {
        "params": {k: getattr(design.RobotModel(), k) for k in design.RobotModel.field_names()},
        "slope_rad": 0.1,
        "friction": {"joint_viscous_nms_per_rad": 0.2, "ground_viscous_ns_per_m": 0.5},
        "initial_state": [0.1, -0.2, 0.15, 0.4],
    }
    p = _core.Plant(json.dumps(plant_cfg))
    ref = sil_oracle.PlantParams.from_model(
        design.RobotModel(),
        slope_rad=0.1,
        joint_viscous_nms_per_rad=0.2,
        ground_viscous_ns_per_m=0.5,
    )
    y = [0.1, -0.2, 0.15, 0.4]
    for k in range(50):
        u = 0.3 * math.sin(0.1 * k)
        got = p.step(u, 0.002, 2)
        y = sil_oracle.rk4_tick(y, u, 0.002, 2, ref)
        np.testing.assert_allclose(got, y, rtol=0, atol=1e-13)


def test_rust_plant_back_emf_damping_matches_the_oracle_stage_by_stage() -> None:
    """The back-EMF damping ``e`` of a DC motor makes the wheel torque ``T - e (xd / r - thd)``
    at every RK4 stage (docs/ALGORITHMS.md section 4.1): the bound ``Plant`` under ``e``
    against an RK4 written here that evaluates the oracle's ``rhs`` with that torque at each
    stage state, with friction and slope."""
    model = design.RobotModel()
    plant_cfg = {
        "params": {k: getattr(model, k) for k in model.field_names()},
        "slope_rad": 0.08,
        "friction": {"joint_viscous_nms_per_rad": 0.15, "ground_viscous_ns_per_m": 0.4},
        "initial_state": [0.05, 0.6, 0.12, -0.5],
    }
    p = _core.Plant(json.dumps(plant_cfg))
    ref = sil_oracle.PlantParams.from_model(
        model, slope_rad=0.08, joint_viscous_nms_per_rad=0.15, ground_viscous_ns_per_m=0.4
    )
    r = model.wheel_radius_m
    emf_nms = 0.08  # about the default motor's K_t K_e N^2 / R

    def stage(y: list[float], torque_nm: float) -> list[float]:
        return sil_oracle.rhs(y, torque_nm - emf_nms * (y[1] / r - y[3]), 0.0, ref)

    y = [0.05, 0.6, 0.12, -0.5]
    h = 0.001
    for k in range(300):
        torque = 0.4 * math.sin(0.02 * k)
        got = p.step(torque, h, 1, emf_damping_nms_per_rad=emf_nms)
        k1 = stage(y, torque)
        k2 = stage([y[j] + 0.5 * h * k1[j] for j in range(4)], torque)
        k3 = stage([y[j] + 0.5 * h * k2[j] for j in range(4)], torque)
        k4 = stage([y[j] + h * k3[j] for j in range(4)], torque)
        y = [y[j] + h / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j]) for j in range(4)]
        np.testing.assert_allclose(got, y, rtol=0, atol=1e-12, err_msg=f"tick {k}")
    # the damping acted: without it the same torques end elsewhere
    free = _core.Plant(json.dumps(plant_cfg))
    for k in range(300):
        free.step(0.4 * math.sin(0.02 * k), h, 1)
    assert abs(free.state[1] - y[1]) > 1e-3


def test_rust_derivative_equals_oracle_rhs_with_stick_slip() -> None:
    """The bound plant's right-hand side, Karnopp friction included, at states inside and
    outside the stick bands, against the oracle's ``rhs``."""
    model = design.RobotModel()
    friction = {
        "joint_viscous_nms_per_rad": 0.2,
        "joint_coulomb_nm": 0.3,
        "ground_viscous_ns_per_m": 0.5,
        "ground_coulomb_n": 1.0,
        "stick_band": 1e-3,
        "stick_relax_s": 0.005,
    }
    params = {k: getattr(model, k) for k in model.field_names()}
    ref = sil_oracle.PlantParams(**params, slope_rad=0.05, **friction)
    rng = np.random.default_rng(3)
    for _ in range(200):
        # a third of the velocities inside the stick band
        state = list(rng.normal(0, [0.1, 0.3, 0.1, 0.5]))
        if rng.random() < 0.33:
            state[1] = rng.uniform(-9e-4, 9e-4)
        if rng.random() < 0.33:
            state[3] = rng.uniform(-9e-4, 9e-4)
        u = float(rng.normal(0, 1.0))
        cfg = {"params": params, "slope_rad": 0.05, "friction": friction, "initial_state": state}
        got = _core.Plant(json.dumps(cfg)).derivative(u)
        want = sil_oracle.rhs(state, u, 0.0, ref)
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)


def test_controller_zoh_terms_and_live_gains() -> None:
    model = design.RobotModel()
    cfg = {
        "mode": "lqr",
        "gains": [-7.0711, -9.6708, -27.0228, -2.8418],
        "s": [0.0, 0.0, 0.0, 1.0],
        "rho": {"rho0": 0.0, "rho_x2": 0.0, "rho_x4": 0.0},
        "switching": "sign",
        "eps": 0.01,
    }
    ctrl = _core.Controller(json.dumps(cfg), _model_json(model), 0.005)
    p, q = ctrl.zoh_terms
    a0, g0 = design.linearize(model)
    aug = np.zeros((5, 5))
    aug[:4, :4] = a0 * 0.005
    aug[:4, 4] = g0 * 0.005
    e = scipy.linalg.expm(aug)
    s = np.array(cfg["s"])
    np.testing.assert_allclose(p, s @ (e[:4, :4] - np.eye(4)), atol=1e-13)
    assert abs(q - s @ e[:4, 4]) < 1e-13
    new = (-10.0, -0.5, -35.0, -3.0)
    ctrl.set_gains(new)
    x = (0.1, -0.2, 0.05, 0.3)
    u = ctrl.step(x)[0]
    assert u == pytest.approx(-float(np.dot(new, x)), rel=1e-15)


def test_torque_to_duty_binding_inverts_the_motor_model() -> None:
    """Datasheet closed form of the default robot's motor: at stall, V = R tau / (N K_t); moving,
    the back-EMF K_e N omega adds on; the duty is V over the measured battery voltage."""
    r_ohm, kt, ke, n = 12 / 5.5, 1.37 / (30 * 5.5), 12 / (330 * 30 * np.pi / 30), 30.0
    drive = {
        "motor": {
            "resistance_ohm": r_ohm,
            "torque_constant_nm_per_a": kt,
            "back_emf_v_s_per_rad": ke,
            "gear_ratio": n,
            "gear_efficiency": 1.0,
        },
        "duty_max": 0.95,
        "deadband_duty": 0.0,
        "pwm_resolution_counts": 1000,
    }
    out = _core.torque_to_duty(json.dumps(drive), 1.0, 0.0, (2.0, 2.0), 11.1)
    v = r_ohm * 0.5 / (n * kt) + ke * n * 2.0
    assert out["voltage_v"] == pytest.approx([v, v], rel=1e-12)
    assert out["duty"] == pytest.approx([v / 11.1, v / 11.1], rel=1e-12)
    assert out["counts"] == [round(1000 * v / 11.1)] * 2
    assert not out["saturated"]
    big = _core.torque_to_duty(json.dumps(drive), 10.0, 0.0, (0.0, 0.0), 11.1)
    assert big["saturated"] and big["duty"] == [0.95, 0.95]

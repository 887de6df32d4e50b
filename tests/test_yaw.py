"""The yaw degree of freedom, the heading loop and live velocity setpoints (issue 10 items 1-3).

Oracles: the pure-Python SIL oracle's yaw plant (tests/oracle/sil_oracle.py, written per wheel
from docs/ALGORITHMS.md section 4.1), closed forms of the yaw model, the closed-loop
eigenvalues of the yaw model with the design's gains (scipy), python-control's ``lqr``, and
the steady-state yaw rate a motor mismatch gives (derived below from the motor and chassis
numbers).
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import scipy.linalg
from oracle import sil_oracle
from twmr import _core, design, scenario, sim

MODEL = design.RobotModel()
PERIOD_S = 0.001
SQUARE_ROWS = "square"


def _plant_json(**extra: object) -> str:
    cfg: dict[str, object] = {
        "params": {k: getattr(MODEL, k) for k in MODEL.field_names()},
        "friction": {"joint_viscous_nms_per_rad": 0.2, "ground_viscous_ns_per_m": 0.5},
    }
    cfg.update(extra)
    return json.dumps(cfg)


def _rows(*rows: tuple[float, float, float]) -> str:
    """A ``--set setpoints=...`` value (TOML inline tables)."""
    return (
        "setpoints=["
        + ", ".join(f"{{t_s={t!r}, v_mps={v!r}, omega_radps={w!r}}}" for t, v, w in rows)
        + "]"
    )


# ---------------------------------------------------------------- the oracle on its own


def test_oracle_yaw_with_equal_wheels_is_the_planar_plant_plus_the_yaw_closed_form() -> None:
    """Equal wheels: the pitch part of ``rhs_yaw`` is ``rhs`` with ``u = T_L + T_R``, and the
    yaw acceleration is ``((W / (2 r)) (T_R - T_L) - c psid) / J``."""
    p = sil_oracle.PlantParams.from_model(
        MODEL, joint_viscous_nms_per_rad=0.2, ground_viscous_ns_per_m=0.5, stick_band=0.0
    )
    y = sil_oracle.YawParams()
    state = [0.1, 0.3, 0.05, -0.2, 0.4, 0.7, 0.0, 0.0]
    w = sil_oracle.WheelInput(torque_left_nm=0.3, torque_right_nm=0.5)
    d = sil_oracle.rhs_yaw(state, w, 0.0, p, y)
    planar = sil_oracle.rhs(state[:4], 0.8, 0.0, p)
    assert d[:4] == pytest.approx(planar, rel=1e-13, abs=1e-13)
    expected = ((0.2 / (2 * 0.08)) * (0.5 - 0.3) - 0.02 * 0.7) / 0.03
    assert d[5] == pytest.approx(expected, rel=1e-13)
    assert d[6] == pytest.approx(0.3 * math.cos(0.4), rel=1e-15)
    assert d[7] == pytest.approx(0.3 * math.sin(0.4), rel=1e-15)


def test_oracle_free_yaw_decays_exponentially_and_rk4_follows() -> None:
    """No torque, equal wheels: ``psid(t) = psid0 exp(-c t / J)``,
    ``psi(t) = psi0 + psid0 (J / c) (1 - exp(-c t / J))``."""
    p = sil_oracle.PlantParams.from_model(MODEL, stick_band=0.0)
    y = sil_oracle.YawParams()
    s = [0.0, 0.0, 0.0, 0.0, 0.2, 1.5, 0.0, 0.0]
    for _ in range(1000):
        s = sil_oracle.rk4_tick_yaw(s, sil_oracle.WheelInput(), PERIOD_S, 1, p, y)
    tau = 0.03 / 0.02
    assert s[5] == pytest.approx(1.5 * math.exp(-1.0 / tau), rel=1e-10)
    assert s[4] == pytest.approx(0.2 + 1.5 * tau * (1 - math.exp(-1.0 / tau)), rel=1e-10)
    assert s[:4] == [0.0, 0.0, 0.0, 0.0]  # turning on the spot moves nothing else


# ---------------------------------------------------------------- Rust plant vs oracle


@pytest.mark.parametrize("scale", [(1.0, 1.0), (1.0, 1.04)])
def test_yaw_plant_follows_the_oracle_to_1e9_over_10_s(scale: tuple[float, float]) -> None:
    """The Rust plant (``_core.Plant``, stepped with sums and differences of the wheels' torque
    and back-EMF damping) and the oracle (per wheel), each in its own closed loop under the same
    laws, with equal and with unequal wheel radii (the Rust plant's two branches), unequal motor
    damping, an initial yaw rate and a heading reference step: every state to 1e-9 over
    10 s."""
    rust = _core.Plant(
        _plant_json(
            initial_state=[0.05, 0.0, 0.03, 0.0],
            wheel_radius_scale=list(scale),
            initial_yaw_rate_radps=0.8,
        )
    )
    p = sil_oracle.PlantParams.from_model(
        MODEL, joint_viscous_nms_per_rad=0.2, ground_viscous_ns_per_m=0.5, stick_band=0.0
    )
    y = sil_oracle.YawParams(radius_scale=scale)
    gains = design.lqr(MODEL, [50, 0.1, 500, 1], 1.0).gains
    ctrl_rust = sil_oracle.OracleController.from_model(MODEL, PERIOD_S, gains, (0, 0, 0, 1), "lqr")
    ctrl_py = sil_oracle.OracleController.from_model(MODEL, PERIOD_S, gains, (0, 0, 0, 1), "lqr")
    damping = (0.0397, 0.0397 * 1.05**2)  # a DC motor's back-EMF damping, the right one 5 % up

    def law(ctrl: sil_oracle.OracleController, s: list[float], t: float) -> tuple[float, float]:
        u = ctrl.step(s[:4], (0.3 if t > 2.0 else 0.0, 0.0, 0.0, 0.0), 0.0)[0]
        yaw = -(1.0 * (s[4] - (1.2 if t > 1.0 else 0.0)) + 0.25 * s[5])
        return u, yaw

    py_state = [0.05, 0.0, 0.03, 0.0, 0.0, 0.8, 0.0, 0.0]
    worst = 0.0
    for k in range(10_000):
        t = k * PERIOD_S
        full = rust.full_state
        r_state = full[:4] + full[6:]
        worst = max(worst, max(abs(a - b) for a, b in zip(r_state, py_state, strict=True)))
        u, yaw = law(ctrl_rust, r_state, t)
        rust.step(
            u,
            PERIOD_S,
            1,
            yaw_nm=yaw,
            emf_damping_nms_per_rad=damping[0] + damping[1],
            emf_damping_diff_nms_per_rad=damping[1] - damping[0],
        )
        u, yaw = law(ctrl_py, py_state, t)
        wheels = sil_oracle.WheelInput(0.5 * (u - yaw), 0.5 * (u + yaw), damping[0], damping[1])
        py_state = sil_oracle.rk4_tick_yaw(py_state, wheels, PERIOD_S, 1, p, y)
    assert worst < 1e-9, worst
    # not trivial: it turned, drove and came round
    assert abs(py_state[4]) > 1.0 and abs(py_state[6]) + abs(py_state[7]) > 0.1


@pytest.mark.parametrize("radius_scale", ["[1.0, 1.0]", "[0.98, 1.0]"])
def test_the_yaw_sil_follows_the_oracle_closed_loop(radius_scale: str) -> None:
    """The whole SIL (runner, core yaw law, ideal actuator with unequal motors, equal and
    unequal wheels) against the oracle's closed loop: every state to 1e-9 over 10 s."""
    sc = scenario.load(
        "s1",
        [
            "duration_s=10",
            "controller.yaw.enabled=true",
            "controller.yaw.gains=[1.0, 0.25]",
            'reference.heading={kind="step", time_s=1.0, heading_rad=1.2}',
            "plant.initial_state=[0.1, 0.0, 0.01, 0.0]",
            "plant.initial_yaw_rate_radps=0.5",
            "plant.motor_constant_scale=[1.0, 1.03]",
            f"plant.wheel_radius_scale={radius_scale}",
            "plant.friction.ground_viscous_ns_per_m=0.5",
        ],
    )
    out = _core.simulate(sc.to_json())
    cfg = sc.config
    n = len(out["time"])
    py = sil_oracle.simulate_closed_loop_yaw(
        sil_oracle.OracleController.from_config(cfg),
        cfg["yaw"]["gains"],
        sil_oracle.PlantParams.from_config(cfg),
        sil_oracle.YawParams.from_config(cfg),
        cfg["plant"]["initial_state"],
        (0.0, 0.5),
        cfg["period_s"],
        cfg["substeps"],
        n,
        lambda t: 1.2 if t >= 1.0 else 0.0,
        torque_scale=(1.0, 1.03),
    )
    states = np.array(py["states"])
    rust = np.column_stack([out["states"], out["heading"], out["world_xy"]])
    assert not out["yaw_limited"].any()  # the saturation priority is not exercised here
    assert np.max(np.abs(rust - states)) < 1e-9, np.max(np.abs(rust - states))
    assert np.max(np.abs(out["yaw_nm"][:, 0] - np.array(py["yaw"]))) < 1e-9
    assert abs(states[-1, 4] - 1.2) < 0.05 and np.ptp(states[:, 6]) > 0.05


# ---------------------------------------------------------------- design


def test_yaw_lqr_is_python_controls_lqr_and_the_core_default() -> None:
    import control

    m = design.YawModel()
    d = design.yaw_lqr(m, [1.0, 0.02], 1.0)
    a, b = design.yaw_linearize(m)
    k, _s, poles = control.lqr(a, b[:, None], np.diag([1.0, 0.02]), [[1.0]])
    np.testing.assert_allclose(d.gains, np.ravel(k), rtol=1e-9)
    np.testing.assert_allclose(np.sort_complex(d.poles), np.sort_complex(poles), rtol=1e-9)
    # the core's default gains are this design of the default robot (robot file [chassis])
    core = json.loads(_core.core_defaults())["yaw"]
    np.testing.assert_allclose(core["gains"], d.gains, rtol=1e-12)
    assert scenario.load("square").config["yaw"]["gains"] == pytest.approx(list(d.gains))
    with pytest.raises(design.DesignError, match="heading-error weight"):
        design.yaw_lqr(m, [0.0, 1.0], 1.0)


def _step_figures(
    t: np.ndarray, psi: np.ndarray, target: float, band: float
) -> tuple[float, float]:
    """Settling time into ``target +- band`` (the last time outside it) and the overshoot as a
    fraction of the step."""
    outside = np.nonzero(np.abs(psi - target) > band)[0]
    settle = float(t[outside[-1] + 1]) if len(outside) else float(t[0])
    return settle, float(max(0.0, (np.max(psi) - target) / target))


#: What ALGORITHMS.md section 6 states for the default robot's 90 degree heading step.
DOC_SETTLING_S = 0.67
DOC_OVERSHOOT = 0.0072


def test_a_90_degree_heading_step_settles_as_the_closed_loop_poles_say() -> None:
    """Ideal sensors and torque: the SIL's step response against the step response of the
    continuous closed loop ``A - B k`` (scipy's expm of the eigen-system), and both against the
    figures the docs state."""
    step = math.pi / 2
    sc = scenario.load(
        "s1",
        [
            "duration_s=4",
            "plant.initial_state=[0, 0, 0, 0]",
            "controller.yaw.enabled=true",
            f'reference.heading={{kind="step", time_s=1.0, heading_rad={step!r}}}',
        ],
    )
    trace = sim.run(sc)
    after = trace.time >= 1.0
    t = trace.time[after] - 1.0
    psi = trace.heading[after, 0]
    # the linear closed loop of the design model with the scenario's gains
    ym = design.YawModel()
    a, b = design.yaw_linearize(ym)
    k = np.array(sc.config["yaw"]["gains"])
    acl = a - np.outer(b, k)
    poles = np.linalg.eigvals(acl)
    assert np.all(poles.real < 0)
    zeta = -poles[0].real / abs(poles[0])
    predicted_overshoot = math.exp(-math.pi * zeta / math.sqrt(1 - zeta**2))
    # response to a reference step: e' = Acl e, e(0) = [-step, 0]
    e = np.array([scipy.linalg.expm(acl * ti) @ [-step, 0.0] for ti in t])
    psi_lin = step + e[:, 0]
    band = math.radians(1.0)
    settle_lin, over_lin = _step_figures(t, psi_lin, step, band)
    settle_sil, over_sil = _step_figures(t, psi, step, band)
    assert over_lin == pytest.approx(predicted_overshoot, rel=1e-3)
    assert settle_sil == pytest.approx(settle_lin, abs=0.01)
    assert over_sil == pytest.approx(over_lin, abs=5e-4)
    # the docs' figures are these, to the digits printed
    assert round(settle_lin, 2) == DOC_SETTLING_S
    assert round(over_lin, 4) == DOC_OVERSHOOT
    assert trace.fallen_at_s is None and not trace.yaw_limited.any()


def test_the_heading_step_on_the_modelled_robot_settles_too() -> None:
    """DC motors, encoders and gyro (with a z bias the calibration removes): the heading
    estimate and the true heading both settle within 1 degree, a little later than the ideal
    loop."""
    step = math.pi / 2
    sc = scenario.load(
        "square",
        [
            "setpoints=[]",
            "duration_s=5",
            "robot.imu.gyro_z_bias_rad_s=0.02",
            f'reference.heading={{kind="step", time_s=2.0, heading_rad={step!r}}}',
        ],
    )
    trace = sim.run(sc)
    after = trace.time >= 2.0
    settle, over = _step_figures(
        trace.time[after] - 2.0, trace.heading[after, 0], step, math.radians(1.0)
    )
    assert settle < 1.5 * DOC_SETTLING_S and over < 0.02
    assert abs(trace.heading[-1, 0] - step) < math.radians(0.5)
    assert np.max(np.abs(trace.heading_estimate[-500:, 0] - trace.heading[-500:, 0])) < 0.01
    assert trace.faults.max() == 0 and trace.fallen_at_s is None


# ---------------------------------------------------------------- drift from a motor mismatch


def _straight(yaw_on: bool) -> sim.Trace:
    return sim.run(
        scenario.load(
            "square",
            [
                _rows((1.0, 0.2, 0.0), (21.0, 0.2, 0.0)),
                "duration_s=21.2",
                "plant.motor_constant_scale=[1.0, 1.05]",
                f"controller.yaw.enabled={'true' if yaw_on else 'false'}",
            ],
        )
    )


def test_a_5_percent_motor_mismatch_drifts_without_the_heading_loop_and_not_with_it() -> None:
    """20 s straight at 0.2 m/s with the right motor's constant 5 % up.

    The bound without the loop, from the plant's physics: the drive computes each wheel's
    voltage for the nominal motor, ``V_i = (R / (K_t N)) tau_i + K_e N phid_i`` (back-EMF from
    the wheel's own speed), so the motor of constant ``k K_t`` delivers
    ``k tau_i + k (1 - k) d1 phid_i`` with ``d1 = N^2 K_t K_e / R``. At speed ``v`` on a
    straight line ``phid = v / r``; with ``G = W / (2 r)`` the yaw balance
    ``G (tau_R - tau_L) = c psid``, with ``phid_R - phid_L = 2 G psid``, gives
    ``psid = G d1 k (1 - k) v/r / (c - G^2 d1 k (1 - k))`` (the commanded torque, a few
    milli-newton-metres against rolling friction, is left out). The drift must be at least half
    of ``psid x 20 s`` and of its sign, and ten times the drift with the loop, which stays
    under 1 degree."""
    on, off = _straight(True), _straight(False)
    i0, i1 = int(1.0 / PERIOD_S), int(21.0 / PERIOD_S)

    def drift(tr: sim.Trace) -> float:
        return float(tr.heading[i1, 0] - tr.heading[i0, 0])

    robot = scenario.load("square").config
    m = robot["actuator"]["motor"]
    d1 = m["gear_ratio"] ** 2 * m["torque_constant_nm_per_a"] * m["back_emf_v_s_per_rad"]
    d1 /= m["resistance_ohm"]
    k = 1.05
    r = MODEL.wheel_radius_m
    g = robot["plant"]["wheel_base_m"] / (2 * r)
    c = robot["plant"]["yaw_friction_nms_per_rad"]
    rate = g * d1 * k * (1 - k) * (0.2 / r) / (c - g * g * d1 * k * (1 - k))
    predicted = rate * 20.0
    assert abs(math.degrees(drift(on))) < 1.0
    assert np.sign(drift(off)) == np.sign(predicted)
    assert abs(drift(off)) > 0.5 * abs(predicted)
    assert abs(drift(off)) > 10 * abs(drift(on))
    for tr in (on, off):  # balances throughout, and drives its 4 m
        assert tr.fallen_at_s is None and tr.faults.max() == 0
        assert np.max(np.abs(tr.theta)) < 0.15
        assert tr.x[i1] == pytest.approx(4.0, abs=0.1)


# ---------------------------------------------------------------- the square


def test_the_scripted_square_returns_to_its_start() -> None:
    trace = sim.run("square")
    xy = trace.world_xy
    assert math.hypot(xy[-1, 0], xy[-1, 1]) < 0.05
    # it really drove a square: at the end of each turn it stands at a corner
    for t_corner, corner in ((11.5, (1, 0)), (23.5, (1, 1)), (35.5, (0, 1)), (47.5, (0, 0))):
        i = int(t_corner / PERIOD_S)
        assert math.hypot(xy[i, 0] - corner[0], xy[i, 1] - corner[1]) < 0.05, t_corner
    assert trace.heading[-1, 0] == pytest.approx(2 * math.pi, abs=math.radians(1.0))
    assert trace.fallen_at_s is None and trace.faults.max() == 0
    assert np.max(np.abs(trace.theta)) < 0.15


# ---------------------------------------------------------------- deadman


def test_the_deadman_ramps_to_rest_within_the_limits_and_keeps_balancing() -> None:
    """The script stops sending at 4 s while asking for 0.4 m/s and a turn: 0.5 s later the
    setpoint is (0, 0) and the shaped speed and yaw rate ramp down within their acceleration
    and jerk limits; the robot comes to rest, upright."""
    sc = scenario.load("square", [_rows((1.0, 0.4, 0.5), (4.0, 0.4, 0.5)), "duration_s=12"])
    tr = sim.run(sc)
    lim = sc.config["reference"]["limits"]
    t = tr.time
    v = tr.v_ref
    w = tr.heading_ref[:, 1]
    before = (t > 3.0) & (t < 4.5)
    assert np.allclose(v[before], 0.4) and np.allclose(w[before], 0.5)
    deadman_at = 4.0 + lim["deadman_s"]
    assert v[int(deadman_at / PERIOD_S) - 1] == 0.4  # nothing happened before the deadman
    for series, a_max, j_max in (
        (v, lim["max_accel_mps2"], lim["max_jerk_mps3"]),
        (w, lim["max_yaw_accel_radps2"], lim["max_yaw_jerk_radps3"]),
    ):
        acc = np.diff(series) / PERIOD_S
        assert np.max(np.abs(acc)) <= a_max * (1 + 1e-9)
        jerk = np.diff(acc) / PERIOD_S
        assert np.max(np.abs(jerk)) <= j_max * (1 + 1e-6)
        # ramped down to exactly zero, within 5 % of the time-optimal jerk-limited v/a + a/j
        rest = np.nonzero(series != 0.0)[0][-1] * PERIOD_S
        optimal = series[before][0] / a_max + a_max / j_max
        assert optimal < rest - deadman_at < 1.05 * optimal + 0.01
    # the references stand still from then on, and the robot settles at them (the paper LQR's
    # slow pair, -0.80 +- 0.77j, takes a few seconds)
    tail = t > 11.0
    assert np.ptp(tr.x_ref[t > 6.0, 0]) == 0.0 and np.ptp(tr.heading_ref[t > 6.0, 0]) == 0.0
    assert np.max(np.abs(tr.states[tail, 1])) < 0.01
    assert np.max(np.abs(tr.heading[tail, 1])) < 0.01
    assert np.max(np.abs(tr.x[tail] - tr.x_ref[tail, 0])) < 0.02
    assert tr.fallen_at_s is None and tr.faults.max() == 0


# ---------------------------------------------------------------- saturation priority


def test_a_hard_turn_at_speed_yields_the_yaw_and_keeps_the_balance() -> None:
    """Full speed, then the largest yaw rate, on a robot with a weak battery: the yaw torque
    the law asks for does not fit beside the pitch torque. It yields (applied < demanded, same
    sign); on those ticks the duties stay within duty_max, so both wheels deliver what they are
    asked for and their sum is the pitch law's torque, whole; the robot stays up."""
    sc = scenario.load(
        "square",
        [
            _rows((0.5, 0.5, 0.0), (3.0, 0.5, 2.0), (4.0, 0.5, -2.0), (5.0, 0.0, 0.0)),
            "duration_s=8",
            "robot.battery.voltage_v=6.0",
            "robot.drive_limits.max_yaw_accel_radps2=40",
            "robot.drive_limits.max_yaw_jerk_radps3=400",
        ],
    )
    tr = sim.run(sc)
    limited = tr.yaw_limited
    applied, demanded = tr.yaw_nm[:, 0], tr.yaw_nm[:, 1]
    assert limited.sum() > 20
    assert np.all(np.abs(applied[limited]) < np.abs(demanded[limited]))
    assert np.all(applied[limited] * demanded[limited] >= 0.0)
    assert np.all(applied[~limited] == demanded[~limited])
    duty_max = sc.config["drive"]["duty_max"]
    assert np.max(np.abs(tr.duty)) <= duty_max
    # yielded just enough: a wheel is at the limit on the yielded ticks (to a PWM count)
    near = np.max(np.abs(tr.duty[limited]), axis=1)
    assert np.median(near) > duty_max - 2e-3
    assert tr.fallen_at_s is None and tr.faults.max() == 0
    assert np.max(np.abs(tr.theta)) < 0.3


def test_the_lean_feedforward_follows_the_shaped_speed_and_acceleration() -> None:
    """The first side of the square with and without the travel feedforward (the plant's ground
    friction known to the designer): with ``theta_r`` following the shaped speed and
    acceleration (ALGORITHMS.md section 7.2) the robot leans before it accelerates and tracks
    the position reference much closer, and ``theta_r`` is the closed form of the references."""
    ff = 'reference.feedforward={kind="travel", ground_viscous_ns_per_m=0.5, ground_coulomb_n=0.0}'
    runs = [sim.run("square", ["duration_s=8", *extra]) for extra in ([], [ff])]
    window = (runs[0].time > 1.0) & (runs[0].time < 8.0)
    errors = [float(np.max(np.abs(tr.x[window] - tr.x_ref[window, 0]))) for tr in runs]
    assert errors[1] < 0.75 * errors[0], errors
    with_ff = runs[1]
    m = design.RobotModel()
    v = with_ff.v_ref
    acc = np.concatenate([[0.0], np.diff(v) / PERIOD_S])
    # theta_r = asin((r f_r(v) + (a r + b) a_d) / (b g)) with the shaped a_d (one tick's lag
    # between the reference's rate and the difference of its values: compare where a_d is
    # steady, on the ramps' flat parts and at cruise)
    steady = np.abs(np.diff(acc, prepend=0.0)) < 1e-12
    arg = (m.wheel_radius_m * 0.5 * v + (m.a * m.wheel_radius_m + m.b) * acc) / (
        m.b * m.gravity_mps2
    )
    np.testing.assert_allclose(with_ff.x_ref[steady, 2], np.arcsin(arg[steady]), rtol=0, atol=1e-9)
    assert np.max(with_ff.x_ref[:, 2]) > 0.1  # it leans into the 0.5 m/s^2
    assert np.all(runs[0].x_ref[:, 2] == 0.0)  # without feedforward, no lean reference
    assert all(tr.fallen_at_s is None and tr.faults.max() == 0 for tr in runs)

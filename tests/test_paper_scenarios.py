"""The paper's scenarios (docs/MODEL.md section 9), checked against the paper's printed numbers
and the closed forms of section 7. Each test names the acceptance item it covers."""

from __future__ import annotations

import math

import numpy as np
from conftest import run_preset
from twmr import design

PAPER_K = np.array([-7.0711, -9.6708, -27.0228, -2.8418])


def test_s1_converges_with_the_paper_peak_torque() -> None:
    tr = run_preset("s1")
    np.testing.assert_allclose(tr.scenario.design["gains"], PAPER_K, atol=5e-5)
    tail = tr.window(8.0)
    assert np.max(np.abs(tr.states[tail])) < 1e-3
    # reconstruction printed in the spec: max |u| = 2.70 N m
    assert abs(np.max(np.abs(tr.u)) - 2.70) < 0.01
    assert tr.fallen_at_s is None and int(tr.faults[-1]) == 0


def test_s2_lqr_alone_with_friction_does_not_regulate() -> None:
    """Acceptance: 'the x1 amplitude after 20 s is more than 1 cm'.

    With stick-slip Coulomb friction the robot comes to rest inside the stiction dead band
    about 1.3 cm from the target (both velocities exactly stuck), which is the Filippov solution
    of the spec's friction model; see the next test for the limit cycle."""
    tr = run_preset("s2")
    after = tr.window(20.0)
    assert np.max(np.abs(tr.x[after])) > 0.01
    assert tr.fallen_at_s is None


def test_s2_limit_cycle_from_the_matched_friction() -> None:
    """With the matched joint friction alone (ground Coulomb off), LQR keeps a limit cycle of
    a few centimetres (the reconstruction's |x1| up to about 0.04 m)."""
    tr = run_preset("s2", "plant.friction.ground_coulomb_n=0.0", "duration_s=60.0")
    windows = [tr.window(20.0, 40.0), tr.window(40.0, 60.0)]
    amplitudes = [float(np.ptp(tr.x[w])) for w in windows]
    for w, amp in zip(windows, amplitudes, strict=True):
        assert amp > 0.02
        # it keeps oscillating: the wheel speed changes sign in every window
        v = np.sign(tr.states[w, 1])
        v = v[v != 0]
        assert np.count_nonzero(np.diff(v)) >= 4
        assert np.max(np.abs(tr.x[w])) < 0.1
    # a limit cycle, not a decaying oscillation
    assert abs(amplitudes[1] - amplitudes[0]) < 0.05 * amplitudes[0]


def test_s3_ismc_rejects_joint_friction_with_no_reaching_phase() -> None:
    tr = run_preset("s3")
    after = tr.window(10.0)
    assert np.max(np.abs(tr.x[after])) < 1e-3
    # no reaching phase: sigma starts at 0 and stays small compared with the motion it watches
    assert tr.sigma[0] == 0.0
    assert np.max(np.abs(tr.sigma)) < 0.05 * np.max(np.abs(tr.states[:, 3]))
    # and the response is the friction-free LQR response (S1) to within a millimetre
    s1 = run_preset("s1", "duration_s=15.0")
    assert np.max(np.abs(tr.x - s1.x)) < 1e-3
    assert np.max(np.abs(tr.theta - s1.theta)) < 1e-2
    # the control signal switches
    assert tr.metrics()["switching_frequency_hz"] > 100


# The lean that balances the ground friction at S4's 0.1 m/s (paper-model section 7), and the
# share of it that the viscous term cg_v v makes: 0.0020 rad of 0.0412.
S4_LEAN = design.theta_r_travel(design.RobotModel(), 0.1, 0.5, 1.0)
S4_VISCOUS_SHARE = S4_LEAN - design.theta_r_travel(design.RobotModel(), 0.1, 0.0, 1.0)
# In steady travel (10-15 s: the ramp starts at 3 s and the closed loop's slowest poles settle
# in a few seconds) the mean lean is the closed form up to the sign switching's chattering:
# 1.5e-4 rad, under a tenth of the viscous share, so losing that term anywhere fails.
STEADY_LEAN_TOL = 1.5e-4


def test_s4_travel_lean_and_lag() -> None:
    tr = run_preset("s4")
    travel = tr.window(6.0, 15.0)
    lean = float(np.mean(tr.theta[travel]))
    # paper: theta = 0.041 rad during travel (6-15 s, the transient after the start included)
    assert abs(lean - 0.041) < 0.002
    # the closed form asin(r f_r / (m_p g l)) in steady travel
    assert S4_VISCOUS_SHARE > 10 * STEADY_LEAN_TOL
    steady = float(np.mean(tr.theta[tr.window(10.0, 15.0)]))
    assert abs(steady - S4_LEAN) < STEADY_LEAN_TOL
    lag = float(np.mean(tr.x_ref[travel, 0] - tr.x[travel]))
    assert lag > 0.05  # a tracking error exists while travelling (reconstruction: 0.15 m)
    # the reference reaches 1.2 m at t = 15 s and holds
    assert abs(tr.x_ref[-1, 0] - 1.2) < 1e-9


def test_s4_after_the_stop_the_lag_shrinks_into_the_friction_dead_band() -> None:
    """Paper: the travel lag vanishes after the stop. With the spec's stick-slip ground friction
    it cannot vanish exactly: at rest the ground's Coulomb force holds any lean with
    m_p g l sin(theta) = r F_c, |F_c| <= cg_c. What must hold is the sliding mode's equilibrium.
    In the sliding mode (s = [0, 0, 0, 1]) the mean nominal pitch acceleration
    A43 theta + B4 u0 vanishes, so mean u0 = -(A43/B4) mean theta; and with u0 =
    -k^T (x - x_ref) the position error is e1 = (A43/B4 - k3)/k1 theta (the S5 ratio), which
    puts the robot short of the plan by at most |e1/theta| asin(r cg_c / (m_p g l))."""
    tr = run_preset("s4")
    cfg = tr.scenario.config
    model = design.RobotModel.from_mapping(cfg["model"])
    k = np.array(tr.scenario.design["gains"])
    prof = cfg["reference"]["profile"]
    planned = prof["speed_mps"] * (prof["end_s"] - prof["start_s"])  # 0.1 m/s from 3 s to 15 s
    assert abs(tr.x_ref[-1, 0] - planned) < 1e-9
    after = tr.window(20.0, 25.0)
    theta = float(np.mean(tr.theta[after]))
    u0 = float(np.mean(tr.u0[after]))
    # The window mean of A43 theta + B4 u0 is (change of thetadot - change of sigma) / 5 s,
    # both of which stay at chattering size: 1 % of u0 is a wide bound. A switching term of
    # the wrong sign loses the sliding mode and misses this by a factor of about 20.
    assert abs(u0 + design.a43_over_b4(model) * theta) < 0.01 * abs(u0)
    # The lag has shrunk from the travel lag into the dead band, still short of the plan.
    fr = cfg["plant"]["friction"]
    p = design.RobotModel.from_mapping(cfg["plant"]["params"])
    weight_torque = p.body_mass_kg * p.gravity_mps2 * p.com_height_m
    max_rest_lean = math.asin(p.wheel_radius_m * fr["ground_coulomb_n"] / weight_torque)
    dead_band = abs(design.position_error_per_lean(model, k)) * max_rest_lean  # 0.143 m
    travel = tr.window(6.0, 15.0)
    travel_lag = float(np.mean(tr.x_ref[travel, 0] - tr.x[travel]))
    final_lag = planned - float(tr.x[-1])
    assert 0.0 < final_lag < min(dead_band, travel_lag)
    # and it leans forward against the stuck ground friction, within what that can hold
    assert 0.0 < theta < max_rest_lean


def test_s4b_lean_feedforward_removes_the_travel_error() -> None:
    tr = run_preset("s4b")
    travel = tr.window(6.0, 15.0)
    assert np.max(np.abs(tr.x_ref[travel, 0] - tr.x[travel])) < 0.01
    # and the robot still leans into the friction as section 7 says
    assert abs(np.mean(tr.theta[travel]) - 0.041) < 0.002
    steady = tr.window(10.0, 15.0)
    assert abs(np.mean(tr.theta[steady]) - S4_LEAN) < STEADY_LEAN_TOL
    # With the exact theta_r and gamma_c the steady travel error is 0; a lean reference off by
    # d_theta leaves e1 = (A43/B4 - k3)/k1 d_theta (section 7), 7 mm for the viscous share.
    # 1 mm allows a reference error of 3e-4 rad, a seventh of that share.
    model = design.RobotModel.from_mapping(tr.scenario.config["model"])
    ratio = abs(design.position_error_per_lean(model, tr.scenario.design["gains"]))
    assert ratio * S4_VISCOUS_SHARE > 5 * 1e-3
    assert abs(np.mean(tr.x_ref[steady, 0] - tr.x[steady])) < 1e-3


def test_s5_equilibrium_obeys_the_plant_independent_ratio() -> None:
    tr = run_preset("s5")
    cfg = tr.scenario.config
    model = design.RobotModel.from_mapping(cfg["model"])
    k = np.array(cfg["controller"]["gains"])
    tail = tr.window(cfg["duration_s"] - 5.0)
    e1 = float(np.mean(tr.x[tail] - tr.x_ref[tail, 0]))
    theta_e = float(np.mean(tr.theta[tail]))
    ratio_closed_form = design.position_error_per_lean(model, k)
    assert abs(ratio_closed_form - -3.648) < 5e-4
    assert abs(e1 / theta_e - ratio_closed_form) < 0.01 * abs(ratio_closed_form)
    # gamma_c from section 7 equals -k1 e1
    gamma_c = design.gamma_c_equilibrium(model, k, theta_e)
    assert abs(gamma_c - (-k[0] * e1)) < 0.01 * abs(gamma_c)
    # the body really leans on the slope (standard physics: about 0.186 rad)
    assert 0.15 < theta_e < 0.2015


def test_s5b_gamma_c_removes_the_steady_state_error() -> None:
    tr = run_preset("s5b")
    cfg = tr.scenario.config
    gamma_c = tr.scenario.design["gamma_c_nm"]
    assert cfg["reference"]["feedforward"]["gamma_c_nm"] == gamma_c
    assert gamma_c < 0
    tail = tr.window(cfg["duration_s"] - 5.0)
    assert np.max(np.abs(tr.x[tail])) < 0.01


def test_s7_push_is_rejected() -> None:
    tr = run_preset("s7")
    during = tr.window(18.0, 22.0)
    # the push really moves the robot
    assert np.max(np.abs(tr.x[during])) > 0.05
    assert tr.fallen_at_s is None and int(tr.faults[-1]) == 0
    # and it comes back to the origin
    tail = tr.window(28.0)
    assert np.max(np.abs(tr.x[tail])) < 0.01
    assert np.max(np.abs(tr.theta[tail])) < 0.01


def test_s8_slope_with_the_experimental_gains_and_real_sensors() -> None:
    """S8 runs on DC motors, encoders and a noisy IMU: theta_e = 0.1 rad (paper), the
    plant-independent ratio (A43/B4 - k3)/k1 holds, and S8b's gamma_c removes the error."""
    tr = run_preset("s8")
    cfg = tr.scenario.config
    model = design.RobotModel.from_mapping(cfg["model"])
    k = np.array(cfg["controller"]["gains"])
    tail = tr.window(25.0)
    e1 = float(np.mean(tr.x[tail]))
    theta_e = float(np.mean(tr.theta[tail]))
    assert abs(theta_e - 0.1) < 0.005
    ratio = design.position_error_per_lean(model, k)
    assert abs(e1 / theta_e - ratio) < 0.02 * abs(ratio)
    b = run_preset("s8b")
    # paper: gamma_c = -3.5 for its robot; the closed form for ours
    assert abs(b.scenario.design["gamma_c_nm"] - (-k[0] * e1)) < 0.03 * abs(-k[0] * e1)
    assert np.max(np.abs(b.x[b.window(25.0)])) < 0.01


def test_s3_with_super_twisting_rejects_the_friction_without_chattering() -> None:
    st = run_preset("s3st")
    sign = run_preset("s3")
    assert st.scenario.config["controller"]["switching"] == "super_twisting"
    assert np.max(np.abs(st.x[st.window(10.0)])) < 1e-3
    assert st.sigma[0] == 0.0
    s1 = run_preset("s1", "duration_s=15.0")
    assert np.max(np.abs(st.x - s1.x)) < 1e-3
    # continuous control: a small fraction of the sign law's total variation
    assert st.metrics()["u_total_variation_nm"] < 0.05 * sign.metrics()["u_total_variation_nm"]

//! The balance loop (`BalanceLoop`) end to end against the closed forms it chains: the LQR law
//! `u0 = -k^T (x - x_ref) + gamma_c` on the reference, the DC-motor inversion of
//! `DriveConfig::torque_to_duty` (`V = R / (K_t N eta) * u/2 + K_e N omega`, duty = V / V_batt),
//! the accelerometer pitch `atan2(-a_x, a_z)`, and the fault gate (latched faults zero the duty
//! until `clear_faults`).

use ismc_core::safety::fault;
use ismc_core::{
    BalanceLoop, ConfigError, ControllerConfig, DriveConfig, EstimatorConfig, Feedforward,
    LoopConfig, LoopConfigError, Mode, PhysicalParams, Profile, ReferenceConfig, SafetyConfig,
    SensorSample,
};

const K: [f64; 4] = [-7.0711, -9.6708, -27.0228, -2.8418];
const X_REF: [f64; 4] = [0.2, 0.0, 0.01, 0.0];
const GAMMA_C: f64 = 0.05;

fn config(mode: Mode) -> LoopConfig {
    LoopConfig {
        period_s: 0.001,
        model: PhysicalParams::default(),
        controller: ControllerConfig {
            mode,
            gains: K,
            ..ControllerConfig::default()
        },
        reference: ReferenceConfig {
            start_position_m: X_REF[0],
            profile: Profile::Hold,
            forward_only: false,
            feedforward: Feedforward::Constant {
                theta_r_rad: X_REF[2],
                gamma_c_nm: GAMMA_C,
            },
            ..ReferenceConfig::default()
        },
        drive: DriveConfig::default(),
        estimator: EstimatorConfig::default(),
        safety: SafetyConfig {
            tilt_limit_rad: 0.8,
            saturation_limit_ticks: 0,
        },
        yaw: ismc_core::YawConfig::default(),
    }
}

/// `u0 = -k^T (x - x_ref) + gamma_c` (ALGORITHMS.md section 3).
fn lqr(k: &[f64; 4], x: &[f64; 4]) -> f64 {
    -(0..4).map(|i| k[i] * (x[i] - X_REF[i])).sum::<f64>() + GAMMA_C
}

/// Per-wheel duty of torque `u` (split evenly) by the DC-motor model, plus the deadband in the
/// direction of the duty, before any clamp.
fn duty(d: &DriveConfig, u: f64, wheel_rad_s: [f64; 2], battery_v: f64) -> [f64; 2] {
    let m = &d.motor;
    core::array::from_fn(|i| {
        let volts = m.resistance_ohm
            / (m.torque_constant_nm_per_a * m.gear_ratio * m.gear_efficiency)
            * (u / 2.0)
            + m.back_emf_v_s_per_rad * m.gear_ratio * wheel_rad_s[i];
        let d0 = volts / battery_v;
        d0 + d.deadband_duty * d0.signum()
    })
}

fn close(a: f64, b: f64, what: &str) {
    assert!(
        (a - b).abs() < 1e-12 * (1.0 + b.abs()),
        "{what}: {a} want {b}"
    );
}

#[test]
fn a_tick_is_the_lqr_law_on_the_reference_through_the_motor_model() {
    let cfg = config(Mode::Lqr);
    let mut lp = BalanceLoop::new(&cfg).unwrap();
    let x = [0.15, -0.05, 0.03, 0.2];
    let (w, vb) = ([1.0, 1.2], 11.5);
    let o = lp.step_state(0.5, &x, w, vb);
    assert_eq!(o.estimate, x);
    assert_eq!(o.reference.x_ref, X_REF);
    assert_eq!(o.reference.gamma_c, GAMMA_C);
    let u = lqr(&K, &x);
    close(o.control.u0, u, "u0");
    assert_eq!((o.control.u1, o.control.u), (0.0, o.control.u0));
    let want = duty(&cfg.drive, u, w, vb);
    assert!(
        want.iter().all(|d| d.abs() < cfg.drive.duty_max),
        "unclamped: {want:?}"
    );
    for i in 0..2 {
        close(o.command.duty[i], want[i], "duty");
    }
    assert_eq!(o.faults, 0);
    assert_eq!(o.duty, o.command.duty);
}

#[test]
fn a_latched_fault_zeroes_the_duty_until_it_is_cleared() {
    let mut lp = BalanceLoop::new(&config(Mode::Lqr)).unwrap();
    let healthy = [0.15, 0.0, 0.03, 0.0];
    let tilted = [0.15, 0.0, 0.9, 0.0]; // past the 0.8 rad limit
    let o = lp.step_state(0.0, &tilted, [0.0; 2], 12.0);
    assert_eq!(o.faults, fault::TILT);
    assert_eq!(o.duty, [0.0; 2]);
    assert!(
        o.command.duty.iter().all(|&d| d != 0.0),
        "the command is still computed"
    );
    // latched: upright again, still no duty
    let o = lp.step_state(0.001, &healthy, [0.0; 2], 12.0);
    assert_eq!((o.faults, o.duty), (fault::TILT, [0.0; 2]));
    lp.clear_faults();
    let o = lp.step_state(0.002, &healthy, [0.0; 2], 12.0);
    assert_eq!(o.faults, 0);
    assert!(o.duty.iter().all(|&d| d != 0.0));
    assert_eq!(o.duty, o.command.duty);
    // a non-finite battery reading is a fault too
    let o = lp.step_state(0.003, &healthy, [0.0; 2], f64::NAN);
    assert_eq!((o.faults, o.duty), (fault::NON_FINITE, [0.0; 2]));
}

#[test]
fn reset_starts_a_new_sliding_integral_and_a_new_position_origin() {
    let mut lp = BalanceLoop::new(&config(Mode::Ismc)).unwrap();
    let x1 = [0.15, 0.0, 0.03, 0.0];
    let x2 = [0.15, 0.1, 0.03, 0.4];
    assert_eq!(lp.step_state(0.0, &x1, [0.0; 2], 12.0).control.sigma, 0.0);
    assert!(lp.step_state(0.001, &x2, [0.0; 2], 12.0).control.sigma != 0.0);
    lp.reset();
    // the first step after a reset is the new x_init: no reaching phase
    assert_eq!(lp.step_state(0.002, &x2, [0.0; 2], 12.0).control.sigma, 0.0);

    // measured: the first sample after a reset is the new position origin
    let level = |counts: i32| SensorSample {
        encoder_counts: [counts; 2],
        gyro_rad_s: [0.0; 3],
        accel_mps2: [0.0, 0.0, 9.81],
        battery_v: 12.0,
    };
    let mut lp = BalanceLoop::new(&config(Mode::Lqr)).unwrap();
    lp.step_measured(0.0, &level(0));
    let moved = lp.step_measured(0.001, &level(500)).estimate[0];
    let e = EstimatorConfig::default();
    let metres = 500.0 * 2.0 * core::f64::consts::PI * e.wheel_radius_m
        / (e.encoder_counts_per_rev * e.gear_ratio);
    close(moved, metres, "x after 500 counts");
    lp.reset();
    assert_eq!(lp.step_measured(0.002, &level(500)).estimate[0], 0.0);
}

#[test]
fn a_measured_tick_estimates_the_pitch_and_rate_and_controls_on_them() {
    let cfg = config(Mode::Lqr);
    let mut lp = BalanceLoop::new(&cfg).unwrap();
    let theta: f64 = 0.04;
    let g = 9.81;
    let s = SensorSample {
        encoder_counts: [1234, -77],
        gyro_rad_s: [0.0, 0.3, 0.0],
        accel_mps2: [-g * theta.sin(), 0.0, g * theta.cos()],
        battery_v: 11.0,
    };
    let o = lp.step_measured(0.0, &s);
    // first sample: the origin is here (x = 0, xdot = 0), the pitch the accelerometer's,
    // the rate the gyro's
    let want = [0.0, 0.0, (g * theta.sin()).atan2(g * theta.cos()), 0.3];
    for i in 0..4 {
        close(o.estimate[i], want[i], "estimate");
    }
    close(o.control.u, lqr(&K, &want), "u");
    let d = duty(&cfg.drive, o.control.u, [0.0; 2], 11.0);
    close(o.duty[0], d[0], "duty");
    // the estimator's gyro bias and the controller's gains are the loop's own
    lp.set_gyro_bias(0.3);
    lp.controller_mut().set_gains([0.0, 0.0, -10.0, 0.0]);
    let o = lp.step_measured(0.001, &s);
    assert_eq!(o.estimate[3], 0.0);
    close(
        o.control.u,
        -(-10.0) * (o.estimate[2] - X_REF[2]) + GAMMA_C,
        "u with the new gains",
    );
    // a non-finite sensor reading is a fault
    let bad = SensorSample {
        accel_mps2: [f64::NAN, 0.0, g],
        ..s
    };
    let o = lp.step_measured(0.002, &bad);
    assert_eq!(
        (o.faults & fault::NON_FINITE, o.duty),
        (fault::NON_FINITE, [0.0; 2])
    );
}

/// `step_estimated_duty` (the MCU's balance failsafe) gives what `step_estimated` gives, bit for
/// bit, for everything its callers use, over a run with a moving estimate, a held reference
/// (whose zeros it skips) and a lean feedforward, in both modes; in Lqr mode its `sigma` is 0.
#[test]
fn the_duty_only_step_is_the_full_step_bit_for_bit() {
    let held = |mut c: LoopConfig| {
        c.reference.feedforward = Feedforward::None;
        c
    };
    for cfg in [
        config(Mode::Lqr),
        held(config(Mode::Lqr)),
        config(Mode::Ismc),
        held(config(Mode::Ismc)),
    ] {
        let mut full = BalanceLoop::new(&cfg).unwrap();
        let mut lean = BalanceLoop::new(&cfg).unwrap();
        for k in 0..400 {
            let t = k as f64 * 0.001;
            // a lean that swings through zero (and an exact 0.0 rate on some ticks)
            let th = 0.05 * (7.0 * t).sin();
            let s = SensorSample {
                encoder_counts: [(k * 3) % 17 - 8, (k * 5) % 13 - 6],
                gyro_rad_s: [
                    0.0,
                    if k % 10 == 0 {
                        0.0
                    } else {
                        0.3 * (5.0 * t).cos()
                    },
                    0.0,
                ],
                accel_mps2: [-9.81 * th.sin(), 0.0, 9.81 * th.cos()],
                battery_v: 11.0 + 0.1 * (t * 3.0).sin(),
            };
            let e = full.observe(&s);
            assert_eq!(lean.observe(&s), e);
            let a = full.step_estimated(t, &e, &s);
            let b = lean.step_estimated_duty(t, &e, &s);
            let bits = |v: [f64; 2]| v.map(f64::to_bits);
            assert_eq!(
                bits(b.duty),
                bits(a.duty),
                "tick {k} {:?}",
                cfg.controller.mode
            );
            assert_eq!(b.command, a.command, "tick {k}");
            assert_eq!(b.faults, a.faults);
            assert_eq!(b.control.u.to_bits(), a.control.u.to_bits(), "tick {k}");
            assert_eq!(b.control.u0.to_bits(), a.control.u0.to_bits());
            if cfg.controller.mode == Mode::Lqr {
                assert_eq!(b.control.sigma, 0.0);
            } else {
                assert_eq!(b.control, a.control);
            }
        }
    }
}

#[test]
fn the_loop_refuses_the_controllers_that_cannot_be_built() {
    // LoopConfig::validate checks the controller without building it (Controller::check):
    // it must still refuse, with the controller's own reason, what Controller::new refuses.
    // The oracle: s = [0, 0, 1, 0] and the surface [1, 0, 0, 0] are orthogonal to the
    // input vector g0 = [0, g0_2, 0, g0_4] of the linear model (docs/MODEL.md), and the
    // other two are bad fields.
    let ctrl = |f: &dyn Fn(&mut ControllerConfig)| {
        let mut c = config(Mode::Ismc);
        f(&mut c.controller);
        c
    };
    let cases: [(LoopConfig, ConfigError); 4] = [
        (
            ctrl(&|c| c.s = [0.0, 0.0, 1.0, 0.0]),
            ConfigError::ProjectionBlind,
        ),
        (
            ctrl(&|c| {
                c.mode = Mode::Smc;
                c.smc.surface = [1.0, 0.0, 0.0, 0.0];
            }),
            ConfigError::SurfaceBlind,
        ),
        (
            ctrl(&|c| c.gains[1] = f64::NAN),
            ConfigError::NonFinite("gains"),
        ),
        (
            ctrl(&|c| c.rho.rho_x2 = -0.5),
            ConfigError::NegativeGain("rho_x2"),
        ),
    ];
    for (cfg, why) in cases {
        assert_eq!(cfg.validate(), Err(LoopConfigError::Controller(why)));
        assert!(BalanceLoop::new(&cfg).is_err());
    }
    // and the same fields elsewhere are fine: LQR ignores s, ISMC ignores the surface
    assert_eq!(
        ctrl(&|c| {
            c.mode = Mode::Lqr;
            c.s = [0.0, 0.0, 1.0, 0.0];
        })
        .validate(),
        Ok(())
    );
    assert_eq!(
        ctrl(&|c| c.smc.surface = [1.0, 0.0, 0.0, 0.0]).validate(),
        Ok(())
    );
}

/// A state and a measured sample that make every term of a tick nonzero.
const X: [f64; 4] = [0.25, -0.1, 0.02, 0.3];

#[test]
fn an_installed_controller_runs_from_the_next_tick() {
    let mut lp = BalanceLoop::new(&config(Mode::Lqr)).unwrap();
    let before = lp.step_state(0.0, &X, [0.0; 2], 11.1);
    close(before.control.u0, lqr(&K, &X), "old gains");
    let k2 = [-3.0, -4.0, -20.0, -2.0];
    let next = lp
        .prepare_controller(ControllerConfig {
            mode: Mode::Lqr,
            gains: k2,
            ..ControllerConfig::default()
        })
        .unwrap();
    // prepared, not yet installed: the loop runs on as it was
    let still = lp.step_state(0.001, &X, [0.0; 2], 11.1);
    close(still.control.u0, lqr(&K, &X), "prepared only");
    lp.install_controller(next);
    assert_eq!(lp.controller().config().gains, k2);
    let after = lp.step_state(0.002, &X, [0.0; 2], 11.1);
    close(after.control.u0, lqr(&k2, &X), "new gains");
}

#[test]
fn a_new_period_is_a_loop_built_at_that_period_and_a_bad_one_changes_nothing() {
    let mut cfg = config(Mode::Ismc);
    cfg.reference.feedforward = Feedforward::Travel {
        ground_viscous_ns_per_m: 0.5,
        ground_coulomb_n: 1.0,
    };
    let mut moved = BalanceLoop::new(&cfg).unwrap();
    let mut built = BalanceLoop::new(&LoopConfig {
        period_s: 0.002,
        ..cfg
    })
    .unwrap();
    for bad in [0.0, -0.001, f64::NAN, f64::INFINITY] {
        assert!(moved.set_period(bad).is_err(), "{bad}");
    }
    moved.set_period(0.002).unwrap();
    // the live setpoint shapes at the new period too; the estimator, the controller and the
    // reference agree bit for bit with the loop built at 2 ms
    moved.set_velocity(0.2, 0.0, 0.0).unwrap();
    built.set_velocity(0.2, 0.0, 0.0).unwrap();
    let s = SensorSample {
        encoder_counts: [0, 0],
        gyro_rad_s: [0.0, 0.05, 0.0],
        accel_mps2: [-0.3, 0.0, 9.8],
        battery_v: 11.1,
    };
    for k in 0..300 {
        let t = k as f64 * 0.002;
        let sample = SensorSample {
            encoder_counts: [k * 3, k * 3],
            ..s
        };
        assert_eq!(
            moved.step_measured(t, &sample),
            built.step_measured(t, &sample),
            "tick {k}"
        );
    }
}

#[test]
fn hold_at_holds_the_given_position_without_lean_and_forgets_the_live_setpoint() {
    let mut cfg = config(Mode::Lqr);
    cfg.reference.profile = Profile::RampHold {
        start_s: 0.0,
        end_s: 10.0,
        speed_mps: 0.3,
    };
    let mut lp = BalanceLoop::new(&cfg).unwrap();
    lp.set_velocity(0.2, 0.0, 0.0).unwrap();
    for k in 0..100 {
        lp.step_state(k as f64 * 0.001, &X, [0.0; 2], 11.1);
    }
    lp.hold_at(0.75);
    assert!(!lp.live_setpoint().active);
    let o = lp.step_state(0.1, &X, [0.0; 2], 11.1);
    assert_eq!(o.reference.x_ref, [0.75, 0.0, 0.0, 0.0]);
    assert_eq!(o.reference.gamma_c, 0.0);
    // and the law acts on that reference: -k^T (x - [0.75, 0, 0, 0])
    let want = -(0..4)
        .map(|i| K[i] * (X[i] - [0.75, 0.0, 0.0, 0.0][i]))
        .sum::<f64>();
    close(o.control.u0, want, "u0 on the hold");
}

#[test]
fn clear_velocity_returns_the_references_to_the_plan() {
    let mut cfg = config(Mode::Lqr);
    cfg.reference.feedforward = Feedforward::None;
    let mut lp = BalanceLoop::new(&cfg).unwrap();
    lp.set_velocity(0.2, 0.0, 0.0).unwrap();
    let mut live = None;
    for k in 0..200 {
        live = Some(lp.step_state(k as f64 * 0.001, &X, [0.0; 2], 11.1));
    }
    let live = live.unwrap();
    assert!(live.reference.x_ref[1] > 0.0 && live.reference.x_ref[0] > X_REF[0]);
    lp.clear_velocity();
    assert!(!lp.live_setpoint().active);
    let o = lp.step_state(0.2, &X, [0.0; 2], 11.1);
    assert_eq!(o.reference.x_ref, [X_REF[0], 0.0, 0.0, 0.0]);
}

#[test]
fn restarting_the_calibration_drops_the_samples_so_far() {
    let sample = |gy: f64| SensorSample {
        gyro_rad_s: [0.0, gy, 0.0],
        accel_mps2: [0.0, 0.0, 9.81],
        battery_v: 11.1,
        ..SensorSample::default()
    };
    let mut lp = BalanceLoop::new(&config(Mode::Lqr)).unwrap();
    lp.set_gyro_bias(0.07);
    assert_eq!(lp.gyro_bias_rad_s(), 0.07);
    for _ in 0..50 {
        lp.calibration_sample(&sample(0.5));
    }
    lp.restart_calibration();
    // the bias in use stays until the new window ends
    assert_eq!(lp.gyro_bias_rad_s(), 0.07);
    for _ in 0..64 {
        lp.calibration_sample(&sample(0.25));
    }
    assert_eq!(lp.finish_calibration(), Some(0.25));
    assert_eq!(lp.gyro_bias_rad_s(), 0.25);
}

#[test]
fn the_live_reference_keeps_forward_only_travel_and_its_lean_torque() {
    // forward_only: while the reference moves forward, a robot ahead of it pulls the position
    // reference to itself (and moving back, a robot behind it); gamma_c = -(A0[3][2]/g0[3]) theta_r
    let mut cfg = config(Mode::Lqr);
    cfg.reference.forward_only = true;
    cfg.reference.feedforward = Feedforward::Travel {
        ground_viscous_ns_per_m: 0.5,
        ground_coulomb_n: 1.0,
    };
    let lin = cfg.model.linearize();
    for (v, ahead) in [(0.2, 0.5), (-0.2, -0.5)] {
        let mut lp = BalanceLoop::new(&cfg).unwrap();
        lp.set_velocity(v, 0.0, 0.0).unwrap();
        let mut o = None;
        for k in 0..400 {
            let x = [X_REF[0] + ahead, 0.0, 0.0, 0.0];
            o = Some(lp.step_state(k as f64 * 0.001, &x, [0.0; 2], 11.1));
        }
        let o = o.unwrap();
        assert_eq!(o.reference.x_ref[0], X_REF[0] + ahead, "v = {v}");
        let th = o.reference.x_ref[2];
        assert!(th * v > 0.0, "the lean is into the travel");
        close(
            o.reference.gamma_c,
            -(lin.a0[3][2] / lin.g0[3]) * th,
            "gamma_c of the live lean",
        );
        // a robot behind the reference is left behind it
        let mut lp = BalanceLoop::new(&cfg).unwrap();
        lp.set_velocity(v, 0.0, 0.0).unwrap();
        let mut o = None;
        for k in 0..400 {
            let x = [X_REF[0] - ahead, 0.0, 0.0, 0.0];
            o = Some(lp.step_state(k as f64 * 0.001, &x, [0.0; 2], 11.1));
        }
        let x_d = o.unwrap().reference.x_ref[0];
        assert!((x_d - X_REF[0]) * v > 0.0, "the plan moved on: {x_d}");
    }
}

#[test]
fn after_a_new_period_the_live_setpoint_and_a_live_gain_change_use_it() {
    let cfg = config(Mode::Ismc);
    let mut lp = BalanceLoop::new(&cfg).unwrap();
    lp.set_period(0.002).unwrap();
    // the shaper's first step from rest raises the rate by one jerk step, j dt
    lp.set_velocity(0.2, 0.0, 0.0).unwrap();
    lp.step_state(0.0, &X, [0.0; 2], 11.1);
    let j = cfg.reference.limits.max_jerk_mps3;
    assert_eq!(lp.live_setpoint().speed.rate, j * 0.002);
    // a controller prepared now is discretised at 2 ms, as a loop built at 2 ms prepares it
    let built = BalanceLoop::new(&LoopConfig {
        period_s: 0.002,
        ..cfg
    })
    .unwrap();
    let c = ControllerConfig {
        gains: [-3.0, -4.0, -20.0, -2.0],
        ..cfg.controller
    };
    assert_eq!(
        lp.prepare_controller(c).unwrap().zoh_terms(),
        built.prepare_controller(c).unwrap().zoh_terms()
    );
}

#[test]
fn a_hold_drops_forward_only_travel() {
    let mut cfg = config(Mode::Lqr);
    cfg.reference.forward_only = true;
    cfg.reference.feedforward = Feedforward::None;
    let mut lp = BalanceLoop::new(&cfg).unwrap();
    lp.hold_at(0.5);
    // a live setpoint after the hold moves the reference; a robot ahead of it does not pull it
    lp.set_velocity(0.2, 0.0, 0.0).unwrap();
    let mut o = None;
    for k in 0..200 {
        o = Some(lp.step_state(k as f64 * 0.001, &[2.0, 0.0, 0.0, 0.0], [0.0; 2], 11.1));
    }
    let x_d = o.unwrap().reference.x_ref[0];
    assert!(x_d > 0.5 && x_d < 0.6, "{x_d}");
}

#[test]
fn forward_only_pulls_nothing_while_the_live_reference_stands() {
    // a live setpoint of zero speed: the reference does not move, so a robot ahead of it
    // or behind it leaves it where the plan has it
    let mut cfg = config(Mode::Lqr);
    cfg.reference.forward_only = true;
    cfg.reference.feedforward = Feedforward::None;
    for x in [X_REF[0] + 0.4, X_REF[0] - 0.4] {
        let mut lp = BalanceLoop::new(&cfg).unwrap();
        lp.set_velocity(0.0, 0.0, 0.0).unwrap();
        let o = lp.step_state(0.0, &[x, 0.0, 0.0, 0.0], [0.0; 2], 11.1);
        assert!(lp.live_setpoint().active);
        assert_eq!(o.reference.x_ref[0], X_REF[0], "robot at {x}");
    }
}

#[test]
fn the_estimator_integrates_the_gyro_rate_with_its_sign() {
    // level accelerometer, constant pitch rate w: theta_1 = alpha (0 + T w) (the complementary
    // filter's first step after the accelerometer start)
    let cfg = EstimatorConfig::default();
    let alpha = cfg.complementary_tau_s / (cfg.complementary_tau_s + 0.001);
    let mut e = ismc_core::Estimator::new(cfg, 0.001);
    let s = SensorSample {
        gyro_rad_s: [0.0, 0.4, 0.0],
        accel_mps2: [0.0, 0.0, 9.81],
        battery_v: 11.1,
        ..SensorSample::default()
    };
    assert_eq!(e.update(&s).state[2], 0.0);
    let th = e.update(&s).state[2];
    close(th, alpha * (0.001 * 0.4), "theta after one gyro step");
}

#[test]
fn with_the_yaw_loop_on_a_fault_zeroes_the_duty_and_a_yielding_yaw_says_so() {
    let mut cfg = config(Mode::Lqr);
    cfg.yaw.enabled = true;
    let mut lp = BalanceLoop::new(&cfg).unwrap();
    // a heading error the wheels can carry: applied = demand, not limited
    let o = lp.step_state_heading(0.0, &X_REF, 0.05, 0.0, [0.0; 2], 11.1);
    assert_eq!(o.faults, 0);
    assert!(o.yaw_demand_nm != 0.0 && o.yaw_nm == o.yaw_demand_nm && !o.yaw_limited);
    // a heading error beyond what fits beside the pitch torque: it yields, and says so
    let mut lp = BalanceLoop::new(&cfg).unwrap();
    let o = lp.step_state_heading(0.0, &[0.2, 0.0, 0.2, 0.0], 30.0, 0.0, [0.0; 2], 11.1);
    assert_eq!(o.faults, 0);
    assert!(
        o.yaw_nm.abs() < o.yaw_demand_nm.abs() && o.yaw_limited,
        "{o:?}"
    );
    // beyond the tilt limit: a fault, and no duty, whatever the torques
    let mut lp = BalanceLoop::new(&cfg).unwrap();
    let o = lp.step_state_heading(0.0, &[0.2, 0.0, 0.9, 0.0], 0.05, 0.0, [0.0; 2], 11.1);
    assert_ne!(o.faults, 0);
    assert!(o.command.duty != [0.0; 2]);
    assert_eq!(o.duty, [0.0; 2]);
}

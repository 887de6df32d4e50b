//! The heading loop and the live velocity setpoint of `BalanceLoop` against their closed forms
//! (`docs/ALGORITHMS.md` sections 6-7): the complementary filter's geometric response, the
//! shaper's acceleration and jerk limits (as differences of the shaped value), the deadman, the
//! clamps and refusals of `set_velocity`, the saturation priority against the duty map itself,
//! and the travel lean with an acceleration term.

use ismc_core::reference::{theta_r_drive, theta_r_travel};
use ismc_core::{
    BalanceLoop, ControllerConfig, DriveConfig, EstimatorConfig, Feedforward, HeadingEstimator,
    LoopConfig, Mode, PhysicalParams, Profile, ReferenceConfig, SafetyConfig, SensorSample,
    SetpointLimits, Shaper, YawConfig,
};
use proptest::prelude::*;

const T: f64 = 0.001;

fn config(yaw: bool) -> LoopConfig {
    LoopConfig {
        period_s: T,
        model: PhysicalParams::default(),
        controller: ControllerConfig {
            mode: Mode::Lqr,
            ..ControllerConfig::default()
        },
        reference: ReferenceConfig::default(),
        drive: DriveConfig::default(),
        estimator: EstimatorConfig::default(),
        safety: SafetyConfig {
            tilt_limit_rad: 0.8,
            saturation_limit_ticks: 0,
        },
        yaw: YawConfig {
            enabled: yaw,
            ..YawConfig::default()
        },
    }
}

#[test]
fn the_heading_filter_converges_geometrically_to_the_encoder_heading() {
    // fixed wheel angles: psi_enc = (r/W)(phi_R - phi_L); psi_k - psi_enc = (psi_0 - psi_enc) alpha^k
    let cfg = YawConfig::default();
    let mut h = HeadingEstimator::new(&cfg, 0.08, T);
    assert_eq!(h.update([0.0, 0.0], 0.0), (0.0, 0.0));
    let enc = 0.08 / 0.2 * (0.7 - (-0.3));
    let alpha = 1.0 / (1.0 + T);
    for k in 1..=2000 {
        let (psi, _) = h.update([-0.3, 0.7], 0.0);
        let want = enc * (1.0 - alpha.powi(k));
        assert!((psi - want).abs() < 1e-12, "tick {k}: {psi} vs {want}");
    }
    // the gyro alone, wheels still: psi -> rate * tau (the integrated rate against the
    // encoders' 0), and the rate is the gyro minus its bias, times its sign
    let cfg = YawConfig {
        gyro_sign: -1.0,
        gyro_bias_rad_s: 0.01,
        ..YawConfig::default()
    };
    let mut h = HeadingEstimator::new(&cfg, 0.08, T);
    let mut last = (0.0, 0.0);
    for _ in 0..40_000 {
        last = h.update([0.0, 0.0], -0.21);
    }
    assert!((last.1 - 0.2).abs() < 1e-15);
    let steady = 0.2 * T * alpha / (1.0 - alpha);
    assert!((last.0 - steady).abs() < 1e-9, "{} vs {steady}", last.0);
}

proptest! {
    /// The shaper never breaks its limits, measured as the discrete derivatives of the shaped
    /// value, and arrives at every target.
    #[test]
    fn the_shaper_keeps_its_acceleration_and_jerk_limits(
        targets in prop::collection::vec(-2.0..2.0f64, 1..6),
        a_max in 0.1..5.0f64,
        j_max in 0.5..50.0f64,
    ) {
        let mut s = Shaper::default();
        let (mut last_v, mut last_a) = (0.0, 0.0);
        for target in targets {
            let mut arrived = false;
            for _ in 0..40_000 {
                s.step(target, a_max, j_max, T);
                let a = (s.value - last_v) / T;
                prop_assert!(a.abs() <= a_max * (1.0 + 1e-9) + 1e-9, "a {a}");
                prop_assert!((a - last_a).abs() <= j_max * T * (1.0 + 1e-6) + 1e-9, "jerk");
                last_v = s.value;
                last_a = a;
                if s.value == target && s.rate == 0.0 {
                    arrived = true;
                    break;
                }
            }
            prop_assert!(arrived, "never reached {target}");
        }
    }
}

#[test]
fn set_velocity_clamps_refuses_and_the_deadman_ramps_to_zero() {
    let mut lp = BalanceLoop::new(&config(true)).unwrap();
    let lim = SetpointLimits::default();
    lp.set_velocity(9.0, -9.0, 0.0).unwrap();
    assert_eq!(
        lp.live_setpoint().target,
        (lim.max_speed_mps, -lim.max_yaw_rate_radps)
    );
    for bad in [f64::NAN, f64::INFINITY] {
        assert!(lp.set_velocity(bad, 0.0, 0.1).is_err());
        assert!(lp.set_velocity(0.0, bad, 0.1).is_err());
        assert!(lp.set_velocity(0.0, 0.0, bad).is_err());
    }
    assert_eq!(lp.live_setpoint().last_s, 0.0, "a refusal changes nothing");
    lp.set_velocity(0.3, 0.2, 0.0).unwrap();
    let state = [0.0; 4];
    let mut t = 0.0;
    // drive for 2 s refreshing the setpoint every tick: no deadman
    for k in 0..2000 {
        t = k as f64 * T;
        lp.set_velocity(0.3, 0.2, t).unwrap();
        lp.step_state_heading(t, &state, 0.0, 0.0, [0.0; 2], 11.1);
    }
    assert!(!lp.live_setpoint().deadman);
    let o = lp.step_state_heading(t + T, &state, 0.0, 0.0, [0.0; 2], 11.1);
    assert_eq!((o.v_ref_mps, o.omega_ref_radps), (0.3, 0.2));
    let last = t;
    // then silence: the target holds until deadman_s after the last call, then (0, 0)
    let mut k = 0;
    loop {
        k += 1;
        let now = last + k as f64 * T;
        let o = lp.step_state_heading(now, &state, 0.0, 0.0, [0.0; 2], 11.1);
        if now - last < lim.deadman_s - 1e-9 {
            assert_eq!(o.v_ref_mps, 0.3, "before the deadman at {now}");
        }
        if o.v_ref_mps == 0.0 && o.omega_ref_radps == 0.0 {
            assert!(lp.live_setpoint().deadman);
            // the ramp down took about v/a + a/j after the deadman
            let ramp = now - last - lim.deadman_s;
            let optimal = 0.3 / lim.max_accel_mps2 + lim.max_accel_mps2 / lim.max_jerk_mps3;
            assert!(ramp > optimal && ramp < 1.05 * optimal + 0.01, "{ramp}");
            break;
        }
        assert!(k < 5000);
    }
    // the references stop where the integrals stopped: 0.3 m/s was driven, x_ref moved
    let o = lp.step_state_heading(last + 10.0, &state, 0.0, 0.0, [0.0; 2], 11.1);
    assert!(o.reference.x_ref[0] > 0.5 && o.heading_ref_rad > 0.3);
    // reset forgets the live setpoint
    lp.reset();
    let o = lp.step_state_heading(last + 11.0, &state, 0.0, 0.0, [0.0; 2], 11.1);
    assert_eq!((o.reference.x_ref[0], o.heading_ref_rad), (0.0, 0.0));
}

#[test]
fn a_yaw_rate_needs_the_yaw_loop() {
    let mut off = BalanceLoop::new(&config(false)).unwrap();
    let e = off.set_velocity(0.2, 0.1, 0.0).unwrap_err();
    assert_eq!(e.field, "omega_radps");
    assert!(e.allowed.contains("yaw loop is off"), "{e}");
    off.set_velocity(0.2, 0.0, 0.0).unwrap();
    let o = off.step_state(0.0, &[0.0; 4], [0.0; 2], 11.1);
    assert_eq!(
        (o.yaw_nm, o.yaw_demand_nm, o.yaw_limited),
        (0.0, 0.0, false)
    );
}

#[test]
fn the_live_setpoint_adds_to_the_planned_profile_and_leans_into_its_acceleration() {
    let mut cfg = config(true);
    cfg.reference = ReferenceConfig {
        profile: Profile::RampHold {
            start_s: 0.0,
            end_s: 100.0,
            speed_mps: 0.1,
        },
        feedforward: Feedforward::Travel {
            ground_viscous_ns_per_m: 0.5,
            ground_coulomb_n: 1.0,
        },
        ..ReferenceConfig::default()
    };
    let m = cfg.model;
    let mut lp = BalanceLoop::new(&cfg).unwrap();
    let mut integral = 0.0;
    for k in 0..3000 {
        let t = k as f64 * T;
        lp.set_velocity(0.2, 0.0, t).unwrap();
        let o = lp.step_state_heading(t, &[0.0; 4], 0.0, 0.0, [0.0; 2], 11.1);
        let live = lp.live_setpoint().speed;
        integral += live.value * T;
        let plan_v = if t > 0.0 { 0.1 } else { 0.0 };
        assert!((o.reference.x_ref[0] - (0.1 * t + integral)).abs() < 1e-12);
        assert_eq!(o.v_ref_mps, plan_v + live.value);
        let lean = theta_r_drive(&m, plan_v + live.value, live.rate, 0.5, 1.0);
        assert_eq!(o.reference.x_ref[2], lean);
    }
    // at a steady speed the lean is section 7's; accelerating, it adds asin's (a r + b) a / (b g)
    let steady = theta_r_drive(&m, 0.3, 0.0, 0.5, 1.0);
    assert!((steady - theta_r_travel(&m, 0.3, 0.5, 1.0)).abs() < 1e-15);
    let (a, b, r, g) = (m.a(), m.b(), m.wheel_radius_m, m.gravity_mps2);
    let want = ((r * (0.5 * 0.3 + 1.0) + (a * r + b) * 0.4) / (b * g)).asin();
    assert!((theta_r_drive(&m, 0.3, 0.4, 0.5, 1.0) - want).abs() < 1e-15);
}

proptest! {
    /// The yaw torque that fits: never larger than asked, of its sign, zero when the pitch
    /// torque alone saturates, and then the duty map (the oracle for "fits") saturates neither
    /// wheel; when it yields, a little more would saturate a wheel (it yields no more than
    /// needed).
    #[test]
    fn the_yaw_yields_to_the_pitch_torque_and_no_more(
        u in -6.0..6.0f64,
        yaw in -4.0..4.0f64,
        ws in prop::array::uniform2(-40.0..40.0f64),
        battery in 7.0..12.6f64,
        deadband in 0.0..0.1f64,
        emf in any::<bool>(),
    ) {
        let d = DriveConfig { deadband_duty: deadband, back_emf_compensation: emf, ..DriveConfig::default() };
        let vpw = d.volts_per_wheel_nm();
        let y = d.yaw_that_fits(vpw, u, yaw, ws, battery);
        prop_assert!(y.abs() <= yaw.abs());
        prop_assert!(y * yaw >= 0.0);
        let pitch_alone = d.torque_to_duty(u, 0.0, ws, battery);
        if pitch_alone.saturated {
            prop_assert_eq!(y, 0.0);
        } else {
            prop_assert!(!d.torque_to_duty(u, y, ws, battery).saturated, "y {} does not fit", y);
            if y != yaw {
                let more = y + 1e-6 * yaw.signum() * (1.0 + y.abs());
                prop_assert!(d.torque_to_duty(u, more, ws, battery).saturated);
            }
        }
    }
}

#[test]
fn with_the_yaw_loop_on_the_duty_is_the_map_of_the_pitch_and_applied_yaw_torques() {
    let mut lp = BalanceLoop::new(&config(true)).unwrap();
    let drive = DriveConfig::default();
    for k in 0..300 {
        let t = k as f64 * T;
        let x = [0.01 * t, 0.0, 0.02 * (9.0 * t).sin(), 0.1];
        let o = lp.step_state_heading(t, &x, 0.3 * (4.0 * t).sin(), 0.2, [1.0, -1.0], 11.1);
        let k = YawConfig::default().gains;
        let want = -(k[0] * o.heading_rad + k[1] * 0.2);
        assert!(
            (o.yaw_demand_nm - want).abs() < 1e-15,
            "{} vs {want}",
            o.yaw_demand_nm
        );
        assert_eq!(
            o.command,
            drive.torque_to_duty(o.control.u, o.yaw_nm, [1.0, -1.0], 11.1)
        );
        let split = o.command.wheel_torque_nm[1] - o.command.wheel_torque_nm[0];
        assert!(
            (split - o.yaw_nm).abs() < 1e-12,
            "right minus left is the yaw torque"
        );
    }
    // a non-finite heading is a fault, as a non-finite pitch state is
    let o = lp.step_state_heading(1.0, &[0.0; 4], f64::NAN, 0.0, [0.0; 2], 11.1);
    assert_ne!(o.faults, 0);
    assert_eq!(o.duty, [0.0; 2]);
}

/// A still, level robot's sample whose gyro z reads `gz` [rad/s] (and its pitch channel a
/// bias of 0.01 rad/s).
fn sample(gz: f64) -> SensorSample {
    SensorSample {
        gyro_rad_s: [0.0, 0.01, gz],
        accel_mps2: [0.0, 0.0, 9.81],
        battery_v: 11.1,
        ..SensorSample::default()
    }
}

#[test]
fn the_gyro_z_bias_is_calibrated_with_the_pitch_bias_when_the_loop_is_on() {
    let mut on = BalanceLoop::new(&config(true)).unwrap();
    let mut off = BalanceLoop::new(&config(false)).unwrap();
    for k in 0..100 {
        let gz = 0.03 + if k % 2 == 0 { 0.002 } else { -0.002 };
        on.calibration_sample(&sample(gz));
        off.calibration_sample(&sample(gz));
    }
    assert_eq!(on.finish_calibration(), off.finish_calibration());
    assert!((on.yaw_gyro_bias_rad_s() - 0.03).abs() < 1e-15);
    assert_eq!(
        off.yaw_gyro_bias_rad_s(),
        0.0,
        "the loop off keeps its z bias untouched"
    );
}

#[test]
fn the_calibrated_z_bias_reaches_the_heading_estimate() {
    // after the calibration, a still robot whose gyro reads its bias has a zero yaw-rate
    // estimate and holds its heading: the bias is subtracted in the estimator, not only stored
    let mut lp = BalanceLoop::new(&config(true)).unwrap();
    for _ in 0..100 {
        lp.calibration_sample(&sample(0.03));
    }
    lp.finish_calibration();
    for k in 0..50 {
        let o = lp.step_measured(k as f64 * T, &sample(0.03));
        // (the mean of 100 samples of 0.03 rounds to within an ulp of it)
        assert!(
            o.yaw_rate_radps.abs() < 1e-16,
            "tick {k}: {}",
            o.yaw_rate_radps
        );
        assert!(o.heading_rad.abs() < 1e-17, "tick {k}: {}", o.heading_rad);
    }
}

#[test]
fn the_heading_estimator_bias_reset_and_last_estimate() {
    let cfg = YawConfig {
        gyro_bias_rad_s: 0.01,
        ..YawConfig::default()
    };
    let (r, w) = (0.08, cfg.wheel_base_m);
    let mut h = HeadingEstimator::new(&cfg, r, T);
    assert_eq!(h.gyro_bias_rad_s(), 0.01);
    h.set_gyro_bias(0.05);
    assert_eq!(h.gyro_bias_rad_s(), 0.05);
    // the first sample takes the encoder heading, with the rate the gyro minus the new bias
    let first = h.update([0.1, 0.4], 0.3);
    assert_eq!(first, (r / w * (0.4 - 0.1), 0.3 - 0.05));
    assert_eq!(h.estimate(), first);
    // a filtered sample: alpha (psi + T rate) + (1 - alpha) psi_enc
    let alpha = cfg.heading_tau_s / (cfg.heading_tau_s + T);
    let (psi, rate) = h.update([0.0, 0.9], -0.2);
    let want = alpha * (first.0 + T * (-0.2 - 0.05)) + (1.0 - alpha) * (r / w * 0.9);
    assert!((psi - want).abs() < 1e-15, "{psi} vs {want}");
    assert_eq!(h.estimate(), (psi, rate));
    // after a reset the next sample is the encoder heading again, whatever came before
    h.reset();
    let again = h.update([-0.2, 0.6], 0.0);
    assert_eq!(again.0, r / w * (0.6 - (-0.2)));
}

#[test]
fn the_yaw_law_is_its_closed_form() {
    // -(k_psi (psi - psi_d) + k_r (psid - omega_d)) + (2 r / W) (J domega_d/dt + c omega_d),
    // every term nonzero and of its own size, so that a sign or a term wrong shows
    let cfg = YawConfig {
        gains: [1.7, 0.3],
        wheel_base_m: 0.25,
        yaw_inertia_kgm2: 0.04,
        yaw_friction_nms_per_rad: 0.015,
        ..YawConfig::default()
    };
    let r_w = 0.09;
    let reference = ismc_core::RefSample {
        heading_rad: 0.4,
        yaw_rate_radps: 0.7,
        yaw_accel_radps2: 2.5,
        ..Default::default()
    };
    let (psi, psid) = (0.15, -0.35);
    let ff = 2.0 * r_w / 0.25 * (0.04 * 2.5 + 0.015 * 0.7);
    let want = -(1.7 * (psi - 0.4) + 0.3 * (psid - 0.7)) + ff;
    let law = ismc_core::YawController::new(&cfg, r_w);
    let got = law.demand(psi, psid, &reference);
    assert!((got - want).abs() < 1e-15, "{got} vs {want}");
    // without the feedforward, the feedback alone
    let plain = ismc_core::YawController::new(
        &YawConfig {
            feedforward: false,
            ..cfg
        },
        r_w,
    );
    let fb = -(1.7 * (psi - 0.4) + 0.3 * (psid - 0.7));
    assert!((plain.demand(psi, psid, &reference) - fb).abs() < 1e-15);
}

#[test]
fn each_yaw_field_out_of_range_is_refused_by_its_name() {
    let ok = YawConfig::default();
    assert_eq!(ok.validate(), Ok(()));
    let cases: [(&str, YawConfig); 8] = [
        (
            "yaw.gains[0]",
            YawConfig {
                gains: [f64::NAN, 0.2],
                ..ok
            },
        ),
        (
            "yaw.gains[1]",
            YawConfig {
                gains: [1.0, f64::INFINITY],
                ..ok
            },
        ),
        (
            "yaw.wheel_base_m",
            YawConfig {
                wheel_base_m: 0.0,
                ..ok
            },
        ),
        (
            "yaw.yaw_inertia_kgm2",
            YawConfig {
                yaw_inertia_kgm2: -0.1,
                ..ok
            },
        ),
        (
            "yaw.yaw_friction_nms_per_rad",
            YawConfig {
                yaw_friction_nms_per_rad: -1e-3,
                ..ok
            },
        ),
        (
            "yaw.heading_tau_s",
            YawConfig {
                heading_tau_s: 0.0,
                ..ok
            },
        ),
        (
            "yaw.gyro_sign",
            YawConfig {
                gyro_sign: 0.5,
                ..ok
            },
        ),
        (
            "yaw.gyro_bias_rad_s",
            YawConfig {
                gyro_bias_rad_s: f64::NAN,
                ..ok
            },
        ),
    ];
    for (field, cfg) in cases {
        let err = cfg.validate().expect_err(field);
        assert_eq!(err.field, field);
        // and the loop refuses it, naming the same field
        let lc = LoopConfig {
            yaw: cfg,
            ..config(true)
        };
        match BalanceLoop::new(&lc) {
            Err(ismc_core::LoopConfigError::Yaw(e)) => assert_eq!(e.field, field),
            other => panic!("{field}: {other:?}"),
        }
    }
    // zero friction is allowed, as documented (non-negative)
    let frictionless = YawConfig {
        yaw_friction_nms_per_rad: 0.0,
        ..ok
    };
    assert_eq!(frictionless.validate(), Ok(()));
}

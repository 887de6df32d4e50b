//! The SIL plant's yaw against its closed forms (`docs/ALGORITHMS.md` sections 4.1-4.2, 7.3):
//! equal wheels decouple the pitch from the yaw bit for bit, the encoders read each wheel's
//! rolling angle, the gyro z the yaw rate, a motor's constant scales its torque and the square
//! of it its back-EMF damping, and the script player's timing.

use ismc_sim::actuator::{DcMotorModel, WheelDrive};
use ismc_sim::plant::{Plant, PlantInput, N_STATES, N_YAW, PSI, PSI_DOT, WORLD_X, WORLD_Y};
use ismc_sim::rng::Rng;
use ismc_sim::sensors::SensorModel;
use ismc_sim::{Friction, PlantConfig, Setpoint, SetpointPlayer};

fn plant(cfg: PlantConfig) -> Plant {
    Plant::new(&PlantConfig {
        friction: Friction {
            joint_viscous_nms_per_rad: 0.2,
            ground_viscous_ns_per_m: 0.5,
            ..Friction::default()
        },
        initial_state: [0.0, 0.1, 0.05, -0.1],
        ..cfg
    })
}

#[test]
fn with_equal_wheels_a_yaw_torque_leaves_the_pitch_bit_for_bit() {
    // equal motors (no damping difference) and equal radii: the pitch states under any yaw
    // torque are those without one, to the bit
    let mut straight = plant(PlantConfig::default());
    let mut turning = plant(PlantConfig::default());
    for k in 0..2000 {
        let t = k as f64 * 1e-3;
        let base = PlantInput {
            torque_nm: 0.3 * (3.0 * t).sin(),
            emf_damping_nms_per_rad: 0.08,
            ..PlantInput::default()
        };
        straight.advance(t, 1e-3, 2, &base);
        turning.advance(
            t,
            1e-3,
            2,
            &PlantInput {
                yaw_torque_nm: 0.2 * (5.0 * t).cos(),
                ..base
            },
        );
    }
    for i in 0..4 {
        assert_eq!(
            straight.state[i].to_bits(),
            turning.state[i].to_bits(),
            "state {i}"
        );
    }
    assert!(turning.yaw[PSI].abs() > 0.05, "it turned");
    assert_eq!(straight.yaw[PSI], 0.0);
    // driving straight, the world position is the path: X = x - x0, Y = 0
    assert!((straight.yaw[WORLD_X] - (straight.state[0] - 0.0)).abs() < 1e-12);
    assert_eq!(straight.yaw[WORLD_Y], 0.0);
}

#[test]
fn a_constant_yaw_torque_spins_up_to_its_closed_form() {
    // J psidd = (W / 2r) dT - (c + (W/2r)^2 D) psid with the back-EMF damping D: the rate
    // settles at (W/2r) dT / (c + (W/2r)^2 D)
    let cfg = PlantConfig {
        initial_state: [0.0; 4],
        ..PlantConfig::default()
    };
    let mut p = Plant::new(&cfg);
    let input = PlantInput {
        yaw_torque_nm: 0.05,
        emf_damping_nms_per_rad: 0.08,
        ..PlantInput::default()
    };
    for k in 0..20_000 {
        p.advance(k as f64 * 1e-3, 1e-3, 1, &input);
    }
    let g = cfg.wheel_base_m / (2.0 * cfg.params.wheel_radius_m);
    let steady = g * 0.05 / (cfg.yaw_friction_nms_per_rad + g * g * 0.08);
    assert!((p.yaw[PSI_DOT] - steady).abs() < 1e-9, "{}", p.yaw[PSI_DOT]);
    // turning on the spot: the axle centre stays where it was
    assert!(p.state[0].abs() < 1e-12 && p.yaw[WORLD_X].abs() < 1e-12);
}

#[test]
fn the_encoders_read_each_wheels_rolling_angle() {
    let cfg = PlantConfig {
        wheel_radius_scale: [1.0, 1.05],
        ..PlantConfig::default()
    };
    let mut p = Plant::new(&cfg);
    p.state[0] = 0.4;
    p.state[2] = 0.03;
    p.yaw[PSI] = 0.5;
    let (r, half) = (cfg.params.wheel_radius_m, 0.5 * cfg.wheel_base_m);
    let w = p.wheel_angles_rad();
    assert!((w[0] - ((0.4 - half * 0.5) / r - 0.03)).abs() < 1e-15);
    assert!((w[1] - ((0.4 + half * 0.5) / (1.05 * r) - 0.03)).abs() < 1e-15);
    // and the simulated encoders count them
    let sm = SensorModel {
        counts_per_rev: 64.0,
        gear_ratio: 30.0,
        gyro_bias_rad_s: 0.0,
        gyro_z_bias_rad_s: 0.01,
        gyro_noise_rad_s: 0.0,
        accel_noise_mps2: 0.0,
        imu_height_m: 0.1,
        battery_noise_v: 0.0,
        wheel_radius_m: r,
        slope_rad: 0.0,
        gravity_mps2: 9.81,
        encoder_reversed: [false; 2],
        gyro_pitch_reversed: false,
        accel_pitch_offset_rad: 0.0,
    };
    p.yaw[PSI_DOT] = 0.7;
    p.state[1] = 0.2;
    let s = sm.sample(
        &mut Rng::new(1),
        &p,
        0.0,
        &PlantInput::default(),
        11.1,
        false,
    );
    assert_eq!(s.encoder_counts, sm.encoder_counts(w));
    // the gyro's vertical axis, pitched with the body, reads psid cos(theta) plus its bias;
    // the lateral accelerometer the centripetal xdot psid
    assert!((s.gyro_rad_s[2] - (0.7 * 0.03f64.cos() + 0.01)).abs() < 1e-15);
    assert!((s.gyro_rad_s[0] + 0.7 * 0.03f64.sin()).abs() < 1e-15);
    assert!((s.accel_mps2[1] - 0.2 * 0.7).abs() < 1e-15);
    // still, with no z bias: exactly what a planar plant's sensors read
    let mut still = Plant::new(&PlantConfig::default());
    still.state[2] = 0.03;
    let planar = SensorModel {
        gyro_z_bias_rad_s: 0.0,
        gyro_noise_rad_s: 0.001,
        ..sm
    };
    let a = planar.sample(
        &mut Rng::new(3),
        &still,
        0.0,
        &PlantInput::default(),
        11.1,
        false,
    );
    // the draws in their order: gyro y, x, z, accelerometer x, y, z, battery
    let mut rng = Rng::new(3);
    let draws: Vec<f64> = (0..7).map(|_| rng.normal()).collect();
    assert_eq!(a.gyro_rad_s[0].to_bits(), (0.001 * draws[1]).to_bits());
    assert_eq!(a.gyro_rad_s[2].to_bits(), (0.001 * draws[2]).to_bits());
    assert_eq!(a.accel_mps2[1].to_bits(), (0.0 * draws[4]).to_bits());
    assert_eq!((N_STATES, N_YAW), (6, 4));
}

#[test]
fn a_motor_constant_scales_its_torque_and_the_square_its_damping() {
    let nominal = DcMotorModel {
        motor: ismc_core::MotorParams::default(),
        deadband_duty: 0.0,
        battery_v: 12.0,
        pwm_resolution_counts: 1000,
        reversed: [false; 2],
        constant_scale: [1.0, 1.0],
    };
    let mismatched = DcMotorModel {
        constant_scale: [1.0, 1.05],
        ..nominal
    };
    let [l0, r0] = nominal.wheel_inputs([WheelDrive::Duty(0.4); 2]);
    let [l1, r1] = mismatched.wheel_inputs([WheelDrive::Duty(0.4); 2]);
    assert_eq!(l0, l1);
    assert!((r1.torque_nm - 1.05 * r0.torque_nm).abs() < 1e-15);
    assert!((r1.emf_damping_nms_per_rad - 1.05 * 1.05 * r0.emf_damping_nms_per_rad).abs() < 1e-15);
    let both = mismatched.input([WheelDrive::Duty(0.4); 2]);
    assert!((both.yaw_torque_nm - (r1.torque_nm - l1.torque_nm)).abs() < 1e-15);
    assert!(
        (both.emf_damping_diff_nms_per_rad
            - (r1.emf_damping_nms_per_rad - l1.emf_damping_nms_per_rad))
            .abs()
            < 1e-15
    );
    // equal motors: no yaw input at all
    let same = nominal.input([WheelDrive::Duty(0.4); 2]);
    assert_eq!(
        (same.yaw_torque_nm, same.emf_damping_diff_nms_per_rad),
        (0.0, 0.0)
    );
}

#[test]
fn the_script_player_holds_each_row_and_gives_the_last_once() {
    let rows = [
        Setpoint {
            t_s: 0.5,
            v_mps: 0.2,
            omega_radps: 0.0,
        },
        Setpoint {
            t_s: 1.0,
            v_mps: 0.0,
            omega_radps: 0.3,
        },
    ];
    let mut p = SetpointPlayer::new(&rows);
    let got: Vec<Option<(f64, f64)>> = [0.0, 0.499, 0.5, 0.75, 0.999, 1.0, 1.001, 2.0]
        .iter()
        .map(|&t| p.at(t))
        .collect();
    assert_eq!(
        got,
        vec![
            None,
            None,
            Some((0.2, 0.0)),
            Some((0.2, 0.0)),
            Some((0.2, 0.0)),
            Some((0.0, 0.3)),
            None,
            None
        ]
    );
}

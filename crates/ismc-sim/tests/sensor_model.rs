//! The modelled sensors against their closed forms: a scenario's sensor figures reach the
//! model, the accelerometer reads the specific force of the IMU's point (its acceleration
//! minus gravity, in body axes, checked against a finite difference of the point's path on a
//! slope), and each reading is its true value plus its bias plus its noise's standard
//! deviation times a normal draw, in the documented draw order (gyro y, x, z, accelerometer
//! x, y, z, battery; `docs/ALGORITHMS.md` section 4.2), a reversed pitch gyro reading all of
//! that negated.

use ismc_core::MotorParams;
use ismc_sim::plant::{Plant, PlantInput, N_STATES, PSI_DOT};
use ismc_sim::rng::Rng;
use ismc_sim::sensors::SensorModel;
use ismc_sim::{Actuator, PlantConfig, Scenario, Sensors};

fn sensors() -> Sensors {
    Sensors::Modelled {
        encoder_counts_per_rev: 48.0,
        gyro_bias_rad_s: 0.013,
        gyro_z_bias_rad_s: -0.004,
        gyro_noise_rad_s: 0.0021,
        accel_noise_mps2: 0.037,
        imu_height_m: 0.125,
        battery_noise_v: 0.019,
        calibration_s: 0.3,
        accel_pitch_offset_rad: 0.02,
    }
}

#[test]
fn a_scenarios_modelled_sensors_carry_its_figures_and_the_true_robots() {
    let mut sc = Scenario {
        sensors: Sensors::Ideal,
        ..Scenario::default()
    };
    assert!(SensorModel::for_scenario(&sc).is_none(), "ideal sensors");

    sc.sensors = sensors();
    sc.plant.params.wheel_radius_m = 0.071;
    sc.plant.params.gravity_mps2 = 9.79;
    sc.plant.slope_rad = 0.04;
    sc.plant.encoder_reversed = [true, false];
    sc.plant.gyro_pitch_reversed = true;
    sc.estimator.gear_ratio = 27.0;
    sc.actuator = Actuator::IdealTorque;
    let m = SensorModel::for_scenario(&sc).expect("modelled sensors");
    assert_eq!(m.counts_per_rev, 48.0);
    assert_eq!(m.gyro_bias_rad_s, 0.013);
    assert_eq!(m.gyro_z_bias_rad_s, -0.004);
    assert_eq!(m.gyro_noise_rad_s, 0.0021);
    assert_eq!(m.accel_noise_mps2, 0.037);
    assert_eq!(m.imu_height_m, 0.125);
    assert_eq!(m.battery_noise_v, 0.019);
    assert_eq!(m.accel_pitch_offset_rad, 0.02);
    assert_eq!(m.wheel_radius_m, 0.071);
    assert_eq!(m.gravity_mps2, 9.79);
    assert_eq!(m.slope_rad, 0.04);
    assert_eq!(m.encoder_reversed, [true, false]);
    assert!(m.gyro_pitch_reversed);
    // with the ideal actuator the encoders' gear ratio is the estimator's
    assert_eq!(m.gear_ratio, 27.0);

    // with modelled motors it is the true motors'
    sc.actuator = Actuator::DcMotor {
        motor: MotorParams {
            gear_ratio: 34.0,
            ..MotorParams::default()
        },
        deadband_duty: 0.05,
        battery_v: 11.1,
        pwm_resolution_counts: 1000,
    };
    let m = SensorModel::for_scenario(&sc).expect("modelled sensors");
    assert_eq!(m.gear_ratio, 34.0);
    assert_eq!(m.counts_per_rev, 48.0);
}

/// A model with the given IMU height, slope and gravity; the other figures do not enter the
/// specific force.
fn imu(h: f64, slope: f64, g: f64) -> SensorModel {
    SensorModel {
        counts_per_rev: 64.0,
        gear_ratio: 30.0,
        gyro_bias_rad_s: 0.0,
        gyro_z_bias_rad_s: 0.0,
        gyro_noise_rad_s: 0.0,
        accel_noise_mps2: 0.0,
        imu_height_m: h,
        battery_noise_v: 0.0,
        wheel_radius_m: 0.08,
        slope_rad: slope,
        gravity_mps2: g,
        encoder_reversed: [false; 2],
        gyro_pitch_reversed: false,
        accel_pitch_offset_rad: 0.0,
    }
}

/// The specific force `[forward, up-the-body]` of the IMU point by geometry alone
/// (`docs/MODEL.md` section 1): the axle runs up the slope `phi` along `(cos phi, sin phi)` in
/// the world `(horizontal, up)`, the body leans `th` from the true vertical, the IMU sits `h`
/// up the body at `axle + h (sin th, cos th)`. Its acceleration is the second central
/// difference of that path along `x(t) = xd t + xdd t^2/2`, `th(t) = th0 + thd t + thdd
/// t^2/2`; the accelerometer reads it minus gravity `(0, -g)`, projected on the body's
/// forward axis `(cos th, -sin th)` and up axis `(sin th, cos th)`.
fn specific_force_by_geometry(
    h: f64,
    phi: f64,
    g: f64,
    [th0, thd, xd, xdd, thdd]: [f64; 5],
) -> [f64; 2] {
    let point = |t: f64| {
        let x = xd * t + 0.5 * xdd * t * t;
        let th = th0 + thd * t + 0.5 * thdd * t * t;
        [x * phi.cos() + h * th.sin(), x * phi.sin() + h * th.cos()]
    };
    let dt = 1e-4;
    let (a, b, c) = (point(-dt), point(0.0), point(dt));
    let acc = [
        (a[0] - 2.0 * b[0] + c[0]) / (dt * dt),
        (a[1] - 2.0 * b[1] + c[1]) / (dt * dt),
    ];
    let f = [acc[0], acc[1] + g];
    [
        f[0] * th0.cos() - f[1] * th0.sin(),
        f[0] * th0.sin() + f[1] * th0.cos(),
    ]
}

#[test]
fn the_accelerometer_reads_the_imu_points_acceleration_minus_gravity_in_body_axes() {
    // [th, thd, xd, xdd, thdd] with the IMU height, slope and gravity
    let cases: [(f64, f64, f64, [f64; 5]); 5] = [
        (0.1, 0.0, 9.81, [0.2, 1.5, 0.3, 0.8, -2.5]),
        (0.15, 0.07, 9.81, [-0.3, -2.0, 0.5, 1.7, 3.0]),
        (0.2, -0.05, 9.79, [0.05, 0.9, -0.2, -1.2, 4.5]),
        (0.05, 0.12, 9.81, [0.6, -0.4, 0.0, 2.5, -1.0]),
        (0.3, 0.0, 1.62, [-0.45, 3.0, 0.1, 0.0, 0.0]),
    ];
    for (h, phi, g, q) in cases {
        let m = imu(h, phi, g);
        let [th, thd, xd, xdd, thdd] = q;
        let mut s = [0.0; N_STATES];
        s[0] = 0.37; // the position along the slope does not enter
        s[1] = xd;
        s[2] = th;
        s[3] = thd;
        let got = m.specific_force(&s, xdd, thdd);
        let want = specific_force_by_geometry(h, phi, g, q);
        for i in 0..2 {
            // the central difference is exact to O(dt^2) = 1e-8 times the path's fourth
            // derivative, and rounds to about 1e-16 / dt^2 = 1e-8
            assert!(
                (got[i] - want[i]).abs() < 1e-6,
                "case {q:?} h {h} phi {phi}: axis {i} {} against {}",
                got[i],
                want[i]
            );
        }
    }
}

/// A robot on the ground, moving, leaning and pitching, without a yaw rate.
fn moving_plant() -> Plant {
    let mut p = Plant::new(&PlantConfig::default());
    p.state[0] = 0.2;
    p.state[1] = 0.35;
    p.state[2] = 0.08;
    p.state[3] = -0.6;
    p.yaw[PSI_DOT] = 0.0;
    p
}

fn noisy(gyro_pitch_reversed: bool) -> SensorModel {
    SensorModel {
        counts_per_rev: 64.0,
        gear_ratio: 30.0,
        gyro_bias_rad_s: 0.013,
        gyro_z_bias_rad_s: 0.0,
        gyro_noise_rad_s: 0.0021,
        accel_noise_mps2: 0.37,
        imu_height_m: 0.12,
        battery_noise_v: 0.019,
        wheel_radius_m: 0.08,
        slope_rad: 0.0,
        gravity_mps2: 9.81,
        encoder_reversed: [false; 2],
        gyro_pitch_reversed,
        accel_pitch_offset_rad: 0.0,
    }
}

fn close(got: f64, want: f64, what: &str) {
    assert!(
        (got - want).abs() <= 1e-12 * (1.0 + want.abs()),
        "{what}: {got} against {want}"
    );
}

#[test]
fn each_reading_is_its_true_value_plus_bias_plus_scaled_noise_in_the_documented_draw_order() {
    let p = moving_plant();
    let input = PlantInput {
        torque_nm: 0.4,
        emf_damping_nms_per_rad: 0.05,
        ..PlantInput::default()
    };
    let seed = 11;
    // the seven standard normal draws of one sample, in the documented order
    let mut rng = Rng::new(seed);
    let n: Vec<f64> = (0..7).map(|_| rng.normal()).collect();
    // the motion the accelerometer sees: the plant's accelerations at this state
    let d = p.rhs(0.0, &p.state, &input);
    let thd = p.state[3];
    let battery = 11.7;
    let wheels = [1.3, -0.4];
    for reversed in [false, true] {
        let m = noisy(reversed);
        let (sg, sa, sb) = (m.gyro_noise_rad_s, m.accel_noise_mps2, m.battery_noise_v);
        let f = m.specific_force(&p.state, d[1], d[3]);
        let got = m.sample_wheels(&mut Rng::new(seed), &p, 0.0, &input, battery, false, wheels);
        let pitch = thd + m.gyro_bias_rad_s + sg * n[0];
        let sign = if reversed { -1.0 } else { 1.0 };
        close(got.gyro_rad_s[1], sign * pitch, "gyro y");
        close(got.gyro_rad_s[0], sg * n[1], "gyro x");
        close(got.gyro_rad_s[2], sg * n[2], "gyro z");
        close(got.accel_mps2[0], f[0] + sa * n[3], "accel x");
        close(got.accel_mps2[1], sa * n[4], "accel y");
        close(got.accel_mps2[2], f[1] + sa * n[5], "accel z");
        close(got.battery_v, battery + sb * n[6], "battery");
        assert_eq!(got.encoder_counts, m.encoder_counts(wheels));
    }
}

#[test]
fn held_still_the_imu_reads_tilted_gravity_and_the_gyro_its_bias_plus_noise() {
    // calibration: the robot held at its lean, its rates and accelerations zero whatever the
    // state says; the accelerometer reads gravity in body axes, (-g sin th, g cos th)
    let p = moving_plant();
    let m = noisy(false);
    let seed = 5;
    let mut rng = Rng::new(seed);
    let n: Vec<f64> = (0..7).map(|_| rng.normal()).collect();
    let got = m.sample_wheels(
        &mut Rng::new(seed),
        &p,
        0.0,
        &PlantInput::default(),
        12.0,
        true,
        [0.0, 0.0],
    );
    let (sg, sa, g, th) = (m.gyro_noise_rad_s, m.accel_noise_mps2, 9.81, p.state[2]);
    close(got.gyro_rad_s[1], m.gyro_bias_rad_s + sg * n[0], "gyro y");
    close(got.accel_mps2[0], -g * th.sin() + sa * n[3], "accel x");
    close(got.accel_mps2[1], sa * n[4], "accel y");
    close(got.accel_mps2[2], g * th.cos() + sa * n[5], "accel z");
    close(got.battery_v, 12.0 + m.battery_noise_v * n[6], "battery");
}

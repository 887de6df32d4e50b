//! Scenarios shared by the integration tests: a spread of robots over the control laws and
//! the plant's and the loop's options.

use ismc_core::{Mode, Profile, Switching};
use ismc_sim::{Friction, Push, Scenario, Sensors};

/// The default scenario, `duration_s` [s] long.
pub fn base(duration_s: f64) -> Scenario {
    Scenario {
        duration_s,
        ..Default::default()
    }
}

/// A spread of robots: control laws, tilts (some fall), slopes, viscous friction, model
/// mismatch, impulses, delays, two substeps, the saturation check; plus robots the lanes do
/// not take (Coulomb friction, modelled sensors, a force push).
pub fn spread() -> Vec<Scenario> {
    let mut out = Vec::new();
    let laws = [
        (Mode::Lqr, Switching::Sign),
        (Mode::Ismc, Switching::Sign),
        (Mode::Ismc, Switching::Sat),
        (Mode::Ismc, Switching::Tanh),
        (Mode::Ismc, Switching::SuperTwisting),
    ];
    for (li, (mode, sw)) in laws.into_iter().enumerate() {
        for j in 0..11 {
            let mut sc = base(1.5);
            sc.seed = j as u64;
            sc.controller.mode = mode;
            sc.controller.switching = sw;
            sc.controller.eps = 0.02;
            sc.plant.initial_state = [0.01 * j as f64, 0.0, -0.25 + 0.05 * j as f64, 0.1];
            sc.plant.params.body_mass_kg *= 1.0 + 0.03 * j as f64;
            sc.plant.params.com_height_m *= 1.0 - 0.02 * j as f64;
            sc.plant.friction.joint_viscous_nms_per_rad = 0.01 * (j % 3) as f64;
            sc.plant.friction.ground_viscous_ns_per_m = 0.2 * (j % 2) as f64;
            if j % 4 == 1 {
                sc.plant.slope_rad = 0.03 * (li as f64 - 2.0);
            }
            if j % 5 == 2 {
                sc.plant.pushes.push(Push::Impulse {
                    time_s: 0.4,
                    delta_xdot_mps: 0.3,
                });
            }
            if j == 7 {
                sc.plant.initial_state[2] = 0.7; // falls (and trips the tilt limit)
            }
            if j == 8 {
                sc.safety.saturation_limit_ticks = 20;
                sc.drive.duty_max = 0.3;
            }
            if j == 9 {
                sc.substeps = 2;
            }
            if j == 10 {
                sc.delay_ticks = 3;
            }
            // lanes of one chunk whose controllers differ in the designer's model or the
            // sliding surface (the batch shares the ZOH terms of lanes with the same inputs)
            if j % 3 == 0 {
                sc.model.body_mass_kg *= 1.0 + 0.05 * j as f64;
            }
            if j == 2 || j == 5 {
                sc.controller.s = [0.0, 0.1 * j as f64, 0.5, 1.0];
            }
            // references that move (sampled every tick) beside the holds (sampled once)
            if j == 3 {
                sc.reference.profile = Profile::RampHold {
                    start_s: 0.2,
                    end_s: 1.0,
                    speed_mps: 0.1,
                };
            }
            if j == 4 {
                sc.reference.profile = Profile::Trapezoid {
                    start_s: 0.1,
                    distance_m: -0.2,
                    max_speed_mps: 0.3,
                    max_accel_mps2: 1.0,
                };
                sc.reference.forward_only = true;
            }
            out.push(sc);
        }
    }
    let mut coulomb = base(1.0);
    coulomb.plant.friction = Friction {
        joint_coulomb_nm: 0.1,
        ..Default::default()
    };
    out.push(coulomb);
    let mut sensed = base(1.0);
    sensed.sensors = modelled_sensors(0.0);
    sensed.plant.initial_state[2] = 0.05;
    out.push(sensed);
    let mut pushed = base(1.0);
    pushed.plant.pushes.push(Push::Force {
        time_s: 0.2,
        force_n: 3.0,
        duration_s: 0.1,
    });
    out.push(pushed);
    out
}

/// Encoders of 1 920 counts a turn, a gyro with bias and noise (its yaw axis biased by
/// `gyro_z_bias_rad_s` [rad/s]), a noisy accelerometer and battery monitor, 0.2 s of
/// calibration.
pub fn modelled_sensors(gyro_z_bias_rad_s: f64) -> Sensors {
    Sensors::Modelled {
        encoder_counts_per_rev: 1920.0,
        gyro_bias_rad_s: 0.01,
        gyro_z_bias_rad_s,
        gyro_noise_rad_s: 0.002,
        accel_noise_mps2: 0.05,
        imu_height_m: 0.1,
        battery_noise_v: 0.01,
        calibration_s: 0.2,
        accel_pitch_offset_rad: 0.0,
    }
}

//! Shared by the integration tests: a scenario the virtual robot accepts.

pub mod realtime;

use ismc_core::MotorParams;
use ismc_sim::{Actuator, PlantConfig, Scenario, Sensors};

/// `plant` with DC motors (`deadband_duty`, 12 V) and noiseless modelled sensors (64-count
/// encoders, a 50 ms gyro calibration window): what the virtual robot needs.
pub fn dc_scenario(plant: PlantConfig, deadband_duty: f64) -> Scenario {
    Scenario {
        plant,
        actuator: Actuator::DcMotor {
            motor: MotorParams::default(),
            deadband_duty,
            battery_v: 12.0,
            pwm_resolution_counts: 1000,
        },
        sensors: Sensors::Modelled {
            encoder_counts_per_rev: 64.0,
            gyro_bias_rad_s: 0.0,
            gyro_z_bias_rad_s: 0.0,
            gyro_noise_rad_s: 0.0,
            accel_noise_mps2: 0.0,
            imu_height_m: 0.1,
            battery_noise_v: 0.0,
            calibration_s: 0.05,
            accel_pitch_offset_rad: 0.0,
        },
        ..Scenario::default()
    }
}

//! The balance failsafe closed around ismc-sim's nonlinear plant: the firmware's own estimator
//! and LQR keep the robot up after the link drops and hold it where the link was lost, until
//! `HoldMaxS` passes; then it disarms and says why.

mod common;

use common::{cfg, Host};
use firmware_bridge::{Board, FailsafePhase, Firmware, ImuReading, MotorOutput, State};
use ismc_core::{DriveConfig, SensorSample};
use ismc_proto::{cmd_flags, status, FaultCode, FrameDecoder, Message};
use ismc_sim::actuator::{DcMotorModel, WheelDrive};
use ismc_sim::rng::Rng;
use ismc_sim::sensors::SensorModel;
use ismc_sim::{Plant, PlantConfig, PlantInput};

const PERIOD: f64 = 0.001;
/// The default robot's 3S pack [V].
const BATTERY_V: f64 = 11.1;

/// The simulated robot as the firmware sees it.
struct SimBoard {
    sample: SensorSample,
    out: [MotorOutput; 2],
}

impl Board for SimBoard {
    fn encoders(&mut self) -> [i32; 2] {
        self.sample.encoder_counts
    }
    fn imu(&mut self) -> Option<ImuReading> {
        let f = |v: [f64; 3]| [v[0] as f32, v[1] as f32, v[2] as f32];
        Some(ImuReading {
            gyro_rad_s: f(self.sample.gyro_rad_s),
            accel_mps2: f(self.sample.accel_mps2),
        })
    }
    fn battery_volts(&mut self) -> f32 {
        self.sample.battery_v as f32
    }
    fn drive(&mut self, left: MotorOutput, right: MotorOutput) -> bool {
        self.out = [left, right];
        true
    }
}

/// The true H-bridge and motors: ismc-sim's model (the same one the SIL runner and the
/// virtual robot drive), fed with what the firmware put on the board.
fn plant_input(out: [MotorOutput; 2], motors: &DcMotorModel) -> PlantInput {
    let wheel = |o: MotorOutput| match o {
        MotorOutput::Coast => WheelDrive::Coast,
        MotorOutput::Brake => WheelDrive::Brake,
        MotorOutput::Duty(d) => WheelDrive::Duty(f64::from(d)),
    };
    motors.input([wheel(out[0]), wheel(out[1])])
}

#[test]
fn balance_failsafe_keeps_it_up_stops_it_and_disarms() {
    // the default robot's motors and driver, as the firmware's drive mapping assumes them
    let drive = DriveConfig::default();
    let motors = DcMotorModel {
        motor: drive.motor,
        deadband_duty: drive.deadband_duty,
        battery_v: BATTERY_V,
        pwm_resolution_counts: drive.pwm_resolution_counts,
        reversed: [false; 2],
        constant_scale: [1.0; 2],
    };
    let motor = motors.motor;
    let mut plant = Plant::new(&PlantConfig {
        // Leaning forward and rolling forward when the link drops.
        initial_state: [0.0, 0.3, 0.05, 0.0],
        ..PlantConfig::default()
    });
    let sm = SensorModel {
        counts_per_rev: 64.0,
        gear_ratio: motor.gear_ratio,
        gyro_bias_rad_s: 0.0,
        gyro_z_bias_rad_s: 0.0,
        gyro_noise_rad_s: 0.002,
        accel_noise_mps2: 0.05,
        imu_height_m: 0.1,
        battery_noise_v: 0.0,
        wheel_radius_m: 0.08,
        slope_rad: 0.0,
        gravity_mps2: 9.81,
        encoder_reversed: [false; 2],
        gyro_pitch_reversed: false,
        accel_pitch_offset_rad: 0.0,
    };
    let mut rng = Rng::new(7);
    let board = SimBoard {
        sample: SensorSample::default(),
        out: [MotorOutput::Coast; 2],
    };
    // a 4 s hold (the default is 30 s): the test runs to its end
    let hold_max_s = 4.0f32;
    let mut fw = Firmware::new(
        board,
        firmware_bridge::FirmwareConfig {
            hold_max_s,
            ..cfg()
        },
    )
    .unwrap();
    let mut host = Host::new();
    let mut dec = FrameDecoder::new();
    let mut applied = PlantInput::default();

    let mut first_failsafe_duty = None;
    let mut balancing_ticks = 0u32;
    let mut watchdog_faults = Vec::new();
    let mut max_tilt: f64 = 0.0;
    let mut x_at_loss = None;
    let mut done_at = None;
    let n_ticks = 8000u32;
    for k in 0..n_ticks {
        let t = k as f64 * PERIOD;
        fw.board_mut().sample = sm.sample(&mut rng, &plant, t, &applied, BATTERY_V, false);
        // The host handshakes, arms with zero duty, then the link drops after tick 2.
        let rx = match k {
            0 => host.hello(),
            1 | 2 => host.command(0.0, 0.0, cmd_flags::ARM),
            _ => Vec::new(),
        };
        let mut bytes = Vec::new();
        fw.tick((t * 1e6) as u32, &rx, &mut |f: &[u8]| {
            bytes.extend_from_slice(f)
        });
        let mut st = 0;
        for r in dec.feed(&bytes) {
            match r.unwrap().1 {
                Message::Sensor(s) => {
                    st = s.status;
                    host.sensor_tick = s.tick as u16;
                }
                Message::Fault(f) => watchdog_faults.push((k, f.code)),
                _ => {}
            }
        }
        if k == 2 + 50 {
            // Watchdog expiry: the first fallback output answers the forward lean forward.
            assert_ne!(st & status::FALLBACK_BALANCING, 0);
            assert_ne!(st & status::ARMED, 0);
            x_at_loss = Some(fw.estimate().state[0]);
            first_failsafe_duty = Some(fw.board().out);
            assert!(fw.estimate().state[2] > 0.0);
        }
        if st & status::FALLBACK_BALANCING != 0 {
            balancing_ticks += 1;
            max_tilt = max_tilt.max(plant.state[2].abs());
        }
        if done_at.is_none() && fw.state() == State::Failsafe(FailsafePhase::Done) {
            done_at = Some(k);
            assert_eq!(st & status::ARMED, 0);
            assert_ne!(st & status::FAILSAFE_ACTIVE, 0);
            assert_eq!(fw.board().out, [MotorOutput::Coast; 2]);
            // Held upright, at rest, near where the link was lost, to the end.
            assert!(plant.state[1].abs() < 0.02, "xdot {}", plant.state[1]);
            assert!(plant.state[2].abs() < 0.02, "theta {}", plant.state[2]);
            let dx = plant.state[0] - x_at_loss.unwrap();
            assert!(dx.abs() < 0.3, "drifted {dx} m from the hold position");
            break;
        }
        applied = plant_input(fw.board().out, &motors);
        plant.advance(t, PERIOD, 1, &applied);
    }
    match first_failsafe_duty {
        Some([MotorOutput::Duty(l), MotorOutput::Duty(r)]) => {
            assert!(
                l > 0.0 && r > 0.0,
                "lean forward -> forward duty, got {l} {r}"
            )
        }
        o => panic!("expected duty at failsafe entry, got {o:?}"),
    }
    let done_at = done_at.expect("the failsafe finished");
    eprintln!("done at tick {done_at}, balanced {balancing_ticks} ticks, max tilt {max_tilt:.4} rad, first duty {first_failsafe_duty:?}, x {:.3} (hold {:.3})", plant.state[0], x_at_loss.unwrap());
    assert!(max_tilt < 0.3, "stayed up: max |theta| {max_tilt}");
    // It held for HoldMaxS exactly (4000 ticks at 1 kHz, from the expiry tick), then disarmed
    // with HoldExpired: it did not stop because the robot came to rest.
    let hold_ticks = (f64::from(hold_max_s) / PERIOD).round() as u32;
    assert_eq!(
        balancing_ticks,
        hold_ticks - 1,
        "the done tick is not balancing"
    );
    assert_eq!(
        watchdog_faults,
        vec![
            (done_at, FaultCode::HoldExpired),
            (done_at, FaultCode::WatchdogExpired)
        ]
    );
}

//! The virtual robot on a stand: the body stays fixed and upright, each wheel turns under its
//! own motor, and the wiring faults of the scenario show in the encoders.

mod common;

use ismc_proto::{cmd_flags, encode_frame, status, Command, FrameDecoder, Hello, Message};
use ismc_sim::{PlantConfig, Scenario};
use ismc_vrobot::{VirtualRobot, VirtualRobotOptions};

const DEADBAND: f64 = 0.08;

fn scenario(plant: PlantConfig) -> Scenario {
    common::dc_scenario(plant, DEADBAND)
}

/// A host that answers every tick with one command and keeps the last sensor frame.
struct Rig {
    robot: VirtualRobot,
    rx: FrameDecoder,
    status: u16,
    enc: [i32; 2],
    seq: u8,
    /// The newest sensor tick: the freshness each command names.
    sensor_tick: u16,
}

impl Rig {
    fn new(sc: &Scenario) -> Self {
        let opts = VirtualRobotOptions {
            on_stand: true,
            ..VirtualRobotOptions::default()
        };
        let mut rig = Self {
            robot: VirtualRobot::new(sc, opts).expect("a valid scenario"),
            rx: FrameDecoder::new(),
            status: 0,
            enc: [0; 2],
            seq: 0,
            sensor_tick: 0,
        };
        rig.send(&Message::Hello(Hello::new(7)));
        rig
    }

    fn send(&mut self, m: &Message) {
        let mut buf = [0u8; 128];
        let n = encode_frame(m, self.seq, &mut buf).expect("encodable");
        self.seq = self.seq.wrapping_add(1);
        let mut tx = Vec::new();
        self.robot.tick(&buf[..n], &mut tx);
        for b in tx {
            if let Some(Ok((_, Message::Sensor(s)))) = self.rx.push(b) {
                self.status = s.status;
                self.sensor_tick = s.tick as u16;
                self.enc = [s.enc_left, s.enc_right];
            }
        }
    }

    fn command(&mut self, duty: [f32; 2], flags: u8, ticks: u32) {
        for _ in 0..ticks {
            let c = Command {
                tick: self.sensor_tick,
                duty_left: Command::duty_from_f32(duty[0]).unwrap_or(0),
                duty_right: Command::duty_from_f32(duty[1]).unwrap_or(0),
                flags,
            };
            self.send(&Message::Command(c));
        }
    }
}

#[test]
fn the_body_stays_put_and_each_wheel_follows_its_own_motor() {
    // a lean in the scenario's initial state does not matter: the stand holds the body upright
    let sc = scenario(PlantConfig {
        initial_state: [0.0, 0.0, 0.1, 0.0],
        ..PlantConfig::default()
    });
    let mut rig = Rig::new(&sc);
    rig.command([0.0, 0.0], 0, 100); // past the 50-tick calibration window
    assert_eq!(rig.status & status::CALIBRATING, 0);
    rig.command([0.3, 0.0], cmd_flags::ARM, 300);
    assert_ne!(rig.status & status::ARMED, 0);
    let [l, r] = rig.robot.wheel_angles_rad();
    assert!(l > 0.5, "the driven wheel turned {l} rad");
    assert_eq!(r, 0.0, "the idle wheel turned");
    // the encoders see it, in counts at the motor shaft (64 counts x 30:1 per wheel turn), in
    // the sensor frame of the next tick (sampled before that tick moves the wheel on)
    rig.command([0.0, 0.0], 0, 1);
    let counts = (l * 64.0 * 30.0 / (2.0 * core::f64::consts::PI)).floor();
    assert_eq!(f64::from(rig.enc[0]), counts, "{:?}", rig.enc);
    assert_eq!(rig.enc[1], 0);
    for st in &rig.robot.truth().states {
        assert_eq!(*st, [0.0; 4]);
    }
}

#[test]
fn below_the_deadband_the_wheels_do_not_turn() {
    let mut rig = Rig::new(&scenario(PlantConfig::default()));
    rig.command([0.0, 0.0], 0, 100);
    let d = (DEADBAND - 0.005) as f32;
    rig.command([d, -d], cmd_flags::ARM, 500);
    assert_ne!(rig.status & status::ARMED, 0);
    assert_eq!(rig.robot.wheel_angles_rad(), [0.0, 0.0]);
    let d = (DEADBAND + 0.01) as f32;
    rig.command([d, -d], cmd_flags::ARM, 300);
    let [l, r] = rig.robot.wheel_angles_rad();
    assert!(l > 0.0 && r < 0.0, "{l} {r}");
}

#[test]
fn wiring_faults_show_as_backward_wheels_and_counts() {
    let sc = scenario(PlantConfig {
        motor_reversed: [false, true],
        encoder_reversed: [true, false],
        ..PlantConfig::default()
    });
    let mut rig = Rig::new(&sc);
    rig.command([0.0, 0.0], 0, 100);
    rig.command([0.3, 0.3], cmd_flags::ARM, 300);
    let [l, r] = rig.robot.wheel_angles_rad();
    // the left motor is fine and its encoder counts backwards; the right motor is reversed
    // and its encoder counts the (backward) turn as it is
    assert!(l > 0.5 && r < -0.5, "{l} {r}");
    assert!(rig.enc[0] < -100 && rig.enc[1] < -100, "{:?}", rig.enc);
}

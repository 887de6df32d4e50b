//! Shared test helpers: a host-side link endpoint and a mock board.
#![allow(dead_code)]

use firmware_bridge::{Board, Firmware, FirmwareConfig, ImuReading, MotorOutput};
use ismc_proto::{
    cmd_flags, encode_frame, Command, FrameDecoder, Hello, Message, Sensor, MAX_FRAME_LEN,
};

/// The host end of the link: encodes frames, decodes what the firmware sent.
pub struct Host {
    pub seq: u8,
    /// The tick of the newest Sensor received: the freshness every command names.
    pub sensor_tick: u16,
    pub dec: FrameDecoder,
}

impl Host {
    pub fn new() -> Self {
        Self {
            seq: 0,
            sensor_tick: 0,
            dec: FrameDecoder::new(),
        }
    }

    pub fn frame(&mut self, msg: &Message) -> Vec<u8> {
        let mut b = [0u8; MAX_FRAME_LEN];
        let n = encode_frame(msg, self.seq, &mut b).unwrap();
        self.seq = self.seq.wrapping_add(1);
        b[..n].to_vec()
    }

    pub fn hello(&mut self) -> Vec<u8> {
        self.frame(&Message::Hello(Hello::new(0x1234_5678)))
    }

    /// A command answering the newest Sensor received.
    pub fn command(&mut self, left: f32, right: f32, flags: u8) -> Vec<u8> {
        self.command_naming(self.sensor_tick, left, right, flags)
    }

    /// A command naming sensor tick `tick` (any freshness).
    pub fn command_naming(&mut self, tick: u16, left: f32, right: f32, flags: u8) -> Vec<u8> {
        let c = Command {
            tick,
            duty_left: Command::duty_from_f32(left).unwrap(),
            duty_right: Command::duty_from_f32(right).unwrap(),
            flags,
        };
        self.frame(&Message::Command(c))
    }

    pub fn arm(&mut self) -> Vec<u8> {
        self.command(0.0, 0.0, cmd_flags::ARM)
    }
}

/// Everything the firmware sent in one tick.
#[derive(Default, Debug)]
pub struct Out {
    pub msgs: Vec<Message>,
}

impl Out {
    pub fn sensor(&self) -> Sensor {
        *self
            .msgs
            .iter()
            .find_map(|m| match m {
                Message::Sensor(s) => Some(s),
                _ => None,
            })
            .expect("a Sensor frame every tick")
    }
    pub fn faults(&self) -> Vec<ismc_proto::FaultCode> {
        self.msgs
            .iter()
            .filter_map(|m| match m {
                Message::Fault(f) => Some(f.code),
                _ => None,
            })
            .collect()
    }
}

/// A board with settable sensors that records the outputs.
#[derive(Debug)]
pub struct MockBoard {
    pub enc: [i32; 2],
    pub imu: Option<ImuReading>,
    pub volts: f32,
    pub out: [MotorOutput; 2],
}

impl MockBoard {
    pub fn upright() -> Self {
        Self {
            enc: [0; 2],
            imu: Some(ImuReading {
                gyro_rad_s: [0.0; 3],
                accel_mps2: [0.0, 0.0, 9.81],
            }),
            volts: 12.0,
            out: [MotorOutput::Coast; 2],
        }
    }
    /// The gyro's pitch channel (body y) reads `rate` [rad/s]; the other readings are kept.
    pub fn gyro_pitch(&mut self, rate: f32) {
        if let Some(r) = self.imu.as_mut() {
            r.gyro_rad_s[1] = rate;
        }
    }
    /// Static tilt `theta` (forward positive) as the accelerometer sees it.
    pub fn tilt(&mut self, theta: f32) {
        self.imu = Some(ImuReading {
            gyro_rad_s: [0.0; 3],
            accel_mps2: [-9.81 * theta.sin(), 0.0, 9.81 * theta.cos()],
        });
    }
}

impl Board for MockBoard {
    fn encoders(&mut self) -> [i32; 2] {
        self.enc
    }
    fn imu(&mut self) -> Option<ImuReading> {
        self.imu
    }
    fn battery_volts(&mut self) -> f32 {
        self.volts
    }
    fn drive(&mut self, left: MotorOutput, right: MotorOutput) -> bool {
        self.out = [left, right];
        true
    }
}

/// Test config: no start-up calibration.
pub fn cfg() -> FirmwareConfig {
    FirmwareConfig {
        gyro_calibration_ticks: 0,
        ..FirmwareConfig::default()
    }
}

pub struct Rig<B> {
    pub fw: Firmware<B>,
    pub host: Host,
    pub now_us: u32,
}

impl<B: Board> Rig<B> {
    pub fn new(board: B, cfg: FirmwareConfig) -> Self {
        Self {
            fw: Firmware::new(board, cfg).unwrap(),
            host: Host::new(),
            now_us: 0,
        }
    }

    /// One tick with `rx`; returns the decoded output frames.
    pub fn tick(&mut self, rx: &[u8]) -> Out {
        let mut bytes = Vec::new();
        self.fw
            .tick(self.now_us, rx, &mut |f: &[u8]| bytes.extend_from_slice(f));
        self.now_us = self.now_us.wrapping_add(1000);
        let mut out = Out::default();
        for r in self.host.dec.feed(&bytes) {
            let m = r.expect("firmware frames decode").1;
            if let Message::Sensor(s) = m {
                self.host.sensor_tick = s.tick as u16;
            }
            out.msgs.push(m);
        }
        out
    }

    /// Handshake and arm; returns the Out of the arming tick.
    pub fn connect_and_arm(&mut self) -> Out {
        let h = self.host.hello();
        let o = self.tick(&h);
        assert!(o
            .msgs
            .iter()
            .any(|m| matches!(m, Message::HelloAck(a) if a.check(0x1234_5678).is_ok())));
        let a = self.host.arm();
        let o = self.tick(&a);
        assert_ne!(o.sensor().status & ismc_proto::status::ARMED, 0, "armed");
        o
    }
}

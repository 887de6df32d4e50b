//! The PIL plant against the in-process virtual robot, with the MCU side of the PIL link
//! played on the host (`Firmware<PilBoard>` fed through the link's codec, as the QEMU board
//! port does): the same host bytes give the same host-bound bytes and the same ground truth,
//! bit for bit, in relay mode and in the balance failsafe.

use firmware_bridge::pil::{self, Drive, Msg, PilBoard, PIL_VERSION};
use firmware_bridge::Firmware;
use ismc_core::MotorParams;
use ismc_proto::{cmd_flags, encode_frame, Command, Heartbeat, Hello, Message, SCHEMA_HASH};
use ismc_sim::{Actuator, PlantConfig, Scenario, Sensors};
use ismc_vrobot::{PilPhase, PilPlant, PilPlantError, VirtualRobot, VirtualRobotOptions};

fn scenario() -> Scenario {
    Scenario {
        plant: PlantConfig {
            initial_state: [0.0, 0.0, 0.02, 0.0],
            ..PlantConfig::default()
        },
        actuator: Actuator::DcMotor {
            motor: MotorParams::default(),
            deadband_duty: 0.05,
            battery_v: 12.0,
            pwm_resolution_counts: 1000,
        },
        sensors: Sensors::Modelled {
            encoder_counts_per_rev: 64.0,
            gyro_bias_rad_s: 0.01,
            gyro_z_bias_rad_s: 0.0,
            gyro_noise_rad_s: 0.002,
            accel_noise_mps2: 0.05,
            imu_height_m: 0.1,
            battery_noise_v: 0.01,
            calibration_s: 0.1,
            accel_pitch_offset_rad: 0.0,
        },
        ..Scenario::default()
    }
}

fn frame(m: &Message, seq: u8) -> Vec<u8> {
    let mut buf = [0u8; 128];
    let n = encode_frame(m, seq, &mut buf).unwrap();
    buf[..n].to_vec()
}

/// The host's frames, one per robot tick: the handshake, calibration, a short armed stretch
/// with a wobbling duty, then only heartbeats (which do not feed the watchdog): the balance
/// failsafe takes over, brings the robot to rest and disarms.
fn host_frames() -> Vec<Vec<u8>> {
    let mut out = vec![frame(&Message::Hello(Hello::new(0x5eed)), 0)];
    for i in 0..190u32 {
        let armed = i >= 150;
        let d = if armed {
            0.02 * ((i % 9) as f32 - 4.0)
        } else {
            0.0
        };
        let c = Command {
            tick: i as u16, // frame i + 1 is tick i + 1: it answers sensor i
            duty_left: Command::duty_from_f32(d).unwrap(),
            duty_right: Command::duty_from_f32(-d).unwrap(),
            flags: if armed { cmd_flags::ARM } else { 0 },
        };
        out.push(frame(&Message::Command(c), (i + 1) as u8));
    }
    for i in 0..3000u32 {
        let hb = Heartbeat {
            tick: i,
            uptime_ms: i,
        };
        out.push(frame(&Message::Heartbeat(hb), i as u8));
    }
    out
}

/// The MCU end of the PIL link, as `boards/qemu-m0` runs it.
struct Mcu {
    fw: Option<Firmware<PilBoard>>,
    dec: pil::Decoder,
    sample: Option<pil::Sample>,
    probes: u32,
}

impl Mcu {
    fn boot(tx: &mut Vec<u8>) -> Self {
        send(
            &Msg::Boot {
                version: PIL_VERSION,
                schema_hash: SCHEMA_HASH,
            },
            tx,
        );
        Self {
            fw: None,
            dec: pil::Decoder::new(),
            sample: None,
            probes: 0,
        }
    }

    fn feed(&mut self, rx: &[u8], tx: &mut Vec<u8>) {
        for &b in rx {
            match self.dec.push(b) {
                None => {}
                Some(Ok(Msg::Config(c))) => {
                    self.fw = Some(Firmware::new(PilBoard::default(), c).unwrap());
                    send(&Msg::Ready, tx);
                }
                Some(Ok(Msg::Probe)) => {
                    self.probes += 1;
                    send(&Msg::Ready, tx);
                }
                Some(Ok(Msg::Go)) => {}
                Some(Ok(Msg::Sample(s))) => self.sample = Some(s),
                Some(other) => panic!("unexpected {other:?}"),
            }
        }
    }

    fn tick(&mut self, host: &[u8], to_plant: &mut Vec<u8>, to_host: &mut Vec<u8>) {
        let s = self.sample.take().expect("a sample before each tick");
        let fw = self.fw.as_mut().unwrap();
        fw.board_mut().sample = s;
        fw.tick(s.now_us, host, &mut |f: &[u8]| to_host.extend_from_slice(f));
        let d = Drive {
            outputs: fw.board().outputs,
            status: fw.status(),
            faults: fw.faults(),
        };
        send(&Msg::Drive(d), to_plant);
    }
}

fn send(m: &Msg, tx: &mut Vec<u8>) {
    let mut buf = [0u8; pil::MAX_WIRE_LEN];
    let n = pil::encode(m, &mut buf).unwrap();
    tx.extend_from_slice(&buf[..n]);
}

#[test]
fn the_pil_plant_gives_the_virtual_robots_run_bit_for_bit() {
    let sc = scenario();
    let opts = VirtualRobotOptions::default();
    let mut vr = VirtualRobot::new(&sc, opts).unwrap();
    let mut plant = PilPlant::new(&sc, opts).unwrap();
    assert_eq!(plant.phase(), PilPhase::Boot);

    let (mut up, mut down) = (Vec::new(), Vec::new());
    let mut mcu = Mcu::boot(&mut up);
    plant.feed(&up, &mut down).unwrap();
    assert_eq!(plant.phase(), PilPhase::Configuring);
    up.clear();
    mcu.feed(&down, &mut up);
    down.clear();
    plant.feed(&up, &mut down).unwrap(); // the Ready frame
    assert_eq!(plant.phase(), PilPhase::Ready);
    down.clear();
    plant.probe(&mut down);
    up.clear();
    mcu.feed(&down, &mut up);
    assert_eq!(mcu.probes, 1);
    plant.feed(&up, &mut Vec::new()).unwrap();
    assert_eq!(plant.probes_answered(), 1);
    down.clear();
    assert!(plant.go(&mut down));
    assert!(!plant.go(&mut Vec::new()), "go twice");
    mcu.feed(&down, &mut up);

    let mut failsafe_ticks = 0;
    for f in host_frames() {
        let (mut want, mut got) = (Vec::new(), Vec::new());
        vr.tick(&f, &mut want);
        let mut up = Vec::new();
        mcu.tick(&f, &mut up, &mut got);
        assert_eq!(got, want, "host-bound bytes at tick {}", vr.ticks() - 1);
        let mut down = Vec::new();
        plant.feed(&up, &mut down).unwrap();
        mcu.feed(&down, &mut Vec::new());
        if vr.firmware().status() & ismc_proto::status::FALLBACK_BALANCING != 0 {
            failsafe_ticks += 1;
        }
    }
    let (a, b) = (vr.truth(), plant.truth());
    assert_eq!(a.tick, b.tick);
    assert_eq!(a.states, b.states);
    assert_eq!(a.duty, b.duty);
    assert_eq!(a.status, b.status);
    assert_eq!(vr.events(), plant.events());
    assert_eq!(vr.released_at(), plant.released_at());
    assert_eq!(vr.fallen_at(), plant.fallen_at());
    // the run covered both modes: relayed duty, and the MCU's own balance loop
    assert!(vr.released_at().is_some());
    assert!(
        failsafe_ticks > 300,
        "{failsafe_ticks} failsafe ticks; {:?}",
        vr.events()
    );
    assert!(a.duty.iter().filter(|d| d[0] != 0.0).count() > failsafe_ticks);
}

#[test]
fn a_wrong_version_a_refusal_and_a_panic_are_reported() {
    let sc = scenario();
    let mut plant = PilPlant::new(&sc, VirtualRobotOptions::default()).unwrap();
    let mut up = Vec::new();
    send(
        &Msg::Boot {
            version: PIL_VERSION + 1,
            schema_hash: SCHEMA_HASH,
        },
        &mut up,
    );
    let e = plant.feed(&up, &mut Vec::new()).unwrap_err();
    assert!(matches!(e, PilPlantError::Version { .. }));
    assert!(e.to_string().contains("build.sh"), "{e}");

    for (m, want) in [
        (
            Msg::Refused(pil::Text::new("initial tick_rate_hz out of range")),
            "refused its configuration: initial tick_rate_hz",
        ),
        (
            Msg::Panic(pil::Text::new("panicked at main.rs:3:5")),
            "panicked: panicked at main.rs:3:5",
        ),
    ] {
        let mut plant = PilPlant::new(&sc, VirtualRobotOptions::default()).unwrap();
        let mut up = Vec::new();
        send(&m, &mut up);
        let e = plant.feed(&up, &mut Vec::new()).unwrap_err();
        assert!(e.to_string().contains(want), "{e}");
    }

    // a Drive before the ticks started is out of order
    let mut plant = PilPlant::new(&sc, VirtualRobotOptions::default()).unwrap();
    let mut up = Vec::new();
    send(&Msg::Drive(Drive::default()), &mut up);
    let e = plant.feed(&up, &mut Vec::new()).unwrap_err();
    assert_eq!(e, PilPlantError::Unexpected("Drive", PilPhase::Boot));
}

#[test]
fn a_configuration_the_firmware_would_refuse_is_refused_before_any_emulator_runs() {
    let opts = VirtualRobotOptions {
        watchdog_ticks: 0,
        ..VirtualRobotOptions::default()
    };
    let e = PilPlant::new(&scenario(), opts).unwrap_err();
    assert!(e.to_string().contains("watchdog_ticks"), "{e}");
    // the same sentence the in-process robot gives
    let f = VirtualRobot::new(&scenario(), opts).err().unwrap();
    assert_eq!(e.to_string(), f.to_string());
}

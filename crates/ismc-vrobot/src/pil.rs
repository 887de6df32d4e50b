//! The plant side of a processor-in-the-loop (PIL) robot: the firmware runs on an emulated MCU
//! (`firmware-bridge/boards/qemu-m0` under QEMU), and its peripherals are served from here over
//! the PIL link (`firmware_bridge::pil`).
//!
//! [`PilPlant`] is the [`VirtualRobot`](crate::VirtualRobot) with its firmware taken out: the
//! same [`SimBoard`], sampled in the order the firmware samples it, and the same stepping and
//! ground truth, so a PIL run and an in-process run of the same scenario and host bytes meet
//! the same plant, sensor noise included.

use crate::{
    firmware_config, Event, SimBoard, Truth, VirtualRobotError, VirtualRobotOptions, World,
};
use firmware_bridge::pil::{self, Drive, Msg, Sample, PIL_VERSION};
use firmware_bridge::{Board, FirmwareConfig};
use ismc_proto::SCHEMA_HASH;
use ismc_sim::Scenario;

/// Where the exchange with the MCU is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PilPhase {
    /// Waiting for the MCU's `Boot`.
    Boot,
    /// The configuration is sent; waiting for the MCU to take it.
    Configuring,
    /// The MCU took its configuration; probes may be sent; [`PilPlant::go`] starts the ticks.
    Ready,
    /// Ticking: each `Drive` from the MCU advances the plant one period.
    Running,
}

/// Why the exchange with the MCU stopped.
#[derive(Debug, Clone, PartialEq)]
pub enum PilPlantError {
    /// A frame from the MCU did not decode.
    Link(pil::PilError),
    /// The MCU runs another PIL link version or protocol schema.
    Version {
        /// The MCU's [`PIL_VERSION`].
        version: u16,
        /// The MCU's protocol schema hash.
        schema_hash: u32,
    },
    /// The MCU's firmware refused its configuration.
    Refused(String),
    /// The MCU's firmware panicked.
    Panic(String),
    /// A message the MCU should not send in this phase.
    Unexpected(&'static str, PilPhase),
}

impl core::fmt::Display for PilPlantError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            PilPlantError::Link(e) => write!(f, "PIL link: {e}"),
            PilPlantError::Version {
                version,
                schema_hash,
            } => write!(
                f,
                "the emulated MCU speaks PIL link version {version} with protocol schema \
                 0x{schema_hash:08x}; this plant speaks version {PIL_VERSION} with schema \
                 0x{SCHEMA_HASH:08x}: rebuild the firmware (firmware-bridge/boards/build.sh)"
            ),
            PilPlantError::Refused(t) => {
                write!(f, "the emulated MCU refused its configuration: {t}")
            }
            PilPlantError::Panic(t) => write!(f, "the emulated MCU's firmware panicked: {t}"),
            PilPlantError::Unexpected(what, phase) => {
                write!(f, "the emulated MCU sent {what} in phase {phase:?}")
            }
        }
    }
}

impl std::error::Error for PilPlantError {}

/// The SIL plant, sensors and motors of a virtual robot, served to an emulated MCU over the PIL
/// link. Bytes from the MCU go in through [`PilPlant::feed`]; what to send back comes out.
#[derive(Debug, Clone)]
pub struct PilPlant {
    board: SimBoard,
    world: World,
    cfg: FirmwareConfig,
    decoder: pil::Decoder,
    phase: PilPhase,
    status: u16,
    faults: u16,
    probes_answered: u32,
}

fn send(msg: &Msg, tx: &mut Vec<u8>) {
    let mut buf = [0u8; pil::MAX_WIRE_LEN];
    // the buffer is MAX_WIRE_LEN long, the only way encoding can fail
    if let Ok(n) = pil::encode(msg, &mut buf) {
        tx.extend_from_slice(&buf[..n]);
    }
}

impl PilPlant {
    /// The plant of `sc` with the firmware configuration the virtual robot would run (checked
    /// here, so a refused configuration is reported before any emulator starts).
    pub fn new(sc: &Scenario, opts: VirtualRobotOptions) -> Result<Self, VirtualRobotError> {
        let board = SimBoard::new(sc, &opts)?;
        let cfg = firmware_config(sc, &opts);
        cfg.validate().map_err(VirtualRobotError::Firmware)?;
        Ok(Self {
            board,
            world: World::new(sc),
            cfg,
            decoder: pil::Decoder::new(),
            phase: PilPhase::Boot,
            status: 0,
            faults: 0,
            probes_answered: 0,
        })
    }

    /// Bytes from the MCU in (any split); the answers appended to `tx`.
    pub fn feed(&mut self, rx: &[u8], tx: &mut Vec<u8>) -> Result<(), PilPlantError> {
        for &b in rx {
            let Some(r) = self.decoder.push(b) else {
                continue;
            };
            let msg = r.map_err(PilPlantError::Link)?;
            self.on_msg(msg, tx)?;
        }
        Ok(())
    }

    fn on_msg(&mut self, msg: Msg, tx: &mut Vec<u8>) -> Result<(), PilPlantError> {
        match (msg, self.phase) {
            (
                Msg::Boot {
                    version,
                    schema_hash,
                },
                PilPhase::Boot,
            ) => {
                if version != PIL_VERSION || schema_hash != SCHEMA_HASH {
                    return Err(PilPlantError::Version {
                        version,
                        schema_hash,
                    });
                }
                send(&Msg::Config(self.cfg), tx);
                self.phase = PilPhase::Configuring;
            }
            (Msg::Ready, PilPhase::Configuring) => self.phase = PilPhase::Ready,
            // the answer to a probe: the MCU has written its 0x00 to the UART
            (Msg::Ready, PilPhase::Ready) => self.probes_answered += 1,
            (Msg::Refused(t), _) => return Err(PilPlantError::Refused(t.as_str().into())),
            (Msg::Panic(t), _) => return Err(PilPlantError::Panic(t.as_str().into())),
            (Msg::Drive(d), PilPhase::Running) => {
                self.apply(&d);
                let s = self.sample();
                send(&Msg::Sample(s), tx);
            }
            (m, phase) => {
                let what = match m {
                    Msg::Boot { .. } => "Boot",
                    Msg::Ready => "Ready",
                    Msg::Drive(_) => "Drive",
                    _ => "a plant-side message",
                };
                return Err(PilPlantError::Unexpected(what, phase));
            }
        }
        Ok(())
    }

    /// Ask the MCU to write one 0x00 on its protocol UART (to see that the UART's pty is
    /// connected before a host uses it); it answers `Ready` once the byte is written
    /// ([`PilPlant::probes_answered`]). Only in [`PilPhase::Ready`]; else nothing is sent.
    pub fn probe(&self, tx: &mut Vec<u8>) {
        if self.phase == PilPhase::Ready {
            send(&Msg::Probe, tx);
        }
    }

    /// Start the ticks: `Go`, then tick 0's sample. Only in [`PilPhase::Ready`]; returns false
    /// (and sends nothing) otherwise.
    pub fn go(&mut self, tx: &mut Vec<u8>) -> bool {
        if self.phase != PilPhase::Ready {
            return false;
        }
        send(&Msg::Go, tx);
        let s = self.sample();
        send(&Msg::Sample(s), tx);
        self.phase = PilPhase::Running;
        true
    }

    /// The peripherals at the start of a tick, read in the firmware's order (encoders, IMU,
    /// battery: the order the noise is drawn in).
    fn sample(&mut self) -> Sample {
        self.world.begin(&mut self.board);
        let encoders = self.board.encoders();
        let imu = self.board.imu();
        let battery_v = self.board.battery_volts();
        Sample {
            now_us: self.world.now_us(),
            encoders,
            imu,
            battery_v,
        }
    }

    /// The end of a tick: the motors get the MCU's outputs, the plant advances.
    fn apply(&mut self, d: &Drive) {
        self.board.drive(d.outputs[0], d.outputs[1]);
        self.status = d.status;
        self.faults = d.faults;
        self.world.end(&mut self.board, d.status, d.faults);
    }

    world_accessors!();

    /// Where the exchange is.
    pub fn phase(&self) -> PilPhase {
        self.phase
    }
    /// The firmware's status bits after its last tick.
    pub fn status(&self) -> u16 {
        self.status
    }
    /// The firmware's latched fault bits after its last tick.
    pub fn faults(&self) -> u16 {
        self.faults
    }
    /// Probes the MCU has answered.
    pub fn probes_answered(&self) -> u32 {
        self.probes_answered
    }
    /// The configuration sent to the MCU.
    pub fn config(&self) -> &FirmwareConfig {
        &self.cfg
    }
}

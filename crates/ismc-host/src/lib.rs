//! # ismc-host
//!
//! The host side of the twmr balance loop, as one state machine that moves bytes (or protocol
//! messages) in and bytes out, one call per tick:
//!
//! handshake -> (parameters) -> start checks -> shared calibration window -> arming -> armed
//! -> stopping (explicit disarm, confirmed by the MCU's status) -> stopped.
//!
//! Every way out goes through `stopping`: the end of the run, a stop request (a signal, an
//! exception in the caller), a failsafe or fault the MCU reports, a host safety fault, a refused
//! start check, and link loss. The session never re-arms on its own. It logs every tick to an
//! MCAP file ([`runlog`], `docs/LOG_FORMAT.md`) and keeps the figures a live view shows.
//!
//! No I/O but the log file, and no clock: the caller passes the receive time of every call.

#![warn(missing_docs)]

pub mod describe;
pub mod gains;
pub mod replay;
pub mod runlog;

use std::collections::BTreeMap;
use std::path::Path;

use ismc_core::{BalanceLoop, Controller, Estimator, LoopOutput, Mode, SensorSample};
use ismc_proto::{
    caps, cmd_flags, encode_frame, status, Command, Describe, DescribeGet, FaultCode, FrameDecoder,
    Hello, HelloAck, Message, ParamId, ParamStatus, Sensor, MAX_FRAME_LEN, PROTOCOL_VERSION,
    SCHEMA_HASH,
};
use ismc_sim::Scenario;
use serde::{Deserialize, Serialize};
use serde_json::{json, Value};

pub use describe::{
    describe_forbidden, describe_json, describe_mismatches, describe_refusal, describe_text,
    describe_unanswered, RobotFileDescription, DESCRIBE_UNCHECKED,
};
pub use gains::{GainResult, GainUpdate, Gains, GainsRow};
pub use runlog::{
    ControlRow, LinkStats, LogError, RunLog, SensorRow, SetpointRow, TimingRow, YawRow,
};

/// Host options beyond the scenario (SI units).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HostOptions {
    /// Largest start lean at which the host arms [rad].
    pub arm_limit_rad: f64,
    /// Largest standard deviation of the calibrated gyro rate over the calibration window:
    /// above it the robot moved and the host refuses to arm [rad/s].
    pub calibration_max_rate_std_rad_s: f64,
    /// Largest encoder travel during the calibration window [counts].
    pub calibration_max_encoder_counts: i32,
    /// Fewest samples a calibration window must have.
    pub calibration_min_samples: u32,
    /// Longest a calibration window may stay open [s]: an MCU whose `CALIBRATING` bit stays
    /// set past it (a stuck window) is refused. The MCU's own window is
    /// `gyro_calibration_ticks` long (1 s by default at 1 kHz).
    pub calibration_max_s: f64,
    /// Clear latched MCU faults at the start (an explicit operator action).
    pub clear_faults: bool,
    /// Armed ticks to run before the normal end (0 = until stopped).
    pub run_ticks: u64,
    /// Sensor periods of silence after which the link counts as lost (real-time robot).
    pub link_timeout_ticks: u32,
    /// Lock-step robot: resend the last command when no answer came within this [s].
    pub lockstep_resend_s: f64,
    /// Lock-step robot: the link counts as lost after this long without a sensor [s].
    pub lockstep_timeout_s: f64,
    /// Longest wait for the MCU to confirm the disarm [s].
    pub stop_timeout_s: f64,
    /// A sensor message that arrives more than this many periods later than the earliest
    /// arrival seen is not answered (a real-time robot only; 0 = off, the default). After a
    /// stall the caller drains its input and only the newest sensor is answered anyway; this
    /// guards a link that delivers late but in order. It still feeds the estimator.
    pub stale_after_ticks: u32,
    /// Handshake: resend the hello this often [s].
    pub hello_retry_s: f64,
    /// Handshake: give up after this long [s].
    pub hello_timeout_s: f64,
    /// Ticks to wait for the MCU to clear faults, open the calibration window or arm.
    pub answer_timeout_ticks: u32,
    /// Close a log chunk at least this often [s] (what a killed host can lose).
    pub flush_every_s: f64,
    /// Battery voltage under which a low-battery event is raised [V] (0 = 85 % of the drive's
    /// nominal battery voltage).
    pub low_battery_v: f64,
    /// Handshake nonce (16 bits, so it also fits the CAN layout): pick a fresh random one per
    /// session (PROTOCOL.md section 5), as `twmr run` does; a HelloAck that echoes another
    /// nonce after the handshake is another host's, and stops the session.
    pub nonce: u32,
    /// Offset from the caller's monotonic clock to Unix time [ns], for the log's times.
    pub epoch_offset_ns: i64,
}

impl Default for HostOptions {
    fn default() -> Self {
        Self {
            arm_limit_rad: 0.35,
            calibration_max_rate_std_rad_s: 0.01,
            calibration_max_encoder_counts: 20,
            calibration_min_samples: 50,
            calibration_max_s: 10.0,
            clear_faults: false,
            run_ticks: 0,
            link_timeout_ticks: 3,
            lockstep_resend_s: 0.02,
            lockstep_timeout_s: 2.0,
            stop_timeout_s: 0.25,
            stale_after_ticks: 0,
            hello_retry_s: 0.2,
            hello_timeout_s: 2.0,
            answer_timeout_ticks: 200,
            flush_every_s: 0.25,
            low_battery_v: 0.0,
            nonce: 0x1234,
            epoch_offset_ns: 0,
        }
    }
}

impl HostOptions {
    /// Refuse values that cannot work, naming the option and what is allowed.
    pub fn validate(&self) -> Result<(), String> {
        let pos = |name: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(format!("{name} = {v}: must be a finite number > 0"))
            }
        };
        pos("arm_limit_rad", self.arm_limit_rad)?;
        pos(
            "calibration_max_rate_std_rad_s",
            self.calibration_max_rate_std_rad_s,
        )?;
        pos("calibration_max_s", self.calibration_max_s)?;
        pos("lockstep_resend_s", self.lockstep_resend_s)?;
        pos("lockstep_timeout_s", self.lockstep_timeout_s)?;
        pos("stop_timeout_s", self.stop_timeout_s)?;
        pos("hello_retry_s", self.hello_retry_s)?;
        pos("hello_timeout_s", self.hello_timeout_s)?;
        pos("flush_every_s", self.flush_every_s)?;
        if self.calibration_max_encoder_counts < 0 {
            return Err("calibration_max_encoder_counts must be >= 0".into());
        }
        if self.link_timeout_ticks == 0 {
            return Err("link_timeout_ticks must be >= 1".into());
        }
        if !(self.low_battery_v.is_finite() && self.low_battery_v >= 0.0) {
            return Err(format!(
                "low_battery_v = {}: must be a finite number >= 0",
                self.low_battery_v
            ));
        }
        if self.nonce == 0 || self.nonce > 0xFFFF {
            return Err(format!("nonce = {}: must be in 1..=65535", self.nonce));
        }
        Ok(())
    }
}

/// Consecutive sensor frames without `DUTY_CLAMPED` that end a duty-clamp episode (its end
/// event names the clamped ticks); a shorter gap belongs to the same episode.
pub const CLAMP_EPISODE_END_TICKS: u32 = 100;

/// Consecutive sensor frames under `low_battery_v` that raise the low-battery event (once per
/// run); a shorter sag under load does not.
pub const LOW_BATTERY_EVENT_TICKS: u32 = 100;

/// How long a host taking over a held robot runs its estimator on the live sensors before it
/// sends `ARM | TAKEOVER` [s]: several time constants of the complementary filter and the speed
/// filters (docs/ALGORITHMS.md), so the first command is the loop's, not a transient's.
pub const TAKEOVER_WARMUP_S: f64 = 0.5;

/// Where the session is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    /// Waiting for the HelloAck.
    Handshake,
    /// Handshake done; parameters may be exchanged; not yet started.
    Connected,
    /// Asking the MCU to clear latched faults (`clear_faults`).
    ClearingFaults,
    /// The MCU's balance failsafe holds the robot: reading its gyro bias, warming the
    /// estimator up on the live sensors, then taking over with `ARM | TAKEOVER` (no disarm).
    TakingOver,
    /// In the calibration window host and MCU share.
    Calibrating,
    /// Sending ARM until the MCU's status shows it armed.
    Arming,
    /// Balancing.
    Armed,
    /// Disarm sent; waiting for the MCU's status to show it.
    Stopping,
    /// Done.
    Stopped,
}

impl Phase {
    /// After the handshake and before the stop: the MCU's `Sensor.status` carries
    /// `HANDSHAKE_DONE` for this host's session.
    pub fn shares_a_session(self) -> bool {
        !matches!(self, Phase::Handshake | Phase::Stopping | Phase::Stopped)
    }

    /// The phase's name in the log.
    pub fn name(self) -> &'static str {
        match self {
            Phase::Handshake => "handshake",
            Phase::Connected => "connected",
            Phase::ClearingFaults => "clearing_faults",
            Phase::TakingOver => "taking_over",
            Phase::Calibrating => "calibrating",
            Phase::Arming => "arming",
            Phase::Armed => "armed",
            Phase::Stopping => "stopping",
            Phase::Stopped => "stopped",
        }
    }

    /// Every phase.
    pub const ALL: [Phase; 9] = [
        Phase::Handshake,
        Phase::Connected,
        Phase::ClearingFaults,
        Phase::TakingOver,
        Phase::Calibrating,
        Phase::Arming,
        Phase::Armed,
        Phase::Stopping,
        Phase::Stopped,
    ];

    /// The phase of a name in the log ([`Self::name`]).
    pub fn from_name(name: &str) -> Option<Phase> {
        Phase::ALL.into_iter().find(|p| p.name() == name)
    }
}

/// Why the run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StopReason {
    /// Ran its ticks.
    End,
    /// SIGINT.
    Sigint,
    /// SIGTERM.
    Sigterm,
    /// The caller hit an exception.
    Exception,
    /// No sensor message in time, or the port failed.
    LinkLost,
    /// The MCU reported its failsafe.
    Failsafe,
    /// The MCU latched a fault, or disarmed on its own.
    Fault,
    /// The host's own safety checks latched a fault.
    HostFault,
    /// A start check failed before arming.
    Refused,
}

impl StopReason {
    /// Every reason.
    pub const ALL: [StopReason; 9] = [
        StopReason::End,
        StopReason::Sigint,
        StopReason::Sigterm,
        StopReason::Exception,
        StopReason::LinkLost,
        StopReason::Failsafe,
        StopReason::Fault,
        StopReason::HostFault,
        StopReason::Refused,
    ];

    /// The reason's name in the log.
    pub fn name(self) -> &'static str {
        match self {
            StopReason::End => "end",
            StopReason::Sigint => "sigint",
            StopReason::Sigterm => "sigterm",
            StopReason::Exception => "exception",
            StopReason::LinkLost => "link_lost",
            StopReason::Failsafe => "failsafe",
            StopReason::Fault => "fault",
            StopReason::HostFault => "host_fault",
            StopReason::Refused => "refused",
        }
    }

    /// The reason for a name, if it is one a caller may request.
    pub fn requested(name: &str) -> Option<StopReason> {
        Some(match name {
            "end" => StopReason::End,
            "sigint" => StopReason::Sigint,
            "sigterm" => StopReason::Sigterm,
            "exception" => StopReason::Exception,
            "link_lost" => StopReason::LinkLost,
            _ => return None,
        })
    }

    /// The process exit status: 0 ran to the end armed throughout; 1 the robot (or the host's
    /// safety checks) faulted or went to failsafe, or the host hit an exception; 3 link or
    /// connection; 4 refused before arming; 130 interrupted, after the safe stop.
    pub fn exit_status(self) -> i32 {
        match self {
            StopReason::End => 0,
            StopReason::Failsafe
            | StopReason::Fault
            | StopReason::HostFault
            | StopReason::Exception => 1,
            StopReason::LinkLost => 3,
            StopReason::Refused => 4,
            StopReason::Sigint | StopReason::Sigterm => 130,
        }
    }
}

/// Event levels (foxglove.Log).
pub mod level {
    /// Information.
    pub const INFO: u8 = 2;
    /// Warning.
    pub const WARNING: u8 = 3;
    /// Error.
    pub const ERROR: u8 = 4;
}

/// How the session ended.
#[derive(Debug, Clone, PartialEq)]
pub struct StopInfo {
    /// Why.
    pub reason: StopReason,
    /// The sentence shown to the user.
    pub message: String,
    /// The MCU's status showed it disarmed after the host's disarm.
    pub disarm_confirmed: bool,
    /// No disarm was sent: the host stopped before it ever had the motors, and left the robot
    /// to the MCU's balance failsafe, which was holding it up (a disarm would drop it).
    pub left_held: bool,
}

#[derive(Debug, Clone, Default)]
struct Calibration {
    joined: bool,
    retried: bool,
    n: u32,
    sum: f64,
    sum_sq: f64,
    /// Sum of the raw gyro z (yaw) readings, for the heading loop's bias.
    sum_z: f64,
    accel: [f64; 3],
    enc_min: [i32; 2],
    enc_max: [i32; 2],
}

const RING: usize = 1024;

/// A fixed ring of recent values for percentiles.
#[derive(Debug, Clone)]
struct Ring {
    v: Box<[f64; RING]>,
    n: usize,
}

impl Ring {
    fn new() -> Self {
        Self {
            v: Box::new([0.0; RING]),
            n: 0,
        }
    }
    fn push(&mut self, x: f64) {
        self.v[self.n % RING] = x;
        self.n += 1;
    }
    fn quantile(&self, q: f64) -> f64 {
        let m = self.n.min(RING);
        if m == 0 {
            return 0.0;
        }
        let mut s: Vec<f64> = self.v[..m].to_vec();
        s.sort_by(|a, b| a.total_cmp(b));
        s[((q * (m - 1) as f64).round() as usize).min(m - 1)]
    }
}

/// A snapshot for the live view.
#[derive(Debug, Clone, PartialEq)]
pub struct Snapshot {
    /// Phase name.
    pub phase: &'static str,
    /// Last MCU tick.
    pub tick: u32,
    /// Sensor messages per second over the last second [Hz].
    pub rate_hz: f64,
    /// Estimated lean [rad].
    pub theta_rad: f64,
    /// Estimated position [m].
    pub x_m: f64,
    /// Estimated forward speed [m/s].
    pub v_mps: f64,
    /// The live setpoint last applied `[v_mps, omega_radps]` (zero before any).
    pub setpoint: [f64; 2],
    /// Heading estimate [rad], counter-clockwise positive (0 with the yaw loop off).
    pub heading_rad: f64,
    /// Yaw-rate estimate [rad/s] (0 with the yaw loop off).
    pub yaw_rate_radps: f64,
    /// The shaped references `[v_ref_mps, omega_ref_radps]` the loop follows.
    pub reference: [f64; 2],
    /// Duty sent `[left, right]`.
    pub duty: [f64; 2],
    /// Battery [V].
    pub battery_v: f64,
    /// Decoder errors plus missed ticks.
    pub link_errors: u64,
    /// Lateness p99 over the recent ticks [us].
    pub lateness_p99_us: f64,
    /// Receive-to-send p99 over the recent ticks [us].
    pub rx_to_tx_p99_us: f64,
    /// Time armed [s].
    pub armed_s: f64,
    /// MCU status bits.
    pub status: u16,
    /// MCU fault bits.
    pub faults: u16,
}

/// A live gain update checked and waiting for its tick ([`HostSession::stage_gains`]).
struct PendingGains {
    id: u64,
    ctrl: Controller,
    update: GainUpdate,
    request: String,
    client: String,
    staged_tick: Option<u32>,
}

/// The host session.
pub struct HostSession {
    opts: HostOptions,
    period_s: f64,
    gyro_sign: f64,
    /// The heading loop runs (its figures go into the `/control` rows).
    yaw_on: bool,
    accel_pitch_offset_rad: f64,
    low_battery_v: f64,
    core: BalanceLoop,
    phase: Phase,
    row_phase: Phase,
    started_ns: u64,
    phase_since_ns: u64,
    phase_ticks: u32,
    hello_sent_ns: u64,
    ack: Option<HelloAck>,
    tick_rate_hz: u32,
    lockstep: bool,
    link_seq: u8,
    decoder: FrameDecoder,
    calib: Calibration,
    gyro_bias: Option<f64>,
    armed_tick: Option<u32>,
    armed_ticks: u64,
    was_armed: bool,
    last_tick: Option<u32>,
    last_sensor: Option<Sensor>,
    last_rx_ns: u64,
    last_sensor_ns: u64,
    last_tx_ns: u64,
    last_cmd: Option<Command>,
    mcu_ts: Option<u32>,
    mcu_ns: u64,
    min_offset_ns: Option<i64>,
    offset_prev_min: Option<i64>,
    offset_block: u64,
    pending_timing: Option<(u32, u64, f64)>,
    stats: LinkStats,
    lateness: Ring,
    rx_to_tx: Ring,
    rate_window: (u64, u64),
    rate_hz: f64,
    clamp_ticks: u32,
    clamp_quiet: u32,
    clamp_episode: bool,
    low_battery_ticks: u32,
    low_battery_reported: bool,
    last_out: LoopOutput,
    last_duty: [f64; 2],
    events: Vec<(u8, String)>,
    messages: Vec<String>,
    log: Option<RunLog>,
    live: Option<Vec<(u8, u64, String)>>,
    stop: Option<StopInfo>,
    msgs: Vec<Message>,
    out_msgs: Vec<Message>,
    /// Messages the session sends by itself with the next answer: the first Command that
    /// starts a lock-step robot ticking, the takeover's ParamGet.
    extra_out: Vec<Message>,
    /// Takeover: the MCU's gyro bias once read, and the ticks observed since.
    takeover: Option<(Option<f64>, u32)>,
    /// Every `/control` row, kept for a replay ([`Self::set_capture`]); off by default.
    capture: Option<Vec<ControlRow>>,
    /// The drive's stall torque, the limit of `rho0` [N m].
    rho0_max_nm: f64,
    /// Live gain updates numbered so far.
    gain_seq: u64,
    /// The update waiting for its tick.
    pending_gains: Option<PendingGains>,
    /// Outcomes of staged and refused updates, for the caller.
    gain_results: Vec<GainResult>,
    /// The live setpoint given since the last armed tick, applied at the next one.
    pending_setpoint: Option<[f64; 2]>,
    /// The live setpoint last applied.
    setpoint: [f64; 2],
    /// A setpoint given before arming was dropped, and said so (once).
    setpoint_dropped: bool,
    /// A setpoint the loop refused was reported (once).
    setpoint_refused: bool,
    /// The loop time of the newest tick [s] (0 before arming).
    last_t_s: f64,
    /// What the robot file says of the numbers the MCU describes (the start check).
    robot_file: RobotFileDescription,
    /// The MCU's description of itself, once received.
    description: Option<Describe>,
    /// [`Self::begin`] was called before the MCU's Describe arrived (at this time): it goes on
    /// when the Describe arrives, or refuses after [`DESCRIBE_TIMEOUT_S`].
    describe_wait: Option<u64>,
    /// When the last `DescribeGet` went out: asked again every [`DESCRIBE_RESEND_S`] until the
    /// Describe arrives (one lost frame must not refuse a correct robot).
    describe_asked_ns: Option<u64>,
    /// A Describe arrived intact with a value the protocol forbids ([`Self::describe_rejected`]).
    describe_bad: bool,
}

/// How long the start checks wait for the Describe of an MCU that announces `DESCRIBE` [s].
pub const DESCRIBE_TIMEOUT_S: f64 = 1.0;

/// How often the session asks again for a Describe that has not arrived [s].
pub const DESCRIBE_RESEND_S: f64 = 0.2;

fn sensor_sample(s: &Sensor) -> SensorSample {
    SensorSample {
        encoder_counts: [s.enc_left, s.enc_right],
        gyro_rad_s: s.gyro.map(f64::from),
        accel_mps2: s.accel.map(f64::from),
        battery_v: f64::from(s.battery_mv) / 1000.0,
    }
}

/// The JSON form of a protocol message (the same shape as the bindings' dicts).
pub fn message_json(m: &Message) -> Value {
    match m {
        Message::Hello(h) => json!({"type": "hello", "protocol_version": h.protocol_version,
            "schema_hash": h.schema_hash, "nonce": h.host_nonce}),
        Message::HelloAck(a) => json!({"type": "hello_ack", "protocol_version": a.protocol_version,
            "schema_hash": a.schema_hash, "tick_rate_hz": a.tick_rate_hz,
            "capabilities": a.capabilities, "nonce": a.nonce}),
        Message::Sensor(s) => json!({"type": "sensor", "tick": s.tick,
            "timestamp_us": s.timestamp_us, "encoders": [s.enc_left, s.enc_right],
            "gyro": s.gyro, "accel": s.accel, "battery_mv": s.battery_mv, "status": s.status,
            "faults": s.faults, "cmd_age": s.cmd_age,
            "refused_cmds": s.refused_cmds}),
        Message::Command(c) => json!({"type": "command", "tick": c.tick,
            "duty": [Command::duty_to_f32(c.duty_left), Command::duty_to_f32(c.duty_right)],
            "flags": c.flags}),
        Message::ParamGet(g) => json!({"type": "param_get", "id": g.id}),
        Message::ParamSet(s) => json!({"type": "param_set", "id": s.id, "value": s.value}),
        Message::ParamValue(v) => json!({"type": "param_value", "id": v.id,
            "status": v.status as u8, "value": v.value}),
        Message::Fault(f) => json!({"type": "fault", "code": f.code.code(), "tick": f.tick,
            "description": f.code.description()}),
        Message::Heartbeat(h) => json!({"type": "heartbeat", "tick": h.tick,
            "uptime_ms": h.uptime_ms}),
        Message::DescribeGet(_) => json!({"type": "describe_get"}),
        Message::Describe(d) => describe_json(d),
    }
}

/// The sentences of the MCU fault bits.
pub fn describe_mcu_faults(bits: u16) -> String {
    let v: Vec<String> = FaultCode::ALL
        .iter()
        .filter(|c| bits & c.bit() != 0)
        .map(|c| c.description().to_string())
        .collect();
    v.join(" ")
}

fn describe_host_faults(bits: u16) -> String {
    let mut v = Vec::new();
    for b in 0..16 {
        if bits & (1 << b) != 0 {
            v.push(ismc_core::safety::describe(1 << b));
        }
    }
    v.join("; ")
}

/// Whether the session wants the caller's attention after a call (bits of the returned notes).
pub mod notes {
    /// Events are waiting in [`super::HostSession::take_events`].
    pub const EVENTS: u32 = 1 << 0;
    /// Non-sensor messages are waiting in [`super::HostSession::take_messages`].
    pub const MESSAGES: u32 = 1 << 1;
    /// The session has stopped.
    pub const DONE: u32 = 1 << 2;
    /// Live gain outcomes are waiting in [`super::HostSession::take_gain_results`].
    pub const GAINS: u32 = 1 << 3;
}

impl HostSession {
    /// A session for `scenario`, logging to `log_path` (created now) with `metadata` as the
    /// `twmr` record. `now_ns` is the caller's monotonic clock.
    pub fn new(
        scenario: &Scenario,
        opts: HostOptions,
        log_path: Option<&Path>,
        metadata: &BTreeMap<String, String>,
        now_ns: u64,
    ) -> Result<Self, String> {
        opts.validate()?;
        let core = BalanceLoop::new(&scenario.loop_config()).map_err(|e| e.to_string())?;
        let log = match log_path {
            Some(p) => Some(
                RunLog::create(
                    p,
                    metadata,
                    opts.flush_every_s,
                    Self::epoch(opts.epoch_offset_ns, now_ns),
                )
                .map_err(|e| e.to_string())?,
            ),
            None => None,
        };
        let low_battery_v = if opts.low_battery_v > 0.0 {
            opts.low_battery_v
        } else {
            0.85 * scenario.drive.nominal_battery_v
        };
        Ok(Self {
            opts,
            period_s: scenario.period_s,
            gyro_sign: scenario.estimator.gyro_sign,
            yaw_on: scenario.yaw.enabled,
            accel_pitch_offset_rad: scenario.estimator.accel_pitch_offset_rad,
            low_battery_v,
            core,
            phase: Phase::Handshake,
            row_phase: Phase::Handshake,
            started_ns: now_ns,
            phase_since_ns: now_ns,
            phase_ticks: 0,
            hello_sent_ns: 0,
            ack: None,
            tick_rate_hz: 0,
            lockstep: false,
            link_seq: 0,
            decoder: FrameDecoder::new(),
            calib: Calibration::default(),
            gyro_bias: None,
            armed_tick: None,
            armed_ticks: 0,
            was_armed: false,
            last_tick: None,
            last_sensor: None,
            last_rx_ns: now_ns,
            last_sensor_ns: now_ns,
            last_tx_ns: now_ns,
            last_cmd: None,
            mcu_ts: None,
            mcu_ns: 0,
            min_offset_ns: None,
            offset_prev_min: None,
            offset_block: 0,
            pending_timing: None,
            stats: LinkStats::default(),
            lateness: Ring::new(),
            rx_to_tx: Ring::new(),
            rate_window: (now_ns, 0),
            rate_hz: 0.0,
            clamp_ticks: 0,
            clamp_quiet: 0,
            clamp_episode: false,
            low_battery_ticks: 0,
            low_battery_reported: false,
            last_out: LoopOutput::default(),
            last_duty: [0.0; 2],
            events: Vec::new(),
            messages: Vec::new(),
            log,
            live: None,
            stop: None,
            msgs: Vec::with_capacity(8),
            out_msgs: Vec::with_capacity(4),
            extra_out: Vec::new(),
            takeover: None,
            capture: None,
            rho0_max_nm: scenario.drive.stall_torque_nm(),
            gain_seq: 0,
            pending_gains: None,
            gain_results: Vec::new(),
            pending_setpoint: None,
            setpoint: [0.0; 2],
            setpoint_dropped: false,
            setpoint_refused: false,
            last_t_s: 0.0,
            robot_file: RobotFileDescription::of(scenario),
            description: None,
            describe_wait: None,
            describe_asked_ns: None,
            describe_bad: false,
        })
    }

    fn epoch(offset: i64, now_ns: u64) -> u64 {
        (now_ns as i64).saturating_add(offset).max(0) as u64
    }

    fn t_log(&self, now_ns: u64) -> u64 {
        Self::epoch(self.opts.epoch_offset_ns, now_ns)
    }

    // ------------------------------------------------------------------ accessors

    /// The phase.
    pub fn phase(&self) -> Phase {
        self.phase
    }
    /// How it ended, once it has.
    pub fn stop_info(&self) -> Option<&StopInfo> {
        self.stop.as_ref()
    }
    /// The HelloAck, once connected.
    pub fn hello_ack(&self) -> Option<&HelloAck> {
        self.ack.as_ref()
    }
    /// The MCU's tick rate as last reported [Hz].
    pub fn tick_rate_hz(&self) -> u32 {
        self.tick_rate_hz
    }
    /// The robot ticks per frame (it said `caps::LOCKSTEP`).
    pub fn lockstep(&self) -> bool {
        self.lockstep
    }
    /// The calibrated gyro bias [rad/s].
    pub fn gyro_bias(&self) -> Option<f64> {
        self.gyro_bias
    }
    /// Armed ticks so far.
    pub fn armed_ticks(&self) -> u64 {
        self.armed_ticks
    }
    /// The loop time of the newest tick [s]: the `t_s` of its `/control` row (time since the
    /// arming tick; 0 before). A setpoint given now applies at the next tick, one period on.
    pub fn loop_time_s(&self) -> f64 {
        self.last_t_s
    }
    /// The control period [s].
    pub fn period_s(&self) -> f64 {
        self.period_s
    }
    /// Link counters.
    pub fn stats(&self) -> LinkStats {
        let d = self.decoder.stats();
        LinkStats {
            frames_ok: d.frames_ok,
            crc_errors: d.crc_errors,
            framing_errors: d.framing_errors,
            payload_errors: d.payload_errors,
            overruns: d.overruns,
            ..self.stats
        }
    }
    /// Events since the last call: `(level, sentence)`.
    pub fn take_events(&mut self) -> Vec<(u8, String)> {
        core::mem::take(&mut self.events)
    }
    /// Keep a copy of every `/sensor`, `/control`, `/setpoint` and `/gains` row for a live
    /// stream ([`Self::take_live`]); off by default.
    pub fn set_live(&mut self, on: bool) {
        self.live = if on { Some(Vec::new()) } else { None };
    }
    /// The rows kept for the live stream since the last call: `(channel, log time ns, JSON)`,
    /// channel 0 `/sensor`, 1 `/control`, 2 `/setpoint`, 3 `/gains` (at most the newest
    /// 10 000 `/sensor` and `/control` rows).
    pub fn take_live(&mut self) -> Vec<(u8, u64, String)> {
        match self.live.as_mut() {
            Some(v) => core::mem::take(v),
            None => Vec::new(),
        }
    }
    /// Keep every `/control` row the session computes ([`Self::take_rows`]), for a replay;
    /// off by default (it allocates as the rows accumulate).
    pub fn set_capture(&mut self, on: bool) {
        self.capture = if on { Some(Vec::new()) } else { None };
    }
    /// The `/control` rows kept since the last call (empty unless [`Self::set_capture`]).
    pub fn take_rows(&mut self) -> Vec<ControlRow> {
        match self.capture.as_mut() {
            Some(v) => core::mem::take(v),
            None => Vec::new(),
        }
    }
    /// Non-sensor messages received since the last call, as JSON text.
    pub fn take_messages(&mut self) -> Vec<String> {
        core::mem::take(&mut self.messages)
    }
    /// The notes bits for the caller.
    pub fn notes(&self) -> u32 {
        let mut n = 0;
        if !self.events.is_empty() {
            n |= notes::EVENTS;
        }
        if !self.messages.is_empty() {
            n |= notes::MESSAGES;
        }
        if self.phase == Phase::Stopped {
            n |= notes::DONE;
        }
        if !self.gain_results.is_empty() {
            n |= notes::GAINS;
        }
        n
    }
    /// Seconds the caller should wait for input at most before calling [`Self::poll`].
    pub fn wait_s(&self) -> f64 {
        if self.lockstep {
            self.opts.lockstep_resend_s.min(0.05)
        } else {
            (self.period_s * 0.5).clamp(0.0002, 0.05)
        }
    }
    /// The live-view figures.
    pub fn snapshot(&self) -> Snapshot {
        let s = self.last_sensor;
        let st = self.stats();
        Snapshot {
            phase: self.phase.name(),
            tick: s.map_or(0, |s| s.tick),
            rate_hz: self.rate_hz,
            theta_rad: self.last_out.estimate[2],
            x_m: self.last_out.estimate[0],
            v_mps: self.last_out.estimate[1],
            setpoint: self.setpoint,
            heading_rad: self.last_out.heading_rad,
            yaw_rate_radps: self.last_out.yaw_rate_radps,
            reference: [self.last_out.v_ref_mps, self.last_out.omega_ref_radps],
            duty: self.last_duty,
            battery_v: s.map_or(0.0, |s| f64::from(s.battery_mv) / 1000.0),
            link_errors: u64::from(st.crc_errors)
                + u64::from(st.framing_errors)
                + u64::from(st.payload_errors)
                + u64::from(st.can_rejected)
                + st.missed_ticks,
            lateness_p99_us: self.lateness.quantile(0.99),
            rx_to_tx_p99_us: self.rx_to_tx.quantile(0.99),
            armed_s: self.armed_ticks as f64 * self.period_s,
            status: s.map_or(0, |s| s.status),
            faults: s.map_or(0, |s| s.faults),
        }
    }

    // ------------------------------------------------------------------ live gains

    /// The live-tunable values in force.
    pub fn gains(&self) -> Gains {
        Gains::from(self.core.controller().config())
    }

    /// The law that runs.
    pub fn controller_mode(&self) -> Mode {
        self.core.controller().config().mode
    }

    /// The controller configuration in force.
    pub fn controller_config(&self) -> ismc_core::ControllerConfig {
        *self.core.controller().config()
    }

    /// The largest `rho0` a live update may set: the drive's stall torque [N m].
    pub fn rho0_max_nm(&self) -> f64 {
        self.rho0_max_nm
    }

    /// The number of the update waiting for its tick, if any.
    pub fn pending_gains(&self) -> Option<u64> {
        self.pending_gains.as_ref().map(|p| p.id)
    }

    /// Check a live gain update in full and, if it passes, hold it for the next tick: the
    /// first armed tick the session steps from now on runs the new gains (all fields at
    /// once), and a `/gains` record with that tick is logged then. Accepted only while armed
    /// (before, the host's controller is not running; after, the run is stopping), one at a
    /// time. `request` is the client's request as it arrived, `client` who sent it (both
    /// logged). Returns the update's number, or the refusal (also logged to `/gains` and
    /// `/events`, with nothing changed).
    ///
    /// The stability of the nominal loop under a new `k` is the caller's check (see
    /// [`gains`]); everything else is checked here: finite values in range, `rho0` below the
    /// drive's stall torque, and the controller the configuration builds (e.g. an `s` blind
    /// to the input).
    pub fn stage_gains(
        &mut self,
        update: &GainUpdate,
        request: &str,
        client: &str,
        now_ns: u64,
    ) -> Result<u64, (u64, String)> {
        let checked = self.check_gains(update);
        match checked {
            Ok(ctrl) => {
                self.gain_seq += 1;
                let id = self.gain_seq;
                self.pending_gains = Some(PendingGains {
                    id,
                    ctrl,
                    update: *update,
                    request: request.to_string(),
                    client: client.to_string(),
                    staged_tick: self.last_tick,
                });
                Ok(id)
            }
            Err(why) => {
                let id = self.refuse_gains(request, client, &why, now_ns);
                Err((id, why))
            }
        }
    }

    fn check_gains(&self, update: &GainUpdate) -> Result<Controller, String> {
        match self.phase {
            Phase::Armed => {}
            Phase::Stopping | Phase::Stopped => {
                return Err(format!(
                    "the run is {}: live gains apply while the robot is armed",
                    self.phase.name()
                ))
            }
            p => {
                return Err(format!(
                    "the host's controller is not running yet (phase {}): live gains apply \
                     once the robot is armed",
                    p.name()
                ))
            }
        }
        if let Some(p) = &self.pending_gains {
            return Err(format!(
                "update {} is still waiting for its tick; send the next one after it",
                p.id
            ));
        }
        let cfg = self.controller_config();
        update.check(cfg.mode, self.rho0_max_nm)?;
        self.core
            .prepare_controller(update.applied_to(&cfg))
            .map_err(|e| format!("controller: {e}"))
    }

    /// Log the refusal of a live update the caller checked and refused (an unstable nominal
    /// loop, a request it could not parse): a `/gains` record and an event; nothing changes.
    /// Returns the update's number.
    pub fn refuse_gains(&mut self, request: &str, client: &str, reason: &str, now_ns: u64) -> u64 {
        self.gain_seq += 1;
        let id = self.gain_seq;
        let row = GainsRow {
            id,
            status: "refused",
            tick: None,
            staged_tick: self.last_tick,
            client: client.to_string(),
            request: request.to_string(),
            set: None,
            old: self.gains(),
            new: None,
            reason: reason.to_string(),
        };
        self.log_gains(now_ns, &row);
        let text = format!("gain update {id} from {client} refused: {reason}");
        self.event(now_ns, level::WARNING, text);
        self.gain_results.push(GainResult {
            id,
            applied: false,
            tick: None,
            staged_tick: self.last_tick,
            reason: reason.to_string(),
            gains: row.old,
        });
        id
    }

    /// Outcomes of the updates staged or refused since the last call.
    pub fn take_gain_results(&mut self) -> Vec<GainResult> {
        core::mem::take(&mut self.gain_results)
    }

    fn log_gains(&mut self, now_ns: u64, row: &GainsRow) {
        let t = self.t_log(now_ns);
        if let Some(log) = self.log.as_mut() {
            log.gains(t, row);
        }
        if let Some(live) = self.live.as_mut() {
            if let Ok(text) = serde_json::to_string(row) {
                live.push((3, t, text));
            }
        }
    }

    fn refuse_pending(&mut self, p: PendingGains, why: String, now_ns: u64) {
        let row = GainsRow {
            id: p.id,
            status: "refused",
            tick: None,
            staged_tick: p.staged_tick,
            client: p.client,
            request: p.request,
            set: None,
            old: self.gains(),
            new: None,
            reason: why.clone(),
        };
        self.log_gains(now_ns, &row);
        let text = format!("gain update {} dropped: {why}", p.id);
        self.event(now_ns, level::WARNING, text);
        self.gain_results.push(GainResult {
            id: p.id,
            applied: false,
            tick: None,
            staged_tick: p.staged_tick,
            reason: why,
            gains: row.old,
        });
    }

    /// Put a staged update in force before the step of `tick` (logged at that sensor's
    /// receive time, so that a replay finds it in the same read).
    fn apply_gains(&mut self, p: PendingGains, tick: u32) {
        let old = self.gains();
        self.core.install_controller(p.ctrl);
        let new = self.gains();
        let rx_ns = self.last_sensor_ns;
        let text = format!(
            "gains updated at tick {tick} (update {} from {}): {}",
            p.id,
            p.client,
            old.describe_change(&new)
        );
        let row = GainsRow {
            id: p.id,
            status: "applied",
            tick: Some(tick),
            staged_tick: p.staged_tick,
            client: p.client,
            request: p.request,
            set: Some(p.update),
            old,
            new: Some(new),
            reason: String::new(),
        };
        self.log_gains(rx_ns, &row);
        self.event(rx_ns, level::INFO, text);
        self.gain_results.push(GainResult {
            id: p.id,
            applied: true,
            tick: Some(tick),
            staged_tick: p.staged_tick,
            reason: String::new(),
            gains: new,
        });
    }

    // ------------------------------------------------------------------ events

    /// An event of the caller's (a teleop's idle stop, a gamepad lost): logged on `/events`
    /// and handed back by [`Self::take_events`] like the session's own, so it is printed and
    /// streamed in order with them. `lvl` as [`level`] (clamped to 1..=5).
    pub fn note(&mut self, lvl: u8, text: &str, now_ns: u64) {
        self.event(now_ns, lvl.clamp(1, 5), text.to_string());
    }

    fn event(&mut self, now_ns: u64, lvl: u8, text: String) {
        let t = self.t_log(now_ns);
        if let Some(log) = self.log.as_mut() {
            log.event(t, lvl, &text);
        }
        self.events.push((lvl, text));
    }

    fn set_phase(&mut self, p: Phase, now_ns: u64) {
        self.phase = p;
        self.phase_since_ns = now_ns;
        self.phase_ticks = 0;
    }

    fn log_tx(&mut self, m: &Message, now_ns: u64) {
        if matches!(m, Message::Command(_)) {
            return;
        }
        let t = self.t_log(now_ns);
        if let Some(log) = self.log.as_mut() {
            log.message(t, "tx", &message_json(m));
        }
    }

    // ------------------------------------------------------------------ transitions

    /// Start: the Hello to send.
    pub fn start(&mut self, now_ns: u64) -> Message {
        self.hello_sent_ns = now_ns;
        let m = Message::Hello(Hello::new(self.opts.nonce));
        self.log_tx(&m, now_ns);
        m
    }

    /// A parameter or other message the caller wants sent (logged).
    pub fn outgoing(&mut self, m: &Message, now_ns: u64) {
        self.log_tx(m, now_ns);
    }

    /// After the handshake (and any parameters): run the start checks, the calibration window
    /// and arming. Refusals stop the session with [`StopReason::Refused`].
    pub fn begin(&mut self, now_ns: u64) {
        if self.phase != Phase::Connected {
            return;
        }
        let rate = self.tick_rate_hz as f64;
        if (rate * self.period_s - 1.0).abs() > 1e-6 {
            let msg = format!(
                "refused: the host's control period is {:.6} s ({:.6} Hz) but the MCU ticks at \
                 {} Hz; fix: --set period_s={:.6} or --param tick_rate_hz={}",
                self.period_s,
                1.0 / self.period_s,
                self.tick_rate_hz,
                1.0 / rate.max(1.0),
                (1.0 / self.period_s).round()
            );
            self.begin_stop(StopReason::Refused, msg, now_ns);
            return;
        }
        if self.describe_announced() && self.description.is_none() && self.describe_bad {
            self.refuse_bad_describe(now_ns);
            return;
        }
        if self.describe_announced() && self.description.is_none() {
            // asked for at the HelloAck and not yet here: go on when it arrives (in the
            // same read, before that read's sensors, so the run's ticks do not depend on it)
            self.describe_wait.get_or_insert(now_ns);
            return;
        }
        self.describe_wait = None;
        if !self.check_description(now_ns) {
            return;
        }
        if self.mcu_holding() {
            let text = format!(
                "the robot is held by the MCU's balance failsafe (tick {}): taking over without \
                 a disarm",
                self.last_tick.unwrap_or(0)
            );
            self.event(now_ns, level::WARNING, text);
            self.takeover = Some((None, 0));
            self.extra_out.push(Message::ParamGet(ismc_proto::ParamGet {
                id: ParamId::GyroBiasRadS as u8,
            }));
            self.set_phase(Phase::TakingOver, now_ns);
            return;
        }
        self.set_phase(Phase::ClearingFaults, now_ns);
    }

    /// The start check of the MCU's self-description: false (and the session refused, exit 4)
    /// when the MCU's numbers disagree with the robot file's, or it announced DESCRIBE and
    /// never answered; an MCU without the capability passes with one warning.
    fn check_description(&mut self, now_ns: u64) -> bool {
        let announced = self
            .ack
            .is_some_and(|a| a.capabilities & caps::DESCRIBE != 0);
        if !announced {
            let text = DESCRIBE_UNCHECKED.to_string();
            self.event(now_ns, level::WARNING, text);
            return true;
        }
        let Some(d) = self.description else {
            return false; // begin() waits for it
        };
        let Some(why) = describe_refusal(&self.robot_file, &d) else {
            let text = "the robot file matches the MCU's description of itself".to_string();
            self.event(now_ns, level::INFO, text);
            return true;
        };
        let msg = format!("refused: {why}");
        self.begin_stop(StopReason::Refused, msg, now_ns);
        false
    }

    /// The MCU's Describe arrived intact (its CRC held) but with a value the protocol forbids,
    /// at `rx_ns`: the start check refuses with that reason (at once if it is waiting for the
    /// Describe, else when it runs), not with "did not answer". The serial path calls this
    /// itself; a CAN caller calls it when its receiver says
    /// [`ismc_proto::CanReceiver::describe_forbidden`]. Calling it again does nothing.
    pub fn describe_rejected(&mut self, rx_ns: u64) {
        if self.description.is_some() || self.describe_bad {
            return;
        }
        self.describe_bad = true;
        self.describe_asked_ns = None; // asking again would get the same answer
        if self.describe_wait.take().is_some() && self.phase == Phase::Connected {
            self.refuse_bad_describe(rx_ns);
        }
    }

    fn refuse_bad_describe(&mut self, now_ns: u64) {
        let msg = format!("refused: {}", describe_forbidden());
        self.begin_stop(StopReason::Refused, msg, now_ns);
    }

    /// The MCU announced `DESCRIBE` (over serial or CAN): the session asks, and checks.
    fn describe_announced(&self) -> bool {
        self.ack
            .is_some_and(|a| a.capabilities & caps::DESCRIBE != 0)
    }

    /// The MCU's description of itself, once received.
    pub fn description(&self) -> Option<&Describe> {
        self.description.as_ref()
    }

    /// The takeover of a robot the MCU's balance failsafe holds (PROTOCOL.md section 9): read
    /// the MCU's gyro bias (no calibration: the robot is not still), run the estimator on the
    /// live sensors for [`TAKEOVER_WARMUP_S`], then answer with `ARM | TAKEOVER` and the
    /// loop's duty until the MCU's status shows the host in control. Sends nothing before
    /// that: any Command that only stops would end the hold.
    fn take_over(&mut self, s: &Sensor, rx_ns: u64) -> (Option<([f64; 2], u8)>, LoopOutput, f64) {
        let idle = LoopOutput::default();
        let st = s.status;
        let Some((bias, seen)) = self.takeover else {
            return (None, idle, 0.0);
        };
        let holding = st & status::FALLBACK_BALANCING != 0 && st & status::ARMED != 0;
        let warm = ((TAKEOVER_WARMUP_S / self.period_s).round() as u32).max(1);
        if !holding {
            if seen >= warm && st & status::ARMED != 0 && st & status::FAILSAFE_ACTIVE == 0 {
                // the MCU applied the takeover: the host is in control, never disarmed
                self.takeover = None;
                self.was_armed = true;
                let text = format!(
                    "took over from the MCU's balance failsafe at tick {} without a disarm \
                     (lean {:+.4} rad)",
                    s.tick, self.last_out.estimate[2]
                );
                self.event(rx_ns, level::INFO, text);
                self.set_phase(Phase::Armed, rx_ns);
                return self.decide(s, rx_ns, 1);
            }
            let msg = format!(
                "the MCU's balance failsafe stopped holding before the takeover (status \
                 0x{st:04x}): {}",
                if s.faults != 0 {
                    describe_mcu_faults(s.faults)
                } else {
                    "it disarmed".into()
                }
            );
            self.takeover = None;
            self.begin_stop(StopReason::Failsafe, msg, rx_ns);
            return (Some(([0.0; 2], 0)), idle, 0.0);
        }
        let Some(_) = bias else {
            if self.phase_ticks > self.opts.answer_timeout_ticks {
                // the stop leaves the robot as it is: the MCU keeps holding it
                let msg = format!(
                    "the MCU did not report its gyro bias within {} ticks: no takeover",
                    self.opts.answer_timeout_ticks
                );
                self.takeover = None;
                self.begin_stop(StopReason::Refused, msg, rx_ns);
            }
            return (None, idle, 0.0);
        };
        self.takeover = Some((bias, seen.saturating_add(1)));
        if seen + 1 < warm {
            self.core.observe(&sensor_sample(s));
            return (None, idle, 0.0);
        }
        if seen + 1 == warm {
            // the host's loop starts here: a fresh sliding integral, the estimator warm
            self.core.controller_mut().reset();
            self.armed_tick = Some(s.tick);
        }
        let (c, o, t) = self.step_armed(s, 1);
        (c.map(|(d, f)| (d, f | cmd_flags::TAKEOVER)), o, t)
    }

    /// A live velocity setpoint: forward speed `v_mps` [m/s] and yaw rate `omega_radps` [rad/s]
    /// (positive turning left), given at `now_ns`. It is logged at once (`/setpoint`, an input
    /// `twmr replay` feeds back) and applied at the next armed tick, with that tick's time, to
    /// the core's reference generator, which shapes it with the robot's acceleration and jerk
    /// limits and ramps it to zero when no setpoint comes for its deadman time. A newer
    /// setpoint given before that tick replaces it. Setpoints given while the session is not
    /// armed (connecting, calibrating, arming, taking over, stopping) are dropped, with one
    /// warning event: the robot starts at rest whatever was pressed before it armed.
    ///
    /// # Errors
    /// A value that is not finite, naming it; nothing is logged or applied then.
    pub fn set_velocity(
        &mut self,
        v_mps: f64,
        omega_radps: f64,
        now_ns: u64,
    ) -> Result<(), String> {
        if !v_mps.is_finite() || !omega_radps.is_finite() {
            return Err(format!(
                "set_velocity({v_mps}, {omega_radps}): v_mps and omega_radps must be finite \
                 numbers (m/s and rad/s)"
            ));
        }
        let t = self.t_log(now_ns);
        let row = SetpointRow {
            tick: self.last_tick.unwrap_or(0),
            v_mps,
            omega_radps,
        };
        if let Some(log) = self.log.as_mut() {
            log.setpoint(t, &row);
        }
        if let Some(live) = self.live.as_mut() {
            if let Ok(text) = serde_json::to_string(&row) {
                live.push((2, t, text));
            }
        }
        self.pending_setpoint = Some([v_mps, omega_radps]);
        Ok(())
    }

    /// Hand the pending live setpoint to the core before the armed step of `first_tick` (the
    /// first tick of a gap filled by holding); drop it outside the armed phase.
    fn apply_setpoint(&mut self, first_tick: u32, rx_ns: u64) {
        let Some(sp) = self.pending_setpoint.take() else {
            return;
        };
        if self.phase != Phase::Armed {
            if !self.setpoint_dropped {
                self.setpoint_dropped = true;
                let text = format!(
                    "setpoint ({:+.3} m/s, {:+.3} rad/s) dropped: the robot is not armed (phase \
                     {}); setpoints apply only while armed",
                    sp[0],
                    sp[1],
                    self.phase.name()
                );
                self.event(rx_ns, level::WARNING, text);
            }
            return;
        }
        let t = self.t_of(first_tick);
        match self.core.set_velocity(sp[0], sp[1], t) {
            Ok(()) => self.setpoint = sp,
            Err(e) => {
                if !self.setpoint_refused {
                    self.setpoint_refused = true;
                    let text = format!(
                        "setpoint ({:+.3} m/s, {:+.3} rad/s) refused by the loop: {e}",
                        sp[0], sp[1]
                    );
                    self.event(rx_ns, level::WARNING, text);
                }
            }
        }
    }

    /// Ask for the safe stop (from a signal handler's flag, an exception, or the end of input).
    pub fn request_stop(&mut self, reason: StopReason, message: &str, now_ns: u64) {
        if matches!(self.phase, Phase::Stopping | Phase::Stopped) {
            return;
        }
        self.begin_stop(reason, message.to_string(), now_ns);
    }

    /// The MCU's balance failsafe holds the robot up (armed, `FALLBACK_BALANCING`), as the
    /// latest sensor frame says.
    fn mcu_holding(&self) -> bool {
        self.last_sensor.is_some_and(|s| {
            s.status & (status::FALLBACK_BALANCING | status::ARMED)
                == status::FALLBACK_BALANCING | status::ARMED
        })
    }

    /// A stop for `reason` now would leave the robot to the MCU's balance hold: the robot is
    /// held, this host never had the motors (never armed, no `ARM | TAKEOVER` sent), and the
    /// host stops of its own accord (a refusal, or the end of a session that only connected).
    /// A disarm would end the hold and drop the robot; the MCU ends the hold itself when its
    /// `hold_max_s` runs out. A stop the user asks for (SIGINT, SIGTERM) still disarms.
    fn leaves_the_hold(&self, reason: StopReason) -> bool {
        // a lost link as well: the host cannot take over, and a disarm reaching the MCU
        // after a stall would drop a robot this host never had
        matches!(
            reason,
            StopReason::Refused | StopReason::End | StopReason::LinkLost
        ) && !self.was_armed
            && self.armed_tick.is_none()
            && self.mcu_holding()
    }

    fn begin_stop(&mut self, reason: StopReason, message: String, now_ns: u64) {
        let leave_held = self.leaves_the_hold(reason);
        let message = if leave_held {
            format!(
                "{message}; the robot is left as it is, held by the MCU's balance failsafe (no \
                 disarm sent: it would drop the robot); a new `twmr run` can take over, and the \
                 MCU disarms it itself when its hold_max_s runs out"
            )
        } else {
            message
        };
        let lvl = match reason {
            StopReason::End => level::INFO,
            StopReason::Sigint | StopReason::Sigterm => level::WARNING,
            _ => level::ERROR,
        };
        self.event(now_ns, lvl, message.clone());
        if let Some(p) = self.pending_gains.take() {
            let why = format!(
                "the run stopped ({}) before the update took effect",
                reason.name()
            );
            self.refuse_pending(p, why, now_ns);
        }
        self.stop = Some(StopInfo {
            reason,
            message,
            disarm_confirmed: false,
            left_held: leave_held,
        });
        if self.phase == Phase::Handshake || leave_held {
            // nothing was ever armed by this host: no disarm to send or wait for
            self.set_phase(Phase::Stopped, now_ns);
        } else {
            self.set_phase(Phase::Stopping, now_ns);
        }
    }

    fn stopped(&mut self, confirmed: bool, now_ns: u64) {
        if let Some(s) = self.stop.as_mut() {
            s.disarm_confirmed = confirmed;
        }
        let text = if confirmed {
            "disarm confirmed by the MCU".to_string()
        } else {
            format!(
                "the MCU did not confirm the disarm within {} s (its watchdog will disarm it)",
                self.opts.stop_timeout_s
            )
        };
        let lvl = if confirmed {
            level::INFO
        } else {
            level::WARNING
        };
        self.event(now_ns, lvl, text);
        self.set_phase(Phase::Stopped, now_ns);
    }

    // ------------------------------------------------------------------ commands

    fn command(&mut self, duty: [f64; 2], flags: u8) -> Command {
        let to = |d: f64| Command::duty_from_f32(d as f32).unwrap_or(0);
        Command {
            // the freshness the MCU checks: the newest sensor tick this host has seen
            tick: self.last_tick.map_or(0, |t| t as u16),
            duty_left: to(duty[0]),
            duty_right: to(duty[1]),
            flags,
        }
    }

    /// The disarm command (flags 0, zero duty), for a caller that must send one without a
    /// sensor to answer (the stop request of a real-time robot, or a forced exit).
    pub fn disarm_command(&mut self) -> Message {
        let c = self.command([0.0; 2], 0);
        self.last_cmd = Some(c);
        Message::Command(c)
    }

    // ------------------------------------------------------------------ input

    /// Handle received messages at `rx_ns`; `prev_tx_ns` is when the previous answer was
    /// written. The messages to send are appended to `out`. Returns the notes bits.
    pub fn handle(
        &mut self,
        msgs: &[Message],
        rx_ns: u64,
        prev_tx_ns: u64,
        out: &mut Vec<Message>,
    ) -> u32 {
        if prev_tx_ns > self.last_tx_ns {
            self.last_tx_ns = prev_tx_ns;
        }
        if let Some((tick, t_rx, lateness)) = self.pending_timing.take() {
            let dt = prev_tx_ns.saturating_sub(t_rx) as f64 / 1e3;
            self.rx_to_tx.push(dt);
            let t = self.t_log(t_rx);
            if let Some(log) = self.log.as_mut() {
                log.timing(
                    t,
                    &TimingRow {
                        tick,
                        rx_to_tx_us: dt,
                        lateness_us: lateness,
                        answered: true,
                    },
                );
            }
        }
        if !msgs.is_empty() {
            self.last_rx_ns = rx_ns;
        }
        let newest = msgs.iter().rposition(|m| matches!(m, Message::Sensor(_)));
        for (i, m) in msgs.iter().enumerate() {
            match m {
                Message::Sensor(s) => {
                    let answer = Some(i) == newest;
                    if let Some(c) = self.on_sensor(s, rx_ns, answer) {
                        self.last_cmd = Some(c);
                        out.push(Message::Command(c));
                    }
                }
                other => self.on_other(other, rx_ns),
            }
        }
        for m in core::mem::take(&mut self.extra_out) {
            self.log_tx(&m, rx_ns);
            out.push(m);
        }
        self.poll(rx_ns, out)
    }

    /// Handle serial bytes: decode, [`Self::handle`], encode the answers into `tx`.
    pub fn feed_serial(&mut self, rx: &[u8], rx_ns: u64, prev_tx_ns: u64, tx: &mut Vec<u8>) -> u32 {
        self.stats.rx_bytes += rx.len() as u64;
        let mut msgs = core::mem::take(&mut self.msgs);
        msgs.clear();
        let mut damaged = false;
        for &b in rx {
            match self.decoder.push(b) {
                Some(Ok((_, m))) => msgs.push(m),
                Some(Err(_)) => damaged = true,
                None => {}
            }
        }
        if self.decoder.describe_forbidden() {
            self.describe_rejected(rx_ns);
        }
        // both buffers are the session's own, reused tick after tick (no allocation per tick)
        let mut out = core::mem::take(&mut self.out_msgs);
        out.clear();
        let mut n = self.handle(&msgs, rx_ns, prev_tx_ns, &mut out);
        let got_sensor = msgs.iter().any(|m| matches!(m, Message::Sensor(_)));
        self.msgs = msgs;
        if self.lockstep
            && !got_sensor
            && damaged
            && out.is_empty()
            && rx.last() == Some(&0)
            && !matches!(self.phase, Phase::Handshake | Phase::Stopped)
        {
            // a lock-step robot answered, but its sensor frame did not survive the link (a
            // frame was rejected): ask again now rather than after the resend timeout. Intact
            // frames without a sensor are no reason: a robot behind a real UART (the PIL
            // firmware in QEMU) sends a tick's frames byte by byte, so a read can end after
            // the sensor's heartbeat, or before the sensor, and asking then would tick it twice
            if let Some(c) = self.last_cmd {
                out.push(Message::Command(c));
                self.stats.resent_commands += 1;
                n = self.notes();
            }
        }
        for m in &out {
            self.encode_serial(m, tx);
        }
        self.out_msgs = out;
        n
    }

    /// Encode one message as a serial frame into `tx` (with the session's link sequence).
    pub fn encode_serial(&mut self, m: &Message, tx: &mut Vec<u8>) {
        let mut buf = [0u8; MAX_FRAME_LEN];
        if let Ok(n) = encode_frame(m, self.link_seq, &mut buf) {
            self.link_seq = self.link_seq.wrapping_add(1);
            tx.extend_from_slice(&buf[..n]);
            self.stats.tx_bytes += n as u64;
        }
    }

    /// Count CAN frames the caller's receiver rejected.
    pub fn add_can_rejected(&mut self, n: u32) {
        self.stats.can_rejected = self.stats.can_rejected.wrapping_add(n);
    }

    /// Time-driven work with no input: handshake retries, lock-step resends, link loss,
    /// the stop timeout, the log flush. Appends what to send to `out`; returns the notes.
    pub fn poll(&mut self, now_ns: u64, out: &mut Vec<Message>) -> u32 {
        let since = |t: u64| now_ns.saturating_sub(t) as f64 * 1e-9;
        if let Some(t) = self.describe_asked_ns {
            if self.description.is_some() || self.phase != Phase::Connected {
                self.describe_asked_ns = None;
            } else if since(t) > DESCRIBE_RESEND_S {
                out.push(Message::DescribeGet(DescribeGet));
                self.describe_asked_ns = Some(now_ns);
            }
        }
        if let Some(t0) = self.describe_wait {
            if self.phase == Phase::Connected && since(t0) > DESCRIBE_TIMEOUT_S {
                self.describe_wait = None;
                let msg = format!("refused: {}", describe_unanswered());
                self.begin_stop(StopReason::Refused, msg, now_ns);
            }
        }
        match self.phase {
            Phase::Handshake => {
                if since(self.started_ns) > self.opts.hello_timeout_s {
                    let msg = format!(
                        "no hello_ack within {} s: is the MCU connected, powered and running \
                         twmr firmware at this baud rate?",
                        self.opts.hello_timeout_s
                    );
                    self.begin_stop(StopReason::LinkLost, msg, now_ns);
                } else if since(self.hello_sent_ns) > self.opts.hello_retry_s {
                    out.push(self.start(now_ns));
                }
            }
            Phase::Stopped => {}
            _ => {
                let silent = since(self.last_sensor_ns);
                let lost = if self.lockstep {
                    silent > self.opts.lockstep_timeout_s
                } else {
                    silent > f64::from(self.opts.link_timeout_ticks) * self.period_s
                };
                if self.phase == Phase::Stopping {
                    if since(self.phase_since_ns) > self.opts.stop_timeout_s {
                        self.stopped(false, now_ns);
                    } else if since(self.last_tx_ns.max(self.last_sensor_ns))
                        > (2.0 * self.period_s).max(self.opts.lockstep_resend_s)
                    {
                        // nothing to answer: repeat the disarm, for a link that is only partly
                        // down (or a lock-step robot waiting for a frame)
                        out.push(self.disarm_command());
                        self.last_tx_ns = now_ns;
                    }
                } else if lost {
                    let msg = format!(
                        "link lost: no sensor message for {:.1} ms ({:.1} tick periods); \
                         check the cable and the robot's power",
                        silent * 1e3,
                        silent / self.period_s
                    );
                    self.begin_stop(StopReason::LinkLost, msg, now_ns);
                    if self.phase == Phase::Stopping {
                        // not when the robot is left held (begin_stop went to Stopped)
                        out.push(self.disarm_command());
                        self.last_tx_ns = now_ns;
                    }
                } else if self.lockstep
                    && since(self.last_tx_ns.max(self.last_rx_ns)) > self.opts.lockstep_resend_s
                {
                    if let Some(c) = self.last_cmd {
                        out.push(Message::Command(c));
                        self.stats.resent_commands += 1;
                        self.last_tx_ns = now_ns;
                    }
                }
            }
        }
        let st = self.stats();
        let t = self.t_log(now_ns);
        if let Some(log) = self.log.as_mut() {
            if let Err(e) = log.maybe_flush(t, &st) {
                let text = format!("{e}; logging stopped");
                self.log = None;
                self.events.push((level::ERROR, text));
            }
        }
        self.notes()
    }

    fn on_other(&mut self, m: &Message, rx_ns: u64) {
        let j = message_json(m);
        let t = self.t_log(rx_ns);
        if let Some(log) = self.log.as_mut() {
            log.message(t, "rx", &j);
        }
        match m {
            Message::HelloAck(a) if self.phase.shares_a_session() && a.nonce != self.opts.nonce => {
                // PROTOCOL.md section 5: the MCU answers every Hello; one that echoes another
                // nonce answered another host, which the MCU now also takes commands from
                // (section 9: it disarmed itself at that Hello, or its balance failsafe holds
                // the robot for the other host to take over). Nothing more is sent: a disarm
                // from here would end that hold, or break into the other host's arming.
                let msg = format!(
                    "another host connected to this MCU: a HelloAck answered nonce 0x{:04x} \
                     (this host's is 0x{:04x}); a robot takes commands from one host at a time, \
                     so this host sends nothing more (the MCU disarmed itself at that Hello, or \
                     its failsafe holds the robot for the other host)",
                    a.nonce, self.opts.nonce
                );
                self.begin_stop(StopReason::LinkLost, msg, rx_ns);
                self.set_phase(Phase::Stopped, rx_ns);
            }
            Message::HelloAck(a) if self.phase == Phase::Handshake => {
                if a.nonce != self.opts.nonce {
                    return; // an answer to another host's hello
                }
                if (a.protocol_version, a.schema_hash) != (PROTOCOL_VERSION, SCHEMA_HASH) {
                    let msg = format!(
                        "the MCU speaks protocol {} (schema 0x{:08x}); this host speaks {} \
                         (schema 0x{:08x}): flash matching firmware",
                        a.protocol_version, a.schema_hash, PROTOCOL_VERSION, SCHEMA_HASH
                    );
                    self.ack = Some(*a);
                    self.begin_stop(StopReason::LinkLost, msg, rx_ns);
                    self.set_phase(Phase::Stopped, rx_ns);
                    return;
                }
                self.ack = Some(*a);
                self.tick_rate_hz = u32::from(a.tick_rate_hz);
                self.lockstep = a.capabilities & caps::LOCKSTEP != 0;
                self.last_sensor_ns = rx_ns;
                self.set_phase(Phase::Connected, rx_ns);
                if a.capabilities & caps::DESCRIBE != 0 {
                    // before the first Command: a lock-step robot answers it without a tick,
                    // so the Describe arrives before the first Sensor and waiting for it
                    // costs no tick (the run stays independent of the link's timing)
                    self.extra_out.push(Message::DescribeGet(DescribeGet));
                    self.describe_asked_ns = Some(rx_ns);
                }
                if self.lockstep {
                    // a lock-step robot ticks only on Commands: a disarm (always honoured)
                    // starts it, and every Sensor is answered from then on
                    let c = self.disarm_command();
                    self.extra_out.push(c);
                }
                let text = format!(
                    "connected: protocol {}, MCU tick rate {} Hz, capabilities 0x{:x}{}",
                    a.protocol_version,
                    a.tick_rate_hz,
                    a.capabilities,
                    if self.lockstep { " (lock-step)" } else { "" }
                );
                self.event(rx_ns, level::INFO, text);
            }
            Message::Describe(d) if self.description.is_none() => {
                self.description = Some(*d);
                let text = describe_text(d);
                self.event(rx_ns, level::INFO, text);
                if self.describe_wait.is_some() {
                    self.begin(rx_ns);
                }
            }
            Message::ParamValue(v)
                if v.id == ParamId::TickRateHz as u8 && v.status == ParamStatus::Ok =>
            {
                self.tick_rate_hz = v.value;
            }
            Message::ParamValue(v)
                if v.id == ParamId::GyroBiasRadS as u8
                    && v.status == ParamStatus::Ok
                    && matches!(self.takeover, Some((None, _))) =>
            {
                let b = f64::from(f32::from_bits(v.value));
                self.gyro_bias = Some(b);
                self.core.set_gyro_bias(b);
                // the estimator's origin: where the host's loop starts from
                self.core.reset();
                self.takeover = Some((Some(b), 0));
                let text = format!(
                    "the MCU's gyro bias is {b:+.5} rad/s; warming the estimator up for {} s",
                    TAKEOVER_WARMUP_S
                );
                self.event(rx_ns, level::INFO, text);
            }
            Message::Fault(f) => {
                let text = format!(
                    "MCU fault {:?} at tick {}: {}",
                    f.code,
                    f.tick,
                    f.code.description()
                );
                self.event(rx_ns, level::ERROR, text);
            }
            _ => {}
        }
        self.messages.push(j.to_string());
    }

    fn track_time(&mut self, s: &Sensor, rx_ns: u64) -> f64 {
        match self.mcu_ts {
            Some(prev) => self.mcu_ns += u64::from(s.timestamp_us.wrapping_sub(prev)) * 1000,
            None => self.mcu_ns = u64::from(s.timestamp_us) * 1000,
        }
        self.mcu_ts = Some(s.timestamp_us);
        let offset = rx_ns as i64 - self.mcu_ns as i64;
        // the earliest arrival over the last two 2-second blocks of MCU time: a baseline that
        // follows a drift between the MCU's crystal and the host's clock
        let block = self.mcu_ns / 2_000_000_000;
        if block != self.offset_block {
            self.offset_prev_min = if block == self.offset_block + 1 {
                self.min_offset_ns
            } else {
                None
            };
            self.min_offset_ns = None;
            self.offset_block = block;
        }
        if self.min_offset_ns.is_none_or(|m| offset < m) {
            self.min_offset_ns = Some(offset);
        }
        let base = match (self.min_offset_ns, self.offset_prev_min) {
            (Some(a), Some(b)) => a.min(b),
            (Some(a), None) => a,
            (None, _) => offset,
        };
        (offset - base) as f64 / 1e3
    }

    fn on_sensor(&mut self, s: &Sensor, rx_ns: u64, answer: bool) -> Option<Command> {
        self.stats.sensors += 1;
        self.last_sensor_ns = rx_ns;
        let ahead = match self.last_tick {
            Some(t) => s.tick.wrapping_sub(t),
            None => 1,
        };
        // A tick that is not newer than the newest seen (repeated, or older: a link that
        // reorders) is stepped as one period, never as the wrapped difference (about 2^32,
        // which the zero-order hold would have filled with 50 periods); and the newest tick
        // stays the reference for the next gap.
        let newer = ahead > 0 && ahead < 1 << 30;
        let gap = if newer { ahead } else { 1 };
        if gap > 1 {
            self.stats.missed_ticks += u64::from(gap - 1);
        }
        if newer {
            // the first sensor is newer too (`ahead` = 1 when there was none)
            self.last_tick = Some(s.tick);
        }
        self.last_sensor = Some(*s);
        let lateness = self.track_time(s, rx_ns);
        let stale = !self.lockstep
            && self.opts.stale_after_ticks > 0
            && lateness > f64::from(self.opts.stale_after_ticks) * self.period_s * 1e6;
        let answer = answer && !stale;
        if lateness > self.period_s * 1e6 && !self.lockstep {
            self.stats.late_ticks += 1;
        }
        self.lateness.push(lateness);
        // sensor rate over one-second windows
        self.rate_window.1 += 1;
        let span = rx_ns.saturating_sub(self.rate_window.0);
        if span >= 1_000_000_000 {
            self.rate_hz = self.rate_window.1 as f64 * 1e9 / span as f64;
            self.rate_window = (rx_ns, 0);
        }
        let t = self.t_log(rx_ns);
        let mcu_ns = self.mcu_ns;
        if let Some(log) = self.log.as_mut() {
            log.sensor(t, mcu_ns, &SensorRow::from(s));
        }
        self.phase_ticks = self.phase_ticks.saturating_add(1);
        self.watch(s, rx_ns);
        let (cmd, out, t_s) = self.decide(s, rx_ns, gap);
        // a command is built (and numbered) only when it is sent
        let c = if answer {
            cmd.map(|(duty, flags)| self.command(duty, flags))
        } else {
            None
        };
        let row = ControlRow {
            tick: s.tick,
            t_s,
            phase: self.row_phase.name(),
            estimate: out.estimate,
            x_ref: out.reference.x_ref,
            gamma_c_nm: out.reference.gamma_c,
            u0_nm: out.control.u0,
            u1_nm: out.control.u1,
            u_nm: out.control.u,
            sigma: out.control.sigma,
            duty_cmd: out.command.duty,
            duty: c.map_or([0.0; 2], |c| {
                [
                    f64::from(Command::duty_to_f32(c.duty_left)),
                    f64::from(Command::duty_to_f32(c.duty_right)),
                ]
            }),
            flags: c.map_or(0, |c| c.flags),
            cmd_tick: c.map_or(0, |c| c.tick),
            host_faults: out.faults,
            saturated: out.command.saturated,
            yaw: self.yaw_on.then_some(YawRow {
                heading_rad: out.heading_rad,
                yaw_rate_radps: out.yaw_rate_radps,
                heading_ref_rad: out.heading_ref_rad,
                v_ref_mps: out.v_ref_mps,
                omega_ref_radps: out.omega_ref_radps,
                yaw_nm: out.yaw_nm,
                yaw_demand_nm: out.yaw_demand_nm,
                yaw_limited: out.yaw_limited,
            }),
        };
        self.last_out = out;
        self.last_duty = row.duty;
        self.last_t_s = t_s;
        if let Some(rows) = self.capture.as_mut() {
            rows.push(row);
        }
        if let Some(live) = self.live.as_mut() {
            if live.len() >= 10_000 {
                live.drain(..2);
            }
            let srow = SensorRow::from(s);
            if let (Ok(a), Ok(b)) = (serde_json::to_string(&srow), serde_json::to_string(&row)) {
                live.push((0, t, a));
                live.push((1, t, b));
            }
        }
        if let Some(log) = self.log.as_mut() {
            log.control(t, &row);
            if !answer {
                log.timing(
                    t,
                    &TimingRow {
                        tick: s.tick,
                        rx_to_tx_us: 0.0,
                        lateness_us: lateness,
                        answered: false,
                    },
                );
            }
        }
        if !answer {
            return None;
        }
        if c.is_some() {
            self.pending_timing = Some((s.tick, rx_ns, lateness));
        }
        c
    }

    /// Events that do not change the phase: duty-clamp episodes, low battery.
    fn watch(&mut self, s: &Sensor, rx_ns: u64) {
        if s.status & status::DUTY_CLAMPED != 0 {
            self.clamp_ticks += 1;
            self.clamp_quiet = 0;
            if !self.clamp_episode {
                self.clamp_episode = true;
                let text = format!("duty clamped to duty_max by the MCU (tick {})", s.tick);
                self.event(rx_ns, level::WARNING, text);
            }
        } else if self.clamp_episode {
            self.clamp_quiet += 1;
            if self.clamp_quiet >= CLAMP_EPISODE_END_TICKS {
                let text = format!(
                    "duty clamp episode ended: {} clamped ticks (tick {})",
                    self.clamp_ticks, s.tick
                );
                self.event(rx_ns, level::INFO, text);
                self.clamp_episode = false;
                self.clamp_ticks = 0;
            }
        }
        let v = f64::from(s.battery_mv) / 1000.0;
        if s.battery_mv > 0 && v < self.low_battery_v {
            self.low_battery_ticks += 1;
            if self.low_battery_ticks >= LOW_BATTERY_EVENT_TICKS && !self.low_battery_reported {
                self.low_battery_reported = true;
                let text = format!(
                    "low battery: {v:.2} V, under {:.2} V; land the robot",
                    self.low_battery_v
                );
                self.event(rx_ns, level::WARNING, text);
            }
        } else {
            self.low_battery_ticks = 0;
        }
    }

    /// The stop sentence for a sensor without `HANDSHAKE_DONE` after the handshake: the MCU
    /// reset (it sends a Sensor every tick, before any Hello too, and its tick restarts from
    /// 0: PROTOCOL.md section 5), or a Hello it could not accept ended the session
    /// (`HandshakeMismatch`).
    fn describe_lost_handshake(&self, s: &Sensor) -> String {
        let newest = self.last_tick.unwrap_or(s.tick);
        if s.faults & FaultCode::HandshakeMismatch.bit() != 0 {
            return format!(
                "the MCU dropped this host's handshake at tick {}: a Hello it could not accept \
                 reached it (another host on this link?); {}",
                s.tick,
                describe_mcu_faults(s.faults)
            );
        }
        let went_back = if s.tick < newest {
            format!(" (its tick went back from {newest} to {})", s.tick)
        } else {
            String::new()
        };
        format!(
            "the MCU restarted{went_back}: it no longer has this host's handshake (status \
             0x{:04x}). A reset: a brown-out, its own watchdog or a loose supply wire? Check \
             the battery and the wiring",
            s.status
        )
    }

    fn refuse(&mut self, msg: String, now_ns: u64) {
        self.begin_stop(
            StopReason::Refused,
            format!("refused to arm: {msg}"),
            now_ns,
        );
    }

    /// What to send for this sensor: `(duty, flags)` or nothing, the loop output, and `t_s`.
    fn decide(
        &mut self,
        s: &Sensor,
        rx_ns: u64,
        gap: u32,
    ) -> (Option<([f64; 2], u8)>, LoopOutput, f64) {
        // the phase that answers this sensor (a transition below may re-enter decide)
        self.row_phase = self.phase;
        let idle = LoopOutput::default();
        let disarm = Some(([0.0; 2], 0u8));
        let st = s.status;
        let timeout = self.phase_ticks > self.opts.answer_timeout_ticks;
        if self.phase.shares_a_session() && st & status::HANDSHAKE_DONE == 0 {
            // the MCU no longer has this host's handshake: it restarted, or another
            // protocol's Hello reached it; none of its commands would be honoured now
            let msg = self.describe_lost_handshake(s);
            self.begin_stop(StopReason::Fault, msg, rx_ns);
            let newest = self.last_tick.unwrap_or(s.tick);
            return (disarm, idle, self.t_of(newest));
        }
        match self.phase {
            Phase::Handshake | Phase::Stopped => (None, idle, 0.0),
            // a robot the MCU's balance failsafe holds is not disarmed: it would fall
            Phase::Connected if st & status::FALLBACK_BALANCING != 0 => (None, idle, 0.0),
            Phase::Connected => (disarm, idle, 0.0),
            Phase::TakingOver => self.take_over(s, rx_ns),
            Phase::ClearingFaults => {
                let latched =
                    s.faults != 0 || st & (status::FAULT_LATCHED | status::FAILSAFE_ACTIVE) != 0;
                if !latched {
                    self.calib = Calibration::default();
                    self.set_phase(Phase::Calibrating, rx_ns);
                    return self.decide(s, rx_ns, gap);
                }
                if !self.opts.clear_faults {
                    let what = if s.faults != 0 {
                        describe_mcu_faults(s.faults)
                    } else {
                        "the MCU's failsafe has run.".to_string()
                    };
                    self.refuse(
                        format!(
                            "the MCU has a latched fault (bits 0x{:04x}): {what} Check the \
                             robot, then run again with --clear-faults to clear it",
                            s.faults
                        ),
                        rx_ns,
                    );
                    return (disarm, idle, 0.0);
                }
                if self.phase_ticks == 1 {
                    let text = format!(
                        "clearing latched MCU faults (bits 0x{:04x}): {}",
                        s.faults,
                        describe_mcu_faults(s.faults)
                    );
                    self.event(rx_ns, level::WARNING, text);
                }
                if timeout {
                    self.refuse(
                        format!(
                            "the MCU did not clear its faults (bits 0x{:04x}) within {} ticks",
                            s.faults, self.opts.answer_timeout_ticks
                        ),
                        rx_ns,
                    );
                    return (disarm, idle, 0.0);
                }
                (Some(([0.0; 2], cmd_flags::CLEAR_FAULTS)), idle, 0.0)
            }
            Phase::Calibrating => {
                let open = st & status::CALIBRATING != 0;
                if !self.calib.joined {
                    if open {
                        self.calib.joined = true;
                        self.calib.enc_min = [s.enc_left, s.enc_right];
                        self.calib.enc_max = [s.enc_left, s.enc_right];
                        let text = format!(
                            "calibrating: keep the robot still (window opened at tick {})",
                            s.tick
                        );
                        self.event(rx_ns, level::INFO, text);
                    } else {
                        if timeout {
                            self.refuse(
                                "the MCU did not open a calibration window (CALIBRATE sent for \
                                 too long): is its firmware current?"
                                    .into(),
                                rx_ns,
                            );
                            return (disarm, idle, 0.0);
                        }
                        return (Some(([0.0; 2], cmd_flags::CALIBRATE)), idle, 0.0);
                    }
                }
                if open {
                    let c = &mut self.calib;
                    let r = self.gyro_sign * f64::from(s.gyro[1]);
                    c.n += 1;
                    c.sum += r;
                    c.sum_sq += r * r;
                    c.sum_z += f64::from(s.gyro[2]);
                    for i in 0..3 {
                        c.accel[i] += f64::from(s.accel[i]);
                    }
                    let e = [s.enc_left, s.enc_right];
                    for i in 0..2 {
                        c.enc_min[i] = c.enc_min[i].min(e[i]);
                        c.enc_max[i] = c.enc_max[i].max(e[i]);
                    }
                    let open_s = f64::from(c.n) * self.period_s;
                    if open_s > self.opts.calibration_max_s {
                        let msg = format!(
                            "the MCU's calibration window has stayed open for {} samples \
                             ({open_s:.3} s), longer than calibration_max_s = {} s: its \
                             CALIBRATING bit seems stuck; is its firmware current?",
                            c.n, self.opts.calibration_max_s
                        );
                        self.refuse(msg, rx_ns);
                    }
                    return (disarm, idle, 0.0);
                }
                // the window closed: check it and arm
                let c = self.calib.clone();
                if c.n < self.opts.calibration_min_samples && !c.retried {
                    // joined the tail of a window already open (the MCU's boot calibration):
                    // too few samples, so open a fresh window of our own
                    self.calib = Calibration {
                        retried: true,
                        ..Calibration::default()
                    };
                    self.phase_ticks = 0;
                    return (Some(([0.0; 2], cmd_flags::CALIBRATE)), idle, 0.0);
                }
                if c.n < self.opts.calibration_min_samples {
                    self.refuse(
                        format!(
                            "the calibration window had {} samples, fewer than {}",
                            c.n, self.opts.calibration_min_samples
                        ),
                        rx_ns,
                    );
                    return (disarm, idle, 0.0);
                }
                let n = f64::from(c.n);
                let mean = c.sum / n;
                let std = (c.sum_sq / n - mean * mean).max(0.0).sqrt();
                let travel = (0..2)
                    .map(|i| c.enc_max[i].wrapping_sub(c.enc_min[i]))
                    .max()
                    .unwrap_or(0);
                if std > self.opts.calibration_max_rate_std_rad_s
                    || travel > self.opts.calibration_max_encoder_counts
                {
                    self.refuse(
                        format!(
                            "the robot moved during calibration: pitch-rate std {std:.4} rad/s \
                             (allowed {:.4}), encoder travel {travel} counts (allowed {}); hold \
                             it still and run again",
                            self.opts.calibration_max_rate_std_rad_s,
                            self.opts.calibration_max_encoder_counts
                        ),
                        rx_ns,
                    );
                    return (disarm, idle, 0.0);
                }
                let a = [c.accel[0] / n, c.accel[1] / n, c.accel[2] / n];
                // the robot file's level offset of the accelerometer mounting is the estimator's too
                let lean = Estimator::accel_pitch(&a) - self.accel_pitch_offset_rad;
                if lean.is_nan() || lean.abs() > self.opts.arm_limit_rad {
                    self.refuse(
                        format!(
                            "start lean {lean:+.3} rad is beyond the arm limit {:.3} rad; stand \
                             the robot up (or raise --arm-limit-rad)",
                            self.opts.arm_limit_rad
                        ),
                        rx_ns,
                    );
                    return (disarm, idle, 0.0);
                }
                self.gyro_bias = Some(mean);
                self.core.set_gyro_bias(mean);
                let yaw = self.core.config().yaw;
                if yaw.enabled {
                    // the heading loop's z bias from the same still window
                    self.core.set_yaw_gyro_bias(yaw.gyro_sign * (c.sum_z / n));
                }
                self.core.reset();
                let text = format!(
                    "calibrated on {} samples: gyro bias {mean:+.5} rad/s (std {std:.5}), start \
                     lean {lean:+.4} rad; arming",
                    c.n
                );
                self.event(rx_ns, level::INFO, text);
                self.set_phase(Phase::Arming, rx_ns);
                self.armed_tick = Some(s.tick);
                self.step_armed(s, 1)
            }
            Phase::Arming => {
                if st & status::ARMED != 0 {
                    self.was_armed = true;
                    self.set_phase(Phase::Armed, rx_ns);
                    let text = format!("armed at tick {}", s.tick);
                    self.event(rx_ns, level::INFO, text);
                    return self.decide(s, rx_ns, gap);
                }
                if s.faults != 0 || st & status::FAILSAFE_ACTIVE != 0 {
                    self.refuse(
                        format!(
                            "the MCU latched a fault while arming: {}",
                            describe_mcu_faults(s.faults)
                        ),
                        rx_ns,
                    );
                    return (disarm, idle, 0.0);
                }
                if timeout {
                    self.refuse(
                        format!(
                            "the MCU did not arm within {} ticks (status 0x{:04x})",
                            self.opts.answer_timeout_ticks, st
                        ),
                        rx_ns,
                    );
                    return (disarm, idle, 0.0);
                }
                self.step_armed(s, gap)
            }
            Phase::Armed => {
                if st & status::FAILSAFE_ACTIVE != 0 {
                    let msg = format!(
                        "the MCU went to failsafe at tick {} (status 0x{st:04x}): {}",
                        s.tick,
                        if s.faults != 0 {
                            describe_mcu_faults(s.faults)
                        } else {
                            "its link watchdog expired: the host's commands came too late.".into()
                        }
                    );
                    self.begin_stop(StopReason::Failsafe, msg, rx_ns);
                    return (disarm, idle, self.t_of(s.tick));
                }
                if s.faults != 0 || st & status::ARMED == 0 {
                    let msg = if s.faults != 0 {
                        format!(
                            "the MCU faulted at tick {}: {}",
                            s.tick,
                            describe_mcu_faults(s.faults)
                        )
                    } else {
                        format!(
                            "the MCU disarmed on its own at tick {} (status 0x{st:04x})",
                            s.tick
                        )
                    };
                    self.begin_stop(StopReason::Fault, msg, rx_ns);
                    return (disarm, idle, self.t_of(s.tick));
                }
                self.armed_ticks += 1;
                let r = self.step_armed(s, gap);
                if r.1.faults != 0 {
                    let msg = format!(
                        "host safety fault at tick {}: {}",
                        s.tick,
                        describe_host_faults(r.1.faults)
                    );
                    self.begin_stop(StopReason::HostFault, msg, rx_ns);
                    return (disarm, r.1, r.2);
                }
                if self.opts.run_ticks > 0 && self.armed_ticks >= self.opts.run_ticks {
                    let msg = format!(
                        "ran to the end: {} armed ticks ({:.3} s)",
                        self.armed_ticks,
                        self.armed_ticks as f64 * self.period_s
                    );
                    self.begin_stop(StopReason::End, msg, rx_ns);
                    return (disarm, r.1, r.2);
                }
                r
            }
            Phase::Stopping => {
                if st & status::ARMED == 0 {
                    self.stopped(true, rx_ns);
                    // one more disarm so the MCU's last applied command is a disarm too
                    return (disarm, idle, 0.0);
                }
                (disarm, idle, 0.0)
            }
        }
    }

    fn t_of(&self, tick: u32) -> f64 {
        match self.armed_tick {
            Some(a) => f64::from(tick.wrapping_sub(a)) * self.period_s,
            None => 0.0,
        }
    }

    /// Step the core; a gap of missed ticks is filled by holding this sample (zero-order hold)
    /// so the loop's discrete-time state keeps step with the MCU's clock.
    fn step_armed(&mut self, s: &Sensor, gap: u32) -> (Option<([f64; 2], u8)>, LoopOutput, f64) {
        let sample = sensor_sample(s);
        let g = gap.clamp(1, 50);
        if self.phase == Phase::Armed {
            if let Some(p) = self.pending_gains.take() {
                // between two ticks: the first tick stepped from here on runs the new gains
                self.apply_gains(p, s.tick.wrapping_sub(g - 1));
            }
        }
        if self.pending_setpoint.is_some() {
            self.apply_setpoint(s.tick.wrapping_sub(g - 1), self.last_sensor_ns);
        }
        let mut o = LoopOutput::default();
        for j in (0..g).rev() {
            let t = self.t_of(s.tick.wrapping_sub(j));
            o = self.core.step_measured(t, &sample);
        }
        let t = self.t_of(s.tick);
        let flags = if o.faults != 0 { 0 } else { cmd_flags::ARM };
        (Some((o.duty, flags)), o, t)
    }

    /// Write the `twmr.stop` record and close the log. `extra` is added to the record.
    pub fn finish_log(&mut self, extra: &BTreeMap<String, String>) -> Result<(), String> {
        let Some(log) = self.log.take() else {
            return Ok(());
        };
        let mut m = extra.clone();
        let (reason, message, confirmed) = match &self.stop {
            Some(s) => (s.reason.name(), s.message.clone(), s.disarm_confirmed),
            None => ("unknown", String::new(), false),
        };
        m.entry("reason".into()).or_insert_with(|| reason.into());
        m.entry("message".into()).or_insert(message);
        m.entry("exit_status".into()).or_insert_with(|| {
            self.stop
                .as_ref()
                .map_or(1, |s| s.reason.exit_status())
                .to_string()
        });
        m.insert("ticks".into(), self.stats.sensors.to_string());
        m.insert("armed_ticks".into(), self.armed_ticks.to_string());
        m.insert("disarm_confirmed".into(), confirmed.to_string());
        let left_held = self.stop.as_ref().is_some_and(|s| s.left_held);
        m.insert("left_held".into(), left_held.to_string());
        let mut log = log;
        let st = self.stats();
        let t = self.t_log(self.last_rx_ns.max(self.last_tx_ns));
        log.link(t, &st);
        log.finish(&m).map_err(|e| e.to_string())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_ring_gives_the_nearest_rank_quantile_of_its_newest_values() {
        let mut r = Ring::new();
        assert_eq!(r.quantile(0.99), 0.0, "empty");
        // 1..=100 in a scrambled order (37 is prime to 100): the nearest-rank quantile q of
        // m sorted values is the one at index round(q (m - 1))
        for i in 0..100u32 {
            r.push(f64::from((i * 37) % 100 + 1));
        }
        assert_eq!(r.quantile(0.0), 1.0);
        assert_eq!(r.quantile(0.5), 51.0); // round(49.5) = 50 -> the 51st value
        assert_eq!(r.quantile(0.99), 99.0); // round(98.01) = 98
        assert_eq!(r.quantile(1.0), 100.0);
        // past RING values only the newest RING count: 1..=1500 keeps 477..=1500
        let mut r = Ring::new();
        for v in 1..=1500u32 {
            r.push(f64::from(v));
        }
        assert_eq!(r.quantile(0.0), f64::from(1500 - RING as u32 + 1));
        assert_eq!(r.quantile(1.0), 1500.0);
    }

    #[test]
    fn host_faults_read_as_each_bits_sentence_joined() {
        use ismc_core::safety::{describe, fault};
        assert_eq!(describe_host_faults(0), "");
        // TILT is bit 1 and SATURATION bit 2: the sentences come in bit order
        let (a, b) = (fault::TILT, fault::SATURATION);
        assert_eq!(describe_host_faults(a), describe(a));
        assert_eq!(
            describe_host_faults(b | a),
            format!("{}; {}", describe(a), describe(b))
        );
    }
}

//! The MCAP run log (`docs/LOG_FORMAT.md`): chunked, uncompressed, JSON messages with JSON
//! Schemas, a chunk closed at least every `flush_every_s` of wall time so that a killed host
//! loses at most that much.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

use serde::Serialize;

/// Why the log could not be opened or written.
#[derive(Debug)]
pub struct LogError(pub String);

impl core::fmt::Display for LogError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "run log: {}", self.0)
    }
}

impl std::error::Error for LogError {}

fn err(what: &str, e: impl core::fmt::Display) -> LogError {
    LogError(format!("{what}: {e}"))
}

/// One raw sensor message as received.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct SensorRow {
    /// MCU tick.
    pub tick: u32,
    /// MCU clock [us] (wrapping).
    pub timestamp_us: u32,
    /// Encoder counts `[left, right]`.
    pub encoders: [i32; 2],
    /// Raw gyro `[x, y, z]` [rad/s].
    pub gyro: [f32; 3],
    /// Accelerometer `[x, y, z]` [m/s^2].
    pub accel: [f32; 3],
    /// Battery [mV].
    pub battery_mv: u16,
    /// Status bits.
    pub status: u16,
    /// MCU fault bits.
    pub faults: u16,
    /// Age of the command the MCU applied on this tick [ticks] (255: none applied).
    pub cmd_age: u8,
    /// Commands the MCU refused since boot (wrapping).
    pub refused_cmds: u8,
}

impl From<&ismc_proto::Sensor> for SensorRow {
    fn from(s: &ismc_proto::Sensor) -> Self {
        Self {
            tick: s.tick,
            timestamp_us: s.timestamp_us,
            encoders: [s.enc_left, s.enc_right],
            gyro: s.gyro,
            accel: s.accel,
            battery_mv: s.battery_mv,
            status: s.status,
            faults: s.faults,
            cmd_age: s.cmd_age,
            refused_cmds: s.refused_cmds,
        }
    }
}

/// What the host computed and sent for one sensor message.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct ControlRow {
    /// MCU tick.
    pub tick: u32,
    /// Controller time since arming [s].
    pub t_s: f64,
    /// Host phase.
    pub phase: &'static str,
    /// `[x, xdot, theta, thetadot]`.
    pub estimate: [f64; 4],
    /// Reference state.
    pub x_ref: [f64; 4],
    /// Compensation torque [N m].
    pub gamma_c_nm: f64,
    /// Nominal torque [N m].
    pub u0_nm: f64,
    /// Switching torque [N m].
    pub u1_nm: f64,
    /// Total torque [N m].
    pub u_nm: f64,
    /// Sliding variable.
    pub sigma: f64,
    /// Torque-to-duty output `[left, right]`.
    pub duty_cmd: [f64; 2],
    /// Duty sent `[left, right]`.
    pub duty: [f64; 2],
    /// Command flags sent.
    pub flags: u8,
    /// The sensor tick the command sent names (low 16 bits).
    pub cmd_tick: u16,
    /// Host safety bits.
    pub host_faults: u16,
    /// Torque-to-duty saturated.
    pub saturated: bool,
    /// The heading loop's figures, with the yaw loop on (absent from the row otherwise: with
    /// it off they are all 0, and the speed reference is `x_ref[1]`).
    #[serde(flatten, skip_serializing_if = "Option::is_none")]
    pub yaw: Option<YawRow>,
}

/// The heading (yaw) loop's part of a `/control` row (SI units).
#[derive(Debug, Clone, Copy, Serialize, PartialEq)]
pub struct YawRow {
    /// Heading estimate [rad], counter-clockwise positive.
    pub heading_rad: f64,
    /// Yaw-rate estimate [rad/s].
    pub yaw_rate_radps: f64,
    /// Heading reference [rad].
    pub heading_ref_rad: f64,
    /// Speed reference [m/s]: the plan's plus the shaped live setpoint's.
    pub v_ref_mps: f64,
    /// Yaw-rate reference [rad/s]: the shaped live setpoint's.
    pub omega_ref_radps: f64,
    /// Yaw torque applied, right minus left, after the saturation priority [N m].
    pub yaw_nm: f64,
    /// Yaw torque the yaw law asked for [N m].
    pub yaw_demand_nm: f64,
    /// The yaw torque yielded to the pitch torque this tick.
    pub yaw_limited: bool,
}

/// Host timing of one tick.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct TimingRow {
    /// MCU tick.
    pub tick: u32,
    /// Sensor bytes read to command bytes written [us].
    pub rx_to_tx_us: f64,
    /// Arrival later than the earliest arrival seen for the MCU clock [us].
    pub lateness_us: f64,
    /// False when a newer sensor message was answered instead.
    pub answered: bool,
}

/// A live velocity setpoint the caller gave the session ([`crate::HostSession::set_velocity`]),
/// logged when it was given: an input of the session, which `twmr replay` feeds back.
#[derive(Debug, Clone, Copy, Serialize, PartialEq)]
pub struct SetpointRow {
    /// The newest MCU tick the session had seen when the setpoint was given (0 before any).
    pub tick: u32,
    /// Forward speed setpoint [m/s].
    pub v_mps: f64,
    /// Yaw-rate setpoint [rad/s], positive turning left (counter-clockwise seen from above).
    pub omega_radps: f64,
}

/// Link counters.
#[derive(Debug, Clone, Copy, Default, Serialize, PartialEq, Eq)]
pub struct LinkStats {
    /// Good frames decoded.
    pub frames_ok: u32,
    /// Frames with a bad CRC.
    pub crc_errors: u32,
    /// Bad COBS framing.
    pub framing_errors: u32,
    /// Good CRC around a payload that does not parse.
    pub payload_errors: u32,
    /// Frames longer than the longest message.
    pub overruns: u32,
    /// CAN frames rejected.
    pub can_rejected: u32,
    /// Sensor messages received.
    pub sensors: u64,
    /// Gaps in the sensor tick counter (ticks never seen).
    pub missed_ticks: u64,
    /// Ticks that arrived more than one period late.
    pub late_ticks: u64,
    /// Commands resent to a lock-step robot whose answer was lost.
    pub resent_commands: u64,
    /// Bytes received.
    pub rx_bytes: u64,
    /// Bytes sent.
    pub tx_bytes: u64,
}

#[derive(Serialize)]
struct LogTime {
    sec: u64,
    nsec: u32,
}

#[derive(Serialize)]
struct FoxgloveLog<'a> {
    timestamp: LogTime,
    level: u8,
    message: &'a str,
    name: &'a str,
    file: &'a str,
    line: u32,
}

#[derive(Serialize)]
struct MessageRow<'a> {
    direction: &'a str,
    message: &'a serde_json::Value,
}

const NUM: &str = r#"{"type":"number"}"#;
const INT: &str = r#"{"type":"integer"}"#;

fn arr(item: &str, n: usize) -> String {
    format!(r#"{{"type":"array","items":{item},"minItems":{n},"maxItems":{n}}}"#)
}

fn object(title: &str, fields: &[(&str, String)]) -> String {
    let props: Vec<String> = fields
        .iter()
        .map(|(k, v)| format!(r#""{k}":{v}"#))
        .collect();
    format!(
        r#"{{"title":"{title}","type":"object","properties":{{{}}}}}"#,
        props.join(",")
    )
}

fn schemas() -> [(&'static str, String); 8] {
    schema_table()
}

/// The topics of the log, in channel order.
pub const TOPICS: [&str; 8] = [
    "/sensor",
    "/control",
    "/timing",
    "/link",
    "/messages",
    "/events",
    "/gains",
    "/setpoint",
];

/// `(topic, schema name, JSON Schema)` of every channel (for a live stream with the same
/// channels as the log).
pub fn channel_schemas() -> Vec<(&'static str, &'static str, String)> {
    schemas()
        .into_iter()
        .zip(TOPICS)
        .map(|((name, schema), topic)| (topic, name, schema))
        .collect()
}

fn schema_table() -> [(&'static str, String); 8] {
    let i = || INT.to_string();
    let n = || NUM.to_string();
    [
        (
            "twmr.Sensor",
            object(
                "twmr.Sensor",
                &[
                    ("tick", i()),
                    ("timestamp_us", i()),
                    ("encoders", arr(INT, 2)),
                    ("gyro", arr(NUM, 3)),
                    ("accel", arr(NUM, 3)),
                    ("battery_mv", i()),
                    ("status", i()),
                    ("faults", i()),
                    ("cmd_age", i()),
                    ("refused_cmds", i()),
                ],
            ),
        ),
        (
            "twmr.Control",
            object(
                "twmr.Control",
                &[
                    ("tick", i()),
                    ("t_s", n()),
                    ("phase", r#"{"type":"string"}"#.into()),
                    ("estimate", arr(NUM, 4)),
                    ("x_ref", arr(NUM, 4)),
                    ("gamma_c_nm", n()),
                    ("u0_nm", n()),
                    ("u1_nm", n()),
                    ("u_nm", n()),
                    ("sigma", n()),
                    ("duty_cmd", arr(NUM, 2)),
                    ("duty", arr(NUM, 2)),
                    ("flags", i()),
                    ("cmd_tick", i()),
                    ("host_faults", i()),
                    ("saturated", r#"{"type":"boolean"}"#.into()),
                    ("heading_rad", n()),
                    ("yaw_rate_radps", n()),
                    ("heading_ref_rad", n()),
                    ("v_ref_mps", n()),
                    ("omega_ref_radps", n()),
                    ("yaw_nm", n()),
                    ("yaw_demand_nm", n()),
                    ("yaw_limited", r#"{"type":"boolean"}"#.into()),
                ],
            ),
        ),
        (
            "twmr.Timing",
            object(
                "twmr.Timing",
                &[
                    ("tick", i()),
                    ("rx_to_tx_us", n()),
                    ("lateness_us", n()),
                    ("answered", r#"{"type":"boolean"}"#.into()),
                ],
            ),
        ),
        (
            "twmr.LinkStats",
            object(
                "twmr.LinkStats",
                &[
                    ("frames_ok", i()),
                    ("crc_errors", i()),
                    ("framing_errors", i()),
                    ("payload_errors", i()),
                    ("overruns", i()),
                    ("can_rejected", i()),
                    ("sensors", i()),
                    ("missed_ticks", i()),
                    ("late_ticks", i()),
                    ("resent_commands", i()),
                    ("rx_bytes", i()),
                    ("tx_bytes", i()),
                ],
            ),
        ),
        (
            "twmr.Message",
            object(
                "twmr.Message",
                &[
                    (
                        "direction",
                        r#"{"type":"string","enum":["rx","tx"]}"#.into(),
                    ),
                    ("message", r#"{"type":"object"}"#.into()),
                ],
            ),
        ),
        (
            "foxglove.Log",
            object(
                "foxglove.Log",
                &[
                    ("timestamp", object("time", &[("sec", i()), ("nsec", i())])),
                    ("level", i()),
                    ("message", r#"{"type":"string"}"#.into()),
                    ("name", r#"{"type":"string"}"#.into()),
                    ("file", r#"{"type":"string"}"#.into()),
                    ("line", i()),
                ],
            ),
        ),
        ("twmr.Gains", gains_schema()),
        (
            "twmr.Setpoint",
            object(
                "twmr.Setpoint",
                &[("tick", i()), ("v_mps", n()), ("omega_radps", n())],
            ),
        ),
    ]
}

/// The JSON Schema of a `/gains` record ([`crate::GainsRow`]).
fn gains_schema() -> String {
    let row4 = arr(NUM, 4);
    let values = object(
        "twmr.GainValues",
        &[
            ("k", row4.clone()),
            ("s", row4.clone()),
            ("rho0", NUM.into()),
            ("rho_x2", NUM.into()),
            ("rho_x4", NUM.into()),
            ("eps", NUM.into()),
        ],
    );
    let nullable = |s: &str| format!(r#"{{"anyOf":[{s},{{"type":"null"}}]}}"#);
    object(
        "twmr.Gains",
        &[
            ("id", INT.into()),
            (
                "status",
                r#"{"type":"string","enum":["applied","refused"]}"#.into(),
            ),
            ("tick", nullable(INT)),
            ("staged_tick", nullable(INT)),
            ("client", r#"{"type":"string"}"#.into()),
            ("request", r#"{"type":"string"}"#.into()),
            ("set", nullable(r#"{"type":"object"}"#)),
            ("old", values.clone()),
            ("new", nullable(&values)),
            ("reason", r#"{"type":"string"}"#.into()),
        ],
    )
}

/// Channel ids, in the order of [`schemas`].
#[derive(Debug, Clone, Copy)]
struct Channels {
    sensor: u16,
    control: u16,
    timing: u16,
    link: u16,
    messages: u16,
    events: u16,
    gains: u16,
    setpoint: u16,
}

/// The open log.
pub struct RunLog {
    writer: mcap::Writer<BufWriter<File>>,
    ch: Channels,
    buf: Vec<u8>,
    seq: u32,
    flush_every_ns: u64,
    last_flush_ns: u64,
    /// Messages written so far.
    pub messages_written: u64,
}

impl RunLog {
    /// Create the file at `path` (replacing it) and write the `twmr` metadata record.
    pub fn create(
        path: &Path,
        metadata: &BTreeMap<String, String>,
        flush_every_s: f64,
        now_ns: u64,
    ) -> Result<Self, LogError> {
        let file = File::create(path).map_err(|e| err(&path.display().to_string(), e))?;
        let opts = mcap::WriteOptions::new()
            .compression(None)
            .profile("")
            .library(concat!("twmr ", env!("CARGO_PKG_VERSION")))
            .chunk_size(Some(1 << 20));
        let mut writer = opts
            .create(BufWriter::with_capacity(1 << 16, file))
            .map_err(|e| err("create", e))?;
        let mut ids = [0u16; 8];
        let topics = TOPICS;
        for (k, (name, schema)) in schemas().iter().enumerate() {
            let sid = writer
                .add_schema(name, "jsonschema", schema.as_bytes())
                .map_err(|e| err("schema", e))?;
            ids[k] = writer
                .add_channel(sid, topics[k], "json", &BTreeMap::new())
                .map_err(|e| err("channel", e))?;
        }
        writer
            .write_metadata(&mcap::records::Metadata {
                name: "twmr".into(),
                metadata: metadata.clone(),
            })
            .map_err(|e| err("metadata", e))?;
        let mut log = Self {
            writer,
            ch: Channels {
                sensor: ids[0],
                control: ids[1],
                timing: ids[2],
                link: ids[3],
                messages: ids[4],
                events: ids[5],
                gains: ids[6],
                setpoint: ids[7],
            },
            buf: Vec::with_capacity(1024),
            seq: 0,
            flush_every_ns: (flush_every_s.max(0.01) * 1e9) as u64,
            last_flush_ns: now_ns,
            messages_written: 0,
        };
        log.flush()?;
        Ok(log)
    }

    fn put<T: Serialize>(&mut self, channel: u16, log_ns: u64, publish_ns: u64, v: &T) {
        self.buf.clear();
        if serde_json::to_writer(&mut self.buf, v).is_err() {
            return;
        }
        let header = mcap::records::MessageHeader {
            channel_id: channel,
            sequence: self.seq,
            log_time: log_ns,
            publish_time: publish_ns,
        };
        self.seq = self.seq.wrapping_add(1);
        if self
            .writer
            .write_to_known_channel(&header, &self.buf)
            .is_ok()
        {
            self.messages_written += 1;
        }
    }

    /// Log one sensor message; `mcu_ns` is its unwrapped MCU time.
    pub fn sensor(&mut self, log_ns: u64, mcu_ns: u64, row: &SensorRow) {
        self.put(self.ch.sensor, log_ns, mcu_ns, row);
    }

    /// Log one control row.
    pub fn control(&mut self, log_ns: u64, row: &ControlRow) {
        self.put(self.ch.control, log_ns, log_ns, row);
    }

    /// Log one timing row.
    pub fn timing(&mut self, log_ns: u64, row: &TimingRow) {
        self.put(self.ch.timing, log_ns, log_ns, row);
    }

    /// Log the link counters.
    pub fn link(&mut self, log_ns: u64, stats: &LinkStats) {
        self.put(self.ch.link, log_ns, log_ns, stats);
    }

    /// Log a non-sensor message (`direction` is `rx` or `tx`).
    pub fn message(&mut self, log_ns: u64, direction: &str, message: &serde_json::Value) {
        let row = MessageRow { direction, message };
        self.put(self.ch.messages, log_ns, log_ns, &row);
    }

    /// Log a live setpoint the caller gave.
    pub fn setpoint(&mut self, log_ns: u64, row: &SetpointRow) {
        self.put(self.ch.setpoint, log_ns, log_ns, row);
    }

    /// Log a host event.
    pub fn event(&mut self, log_ns: u64, level: u8, message: &str) {
        let row = FoxgloveLog {
            timestamp: LogTime {
                sec: log_ns / 1_000_000_000,
                nsec: (log_ns % 1_000_000_000) as u32,
            },
            level,
            message,
            name: "twmr",
            file: "",
            line: 0,
        };
        self.put(self.ch.events, log_ns, log_ns, &row);
    }

    /// Log a live gain update, applied or refused.
    pub fn gains(&mut self, log_ns: u64, row: &crate::GainsRow) {
        self.put(self.ch.gains, log_ns, log_ns, row);
    }

    /// Close the open chunk and push it to the file when `flush_every_s` has passed.
    /// Returns true when it flushed.
    pub fn maybe_flush(&mut self, now_ns: u64, stats: &LinkStats) -> Result<bool, LogError> {
        if now_ns.saturating_sub(self.last_flush_ns) < self.flush_every_ns {
            return Ok(false);
        }
        self.link(now_ns, stats);
        self.flush()?;
        self.last_flush_ns = now_ns;
        Ok(true)
    }

    /// Close the open chunk and push everything to the operating system.
    pub fn flush(&mut self) -> Result<(), LogError> {
        self.writer.flush().map_err(|e| err("flush", e))
    }

    /// Write the `twmr.stop` metadata and the summary, and close the file.
    pub fn finish(mut self, stop: &BTreeMap<String, String>) -> Result<(), LogError> {
        self.writer
            .write_metadata(&mcap::records::Metadata {
                name: "twmr.stop".into(),
                metadata: stop.clone(),
            })
            .map_err(|e| err("metadata", e))?;
        self.writer.finish().map_err(|e| err("finish", e))?;
        let mut inner = self.writer.into_inner();
        std::io::Write::flush(&mut inner).map_err(|e| err("close", e))?;
        inner.get_ref().sync_all().map_err(|e| err("sync", e))?;
        Ok(())
    }
}

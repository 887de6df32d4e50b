//! Bindings for the host session of `ismc-host`: one call per tick, bytes (or CAN frames) in,
//! bytes (or frames) out; the MCAP log is written on the Rust side.

use std::collections::BTreeMap;
use std::path::PathBuf;

use ismc_host::{GainUpdate, HostOptions, HostSession as Session, StopReason};
use ismc_proto::{CanReceiver, Message};
use ismc_sim::Scenario;
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict};

use crate::proto::{dict_to_msg, from_py_frame, proto_err, to_py_frame, PyCanFrame};
use crate::to_py;

/// The host side of the balance loop: handshake, start checks, shared calibration, arming,
/// the per-tick step, the safe stop and the MCAP run log.
#[pyclass(module = "twmr._core", unsendable)]
pub struct HostSession {
    inner: Session,
    out: Vec<Message>,
    tx: Vec<u8>,
    can: Option<(CanReceiver, u16, bool)>,
    can_rejected: u32,
}

impl HostSession {
    /// Request the stop and queue the disarm to send now (nothing once stopped).
    fn stop(&mut self, reason: &str, message: &str, now_ns: u64) -> PyResult<()> {
        let r = StopReason::requested(reason).ok_or_else(|| {
            PyValueError::new_err(format!(
                "stop reason {reason:?}: allowed are end, sigint, sigterm, exception, link_lost"
            ))
        })?;
        let was_stopped = self.inner.phase() == ismc_host::Phase::Stopped;
        self.inner.request_stop(r, message, now_ns);
        if !was_stopped && self.inner.phase() != ismc_host::Phase::Stopped {
            let m = self.inner.disarm_command();
            self.out.push(m);
        }
        Ok(())
    }

    /// The queued messages as serial frames, in the reused byte buffer.
    fn serial<'py>(&mut self, py: Python<'py>) -> Bound<'py, PyBytes> {
        let mut tx = core::mem::take(&mut self.tx);
        tx.clear();
        let out = core::mem::take(&mut self.out);
        for m in &out {
            self.inner.encode_serial(m, &mut tx);
        }
        self.out = out;
        self.out.clear();
        let bytes = PyBytes::new(py, &tx);
        self.tx = tx;
        bytes
    }

    fn frames(&mut self) -> PyResult<Vec<PyCanFrame>> {
        let Some((_, base, fd)) = self.can.as_mut() else {
            return Err(PyValueError::new_err("this session was not opened for CAN"));
        };
        let mut v = Vec::new();
        for m in self.out.drain(..) {
            if let Ok(fs) = ismc_proto::can_encode_message(&m, *base, *fd) {
                v.extend(fs.as_slice().iter().map(to_py_frame));
            }
        }
        Ok(v)
    }
}

#[pymethods]
impl HostSession {
    #[new]
    #[pyo3(signature = (scenario_json, options_json = "{}", log_path = None, metadata = None, now_ns = 0, can_base_id = None, can_fd = false))]
    fn new(
        scenario_json: &str,
        options_json: &str,
        log_path: Option<PathBuf>,
        metadata: Option<BTreeMap<String, String>>,
        now_ns: u64,
        can_base_id: Option<u16>,
        can_fd: bool,
    ) -> PyResult<Self> {
        let sc = Scenario::from_json(scenario_json).map_err(to_py)?;
        let opts: HostOptions = serde_json::from_str(options_json)
            .map_err(|e| PyValueError::new_err(format!("host options: {e}")))?;
        let meta = metadata.unwrap_or_default();
        let inner = Session::new(&sc, opts, log_path.as_deref(), &meta, now_ns)
            .map_err(PyValueError::new_err)?;
        let can = match can_base_id {
            Some(b) => Some((
                CanReceiver::new(b).map_err(|e| proto_err("CAN base id", e))?,
                b,
                can_fd,
            )),
            None => None,
        };
        Ok(Self {
            inner,
            out: Vec::with_capacity(4),
            tx: Vec::with_capacity(64),
            can,
            can_rejected: 0,
        })
    }

    /// The Hello as a serial frame.
    fn start<'py>(&mut self, py: Python<'py>, now_ns: u64) -> Bound<'py, PyBytes> {
        let m = self.inner.start(now_ns);
        self.out.push(m);
        self.serial(py)
    }

    /// The Hello as CAN frames.
    fn start_can(&mut self, now_ns: u64) -> PyResult<Vec<PyCanFrame>> {
        let m = self.inner.start(now_ns);
        self.out.push(m);
        self.frames()
    }

    /// One tick over serial: bytes read at `rx_ns` in; `(bytes to write, notes)` out.
    /// `prev_tx_ns` is when the previous answer was written.
    fn feed<'py>(
        &mut self,
        py: Python<'py>,
        data: &[u8],
        rx_ns: u64,
        prev_tx_ns: u64,
    ) -> (Bound<'py, PyBytes>, u32) {
        let mut tx = core::mem::take(&mut self.tx);
        tx.clear();
        let n = self.inner.feed_serial(data, rx_ns, prev_tx_ns, &mut tx);
        let out = PyBytes::new(py, &tx);
        self.tx = tx;
        (out, n)
    }

    /// One tick over CAN: frames `(id, data, is_fd)` in; `(frames to send, notes)` out.
    fn feed_can(
        &mut self,
        frames: Vec<PyCanFrame>,
        rx_ns: u64,
        prev_tx_ns: u64,
    ) -> PyResult<(Vec<PyCanFrame>, u32)> {
        let mut msgs = Vec::new();
        let bad_describe;
        {
            let Some((dec, _, _)) = self.can.as_mut() else {
                return Err(PyValueError::new_err("this session was not opened for CAN"));
            };
            for f in &frames {
                if let Ok(frame) = from_py_frame(f) {
                    if let Some(Ok(m)) = dec.push(&frame) {
                        msgs.push(m);
                    }
                }
            }
            bad_describe = dec.describe_forbidden();
            let r = dec.stats().rejected();
            self.inner
                .add_can_rejected(r.wrapping_sub(self.can_rejected));
            self.can_rejected = r;
        }
        if bad_describe {
            self.inner.describe_rejected(rx_ns);
        }
        let mut out = core::mem::take(&mut self.out);
        let n = self.inner.handle(&msgs, rx_ns, prev_tx_ns, &mut out);
        self.out = out;
        Ok((self.frames()?, n))
    }

    /// Time-driven work with nothing received (serial): `(bytes to write, notes)`.
    fn poll<'py>(&mut self, py: Python<'py>, now_ns: u64) -> (Bound<'py, PyBytes>, u32) {
        let mut out = core::mem::take(&mut self.out);
        let n = self.inner.poll(now_ns, &mut out);
        self.out = out;
        (self.serial(py), n)
    }

    /// Time-driven work with nothing received (CAN): `(frames to send, notes)`.
    fn poll_can(&mut self, now_ns: u64) -> PyResult<(Vec<PyCanFrame>, u32)> {
        let mut out = core::mem::take(&mut self.out);
        let n = self.inner.poll(now_ns, &mut out);
        self.out = out;
        Ok((self.frames()?, n))
    }

    /// Encode a message of the caller's (a parameter request) as a serial frame; it is logged.
    fn send<'py>(
        &mut self,
        py: Python<'py>,
        msg: &Bound<'py, PyDict>,
        now_ns: u64,
    ) -> PyResult<Bound<'py, PyBytes>> {
        let m = dict_to_msg(msg)?;
        self.inner.outgoing(&m, now_ns);
        self.out.push(m);
        Ok(self.serial(py))
    }

    /// Encode a message of the caller's as CAN frames; it is logged.
    fn send_can(&mut self, msg: &Bound<'_, PyDict>, now_ns: u64) -> PyResult<Vec<PyCanFrame>> {
        let m = dict_to_msg(msg)?;
        self.inner.outgoing(&m, now_ns);
        self.out.push(m);
        self.frames()
    }

    /// A live velocity setpoint given at `now_ns`: `v_mps` [m/s] and `omega_radps` [rad/s],
    /// positive turning left. Logged at once (`/setpoint`), applied at the next armed tick;
    /// dropped (with one warning event) while not armed. Raises ValueError for a non-finite
    /// value.
    fn set_velocity(&mut self, v_mps: f64, omega_radps: f64, now_ns: u64) -> PyResult<()> {
        self.inner
            .set_velocity(v_mps, omega_radps, now_ns)
            .map_err(PyValueError::new_err)
    }

    /// Start the checks, the calibration window and arming.
    fn begin(&mut self, now_ns: u64) {
        self.inner.begin(now_ns);
    }

    /// Ask for the safe stop; `reason` is one of end, sigint, sigterm, exception, link_lost.
    /// Returns the disarm to write now (serial; empty once stopped).
    fn request_stop<'py>(
        &mut self,
        py: Python<'py>,
        reason: &str,
        message: &str,
        now_ns: u64,
    ) -> PyResult<Bound<'py, PyBytes>> {
        self.stop(reason, message, now_ns)?;
        Ok(self.serial(py))
    }

    /// Ask for the safe stop over CAN; returns the disarm frames to send now.
    fn request_stop_can(
        &mut self,
        reason: &str,
        message: &str,
        now_ns: u64,
    ) -> PyResult<Vec<PyCanFrame>> {
        self.stop(reason, message, now_ns)?;
        self.frames()
    }

    /// A disarm command as a serial frame (for a forced exit).
    fn disarm_frame<'py>(&mut self, py: Python<'py>) -> Bound<'py, PyBytes> {
        let m = self.inner.disarm_command();
        self.out.push(m);
        self.serial(py)
    }

    /// An event of the caller's at `now_ns`: logged on `/events` and returned by
    /// `take_events` with the session's own (level 1 debug ... 5 fatal).
    fn note(&mut self, level: u8, text: &str, now_ns: u64) {
        self.inner.note(level, text, now_ns);
    }

    /// Host events since the last call: `[(level, sentence)]` (2 info, 3 warning, 4 error).
    fn take_events(&mut self) -> Vec<(u8, String)> {
        self.inner.take_events()
    }

    /// Keep every `/sensor`, `/control`, `/setpoint` and `/gains` row for a live stream (see
    /// `take_live`).
    fn set_live(&mut self, on: bool) {
        self.inner.set_live(on);
    }

    /// Rows kept for the live stream: `[(channel, log_time_ns, json)]` (0 sensor, 1 control,
    /// 2 setpoint, 3 gains).
    fn take_live(&mut self) -> Vec<(u8, u64, String)> {
        self.inner.take_live()
    }

    /// Non-sensor messages received since the last call, as JSON text.
    fn take_messages(&mut self) -> Vec<String> {
        self.inner.take_messages()
    }

    /// Seconds to wait for input at most before calling `poll`.
    fn wait_s(&self) -> f64 {
        self.inner.wait_s()
    }

    /// The phase name.
    #[getter]
    fn phase(&self) -> &'static str {
        self.inner.phase().name()
    }

    /// True once stopped.
    #[getter]
    fn done(&self) -> bool {
        self.inner.phase() == ismc_host::Phase::Stopped
    }

    /// True when the robot said it ticks per frame.
    #[getter]
    fn lockstep(&self) -> bool {
        self.inner.lockstep()
    }

    /// The MCU's tick rate as last reported [Hz].
    #[getter]
    fn tick_rate_hz(&self) -> u32 {
        self.inner.tick_rate_hz()
    }

    /// The calibrated gyro bias [rad/s], once calibrated.
    #[getter]
    fn gyro_bias(&self) -> Option<f64> {
        self.inner.gyro_bias()
    }

    /// Armed ticks so far.
    #[getter]
    fn armed_ticks(&self) -> u64 {
        self.inner.armed_ticks()
    }

    /// The loop time of the newest tick [s] (its `/control` row's `t_s`; 0 before arming).
    #[getter]
    fn loop_time_s(&self) -> f64 {
        self.inner.loop_time_s()
    }

    /// The control period [s].
    #[getter]
    fn period_s(&self) -> f64 {
        self.inner.period_s()
    }

    /// The HelloAck as a dict, once connected.
    fn hello_ack<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyDict>>> {
        let Some(a) = self.inner.hello_ack() else {
            return Ok(None);
        };
        let d = PyDict::new(py);
        d.set_item("protocol_version", a.protocol_version)?;
        d.set_item("schema_hash", a.schema_hash)?;
        d.set_item("tick_rate_hz", a.tick_rate_hz)?;
        d.set_item("capabilities", a.capabilities)?;
        d.set_item("nonce", a.nonce)?;
        Ok(Some(d))
    }

    /// The MCU's description of itself (a `describe` message dict), once received.
    fn description<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyDict>>> {
        self.inner
            .description()
            .map(|d| crate::proto::msg_to_dict(py, &ismc_proto::Message::Describe(*d)))
            .transpose()
    }

    /// How the session ended: `{"reason", "message", "exit_status", "disarm_confirmed",
    /// "left_held"}`.
    fn stop_info<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyDict>>> {
        let Some(s) = self.inner.stop_info() else {
            return Ok(None);
        };
        let d = PyDict::new(py);
        d.set_item("reason", s.reason.name())?;
        d.set_item("message", &s.message)?;
        d.set_item("exit_status", s.reason.exit_status())?;
        d.set_item("disarm_confirmed", s.disarm_confirmed)?;
        d.set_item("left_held", s.left_held)?;
        Ok(Some(d))
    }

    /// Link counters.
    fn stats<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let s = self.inner.stats();
        let d = PyDict::new(py);
        d.set_item("frames_ok", s.frames_ok)?;
        d.set_item("crc_errors", s.crc_errors)?;
        d.set_item("framing_errors", s.framing_errors)?;
        d.set_item("payload_errors", s.payload_errors)?;
        d.set_item("overruns", s.overruns)?;
        d.set_item("can_rejected", s.can_rejected)?;
        d.set_item("sensors", s.sensors)?;
        d.set_item("missed_ticks", s.missed_ticks)?;
        d.set_item("late_ticks", s.late_ticks)?;
        d.set_item("resent_commands", s.resent_commands)?;
        d.set_item("rx_bytes", s.rx_bytes)?;
        d.set_item("tx_bytes", s.tx_bytes)?;
        Ok(d)
    }

    /// The live-view figures.
    fn snapshot<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let s = self.inner.snapshot();
        let d = PyDict::new(py);
        d.set_item("phase", s.phase)?;
        d.set_item("tick", s.tick)?;
        d.set_item("rate_hz", s.rate_hz)?;
        d.set_item("theta_rad", s.theta_rad)?;
        d.set_item("x_m", s.x_m)?;
        d.set_item("v_mps", s.v_mps)?;
        d.set_item("setpoint", s.setpoint)?;
        d.set_item("heading_rad", s.heading_rad)?;
        d.set_item("yaw_rate_radps", s.yaw_rate_radps)?;
        d.set_item("reference", s.reference)?;
        d.set_item("duty", s.duty)?;
        d.set_item("battery_v", s.battery_v)?;
        d.set_item("link_errors", s.link_errors)?;
        d.set_item("lateness_p99_us", s.lateness_p99_us)?;
        d.set_item("rx_to_tx_p99_us", s.rx_to_tx_p99_us)?;
        d.set_item("armed_s", s.armed_s)?;
        d.set_item("status", s.status)?;
        d.set_item("faults", s.faults)?;
        Ok(d)
    }

    /// Stage a live gain update (`update_json`: the `ismc_host::GainUpdate` fields `k`, `s`,
    /// `rho0`, `rho_x2`, `rho_x4`, `eps`) for the next armed tick; `request` and `client` are
    /// logged. Returns `(id, None)` when staged, `(id, reason)` when refused (logged, nothing
    /// changed). The caller checks the nominal loop's stability first.
    fn stage_gains(
        &mut self,
        update_json: &str,
        request: &str,
        client: &str,
        now_ns: u64,
    ) -> PyResult<(u64, Option<String>)> {
        let u: GainUpdate = serde_json::from_str(update_json)
            .map_err(|e| PyValueError::new_err(format!("gain update: {e}")))?;
        Ok(match self.inner.stage_gains(&u, request, client, now_ns) {
            Ok(id) => (id, None),
            Err((id, why)) => (id, Some(why)),
        })
    }

    /// Log the refusal of a live gain update the caller refused; returns its id.
    fn refuse_gains(&mut self, request: &str, client: &str, reason: &str, now_ns: u64) -> u64 {
        self.inner.refuse_gains(request, client, reason, now_ns)
    }

    /// The controller in force as JSON: `{"mode", "switching", "gains": {k, s, rho0, rho_x2,
    /// rho_x4, eps}, "rho0_max_nm", "pending"}`.
    fn controller_state(&self) -> String {
        let c = self.inner.controller_config();
        serde_json::json!({
            "mode": c.mode.name(),
            "switching": serde_json::to_value(c.switching).unwrap_or_default(),
            "gains": self.inner.gains(),
            "rho0_max_nm": self.inner.rho0_max_nm(),
            "pending": self.inner.pending_gains(),
        })
        .to_string()
    }

    /// Outcomes of the gain updates staged or refused since the last call, as a JSON array of
    /// `{"id", "applied", "tick", "staged_tick", "reason", "gains"}`.
    fn take_gain_results(&mut self) -> String {
        serde_json::to_string(&self.inner.take_gain_results()).unwrap_or_else(|_| "[]".into())
    }

    /// Write the `twmr.stop` record (with `extra` keys) and close the log.
    #[pyo3(signature = (extra = None))]
    fn finish_log(&mut self, extra: Option<BTreeMap<String, String>>) -> PyResult<()> {
        self.inner
            .finish_log(&extra.unwrap_or_default())
            .map_err(PyValueError::new_err)
    }
}

/// `[(topic, schema name, JSON Schema)]` of the run log's channels.
#[pyfunction]
fn log_channel_schemas() -> Vec<(&'static str, &'static str, String)> {
    ismc_host::runlog::channel_schemas()
}

/// `HostOptions::default()` as JSON: the one home of the field host's defaults.
#[pyfunction]
fn host_option_defaults() -> String {
    serde_json::to_string(&HostOptions::default()).unwrap_or_default()
}

/// Replay a run log's recorded inputs through a new host session (`ismc_host::replay`).
///
/// `inputs` are `(log_time_ns, message dict, recorded phase or None)` in the log's record
/// order: every `/sensor` row (as a `sensor` message dict, with its `/control` row's phase),
/// every `/messages` row received (`rx`), every applied `/gains` record as
/// `{"type": "gains", "set": {...}}`, and every `/setpoint` row as
/// `{"type": "setpoint", "v_mps": ..., "omega_radps": ...}`. `start_ns` is the log time of the
/// session's hello.
/// Returns `{"rows": JSON array of /control rows, "begin_tick", "stop_tick", "events"}`.
#[pyfunction]
fn host_replay<'py>(
    py: Python<'py>,
    scenario_json: &str,
    options_json: &str,
    start_ns: u64,
    inputs: Vec<(u64, Bound<'py, PyDict>, Option<String>)>,
) -> PyResult<Bound<'py, PyDict>> {
    use ismc_host::replay::{Input, Recorded};
    let sc = Scenario::from_json(scenario_json).map_err(to_py)?;
    let opts: HostOptions = serde_json::from_str(options_json)
        .map_err(|e| PyValueError::new_err(format!("host options: {e}")))?;
    let mut rec = Vec::with_capacity(inputs.len());
    for (k, (t, d, phase)) in inputs.iter().enumerate() {
        let kind: Option<String> = d.get_item("type")?.map(|v| v.extract()).transpose()?;
        if kind.as_deref() == Some("gains") {
            let set = d.get_item("set")?.ok_or_else(|| {
                PyValueError::new_err(format!("replay input {k}: gains without set"))
            })?;
            let json = py.import("json")?.call_method1("dumps", (set,))?;
            let u: GainUpdate = serde_json::from_str(&json.extract::<String>()?)
                .map_err(|e| PyValueError::new_err(format!("replay input {k}: gains: {e}")))?;
            rec.push(Recorded {
                log_ns: *t,
                input: Input::Gains(u),
            });
            continue;
        }
        if kind.as_deref() == Some("setpoint") {
            let num = |key: &str| -> PyResult<f64> {
                d.get_item(key)?
                    .ok_or_else(|| {
                        PyValueError::new_err(format!("replay input {k}: setpoint lacks {key}"))
                    })?
                    .extract()
            };
            let input = Input::Setpoint(num("v_mps")?, num("omega_radps")?);
            rec.push(Recorded { log_ns: *t, input });
            continue;
        }
        let m =
            dict_to_msg(d).map_err(|e| PyValueError::new_err(format!("replay input {k}: {e}")))?;
        let input = match m {
            Message::Sensor(s) => {
                let p = match phase.as_deref() {
                    None => None,
                    Some(name) => Some(ismc_host::Phase::from_name(name).ok_or_else(|| {
                        let all: Vec<&str> =
                            ismc_host::Phase::ALL.iter().map(|p| p.name()).collect();
                        PyValueError::new_err(format!(
                            "replay input {k}: unknown phase {name:?}; allowed: {}",
                            all.join(", ")
                        ))
                    })?),
                };
                Input::Sensor(s, p)
            }
            other => Input::Message(other),
        };
        rec.push(Recorded { log_ns: *t, input });
    }
    let r = ismc_host::replay::replay(&sc, opts, start_ns, &rec).map_err(PyValueError::new_err)?;
    let rows = serde_json::to_string(&r.rows)
        .map_err(|e| PyValueError::new_err(format!("replay rows: {e}")))?;
    let d = PyDict::new(py);
    d.set_item("rows", rows)?;
    d.set_item("begin_tick", r.begin_tick)?;
    d.set_item("stop_tick", r.stop_tick)?;
    d.set_item("events", r.events)?;
    Ok(d)
}

/// The start check of the MCU's self-description (`ismc_host::describe_refusal`), the one
/// `twmr run`'s session runs: the robot file of `scenario_json` against `describe` (a
/// `describe` message dict). Returns the refusal (every disagreeing field with both values and
/// the fix, without a leading "refused: "), or None when they agree.
#[pyfunction]
fn describe_refusal(scenario_json: &str, describe: &Bound<'_, PyDict>) -> PyResult<Option<String>> {
    let sc = Scenario::from_json(scenario_json).map_err(to_py)?;
    let Message::Describe(d) = dict_to_msg(describe)? else {
        return Err(PyValueError::new_err(
            "describe_refusal: the message must be of type 'describe'",
        ));
    };
    if !d.valid() {
        return Err(PyValueError::new_err(format!(
            "describe_refusal: the description holds a forbidden value (counts and gear ratio \
             must be finite and > 0, signs +1 or -1, pitch axis 0..2): {d:?}"
        )));
    }
    Ok(ismc_host::describe_refusal(
        &ismc_host::RobotFileDescription::of(&sc),
        &d,
    ))
}

/// Add the host classes to the module.
pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<HostSession>()?;
    m.add_function(wrap_pyfunction!(log_channel_schemas, m)?)?;
    m.add_function(wrap_pyfunction!(host_option_defaults, m)?)?;
    m.add_function(wrap_pyfunction!(host_replay, m)?)?;
    m.add_function(wrap_pyfunction!(describe_refusal, m)?)?;
    m.add("DESCRIBE_UNCHECKED", ismc_host::DESCRIBE_UNCHECKED)?;
    m.add("DESCRIBE_TIMEOUT_S", ismc_host::DESCRIBE_TIMEOUT_S)?;
    m.add("DESCRIBE_RESEND_S", ismc_host::DESCRIBE_RESEND_S)?;
    m.add("DESCRIBE_UNANSWERED", ismc_host::describe_unanswered())?;
    m.add("DESCRIBE_FORBIDDEN", ismc_host::describe_forbidden())?;
    let exit: BTreeMap<&str, i32> = StopReason::ALL
        .iter()
        .map(|r| (r.name(), r.exit_status()))
        .collect();
    m.add("EXIT_STATUS", exit)?;
    Ok(())
}

//! Bindings for the robot link: the wire protocol of `ismc-proto` (messages as
//! dicts), the virtual robot of `ismc-vrobot`, and the host-side balance loop.

use ismc_core::{BalanceLoop, GyroCalibrator, SensorSample};
use ismc_proto::{
    can_decode, can_decode_sensor_fd, can_encode, can_encode_sensor, can_encode_sensor_fd,
    encode_frame as proto_encode_frame, CanFrame, CanSensorAssembler, Command, FailsafeMode, Fault,
    FaultCode, Heartbeat, Hello, HelloAck, Message, ParamGet, ParamSet, ParamStatus, ParamValue,
    Sensor, CAN_OFF_SENSOR, MAX_FRAME_LEN,
};
use ismc_sim::{Scenario, ScenarioError};
use ismc_vrobot::{VirtualRobot as Robot, VirtualRobotError, VirtualRobotOptions};
use numpy::{IntoPyArray, PyArrayMethods};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict};

use crate::to_py;

fn proto_err(what: &str, e: ismc_proto::Error) -> PyErr {
    PyValueError::new_err(format!("{what}: {}", e.as_str()))
}

fn get<'py, T: FromPyObject<'py>>(d: &Bound<'py, PyDict>, key: &str, kind: &str) -> PyResult<T> {
    match d.get_item(key)? {
        Some(v) => v.extract().map_err(|_| {
            PyValueError::new_err(format!("{kind} message: field {key:?} has the wrong type"))
        }),
        None => Err(PyValueError::new_err(format!(
            "{kind} message: missing field {key:?}"
        ))),
    }
}

/// A protocol message from its dict form (`{"type": "command", ...}`).
pub(crate) fn dict_to_msg(d: &Bound<'_, PyDict>) -> PyResult<Message> {
    let kind: String = get(d, "type", "a")?;
    let k = kind.as_str();
    Ok(match k {
        "hello" => Message::Hello(Hello {
            protocol_version: get(d, "protocol_version", k)?,
            schema_hash: get(d, "schema_hash", k)?,
            host_nonce: get(d, "nonce", k)?,
        }),
        "hello_ack" => Message::HelloAck(HelloAck {
            protocol_version: get(d, "protocol_version", k)?,
            schema_hash: get(d, "schema_hash", k)?,
            tick_rate_hz: get(d, "tick_rate_hz", k)?,
            capabilities: get(d, "capabilities", k)?,
            nonce: get(d, "nonce", k)?,
        }),
        "sensor" => {
            let enc: [i32; 2] = get(d, "encoders", k)?;
            Message::Sensor(Sensor {
                tick: get(d, "tick", k)?,
                timestamp_us: get(d, "timestamp_us", k)?,
                enc_left: enc[0],
                enc_right: enc[1],
                gyro: get(d, "gyro", k)?,
                accel: get(d, "accel", k)?,
                battery_mv: get(d, "battery_mv", k)?,
                status: get(d, "status", k)?,
                faults: get(d, "faults", k)?,
                last_cmd_seq: get(d, "last_cmd_seq", k)?,
            })
        }
        "command" => {
            let duty: [f32; 2] = get(d, "duty", k)?;
            let to = |x: f32| {
                Command::duty_from_f32(x).ok_or_else(|| {
                    PyValueError::new_err(format!(
                        "command message: duty {x} is not a finite number in [-1, 1]"
                    ))
                })
            };
            Message::Command(Command {
                seq: get(d, "seq", k)?,
                duty_left: to(duty[0])?,
                duty_right: to(duty[1])?,
                flags: get(d, "flags", k)?,
            })
        }
        "param_get" => Message::ParamGet(ParamGet {
            id: get(d, "id", k)?,
        }),
        "param_set" => Message::ParamSet(ParamSet {
            id: get(d, "id", k)?,
            value: get(d, "value", k)?,
        }),
        "param_value" => {
            let st: u8 = get(d, "status", k)?;
            Message::ParamValue(ParamValue {
                id: get(d, "id", k)?,
                status: ParamStatus::from_u8(st)
                    .ok_or_else(|| PyValueError::new_err(format!("unknown param status {st}")))?,
                value: get(d, "value", k)?,
            })
        }
        "fault" => {
            let c: u16 = get(d, "code", k)?;
            Message::Fault(Fault {
                code: FaultCode::from_code(c)
                    .ok_or_else(|| PyValueError::new_err(format!("unknown fault code {c}")))?,
                tick: get(d, "tick", k)?,
            })
        }
        "heartbeat" => Message::Heartbeat(Heartbeat {
            tick: get(d, "tick", k)?,
            uptime_ms: get(d, "uptime_ms", k)?,
        }),
        other => {
            return Err(PyValueError::new_err(format!(
                "unknown message type {other:?}; allowed: hello, hello_ack, sensor, command, \
                 param_get, param_set, param_value, fault, heartbeat"
            )))
        }
    })
}

/// The dict form of a protocol message.
fn msg_to_dict<'py>(py: Python<'py>, m: &Message) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    match m {
        Message::Hello(h) => {
            d.set_item("type", "hello")?;
            d.set_item("protocol_version", h.protocol_version)?;
            d.set_item("schema_hash", h.schema_hash)?;
            d.set_item("nonce", h.host_nonce)?;
        }
        Message::HelloAck(a) => {
            d.set_item("type", "hello_ack")?;
            d.set_item("protocol_version", a.protocol_version)?;
            d.set_item("schema_hash", a.schema_hash)?;
            d.set_item("tick_rate_hz", a.tick_rate_hz)?;
            d.set_item("capabilities", a.capabilities)?;
            d.set_item("nonce", a.nonce)?;
        }
        Message::Sensor(s) => {
            d.set_item("type", "sensor")?;
            d.set_item("tick", s.tick)?;
            d.set_item("timestamp_us", s.timestamp_us)?;
            d.set_item("encoders", [s.enc_left, s.enc_right])?;
            d.set_item("gyro", s.gyro)?;
            d.set_item("accel", s.accel)?;
            d.set_item("battery_mv", s.battery_mv)?;
            d.set_item("status", s.status)?;
            d.set_item("faults", s.faults)?;
            d.set_item("last_cmd_seq", s.last_cmd_seq)?;
        }
        Message::Command(c) => {
            d.set_item("type", "command")?;
            d.set_item("seq", c.seq)?;
            d.set_item(
                "duty",
                [
                    Command::duty_to_f32(c.duty_left),
                    Command::duty_to_f32(c.duty_right),
                ],
            )?;
            d.set_item("flags", c.flags)?;
        }
        Message::ParamGet(g) => {
            d.set_item("type", "param_get")?;
            d.set_item("id", g.id)?;
        }
        Message::ParamSet(s) => {
            d.set_item("type", "param_set")?;
            d.set_item("id", s.id)?;
            d.set_item("value", s.value)?;
        }
        Message::ParamValue(v) => {
            d.set_item("type", "param_value")?;
            d.set_item("id", v.id)?;
            d.set_item("status", v.status as u8)?;
            d.set_item("value", v.value)?;
        }
        Message::Fault(f) => {
            d.set_item("type", "fault")?;
            d.set_item("code", f.code.code())?;
            d.set_item("tick", f.tick)?;
            d.set_item("description", f.description())?;
        }
        Message::Heartbeat(h) => {
            d.set_item("type", "heartbeat")?;
            d.set_item("tick", h.tick)?;
            d.set_item("uptime_ms", h.uptime_ms)?;
        }
    }
    Ok(d)
}

/// Encode one message as a serial frame (COBS, CRC-32C, trailing 0x00).
#[pyfunction]
pub fn encode_frame<'py>(
    py: Python<'py>,
    msg: &Bound<'py, PyDict>,
    seq: u8,
) -> PyResult<Bound<'py, PyBytes>> {
    let m = dict_to_msg(msg)?;
    let mut buf = [0u8; MAX_FRAME_LEN];
    let n = proto_encode_frame(&m, seq, &mut buf).map_err(|e| proto_err("encode", e))?;
    Ok(PyBytes::new(py, &buf[..n]))
}

/// Streaming serial-frame decoder (resyncs on the next 0x00 after any bad byte).
#[pyclass(module = "twmr._core")]
pub struct FrameDecoder {
    inner: ismc_proto::FrameDecoder,
}

#[pymethods]
impl FrameDecoder {
    #[new]
    fn new() -> Self {
        Self {
            inner: ismc_proto::FrameDecoder::new(),
        }
    }

    /// Feed received bytes; returns the `(seq, message)` pairs completed by them.
    fn feed<'py>(
        &mut self,
        py: Python<'py>,
        data: &[u8],
    ) -> PyResult<Vec<(u8, Bound<'py, PyDict>)>> {
        let mut out = Vec::new();
        for &b in data {
            if let Some(Ok((seq, m))) = self.inner.push(b) {
                out.push((seq, msg_to_dict(py, &m)?));
            }
        }
        Ok(out)
    }

    /// Counters: frames_ok, crc_errors, framing_errors, payload_errors, overruns.
    fn stats<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let s = self.inner.stats();
        let d = PyDict::new(py);
        d.set_item("frames_ok", s.frames_ok)?;
        d.set_item("crc_errors", s.crc_errors)?;
        d.set_item("framing_errors", s.framing_errors)?;
        d.set_item("payload_errors", s.payload_errors)?;
        d.set_item("overruns", s.overruns)?;
        Ok(d)
    }
}

pub(crate) type PyCanFrame = (u16, Vec<u8>, bool);

pub(crate) fn to_py_frame(f: &CanFrame) -> PyCanFrame {
    (f.id, f.data().to_vec(), f.fd)
}

pub(crate) fn from_py_frame(f: &PyCanFrame) -> PyResult<CanFrame> {
    let built = if f.2 {
        CanFrame::fd(f.0, &f.1)
    } else {
        CanFrame::classic(f.0, &f.1)
    };
    built.ok_or_else(|| {
        PyValueError::new_err(format!(
            "CAN frame id 0x{:x} with {} bytes is not a legal {} frame",
            f.0,
            f.1.len(),
            if f.2 { "FD" } else { "classic" }
        ))
    })
}

pub(crate) fn can_frames(
    m: &Message,
    base: u16,
    fd: bool,
) -> Result<Vec<CanFrame>, ismc_proto::Error> {
    Ok(match m {
        Message::Sensor(s) if fd => vec![can_encode_sensor_fd(s, base)?],
        Message::Sensor(s) => can_encode_sensor(s, base)?.to_vec(),
        Message::Hello(h) => vec![ismc_proto::can_encode_hello(h, base)?],
        Message::HelloAck(a) => ismc_proto::can_encode_hello_ack(a, base)?.to_vec(),
        other => vec![can_encode(other, base)?],
    })
}

/// Encode one message as CAN frames of node `base_id`: `[(id, data, is_fd), ...]`.
#[pyfunction]
#[pyo3(signature = (msg, base_id = 0x100, fd = false))]
pub fn can_encode_message(
    msg: &Bound<'_, PyDict>,
    base_id: u16,
    fd: bool,
) -> PyResult<Vec<PyCanFrame>> {
    let m = dict_to_msg(msg)?;
    let frames = can_frames(&m, base_id, fd).map_err(|e| proto_err("CAN encode", e))?;
    Ok(frames.iter().map(to_py_frame).collect())
}

/// CAN receiver for one node: reassembles split sensors and two-part hello acks.
#[pyclass(module = "twmr._core")]
pub struct CanDecoder {
    base: u16,
    sensors: CanSensorAssembler,
    ack_first: Option<CanFrame>,
    rejected: u32,
}

impl CanDecoder {
    pub(crate) fn push_frame(&mut self, f: &CanFrame) -> Option<Message> {
        let off = f.id.wrapping_sub(self.base);
        if f.fd && off == CAN_OFF_SENSOR {
            return match can_decode_sensor_fd(f, self.base) {
                Ok(s) => Some(Message::Sensor(s)),
                Err(_) => {
                    self.rejected += 1;
                    None
                }
            };
        }
        if (CAN_OFF_SENSOR..CAN_OFF_SENSOR + 7).contains(&off) {
            return match self.sensors.push(f) {
                Some(Ok(s)) => Some(Message::Sensor(s)),
                Some(Err(_)) => {
                    self.rejected += 1;
                    None
                }
                None => None,
            };
        }
        if off == ismc_proto::CAN_OFF_HELLO_ACK_A {
            self.ack_first = Some(*f);
            return None;
        }
        if off == ismc_proto::CAN_OFF_HELLO_ACK_B {
            let first = self.ack_first.take()?;
            return match ismc_proto::can_decode_hello_ack(&first, f, self.base) {
                Ok(a) => Some(Message::HelloAck(a)),
                Err(_) => {
                    self.rejected += 1;
                    None
                }
            };
        }
        if off == ismc_proto::CAN_OFF_HELLO {
            return match ismc_proto::can_decode_hello(f, self.base) {
                Ok(h) => Some(Message::Hello(h)),
                Err(_) => {
                    self.rejected += 1;
                    None
                }
            };
        }
        match can_decode(f, self.base) {
            Ok(m) => Some(m),
            Err(_) => {
                self.rejected += 1;
                None
            }
        }
    }
}

#[pymethods]
impl CanDecoder {
    #[new]
    #[pyo3(signature = (base_id = 0x100))]
    pub(crate) fn new(base_id: u16) -> PyResult<Self> {
        Ok(Self {
            base: base_id,
            sensors: CanSensorAssembler::new(base_id).map_err(|e| proto_err("CAN base id", e))?,
            ack_first: None,
            rejected: 0,
        })
    }

    /// Push one received frame; returns a message when one is complete.
    #[pyo3(signature = (arbitration_id, data, fd = false))]
    fn push<'py>(
        &mut self,
        py: Python<'py>,
        arbitration_id: u16,
        data: Vec<u8>,
        fd: bool,
    ) -> PyResult<Option<Bound<'py, PyDict>>> {
        let f = match from_py_frame(&(arbitration_id, data, fd)) {
            Ok(f) => f,
            Err(_) => {
                self.rejected += 1;
                return Ok(None);
            }
        };
        match self.push_frame(&f) {
            Some(m) => Ok(Some(msg_to_dict(py, &m)?)),
            None => Ok(None),
        }
    }

    /// Frames rejected (bad CRC, wrong length, mixed ticks, foreign ids).
    #[getter]
    pub(crate) fn rejected(&self) -> u32 {
        self.rejected + self.sensors.stats().crc_errors + self.sensors.stats().bad_frames
    }
}

fn vr_err(e: VirtualRobotError) -> PyErr {
    match e {
        VirtualRobotError::Scenario(s) => to_py(s),
        VirtualRobotError::Firmware(f) => to_py(ScenarioError {
            key: "firmware".into(),
            message: format!("configuration refused: {f:?}"),
        }),
    }
}

/// The virtual robot: firmware-bridge on simulated peripherals over the SIL plant.
#[pyclass(module = "twmr._core", unsendable)]
pub struct VirtualRobot {
    inner: Robot,
    can_base: u16,
    can_fd: bool,
    can_rx: CanDecoder,
    serial_rx: ismc_proto::FrameDecoder,
    seq: u8,
}

#[pymethods]
impl VirtualRobot {
    #[new]
    #[pyo3(signature = (scenario_json, failsafe = "balance", watchdog_ticks = 50, hold_until_armed = true, can_base_id = 0x100, can_fd = false, lockstep = true, on_stand = false))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        scenario_json: &str,
        failsafe: &str,
        watchdog_ticks: u32,
        hold_until_armed: bool,
        can_base_id: u16,
        can_fd: bool,
        lockstep: bool,
        on_stand: bool,
    ) -> PyResult<Self> {
        let sc = Scenario::from_json(scenario_json).map_err(to_py)?;
        let failsafe = match failsafe {
            "coast" => FailsafeMode::Coast,
            "brake" => FailsafeMode::Brake,
            "balance" => FailsafeMode::Balance,
            other => {
                return Err(PyValueError::new_err(format!(
                    "failsafe {other:?}: allowed are \"coast\", \"brake\", \"balance\""
                )))
            }
        };
        let opts = VirtualRobotOptions {
            failsafe,
            watchdog_ticks,
            hold_until_armed,
            lockstep,
            on_stand,
        };
        Ok(Self {
            inner: Robot::new(&sc, opts).map_err(vr_err)?,
            can_base: can_base_id,
            can_fd,
            can_rx: CanDecoder::new(can_base_id)?,
            serial_rx: ismc_proto::FrameDecoder::new(),
            seq: 0,
        })
    }

    /// One MCU tick over the serial protocol: host bytes in, MCU bytes out.
    fn tick<'py>(&mut self, py: Python<'py>, rx: &[u8]) -> Bound<'py, PyBytes> {
        let mut tx = Vec::with_capacity(2 * MAX_FRAME_LEN);
        self.inner.tick(rx, &mut tx);
        PyBytes::new(py, &tx)
    }

    /// One MCU tick over CAN: host frames in, MCU frames out (`(id, data, is_fd)`).
    /// The CAN transceiver is modelled as a bridge to the firmware's frame endpoint.
    fn tick_can(&mut self, rx: Vec<PyCanFrame>) -> PyResult<Vec<PyCanFrame>> {
        let mut bytes = Vec::new();
        for f in &rx {
            let Ok(frame) = from_py_frame(f) else {
                continue;
            };
            if let Some(m) = self.can_rx.push_frame(&frame) {
                let mut buf = [0u8; MAX_FRAME_LEN];
                if let Ok(n) = proto_encode_frame(&m, self.seq, &mut buf) {
                    self.seq = self.seq.wrapping_add(1);
                    bytes.extend_from_slice(&buf[..n]);
                }
            }
        }
        let mut tx = Vec::with_capacity(2 * MAX_FRAME_LEN);
        self.inner.tick(&bytes, &mut tx);
        let mut out = Vec::new();
        for &b in &tx {
            if let Some(Ok((_, m))) = self.serial_rx.push(b) {
                if let Ok(frames) = can_frames(&m, self.can_base, self.can_fd) {
                    out.extend(frames.iter().map(to_py_frame));
                }
            }
        }
        Ok(out)
    }

    /// Control period [s].
    #[getter]
    fn period_s(&self) -> f64 {
        self.inner.period_s()
    }

    /// Ticks run so far.
    #[getter]
    fn ticks(&self) -> u64 {
        self.inner.ticks()
    }

    /// Each wheel's true angle relative to the body `(left, right)` [rad], positive forward.
    #[getter]
    fn wheel_angles(&self) -> (f64, f64) {
        let [l, r] = self.inner.wheel_angles_rad();
        (l, r)
    }

    /// Tick at which the robot was first armed and released.
    #[getter]
    fn released_at(&self) -> Option<u64> {
        self.inner.released_at()
    }

    /// Tick at which the body hit the ground.
    #[getter]
    fn fallen_at(&self) -> Option<u64> {
        self.inner.fallen_at()
    }

    /// Firmware status bits now.
    #[getter]
    fn status(&self) -> u16 {
        self.inner.firmware().status()
    }

    /// Latched fault bits now.
    #[getter]
    fn faults(&self) -> u16 {
        self.inner.firmware().faults()
    }

    /// Ground truth so far: tick, time_s, states (n, 4), duty (n, 2), status, faults.
    fn truth<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let t = self.inner.truth();
        let n = t.tick.len();
        let d = PyDict::new(py);
        d.set_item("tick", t.tick.clone().into_pyarray(py))?;
        d.set_item("time_s", t.time_s.clone().into_pyarray(py))?;
        d.set_item(
            "states",
            t.states
                .clone()
                .into_flattened()
                .into_pyarray(py)
                .reshape([n, 4])?,
        )?;
        d.set_item(
            "duty",
            t.duty
                .clone()
                .into_flattened()
                .into_pyarray(py)
                .reshape([n, 2])?,
        )?;
        d.set_item("status", t.status.clone().into_pyarray(py))?;
        d.set_item("faults", t.faults.clone().into_pyarray(py))?;
        d.set_item("released_at", self.inner.released_at())?;
        d.set_item("fallen_at", self.inner.fallen_at())?;
        Ok(d)
    }

    /// Status/fault changes: `[{"tick", "status", "faults"}, ...]`.
    fn events<'py>(&self, py: Python<'py>) -> PyResult<Vec<Bound<'py, PyDict>>> {
        self.inner
            .events()
            .iter()
            .map(|e| {
                let d = PyDict::new(py);
                d.set_item("tick", e.tick)?;
                d.set_item("status", e.status)?;
                d.set_item("faults", e.faults)?;
                Ok(d)
            })
            .collect()
    }
}

/// The host side of the balance loop: estimator, reference, controller, duty
/// mapping and safety from the core, fed with the MCU's sensor messages.
#[pyclass(module = "twmr._core")]
pub struct HostLoop {
    inner: BalanceLoop,
    calibrator: GyroCalibrator,
    gyro_sign: f64,
}

#[pymethods]
impl HostLoop {
    #[new]
    fn new(scenario_json: &str) -> PyResult<Self> {
        let sc = Scenario::from_json(scenario_json).map_err(to_py)?;
        let inner = BalanceLoop::new(&sc.loop_config())
            .map_err(|e| to_py(ismc_sim::config::map_core("controller", e)))?;
        Ok(Self {
            inner,
            calibrator: GyroCalibrator::default(),
            gyro_sign: sc.estimator.gyro_sign,
        })
    }

    /// Add one still gyro sample (the pitch channel, rad/s) to the start-up calibration.
    fn calibrate(&mut self, gyro_pitch_rad_s: f64) {
        self.calibrator.add(self.gyro_sign * gyro_pitch_rad_s);
    }

    /// Use the calibrated gyro bias; returns it [rad/s] (None without samples).
    fn finish_calibration(&mut self) -> Option<f64> {
        let b = self.calibrator.bias()?;
        self.inner.estimator_mut().set_gyro_bias(b);
        Some(b)
    }

    /// Start again (new sliding integral, estimator origin).
    fn reset(&mut self) {
        self.inner.reset();
    }

    /// One tick at time `t_s` [s] from a sensor message dict; returns
    /// `(duty_left, duty_right, u, u0, u1, sigma, faults, estimate)`.
    #[allow(clippy::type_complexity)]
    fn step(
        &mut self,
        t_s: f64,
        sensor: &Bound<'_, PyDict>,
    ) -> PyResult<(f64, f64, f64, f64, f64, f64, u16, (f64, f64, f64, f64))> {
        let enc: [i32; 2] = get(sensor, "encoders", "sensor")?;
        let gyro: [f32; 3] = get(sensor, "gyro", "sensor")?;
        let accel: [f32; 3] = get(sensor, "accel", "sensor")?;
        let battery_mv: u16 = get(sensor, "battery_mv", "sensor")?;
        let s = SensorSample {
            encoder_counts: enc,
            gyro_rad_s: gyro.map(f64::from),
            accel_mps2: accel.map(f64::from),
            battery_v: f64::from(battery_mv) / 1000.0,
        };
        let o = self.inner.step_measured(t_s, &s);
        let e = o.estimate;
        Ok((
            o.duty[0],
            o.duty[1],
            o.control.u,
            o.control.u0,
            o.control.u1,
            o.control.sigma,
            o.faults,
            (e[0], e[1], e[2], e[3]),
        ))
    }
}

/// Add the link classes and functions to the module.
pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(encode_frame, m)?)?;
    m.add_function(wrap_pyfunction!(can_encode_message, m)?)?;
    m.add_class::<FrameDecoder>()?;
    m.add_class::<CanDecoder>()?;
    m.add_class::<VirtualRobot>()?;
    m.add_class::<HostLoop>()?;
    m.add("PROTOCOL_VERSION", ismc_proto::PROTOCOL_VERSION)?;
    m.add("SCHEMA_HASH", ismc_proto::SCHEMA_HASH)?;
    Ok(())
}

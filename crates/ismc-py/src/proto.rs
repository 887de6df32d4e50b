//! The wire protocol of `ismc-proto` for Python: messages as dicts, the serial frame codec,
//! the CAN codec and receiver, and the protocol's constants.

use ismc_proto::type_id;
use ismc_proto::{
    encode_frame as proto_encode_frame, CanFrame, CanReceiver, Command, FailsafeMode, Fault,
    FaultCode, Heartbeat, Hello, HelloAck, Message, ParamGet, ParamId, ParamSet, ParamStatus,
    ParamValue, Sensor, MAX_FRAME_LEN,
};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict};

// The `0x100` defaults in the signatures below (pyo3 needs literals to show them).
const _: () = assert!(ismc_proto::DEFAULT_CAN_BASE == 0x100);

pub(crate) fn proto_err(what: &str, e: ismc_proto::Error) -> PyErr {
    PyValueError::new_err(format!("{what}: {e}"))
}

pub(crate) fn get<'py, T: FromPyObject<'py>>(
    d: &Bound<'py, PyDict>,
    key: &str,
    kind: &str,
) -> PyResult<T> {
    match d.get_item(key)? {
        Some(v) => v.extract().map_err(|_| {
            PyValueError::new_err(format!("{kind} message: field {key:?} has the wrong type"))
        }),
        None => Err(PyValueError::new_err(format!(
            "{kind} message: missing field {key:?}"
        ))),
    }
}

fn unreachable_type(k: &str) -> PyResult<Message> {
    // message_type_id only returns ids of MESSAGE_TYPES, and dict_to_msg matches them all.
    Err(PyValueError::new_err(format!(
        "message type {k:?} has no dict form"
    )))
}

/// A protocol message from its dict form (`{"type": "command", ...}`).
pub(crate) fn dict_to_msg(d: &Bound<'_, PyDict>) -> PyResult<Message> {
    let kind: String = get(d, "type", "a")?;
    let k = kind.as_str();
    let Some(t) = ismc_proto::message_type_id(k) else {
        let allowed: Vec<&str> = ismc_proto::MESSAGE_TYPES.iter().map(|t| t.0).collect();
        return Err(PyValueError::new_err(format!(
            "unknown message type {k:?}; allowed: {}",
            allowed.join(", ")
        )));
    };
    Ok(match t {
        type_id::HELLO => Message::Hello(Hello {
            protocol_version: get(d, "protocol_version", k)?,
            schema_hash: get(d, "schema_hash", k)?,
            host_nonce: get(d, "nonce", k)?,
        }),
        type_id::HELLO_ACK => Message::HelloAck(HelloAck {
            protocol_version: get(d, "protocol_version", k)?,
            schema_hash: get(d, "schema_hash", k)?,
            tick_rate_hz: get(d, "tick_rate_hz", k)?,
            capabilities: get(d, "capabilities", k)?,
            nonce: get(d, "nonce", k)?,
        }),
        type_id::SENSOR => {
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
                cmd_age: get(d, "cmd_age", k)?,
                refused_cmds: get(d, "refused_cmds", k)?,
            })
        }
        type_id::COMMAND => {
            let duty: [f32; 2] = get(d, "duty", k)?;
            let to = |x: f32| {
                Command::duty_from_f32(x).ok_or_else(|| {
                    PyValueError::new_err(format!(
                        "command message: duty {x} is not a finite number in [-1, 1]"
                    ))
                })
            };
            Message::Command(Command {
                tick: get(d, "tick", k)?,
                duty_left: to(duty[0])?,
                duty_right: to(duty[1])?,
                flags: get(d, "flags", k)?,
            })
        }
        type_id::PARAM_GET => Message::ParamGet(ParamGet {
            id: get(d, "id", k)?,
        }),
        type_id::PARAM_SET => Message::ParamSet(ParamSet {
            id: get(d, "id", k)?,
            value: get(d, "value", k)?,
        }),
        type_id::PARAM_VALUE => {
            let st: u8 = get(d, "status", k)?;
            Message::ParamValue(ParamValue {
                id: get(d, "id", k)?,
                status: ParamStatus::from_u8(st)
                    .ok_or_else(|| PyValueError::new_err(format!("unknown param status {st}")))?,
                value: get(d, "value", k)?,
            })
        }
        type_id::FAULT => {
            let c: u16 = get(d, "code", k)?;
            Message::Fault(Fault {
                code: FaultCode::from_code(c)
                    .ok_or_else(|| PyValueError::new_err(format!("unknown fault code {c}")))?,
                tick: get(d, "tick", k)?,
            })
        }
        type_id::HEARTBEAT => Message::Heartbeat(Heartbeat {
            tick: get(d, "tick", k)?,
            uptime_ms: get(d, "uptime_ms", k)?,
        }),
        type_id::DESCRIBE_GET => Message::DescribeGet(ismc_proto::DescribeGet),
        type_id::DESCRIBE => Message::Describe(ismc_proto::Describe {
            counts_per_wheel_rev: get(d, "counts_per_wheel_rev", k)?,
            gear_ratio: get(d, "gear_ratio", k)?,
            encoder_sign: get(d, "encoder_sign", k)?,
            pitch_axis: get(d, "pitch_axis", k)?,
            pitch_sign: get(d, "pitch_sign", k)?,
        }),
        _ => unreachable_type(k)?,
    })
}

/// The dict form of a protocol message.
pub(crate) fn msg_to_dict<'py>(py: Python<'py>, m: &Message) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("type", ismc_proto::message_type_name(m.type_id()))?;
    match m {
        Message::Hello(h) => {
            d.set_item("protocol_version", h.protocol_version)?;
            d.set_item("schema_hash", h.schema_hash)?;
            d.set_item("nonce", h.host_nonce)?;
        }
        Message::HelloAck(a) => {
            d.set_item("protocol_version", a.protocol_version)?;
            d.set_item("schema_hash", a.schema_hash)?;
            d.set_item("tick_rate_hz", a.tick_rate_hz)?;
            d.set_item("capabilities", a.capabilities)?;
            d.set_item("nonce", a.nonce)?;
        }
        Message::Sensor(s) => {
            d.set_item("tick", s.tick)?;
            d.set_item("timestamp_us", s.timestamp_us)?;
            d.set_item("encoders", [s.enc_left, s.enc_right])?;
            d.set_item("gyro", s.gyro)?;
            d.set_item("accel", s.accel)?;
            d.set_item("battery_mv", s.battery_mv)?;
            d.set_item("status", s.status)?;
            d.set_item("faults", s.faults)?;
            d.set_item("cmd_age", s.cmd_age)?;
            d.set_item("refused_cmds", s.refused_cmds)?;
        }
        Message::Command(c) => {
            d.set_item("tick", c.tick)?;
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
            d.set_item("id", g.id)?;
        }
        Message::ParamSet(s) => {
            d.set_item("id", s.id)?;
            d.set_item("value", s.value)?;
        }
        Message::ParamValue(v) => {
            d.set_item("id", v.id)?;
            d.set_item("status", v.status as u8)?;
            d.set_item("value", v.value)?;
        }
        Message::Fault(f) => {
            d.set_item("code", f.code.code())?;
            d.set_item("tick", f.tick)?;
            d.set_item("description", f.description())?;
        }
        Message::Heartbeat(h) => {
            d.set_item("tick", h.tick)?;
            d.set_item("uptime_ms", h.uptime_ms)?;
        }
        Message::DescribeGet(_) => {}
        Message::Describe(x) => {
            d.set_item("counts_per_wheel_rev", x.counts_per_wheel_rev)?;
            d.set_item("gear_ratio", x.gear_ratio)?;
            d.set_item("encoder_sign", x.encoder_sign)?;
            d.set_item("pitch_axis", x.pitch_axis)?;
            d.set_item("pitch_sign", x.pitch_sign)?;
        }
    }
    Ok(d)
}

/// True when `frame` (one serial frame's wire bytes) is a Command whose CRC holds: what ticks
/// a lock-step robot.
#[pyfunction]
pub fn frame_is_command(frame: &[u8]) -> bool {
    ismc_proto::frame_is_command(frame)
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

    /// True once a Describe arrived intact (its CRC held) with a value the protocol forbids:
    /// the frame is dropped, and this says why no Describe came.
    #[getter]
    fn describe_forbidden(&self) -> bool {
        self.inner.describe_forbidden()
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

/// Encode one message as CAN frames of node `base_id`: `[(id, data, is_fd), ...]`.
#[pyfunction]
#[pyo3(signature = (msg, base_id = 0x100, fd = false))]
pub fn can_encode_message(
    msg: &Bound<'_, PyDict>,
    base_id: u16,
    fd: bool,
) -> PyResult<Vec<PyCanFrame>> {
    let m = dict_to_msg(msg)?;
    let frames =
        ismc_proto::can_encode_message(&m, base_id, fd).map_err(|e| proto_err("CAN encode", e))?;
    Ok(frames.as_slice().iter().map(to_py_frame).collect())
}

/// CAN receiver for one node (`ismc_proto::CanReceiver`): builds each tick's sensor from the
/// classic cyclic frames (or takes the FD one), pairs two-part hello acks.
#[pyclass(module = "twmr._core")]
pub struct CanDecoder {
    inner: CanReceiver,
    /// Frames that are not legal 11-bit CAN frames at all (so never reach `inner`).
    illegal: u32,
}

impl CanDecoder {
    fn push_frame(&mut self, f: &CanFrame) -> Option<Message> {
        self.inner.push(f)?.ok()
    }
}

#[pymethods]
impl CanDecoder {
    #[new]
    #[pyo3(signature = (base_id = 0x100))]
    fn new(base_id: u16) -> PyResult<Self> {
        Ok(Self {
            inner: CanReceiver::new(base_id).map_err(|e| proto_err("CAN base id", e))?,
            illegal: 0,
        })
    }

    /// True once a Describe arrived whole with a value the protocol forbids: the message is
    /// dropped, and this says why no Describe came.
    #[getter]
    fn describe_forbidden(&self) -> bool {
        self.inner.describe_forbidden()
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
        let Ok(f) = from_py_frame(&(arbitration_id, data, fd)) else {
            self.illegal = self.illegal.wrapping_add(1);
            return Ok(None);
        };
        match self.push_frame(&f) {
            Some(m) => Ok(Some(msg_to_dict(py, &m)?)),
            None => Ok(None),
        }
    }

    /// Frames rejected (foreign ids, wrong lengths, bad CRCs, forbidden values, unpaired
    /// hello-ack parts, illegal frames).
    #[getter]
    fn rejected(&self) -> u32 {
        self.inner.stats().rejected().wrapping_add(self.illegal)
    }

    /// Counters: frames, messages, foreign_id, bad_length, bad_crc, bad_value, unsupported,
    /// unpaired_ack, incomplete_dropped, stale_frames, no_status, illegal_frames.
    fn stats<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let s = self.inner.stats();
        let d = PyDict::new(py);
        d.set_item("frames", s.frames)?;
        d.set_item("messages", s.messages)?;
        d.set_item("foreign_id", s.foreign_id)?;
        d.set_item("bad_length", s.bad_length)?;
        d.set_item("bad_crc", s.bad_crc)?;
        d.set_item("bad_value", s.bad_value)?;
        d.set_item("unsupported", s.unsupported)?;
        d.set_item("unpaired_ack", s.unpaired_ack)?;
        d.set_item("incomplete_dropped", s.incomplete_dropped)?;
        d.set_item("stale_frames", s.stale_frames)?;
        d.set_item("no_status", s.no_status)?;
        d.set_item("illegal_frames", self.illegal)?;
        Ok(d)
    }
}

/// Is the raw wire value `raw` allowed for parameter `param_id` (`ismc_proto::ParamId::accepts`,
/// the firmware's own check)?
#[pyfunction]
pub fn param_accepts(param_id: u8, raw: u32) -> PyResult<bool> {
    let id = ParamId::from_u8(param_id).ok_or_else(|| {
        PyValueError::new_err(format!(
            "unknown parameter id {param_id}; known are 1..={}",
            ParamId::ALL.len()
        ))
    })?;
    Ok(id.accepts(raw))
}

fn bit_dict<'py, T: IntoPyObject<'py> + Copy>(
    py: Python<'py>,
    table: &[(&str, T)],
) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    for &(name, bit) in table {
        d.set_item(name, bit)?;
    }
    Ok(d)
}

/// The protocol's facts (`ismc_proto`'s one home) as module constants.
fn add_facts(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    m.add("PROTOCOL_VERSION", ismc_proto::PROTOCOL_VERSION)?;
    m.add("SCHEMA_HASH", ismc_proto::SCHEMA_HASH)?;
    m.add("SCHEMA", ismc_proto::SCHEMA)?;
    m.add("STATUS_BITS", bit_dict(py, &ismc_proto::STATUS_BITS)?)?;
    m.add("CMD_FLAG_BITS", bit_dict(py, &ismc_proto::CMD_FLAG_BITS)?)?;
    m.add(
        "CAPABILITY_BITS",
        bit_dict(py, &ismc_proto::CAPABILITY_BITS)?,
    )?;
    m.add("MESSAGE_TYPES", bit_dict(py, &ismc_proto::MESSAGE_TYPES)?)?;
    let frame_len = PyDict::new(py);
    for (name, id) in ismc_proto::MESSAGE_TYPES {
        frame_len.set_item(name, ismc_proto::frame_len_of(id))?;
    }
    m.add("FRAME_LEN", frame_len)?;
    m.add("SENSOR_FRAME_LEN", ismc_proto::SENSOR_FRAME_LEN)?;
    m.add("COMMAND_FRAME_LEN", ismc_proto::COMMAND_FRAME_LEN)?;
    m.add("MAX_FRAME_LEN", MAX_FRAME_LEN)?;
    m.add("NO_COMMAND", ismc_proto::Sensor::NO_COMMAND)?;
    let params = PyDict::new(py);
    for id in ParamId::ALL {
        let r = id.range();
        let p = PyDict::new(py);
        p.set_item("id", id as u8)?;
        p.set_item("kind", id.kind().name())?;
        p.set_item("min", r.min)?;
        p.set_item("max", r.max)?;
        p.set_item("min_exclusive", r.min_exclusive)?;
        p.set_item("unit", id.unit())?;
        p.set_item("description", id.description())?;
        p.set_item("read_only", id.read_only())?;
        params.set_item(id.name(), p)?;
    }
    m.add("PARAMS", params)?;
    let modes = PyDict::new(py);
    for mode in FailsafeMode::ALL {
        modes.set_item(mode.name(), mode as u32)?;
    }
    m.add("FAILSAFE_MODES", modes)?;
    let status = PyDict::new(py);
    for st in ParamStatus::ALL {
        status.set_item(st as u8, st.description())?;
    }
    m.add("PARAM_STATUS", status)?;
    let faults = PyDict::new(py);
    for f in FaultCode::ALL {
        faults.set_item(f.code(), (f.name(), f.bit(), f.description()))?;
    }
    m.add("FAULT_CODES", faults)?;
    m.add("DEFAULT_CAN_BASE", ismc_proto::DEFAULT_CAN_BASE)?;
    m.add("CAN_BASE_MAX", ismc_proto::CAN_BASE_MAX)?;
    m.add("CAN_IDS_PER_NODE", ismc_proto::CAN_IDS_PER_NODE)?;
    let cycle = PyDict::new(py);
    for (name, fd) in [("classic", false), ("fd", true)] {
        let frames = pyo3::types::PyList::empty(py);
        for f in ismc_proto::can_cycle(fd) {
            let d = PyDict::new(py);
            d.set_item("name", f.name)?;
            d.set_item("offset", f.offset)?;
            d.set_item("len", f.len)?;
            d.set_item("fd", f.fd)?;
            d.set_item("every_ticks", f.every_ticks)?;
            let sender = match f.sender {
                ismc_proto::CanSide::Host => "host",
                ismc_proto::CanSide::Mcu => "mcu",
            };
            d.set_item("sender", sender)?;
            frames.append(d)?;
        }
        cycle.set_item(name, frames)?;
    }
    m.add("CAN_CYCLE", cycle)?;
    m.add("CAN_MAX_BUS_LOAD", ismc_proto::CAN_MAX_BUS_LOAD)?;
    m.add("CAN_STATUS_EVERY_TICKS", ismc_proto::CAN_STATUS_EVERY_TICKS)?;
    m.add("CAN_GYRO_LSB_RAD_S", ismc_proto::CAN_GYRO_LSB_RAD_S)?;
    m.add("CAN_ACCEL_LSB_MPS2", ismc_proto::CAN_ACCEL_LSB_MPS2)?;
    Ok(())
}

/// Add the protocol functions, classes and constants to the module.
pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(encode_frame, m)?)?;
    m.add_function(wrap_pyfunction!(frame_is_command, m)?)?;
    m.add_function(wrap_pyfunction!(can_encode_message, m)?)?;
    m.add_function(wrap_pyfunction!(param_accepts, m)?)?;
    m.add_class::<FrameDecoder>()?;
    m.add_class::<CanDecoder>()?;
    add_facts(m)
}

//! The virtual robot of `ismc-vrobot` for Python, on the serial and the CAN byte paths.

use ismc_proto::{FailsafeMode, MAX_FRAME_LEN};
use ismc_sim::{Scenario, ScenarioError};
use std::time::Duration;

use ismc_vrobot::realtime as rt;
use ismc_vrobot::rtsys::dup_fd;
use ismc_vrobot::{
    CanAdapter, Event, FaultKind, Injection, PilPhase, PilPlant as Plant, Truth,
    VirtualRobot as Robot, VirtualRobotError, VirtualRobotOptions, Wheel,
};
use numpy::{IntoPyArray, PyArrayMethods};
use pyo3::exceptions::{PyOSError, PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict};

use crate::proto::{from_py_frame, proto_err, to_py_frame, PyCanFrame};
use crate::to_py;

fn vr_err(e: VirtualRobotError) -> PyErr {
    match e {
        VirtualRobotError::Scenario(s) => to_py(s),
        VirtualRobotError::Firmware(f) => to_py(ScenarioError {
            key: "firmware".into(),
            message: format!("configuration refused: {f}"),
        }),
    }
}

fn failsafe_mode(name: &str) -> PyResult<FailsafeMode> {
    FailsafeMode::from_name(name).ok_or_else(|| {
        let allowed: Vec<String> = FailsafeMode::ALL
            .iter()
            .map(|m| format!("{:?}", m.name()))
            .collect();
        PyValueError::new_err(format!(
            "failsafe {name:?}: allowed are {}",
            allowed.join(", ")
        ))
    })
}

fn inject_err(key: &str, message: String) -> PyErr {
    to_py(ScenarioError {
        key: format!("inject.{key}"),
        message,
    })
}

/// The [`FaultKind`] named `kind` with its parameters; each kind takes exactly its own
/// (`battery_voltage`: volts; `tick_late`: delay_s; `encoder_jump`: wheel, counts;
/// `encoder_unplugged`: wheel; `imu_failure`, `mcu_reset`: none).
fn fault_kind(
    kind: &str,
    volts: Option<f64>,
    delay_s: Option<f64>,
    wheel: Option<&str>,
    counts: Option<i32>,
) -> PyResult<FaultKind> {
    let (needs, k): (&[&str], _) = match kind {
        "battery_voltage" => (
            &["volts"],
            volts.map(|volts| FaultKind::BatteryVoltage { volts }),
        ),
        "tick_late" => (
            &["delay_s"],
            delay_s.map(|delay_s| FaultKind::TickLate { delay_s }),
        ),
        "encoder_jump" => (&["wheel", "counts"], None),
        "encoder_unplugged" => (&["wheel"], None),
        "imu_failure" => (&[], Some(FaultKind::ImuFailure)),
        "mcu_reset" => (&[], Some(FaultKind::McuReset)),
        _ => {
            return Err(inject_err(
                "kind",
                format!(
                    "{kind:?}: allowed are {}",
                    FaultKind::NAMES
                        .iter()
                        .map(|n| format!("{n:?}"))
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
            ))
        }
    };
    let given = [
        ("volts", volts.is_some()),
        ("delay_s", delay_s.is_some()),
        ("wheel", wheel.is_some()),
        ("counts", counts.is_some()),
    ];
    for (name, is) in given {
        if is != needs.contains(&name) {
            let what = if is { "does not take" } else { "needs" };
            let takes = if needs.is_empty() {
                "no parameter".to_string()
            } else {
                needs.join(", ")
            };
            return Err(inject_err(
                name,
                format!("{kind} {what} {name}; it takes {takes}"),
            ));
        }
    }
    if let Some(k) = k {
        return Ok(k);
    }
    let wheel = wheel.unwrap_or_default();
    let wheel = Wheel::from_name(wheel).ok_or_else(|| {
        inject_err(
            "wheel",
            format!("{wheel:?}: allowed are \"left\", \"right\""),
        )
    })?;
    Ok(match counts {
        Some(counts) => FaultKind::EncoderJump { wheel, counts },
        None => FaultKind::EncoderUnplugged { wheel },
    })
}

/// Ground truth as a dict of numpy arrays (the shape `VirtualRobot.truth()` documents).
fn truth_dict<'py>(
    py: Python<'py>,
    t: &Truth,
    released_at: Option<u64>,
    fallen_at: Option<u64>,
) -> PyResult<Bound<'py, PyDict>> {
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
        "yaw",
        t.yaw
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
    d.set_item("released_at", released_at)?;
    d.set_item("fallen_at", fallen_at)?;
    Ok(d)
}

fn events_list<'py>(py: Python<'py>, events: &[Event]) -> PyResult<Vec<Bound<'py, PyDict>>> {
    events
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

/// The robot and its CAN transceiver; lent to a [`RealtimeRunner`] while it runs.
struct Parts {
    robot: Robot,
    can: CanAdapter,
}

fn lent() -> PyErr {
    PyRuntimeError::new_err(
        "the virtual robot is running in a RealtimeRunner: stop() the runner first",
    )
}

/// The virtual robot: firmware-bridge on simulated peripherals over the SIL plant.
#[pyclass(module = "twmr._core", unsendable)]
pub struct VirtualRobot {
    parts: Option<Parts>,
}

impl VirtualRobot {
    fn parts(&self) -> PyResult<&Parts> {
        self.parts.as_ref().ok_or_else(lent)
    }
    fn parts_mut(&mut self) -> PyResult<&mut Parts> {
        self.parts.as_mut().ok_or_else(lent)
    }
    fn robot(&self) -> PyResult<&Robot> {
        Ok(&self.parts()?.robot)
    }
}

#[pymethods]
impl VirtualRobot {
    #[new]
    #[pyo3(signature = (scenario_json, failsafe = "balance", watchdog_ticks = 50, hold_until_armed = true, can_base_id = 0x100, can_fd = false, lockstep = true, on_stand = false, describe = true))]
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
        describe: bool,
    ) -> PyResult<Self> {
        let sc = Scenario::from_json(scenario_json).map_err(to_py)?;
        let opts = VirtualRobotOptions {
            failsafe: failsafe_mode(failsafe)?,
            watchdog_ticks,
            hold_until_armed,
            lockstep,
            on_stand,
            describe,
        };
        Ok(Self {
            parts: Some(Parts {
                robot: Robot::new(&sc, opts).map_err(vr_err)?,
                can: CanAdapter::new(can_base_id, can_fd)
                    .map_err(|e| proto_err("CAN base id", e))?,
            }),
        })
    }

    /// One MCU tick over the serial protocol: host bytes in, MCU bytes out.
    fn tick<'py>(&mut self, py: Python<'py>, rx: &[u8]) -> PyResult<Bound<'py, PyBytes>> {
        let mut tx = Vec::with_capacity(2 * MAX_FRAME_LEN);
        self.parts_mut()?.robot.tick(rx, &mut tx);
        Ok(PyBytes::new(py, &tx))
    }

    /// Lock-step: the host's bytes (any split), as a lock-step MCU takes them: each complete
    /// Command frame is one tick; every other frame is answered without one. Returns what the
    /// MCU sent.
    fn lockstep<'py>(&mut self, py: Python<'py>, rx: &[u8]) -> PyResult<Bound<'py, PyBytes>> {
        let mut tx = Vec::with_capacity(2 * MAX_FRAME_LEN);
        self.parts_mut()?.robot.lockstep(rx, &mut tx);
        Ok(PyBytes::new(py, &tx))
    }

    /// Lock-step over CAN: each host frame in order; a Command frame is one tick, every other
    /// frame is answered without one. Returns the MCU's frames (`(id, data, is_fd)`).
    fn lockstep_can(&mut self, rx: Vec<PyCanFrame>) -> PyResult<Vec<PyCanFrame>> {
        let frames: Vec<_> = rx.iter().filter_map(|f| from_py_frame(f).ok()).collect();
        let mut tx = Vec::new();
        let p = self.parts_mut()?;
        p.can.lockstep(&mut p.robot, &frames, &mut tx);
        Ok(tx.iter().map(to_py_frame).collect())
    }

    /// One MCU tick over CAN: host frames in, MCU frames out (`(id, data, is_fd)`).
    /// The CAN transceiver is modelled as a bridge to the firmware's frame endpoint.
    fn tick_can(&mut self, rx: Vec<PyCanFrame>) -> PyResult<Vec<PyCanFrame>> {
        // Frames that are not legal CAN frames never reach the bus side.
        let frames: Vec<_> = rx.iter().filter_map(|f| from_py_frame(f).ok()).collect();
        let mut tx = Vec::new();
        let p = self.parts_mut()?;
        p.can.tick(&mut p.robot, &frames, &mut tx);
        Ok(tx.iter().map(to_py_frame).collect())
    }

    /// Control period [s].
    #[getter]
    fn period_s(&self) -> PyResult<f64> {
        Ok(self.robot()?.period_s())
    }

    /// Ticks run so far.
    #[getter]
    fn ticks(&self) -> PyResult<u64> {
        Ok(self.robot()?.ticks())
    }

    /// Each wheel's true angle relative to the body `(left, right)` [rad], positive forward.
    #[getter]
    fn wheel_angles(&self) -> PyResult<(f64, f64)> {
        let [l, r] = self.robot()?.wheel_angles_rad();
        Ok((l, r))
    }

    /// Tick at which the robot was first armed and released.
    #[getter]
    fn released_at(&self) -> PyResult<Option<u64>> {
        Ok(self.robot()?.released_at())
    }

    /// Tick at which the body hit the ground.
    #[getter]
    fn fallen_at(&self) -> PyResult<Option<u64>> {
        Ok(self.robot()?.fallen_at())
    }

    /// Firmware status bits now.
    #[getter]
    fn status(&self) -> PyResult<u16> {
        Ok(self.robot()?.firmware().status())
    }

    /// Latched fault bits now.
    #[getter]
    fn faults(&self) -> PyResult<u16> {
        Ok(self.robot()?.firmware().faults())
    }

    /// Schedule a fault on the robot's peripherals or clock from tick `at_tick` (see
    /// `_core.pyi` and `ismc_vrobot::inject`). Raises ConfigError naming the parameter.
    #[pyo3(signature = (kind, at_tick, duration_ticks = None, *, volts = None, delay_s = None, wheel = None, counts = None))]
    #[allow(clippy::too_many_arguments)]
    fn inject(
        &mut self,
        kind: &str,
        at_tick: u64,
        duration_ticks: Option<u64>,
        volts: Option<f64>,
        delay_s: Option<f64>,
        wheel: Option<&str>,
        counts: Option<i32>,
    ) -> PyResult<()> {
        let kind = fault_kind(kind, volts, delay_s, wheel, counts)?;
        let inj = Injection {
            kind,
            at_tick,
            duration_ticks,
        };
        self.parts_mut()?
            .robot
            .inject(inj)
            .map_err(|e| inject_err(e.key, e.message))
    }

    /// Ground truth so far: tick, time_s, states (n, 4), yaw (n, 4), duty (n, 2), status, faults.
    fn truth<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let r = self.robot()?;
        truth_dict(py, r.truth(), r.released_at(), r.fallen_at())
    }

    /// Status/fault changes: `[{"tick", "status", "faults"}, ...]`.
    fn events<'py>(&self, py: Python<'py>) -> PyResult<Vec<Bound<'py, PyDict>>> {
        events_list(py, self.robot()?.events())
    }
}

fn os_err(what: &str, e: std::io::Error) -> PyErr {
    PyOSError::new_err((e.raw_os_error().unwrap_or(0), format!("{what}: {e}")))
}

/// A real-time runner (`ismc_vrobot::realtime`): a Rust thread that ticks a virtual robot on
/// the wall clock and serves it on a pty master, without the GIL.
#[pyclass(module = "twmr._core", unsendable)]
pub struct RealtimeRunner {
    runner: Option<rt::RealtimeRunner>,
    robot: Py<VirtualRobot>,
    /// The transceiver, kept here while a serial runner has the robot.
    can: Option<CanAdapter>,
    result: Option<Py<PyDict>>,
}

#[pymethods]
impl RealtimeRunner {
    #[new]
    #[pyo3(signature = (robot, master_fd, follower_fd = None, link = "serial", max_ticks = None, spin_margin_s = 200e-6, window = 100_000, rt_priority = None, lock_memory = false, fd_capable = true))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        robot: Bound<'_, VirtualRobot>,
        master_fd: i32,
        follower_fd: Option<i32>,
        link: &str,
        max_ticks: Option<u64>,
        spin_margin_s: f64,
        window: usize,
        rt_priority: Option<i32>,
        lock_memory: bool,
        fd_capable: bool,
    ) -> PyResult<Self> {
        if link != "serial" && link != "slcan" {
            return Err(PyValueError::new_err(format!(
                "link {link:?}: allowed are serial, slcan"
            )));
        }
        if !(spin_margin_s.is_finite() && (0.0..=1.0).contains(&spin_margin_s)) {
            return Err(PyValueError::new_err(format!(
                "spin_margin_s = {spin_margin_s}: must be within 0 ..= 1 s"
            )));
        }
        if window == 0 {
            return Err(PyValueError::new_err("window must be >= 1"));
        }
        if let Some(p) = rt_priority {
            if !(1..=99).contains(&p) {
                return Err(PyValueError::new_err(format!(
                    "rt_priority = {p}: must be a SCHED_FIFO priority within 1 ..= 99"
                )));
            }
        }
        // the runner's own fds: the pty stays open for it whatever the caller closes
        let master = dup_fd(master_fd).map_err(|e| os_err("master_fd", e))?;
        let follower = follower_fd
            .map(dup_fd)
            .transpose()
            .map_err(|e| os_err("follower_fd", e))?;
        let Parts { robot: inner, can } = robot.borrow_mut().parts.take().ok_or_else(lent)?;
        let (link, kept) = if link == "slcan" {
            let link = rt::RealtimeLink::Slcan {
                can: Box::new(can),
                fd_capable,
            };
            (link, None)
        } else {
            (rt::RealtimeLink::Serial, Some(can))
        };
        let opts = rt::RealtimeOptions {
            spin_margin_ns: (spin_margin_s * 1e9).round() as i64,
            window,
            max_ticks,
            rt_priority,
            lock_memory,
        };
        // start() fails only on fcntl of the fd just duplicated or when the OS refuses a
        // thread; the robot is then dropped with the error and this VirtualRobot stays unusable
        let runner = rt::RealtimeRunner::start(inner, link, master, follower, opts)
            .map_err(|e| os_err("starting the real-time runner", e))?;
        Ok(Self {
            runner: Some(runner),
            robot: robot.unbind(),
            can: kept,
            result: None,
        })
    }

    /// Wait up to `timeout_s` [s] for the runner to end by itself (``max_ticks`` reached, or an
    /// I/O error), with the GIL released; True if it has ended (or was stopped).
    fn wait(&self, py: Python<'_>, timeout_s: f64) -> bool {
        match &self.runner {
            None => true,
            Some(r) => {
                let t = Duration::from_secs_f64(timeout_s.clamp(0.0, 1e6));
                py.detach(|| r.wait_timeout(t))
            }
        }
    }

    /// Whether the runner's loop has ended.
    #[getter]
    fn finished(&self) -> bool {
        self.runner.as_ref().is_none_or(|r| r.is_finished())
    }

    /// Stop the thread (if it still runs), hand the robot back to its `VirtualRobot`, and
    /// return the run's counters (the same dict on every call).
    fn stop(&mut self, py: Python<'_>) -> PyResult<Py<PyDict>> {
        if let Some(d) = &self.result {
            return Ok(d.clone_ref(py));
        }
        let runner = self.runner.take().ok_or_else(lent)?;
        let out = py.detach(move || runner.finish());
        let can = match out.can {
            Some(c) => *c,
            None => self.can.take().ok_or_else(lent)?,
        };
        self.robot.borrow_mut(py).parts = Some(Parts {
            robot: out.robot,
            can,
        });
        let st = out.stats;
        let d = PyDict::new(py);
        let (reason, error) = match out.reason {
            rt::StopReason::Stopped => ("stopped", None),
            rt::StopReason::MaxTicks => ("max_ticks", None),
            rt::StopReason::Error(m) => ("error", Some(m)),
        };
        d.set_item("reason", reason)?;
        d.set_item("error", error)?;
        d.set_item("count", st.count)?;
        d.set_item("missed", st.missed)?;
        d.set_item("missed_per_1e5", st.missed_per_1e5())?;
        d.set_item("lateness_p50_s", st.lateness_p50_ns / 1e9)?;
        d.set_item("lateness_p99_s", st.lateness_p99_ns / 1e9)?;
        d.set_item("lateness_max_s", st.lateness_max_ns / 1e9)?;
        d.set_item("sched", out.sched)?;
        d.set_item("bytes_in", out.io.bytes_in)?;
        d.set_item("bytes_out", out.io.bytes_out)?;
        d.set_item("dropped_bytes", out.io.dropped_bytes)?;
        d.set_item("flushes", out.io.flushes)?;
        match out.slcan {
            None => d.set_item("slcan", py.None())?,
            Some(s) => {
                let sd = PyDict::new(py);
                sd.set_item("frames_from_host", s.frames_from_host)?;
                sd.set_item("frames_to_host", s.frames_to_host)?;
                sd.set_item("refused_from_host", s.refused_from_host)?;
                sd.set_item("refused_to_host", s.refused_to_host)?;
                sd.set_item("bad_lines", s.bad_lines)?;
                d.set_item("slcan", sd)?;
            }
        }
        let d = d.unbind();
        self.result = Some(d.clone_ref(py));
        Ok(d)
    }
}

/// The plant side of a processor-in-the-loop robot: the virtual robot's plant, sensors and
/// motors, served to the firmware on an emulated MCU over the PIL link
/// (`firmware_bridge::pil`).
#[pyclass(module = "twmr._core", unsendable)]
pub struct PilPlant {
    inner: Plant,
}

#[pymethods]
impl PilPlant {
    #[new]
    #[pyo3(signature = (scenario_json, failsafe = "balance", watchdog_ticks = 50, hold_until_armed = true))]
    fn new(
        scenario_json: &str,
        failsafe: &str,
        watchdog_ticks: u32,
        hold_until_armed: bool,
    ) -> PyResult<Self> {
        let sc = Scenario::from_json(scenario_json).map_err(to_py)?;
        let opts = VirtualRobotOptions {
            failsafe: failsafe_mode(failsafe)?,
            watchdog_ticks,
            hold_until_armed,
            lockstep: true,
            on_stand: false,
            describe: true,
        };
        Ok(Self {
            inner: Plant::new(&sc, opts).map_err(vr_err)?,
        })
    }

    /// Bytes from the MCU's PIL link in, the plant's answers out. Raises RuntimeError when the
    /// MCU refused its configuration, panicked, sent a bad frame or runs another link version.
    fn feed<'py>(&mut self, py: Python<'py>, rx: &[u8]) -> PyResult<Bound<'py, PyBytes>> {
        let mut tx = Vec::new();
        self.inner
            .feed(rx, &mut tx)
            .map_err(|e| PyRuntimeError::new_err(e.to_string()))?;
        Ok(PyBytes::new(py, &tx))
    }

    /// A probe for the MCU (it answers with one 0x00 on its protocol UART); empty unless the
    /// phase is "ready".
    fn probe<'py>(&self, py: Python<'py>) -> Bound<'py, PyBytes> {
        let mut tx = Vec::new();
        self.inner.probe(&mut tx);
        PyBytes::new(py, &tx)
    }

    /// Start the ticks: the bytes to send (Go and tick 0's sample). Raises RuntimeError unless
    /// the phase is "ready".
    fn go<'py>(&mut self, py: Python<'py>) -> PyResult<Bound<'py, PyBytes>> {
        let mut tx = Vec::new();
        if !self.inner.go(&mut tx) {
            return Err(PyRuntimeError::new_err(format!(
                "the PIL plant cannot start in phase {:?}",
                phase_name(self.inner.phase())
            )));
        }
        Ok(PyBytes::new(py, &tx))
    }

    /// Probes the MCU has answered (each after writing its 0x00 to the UART).
    #[getter]
    fn probes_answered(&self) -> u32 {
        self.inner.probes_answered()
    }

    /// "boot", "configuring", "ready" or "running".
    #[getter]
    fn phase(&self) -> &'static str {
        phase_name(self.inner.phase())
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

    /// The firmware's status bits after its last tick.
    #[getter]
    fn status(&self) -> u16 {
        self.inner.status()
    }

    /// The firmware's latched fault bits after its last tick.
    #[getter]
    fn faults(&self) -> u16 {
        self.inner.faults()
    }

    /// Ground truth so far, as `VirtualRobot.truth()`.
    fn truth<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let p = &self.inner;
        truth_dict(py, p.truth(), p.released_at(), p.fallen_at())
    }

    /// Status/fault changes, as `VirtualRobot.events()`.
    fn events<'py>(&self, py: Python<'py>) -> PyResult<Vec<Bound<'py, PyDict>>> {
        events_list(py, self.inner.events())
    }
}

fn phase_name(p: PilPhase) -> &'static str {
    match p {
        PilPhase::Boot => "boot",
        PilPhase::Configuring => "configuring",
        PilPhase::Ready => "ready",
        PilPhase::Running => "running",
    }
}

/// Add the virtual robot, its real-time runner and the PIL plant to the module.
pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<VirtualRobot>()?;
    m.add_class::<RealtimeRunner>()?;
    m.add_class::<PilPlant>()?;
    Ok(())
}

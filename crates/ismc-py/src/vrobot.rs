//! The virtual robot of `ismc-vrobot` for Python, on the serial and the CAN byte paths.

use ismc_proto::{FailsafeMode, MAX_FRAME_LEN};
use ismc_sim::{Scenario, ScenarioError};
use ismc_vrobot::{
    CanAdapter, Event, PilPhase, PilPlant as Plant, Truth, VirtualRobot as Robot,
    VirtualRobotError, VirtualRobotOptions,
};
use numpy::{IntoPyArray, PyArrayMethods};
use pyo3::exceptions::{PyRuntimeError, PyValueError};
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

/// The virtual robot: firmware-bridge on simulated peripherals over the SIL plant.
#[pyclass(module = "twmr._core", unsendable)]
pub struct VirtualRobot {
    inner: Robot,
    can: CanAdapter,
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
        let opts = VirtualRobotOptions {
            failsafe: failsafe_mode(failsafe)?,
            watchdog_ticks,
            hold_until_armed,
            lockstep,
            on_stand,
        };
        Ok(Self {
            inner: Robot::new(&sc, opts).map_err(vr_err)?,
            can: CanAdapter::new(can_base_id, can_fd).map_err(|e| proto_err("CAN base id", e))?,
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
        // Frames that are not legal CAN frames never reach the bus side.
        let frames: Vec<_> = rx.iter().filter_map(|f| from_py_frame(f).ok()).collect();
        let mut tx = Vec::new();
        self.can.tick(&mut self.inner, &frames, &mut tx);
        Ok(tx.iter().map(to_py_frame).collect())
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
        let r = &self.inner;
        truth_dict(py, r.truth(), r.released_at(), r.fallen_at())
    }

    /// Status/fault changes: `[{"tick", "status", "faults"}, ...]`.
    fn events<'py>(&self, py: Python<'py>) -> PyResult<Vec<Bound<'py, PyDict>>> {
        events_list(py, self.inner.events())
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

/// Add the virtual robot and the PIL plant to the module.
pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<VirtualRobot>()?;
    m.add_class::<PilPlant>()?;
    Ok(())
}

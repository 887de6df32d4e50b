//! The virtual robot of `ismc-vrobot` for Python, on the serial and the CAN byte paths.

use ismc_proto::{FailsafeMode, MAX_FRAME_LEN};
use ismc_sim::{Scenario, ScenarioError};
use ismc_vrobot::{CanAdapter, VirtualRobot as Robot, VirtualRobotError, VirtualRobotOptions};
use numpy::{IntoPyArray, PyArrayMethods};
use pyo3::exceptions::PyValueError;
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
        let failsafe = FailsafeMode::from_name(failsafe).ok_or_else(|| {
            let allowed: Vec<String> = FailsafeMode::ALL
                .iter()
                .map(|m| format!("{:?}", m.name()))
                .collect();
            PyValueError::new_err(format!(
                "failsafe {failsafe:?}: allowed are {}",
                allowed.join(", ")
            ))
        })?;
        let opts = VirtualRobotOptions {
            failsafe,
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

/// Add the virtual robot to the module.
pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<VirtualRobot>()?;
    Ok(())
}

//! The host-side balance loop of `ismc-core` for Python.

use ismc_core::{BalanceLoop, SensorSample};
use ismc_sim::Scenario;
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::proto::get;
use crate::to_py;

/// The host side of the balance loop: estimator, reference, controller, duty
/// mapping and safety from the core, fed with the MCU's sensor messages.
#[pyclass(module = "twmr._core")]
pub struct HostLoop {
    inner: BalanceLoop,
}

#[pymethods]
impl HostLoop {
    #[new]
    fn new(scenario_json: &str) -> PyResult<Self> {
        let sc = Scenario::from_json(scenario_json).map_err(to_py)?;
        let inner = BalanceLoop::new(&sc.loop_config())
            .map_err(|e| to_py(ismc_sim::config::map_loop(e)))?;
        Ok(Self { inner })
    }

    /// Add one still gyro sample (the pitch channel, rad/s) to the start-up calibration.
    fn calibrate(&mut self, gyro_pitch_rad_s: f64) {
        self.inner.calibration_sample(&SensorSample {
            gyro_rad_s: [0.0, gyro_pitch_rad_s, 0.0],
            ..SensorSample::default()
        });
    }

    /// Use the calibrated gyro bias; returns it [rad/s] (None without samples).
    fn finish_calibration(&mut self) -> Option<f64> {
        self.inner.finish_calibration()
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

/// Add the host loop to the module.
pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<HostLoop>()?;
    Ok(())
}

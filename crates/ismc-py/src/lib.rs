//! Python bindings for twmr (`twmr._core`): conversion and error mapping
//! only. Every operation is a plain Rust function in `ismc-core` or
//! `ismc-sim`; configuration crosses as JSON produced by `twmr` in Python.

use ismc_core::{ControllerConfig, DriveConfig, PhysicalParams};
use ismc_sim::{PlantConfig, PlantInput, Scenario, ScenarioError};
use numpy::{IntoPyArray, PyArray1, PyArray2, PyArrayMethods, PyReadonlyArray2};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::sync::PyOnceLock;
use pyo3::types::{PyDict, PyTuple, PyType};

/// Large freed blocks (a trace's columns) are kept for the next run of the same size: a new
/// trace then writes memory already faulted in (`ismc_sim::warm`).
#[global_allocator]
static ALLOC: ismc_sim::warm::KeepWarm = ismc_sim::warm::KeepWarm::new();

mod host;
mod host_loop;
mod proto;
mod vrobot;

/// `twmr._core.ConfigError`, made once: a class deriving from both `twmr.TwmrError` (the root
/// of every twmr exception, a plain Python class in `twmr.errors`, which imports nothing of
/// this extension) and `ValueError`. `create_exception!` could give it one base only.
static CONFIG_ERROR: PyOnceLock<Py<PyType>> = PyOnceLock::new();

const CONFIG_ERROR_DOC: &str = "A configuration was refused; args are (key, message). A \
    twmr.TwmrError and a ValueError.";

fn config_error(py: Python<'_>) -> PyResult<&Bound<'_, PyType>> {
    CONFIG_ERROR
        .get_or_try_init(py, || {
            let root = py.import("twmr.errors")?.getattr("TwmrError")?;
            let bases = PyTuple::new(py, [root, py.get_type::<PyValueError>().into_any()])?;
            let namespace = PyDict::new(py);
            namespace.set_item("__module__", "twmr._core")?;
            namespace.set_item("__doc__", CONFIG_ERROR_DOC)?;
            let cls = py
                .get_type::<PyType>()
                .call1(("ConfigError", bases, namespace))?;
            Ok(cls.cast_into::<PyType>()?.unbind())
        })
        .map(|t| t.bind(py))
}

/// The one place where Rust errors become Python exceptions.
fn to_py(e: ScenarioError) -> PyErr {
    Python::attach(|py| match config_error(py) {
        Ok(cls) => PyErr::from_type(cls.clone(), (e.key, e.message)),
        Err(err) => err,
    })
}

fn parse<T: serde::de::DeserializeOwned>(what: &str, json: &str) -> PyResult<T> {
    let de = &mut serde_json::Deserializer::from_str(json);
    serde_path_to_error::deserialize(de).map_err(|e| {
        let path = e.path().to_string();
        let key = if path == "." {
            what.to_string()
        } else {
            format!("{what}.{path}")
        };
        to_py(ScenarioError {
            key,
            message: e.inner().to_string(),
        })
    })
}

type Vec4 = (f64, f64, f64, f64);

/// The balance controller (LQR or ISMC) of `ismc-core`.
#[pyclass(module = "twmr._core")]
struct Controller {
    inner: ismc_core::Controller,
}

#[pymethods]
impl Controller {
    #[new]
    fn new(config_json: &str, model_json: &str, period_s: f64) -> PyResult<Self> {
        let cfg: ControllerConfig = parse("controller", config_json)?;
        let model: PhysicalParams = parse("model", model_json)?;
        model
            .validate()
            .map_err(|e| to_py(ismc_sim::config::map_field("model", &e)))?;
        let inner = ismc_core::Controller::new(cfg, &model.linearize(), period_s)
            .map_err(|e| to_py(ismc_sim::config::map_core("controller", e)))?;
        Ok(Self { inner })
    }

    #[pyo3(signature = (x, x_ref = None, gamma_c = 0.0))]
    fn step(&mut self, x: Vec4, x_ref: Option<Vec4>, gamma_c: f64) -> Vec4 {
        let r = x_ref.unwrap_or((0.0, 0.0, 0.0, 0.0));
        let o = self
            .inner
            .step(&[x.0, x.1, x.2, x.3], &[r.0, r.1, r.2, r.3], gamma_c);
        (o.u, o.u0, o.u1, o.sigma)
    }

    fn reset(&mut self) {
        self.inner.reset();
    }

    fn set_gains(&mut self, gains: Vec4) {
        self.inner.set_gains([gains.0, gains.1, gains.2, gains.3]);
    }

    #[getter]
    fn zoh_terms(&self) -> (Vec4, f64) {
        let (p, q) = self.inner.zoh_terms();
        ((p[0], p[1], p[2], p[3]), q)
    }
}

/// The SIL plant of `ismc-sim`, stepped one tick at a time.
#[pyclass(module = "twmr._core")]
struct Plant {
    inner: ismc_sim::Plant,
    time_s: f64,
}

#[pymethods]
impl Plant {
    #[new]
    fn new(config_json: &str) -> PyResult<Self> {
        let cfg: PlantConfig = parse("plant", config_json)?;
        let sc = Scenario {
            plant: cfg.clone(),
            ..Default::default()
        };
        sc.validate().map_err(to_py)?;
        Ok(Self {
            inner: ismc_sim::Plant::new(&cfg),
            time_s: 0.0,
        })
    }

    #[allow(clippy::too_many_arguments)]
    #[pyo3(signature = (u_nm, period_s, substeps = 1, yaw_nm = 0.0, emf_damping_nms_per_rad = 0.0, emf_damping_diff_nms_per_rad = 0.0))]
    fn step(
        &mut self,
        u_nm: f64,
        period_s: f64,
        substeps: u32,
        yaw_nm: f64,
        emf_damping_nms_per_rad: f64,
        emf_damping_diff_nms_per_rad: f64,
    ) -> PyResult<Vec4> {
        if !(period_s.is_finite() && period_s > 0.0) || substeps == 0 {
            return Err(to_py(ScenarioError {
                key: "period_s".into(),
                message: "period_s must be finite and > 0, substeps >= 1".into(),
            }));
        }
        let input = PlantInput {
            torque_nm: u_nm,
            emf_damping_nms_per_rad,
            yaw_torque_nm: yaw_nm,
            emf_damping_diff_nms_per_rad,
        };
        self.inner.advance(self.time_s, period_s, substeps, &input);
        self.time_s += period_s;
        Ok(self.state())
    }

    #[getter]
    fn state(&self) -> Vec4 {
        let s = self.inner.state;
        (s[0], s[1], s[2], s[3])
    }

    #[getter]
    fn full_state(&self) -> Vec<f64> {
        let mut v = self.inner.state.to_vec();
        v.extend_from_slice(&self.inner.yaw);
        v
    }

    #[getter]
    fn wheel_angles(&self) -> (f64, f64) {
        let w = self.inner.wheel_angles_rad();
        (w[0], w[1])
    }

    #[getter]
    fn time_s(&self) -> f64 {
        self.time_s
    }

    fn derivative(&self, u_nm: f64) -> Vec4 {
        let d = self.inner.rhs(
            self.time_s,
            &self.inner.state,
            &PlantInput {
                torque_nm: u_nm,
                ..PlantInput::default()
            },
        );
        (d[0], d[1], d[2], d[3])
    }
}

fn scenario(json: &str) -> PyResult<Scenario> {
    Scenario::from_json(json).map_err(to_py)
}

/// Ticks between two looks at Python while a run is detached from the GIL: pending signals
/// (Ctrl-C) and the progress callback.
const CHECK_EVERY_TICKS: usize = 4096;

/// The recorders of one `simulate` call: the kept ticks, a summary of every tick, and the
/// periodic return to Python for signals and progress.
struct Watched<'a> {
    kept: ismc_sim::Every<ismc_sim::Trace>,
    summary: ismc_sim::Summary,
    progress: Option<&'a Py<PyAny>>,
    n_ticks: usize,
    error: Option<PyErr>,
}

impl ismc_sim::Recorder for Watched<'_> {
    #[inline]
    fn record(&mut self, rec: &ismc_sim::TickRecord) {
        self.kept.record(rec);
        self.summary.record(rec);
    }

    #[inline]
    fn keep_going(&mut self, tick: usize) -> bool {
        if !(tick + 1).is_multiple_of(CHECK_EVERY_TICKS) {
            return true;
        }
        let progress = self.progress;
        let n = self.n_ticks;
        let res = Python::attach(|py| -> PyResult<()> {
            py.check_signals()?;
            if let Some(cb) = progress {
                cb.call1(py, (tick + 1, n))?;
            }
            Ok(())
        });
        match res {
            Ok(()) => true,
            Err(e) => {
                self.error = Some(e);
                false
            }
        }
    }
}

/// Run a whole scenario in Rust; returns a dict of numpy arrays (every `every`-th tick) and
/// the metrics over every tick. Every 4096 ticks the run looks at Python: a pending signal
/// (KeyboardInterrupt) or an exception from `progress(ticks_done, ticks_total)` stops it, and
/// is raised before any array is built.
#[pyfunction]
#[pyo3(signature = (scenario_json, every = 1, progress = None))]
fn simulate<'py>(
    py: Python<'py>,
    scenario_json: &str,
    every: usize,
    progress: Option<Py<PyAny>>,
) -> PyResult<Bound<'py, PyDict>> {
    if every == 0 {
        return Err(to_py(ScenarioError {
            key: "every".into(),
            message: "must be an integer >= 1 (keep one tick in every)".into(),
        }));
    }
    let sc = scenario(scenario_json)?;
    let n_ticks = sc.n_ticks();
    // numpy's array API is looked up (running Python code) on first use: do it now, so that a
    // Ctrl-C pending at the end of the run cannot make that look-up fail (it would panic)
    py.check_signals()?;
    drop(Vec::<f64>::new().into_pyarray(py));
    let mut rec = Watched {
        kept: ismc_sim::Every::new(
            every,
            ismc_sim::Trace::with_capacity(n_ticks.div_ceil(every)),
        ),
        summary: ismc_sim::Summary::default(),
        progress: progress.as_ref(),
        n_ticks,
        error: None,
    };
    py.detach(|| ismc_sim::run(&sc, &mut rec)).map_err(to_py)?;
    if let Some(e) = rec.error {
        return Err(e);
    }
    py.check_signals()?;
    if let Some(cb) = &progress {
        cb.call1(py, (n_ticks, n_ticks))?;
    }
    let s = rec.summary;
    let trace = rec.kept.inner;
    let n = trace.time.len();
    let d = PyDict::new(py);
    d.set_item("time", trace.time.into_pyarray(py))?;
    d.set_item(
        "states",
        trace
            .states
            .into_flattened()
            .into_pyarray(py)
            .reshape([n, 4])?,
    )?;
    d.set_item(
        "estimates",
        trace
            .estimates
            .into_flattened()
            .into_pyarray(py)
            .reshape([n, 4])?,
    )?;
    let v_ref: Vec<f64> = if trace.keep_yaw {
        trace.yaw.iter().map(|r| r.v_ref_mps).collect()
    } else {
        trace.x_ref.iter().map(|r| r[1]).collect()
    };
    d.set_item("v_ref", v_ref.into_pyarray(py))?;
    d.set_item(
        "x_ref",
        trace
            .x_ref
            .into_flattened()
            .into_pyarray(py)
            .reshape([n, 4])?,
    )?;
    d.set_item("u", trace.u.into_pyarray(py))?;
    d.set_item("u0", trace.u0.into_pyarray(py))?;
    d.set_item("u1", trace.u1.into_pyarray(py))?;
    d.set_item("sigma", trace.sigma.into_pyarray(py))?;
    d.set_item("gamma_c", trace.gamma_c.into_pyarray(py))?;
    d.set_item(
        "duty",
        trace
            .duty
            .into_flattened()
            .into_pyarray(py)
            .reshape([n, 2])?,
    )?;
    d.set_item("wheel_torque", trace.wheel_torque.into_pyarray(py))?;
    d.set_item("faults", trace.faults.into_pyarray(py))?;
    if trace.keep_yaw {
        let yaw = &trace.yaw;
        let col2 = |f: &dyn Fn(&ismc_sim::YawRecord) -> [f64; 2]| -> Vec<f64> {
            yaw.iter().flat_map(f).collect()
        };
        for (key, f) in [
            (
                "heading",
                (|r| r.heading) as fn(&ismc_sim::YawRecord) -> [f64; 2],
            ),
            ("world_xy", |r| r.world_xy),
            ("heading_estimate", |r| r.heading_estimate),
            ("heading_ref", |r| r.heading_ref),
            ("yaw_nm", |r| r.yaw_nm),
        ] {
            d.set_item(key, col2(&f).into_pyarray(py).reshape([n, 2])?)?;
        }
        let limited: Vec<bool> = yaw.iter().map(|r| r.yaw_limited).collect();
        d.set_item("yaw_limited", limited.into_pyarray(py))?;
    } else {
        // a planar run keeps no yaw side (Scenario::turns): its heading columns are all zero,
        // numpy's zeros (allocated lazily), so a long run costs no memory for them
        for key in [
            "heading",
            "world_xy",
            "heading_estimate",
            "heading_ref",
            "yaw_nm",
        ] {
            d.set_item(key, PyArray2::<f64>::zeros(py, [n, 2], false))?;
        }
        d.set_item("yaw_limited", PyArray1::<bool>::zeros(py, [n], false))?;
    }
    // exact whatever was kept: from the summary of every tick
    d.set_item("fallen_at_s", s.fallen_at_s)?;
    d.set_item("every", every)?;
    d.set_item("ticks", s.ticks)?;
    let m = PyDict::new(py);
    m.set_item("max_abs_u_nm", s.max_abs_u)?;
    m.set_item("max_abs_theta_rad", s.max_abs_theta)?;
    m.set_item("final_x_m", s.final_state[0])?;
    m.set_item("final_theta_rad", s.final_state[2])?;
    m.set_item(
        "final_position_error_m",
        s.final_state[0] - s.final_x_ref[0],
    )?;
    m.set_item("u_total_variation_nm", s.u_total_variation)?;
    m.set_item("switching_frequency_hz", s.switching_frequency_hz())?;
    m.set_item("fallen", if s.fallen { 1.0 } else { 0.0 })?;
    d.set_item("metrics", m)?;
    Ok(d)
}

/// Run many scenarios in Rust; returns a dict of numpy arrays, one row each. Each row is bit
/// for bit the summary of that scenario run alone (`ismc_sim::simulate_many`): robots the
/// vectorised lanes take run `ismc_sim::LANES` at a time, the others alone; all over a pool
/// of `threads` threads (0: one per CPU).
#[pyfunction]
#[pyo3(signature = (scenario_jsons, threads = 1, vectorise = true))]
fn simulate_batch<'py>(
    py: Python<'py>,
    scenario_jsons: Vec<String>,
    threads: usize,
    vectorise: bool,
) -> PyResult<Bound<'py, PyDict>> {
    check_threads(threads)?;
    let opts = ismc_sim::BatchOptions {
        threads,
        vectorise,
        avx2: true,
    };
    let out = py
        .detach(|| ismc_sim::simulate_many_json(&scenario_jsons, &opts))
        .map_err(batch_err)?;
    batch_dict(py, &out)
}

/// The numpy columns of a batch's summaries (what `simulate_batch` returns).
fn batch_dict<'py>(py: Python<'py>, out: &ismc_sim::BatchOutput) -> PyResult<Bound<'py, PyDict>> {
    let sums = &out.summaries;
    let n = sums.len();
    let d = PyDict::new(py);
    let fs: Vec<f64> = sums.iter().flat_map(|s| s.final_state).collect();
    d.set_item("final_state", fs.into_pyarray(py).reshape([n, 4])?)?;
    let fr: Vec<f64> = sums.iter().flat_map(|s| s.final_x_ref).collect();
    d.set_item("final_x_ref", fr.into_pyarray(py).reshape([n, 4])?)?;
    let col = |f: &dyn Fn(&ismc_sim::Summary) -> f64| -> Vec<f64> { sums.iter().map(f).collect() };
    d.set_item("max_abs_theta", col(&|s| s.max_abs_theta).into_pyarray(py))?;
    d.set_item("max_abs_u", col(&|s| s.max_abs_u).into_pyarray(py))?;
    d.set_item("mse_position", col(&|s| s.mse_position).into_pyarray(py))?;
    d.set_item("ticks", col(&|s| s.ticks as f64).into_pyarray(py))?;
    d.set_item(
        "u_total_variation",
        col(&|s| s.u_total_variation).into_pyarray(py),
    )?;
    d.set_item(
        "switching_frequency_hz",
        col(&|s| s.switching_frequency_hz()).into_pyarray(py),
    )?;
    d.set_item(
        "fallen_at_s",
        col(&|s| s.fallen_at_s.unwrap_or(f64::NAN)).into_pyarray(py),
    )?;
    let faults: Vec<u16> = sums.iter().map(|s| s.faults).collect();
    d.set_item("faults", faults.into_pyarray(py))?;
    let fallen: Vec<bool> = sums.iter().map(|s| s.fallen).collect();
    d.set_item("fallen", PyArray1::from_vec(py, fallen))?;
    d.set_item("vectorised", PyArray1::from_slice(py, &out.vectorised))?;
    Ok(d)
}

/// Name the robot behind a batch error (`[i].key`), except the batch's own keys.
fn batch_err((i, e): (usize, ScenarioError)) -> PyErr {
    to_py(ScenarioError {
        key: if e.key == "threads" {
            e.key
        } else {
            format!("[{i}].{}", e.key)
        },
        message: e.message,
    })
}

fn check_threads(threads: usize) -> PyResult<()> {
    if threads > 1024 {
        return Err(to_py(ScenarioError {
            key: "threads".into(),
            message: format!("must be in 0..=1024 (0: one per CPU), got {threads}"),
        }));
    }
    Ok(())
}

/// `simulate_batch` of copies of one scenario, robot `i` with `keys[j]` set to
/// `values[i, j]`: the same rows, bit for bit, as `simulate_batch` of the JSON texts with those
/// numbers, without a text to copy and parse per robot. `keys` name numbers of the scenario
/// as its errors do (`plant.initial_state[2]`; `ismc_sim::OverrideKey` lists them); `values`
/// is `(robots, len(keys))`, finite.
#[pyfunction]
#[pyo3(signature = (base_json, keys, values, threads = 1, vectorise = true))]
fn simulate_batch_overrides<'py>(
    py: Python<'py>,
    base_json: &str,
    keys: Vec<String>,
    values: PyReadonlyArray2<'py, f64>,
    threads: usize,
    vectorise: bool,
) -> PyResult<Bound<'py, PyDict>> {
    check_threads(threads)?;
    let base = scenario(base_json)?;
    let mut parsed: Vec<ismc_sim::OverrideKey> = Vec::with_capacity(keys.len());
    for (j, k) in keys.iter().enumerate() {
        let key = ismc_sim::OverrideKey::parse(k).map_err(|e| {
            to_py(ScenarioError {
                key: format!("keys[{j}]"),
                message: format!("{:?} {}", e.key, e.message),
            })
        })?;
        if parsed.iter().any(|p| p.name() == key.name()) {
            return Err(to_py(ScenarioError {
                key: format!("keys[{j}]"),
                message: format!("{k:?} is given twice; give each key once"),
            }));
        }
        parsed.push(key);
    }
    let v = values.as_array();
    let (robots, cols) = v.dim();
    if cols != keys.len() {
        return Err(to_py(ScenarioError {
            key: "values".into(),
            message: format!(
                "must have one column per key ({}), got shape ({robots}, {cols})",
                keys.len()
            ),
        }));
    }
    let flat: Vec<f64> = v.iter().copied().collect();
    let opts = ismc_sim::BatchOptions {
        threads,
        vectorise,
        avx2: true,
    };
    let out = py
        .detach(|| ismc_sim::simulate_many_overrides(&base, &parsed, &flat, robots, &opts))
        .map_err(batch_err)?;
    batch_dict(py, &out)
}

/// Validate a scenario and return it normalised (all defaults filled in) as JSON.
/// The core's defaults, as JSON: `{"model", "controller", "drive", "estimator", "safety",
/// "reference", "yaw"}`, each the `Default` of its `ismc-core` type. They are the one home of these
/// values; Python reads them from here.
#[pyfunction]
fn core_defaults() -> String {
    serde_json::json!({
        "model": PhysicalParams::default(),
        "controller": ControllerConfig::default(),
        "drive": ismc_core::DriveConfig::default(),
        "estimator": ismc_core::EstimatorConfig::default(),
        "safety": ismc_core::SafetyConfig::default(),
        "reference": ismc_core::ReferenceConfig::default(),
        "yaw": ismc_core::YawConfig::default(),
    })
    .to_string()
}

#[pyfunction]
fn normalize_scenario(scenario_json: &str) -> PyResult<String> {
    Ok(scenario(scenario_json)?.to_json())
}

/// `(A0, g0)` of the core's linearisation, as nested tuples.
#[pyfunction]
fn linearize(model_json: &str) -> PyResult<(Vec<Vec<f64>>, Vec<f64>)> {
    let m: PhysicalParams = parse("model", model_json)?;
    let l = m.linearize();
    Ok((l.a0.iter().map(|r| r.to_vec()).collect(), l.g0.to_vec()))
}

/// `(Phi, Gamma)` of the core's exact ZOH discretisation.
#[pyfunction]
fn discretize(model_json: &str, period_s: f64) -> PyResult<(Vec<Vec<f64>>, Vec<f64>)> {
    let m: PhysicalParams = parse("model", model_json)?;
    let d = m.linearize().discretize(period_s);
    Ok((d.phi.iter().map(|r| r.to_vec()).collect(), d.gamma.to_vec()))
}

/// Map a torque to PWM duty with the core's drive mapping; returns a dict.
#[pyfunction]
#[pyo3(signature = (drive_json, u_nm, yaw_nm = 0.0, wheel_speed_rad_s = (0.0, 0.0), battery_v = 12.0))]
fn torque_to_duty<'py>(
    py: Python<'py>,
    drive_json: &str,
    u_nm: f64,
    yaw_nm: f64,
    wheel_speed_rad_s: (f64, f64),
    battery_v: f64,
) -> PyResult<Bound<'py, PyDict>> {
    let drive: DriveConfig = parse("drive", drive_json)?;
    let c = drive.torque_to_duty(
        u_nm,
        yaw_nm,
        [wheel_speed_rad_s.0, wheel_speed_rad_s.1],
        battery_v,
    );
    let d = PyDict::new(py);
    d.set_item("wheel_torque_nm", c.wheel_torque_nm.to_vec())?;
    d.set_item("voltage_v", c.voltage_v.to_vec())?;
    d.set_item("duty", c.duty.to_vec())?;
    d.set_item("counts", c.counts.to_vec())?;
    d.set_item("saturated", c.saturated)?;
    Ok(d)
}

/// The compiled core of twmr.
#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<Controller>()?;
    m.add_class::<Plant>()?;
    m.add_function(wrap_pyfunction!(simulate, m)?)?;
    m.add_function(wrap_pyfunction!(simulate_batch, m)?)?;
    m.add_function(wrap_pyfunction!(simulate_batch_overrides, m)?)?;
    m.add_function(wrap_pyfunction!(normalize_scenario, m)?)?;
    m.add_function(wrap_pyfunction!(core_defaults, m)?)?;
    // the core safety monitor's fault bits: {bit index: (name, sentence)}
    let core_faults: std::collections::BTreeMap<u32, (&str, &str)> =
        ismc_core::safety::fault::NAMES
            .into_iter()
            .map(|(name, bit)| {
                (
                    bit.trailing_zeros(),
                    (name, ismc_core::safety::describe(bit)),
                )
            })
            .collect();
    m.add("CORE_FAULT_BITS", core_faults)?;
    m.add_function(wrap_pyfunction!(linearize, m)?)?;
    m.add_function(wrap_pyfunction!(discretize, m)?)?;
    m.add_function(wrap_pyfunction!(torque_to_duty, m)?)?;
    m.add("ConfigError", config_error(m.py())?)?;
    proto::register(m)?;
    vrobot::register(m)?;
    host_loop::register(m)?;
    host::register(m)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}

//! The closed loop: sensors -> estimator -> reference -> controller -> drive
//! mapping -> safety -> (delay) -> actuator -> plant, once per tick.

use std::collections::VecDeque;

use crate::actuator::WheelDrive;
use crate::config::{map_loop, Push, Scenario, ScenarioError};
use crate::plant::{Plant, PlantInput, PSI, PSI_DOT, WORLD_X, WORLD_Y};
use crate::rng::Rng;
use ismc_core::BalanceLoop;

/// What happened in one tick, handed to a [`Recorder`].
#[derive(Debug, Clone, Copy, Default)]
pub struct TickRecord {
    /// Time at the start of the tick [s].
    pub time_s: f64,
    /// True state `[x, xdot, theta, thetadot]`.
    pub state: [f64; 4],
    /// The controller's state estimate.
    pub estimate: [f64; 4],
    /// Reference state.
    pub x_ref: [f64; 4],
    /// Total torque command [N m].
    pub u: f64,
    /// Nominal part [N m].
    pub u0: f64,
    /// Switching part [N m].
    pub u1: f64,
    /// Sliding variable.
    pub sigma: f64,
    /// Lean compensation [N m].
    pub gamma_c: f64,
    /// Commanded duty `[left, right]` (zero while faulted).
    pub duty: [f64; 2],
    /// Torque the drivetrain delivered at the start of the tick [N m].
    pub wheel_torque_nm: f64,
    /// Latched fault bits.
    pub faults: u16,
    /// True once the body lies on the ground.
    pub fallen: bool,
    /// The yaw degree of freedom this tick.
    pub yaw: YawRecord,
}

/// The heading side of a tick: the true yaw and world position, and the yaw loop's outputs.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct YawRecord {
    /// True heading `psi` [rad] and yaw rate [rad/s].
    pub heading: [f64; 2],
    /// True axle-centre position in the world `[X, Y]` [m].
    pub world_xy: [f64; 2],
    /// The loop's heading and yaw-rate estimate [rad, rad/s].
    pub heading_estimate: [f64; 2],
    /// Heading reference [rad] and yaw-rate reference [rad/s].
    pub heading_ref: [f64; 2],
    /// Speed reference [m/s] (`x_ref[1]`).
    pub v_ref_mps: f64,
    /// Yaw torque applied [N m] and demanded [N m].
    pub yaw_nm: [f64; 2],
    /// The yaw torque yielded to the pitch torque.
    pub yaw_limited: bool,
}

/// Receives every tick of a run.
pub trait Recorder {
    /// Called once per tick.
    fn record(&mut self, rec: &TickRecord);

    /// Asked after each tick has been recorded (`tick` counts from 0). Returning `false`
    /// stops the run there, before the plant advances; the recorder that said so knows why.
    /// The default never stops.
    #[inline]
    fn keep_going(&mut self, _tick: usize) -> bool {
        true
    }
}

/// Two recorders side by side (e.g. a decimated [`Trace`] and a [`Summary`] of every tick).
impl<A: Recorder, B: Recorder> Recorder for (A, B) {
    #[inline]
    fn record(&mut self, rec: &TickRecord) {
        self.0.record(rec);
        self.1.record(rec);
    }

    #[inline]
    fn keep_going(&mut self, tick: usize) -> bool {
        // both are asked, so each sees every tick
        let a = self.0.keep_going(tick);
        let b = self.1.keep_going(tick);
        a && b
    }
}

/// Hands only every `every`-th tick (ticks 0, `every`, 2 `every`, ...) to `inner`.
#[derive(Debug, Clone, Default)]
pub struct Every<R> {
    /// Keep one tick in this many (1 keeps all; 0 counts as 1).
    pub every: usize,
    /// The recorder that gets the kept ticks.
    pub inner: R,
    seen: usize,
}

impl<R> Every<R> {
    /// Keep every `every`-th tick in `inner`.
    pub fn new(every: usize, inner: R) -> Self {
        Self {
            every: every.max(1),
            inner,
            seen: 0,
        }
    }
}

impl<R: Recorder> Recorder for Every<R> {
    #[inline]
    fn record(&mut self, rec: &TickRecord) {
        if self.seen.is_multiple_of(self.every.max(1)) {
            self.inner.record(rec);
        }
        self.seen += 1;
    }

    #[inline]
    fn keep_going(&mut self, tick: usize) -> bool {
        self.inner.keep_going(tick)
    }
}

/// Columns of a whole run.
#[derive(Debug, Clone, Default)]
pub struct Trace {
    /// Tick times [s].
    pub time: Vec<f64>,
    /// True states, one row per tick.
    pub states: Vec<[f64; 4]>,
    /// Estimated states.
    pub estimates: Vec<[f64; 4]>,
    /// Reference states.
    pub x_ref: Vec<[f64; 4]>,
    /// Torque command [N m].
    pub u: Vec<f64>,
    /// Nominal part [N m].
    pub u0: Vec<f64>,
    /// Switching part [N m].
    pub u1: Vec<f64>,
    /// Sliding variable.
    pub sigma: Vec<f64>,
    /// Lean compensation [N m].
    pub gamma_c: Vec<f64>,
    /// Duty `[left, right]`.
    pub duty: Vec<[f64; 2]>,
    /// Delivered wheel torque [N m].
    pub wheel_torque: Vec<f64>,
    /// Fault bits.
    pub faults: Vec<u16>,
    /// Time the body hit the ground [s], if it did.
    pub fallen_at_s: Option<f64>,
    /// The yaw side of each tick (empty when [`Trace::keep_yaw`] is false).
    pub yaw: Vec<YawRecord>,
    /// Record [`TickRecord::yaw`] (true from [`Trace::with_capacity`]; a planar run may leave
    /// it out, [`Scenario::turns`], and save its 112 bytes a tick).
    pub keep_yaw: bool,
}

impl Trace {
    /// An empty trace with room for `n` ticks.
    pub fn with_capacity(n: usize) -> Self {
        Self {
            time: Vec::with_capacity(n),
            states: Vec::with_capacity(n),
            estimates: Vec::with_capacity(n),
            x_ref: Vec::with_capacity(n),
            u: Vec::with_capacity(n),
            u0: Vec::with_capacity(n),
            u1: Vec::with_capacity(n),
            sigma: Vec::with_capacity(n),
            gamma_c: Vec::with_capacity(n),
            duty: Vec::with_capacity(n),
            wheel_torque: Vec::with_capacity(n),
            faults: Vec::with_capacity(n),
            fallen_at_s: None,
            yaw: Vec::with_capacity(n),
            keep_yaw: true,
        }
    }

    /// An empty trace with room for `n` ticks of `sc`: the yaw side kept only when the
    /// scenario turns ([`Scenario::turns`]).
    pub fn for_scenario(sc: &Scenario, n: usize) -> Self {
        if sc.turns() {
            Self::with_capacity(n)
        } else {
            Self {
                yaw: Vec::new(),
                keep_yaw: false,
                ..Self::with_capacity(0)
            }
            .reserved(n)
        }
    }

    fn reserved(mut self, n: usize) -> Self {
        self.time.reserve(n);
        self.states.reserve(n);
        self.estimates.reserve(n);
        self.x_ref.reserve(n);
        self.u.reserve(n);
        self.u0.reserve(n);
        self.u1.reserve(n);
        self.sigma.reserve(n);
        self.gamma_c.reserve(n);
        self.duty.reserve(n);
        self.wheel_torque.reserve(n);
        self.faults.reserve(n);
        self
    }
}

impl Trace {
    /// Empty every column, keeping its memory, and make room for `n` ticks, with the yaw
    /// records kept or not (`keep_yaw`, as [`Trace::for_scenario`] decides it from
    /// [`Scenario::turns`]): a trace reused run after run ([`simulate_into`]) writes into
    /// memory it already has, where a new one pays the allocation and the first touch of each
    /// page (1.7 MB of columns for S1's 10 s: a third of the run's time on this VM).
    pub fn reset(&mut self, n: usize, keep_yaw: bool) {
        // every field by name, so that a new column cannot be forgotten here
        let Trace {
            time,
            states,
            estimates,
            x_ref,
            u,
            u0,
            u1,
            sigma,
            gamma_c,
            duty,
            wheel_torque,
            faults,
            fallen_at_s,
            yaw,
            keep_yaw: keep,
        } = self;
        for v in [time, u, u0, u1, sigma, gamma_c, wheel_torque] {
            v.clear();
            v.reserve(n);
        }
        for v in [states, estimates, x_ref] {
            v.clear();
            v.reserve(n);
        }
        duty.clear();
        duty.reserve(n);
        faults.clear();
        faults.reserve(n);
        yaw.clear();
        if keep_yaw {
            yaw.reserve(n);
        }
        *keep = keep_yaw;
        *fallen_at_s = None;
    }
}

impl Recorder for Trace {
    #[inline(always)]
    fn record(&mut self, r: &TickRecord) {
        self.time.push(r.time_s);
        self.states.push(r.state);
        self.estimates.push(r.estimate);
        self.x_ref.push(r.x_ref);
        self.u.push(r.u);
        self.u0.push(r.u0);
        self.u1.push(r.u1);
        self.sigma.push(r.sigma);
        self.gamma_c.push(r.gamma_c);
        self.duty.push(r.duty);
        self.wheel_torque.push(r.wheel_torque_nm);
        self.faults.push(r.faults);
        if self.keep_yaw {
            self.yaw.push(r.yaw);
        }
        if r.fallen && self.fallen_at_s.is_none() {
            self.fallen_at_s = Some(r.time_s);
        }
    }
}

/// A few numbers per run, over every tick: for batches, and beside a decimated [`Trace`] so
/// that its metrics stay exact.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Summary {
    /// State at the last tick.
    pub final_state: [f64; 4],
    /// Reference state at the last tick.
    pub final_x_ref: [f64; 4],
    /// Time of the first tick [s].
    pub first_time_s: f64,
    /// Time of the last tick [s].
    pub last_time_s: f64,
    /// Control total variation, the sum of |u[k+1] - u[k]| [N m].
    pub u_total_variation: f64,
    /// Sign changes of the switching part `u1`, zeros skipped.
    pub u1_sign_changes: u64,
    /// Time the body hit the ground [s], if it did.
    pub fallen_at_s: Option<f64>,
    /// Largest |theta| [rad].
    pub max_abs_theta: f64,
    /// Largest |u| [N m].
    pub max_abs_u: f64,
    /// Mean squared position error against the reference over the run [m^2].
    pub mse_position: f64,
    /// Faults latched at the end.
    pub faults: u16,
    /// Whether the body hit the ground.
    pub fallen: bool,
    /// Ticks run.
    pub ticks: u64,
    pub(crate) last_u: f64,
    pub(crate) last_u1_sign: i8,
}

impl Summary {
    /// Sign changes of `u1` per second of the run (0 for a run of one tick) [Hz].
    pub fn switching_frequency_hz(&self) -> f64 {
        let duration = self.last_time_s - self.first_time_s;
        if duration > 0.0 {
            self.u1_sign_changes as f64 / duration
        } else {
            0.0
        }
    }
}

impl Recorder for Summary {
    #[inline]
    fn record(&mut self, r: &TickRecord) {
        if self.ticks == 0 {
            self.first_time_s = r.time_s;
        } else {
            self.u_total_variation += (r.u - self.last_u).abs();
        }
        self.last_u = r.u;
        let sign: i8 = if r.u1 > 0.0 {
            1
        } else if r.u1 < 0.0 {
            -1
        } else {
            0
        };
        if sign != 0 {
            if self.last_u1_sign != 0 && sign != self.last_u1_sign {
                self.u1_sign_changes += 1;
            }
            self.last_u1_sign = sign;
        }
        self.last_time_s = r.time_s;
        self.final_state = r.state;
        self.final_x_ref = r.x_ref;
        if r.fallen && self.fallen_at_s.is_none() {
            self.fallen_at_s = Some(r.time_s);
        }
        self.max_abs_theta = self.max_abs_theta.max(r.state[2].abs());
        self.max_abs_u = self.max_abs_u.max(r.u.abs());
        let e = r.state[0] - r.x_ref[0];
        self.ticks += 1;
        self.mse_position += (e * e - self.mse_position) / self.ticks as f64;
        self.faults = r.faults;
        self.fallen |= r.fallen;
    }
}

/// Plays a setpoint script into the loop: from each row's time until the next row's, the row's
/// setpoint every tick; the last row once, at its time (then the script has ended and the
/// deadman acts). Shared by the runner and the virtual robot's drivers.
#[derive(Debug, Clone, Default)]
pub struct SetpointPlayer {
    rows: Vec<crate::config::Setpoint>,
    next: usize,
    last_sent: bool,
}

impl SetpointPlayer {
    /// A player for `rows` (in time order, as [`Scenario::validate`] checks).
    pub fn new(rows: &[crate::config::Setpoint]) -> Self {
        Self {
            rows: rows.to_vec(),
            next: 0,
            last_sent: false,
        }
    }

    /// The setpoint `(v [m/s], omega [rad/s])` to give the loop at time `t` [s], if any.
    #[inline]
    pub fn at(&mut self, t: f64) -> Option<(f64, f64)> {
        while self.next < self.rows.len() && self.rows[self.next].t_s <= t + 1e-12 {
            self.next += 1;
        }
        if self.next == 0 {
            return None;
        }
        let row = self.rows[self.next - 1];
        if self.next == self.rows.len() {
            if self.last_sent {
                return None;
            }
            self.last_sent = true;
        }
        Some((row.v_mps, row.omega_radps))
    }
}

/// The ideal torque actuator's input for the pitch torque `u` and yaw torque `yaw` [N m]:
/// each wheel's half, `(u -+ yaw) / 2`, times its `motor_constant_scale` (exactly `u` and `yaw`
/// when both scales are 1).
pub fn ideal_input(u: f64, yaw: f64, scale: [f64; 2]) -> PlantInput {
    if scale == [1.0, 1.0] {
        PlantInput {
            torque_nm: u,
            yaw_torque_nm: yaw,
            ..PlantInput::default()
        }
    } else {
        let l = scale[0] * (0.5 * (u - yaw));
        let r = scale[1] * (0.5 * (u + yaw));
        PlantInput {
            torque_nm: l + r,
            yaw_torque_nm: r - l,
            ..PlantInput::default()
        }
    }
}

/// The scenario's impulse pushes `(time_s, delta_xdot_mps)`, in time order: the single runner
/// and the batch apply them the same way.
pub(crate) fn sorted_impulses(sc: &Scenario) -> Vec<(f64, f64)> {
    let mut v: Vec<(f64, f64)> = sc
        .plant
        .pushes
        .iter()
        .filter_map(|p| match *p {
            Push::Impulse {
                time_s,
                delta_xdot_mps,
            } => Some((time_s, delta_xdot_mps)),
            Push::Force { .. } => None,
        })
        .collect();
    v.sort_by(|a, b| a.0.total_cmp(&b.0));
    v
}

/// Run one scenario, handing each tick to `rec`; stops early when
/// [`Recorder::keep_going`] says so.
///
/// On an x86-64 CPU with AVX2 the loop runs as code compiled for it (three-operand
/// instructions: fewer of them per tick), and elsewhere as the baseline code. The results are
/// the same bit for bit: both are the same IEEE operations in the same order, with no fused
/// multiply-add (Rust never contracts `a * b + c`, and FMA is not enabled). The tests hold the
/// two to each other ([`run_baseline`]).
pub fn run<R: Recorder>(sc: &Scenario, rec: &mut R) -> Result<(), ScenarioError> {
    #[cfg(target_arch = "x86_64")]
    if run_uses_avx2() {
        // SAFETY: `run_avx2` only requires the CPU to support AVX2, which was checked on the
        // line above; it is otherwise a safe function.
        #[allow(unsafe_code)]
        return unsafe { run_avx2(sc, rec) };
    }
    run_generic(sc, rec)
}

/// Whether [`run`] runs its AVX2 code on this CPU (for reports: the results are the same).
pub fn run_uses_avx2() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx2")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// [`run`] as the baseline code, whatever the CPU has (for the tests that hold the AVX2 code
/// to it, and for comparisons).
pub fn run_baseline<R: Recorder>(sc: &Scenario, rec: &mut R) -> Result<(), ScenarioError> {
    run_generic(sc, rec)
}

/// [`run_generic`] compiled with AVX2 enabled (no FMA, as [`run`] says).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn run_avx2<R: Recorder>(sc: &Scenario, rec: &mut R) -> Result<(), ScenarioError> {
    run_generic(sc, rec)
}

/// The body of [`run`], inlined into each of its two compilations.
#[inline(always)]
fn run_generic<R: Recorder>(sc: &Scenario, rec: &mut R) -> Result<(), ScenarioError> {
    sc.validate()?;
    let t_period = sc.period_s;
    let mut control = BalanceLoop::new(&sc.loop_config()).map_err(map_loop)?;
    let mut plant = Plant::new(&sc.plant);
    let mut rng = Rng::new(sc.seed);
    let impulses = sorted_impulses(sc);
    let mut next_impulse = 0usize;
    let mut script = SetpointPlayer::new(&sc.setpoints);

    let motors = crate::actuator::DcMotorModel::for_scenario(sc);
    let battery_v = motors.map_or(sc.drive.nominal_battery_v, |m| m.battery_v);
    let sensor_model = crate::sensors::SensorModel::for_scenario(sc);
    if let Some(sm) = &sensor_model {
        // the robot is held still at its initial pose while the gyro bias is measured
        for _ in 0..sc.calibration_ticks() {
            let s = sm.sample(
                &mut rng,
                &plant,
                0.0,
                &PlantInput::default(),
                battery_v,
                true,
            );
            control.calibration_sample(&s);
        }
        control.finish_calibration();
    }

    let mut queue: VecDeque<PlantInput> = VecDeque::with_capacity(sc.delay_ticks as usize + 1);
    for _ in 0..sc.delay_ticks {
        queue.push_back(PlantInput::default());
    }
    let mut applied = PlantInput::default();
    let mut fallen = false;
    let inv_res = 1.0 / sc.drive.pwm_resolution_counts as f64;
    let n = sc.n_ticks();
    for k in 0..n {
        let t = k as f64 * t_period;
        while next_impulse < impulses.len() && impulses[next_impulse].0 <= t + 1e-12 {
            if !fallen {
                plant.state[1] += impulses[next_impulse].1;
            }
            next_impulse += 1;
        }
        let truth = [
            plant.state[0],
            plant.state[1],
            plant.state[2],
            plant.state[3],
        ];
        if let Some((v, w)) = script.at(t) {
            // validated with the scenario: finite, within the limits, no yaw rate without yaw
            let _ = control.set_velocity(v, w, t);
        }
        let out = match &sensor_model {
            None if sc.yaw.enabled => {
                let y = &plant.yaw;
                let ws = ideal_wheel_speeds(sc, &truth, y[PSI_DOT]);
                control.step_state_heading(t, &truth, y[PSI], y[PSI_DOT], ws, battery_v)
            }
            None => {
                // without the yaw loop the robot may still turn (wheels of unequal radius,
                // an initial yaw rate): each wheel is given its own speed all the same
                let ws = ideal_wheel_speeds(sc, &truth, plant.yaw[PSI_DOT]);
                control.step_state(t, &truth, ws, battery_v)
            }
            Some(sm) => {
                let s = sm.sample(&mut rng, &plant, t, &applied, battery_v, false);
                control.step_measured(t, &s)
            }
        };
        let input = if out.faults != 0 {
            PlantInput::default()
        } else {
            match &motors {
                None => ideal_input(out.control.u, out.yaw_nm, sc.plant.motor_constant_scale),
                Some(m) => {
                    let [l, r] = out.command.counts;
                    m.input([
                        WheelDrive::Duty(l as f64 * inv_res),
                        WheelDrive::Duty(r as f64 * inv_res),
                    ])
                }
            }
        };
        applied = if sc.delay_ticks == 0 {
            // no delay: the queue would hand back what it was just given
            input
        } else {
            queue.push_back(input);
            queue.pop_front().unwrap_or_default()
        };
        rec.record(&TickRecord {
            time_s: t,
            state: truth,
            estimate: out.estimate,
            x_ref: out.reference.x_ref,
            u: out.control.u,
            u0: out.control.u0,
            u1: out.control.u1,
            sigma: out.control.sigma,
            gamma_c: out.reference.gamma_c,
            duty: out.duty,
            wheel_torque_nm: plant.wheel_torque(&plant.state, &applied),
            faults: out.faults,
            fallen,
            yaw: YawRecord {
                heading: [plant.yaw[PSI], plant.yaw[PSI_DOT]],
                world_xy: [plant.yaw[WORLD_X], plant.yaw[WORLD_Y]],
                heading_estimate: [out.heading_rad, out.yaw_rate_radps],
                heading_ref: [out.heading_ref_rad, out.omega_ref_radps],
                v_ref_mps: out.v_ref_mps,
                yaw_nm: [out.yaw_nm, out.yaw_demand_nm],
                yaw_limited: out.yaw_limited,
            },
        });
        if !rec.keep_going(k) {
            return Ok(());
        }
        if !fallen {
            plant.advance(t, t_period, sc.substeps, &applied);
            fallen = plant.check_fallen(sc.plant.fall_angle_rad);
        }
    }
    Ok(())
}

/// Each wheel's speed relative to the body `[left, right]` [rad/s] as ideal sensors give it
/// to the loop in a run of `sc`, from the true pitch state `truth` and yaw rate `psid` [rad/s]:
/// `(xd -+ (W/2) psid) / (r k_i) - thd` (`docs/ALGORITHMS.md` section 4.1). With equal wheels
/// and no yaw rate both are `xd / r - thd`, computed once; the general form gives the same
/// numbers there but for the sign of a zero (`-0 + 0` is `+0`).
#[inline(always)]
pub fn ideal_wheel_speeds(sc: &Scenario, truth: &[f64; 4], psid: f64) -> [f64; 2] {
    let r = sc.plant.params.wheel_radius_m;
    let k = sc.plant.wheel_radius_scale;
    if psid == 0.0 && k == [1.0; 2] {
        let ws = truth[1] / r - truth[3];
        return [ws, ws];
    }
    let v = 0.5 * sc.plant.wheel_base_m * psid;
    [
        (truth[1] - v) / (r * k[0]) - truth[3],
        (truth[1] + v) / (r * k[1]) - truth[3],
    ]
}

/// Run one scenario and keep every tick (the yaw side only when it turns:
/// [`Trace::for_scenario`]).
pub fn simulate(sc: &Scenario) -> Result<Trace, ScenarioError> {
    let mut trace = Trace::for_scenario(sc, sc.n_ticks());
    run(sc, &mut trace)?;
    Ok(trace)
}

/// Run one scenario and keep every tick in `trace`, which is emptied first
/// ([`Trace::reset`]): [`simulate`] into memory the caller reuses from run to run.
pub fn simulate_into(sc: &Scenario, trace: &mut Trace) -> Result<(), ScenarioError> {
    trace.reset(sc.n_ticks(), sc.turns());
    run(sc, trace)
}

/// Run one scenario; keep every `every`-th tick in the trace (ticks 0, `every`, ...) and a
/// [`Summary`] of every tick.
pub fn simulate_every(sc: &Scenario, every: usize) -> Result<(Trace, Summary), ScenarioError> {
    let every = every.max(1);
    let mut rec = (
        Every::new(every, Trace::for_scenario(sc, sc.n_ticks().div_ceil(every))),
        Summary::default(),
    );
    run(sc, &mut rec)?;
    Ok((rec.0.inner, rec.1))
}

/// Run many scenarios and keep a summary of each.
pub fn simulate_batch(scenarios: &[Scenario]) -> Result<Vec<Summary>, (usize, ScenarioError)> {
    scenarios
        .iter()
        .enumerate()
        .map(|(i, sc)| {
            let mut s = Summary::default();
            run(sc, &mut s).map_err(|e| (i, e))?;
            Ok(s)
        })
        .collect()
}

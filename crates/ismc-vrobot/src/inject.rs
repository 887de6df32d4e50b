//! Fault injection on the virtual robot: what the world or a failing part does to the robot,
//! from a tick on, as the firmware meets it through its peripherals and its clock. Nothing
//! here touches the firmware's state: a low battery is a lower battery voltage (the motors
//! get less torque and the monitor reads it), a late tick is a later clock reading (and a
//! longer plant step), an encoder glitch is a jump of the counter, an unplugged encoder is a
//! counter that stops, a failed IMU is a read that fails. A reset is the one that reaches the
//! firmware: the MCU starts again from its power-on state, as after a brown-out, while the
//! robot it drove goes on moving.
//!
//! Schedule them with [`crate::VirtualRobot::inject`].

/// Which wheel.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Wheel {
    /// The left wheel (index 0 of `[left, right]`).
    Left = 0,
    /// The right wheel (index 1).
    Right = 1,
}

impl Wheel {
    /// `"left"` or `"right"`.
    pub fn from_name(name: &str) -> Option<Self> {
        match name {
            "left" => Some(Wheel::Left),
            "right" => Some(Wheel::Right),
            _ => None,
        }
    }
}

/// What goes wrong.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FaultKind {
    /// The battery's voltage is `volts` [V] while the injection is active: the motors are
    /// driven from it and the battery monitor reads it (plus its noise). A sagging or
    /// discharged pack.
    BatteryVoltage {
        /// Battery voltage [V], finite and > 0.
        volts: f64,
    },
    /// The tick at `at_tick` comes `delay_s` [s] late, as when a timer interrupt waits behind
    /// a long flash write: the MCU clock it reads is `delay_s` later, the plant ran that much
    /// longer under the previous outputs, and the following ticks keep their period from it.
    /// Instantaneous (no duration).
    TickLate {
        /// Lateness [s], finite and > 0.
        delay_s: f64,
    },
    /// The wheel's encoder counter jumps by `counts` at `at_tick` and keeps the offset (a burst
    /// of spurious edges on a noisy encoder line). Instantaneous (no duration).
    EncoderJump {
        /// The wheel.
        wheel: Wheel,
        /// Jump [counts], non-zero.
        counts: i32,
    },
    /// The wheel's encoder stops counting (unplugged) while the injection is active: it reads
    /// what it read on the tick before; after the window it reads the true count again.
    EncoderUnplugged {
        /// The wheel.
        wheel: Wheel,
    },
    /// Every IMU read fails while the injection is active (a dead or disconnected IMU).
    ImuFailure,
    /// The MCU resets at `at_tick` (a brown-out, its own watchdog, a loose supply wire): the
    /// firmware starts again as at power-on, with its tick count and clock from 0, no
    /// handshake, motors coasting and a fresh boot calibration window; the robot keeps the
    /// motion it had. Instantaneous (no duration).
    McuReset,
}

impl FaultKind {
    /// The names [`FaultKind::name`] gives, as `inject` takes them.
    pub const NAMES: [&'static str; 6] = [
        "battery_voltage",
        "tick_late",
        "encoder_jump",
        "encoder_unplugged",
        "imu_failure",
        "mcu_reset",
    ];

    /// Its name, one of [`FaultKind::NAMES`].
    pub fn name(&self) -> &'static str {
        match self {
            FaultKind::BatteryVoltage { .. } => "battery_voltage",
            FaultKind::TickLate { .. } => "tick_late",
            FaultKind::EncoderJump { .. } => "encoder_jump",
            FaultKind::EncoderUnplugged { .. } => "encoder_unplugged",
            FaultKind::ImuFailure => "imu_failure",
            FaultKind::McuReset => "mcu_reset",
        }
    }

    /// True for the kinds that happen once (they take no duration).
    pub fn instantaneous(&self) -> bool {
        matches!(
            self,
            FaultKind::TickLate { .. } | FaultKind::EncoderJump { .. } | FaultKind::McuReset
        )
    }
}

/// One scheduled fault.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Injection {
    /// What goes wrong.
    pub kind: FaultKind,
    /// The MCU tick from which it acts (the robot's tick count, [`crate::VirtualRobot::ticks`]).
    pub at_tick: u64,
    /// How many ticks it lasts (`None`: for the rest of the run); only for kinds that are not
    /// [`FaultKind::instantaneous`].
    pub duration_ticks: Option<u64>,
}

/// Why an injection was refused: names the parameter and what is allowed.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct InjectError {
    /// The parameter (`"at_tick"`, `"volts"`, ...).
    pub key: &'static str,
    /// What was wrong and what is allowed.
    pub message: String,
}

impl core::fmt::Display for InjectError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "{}: {}", self.key, self.message)
    }
}

impl std::error::Error for InjectError {}

impl Injection {
    /// True while it acts on tick `tick`.
    pub fn active(&self, tick: u64) -> bool {
        tick >= self.at_tick && self.duration_ticks.is_none_or(|d| tick - self.at_tick < d)
    }

    /// Check the values; `now` is the robot's next tick (an injection cannot start before it).
    pub fn check(&self, now: u64) -> Result<(), InjectError> {
        let err = |key, message: String| Err(InjectError { key, message });
        if self.at_tick < now {
            return err(
                "at_tick",
                format!(
                    "{} is in the past: the robot has run {now} ticks; allowed: at_tick >= {now}",
                    self.at_tick
                ),
            );
        }
        match self.duration_ticks {
            Some(_) if self.kind.instantaneous() => {
                return err(
                    "duration_ticks",
                    format!(
                        "{} happens once and takes no duration; give none",
                        self.kind.name()
                    ),
                )
            }
            Some(0) => {
                return err(
                    "duration_ticks",
                    "0: must be at least 1 tick (or none: for the rest of the run)".into(),
                )
            }
            _ => {}
        }
        match self.kind {
            FaultKind::BatteryVoltage { volts } if !(volts.is_finite() && volts > 0.0) => err(
                "volts",
                format!("{volts}: the battery voltage must be a finite number > 0 V"),
            ),
            FaultKind::TickLate { delay_s } if !(delay_s.is_finite() && delay_s > 0.0) => err(
                "delay_s",
                format!("{delay_s}: the lateness must be a finite number > 0 s"),
            ),
            FaultKind::EncoderJump { counts: 0, .. } => {
                err("counts", "0: the jump must be a non-zero count".into())
            }
            _ => Ok(()),
        }
    }
}

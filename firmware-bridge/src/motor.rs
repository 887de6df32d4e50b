//! One H-bridge channel of a TB6612FNG (or any IN1/IN2 + PWM driver).

use embedded_hal::digital::OutputPin;
use embedded_hal::pwm::SetDutyCycle;

/// What one motor channel is told to do this tick.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum MotorOutput {
    /// Windings open (IN1 = IN2 = low, PWM 0): the wheel free-wheels.
    #[default]
    Coast,
    /// Windings shorted (IN1 = IN2 = high): the wheel is braked by its own back-EMF.
    Brake,
    /// Signed duty in `[-1, 1]`, positive drives the wheel forward.
    Duty(f32),
}

/// Something that can drive one wheel motor. Implemented by [`MotorDriver`]; a simulated
/// robot implements it (or [`crate::Board`] directly) with a motor model.
pub trait Motor {
    /// Apply `out`. Returns `false` if the hardware reported an error (the implementation
    /// should then have tried to leave the channel coasting).
    fn apply(&mut self, out: MotorOutput) -> bool;
}

/// An error from a [`MotorDriver`] operation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MotorError<P, D> {
    /// The PWM channel failed.
    Pwm(P),
    /// A direction pin failed.
    Pin(D),
    /// The duty was NaN or infinite; the channel was coasted instead.
    NonFinite,
}

impl<P: core::fmt::Debug, D: core::fmt::Debug> core::fmt::Display for MotorError<P, D> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            MotorError::Pwm(e) => write!(f, "the PWM channel failed ({e:?}); the channel coasts"),
            MotorError::Pin(e) => {
                write!(f, "a direction pin failed ({e:?}); the channel coasts")
            }
            MotorError::NonFinite => {
                f.write_str("duty must be a finite number in [-1, 1]; the channel was coasted")
            }
        }
    }
}

impl<P: core::fmt::Debug, D: core::fmt::Debug> core::error::Error for MotorError<P, D> {}

/// One TB6612FNG channel: `IN1`/`IN2` direction pins and a PWM input.
///
/// TB6612FNG truth table: IN1=H IN2=L forward (CW), IN1=L IN2=H reverse (CCW), IN1=IN2=H short
/// brake, IN1=IN2=L stop (outputs high-impedance). `STBY` must be held high by the board.
#[derive(Debug)]
pub struct MotorDriver<PWM, DIR> {
    pwm: PWM,
    in1: DIR,
    in2: DIR,
    inverted: bool,
}

impl<PWM: SetDutyCycle, DIR: OutputPin> MotorDriver<PWM, DIR> {
    /// A channel from its PWM output and its two direction pins. Call [`MotorDriver::coast`]
    /// once at start-up to put the pins in a known state.
    pub fn new(pwm: PWM, in1: DIR, in2: DIR) -> Self {
        Self {
            pwm,
            in1,
            in2,
            inverted: false,
        }
    }

    /// Swap the meaning of forward (for a motor mounted mirror-wise or wired the other way).
    pub fn inverted(mut self, inverted: bool) -> Self {
        self.inverted = inverted;
        self
    }

    /// Gives the PWM and pins back.
    pub fn release(self) -> (PWM, DIR, DIR) {
        (self.pwm, self.in1, self.in2)
    }

    /// Drive with signed duty `duty` in `[-1, 1]` (clamped). Non-finite duty coasts and
    /// returns [`MotorError::NonFinite`]. Zero duty coasts.
    pub fn set(&mut self, duty: f32) -> Result<(), MotorError<PWM::Error, DIR::Error>> {
        if !duty.is_finite() {
            self.coast()?;
            return Err(MotorError::NonFinite);
        }
        let d = if self.inverted { -duty } else { duty };
        let d = d.clamp(-1.0, 1.0);
        if d == 0.0 {
            return self.coast();
        }
        let max = self.pwm.max_duty_cycle();
        let counts = libm::roundf(libm::fabsf(d) * f32::from(max)) as u16;
        let counts = counts.min(max);
        if d > 0.0 {
            self.in2.set_low().map_err(MotorError::Pin)?;
            self.in1.set_high().map_err(MotorError::Pin)?;
        } else {
            self.in1.set_low().map_err(MotorError::Pin)?;
            self.in2.set_high().map_err(MotorError::Pin)?;
        }
        self.pwm.set_duty_cycle(counts).map_err(MotorError::Pwm)
    }

    /// Windings open: IN1 = IN2 = low, PWM 0.
    pub fn coast(&mut self) -> Result<(), MotorError<PWM::Error, DIR::Error>> {
        // Try every step even if one fails, then report the first error.
        let p = self.pwm.set_duty_cycle_fully_off().map_err(MotorError::Pwm);
        let a = self.in1.set_low().map_err(MotorError::Pin);
        let b = self.in2.set_low().map_err(MotorError::Pin);
        p.and(a).and(b)
    }

    /// Short brake: IN1 = IN2 = high (PWM 0; the TB6612FNG brakes with PWM low as well).
    pub fn brake(&mut self) -> Result<(), MotorError<PWM::Error, DIR::Error>> {
        let p = self.pwm.set_duty_cycle_fully_off().map_err(MotorError::Pwm);
        let a = self.in1.set_high().map_err(MotorError::Pin);
        let b = self.in2.set_high().map_err(MotorError::Pin);
        p.and(a).and(b)
    }
}

impl<PWM: SetDutyCycle, DIR: OutputPin> Motor for MotorDriver<PWM, DIR> {
    fn apply(&mut self, out: MotorOutput) -> bool {
        let r = match out {
            MotorOutput::Coast => self.coast(),
            MotorOutput::Brake => self.brake(),
            MotorOutput::Duty(d) => self.set(d),
        };
        match r {
            Ok(()) => true,
            Err(_) => {
                // Best effort to leave the channel safe; the error itself is reported upward.
                let _ = self.coast();
                false
            }
        }
    }
}

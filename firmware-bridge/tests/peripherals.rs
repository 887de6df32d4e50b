//! MPU-6050 against an I2C mock (bytes computed by hand from the datasheet), and the
//! TB6612FNG channel driver against recording pin/PWM mocks.

use embedded_hal::digital::{ErrorType as PinErrorType, OutputPin};
use embedded_hal::pwm::{ErrorType as PwmErrorType, SetDutyCycle};
use embedded_hal_mock::eh1::i2c::{Mock as I2cMock, Transaction};
use firmware_bridge::{Imu, ImuReading, Motor, MotorDriver, MotorError, MotorOutput, Mpu6050};
use std::cell::RefCell;
use std::rc::Rc;

const ADDR: u8 = 0x68;

#[test]
fn mpu6050_init_writes_datasheet_registers() {
    let ex = [
        Transaction::write(ADDR, vec![0x6B, 0x00]), // PWR_MGMT_1: wake, SLEEP=0
        Transaction::write(ADDR, vec![0x19, 0x00]), // SMPLRT_DIV 0
        Transaction::write(ADDR, vec![0x1A, 0x01]), // CONFIG: DLPF_CFG=1 (188 Hz gyro)
        Transaction::write(ADDR, vec![0x1B, 0x08]), // GYRO_CONFIG: FS_SEL=1 (+-500 dps)
        Transaction::write(ADDR, vec![0x1C, 0x08]), // ACCEL_CONFIG: AFS_SEL=1 (+-4 g)
    ];
    let mut imu = Mpu6050::new(I2cMock::new(&ex), ADDR);
    imu.init().unwrap();
    imu.release().done();
}

#[test]
fn mpu6050_read_converts_with_datasheet_scales() {
    // Oracle, by hand: +-4 g -> 8192 LSB/g; +-500 dps -> 65.5 LSB/(deg/s). Big-endian.
    // accel x = -4096 (0xF000) = -0.5 g; y = 0; z = 8192 (0x2000) = 1 g.
    // temp = anything (0x1234, ignored).
    // gyro x = 655 (0x028F) = 10 deg/s; y = -131 (0xFF7D) = -2 deg/s; z = 32767 (0x7FFF).
    let bytes = vec![
        0xF0, 0x00, 0x00, 0x00, 0x20, 0x00, 0x12, 0x34, 0x02, 0x8F, 0xFF, 0x7D, 0x7F, 0xFF,
    ];
    let ex = [
        Transaction::write_read(ADDR, vec![0x3B], bytes.clone()),
        Transaction::write_read(ADDR, vec![0x3B], bytes),
    ];
    let mut imu = Mpu6050::new(I2cMock::new(&ex), ADDR);
    let r = imu.read().unwrap();
    let close = |a: f32, b: f32| (a - b).abs() <= 1e-5 * b.abs().max(1.0);
    assert!(close(r.accel_mps2[0], -0.5 * 9.80665), "{:?}", r);
    assert_eq!(r.accel_mps2[1], 0.0);
    assert!(close(r.accel_mps2[2], 9.80665), "{:?}", r);
    let dps = std::f32::consts::PI / 180.0;
    assert!(close(r.gyro_rad_s[0], 10.0 * dps), "{:?}", r);
    assert!(close(r.gyro_rad_s[1], -2.0 * dps), "{:?}", r);
    assert!(close(r.gyro_rad_s[2], 32767.0 / 65.5 * dps), "{:?}", r);
    // The Imu trait view gives the same sample.
    assert_eq!(imu.sample(), Some(r));
    imu.release().done();
}

#[test]
fn mpu6050_bus_error_is_an_error_not_a_panic() {
    use embedded_hal::i2c::ErrorKind;
    let ex = [Transaction::write_read(ADDR, vec![0x3B], vec![0; 14]).with_error(ErrorKind::Other)];
    let mut imu = Mpu6050::new(I2cMock::new(&ex), ADDR);
    assert_eq!(imu.sample(), None);
    imu.release().done();
}

// --- recording mocks for the motor driver --------------------------------------------------

#[derive(Debug, Default)]
struct Hw {
    in1: bool,
    in2: bool,
    duty: u16,
    fail_pin: bool,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Fail;
impl embedded_hal::digital::Error for Fail {
    fn kind(&self) -> embedded_hal::digital::ErrorKind {
        embedded_hal::digital::ErrorKind::Other
    }
}
impl embedded_hal::pwm::Error for Fail {
    fn kind(&self) -> embedded_hal::pwm::ErrorKind {
        embedded_hal::pwm::ErrorKind::Other
    }
}

struct Pin(Rc<RefCell<Hw>>, bool);
impl PinErrorType for Pin {
    type Error = Fail;
}
impl OutputPin for Pin {
    fn set_low(&mut self) -> Result<(), Fail> {
        self.set(false)
    }
    fn set_high(&mut self) -> Result<(), Fail> {
        self.set(true)
    }
}
impl Pin {
    fn set(&mut self, v: bool) -> Result<(), Fail> {
        let mut hw = self.0.borrow_mut();
        if hw.fail_pin {
            return Err(Fail);
        }
        if self.1 {
            hw.in1 = v
        } else {
            hw.in2 = v
        }
        Ok(())
    }
}

struct Pwm(Rc<RefCell<Hw>>);
impl PwmErrorType for Pwm {
    type Error = Fail;
}
impl SetDutyCycle for Pwm {
    fn max_duty_cycle(&self) -> u16 {
        1000
    }
    fn set_duty_cycle(&mut self, duty: u16) -> Result<(), Fail> {
        self.0.borrow_mut().duty = duty;
        Ok(())
    }
}

fn driver() -> (MotorDriver<Pwm, Pin>, Rc<RefCell<Hw>>) {
    let hw = Rc::new(RefCell::new(Hw::default()));
    let d = MotorDriver::new(
        Pwm(hw.clone()),
        Pin(hw.clone(), true),
        Pin(hw.clone(), false),
    );
    (d, hw)
}

fn pins(hw: &Rc<RefCell<Hw>>) -> (bool, bool, u16) {
    let h = hw.borrow();
    (h.in1, h.in2, h.duty)
}

#[test]
fn tb6612_forward_reverse_coast_brake() {
    let (mut m, hw) = driver();
    m.set(0.25).unwrap();
    assert_eq!(pins(&hw), (true, false, 250));
    m.set(-0.5).unwrap();
    assert_eq!(pins(&hw), (false, true, 500));
    m.set(7.0).unwrap(); // clamped to full scale
    assert_eq!(pins(&hw), (true, false, 1000));
    m.coast().unwrap();
    assert_eq!(pins(&hw), (false, false, 0));
    m.brake().unwrap();
    assert_eq!(pins(&hw), (true, true, 0));
    m.set(0.0).unwrap(); // zero duty coasts
    assert_eq!(pins(&hw), (false, false, 0));
}

#[test]
fn tb6612_inverted_and_non_finite() {
    let (m, hw) = driver();
    let mut m = m.inverted(true);
    m.set(0.1).unwrap();
    assert_eq!(pins(&hw), (false, true, 100));
    assert_eq!(m.set(f32::NAN), Err(MotorError::NonFinite));
    assert_eq!(pins(&hw), (false, false, 0));
    assert!(m.apply(MotorOutput::Brake));
    assert_eq!(pins(&hw), (true, true, 0));
}

#[test]
fn tb6612_pin_error_is_reported_not_panicked() {
    let (mut m, hw) = driver();
    m.set(0.3).unwrap();
    hw.borrow_mut().fail_pin = true;
    assert_eq!(m.set(-0.3), Err(MotorError::Pin(Fail)));
    let e: MotorError<Fail, Fail> = MotorError::Pin(Fail);
    assert_eq!(
        e.to_string(),
        "a direction pin failed (Fail); the channel coasts"
    );
    // The Motor view reports false and still tries to coast (PWM goes to 0).
    assert!(!m.apply(MotorOutput::Duty(0.5)));
    assert_eq!(hw.borrow().duty, 0);
}

#[test]
fn mpu6050_converts_each_axis_with_its_own_value() {
    // each of the six axes a different count, so that no axis can borrow another's or lose
    // its scale unseen: accel (x, y, z) = (1024, -2048, 4096) LSB = (1/8, -1/4, 1/2) g;
    // gyro (x, y, z) = (131, -262, 655) LSB = (2, -4, 10) deg/s. Temperature 0xFFFF, ignored.
    let b: [u8; 14] = [
        0x04, 0x00, 0xF8, 0x00, 0x10, 0x00, 0xFF, 0xFF, 0x00, 0x83, 0xFE, 0xFA, 0x02, 0x8F,
    ];
    let r = Mpu6050::<I2cMock>::convert(&b);
    let g = 9.80665_f32;
    let dps = std::f32::consts::PI / 180.0;
    let want_accel = [g / 8.0, -g / 4.0, g / 2.0];
    let want_gyro = [2.0 * dps, -4.0 * dps, 10.0 * dps];
    for i in 0..3 {
        assert!((r.accel_mps2[i] - want_accel[i]).abs() <= 1e-6 * g, "{r:?}");
        assert!((r.gyro_rad_s[i] - want_gyro[i]).abs() <= 1e-6, "{r:?}");
    }
}

#[test]
fn mpu6050_who_am_i_reads_its_register() {
    // WHO_AM_I is register 0x75 (datasheet RM-MPU-6000A-00, 4.32); a clone may answer 0x72
    let ex = [
        Transaction::write_read(ADDR, vec![0x75], vec![0x68]),
        Transaction::write_read(ADDR, vec![0x75], vec![0x72]),
    ];
    let mut imu = Mpu6050::new(I2cMock::new(&ex), ADDR);
    assert_eq!(imu.who_am_i().unwrap(), 0x68);
    assert_eq!(imu.who_am_i().unwrap(), 0x72);
    imu.release().done();
}

#[test]
fn a_reading_with_any_value_not_finite_is_not_finite() {
    let ok = ImuReading {
        gyro_rad_s: [0.1, -0.2, 0.3],
        accel_mps2: [0.0, 0.0, 9.81],
    };
    assert!(ok.is_finite());
    for i in 0..6 {
        for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
            let mut r = ok;
            if i < 3 {
                r.gyro_rad_s[i] = bad;
            } else {
                r.accel_mps2[i - 3] = bad;
            }
            assert!(!r.is_finite(), "value {i} = {bad}");
        }
    }
}

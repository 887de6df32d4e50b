//! The boards the firmware runs on: [`HalBoard`] built from embedded-hal style parts (recording
//! fakes here), its sensor-to-body [`AxisMap`], and the PIL port's [`PilBoard`]. The oracle is
//! the trait's contract in `board.rs`: each read is the part's own value, the IMU's vectors go
//! through `body[i] = sign[i] * sensor[index[i]]`, and `drive` is true only when both motors
//! took their output.

use firmware_bridge::pil::{PilBoard, Sample};
use firmware_bridge::{
    AxisMap, BatteryMonitor, Board, HalBoard, Imu, ImuReading, Motor, MotorOutput,
    QuadratureCounter,
};

/// A motor that records what it was told and answers `ok`.
#[derive(Debug, Default)]
struct FakeMotor {
    applied: Vec<MotorOutput>,
    fails: bool,
}
impl Motor for FakeMotor {
    fn apply(&mut self, out: MotorOutput) -> bool {
        self.applied.push(out);
        !self.fails
    }
}

struct Counter(i32);
impl QuadratureCounter for Counter {
    fn count(&mut self) -> i32 {
        self.0
    }
}

struct FakeImu(Option<ImuReading>);
impl Imu for FakeImu {
    fn sample(&mut self) -> Option<ImuReading> {
        self.0
    }
}

struct Battery(f32);
impl BatteryMonitor for Battery {
    fn volts(&mut self) -> f32 {
        self.0
    }
}

type Fake = HalBoard<FakeMotor, FakeMotor, Counter, Counter, FakeImu, Battery>;

fn board(imu: Option<ImuReading>, axes: AxisMap) -> Fake {
    HalBoard {
        motor_left: FakeMotor::default(),
        motor_right: FakeMotor::default(),
        enc_left: Counter(123_456),
        enc_right: Counter(-789),
        imu: FakeImu(imu),
        battery: Battery(11.7),
        axes,
    }
}

const READING: ImuReading = ImuReading {
    gyro_rad_s: [0.5, -1.25, 2.0],
    accel_mps2: [0.25, 9.5, -3.0],
};

#[test]
fn a_hal_board_reads_each_part() {
    let mut b = board(Some(READING), AxisMap::default());
    assert_eq!(b.encoders(), [123_456, -789]);
    assert_eq!(b.battery_volts(), 11.7);
    // the identity map gives the sensor's vectors back
    assert_eq!(b.imu(), Some(READING));
    assert_eq!(board(None, AxisMap::default()).imu(), None);
}

#[test]
fn the_axis_map_puts_both_imu_vectors_in_body_axes() {
    // a sensor mounted with its z forward, its x along the pitch axis reversed, its y up
    let axes = AxisMap {
        index: [2, 0, 1],
        sign: [1.0, -1.0, 1.0],
    };
    let mut b = board(Some(READING), axes);
    assert_eq!(
        b.imu(),
        Some(ImuReading {
            gyro_rad_s: [2.0, -0.5, -1.25],
            accel_mps2: [-3.0, -0.25, 9.5],
        })
    );
    // an index past z reads 0 (documented), whatever its sign
    let odd = AxisMap {
        index: [1, 3, 0],
        sign: [-2.0, -1.0, 0.5],
    };
    assert_eq!(odd.apply(&[4.0, 6.0, 8.0]), [-12.0, -0.0, 2.0]);
}

#[test]
fn a_hal_board_drives_both_motors_and_is_true_only_when_both_took_it() {
    let (l, r) = (MotorOutput::Duty(0.25), MotorOutput::Brake);
    for (left_fails, right_fails) in [(false, false), (true, false), (false, true), (true, true)] {
        let mut b = board(None, AxisMap::default());
        b.motor_left.fails = left_fails;
        b.motor_right.fails = right_fails;
        assert_eq!(
            b.drive(l, r),
            !left_fails && !right_fails,
            "left fails {left_fails}, right fails {right_fails}"
        );
        // a failed left channel does not keep the right one from being driven
        assert_eq!(b.motor_left.applied, [l]);
        assert_eq!(b.motor_right.applied, [r]);
    }
}

#[test]
fn the_pil_board_serves_the_plants_sample_and_keeps_the_outputs() {
    let mut b = PilBoard {
        sample: Sample {
            now_us: 1_000,
            encoders: [-42, 4242],
            imu: Some(READING),
            battery_v: 11.1,
        },
        ..Default::default()
    };
    assert_eq!(b.encoders(), [-42, 4242]);
    assert_eq!(b.imu(), Some(READING));
    assert_eq!(b.battery_volts(), 11.1);
    assert!(b.drive(MotorOutput::Coast, MotorOutput::Duty(-0.5)));
    assert_eq!(b.outputs, [MotorOutput::Coast, MotorOutput::Duty(-0.5)]);
    b.sample.imu = None;
    assert_eq!(b.imu(), None);
}

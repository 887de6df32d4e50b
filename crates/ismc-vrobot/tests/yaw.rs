//! The virtual robot's peripherals have the SIL plant's yaw: its motors (the scenario's
//! `motor_constant_scale`, built as the board builds them) driven with equal duties from rest
//! turn the robot toward the weaker motor, and the board's encoders and the gyro's vertical axis
//! see it; equal motors do not turn, to the bit. The plant is advanced here as the virtual
//! robot's world advances it, with the body held upright.

mod common;

use firmware_bridge::{Board, MotorOutput};
use ismc_sim::plant::{PSI, PSI_DOT};
use ismc_sim::PlantConfig;
use ismc_vrobot::{SimBoard, VirtualRobotOptions};

fn drive_straight(scale: [f64; 2]) -> SimBoard {
    let plant = PlantConfig {
        motor_constant_scale: scale,
        // the body held up by a stiff pitch: a robot on the ground needs its balance loop, the
        // yaw physics does not
        initial_state: [0.0; 4],
        ..PlantConfig::default()
    };
    let sc = common::dc_scenario(plant, 0.0);
    let opts = VirtualRobotOptions {
        hold_until_armed: false,
        ..VirtualRobotOptions::default()
    };
    let mut board = SimBoard::new(&sc, &opts).unwrap();
    for k in 0..200 {
        board.drive(MotorOutput::Duty(0.2), MotorOutput::Duty(0.2));
        let input = ismc_sim::actuator::DcMotorModel::for_scenario(&sc)
            .unwrap()
            .input([ismc_sim::actuator::WheelDrive::Duty(0.2); 2]);
        board.plant.advance(k as f64 * 1e-3, 1e-3, 1, &input);
        // keep the body upright: this checks the wheels and the yaw, not the balance
        board.plant.state[2] = 0.0;
        board.plant.state[3] = 0.0;
    }
    board
}

#[test]
fn unequal_motors_turn_the_virtual_robot_and_its_sensors_see_it() {
    let equal = drive_straight([1.0, 1.0]);
    assert_eq!(equal.plant.yaw[PSI], 0.0);
    let mut mismatched = drive_straight([1.0, 1.05]);
    // from rest the stronger right motor pushes harder: a left turn
    assert!(
        mismatched.plant.yaw[PSI_DOT] > 0.0,
        "{:?}",
        mismatched.plant.yaw
    );
    let [l, r] = mismatched.wheel_angles_rad();
    assert!(r > l, "the right wheel turned further: {l} {r}");
    let enc = mismatched.encoders();
    assert!(enc[1] > enc[0], "{enc:?}");
    let imu = mismatched.imu().expect("imu");
    let want = mismatched.plant.yaw[PSI_DOT];
    assert!(
        (f64::from(imu.gyro_rad_s[2]) - want).abs() < 1e-6,
        "gyro z {} vs yaw rate {want}",
        imu.gyro_rad_s[2]
    );
}

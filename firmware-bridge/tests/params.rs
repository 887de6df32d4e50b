//! The host-settable parameters' ranges, as PROTOCOL.md's parameter table gives them:
//! `TickRateHz` 10 ..= 5000, `WatchdogTicks` 1 ..= 60000, `TiltLimitRad` 0.05 ..= 1.5,
//! `DutyMax` > 0 and <= 1, `CommandMaxAgeTicks` 0 ..= 100, `HoldMaxS` > 0 and <= 3600.
//! A configuration with a value outside them is refused before the firmware starts, naming
//! the parameter.

use firmware_bridge::{FirmwareConfig, FirmwareError, Params};
use ismc_proto::ParamId;

fn params(c: &FirmwareConfig) -> Params {
    Params {
        tick_rate_hz: c.tick_rate_hz,
        watchdog_ticks: c.watchdog_ticks,
        tilt_limit_rad: c.tilt_limit_rad,
        duty_max: c.duty_max,
        failsafe_mode: c.failsafe_mode,
        command_max_age_ticks: c.command_max_age_ticks,
        hold_max_s: c.hold_max_s,
    }
}

/// Sets one parameter of `c` to `v` (integers and floats alike, as the table states them).
fn set(c: &mut FirmwareConfig, id: ParamId, v: f64) {
    match id {
        ParamId::TickRateHz => c.tick_rate_hz = v as u32,
        ParamId::WatchdogTicks => c.watchdog_ticks = v as u32,
        ParamId::TiltLimitRad => c.tilt_limit_rad = v as f32,
        ParamId::DutyMax => c.duty_max = v as f32,
        ParamId::CommandMaxAgeTicks => c.command_max_age_ticks = v as u32,
        ParamId::HoldMaxS => c.hold_max_s = v as f32,
        other => panic!("{other:?} is not in this table"),
    }
}

/// `(parameter, values inside the range, values outside it)`, from PROTOCOL.md.
const TABLE: [(ParamId, [f64; 2], [f64; 2]); 6] = [
    (ParamId::TickRateHz, [10.0, 5000.0], [9.0, 5001.0]),
    (ParamId::WatchdogTicks, [1.0, 60000.0], [0.0, 60001.0]),
    (ParamId::TiltLimitRad, [0.05, 1.5], [0.049, 1.501]),
    (ParamId::DutyMax, [1e-6, 1.0], [0.0, 1.001]),
    (ParamId::CommandMaxAgeTicks, [0.0, 100.0], [101.0, 1000.0]),
    (ParamId::HoldMaxS, [1e-3, 3600.0], [0.0, 3600.5]),
];

#[test]
fn the_default_parameters_are_valid() {
    let c = FirmwareConfig::default();
    assert!(params(&c).valid());
    assert_eq!(params(&c).first_invalid(), None);
    assert_eq!(c.validate(), Ok(()));
}

#[test]
fn each_range_edge_is_allowed_and_one_step_past_it_is_refused_by_name() {
    for (id, inside, outside) in TABLE {
        for v in inside {
            let mut c = FirmwareConfig::default();
            set(&mut c, id, v);
            assert!(params(&c).valid(), "{id:?} = {v} is in range");
            assert_eq!(c.validate(), Ok(()), "{id:?} = {v}");
        }
        for v in outside {
            let mut c = FirmwareConfig::default();
            set(&mut c, id, v);
            let p = params(&c);
            assert!(!p.valid(), "{id:?} = {v} is out of range");
            assert_eq!(p.first_invalid(), Some(id), "{id:?} = {v}");
            assert_eq!(c.validate(), Err(FirmwareError::Param(id)), "{id:?} = {v}");
        }
    }
}

#[test]
fn with_several_out_of_range_the_first_in_table_order_is_named() {
    let mut c = FirmwareConfig::default();
    set(&mut c, ParamId::HoldMaxS, 0.0);
    set(&mut c, ParamId::WatchdogTicks, 0.0);
    assert_eq!(params(&c).first_invalid(), Some(ParamId::WatchdogTicks));
}

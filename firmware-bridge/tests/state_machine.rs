//! The firmware state machine against a mock board and a host endpoint.

mod common;

use common::{cfg, MockBoard, Rig};
use firmware_bridge::{FailsafePhase, FirmwareConfig, MotorOutput, State};
use ismc_proto::{
    cmd_flags, status, FailsafeMode, FaultCode, Hello, Message, ParamGet, ParamId, ParamKind,
    ParamSet, ParamStatus, Sensor, SCHEMA_HASH,
};

fn rig() -> Rig<MockBoard> {
    Rig::new(MockBoard::upright(), cfg())
}

fn rig_with(mode: FailsafeMode) -> Rig<MockBoard> {
    Rig::new(
        MockBoard::upright(),
        FirmwareConfig {
            failsafe_mode: mode,
            ..cfg()
        },
    )
}

fn param_values(o: &common::Out) -> Vec<ismc_proto::ParamValue> {
    o.msgs
        .iter()
        .filter_map(|m| match m {
            Message::ParamValue(v) => Some(*v),
            _ => None,
        })
        .collect()
}

#[test]
fn nothing_arms_before_the_handshake() {
    let mut r = rig();
    for _ in 0..20 {
        let c = r.host.command(0.5, 0.5, cmd_flags::ARM);
        let o = r.tick(&c);
        let s = o.sensor();
        assert_eq!(s.status & (status::ARMED | status::HANDSHAKE_DONE), 0);
        assert_eq!(
            s.cmd_age,
            Sensor::NO_COMMAND,
            "commands before the handshake are not applied"
        );
        assert_eq!(r.fw.board().out, [MotorOutput::Coast; 2]);
    }
    // Params are not answered before the handshake either.
    let g = r.host.frame(&Message::ParamGet(ParamGet { id: 2 }));
    assert!(param_values(&r.tick(&g)).is_empty());
    // After the handshake the same command arms and drives.
    let h = r.host.hello();
    let o = r.tick(&h);
    assert_ne!(o.sensor().status & status::HANDSHAKE_DONE, 0);
    assert_eq!(r.fw.board().out, [MotorOutput::Coast; 2]);
    let c = r.host.command(0.5, -0.25, cmd_flags::ARM);
    let o = r.tick(&c);
    assert_ne!(o.sensor().status & status::ARMED, 0);
    assert_eq!(o.sensor().cmd_age, 0, "it answers the newest sensor");
    match r.fw.board().out {
        [MotorOutput::Duty(a), MotorOutput::Duty(b)] => {
            assert!((a - 0.5).abs() < 1e-4 && (b + 0.25).abs() < 1e-4)
        }
        o => panic!("{o:?}"),
    }
}

#[test]
fn handshake_mismatch_is_refused_with_a_fault() {
    let mut r = rig();
    let bad = Hello {
        schema_hash: SCHEMA_HASH ^ 1,
        ..Hello::new(0x1234_5678)
    };
    let f = r.host.frame(&Message::Hello(bad));
    let o = r.tick(&f);
    assert_eq!(o.faults(), vec![FaultCode::HandshakeMismatch]);
    // PROTOCOL.md section 5: the MCU still answers with its own version and hash, which the
    // host's check refuses.
    let ack = o
        .msgs
        .iter()
        .find_map(|m| match m {
            Message::HelloAck(a) => Some(*a),
            _ => None,
        })
        .unwrap();
    assert_eq!(ack.schema_hash, SCHEMA_HASH);
    assert!(bad.check().is_err());
    let s = o.sensor();
    assert_eq!(s.status & status::HANDSHAKE_DONE, 0);
    assert_ne!(s.faults & FaultCode::HandshakeMismatch.bit(), 0);
    let a = r.host.arm();
    let o = r.tick(&a);
    assert_eq!(o.sensor().status & status::ARMED, 0);
    assert_eq!(r.fw.board().out, [MotorOutput::Coast; 2]);

    // Version mismatch, with the ack switched off: a Fault and no HelloAck.
    let mut r = Rig::new(
        MockBoard::upright(),
        FirmwareConfig {
            ack_mismatched_hello: false,
            ..cfg()
        },
    );
    let f = r.host.frame(&Message::Hello(Hello {
        protocol_version: 2,
        ..Hello::new(1)
    }));
    let o = r.tick(&f);
    assert_eq!(o.faults(), vec![FaultCode::HandshakeMismatch]);
    assert!(!o.msgs.iter().any(|m| matches!(m, Message::HelloAck(_))));
    // A good Hello afterwards clears the mismatch.
    r.connect_and_arm();
    assert_eq!(r.fw.faults(), 0);
}

#[test]
fn watchdog_fires_after_exactly_n_ticks() {
    for n in [1u32, 7, 50] {
        let mut r = rig_with(FailsafeMode::Coast);
        let set = r
            .host
            .frame(&Message::ParamSet(ParamSet::int(ParamId::WatchdogTicks, n)));
        let h = r.host.hello();
        r.tick(&[h, set].concat());
        let c = r.host.command(0.2, 0.2, cmd_flags::ARM);
        r.tick(&c); // last command: tick t0
        for k in 1..n {
            let o = r.tick(&[]);
            let s = o.sensor();
            assert_eq!(s.status & status::FAILSAFE_ACTIVE, 0, "n={n} k={k}");
            assert_ne!(s.status & status::ARMED, 0, "n={n} k={k}");
            assert!(matches!(r.fw.board().out[0], MotorOutput::Duty(_)));
        }
        let o = r.tick(&[]);
        let s = o.sensor();
        assert_ne!(
            s.status & status::FAILSAFE_ACTIVE,
            0,
            "n={n}: failsafe at tick N"
        );
        assert_eq!(o.faults(), vec![FaultCode::WatchdogExpired]);
    }
}

#[test]
fn commands_keep_the_watchdog_fed_and_heartbeats_do_not() {
    let mut r = rig_with(FailsafeMode::Coast);
    r.connect_and_arm();
    for _ in 0..200 {
        let c = r.host.command(0.1, 0.1, cmd_flags::ARM);
        assert_eq!(r.tick(&c).sensor().status & status::FAILSAFE_ACTIVE, 0);
    }
    let mut failsafe_at = None;
    for k in 1..=60 {
        let hb = r.host.frame(&Message::Heartbeat(ismc_proto::Heartbeat {
            tick: k,
            uptime_ms: k,
        }));
        if r.tick(&hb).sensor().status & status::FAILSAFE_ACTIVE != 0 {
            failsafe_at = Some(k);
            break;
        }
    }
    assert_eq!(failsafe_at, Some(50));
}

#[test]
fn coast_mode_coasts_and_disarms() {
    let mut r = rig_with(FailsafeMode::Coast);
    r.connect_and_arm();
    let c = r.host.command(0.6, 0.6, cmd_flags::ARM);
    r.tick(&c);
    for _ in 0..49 {
        r.tick(&[]);
    }
    assert!(matches!(r.fw.board().out[0], MotorOutput::Duty(_)));
    let o = r.tick(&[]);
    assert_eq!(r.fw.board().out, [MotorOutput::Coast; 2]);
    assert_eq!(o.sensor().status & status::ARMED, 0);
    assert_eq!(r.fw.state(), State::Failsafe(FailsafePhase::Done));
    assert_ne!(o.sensor().faults & FaultCode::WatchdogExpired.bit(), 0);
}

#[test]
fn brake_mode_brakes_then_disarms() {
    let mut r = rig_with(FailsafeMode::Brake);
    r.connect_and_arm();
    let c = r.host.command(0.6, 0.6, cmd_flags::ARM);
    r.tick(&c);
    for _ in 0..49 {
        r.tick(&[]);
    }
    // brake_s = 0.5 s at 1 kHz = 500 ticks of short brake, then coast and disarm.
    for k in 0..500 {
        let o = r.tick(&[]);
        assert_eq!(r.fw.board().out, [MotorOutput::Brake; 2], "k={k}");
        assert_ne!(o.sensor().status & status::FAILSAFE_ACTIVE, 0);
        assert!(o.faults().is_empty());
    }
    let o = r.tick(&[]);
    assert_eq!(r.fw.board().out, [MotorOutput::Coast; 2]);
    assert_eq!(o.faults(), vec![FaultCode::WatchdogExpired]);
    assert_eq!(o.sensor().status & status::ARMED, 0);
}

#[test]
fn failsafe_needs_clear_faults_then_a_fresh_arm() {
    let mut r = rig_with(FailsafeMode::Coast);
    r.connect_and_arm();
    for _ in 0..50 {
        r.tick(&[]);
    }
    assert_eq!(r.fw.state(), State::Failsafe(FailsafePhase::Done));
    // The link comes back with ARM still set: not re-armed.
    for _ in 0..10 {
        let c = r.host.command(0.5, 0.5, cmd_flags::ARM);
        let o = r.tick(&c);
        assert_eq!(o.sensor().status & status::ARMED, 0);
        assert_eq!(r.fw.board().out, [MotorOutput::Coast; 2]);
    }
    // CLEAR_FAULTS together with ARM is not honoured.
    let c = r
        .host
        .command(0.0, 0.0, cmd_flags::ARM | cmd_flags::CLEAR_FAULTS);
    r.tick(&c);
    assert_ne!(r.fw.faults(), 0);
    // CLEAR_FAULTS alone, then a fresh ARM.
    let c = r.host.command(0.0, 0.0, cmd_flags::CLEAR_FAULTS);
    let o = r.tick(&c);
    assert_eq!(o.sensor().faults, 0);
    assert_eq!(o.sensor().status & status::FAILSAFE_ACTIVE, 0);
    assert_eq!(r.fw.state(), State::Disarmed);
    let c = r.host.command(0.3, 0.3, cmd_flags::ARM);
    let o = r.tick(&c);
    assert_ne!(o.sensor().status & status::ARMED, 0);
    assert!(matches!(r.fw.board().out[0], MotorOutput::Duty(_)));
}

#[test]
fn tilt_cutoff_latches_until_clear_faults() {
    let mut r = Rig::new(
        MockBoard::upright(),
        FirmwareConfig {
            estimator: ismc_core::EstimatorConfig {
                complementary_tau_s: 0.02,
                ..Default::default()
            },
            ..cfg()
        },
    );
    r.connect_and_arm();
    r.fw.board_mut().tilt(1.0);
    let mut fault_tick = None;
    for k in 0..500 {
        let c = r.host.command(0.4, 0.4, cmd_flags::ARM);
        let o = r.tick(&c);
        if o.faults().contains(&FaultCode::TiltLimit) {
            fault_tick = Some(k);
            assert_eq!(r.fw.board().out, [MotorOutput::Coast; 2]);
            assert!(r.fw.estimate().state[2] > 0.8);
            break;
        }
        assert!(r.fw.estimate().state[2] <= 0.8 + 0.05);
    }
    assert!(fault_tick.is_some(), "tilt fault raised");
    // Latched: stand it back up, keep commanding ARM: stays coasted, fault sent only once.
    r.fw.board_mut().tilt(0.0);
    for _ in 0..300 {
        let c = r.host.command(0.4, 0.4, cmd_flags::ARM);
        let o = r.tick(&c);
        assert!(o.faults().is_empty());
        let s = o.sensor();
        assert_ne!(s.faults & FaultCode::TiltLimit.bit(), 0);
        assert_ne!(s.status & status::FAULT_LATCHED, 0);
        assert_eq!(s.status & status::ARMED, 0);
        assert_eq!(r.fw.board().out, [MotorOutput::Coast; 2]);
    }
    assert_eq!(r.fw.state(), State::Faulted);
    let c = r.host.command(0.0, 0.0, cmd_flags::CLEAR_FAULTS);
    assert_eq!(r.tick(&c).sensor().faults, 0);
    let c = r.host.command(0.4, 0.4, cmd_flags::ARM);
    assert_ne!(r.tick(&c).sensor().status & status::ARMED, 0);
}

#[test]
fn param_get_set_and_range_checks() {
    let mut r = rig();
    let h = r.host.hello();
    r.tick(&h);
    let ask = |r: &mut Rig<MockBoard>, m: Message| {
        let f = r.host.frame(&m);
        let v = param_values(&r.tick(&f));
        assert_eq!(v.len(), 1);
        v[0]
    };
    // Defaults.
    let v = ask(&mut r, Message::ParamGet(ParamGet { id: 1 }));
    assert_eq!((v.status, v.value), (ParamStatus::Ok, 1000));
    let v = ask(&mut r, Message::ParamGet(ParamGet { id: 3 }));
    assert_eq!(v.value_f32(), 0.8);
    let v = ask(&mut r, Message::ParamGet(ParamGet { id: 5 }));
    assert_eq!(v.value, FailsafeMode::Balance as u32);
    // Good sets.
    let v = ask(
        &mut r,
        Message::ParamSet(ParamSet::float(ParamId::DutyMax, 0.5)),
    );
    assert_eq!((v.status, v.value_f32()), (ParamStatus::Ok, 0.5));
    let v = ask(
        &mut r,
        Message::ParamSet(ParamSet::int(ParamId::FailsafeMode, 1)),
    );
    assert_eq!((v.status, v.value), (ParamStatus::Ok, 1));
    let v = ask(
        &mut r,
        Message::ParamSet(ParamSet::int(ParamId::TickRateHz, 500)),
    );
    assert_eq!((v.status, v.value), (ParamStatus::Ok, 500));
    // Out of range: refused, old value kept and reported.
    for (m, old) in [
        (ParamSet::float(ParamId::DutyMax, 1.5), 0.5f32.to_bits()),
        (ParamSet::float(ParamId::DutyMax, 0.0), 0.5f32.to_bits()),
        (
            ParamSet::float(ParamId::DutyMax, f32::NAN),
            0.5f32.to_bits(),
        ),
        (
            ParamSet::float(ParamId::TiltLimitRad, 3.0),
            0.8f32.to_bits(),
        ),
        (
            ParamSet::float(ParamId::TiltLimitRad, f32::INFINITY),
            0.8f32.to_bits(),
        ),
        (ParamSet::int(ParamId::WatchdogTicks, 0), 50),
        (ParamSet::int(ParamId::TickRateHz, 1_000_000), 500),
        (ParamSet::int(ParamId::FailsafeMode, 3), 1),
    ] {
        let v = ask(&mut r, Message::ParamSet(m));
        assert_eq!((v.status, v.value), (ParamStatus::OutOfRange, old), "{m:?}");
    }
    assert_eq!(r.fw.params().duty_max, 0.5);
    assert_eq!(r.fw.params().watchdog_ticks, 50);
    // Unknown id.
    let v = ask(&mut r, Message::ParamGet(ParamGet { id: 99 }));
    assert_eq!((v.status, v.value), (ParamStatus::UnknownId, 0));
    let v = ask(&mut r, Message::ParamSet(ParamSet { id: 0, value: 1 }));
    assert_eq!(v.status, ParamStatus::UnknownId);
    // TickRateHz is Busy while armed; the HelloAck reports the rate in force.
    let a = r.host.arm();
    r.tick(&a);
    let v = ask(
        &mut r,
        Message::ParamSet(ParamSet::int(ParamId::TickRateHz, 200)),
    );
    assert_eq!((v.status, v.value), (ParamStatus::Busy, 500));
    let h = r.host.hello();
    let o = r.tick(&h);
    assert!(o
        .msgs
        .iter()
        .any(|m| matches!(m, Message::HelloAck(a) if a.tick_rate_hz == 500)));
}

/// Raw wire values at both ends of `id`'s protocol range and the nearest ones outside it.
fn range_edges(id: ParamId) -> (Vec<u32>, Vec<u32>) {
    let r = id.range();
    match id.kind() {
        ParamKind::U32 => {
            let (lo, hi) = (r.min as u32, r.max as u32);
            let outside = [lo.checked_sub(1), hi.checked_add(1)];
            (vec![lo, hi], outside.into_iter().flatten().collect())
        }
        ParamKind::F32 => {
            let (lo, hi) = (r.min as f32, r.max as f32);
            let (lo_in, lo_out) = if r.min_exclusive {
                (lo.next_up(), lo)
            } else {
                (lo, lo.next_down())
            };
            (
                vec![lo_in.to_bits(), hi.to_bits()],
                vec![lo_out.to_bits(), hi.next_up().to_bits()],
            )
        }
    }
}

#[test]
fn the_firmware_checks_the_protocols_param_ranges() {
    let mut r = rig();
    let h = r.host.hello();
    r.tick(&h);
    for id in ParamId::ALL {
        let (inside, outside) = range_edges(id);
        if id.read_only() {
            // every set is refused as read-only, in range or not, and answers the value in use
            // (the MCU's gyro bias: 0 without a calibration)
            for raw in inside.into_iter().chain(outside) {
                let f = r.host.frame(&Message::ParamSet(ParamSet {
                    id: id as u8,
                    value: raw,
                }));
                let v = param_values(&r.tick(&f));
                assert_eq!(
                    (v[0].status, v[0].value),
                    (ParamStatus::ReadOnly, 0f32.to_bits()),
                    "{id:?} {raw:#x}"
                );
            }
            continue;
        }
        for raw in inside {
            let f = r.host.frame(&Message::ParamSet(ParamSet {
                id: id as u8,
                value: raw,
            }));
            let v = param_values(&r.tick(&f));
            assert_eq!(
                (v[0].status, v[0].value),
                (ParamStatus::Ok, raw),
                "{id:?} {raw:#x}"
            );
        }
        for raw in outside {
            let before = r.fw.params().get(id);
            let f = r.host.frame(&Message::ParamSet(ParamSet {
                id: id as u8,
                value: raw,
            }));
            let v = param_values(&r.tick(&f));
            assert_eq!(
                (v[0].status, v[0].value),
                (ParamStatus::OutOfRange, before),
                "{id:?} {raw:#x}"
            );
        }
    }
}

#[test]
fn duty_is_clamped_to_duty_max() {
    let mut r = rig();
    let h = r.host.hello();
    let p = r
        .host
        .frame(&Message::ParamSet(ParamSet::float(ParamId::DutyMax, 0.3)));
    r.tick(&[h, p].concat());
    let c = r.host.command(0.9, -1.0, cmd_flags::ARM);
    let o = r.tick(&c);
    assert_eq!(
        r.fw.board().out,
        [MotorOutput::Duty(0.3), MotorOutput::Duty(-0.3)]
    );
    assert_ne!(o.sensor().status & status::DUTY_CLAMPED, 0);
    let c = r.host.command(0.1, -0.1, cmd_flags::ARM);
    assert_eq!(r.tick(&c).sensor().status & status::DUTY_CLAMPED, 0);
    // BRAKE flag shorts the windings.
    let c = r.host.command(0.1, 0.1, cmd_flags::ARM | cmd_flags::BRAKE);
    r.tick(&c);
    assert_eq!(r.fw.board().out, [MotorOutput::Brake; 2]);
    // ARM clear disarms and coasts.
    let c = r.host.command(0.1, 0.1, 0);
    r.tick(&c);
    assert_eq!(r.fw.board().out, [MotorOutput::Coast; 2]);
    assert_eq!(r.fw.state(), State::Disarmed);
}

#[test]
fn corrupted_command_frame_is_ignored() {
    let mut r = rig_with(FailsafeMode::Coast);
    r.connect_and_arm();
    let good = r.host.command(0.2, 0.2, cmd_flags::ARM);
    r.tick(&good);
    let seq_before = r.fw.board().out;
    // Flip a bit in each byte position of a new command in turn: never applied.
    let fresh = r.host.command(-0.7, -0.7, cmd_flags::ARM);
    for i in 0..fresh.len() - 1 {
        let mut bad = fresh.clone();
        bad[i] ^= 0x10;
        let o = r.tick(&bad);
        assert_eq!(o.sensor().cmd_age, Sensor::NO_COMMAND, "byte {i}");
        assert_eq!(r.fw.board().out, seq_before, "byte {i}");
        if i > 40 {
            break;
        }
    }
    // The bad frames did not feed the watchdog: it fires 50 ticks after the good one.
    assert!(r.fw.ticks_since_command() >= 14);
    assert!(r.fw.link_stats().crc_errors + r.fw.link_stats().framing_errors >= 1);
    // The decoder resynchronised: an intact frame is applied (a new one: the first is stale by
    // now, see freshness.rs).
    let fresh = r.host.command(-0.7, -0.7, cmd_flags::ARM);
    let o = r.tick(&fresh);
    assert_eq!(o.sensor().cmd_age, 0);
    assert!(matches!(r.fw.board().out[0], MotorOutput::Duty(d) if (d + 0.7).abs() < 1e-4));
}

#[test]
fn command_with_forbidden_duty_is_refused_with_a_fault() {
    let mut r = rig();
    r.connect_and_arm();
    // Duty -32768 is invalid on the wire; encode_frame refuses it, so build it by hand from a
    // valid frame: payload bytes, seq, CRC-32C, COBS.
    let mut raw = vec![0x11, 0x09, 0x00, 0x00, 0x80, 0x00, 0x10, 0x01, 0x33];
    let crc = ismc_proto::CRC32C.checksum(&raw);
    raw.extend_from_slice(&crc.to_le_bytes());
    let mut wire = vec![0u8; 32];
    let n = cobs::encode(&raw, &mut wire);
    wire.truncate(n);
    wire.push(0);
    let before = r.tick(&[]).sensor().refused_cmds;
    let o = r.tick(&wire);
    assert_eq!(o.faults(), vec![FaultCode::NonFiniteCommand]);
    assert_eq!(o.sensor().cmd_age, Sensor::NO_COMMAND);
    assert_eq!(o.sensor().refused_cmds, before.wrapping_add(1), "counted");
}

#[test]
fn heartbeat_every_k_ticks_and_sensor_every_tick() {
    let mut r = rig();
    let mut hb = Vec::new();
    for k in 0..350u32 {
        let o = r.tick(&[]);
        assert_eq!(o.sensor().tick, k);
        assert_eq!(o.sensor().battery_mv, 12000);
        for m in &o.msgs {
            if let Message::Heartbeat(h) = m {
                hb.push((k, h.tick, h.uptime_ms));
            }
        }
    }
    assert_eq!(
        hb,
        vec![(0, 0, 0), (100, 100, 100), (200, 200, 200), (300, 300, 300)]
    );
}

#[test]
fn imu_failure_latches_imu_read_error() {
    let mut r = rig();
    r.connect_and_arm();
    r.fw.board_mut().imu = None;
    let mut got = None;
    for k in 0..10 {
        let c = r.host.command(0.2, 0.2, cmd_flags::ARM);
        let o = r.tick(&c);
        if o.faults().contains(&FaultCode::ImuReadError) {
            got = Some(k);
            break;
        }
    }
    assert_eq!(got, Some(4), "imu_error_limit = 5 consecutive misses");
    assert_eq!(r.fw.board().out, [MotorOutput::Coast; 2]);
    assert_eq!(r.fw.state(), State::Faulted);
}

#[test]
fn calibration_blocks_arming_and_sets_the_status_bit() {
    let mut r = Rig::new(
        MockBoard::upright(),
        FirmwareConfig {
            gyro_calibration_ticks: 10,
            ..cfg()
        },
    );
    let h = r.host.hello();
    r.tick(&h); // calibration sample 1 of 10
    for _ in 0..9 {
        let a = r.host.arm();
        let s = r.tick(&a).sensor();
        assert_ne!(s.status & status::CALIBRATING, 0);
        assert_eq!(s.status & status::ARMED, 0);
    }
    let a = r.host.arm();
    let s = r.tick(&a).sensor();
    assert_eq!(s.status & status::CALIBRATING, 0);
    assert_ne!(s.status & status::ARMED, 0);
}

#[test]
fn bad_initial_config_is_refused() {
    let e = firmware_bridge::Firmware::new(
        MockBoard::upright(),
        FirmwareConfig {
            duty_max: 2.0,
            ..cfg()
        },
    )
    .unwrap_err();
    assert_eq!(e, firmware_bridge::FirmwareError::Param(ParamId::DutyMax));
    assert_eq!(
        e.to_string(),
        "initial duty_max out of range: allowed > 0 and <= 1"
    );
    let e = firmware_bridge::Firmware::new(
        MockBoard::upright(),
        FirmwareConfig {
            watchdog_ticks: 0,
            ..cfg()
        },
    )
    .unwrap_err();
    assert_eq!(
        e.to_string(),
        "initial watchdog_ticks out of range: allowed 1 ..= 60000 ticks"
    );
    let e = firmware_bridge::Firmware::new(
        MockBoard::upright(),
        FirmwareConfig {
            imu_error_limit: 0,
            ..cfg()
        },
    )
    .unwrap_err();
    assert!(e
        .to_string()
        .starts_with("imu_error_limit must be at least 1"));
    let model = ismc_core::PhysicalParams {
        wheel_radius_m: -1.0,
        ..Default::default()
    };
    let e = firmware_bridge::Firmware::new(MockBoard::upright(), FirmwareConfig { model, ..cfg() })
        .unwrap_err();
    assert_eq!(
        e.to_string(),
        "fallback balance loop refused: model.wheel_radius_m must be a finite number > 0, got -1"
    );
    // the core's own validate() of each config type runs in the firmware's constructor too
    let mut drive = ismc_core::DriveConfig::default();
    drive.motor.gear_efficiency = 1.5;
    let e = firmware_bridge::Firmware::new(MockBoard::upright(), FirmwareConfig { drive, ..cfg() })
        .unwrap_err();
    assert_eq!(
        e.to_string(),
        "fallback balance loop refused: drive.motor.gear_efficiency must be in (0, 1], got 1.5"
    );
    let estimator = ismc_core::EstimatorConfig {
        encoder_sign: [1.0, 0.0],
        ..Default::default()
    };
    let e =
        firmware_bridge::Firmware::new(MockBoard::upright(), FirmwareConfig { estimator, ..cfg() })
            .unwrap_err();
    assert_eq!(
        e.to_string(),
        "fallback balance loop refused: estimator.encoder_sign[1] must be 1 or -1, got 0"
    );
    let mut fallback = firmware_bridge::FallbackConfig::default();
    fallback.gains[2] = f64::NAN;
    let e =
        firmware_bridge::Firmware::new(MockBoard::upright(), FirmwareConfig { fallback, ..cfg() })
            .unwrap_err();
    assert_eq!(
        e.to_string(),
        "fallback balance loop refused: controller: gains: must be a finite number"
    );
}

// ------------------------------------------------------------------ CALIBRATE

const CALIB_TICKS: u32 = 10;

/// Handshake done and the boot calibration (gyro 0, so bias 0) finished.
fn calibrated_rig(mode: FailsafeMode) -> Rig<MockBoard> {
    let mut r = Rig::new(
        MockBoard::upright(),
        FirmwareConfig {
            gyro_calibration_ticks: CALIB_TICKS,
            failsafe_mode: mode,
            ..cfg()
        },
    );
    let h = r.host.hello();
    r.tick(&h);
    for _ in 0..CALIB_TICKS {
        r.tick(&[]);
    }
    assert_eq!(r.fw.status() & status::CALIBRATING, 0, "boot window over");
    r
}

/// The pitch rate the estimator reports for gyro reading `g` with its current bias: it is
/// `gyro_sign * g - bias`, so a reading of 0 shows `-bias`.
fn pitch_rate_for(r: &mut Rig<MockBoard>, g: f32) -> f64 {
    r.fw.board_mut().gyro_pitch(g);
    let c = r.host.command(0.0, 0.0, 0);
    r.tick(&c);
    r.fw.estimate().state[3]
}

#[test]
fn calibrate_opens_a_fresh_window_and_the_bias_is_its_mean() {
    let mut r = calibrated_rig(FailsafeMode::Coast);
    let sign = r.fw.config().estimator.gyro_sign;
    assert_eq!(pitch_rate_for(&mut r, 0.0), 0.0, "boot bias is 0");
    // The tick that carries CALIBRATE samples before the command is handled: its reading (0.5)
    // is not part of the window, and its frame is not flagged.
    r.fw.board_mut().gyro_pitch(0.5);
    let c = r.host.command(0.0, 0.0, cmd_flags::CALIBRATE);
    let s = r.tick(&c).sensor();
    assert_eq!(
        s.status & status::CALIBRATING,
        0,
        "the CALIBRATE tick's own sample is not in the window"
    );
    let mut calibrating = 0;
    // The window's samples: a known offset of 0.03125 rad/s with +-0.015625 ripple.
    let window: Vec<f32> = (0..CALIB_TICKS)
        .map(|k| if k % 2 == 0 { 0.015625 } else { 0.046875 })
        .collect();
    for (k, &g) in window.iter().enumerate() {
        r.fw.board_mut().gyro_pitch(g);
        // ARM every tick: refused on every tick whose sample is in the window
        let a = r.host.arm();
        let s = r.tick(&a).sensor();
        assert_ne!(
            s.status & status::CALIBRATING,
            0,
            "window tick {k}: every frame whose sample is in the window is flagged"
        );
        assert_eq!(s.status & status::ARMED, 0, "window tick {k}: not armed");
        if s.status & status::CALIBRATING != 0 {
            calibrating += 1;
        }
    }
    // N frames flagged: exactly the N ticks whose samples make the window, so a host that
    // averages the flagged frames averages the MCU's samples.
    assert_eq!(
        calibrating, CALIB_TICKS,
        "CALIBRATING for exactly gyro_calibration_ticks"
    );
    // the first tick after the window arms
    let a = r.host.arm();
    let s = r.tick(&a).sensor();
    assert_eq!(s.status & status::CALIBRATING, 0);
    assert_ne!(s.status & status::ARMED, 0);
    let c = r.host.command(0.0, 0.0, 0);
    r.tick(&c);
    let mean = window.iter().map(|&g| sign * f64::from(g)).sum::<f64>() / window.len() as f64;
    assert_eq!(mean, 0.03125 * sign);
    // The estimator now subtracts exactly the window's mean.
    assert_eq!(pitch_rate_for(&mut r, 0.03125), 0.0);
    assert_eq!(pitch_rate_for(&mut r, 0.0), -mean);
}

#[test]
fn calibrate_is_ignored_while_a_window_is_open() {
    let mut r = Rig::new(
        MockBoard::upright(),
        FirmwareConfig {
            gyro_calibration_ticks: CALIB_TICKS,
            ..cfg()
        },
    );
    let h = r.host.hello();
    r.fw.board_mut().gyro_pitch(0.25);
    assert_ne!(r.tick(&h).sensor().status & status::CALIBRATING, 0);
    // CALIBRATE on every tick that finds the boot window open (ticks 1..=N-2; on tick N-1 the
    // last sample closes it before commands are handled): it neither restarts nor lengthens
    // the window, and the bias is the boot window's mean, half 0.25 and half 0.0625.
    let mut calibrating = 1;
    for k in 1..3 * CALIB_TICKS {
        if k == CALIB_TICKS / 2 {
            r.fw.board_mut().gyro_pitch(0.0625);
        }
        let flags = if k + 1 < CALIB_TICKS {
            cmd_flags::CALIBRATE
        } else {
            0
        };
        let c = r.host.command(0.0, 0.0, flags);
        if r.tick(&c).sensor().status & status::CALIBRATING != 0 {
            calibrating += 1;
        }
    }
    // The boot window samples ticks 0..N and reports CALIBRATING on exactly those N ticks.
    assert_eq!(calibrating, CALIB_TICKS);
    let boot_mean = (f64::from(0.25f32) * f64::from(CALIB_TICKS / 2)
        + f64::from(0.0625f32) * f64::from(CALIB_TICKS - CALIB_TICKS / 2))
        / f64::from(CALIB_TICKS);
    let sign = r.fw.config().estimator.gyro_sign;
    assert_eq!(pitch_rate_for(&mut r, 0.0), -sign * boot_mean);
}

#[test]
fn calibrate_is_ignored_while_armed() {
    let mut r = calibrated_rig(FailsafeMode::Coast);
    r.connect_and_arm();
    r.fw.board_mut().gyro_pitch(0.125);
    for _ in 0..2 * CALIB_TICKS {
        let c = r
            .host
            .command(0.2, 0.2, cmd_flags::ARM | cmd_flags::CALIBRATE);
        let s = r.tick(&c).sensor();
        assert_eq!(s.status & status::CALIBRATING, 0);
        assert_ne!(s.status & status::ARMED, 0, "stays armed and driven");
        assert!(matches!(r.fw.board().out[0], MotorOutput::Duty(_)));
    }
    // The bias is still the boot window's (0): the armed ticks' readings were not averaged.
    let sign = r.fw.config().estimator.gyro_sign;
    assert_eq!(pitch_rate_for(&mut r, 0.125), sign * f64::from(0.125f32));
}

#[test]
fn calibrate_is_ignored_while_a_failsafe_runs() {
    let mut r = calibrated_rig(FailsafeMode::Brake);
    r.connect_and_arm();
    let wd = r.fw.params().watchdog_ticks;
    for _ in 0..wd {
        r.tick(&[]);
    }
    assert_eq!(r.fw.state(), State::Failsafe(FailsafePhase::Braking));
    // CALIBRATE (ARM clear) while braking: the host is back, so the failsafe ends, but no
    // window opens; nor does one open while the failsafe result is latched.
    for k in 0..2 * CALIB_TICKS {
        let c = r.host.command(0.0, 0.0, cmd_flags::CALIBRATE);
        let s = r.tick(&c).sensor();
        assert_eq!(s.status & status::CALIBRATING, 0, "tick {k}");
        assert_ne!(s.status & status::FAILSAFE_ACTIVE, 0, "tick {k}");
        assert_eq!(r.fw.state(), State::Failsafe(FailsafePhase::Done));
    }
    // Once CLEAR_FAULTS has ended the failsafe, CALIBRATE opens a window (here in the same
    // command: CLEAR_FAULTS is handled first).
    let c = r
        .host
        .command(0.0, 0.0, cmd_flags::CLEAR_FAULTS | cmd_flags::CALIBRATE);
    let s = r.tick(&c).sensor();
    assert_eq!(s.status & status::FAILSAFE_ACTIVE, 0);
    // the window's first sample is the next tick's
    assert_eq!(s.status & status::CALIBRATING, 0);
    let c = r.host.command(0.0, 0.0, 0);
    assert_ne!(r.tick(&c).sensor().status & status::CALIBRATING, 0);
}

#[test]
fn heartbeat_every_zero_ticks_sends_none() {
    let mut r = Rig::new(
        MockBoard::upright(),
        FirmwareConfig {
            heartbeat_every_ticks: 0,
            ..cfg()
        },
    );
    for k in 0..300u32 {
        let o = r.tick(&[]);
        assert!(
            !o.msgs.iter().any(|m| matches!(m, Message::Heartbeat(_))),
            "a heartbeat at tick {k}"
        );
    }
}

/// A board whose motor driver fails every third write.
struct FlakyDriver {
    inner: MockBoard,
    writes: u32,
}

impl firmware_bridge::Board for FlakyDriver {
    fn encoders(&mut self) -> [i32; 2] {
        self.inner.encoders()
    }
    fn imu(&mut self) -> Option<firmware_bridge::ImuReading> {
        self.inner.imu()
    }
    fn battery_volts(&mut self) -> f32 {
        self.inner.battery_volts()
    }
    fn drive(&mut self, left: MotorOutput, right: MotorOutput) -> bool {
        self.writes += 1;
        self.inner.drive(left, right);
        !self.writes.is_multiple_of(3)
    }
}

#[test]
fn failed_motor_writes_are_counted_and_good_ones_are_not() {
    let mut r = Rig::new(
        FlakyDriver {
            inner: MockBoard::upright(),
            writes: 0,
        },
        cfg(),
    );
    for _ in 0..10 {
        r.tick(&[]);
    }
    assert_eq!(r.fw.board().writes, 10);
    assert_eq!(r.fw.drive_errors(), 3);
}

#[test]
fn a_board_with_a_fixed_tick_rate_refuses_another_rate_and_keeps_its_own() {
    // PROTOCOL.md section 4 (ParamStatus): the virtual robot and the PIL board step their world
    // at the scenario's period, so their firmware refuses a TickRateHz other than its own, and
    // the HelloAck and the timestamps stay as they were; the same rate is accepted.
    let c = FirmwareConfig {
        fixed_tick_rate: true,
        ..cfg()
    };
    let mut r = Rig::new(MockBoard::upright(), c);
    let h = r.host.hello();
    r.tick(&h);
    for (rate, want, keeps) in [
        (500, ParamStatus::OutOfRange, 1000),
        (1000, ParamStatus::Ok, 1000),
    ] {
        let f = r.host.frame(&Message::ParamSet(ParamSet {
            id: ParamId::TickRateHz as u8,
            value: rate,
        }));
        let v = param_values(&r.tick(&f));
        assert_eq!((v[0].status, v[0].value), (want, keeps), "rate {rate}");
        assert_eq!(r.fw.params().tick_rate_hz, 1000);
    }
    let h = r.host.hello();
    let o = r.tick(&h);
    let ack = o.msgs.iter().find_map(|m| match m {
        Message::HelloAck(a) => Some(*a),
        _ => None,
    });
    assert_eq!(ack.map(|a| a.tick_rate_hz), Some(1000));
    // and a board whose clock can change takes the new rate
    let mut r = rig();
    let h = r.host.hello();
    r.tick(&h);
    let f = r.host.frame(&Message::ParamSet(ParamSet {
        id: ParamId::TickRateHz as u8,
        value: 500,
    }));
    let v = param_values(&r.tick(&f));
    assert_eq!((v[0].status, v[0].value), (ParamStatus::Ok, 500));
}

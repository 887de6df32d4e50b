//! Command freshness (PROTOCOL.md section 9): a Command names the Sensor tick it answers; the
//! MCU applies it only within `CommandMaxAgeTicks` of the newest Sensor sent and when it is
//! newer than the last one applied, counts the others, and feeds the watchdog only with fresh
//! ones. Expectations come from the documented rule, with the window read from the config.

mod common;

use common::{cfg, MockBoard, Rig};
use firmware_bridge::{FailsafePhase, MotorOutput, State};
use ismc_proto::{cmd_flags, FailsafeMode, Message, ParamId, ParamSet, Sensor};

fn rig() -> Rig<MockBoard> {
    let mut c = cfg();
    c.failsafe_mode = FailsafeMode::Coast;
    Rig::new(MockBoard::upright(), c)
}

/// The tick of the newest Sensor sent so far (the firmware's next tick minus one).
fn newest_sent(r: &Rig<MockBoard>) -> u16 {
    r.fw.tick_count().wrapping_sub(1) as u16
}

#[test]
fn the_default_window_is_five_ticks() {
    assert_eq!(cfg().command_max_age_ticks, 5);
}

#[test]
fn a_command_is_applied_up_to_the_window_and_refused_one_tick_beyond() {
    let window = cfg().command_max_age_ticks as u16;
    for age in [0, 1, window, window + 1, window + 20] {
        let mut r = rig();
        r.connect_and_arm();
        for _ in 0..30 {
            let a = r.host.arm();
            r.tick(&a);
        }
        // quiet ticks, so that every age tried names a tick after the last command applied
        let a = r.host.arm();
        let mut before = r.tick(&a).sensor();
        for _ in 0..window + 21 {
            before = r.tick(&[]).sensor();
        }
        let c = r
            .host
            .command_naming(newest_sent(&r).wrapping_sub(age), 0.4, 0.4, cmd_flags::ARM);
        let s = r.tick(&c).sensor();
        if age <= window {
            assert_eq!(s.cmd_age, age as u8, "age {age}");
            assert_eq!(s.refused_cmds, before.refused_cmds, "age {age}");
            assert!(
                matches!(r.fw.board().out[0], MotorOutput::Duty(d) if (d - 0.4).abs() < 1e-4),
                "age {age}: {:?}",
                r.fw.board().out
            );
        } else {
            assert_eq!(s.cmd_age, Sensor::NO_COMMAND, "age {age}");
            assert_eq!(
                s.refused_cmds,
                before.refused_cmds.wrapping_add(1),
                "age {age}"
            );
            assert!(
                matches!(r.fw.board().out[0], MotorOutput::Duty(d) if d.abs() < 1e-4),
                "age {age}: the previous duty (0) stays, got {:?}",
                r.fw.board().out
            );
        }
    }
}

#[test]
fn a_replayed_arm_frame_does_not_re_arm() {
    let mut r = rig();
    r.connect_and_arm();
    let arm = r.host.arm(); // the frame an attacker (or a stale buffer) records
    r.tick(&arm);
    assert_eq!(r.fw.state(), State::Armed);
    // the host disarms
    let stop = r.host.command(0.0, 0.0, 0);
    r.tick(&stop);
    assert_eq!(r.fw.state(), State::Disarmed);
    // the recorded ARM frame comes back: at once (not newer than the disarm applied after it),
    // and later (older than the window); never applied, each counted
    for wait in [0, 1, 10, 100] {
        for _ in 0..wait {
            let keep = r.host.command(0.0, 0.0, 0);
            r.tick(&keep);
        }
        let before = r.tick(&[]).sensor().refused_cmds;
        let s = r.tick(&arm).sensor();
        assert_eq!(r.fw.state(), State::Disarmed, "replayed after {wait} ticks");
        assert_eq!(s.status & ismc_proto::status::ARMED, 0);
        assert_eq!(s.refused_cmds, before.wrapping_add(1), "counted");
        assert_eq!(r.fw.board().out, [MotorOutput::Coast; 2]);
    }
    // a fresh ARM still arms
    let a = r.host.arm();
    r.tick(&a);
    assert_eq!(r.fw.state(), State::Armed);
}

#[test]
fn duplicates_and_commands_from_the_future_are_refused() {
    let mut r = rig();
    r.connect_and_arm();
    let a = r.host.command(0.3, 0.3, cmd_flags::ARM);
    let s0 = r.tick(&a).sensor();
    assert_eq!(s0.cmd_age, 0);
    // the same frame again on the next tick: age 1, inside the window, but not newer
    let s = r.tick(&a).sensor();
    assert_eq!(s.cmd_age, Sensor::NO_COMMAND);
    assert_eq!(s.refused_cmds, s0.refused_cmds.wrapping_add(1));
    // a command naming a tick not yet sent
    let future = r
        .host
        .command_naming(newest_sent(&r).wrapping_add(3), 0.1, 0.1, cmd_flags::ARM);
    let s2 = r.tick(&future).sensor();
    assert_eq!(s2.cmd_age, Sensor::NO_COMMAND);
    assert_eq!(s2.refused_cmds, s.refused_cmds.wrapping_add(1));
    // of two fresh commands in one tick, the one naming the newer tick wins, whatever the order
    let newest = newest_sent(&r);
    let older = r
        .host
        .command_naming(newest.wrapping_sub(1), -0.2, -0.2, cmd_flags::ARM);
    let newer = r.host.command_naming(newest, 0.6, 0.6, cmd_flags::ARM);
    let s3 = r.tick(&[newer, older].concat()).sensor();
    assert_eq!(s3.cmd_age, 0);
    assert_eq!(
        s3.refused_cmds, s2.refused_cmds,
        "superseded is not refused"
    );
    assert!(matches!(r.fw.board().out[0], MotorOutput::Duty(d) if (d - 0.6).abs() < 1e-4));
}

#[test]
fn late_commands_do_not_feed_the_watchdog() {
    // The host's commands arrive, but each is one tick older than the window: the watchdog
    // expires on exactly its WatchdogTicks-th tick after the last fresh command.
    let c = cfg();
    let window = c.command_max_age_ticks as u16;
    let mut r = rig();
    r.connect_and_arm();
    let wd = r.fw.params().watchdog_ticks;
    for k in 1..=wd {
        let late = r.host.command_naming(
            newest_sent(&r).wrapping_sub(window + 1),
            0.1,
            0.1,
            cmd_flags::ARM,
        );
        r.tick(&late);
        if k < wd {
            assert_eq!(r.fw.state(), State::Armed, "tick {k}");
        }
    }
    assert_eq!(r.fw.state(), State::Failsafe(FailsafePhase::Done));
}

#[test]
fn a_stale_stop_is_still_honoured() {
    let c = cfg();
    let window = c.command_max_age_ticks as u16;
    let mut r = rig();
    r.connect_and_arm();
    let a = r.host.arm();
    let before = r.tick(&a).sensor().refused_cmds;
    let stop = r
        .host
        .command_naming(newest_sent(&r).wrapping_sub(window + 10), 0.0, 0.0, 0);
    let s = r.tick(&stop).sensor();
    assert_eq!(r.fw.state(), State::Disarmed, "stopping is always safe");
    assert_eq!(s.refused_cmds, before.wrapping_add(1), "but it is counted");
    assert_eq!(s.cmd_age, Sensor::NO_COMMAND);
}

#[test]
fn the_window_is_a_parameter() {
    let mut r = rig();
    let h = r.host.hello();
    let p = r.host.frame(&Message::ParamSet(ParamSet {
        id: ParamId::CommandMaxAgeTicks as u8,
        value: 0,
    }));
    r.tick(&[h, p].concat());
    assert_eq!(r.fw.params().command_max_age_ticks, 0);
    // window 0: only a command answering the newest sensor is applied
    let late = r
        .host
        .command_naming(newest_sent(&r).wrapping_sub(1), 0.0, 0.0, cmd_flags::ARM);
    r.tick(&late);
    assert_eq!(r.fw.state(), State::Disarmed);
    let a = r.host.arm();
    r.tick(&a);
    assert_eq!(r.fw.state(), State::Armed);
}

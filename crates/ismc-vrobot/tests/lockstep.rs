//! Lock-step (PROTOCOL.md section 10): only a Command frame ticks the virtual robot; a Hello, a
//! parameter request, a heartbeat, a damaged frame and a stray 0x00 are answered (or ignored)
//! without a tick, over serial and over CAN.

mod common;

use ismc_proto::{
    encode_frame, CanFrame, CanReceiver, Command, FrameDecoder, Heartbeat, Hello, Message,
    ParamGet, ParamId, CAN_OFF_COMMAND, DEFAULT_CAN_BASE, MAX_FRAME_LEN,
};
use ismc_sim::PlantConfig;
use ismc_vrobot::{CanAdapter, VirtualRobot, VirtualRobotOptions};

fn robot() -> VirtualRobot {
    let sc = common::dc_scenario(PlantConfig::default(), 0.0);
    VirtualRobot::new(&sc, VirtualRobotOptions::default()).expect("a valid scenario")
}

fn frame(m: &Message, seq: u8) -> Vec<u8> {
    let mut buf = [0u8; MAX_FRAME_LEN];
    let n = encode_frame(m, seq, &mut buf).unwrap();
    buf[..n].to_vec()
}

fn decoded(bytes: &[u8]) -> Vec<Message> {
    FrameDecoder::new()
        .feed(bytes)
        .map(|r| r.expect("the robot's frames decode").1)
        .collect()
}

fn command(tick: u16) -> Message {
    Message::Command(Command {
        tick,
        duty_left: 0,
        duty_right: 0,
        flags: 0,
    })
}

#[test]
fn only_commands_tick_over_serial() {
    let mut r = robot();
    let mut tx = Vec::new();
    // the hello is answered at once, without a tick
    let n = r.lockstep(&frame(&Message::Hello(Hello::new(9)), 0), &mut tx);
    assert_eq!((n, r.ticks()), (0, 0));
    assert!(matches!(decoded(&tx)[..], [Message::HelloAck(_)]));
    // a parameter request, a heartbeat, a stray 0x00 and a damaged command: no tick
    tx.clear();
    let get = frame(
        &Message::ParamGet(ParamGet {
            id: ParamId::WatchdogTicks as u8,
        }),
        1,
    );
    let hb = frame(
        &Message::Heartbeat(Heartbeat {
            tick: 0,
            uptime_ms: 0,
        }),
        2,
    );
    let mut damaged = frame(&command(0), 3);
    damaged[2] ^= 0x40;
    let n = r.lockstep(&[get, hb, vec![0], damaged].concat(), &mut tx);
    assert_eq!((n, r.ticks()), (0, 0));
    assert!(matches!(decoded(&tx)[..], [Message::ParamValue(_)]));
    // a command ticks once, and its tick's Sensor comes back; a command split over two calls
    // ticks when its delimiter arrives
    tx.clear();
    let c = frame(&command(0), 4);
    assert_eq!(r.lockstep(&c[..3], &mut tx), 0);
    assert_eq!(r.lockstep(&c[3..], &mut tx), 1);
    assert_eq!(r.ticks(), 1);
    assert!(decoded(&tx)
        .iter()
        .any(|m| matches!(m, Message::Sensor(s) if s.tick == 0)));
    // two commands in one call: two ticks
    tx.clear();
    let two = [frame(&command(0), 5), frame(&command(1), 6)].concat();
    assert_eq!(r.lockstep(&two, &mut tx), 2);
    assert_eq!(r.ticks(), 3);
}

#[test]
fn only_commands_tick_over_can() {
    let mut r = robot();
    let base = DEFAULT_CAN_BASE;
    let mut can = CanAdapter::new(base, false).unwrap();
    let enc = |m: &Message| ismc_proto::can_encode_message(m, base, false).unwrap();
    let mut host = CanReceiver::new(base).unwrap();
    let mut tx = Vec::new();
    let hello = enc(&Message::Hello(Hello::new(9)));
    assert_eq!(can.lockstep(&mut r, hello.as_slice(), &mut tx), 0);
    let got: Vec<Message> = tx.iter().filter_map(|f| host.push(f)?.ok()).collect();
    assert!(matches!(got[..], [Message::HelloAck(_)]), "{got:?}");
    assert_eq!(r.ticks(), 0);
    tx.clear();
    let get = enc(&Message::ParamGet(ParamGet {
        id: ParamId::DutyMax as u8,
    }));
    assert_eq!(can.lockstep(&mut r, get.as_slice(), &mut tx), 0);
    assert_eq!(r.ticks(), 0);
    let cmd: Vec<CanFrame> = enc(&command(0)).as_slice().to_vec();
    assert_eq!(cmd[0].id, base + CAN_OFF_COMMAND);
    assert_eq!(can.lockstep(&mut r, &cmd, &mut tx), 1);
    assert_eq!(r.ticks(), 1);
}

//! The real-time runner on its own thread, over a socket pair standing in for the pty (the
//! runner reads and writes its master fd the same way): the serial and slcan byte paths,
//! stopping on request, at `max_ticks` and on an I/O error, with the robot handed back. No
//! timing is asserted: counts only.

use std::io::Write;
use std::os::unix::net::UnixStream;
use std::time::Duration;

use ismc_proto::{encode_frame, CanFrame, CanReceiver, FrameDecoder, Hello, Message};
use ismc_vrobot::realtime::{RealtimeLink, RealtimeOptions, RealtimeRunner, StopReason};

mod common;

use common::realtime::{push_slcan_hello, read_until, robot, slcan_runner};

#[test]
fn serial_the_robot_answers_the_hello_and_stops_at_max_ticks() {
    let (mut host, master) = UnixStream::pair().unwrap();
    let opts = RealtimeOptions {
        max_ticks: Some(300),
        ..RealtimeOptions::default()
    };
    let runner =
        RealtimeRunner::start(robot(), RealtimeLink::Serial, master.into(), None, opts).unwrap();
    let mut buf = [0u8; 64];
    let n = encode_frame(&Message::Hello(Hello::new(0x77)), 0, &mut buf).unwrap();
    host.write_all(&buf[..n]).unwrap();
    let got = read_until(&mut host, |b| {
        FrameDecoder::new()
            .feed(b)
            .flatten()
            .any(|(_, m)| matches!(m, Message::HelloAck(_)))
    });
    let msgs: Vec<Message> = FrameDecoder::new()
        .feed(&got)
        .flatten()
        .map(|(_, m)| m)
        .collect();
    let ack = msgs.iter().find_map(|m| match m {
        Message::HelloAck(a) => Some(*a),
        _ => None,
    });
    assert_eq!(ack.expect("a HelloAck").nonce, 0x77);
    while !runner.wait_timeout(Duration::from_millis(50)) {}
    assert!(runner.is_finished());
    let out = runner.finish();
    assert_eq!(out.reason, StopReason::MaxTicks);
    // the robot came back with its whole record: one truth row per tick
    assert_eq!(out.robot.ticks(), 300);
    assert_eq!(out.robot.truth().tick.len(), 300);
    assert_eq!(out.stats.count, 300);
    assert_eq!(out.sched, "SCHED_OTHER");
    assert!(out.can.is_none() && out.slcan.is_none());
    assert_eq!(out.io.bytes_in, n as u64);
    assert!(out.io.bytes_out >= got.len() as u64);
}

#[test]
fn slcan_the_adapter_opens_and_the_robot_answers_over_can() {
    let (mut host, master) = UnixStream::pair().unwrap();
    let runner = slcan_runner(master);
    let mut lines = b"V\rS8\rO\r".to_vec();
    push_slcan_hello(0x55, &mut lines);
    host.write_all(&lines).unwrap();
    let got = read_until(&mut host, |b| {
        b.iter().filter(|&&c| c == b'\r').count() > 40
    });
    assert!(
        got.starts_with(b"V0101\r\r\rz\r"),
        "{:?}",
        String::from_utf8_lossy(&got)
    );
    // the robot's frames come back as slcan lines of the node's ids; the host decodes them
    let mut rx = CanReceiver::new(0x100).unwrap();
    let mut acked = false;
    for line in got
        .split(|&c| c == b'\r')
        .filter(|l| l.first() == Some(&b't'))
    {
        let hex = |s: &[u8]| u32::from_str_radix(std::str::from_utf8(s).unwrap(), 16).unwrap();
        let (id, n) = (hex(&line[1..4]) as u16, hex(&line[4..5]) as usize);
        let data: Vec<u8> = (0..n)
            .map(|i| hex(&line[5 + 2 * i..7 + 2 * i]) as u8)
            .collect();
        let f = CanFrame::classic(id, &data).unwrap();
        if let Some(Ok(Message::HelloAck(a))) = rx.push(&f) {
            acked |= a.nonce == 0x55;
        }
    }
    assert!(acked, "no HelloAck over slcan");
    runner.request_stop();
    let out = runner.finish();
    assert_eq!(out.reason, StopReason::Stopped);
    let st = out.slcan.expect("slcan counters");
    assert_eq!(st.frames_from_host, 1);
    assert!(st.frames_to_host > 1);
    assert_eq!(st.bad_lines, 0);
    assert!(out.can.is_some());
    assert_eq!(out.stats.count, out.robot.ticks());
}

#[test]
fn output_nobody_reads_is_dropped_and_the_robot_keeps_its_clock() {
    // the host never reads: the socket buffer fills and the rest of the output is dropped
    // (no follower fd to flush here), the loop does not block on it
    let (host, master) = UnixStream::pair().unwrap();
    let opts = RealtimeOptions {
        max_ticks: Some(2000),
        spin_margin_ns: 0,
        ..RealtimeOptions::default()
    };
    let runner =
        RealtimeRunner::start(robot(), RealtimeLink::Serial, master.into(), None, opts).unwrap();
    // the robot only streams once it has a host: say hello, then go silent
    let mut buf = [0u8; 64];
    let n = encode_frame(&Message::Hello(Hello::new(1)), 0, &mut buf).unwrap();
    (&host).write_all(&buf[..n]).unwrap();
    while !runner.wait_timeout(Duration::from_millis(50)) {}
    let out = runner.finish();
    assert_eq!(
        (out.reason, out.robot.ticks()),
        (StopReason::MaxTicks, 2000)
    );
    assert!(out.io.bytes_out > 0);
    assert!(out.io.dropped_bytes > 0, "{:?}", out.io);
    assert_eq!(out.io.flushes, 0);
    drop(host);
}

#[test]
fn an_io_error_stops_the_runner_with_the_robot_handed_back() {
    // a pipe's write end cannot be read: the first tick's read fails (EBADF)
    let (_reader, writer) = std::io::pipe().unwrap();
    let runner = RealtimeRunner::start(
        robot(),
        RealtimeLink::Serial,
        writer.into(),
        None,
        RealtimeOptions::default(),
    )
    .unwrap();
    assert!(runner.wait_timeout(Duration::from_secs(20)));
    let out = runner.finish();
    match &out.reason {
        StopReason::Error(m) => assert!(m.contains("I/O error on the pty"), "{m}"),
        r => panic!("{r:?}"),
    }
    assert_eq!((out.stats.count, out.robot.ticks()), (1, 0));
}

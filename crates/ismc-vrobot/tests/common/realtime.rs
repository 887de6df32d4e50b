//! Shared by the real-time runner's tests (`tests/realtime.rs`, `tests/realtime_io.rs`): the
//! robot they run, an slcan runner on a socket pair, the Hello as slcan lines, and reading the
//! host's end until a condition holds.

// each test file compiles this module on its own and uses only some of it
#![allow(dead_code)]

use std::io::Read;
use std::os::unix::net::UnixStream;
use std::time::{Duration, Instant};

use ismc_proto::{can_encode_message, Hello, Message};
use ismc_sim::PlantConfig;
use ismc_vrobot::realtime::{RealtimeLink, RealtimeOptions, RealtimeRunner};
use ismc_vrobot::slcan::encode_slcan_line;
use ismc_vrobot::{CanAdapter, VirtualRobot, VirtualRobotOptions};

/// How long a test waits before it calls the runner hung: longer than any healthy run here
/// takes, so only a hang exceeds it.
pub const HANG: Duration = Duration::from_secs(20);

/// The CAN node base id of the slcan runs.
pub const BASE: u16 = 0x100;

/// The robot of the runner tests: streams once a host says hello, ticks on its own clock.
pub fn robot() -> VirtualRobot {
    let opts = VirtualRobotOptions {
        lockstep: false,
        ..VirtualRobotOptions::default()
    };
    VirtualRobot::new(&super::dc_scenario(PlantConfig::default(), 0.0), opts)
        .expect("a valid scenario")
}

/// A runner serving [`robot`] as a classic-CAN slcan adapter (FD capable) at [`BASE`] on
/// `master`, with the default options; the host's end is the other side of the pair.
pub fn slcan_runner(master: UnixStream) -> RealtimeRunner {
    let link = RealtimeLink::Slcan {
        can: Box::new(CanAdapter::new(BASE, false).unwrap()),
        fd_capable: true,
    };
    RealtimeRunner::start(
        robot(),
        link,
        master.into(),
        None,
        RealtimeOptions::default(),
    )
    .unwrap()
}

/// Appends the Hello with `nonce` as the node's classic CAN frames, one slcan line each.
pub fn push_slcan_hello(nonce: u32, lines: &mut Vec<u8>) {
    let hello = Message::Hello(Hello::new(nonce));
    for f in can_encode_message(&hello, BASE, false).unwrap().as_slice() {
        assert!(encode_slcan_line(f, lines), "the Hello's frames are legal");
        lines.push(b'\r');
    }
}

/// Read from the host's end until `done(bytes)` or [`HANG`].
pub fn read_until(host: &mut UnixStream, done: impl Fn(&[u8]) -> bool) -> Vec<u8> {
    host.set_read_timeout(Some(Duration::from_millis(20)))
        .unwrap();
    let mut got = Vec::new();
    let mut buf = [0u8; 4096];
    let t0 = Instant::now();
    while !done(&got) && t0.elapsed() < HANG {
        if let Ok(n) = host.read(&mut buf) {
            got.extend_from_slice(&buf[..n]);
        }
    }
    got
}

//! The real-time runner's clock, pty I/O and thread control, and the system calls under them
//! (`ismc_vrobot::realtime`, `ismc_vrobot::rtsys`).
//!
//! - [`Ticker`] over a scripted fake clock: the deadline arithmetic, lateness and sleeps are
//!   closed forms of the fake clock's read cost and sleep overshoot, from the doc comments
//!   (deadline `k` is `start + (k + 1) * period`; sleep until the spin margin before it, then
//!   spin; a late deadline is served at once).
//! - [`RealtimeRunner`] over socket pairs and raw ptys: the byte counts and flushes are what
//!   the docs of `IoStats` and the module say (output nobody reads is dropped after a flush of
//!   the follower's queue; a master with no client reads as nothing; a write error ends the
//!   loop), the pty behaviour is Linux's.
//! - `rtsys`: POSIX/Linux semantics of `fcntl`, `tcflush`, `pthread_setschedparam`,
//!   `mlockall` and `clock_nanosleep`.
//!
//! No duration is asserted beyond "not before a deadline" (causality) and "within a timeout
//! only a hang exceeds".
//!
//! The pty, fd, capability and rlimit set-up calls are raw `libc` calls; every `unsafe` block
//! says why it is sound.
#![allow(unsafe_code)]

use std::cell::{Cell, RefCell};
use std::io::{ErrorKind, Read, Write};
use std::net::Shutdown;
use std::os::fd::{AsFd, AsRawFd, BorrowedFd, FromRawFd, OwnedFd, RawFd};
use std::os::unix::fs::OpenOptionsExt;
use std::os::unix::net::UnixStream;
use std::rc::Rc;
use std::time::{Duration, Instant};

use ismc_proto::{encode_frame, Hello, Message};
use ismc_vrobot::realtime::{
    Clock, MonotonicClock, RealtimeLink, RealtimeOptions, RealtimeOutcome, RealtimeRunner,
    StopReason, Ticker,
};
use ismc_vrobot::rtsys;

mod common;

use common::realtime::{push_slcan_hello, read_until, robot, slcan_runner, HANG};

// ---------------------------------------------------------------------------------------------
// helpers

/// Fake integer-nanosecond time: each read costs `read_cost_ns`; a sleep goes to its target
/// (or stays, if the target has passed) plus `overshoot_ns`, and is recorded.
#[derive(Clone)]
struct ScriptedClock {
    t: Rc<Cell<i64>>,
    read_cost_ns: i64,
    overshoot_ns: i64,
    sleeps: Rc<RefCell<Vec<i64>>>,
}

impl ScriptedClock {
    fn new(start_ns: i64, read_cost_ns: i64, overshoot_ns: i64) -> Self {
        Self {
            t: Rc::new(Cell::new(start_ns)),
            read_cost_ns,
            overshoot_ns,
            sleeps: Rc::new(RefCell::new(Vec::new())),
        }
    }
    fn advance(&self, ns: i64) {
        self.t.set(self.t.get() + ns);
    }
    fn sleep_count(&self) -> usize {
        self.sleeps.borrow().len()
    }
}

impl Clock for ScriptedClock {
    fn now_ns(&mut self) -> i64 {
        self.advance(self.read_cost_ns);
        self.t.get()
    }
    fn sleep_until_ns(&mut self, t_ns: i64) {
        self.sleeps.borrow_mut().push(t_ns);
        self.t.set(self.t.get().max(t_ns) + self.overshoot_ns);
    }
}

const P: i64 = 1_000_000;
const T0: i64 = 1_000_000_000_000;

fn hello_bytes(nonce: u32) -> Vec<u8> {
    let mut buf = [0u8; 64];
    let n = encode_frame(&Message::Hello(Hello::new(nonce)), 0, &mut buf).unwrap();
    buf[..n].to_vec()
}

fn serial_runner(
    master: OwnedFd,
    follower: Option<OwnedFd>,
    max_ticks: Option<u64>,
) -> RealtimeRunner {
    let opts = RealtimeOptions {
        max_ticks,
        ..RealtimeOptions::default()
    };
    RealtimeRunner::start(robot(), RealtimeLink::Serial, master, follower, opts).unwrap()
}

/// Wait for the loop to end (a hang fails), then take the outcome.
fn finish_when_done(runner: RealtimeRunner) -> RealtimeOutcome {
    assert!(runner.wait_timeout(HANG), "the runner did not end");
    assert!(runner.is_finished());
    runner.finish()
}

/// A pty pair in raw mode (no echo, no line editing), both ends open: `(master, follower)`.
fn raw_pty() -> (OwnedFd, OwnedFd) {
    // SAFETY: an all-zero termios is a valid value to hand to cfmakeraw, which sets its fields.
    let mut tio: libc::termios = unsafe { std::mem::zeroed() };
    // SAFETY: `tio` is a valid, writable termios that outlives the call.
    unsafe { libc::cfmakeraw(&mut tio) };
    let (mut m, mut f): (libc::c_int, libc::c_int) = (-1, -1);
    // SAFETY: the fd pointers are valid and writable; the name may be null; `tio` is a valid
    // termios and the window size may be null; all outlive the call.
    let r = unsafe { libc::openpty(&mut m, &mut f, std::ptr::null_mut(), &tio, std::ptr::null()) };
    assert_eq!(r, 0, "openpty: {}", std::io::Error::last_os_error());
    // SAFETY: openpty succeeded: `m` and `f` are fresh open fds that nothing else owns.
    unsafe { (OwnedFd::from_raw_fd(m), OwnedFd::from_raw_fd(f)) }
}

/// `fcntl(F_GETFL)` of `fd`.
fn status_flags(fd: BorrowedFd<'_>) -> libc::c_int {
    // SAFETY: the fd is open for the call (borrowed); F_GETFL only reads the status flags.
    let fl = unsafe { libc::fcntl(fd.as_raw_fd(), libc::F_GETFL) };
    assert!(fl >= 0, "F_GETFL: {}", std::io::Error::last_os_error());
    fl
}

/// Read everything `fd` offers now (non-blocking), counting the bytes.
fn drain(file: &mut std::fs::File) -> usize {
    let mut buf = [0u8; 4096];
    let mut total = 0;
    loop {
        match file.read(&mut buf) {
            Ok(0) => return total,
            Ok(n) => total += n,
            Err(e) if e.kind() == ErrorKind::Interrupted => {}
            // WouldBlock: nothing more now; EIO: the master has gone
            Err(_) => return total,
        }
    }
}

/// `(dev, ino)` of an open fd.
fn file_id(fd: RawFd) -> (u64, u64) {
    // SAFETY: an all-zero stat is a valid value for fstat to overwrite.
    let mut st: libc::stat = unsafe { std::mem::zeroed() };
    // SAFETY: `st` is a valid, writable stat that outlives the call; fstat fails cleanly on a
    // bad fd.
    let r = unsafe { libc::fstat(fd, &mut st) };
    assert_eq!(r, 0, "fstat: {}", std::io::Error::last_os_error());
    #[allow(clippy::unnecessary_cast)]
    (st.st_dev as u64, st.st_ino as u64)
}

// ---------------------------------------------------------------------------------------------
// Ticker over a scripted clock

#[test]
fn the_ticker_reports_the_period_it_was_given() {
    for period in [1, 999_983, 2 * P] {
        let tk = Ticker::new(ScriptedClock::new(T0, 1, 0), period, 0, Some(T0));
        assert_eq!(tk.period_ns(), period);
        assert_eq!(tk.deadline_ns(0), T0 + period);
    }
}

#[test]
fn a_deadline_already_passed_is_served_at_once_without_a_sleep() {
    // sleeps overshoot by 50 us, within the 200 us spin margin: the first deadline is hit
    // exactly (the spin ends on it, the reads costing 1 us)
    let (c, overshoot, margin) = (1_000, 50_000, 200_000);
    let clock = ScriptedClock::new(T0, c, overshoot);
    let mut tk = Ticker::new(clock.clone(), P, margin, Some(T0));
    let first = tk.wait();
    assert_eq!((first.tick, first.missed, first.lateness_ns), (0, 0, 0));
    assert_eq!(*clock.sleeps.borrow(), vec![T0 + P - margin]);
    // a step of 3.5 periods: deadline 1 is 2.5 periods (+ the read) behind; 2 are skipped and
    // deadline 3 is served at once, half a period and one read late, with no sleep (a sleep
    // would add its overshoot)
    clock.advance(3 * P + P / 2);
    let late = tk.wait();
    assert_eq!((late.tick, late.missed), (3, 2));
    assert_eq!(late.deadline_ns, T0 + 4 * P);
    assert_eq!(late.lateness_ns, P / 2 + c);
    assert_eq!(clock.sleep_count(), 1, "{:?}", clock.sleeps.borrow());
}

#[test]
fn with_just_the_spin_margin_left_the_ticker_spins_and_does_not_sleep() {
    // the first read lands exactly `margin` before the deadline: the sleep target has come
    // already, so it spins; a sleep there would overshoot by 2 periods (a VM stall)
    let c = 1_000;
    let margin = P - c;
    let clock = ScriptedClock::new(T0, c, 2 * P);
    let mut tk = Ticker::new(clock.clone(), P, margin, Some(T0));
    let info = tk.wait();
    assert_eq!((info.tick, info.missed, info.lateness_ns), (0, 0, 0));
    assert_eq!(clock.sleep_count(), 0, "{:?}", clock.sleeps.borrow());
    assert_eq!(clock.t.get(), T0 + P);
}

#[test]
fn the_monotonic_clock_sleeps_until_its_absolute_deadline() {
    let mut clock = MonotonicClock;
    let target = clock.now_ns() + 50_000_000;
    clock.sleep_until_ns(target);
    assert!(clock.now_ns() >= target);
    // and the same through rtsys, on the same clock
    let target = rtsys::monotonic_ns() + 20_000_000;
    rtsys::sleep_until_ns(target);
    assert!(rtsys::monotonic_ns() >= target);
}

// ---------------------------------------------------------------------------------------------
// RealtimeRunner: thread control

#[test]
fn a_runner_without_max_ticks_runs_until_asked_to_stop() {
    let (_host, master) = UnixStream::pair().unwrap();
    let runner = serial_runner(master.into(), None, None);
    // nothing ends an unbounded loop but a stop request
    assert!(!runner.is_finished());
    assert!(!runner.wait_timeout(Duration::from_millis(30)));
    assert!(!runner.is_finished());
    runner.request_stop();
    let out = finish_when_done(runner);
    assert_eq!(out.reason, StopReason::Stopped);
    // every deadline served was stepped
    assert_eq!(out.stats.count, out.robot.ticks());
}

#[test]
fn dropping_a_runner_stops_its_thread_and_closes_the_pty() {
    let (mut host, master) = UnixStream::pair().unwrap();
    let runner = serial_runner(master.into(), None, None);
    drop(runner);
    // the thread owned the only other end: once it has stopped, the host reads end of file
    // (no Hello was sent, so the robot wrote nothing before)
    host.set_read_timeout(Some(HANG)).unwrap();
    let mut buf = [0u8; 64];
    let r = host.read(&mut buf);
    assert_eq!(r.map_err(|e| e.kind()), Ok(0), "the pty is still open");
}

// ---------------------------------------------------------------------------------------------
// RealtimeRunner: the pty

#[test]
fn a_master_whose_follower_is_closed_reads_as_nothing() {
    // no client and no follower kept: the master's reads fail with EIO, which reads as
    // nothing rather than as an error
    let (master, follower) = raw_pty();
    drop(follower);
    let out = finish_when_done(serial_runner(master, None, Some(50)));
    assert_eq!(out.reason, StopReason::MaxTicks);
    assert_eq!((out.robot.ticks(), out.io.bytes_in), (50, 0));
}

#[test]
fn a_write_error_ends_the_loop_with_the_error() {
    // the runner's end may not write (shut down for writing): its answer to the Hello fails
    // with EPIPE, an I/O error that is neither "would block" nor EIO
    let (host, master) = UnixStream::pair().unwrap();
    master.shutdown(Shutdown::Write).unwrap();
    (&host).write_all(&hello_bytes(3)).unwrap();
    let out = finish_when_done(serial_runner(master.into(), None, None));
    match &out.reason {
        StopReason::Error(m) => {
            assert!(m.contains("I/O error on the pty"), "{m}");
            assert!(
                m.contains(&std::io::Error::from_raw_os_error(libc::EPIPE).to_string()),
                "{m}"
            );
        }
        r => panic!("{r:?}"),
    }
    assert_eq!(out.io.bytes_out, 0);
}

#[test]
fn a_hung_up_pty_drops_the_output_and_does_not_end_the_loop() {
    // TIOCVHANGUP on the master (needs CAP_SYS_ADMIN, tty_ioctl(4)) hangs up every fd of it:
    // reads then give end of file and writes EIO, which the runner takes as "nobody reads" and
    // not as an error
    let (master, follower) = raw_pty();
    let watch = rtsys::dup_fd(master.as_raw_fd()).unwrap();
    rtsys::set_nonblocking(follower.as_fd()).unwrap();
    let mut client = std::fs::File::from(follower);
    client.write_all(&hello_bytes(5)).unwrap();
    let runner = serial_runner(master, None, None);
    // the robot streams once it has read the Hello
    let t0 = Instant::now();
    while drain(&mut client) == 0 && t0.elapsed() < HANG {
        std::thread::sleep(Duration::from_millis(1));
    }
    let may_hang_up = thread_caps()[0].effective & CAP_SYS_ADMIN_BIT != 0;
    // SAFETY: `watch` is open for the call; TIOCVHANGUP takes no argument.
    let r = unsafe { libc::ioctl(watch.as_raw_fd(), libc::TIOCVHANGUP) };
    if may_hang_up {
        assert_eq!(r, 0, "TIOCVHANGUP: {}", std::io::Error::last_os_error());
    } else {
        assert_eq!(
            std::io::Error::last_os_error().raw_os_error(),
            Some(libc::EPERM)
        );
    }
    // ticks on the hung-up pty (the robot writes every tick)
    std::thread::sleep(Duration::from_millis(100));
    runner.request_stop();
    let out = finish_when_done(runner);
    assert_eq!(out.reason, StopReason::Stopped);
    assert!(out.io.bytes_out > 0, "{:?}", out.io);
}

#[test]
fn one_tick_reads_at_most_64_kib() {
    // 16 full 4096-byte reads reach the per-tick cap (a Unix stream socket fills each read
    // from what is queued); the rest waits for the next tick, which never comes here
    let (host, master) = UnixStream::pair().unwrap();
    host.set_nonblocking(true).unwrap();
    let junk = vec![0x55u8; 100_000];
    let mut sent = 0;
    while sent < junk.len() {
        match (&host).write(&junk[sent..]) {
            Ok(n) => sent += n,
            Err(e) if e.kind() == ErrorKind::Interrupted => {}
            Err(_) => break,
        }
    }
    assert!(sent >= 70_000, "the socket took only {sent} bytes");
    let out = finish_when_done(serial_runner(master.into(), None, Some(1)));
    assert_eq!(out.reason, StopReason::MaxTicks);
    assert_eq!(out.io.bytes_in, 1 << 16);
}

#[test]
fn output_a_client_reads_is_neither_flushed_nor_dropped() {
    // a short run (300 ticks: far less than the pty holds) with a client reading the follower
    let (master, follower) = raw_pty();
    let kept = rtsys::dup_fd(follower.as_raw_fd()).unwrap();
    rtsys::set_nonblocking(follower.as_fd()).unwrap();
    let mut client = std::fs::File::from(follower);
    client.write_all(&hello_bytes(9)).unwrap();
    let runner = serial_runner(master, Some(kept), Some(300));
    let t0 = Instant::now();
    let mut read = 0;
    while !runner.wait_timeout(Duration::from_millis(5)) && t0.elapsed() < HANG {
        read += drain(&mut client);
    }
    let out = finish_when_done(runner);
    assert_eq!(out.reason, StopReason::MaxTicks);
    assert!(read > 0, "the client heard nothing");
    assert!(out.io.bytes_out >= read as u64, "{:?}, read {read}", out.io);
    assert_eq!(
        (out.io.flushes, out.io.dropped_bytes),
        (0, 0),
        "{:?}",
        out.io
    );
}

#[test]
fn output_nobody_reads_is_flushed_from_the_followers_queue() {
    // the client says hello and never reads: once the pty is full, the runner flushes the
    // follower's input queue and writes the tick's output again
    let (master, follower) = raw_pty();
    let kept = rtsys::dup_fd(follower.as_raw_fd()).unwrap();
    let mut client = std::fs::File::from(follower);
    client.write_all(&hello_bytes(11)).unwrap();
    let out = finish_when_done(serial_runner(master, Some(kept), Some(2000)));
    assert_eq!(out.reason, StopReason::MaxTicks);
    assert!(out.io.flushes >= 1, "{:?}", out.io);
    assert!(out.io.bytes_out > 0, "{:?}", out.io);
    drop(client);
}

#[test]
fn slcan_timestamps_count_milliseconds_since_the_run_began() {
    // The adapter's clock starts before the loop's first tick, so before the host hears the
    // reply to its first line (at `r1`); the robot's frames are sent only once the channel is
    // open and the robot has a host, both asked for at `s2`. So every frame's timestamp lies
    // between floor((s2 - r1) / 1 ms) and the time since before the runner started.
    let (mut host, master) = UnixStream::pair().unwrap();
    let before = Instant::now();
    let runner = slcan_runner(master);
    host.write_all(b"S8\rZ1\r").unwrap();
    read_until(&mut host, |b| {
        b.iter().filter(|&&c| c == b'\r').count() >= 2
    });
    let r1 = Instant::now();
    std::thread::sleep(Duration::from_millis(100));
    let mut lines = b"O\r".to_vec();
    push_slcan_hello(0x42, &mut lines);
    let s2 = Instant::now();
    host.write_all(&lines).unwrap();
    let got = read_until(&mut host, |b| {
        b.split(|&c| c == b'\r')
            .filter(|l| l.first() == Some(&b't'))
            .count()
            > 30
    });
    runner.request_stop();
    let out = finish_when_done(runner);
    assert_eq!(out.reason, StopReason::Stopped);
    let elapsed_ms = before.elapsed().as_millis() as u64;
    assert!(elapsed_ms < 60_000, "a hang: the timestamps wrap at 60 s");
    let stamps: Vec<u64> = got
        .split(|&c| c == b'\r')
        .filter(|l| l.first() == Some(&b't') && l.len() > 9)
        .map(|l| {
            let ts = std::str::from_utf8(&l[l.len() - 4..]).unwrap();
            u64::from_str_radix(ts, 16).unwrap()
        })
        .collect();
    assert!(stamps.len() > 30, "{} frames", stamps.len());
    let lower = (s2 - r1).as_millis() as u64;
    assert!(lower >= 100);
    assert!(
        stamps.iter().all(|s| (lower..=elapsed_ms).contains(s)),
        "timestamps {stamps:?}, want {lower}..={elapsed_ms}"
    );
}

// ---------------------------------------------------------------------------------------------
// rtsys

#[test]
fn set_nonblocking_sets_o_nonblock_and_keeps_it_when_set_again() {
    // a pipe's read end: its status flags are O_RDONLY, which is 0
    let (reader, _writer) = std::io::pipe().unwrap();
    assert_eq!(status_flags(reader.as_fd()) & libc::O_NONBLOCK, 0);
    rtsys::set_nonblocking(reader.as_fd()).unwrap();
    assert_ne!(status_flags(reader.as_fd()) & libc::O_NONBLOCK, 0);
    rtsys::set_nonblocking(reader.as_fd()).unwrap();
    assert_ne!(status_flags(reader.as_fd()) & libc::O_NONBLOCK, 0);
    // the access mode is untouched
    assert_eq!(
        status_flags(reader.as_fd()) & libc::O_ACCMODE,
        libc::O_RDONLY
    );
}

#[test]
fn set_nonblocking_reports_a_refused_f_setfl() {
    // an O_PATH fd takes F_GETFL but refuses F_SETFL with EBADF (open(2))
    let f = std::fs::OpenOptions::new()
        .read(true)
        .custom_flags(libc::O_PATH)
        .open("/")
        .unwrap();
    let e = rtsys::set_nonblocking(f.as_fd()).unwrap_err();
    assert_eq!(e.raw_os_error(), Some(libc::EBADF));
}

#[test]
fn dup_fd_gives_a_distinct_close_on_exec_fd_to_the_same_file() {
    let (reader, writer) = std::io::pipe().unwrap();
    let d = rtsys::dup_fd(writer.as_raw_fd()).unwrap();
    assert_ne!(d.as_raw_fd(), writer.as_raw_fd());
    assert_eq!(file_id(d.as_raw_fd()), file_id(writer.as_raw_fd()));
    // SAFETY: `d` is open for the call; F_GETFD only reads the fd flags.
    let fd_flags = unsafe { libc::fcntl(d.as_raw_fd(), libc::F_GETFD) };
    assert_eq!(fd_flags & libc::FD_CLOEXEC, libc::FD_CLOEXEC);
    // the new fd outlives the original and writes into the same pipe
    drop(writer);
    let mut w = std::fs::File::from(d);
    w.write_all(b"via dup").unwrap();
    drop(w);
    let mut got = String::new();
    let mut reader = reader;
    reader.read_to_string(&mut got).unwrap();
    assert_eq!(got, "via dup");
}

/// Set in the child process of [`dup_fd_may_return_fd_0`].
const FD0_CHILD: &str = "ISMC_VROBOT_TEST_DUP_FD0_CHILD";

#[test]
fn dup_fd_may_return_fd_0() {
    // fcntl(F_DUPFD_CLOEXEC, 0) returns the lowest free fd (POSIX), 0 when stdin is closed: a
    // valid fd. Closing stdin is done in a child process running only this test on one thread,
    // so that no other test's open can take fd 0 first.
    if std::env::var_os(FD0_CHILD).is_some() {
        let (mut reader, writer) = std::io::pipe().unwrap();
        // SAFETY: fd 0 is this process's stdin, which nothing in this single-test child
        // process reads or owns; closing it only frees the number.
        assert_eq!(unsafe { libc::close(0) }, 0);
        let d = rtsys::dup_fd(writer.as_raw_fd()).unwrap();
        assert_eq!(d.as_raw_fd(), 0);
        drop(writer);
        let mut w = std::fs::File::from(d);
        w.write_all(b"fd 0").unwrap();
        drop(w);
        let mut got = String::new();
        reader.read_to_string(&mut got).unwrap();
        assert_eq!(got, "fd 0");
        return;
    }
    let out = std::process::Command::new(std::env::current_exe().unwrap())
        .args(["dup_fd_may_return_fd_0", "--exact", "--test-threads=1"])
        .env(FD0_CHILD, "1")
        .stdin(std::process::Stdio::null())
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success() && stdout.contains("1 passed"),
        "{stdout}{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn flush_terminal_input_drops_what_the_master_wrote() {
    let (master, follower) = raw_pty();
    let mut m = std::fs::File::from(master);
    m.write_all(b"unread").unwrap();
    rtsys::flush_terminal_input(follower.as_fd()).unwrap();
    rtsys::set_nonblocking(follower.as_fd()).unwrap();
    let mut f = std::fs::File::from(follower);
    let mut buf = [0u8; 16];
    let r = f.read(&mut buf);
    assert_eq!(r.map_err(|e| e.kind()), Err(ErrorKind::WouldBlock));
}

#[test]
fn a_fifo_priority_out_of_range_is_refused() {
    // SCHED_FIFO takes 1..=99 (sched(7)): the kernel checks the range before any privilege
    for p in [0, 100, -1] {
        let e = rtsys::set_fifo_priority(p).unwrap_err();
        assert_eq!(e.raw_os_error(), Some(libc::EINVAL), "priority {p}");
    }
}

/// The capability sets of the calling thread (`capget(2)`, version 3).
#[repr(C)]
struct CapHeader {
    version: u32,
    pid: libc::c_int,
}

#[repr(C)]
#[derive(Debug, Default, Clone, Copy)]
struct CapData {
    effective: u32,
    permitted: u32,
    inheritable: u32,
}

const LINUX_CAPABILITY_VERSION_3: u32 = 0x2008_0522;
const CAP_IPC_LOCK_BIT: u32 = 1 << 14;
const CAP_SYS_ADMIN_BIT: u32 = 1 << 21;

fn thread_caps() -> [CapData; 2] {
    let mut hdr = CapHeader {
        version: LINUX_CAPABILITY_VERSION_3,
        pid: 0,
    };
    let mut data = [CapData::default(); 2];
    // SAFETY: `hdr` and the two-element `data` are the version-3 layout capget writes, valid
    // and writable for the call; pid 0 is the calling thread.
    let r = unsafe { libc::syscall(libc::SYS_capget, &mut hdr, data.as_mut_ptr()) };
    assert_eq!(r, 0, "capget: {}", std::io::Error::last_os_error());
    data
}

fn set_thread_caps(data: &[CapData; 2]) {
    let mut hdr = CapHeader {
        version: LINUX_CAPABILITY_VERSION_3,
        pid: 0,
    };
    // SAFETY: as in thread_caps; capset only reads `data`, and changes the calling thread's
    // sets only (capabilities are per thread).
    let r = unsafe { libc::syscall(libc::SYS_capset, &mut hdr, data.as_ptr()) };
    assert_eq!(r, 0, "capset: {}", std::io::Error::last_os_error());
}

fn memlock_limit() -> libc::rlimit {
    let mut lim = libc::rlimit {
        rlim_cur: 0,
        rlim_max: 0,
    };
    // SAFETY: `lim` is a valid, writable rlimit that outlives the call.
    assert_eq!(
        unsafe { libc::getrlimit(libc::RLIMIT_MEMLOCK, &mut lim) },
        0
    );
    lim
}

fn set_memlock_limit(lim: &libc::rlimit) {
    // SAFETY: `lim` is a valid rlimit; lowering the soft limit or raising it up to the hard
    // one needs no privilege.
    assert_eq!(unsafe { libc::setrlimit(libc::RLIMIT_MEMLOCK, lim) }, 0);
}

#[test]
fn lock_memory_follows_the_kernels_rules() {
    // On its own thread: the capability change below is that thread's only.
    std::thread::spawn(|| {
        // munlockall needs no privilege and has nothing to fail on
        rtsys::unlock_memory().unwrap();
        let caps = thread_caps();
        let lim = memlock_limit();
        // With CAP_IPC_LOCK mlockall ignores RLIMIT_MEMLOCK and succeeds; so it does when the
        // limit is unlimited. Elsewhere whether it fits the limit is not knowable here.
        let unlimited = lim.rlim_max == libc::RLIM_INFINITY;
        if caps[0].effective & CAP_IPC_LOCK_BIT != 0 || unlimited {
            set_memlock_limit(&libc::rlimit {
                rlim_cur: lim.rlim_max,
                ..lim
            });
            rtsys::lock_memory().unwrap();
            rtsys::unlock_memory().unwrap();
            set_memlock_limit(&lim);
        }
        // Without CAP_IPC_LOCK and with RLIMIT_MEMLOCK at 0, mlockall is refused with EPERM
        // (mlock(2)), whatever the process's memory.
        let mut dropped = caps;
        dropped[0].effective &= !CAP_IPC_LOCK_BIT;
        set_thread_caps(&dropped);
        set_memlock_limit(&libc::rlimit { rlim_cur: 0, ..lim });
        let r = rtsys::lock_memory();
        set_memlock_limit(&lim);
        set_thread_caps(&caps);
        assert_eq!(r.unwrap_err().raw_os_error(), Some(libc::EPERM));
        rtsys::unlock_memory().unwrap();
    })
    .join()
    .unwrap();
}

//! The real-time runner: a thread that owns a [`VirtualRobot`] and a pty master and ticks the
//! robot on the wall clock, with absolute deadlines on `CLOCK_MONOTONIC`.
//!
//! The timing policy is that of the Python `twmr.link.Ticker`: deadline `k` is
//! `start + (k + 1) * period` in integer nanoseconds, so errors never accumulate; the thread
//! sleeps (`clock_nanosleep` with `TIMER_ABSTIME`) until a spin margin before the deadline,
//! then spins on the clock, because OS sleeps overshoot. A loop more than a period behind does
//! not burst to catch up: it skips to the latest deadline already passed and counts the
//! skipped ones as missed (a stalled MCU's clock falls behind; it does not run fast).
//!
//! Each tick reads whatever bytes the host wrote (non-blocking), ticks the robot once and
//! writes its output non-blocking. Output the reader does not take is dropped, as a UART sends
//! into the void: when the pty's buffer is full, the follower's input queue is flushed
//! (`TCIFLUSH`) and the tick's output written again.
//!
//! The link is the serial protocol ([`RealtimeLink::Serial`]), or an slcan adapter
//! ([`RealtimeLink::Slcan`], [`crate::slcan`]) in front of the robot's [`CanAdapter`].
//!
//! The pieces are separable for testing: [`Ticker`] over any [`Clock`], [`LatenessStats`],
//! and [`run_loop`] over any [`TickStep`]; [`RealtimeRunner`] runs that same loop with the
//! [`MonotonicClock`] and the robot's step on its own thread.

use std::fs::File;
use std::io::{self, Read, Write};
use std::os::fd::{AsFd, OwnedFd};
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

use ismc_proto::CanFrame;

use crate::rtsys;
use crate::slcan::{SlcanAdapter, SlcanFrame, SlcanStats};
use crate::{CanAdapter, VirtualRobot};

/// A monotonic clock in integer nanoseconds, with absolute sleeps.
pub trait Clock {
    /// Now [ns].
    fn now_ns(&mut self) -> i64;
    /// Sleep until the clock reads at least `t_ns` [ns] (it may overshoot, as OS sleeps do).
    fn sleep_until_ns(&mut self, t_ns: i64);
}

/// `CLOCK_MONOTONIC`, and `clock_nanosleep(TIMER_ABSTIME)`.
#[derive(Debug, Clone, Copy, Default)]
pub struct MonotonicClock;

impl Clock for MonotonicClock {
    fn now_ns(&mut self) -> i64 {
        rtsys::monotonic_ns()
    }
    fn sleep_until_ns(&mut self, t_ns: i64) {
        rtsys::sleep_until_ns(t_ns);
    }
}

/// What one [`Ticker::wait`] returned.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TickInfo {
    /// Index `k` of the deadline served (0 for the first), counting skipped ones.
    pub tick: u64,
    /// Time [ns] between that deadline and the return, >= 0.
    pub lateness_ns: i64,
    /// Deadlines skipped just before this one (0 when on time).
    pub missed: u64,
    /// The deadline served [ns, on the ticker's clock].
    pub deadline_ns: i64,
}

/// Absolute, evenly spaced deadlines: sleep until a spin margin before each, then spin.
#[derive(Debug, Clone)]
pub struct Ticker<C: Clock> {
    clock: C,
    period_ns: i64,
    spin_margin_ns: i64,
    start_ns: i64,
    next: u64,
}

impl<C: Clock> Ticker<C> {
    /// A ticker of period `period_ns` [ns] (> 0) that sleeps until `spin_margin_ns` [ns]
    /// (>= 0; 0 = sleep only) before each deadline. The first deadline is `start_ns + period`
    /// (`start_ns` defaults to now).
    ///
    /// # Panics
    /// If `period_ns <= 0` or `spin_margin_ns < 0`.
    pub fn new(mut clock: C, period_ns: i64, spin_margin_ns: i64, start_ns: Option<i64>) -> Self {
        assert!(
            period_ns > 0,
            "the period must be positive, got {period_ns} ns"
        );
        assert!(
            spin_margin_ns >= 0,
            "the spin margin must be >= 0, got {spin_margin_ns} ns"
        );
        let start_ns = start_ns.unwrap_or_else(|| clock.now_ns());
        Self {
            clock,
            period_ns,
            spin_margin_ns,
            start_ns,
            next: 0,
        }
    }

    /// Tick period [ns].
    pub fn period_ns(&self) -> i64 {
        self.period_ns
    }

    /// Absolute deadline [ns] of tick `tick`.
    pub fn deadline_ns(&self, tick: u64) -> i64 {
        self.start_ns + (tick as i64 + 1) * self.period_ns
    }

    /// The clock.
    pub fn clock_mut(&mut self) -> &mut C {
        &mut self.clock
    }

    /// Block until the next deadline, then return its [`TickInfo`].
    ///
    /// If the deadline has already passed by a period or more, the deadlines passed are
    /// skipped (counted in `missed`) and the latest one is served at once: a step taking 3.5
    /// periods leaves the next deadline 2.5 periods behind, so 2 are missed and the third is
    /// served 0.5 period late.
    pub fn wait(&mut self) -> TickInfo {
        let mut deadline = self.deadline_ns(self.next);
        let mut now = self.clock.now_ns();
        if deadline - now > self.spin_margin_ns {
            self.clock.sleep_until_ns(deadline - self.spin_margin_ns);
            now = self.clock.now_ns();
        }
        while now < deadline {
            std::hint::spin_loop();
            now = self.clock.now_ns();
        }
        let missed = (now - deadline) / self.period_ns;
        let tick = self.next + missed as u64;
        deadline += missed * self.period_ns;
        self.next = tick + 1;
        TickInfo {
            tick,
            lateness_ns: now - deadline,
            missed: missed as u64,
            deadline_ns: deadline,
        }
    }
}

/// Loop-timing counters: as the Python `TickStats`, in nanoseconds.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct TickStats {
    /// Ticks served.
    pub count: u64,
    /// Deadlines skipped in total.
    pub missed: u64,
    /// Lateness median over the window [ns] (0 if no tick).
    pub lateness_p50_ns: f64,
    /// Lateness 99th percentile over the window [ns].
    pub lateness_p99_ns: f64,
    /// Largest lateness over the window [ns].
    pub lateness_max_ns: f64,
}

impl TickStats {
    /// Missed deadlines per 1e5 deadlines (served + missed); 0 if none.
    pub fn missed_per_1e5(&self) -> f64 {
        let all = self.count + self.missed;
        if all == 0 {
            0.0
        } else {
            self.missed as f64 / all as f64 * 1e5
        }
    }
}

/// The `q`-th percentile (0..=100) of sorted values, interpolated linearly between the two
/// nearest ranks: numpy's default (`np.percentile(..., method="linear")`). 0 when empty.
pub fn percentile(sorted: &[f64], q: f64) -> f64 {
    match sorted.len() {
        0 => 0.0,
        n => {
            let pos = (q / 100.0).clamp(0.0, 1.0) * (n - 1) as f64;
            let lo = pos.floor() as usize;
            let hi = (lo + 1).min(n - 1);
            sorted[lo] + (sorted[hi] - sorted[lo]) * (pos - lo as f64)
        }
    }
}

/// Counts of served and missed deadlines, and the lateness of the last `window` ticks.
#[derive(Debug, Clone)]
pub struct LatenessStats {
    window: usize,
    ring: Vec<i64>,
    pos: usize,
    count: u64,
    missed: u64,
}

impl LatenessStats {
    /// Keep the lateness of the last `window` (>= 1) ticks for the percentiles.
    pub fn new(window: usize) -> Self {
        let window = window.max(1);
        Self {
            window,
            ring: Vec::with_capacity(window.min(1 << 20)),
            pos: 0,
            count: 0,
            missed: 0,
        }
    }

    /// Count one served tick.
    pub fn record(&mut self, info: &TickInfo) {
        self.count += 1;
        self.missed += info.missed;
        if self.ring.len() < self.window {
            self.ring.push(info.lateness_ns);
        } else {
            self.ring[self.pos] = info.lateness_ns;
            self.pos = (self.pos + 1) % self.window;
        }
    }

    /// The counters, and p50/p99/max over the window.
    pub fn summary(&self) -> TickStats {
        let mut v: Vec<f64> = self.ring.iter().map(|&x| x as f64).collect();
        v.sort_by(f64::total_cmp);
        TickStats {
            count: self.count,
            missed: self.missed,
            lateness_p50_ns: percentile(&v, 50.0),
            lateness_p99_ns: percentile(&v, 99.0),
            lateness_max_ns: v.last().copied().unwrap_or(0.0),
        }
    }
}

/// The work of one tick, for [`run_loop`].
pub trait TickStep {
    /// One tick.
    ///
    /// # Errors
    /// An I/O error ends the loop.
    fn step(&mut self) -> io::Result<()>;
    /// Ticks done so far (what `max_ticks` is compared with).
    fn ticks(&self) -> u64;
}

/// Why a real-time loop ended.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum StopReason {
    /// It was asked to stop.
    Stopped,
    /// The step reached `max_ticks`.
    MaxTicks,
    /// A step failed (I/O error, or a panic in the robot), with the message.
    Error(String),
}

/// The loop: until `stop` is set or `step` has done `max_ticks`, wait for the next deadline,
/// count it in `stats`, and run `step` once. The production runner ([`RealtimeRunner`]) runs
/// exactly this with the [`MonotonicClock`].
///
/// # Errors
/// The first error of `step`.
pub fn run_loop<C: Clock, S: TickStep + ?Sized>(
    ticker: &mut Ticker<C>,
    step: &mut S,
    stats: &mut LatenessStats,
    stop: &AtomicBool,
    max_ticks: Option<u64>,
) -> io::Result<StopReason> {
    loop {
        if stop.load(Ordering::Acquire) {
            return Ok(StopReason::Stopped);
        }
        if max_ticks.is_some_and(|m| step.ticks() >= m) {
            return Ok(StopReason::MaxTicks);
        }
        let info = ticker.wait();
        stats.record(&info);
        step.step()?;
    }
}

/// Byte counts of the runner's pty.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct IoStats {
    /// Bytes read from the host.
    pub bytes_in: u64,
    /// Bytes written for the host.
    pub bytes_out: u64,
    /// Bytes dropped because the host did not read them.
    pub dropped_bytes: u64,
    /// Times the follower's input queue was flushed to make room.
    pub flushes: u64,
}

/// Most bytes read in one tick (the rest waits for the next tick).
const MAX_READ_PER_TICK: usize = 1 << 16;

/// The pty master, with the follower fd (if kept) for flushing what no client reads.
#[derive(Debug)]
struct Port {
    master: File,
    follower: Option<OwnedFd>,
    io: IoStats,
    chunk: Box<[u8; 4096]>,
}

impl Port {
    /// Append whatever the host has written so far to `buf`, without blocking, until `buf`
    /// holds [`MAX_READ_PER_TICK`] bytes (the rest stays in the pty for the next tick). `EIO`
    /// (no client attached, when the follower is not kept open) reads as nothing.
    fn read_available(&mut self, buf: &mut Vec<u8>) -> io::Result<()> {
        while buf.len() < MAX_READ_PER_TICK {
            // never past the cap: a read into the whole chunk could overshoot it by 4 095
            let room = (MAX_READ_PER_TICK - buf.len()).min(self.chunk.len());
            match self.master.read(&mut self.chunk[..room]) {
                Ok(0) => break,
                Ok(n) => {
                    buf.extend_from_slice(&self.chunk[..n]);
                    self.io.bytes_in += n as u64;
                }
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => break,
                Err(e) if e.kind() == io::ErrorKind::Interrupted => continue,
                Err(e) if e.raw_os_error() == Some(libc::EIO) => break,
                Err(e) => return Err(e),
            }
        }
        Ok(())
    }

    /// Write as much of `data` as the pty takes now; the count written.
    fn write_some(&mut self, data: &[u8]) -> io::Result<usize> {
        let mut done = 0;
        while done < data.len() {
            match self.master.write(&data[done..]) {
                Ok(0) => break,
                Ok(n) => done += n,
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => break,
                Err(e) if e.kind() == io::ErrorKind::Interrupted => continue,
                Err(e) if e.raw_os_error() == Some(libc::EIO) => break,
                Err(e) => return Err(e),
            }
        }
        Ok(done)
    }

    /// Write `data` without blocking; if the pty does not take it all (nobody is reading),
    /// drop what is queued for the follower and write `data` again, dropping what still does
    /// not fit.
    fn write_or_drop(&mut self, data: &[u8]) -> io::Result<()> {
        let mut n = self.write_some(data)?;
        if n < data.len() {
            if let Some(f) = &self.follower {
                rtsys::flush_terminal_input(f.as_fd())?;
                self.io.flushes += 1;
                // the flush dropped the part of `data` written above too
                n = self.write_some(data)?;
            }
        }
        self.io.bytes_out += n as u64;
        self.io.dropped_bytes += (data.len() - n) as u64;
        Ok(())
    }
}

/// The byte path of a [`RealtimeRunner`].
#[derive(Debug, Clone)]
pub enum RealtimeLink {
    /// The serial protocol: the pty carries the firmware's frames both ways.
    Serial,
    /// An slcan adapter on the pty, in front of the robot's CAN transceiver.
    Slcan {
        /// The robot's transceiver (node base id, CAN FD sensor).
        can: Box<CanAdapter>,
        /// The adapter accepts and sends CAN FD frames.
        fd_capable: bool,
    },
}

/// The robot's tick over its link.
struct RobotStep {
    robot: VirtualRobot,
    port: Port,
    slcan: Option<SlcanLink>,
    rx: Vec<u8>,
    tx: Vec<u8>,
}

struct SlcanLink {
    can: Box<CanAdapter>,
    adapter: SlcanAdapter,
    from_host: Vec<SlcanFrame>,
    rx_frames: Vec<CanFrame>,
    tx_frames: Vec<CanFrame>,
    t0_ns: i64,
}

impl TickStep for RobotStep {
    fn step(&mut self) -> io::Result<()> {
        self.rx.clear();
        self.tx.clear();
        self.port.read_available(&mut self.rx)?;
        match &mut self.slcan {
            None => self.robot.tick(&self.rx, &mut self.tx),
            Some(s) => {
                s.from_host.clear();
                s.rx_frames.clear();
                s.tx_frames.clear();
                // replies to the host's lines first, then the robot's frames
                s.adapter.feed(&self.rx, &mut s.from_host, &mut self.tx);
                s.rx_frames
                    .extend(s.from_host.iter().filter_map(SlcanFrame::to_can));
                s.can.tick(&mut self.robot, &s.rx_frames, &mut s.tx_frames);
                let now_ms = ((rtsys::monotonic_ns() - s.t0_ns) / 1_000_000) as u64;
                for f in &s.tx_frames {
                    s.adapter.send(f, now_ms, &mut self.tx);
                }
            }
        }
        if !self.tx.is_empty() {
            self.port.write_or_drop(&self.tx)?;
        }
        Ok(())
    }

    fn ticks(&self) -> u64 {
        self.robot.ticks()
    }
}

/// Options of a [`RealtimeRunner`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RealtimeOptions {
    /// Sleep until this long [ns] before each deadline, then spin (0 = sleep only).
    pub spin_margin_ns: i64,
    /// Ticks kept for the lateness percentiles.
    pub window: usize,
    /// Stop when the robot has run this many ticks.
    pub max_ticks: Option<u64>,
    /// Try to run the thread under `SCHED_FIFO` at this priority (1..=99); falls back silently
    /// to normal scheduling (see [`RealtimeOutcome::sched`]).
    pub rt_priority: Option<i32>,
    /// Try to lock the process's memory for the run (`mlockall`, undone when it ends); falls
    /// back silently. The lock is the whole process's: a killed process then takes longer to
    /// exit (its locked pages are released before its fds close; 80 ms for a twmr server on
    /// this VM, where a host notices a closed pty within a few ms otherwise).
    pub lock_memory: bool,
}

impl Default for RealtimeOptions {
    fn default() -> Self {
        Self {
            spin_margin_ns: 200_000,
            window: 100_000,
            max_ticks: None,
            rt_priority: None,
            lock_memory: false,
        }
    }
}

/// What a [`RealtimeRunner`] hands back when it stops.
pub struct RealtimeOutcome {
    /// The robot, with its ground truth and events.
    pub robot: VirtualRobot,
    /// The robot's CAN transceiver, for an slcan link.
    pub can: Option<Box<CanAdapter>>,
    /// Deadlines served and missed, lateness.
    pub stats: TickStats,
    /// Why it stopped.
    pub reason: StopReason,
    /// The scheduling the thread ran under: `"SCHED_OTHER"`, `"SCHED_FIFO <p>"`, with
    /// `" + mlockall"` when memory was locked, or a note on what was refused.
    pub sched: String,
    /// Byte counts of the pty.
    pub io: IoStats,
    /// The slcan adapter's counters, for an slcan link.
    pub slcan: Option<SlcanStats>,
}

#[derive(Debug, Default)]
struct Shared {
    stop: AtomicBool,
    done: Mutex<bool>,
    cv: Condvar,
}

/// A thread that ticks a [`VirtualRobot`] in real time over a pty (see the module docs).
///
/// The robot and fds move into the thread; [`RealtimeRunner::finish`] stops it and hands the
/// robot back. Dropping a runner stops and joins its thread too (the robot is then lost).
#[derive(Debug)]
pub struct RealtimeRunner {
    shared: Arc<Shared>,
    thread: Option<JoinHandle<RealtimeOutcome>>,
}

/// Try the real-time scheduling of `priority` for the calling thread, and to lock memory if
/// asked; what ran, and whether memory was locked (to unlock it when the run ends).
fn apply_sched(priority: Option<i32>, lock: bool) -> (String, bool) {
    let mut out = match priority {
        None => "SCHED_OTHER".to_string(),
        Some(p) => match rtsys::set_fifo_priority(p) {
            Ok(()) => format!("SCHED_FIFO {p}"),
            Err(e) => format!("SCHED_OTHER (SCHED_FIFO {p} refused: {e})"),
        },
    };
    if !lock {
        return (out, false);
    }
    let locked = match rtsys::lock_memory() {
        Ok(()) => {
            out.push_str(" + mlockall");
            true
        }
        Err(e) => {
            out.push_str(&format!(" (mlockall refused: {e})"));
            false
        }
    };
    (out, locked)
}

impl RealtimeRunner {
    /// Start ticking `robot` at its period on a new thread, serving `link` on the pty master
    /// `master` (made non-blocking). `follower`, the pty's follower fd kept by the server, lets
    /// the runner drop output nobody reads; without it that output is dropped as it comes.
    /// The first deadline is one period from now.
    ///
    /// # Errors
    /// If the master cannot be made non-blocking or the thread cannot be spawned.
    pub fn start(
        robot: VirtualRobot,
        link: RealtimeLink,
        master: OwnedFd,
        follower: Option<OwnedFd>,
        opts: RealtimeOptions,
    ) -> io::Result<Self> {
        rtsys::set_nonblocking(master.as_fd())?;
        let period_ns = ((robot.period_s() * 1e9).round() as i64).max(1);
        let shared = Arc::new(Shared::default());
        let inner = Arc::clone(&shared);
        let thread = std::thread::Builder::new()
            .name("vrobot-realtime".into())
            .spawn(move || {
                let (sched, locked) = apply_sched(opts.rt_priority, opts.lock_memory);
                let slcan = match link {
                    RealtimeLink::Serial => None,
                    RealtimeLink::Slcan { can, fd_capable } => Some(SlcanLink {
                        can,
                        adapter: SlcanAdapter::new(fd_capable),
                        from_host: Vec::new(),
                        rx_frames: Vec::new(),
                        tx_frames: Vec::new(),
                        t0_ns: rtsys::monotonic_ns(),
                    }),
                };
                let mut step = RobotStep {
                    robot,
                    port: Port {
                        master: File::from(master),
                        follower,
                        io: IoStats::default(),
                        chunk: Box::new([0; 4096]),
                    },
                    slcan,
                    rx: Vec::with_capacity(4096),
                    tx: Vec::with_capacity(4096),
                };
                let mut stats = LatenessStats::new(opts.window);
                let mut ticker = Ticker::new(MonotonicClock, period_ns, opts.spin_margin_ns, None);
                let ran = catch_unwind(AssertUnwindSafe(|| {
                    run_loop(
                        &mut ticker,
                        &mut step,
                        &mut stats,
                        &inner.stop,
                        opts.max_ticks,
                    )
                }));
                let reason = match ran {
                    Ok(Ok(r)) => r,
                    Ok(Err(e)) => StopReason::Error(format!("I/O error on the pty: {e}")),
                    Err(p) => StopReason::Error(format!(
                        "the robot panicked: {}",
                        p.downcast_ref::<String>()
                            .map(String::as_str)
                            .or_else(|| p.downcast_ref::<&str>().copied())
                            .unwrap_or("?")
                    )),
                };
                let RobotStep {
                    robot, port, slcan, ..
                } = step;
                let out = RealtimeOutcome {
                    robot,
                    stats: stats.summary(),
                    reason,
                    sched,
                    io: port.io,
                    slcan: slcan.as_ref().map(|s| s.adapter.stats),
                    can: slcan.map(|s| s.can),
                };
                // the pty fds close here, before the waiter hears that the loop ended
                drop(port);
                if locked {
                    // the lock is the process's: it lasts the run only (the thread ends here)
                    let _ = rtsys::unlock_memory();
                }
                *inner.done.lock().unwrap_or_else(|e| e.into_inner()) = true;
                inner.cv.notify_all();
                out
            })?;
        Ok(Self {
            shared,
            thread: Some(thread),
        })
    }

    /// Ask the thread to stop (it stops before its next tick, within a period).
    pub fn request_stop(&self) {
        self.shared.stop.store(true, Ordering::Release);
    }

    /// Whether the loop has ended (stopped, `max_ticks` reached, or an error).
    pub fn is_finished(&self) -> bool {
        *self.shared.done.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Wait up to `timeout` for the loop to end; `true` if it has.
    pub fn wait_timeout(&self, timeout: Duration) -> bool {
        let done = self.shared.done.lock().unwrap_or_else(|e| e.into_inner());
        let (done, _) = self
            .shared
            .cv
            .wait_timeout_while(done, timeout, |d| !*d)
            .unwrap_or_else(|e| e.into_inner());
        *done
    }

    /// Stop the thread (if it still runs), join it, and take the robot back.
    pub fn finish(mut self) -> RealtimeOutcome {
        self.request_stop();
        let thread = self
            .thread
            .take()
            .expect("the thread is joined only here or on drop");
        match thread.join() {
            Ok(out) => out,
            // the loop catches the robot's panics; anything else is a bug worth propagating
            Err(p) => std::panic::resume_unwind(p),
        }
    }
}

impl Drop for RealtimeRunner {
    fn drop(&mut self) {
        if let Some(t) = self.thread.take() {
            self.request_stop();
            let _ = t.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::cell::Cell;
    use std::rc::Rc;

    /// Integer-nanosecond fake time shared by a clock and a step: each read advances
    /// `read_cost_ns` (so spinning ends); a sleep goes to its target plus `overshoot_ns`.
    #[derive(Clone)]
    struct FakeClock {
        t: Rc<Cell<i64>>,
        read_cost_ns: i64,
        overshoot_ns: Rc<Cell<i64>>,
        sleeps: Rc<Cell<u64>>,
    }

    impl FakeClock {
        fn new(start: i64, read_cost_ns: i64) -> Self {
            Self {
                t: Rc::new(Cell::new(start)),
                read_cost_ns,
                overshoot_ns: Rc::new(Cell::new(0)),
                sleeps: Rc::new(Cell::new(0)),
            }
        }
        fn advance(&self, ns: i64) {
            self.t.set(self.t.get() + ns);
        }
    }

    impl Clock for FakeClock {
        fn now_ns(&mut self) -> i64 {
            self.advance(self.read_cost_ns);
            self.t.get()
        }
        fn sleep_until_ns(&mut self, t_ns: i64) {
            self.sleeps.set(self.sleeps.get() + 1);
            self.t.set(self.t.get().max(t_ns) + self.overshoot_ns.get());
        }
    }

    const P: i64 = 1_000_000;
    const T0: i64 = 1_000_000_000_000;

    #[test]
    fn one_tick_reads_at_most_its_cap_and_leaves_the_rest_for_the_next() {
        // a socket stands in for the pty master: the same read(2) on a non-blocking fd
        let (mut host, robot) = std::os::unix::net::UnixStream::pair().unwrap();
        robot.set_nonblocking(true).unwrap();
        let sent: Vec<u8> = (0..2 * MAX_READ_PER_TICK + 100)
            .map(|i| (i % 251) as u8)
            .collect();
        let writer = std::thread::spawn(move || host.write_all(&sent).map(|()| sent));
        let mut port = Port {
            master: File::from(OwnedFd::from(robot)),
            follower: None,
            io: IoStats::default(),
            chunk: Box::new([0; 4096]),
        };
        let mut got = Vec::new();
        // a bound on a hang only (a stalled VM may starve the writer for a while)
        let give_up = std::time::Instant::now() + Duration::from_secs(60);
        while got.len() < 2 * MAX_READ_PER_TICK + 100 && std::time::Instant::now() < give_up {
            // a tick's buffer that already holds a byte not on a chunk boundary: the old
            // loop read whole chunks while under the cap and ended 4 095 bytes past it
            let mut buf = vec![0xEE];
            port.read_available(&mut buf).unwrap();
            assert!(buf.len() <= MAX_READ_PER_TICK, "{} bytes", buf.len());
            got.extend_from_slice(&buf[1..]);
            if buf.len() < MAX_READ_PER_TICK {
                std::thread::yield_now(); // the writer has more to put in the socket
            }
        }
        let sent = writer.join().unwrap().unwrap();
        assert_eq!(got, sent, "every byte once, in order");
        assert_eq!(port.io.bytes_in, sent.len() as u64);
        // at the cap exactly once the socket holds enough
        let (mut host, robot) = std::os::unix::net::UnixStream::pair().unwrap();
        robot.set_nonblocking(true).unwrap();
        host.write_all(&[7; 3 * 4096]).unwrap();
        port.master = File::from(OwnedFd::from(robot));
        let mut buf = vec![0; MAX_READ_PER_TICK - 10];
        port.read_available(&mut buf).unwrap();
        assert_eq!(buf.len(), MAX_READ_PER_TICK);
        let mut rest = Vec::new();
        port.read_available(&mut rest).unwrap();
        assert_eq!(rest.len(), 3 * 4096 - 10);
    }

    #[test]
    fn deadlines_are_absolute_and_do_not_drift() {
        // the Python ticker's test: 60 us sleep overshoots are absorbed by the 200 us margin
        let clock = FakeClock::new(T0, 1_000);
        clock.overshoot_ns.set(60_000);
        let mut tk = Ticker::new(clock.clone(), P, 200_000, Some(T0));
        for k in 0..10_000u64 {
            let info = tk.wait();
            assert_eq!((info.tick, info.missed), (k, 0));
            assert_eq!(info.deadline_ns, T0 + (k as i64 + 1) * P);
            assert!((0..=2_000).contains(&info.lateness_ns), "{info:?}");
            clock.advance(100_000); // 100 us of work
        }
        let end = T0 + 10_000 * P;
        assert!((end + 100_000..=end + 103_000).contains(&clock.t.get()));
        assert_eq!(clock.sleeps.get(), 10_000); // it slept every tick, not spun the period
    }

    #[test]
    fn late_by_the_overshoot_the_margin_does_not_absorb_but_on_rate() {
        let (overshoot, margin, work, n) = (300_000, 200_000, 100_000, 1000u64);
        let clock = FakeClock::new(T0, 1_000);
        clock.overshoot_ns.set(overshoot);
        let mut tk = Ticker::new(clock.clone(), P, margin, Some(T0));
        for k in 0..n {
            let info = tk.wait();
            assert_eq!((info.tick, info.missed), (k, 0));
            let late = info.lateness_ns;
            assert!((overshoot - margin..=overshoot - margin + 3_000).contains(&late));
            clock.advance(work);
        }
        assert!(clock.t.get() - T0 <= n as i64 * P + (overshoot - margin) + work + 3_000);
    }

    #[test]
    fn missed_deadlines_are_skipped_and_counted() {
        // time stands still unless slept or advanced, so sleep right up to the deadline
        let clock = FakeClock::new(T0, 0);
        let mut tk = Ticker::new(clock.clone(), P, 0, Some(T0));
        let first = tk.wait();
        assert_eq!((first.tick, first.missed, first.lateness_ns), (0, 0, 0));
        clock.advance(3 * P + P / 2); // a step that takes 3.5 periods
        let late = tk.wait();
        // deadlines 1, 2 and 3 have passed: 1 and 2 are skipped, 3 served 0.5 period late
        assert_eq!((late.tick, late.missed, late.lateness_ns), (3, 2, P / 2));
        assert_eq!(late.deadline_ns, T0 + 4 * P);
        let next = tk.wait(); // no burst: the next one waits for its own deadline
        assert_eq!((next.tick, next.missed, next.lateness_ns), (4, 0, 0));
        assert_eq!(clock.t.get(), T0 + 5 * P);
        clock.overshoot_ns.set(2 * P + 1); // a sleep that overshoots (a VM stall)
        let stalled = tk.wait();
        assert_eq!(
            (stalled.tick, stalled.missed, stalled.lateness_ns),
            (7, 2, 1)
        );
    }

    #[test]
    fn percentiles_match_numpy_linear_interpolation() {
        let v: Vec<f64> = (0..=100).map(f64::from).collect();
        assert_eq!(percentile(&v, 50.0), 50.0);
        assert_eq!(percentile(&v, 99.0), 99.0);
        // np.percentile([1, 2, 3, 4], [50, 99]) == [2.5, 3.97]
        let w = [1.0, 2.0, 3.0, 4.0];
        assert_eq!(percentile(&w, 50.0), 2.5);
        assert!((percentile(&w, 99.0) - 3.97).abs() < 1e-12);
        assert_eq!(percentile(&[7.0], 99.0), 7.0);
        assert_eq!(percentile(&[], 50.0), 0.0);
    }

    #[test]
    fn stats_keep_a_window_and_count_everything() {
        let mut s = LatenessStats::new(100);
        assert_eq!(s.summary(), TickStats::default());
        // 1000 ticks of lateness 0..999 ns, 3 missed before every 10th
        for k in 0..1000u64 {
            let missed = if k % 10 == 0 { 3 } else { 0 };
            s.record(&TickInfo {
                tick: k,
                lateness_ns: k as i64,
                missed,
                deadline_ns: 0,
            });
        }
        let st = s.summary();
        assert_eq!((st.count, st.missed), (1000, 300));
        // the window holds the last 100: 900..=999
        assert_eq!(st.lateness_p50_ns, 949.5);
        assert!((st.lateness_p99_ns - 998.01).abs() < 1e-9);
        assert_eq!(st.lateness_max_ns, 999.0);
        assert!((st.missed_per_1e5() - 300.0 / 1300.0 * 1e5).abs() < 1e-9);
    }

    /// A step whose every `slow_every`-th tick takes `slow_ns` on the fake clock (others
    /// `work_ns`).
    struct FakeStep {
        clock: FakeClock,
        ticks: u64,
        work_ns: i64,
        slow_every: u64,
        slow_ns: i64,
        fail_at: Option<u64>,
    }

    impl TickStep for FakeStep {
        fn step(&mut self) -> io::Result<()> {
            if self.fail_at == Some(self.ticks) {
                return Err(io::Error::other("boom"));
            }
            self.ticks += 1;
            let slow = self.ticks.is_multiple_of(self.slow_every);
            self.clock
                .advance(if slow { self.slow_ns } else { self.work_ns });
            Ok(())
        }
        fn ticks(&self) -> u64 {
            self.ticks
        }
    }

    #[test]
    fn the_loop_counts_the_deadlines_a_slow_step_misses() {
        // every 10th step takes 3.5 periods: the next wait skips 2 deadlines and serves the
        // third 0.5 period late, so 1000 steps serve 1000 deadlines and miss 2 per slow step
        let clock = FakeClock::new(T0, 0); // time stands still but for sleeps and steps
        let mut tk = Ticker::new(clock.clone(), P, 0, Some(T0));
        let mut step = FakeStep {
            clock: clock.clone(),
            ticks: 0,
            work_ns: 100_000,
            slow_every: 10,
            slow_ns: 3 * P + P / 2,
            fail_at: None,
        };
        let mut stats = LatenessStats::new(100_000);
        let stop = AtomicBool::new(false);
        let r = run_loop(&mut tk, &mut step, &mut stats, &stop, Some(1000)).unwrap();
        assert_eq!(r, StopReason::MaxTicks);
        let st = stats.summary();
        // the 1000th step is slow too, but the loop stops before waiting again
        assert_eq!((st.count, st.missed), (1000, 2 * 99));
        // lateness: 0 on 901 ticks, 0.5 period after each of the 99 slow steps
        assert_eq!(st.lateness_p50_ns, 0.0);
        assert_eq!(st.lateness_max_ns, (P / 2) as f64);
        // p99 of 901 zeros and 99 halves: rank 0.99 * 999 = 989.01, both neighbours 0.5 P
        assert_eq!(st.lateness_p99_ns, (P / 2) as f64);
        // served + missed deadlines span the fake time: one per period
        let last_deadline = T0 + (st.count + st.missed) as i64 * P;
        assert!(clock.t.get() >= last_deadline && clock.t.get() < last_deadline + 4 * P);
    }

    #[test]
    fn the_loop_stops_when_asked_and_on_a_step_error() {
        let clock = FakeClock::new(T0, 10);
        let mut tk = Ticker::new(clock.clone(), P, 0, Some(T0));
        let mut step = FakeStep {
            clock: clock.clone(),
            ticks: 0,
            work_ns: 1,
            slow_every: u64::MAX,
            slow_ns: 0,
            fail_at: Some(5),
        };
        let mut stats = LatenessStats::new(10);
        let stop = AtomicBool::new(true);
        let r = run_loop(&mut tk, &mut step, &mut stats, &stop, None).unwrap();
        assert_eq!((r, stats.summary().count), (StopReason::Stopped, 0));
        stop.store(false, Ordering::Release);
        let e = run_loop(&mut tk, &mut step, &mut stats, &stop, None).unwrap_err();
        assert_eq!(e.to_string(), "boom");
        assert_eq!(stats.summary().count, 6); // the 6th deadline was served, its step failed
    }
}

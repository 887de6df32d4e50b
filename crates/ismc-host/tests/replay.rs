//! [`ismc_host::replay::replay`] against a session a scripted MCU and caller drove, recorded
//! as a run log records it (each sensor with the phase of its `/control` row, each read at
//! one receive time). The replay must give the recorded session's rows and events exactly,
//! in the paths the Python tests' real runs do not reach.

mod common;

use std::collections::BTreeMap;

use common::{ack, sensor, still_window, MS};
use ismc_host::replay::{replay, Input, Recorded};
use ismc_host::{ControlRow, HostOptions, HostSession, Phase, StopReason};
use ismc_proto::{status, Message};
use ismc_sim::Scenario;

/// What the replay says when it requests the caller's stop, so that the recorded events and
/// the replayed ones can be compared whole.
const STOP_MESSAGE: &str = "stop requested by the caller (replayed)";

/// A caller of a [`HostSession`] that records what the session received, as a log does.
struct Recorder {
    s: HostSession,
    inputs: Vec<Recorded>,
    rows: Vec<ControlRow>,
    events: Vec<(u8, String)>,
    prev_ns: u64,
}

impl Recorder {
    fn new() -> Self {
        let mut s = HostSession::new(
            &Scenario::default(),
            HostOptions::default(),
            None,
            &BTreeMap::new(),
            0,
        )
        .unwrap();
        s.set_capture(true);
        s.start(0);
        Recorder {
            s,
            inputs: Vec::new(),
            rows: Vec::new(),
            events: Vec::new(),
            prev_ns: 0,
        }
    }

    /// One read of `msgs` at `t` [ns].
    fn read(&mut self, msgs: &[Message], t: u64) {
        let mut out = Vec::new();
        self.s.handle(msgs, t, self.prev_ns, &mut out);
        self.prev_ns = t;
        let rows = self.s.take_rows();
        let mut phases = rows.iter().map(|r| Phase::from_name(r.phase));
        for m in msgs {
            let input = match m {
                Message::Sensor(x) => Input::Sensor(*x, phases.next().expect("a row per sensor")),
                other => Input::Message(*other),
            };
            self.inputs.push(Recorded { log_ns: t, input });
        }
        self.rows.extend(rows);
        self.events.extend(self.s.take_events());
    }

    /// The caller's poll between reads, at `t` [ns]: it is not in the log.
    fn poll(&mut self, t: u64) {
        self.s.poll(t, &mut Vec::new());
        self.events.extend(self.s.take_events());
    }

    /// The caller asks for the stop at `t` [ns], as the replay places it: after the session's
    /// own time-driven checks at that time.
    fn request_stop(&mut self, t: u64) {
        self.poll(t);
        self.s.request_stop(StopReason::End, STOP_MESSAGE, t);
        self.events.extend(self.s.take_events());
    }
}

/// The replayed rows are the recorded ones, compared as text: `{:?}` writes every f64 so
/// that it reads back to the same bits. A failure names the first row that differs.
fn assert_same_rows(got: &[ControlRow], want: &[ControlRow]) {
    let text = |r: &ControlRow| format!("{r:?}");
    if let Some(i) = (0..got.len().min(want.len())).find(|&i| text(&got[i]) != text(&want[i])) {
        panic!(
            "row {i} differs:\n replayed {}\n recorded {}",
            text(&got[i]),
            text(&want[i])
        );
    }
    assert_eq!(got.len(), want.len(), "row counts");
}

/// The caller begins at `t` [ns], before the sensor of `tick`; the MCU then opens the
/// calibration window the host asks for and holds still through it. Returns the next tick and
/// receive time [ns], with the session arming.
fn begin_and_calibrate(r: &mut Recorder, tick: u32, t: u64) -> (u32, u64) {
    r.s.begin(t);
    let window = still_window(tick);
    let mut t = t - MS;
    for m in &window {
        t += MS;
        r.read(std::slice::from_ref(m), t);
    }
    assert_eq!(r.s.phase(), Phase::Arming);
    (tick + window.len() as u32, t)
}

/// A session calibrated on a still window and armed for a few ticks; returns the next tick and
/// receive time [ns].
fn armed(r: &mut Recorder) -> (u32, u64) {
    r.read(&[ack(1000, false)], MS);
    assert_eq!(r.s.phase(), Phase::Connected);
    let base = status::HANDSHAKE_DONE;
    let (mut tick, mut t) = begin_and_calibrate(r, 1, 2 * MS);
    let st = base | status::ARMED;
    for _ in 0..20 {
        t += MS;
        r.read(&[sensor(tick, st, 0.01, 3)], t);
        tick += 1;
    }
    assert_eq!(r.s.phase(), Phase::Armed);
    (tick, t)
}

#[test]
fn a_stop_that_timed_out_between_reads_replays_to_the_same_rows_and_events() {
    let mut r = Recorder::new();
    let (mut tick, mut t) = armed(&mut r);
    let armed_st = status::HANDSHAKE_DONE | status::ARMED;
    // the caller stops; the MCU goes on armed for five ticks (the disarms do not reach it)
    t += MS;
    r.request_stop(t);
    let stop_tick = tick;
    for _ in 0..5 {
        r.read(&[sensor(tick, armed_st, 0.01, 3)], t);
        tick += 1;
        t += MS;
    }
    assert_eq!(r.s.phase(), Phase::Stopping);
    // then silence: the caller polls between reads until the stop's timeout (0.25 s) runs out
    let quiet_from = t;
    while r.s.phase() == Phase::Stopping {
        t += 20 * MS;
        r.poll(t);
        assert!(t - quiet_from < 400 * MS, "the stop did not time out");
    }
    assert_eq!(r.s.phase(), Phase::Stopped);
    assert!(!r.s.stop_info().expect("stopped").disarm_confirmed);
    // the link comes back, the MCU disarmed by its own watchdog: read after the stop ended
    for _ in 0..3 {
        t += MS;
        r.read(&[sensor(tick, status::HANDSHAKE_DONE, 0.0, 3)], t);
        tick += 1;
    }
    let phases: Vec<_> = r.rows.iter().rev().take(3).map(|row| row.phase).collect();
    assert_eq!(phases, ["stopped"; 3]);

    let got = replay(&Scenario::default(), HostOptions::default(), 0, &r.inputs).unwrap();
    assert_same_rows(&got.rows, &r.rows);
    assert_eq!(got.events, r.events);
    assert_eq!(got.stop_tick, Some(stop_tick));
    assert_eq!(got.begin_tick, Some(1));
}

#[test]
fn reads_before_begin_reads_of_several_sensors_and_setpoints_replay_to_the_same_rows() {
    let mut r = Recorder::new();
    r.read(&[ack(1000, false)], MS);
    let base = status::HANDSHAKE_DONE;
    // the MCU streams while the caller is still busy (reading parameters) before it begins
    let mut t = MS;
    for tick in 1..4 {
        t += MS;
        r.read(&[sensor(tick, base, 0.0, 0)], t);
    }
    assert_eq!(r.rows.last().unwrap().phase, "connected");
    let (mut tick, mut t) = begin_and_calibrate(&mut r, 4, t + MS);
    let st = base | status::ARMED;
    for n in 0..200 {
        t += MS;
        if n == 50 || n == 120 {
            // a setpoint between reads, at the receive time of the read after it
            let v = if n == 50 { 0.3 } else { -0.1 };
            r.s.set_velocity(v, 0.0, t).unwrap();
            r.inputs.push(Recorded {
                log_ns: t,
                input: Input::Setpoint(v, 0.0),
            });
        }
        if n % 7 == 3 {
            // a read that found two sensor messages (the host was late): only the newer one
            // is answered
            r.read(
                &[
                    sensor(tick, st, 0.01, 3 + n),
                    sensor(tick + 1, st, 0.01, 4 + n),
                ],
                t,
            );
            tick += 2;
        } else {
            r.read(&[sensor(tick, st, 0.01, 3 + n)], t);
            tick += 1;
        }
    }
    assert_eq!(r.s.phase(), Phase::Armed);
    let moving = r.rows.iter().filter(|row| row.x_ref[1] > 0.0).count();
    assert!(
        moving > 10,
        "the setpoint moved the reference ({moving} rows)"
    );

    let got = replay(&Scenario::default(), HostOptions::default(), 0, &r.inputs).unwrap();
    assert_same_rows(&got.rows, &r.rows);
    assert_eq!(got.events, r.events);
    assert_eq!(got.begin_tick, Some(4));
    assert_eq!(got.stop_tick, None);
}

#[test]
fn a_stop_that_timed_out_at_the_end_of_a_read_replays_with_that_read_still_stopping() {
    // the MCU goes on streaming, armed, past the stop's timeout (0.25 s): the session's own
    // poll at the end of a read ends the stop, so that read's row is still `stopping` and the
    // next one `stopped`; a replay that polled before each read would end it a row early
    let mut r = Recorder::new();
    let (mut tick, mut t) = armed(&mut r);
    t += MS;
    r.request_stop(t);
    let armed_st = status::HANDSHAKE_DONE | status::ARMED;
    while r.s.phase() == Phase::Stopping {
        r.read(&[sensor(tick, armed_st, 0.01, 3)], t);
        tick += 1;
        t += MS;
        assert!(tick < 1000, "the stop did not time out");
    }
    assert!(!r.s.stop_info().expect("stopped").disarm_confirmed);
    for _ in 0..3 {
        r.read(&[sensor(tick, armed_st, 0.01, 3)], t);
        tick += 1;
        t += MS;
    }
    let phases: Vec<_> = r.rows.iter().rev().take(5).map(|row| row.phase).collect();
    assert_eq!(
        phases,
        ["stopped", "stopped", "stopped", "stopping", "stopping"]
    );

    let got = replay(&Scenario::default(), HostOptions::default(), 0, &r.inputs).unwrap();
    assert_same_rows(&got.rows, &r.rows);
    assert_eq!(got.events, r.events);
}

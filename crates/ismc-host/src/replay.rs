//! Replay of a run log: the recorded inputs of a [`HostSession`] fed back through a new one.
//!
//! The session is driven by its own code, not a copy of it: every recorded sensor message and
//! every other received message goes through [`HostSession::handle`] at its recorded receive
//! time, grouped as it was read (the records of one read share one receive time), so the
//! calibration window, the gyro bias, the arming tick, the reference time base, the phases and
//! the zero-order hold of missed ticks are the session's own. The `/control` rows it computes
//! are returned for comparison with the recorded ones.
//!
//! Two decisions of the caller reach the session only as calls and are in the log only as
//! their effect: when it began the start checks ([`HostSession::begin`], after the handshake
//! and the parameters) and a stop it requested from outside (a signal, an exception, a lost
//! port: [`HostSession::request_stop`]). The replay takes them from the recorded phase column:
//! it calls `begin` before the first sensor whose recorded phase is past `connected` while
//! its own session is still connected, and `request_stop` before the first sensor recorded in
//! `stopping` or `stopped` while its own session is not stopping. Time-driven work the caller
//! polled for between reads (link loss, the stop's timeout) is the session's own
//! [`HostSession::poll`] at the next recorded receive time, called where the recorded phases
//! show it happened. Everything else is recomputed.
//!
//! A live gain update the recorded session applied (a `/gains` record with status `applied`)
//! is a third decision from outside. The session logged it at the receive time of the sensor
//! whose step it entered, so it lies in the same read: the replay stages its fields
//! ([`HostSession::stage_gains`]) before it hands that read to the session, which then puts
//! them in force at the same tick. Refused updates changed nothing and are not replayed.
//!
//! Live velocity setpoints (`/setpoint`) are inputs too: each is given to the
//! session ([`HostSession::set_velocity`]) where it stands in the file, between the reads it
//! came between, and the session itself decides again at which tick it applies and whether
//! it was dropped. Everything else is recomputed.

use std::collections::BTreeMap;

use ismc_proto::{Message, Sensor};
use ismc_sim::Scenario;

use crate::{ControlRow, GainUpdate, HostOptions, HostSession, Phase, StopReason};

/// One recorded input of the session.
#[derive(Debug, Clone, PartialEq)]
pub enum Input {
    /// A sensor message (`/sensor`) with the phase its `/control` row recorded (None when the
    /// log has no row for it, as at the cut of a killed log).
    Sensor(Sensor, Option<Phase>),
    /// Another received message (`/messages`, direction `rx`).
    Message(Message),
    /// A live gain update the session applied (`/gains`, status `applied`: its `set`).
    Gains(GainUpdate),
    /// A live velocity setpoint the caller gave (`/setpoint`): `v_mps` [m/s], `omega_radps`
    /// [rad/s]. It was given between reads, so it is never part of a read's group.
    Setpoint(f64, f64),
}

/// An input at its recorded receive time.
#[derive(Debug, Clone, PartialEq)]
pub struct Recorded {
    /// The record's `log_time` [ns].
    pub log_ns: u64,
    /// What was received.
    pub input: Input,
}

/// What a replay computed.
#[derive(Debug, Clone)]
pub struct Replay {
    /// One `/control` row per recorded sensor message, in order.
    pub rows: Vec<ControlRow>,
    /// The sensor tick before which `begin` was called (from the recorded phases).
    pub begin_tick: Option<u32>,
    /// The sensor tick before which a stop was requested (from the recorded phases).
    pub stop_tick: Option<u32>,
    /// The replayed session's events `(level, sentence)`.
    pub events: Vec<(u8, String)>,
}

/// Replay `inputs` (in their recorded order) through a session for `scenario` and `opts`;
/// `start_ns` is when the recorded session sent its hello (the log time of the `tx` hello).
///
/// The log times are used as the session's clock with `epoch_offset_ns = 0`: the recorded
/// times are the session's clock plus a constant, and the session only ever uses differences.
pub fn replay(
    scenario: &Scenario,
    opts: HostOptions,
    start_ns: u64,
    inputs: &[Recorded],
) -> Result<Replay, String> {
    let opts = HostOptions {
        epoch_offset_ns: 0,
        ..opts
    };
    let mut s = HostSession::new(scenario, opts, None, &BTreeMap::new(), start_ns)?;
    s.set_capture(true);
    let _hello = s.start(start_ns);
    let mut out = Vec::new();
    let mut msgs = Vec::new();
    let mut rows = Vec::with_capacity(inputs.len());
    let mut events = Vec::new();
    let (mut begin_tick, mut stop_tick) = (None, None);
    let mut prev_ns = start_ns;
    let mut i = 0;
    while i < inputs.len() {
        let t = inputs[i].log_ns;
        if let Input::Setpoint(v, w) = inputs[i].input {
            s.set_velocity(v, w, t)?;
            events.extend(s.take_events());
            i += 1;
            continue;
        }
        let mut j = i;
        while j < inputs.len()
            && inputs[j].log_ns == t
            && !matches!(inputs[j].input, Input::Setpoint(..))
        {
            j += 1;
        }
        let group = &inputs[i..j];
        let first = group.iter().find_map(|r| match &r.input {
            Input::Sensor(m, p) => Some((m.tick, *p)),
            Input::Message(_) | Input::Gains(_) | Input::Setpoint(..) => None,
        });
        if let Some((tick, Some(p))) = first {
            let now = s.phase();
            let stopping = |p: Phase| matches!(p, Phase::Stopping | Phase::Stopped);
            if stopping(p) && !stopping(now) {
                // the session's own time-driven checks first (link loss, the handshake's
                // timeout: due by now if they were due when the caller polled); then the caller
                out.clear();
                s.poll(t, &mut out);
                if !stopping(s.phase()) {
                    s.request_stop(
                        StopReason::End,
                        "stop requested by the caller (replayed)",
                        t,
                    );
                }
                stop_tick.get_or_insert(tick);
            } else if p == Phase::Stopped && now == Phase::Stopping {
                // the stop's timeout ran out while the caller polled between reads
                out.clear();
                s.poll(t, &mut out);
            } else if now == Phase::Connected && !matches!(p, Phase::Connected | Phase::Handshake) {
                s.begin(t);
                begin_tick.get_or_insert(tick);
            }
        }
        for r in group {
            if let Input::Gains(u) = &r.input {
                // a refusal (a what-if under another law) is the replayed session's own event
                let _ = s.stage_gains(u, "(replayed)", "twmr replay", t);
            }
        }
        msgs.clear();
        msgs.extend(group.iter().filter_map(|r| match &r.input {
            Input::Sensor(m, _) => Some(Message::Sensor(*m)),
            Input::Message(m) => Some(*m),
            Input::Gains(_) | Input::Setpoint(..) => None,
        }));
        out.clear();
        s.handle(&msgs, t, prev_ns, &mut out);
        rows.extend(s.take_rows());
        events.extend(s.take_events());
        prev_ns = t;
        i = j;
    }
    Ok(Replay {
        rows,
        begin_tick,
        stop_tick,
        events,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_phase_name_reads_back() {
        for p in Phase::ALL {
            assert_eq!(Phase::from_name(p.name()), Some(p));
        }
        assert_eq!(Phase::from_name("ready"), None);
    }
}

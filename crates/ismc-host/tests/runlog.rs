//! The run log a session writes (`docs/LOG_FORMAT.md`), read back with the `mcap` crate's own
//! reader: every channel's schema is a JSON Schema declaring every field its messages
//! carry, the `/control` rows are the session's own, the times and sequence numbers are as
//! written, and each flush puts complete chunks on disk while the run goes on.

mod common;

use std::collections::BTreeMap;
use std::path::Path;

use common::{ack, sensor, still_window, TmpFile, MS};
use ismc_host::runlog::{channel_schemas, RunLog, SetpointRow, TOPICS};
use ismc_host::{ControlRow, GainUpdate, HostOptions, HostSession, Phase, StopReason};
use ismc_proto::{status, Message};
use ismc_sim::Scenario;
use serde_json::Value;

/// One message read back: topic, sequence, log and publish time [ns], data.
struct Read {
    topic: String,
    sequence: u32,
    log_ns: u64,
    publish_ns: u64,
    data: Value,
}

/// The messages of the complete chunks of `bytes`, in file order (a file cut short ends the
/// stream with an error, after them).
fn messages(bytes: &[u8]) -> Vec<Read> {
    let mut out = Vec::new();
    for m in mcap::MessageStream::new(bytes).expect("an MCAP file") {
        let Ok(m) = m else { break };
        let data = serde_json::from_slice(&m.data).expect("JSON data");
        out.push(Read {
            topic: m.channel.topic.clone(),
            sequence: m.sequence,
            log_ns: m.log_time,
            publish_ns: m.publish_time,
            data,
        });
    }
    out
}

/// The JSON Schema's property names of a channel's schema text.
fn properties(schema: &str) -> Vec<String> {
    let v: Value = serde_json::from_str(schema).expect("the schema is JSON");
    assert_eq!(v["type"], "object", "{schema}");
    let mut keys: Vec<String> = v["properties"]
        .as_object()
        .expect("properties")
        .keys()
        .cloned()
        .collect();
    keys.sort();
    keys
}

fn keys(v: &Value) -> Vec<String> {
    let mut k: Vec<String> = v.as_object().expect("an object").keys().cloned().collect();
    k.sort();
    k
}

const FLUSH_S: f64 = 0.1;

/// A session logging to `path` driven through connect, calibration, 300 armed ticks with a
/// setpoint, and a stop the MCU confirms; returns its captured rows, the last receive time
/// [ns], and the file's bytes as they were on disk before the log was finished.
fn run(path: &Path, metadata: &BTreeMap<String, String>) -> (Vec<ControlRow>, u64, Vec<u8>) {
    let opts = HostOptions {
        flush_every_s: FLUSH_S,
        ..HostOptions::default()
    };
    let mut s = HostSession::new(&Scenario::default(), opts, Some(path), metadata, 0).unwrap();
    s.set_capture(true);
    s.start(0);
    let mut out = Vec::new();
    let mut rows = Vec::new();
    let mut t = MS;
    s.handle(&[ack(1000, false)], t, 0, &mut out);
    let base = status::HANDSHAKE_DONE;
    t += MS;
    s.begin(t);
    let mut read_msg = |s: &mut HostSession, m: Message, t: u64| {
        s.handle(&[m], t, t - MS, &mut Vec::new());
        rows.extend(s.take_rows());
    };
    let window = still_window(1);
    for (k, m) in window.iter().enumerate() {
        read_msg(&mut s, *m, t + k as u64 * MS);
    }
    t += (window.len() as u64 - 1) * MS;
    let mut read =
        |s: &mut HostSession, tick: u32, st: u16, t: u64| read_msg(s, sensor(tick, st, 0.0, 0), t);
    let mut tick = 1 + window.len() as u32;
    for n in 0..300 {
        t += MS;
        if n == 100 {
            s.set_velocity(0.3, 0.0, t).unwrap();
        }
        if n == 150 {
            let update = GainUpdate {
                rho0: Some(0.6),
                ..Default::default()
            };
            s.stage_gains(&update, r#"{"rho0": 0.6}"#, "the test", t)
                .unwrap();
        }
        read(&mut s, tick, base | status::ARMED, t);
        tick += 1;
    }
    assert_eq!(s.phase(), Phase::Armed);
    t += MS;
    s.request_stop(StopReason::End, "the test's stop", t);
    read(&mut s, tick, base, t);
    assert_eq!(s.phase(), Phase::Stopped);
    let on_disk = std::fs::read(path).unwrap();
    s.finish_log(&BTreeMap::new()).unwrap();
    (rows, t, on_disk)
}

#[test]
fn a_sessions_log_reads_back_with_the_mcap_reader_as_written() {
    let f = TmpFile::new("session.mcap");
    let metadata = BTreeMap::from([("scenario".to_string(), "default".to_string())]);
    let (rows, t_end, on_disk) = run(&f.0, &metadata);
    let bytes = std::fs::read(&f.0).unwrap();
    let all = messages(&bytes);

    // the summary: its count is the messages read, and a chunk closes at each flush only
    let summary = mcap::Summary::read(&bytes).unwrap().expect("a summary");
    let stats = summary.stats.expect("statistics");
    assert_eq!(stats.message_count as usize, all.len());
    let links = all.iter().filter(|m| m.topic == "/link").count();
    assert!(
        summary.chunk_indexes.len() <= links + 2,
        "{} chunks for {links} flushes",
        summary.chunk_indexes.len()
    );

    // every channel: JSON messages under a JSON Schema that declares their fields
    let want = channel_schemas();
    assert_eq!(want.len(), TOPICS.len());
    for ch in summary.channels.values() {
        let (_, name, schema) = want.iter().find(|(t, ..)| *t == ch.topic).expect("a topic");
        let sch = ch.schema.as_ref().expect("a schema");
        assert_eq!(
            (sch.name.as_str(), sch.encoding.as_str()),
            (*name, "jsonschema")
        );
        assert_eq!(std::str::from_utf8(&sch.data).unwrap(), schema);
        assert_eq!(ch.message_encoding, "json");
        let props = properties(schema);
        // (a field the row leaves out when it has no value, as the yaw loop's, is declared
        // all the same)
        for m in all.iter().filter(|m| m.topic == ch.topic) {
            let undeclared: Vec<_> = keys(&m.data)
                .into_iter()
                .filter(|k| !props.contains(k))
                .collect();
            assert!(undeclared.is_empty(), "{}: {undeclared:?}", ch.topic);
        }
    }
    assert_eq!(summary.channels.len(), TOPICS.len());

    // the sequence numbers count the messages in the order they were written
    for (i, m) in all.iter().enumerate() {
        assert_eq!(m.sequence as usize, i);
    }

    // /control: the session's own rows, at the receive time of their sensor
    let control: Vec<&Read> = all.iter().filter(|m| m.topic == "/control").collect();
    let sensors: Vec<&Read> = all.iter().filter(|m| m.topic == "/sensor").collect();
    assert_eq!(control.len(), rows.len());
    assert_eq!(sensors.len(), rows.len());
    for ((c, s), row) in control.iter().zip(&sensors).zip(&rows) {
        assert_eq!(c.data, serde_json::to_value(row).unwrap());
        assert_eq!(c.log_ns, s.log_ns);
        assert_eq!(c.data["tick"], s.data["tick"]);
    }
    // /sensor: published at the MCU's own time, 1 ms a tick (timestamp_us = 1000 tick)
    for w in sensors.windows(2) {
        let dt = w[1].data["tick"].as_u64().unwrap() - w[0].data["tick"].as_u64().unwrap();
        assert_eq!(w[1].publish_ns - w[0].publish_ns, dt * MS);
    }

    // /link: one each flush, flush_every_s apart at least, through the run
    let link_times: Vec<u64> = all
        .iter()
        .filter(|m| m.topic == "/link")
        .map(|m| m.log_ns)
        .collect();
    let every = (FLUSH_S * 1e9) as u64;
    assert!(
        link_times.len() as u64 >= t_end / every - 1,
        "{link_times:?}"
    );
    // (the last is the final counters, written when the log is finished): a flush is due as
    // soon as flush_every_s has passed, here at exactly each 0.1 s, as a read comes each 1 ms
    let (last, flushes) = link_times.split_last().unwrap();
    for (k, t) in flushes.iter().enumerate() {
        assert_eq!(*t, (k as u64 + 1) * every, "{link_times:?}");
    }
    assert_eq!(*last, t_end);

    // /timing: each answered sensor's, logged at the next read, at its own receive time
    let timing: Vec<&Read> = all.iter().filter(|m| m.topic == "/timing").collect();
    assert_eq!(timing.len(), sensors.len() - 1);
    for (tm, s) in timing.iter().zip(&sensors) {
        assert_eq!((&tm.data["tick"], tm.log_ns), (&s.data["tick"], s.log_ns));
        assert_eq!(tm.data["answered"], true);
    }

    // /gains: the update, applied from the next tick on
    let gains: Vec<&Read> = all.iter().filter(|m| m.topic == "/gains").collect();
    assert_eq!(gains.len(), 1);
    assert_eq!(gains[0].data["status"], "applied");
    assert_eq!(gains[0].data["client"], "the test");
    assert_eq!(gains[0].data["new"]["rho0"], 0.6);

    // /setpoint, /messages, /events
    let sp: Vec<&Read> = all.iter().filter(|m| m.topic == "/setpoint").collect();
    assert_eq!(sp.len(), 1);
    let want_sp = SetpointRow {
        tick: 502,
        v_mps: 0.3,
        omega_radps: 0.0,
    };
    assert_eq!(sp[0].data, serde_json::to_value(want_sp).unwrap());
    assert!(all
        .iter()
        .any(|m| m.topic == "/messages" && m.data["direction"] == "rx"));
    let events: Vec<&Read> = all.iter().filter(|m| m.topic == "/events").collect();
    assert!(events.len() >= 3, "arming, the stop, the disarm");
    for e in &events {
        let ts = &e.data["timestamp"];
        let ns = ts["sec"].as_u64().unwrap() * 1_000_000_000 + ts["nsec"].as_u64().unwrap();
        assert_eq!(ns, e.log_ns);
        assert!(ts["nsec"].as_u64().unwrap() < 1_000_000_000);
    }
    assert!(events
        .iter()
        .any(|e| e.data["message"] == "the test's stop"));

    // the metadata records: the caller's, then the stop's
    let mut meta = BTreeMap::new();
    for r in mcap::read::LinearReader::new(&bytes).unwrap() {
        if let mcap::records::Record::Metadata(m) = r.unwrap() {
            meta.insert(m.name.clone(), m.metadata.clone());
        }
    }
    assert_eq!(meta["twmr"], metadata);
    assert_eq!(meta["twmr.stop"]["reason"], "end");

    // before it was finished, the file on disk held every message written up to the last
    // flush (whose /link record closes it), and nothing after
    let early = messages(&on_disk);
    let last_flush = *flushes.last().unwrap();
    let upto = all
        .iter()
        .position(|m| m.topic == "/link" && m.log_ns == last_flush)
        .unwrap();
    assert!(upto > 500, "{upto}");
    assert_eq!(early.len(), upto + 1);
    for (a, b) in early.iter().zip(&all) {
        assert_eq!((a.sequence, &a.data), (b.sequence, &b.data));
    }
}

#[test]
fn a_run_log_counts_what_it_wrote_and_an_event_splits_its_time() {
    let f = TmpFile::new("direct.mcap");
    let mut log = RunLog::create(&f.0, &BTreeMap::new(), 1.0, 0).unwrap();
    log.event(3_999_999_999, 2, "late");
    let row = SetpointRow {
        tick: 7,
        v_mps: -0.25,
        omega_radps: 1.5,
    };
    log.setpoint(4_000_000_000, &row);
    assert_eq!(log.messages_written, 2);
    log.finish(&BTreeMap::new()).unwrap();
    let all = messages(&std::fs::read(&f.0).unwrap());
    assert_eq!(all.len(), 2);
    assert_eq!(all[0].data["timestamp"]["sec"], 3);
    assert_eq!(all[0].data["timestamp"]["nsec"], 999_999_999);
    assert_eq!(all[0].data["message"], "late");
    assert_eq!(
        (all[0].log_ns, all[0].publish_ns),
        (3_999_999_999, 3_999_999_999)
    );
    assert_eq!(all[1].data, serde_json::to_value(row).unwrap());
}

#[test]
fn a_log_that_cannot_be_made_is_refused_naming_its_path() {
    let dir = std::env::temp_dir().join(format!("twmr-{}-no-such-dir", std::process::id()));
    let path = dir.join("run.mcap");
    let Err(e) = RunLog::create(&path, &BTreeMap::new(), 1.0, 0) else {
        panic!("a log in a missing directory was made");
    };
    let text = e.to_string();
    assert!(text.contains(&path.display().to_string()), "{text}");
}

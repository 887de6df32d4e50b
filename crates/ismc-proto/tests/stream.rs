//! Stream decoder robustness: a million random and mutated inputs, and long corrupted streams.

mod common;

use common::{encode, random_message, Rng};
use ismc_proto::*;

/// Feeds `bytes` and returns the accepted frames and the number of rejections.
fn run(dec: &mut FrameDecoder, bytes: &[u8]) -> (Vec<(u8, Message)>, usize) {
    let mut ok = Vec::new();
    let mut rejected = 0;
    for r in dec.feed(bytes) {
        match r {
            Ok(f) => ok.push(f),
            Err(_) => rejected += 1,
        }
    }
    (ok, rejected)
}

/// 500 000 chunks of random bytes (with varying densities of 0x00 so that short frames,
/// long frames and overruns all occur). Nothing valid was sent, so nothing may be accepted.
#[test]
fn fuzz_random_bytes_never_accepted() {
    let mut r = Rng(0x5EED_0001);
    let mut dec = FrameDecoder::new();
    let mut buf = Vec::with_capacity(128);
    let mut results = 0usize;
    const INPUTS: usize = 500_000;
    for i in 0..INPUTS {
        buf.clear();
        let len = 1 + r.below(96);
        let zero_every = [4usize, 16, 64, 100_000][i % 4];
        for _ in 0..len {
            let b = if r.below(zero_every) == 0 { 0 } else { r.u8() };
            buf.push(b);
        }
        let (ok, rej) = run(&mut dec, &buf);
        assert!(
            ok.is_empty(),
            "random input accepted: {ok:?} from {buf:02x?}"
        );
        results += rej;
    }
    let s = dec.stats();
    println!("random bytes: {INPUTS} inputs, {results} frames rejected, stats {s:?}");
    assert_eq!(s.frames_ok, 0);
    assert!(s.overruns > 0 && s.crc_errors > 0 && s.framing_errors > 0);
    // The decoder still works afterwards.
    let m = Message::Heartbeat(Heartbeat {
        tick: 1,
        uptime_ms: 2,
    });
    let mut f = vec![0u8];
    f.extend(encode(&m, 9));
    assert_eq!(run(&mut dec, &f).0, vec![(9, m)]);
}

fn mutate(r: &mut Rng, f: &mut Vec<u8>) {
    for _ in 0..1 + r.below(4) {
        if f.is_empty() {
            f.push(r.u8());
            continue;
        }
        let i = r.below(f.len());
        match r.below(8) {
            0 | 1 => f[i] ^= 1 << r.below(8),
            2 => f[i] = r.u8(),
            3 => f.insert(i, r.u8()),
            4 => {
                f.remove(i);
            }
            5 => f.truncate(i),
            6 => f[i] = 0,
            _ => {
                // Duplicate a short range (a classic UART/DMA glitch).
                let j = (i + 1 + r.below(8)).min(f.len());
                let dup: Vec<u8> = f[i..j].to_vec();
                for (k, b) in dup.into_iter().enumerate() {
                    f.insert(j + k, b);
                }
            }
        }
    }
}

/// 500 000 mutated valid frames, interleaved with clean frames. Every accepted frame must be
/// one of the frames actually sent, and clean frames after an intact delimiter must get through.
#[test]
fn fuzz_mutated_frames_only_originals_accepted() {
    let mut r = Rng(0x5EED_0002);
    let mut dec = FrameDecoder::new();
    const INPUTS: usize = 500_000;
    let (mut accepted, mut mutated_accepted, mut clean_sent, mut clean_ok) = (0, 0, 0, 0);
    let mut recent: Vec<(u8, Message)> = Vec::new();
    for i in 0..INPUTS {
        let m = random_message(&mut r);
        let seq = i as u8;
        let mut f = encode(&m, seq);
        mutate(&mut r, &mut f);
        recent.push((seq, m));
        let mut stream = f;
        // Every 4th input is followed by a delimiter and a clean frame, which must decode.
        let clean = if i % 4 == 0 {
            let c = random_message(&mut r);
            let cs = seq.wrapping_add(128);
            stream.push(0);
            stream.extend(encode(&c, cs));
            recent.push((cs, c));
            clean_sent += 1;
            Some((cs, c))
        } else {
            None
        };
        let (ok, _) = run(&mut dec, &stream);
        for a in &ok {
            assert!(
                recent.iter().rev().take(4).any(|o| o == a),
                "accepted a frame that was never sent: {a:?}"
            );
            accepted += 1;
            if Some(*a) == clean {
                clean_ok += 1;
            } else {
                mutated_accepted += 1;
            }
        }
        if let Some(c) = clean {
            assert!(ok.contains(&c), "clean frame after delimiter lost");
        }
        if recent.len() > 8 {
            recent.drain(..recent.len() - 4);
        }
    }
    let s = dec.stats();
    println!(
        "mutated frames: {INPUTS} mutated + {clean_sent} clean sent, {accepted} accepted \
         ({clean_ok} clean, {mutated_accepted} mutated frames that still decoded to their \
         original), stats {s:?}"
    );
    assert_eq!(clean_ok, clean_sent);
}

struct StreamResult {
    sent: usize,
    byte_errors: usize,
    accepted: usize,
    rejected: usize,
    clean: usize,
}

/// Sends `n` frames through a channel that flips bits, drops bytes and inserts bytes, each at
/// `rate / 3` per byte; checks that no corrupted frame is accepted and that every frame whose
/// bytes and preceding delimiter are untouched is decoded.
fn corrupted_stream(n: usize, rate: f64, seed: u64) -> StreamResult {
    let mut r = Rng(seed);
    let mut clean = vec![0u8]; // a leading delimiter flushes the receiver
    let mut sent = Vec::with_capacity(n);
    let mut spans = Vec::with_capacity(n); // (index of preceding delimiter, index of own delimiter)
    for i in 0..n {
        let m = random_message(&mut r);
        let seq = i as u8;
        let prev = clean.len() - 1;
        clean.extend(encode(&m, seq));
        spans.push((prev, clean.len() - 1));
        sent.push((seq, m));
    }
    let mut touched = vec![false; clean.len()];
    let mut wire = Vec::with_capacity(clean.len() + clean.len() / 50);
    let mut byte_errors = 0;
    for (i, &b) in clean.iter().enumerate() {
        if r.chance(rate) {
            byte_errors += 1;
            touched[i] = true;
            match r.below(3) {
                0 => wire.push(b ^ (1 << r.below(8))),
                1 => {} // dropped
                _ => {
                    wire.push(r.u8()); // inserted before this byte
                    wire.push(b);
                }
            }
        } else {
            wire.push(b);
        }
    }
    let mut dec = FrameDecoder::new();
    let (ok, rejected) = run(&mut dec, &wire);
    // Accepted frames must be original frames, in order.
    let mut decoded = vec![false; n];
    let mut j = 0;
    for a in &ok {
        let k = (j..n)
            .find(|&k| sent[k] == *a)
            .unwrap_or_else(|| panic!("corrupted frame accepted: {a:?}"));
        decoded[k] = true;
        j = k + 1;
    }
    let mut clean_frames = 0;
    for (k, &(prev, end)) in spans.iter().enumerate() {
        if !touched[prev..=end].iter().any(|&t| t) {
            clean_frames += 1;
            assert!(
                decoded[k],
                "frame {k} untouched but not decoded (rate {rate})"
            );
        }
    }
    // Each byte error costs at most two frames (a touched delimiter ends one frame and
    // precedes the next); everything else must get through.
    assert!(n - ok.len() <= 2 * byte_errors);
    assert_eq!(dec.stats().frames_ok as usize, ok.len());
    StreamResult {
        sent: n,
        byte_errors,
        accepted: ok.len(),
        rejected,
        clean: clean_frames,
    }
}

#[test]
fn corrupted_streams_accept_nothing_corrupted_and_resync_within_one_frame() {
    const N: usize = 20_000;
    for (i, rate) in [1e-3, 3e-3, 1e-2].into_iter().enumerate() {
        let s = corrupted_stream(N, rate, 0xC0FF_EE00 + i as u64);
        println!(
            "byte error rate {rate:.0e}: frames sent {}, byte errors {}, accepted {}, \
             rejected {}, lost {}, untouched {} (all decoded), corrupted accepted 0",
            s.sent,
            s.byte_errors,
            s.accepted,
            s.rejected,
            s.sent - s.accepted,
            s.clean
        );
        assert!(s.accepted >= s.clean);
    }
}

#[test]
fn overlong_frame_resyncs_on_next_delimiter() {
    let mut dec = FrameDecoder::new();
    let mut bytes = vec![0x55u8; 1000];
    bytes.push(0);
    let m = Message::ParamGet(ParamGet { id: 3 });
    bytes.extend(encode(&m, 1));
    let res: Vec<_> = dec.feed(&bytes).collect();
    assert_eq!(res, vec![Err(Error::Overrun), Ok((1, m))]);
    assert_eq!(dec.stats().overruns, 1);
    assert_eq!(dec.stats().frames_ok, 1);
}

#[test]
fn single_bad_byte_costs_exactly_one_frame() {
    let mut r = Rng(7);
    let msgs: Vec<_> = (0..50).map(|_| random_message(&mut r)).collect();
    let frames: Vec<Vec<u8>> = msgs
        .iter()
        .enumerate()
        .map(|(i, m)| encode(m, i as u8))
        .collect();
    for victim in 0..msgs.len() {
        for pos in 0..frames[victim].len() - 1 {
            let mut stream = Vec::new();
            for (i, f) in frames.iter().enumerate() {
                let mut f = f.clone();
                if i == victim {
                    f[pos] ^= 0x10;
                }
                stream.extend(f);
            }
            let mut dec = FrameDecoder::new();
            let (ok, _) = run(&mut dec, &stream);
            let want: Vec<_> = msgs
                .iter()
                .enumerate()
                .filter(|&(i, _)| i != victim)
                .map(|(i, m)| (i as u8, *m))
                .collect();
            assert_eq!(ok, want, "victim {victim} pos {pos}");
        }
    }
}

#[test]
fn frames_lost_counts_gaps() {
    assert_eq!(frames_lost(1, 2), 0);
    assert_eq!(frames_lost(255, 0), 0);
    assert_eq!(frames_lost(250, 3), 8);
}

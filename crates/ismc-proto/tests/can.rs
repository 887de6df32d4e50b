//! CAN: reassembly, mixed-tick rejection, corrupted parts, random-drop fuzz, and the whole
//! receive side of a node (`CanReceiver`).

mod common;

use common::{random_command, random_sensor, Rng};
use ismc_proto::*;

const BASE: u16 = 0x230;

fn sensor_with_tick(r: &mut Rng, tick: u32) -> Sensor {
    Sensor {
        tick,
        ..random_sensor(r)
    }
}

fn push_all(asm: &mut CanSensorAssembler, frames: &[CanFrame]) -> Vec<Result<Sensor, Error>> {
    frames.iter().filter_map(|f| asm.push(f)).collect()
}

#[test]
fn split_sensor_reassembles() {
    let mut r = Rng(1);
    let s = random_sensor(&mut r);
    let parts = can_encode_sensor(&s, BASE).unwrap();
    for (k, p) in parts.iter().enumerate() {
        assert_eq!(p.id, BASE + 1 + k as u16);
        assert_eq!((p.len, p.fd), (8, false));
        assert_eq!(p.data[0], s.tick as u8, "every part carries the stamp");
    }
    let mut asm = CanSensorAssembler::new(BASE).unwrap();
    assert_eq!(push_all(&mut asm, &parts), vec![Ok(s)]);
    assert_eq!(asm.stats().sensors_ok, 1);
}

#[test]
fn mixed_tick_parts_are_discarded() {
    let mut r = Rng(2);
    let a = sensor_with_tick(&mut r, 1000);
    let b = sensor_with_tick(&mut r, 1001);
    let pa = can_encode_sensor(&a, BASE).unwrap();
    let pb = can_encode_sensor(&b, BASE).unwrap();
    let mut asm = CanSensorAssembler::new(BASE).unwrap();
    // Parts 0..4 of tick A, then parts 4..7 of tick B: never a sensor.
    let mixed: Vec<CanFrame> = pa[..4].iter().chain(&pb[4..]).copied().collect();
    assert_eq!(push_all(&mut asm, &mixed), vec![]);
    assert_eq!(asm.stats().incomplete_dropped, 1);
    // The rest of tick B completes B.
    assert_eq!(push_all(&mut asm, &pb[..4]), vec![Ok(b)]);

    // Same stamp (ticks 256 apart): the CRC-16 rejects the mixture.
    let c = sensor_with_tick(&mut r, 1000 + 256);
    let pc = can_encode_sensor(&c, BASE).unwrap();
    let mixed: Vec<CanFrame> = pa[..4].iter().chain(&pc[4..]).copied().collect();
    assert_eq!(push_all(&mut asm, &mixed), vec![Err(Error::BadCrc)]);
    assert_eq!(asm.stats().crc_errors, 1);
}

#[test]
fn every_single_bit_flip_in_a_part_is_rejected() {
    let mut r = Rng(3);
    let s = random_sensor(&mut r);
    let parts = can_encode_sensor(&s, BASE).unwrap();
    for k in 0..parts.len() {
        for byte in 0..8 {
            for bit in 0..8 {
                let mut p = parts;
                p[k].data[byte] ^= 1 << bit;
                let mut asm = CanSensorAssembler::new(BASE).unwrap();
                let got = push_all(&mut asm, &p);
                assert!(
                    got.iter().all(|g| g.is_err()),
                    "part {k} byte {byte} bit {bit}: {got:?}"
                );
                // The assembler recovers with the next clean set.
                assert_eq!(push_all(&mut asm, &parts), vec![Ok(s)]);
            }
        }
    }
}

#[test]
fn command_frame_crc8_catches_single_bit_flips() {
    let mut r = Rng(4);
    for _ in 0..200 {
        let c = Message::Command(random_command(&mut r));
        let f = can_encode(&c, BASE).unwrap();
        assert_eq!(f.id, BASE);
        assert_eq!(can_decode(&f, BASE), Ok(c));
        for byte in 0..8 {
            for bit in 0..8 {
                let mut g = f;
                g.data[byte] ^= 1 << bit;
                assert!(can_decode(&g, BASE).is_err());
            }
        }
    }
}

#[test]
fn ids_lengths_and_bases_are_checked() {
    assert_eq!(check_can_base(0x100), Ok(()));
    assert_eq!(check_can_base(0x7F0), Ok(()));
    assert_eq!(check_can_base(0x101), Err(Error::BadCanId));
    assert_eq!(check_can_base(0x800), Err(Error::BadCanId));
    assert!(CanSensorAssembler::new(0x105).is_err());
    let hb = Message::Heartbeat(Heartbeat {
        tick: 5,
        uptime_ms: 6,
    });
    let f = can_encode(&hb, BASE).unwrap();
    assert_eq!(f.id, BASE + CAN_OFF_HEARTBEAT);
    assert_eq!(can_decode(&f, BASE + 0x10), Err(Error::BadCanId));
    let short = CanFrame::classic(f.id, &f.data()[..7]).unwrap();
    assert_eq!(can_decode(&short, BASE), Err(Error::BadLength));
    let reserved = CanFrame::classic(BASE + 0xC, &[0; 8]).unwrap();
    assert_eq!(can_decode(&reserved, BASE), Err(Error::BadCanId));
    let part = CanFrame::classic(BASE + 3, &[0; 8]).unwrap();
    assert_eq!(can_decode(&part, BASE), Err(Error::Unsupported));
    let bad_op = CanFrame::classic(BASE + CAN_OFF_PARAM_REQ, &[2, 1]).unwrap();
    assert_eq!(can_decode(&bad_op, BASE), Err(Error::BadValue));
    assert_eq!(
        can_encode(&Message::Hello(Hello::new(1)), BASE),
        Err(Error::Unsupported)
    );
    assert!(CanFrame::classic(0x800, &[]).is_none());
    assert!(CanFrame::classic(0x10, &[0; 9]).is_none());
    assert!(CanFrame::fd(0x10, &[0; 9]).is_none());
    assert!(CanFrame::fd(0x10, &[0; 48]).is_some());
    // A short sensor part is rejected; frames of other nodes are ignored.
    let mut asm = CanSensorAssembler::new(BASE).unwrap();
    let p = CanFrame::classic(BASE + 1, &[0; 7]).unwrap();
    assert_eq!(asm.push(&p), Some(Err(Error::BadLength)));
    let other = CanFrame::classic(BASE + 0x11, &[0; 8]).unwrap();
    assert_eq!(asm.push(&other), None);
    let cmd = CanFrame::classic(BASE, &[0; 8]).unwrap();
    assert_eq!(asm.push(&cmd), None);
    // FD sensor with the wrong length.
    let fd = CanFrame::fd(BASE + 1, &[0; 32]).unwrap();
    assert_eq!(can_decode_sensor_fd(&fd, BASE), Err(Error::BadLength));
}

/// 1 000 000 frames on the bus: sensor parts of consecutive ticks with random drops, duplicates,
/// swaps of neighbours, bit flips and junk frames on the sensor ids. No panic, and every
/// sensor the assembler yields is one that was sent.
#[test]
fn random_drop_fuzz_never_yields_a_wrong_sensor() {
    let mut r = Rng(5);
    let mut asm = CanSensorAssembler::new(BASE).unwrap();
    let mut bus: Vec<CanFrame> = Vec::new();
    let mut sent = Vec::new();
    let mut tick = 0u32;
    let (mut ok, mut err, mut clean_sets, mut clean_ok) = (0, 0, 0, 0);
    while bus.len() < 1_000_000 {
        tick = tick.wrapping_add(if r.chance(0.01) { 256 } else { 1 });
        let s = sensor_with_tick(&mut r, tick);
        sent.push(s);
        let parts = can_encode_sensor(&s, BASE).unwrap();
        let mut frames: Vec<CanFrame> = Vec::new();
        let mut damaged = false;
        for p in parts {
            if r.chance(0.05) {
                damaged = true;
                continue; // dropped
            }
            let mut p = p;
            if r.chance(0.01) {
                damaged = true;
                p.data[r.below(8)] ^= 1 << r.below(8);
            }
            frames.push(p);
            if r.chance(0.01) {
                frames.push(p); // duplicated
            }
            if r.chance(0.005) {
                damaged = true;
                let mut junk = CanFrame::classic(BASE + 1 + r.below(7) as u16, &[0; 8]).unwrap();
                for b in &mut junk.data[..8] {
                    *b = r.u8();
                }
                frames.push(junk);
            }
        }
        if frames.len() > 1 && r.chance(0.02) {
            let i = r.below(frames.len() - 1);
            frames.swap(i, i + 1);
        }
        let before = ok;
        for f in &frames {
            match asm.push(f) {
                Some(Ok(got)) => {
                    assert!(
                        sent.iter().rev().take(3).any(|x| *x == got),
                        "assembler yielded a sensor that was never sent: {got:?}"
                    );
                    ok += 1;
                }
                Some(Err(_)) => err += 1,
                None => {}
            }
        }
        if !damaged {
            clean_sets += 1;
            if ok > before {
                clean_ok += 1;
            }
        }
        bus.extend(frames);
        if sent.len() > 16 {
            sent.drain(..8);
        }
    }
    let s = asm.stats();
    println!(
        "CAN fuzz: {} frames, {ok} sensors accepted, {err} rejections, {clean_sets} undamaged \
         sets of which {clean_ok} accepted, stats {s:?}",
        bus.len()
    );
    assert!(
        clean_ok * 100 >= clean_sets * 99,
        "undamaged sets must be reassembled (only a stale set whose stamp came round again may cost one)"
    );
}

// ------------------------------------------------------------------ CanReceiver

fn push_rx(rx: &mut CanReceiver, frames: &[CanFrame]) -> Vec<Result<Message, Error>> {
    frames.iter().filter_map(|f| rx.push(f)).collect()
}

fn all_frames(m: &Message, fd: bool) -> Vec<CanFrame> {
    let frames = can_encode_message(m, BASE, fd).unwrap().as_slice().to_vec();
    let want = match m {
        Message::Sensor(_) if !fd => CAN_SENSOR_PARTS,
        Message::HelloAck(_) => 2,
        _ => 1,
    };
    assert_eq!(frames.len(), want, "{m:?}");
    frames
}

#[test]
fn receiver_yields_every_message_type() {
    let mut r = Rng(21);
    let mut rx = CanReceiver::new(BASE).unwrap();
    assert_eq!(rx.base(), BASE);
    let mut sent = 0;
    for i in 0..2000 {
        let mut m = common::random_message(&mut r);
        if let Message::Hello(h) = &mut m {
            h.host_nonce &= 0xFFFF; // on CAN the host picks 16-bit nonces
        }
        let fd = i % 3 == 0;
        let got = push_rx(&mut rx, &all_frames(&m, fd));
        assert_eq!(got, vec![Ok(m)], "{m:?}");
        sent += 1;
    }
    let s = rx.stats();
    assert_eq!(s.messages, sent);
    assert_eq!(s.rejected(), 0);
    assert_eq!(s.incomplete_dropped, 0);
}

#[test]
fn receiver_pairs_the_two_part_hello_ack() {
    let ack = |nonce| HelloAck::answer(&Hello::new(nonce), 1000, caps::LOCKSTEP);
    let [a1, b1] = can_encode_hello_ack(&ack(1), BASE).unwrap();
    let [a2, b2] = can_encode_hello_ack(&ack(2), BASE).unwrap();
    let hb = can_encode(
        &Message::Heartbeat(Heartbeat {
            tick: 1,
            uptime_ms: 1,
        }),
        BASE,
    )
    .unwrap();
    let mut rx = CanReceiver::new(BASE).unwrap();
    // Part A alone: kept, nothing yet.
    assert_eq!(rx.push(&a1), None);
    // Other frames in between do not break the pair.
    assert!(matches!(rx.push(&hb), Some(Ok(Message::Heartbeat(_)))));
    assert_eq!(rx.push(&b1), Some(Ok(Message::HelloAck(ack(1)))));
    // The pair was consumed: a repeated part B has no part A.
    assert_eq!(rx.push(&b1), Some(Err(Error::MissingPart)));
    assert_eq!(rx.stats().unpaired_ack, 1);
    // A newer part A replaces an older one. The parts of acks 1 and 2 differ only in part B
    // (the nonce), so pair a part A of another tick rate to see which A is used.
    let slow = HelloAck {
        tick_rate_hz: 200,
        ..ack(2)
    };
    let [a_slow, _] = can_encode_hello_ack(&slow, BASE).unwrap();
    assert_eq!(rx.push(&a2), None);
    assert_eq!(rx.push(&a_slow), None);
    assert_eq!(rx.push(&b2), Some(Ok(Message::HelloAck(slow))));
    // Part B without any part A since start.
    let mut rx = CanReceiver::new(BASE).unwrap();
    assert_eq!(rx.push(&b2), Some(Err(Error::MissingPart)));
    // A part A dropped by reset is not paired.
    assert_eq!(rx.push(&a2), None);
    rx.reset();
    assert_eq!(rx.push(&b2), Some(Err(Error::MissingPart)));
    assert_eq!(rx.stats().unpaired_ack, 2);
    assert_eq!(rx.stats().rejected(), 2);
    // A short part A is rejected at once.
    let short = CanFrame::classic(a2.id, &a2.data()[..6]).unwrap();
    assert_eq!(rx.push(&short), Some(Err(Error::BadLength)));
    assert_eq!(rx.push(&b2), Some(Err(Error::MissingPart)));
}

#[test]
fn receiver_rejects_foreign_and_reserved_ids() {
    let mut rx = CanReceiver::new(BASE).unwrap();
    let hb = Message::Heartbeat(Heartbeat {
        tick: 3,
        uptime_ms: 4,
    });
    // The same heartbeat from the neighbouring nodes, and frames at the reserved id.
    for base in [BASE - 0x10, BASE + 0x10] {
        let f = can_encode(&hb, base).unwrap();
        assert_eq!(rx.push(&f), Some(Err(Error::BadCanId)));
    }
    for id in [0, BASE - 1, BASE + 0xF, 0x7FF] {
        let f = CanFrame::classic(id, &[0; 8]).unwrap();
        assert_eq!(rx.push(&f), Some(Err(Error::BadCanId)), "id {id:#x}");
    }
    assert_eq!(rx.stats().foreign_id, 6);
    // FD frames where only the sensor has an FD layout.
    for off in [CAN_OFF_COMMAND, CAN_OFF_SENSOR + 2, CAN_OFF_HELLO] {
        let f = CanFrame::fd(BASE + off, &[0; 8]).unwrap();
        assert_eq!(
            rx.push(&f),
            Some(Err(Error::Unsupported)),
            "offset {off:#x}"
        );
    }
    // Wrong lengths, bad CRC-8, unknown parameter op.
    let f = CanFrame::classic(BASE + CAN_OFF_HEARTBEAT, &[0; 7]).unwrap();
    assert_eq!(rx.push(&f), Some(Err(Error::BadLength)));
    let mut cmd = can_encode(&Message::Command(random_command(&mut Rng(5))), BASE).unwrap();
    cmd.data[7] ^= 1;
    assert_eq!(rx.push(&cmd), Some(Err(Error::BadCrc)));
    let op = CanFrame::classic(BASE + CAN_OFF_PARAM_REQ, &[7, 1]).unwrap();
    assert_eq!(rx.push(&op), Some(Err(Error::BadValue)));
    let s = rx.stats();
    assert_eq!(
        (s.unsupported, s.bad_length, s.bad_crc, s.bad_value),
        (3, 1, 1, 1)
    );
    assert_eq!(s.frames, 12);
    assert_eq!(s.rejected(), 12);
    assert_eq!(s.messages, 0);
    // Still works afterwards.
    let f = can_encode(&hb, BASE).unwrap();
    assert_eq!(rx.push(&f), Some(Ok(hb)));
}

#[test]
fn receiver_never_mixes_interleaved_sensor_parts_of_different_ticks() {
    let mut r = Rng(22);
    let a = sensor_with_tick(&mut r, 500);
    let b = sensor_with_tick(&mut r, 501);
    let pa = can_encode_sensor(&a, BASE).unwrap();
    let pb = can_encode_sensor(&b, BASE).unwrap();
    let mut rx = CanReceiver::new(BASE).unwrap();
    let interleaved: Vec<CanFrame> = pa.iter().zip(&pb).flat_map(|(x, y)| [*x, *y]).collect();
    assert_eq!(push_rx(&mut rx, &interleaved), vec![]);
    // Every stamp change dropped the unfinished set.
    assert_eq!(rx.stats().incomplete_dropped, 13);
    assert_eq!(rx.stats().rejected(), 0);
    // A clean set, its parts in any order, completes.
    let mut shuffled = pb;
    shuffled.reverse();
    assert_eq!(push_rx(&mut rx, &shuffled), vec![Ok(Message::Sensor(b))]);
    // Ticks 256 apart share a stamp: the CRC-16 refuses the mixture.
    let c = sensor_with_tick(&mut r, 500 + 256);
    let pc = can_encode_sensor(&c, BASE).unwrap();
    let mixed: Vec<CanFrame> = pa[..3].iter().chain(&pc[3..]).copied().collect();
    assert_eq!(push_rx(&mut rx, &mixed), vec![Err(Error::BadCrc)]);
    assert_eq!(rx.stats().bad_crc, 1);
    // The FD layout of the same sensor passes straight through.
    let fd = can_encode_sensor_fd(&a, BASE).unwrap();
    assert_eq!(rx.push(&fd), Some(Ok(Message::Sensor(a))));
}

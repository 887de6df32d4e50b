//! CAN: reassembly, mixed-tick rejection, corrupted parts, random-drop fuzz.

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

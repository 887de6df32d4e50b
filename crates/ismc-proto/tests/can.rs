//! CAN: the classic cyclic sensor frames (pairing by stamp, incomplete and late ticks, the
//! narrow counters, the status frame), a random drop/duplicate/delay fuzz, and the whole
//! receive side of a node (`CanReceiver`).

mod common;

use common::{random_command, random_sensor, Rng};
use ismc_proto::*;

const BASE: u16 = 0x230;

/// What the classic layout carries of `x`, from the layout's definition (PROTOCOL.md 6):
/// `round(x / lsb)` (halves away from zero), saturated to +-32767, times `lsb`.
fn q(x: f32, lsb: f64) -> f32 {
    ((f64::from(x) / lsb).round().clamp(-32767.0, 32767.0) * lsb) as f32
}

/// The sensor a receiver builds from `s`'s frames when the previous sensor it built was
/// `built` from the sent `sent` (`prev = (sent, built)`), holding the status frame `status`:
/// the IMU quantised, the counters continued from the previous sensor by the true step (the
/// steps in these tests are within the layout's bounds).
fn expected(s: &Sensor, prev: Option<(&Sensor, &Sensor)>, status: (u16, u16)) -> Sensor {
    let (enc_left, enc_right, timestamp_us) = match prev {
        Some((ps, p)) => (
            p.enc_left
                .wrapping_add(s.enc_left.wrapping_sub(ps.enc_left)),
            p.enc_right
                .wrapping_add(s.enc_right.wrapping_sub(ps.enc_right)),
            p.timestamp_us
                .wrapping_add(s.timestamp_us.wrapping_sub(ps.timestamp_us)),
        ),
        None => (
            i32::from(s.enc_left as i16),
            i32::from(s.enc_right as i16),
            u32::from(s.timestamp_us as u16),
        ),
    };
    Sensor {
        enc_left,
        enc_right,
        timestamp_us,
        gyro: s.gyro.map(|x| q(x, 1.0 / 2048.0)),
        accel: s.accel.map(|x| q(x, 1.0 / 512.0)),
        battery_mv: status.0,
        faults: status.1,
        ..*s
    }
}

/// A classic-carriable random sensor (status bits 0..=7).
fn classic_sensor(r: &mut Rng, tick: u32) -> Sensor {
    Sensor {
        tick,
        status: r.u16() & 0x7F,
        ..random_sensor(r)
    }
}

/// A robot's run: consecutive ticks, counters moving by plausible steps.
fn run(r: &mut Rng, start: Sensor, n: usize) -> Vec<Sensor> {
    let mut s = start;
    let mut out = Vec::with_capacity(n);
    for _ in 0..n {
        out.push(s);
        s.tick = s.tick.wrapping_add(1);
        s.timestamp_us = s.timestamp_us.wrapping_add(900 + r.u32() % 200);
        s.enc_left = s.enc_left.wrapping_add((r.u32() % 2001) as i32 - 1000);
        s.enc_right = s.enc_right.wrapping_add((r.u32() % 2001) as i32 - 1000);
        s.cmd_age = (r.u32() % 4) as u8;
        s.refused_cmds = s.refused_cmds.wrapping_add(r.chance(0.01) as u8);
        s.gyro = [r.f32() / 1e3, r.f32() / 1e3, r.f32() / 1e3];
        s.accel = [r.f32() / 1e3, r.f32() / 1e3, 9.81 + r.f32() / 1e4];
        s.battery_mv = 11_000 + r.u16() % 1000;
        s.status = r.u16() & 0x7F;
        if r.chance(0.002) {
            s.faults ^= 1 << r.below(10);
        }
    }
    out
}

fn push_all(c: &mut CanSensorCollector, frames: &[CanFrame]) -> Vec<Result<Sensor, Error>> {
    frames.iter().filter_map(|f| c.push(f)).collect()
}

#[test]
fn frame_ids_lengths_and_stamps() {
    let mut r = Rng(1);
    let s = classic_sensor(&mut r, 0x1234_56AB);
    let f = can_encode_sensor(&s, BASE).unwrap();
    let ids: Vec<u16> = f.iter().map(|f| f.id).collect();
    assert_eq!(ids, [BASE + 1, BASE + 2, BASE + 3, BASE + 4]);
    for x in &f {
        assert_eq!((x.len, x.fd), (8, false));
        assert_eq!(
            x.data[0], 0xAB,
            "byte 0 of every sensor frame is the tick's low byte"
        );
    }
    assert_eq!(&f[0].data[..4], &s.tick.to_le_bytes());
    assert_eq!(
        &f[0].data[4..8],
        &[s.battery_mv.to_le_bytes(), s.faults.to_le_bytes()].concat()[..]
    );
    assert_eq!(f[1].data[7], s.status as u8);
    assert_eq!(f[2].data[7], s.cmd_age);
    assert_eq!(f[3].data[7], s.refused_cmds);
    // every frame decodes on its own
    for x in &f {
        let d = CanSensorFrame::decode(x, BASE).unwrap();
        assert_eq!(d.stamp(), 0xAB);
        assert_eq!(d.encode(BASE).unwrap(), *x);
    }
    // a status above 8 bits has no classic layout
    let wide = Sensor { status: 0x100, ..s };
    assert_eq!(can_encode_sensor(&wide, BASE), Err(Error::BadValue));
    let nan = Sensor {
        gyro: [f32::NAN, 0.0, 0.0],
        ..s
    };
    assert_eq!(can_encode_sensor(&nan, BASE), Err(Error::BadValue));
}

#[test]
fn quantisation_matches_its_definition() {
    // the LSBs are the powers of two PROTOCOL.md states, finer than the MPU-6050's raw LSB at
    // +-1000 deg/s and +-8 g (32.8 LSB per deg/s, 4096 LSB per g)
    assert_eq!(f64::from(CAN_GYRO_LSB_RAD_S), 2f64.powi(-11));
    assert_eq!(f64::from(CAN_ACCEL_LSB_MPS2), 2f64.powi(-9));
    assert!(f64::from(CAN_GYRO_LSB_RAD_S) < std::f64::consts::PI / 180.0 / 32.8);
    assert!(f64::from(CAN_ACCEL_LSB_MPS2) < 9.80665 / 4096.0);
    // and their ranges cover the firmware's +-500 deg/s and +-4 g
    assert!(32767.0 * f64::from(CAN_GYRO_LSB_RAD_S) > 500f64.to_radians());
    assert!(32767.0 * f64::from(CAN_ACCEL_LSB_MPS2) > 4.0 * 9.80665);
    let lsb = 1.0 / 2048.0;
    for (x, want) in [
        (0.0f32, 0i16),
        (1.5, 3072),
        (-0.25, -512),
        (0.5 / 2048.0, 1), // halves away from zero
        (-0.5 / 2048.0, -1),
        (0.49 / 2048.0, 0),
        (100.0, 32767), // saturates
        (-100.0, -32767),
        (f32::MAX, 32767),
    ] {
        assert_eq!(can_quantise(x, lsb), want, "{x}");
    }
    let mut r = Rng(9);
    for _ in 0..10_000 {
        let x = r.f32() / 2e3; // within the +-16 rad/s range
        let got = f32::from(can_quantise(x, lsb)) * lsb;
        assert_eq!(got, q(x, f64::from(lsb)));
        assert!((f64::from(got) - f64::from(x)).abs() <= f64::from(lsb) / 2.0 + 1e-12);
    }
}

#[test]
fn a_run_comes_back_tick_by_tick() {
    let mut r = Rng(2);
    // counters start far from zero: absolute values come back modulo 2^16, differences exact
    let start = Sensor {
        enc_left: 1_000_000,
        enc_right: -3,
        timestamp_us: 4_000_000_000,
        ..classic_sensor(&mut r, 0xFFFF_FF00)
    };
    let sent = run(&mut r, start, 5000);
    let mut tx = CanSensorSender::new();
    let mut rx = CanSensorCollector::new(BASE).unwrap();
    let mut status = (0, 0);
    let mut prev: Option<(Sensor, Sensor)> = None;
    let mut frames_sent = 0;
    for s in &sent {
        let fs = tx.encode(s, BASE).unwrap();
        frames_sent += fs.as_slice().len();
        if fs.as_slice().len() == 4 {
            status = (s.battery_mv, s.faults);
        }
        let got = push_all(&mut rx, fs.as_slice());
        let want = expected(s, prev.as_ref().map(|(a, b)| (a, b)), status);
        assert_eq!(got, vec![Ok(want)], "tick {}", s.tick);
        prev = Some((*s, want));
    }
    let st = rx.stats();
    assert_eq!(st.sensors_ok, 5000);
    assert_eq!(
        (st.incomplete_dropped, st.stale_frames, st.no_status),
        (0, 0, 0)
    );
    // the status frame every 10 ticks (and on the few faults changes)
    let status_frames = frames_sent - 3 * 5000;
    assert!((500..520).contains(&status_frames), "{status_frames}");
    // differences of the counters are the MCU's
    let first = expected(&sent[0], None, (0, 0));
    let last = prev.unwrap().1;
    assert_eq!(
        last.enc_left.wrapping_sub(first.enc_left),
        sent[4999].enc_left.wrapping_sub(sent[0].enc_left)
    );
    assert_eq!(
        last.timestamp_us.wrapping_sub(first.timestamp_us),
        sent[4999].timestamp_us.wrapping_sub(sent[0].timestamp_us)
    );
    assert_eq!(last.tick, sent[4999].tick, "the tick is exact");
}

#[test]
fn counters_near_zero_come_back_exactly() {
    let mut r = Rng(3);
    let start = Sensor {
        enc_left: -20_000,
        enc_right: 20_000,
        timestamp_us: 10,
        gyro: [0.015625, -0.25, 1.5],
        accel: [0.125, -0.5, 9.8125],
        ..classic_sensor(&mut r, 7)
    };
    let mut tx = CanSensorSender::new();
    let mut rx = CanSensorCollector::new(BASE).unwrap();
    let got = push_all(&mut rx, tx.encode(&start, BASE).unwrap().as_slice());
    // the IMU values are exact multiples of the LSBs: the whole sensor is exact
    assert_eq!(got, vec![Ok(start)]);
}

#[test]
fn a_missing_frame_costs_its_tick_and_a_late_one_costs_itself() {
    let mut r = Rng(4);
    let first = classic_sensor(&mut r, 100);
    let sent = run(&mut r, first, 6);
    let frames: Vec<[CanFrame; 4]> = sent
        .iter()
        .map(|s| can_encode_sensor(s, BASE).unwrap())
        .collect();
    let mut rx = CanSensorCollector::new(BASE).unwrap();
    assert_eq!(push_all(&mut rx, &frames[0]).len(), 1);
    // tick 101 loses its gyro frame: no sensor for it; 102 is whole
    let t101 = [frames[1][0], frames[1][1], frames[1][3]];
    assert_eq!(push_all(&mut rx, &t101), vec![]);
    let got = push_all(&mut rx, &frames[2]);
    assert_eq!(got.len(), 1);
    assert_eq!(got[0].as_ref().unwrap().tick, 102);
    assert_eq!(rx.stats().incomplete_dropped, 1);
    // 101's gyro frame arrives now, too late: dropped alone
    assert_eq!(rx.push(&frames[1][2]), None);
    assert_eq!(rx.stats().stale_frames, 1);
    // tick 104's frames start before 103's last one arrives: 103 is dropped, 104 completes
    let mixed = [
        frames[3][1],
        frames[3][2],
        frames[4][1],
        frames[3][3],
        frames[4][2],
        frames[4][3],
    ];
    let got = push_all(&mut rx, &mixed);
    assert_eq!(got.len(), 1);
    assert_eq!(got[0].as_ref().unwrap().tick, 104);
    let st = rx.stats();
    assert_eq!((st.incomplete_dropped, st.stale_frames), (2, 2));
    // an exact duplicate inside a set is harmless; a duplicate after use is stale
    let dup = [
        frames[5][1],
        frames[5][1],
        frames[5][2],
        frames[5][3],
        frames[5][3],
    ];
    let got = push_all(&mut rx, &dup);
    assert_eq!(got.len(), 1);
    assert_eq!(got[0].as_ref().unwrap().tick, 105);
    assert_eq!(rx.stats().stale_frames, 3);
    assert_eq!(rx.stats().sensors_ok, 4);
}

#[test]
fn the_status_frame_comes_first_and_is_kept() {
    let mut r = Rng(5);
    let first = classic_sensor(&mut r, 1000);
    let sent = run(&mut r, first, 3);
    let f: Vec<[CanFrame; 4]> = sent
        .iter()
        .map(|s| can_encode_sensor(s, BASE).unwrap())
        .collect();
    let mut rx = CanSensorCollector::new(BASE).unwrap();
    // without a status frame nothing is built
    assert_eq!(push_all(&mut rx, &f[0][1..]), vec![]);
    assert_eq!(rx.stats().no_status, 1);
    // a status frame after its tick's frames applies from the next tick on
    assert_eq!(rx.push(&f[0][0]), None);
    let got = push_all(&mut rx, &f[1][1..]);
    let s1 = got[0].unwrap();
    assert_eq!(
        (s1.tick, s1.battery_mv, s1.faults),
        (1001, sent[0].battery_mv, sent[0].faults)
    );
    // an older status frame does not replace a newer one
    assert_eq!(rx.push(&f[2][0]), None);
    assert_eq!(rx.push(&f[1][0]), None);
    let s2 = push_all(&mut rx, &f[2][1..])[0].unwrap();
    assert_eq!((s2.tick, s2.battery_mv), (1002, sent[2].battery_mv));
}

#[test]
fn the_sender_sends_status_every_ten_ticks_and_on_a_faults_change() {
    let mut r = Rng(6);
    let mut tx = CanSensorSender::new();
    let mut s = classic_sensor(&mut r, 13);
    s.faults = 0;
    let mut with_status = Vec::new();
    for _ in 0..40 {
        if s.tick == 25 {
            s.faults = 0x2; // TiltLimit latches at tick 25
        }
        let n = tx.encode(&s, BASE).unwrap().as_slice().len();
        if n == 4 {
            with_status.push(s.tick);
        } else {
            assert_eq!(n, 3);
        }
        s.tick += 1;
    }
    // the first sensor, every multiple of CAN_STATUS_EVERY_TICKS (10), and tick 25
    assert_eq!(with_status, vec![13, 20, 25, 30, 40, 50]);
}

#[test]
fn a_long_gap_is_put_right_by_the_next_status_frame() {
    let mut r = Rng(8);
    let first = classic_sensor(&mut r, 5000);
    let sent = run(&mut r, first, 400);
    let mut rx = CanSensorCollector::new(BASE).unwrap();
    assert_eq!(
        push_all(&mut rx, &can_encode_sensor(&sent[0], BASE).unwrap()).len(),
        1
    );
    // ticks 5001..5199 are lost; tick 5200 arrives without its status frame: its stamp is
    // nearest to 56 ticks before 5000 (200 - 256), so it is taken for stale
    let f = can_encode_sensor(&sent[200], BASE).unwrap();
    assert_eq!(push_all(&mut rx, &f[1..]), vec![]);
    assert_eq!(rx.stats().stale_frames, 3);
    // the status frame of 5210 gives the tick again
    let f = can_encode_sensor(&sent[210], BASE).unwrap();
    let got = push_all(&mut rx, &f)[0].unwrap();
    assert_eq!(got.tick, 5210);
    let moved = sent[210].enc_left.wrapping_sub(sent[0].enc_left);
    assert_eq!(
        got.enc_left
            .wrapping_sub(i32::from(sent[0].enc_left as i16)),
        moved
    );
    // after a longer gap (100 ticks here) the status frame sent with the tick puts it right
    let f = can_encode_sensor(&sent[310], BASE).unwrap();
    let got = push_all(&mut rx, &f)[0].unwrap();
    assert_eq!(got.tick, 5310);
}

#[test]
fn fd_sensor_is_exact_and_classic_rejections_are_reasons() {
    let mut r = Rng(10);
    let s = random_sensor(&mut r);
    let fd = can_encode_sensor_fd(&s, BASE).unwrap();
    assert_eq!((fd.id, fd.fd, fd.len), (BASE + 1, true, 48));
    let mut rx = CanSensorCollector::new(BASE).unwrap();
    assert_eq!(rx.push(&fd), Some(Ok(s)));
    let short = CanFrame::fd(BASE + 1, &[0; 32]).unwrap();
    assert_eq!(rx.push(&short), Some(Err(Error::BadLength)));
    let fd_motion = CanFrame::fd(BASE + 2, &[0; 8]).unwrap();
    assert_eq!(rx.push(&fd_motion), Some(Err(Error::Unsupported)));
    let f = can_encode_sensor(&classic_sensor(&mut r, 1), BASE).unwrap();
    let short = CanFrame::classic(f[2].id, &f[2].data()[..7]).unwrap();
    assert_eq!(rx.push(&short), Some(Err(Error::BadLength)));
    // not this node's sensor ids
    for id in [BASE, BASE + 5, BASE + 0x11] {
        assert_eq!(rx.push(&CanFrame::classic(id, &[0; 8]).unwrap()), None);
    }
    assert_eq!(
        CanSensorFrame::decode(&CanFrame::classic(BASE + 5, &[0; 8]).unwrap(), BASE),
        Err(Error::BadCanId)
    );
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
    assert!(CanSensorCollector::new(0x105).is_err());
    assert!(CanSender::new(0x105, false).is_err());
    let hb = Message::Heartbeat(Heartbeat {
        tick: 5,
        uptime_ms: 6,
    });
    let f = can_encode(&hb, BASE).unwrap();
    assert_eq!(f.id, BASE + CAN_OFF_HEARTBEAT);
    assert_eq!(can_decode(&f, BASE + 0x10), Err(Error::BadCanId));
    let short = CanFrame::classic(f.id, &f.data()[..7]).unwrap();
    assert_eq!(can_decode(&short, BASE), Err(Error::BadLength));
    // a DescribeGet has no data
    let get = CanFrame::classic(BASE + CAN_OFF_DESCRIBE_GET, &[0; 8]).unwrap();
    assert_eq!(can_decode(&get, BASE), Err(Error::BadLength));
    // the two-part messages and the Hello have decoders of their own
    for off in [0x6, 0x7, 0xC, 0xD, 0xE, 0xF] {
        let reserved = CanFrame::classic(BASE + off, &[0; 8]).unwrap();
        assert_eq!(
            can_decode(&reserved, BASE),
            Err(Error::BadCanId),
            "{off:#x}"
        );
    }
    for off in 0x1..=0x4 {
        let part = CanFrame::classic(BASE + off, &[0; 8]).unwrap();
        assert_eq!(can_decode(&part, BASE), Err(Error::Unsupported));
    }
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
}

#[test]
fn the_hello_decoders_take_only_their_own_classic_frames_of_eight_bytes() {
    // PROTOCOL.md 6: the Hello is one classic frame at base + 0xC, the HelloAck two at base +
    // 0xD and base + 0xE, each of 8 bytes; anything else is refused, whichever part is wrong
    let h = Hello {
        protocol_version: 3,
        schema_hash: 0xDEAD_BEEF,
        host_nonce: 0x1234,
    };
    let f = can_encode_hello(&h, BASE).unwrap();
    assert_eq!(can_decode_hello(&f, BASE), Ok(h));
    let other_id = CanFrame::classic(BASE + CAN_OFF_HEARTBEAT, f.data()).unwrap();
    assert_eq!(can_decode_hello(&other_id, BASE), Err(Error::BadCanId));
    let fd = CanFrame::fd(f.id, f.data()).unwrap();
    assert_eq!(can_decode_hello(&fd, BASE), Err(Error::BadCanId));
    let short = CanFrame::classic(f.id, &f.data()[..7]).unwrap();
    assert_eq!(can_decode_hello(&short, BASE), Err(Error::BadLength));

    let a = HelloAck {
        protocol_version: 3,
        schema_hash: 0xDEAD_BEEF,
        tick_rate_hz: 1000,
        capabilities: 0b101,
        nonce: 0x1234,
    };
    let [d, e] = can_encode_hello_ack(&a, BASE).unwrap();
    assert_eq!(can_decode_hello_ack(&d, &e, BASE), Ok(a));
    assert_eq!(can_decode_hello_ack(&e, &d, BASE), Err(Error::BadCanId));
    refuses_each_bad_part(can_decode_hello_ack, d, e, Error::BadLength);
}

/// A two-frame message's decoder refuses, whichever of the two parts is wrong: a frame at
/// another id (`BadCanId`), a short one (`BadLength`), an FD one (`fd_error`).
fn refuses_each_bad_part<T: core::fmt::Debug + PartialEq>(
    decode: impl Fn(&CanFrame, &CanFrame, u16) -> Result<T, Error>,
    first: CanFrame,
    second: CanFrame,
    fd_error: Error,
) {
    let foreign = CanFrame::classic(BASE + CAN_OFF_HEARTBEAT, &[0; 8]).unwrap();
    let cut = |f: &CanFrame| CanFrame::classic(f.id, &f.data()[..7]).unwrap();
    let as_fd = |f: &CanFrame| CanFrame::fd(f.id, f.data()).unwrap();
    for (a, b, want, what) in [
        (
            foreign,
            second,
            Error::BadCanId,
            "first frame at another id",
        ),
        (
            first,
            foreign,
            Error::BadCanId,
            "second frame at another id",
        ),
        (cut(&first), second, Error::BadLength, "first frame short"),
        (first, cut(&second), Error::BadLength, "second frame short"),
        (as_fd(&first), second, fd_error, "first frame FD"),
        (first, as_fd(&second), fd_error, "second frame FD"),
    ] {
        assert_eq!(decode(&a, &b, BASE), Err(want), "{what}");
    }
}

#[test]
fn the_describe_and_fd_sensor_decoders_take_only_their_own_frames() {
    let d = Describe {
        counts_per_wheel_rev: [1920.0, 1920.0],
        gear_ratio: 30.0,
        encoder_sign: [1, -1],
        pitch_axis: 1,
        pitch_sign: 1,
    };
    let [a, b] = can_encode_describe(&d, BASE).unwrap();
    assert_eq!(can_decode_describe(&a, &b, BASE), Ok(d));
    refuses_each_bad_part(can_decode_describe, a, b, Error::Unsupported);

    // the one-frame FD sensor: an FD frame at base + 0x1, nothing else
    let mut r = Rng(5);
    let s = random_sensor(&mut r);
    let f = can_encode_sensor_fd(&s, BASE).unwrap();
    assert_eq!(can_decode_sensor_fd(&f, BASE), Ok(s));
    let elsewhere = CanFrame::fd(BASE + CAN_OFF_HEARTBEAT, f.data()).unwrap();
    assert_eq!(can_decode_sensor_fd(&elsewhere, BASE), Err(Error::BadCanId));
    let classic = CanFrame::classic(f.id, &f.data()[..8]).unwrap();
    assert_eq!(can_decode_sensor_fd(&classic, BASE), Err(Error::BadCanId));
}

#[test]
fn the_receiver_counts_a_tick_without_status_and_says_why_no_describe_came() {
    // a tick's three per-tick frames without any status frame before them build no sensor
    // (battery and faults are unknown) and count as no_status
    let mut r = Rng(9);
    let mut rx = CanReceiver::new(BASE).unwrap();
    let frames = can_encode_sensor(&random_sensor(&mut r), BASE).unwrap();
    let without: Vec<CanFrame> = frames
        .iter()
        .copied()
        .filter(|f| f.id != BASE + CAN_OFF_SENSOR_STATUS)
        .collect();
    assert_eq!(without.len(), 3);
    assert!(push_rx(&mut rx, &without).is_empty());
    assert_eq!(rx.stats().no_status, 1);

    // a whole Describe with a value the protocol forbids (pitch_sign 0, the last byte) is
    // refused like a bad frame, and describe_forbidden says that is why; a good one is not
    let d = Describe {
        counts_per_wheel_rev: [1920.0, 1920.0],
        gear_ratio: 30.0,
        encoder_sign: [1, 1],
        pitch_axis: 1,
        pitch_sign: 1,
    };
    let [a, b] = can_encode_describe(&d, BASE).unwrap();
    let mut rx = CanReceiver::new(BASE).unwrap();
    assert!(!rx.describe_forbidden());
    assert_eq!(push_rx(&mut rx, &[a, b]), [Ok(Message::Describe(d))]);
    assert!(!rx.describe_forbidden());
    let mut bad = b.data().to_vec();
    bad[7] = 0;
    let bad = CanFrame::classic(b.id, &bad).unwrap();
    assert_eq!(push_rx(&mut rx, &[a, bad]), [Err(Error::BadValue)]);
    assert!(rx.describe_forbidden());
    // it stays said: a good Describe after it does not take it back
    assert_eq!(push_rx(&mut rx, &[a, b]), [Ok(Message::Describe(d))]);
    assert!(rx.describe_forbidden());
}

/// The classic frames of `s` at tick `tick` by their offset (status, motion, gyro, accel).
fn frames_of(s: &Sensor, tick: u32) -> [CanFrame; 4] {
    let mut s = *s;
    s.tick = tick;
    let mut f = can_encode_sensor(&s, BASE).unwrap();
    f.sort_by_key(|f| f.id);
    assert_eq!(f[0].id, BASE + CAN_OFF_SENSOR_STATUS);
    f
}

#[test]
fn an_exact_duplicate_is_ignored_and_other_bytes_under_the_same_stamp_start_afresh() {
    // PROTOCOL.md 6, rule 4 and the duplicate rule: a frame repeated byte for byte changes
    // nothing; a frame of the same kind and stamp with other bytes is another tick's, so the
    // tick collected so far is dropped
    let mut r = Rng(31);
    let (a, b) = (random_sensor(&mut r), random_sensor(&mut r));
    for kind in [1, 3] {
        // 1: the motion frame, 3: the accel frame
        let fa = frames_of(&a, 10);
        let mut c = CanSensorCollector::new(BASE).unwrap();
        assert_eq!(c.push(&fa[0]), None);
        assert_eq!(c.push(&fa[kind]), None);
        assert_eq!(c.push(&fa[kind]), None);
        let rest: Vec<_> = (1..4).filter(|&i| i != kind).map(|i| fa[i]).collect();
        assert_eq!(c.push(&rest[0]), None);
        assert!(matches!(c.push(&rest[1]), Some(Ok(s)) if s.tick == 10));
        assert_eq!(
            c.stats().incomplete_dropped,
            0,
            "kind {kind}: an exact duplicate"
        );

        let fb = frames_of(&b, 20);
        let fb_as_a = frames_of(&a, 20);
        let mut c = CanSensorCollector::new(BASE).unwrap();
        assert_eq!(c.push(&fb[0]), None);
        assert_eq!(c.push(&fb_as_a[kind]), None);
        assert_ne!(fb_as_a[kind].data(), fb[kind].data());
        assert_eq!(c.push(&fb[kind]), None);
        assert_eq!(c.stats().incomplete_dropped, 1, "kind {kind}: other bytes");
    }
}

#[test]
fn a_stamp_resolves_near_the_last_sensor_when_the_status_frame_is_older() {
    // rule 2: a frame's 8-bit stamp names the tick nearest the newest tick known, the last
    // sensor built or the kept status frame's tick if that is newer. Status at tick 0, sensors
    // up to tick 100, then tick 225 (stamp 225): nearest to 100 it is 225 (125 ahead), where
    // nearest to the status frame's tick 0 it would be -31.
    let mut r = Rng(41);
    let s = random_sensor(&mut r);
    let mut c = CanSensorCollector::new(BASE).unwrap();
    assert_eq!(c.push(&frames_of(&s, 0)[0]), None);
    let mut last = None;
    for tick in 0..=100 {
        for f in &frames_of(&s, tick)[1..] {
            if let Some(got) = c.push(f) {
                last = Some(got.unwrap().tick);
            }
        }
    }
    assert_eq!(last, Some(100));
    let mut got = None;
    for f in &frames_of(&s, 225)[1..] {
        got = c.push(f).or(got);
    }
    assert!(matches!(got, Some(Ok(s)) if s.tick == 225), "{got:?}");
}

/// 1 000 000 frames on the bus: the cyclic frames of a run with random drops, duplicates,
/// swaps of neighbours, frames delayed by a few frames, and foreign or short frames. No panic;
/// every sensor built is that of a tick that was sent (its per-tick fields exactly, battery
/// and faults those of a status frame sent at or before it), ticks only go forward, and
/// nearly every tick whose frames all arrived in order is built.
#[test]
fn random_drop_fuzz_never_yields_a_wrong_sensor() {
    let mut r = Rng(11);
    let mut tx = CanSensorSender::new();
    let mut rx = CanSensorCollector::new(BASE).unwrap();
    let start = classic_sensor(&mut r, 0xFFFF_0000);
    let mut s = start;
    let mut sent: std::collections::VecDeque<Sensor> = Default::default();
    let mut statuses: std::collections::VecDeque<(u32, u16, u16)> = Default::default();
    let mut delayed: Vec<(usize, CanFrame)> = Vec::new();
    let (mut bus, mut built, mut clean, mut clean_built) = (0usize, 0u64, 0u64, 0u64);
    let mut last_tick: Option<u32> = None;
    let mut prev_built: Option<Sensor> = None;
    while bus < 1_000_000 {
        let next = run(&mut r, s, 2);
        s = next[1];
        let cur = next[0];
        sent.push_back(cur);
        if sent.len() > 300 {
            sent.pop_front();
        }
        let fs = tx.encode(&cur, BASE).unwrap();
        if fs.as_slice().len() == 4 {
            statuses.push_back((cur.tick, cur.battery_mv, cur.faults));
            if statuses.len() > 40 {
                statuses.pop_front();
            }
        }
        let mut frames: Vec<CanFrame> = Vec::new();
        let mut damaged = !delayed.is_empty();
        for &f in fs.as_slice() {
            if r.chance(0.03) {
                damaged = true;
                continue; // dropped
            }
            if r.chance(0.01) {
                damaged = true;
                delayed.push((1 + r.below(6), f)); // arrives a few frames later
                continue;
            }
            frames.push(f);
            if r.chance(0.01) {
                frames.push(f); // duplicated
            }
            if r.chance(0.005) {
                let junk = if r.chance(0.5) {
                    CanFrame::classic(BASE + 5 + r.below(3) as u16, &[r.u8(); 8]).unwrap()
                } else {
                    CanFrame::classic(BASE + 1 + r.below(4) as u16, &[r.u8(); 5]).unwrap()
                };
                frames.push(junk);
            }
        }
        if frames.len() > 1 && r.chance(0.02) {
            let i = r.below(frames.len() - 1);
            frames.swap(i, i + 1);
            damaged = true;
        }
        let mut out = Vec::new();
        for f in &frames {
            out.push(*f);
            delayed.retain_mut(|(k, g)| {
                *k -= 1;
                if *k == 0 {
                    out.push(*g);
                }
                *k > 0
            });
        }
        let before = built;
        for f in &out {
            bus += 1;
            if let Some(Ok(got)) = rx.push(f) {
                built += 1;
                let Some(orig) = sent.iter().rev().find(|x| x.tick == got.tick) else {
                    panic!("a sensor of a tick never sent: {got:?}");
                };
                if let Some(t) = last_tick {
                    assert!(
                        got.tick.wrapping_sub(t).wrapping_sub(1) < 1 << 30,
                        "ticks go forward"
                    );
                }
                last_tick = Some(got.tick);
                // the per-tick fields exactly; the counters continue the previous sensor
                let status = (got.battery_mv, got.faults);
                let prev = prev_built.and_then(|p: Sensor| {
                    sent.iter().find(|x| x.tick == p.tick).map(|ps| (*ps, p))
                });
                let want = expected(orig, prev.as_ref().map(|(a, b)| (a, b)), status);
                assert_eq!(got, want);
                // a status frame sent before, or (when a frame of this tick was delayed behind
                // it) up to two ticks after
                let at_or_before = |t: u32| got.tick.wrapping_add(2).wrapping_sub(t) < 1 << 30;
                assert!(
                    statuses
                        .iter()
                        .any(|&(t, b, fl)| at_or_before(t) && (b, fl) == status),
                    "battery and faults from a status frame sent near tick {}",
                    got.tick
                );
                prev_built = Some(got);
            }
        }
        if !damaged {
            clean += 1;
            if built > before {
                clean_built += 1;
            }
        }
    }
    let st = rx.stats();
    println!(
        "CAN fuzz: {bus} frames, {built} sensors, {clean} undamaged ticks of which \
         {clean_built} built, stats {st:?}"
    );
    assert!(
        clean_built * 1000 >= clean * 999,
        "undamaged ticks must be built"
    );
    assert!(st.incomplete_dropped > 0 && st.stale_frames > 0);
}

// ------------------------------------------------------------------ CanReceiver

fn push_rx(rx: &mut CanReceiver, frames: &[CanFrame]) -> Vec<Result<Message, Error>> {
    frames.iter().filter_map(|f| rx.push(f)).collect()
}

#[test]
fn receiver_yields_every_message_type() {
    let mut r = Rng(21);
    let mut rx = CanReceiver::new(BASE).unwrap();
    assert_eq!(rx.base(), BASE);
    let mut sent = 0;
    let mut tick = 77u32;
    for i in 0..2000 {
        let mut m = common::random_message(&mut r);
        let fd = i % 3 == 0;
        if let Message::Hello(h) = &mut m {
            h.host_nonce &= 0xFFFF; // on CAN the host picks 16-bit nonces
        }
        if let Message::Sensor(s) = &mut m {
            // classic sensors of a run: consecutive ticks, small counters, exact IMU values
            tick += 1;
            *s = Sensor {
                tick,
                status: s.status & 0x7F,
                enc_left: i32::from(s.enc_left as i16),
                enc_right: i32::from(s.enc_right as i16),
                timestamp_us: u32::from(s.timestamp_us as u16),
                gyro: [0.5, -0.25, 0.0],
                accel: [0.0, 1.0, 9.8125],
                ..*s
            };
            if !fd {
                // counters are extended from the previous sensor: start each afresh
                rx.reset();
            }
        }
        let frames = can_encode_message(&m, BASE, fd)
            .unwrap()
            .as_slice()
            .to_vec();
        let want = match m {
            Message::Sensor(_) if !fd => 4,
            Message::HelloAck(_) | Message::Describe(_) => 2,
            _ => 1,
        };
        assert_eq!(frames.len(), want, "{m:?}");
        let got = push_rx(&mut rx, &frames);
        assert_eq!(got, vec![Ok(m)], "{m:?}");
        sent += 1;
    }
    let s = rx.stats();
    assert_eq!(s.messages, sent);
    assert_eq!(s.rejected(), 0);
    assert_eq!(
        (s.incomplete_dropped, s.stale_frames, s.no_status),
        (0, 0, 0)
    );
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
fn receiver_pairs_the_two_part_describe() {
    let d = |left: f32| Describe {
        counts_per_wheel_rev: [left, 2048.0],
        gear_ratio: 30.0,
        encoder_sign: [1, -1],
        pitch_axis: 1,
        pitch_sign: 1,
    };
    let [a1, b1] = can_encode_describe(&d(1920.0), BASE).unwrap();
    let [a2, _] = can_encode_describe(&d(4096.0), BASE).unwrap();
    let [ack_a, _] =
        can_encode_hello_ack(&HelloAck::answer(&Hello::new(3), 1000, 0), BASE).unwrap();
    let mut rx = CanReceiver::new(BASE).unwrap();
    // A HelloAck part A in between is no Describe part A.
    assert_eq!(rx.push(&a1), None);
    assert_eq!(rx.push(&ack_a), None);
    assert_eq!(rx.push(&b1), Some(Ok(Message::Describe(d(1920.0)))));
    // consumed: a repeated part B has no part A
    assert_eq!(rx.push(&b1), Some(Err(Error::MissingPart)));
    // a newer part A replaces an older one
    assert_eq!(rx.push(&a1), None);
    assert_eq!(rx.push(&a2), None);
    assert_eq!(rx.push(&b1), Some(Ok(Message::Describe(d(4096.0)))));
    // a part A dropped by reset is not paired
    assert_eq!(rx.push(&a1), None);
    rx.reset();
    assert_eq!(rx.push(&b1), Some(Err(Error::MissingPart)));
    assert_eq!(rx.stats().unpaired_ack, 2);
    // forbidden values are refused: a zero count, a sign of 2, a pitch axis of 3
    let mut zero = a1;
    zero.data[..4].copy_from_slice(&0f32.to_le_bytes());
    for (i, v) in [(None, 0u8), (Some(4), 2), (Some(6), 3)] {
        let mut b = b1;
        if let Some(i) = i {
            b.data[i] = v;
        }
        assert_eq!(rx.push(if i.is_none() { &zero } else { &a1 }), None);
        assert_eq!(rx.push(&b), Some(Err(Error::BadValue)), "byte {i:?} = {v}");
    }
    // a short part A is rejected at once; a DescribeGet carries no data
    let short = CanFrame::classic(a1.id, &a1.data()[..4]).unwrap();
    assert_eq!(rx.push(&short), Some(Err(Error::BadLength)));
    let get = CanFrame::classic(BASE + CAN_OFF_DESCRIBE_GET, &[0]).unwrap();
    assert_eq!(rx.push(&get), Some(Err(Error::BadLength)));
    let get = CanFrame::classic(BASE + CAN_OFF_DESCRIBE_GET, &[]).unwrap();
    assert_eq!(rx.push(&get), Some(Ok(Message::DescribeGet(DescribeGet))));
    let s = rx.stats();
    assert_eq!((s.bad_value, s.bad_length, s.messages), (3, 2, 3));
}

#[test]
fn receiver_rejects_foreign_and_reserved_ids() {
    let mut rx = CanReceiver::new(BASE).unwrap();
    let hb = Message::Heartbeat(Heartbeat {
        tick: 3,
        uptime_ms: 4,
    });
    // The same heartbeat from the neighbouring nodes, and frames at the reserved ids.
    for base in [BASE - 0x10, BASE + 0x10] {
        let f = can_encode(&hb, base).unwrap();
        assert_eq!(rx.push(&f), Some(Err(Error::BadCanId)));
    }
    for id in [0, BASE - 1, BASE + 0xF, 0x7FF] {
        let f = CanFrame::classic(id, &[0; 8]).unwrap();
        assert_eq!(rx.push(&f), Some(Err(Error::BadCanId)), "id {id:#x}");
    }
    assert_eq!(rx.stats().foreign_id, 6);
    // FD frames where only the sensor has an FD layout (the Describe keeps its classic frames
    // on an FD link).
    for off in [
        CAN_OFF_COMMAND,
        CAN_OFF_SENSOR_GYRO,
        CAN_OFF_HELLO,
        CAN_OFF_DESCRIBE_A,
    ] {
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
        (4, 1, 1, 1)
    );
    assert_eq!(s.frames, 13);
    assert_eq!(s.rejected(), 13);
    assert_eq!(s.messages, 0);
    // Still works afterwards.
    let f = can_encode(&hb, BASE).unwrap();
    assert_eq!(rx.push(&f), Some(Ok(hb)));
}

#[test]
fn receiver_builds_the_newest_complete_tick_of_interleaved_frames() {
    let mut r = Rng(22);
    let a = classic_sensor(&mut r, 500);
    let b = Sensor {
        tick: 501,
        ..classic_sensor(&mut r, 501)
    };
    let pa = can_encode_sensor(&a, BASE).unwrap();
    let pb = can_encode_sensor(&b, BASE).unwrap();
    let mut rx = CanReceiver::new(BASE).unwrap();
    // status of 500, then the per-tick frames of 500 and 501 interleaved
    assert_eq!(rx.push(&pa[0]), None);
    let interleaved: Vec<CanFrame> = pa[1..]
        .iter()
        .zip(&pb[1..])
        .flat_map(|(x, y)| [*x, *y])
        .collect();
    let got = push_rx(&mut rx, &interleaved);
    // 500 is dropped when 501 begins; its later frames are stale; 501 completes
    assert_eq!(got.len(), 1);
    let Ok(Message::Sensor(s)) = got[0] else {
        panic!("{got:?}")
    };
    assert_eq!(s.tick, 501);
    assert_eq!(
        s.battery_mv, a.battery_mv,
        "the status frame of 500 is the newest"
    );
    let st = rx.stats();
    assert_eq!(
        (st.incomplete_dropped, st.stale_frames, st.rejected()),
        (1, 2, 0)
    );
    // The FD layout of a sensor passes straight through, exact.
    let fd = can_encode_sensor_fd(&a, BASE).unwrap();
    assert_eq!(rx.push(&fd), Some(Ok(Message::Sensor(a))));
}

#[test]
fn the_sender_uses_the_cyclic_layout_and_fd() {
    let mut r = Rng(23);
    let mut tx = CanSender::new(BASE, false).unwrap();
    let s = classic_sensor(&mut r, 11);
    assert_eq!(tx.encode(&Message::Sensor(s)).unwrap().as_slice().len(), 4);
    let s = Sensor { tick: 12, ..s };
    assert_eq!(tx.encode(&Message::Sensor(s)).unwrap().as_slice().len(), 3);
    let mut fd = CanSender::new(BASE, true).unwrap();
    let f = fd.encode(&Message::Sensor(s)).unwrap();
    assert_eq!(f.as_slice(), &[can_encode_sensor_fd(&s, BASE).unwrap()]);
    let c = Message::Command(random_command(&mut r));
    assert_eq!(
        tx.encode(&c).unwrap().as_slice(),
        &[can_encode(&c, BASE).unwrap()]
    );
}

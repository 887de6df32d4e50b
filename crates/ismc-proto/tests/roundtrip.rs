//! Round trips for every message type over payload, serial frame and CAN, plus strictness.

use ismc_proto::*;
use proptest::prelude::*;

fn finite() -> impl Strategy<Value = f32> {
    any::<f32>().prop_filter("finite", |x| x.is_finite())
}

fn duty() -> impl Strategy<Value = i16> {
    -32767i16..=32767
}

fn sensor() -> impl Strategy<Value = Sensor> {
    (
        (any::<u32>(), any::<u32>(), any::<i32>(), any::<i32>()),
        (
            [finite(), finite(), finite()],
            [finite(), finite(), finite()],
        ),
        (any::<u16>(), any::<u16>(), any::<u16>(), any::<u16>()),
    )
        .prop_map(
            |((tick, ts, el, er), (gyro, accel), (mv, st, fl, seq))| Sensor {
                tick,
                timestamp_us: ts,
                enc_left: el,
                enc_right: er,
                gyro,
                accel,
                battery_mv: mv,
                status: st,
                faults: fl,
                cmd_age: seq as u8,
                refused_cmds: (seq >> 8) as u8,
            },
        )
}

fn command() -> impl Strategy<Value = Command> {
    (any::<u16>(), duty(), duty(), 0u8..=cmd_flags::ALL).prop_map(|(tick, l, r, f)| Command {
        tick,
        duty_left: l,
        duty_right: r,
        flags: f,
    })
}

fn fault_code() -> impl Strategy<Value = FaultCode> {
    (0..FaultCode::ALL.len()).prop_map(|i| FaultCode::ALL[i])
}

fn param_status() -> impl Strategy<Value = ParamStatus> {
    prop_oneof![
        Just(ParamStatus::Ok),
        Just(ParamStatus::UnknownId),
        Just(ParamStatus::OutOfRange),
        Just(ParamStatus::Busy)
    ]
}

fn positive() -> impl Strategy<Value = f32> {
    any::<f32>().prop_filter("finite and > 0", |x| x.is_finite() && *x > 0.0)
}

fn sign() -> impl Strategy<Value = i8> {
    prop_oneof![Just(1i8), Just(-1i8)]
}

fn describe() -> impl Strategy<Value = Describe> {
    (
        [positive(), positive()],
        positive(),
        [sign(), sign()],
        0u8..=2,
        sign(),
    )
        .prop_map(
            |(counts_per_wheel_rev, gear_ratio, encoder_sign, pitch_axis, pitch_sign)| Describe {
                counts_per_wheel_rev,
                gear_ratio,
                encoder_sign,
                pitch_axis,
                pitch_sign,
            },
        )
}

fn message() -> impl Strategy<Value = Message> {
    prop_oneof![
        Just(Message::DescribeGet(DescribeGet)),
        describe().prop_map(Message::Describe),
        (any::<u16>(), any::<u32>(), any::<u32>()).prop_map(|(v, h, n)| Message::Hello(Hello {
            protocol_version: v,
            schema_hash: h,
            host_nonce: n
        })),
        (
            any::<u16>(),
            any::<u32>(),
            any::<u16>(),
            any::<u32>(),
            any::<u32>()
        )
            .prop_map(|(v, h, t, c, n)| Message::HelloAck(HelloAck {
                protocol_version: v,
                schema_hash: h,
                tick_rate_hz: t,
                capabilities: c,
                nonce: n
            })),
        sensor().prop_map(Message::Sensor),
        command().prop_map(Message::Command),
        any::<u8>().prop_map(|id| Message::ParamGet(ParamGet { id })),
        (any::<u8>(), any::<u32>())
            .prop_map(|(id, value)| Message::ParamSet(ParamSet { id, value })),
        (any::<u8>(), param_status(), any::<u32>()).prop_map(|(id, status, value)| {
            Message::ParamValue(ParamValue { id, status, value })
        }),
        (fault_code(), any::<u32>()).prop_map(|(code, tick)| Message::Fault(Fault { code, tick })),
        (any::<u32>(), any::<u32>())
            .prop_map(|(tick, uptime_ms)| Message::Heartbeat(Heartbeat { tick, uptime_ms })),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2000))]

    #[test]
    fn payload_round_trip(msg in message()) {
        let mut buf = [0u8; MAX_PAYLOAD_LEN];
        let n = msg.encode_payload(&mut buf).unwrap();
        prop_assert_eq!(n, msg.payload_len());
        prop_assert_eq!(buf[0], msg.type_id());
        prop_assert_eq!(Message::decode_payload(&buf[..n]), Ok(msg));
        // Any other length of the same type is rejected.
        prop_assert_eq!(Message::decode_payload(&buf[..n - 1]), Err(Error::BadLength));
        let mut longer = [0u8; MAX_PAYLOAD_LEN + 1];
        longer[..n].copy_from_slice(&buf[..n]);
        prop_assert_eq!(Message::decode_payload(&longer[..n + 1]), Err(Error::BadLength));
        // A buffer one byte short is refused, not overrun.
        prop_assert_eq!(msg.encode_payload(&mut buf[..n - 1]), Err(Error::BufferTooSmall));
    }

    #[test]
    fn frame_round_trip(msg in message(), seq in any::<u8>()) {
        let mut out = [0u8; MAX_FRAME_LEN];
        let n = encode_frame(&msg, seq, &mut out).unwrap();
        prop_assert_eq!(n, frame_len_for_payload(msg.payload_len()));
        prop_assert!(out[..n - 1].iter().all(|&b| b != 0));
        prop_assert_eq!(out[n - 1], 0);
        let mut dec = FrameDecoder::new();
        let got: Vec<_> = dec.feed(&out[..n]).collect();
        prop_assert_eq!(got, vec![Ok((seq, msg))]);
        prop_assert_eq!(encode_frame(&msg, seq, &mut out[..n - 1]), Err(Error::BufferTooSmall));
    }

    #[test]
    fn can_single_frame_round_trip(msg in message(), node in 0u16..0x70) {
        let base = node * 0x10;
        match can_encode(&msg, base) {
            Ok(f) => {
                prop_assert!(f.len <= 8 && !f.fd && f.id >= base && f.id <= base + 0xF);
                prop_assert_eq!(can_decode(&f, base), Ok(msg));
            }
            Err(e) => {
                prop_assert_eq!(e, Error::Unsupported);
                prop_assert!(matches!(msg, Message::Hello(_) | Message::HelloAck(_) | Message::Sensor(_)
                    | Message::DescribeGet(_) | Message::Describe(_)));
            }
        }
    }

    #[test]
    fn can_sensor_round_trip(s in sensor(), node in 0u16..0x70) {
        let base = node * 0x10;
        let fd = can_encode_sensor_fd(&s, base).unwrap();
        prop_assert_eq!(can_decode_sensor_fd(&fd, base), Ok(s));
        let mut rx = CanSensorCollector::new(base).unwrap();
        prop_assert_eq!(rx.push(&fd), Some(Ok(s)));
        if s.status > 0xFF {
            prop_assert_eq!(can_encode_sensor(&s, base), Err(Error::BadValue));
            return Ok(());
        }
        // classic: the first sensor a receiver sees, from its definition (PROTOCOL.md 6)
        let q = |x: f32, lsb: f64| ((f64::from(x) / lsb).round().clamp(-32767.0, 32767.0) * lsb) as f32;
        let want = Sensor {
            timestamp_us: u32::from(s.timestamp_us as u16),
            enc_left: i32::from(s.enc_left as i16),
            enc_right: i32::from(s.enc_right as i16),
            gyro: s.gyro.map(|x| q(x, 1.0 / 2048.0)),
            accel: s.accel.map(|x| q(x, 1.0 / 512.0)),
            ..s
        };
        let frames = can_encode_sensor(&s, base).unwrap();
        let mut got = None;
        for f in &frames {
            if let Some(r) = rx.push(f) { got = Some(r); }
        }
        prop_assert_eq!(got, Some(Ok(want)));
        // every frame decodes alone and encodes back to itself
        for f in &frames {
            let d = CanSensorFrame::decode(f, base).unwrap();
            prop_assert_eq!(d.encode(base).unwrap(), *f);
            prop_assert_eq!(d.stamp(), s.tick as u8);
        }
    }

    #[test]
    fn can_sensor_frames_in_any_order(
        s in sensor(),
        perm in Just(vec![1usize, 2, 3]).prop_shuffle(),
    ) {
        let s = Sensor { status: s.status & 0xFF, ..s };
        let frames = can_encode_sensor(&s, DEFAULT_CAN_BASE).unwrap();
        let mut in_order = CanSensorCollector::new(DEFAULT_CAN_BASE).unwrap();
        let mut shuffled = CanSensorCollector::new(DEFAULT_CAN_BASE).unwrap();
        let mut a = None;
        let mut b = None;
        for f in &frames {
            if let Some(r) = in_order.push(f) { a = Some(r); }
        }
        // the status frame first, then the per-tick frames in any order
        prop_assert_eq!(shuffled.push(&frames[0]), None);
        for &k in &perm {
            if let Some(r) = shuffled.push(&frames[k]) { b = Some(r); }
        }
        prop_assert!(matches!(a, Some(Ok(_))));
        prop_assert_eq!(a, b);
    }

    #[test]
    fn can_sensor_frames_of_any_bytes_never_panic(id in 0u16..0x10, data in proptest::collection::vec(any::<u8>(), 0..=8)) {
        let f = CanFrame::classic(DEFAULT_CAN_BASE + id, &data).unwrap();
        let mut rx = CanReceiver::new(DEFAULT_CAN_BASE).unwrap();
        let _ = rx.push(&f);
        if let Ok(d) = CanSensorFrame::decode(&f, DEFAULT_CAN_BASE) {
            prop_assert_eq!(d.encode(DEFAULT_CAN_BASE).unwrap(), f);
        }
    }

    #[test]
    fn duty_conversion(x in -2.0f32..2.0) {
        let d = Command::duty_from_f32(x).unwrap();
        prop_assert!(d != i16::MIN);
        let back = Command::duty_to_f32(d);
        prop_assert!((back - x.clamp(-1.0, 1.0)).abs() <= 0.5 / 32767.0 + 1e-6);
    }
}

#[test]
fn duty_non_finite_is_refused() {
    assert_eq!(Command::duty_from_f32(f32::NAN), None);
    assert_eq!(Command::duty_from_f32(f32::INFINITY), None);
    assert_eq!(Command::duty_from_f32(1.0), Some(32767));
    assert_eq!(Command::duty_from_f32(-1.0), Some(-32767));
}

#[test]
fn forbidden_values_are_refused_both_ways() {
    let mut buf = [0u8; MAX_PAYLOAD_LEN];
    let good = Command {
        tick: 1,
        duty_left: 0,
        duty_right: 0,
        flags: 0,
    };
    for bad in [
        Command {
            duty_left: i16::MIN,
            ..good
        },
        Command {
            duty_right: i16::MIN,
            ..good
        },
        Command {
            flags: 0x20,
            ..good
        },
    ] {
        assert_eq!(
            Message::Command(bad).encode_payload(&mut buf),
            Err(Error::BadValue)
        );
    }
    // Hand-made payloads with forbidden values are rejected by the decoder.
    assert_eq!(
        Message::decode_payload(&[0x11, 1, 0, 0, 0x80, 0, 0, 0]),
        Err(Error::BadValue)
    );
    assert_eq!(
        Message::decode_payload(&[0x11, 1, 0, 0, 0, 0, 0, 0x80]),
        Err(Error::BadValue)
    );
    assert_eq!(
        Message::decode_payload(&[0x30, 0, 0, 0, 0, 0, 0]),
        Err(Error::BadValue)
    );
    assert_eq!(
        Message::decode_payload(&[0x30, 12, 0, 0, 0, 0, 0]),
        Err(Error::BadValue)
    );
    assert_eq!(
        Message::decode_payload(&[0x22, 1, 5, 0, 0, 0, 0]),
        Err(Error::BadValue)
    );
    let mut s = [0u8; 49];
    s[0] = 0x10;
    s[17..21].copy_from_slice(&f32::NAN.to_le_bytes());
    assert_eq!(Message::decode_payload(&s), Err(Error::BadValue));
    let mut sensor = match Message::decode_payload(&[0x10; 49]) {
        Ok(Message::Sensor(s)) => s,
        other => panic!("{other:?}"),
    };
    sensor.accel[1] = f32::INFINITY;
    assert_eq!(
        Message::Sensor(sensor).encode_payload(&mut buf),
        Err(Error::BadValue)
    );
    assert_eq!(Message::decode_payload(&[]), Err(Error::BadLength));
    assert_eq!(Message::decode_payload(&[0x00]), Err(Error::UnknownType));
    assert_eq!(
        Message::decode_payload(&[0xFF, 1, 2]),
        Err(Error::UnknownType)
    );
}

#[test]
fn every_type_id_has_a_length_and_unknown_ids_do_not() {
    let mut known = 0;
    for t in 0..=255u8 {
        if let Some(n) = payload_len_of(t) {
            known += 1;
            assert!(n <= MAX_PAYLOAD_LEN);
        }
    }
    assert_eq!(known, 11);
}

#[test]
fn fault_codes_and_params_are_consistent() {
    let mut bits = 0u16;
    for (i, c) in FaultCode::ALL.iter().enumerate() {
        assert_eq!(c.code() as usize, i + 1);
        assert_eq!(FaultCode::from_code(c.code()), Some(*c));
        assert!(c.description().len() > 20);
        assert!(c.description().ends_with('.'));
        assert_eq!(bits & c.bit(), 0);
        bits |= c.bit();
    }
    assert_eq!(FaultCode::from_code(0), None);
    assert_eq!(FaultCode::from_code(12), None);
    for (i, p) in ParamId::ALL.iter().enumerate() {
        assert_eq!(*p as usize, i + 1);
        assert_eq!(ParamId::from_u8(*p as u8), Some(*p));
    }
    assert!(ParamId::TiltLimitRad.is_float() && !ParamId::WatchdogTicks.is_float());
    assert_eq!(FailsafeMode::from_u32(2), Some(FailsafeMode::Balance));
    assert_eq!(FailsafeMode::from_u32(3), None);
    let e = Error::BadCrc;
    assert!(format!("{e}").starts_with(e.as_str()));
    assert!(format!("{}", Error::BadCanId).contains("multiple of 16 at most 0x7F0"));
    assert!(format!("{}", Error::UnknownType).contains("0x31 (heartbeat)"));
    assert!(format!("{}", Error::SchemaMismatch).contains(&format!("0x{SCHEMA_HASH:08X}")));
    assert!(format!("{}", Error::Overrun).contains("55 bytes"));
}

proptest! {
    /// Every forbidden value of a Describe is refused on decode (and on encode): a count or gear
    /// ratio that is not finite and positive, a sign other than +-1, a pitch axis above 2.
    #[test]
    fn describe_forbidden_values_are_rejected(d in describe(), which in 0usize..7, bad in any::<u8>()) {
        let mut buf = [0u8; MAX_PAYLOAD_LEN];
        let n = Message::Describe(d).encode_payload(&mut buf).unwrap();
        prop_assert_eq!(n, 17);
        let mut b = buf;
        let mut set_f32 = |off: usize, x: f32| b[off..off + 4].copy_from_slice(&x.to_le_bytes());
        let floats = [0.0f32, -1.0, f32::NAN, f32::INFINITY, -0.0];
        match which {
            0 => set_f32(1, floats[bad as usize % 5]),
            1 => set_f32(5, floats[bad as usize % 5]),
            2 => set_f32(9, floats[bad as usize % 5]),
            k @ (3 | 4 | 6) => {
                let off = [13, 14, 0, 16][k - 3];
                b[off] = if bad == 1 || bad == 0xFF { 0 } else { bad };
            }
            _ => b[15] = 3u8.saturating_add(bad % 253),
        }
        prop_assert_eq!(Message::decode_payload(&b[..n]), Err(Error::BadValue));
    }
}

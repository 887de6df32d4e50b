//! Golden vectors computed by an independent Python implementation (see golden_vectors.txt):
//! the Rust encoder must produce exactly these bytes, and the decoder must decode them back.

use ismc_proto::*;

const VECTORS: &str = include_str!("golden_vectors.txt");

fn vector(name: &str) -> Vec<u8> {
    for line in VECTORS.lines() {
        if line.starts_with('#') {
            continue;
        }
        if let Some((k, v)) = line.split_once(" = ") {
            if k.trim() == name {
                let v = v.trim();
                return (0..v.len())
                    .step_by(2)
                    .map(|i| u8::from_str_radix(&v[i..i + 2], 16).unwrap())
                    .collect();
            }
        }
    }
    panic!("no golden vector {name}");
}

fn sensor() -> Sensor {
    Sensor {
        tick: 100_000,
        timestamp_us: 123_456_789,
        enc_left: -1500,
        enc_right: 1520,
        gyro: [0.015625, -0.25, 1.5],
        accel: [0.125, -0.5, 9.8125],
        battery_mv: 11850,
        status: status::ARMED | status::HANDSHAKE_DONE,
        faults: 0,
        cmd_age: 2,
        refused_cmds: 7,
    }
}

fn command() -> Command {
    Command {
        tick: 1234,
        duty_left: 8192,
        duty_right: -8192,
        flags: cmd_flags::ARM,
    }
}

fn frames() -> Vec<(&'static str, Message, u8)> {
    vec![
        ("frame.hello", Message::Hello(Hello::new(0xDEAD_BEEF)), 0),
        (
            "frame.hello_ack",
            Message::HelloAck(HelloAck::answer(
                &Hello::new(0xDEAD_BEEF),
                1000,
                caps::ENCODERS | caps::BATTERY_SENSE | caps::BRAKE | caps::FALLBACK_BALANCE,
            )),
            0,
        ),
        ("frame.command", Message::Command(command()), 17),
        ("frame.sensor", Message::Sensor(sensor()), 200),
        (
            "frame.fault",
            Message::Fault(Fault {
                code: FaultCode::TiltLimit,
                tick: 100_500,
            }),
            201,
        ),
        (
            "frame.heartbeat",
            Message::Heartbeat(Heartbeat {
                tick: 0,
                uptime_ms: 0,
            }),
            0,
        ),
        (
            "frame.param_set",
            Message::ParamSet(ParamSet::float(ParamId::TiltLimitRad, 0.75)),
            5,
        ),
        (
            "frame.param_value",
            Message::ParamValue(ParamValue {
                id: ParamId::FailsafeMode as u8,
                status: ParamStatus::Ok,
                value: FailsafeMode::Balance as u32,
            }),
            6,
        ),
        (
            "frame.param_get",
            Message::ParamGet(ParamGet {
                id: ParamId::DutyMax as u8,
            }),
            255,
        ),
        ("frame.describe_get", Message::DescribeGet(DescribeGet), 3),
        (
            "frame.describe",
            Message::Describe(Describe {
                counts_per_wheel_rev: [1920.0, 1920.0],
                gear_ratio: 30.0,
                encoder_sign: [1, -1],
                pitch_axis: 1,
                pitch_sign: -1,
            }),
            4,
        ),
    ]
}

#[test]
fn schema_hash_matches_independent_fnv1a() {
    let v = vector("schema_hash");
    let want = u32::from_be_bytes([v[0], v[1], v[2], v[3]]);
    assert_eq!(
        SCHEMA_HASH, want,
        "SCHEMA changed: regenerate golden vectors"
    );
}

#[test]
fn serial_frames_encode_to_golden_bytes() {
    for (name, msg, seq) in frames() {
        let mut out = [0u8; MAX_FRAME_LEN];
        let n = encode_frame(&msg, seq, &mut out).unwrap();
        assert_eq!(out[..n], vector(name)[..], "{name}");
        assert_eq!(n, frame_len_for_payload(msg.payload_len()), "{name}");
    }
}

#[test]
fn serial_golden_bytes_decode_to_fields() {
    for (name, msg, seq) in frames() {
        let mut dec = FrameDecoder::new();
        let got: Vec<_> = dec.feed(&vector(name)).collect();
        assert_eq!(got, vec![Ok((seq, msg))], "{name}");
    }
    // Field-level spot checks on the decoded sensor.
    let mut dec = FrameDecoder::new();
    let Some(Ok((200, Message::Sensor(s)))) = dec.feed(&vector("frame.sensor")).next() else {
        panic!("sensor golden frame not decoded");
    };
    assert_eq!(s.tick, 100_000);
    assert_eq!(s.accel[2], 9.8125);
    assert_eq!(s.battery_volts(), 11.85);
}

#[test]
fn frame_sizes_match_link_budget_docs() {
    assert_eq!(SENSOR_FRAME_LEN, 56);
    assert_eq!(COMMAND_FRAME_LEN, 15);
    assert_eq!(vector("frame.sensor").len(), SENSOR_FRAME_LEN);
    assert_eq!(vector("frame.command").len(), COMMAND_FRAME_LEN);
    assert_eq!(serial_max_tick_rate_hz(115_200), 205);
    assert_eq!(serial_max_tick_rate_hz(921_600), 1645);
}

#[test]
fn can_budget_matches_its_closed_form() {
    // a classic frame of n data bytes and an 11-bit id: 47 + 8n + floor((34 + 8n - 1) / 4)
    for n in 0..=8u32 {
        assert_eq!(
            can_classic_frame_bits(n),
            47 + 8 * n + (33 + 8 * n) / 4,
            "{n}"
        );
    }
    assert_eq!(can_classic_frame_bits(8), 135);
    // a tick on classic CAN: command + motion + gyro + accel every tick (4 x 135 bits), the
    // status frame every 10 ticks (135 / 10): 553.5 bits, 55.35 % of 1 Mbit/s at 1 kHz
    let per_tick = 4.0 * 135.0 + 135.0 / 10.0;
    assert_eq!(can_classic_bits_per_tick(&CAN_CLASSIC_CYCLE), per_tick);
    let t = can_tick_time_s(&CAN_CLASSIC_CYCLE, 1_000_000, 1_000_000);
    assert!((t - per_tick * 1e-6).abs() < 1e-15);
    assert!(
        per_tick * 1000.0 <= 0.6 * 1e6,
        "1 kHz within 60 % of 1 Mbit/s"
    );
    assert_eq!(
        can_classic_max_tick_rate_hz(1_000_000),
        (0.6e6 / per_tick) as u32
    );
    assert_eq!(can_classic_max_tick_rate_hz(1_000_000), 1084);
    // CAN FD 1 / 5 Mbit/s: the classic command, and a 48-byte FD sensor of 34 nominal bits
    // (17 header + 4 stuff + 13 tail) and 518 data bits (389 + 97 stuff + 25 CRC + 7 fixed)
    assert_eq!(can_fd_frame_bits(48), (34, 389 + 97 + 25 + 7));
    // up to 16 data bytes the CRC is CRC-17 (4 stuff-count + 17 bits, 6 fixed stuff bits),
    // above it CRC-21 (4 + 21, 7): 8 bytes are 69 + 17 stuff + 21 + 6, 16 bytes 133 + 33 + 21
    // + 6, 20 bytes 165 + 41 + 25 + 7 data-phase bits
    assert_eq!(can_fd_frame_bits(8), (34, 69 + 17 + 21 + 6));
    assert_eq!(can_fd_frame_bits(16), (34, 133 + 33 + 21 + 6));
    assert_eq!(can_fd_frame_bits(20), (34, 165 + 41 + 25 + 7));
    let fd = can_tick_time_s(&CAN_FD_CYCLE, 1_000_000, 5_000_000);
    assert!((fd - ((135.0 + 34.0) * 1e-6 + 518.0 / 5e6)).abs() < 1e-15);
}

#[test]
fn can_frames_match_golden_bytes() {
    let base = 0x120;
    let f = can_encode(&Message::Command(command()), base).unwrap();
    assert_eq!((f.id, f.fd), (0x120, false));
    assert_eq!(f.data(), &vector("can.command")[..]);
    assert_eq!(can_decode(&f, base), Ok(Message::Command(command())));

    let frames = can_encode_sensor(&sensor(), base).unwrap();
    let mut rx = CanSensorCollector::new(base).unwrap();
    let names = ["status", "motion", "gyro", "accel"];
    for (k, f) in frames.iter().enumerate() {
        assert_eq!((f.id, f.fd), (0x121 + k as u16, false));
        let name = format!("can.sensor.{}", names[k]);
        assert_eq!(f.data(), &vector(&name)[..], "{name}");
        // each golden frame decodes on its own, and encodes back to the same bytes
        let g = CanFrame::classic(f.id, &vector(&name)).unwrap();
        assert_eq!(
            CanSensorFrame::decode(&g, base).unwrap().encode(base),
            Ok(g)
        );
        let r = rx.push(&g);
        if k < 3 {
            assert_eq!(r, None);
        } else {
            // the golden sensor's counters are far from zero: the first sensor a receiver
            // builds has them modulo 2^16, the IMU values are exact
            let want = Sensor {
                timestamp_us: 123_456_789 % 65_536,
                ..sensor()
            };
            assert_eq!(r, Some(Ok(want)));
        }
    }
    // rounding (halves away from zero) and saturation, as the oracle computes them
    let rounded = Sensor {
        tick: 100_001,
        timestamp_us: 0,
        enc_left: 0,
        enc_right: 0,
        gyro: [0.1, -0.1, 20.0],
        accel: [-0.001, 0.3, -70.0],
        battery_mv: 0,
        status: 0,
        faults: 0,
        cmd_age: 255,
        refused_cmds: 9,
    };
    let f = can_encode_sensor(&rounded, base).unwrap();
    assert_eq!(f[2].data(), &vector("can.sensor.gyro_rounded")[..]);
    assert_eq!(f[3].data(), &vector("can.sensor.accel_rounded")[..]);
    assert_eq!(
        CanSensorFrame::decode(&f[2], base),
        Ok(CanSensorFrame::Gyro {
            stamp: 0xA1,
            raw: [205, -205, 32767],
            cmd_age: 0xFF
        })
    );
    // the cyclic sender of a tick that is a multiple of 10 sends the status frame too
    let mut tx = CanSensorSender::new();
    assert_eq!(tx.encode(&sensor(), base).unwrap().as_slice(), &frames[..]);
    let next = Sensor {
        tick: 100_001,
        ..sensor()
    };
    assert_eq!(tx.encode(&next, base).unwrap().as_slice().len(), 3);

    let fd = can_encode_sensor_fd(&sensor(), base).unwrap();
    assert_eq!((fd.id, fd.fd, fd.len), (0x121, true, 48));
    assert_eq!(fd.data(), &vector("can.sensor_fd")[..]);
    assert_eq!(can_decode_sensor_fd(&fd, base), Ok(sensor()));

    let fault = Message::Fault(Fault {
        code: FaultCode::TiltLimit,
        tick: 100_500,
    });
    let f = can_encode(&fault, base).unwrap();
    assert_eq!((f.id, f.data()), (0x128, &vector("can.fault")[..]));
    assert_eq!(can_decode(&f, base), Ok(fault));

    let ps = Message::ParamSet(ParamSet::float(ParamId::TiltLimitRad, 0.75));
    let f = can_encode(&ps, base).unwrap();
    assert_eq!((f.id, f.data()), (0x12A, &vector("can.param_set")[..]));
    assert_eq!(can_decode(&f, base), Ok(ps));
}

#[test]
fn handshake_checks() {
    let hello = Hello::new(42);
    assert_eq!(hello.check(), Ok(()));
    let ack = HelloAck::answer(&hello, 1000, 0);
    assert_eq!(ack.check(42), Ok(()));
    assert_eq!(ack.check(43), Err(Error::NonceMismatch));
    let old = HelloAck {
        protocol_version: PROTOCOL_VERSION + 1,
        ..ack
    };
    assert_eq!(old.check(42), Err(Error::VersionMismatch));
    let other = HelloAck {
        schema_hash: SCHEMA_HASH ^ 1,
        ..ack
    };
    assert_eq!(other.check(42), Err(Error::SchemaMismatch));
    let bad_hello = Hello {
        schema_hash: 0,
        ..hello
    };
    assert_eq!(bad_hello.check(), Err(Error::SchemaMismatch));
}

#[test]
fn can_handshake_frames_match_golden_bytes() {
    let base = 0x120;
    let hello = Hello::new(0xBEEF);
    let f = can_encode_hello(&hello, base).unwrap();
    assert_eq!((f.id, f.data()), (0x12C, &vector("can.hello")[..]));
    assert_eq!(can_decode_hello(&f, base).unwrap(), hello);
    let ack = HelloAck::answer(&hello, 1000, 0x0F);
    let [a, b] = can_encode_hello_ack(&ack, base).unwrap();
    assert_eq!((a.id, a.data()), (0x12D, &vector("can.hello_ack.a")[..]));
    assert_eq!((b.id, b.data()), (0x12E, &vector("can.hello_ack.b")[..]));
    assert_eq!(can_decode_hello_ack(&a, &b, base).unwrap(), ack);
    assert_eq!(can_decode_hello_ack(&b, &a, base), Err(Error::BadCanId));
    // a 32-bit nonce has no CAN layout
    assert_eq!(
        can_encode_hello(&Hello::new(0x1_0000), base),
        Err(Error::BadValue)
    );
}

#[test]
fn can_describe_frames_match_golden_bytes() {
    let base = 0x120;
    let d = Describe {
        counts_per_wheel_rev: [1920.0, 2048.0],
        gear_ratio: 30.0,
        encoder_sign: [1, -1],
        pitch_axis: 1,
        pitch_sign: -1,
    };
    let [a, b] = can_encode_describe(&d, base).unwrap();
    assert_eq!(
        (a.id, a.fd, a.data()),
        (0x126, false, &vector("can.describe.a")[..])
    );
    assert_eq!(
        (b.id, b.fd, b.data()),
        (0x127, false, &vector("can.describe.b")[..])
    );
    assert_eq!(can_decode_describe(&a, &b, base), Ok(d));
    // the same two classic frames on an FD link
    let fs = can_encode_message(&Message::Describe(d), base, true).unwrap();
    assert_eq!(fs.as_slice(), &[a, b]);
    let mut rx = CanReceiver::new(base).unwrap();
    assert_eq!(rx.push(&a), None);
    assert_eq!(rx.push(&b), Some(Ok(Message::Describe(d))));
    // DescribeGet: base + 0x5, no data
    let g = can_encode(&Message::DescribeGet(DescribeGet), base).unwrap();
    assert_eq!((g.id, g.fd, g.len), (0x125, false, 0));
    assert_eq!(can_decode(&g, base), Ok(Message::DescribeGet(DescribeGet)));
}

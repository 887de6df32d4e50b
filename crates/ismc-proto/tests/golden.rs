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
        last_cmd_seq: 1234,
    }
}

fn command() -> Command {
    Command {
        seq: 1234,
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
    assert_eq!(can_classic_frame_bits(8), 135);
    assert_eq!(can_classic_max_tick_rate_hz(1_000_000), 925);
}

#[test]
fn can_frames_match_golden_bytes() {
    let base = 0x120;
    let f = can_encode(&Message::Command(command()), base).unwrap();
    assert_eq!((f.id, f.fd), (0x120, false));
    assert_eq!(f.data(), &vector("can.command")[..]);
    assert_eq!(can_decode(&f, base), Ok(Message::Command(command())));

    let parts = can_encode_sensor(&sensor(), base).unwrap();
    let mut asm = CanSensorAssembler::new(base).unwrap();
    for (k, p) in parts.iter().enumerate() {
        assert_eq!(p.id, 0x121 + k as u16);
        assert_eq!(
            p.data(),
            &vector(&format!("can.sensor.{k}"))[..],
            "part {k}"
        );
        let r = asm.push(p);
        if k < 6 {
            assert_eq!(r, None);
        } else {
            assert_eq!(r, Some(Ok(sensor())));
        }
    }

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

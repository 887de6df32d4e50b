//! The edges of the serial framing against PROTOCOL.md section 2, with the CRC-32C and the COBS
//! stuffing of the frames under test computed here from their definitions: the length rules,
//! the receiver's counters by reason, `reset`, `frames_lost` and the encoder's buffer check.

use ismc_proto::*;

/// CRC-32C (Castagnoli): reflected poly 0x82F63B78, init and xorout 0xFFFFFFFF.
fn crc32c(data: &[u8]) -> u32 {
    let mut crc = 0xFFFF_FFFFu32;
    for &b in data {
        crc ^= u32::from(b);
        for _ in 0..8 {
            crc = if crc & 1 != 0 {
                (crc >> 1) ^ 0x82F6_3B78
            } else {
                crc >> 1
            };
        }
    }
    !crc
}

/// COBS of `data` (shorter than 254 bytes), without the delimiter.
fn cobs(data: &[u8]) -> Vec<u8> {
    assert!(data.len() < 254);
    let mut out = Vec::new();
    for group in data.split(|&b| b == 0) {
        out.push(group.len() as u8 + 1);
        out.extend_from_slice(group);
    }
    out
}

/// `payload || seq || crc32c_le`.
fn raw(payload: &[u8], seq: u8) -> Vec<u8> {
    let mut r = payload.to_vec();
    r.push(seq);
    r.extend_from_slice(&crc32c(&r).to_le_bytes());
    r
}

/// A whole frame on the wire.
fn wire(raw: &[u8]) -> Vec<u8> {
    let mut w = cobs(raw);
    w.push(0);
    w
}

#[test]
fn the_test_oracles_agree_with_the_protocol_examples() {
    assert_eq!(crc32c(b"123456789"), 0xE306_9283);
    assert_eq!(
        cobs(&[0x11, 0x22, 0x00, 0x33]),
        [0x03, 0x11, 0x22, 0x02, 0x33]
    );
    // 7.6: ParamGet{id = DutyMax (4)}, seq 255
    assert_eq!(
        wire(&raw(&[0x20, 0x04], 255)),
        [0x08, 0x20, 0x04, 0xff, 0xe3, 0x6a, 0xd7, 0x62, 0x00]
    );
}

#[test]
fn a_raw_frame_shorter_than_type_seq_and_crc_is_bad_length() {
    // fewer than 6 bytes cannot hold a type id, seq and CRC: BadLength, whatever they are,
    // also when their last four bytes are a good CRC of the rest
    for n in 0..6 {
        assert_eq!(
            decode_raw_frame(&vec![0x11; n]),
            Err(Error::BadLength),
            "{n} bytes"
        );
        let with_crc = match n {
            4 => crc32c(&[]).to_le_bytes().to_vec(),
            5 => raw(&[], 7),
            _ => continue,
        };
        assert_eq!(
            decode_raw_frame(&with_crc),
            Err(Error::BadLength),
            "{n} bytes"
        );
    }
    // 6 bytes are checked: a wrong CRC is a CRC error
    let mut r = raw(&[0x31], 1);
    assert_eq!(r.len(), 6);
    r[5] ^= 0x80;
    assert_eq!(decode_raw_frame(&r), Err(Error::BadCrc));
    // the shortest real frame, ParamGet, decodes with its seq
    assert_eq!(
        decode_raw_frame(&raw(&[0x20, 0x04], 255)),
        Ok((255, Message::ParamGet(ParamGet { id: 4 })))
    );
}

#[test]
fn the_decoder_counts_each_rejected_frame_once_by_its_reason() {
    let heartbeat = wire(&raw(&[0x31, 1, 0, 0, 0, 2, 0, 0, 0], 9));
    let mut bad_crc = raw(&[0x31, 1, 0, 0, 0, 2, 0, 0, 0], 10);
    bad_crc[3] ^= 1;
    // (wire bytes, the error, or None for an accepted frame)
    let cases: Vec<(Vec<u8>, Option<Error>)> = vec![
        (heartbeat.clone(), None),
        (wire(&bad_crc), Some(Error::BadCrc)),
        // valid COBS but only 3 decoded bytes: a framing error (PROTOCOL.md rule 3)
        (wire(&[0x31, 0x05, 0x07]), Some(Error::BadLength)),
        // 5 decoded bytes, a good CRC of one byte: still too short for type, seq and CRC
        (wire(&raw(&[], 0x31)), Some(Error::BadLength)),
        // invalid COBS: the code byte promises more bytes than come before the delimiter
        (vec![0x05, 0x11, 0x22, 0x00], Some(Error::Cobs)),
        // a good CRC around an unknown type id: a payload error
        (wire(&raw(&[0x7F, 1, 2], 3)), Some(Error::UnknownType)),
        (heartbeat.clone(), None),
    ];
    let mut dec = FrameDecoder::new();
    for (bytes, want) in &cases {
        let got: Vec<_> = dec.feed(bytes).collect();
        assert_eq!(got.len(), 1, "{bytes:02x?}");
        assert_eq!(got[0].as_ref().err(), want.as_ref(), "{bytes:02x?}");
    }
    // empty frames are ignored, not counted
    assert_eq!(dec.feed(&[0, 0, 0]).count(), 0);
    // more than MAX_COBS_FRAME_LEN = 55 bytes without a delimiter: one overrun, and everything
    // up to the next 0x00 is dropped; 55 bytes are still a frame (here a CRC error)
    assert_eq!(MAX_COBS_FRAME_LEN, 55);
    let got: Vec<_> = dec.feed(&[0x01; 56]).collect();
    assert_eq!(got, vec![Err(Error::Overrun)]);
    assert_eq!(dec.feed(&[0x01, 0x01, 0x00]).count(), 0);
    let mut long = vec![0x38; 55];
    long[0] = 0x37; // a valid COBS group: code 0x37 = 54 data bytes follow
    long.push(0);
    assert_eq!(
        dec.feed(&long).collect::<Vec<_>>(),
        vec![Err(Error::BadCrc)]
    );
    assert_eq!(
        dec.stats(),
        DecoderStats {
            frames_ok: 2,
            crc_errors: 2,
            framing_errors: 3,
            payload_errors: 1,
            overruns: 1,
        }
    );
}

#[test]
fn reset_drops_a_partial_frame_and_keeps_the_counters() {
    let frame = wire(&raw(&[0x20, 0x04], 42));
    let mut dec = FrameDecoder::new();
    let bad = wire(&[0x31, 0x05, 0x07]);
    assert_eq!(dec.feed(&bad).count(), 1);
    // half a frame, then the line is re-opened: without the reset the halves would merge
    assert_eq!(dec.feed(&frame[..4]).count(), 0);
    dec.reset();
    let got: Vec<_> = dec.feed(&frame).collect();
    assert_eq!(got, vec![Ok((42, Message::ParamGet(ParamGet { id: 4 })))]);
    let s = dec.stats();
    assert_eq!((s.frames_ok, s.framing_errors), (1, 1));
    // a reset also ends the discarding after an overrun: the next frame is read
    assert_eq!(dec.feed(&[0x01; 60]).count(), 1);
    dec.reset();
    assert_eq!(dec.feed(&frame).filter(Result::is_ok).count(), 1);
}

#[test]
fn frames_lost_is_the_sequence_gap_minus_one_mod_256() {
    for (prev, seq) in [
        (10u8, 11u8),
        (10, 13),
        (255, 0),
        (250, 4),
        (0, 255),
        (5, 5),
        (7, 6),
    ] {
        let want = (i32::from(seq) - i32::from(prev) - 1).rem_euclid(256) as u8;
        assert_eq!(frames_lost(prev, seq), want, "{prev} -> {seq}");
    }
}

#[test]
fn encode_frame_needs_room_for_the_whole_frame_and_its_delimiter() {
    let msgs = [
        Message::ParamGet(ParamGet { id: 4 }),
        Message::Heartbeat(Heartbeat {
            tick: 0x0102_0304,
            uptime_ms: 0,
        }),
        Message::Sensor(Sensor {
            tick: 1,
            timestamp_us: 2,
            enc_left: -3,
            enc_right: 4,
            gyro: [0.5, -0.25, 0.0],
            accel: [0.0, 0.0, 9.81],
            battery_mv: 12000,
            status: 3,
            faults: 0,
            cmd_age: 9,
            refused_cmds: 1,
        }),
    ];
    for msg in msgs {
        let mut payload = [0u8; MAX_PAYLOAD_LEN];
        let n = msg.encode_payload(&mut payload).unwrap();
        let want = wire(&raw(&payload[..n], 77));
        assert_eq!(want.len(), frame_len_for_payload(n));
        for len in 0..want.len() {
            let mut out = vec![0u8; len];
            assert_eq!(
                encode_frame(&msg, 77, &mut out),
                Err(Error::BufferTooSmall),
                "{msg:?} into {len} bytes"
            );
        }
        for len in [want.len(), want.len() + 3, MAX_FRAME_LEN] {
            let mut out = vec![0u8; len];
            assert_eq!(encode_frame(&msg, 77, &mut out), Ok(want.len()));
            assert_eq!(out[..want.len()], want[..]);
        }
    }
}

#[test]
fn a_raw_payload_is_framed_as_the_definition_says_even_when_its_fields_are_forbidden() {
    // A Command with duty -32768 (forbidden): encode_frame cannot make it, encode_payload_frame
    // frames it as given, and the receiver refuses it by value, not by framing.
    let payload = [type_id::COMMAND, 0x01, 0x00, 0x00, 0x80, 0x00, 0x00, 0x01];
    let mut out = [0u8; MAX_FRAME_LEN];
    let n = encode_payload_frame(&payload, 9, &mut out).unwrap();
    assert_eq!(&out[..n], wire(&raw(&payload, 9)).as_slice());
    let mut dec = FrameDecoder::new();
    let got: Vec<_> = dec.feed(&out[..n]).collect();
    assert_eq!(got, vec![Err(Error::BadValue)]);
    // a valid payload frames exactly as encode_frame frames its message
    let cmd = Message::Command(Command {
        tick: 1234,
        duty_left: 8192,
        duty_right: -8192,
        flags: 1,
    });
    let mut p = [0u8; 64];
    let k = cmd.encode_payload(&mut p).unwrap();
    let mut a = [0u8; MAX_FRAME_LEN];
    let mut b = [0u8; MAX_FRAME_LEN];
    let na = encode_frame(&cmd, 17, &mut a).unwrap();
    let nb = encode_payload_frame(&p[..k], 17, &mut b).unwrap();
    assert_eq!(a[..na], b[..nb]);
    // the longest payload a frame holds (PROTOCOL.md section 2: the Sensor's 49 bytes) frames;
    // one byte more, or far more, is refused by length
    assert_eq!(MAX_PAYLOAD_LEN, 49);
    let longest = [0x10u8; 49];
    let mut big = [0u8; 64];
    let n = encode_payload_frame(&longest, 3, &mut big).unwrap();
    assert_eq!(&big[..n], wire(&raw(&longest, 3)).as_slice());
    for len in [50, 51, 60] {
        assert_eq!(
            encode_payload_frame(&[0x10; 60][..len], 0, &mut big),
            Err(Error::BadLength),
            "payload of {len}"
        );
    }
    let need = wire(&raw(&payload, 9)).len();
    for len in 0..need {
        let mut small = vec![0u8; len];
        assert_eq!(
            encode_payload_frame(&payload, 9, &mut small),
            Err(Error::BufferTooSmall),
            "buffer of {len}"
        );
    }
}

#[test]
fn frame_is_command_takes_intact_commands_forbidden_values_included_and_nothing_else() {
    // PROTOCOL.md section 10 (caps::LOCKSTEP): a board ticks on each Command frame whose CRC
    // holds, a forbidden value included, with or without its delimiter
    // tick 1, duties 8192 and -8192 (0x2000, 0xE000), flags ARM; then duty_left -32768
    let cmd = [type_id::COMMAND, 0x01, 0x00, 0x00, 0x20, 0x00, 0xE0, 0x01];
    let forbidden = [type_id::COMMAND, 0x01, 0x00, 0x00, 0x80, 0x00, 0x00, 0x01];
    for payload in [&cmd[..], &forbidden[..]] {
        let w = wire(&raw(payload, 4));
        assert!(frame_is_command(&w), "{payload:02x?} with its delimiter");
        assert!(
            frame_is_command(&w[..w.len() - 1]),
            "{payload:02x?} without it"
        );
        // one bit flipped in the CRC: damaged, not a command
        let mut bad = raw(payload, 4);
        *bad.last_mut().unwrap() ^= 0x10;
        assert!(!frame_is_command(&wire(&bad)));
    }
    let heartbeat = Message::Heartbeat(Heartbeat {
        tick: 3,
        uptime_ms: 4,
    });
    let mut out = [0u8; MAX_FRAME_LEN];
    let n = encode_frame(&heartbeat, 1, &mut out).unwrap();
    assert!(!frame_is_command(&out[..n]), "a heartbeat");
    assert!(!frame_is_command(&[]), "nothing");
    assert!(!frame_is_command(&[0x05, 0x01, 0x00]), "not COBS");
}

#[test]
fn the_decoder_says_a_describe_was_refused_for_its_values_and_nothing_else_does() {
    // a Describe whose CRC holds but whose pitch_sign is 0 (the last field; PROTOCOL.md section
    // 10 allows +1 or -1) is refused by value, and describe_forbidden says that is why no
    // Describe came; a forbidden Command or a Describe with a bad CRC does not say so
    let d = Message::Describe(Describe {
        counts_per_wheel_rev: [1920.0, 1920.0],
        gear_ratio: 30.0,
        encoder_sign: [1, -1],
        pitch_axis: 1,
        pitch_sign: 1,
    });
    let mut p = [0u8; 64];
    let k = d.encode_payload(&mut p).unwrap();
    let mut bad_sign = p[..k].to_vec();
    *bad_sign.last_mut().unwrap() = 0;
    let forbidden_cmd = [type_id::COMMAND, 0x01, 0x00, 0x00, 0x80, 0x00, 0x00, 0x01];
    let mut dec = FrameDecoder::new();
    let got: Vec<_> = dec.feed(&wire(&raw(&forbidden_cmd, 1))).collect();
    assert_eq!(got, vec![Err(Error::BadValue)]);
    assert!(!dec.describe_forbidden());
    let mut damaged = raw(&bad_sign, 2);
    *damaged.last_mut().unwrap() ^= 1;
    let got: Vec<_> = dec.feed(&wire(&damaged)).collect();
    assert_eq!(got, vec![Err(Error::BadCrc)]);
    assert!(!dec.describe_forbidden());
    let got: Vec<_> = dec.feed(&wire(&raw(&p[..k], 3))).collect();
    assert_eq!(got, vec![Ok((3, d))]);
    assert!(!dec.describe_forbidden());
    let got: Vec<_> = dec.feed(&wire(&raw(&bad_sign, 4))).collect();
    assert_eq!(got, vec![Err(Error::BadValue)]);
    assert!(dec.describe_forbidden());
}

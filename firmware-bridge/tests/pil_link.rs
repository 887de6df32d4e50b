//! The PIL peripheral link's frames from outside the crate, against its module docs: the
//! body layouts of the table there, `COBS(kind || body || crc32c_le) || 0x00` framing, and the
//! length bounds. The CRC is computed here with the `crc` crate's CRC-32C
//! (`ismc_proto::CRC32C`, held to the published check value by ismc-proto's tests).

use firmware_bridge::pil::{
    decode_raw, encode, kind, Decoder, Msg, PilError, Sample, Text, CONFIG_LEN, MAX_RAW_LEN,
    MAX_WIRE_LEN, PIL_VERSION,
};
use firmware_bridge::{FirmwareConfig, ImuReading};

/// `kind || body || crc32c_le`, un-stuffed.
fn raw(k: u8, body: &[u8]) -> Vec<u8> {
    let mut v = vec![k];
    v.extend_from_slice(body);
    let crc = ismc_proto::CRC32C.checksum(&v);
    v.extend_from_slice(&crc.to_le_bytes());
    v
}

fn wire(msg: &Msg) -> Vec<u8> {
    let mut out = [0u8; MAX_WIRE_LEN];
    let n = encode(msg, &mut out).expect("encodes");
    out[..n].to_vec()
}

#[test]
fn a_body_longer_than_its_layout_is_refused() {
    // Go has an empty body, Boot `version u16, schema_hash u32`; one byte more is malformed
    assert_eq!(decode_raw(&raw(kind::GO, &[])), Ok(Msg::Go));
    assert_eq!(decode_raw(&raw(kind::GO, &[0xAA])), Err(PilError::Payload));
    let boot = [1, 0, 0x78, 0x56, 0x34, 0x12];
    assert_eq!(
        decode_raw(&raw(kind::BOOT, &boot)),
        Ok(Msg::Boot {
            version: 1,
            schema_hash: 0x1234_5678
        })
    );
    let mut long = boot.to_vec();
    long.push(0);
    assert_eq!(decode_raw(&raw(kind::BOOT, &long)), Err(PilError::Payload));
    assert_eq!(
        decode_raw(&raw(kind::BOOT, &boot[..5])),
        Err(PilError::Payload)
    );
}

#[test]
fn a_sample_is_laid_out_as_the_table_says() {
    // now_us u32, enc i32[2], imu_ok u8, gyro f32[3], accel f32[3], battery_v f32
    let mut body = Vec::new();
    body.extend_from_slice(&1_234_567u32.to_le_bytes());
    body.extend_from_slice(&(-5i32).to_le_bytes());
    body.extend_from_slice(&70_000i32.to_le_bytes());
    body.push(1);
    for v in [0.5f32, -0.25, 1.5, 0.125, 9.75, -2.0, 11.5] {
        body.extend_from_slice(&v.to_le_bytes());
    }
    let want = Msg::Sample(Sample {
        now_us: 1_234_567,
        encoders: [-5, 70_000],
        imu: Some(ImuReading {
            gyro_rad_s: [0.5, -0.25, 1.5],
            accel_mps2: [0.125, 9.75, -2.0],
        }),
        battery_v: 11.5,
    });
    assert_eq!(decode_raw(&raw(kind::SAMPLE, &body)), Ok(want));
    // and the encoder writes those bytes: the wire frame un-stuffs to them
    let mut w = wire(&want);
    let n = w.len() - 1;
    let m = cobs::decode_in_place(&mut w[..n]).expect("cobs");
    assert_eq!(w[..m], raw(kind::SAMPLE, &body)[..]);
}

#[test]
fn the_length_bounds_are_the_config_frame_and_its_worst_case_stuffing() {
    // the Config frame is the longest: kind, CONFIG_LEN bytes of body, the CRC
    let mut w = wire(&Msg::Config(FirmwareConfig::default()));
    assert!(w.len() <= MAX_WIRE_LEN);
    let n = w.len() - 1;
    let m = cobs::decode_in_place(&mut w[..n]).expect("cobs");
    assert_eq!(m, 1 + CONFIG_LEN + 4);
    assert_eq!(MAX_RAW_LEN, m);
    // COBS adds at most one byte per 254 data bytes or part of them (Cheshire and Baker,
    // 1999); then the delimiter
    assert_eq!(MAX_WIRE_LEN, MAX_RAW_LEN + MAX_RAW_LEN.div_ceil(254) + 1);
}

#[test]
fn encode_wants_room_for_the_longest_frame_and_no_more() {
    let mut short = vec![0u8; MAX_WIRE_LEN - 1];
    assert_eq!(encode(&Msg::Go, &mut short), Err(PilError::BufferTooSmall));
    let mut roomy = vec![0u8; MAX_WIRE_LEN + 16];
    let n = encode(&Msg::Go, &mut roomy).expect("a larger buffer is fine");
    assert_eq!(roomy[n - 1], 0);
    assert_eq!(decode_raw(&cobs_decode(&roomy[..n - 1])), Ok(Msg::Go));
}

fn cobs_decode(b: &[u8]) -> Vec<u8> {
    let mut v = b.to_vec();
    let m = cobs::decode_in_place(&mut v).expect("cobs");
    v.truncate(m);
    v
}

#[test]
fn the_decoder_refuses_an_overlong_frame_and_takes_the_next() {
    let mut d = Decoder::new();
    for _ in 0..MAX_WIRE_LEN + 5 {
        assert_eq!(d.push(0x11), None);
    }
    assert_eq!(d.push(0), Some(Err(PilError::Framing)));
    let mut got = None;
    for b in wire(&Msg::Boot {
        version: PIL_VERSION,
        schema_hash: ismc_proto::SCHEMA_HASH,
    }) {
        if let Some(r) = d.push(b) {
            got = Some(r);
        }
    }
    assert_eq!(
        got,
        Some(Ok(Msg::Boot {
            version: PIL_VERSION,
            schema_hash: ismc_proto::SCHEMA_HASH
        }))
    );
}

#[test]
fn texts_and_errors_read_as_what_they_are() {
    let t = Text::new("motor \"left\" stalled");
    assert_eq!(format!("{t:?}"), format!("{:?}", "motor \"left\" stalled"));
    let all = [
        PilError::Framing,
        PilError::Crc,
        PilError::Payload,
        PilError::BufferTooSmall,
    ];
    let said: Vec<String> = all.iter().map(|e| e.to_string()).collect();
    for (e, s) in all.iter().zip(&said) {
        assert!(
            s.starts_with("a PIL link") || s.starts_with("the PIL link"),
            "{e:?}: {s}"
        );
    }
    assert!(said[0].contains("COBS") && said[1].contains("CRC-32C"));
    assert!(said[2].contains("kind") && said[3].contains("too small"));
}

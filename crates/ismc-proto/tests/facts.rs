//! The protocol facts (names, ranges, bit tables, frame lengths) agree with the schema string
//! and with the codec.

mod common;

use common::{random_message, Rng};
use ismc_proto::*;

/// `name=value` pairs of the `;name{...}` section of [`SCHEMA`].
fn schema_section(name: &str) -> Vec<(String, String)> {
    let start = SCHEMA
        .find(&format!(";{name}{{"))
        .unwrap_or_else(|| panic!("SCHEMA has a {name} section"))
        + name.len()
        + 2;
    let end = start + SCHEMA[start..].find('}').unwrap();
    SCHEMA[start..end]
        .split(',')
        .map(|kv| {
            let (k, v) = kv.split_once('=').unwrap();
            (k.to_string(), v.to_string())
        })
        .collect()
}

fn bits_of<T: Copy + Into<u64>>(table: &[(&str, T)]) -> Vec<(String, String)> {
    table
        .iter()
        .map(|&(n, m)| {
            let m: u64 = m.into();
            assert_eq!(m.count_ones(), 1, "{n} is one bit");
            (n.to_string(), m.trailing_zeros().to_string())
        })
        .collect()
}

fn snake(camel: &str) -> String {
    let mut s = String::new();
    for (i, c) in camel.chars().enumerate() {
        if c.is_ascii_uppercase() && i > 0 {
            s.push('_');
        }
        s.push(c.to_ascii_lowercase());
    }
    s
}

#[test]
fn bit_names_are_the_schemas() {
    assert_eq!(bits_of(&STATUS_BITS), schema_section("status"));
    assert_eq!(bits_of(&CMD_FLAG_BITS), schema_section("cmd_flags"));
    assert_eq!(bits_of(&CAPABILITY_BITS), schema_section("caps"));
    let all = CMD_FLAG_BITS.iter().fold(0, |a, &(_, m)| a | m);
    assert_eq!(all, cmd_flags::ALL);
}

#[test]
fn enum_names_are_the_schemas() {
    let faults: Vec<(String, String)> = FaultCode::ALL
        .iter()
        .map(|f| (f.name().to_string(), f.code().to_string()))
        .collect();
    assert_eq!(faults, schema_section("FaultCode"));
    let modes: Vec<(String, String)> = schema_section("FailsafeMode")
        .into_iter()
        .map(|(k, v)| (k.to_lowercase(), v))
        .collect();
    let ours: Vec<(String, String)> = FailsafeMode::ALL
        .iter()
        .map(|&m| (m.name().to_string(), (m as u32).to_string()))
        .collect();
    assert_eq!(ours, modes);
    for m in FailsafeMode::ALL {
        assert_eq!(FailsafeMode::from_name(m.name()), Some(m));
        assert_eq!(FailsafeMode::from_u32(m as u32), Some(m));
    }
    assert_eq!(FailsafeMode::from_name("Coast"), None);
    let statuses = schema_section("ParamStatus");
    assert_eq!(statuses.len(), ParamStatus::ALL.len());
    for (s, (_, v)) in ParamStatus::ALL.iter().zip(&statuses) {
        assert_eq!((*s as u8).to_string(), *v);
        assert_eq!(ParamStatus::from_u8(*s as u8), Some(*s));
    }
    assert_eq!(ParamStatus::Busy.description(), "busy (not while armed)");
}

#[test]
fn param_names_ids_and_kinds_are_the_schemas() {
    let schema = schema_section("ParamId");
    assert_eq!(schema.len(), ParamId::ALL.len());
    for (id, (camel, v)) in ParamId::ALL.iter().zip(&schema) {
        let (num, kind) = v.split_once(':').unwrap();
        assert_eq!(id.name(), snake(camel));
        assert_eq!((*id as u8).to_string(), num);
        assert_eq!(id.kind().name(), kind);
        assert_eq!(id.is_float(), id.kind() == ParamKind::F32);
        assert_eq!(ParamId::from_name(id.name()), Some(*id));
        assert!(!id.description().is_empty());
    }
    assert_eq!(ParamId::from_name("TickRateHz"), None);
    assert_eq!(ParamId::from_name(""), None);
}

/// The raw wire values at each bound and the nearest ones outside.
fn bounds(id: ParamId) -> ([u32; 2], [Option<u32>; 2]) {
    let r = id.range();
    match id.kind() {
        ParamKind::U32 => {
            let (lo, hi) = (r.min as u32, r.max as u32);
            assert_eq!((lo as f64, hi as f64), (r.min, r.max), "integer bounds");
            assert!(!r.min_exclusive);
            ([lo, hi], [lo.checked_sub(1), hi.checked_add(1)])
        }
        ParamKind::F32 => {
            let (lo, hi) = (r.min as f32, r.max as f32);
            let lo_in = if r.min_exclusive { lo.next_up() } else { lo };
            let lo_out = if r.min_exclusive { lo } else { lo.next_down() };
            (
                [lo_in.to_bits(), hi.to_bits()],
                [Some(lo_out.to_bits()), Some(hi.next_up().to_bits())],
            )
        }
    }
}

#[test]
fn ranges_accept_their_bounds_and_nothing_just_outside() {
    for id in ParamId::ALL {
        let (inside, outside) = bounds(id);
        for raw in inside {
            assert!(id.accepts(raw), "{} accepts raw {raw:#x}", id.name());
        }
        for raw in outside.into_iter().flatten() {
            assert!(!id.accepts(raw), "{} refuses raw {raw:#x}", id.name());
        }
        if id.kind() == ParamKind::F32 {
            for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
                assert!(!id.accepts(bad.to_bits()), "{} refuses {bad}", id.name());
            }
        }
    }
    // Every failsafe mode value is accepted, and only those.
    for v in 0..10u32 {
        assert_eq!(
            ParamId::FailsafeMode.accepts(v),
            FailsafeMode::from_u32(v).is_some()
        );
    }
    // The limits the firmware documents.
    assert!(ParamId::TickRateHz.accepts(5000) && !ParamId::TickRateHz.accepts(9));
    assert!(!ParamId::DutyMax.accepts(0.0f32.to_bits()));
    assert!(ParamId::TiltLimitRad.accepts(0.05f32.to_bits()));
    assert!(!ParamId::TiltLimitRad.range().contains(f64::NAN));
}

#[test]
fn frame_lengths_are_the_codecs() {
    let consts = [
        (type_id::HELLO, HELLO_FRAME_LEN),
        (type_id::HELLO_ACK, HELLO_ACK_FRAME_LEN),
        (type_id::DESCRIBE_GET, DESCRIBE_GET_FRAME_LEN),
        (type_id::DESCRIBE, DESCRIBE_FRAME_LEN),
        (type_id::SENSOR, SENSOR_FRAME_LEN),
        (type_id::COMMAND, COMMAND_FRAME_LEN),
        (type_id::PARAM_GET, PARAM_GET_FRAME_LEN),
        (type_id::PARAM_SET, PARAM_SET_FRAME_LEN),
        (type_id::PARAM_VALUE, PARAM_VALUE_FRAME_LEN),
        (type_id::FAULT, FAULT_FRAME_LEN),
        (type_id::HEARTBEAT, HEARTBEAT_FRAME_LEN),
    ];
    assert_eq!(consts.len(), MESSAGE_TYPES.len());
    for ((id, len), &(name, tid)) in consts.iter().zip(&MESSAGE_TYPES) {
        assert_eq!(*id, tid);
        assert_eq!(frame_len_of(*id), Some(*len));
        assert_eq!(message_type_name(*id), Some(name));
        assert_eq!(message_type_id(name), Some(*id));
    }
    assert_eq!((SENSOR_FRAME_LEN, COMMAND_FRAME_LEN), (56, 15));
    // payload + seq + CRC-32C + COBS code byte + delimiter (PROTOCOL.md section 2)
    assert_eq!(
        (DESCRIBE_GET_FRAME_LEN, DESCRIBE_FRAME_LEN),
        (1 + 7, 17 + 7)
    );
    assert_eq!(SENSOR_FRAME_LEN, MAX_FRAME_LEN);
    assert_eq!(frame_len_of(0x7F), None);
    assert_eq!(message_type_name(0x7F), None);
    assert_eq!(message_type_id("Sensor"), None);
    // Every encoded frame has its type's length, whatever its bytes.
    let mut r = Rng(11);
    for _ in 0..2000 {
        let m = random_message(&mut r);
        let n = common::encode(&m, r.u8()).len();
        assert_eq!(Some(n), frame_len_of(m.type_id()), "{m:?}");
    }
}

#[test]
fn can_base_rule() {
    assert_eq!(CAN_BASE_MAX, 0x7F0);
    assert_eq!(check_can_base(CAN_BASE_MAX), Ok(()));
    assert_eq!(check_can_base(0), Ok(()));
    assert_eq!(
        check_can_base(CAN_BASE_MAX + CAN_IDS_PER_NODE),
        Err(Error::BadCanId)
    );
    assert_eq!(check_can_base(DEFAULT_CAN_BASE + 8), Err(Error::BadCanId));
    assert_eq!(DEFAULT_CAN_BASE % CAN_IDS_PER_NODE, 0);
}

/// PROTOCOL.md's parameter table shows the ranges of their one home, `ParamId::range`.
#[test]
fn protocol_md_parameter_table_is_the_crates() {
    let doc = include_str!("../../../firmware-bridge/PROTOCOL.md");
    for id in ParamId::ALL {
        let r = id.range();
        let range = if r.min_exclusive {
            format!("> {} and <= {}", r.min, r.max)
        } else {
            format!("{} ..= {}", r.min, r.max)
        };
        assert_eq!(range, r.to_string());
        let value = match id.kind() {
            ParamKind::U32 => "u32",
            ParamKind::F32 => "f32 bits",
        };
        let row = format!(
            "| {} | {:?} | {} | {value} | {} | {range} |",
            id as u8,
            id,
            id.name(),
            id.unit()
        );
        let row = row.replace("|  |", "| |");
        let Some(line) = doc.lines().find(|l| l.starts_with(&row)) else {
            panic!("PROTOCOL.md has no row starting {row:?}");
        };
        // the table's last column says "read-only" of exactly the parameters a host cannot set
        assert_eq!(
            line[row.len()..].trim_start().starts_with("read-only"),
            id.read_only(),
            "{}: PROTOCOL.md and read_only() disagree",
            id.name()
        );
    }
}

#[test]
fn each_parameter_and_each_error_says_something_of_its_own() {
    // a host prints these to a user: each must be there, and none may repeat another
    let mut seen = Vec::new();
    for p in ParamId::ALL {
        let d = p.description();
        assert!(d.len() > 10, "{}: {d:?}", p.name());
        assert!(!seen.contains(&d), "{} repeats a description", p.name());
        seen.push(d);
    }
    let errors = [
        Error::BufferTooSmall,
        Error::BadLength,
        Error::UnknownType,
        Error::BadValue,
        Error::BadCrc,
        Error::Cobs,
        Error::Overrun,
        Error::VersionMismatch,
        Error::SchemaMismatch,
        Error::NonceMismatch,
        Error::BadCanId,
        Error::Unsupported,
        Error::MissingPart,
    ];
    let (mut words, mut sentences) = (Vec::new(), Vec::new());
    for e in errors {
        let (w, s) = (e.as_str(), e.to_string());
        assert!(w.len() > 5, "{e:?}: {w:?}");
        assert!(!words.contains(&w), "{e:?} repeats another error's words");
        assert!(
            !sentences.contains(&s),
            "{e:?} repeats another error's sentence"
        );
        words.push(w);
        sentences.push(s);
    }
    // the unknown-type sentence lists every known type, comma-separated, from the first
    let s = Error::UnknownType.to_string();
    let listed: Vec<String> = MESSAGE_TYPES
        .iter()
        .map(|(name, id)| format!("0x{id:02X} ({name})"))
        .collect();
    assert_eq!(
        s,
        format!("unknown message type id; known are {}", listed.join(", "))
    );
}

#[test]
fn protocol_md_fault_table_gives_each_code_its_sensor_faults_bit() {
    // PROTOCOL.md: "FaultCode (u16; `Sensor.faults` bit = code - 1)", then a row per code
    let doc = include_str!("../../../firmware-bridge/PROTOCOL.md");
    let table = &doc[doc
        .find("**FaultCode** (u16; `Sensor.faults` bit = code - 1)")
        .unwrap()..];
    for f in FaultCode::ALL {
        let name = format!("{f:?}");
        let row = table
            .lines()
            .find(|l| l.split('|').nth(2).map(str::trim) == Some(name.as_str()))
            .unwrap_or_else(|| panic!("PROTOCOL.md has no FaultCode row for {name}"));
        let code: u16 = row.split('|').nth(1).unwrap().trim().parse().unwrap();
        assert_eq!(f as u16, code, "{name}");
        assert_eq!(f.bit(), 1 << (code - 1), "{name}'s bit in Sensor.faults");
        // and its sentence, the table's third column, is what a Fault message of it says
        let sentence = row.split('|').nth(3).unwrap().trim();
        assert_eq!(f.description(), sentence, "{name}");
        assert_eq!(Fault { code: f, tick: 7 }.description(), sentence, "{name}");
    }
}

#[test]
fn a_param_value_reads_its_raw_bits_as_the_f32_they_are() {
    for v in [0.25f32, -3.5, 1e-7, 0.8] {
        let p = ParamValue {
            id: ParamId::TiltLimitRad as u8,
            status: ParamStatus::Ok,
            value: v.to_bits(),
        };
        assert_eq!(p.value_f32(), v);
    }
}

#[test]
fn param_ids_come_from_their_wire_values_and_nothing_else_does() {
    for id in ParamId::ALL {
        assert_eq!(ParamId::from_u8(id as u8), Some(id));
    }
    let past = ParamId::ALL.len() as u8 + 1;
    for v in [0, past, 200, 255] {
        assert_eq!(ParamId::from_u8(v), None, "wire value {v}");
    }
}

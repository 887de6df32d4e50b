//! The slcan adapter (`ismc_vrobot::slcan`) against the rules it claims: the LAWICEL / slcan
//! ASCII protocol (the `Sn` bit-rate codes, the CANable 2.0 `Yn` data bit-rate codes, the
//! `t`/`T`/`d`/`D`/`b`/`B` frame lines, `z\r`/`Z\r` acks, BELL 0x07 on errors), the module's
//! own docs, and the Python server it is a port of (`python/twmr/link/slcan_server.py`, whose
//! module docstring lists the commands and what each answers).
//!
//! Every expected value is taken from those texts, not from a run of the code: each command
//! is answered `\r` when taken, its query text and `\r` for `V`/`v`/`N`/`F`, exactly one BELL
//! when malformed, unknown or not allowed; `S`/`s`/`Y` are taken only while closed; frames
//! are acked only while open and not listen-only; a line is read up to 200 bytes.

use ismc_proto::CanFrame;
use ismc_vrobot::slcan::{slcan_bitrate, slcan_data_bitrate, SlcanAdapter, SlcanFrame, MAX_LINE};

const BELL: &[u8] = b"\x07";

/// Feed `bytes` to `a`: the frames it took and the replies it wrote.
fn feed(a: &mut SlcanAdapter, bytes: &[u8]) -> (Vec<SlcanFrame>, Vec<u8>) {
    let (mut frames, mut replies) = (Vec::new(), Vec::new());
    a.feed(bytes, &mut frames, &mut replies);
    (frames, replies)
}

/// The replies to `bytes`.
fn replies(a: &mut SlcanAdapter, bytes: &[u8]) -> Vec<u8> {
    feed(a, bytes).1
}

/// An adapter opened with `O` (which it must take: an empty `\r` reply).
fn open_adapter(fd_capable: bool) -> SlcanAdapter {
    let mut a = SlcanAdapter::new(fd_capable);
    assert_eq!(replies(&mut a, b"O\r"), b"\r");
    assert!(a.is_open && !a.listen_only);
    a
}

/// The frame a host line stands for.
fn frame(id: u32, extended: bool, fd: bool, brs: bool, data: &[u8]) -> SlcanFrame {
    SlcanFrame {
        id,
        extended,
        fd,
        brs,
        data: data.to_vec(),
    }
}

/// Each `bad` line (sent with its `\r`) is answered with exactly one BELL and counted as a bad
/// line, and leaves the adapter's settings as they were.
fn assert_each_rings_bell(a: &mut SlcanAdapter, bad: &[&[u8]]) {
    for line in bad {
        let before = (
            a.is_open,
            a.listen_only,
            a.bitrate,
            a.data_bitrate,
            a.timestamps,
        );
        let lines = a.stats.bad_lines;
        let mut bytes = line.to_vec();
        bytes.push(b'\r');
        assert_eq!(
            replies(a, &bytes),
            BELL,
            "{:?}",
            String::from_utf8_lossy(line)
        );
        assert_eq!(a.stats.bad_lines, lines + 1);
        let after = (
            a.is_open,
            a.listen_only,
            a.bitrate,
            a.data_bitrate,
            a.timestamps,
        );
        assert_eq!(after, before, "{:?}", String::from_utf8_lossy(line));
    }
}

#[test]
fn sn_codes_are_the_lawicel_nominal_bit_rates() {
    // LAWICEL: S0 10k, S1 20k, S2 50k, S3 100k, S4 125k, S5 250k, S6 500k, S7 750k, S8 1M;
    // S9 is python-can's 83.3k (slcan_server.py SLCAN_BITRATES)
    let table = [
        (b'0', 10_000),
        (b'1', 20_000),
        (b'2', 50_000),
        (b'3', 100_000),
        (b'4', 125_000),
        (b'5', 250_000),
        (b'6', 500_000),
        (b'7', 750_000),
        (b'8', 1_000_000),
        (b'9', 83_300),
    ];
    for (code, rate) in table {
        assert_eq!(slcan_bitrate(code), Some(rate), "S{}", code as char);
        // and the command sets it on a closed adapter
        let mut a = SlcanAdapter::new(false);
        assert_eq!(replies(&mut a, &[b'S', code, b'\r']), b"\r");
        assert_eq!(a.bitrate, Some(rate), "S{}", code as char);
    }
    for code in [b'/', b':', b'A', b'a', b' '] {
        assert_eq!(slcan_bitrate(code), None, "S{}", code as char);
    }
}

#[test]
fn yn_codes_are_the_canable_data_bit_rates() {
    // CANable 2.0: Y1 1M, Y2 2M, Y4 4M, Y5 5M, Y8 8M, nothing else
    let table = [
        (b'1', 1_000_000),
        (b'2', 2_000_000),
        (b'4', 4_000_000),
        (b'5', 5_000_000),
        (b'8', 8_000_000),
    ];
    for (code, rate) in table {
        assert_eq!(slcan_data_bitrate(code), Some(rate), "Y{}", code as char);
        let mut a = SlcanAdapter::new(true);
        assert_eq!(replies(&mut a, &[b'Y', code, b'\r']), b"\r");
        assert_eq!(a.data_bitrate, Some(rate), "Y{}", code as char);
    }
    for code in [b'0', b'3', b'6', b'7', b'9', b'A'] {
        assert_eq!(slcan_data_bitrate(code), None, "Y{}", code as char);
    }
}

#[test]
fn open_listen_only_and_close_take_no_argument() {
    let mut a = SlcanAdapter::new(true);
    assert_each_rings_bell(&mut a, &[b"O1", b"L1", b"C1"]);
    assert!(!a.is_open);

    // `L` opens listen-only: a frame from the host is refused with a BELL, counted as refused
    assert_eq!(replies(&mut a, b"L\r"), b"\r");
    assert!(a.is_open && a.listen_only);
    let (frames, r) = feed(&mut a, b"t1230\r");
    assert_eq!((frames.len(), r.as_slice()), (0, BELL));
    assert_eq!(a.stats.refused_from_host, 1);

    // `O` while listen-only opens for transmission (idempotent open, python-can sends it twice)
    assert_eq!(replies(&mut a, b"O\rO\r"), b"\r\r");
    assert!(a.is_open && !a.listen_only);
    assert_each_rings_bell(&mut a, &[b"C0", b"L0", b"O0"]);
    assert!(a.is_open && !a.listen_only);

    // `C` closes (and is idempotent); a frame is then refused
    assert_eq!(replies(&mut a, b"C\rC\r"), b"\r\r");
    assert!(!a.is_open && !a.listen_only);
    assert_eq!(replies(&mut a, b"t1230\r"), BELL);
    assert_eq!(a.stats.refused_from_host, 2);
    assert_eq!(a.stats.frames_from_host, 0);
}

#[test]
fn custom_bit_timing_takes_four_hex_digits_while_closed() {
    // `sxxyy`: BTR0/BTR1 in hex; the nominal rate is then unknown (module docs: `bitrate` is
    // None "after a custom `s` timing")
    let mut a = SlcanAdapter::new(true);
    assert_eq!(replies(&mut a, b"S8\r"), b"\r");
    assert_eq!(replies(&mut a, b"s031C\r"), b"\r");
    assert_eq!(a.bitrate, None);
    assert_eq!(replies(&mut a, b"S4\rsabCD\r"), b"\r\r");
    assert_eq!(a.bitrate, None);

    assert_eq!(replies(&mut a, b"S4\r"), b"\r");
    assert_each_rings_bell(&mut a, &[b"s", b"s031", b"s031C0", b"s03G1", b"s 31C"]);
    assert_eq!(a.bitrate, Some(125_000));

    // open: no bit-rate change of any kind
    assert_eq!(replies(&mut a, b"O\r"), b"\r");
    assert_each_rings_bell(&mut a, &[b"s031C", b"s031", b"S6", b"Y2"]);
    assert_eq!(a.bitrate, Some(125_000));
}

#[test]
fn data_bit_rate_needs_a_closed_fd_capable_adapter() {
    // a classic adapter has no data bit rate, open or closed
    let mut classic = SlcanAdapter::new(false);
    assert_each_rings_bell(&mut classic, &[b"Y5", b"Y2"]);
    assert_eq!(classic.data_bitrate, None);

    let mut a = SlcanAdapter::new(true);
    assert_eq!(replies(&mut a, b"Y5\rO\r"), b"\r\r");
    assert_each_rings_bell(&mut a, &[b"Y2", b"Y1"]);
    assert_eq!(a.data_bitrate, Some(5_000_000));
    // and a bad code while closed
    assert_eq!(replies(&mut a, b"C\r"), b"\r");
    assert_each_rings_bell(&mut a, &[b"Y", b"Y3", b"Y22"]);
    assert_eq!(a.data_bitrate, Some(5_000_000));
}

#[test]
fn z1_turns_timestamps_on_and_z0_off() {
    let mut a = open_adapter(false);
    let f = CanFrame::classic(0x127, &[0xAB]).unwrap();
    let mut out = Vec::new();

    assert_eq!(replies(&mut a, b"Z1\r"), b"\r");
    assert!(a.timestamps);
    assert!(a.send(&f, 0x1234, &mut out));
    // `t`, 3 id digits, DLC, data, then the 4-hex-digit timestamp `now_ms % 60000` (4660 ms)
    assert_eq!(out, b"t1271AB1234\r");

    assert_eq!(replies(&mut a, b"Z0\r"), b"\r");
    assert!(!a.timestamps);
    out.clear();
    assert!(a.send(&f, 0x1234, &mut out));
    assert_eq!(out, b"t1271AB\r");

    // only `Z0` and `Z1`
    assert_each_rings_bell(&mut a, &[b"Z", b"Z2", b"Z10", b"Z01"]);
    assert_eq!(replies(&mut a, b"Z1\r"), b"\r");
    assert_each_rings_bell(&mut a, &[b"Z", b"Z2", b"Z00"]);
    assert!(a.timestamps);
}

#[test]
fn queries_answer_their_text_and_take_no_argument() {
    // slcan_server.py: V -> V0101, v -> v0101, N -> NTWMR, F -> F00, each ending in `\r`
    let mut a = SlcanAdapter::new(true);
    assert_eq!(replies(&mut a, b"V\r"), b"V0101\r");
    assert_eq!(replies(&mut a, b"v\r"), b"v0101\r");
    assert_eq!(replies(&mut a, b"N\r"), b"NTWMR\r");
    assert_eq!(replies(&mut a, b"F\r"), b"F00\r");
    assert_each_rings_bell(&mut a, &[b"V1", b"v1", b"N1", b"F1", b"F00"]);
    // the same on an open adapter
    let mut a = open_adapter(false);
    assert_eq!(replies(&mut a, b"F\rv\r"), b"F00\rv0101\r");
    assert_each_rings_bell(&mut a, &[b"Vx", b"vx", b"Nx", b"Fx"]);
}

#[test]
fn every_frame_letter_is_taken_and_acked_by_its_id_kind() {
    // LAWICEL: `t`/`d`/`b` 11-bit id (3 hex digits), `T`/`D`/`B` 29-bit (8 hex digits), then
    // the DLC digit and the data; `d`/`D` CAN FD, `b`/`B` CAN FD with bit-rate switch. Acks:
    // `z\r` for an 11-bit id, `Z\r` for a 29-bit one. FD DLC 9 is 12 bytes.
    let twelve = "11".repeat(12);
    let cases: [(String, SlcanFrame, &[u8]); 6] = [
        (
            "t1232ABCD".into(),
            frame(0x123, false, false, false, &[0xAB, 0xCD]),
            b"z\r",
        ),
        (
            "T1ABCDEF01EE".into(),
            frame(0x1ABC_DEF0, true, false, false, &[0xEE]),
            b"Z\r",
        ),
        (
            "d7FF1A5".into(),
            frame(0x7FF, false, true, false, &[0xA5]),
            b"z\r",
        ),
        (
            format!("D000000019{twelve}"),
            frame(1, true, true, false, &[0x11; 12]),
            b"Z\r",
        ),
        (
            "b0022C0DE".into(),
            frame(2, false, true, true, &[0xC0, 0xDE]),
            b"z\r",
        ),
        (
            "B1FFFFFFF0".into(),
            frame(0x1FFF_FFFF, true, true, true, &[]),
            b"Z\r",
        ),
    ];
    let mut a = open_adapter(true);
    for (n, (line, want, ack)) in cases.iter().enumerate() {
        let (frames, r) = feed(&mut a, format!("{line}\r").as_bytes());
        assert_eq!(r, *ack, "{line}");
        assert_eq!(frames, vec![want.clone()], "{line}");
        assert_eq!(a.stats.frames_from_host, n as u64 + 1);
    }
    assert_eq!(a.stats.bad_lines, 0);
}

#[test]
fn a_frame_line_with_only_an_id_rings_bell() {
    // the DLC digit is missing: malformed, one BELL, and the next line is read
    let mut a = open_adapter(true);
    for line in [&b"t123"[..], b"T12345678", b"d7FF", b"B00000001"] {
        let mut bytes = line.to_vec();
        bytes.extend_from_slice(b"\rt1230\r");
        let (frames, r) = feed(&mut a, &bytes);
        assert_eq!(r, b"\x07z\r", "{:?}", String::from_utf8_lossy(line));
        assert_eq!(frames.len(), 1);
    }
    assert_eq!(a.stats.bad_lines, 4);
}

#[test]
fn a_line_of_max_line_bytes_is_read_and_one_longer_is_cut() {
    // "lines over 200 bytes cut with one BELL": a line of exactly 200 is read whole at its
    // `\r` (here it is garbage, so its BELL comes then); the 201st byte rings at once
    assert_eq!(MAX_LINE, 200);
    let mut a = open_adapter(false);
    assert_eq!(replies(&mut a, &[b'x'; MAX_LINE]), b"");
    assert_eq!(a.stats.bad_lines, 0);
    assert_eq!(replies(&mut a, b"\r"), BELL);
    assert_eq!(a.stats.bad_lines, 1);

    assert_eq!(replies(&mut a, &[b'x'; MAX_LINE + 1]), BELL);
    assert_eq!(a.stats.bad_lines, 2);
    // the rest of the long line is dropped without another BELL, and the next line is read
    let (frames, r) = feed(&mut a, b"xxxx\rt1230\r");
    assert_eq!((frames.len(), r.as_slice()), (1, &b"z\r"[..]));
    assert_eq!(a.stats.bad_lines, 2);
}

//! The *adapter* side of the LAWICEL / slcan ASCII protocol: a port of
//! `twmr.link.slcan_server.SlcanServer` (Python), for the real-time runner
//! ([`crate::realtime`]), which serves the virtual robot as a USB-CAN adapter on a pty.
//!
//! Pure byte handling, no I/O: [`SlcanAdapter::feed`] takes what the host wrote and returns the
//! frames it transmitted plus the replies to write back; [`SlcanAdapter::send`] appends the
//! line of a frame "received from the bus". The rules are the Python server's, line for line
//! (see its module docs): `C`/`O` idempotent, `S`/`s`/`Y` only while closed, frames acked
//! `z\r`/`Z\r` when open and not listen-only (else one BELL, counted as refused), anything
//! malformed or unknown (remote frames `r`/`R` included) answered with exactly one BELL and
//! dropped, resynchronising at the next `\r`, lines over 200 bytes cut with one BELL.
//!
//! The frames the host sends can have 29-bit ids (`T`/`D`/`B`); [`SlcanFrame::to_can`] turns
//! the 11-bit ones into [`ismc_proto::CanFrame`]s, the only kind the robot's node reads.

use ismc_proto::CanFrame;

/// Payload lengths [bytes] that a CAN FD DLC code 0..15 stands for.
pub const CAN_FD_LENGTHS: [usize; 16] = [0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64];

/// Longest command line accepted [bytes] (an FD frame with an extended id is 138).
pub const MAX_LINE: usize = 200;

const BELL: u8 = 0x07;
const CR: u8 = b'\r';
const MAX_STD_ID: u32 = 0x7FF;
const MAX_EXT_ID: u32 = 0x1FFF_FFFF;

/// Nominal bit rate [bit/s] of an `Sn` command digit (`S0`..`S8`, and python-can's `S9`).
pub fn slcan_bitrate(code: u8) -> Option<u32> {
    Some(match code {
        b'0' => 10_000,
        b'1' => 20_000,
        b'2' => 50_000,
        b'3' => 100_000,
        b'4' => 125_000,
        b'5' => 250_000,
        b'6' => 500_000,
        b'7' => 750_000,
        b'8' => 1_000_000,
        b'9' => 83_300,
        _ => return None,
    })
}

/// CAN FD data bit rate [bit/s] of a `Yn` command digit (CANable 2.0 convention).
pub fn slcan_data_bitrate(code: u8) -> Option<u32> {
    Some(match code {
        b'1' => 1_000_000,
        b'2' => 2_000_000,
        b'4' => 4_000_000,
        b'5' => 5_000_000,
        b'8' => 8_000_000,
        _ => return None,
    })
}

/// Counters kept by [`SlcanAdapter`] (those of the Python `SlcanStats`, plus one).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SlcanStats {
    /// Frames the host transmitted and the adapter accepted.
    pub frames_from_host: u64,
    /// Frames written to the host.
    pub frames_to_host: u64,
    /// Frames from the host refused because the channel was closed or listen-only.
    pub refused_from_host: u64,
    /// [`SlcanAdapter::send`] calls dropped because the channel was closed (or an FD frame on
    /// an adapter that is not FD capable, or a frame no slcan line can carry).
    pub refused_to_host: u64,
    /// Lines answered with BELL because they could not be parsed or were not allowed.
    pub bad_lines: u64,
}

/// One data frame as the host transmitted it (any id kind).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SlcanFrame {
    /// Identifier (11 or 29 bits, see `extended`).
    pub id: u32,
    /// 29-bit identifier.
    pub extended: bool,
    /// CAN FD frame.
    pub fd: bool,
    /// CAN FD frame with bit-rate switch.
    pub brs: bool,
    /// Payload.
    pub data: Vec<u8>,
}

impl SlcanFrame {
    /// The frame as an 11-bit [`CanFrame`]; `None` for a 29-bit id (the robot's node listens
    /// to 11-bit ids only, so such a frame is on the bus but not for it).
    pub fn to_can(&self) -> Option<CanFrame> {
        if self.extended {
            return None;
        }
        let id = u16::try_from(self.id).ok()?;
        if self.fd {
            CanFrame::fd(id, &self.data)
        } else {
            CanFrame::classic(id, &self.data)
        }
    }
}

/// The DLC code of a frame's payload length (the length itself for classic frames).
fn dlc_code(len: usize, fd: bool) -> Option<usize> {
    if fd {
        CAN_FD_LENGTHS.iter().position(|&n| n == len)
    } else {
        (len <= 8).then_some(len)
    }
}

fn hex_value(c: u8) -> Option<u32> {
    (c as char).to_digit(16)
}

fn parse_hex(s: &[u8]) -> Option<u32> {
    s.iter()
        .try_fold(0u32, |acc, &c| Some((acc << 4) | hex_value(c)?))
}

const HEX_UPPER: &[u8; 16] = b"0123456789ABCDEF";

fn push_hex(out: &mut Vec<u8>, value: u32, digits: u32) {
    for i in (0..digits).rev() {
        out.push(HEX_UPPER[((value >> (4 * i)) & 0xF) as usize]);
    }
}

/// The slcan line of an 11-bit frame, without its `\r`: `t` (classic) or `d` (CAN FD, as the
/// Python server writes the robot's frames), three hex digits of id, the DLC code, the data in
/// upper-case hex; e.g. `t1232ABCD`. Returns `false`, appending nothing, for a frame that no
/// such line can carry: an id above 11 bits (0x7FF) or a length that is not a legal DLC of its
/// kind (0..=8 classic; 0..=8, 12, 16, 20, 24, 32, 48 or 64 FD). [`CanFrame`]'s constructors
/// never make one, but its fields are public, and a line with a cut id would reach another
/// node's id silently.
#[must_use = "a frame that cannot be encoded appends nothing"]
pub fn encode_slcan_line(frame: &CanFrame, out: &mut Vec<u8>) -> bool {
    let data = frame.data();
    let Some(code) = dlc_code(usize::from(frame.len), frame.fd) else {
        return false;
    };
    if u32::from(frame.id) > MAX_STD_ID {
        return false;
    }
    out.push(if frame.fd { b'd' } else { b't' });
    push_hex(out, u32::from(frame.id), 3);
    push_hex(out, code as u32, 1);
    for &b in data {
        push_hex(out, u32::from(b), 2);
    }
    true
}

/// Decode the part of a frame line after its letter; `None` if malformed (the inverse of the
/// Python `encode_slcan_line`).
fn decode_frame(arg: &[u8], extended: bool, fd: bool, brs: bool) -> Option<SlcanFrame> {
    let id_len = if extended { 8 } else { 3 };
    if arg.len() < id_len + 1 || !arg.iter().all(u8::is_ascii_hexdigit) {
        return None;
    }
    let id = parse_hex(&arg[..id_len])?;
    let dlc = hex_value(arg[id_len])? as usize;
    let n = if fd {
        CAN_FD_LENGTHS[dlc]
    } else if dlc > 8 {
        return None;
    } else {
        dlc
    };
    let data_hex = &arg[id_len + 1..];
    if data_hex.len() != 2 * n {
        return None;
    }
    if id > if extended { MAX_EXT_ID } else { MAX_STD_ID } {
        return None;
    }
    let data = data_hex
        .chunks_exact(2)
        .map(|p| parse_hex(p).map(|v| v as u8))
        .collect::<Option<Vec<u8>>>()?;
    Some(SlcanFrame {
        id,
        extended,
        fd,
        brs,
        data,
    })
}

/// An slcan (LAWICEL) adapter's state: channel open or not, bit rates, timestamps, the line
/// being received, and counters.
#[derive(Debug, Clone)]
pub struct SlcanAdapter {
    /// Accept and send CAN FD frames (`d`/`D`/`b`/`B`), like a CANable 2.0.
    pub fd_capable: bool,
    /// Four digits answered to `V` (hardware, software).
    pub version: String,
    /// Answered to `N`.
    pub serial_number: String,
    /// The channel is open (`O` or `L`).
    pub is_open: bool,
    /// Open listen-only (`L`): frames from the host are refused.
    pub listen_only: bool,
    /// Nominal bit rate [bit/s] set with `Sn` (`None` before, or after a custom `s` timing).
    pub bitrate: Option<u32>,
    /// CAN FD data bit rate [bit/s] set with `Yn`.
    pub data_bitrate: Option<u32>,
    /// `Z1`: frames to the host carry a 4-hex-digit millisecond timestamp.
    pub timestamps: bool,
    /// Counters.
    pub stats: SlcanStats,
    buf: Vec<u8>,
    discarding: bool,
}

impl SlcanAdapter {
    /// A closed adapter with the Python server's identity (`V0101`, `NTWMR`).
    pub fn new(fd_capable: bool) -> Self {
        Self {
            fd_capable,
            version: "0101".into(),
            serial_number: "TWMR".into(),
            is_open: false,
            listen_only: false,
            bitrate: None,
            data_bitrate: None,
            timestamps: false,
            stats: SlcanStats::default(),
            buf: Vec::with_capacity(MAX_LINE + 1),
            discarding: false,
        }
    }

    /// Take bytes the host wrote: complete lines are handled, the frames the host transmitted
    /// are appended to `frames` in order, and the replies (acks, BELLs, query answers) to
    /// `replies`. A partial line is kept for the next call.
    pub fn feed(&mut self, chunk: &[u8], frames: &mut Vec<SlcanFrame>, replies: &mut Vec<u8>) {
        for &b in chunk {
            if b == CR {
                if self.discarding {
                    self.discarding = false; // the BELL was sent when the line overran
                } else {
                    let line = std::mem::take(&mut self.buf);
                    if let Some(f) = self.handle_line(&line, replies) {
                        frames.push(f);
                    }
                    self.buf = line;
                }
                self.buf.clear();
            } else if b == b'\n' && self.buf.is_empty() {
                continue; // tolerate "\r\n" line ends
            } else if !self.discarding {
                self.buf.push(b);
                if self.buf.len() > MAX_LINE {
                    self.discarding = true;
                    self.buf.clear();
                    self.bell(replies);
                }
            }
        }
    }

    fn bell(&mut self, replies: &mut Vec<u8>) {
        self.stats.bad_lines += 1;
        replies.push(BELL);
    }

    fn handle_line(&mut self, line: &[u8], replies: &mut Vec<u8>) -> Option<SlcanFrame> {
        if line.is_empty() {
            return None; // python-can sends an empty line as its "no data bit rate" code
        }
        // printable ASCII only (Python: decodes as ASCII and str.isprintable())
        if !line.iter().all(|&c| (0x20..0x7F).contains(&c)) {
            self.bell(replies);
            return None;
        }
        let (cmd, arg) = (line[0], &line[1..]);
        let kind = match cmd {
            b't' => Some((false, false, false)),
            b'T' => Some((true, false, false)),
            b'd' => Some((false, true, false)),
            b'D' => Some((true, true, false)),
            b'b' => Some((false, true, true)),
            b'B' => Some((true, true, true)),
            _ => None,
        };
        if let Some((extended, fd, brs)) = kind {
            return self.handle_frame(arg, extended, fd, brs, replies);
        }
        match self.handle_command(cmd, arg) {
            Some(reply) => {
                replies.extend_from_slice(reply.as_bytes());
                replies.push(CR);
            }
            None => self.bell(replies),
        }
        None
    }

    /// Apply one non-frame command; the reply text (without `\r`), or `None` for BELL.
    fn handle_command(&mut self, cmd: u8, arg: &[u8]) -> Option<String> {
        let one = |a: &[u8]| (a.len() == 1).then(|| a[0]);
        let hex_of = |a: &[u8], n: usize| a.len() == n && a.iter().all(u8::is_ascii_hexdigit);
        match cmd {
            b'O' if arg.is_empty() => {
                (self.is_open, self.listen_only) = (true, false);
            }
            b'L' if arg.is_empty() => {
                (self.is_open, self.listen_only) = (true, true);
            }
            b'C' if arg.is_empty() => {
                (self.is_open, self.listen_only) = (false, false);
            }
            b'S' if !self.is_open => {
                self.bitrate = Some(one(arg).and_then(slcan_bitrate)?);
            }
            b's' if !self.is_open && hex_of(arg, 4) => {
                self.bitrate = None; // custom BTR0/BTR1 timing: rate unknown here
            }
            b'Y' if !self.is_open && self.fd_capable => {
                self.data_bitrate = Some(one(arg).and_then(slcan_data_bitrate)?);
            }
            b'Z' if matches!(arg, b"0" | b"1") => {
                self.timestamps = arg == b"1";
            }
            b'M' | b'm' if hex_of(arg, 8) => {}
            b'V' if arg.is_empty() => return Some(format!("V{}", self.version)),
            b'v' if arg.is_empty() => return Some(format!("v{}", self.version)),
            b'N' if arg.is_empty() => return Some(format!("N{}", self.serial_number)),
            b'F' if arg.is_empty() => return Some("F00".into()),
            _ => return None,
        }
        Some(String::new())
    }

    fn handle_frame(
        &mut self,
        arg: &[u8],
        extended: bool,
        fd: bool,
        brs: bool,
        replies: &mut Vec<u8>,
    ) -> Option<SlcanFrame> {
        let frame = if self.fd_capable || !fd {
            decode_frame(arg, extended, fd, brs)
        } else {
            None
        };
        let Some(frame) = frame else {
            self.bell(replies);
            return None;
        };
        if !self.is_open || self.listen_only {
            self.stats.refused_from_host += 1;
            replies.push(BELL);
            return None;
        }
        self.stats.frames_from_host += 1;
        replies.extend_from_slice(if extended { b"Z\r" } else { b"z\r" });
        Some(frame)
    }

    /// Deliver a frame "received from the bus" to the host: its line (with a timestamp of
    /// `now_ms % 60000` after `Z1`) and `\r` appended to `out`. Returns `false`, appending
    /// nothing, if the channel is closed, the frame is CAN FD on an adapter that is not FD
    /// capable (the frame is dropped, as an adapter does), or no slcan line can carry it
    /// ([`encode_slcan_line`]).
    pub fn send(&mut self, frame: &CanFrame, now_ms: u64, out: &mut Vec<u8>) -> bool {
        if !self.is_open || (frame.fd && !self.fd_capable) || !encode_slcan_line(frame, out) {
            self.stats.refused_to_host += 1;
            return false;
        }
        if self.timestamps {
            push_hex(out, (now_ms % 60_000) as u32, 4);
        }
        out.push(CR);
        self.stats.frames_to_host += 1;
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn feed(a: &mut SlcanAdapter, bytes: &[u8]) -> (Vec<SlcanFrame>, Vec<u8>) {
        let (mut frames, mut replies) = (Vec::new(), Vec::new());
        a.feed(bytes, &mut frames, &mut replies);
        (frames, replies)
    }

    #[test]
    fn raw_lines_as_the_python_server_answers_them() {
        // tests/test_link_transport.py::test_slcan_server_raw_lines, line for line
        let mut a = SlcanAdapter::new(true);
        assert_eq!(feed(&mut a, b"V\r").1, b"V0101\r");
        assert_eq!(feed(&mut a, b"N\r").1, b"NTWMR\r");
        assert_eq!(feed(&mut a, b"t1230\r").1, b"\x07"); // closed: refused
        assert_eq!(a.stats.refused_from_host, 1);
        assert_eq!(a.stats.bad_lines, 0);
        assert_eq!(feed(&mut a, b"S8\rY5\rO\r").1, b"\r\r\r");
        assert!(a.is_open);
        assert_eq!(
            (a.bitrate, a.data_bitrate),
            (Some(1_000_000), Some(5_000_000))
        );
        assert_eq!(feed(&mut a, b"S6\r").1, b"\x07"); // bit rate change while open
        let mut line = b"t1232ABCD\rT1ABCDEF00\r0123456789abcdef\rb7FFC".to_vec();
        line.extend_from_slice(&b"11".repeat(24));
        line.push(b'\r');
        let (frames, replies) = feed(&mut a, &line);
        assert_eq!(replies, b"z\rZ\r\x07z\r"); // the bare hex line is garbage: one BELL
        assert_eq!(
            frames,
            vec![
                SlcanFrame {
                    id: 0x123,
                    extended: false,
                    fd: false,
                    brs: false,
                    data: vec![0xAB, 0xCD]
                },
                SlcanFrame {
                    id: 0x1ABC_DEF0,
                    extended: true,
                    fd: false,
                    brs: false,
                    data: vec![]
                },
                SlcanFrame {
                    id: 0x7FF,
                    extended: false,
                    fd: true,
                    brs: true,
                    data: vec![0x11; 24]
                },
            ]
        );
        assert_eq!(frames[0].to_can(), CanFrame::classic(0x123, &[0xAB, 0xCD]));
        assert_eq!(frames[1].to_can(), None); // 29-bit: not for the robot's node
        assert_eq!(frames[2].to_can(), CanFrame::fd(0x7FF, &[0x11; 24]));
        assert_eq!(a.stats.frames_from_host, 3);
    }

    #[test]
    fn each_bad_line_gets_one_bell_and_the_next_line_is_read() {
        let bad: [&[u8]; 11] = [
            b"garbage!",
            b"\xff\xfe\x00",
            b"t12",
            b"t1234AB",
            b"t1239000000000000000000",
            b"t8000",
            b"T200000000",
            b"tXYZ0",
            b"r1230",
            b"S",
            &[b'x'; 300],
        ];
        let mut a = SlcanAdapter::new(true);
        feed(&mut a, b"S8\rO\r");
        for (i, line) in bad.iter().enumerate() {
            let mut bytes = line.to_vec();
            bytes.extend_from_slice(b"\rt1230\r");
            let (frames, replies) = feed(&mut a, &bytes);
            assert_eq!(replies, b"\x07z\r", "line {i}");
            assert_eq!(frames.len(), 1, "line {i}");
            assert_eq!(a.stats.bad_lines, i as u64 + 1);
        }
        // a line split across reads, "\r\n" line ends, and the commands that are ignored
        assert_eq!(feed(&mut a, b"t12").1, b"");
        assert_eq!(
            feed(&mut a, b"31AA\r\nM00000000\rm0000000\rZ1\r").1,
            b"z\r\r\x07\r"
        );
    }

    #[test]
    fn lines_to_the_host_and_timestamps() {
        let mut a = SlcanAdapter::new(false);
        let mut out = Vec::new();
        let f = CanFrame::classic(0x127, &[1, 2, 0xAB]).unwrap();
        assert!(!a.send(&f, 0, &mut out)); // closed
        assert_eq!(a.stats.refused_to_host, 1);
        feed(&mut a, b"O\r");
        assert!(a.send(&f, 0, &mut out));
        assert_eq!(out, b"t12730102AB\r");
        out.clear();
        let fd = CanFrame::fd(0x10, &[0; 12]).unwrap();
        assert!(!a.send(&fd, 0, &mut out)); // not FD capable
        a.fd_capable = true;
        a.timestamps = true;
        assert!(a.send(&fd, 61_234, &mut out));
        let mut want = b"d0109".to_vec();
        want.extend_from_slice(&b"00".repeat(12));
        want.extend_from_slice(b"04D2\r"); // 1234 ms
        assert_eq!(out, want);
        assert_eq!(a.stats.frames_to_host, 2);
        // FD frames from the host are refused (one BELL) by an adapter that is not FD capable
        let mut b = SlcanAdapter::new(false);
        feed(&mut b, b"O\r");
        assert_eq!(feed(&mut b, b"d1230\rY5\r").1, b"\x07\x07");
    }

    #[test]
    fn a_frame_no_line_can_carry_is_refused_not_cut() {
        // CanFrame's fields are public: an id past 11 bits would lose its top bits in the
        // line's three hex digits (0x8A7 -> "8A7" is fine, 0x1127 -> "127" is another node's
        // id), and a length with no DLC code has no line at all
        let mut a = SlcanAdapter::new(true);
        feed(&mut a, b"O\r");
        let legal = CanFrame::classic(0x7FF, &[0xAB]).unwrap();
        let mut wide = CanFrame::classic(0x127, &[1]).unwrap();
        wide.id = 0x1127;
        let mut long_classic = CanFrame::classic(0x10, &[0; 8]).unwrap();
        long_classic.len = 9;
        let mut odd_fd = CanFrame::fd(0x10, &[0; 12]).unwrap();
        odd_fd.len = 13;
        let mut out = Vec::new();
        for (i, f) in [wide, long_classic, odd_fd].iter().enumerate() {
            assert!(!encode_slcan_line(f, &mut out), "frame {i}");
            assert!(out.is_empty(), "frame {i}: {out:?}");
            assert!(!a.send(f, 0, &mut out), "frame {i}");
            assert!(out.is_empty(), "frame {i}: {out:?}");
            assert_eq!(a.stats.refused_to_host, i as u64 + 1);
        }
        // the largest legal id and an FD frame at its largest length still go through
        assert!(a.send(&legal, 0, &mut out));
        assert_eq!(out, b"t7FF1AB\r");
        out.clear();
        let full = CanFrame::fd(0x7FF, &[0x5A; 64]).unwrap();
        assert!(encode_slcan_line(&full, &mut out));
        let mut want = b"d7FFF".to_vec();
        want.extend_from_slice(&b"5A".repeat(64));
        assert_eq!(out, want);
        assert_eq!(a.stats.frames_to_host, 1);
    }
}

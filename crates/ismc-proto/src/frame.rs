//! Serial framing: `COBS(payload ++ seq ++ CRC-32C) ++ 0x00`.

use crate::{Error, Message, MAX_PAYLOAD_LEN};
use crc::{Crc, CRC_32_ISCSI};

/// CRC-32C (Castagnoli, the iSCSI CRC): poly 0x1EDC6F41, reflected in and out,
/// init 0xFFFFFFFF, xorout 0xFFFFFFFF, check("123456789") = 0xE3069283.
pub static CRC32C: Crc<u32> = Crc::<u32>::new(&CRC_32_ISCSI);

/// Bytes of the link sequence number in a frame.
pub const SEQ_LEN: usize = 1;
/// Bytes of the CRC in a frame.
pub const CRC_LEN: usize = 4;
/// Largest un-stuffed frame: largest payload + seq + CRC.
pub const MAX_RAW_FRAME_LEN: usize = MAX_PAYLOAD_LEN + SEQ_LEN + CRC_LEN;
/// Largest COBS-encoded frame, delimiter excluded.
pub const MAX_COBS_FRAME_LEN: usize = cobs::max_encoding_length(MAX_RAW_FRAME_LEN);
/// Largest frame on the wire, delimiter included. An `out` buffer this long always suffices.
pub const MAX_FRAME_LEN: usize = MAX_COBS_FRAME_LEN + 1;
/// The frame delimiter.
pub const DELIMITER: u8 = 0x00;

/// Bytes on the wire (delimiter included) of a frame whose payload is `payload_len` bytes.
///
/// Exact for frames below 254 raw bytes, which all frames of this protocol are.
pub const fn frame_len_for_payload(payload_len: usize) -> usize {
    cobs::max_encoding_length(payload_len + SEQ_LEN + CRC_LEN) + 1
}

/// Encodes `msg` with link sequence number `seq` into `out`; returns the bytes written,
/// trailing 0x00 delimiter included.
///
/// ```
/// use ismc_proto::{encode_frame, Command, Message, MAX_FRAME_LEN};
/// let mut out = [0u8; MAX_FRAME_LEN];
/// let cmd = Message::Command(Command { tick: 1, duty_left: 100, duty_right: -100, flags: 1 });
/// let n = encode_frame(&cmd, 7, &mut out).unwrap();
/// assert_eq!(out[n - 1], 0);
/// assert!(out[..n - 1].iter().all(|&b| b != 0));
/// ```
pub fn encode_frame(msg: &Message, seq: u8, out: &mut [u8]) -> Result<usize, Error> {
    let mut raw = [0u8; MAX_RAW_FRAME_LEN];
    let n = msg.encode_payload(&mut raw)?;
    raw[n] = seq;
    let crc = CRC32C.checksum(&raw[..n + SEQ_LEN]);
    raw[n + SEQ_LEN..n + SEQ_LEN + CRC_LEN].copy_from_slice(&crc.to_le_bytes());
    let raw_len = n + SEQ_LEN + CRC_LEN;
    if out.len() < cobs::max_encoding_length(raw_len) + 1 {
        return Err(Error::BufferTooSmall);
    }
    let k = cobs::try_encode(&raw[..raw_len], out).map_err(|_| Error::BufferTooSmall)?;
    *out.get_mut(k).ok_or(Error::BufferTooSmall)? = DELIMITER;
    Ok(k + 1)
}

/// Checks and parses the un-stuffed bytes of one frame (`payload ++ seq ++ crc`).
pub fn decode_raw_frame(raw: &[u8]) -> Result<(u8, Message), Error> {
    if raw.len() < 1 + SEQ_LEN + CRC_LEN {
        return Err(Error::BadLength);
    }
    let body = raw.len() - CRC_LEN;
    let mut c = [0u8; CRC_LEN];
    c.copy_from_slice(&raw[body..]);
    if CRC32C.checksum(&raw[..body]) != u32::from_le_bytes(c) {
        return Err(Error::BadCrc);
    }
    let seq = raw[body - 1];
    let msg = Message::decode_payload(&raw[..body - 1])?;
    Ok((seq, msg))
}

/// True when `frame` (the wire bytes of one frame, its 0x00 delimiter optional) is a Command
/// whose CRC holds, a forbidden value included: what ticks a lock-step board
/// (`caps::LOCKSTEP`, PROTOCOL.md section 10). Any other frame, or a damaged one, is not.
pub fn frame_is_command(frame: &[u8]) -> bool {
    let body = match frame.split_last() {
        Some((&DELIMITER, rest)) => rest,
        _ => frame,
    };
    let mut raw = [0u8; MAX_FRAME_LEN];
    let Some(buf) = raw.get_mut(..body.len()) else {
        return false;
    };
    buf.copy_from_slice(body);
    let Ok(n) = cobs::decode_in_place(buf) else {
        return false;
    };
    raw[..n].first() == Some(&crate::type_id::COMMAND)
        && matches!(
            decode_raw_frame(&raw[..n]),
            Ok((_, Message::Command(_))) | Err(Error::BadValue)
        )
}

/// Counters kept by [`FrameDecoder`]. They wrap on overflow.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DecoderStats {
    /// Frames accepted.
    pub frames_ok: u32,
    /// Frames whose CRC did not match.
    pub crc_errors: u32,
    /// Frames with invalid COBS or too short to hold seq and CRC.
    pub framing_errors: u32,
    /// Frames with a good CRC whose payload was rejected (unknown type, bad length, bad value).
    pub payload_errors: u32,
    /// Frames that outgrew [`MAX_COBS_FRAME_LEN`] before their delimiter.
    pub overruns: u32,
}

/// Streaming decoder for the serial link, with a fixed internal buffer.
///
/// Feed it every received byte. It yields one result per non-empty frame, resynchronises on
/// the next 0x00 after any error, and never panics. Empty frames (repeated 0x00) are ignored,
/// so a sender may emit a lone 0x00 first to flush a receiver that joined mid-frame.
#[derive(Debug, Clone)]
pub struct FrameDecoder {
    buf: [u8; MAX_COBS_FRAME_LEN],
    len: usize,
    discarding: bool,
    stats: DecoderStats,
    describe_forbidden: bool,
}

impl Default for FrameDecoder {
    fn default() -> Self {
        Self::new()
    }
}

impl FrameDecoder {
    /// A decoder waiting for the start of a frame.
    pub const fn new() -> FrameDecoder {
        FrameDecoder {
            buf: [0; MAX_COBS_FRAME_LEN],
            len: 0,
            discarding: false,
            stats: DecoderStats {
                frames_ok: 0,
                crc_errors: 0,
                framing_errors: 0,
                payload_errors: 0,
                overruns: 0,
            },
            describe_forbidden: false,
        }
    }

    /// True once a Describe arrived intact (its CRC held) with a value the protocol forbids.
    /// [`FrameDecoder::push`] rejects it like any bad frame; this says why no Describe came,
    /// so that a host refuses the MCU for what it said, not as one that did not answer.
    pub const fn describe_forbidden(&self) -> bool {
        self.describe_forbidden
    }

    /// The counters so far.
    pub const fn stats(&self) -> DecoderStats {
        self.stats
    }

    /// Drops any partial frame (the counters are kept).
    pub fn reset(&mut self) {
        self.len = 0;
        self.discarding = false;
    }

    /// Pushes one received byte. Returns `Some` when a frame ended (or overran) with this byte:
    /// `Ok((link_seq, message))` for a valid frame, `Err` for a rejected one.
    pub fn push(&mut self, byte: u8) -> Option<Result<(u8, Message), Error>> {
        if byte != DELIMITER {
            if self.discarding {
                return None;
            }
            if self.len >= self.buf.len() {
                self.discarding = true;
                self.len = 0;
                self.stats.overruns = self.stats.overruns.wrapping_add(1);
                return Some(Err(Error::Overrun));
            }
            self.buf[self.len] = byte;
            self.len += 1;
            return None;
        }
        let len = self.len;
        let was_discarding = self.discarding;
        self.reset();
        if was_discarding || len == 0 {
            return None;
        }
        let s = &mut self.stats;
        let (res, counter) = match cobs::decode_in_place(&mut self.buf[..len]) {
            Ok(n) if (1 + SEQ_LEN + CRC_LEN..=len).contains(&n) => {
                let res = decode_raw_frame(&self.buf[..n]);
                let counter = match res {
                    Ok(_) => &mut s.frames_ok,
                    Err(Error::BadCrc) => &mut s.crc_errors,
                    Err(e) => {
                        if e == Error::BadValue && self.buf[0] == crate::type_id::DESCRIBE {
                            self.describe_forbidden = true;
                        }
                        &mut s.payload_errors
                    }
                };
                (res, counter)
            }
            Ok(_) => (Err(Error::BadLength), &mut s.framing_errors),
            Err(_) => (Err(Error::Cobs), &mut s.framing_errors),
        };
        *counter = counter.wrapping_add(1);
        Some(res)
    }

    /// Pushes a slice of received bytes, yielding each frame result as it completes.
    ///
    /// Bytes not consumed when the iterator is dropped are not pushed.
    pub fn feed<'a>(&'a mut self, bytes: &'a [u8]) -> Feed<'a> {
        Feed { dec: self, bytes }
    }
}

/// Iterator returned by [`FrameDecoder::feed`].
#[derive(Debug)]
pub struct Feed<'a> {
    dec: &'a mut FrameDecoder,
    bytes: &'a [u8],
}

impl Iterator for Feed<'_> {
    type Item = Result<(u8, Message), Error>;

    fn next(&mut self) -> Option<Self::Item> {
        while let Some((&b, rest)) = self.bytes.split_first() {
            self.bytes = rest;
            if let Some(r) = self.dec.push(b) {
                return Some(r);
            }
        }
        None
    }
}

/// Frames raw payload bytes (`type id ++ fields`, as [`Message::encode_payload`] writes them)
/// with link sequence number `seq` into `out`, without checking the fields: a bridge that
/// carries a message it could not decode (a CAN Command with a forbidden value) on to a serial
/// endpoint, so that endpoint refuses and reports it as it would its own. Returns the bytes
/// written, delimiter included.
pub fn encode_payload_frame(payload: &[u8], seq: u8, out: &mut [u8]) -> Result<usize, Error> {
    let n = payload.len();
    if n + SEQ_LEN + CRC_LEN > MAX_RAW_FRAME_LEN {
        return Err(Error::BadLength);
    }
    let mut raw = [0u8; MAX_RAW_FRAME_LEN];
    raw[..n].copy_from_slice(payload);
    raw[n] = seq;
    let crc = CRC32C.checksum(&raw[..n + SEQ_LEN]);
    raw[n + SEQ_LEN..n + SEQ_LEN + CRC_LEN].copy_from_slice(&crc.to_le_bytes());
    let k =
        cobs::try_encode(&raw[..n + SEQ_LEN + CRC_LEN], out).map_err(|_| Error::BufferTooSmall)?;
    *out.get_mut(k).ok_or(Error::BufferTooSmall)? = DELIMITER;
    Ok(k + 1)
}

/// Frames lost between two consecutively received link sequence numbers.
pub const fn frames_lost(prev_seq: u8, seq: u8) -> u8 {
    seq.wrapping_sub(prev_seq).wrapping_sub(1)
}

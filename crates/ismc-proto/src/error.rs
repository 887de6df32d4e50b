//! The crate's error type.

use core::fmt;

/// Everything that can go wrong while encoding, decoding or checking a message.
///
/// The enum is `#[non_exhaustive]`: match it with a wildcard arm.
#[non_exhaustive]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Error {
    /// The output buffer cannot hold the encoded bytes.
    BufferTooSmall,
    /// The payload length is not the exact length of its message type.
    BadLength,
    /// The first payload byte is not a known message type id.
    UnknownType,
    /// A field holds a value the protocol forbids (non-finite float, reserved bits set,
    /// duty of -32768, unknown fault code or parameter status).
    BadValue,
    /// The frame's CRC does not match its contents.
    BadCrc,
    /// The bytes between two delimiters are not valid COBS.
    Cobs,
    /// A frame grew longer than the largest legal frame before its delimiter arrived.
    Overrun,
    /// The peer speaks another [`PROTOCOL_VERSION`](crate::PROTOCOL_VERSION).
    VersionMismatch,
    /// The peer was built from another message schema ([`SCHEMA_HASH`](crate::SCHEMA_HASH)).
    SchemaMismatch,
    /// A `HelloAck` did not echo the nonce of our `Hello`.
    NonceMismatch,
    /// A CAN base id is not a multiple of 16 at most 0x7F0, or a frame's id is not one we expect.
    BadCanId,
    /// The message has no layout on the requested link (e.g. `Hello` on classic CAN).
    Unsupported,
    /// The second frame of a two-frame CAN message (HelloAck part B) arrived without the first.
    MissingPart,
}

impl Error {
    /// A few words naming the error; [`Display`](fmt::Display) gives the whole sentence, with
    /// what is allowed.
    pub const fn as_str(&self) -> &'static str {
        match self {
            Error::BufferTooSmall => "output buffer too small",
            Error::BadLength => "payload length does not match its message type",
            Error::UnknownType => "unknown message type id",
            Error::BadValue => "field value not allowed by the protocol",
            Error::BadCrc => "CRC mismatch",
            Error::Cobs => "invalid COBS encoding",
            Error::Overrun => "frame longer than the largest legal frame",
            Error::VersionMismatch => "peer protocol version differs",
            Error::SchemaMismatch => "peer message schema hash differs",
            Error::NonceMismatch => "handshake nonce not echoed",
            Error::BadCanId => "CAN id outside this node's id map",
            Error::Unsupported => "message has no layout on this link",
            Error::MissingPart => "second part of a two-frame message without its first part",
        }
    }
}

/// A sentence naming what was wrong and what the protocol allows.
impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Error::BufferTooSmall => write!(
                f,
                "output buffer too small for the encoded bytes (a buffer of MAX_FRAME_LEN = {} \
                 bytes always suffices)",
                crate::MAX_FRAME_LEN
            ),
            Error::BadLength => f.write_str(
                "length does not match its message type: every message type (and every CAN id) \
                 has exactly one legal length",
            ),
            Error::UnknownType => {
                f.write_str("unknown message type id; known are ")?;
                for (i, (name, id)) in crate::MESSAGE_TYPES.iter().enumerate() {
                    let sep = if i == 0 { "" } else { ", " };
                    write!(f, "{sep}0x{id:02X} ({name})")?;
                }
                Ok(())
            }
            Error::BadValue => f.write_str(
                "field value not allowed by the protocol: floats must be finite, duty within \
                 -32767..=32767, reserved flag bits and bytes zero, fault codes, parameter \
                 statuses and CAN parameter ops known, a classic-CAN sensor's status within \
                 8 bits and a CAN Hello nonce within 16",
            ),
            Error::BadCrc => f.write_str("CRC mismatch: the frame's bytes were corrupted"),
            Error::Cobs => f.write_str(
                "invalid COBS encoding between two 0x00 delimiters (or too short to hold a \
                 sequence number and a CRC)",
            ),
            Error::Overrun => write!(
                f,
                "frame longer than the largest legal frame ({} bytes before its 0x00 delimiter)",
                crate::MAX_COBS_FRAME_LEN
            ),
            Error::VersionMismatch => write!(
                f,
                "the peer speaks another protocol version; this side speaks version {}",
                crate::PROTOCOL_VERSION
            ),
            Error::SchemaMismatch => write!(
                f,
                "the peer was built from another message schema; this side's schema hash is \
                 0x{:08X}",
                crate::SCHEMA_HASH
            ),
            Error::NonceMismatch => f.write_str(
                "the HelloAck does not echo the nonce of our Hello (a stale answer); it must",
            ),
            Error::BadCanId => write!(
                f,
                "CAN id outside this node's id map: a base id must be a multiple of {} at most \
                 0x{:03X}, and a frame's id one the node uses within base..=base+0x{:X}",
                crate::CAN_IDS_PER_NODE,
                crate::CAN_BASE_MAX,
                crate::CAN_IDS_PER_NODE - 1
            ),
            Error::Unsupported => f.write_str(
                "the message has no layout on this link: on CAN FD only the Sensor has one",
            ),
            Error::MissingPart => f.write_str(
                "the second frame of a two-frame CAN message (HelloAck part B) arrived without \
                 its first (part A); part A must come first",
            ),
        }
    }
}

impl core::error::Error for Error {}

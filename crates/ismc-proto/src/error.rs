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
    /// A short human sentence describing the error.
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

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

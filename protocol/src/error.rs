//! The crate's one error type.

use core::fmt;

/// Everything that can go wrong while encoding or decoding a message, a stream frame or a CAN frame.
///
/// Every decoder in this crate returns one of these instead of panicking, whatever bytes it is given.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Error {
    /// The caller's output buffer cannot hold the encoding.
    BufferTooSmall,
    /// postcard could not decode the bytes as the expected message (truncated, bad tag, bad varint...).
    Malformed,
    /// The bytes decoded to a message but more bytes followed it.
    TrailingBytes,
    /// The bytes decoded to a message but are not its canonical encoding (an over-long varint).
    NonCanonical,
    /// A stream frame's COBS encoding is invalid.
    Cobs,
    /// A stream frame's CRC-32 does not match its payload.
    Crc,
    /// A stream frame is too short to hold a CRC.
    FrameTooShort,
    /// A stream frame grew past the decoder's buffer before its delimiter; it was discarded.
    FrameTooLong,
    /// A CAN identifier that the bus map does not define.
    UnknownCanId(u16),
    /// A CAN identifier wider than the 11 bits of a classic base frame.
    InvalidCanId(u16),
    /// A CAN frame whose data length is wrong for its identifier.
    CanLength {
        /// The identifier of the frame.
        id: u16,
        /// The length the bus map defines for it.
        expected: u8,
        /// The length that arrived.
        got: u8,
    },
    /// A field holds a value its type does not define (an enum code, a reserved bit, an index).
    InvalidField(&'static str),
    /// A value to be encoded is NaN or infinite.
    NotFinite(&'static str),
    /// A bus queue is full; the frame was not sent.
    BusOverflow,
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Error::BufferTooSmall => f.write_str("output buffer too small"),
            Error::Malformed => f.write_str("malformed message"),
            Error::TrailingBytes => f.write_str("trailing bytes after message"),
            Error::NonCanonical => f.write_str("non-canonical encoding"),
            Error::Cobs => f.write_str("invalid COBS encoding"),
            Error::Crc => f.write_str("CRC-32 mismatch"),
            Error::FrameTooShort => f.write_str("frame too short to hold its CRC"),
            Error::FrameTooLong => f.write_str("frame longer than the decoder buffer"),
            Error::UnknownCanId(id) => write!(f, "CAN id {id:#05x} is not in the bus map"),
            Error::InvalidCanId(id) => write!(f, "CAN id {id:#x} is wider than 11 bits"),
            Error::CanLength { id, expected, got } => {
                write!(f, "CAN id {id:#05x}: expected {expected} data bytes, got {got}")
            }
            Error::InvalidField(name) => write!(f, "invalid value in field `{name}`"),
            Error::NotFinite(name) => write!(f, "field `{name}` is not finite"),
            Error::BusOverflow => f.write_str("bus queue full"),
        }
    }
}

impl core::error::Error for Error {}

impl From<postcard::Error> for Error {
    fn from(e: postcard::Error) -> Self {
        match e {
            postcard::Error::SerializeBufferFull => Error::BufferTooSmall,
            _ => Error::Malformed,
        }
    }
}

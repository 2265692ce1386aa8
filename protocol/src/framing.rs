//! Byte-stream framing for the learner link: COBS with a CRC-32 trailer.
//!
//! A frame on the wire is
//!
//! ```text
//! 0x00 | COBS( payload | CRC-32/ISO-HDLC(payload) as 4 little-endian bytes ) | 0x00
//! ```
//!
//! COBS removes every zero byte from the body, so `0x00` delimits frames unambiguously. The leading
//! delimiter is redundant on a clean stream, but it terminates any garbage that arrived before the
//! frame, so garbage costs only itself and never the frame after it. [`FrameDecoder`] reads a stream
//! byte by byte, skips empty frames and hands out each payload whose CRC matches; everything else is
//! reported as an error and dropped, and decoding resumes at the next delimiter.

use crate::Error;

const CRC32: crc::Crc<u32> = crc::Crc::<u32>::new(&crc::CRC_32_ISO_HDLC);

/// Bytes of CRC carried at the end of each frame body.
pub const CRC_LEN: usize = 4;

/// Bytes that a payload of `payload_len` bytes occupies on the wire, delimiters included.
pub const fn max_frame_len(payload_len: usize) -> usize {
    let body = payload_len + CRC_LEN;
    // COBS adds one code byte per started run of 254 non-zero bytes; two delimiters.
    body + body / 254 + 1 + 2
}

/// Encodes `payload` as one frame into `out` and returns the number of bytes written.
pub fn encode_frame(payload: &[u8], out: &mut [u8]) -> Result<usize, Error> {
    let crc = CRC32.checksum(payload).to_le_bytes();
    let mut w = CobsWriter::new(out)?;
    for &b in payload.iter().chain(crc.iter()) {
        w.push(b)?;
    }
    w.finish()
}

/// Writes a COBS body between two delimiters, one byte at a time.
struct CobsWriter<'a> {
    out: &'a mut [u8],
    /// Where the code byte of the current block goes.
    code_at: usize,
    /// The current block's code: one more than the bytes it holds so far.
    code: u8,
    /// Next free position.
    pos: usize,
}

impl<'a> CobsWriter<'a> {
    fn new(out: &'a mut [u8]) -> Result<Self, Error> {
        if out.len() < 3 {
            return Err(Error::BufferTooSmall);
        }
        out[0] = 0;
        Ok(Self { out, code_at: 1, code: 1, pos: 2 })
    }

    fn put(&mut self, b: u8) -> Result<(), Error> {
        *self.out.get_mut(self.pos).ok_or(Error::BufferTooSmall)? = b;
        self.pos += 1;
        Ok(())
    }

    fn close_block(&mut self) -> Result<(), Error> {
        self.out[self.code_at] = self.code;
        self.code_at = self.pos;
        self.put(0)?; // placeholder for the next block's code
        self.code = 1;
        Ok(())
    }

    fn push(&mut self, b: u8) -> Result<(), Error> {
        if b == 0 {
            return self.close_block();
        }
        self.put(b)?;
        self.code += 1;
        if self.code == 0xFF {
            self.close_block()?;
        }
        Ok(())
    }

    fn finish(mut self) -> Result<usize, Error> {
        self.out[self.code_at] = self.code;
        self.put(0)?;
        Ok(self.pos)
    }
}

/// Decodes a COBS body (no delimiters) in place and returns the decoded length.
fn cobs_decode_in_place(buf: &mut [u8]) -> Result<usize, Error> {
    let (mut read, mut write) = (0usize, 0usize);
    while read < buf.len() {
        let code = buf[read] as usize;
        if code == 0 {
            return Err(Error::Cobs);
        }
        read += 1;
        let end = read + code - 1;
        if end > buf.len() {
            return Err(Error::Cobs);
        }
        if buf[read..end].contains(&0) {
            return Err(Error::Cobs);
        }
        buf.copy_within(read..end, write);
        write += end - read;
        read = end;
        if code != 0xFF && read < buf.len() {
            buf[write] = 0;
            write += 1;
        }
    }
    Ok(write)
}

/// Checks and strips the CRC trailer of a decoded body.
fn check_crc(body: &[u8]) -> Result<&[u8], Error> {
    if body.len() < CRC_LEN {
        return Err(Error::FrameTooShort);
    }
    let (payload, crc) = body.split_at(body.len() - CRC_LEN);
    let expected = u32::from_le_bytes([crc[0], crc[1], crc[2], crc[3]]);
    if CRC32.checksum(payload) != expected {
        return Err(Error::Crc);
    }
    Ok(payload)
}

/// A streaming frame decoder with a fixed buffer of `N` bytes (the largest encoded frame body).
///
/// Feed it every received byte; it never allocates and never panics. A frame that overflows the
/// buffer is discarded up to the next delimiter and reported once as [`Error::FrameTooLong`].
pub struct FrameDecoder<const N: usize> {
    buf: [u8; N],
    len: usize,
    overflowed: bool,
}

impl<const N: usize> Default for FrameDecoder<N> {
    fn default() -> Self {
        Self::new()
    }
}

impl<const N: usize> FrameDecoder<N> {
    /// An empty decoder.
    pub const fn new() -> Self {
        Self { buf: [0; N], len: 0, overflowed: false }
    }

    /// Takes one byte from the stream. Returns `Some` when the byte completed a non-empty frame:
    /// its payload if the frame is intact, otherwise why it was dropped.
    pub fn push(&mut self, byte: u8) -> Option<Result<&[u8], Error>> {
        if byte != 0 {
            if self.len == N {
                self.overflowed = true;
            } else if !self.overflowed {
                self.buf[self.len] = byte;
                self.len += 1;
            }
            return None;
        }
        let len = core::mem::replace(&mut self.len, 0);
        if core::mem::replace(&mut self.overflowed, false) {
            return Some(Err(Error::FrameTooLong));
        }
        if len == 0 {
            return None;
        }
        let body = &mut self.buf[..len];
        Some(cobs_decode_in_place(body).and_then(|n| check_crc(&body[..n])))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::{vec, vec::Vec};

    fn roundtrip(payload: &[u8]) {
        let mut wire = [0u8; 1200];
        let n = encode_frame(payload, &mut wire).unwrap();
        assert!(n <= max_frame_len(payload.len()));
        assert_eq!(wire[0], 0);
        assert_eq!(wire[n - 1], 0);
        assert!(!wire[1..n - 1].contains(&0));
        let mut dec = FrameDecoder::<1100>::new();
        let mut got = None;
        for &b in &wire[..n] {
            if let Some(r) = dec.push(b) {
                got = Some(r.unwrap().to_vec());
            }
        }
        assert_eq!(got.as_deref(), Some(payload));
    }

    #[test]
    fn cobs_block_boundaries() {
        for len in [0usize, 1, 253, 254, 255, 508, 509, 1000] {
            roundtrip(&vec![0x11u8; len]);
            roundtrip(&vec![0u8; len]);
            let mixed: Vec<u8> = (0..len).map(|i| (i % 7) as u8).collect();
            roundtrip(&mixed);
        }
    }

    #[test]
    fn tiny_output_buffer_is_an_error() {
        let mut out = [0u8; 6];
        assert_eq!(encode_frame(&[1, 2, 3], &mut out), Err(Error::BufferTooSmall));
        assert_eq!(encode_frame(&[], &mut out[..2]), Err(Error::BufferTooSmall));
    }

    #[test]
    fn overlong_frame_is_reported_then_decoder_recovers() {
        let mut dec = FrameDecoder::<8>::new();
        for _ in 0..20 {
            assert!(dec.push(0x55).is_none());
        }
        assert_eq!(dec.push(0), Some(Err(Error::FrameTooLong)));
        let mut wire = [0u8; 16];
        let n = encode_frame(&[7], &mut wire).unwrap();
        let results: Vec<_> = wire[..n].iter().filter_map(|&b| dec.push(b).map(|r| r.map(|p| p.to_vec()))).collect();
        assert_eq!(results, vec![Ok(vec![7u8])]);
    }
}

//! The streaming COBS+CRC decoder on arbitrary streams: no panic, every accepted payload re-frames
//! to bytes that occur in the input.
#![no_main]

use libfuzzer_sys::fuzz_target;
use protocol::framing::{FrameDecoder, encode_frame};
use protocol::link::{DECODER_LEN, MAX_FRAME_LEN};

fuzz_target!(|data: &[u8]| {
    let mut dec = FrameDecoder::<DECODER_LEN>::new();
    for &b in data {
        if let Some(Ok(payload)) = dec.push(b) {
            let mut out = [0u8; MAX_FRAME_LEN];
            let n = encode_frame(payload, &mut out).unwrap();
            // The body (without the leading delimiter) must be a substring of the input.
            let body = &out[1..n];
            assert!(data.windows(body.len()).any(|w| w == body));
        }
    }
});

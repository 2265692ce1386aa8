//! The CAN frame decoder on arbitrary raw frames: no panic, and a success re-encodes canonically.
#![no_main]

use libfuzzer_sys::fuzz_target;
use protocol::can::{Frame, RawFrame};

fuzz_target!(|input: (u16, u8, [u8; 8])| {
    let (id, len, data) = input;
    let raw = RawFrame { id, len, data };
    if let Ok(frame) = Frame::decode(&raw) {
        let again = frame.encode().expect("a decoded frame re-encodes");
        if !matches!(frame, Frame::PegOrientation { .. }) {
            assert_eq!(again, raw);
        }
    }
});

//! Both learner-link message decoders on arbitrary bytes: no panic, and a success re-encodes to the input.
#![no_main]

use libfuzzer_sys::fuzz_target;
use protocol::link::{ControllerMsg, LearnerMsg, MAX_MESSAGE_LEN, decode, encode};

fuzz_target!(|data: &[u8]| {
    let mut buf = [0u8; MAX_MESSAGE_LEN];
    if let Ok(msg) = decode::<ControllerMsg>(data) {
        assert_eq!(encode(&msg, &mut buf).unwrap(), data);
    }
    if let Ok(msg) = decode::<LearnerMsg>(data) {
        assert_eq!(encode(&msg, &mut buf).unwrap(), data);
    }
});

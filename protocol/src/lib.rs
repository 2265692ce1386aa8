//! Wire formats of the under-actuated peg-insertion cell.
//!
//! `#![no_std]` and no `alloc`: everything encodes into and decodes from caller-provided fixed
//! buffers, and no decoder panics, allocates or reads past its input, whatever bytes it is given.
//!
//! - [`link`]: the learner link between the controller and a learner (postcard messages);
//! - [`framing`]: COBS + CRC-32 frames carrying link messages over byte streams (TCP);
//! - [`can`]: the robot bus map between the controller and the cell's nodes (classic CAN frames);
//! - [`bus`]: the bus endpoint trait and an in-process bus for lockstep runs.
//!
//! # Learner link messages
//!
//! | direction | message | content | tag |
//! |---|---|---|---|
//! | learner → controller | [`link::LearnerMsg::Hello`] | protocol version, the config digest it was built for | – |
//! | controller → learner | [`link::ControllerMsg::Hello`] | protocol version, config digest | – |
//! | controller → learner | [`link::ControllerMsg::Rejected`] | why a handshake or request was refused | – |
//! | learner → controller | [`link::LearnerMsg::StartEpisode`] | seed, requested tip orientation | episode, tick 0 |
//! | controller → learner | [`link::ControllerMsg::EpisodeStarted`] | the same, once the cell is reset | episode, tick 0 |
//! | controller → learner | [`link::ControllerMsg::Observation`] | the full observation (the paper's real-robot table) | episode, tick |
//! | learner → controller | [`link::LearnerMsg::Action`] | the 5-D action | episode, tick of the observation answered |
//! | learner → controller | [`link::LearnerMsg::Stop`] | end the episode now | episode, tick |
//! | controller → learner | [`link::ControllerMsg::EpisodeEnd`] | end reason and the episode's counters | episode, last tick |
//!
//! Each message type's longest encoding is its [`link::WireMessage::MAX_ENCODED_LEN`].
//!
//! # Robot bus map
//!
//! The table of ids, layouts, scales and the order of frames within a tick is in [`can`].
#![no_std]

pub mod bus;
pub mod can;
mod error;
pub mod framing;
pub mod link;

pub use error::Error;

#[cfg(test)]
extern crate std;

//! The wire between daemon and robot, without IO: the protocol's messages
//! (`docs/protocol.md`), COBS + CRC framing with optional authentication, the CAN and slcan codecs, the link impairment
//! model, injectable clocks, the `Transport` trait every link implements and the `CanBus` trait of a
//! raw CAN bus.
//!
//! Without its default `std` feature it builds for a microcontroller (`#![no_std]`, no
//! allocation): the messages, plain (version 1) serial frames, the CAN layouts and the slcan
//! codec, which is what firmware on the machine needs to speak the protocol. Authentication,
//! the impairment model and the radio's queue, the clocks and the transport traits come with `std`.

#![cfg_attr(not(feature = "std"), no_std)]

pub mod auth;
pub mod can;
#[cfg(feature = "std")]
pub mod clock;
#[cfg(feature = "std")]
pub mod conditioner;
pub mod framing;
pub mod protocol;
#[cfg(feature = "std")]
pub mod radio;
pub mod slcan;
#[cfg(feature = "std")]
pub mod transport;

#[cfg(feature = "std")]
pub use clock::{Clock, ManualClock, MonotonicClock};
#[cfg(feature = "std")]
pub use conditioner::{Conditioned, Impairment};
pub use protocol::Message;
#[cfg(feature = "std")]
pub use transport::{CanBus, LinkError, LinkStats, Transport};

//! The wire between daemon and robot, without IO: the protocol's messages
//! (`docs/protocol.md`), COBS + CRC framing with optional authentication, the CAN and slcan codecs, the link impairment
//! model, injectable clocks, the `Transport` trait every link implements and the `CanBus` trait of a
//! raw CAN bus.

pub mod auth;
pub mod can;
pub mod clock;
pub mod conditioner;
pub mod framing;
pub mod protocol;
pub mod slcan;
pub mod transport;

pub use clock::{Clock, ManualClock, MonotonicClock};
pub use conditioner::{Conditioned, Impairment};
pub use protocol::Message;
pub use transport::{CanBus, LinkError, LinkStats, Transport};

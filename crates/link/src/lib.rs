//! The link between daemon and robot: the wire protocol (`docs/protocol.md`), its serial,
//! slcan, SocketCAN and UDP transports, and a link conditioner that emulates a slow link.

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
pub use transport::{LinkError, LinkStats, Transport};

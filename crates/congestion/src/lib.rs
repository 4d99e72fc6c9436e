//! Rate control for the machine's uplink, without IO: the machine numbers every media packet
//! it sends (transport-wide, as TWCC does), the operator side reports when each arrived, and
//! [`RateControl`] turns the reports into the rate the radio has room for, in the manner of
//! SCReAM (RFC 8298): each packet's one-way delay against the least seen lately is the queue
//! it met; a queue over the aim brings the rate down to what got through, an empty one lets it
//! grow. [`allocate`] shares the rate among the cameras by their priority; a [`MediaPacer`] spreads
//! what they send at a rate. Time is given.

mod allocate;
mod estimate;
mod pace;
mod probe;

pub use allocate::{Share, StreamDemand, allocate, paced_bps};
pub use estimate::{RateConfig, RateControl, RateStats};
pub use pace::{MediaPacer, MediaPacerStats};
pub use probe::{ProbeCluster, ProbeStats, packets_for};

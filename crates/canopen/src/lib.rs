//! CANopen (CiA 301) without IO and without `std`, so that the onboard computer's master and a
//! microcontroller's firmware share one codec: classic CAN frames ([`CanFrame`]), network
//! management and heartbeats ([`nmt`]), SDO client transfers with the standard's abort codes
//! named ([`sdo`]) and the server a node runs ([`sdo_server`]), emergency messages ([`emcy`]), the heartbeat consumer ([`heartbeat`]) and PDO
//! configuration and packing ([`pdo`]), the master's boot of its nodes ([`boot`]) and the
//! CiA 408 valve drive's objects and state machine ([`cia408`]), CiA 410's inclinometer objects
//! ([`cia410`]), and the bus load a set of
//! periodic frames makes ([`bus`]). Time is an argument (µs), never read.
//!
//! COB-IDs follow CiA 301's pre-defined connection set: function code + node id (1..=127).

#![no_std]

pub mod boot;
pub mod bus;
pub mod cia406;
pub mod cia408;
pub mod cia410;
pub mod emcy;
pub mod frame;
pub mod heartbeat;
pub mod nmt;
pub mod pdo;
pub mod sdo;
pub mod sdo_server;

pub use frame::CanFrame;

/// Function codes of the pre-defined connection set (the COB-ID less the node id).
pub mod cob {
    pub const NMT: u16 = 0x000;
    pub const SYNC: u16 = 0x080;
    pub const EMCY: u16 = 0x080;
    pub const TPDO1: u16 = 0x180;
    pub const RPDO1: u16 = 0x200;
    pub const TPDO2: u16 = 0x280;
    pub const RPDO2: u16 = 0x300;
    pub const TPDO3: u16 = 0x380;
    pub const RPDO3: u16 = 0x400;
    pub const TPDO4: u16 = 0x480;
    pub const RPDO4: u16 = 0x500;
    /// Server to client (the node answers).
    pub const SDO_TX: u16 = 0x580;
    /// Client to server (the master asks).
    pub const SDO_RX: u16 = 0x600;
    pub const HEARTBEAT: u16 = 0x700;
}

/// A node id is 1..=127; 0 addresses every node in NMT commands only.
pub fn valid_node(node: u8) -> bool {
    (1..=127).contains(&node)
}

/// The node id a frame of a per-node function code comes from, when `id` is that code plus a
/// valid node id.
pub fn node_of(id: u16, function: u16) -> Option<u8> {
    let node = id.checked_sub(function)?;
    u8::try_from(node).ok().filter(|n| valid_node(*n))
}

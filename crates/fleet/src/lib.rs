//! The fleet's decisions without IO: a machine's and a station's names as Zenoh key
//! expressions allow them (`name`), the key expressions each end declares (`keys`), the lease
//! by which a machine gives itself to one operator station at a time (`lease`), and what a
//! machine announces of itself and the fleet's listing built from it (`announce`), and how
//! one end joins the fleet as the configuration states it (`settings`), and the operations
//! centre's board of every machine seen (`board`), and whether a station takes a machine's
//! pictures while its link's round trip says the uplink is full (`picture_gate`).
//!
//! The transport over a Zenoh session lives in `fleet-zenoh`; everything here is decided from
//! what it is handed, time included, so that it is tested without a network.

pub mod announce;
pub mod board;
pub mod keys;
pub mod lease;
pub mod name;
pub mod picture_gate;
pub mod settings;

pub use announce::{CameraAnnouncement, FleetEntry, MachineAnnouncement, MachineState};
pub use lease::{Admission, LeaseBook, LeaseEvent, LeaseWord, Refusal};
pub use name::{MachineName, NameError, StationName};
pub use settings::{
    CameraSdpFile, SettingsError, StationKeyFile, ZenohMode, ZenohSettings, ZenohTls,
};

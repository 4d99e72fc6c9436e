//! The operator side's deciding code, without IO: one control tick, the delay-compensating
//! predictor, the telemetry plausibility check, safety, operator input and its scripted sources, and the records the control
//! and link threads hand to the recorder. Time is always an argument.

pub mod feedback;
pub mod gamepad;
pub mod history;
pub mod human;
pub mod identify;
pub mod machine_faults;
pub mod operator;
pub mod pattern;
pub mod predictor;
pub mod records;
pub mod safety;
pub mod scenario;
pub mod stats;
pub mod task;
pub mod telemetry_check;
pub mod tick;

pub use tick::{ControlCore, Displayed, TickOutput};
